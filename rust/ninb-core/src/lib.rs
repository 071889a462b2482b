//! ninb-core: the pure-Rust kernels of ninb. No Python here: `ninb-py` maps
//! [`CoreError`] to the `ninb.errors` classes.
//!
//! Conventions (shared with the Python API):
//! - quaternions are `[x, y, z, w]`, unit length, acting on column vectors;
//! - a joint's global rotation is `G[parent] * L[joint]`, its position
//!   `P[parent] + G[parent] * offset[joint]`; joints with parent `-1` sit at
//!   `root_pos + offset[joint]`;
//! - lengths are in whatever unit the caller uses (metres inside ninb).

pub mod bvh;
pub mod error;
pub mod kinematics;
pub mod metrics;
pub mod rotation;
pub mod threads;

pub use error::CoreError;
