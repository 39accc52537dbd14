//! `import gluemap`: the native half of the Python package (pyo3). The Python half
//! (`python/gluemap/__init__.py`) re-exports these names and documents them.
//!
//! Every call that does real work releases the GIL (`Python::detach`), so the library's worker
//! threads run and its log events reach Python's `logging` (logger `gluemap`, [`logging`]).
//! Names and shapes follow pycolmap where a pycolmap user would look for them.

// pycolmap's names: points2D, num_points3D, …
#![allow(non_snake_case)]

use pyo3::prelude::*;

mod database;
mod errors;
mod geometry;
mod logging;
mod model;
mod pipeline;

#[pymodule]
fn _gluemap(m: &Bound<'_, PyModule>) -> PyResult<()> {
    logging::install();
    gluemap_builtin_plugins::register_builtin_plugins();
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("GluemapError", py.get_type::<errors::GluemapError>())?;
    m.add("InputError", py.get_type::<errors::InputError>())?;
    m.add_class::<geometry::Rotation3d>()?;
    m.add_class::<geometry::Rigid3d>()?;
    m.add_class::<model::Camera>()?;
    m.add_class::<model::Image>()?;
    m.add_class::<model::Point3D>()?;
    m.add_class::<model::Reconstruction>()?;
    m.add_class::<database::Database>()?;
    m.add_function(wrap_pyfunction!(model::read_model, m)?)?;
    m.add_function(wrap_pyfunction!(model::read_components, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::run, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::default_config, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::merge_stars, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::simulate_stars, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::synth, m)?)?;
    Ok(())
}
