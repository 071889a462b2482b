//! placeholder module, to be written
