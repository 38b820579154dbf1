//! Python bindings of reachpose: the native module `reachpose._native`, re-exported by
//! the `reachpose` package (python/reachpose/__init__.py; signatures in _native.pyi).
//!
//! Thin by design: arguments are converted and checked here, then the core crate does
//! the work. Errors become exceptions in one place, `error.rs`.

mod batch;
mod body;
mod convert;
mod error;
mod export;
mod model;
mod solution;

use pyo3::prelude::*;

#[pymodule]
fn _native(module: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = module.py();
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    module.add("DEFAULT_TOLERANCE", reachpose::solve::DEFAULT_TOLERANCE)?;
    module.add("DEFAULT_STARTS", reachpose::solve::DEFAULT_STARTS)?;
    module.add_class::<model::PyModel>()?;
    module.add_class::<solution::PySolution>()?;
    module.add_function(wrap_pyfunction!(batch::solve_batch, module)?)?;
    module.add_function(wrap_pyfunction!(export::export_gltf, module)?)?;
    module.add_function(wrap_pyfunction!(export::export_usd, module)?)?;
    module.add("ReachposeError", py.get_type::<error::ReachposeError>())?;
    module.add("ModelError", py.get_type::<error::ModelError>())?;
    module.add("SolveError", py.get_type::<error::SolveError>())?;
    Ok(())
}
