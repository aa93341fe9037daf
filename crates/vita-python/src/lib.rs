//! `vita._vita`: the native half of the Python package `vita` (python/), over `vita-core`.
//! Every class and function converts its arguments (numpy arrays, torch tensors, strings),
//! releases the GIL while the Rust core computes, and turns a [`vita_core::Error`] into a
//! Python exception carrying the same message as the `vita` command's (`ValueError`, or
//! `OSError` for a file that cannot be read). Nothing here decides anything the core does
//! not: scoring, episodes, metrics and relabelling are the library's.
//!
//! The classes hold the core's values behind a `Mutex` (libtorch tensors may move between
//! threads but not be shared): two Python threads calling one `Method` take turns, each
//! with the GIL released, and get the values they would one after the other.

use pyo3::prelude::*;

mod convert;
mod encoder;
mod method;
mod metrics;
mod relabel;

/// The module: `Encoder`, `Method`, `Episode`, `frame_files`, the metrics and
/// `relabel_arrays`.
#[pymodule]
fn _vita(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("TORCH_VERSION", env!("VITA_TORCH_VERSION"))?;
    m.add_class::<encoder::PyEncoder>()?;
    m.add_class::<method::PyMethod>()?;
    m.add_class::<method::PyEpisode>()?;
    m.add_function(wrap_pyfunction!(encoder::frame_files, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::voc, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::binvoc, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::iqm, m)?)?;
    m.add_function(wrap_pyfunction!(relabel::relabel_arrays, m)?)?;
    Ok(())
}
