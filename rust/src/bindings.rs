//! The Python bindings: argument checks, zero-copy input, GIL release, error mapping.
//! Nothing here computes geometry; it calls the pure-Rust modules of this crate.

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
