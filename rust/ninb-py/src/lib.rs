//! `ninb._native`: thin PyO3 bindings over `ninb-core`. Every function copies
//! or borrows numpy input, checks shapes, releases the GIL for the work, and
//! raises core errors as `ninb.errors` classes. No algorithm lives here.

use pyo3::prelude::*;

mod arrays;
mod bvh;
mod errors;
mod kinematics;
mod metrics;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // this process owns rayon's pool; a forked child runs the kernels serially
    ninb_core::threads::init();
    kinematics::register(m)?;
    metrics::register(m)?;
    bvh::register(m)?;
    Ok(())
}
