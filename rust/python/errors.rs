//! The error classes of `tlfm_rs.errors`, core errors mapped onto them, the panic guard
//! and the object lock.

use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::PyType;
use std::sync::{Mutex, MutexGuard, TryLockError};

use crate::error::CoreError;

/// The classes of `tlfm_rs.errors` the bindings raise, in the order of [`Kind`].
static ERROR_CLASSES: GILOnceCell<[Py<PyType>; 7]> = GILOnceCell::new();

/// Which class of `tlfm_rs.errors` an error becomes.
#[derive(Clone, Copy)]
pub(super) enum Kind {
    Shape = 0,
    NonFinite = 1,
    Setting = 2,
    Solver = 3,
    /// An array of the wrong kind of values (a `ShapeError` and a `TypeError`).
    ArrayType = 4,
    /// A setting of the wrong type (a `SettingError` and a `TypeError`).
    SettingType = 5,
    /// A caught panic (a `RuntimeError`): a bug of the library, not of the caller.
    Internal = 6,
}

fn error_classes(py: Python<'_>) -> PyResult<&'static [Py<PyType>; 7]> {
    ERROR_CLASSES.get_or_try_init(py, || {
        let m = py.import("tlfm_rs.errors")?;
        let get = |name: &str| -> PyResult<Py<PyType>> {
            Ok(m.getattr(name)?.downcast_into::<PyType>()?.unbind())
        };
        Ok([
            get("ShapeError")?,
            get("NonFiniteError")?,
            get("SettingError")?,
            get("SolverError")?,
            get("ArrayTypeError")?,
            get("SettingTypeError")?,
            get("InternalError")?,
        ])
    })
}

/// A Python exception of class `kind` (acquires the GIL; call it with or without).
pub(super) fn err(kind: Kind, msg: String) -> PyErr {
    Python::with_gil(|py| match error_classes(py) {
        Ok(classes) => PyErr::from_type(classes[kind as usize].bind(py).clone(), msg),
        Err(_) => match kind {
            Kind::Internal | Kind::Solver => PyRuntimeError::new_err(msg),
            Kind::ArrayType | Kind::SettingType => PyTypeError::new_err(msg),
            _ => PyValueError::new_err(msg),
        },
    })
}

fn to_py(e: CoreError) -> PyErr {
    let kind = match e {
        CoreError::Shape(_) => Kind::Shape,
        CoreError::NonFinite(_) => Kind::NonFinite,
        CoreError::Setting(_) => Kind::Setting,
        CoreError::Solver(_) => Kind::Solver,
    };
    err(kind, e.message().to_string())
}

pub(super) trait OrPy<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> OrPy<T> for Result<T, CoreError> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

pub(super) fn shape_err(msg: String) -> PyErr {
    err(Kind::Shape, msg)
}

pub(super) fn setting_err(msg: String) -> PyErr {
    err(Kind::Setting, msg)
}

pub(super) fn array_type_err(msg: String) -> PyErr {
    err(Kind::ArrayType, msg)
}

pub(super) fn setting_type_err(msg: String) -> PyErr {
    err(Kind::SettingType, msg)
}

/// The last line of defence at the boundary: run `f`, and turn a Rust panic (a bug of this
/// library: the kernels return errors for every bad input they know of) into
/// `tlfm_rs.errors.InternalError`, an ordinary `Exception`, instead of pyo3's
/// `PanicException` (a `BaseException` that `except Exception` does not catch).
pub(super) fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    let outer = IN_GUARD.with(|g| g.replace(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    IN_GUARD.with(|g| g.set(outer));
    match result {
        Ok(r) => r,
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_string());
            let at = PANIC_AT
                .with(|p| p.borrow_mut().take())
                .map(|loc| format!(" at {loc}"))
                .unwrap_or_default();
            Err(err(
                Kind::Internal,
                format!("internal error in the compiled core ({what}{at}); please report it"),
            ))
        }
    }
}

thread_local! {
    /// Whether this thread runs inside [`guard`], whose caller reports the panic.
    static IN_GUARD: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    /// Where the last panic inside [`guard`] on this thread happened (`file:line`).
    static PANIC_AT: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

/// Panic hook of the extension: a panic inside [`guard`] is reported once, by the
/// `InternalError` that carries its message and location, instead of also on stderr; any
/// other panic goes to the hook that was installed before (Rust's default: stderr).
pub(super) fn install_panic_hook() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if IN_GUARD.with(|g| g.get()) {
            let at = info
                .location()
                .map(|l| format!("{}:{}", l.file(), l.line()));
            PANIC_AT.with(|p| *p.borrow_mut() = at);
        } else {
            previous(info);
        }
    }));
}

/// Lock the state of a shared object. Uncontended (the usual case): at once, with the GIL held.
/// Held by another thread (which runs without the GIL, inside a long computation): wait for it
/// with the GIL released, so the holder can finish. A lock poisoned by a panic (see [`guard`])
/// stays unusable: the state may be half-updated.
pub(super) fn lock<'a, T: Send>(
    py: Python<'_>,
    m: &'a Mutex<T>,
    what: &str,
) -> PyResult<MutexGuard<'a, T>> {
    loop {
        match m.try_lock() {
            Ok(g) => return Ok(g),
            Err(TryLockError::Poisoned(_)) => {
                return Err(err(
                    Kind::Internal,
                    format!(
                        "this {what} is unusable: an earlier call on it failed with an internal \
                         error and may have left it half-updated; create a new one"
                    ),
                ))
            }
            Err(TryLockError::WouldBlock) => {
                // wait without the GIL until the holder is done, then try again (another
                // thread may take it first: loop)
                py.allow_threads(|| drop(m.lock()));
            }
        }
    }
}

/// Test hook, not part of the API: panics inside Rust so that the tests can check that the
/// boundary turns a panic into `tlfm_rs.errors.InternalError`.
#[pyfunction(name = "_force_panic")]
pub(super) fn py_force_panic() -> PyResult<()> {
    guard(|| -> PyResult<()> { panic!("forced by the test hook _force_panic") })
}
