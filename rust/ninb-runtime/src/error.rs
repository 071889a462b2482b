//! The runtime's errors: one enum, each variant with a stable code for the C ABI.

use thiserror::Error;

/// Everything that can go wrong between a keyframes document and a BVH file.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// A null pointer, a non-UTF-8 string or an option out of range (C ABI and CLI).
    #[error("{0}")]
    Argument(String),
    /// The export folder: a missing or truncated graph, a bad manifest, a checksum mismatch.
    #[error("{0}")]
    Model(String),
    /// The keyframes document: bad JSON, another skeleton, NaN, a key outside the window.
    #[error("{0}")]
    Keyframes(String),
    /// Reading or writing a file.
    #[error("{0}")]
    Io(String),
    /// A graph failed while running (tract's message).
    #[error("{0}")]
    Inference(String),
    /// A panic caught at the C boundary (a bug: please report it).
    #[error("internal error: {0}")]
    Internal(String),
}

impl RuntimeError {
    /// The code a C caller sees (`NINB_RT_E*` in `ninb_runtime.h`); 0 is success.
    pub fn code(&self) -> i32 {
        match self {
            RuntimeError::Argument(_) => 1,
            RuntimeError::Model(_) => 2,
            RuntimeError::Keyframes(_) => 3,
            RuntimeError::Io(_) => 4,
            RuntimeError::Inference(_) => 5,
            RuntimeError::Internal(_) => 6,
        }
    }
}

impl From<ninb_core::CoreError> for RuntimeError {
    fn from(e: ninb_core::CoreError) -> Self {
        match e {
            ninb_core::CoreError::Bvh { .. } => RuntimeError::Io(e.to_string()),
            _ => RuntimeError::Internal(e.to_string()),
        }
    }
}

pub type Result<T> = std::result::Result<T, RuntimeError>;
