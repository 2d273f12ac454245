//! Thin pyo3 bindings: copy inputs into owned Rust values, call the kernels, return numpy
//! arrays. Errors become the classes of `tlfm_rs.errors`; no panic reaches Python.

mod controller;
mod convert;
mod errors;
mod nampc;
mod narmax;
mod rls;
mod state;

use pyo3::prelude::*;
use pyo3::types::PyDict;

use controller::*;
use errors::*;
use nampc::*;
use narmax::*;
use rls::*;

/// The compiled kernels of tlfm-rs: NARMAX structures and systems (regressors, predictions and
/// their Jacobian), recursive least squares and batch least squares, one NAMPC step (``Nampc``)
/// and ``NampcKernel``, the closed-loop kernel a NAMPC controller calls once per tick (RLS on
/// every model, then a NAMPC step, every ``decimation`` ticks). Histories are 2-D float arrays,
/// rows = time (oldest first), columns = channels; errors are the classes of
/// ``tlfm_rs.errors``.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::install_panic_hook();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    let limits = PyDict::new(m.py());
    for (name, value) in crate::limits::ALL {
        limits.set_item(name, value)?;
    }
    m.add("LIMITS", limits)?;
    m.add_class::<PyStructure>()?;
    m.add_class::<PySystem>()?;
    m.add_class::<PyRls>()?;
    m.add_function(wrap_pyfunction!(py_batch_least_squares, m)?)?;
    m.add_class::<PyNampc>()?;
    m.add_class::<PySolution>()?;
    m.add_class::<PyController>()?;
    m.add_function(wrap_pyfunction!(py_force_panic, m)?)?;
    Ok(())
}
