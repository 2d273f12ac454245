//! Thin pyo3 bindings: copy inputs into owned Rust values, call the kernels, return numpy
//! arrays. Errors become the classes of `tlfm_rs.errors`; no panic reaches Python.

use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyBool, PyComplex, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple, PyType};
use std::sync::{Mutex, MutexGuard, TryLockError};

use crate::controller::{Controller, ControllerSettings};
use crate::error::CoreError;
use crate::nampc::{Nampc, NampcSettings, Solution};
use crate::narmax::{Structure, System, Target};
use crate::rls::{batch_least_squares, InitialCovariance, Rls};

// ---------------------------------------------------------------- errors

/// The classes of `tlfm_rs.errors` the bindings raise, in the order of [`Kind`].
static ERROR_CLASSES: GILOnceCell<[Py<PyType>; 7]> = GILOnceCell::new();

/// Which class of `tlfm_rs.errors` an error becomes.
#[derive(Clone, Copy)]
enum Kind {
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
fn err(kind: Kind, msg: String) -> PyErr {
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

trait OrPy<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> OrPy<T> for Result<T, CoreError> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

fn shape_err(msg: String) -> PyErr {
    err(Kind::Shape, msg)
}

fn setting_err(msg: String) -> PyErr {
    err(Kind::Setting, msg)
}

fn array_type_err(msg: String) -> PyErr {
    err(Kind::ArrayType, msg)
}

fn setting_type_err(msg: String) -> PyErr {
    err(Kind::SettingType, msg)
}

/// The last line of defence at the boundary: run `f`, and turn a Rust panic (a bug of this
/// library: the kernels return errors for every bad input they know of) into
/// `tlfm_rs.errors.InternalError`, an ordinary `Exception`, instead of pyo3's
/// `PanicException` (a `BaseException` that `except Exception` does not catch).
fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_string());
            Err(err(
                Kind::Internal,
                format!("internal error in the compiled core ({what}); please report it"),
            ))
        }
    }
}

/// Lock the state of a shared object. Uncontended (the usual case): at once, with the GIL held.
/// Held by another thread (which runs without the GIL, inside a long computation): wait for it
/// with the GIL released, so the holder can finish. A lock poisoned by a panic (see [`guard`])
/// stays unusable: the state may be half-updated.
fn lock<'a, T: Send>(py: Python<'_>, m: &'a Mutex<T>, what: &str) -> PyResult<MutexGuard<'a, T>> {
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
fn py_force_panic() -> PyResult<()> {
    guard(|| -> PyResult<()> { panic!("forced by the test hook _force_panic") })
}

// ---------------------------------------------------------------- scalars in

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".to_string())
}

/// The numpy dtype kind of a numpy scalar (`np.generic`), `None` for anything else.
fn numpy_scalar_kind(obj: &Bound<'_, PyAny>) -> PyResult<Option<char>> {
    let py = obj.py();
    let generic = py.import("numpy")?.getattr("generic")?;
    if !obj.is_instance(&generic)? {
        return Ok(None);
    }
    Ok(Some(obj.getattr("dtype")?.getattr("kind")?.extract()?))
}

/// Whether `obj` is a single number-like value (bool included, to be rejected by the caller).
fn is_scalar(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    Ok(obj.is_instance_of::<PyFloat>()
        || obj.is_instance_of::<PyInt>()
        || obj.is_instance_of::<PyComplex>()
        || numpy_scalar_kind(obj)?.is_some())
}

/// A real number: a Python float or int (not a bool), or a numpy integer/float scalar.
fn float_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    if let Ok(f) = obj.downcast::<PyFloat>() {
        return Ok(f.value());
    }
    let bad = || {
        setting_type_err(format!(
            "{name} is {} of type {}, expected a real number",
            obj.repr().map(|r| r.to_string()).unwrap_or_default(),
            type_name(obj)
        ))
    };
    if obj.is_instance_of::<PyBool>() {
        return Err(bad());
    }
    if obj.is_instance_of::<PyInt>() {
        return obj.extract::<f64>().map_err(|_| {
            setting_err(format!(
                "{name} is {}, too large for a float64",
                obj.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
        });
    }
    match numpy_scalar_kind(obj)? {
        Some('f' | 'i' | 'u') => obj
            .call_method0("__float__")?
            .extract::<f64>()
            .map_err(|_| bad()),
        _ => Err(bad()),
    }
}

/// An integer: a Python int (not a bool) or a numpy integer scalar, within i64.
fn int_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<i64> {
    let repr = || obj.repr().map(|r| r.to_string()).unwrap_or_default();
    let is_int = !obj.is_instance_of::<PyBool>()
        && (obj.is_instance_of::<PyInt>() || matches!(numpy_scalar_kind(obj)?, Some('i' | 'u')));
    if !is_int {
        return Err(setting_type_err(format!(
            "{name} is {} of type {}, expected an integer",
            repr(),
            type_name(obj)
        )));
    }
    let index = obj.call_method0("__index__")?;
    index.extract::<i64>().map_err(|_| {
        setting_err(format!(
            "{name} is {}, outside the range of a 64-bit integer",
            repr()
        ))
    })
}

/// A non-negative integer setting.
fn count_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    nonneg(int_arg(obj, name)?, name)
}

/// A non-negative integer setting with a default (`None` or absent: the default).
fn count_or(obj: Option<&Bound<'_, PyAny>>, name: &str, default: usize) -> PyResult<usize> {
    match obj {
        Some(o) if !o.is_none() => count_arg(o, name),
        _ => Ok(default),
    }
}

/// A real setting with a default (`None` or absent: the default).
fn float_or(obj: Option<&Bound<'_, PyAny>>, name: &str, default: f64) -> PyResult<f64> {
    match obj {
        Some(o) if !o.is_none() => float_arg(o, name),
        _ => Ok(default),
    }
}

/// A bool setting with a default (`None` or absent: the default).
fn bool_or(obj: Option<&Bound<'_, PyAny>>, name: &str, default: bool) -> PyResult<bool> {
    match obj {
        Some(o) if !o.is_none() => bool_arg(o, name),
        _ => Ok(default),
    }
}

/// A bool: Python `True`/`False` or a numpy bool (not an int).
fn bool_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
    if let Ok(b) = obj.downcast::<PyBool>() {
        return Ok(b.is_true());
    }
    if numpy_scalar_kind(obj)? == Some('b') {
        return obj.is_truthy();
    }
    Err(setting_type_err(format!(
        "{name} is {} of type {}, expected True or False",
        obj.repr().map(|r| r.to_string()).unwrap_or_default(),
        type_name(obj)
    )))
}

/// A string (a Python `str`).
fn str_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<String> {
    match obj.downcast::<PyString>() {
        Ok(s) => Ok(s.to_cow()?.into_owned()),
        Err(_) => Err(setting_type_err(format!(
            "{name} is of type {}, expected a str",
            type_name(obj)
        ))),
    }
}

/// A list (any iterable but a str) of strings.
fn str_list_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<String>> {
    if obj.is_instance_of::<PyString>() {
        return Err(setting_type_err(format!(
            "{name} is a str, expected a list of str"
        )));
    }
    let iter = obj.try_iter().map_err(|_| {
        setting_type_err(format!(
            "{name} is of type {}, expected a list of str",
            type_name(obj)
        ))
    })?;
    iter.enumerate()
        .map(|(i, item)| str_arg(&item?, &format!("{name}[{i}]")))
        .collect()
}

// ---------------------------------------------------------------- arrays in

/// An owned float64 copy of an array-like, row-major, with its shape.
struct Arr {
    data: Vec<f64>,
    shape: Vec<usize>,
}

fn fmt_shape(shape: &[usize]) -> String {
    match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Copy `obj` into `out` (row-major), returning its shape. float64 numpy arrays are read
/// directly; anything else goes through `numpy.asarray(obj, dtype=float64)`.
fn read_array(obj: &Bound<'_, PyAny>, name: &str, out: &mut Vec<f64>) -> PyResult<Vec<usize>> {
    out.clear();
    if let Ok(arr) = obj.downcast::<PyArrayDyn<f64>>() {
        // Fast path: a C-contiguous float64 array is copied straight out (`to_vec` copies
        // while the GIL is held, without registering a borrow).
        if arr.is_c_contiguous() {
            if let Ok(v) = arr.to_vec() {
                *out = v;
                return Ok(arr.shape().to_vec());
            }
        }
        // Strided views: element by element through a registered read-only borrow.
        let ro: PyReadonlyArrayDyn<'_, f64> = arr
            .try_readonly()
            .map_err(|e| shape_err(format!("{name} cannot be read: {e}")))?;
        let shape = ro.shape().to_vec();
        out.extend(ro.as_array().iter().copied());
        return Ok(shape);
    }
    // Anything else: numpy's own reading of it, then a check of what kind of values it holds
    // before converting (numpy would truncate complex numbers, parse numeric strings and turn
    // datetimes and bools into numbers).
    let py = obj.py();
    let np = py.import("numpy")?;
    let converted = np
        .call_method1("asarray", (obj,))
        .map_err(|e| array_type_err(format!("{name} is not an array of numbers: {e}")))?;
    let dtype = converted.getattr("dtype")?;
    let kind: char = dtype.getattr("kind")?.extract()?;
    let what = match kind {
        'f' | 'i' | 'u' => None,
        'b' => Some("booleans"),
        'c' => Some("complex numbers"),
        'U' | 'S' => Some("strings"),
        'M' => Some("datetimes"),
        'm' => Some("timedeltas"),
        'O' => Some("Python objects"),
        _ => Some("non-numeric values"),
    };
    if let Some(what) = what {
        return Err(array_type_err(format!(
            "{name} holds {what} (dtype {}), expected real numbers",
            dtype.str()?
        )));
    }
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", "float64")?;
    let converted = np
        .call_method("asarray", (converted,), Some(&kwargs))
        .map_err(|e| array_type_err(format!("{name} is not an array of numbers: {e}")))?;
    let arr = converted
        .downcast::<PyArrayDyn<f64>>()
        .map_err(|_| array_type_err(format!("{name} is not an array of numbers")))?;
    let ro = arr
        .try_readonly()
        .map_err(|e| shape_err(format!("{name} cannot be read: {e}")))?;
    let shape = ro.shape().to_vec();
    out.extend(ro.as_array().iter().copied());
    Ok(shape)
}

fn arr(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Arr> {
    let mut data = Vec::new();
    let shape = read_array(obj, name, &mut data)?;
    Ok(Arr { data, shape })
}

/// A 1-D array, optionally of a given length.
fn arr1(obj: &Bound<'_, PyAny>, name: &str, len: Option<usize>) -> PyResult<Vec<f64>> {
    let a = arr(obj, name)?;
    if a.shape.len() != 1 {
        return Err(shape_err(format!(
            "{name} has shape {}, expected a 1-D array",
            fmt_shape(&a.shape)
        )));
    }
    if let Some(n) = len {
        if a.shape[0] != n {
            return Err(shape_err(format!(
                "{name} has length {}, expected {n}",
                a.shape[0]
            )));
        }
    }
    Ok(a.data)
}

/// A 2-D array, optionally with given rows / columns. Returns (data, rows, cols).
fn arr2(
    obj: &Bound<'_, PyAny>,
    name: &str,
    rows: Option<usize>,
    cols: Option<usize>,
) -> PyResult<(Vec<f64>, usize, usize)> {
    let a = arr(obj, name)?;
    let expect = || {
        format!(
            "({}, {})",
            rows.map_or("rows".to_string(), |r| r.to_string()),
            cols.map_or("columns".to_string(), |c| c.to_string())
        )
    };
    if a.shape.len() != 2 {
        return Err(shape_err(format!(
            "{name} has shape {}, expected a 2-D array of shape {}",
            fmt_shape(&a.shape),
            expect()
        )));
    }
    let (r, c) = (a.shape[0], a.shape[1]);
    if rows.is_some_and(|x| x != r) || cols.is_some_and(|x| x != c) {
        return Err(shape_err(format!(
            "{name} has shape {}, expected {}",
            fmt_shape(&a.shape),
            expect()
        )));
    }
    Ok((a.data, r, c))
}

/// A float or a sequence of `n` floats.
fn per_channel(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    if is_scalar(obj)? {
        return Ok(vec![float_arg(obj, name)?; n]);
    }
    if obj.is_instance_of::<PyString>() {
        return Err(setting_type_err(format!(
            "{name} is a str, expected a float or a sequence of {n} floats"
        )));
    }
    arr1(obj, name, Some(n))
}

/// A list of 1-D arrays (one per structure).
fn thetas_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vec<f64>>> {
    let mut out = Vec::new();
    let iter = obj
        .try_iter()
        .map_err(|_| array_type_err(format!("{name} must be a list of 1-D arrays")))?;
    for (i, item) in iter.enumerate() {
        out.push(arr1(&item?, &format!("{name}[{i}]"), None)?);
    }
    Ok(out)
}

/// (y, u, e, rows), row-major copies.
type Histories = (Vec<f64>, Vec<f64>, Vec<f64>, usize);

/// Histories with the same number of rows. Returns (y, u, e, rows).
fn histories(
    y: &Bound<'_, PyAny>,
    u: &Bound<'_, PyAny>,
    e: &Bound<'_, PyAny>,
    no: usize,
    ni: usize,
) -> PyResult<Histories> {
    let (yv, rows, _) = arr2(y, "y_hist", None, Some(no))?;
    let (uv, ur, _) = arr2(u, "u_hist", None, Some(ni))?;
    let (ev, er, _) = arr2(e, "e_hist", None, Some(no))?;
    if ur != rows {
        return Err(shape_err(format!(
            "u_hist has {ur} rows, expected {rows} (as many as y_hist)"
        )));
    }
    if er != rows {
        return Err(shape_err(format!(
            "e_hist has {er} rows, expected {rows} (as many as y_hist)"
        )));
    }
    Ok((yv, uv, ev, rows))
}

fn blocks_arg(blocks: Option<&Bound<'_, PyAny>>, moves: usize) -> PyResult<Vec<usize>> {
    let b = match blocks {
        Some(b) if !b.is_none() => b,
        _ => {
            // checked before the allocation: `moves = 10**12` must not abort the interpreter
            crate::limits::check("moves (Nc)", moves, crate::limits::MAX_MOVES, "MAX_MOVES")
                .py()?;
            return Ok(vec![1; moves]);
        }
    };
    if b.is_instance_of::<PyString>() || is_scalar(b)? {
        return Err(setting_type_err(format!(
            "blocks is {} of type {}, expected a sequence of integers",
            b.repr().map(|r| r.to_string()).unwrap_or_default(),
            type_name(b)
        )));
    }
    let iter = b.try_iter().map_err(|_| {
        setting_type_err(format!(
            "blocks is of type {}, expected a sequence of integers",
            type_name(b)
        ))
    })?;
    iter.enumerate()
        .map(|(i, item)| {
            let name = format!("blocks[{i}]");
            let v = int_arg(&item?, &name)?;
            if v >= 1 {
                usize::try_from(v).map_err(|_| setting_err(format!("{name} is {v}, too large")))
            } else {
                Err(setting_err(format!(
                    "{name} is {v}, expected block lengths >= 1"
                )))
            }
        })
        .collect()
}

/// Work units (multiply-adds, roughly) above which a call releases the GIL: about 50 us on the
/// machines this was measured on; below it, releasing and re-taking the GIL costs more than the
/// other threads gain.
const GIL_WORK: usize = 20_000;

/// Run `f` without the GIL when `release` (long computations), with it otherwise.
fn release_if<T: Send>(py: Python<'_>, release: bool, f: impl FnOnce() -> T + Send) -> T {
    if release {
        py.allow_threads(f)
    } else {
        f()
    }
}

/// `NonFiniteError` when a computation on finite inputs overflowed to inf or NaN.
fn finite_out(what: &str, values: &[f64]) -> PyResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(err(
            Kind::NonFinite,
            format!(
                "{what}: finite inputs gave a non-finite result ({}) at flat index {i} \
                 (the values overflow float64)",
                values[i]
            ),
        )),
    }
}

fn nonneg(value: i64, name: &str) -> PyResult<usize> {
    usize::try_from(value).map_err(|_| setting_err(format!("{name} is {value}, expected >= 0")))
}

// ---------------------------------------------------------------- arrays out

fn out1<'py>(py: Python<'py>, data: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, data)
}

fn out2<'py>(
    py: Python<'py>,
    data: &[f64],
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = PyArray1::from_slice(py, data);
    a.reshape([rows, cols])
}

fn out3<'py>(
    py: Python<'py>,
    data: &[f64],
    d0: usize,
    d1: usize,
    d2: usize,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let a = PyArray1::from_slice(py, data);
    a.reshape([d0, d1, d2])
}

// ---------------------------------------------------------------- NarmaxStructure

/// One output's polynomial NARMAX structure.
#[pyclass(name = "NarmaxStructure", module = "tlfm_rs._core", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PyStructure {
    inner: Structure,
}

#[pymethods]
impl PyStructure {
    #[new]
    #[pyo3(signature = (terms, *, output, n_outputs = None, n_inputs = None, target = None))]
    fn new(
        terms: &Bound<'_, PyAny>,
        output: &Bound<'_, PyAny>,
        n_outputs: Option<&Bound<'_, PyAny>>,
        n_inputs: Option<&Bound<'_, PyAny>>,
        target: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let terms = str_list_arg(terms, "terms")?;
            let target = match target {
                Some(t) if !t.is_none() => Target::parse(&str_arg(t, "target")?).py()?,
                _ => Target::Increment,
            };
            let inner = Structure::from_names(
                &terms,
                count_arg(output, "output")?,
                count_or(n_outputs, "n_outputs", 2)?,
                count_or(n_inputs, "n_inputs", 2)?,
                target,
            )
            .py()?;
            Ok(PyStructure { inner })
        })
    }

    /// The paper's eq. (25) structure (level target).
    #[staticmethod]
    #[pyo3(signature = (output, *, ny = None, nu = None, ne = None, n_outputs = None, n_inputs = None))]
    fn paper(
        output: &Bound<'_, PyAny>,
        ny: Option<&Bound<'_, PyAny>>,
        nu: Option<&Bound<'_, PyAny>>,
        ne: Option<&Bound<'_, PyAny>>,
        n_outputs: Option<&Bound<'_, PyAny>>,
        n_inputs: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let inner = Structure::paper(
                count_arg(output, "output")?,
                count_or(ny, "ny", 2)?,
                count_or(nu, "nu", 2)?,
                count_or(ne, "ne", 1)?,
                count_or(n_outputs, "n_outputs", 2)?,
                count_or(n_inputs, "n_inputs", 2)?,
            )
            .py()?;
            Ok(PyStructure { inner })
        })
    }

    /// The increment form (target y(t) - y(t-1)).
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (output, *, ny = None, nu = None, ne = None, nonlinear = None, cross = None, n_outputs = None, n_inputs = None))]
    fn increment(
        output: &Bound<'_, PyAny>,
        ny: Option<&Bound<'_, PyAny>>,
        nu: Option<&Bound<'_, PyAny>>,
        ne: Option<&Bound<'_, PyAny>>,
        nonlinear: Option<&Bound<'_, PyAny>>,
        cross: Option<&Bound<'_, PyAny>>,
        n_outputs: Option<&Bound<'_, PyAny>>,
        n_inputs: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let inner = Structure::increment(
                count_arg(output, "output")?,
                count_or(ny, "ny", 2)?,
                count_or(nu, "nu", 2)?,
                count_or(ne, "ne", 0)?,
                bool_or(nonlinear, "nonlinear", false)?,
                bool_or(cross, "cross", true)?,
                count_or(n_outputs, "n_outputs", 2)?,
                count_or(n_inputs, "n_inputs", 2)?,
            )
            .py()?;
            Ok(PyStructure { inner })
        })
    }

    #[getter]
    fn term_names(&self) -> Vec<String> {
        self.inner.term_names()
    }
    #[getter]
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    #[getter]
    fn max_lag(&self) -> usize {
        self.inner.max_lag()
    }
    #[getter]
    fn output(&self) -> usize {
        self.inner.output()
    }
    #[getter]
    fn target(&self) -> &'static str {
        self.inner.target().name()
    }
    #[getter]
    fn n_outputs(&self) -> usize {
        self.inner.n_outputs()
    }
    #[getter]
    fn n_inputs(&self) -> usize {
        self.inner.n_inputs()
    }

    /// phi(t) from histories ending at t-1 (rows = time, oldest first).
    fn regressor<'py>(
        &self,
        py: Python<'py>,
        y_hist: &Bound<'py, PyAny>,
        u_hist: &Bound<'py, PyAny>,
        e_hist: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        guard(|| {
            let s = &self.inner;
            let (y, u, e, rows) = histories(y_hist, u_hist, e_hist, s.n_outputs(), s.n_inputs())?;
            let mut phi = vec![0.0; s.n_params()];
            s.regressor(&y, &u, &e, rows, &mut phi).py()?;
            finite_out("regressor", &phi)?;
            Ok(out1(py, &phi))
        })
    }

    /// Regression rows for every t in start..N (default start = max_lag): (phi, target).
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (y, u, e = None, *, start = None))]
    fn regressor_matrix<'py>(
        &self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
        e: Option<&Bound<'py, PyAny>>,
        start: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        guard(|| {
            let s = &self.inner;
            let (yv, n, _) = arr2(y, "y", None, Some(s.n_outputs()))?;
            let (uv, _, _) = arr2(u, "u", Some(n), Some(s.n_inputs()))?;
            let ev = match e {
                Some(e) if !e.is_none() => arr2(e, "e", Some(n), Some(s.n_outputs()))?.0,
                _ => vec![0.0; n * s.n_outputs()],
            };
            let start = count_or(start, "start", s.max_lag())?;
            // O(rows x terms): without the GIL, so other Python threads keep running
            let (phi, target) = py
                .allow_threads(|| s.regressor_matrix(&yv, &uv, &ev, n, start))
                .py()?;
            finite_out("regressor_matrix (phi)", &phi)?;
            finite_out("regressor_matrix (target)", &target)?;
            let rows = target.len();
            Ok((out2(py, &phi, rows, s.n_params())?, out1(py, &target)))
        })
    }

    fn __repr__(&self) -> String {
        self.inner.to_string()
    }

    fn __getnewargs_ex__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyTuple>, Bound<'py, PyDict>)> {
        let args = PyTuple::new(py, [PyList::new(py, self.inner.term_names())?])?;
        let kw = PyDict::new(py);
        kw.set_item("output", self.inner.output())?;
        kw.set_item("n_outputs", self.inner.n_outputs())?;
        kw.set_item("n_inputs", self.inner.n_inputs())?;
        kw.set_item("target", self.inner.target().name())?;
        Ok((args, kw))
    }
}

// ---------------------------------------------------------------- NarmaxSystem

fn structures_arg(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Structure>> {
    let iter = obj
        .try_iter()
        .map_err(|_| setting_type_err("structures must be a list of NarmaxStructure".into()))?;
    let mut out = Vec::new();
    for (i, item) in iter.enumerate() {
        let item = item?;
        let s = item.downcast::<PyStructure>().map_err(|_| {
            setting_type_err(format!(
                "structures[{i}] is of type {}, expected a NarmaxStructure",
                type_name(&item)
            ))
        })?;
        out.push(s.get().inner.clone());
    }
    Ok(out)
}

/// One structure per output; predictions and the move Jacobian.
#[pyclass(name = "NarmaxSystem", module = "tlfm_rs._core", frozen)]
pub struct PySystem {
    inner: System,
}

#[pymethods]
impl PySystem {
    #[new]
    fn new(structures: &Bound<'_, PyAny>) -> PyResult<Self> {
        guard(|| {
            let inner = System::new(structures_arg(structures)?).py()?;
            Ok(PySystem { inner })
        })
    }

    #[getter]
    fn structures(&self) -> Vec<PyStructure> {
        self.inner
            .structures()
            .iter()
            .map(|s| PyStructure { inner: s.clone() })
            .collect()
    }
    #[getter]
    fn n_outputs(&self) -> usize {
        self.inner.n_outputs()
    }
    #[getter]
    fn n_inputs(&self) -> usize {
        self.inner.n_inputs()
    }
    #[getter]
    fn max_lag(&self) -> usize {
        self.inner.max_lag()
    }
    #[getter]
    fn n_params(&self) -> Vec<usize> {
        self.inner.n_params()
    }

    /// Np-step predictions (Np, n_outputs) for future inputs u_future (Np, n_inputs).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        thetas: &Bound<'py, PyAny>,
        y_hist: &Bound<'py, PyAny>,
        u_hist: &Bound<'py, PyAny>,
        e_hist: &Bound<'py, PyAny>,
        u_future: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        guard(|| {
            let sys = &self.inner;
            let th = thetas_arg(thetas, "thetas")?;
            let (y, u, e, rows) =
                histories(y_hist, u_hist, e_hist, sys.n_outputs(), sys.n_inputs())?;
            let (uf, np, _) = arr2(u_future, "u_future", None, Some(sys.n_inputs()))?;
            let work = np.saturating_mul(sys.n_params().iter().sum::<usize>());
            let yhat = release_if(py, work > GIL_WORK, || {
                sys.predict(&th, &y, &u, &e, rows, &uf, np)
            })
            .py()?;
            finite_out("predict", &yhat)?;
            out2(py, &yhat, np, sys.n_outputs())
        })
    }

    /// Predictions (Np, n_outputs) and Jacobian (Np, n_outputs, n_inputs*Nc) for moves du
    /// (n_inputs, Nc).
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    #[pyo3(signature = (thetas, y_hist, u_hist, e_hist, du, *, horizon, blocks = None))]
    fn predict_moves<'py>(
        &self,
        py: Python<'py>,
        thetas: &Bound<'py, PyAny>,
        y_hist: &Bound<'py, PyAny>,
        u_hist: &Bound<'py, PyAny>,
        e_hist: &Bound<'py, PyAny>,
        du: &Bound<'py, PyAny>,
        horizon: &Bound<'py, PyAny>,
        blocks: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>)> {
        guard(|| {
            let sys = &self.inner;
            let th = thetas_arg(thetas, "thetas")?;
            let (y, u, e, rows) =
                histories(y_hist, u_hist, e_hist, sys.n_outputs(), sys.n_inputs())?;
            let (duv, _, nc) = arr2(du, "du", Some(sys.n_inputs()), None)?;
            let blocks = blocks_arg(blocks, nc)?;
            if blocks.len() != nc {
                return Err(shape_err(format!(
                    "blocks has {} entries, expected {nc} (columns of du)",
                    blocks.len()
                )));
            }
            let np = count_arg(horizon, "horizon")?;
            let work = np
                .saturating_mul(sys.n_params().iter().sum::<usize>())
                .saturating_mul(nc.max(1));
            let (yhat, jac) = release_if(py, work > GIL_WORK, || {
                sys.predict_moves(&th, &y, &u, &e, rows, &duv, np, &blocks)
            })
            .py()?;
            finite_out("predict_moves (predictions)", &yhat)?;
            finite_out("predict_moves (Jacobian)", &jac)?;
            let no = sys.n_outputs();
            Ok((
                out2(py, &yhat, np, no)?,
                out3(py, &jac, np, no, sys.n_inputs() * nc)?,
            ))
        })
    }

    /// Offline regression rows of every structure for t in max_lag..N: [(phi, target), ...].
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (y, u, e = None))]
    fn regressor_matrix<'py>(
        &self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
        e: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Vec<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)>> {
        guard(|| {
            let sys = &self.inner;
            let (no, ni) = (sys.n_outputs(), sys.n_inputs());
            let (yv, n, _) = arr2(y, "y", None, Some(no))?;
            let (uv, _, _) = arr2(u, "u", Some(n), Some(ni))?;
            let ev = match e {
                Some(e) if !e.is_none() => arr2(e, "e", Some(n), Some(no))?.0,
                _ => vec![0.0; n * no],
            };
            // O(rows x terms): without the GIL, so other Python threads keep running
            let blocks = py
                .allow_threads(|| sys.regressor_matrices(&yv, &uv, &ev, n))
                .py()?;
            blocks
                .into_iter()
                .zip(sys.structures())
                .enumerate()
                .map(|(i, ((phi, target), s))| {
                    finite_out(&format!("regressor_matrix of structure {i} (phi)"), &phi)?;
                    finite_out(
                        &format!("regressor_matrix of structure {i} (target)"),
                        &target,
                    )?;
                    let rows = target.len();
                    Ok((out2(py, &phi, rows, s.n_params())?, out1(py, &target)))
                })
                .collect()
        })
    }

    fn __repr__(&self) -> String {
        format!(
            "NarmaxSystem(n_outputs={}, n_inputs={}, n_params={:?}, max_lag={})",
            self.inner.n_outputs(),
            self.inner.n_inputs(),
            self.inner.n_params(),
            self.inner.max_lag()
        )
    }
}

// ---------------------------------------------------------------- Rls

/// p0: a float (P0 = p0 I) or an (n, n) array.
fn p0_arg(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<InitialCovariance> {
    if is_scalar(obj)? {
        return Ok(InitialCovariance::Scalar(float_arg(obj, name)?));
    }
    if obj.is_instance_of::<PyString>() {
        return Err(setting_type_err(format!(
            "{name} is a str, expected a float or an ({n}, {n}) array"
        )));
    }
    let (m, _, _) = arr2(obj, name, Some(n), Some(n))?;
    Ok(InitialCovariance::Matrix(m))
}

/// The mutable part of an `Rls` object.
struct RlsCell {
    rls: Rls,
    /// Reused buffer for `phi`.
    phi: Vec<f64>,
}

/// Recursive least squares with forgetting and a trace bound.
#[pyclass(name = "Rls", module = "tlfm_rs._core", frozen)]
pub struct PyRls {
    cell: Mutex<RlsCell>,
}

impl PyRls {
    fn lock(&self, py: Python<'_>) -> PyResult<MutexGuard<'_, RlsCell>> {
        lock(py, &self.cell, "Rls")
    }
}

#[pymethods]
impl PyRls {
    #[new]
    #[pyo3(signature = (n_params, *, forgetting = None, p0 = None, trace_max = None, theta0 = None))]
    fn new(
        py: Python<'_>,
        n_params: &Bound<'_, PyAny>,
        forgetting: Option<&Bound<'_, PyAny>>,
        p0: Option<&Bound<'_, PyAny>>,
        trace_max: Option<&Bound<'_, PyAny>>,
        theta0: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let n = count_arg(n_params, "n_params")?;
            let forgetting = float_or(forgetting, "forgetting", 0.998)?;
            let p0 = match p0 {
                Some(p) if !p.is_none() => p0_arg(p, "p0", n)?,
                _ => InitialCovariance::Scalar(100.0),
            };
            let trace_max = match trace_max {
                Some(t) if !t.is_none() => Some(float_arg(t, "trace_max")?),
                _ => None,
            };
            let theta0 = match theta0 {
                Some(t) if !t.is_none() => Some(arr1(t, "theta0", Some(n))?),
                _ => None,
            };
            // a full p0 is checked by a Cholesky factorisation: O(n^3)
            let work = n.saturating_mul(n).saturating_mul(n);
            let rls = release_if(py, work > GIL_WORK, || {
                Rls::new(n, forgetting, p0, trace_max, theta0)
            })
            .py()?;
            Ok(PyRls {
                cell: Mutex::new(RlsCell {
                    rls,
                    phi: Vec::new(),
                }),
            })
        })
    }

    /// One update; returns the a-priori error y - phi^T theta.
    fn update(
        &self,
        py: Python<'_>,
        phi: &Bound<'_, PyAny>,
        y: &Bound<'_, PyAny>,
    ) -> PyResult<f64> {
        guard(|| {
            let y = float_arg(y, "y")?;
            let mut guard = self.lock(py)?;
            let cell = &mut *guard;
            let shape = read_array(phi, "phi", &mut cell.phi)?;
            if shape.len() != 1 {
                return Err(shape_err(format!(
                    "phi has shape {}, expected a 1-D array",
                    fmt_shape(&shape)
                )));
            }
            let n = cell.rls.n_params();
            let (rls, phi) = (&mut cell.rls, &cell.phi);
            release_if(py, n.saturating_mul(n) > GIL_WORK, || rls.update(phi, y)).py()
        })
    }

    /// phi^T theta.
    fn predict(&self, py: Python<'_>, phi: &Bound<'_, PyAny>) -> PyResult<f64> {
        guard(|| {
            let phi = arr1(phi, "phi", None)?;
            let v = self.lock(py)?.rls.predict(&phi).py()?;
            finite_out("predict", &[v])?;
            Ok(v)
        })
    }

    #[getter]
    fn theta<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(out1(py, self.lock(py)?.rls.theta()))
    }
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let cell = self.lock(py)?;
        let n = cell.rls.n_params();
        out2(py, cell.rls.covariance(), n, n)
    }
    #[getter]
    fn forgetting(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.lock(py)?.rls.forgetting())
    }
    #[getter]
    fn trace_max(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.lock(py)?.rls.trace_max())
    }
    #[getter]
    fn n_params(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.lock(py)?.rls.n_params())
    }
    #[getter]
    fn n_updates(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.lock(py)?.rls.n_updates())
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let cell = self.lock(py)?;
        let r = &cell.rls;
        Ok(format!(
            "Rls(n_params={}, forgetting={}, trace_max={}, n_updates={})",
            r.n_params(),
            r.forgetting(),
            r.trace_max(),
            r.n_updates()
        ))
    }
}

/// Solve (Phi^T Phi + ridge I) theta = Phi^T y (min-norm least squares by SVD when ridge == 0).
#[pyfunction(name = "batch_least_squares")]
#[pyo3(signature = (phi, y, *, ridge = None))]
fn py_batch_least_squares<'py>(
    py: Python<'py>,
    phi: &Bound<'py, PyAny>,
    y: &Bound<'py, PyAny>,
    ridge: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    guard(|| {
        let ridge = float_or(ridge, "ridge", 0.0)?;
        let (p, rows, n) = arr2(phi, "phi", None, None)?;
        let yv = arr1(y, "y", Some(rows))?;
        let th = py
            .allow_threads(|| batch_least_squares(&p, rows, n, &yv, ridge))
            .py()?;
        finite_out("batch_least_squares", &th)?;
        Ok(out1(py, &th))
    })
}

// ---------------------------------------------------------------- Nampc

/// Read the NAMPC keyword settings (per-channel values: a float or a sequence).
#[allow(clippy::too_many_arguments)]
fn nampc_settings(
    no: usize,
    ni: usize,
    horizon: Option<&Bound<'_, PyAny>>,
    moves: Option<&Bound<'_, PyAny>>,
    blocks: Option<&Bound<'_, PyAny>>,
    q: Option<&Bound<'_, PyAny>>,
    r_u: Option<&Bound<'_, PyAny>>,
    r_du: Option<&Bound<'_, PyAny>>,
    u_min: Option<&Bound<'_, PyAny>>,
    u_max: Option<&Bound<'_, PyAny>>,
    du_max: Option<&Bound<'_, PyAny>>,
    gn_iterations: Option<&Bound<'_, PyAny>>,
) -> PyResult<NampcSettings> {
    let mut s = NampcSettings::defaults(no, ni);
    s.horizon = count_or(horizon, "horizon", s.horizon)?;
    let moves = count_or(moves, "moves", s.moves())?;
    s.blocks = blocks_arg(blocks, moves)?;
    if s.blocks.len() != moves {
        return Err(setting_err(format!(
            "blocks has {} entries, expected moves = {moves}",
            s.blocks.len()
        )));
    }
    let pick = |o: Option<&Bound<'_, PyAny>>, name: &str, n: usize, dflt: &Vec<f64>| match o {
        Some(v) if !v.is_none() => per_channel(v, name, n),
        _ => Ok(dflt.clone()),
    };
    s.q = pick(q, "q", no, &s.q)?;
    s.r_u = pick(r_u, "r_u", ni, &s.r_u)?;
    s.r_du = pick(r_du, "r_du", ni, &s.r_du)?;
    s.u_min = pick(u_min, "u_min", ni, &s.u_min)?;
    s.u_max = pick(u_max, "u_max", ni, &s.u_max)?;
    s.du_max = pick(du_max, "du_max", ni, &s.du_max)?;
    s.gn_iterations = count_or(gn_iterations, "gn_iterations", s.gn_iterations)?;
    s.validate(no, ni).py()?;
    Ok(s)
}

/// Result of one NAMPC step.
#[pyclass(name = "NampcSolution", module = "tlfm_rs._core", frozen)]
pub struct PySolution {
    inner: Solution,
    n_inputs: usize,
    n_outputs: usize,
}

#[pymethods]
impl PySolution {
    /// Moves (n_inputs, Nc).
    #[getter]
    fn du<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let nc = self.inner.du.len() / self.n_inputs.max(1);
        out2(py, &self.inner.du, self.n_inputs, nc)
    }
    /// u(k), the input of the first move (n_inputs,).
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, &self.inner.u)
    }
    /// Predictions at the final moves (Np, n_outputs).
    #[getter]
    fn predicted<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let np = self.inner.predicted.len() / self.n_outputs.max(1);
        out2(py, &self.inner.predicted, np, self.n_outputs)
    }
    #[getter]
    fn cost(&self) -> f64 {
        self.inner.cost
    }
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.name()
    }
    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations
    }
    fn __repr__(&self) -> String {
        format!(
            "NampcSolution(status={:?}, u={:?}, cost={}, iterations={})",
            self.inner.status.name(),
            self.inner.u,
            self.inner.cost,
            self.inner.iterations
        )
    }
}

fn solution_obj(py: Python<'_>, sol: &Solution, ni: usize, no: usize) -> PyResult<Py<PySolution>> {
    Py::new(
        py,
        PySolution {
            inner: sol.clone(),
            n_inputs: ni,
            n_outputs: no,
        },
    )
}

/// The mutable part of a `Nampc` object: its workspace and the last solution.
struct NampcCell {
    nampc: Nampc,
    solution: Solution,
}

/// The NAMPC step on a NarmaxSystem.
#[pyclass(name = "Nampc", module = "tlfm_rs._core", frozen)]
pub struct PyNampc {
    /// Copies of the (immutable) system and settings: read without the lock.
    system: System,
    settings: NampcSettings,
    cell: Mutex<NampcCell>,
}

#[pymethods]
impl PyNampc {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (system, *, horizon = None, moves = None, blocks = None, q = None, r_u = None, r_du = None, u_min = None, u_max = None, du_max = None, gn_iterations = None))]
    fn new(
        system: &Bound<'_, PyAny>,
        horizon: Option<&Bound<'_, PyAny>>,
        moves: Option<&Bound<'_, PyAny>>,
        blocks: Option<&Bound<'_, PyAny>>,
        q: Option<&Bound<'_, PyAny>>,
        r_u: Option<&Bound<'_, PyAny>>,
        r_du: Option<&Bound<'_, PyAny>>,
        u_min: Option<&Bound<'_, PyAny>>,
        u_max: Option<&Bound<'_, PyAny>>,
        du_max: Option<&Bound<'_, PyAny>>,
        gn_iterations: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let system = system.downcast::<PySystem>().map_err(|_| {
                setting_type_err(format!(
                    "system is of type {}, expected a NarmaxSystem",
                    type_name(system)
                ))
            })?;
            let sys = system.get().inner.clone();
            let settings = nampc_settings(
                sys.n_outputs(),
                sys.n_inputs(),
                horizon,
                moves,
                blocks,
                q,
                r_u,
                r_du,
                u_min,
                u_max,
                du_max,
                gn_iterations,
            )?;
            let nampc = Nampc::new(sys.clone(), settings.clone()).py()?;
            let solution = nampc.new_solution();
            Ok(PyNampc {
                system: sys,
                settings,
                cell: Mutex::new(NampcCell { nampc, solution }),
            })
        })
    }

    /// One NAMPC step: y_hist, e_hist end at k, u_hist at k-1; reference (Np, n_outputs).
    fn solve(
        &self,
        py: Python<'_>,
        thetas: &Bound<'_, PyAny>,
        y_hist: &Bound<'_, PyAny>,
        u_hist: &Bound<'_, PyAny>,
        e_hist: &Bound<'_, PyAny>,
        reference: &Bound<'_, PyAny>,
    ) -> PyResult<Py<PySolution>> {
        guard(|| {
            let (no, ni) = (self.system.n_outputs(), self.system.n_inputs());
            let np = self.settings.horizon;
            let th = thetas_arg(thetas, "thetas")?;
            let (y, u, e, rows) = histories(y_hist, u_hist, e_hist, no, ni)?;
            let (r, _, _) = arr2(reference, "reference", Some(np), Some(no))?;
            let mut guard = lock(py, &self.cell, "Nampc")?;
            let cell = &mut *guard;
            let (nampc, solution) = (&mut cell.nampc, &mut cell.solution);
            py.allow_threads(|| nampc.solve(&th, &y, &u, &e, rows, &r, solution))
                .py()?;
            solution_obj(py, &cell.solution, ni, no)
        })
    }

    #[getter]
    fn system(&self) -> PySystem {
        PySystem {
            inner: self.system.clone(),
        }
    }
    #[getter]
    fn horizon(&self) -> usize {
        self.settings.horizon
    }
    #[getter]
    fn moves(&self) -> usize {
        self.settings.moves()
    }
    #[getter]
    fn blocks(&self) -> Vec<usize> {
        self.settings.blocks.clone()
    }
    #[getter]
    fn q(&self) -> Vec<f64> {
        self.settings.q.clone()
    }
    #[getter]
    fn r_u(&self) -> Vec<f64> {
        self.settings.r_u.clone()
    }
    #[getter]
    fn r_du(&self) -> Vec<f64> {
        self.settings.r_du.clone()
    }
    #[getter]
    fn u_min(&self) -> Vec<f64> {
        self.settings.u_min.clone()
    }
    #[getter]
    fn u_max(&self) -> Vec<f64> {
        self.settings.u_max.clone()
    }
    #[getter]
    fn du_max(&self) -> Vec<f64> {
        self.settings.du_max.clone()
    }
    #[getter]
    fn gn_iterations(&self) -> usize {
        self.settings.gn_iterations
    }
    fn __repr__(&self) -> String {
        let s = &self.settings;
        format!(
            "Nampc(horizon={}, moves={}, blocks={:?}, q={:?}, r_u={:?}, r_du={:?}, gn_iterations={})",
            s.horizon,
            s.moves(),
            s.blocks,
            s.q,
            s.r_u,
            s.r_du,
            s.gn_iterations
        )
    }
}

// ---------------------------------------------------------------- NampcController

/// p0: a float, or a list with one float or (n, n) array per model.
fn p0_list(obj: Option<&Bound<'_, PyAny>>, sizes: &[usize]) -> PyResult<Vec<InitialCovariance>> {
    let obj = match obj {
        Some(o) if !o.is_none() => o,
        _ => return Ok(vec![InitialCovariance::Scalar(100.0); sizes.len()]),
    };
    if is_scalar(obj)? {
        return Ok(vec![
            InitialCovariance::Scalar(float_arg(obj, "p0")?);
            sizes.len()
        ]);
    }
    if obj.is_instance_of::<PyString>() {
        return Err(setting_type_err(
            "p0 is a str, expected a float or a list (one entry per model)".into(),
        ));
    }
    let items: Vec<Bound<'_, PyAny>> = obj
        .try_iter()
        .map_err(|_| {
            setting_type_err(format!(
                "p0 is of type {}, expected a float or a list (one entry per model)",
                type_name(obj)
            ))
        })?
        .collect::<PyResult<_>>()?;
    if items.len() != sizes.len() {
        return Err(shape_err(format!(
            "p0 has {} entries, expected {} (one per model)",
            items.len(),
            sizes.len()
        )));
    }
    items
        .iter()
        .zip(sizes)
        .enumerate()
        .map(|(i, (it, &n))| p0_arg(it, &format!("p0[{i}]"), n))
        .collect()
}

fn trace_max_list(obj: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Vec<Option<f64>>> {
    let obj = match obj {
        Some(o) if !o.is_none() => o,
        _ => return Ok(vec![None; n]),
    };
    if is_scalar(obj)? {
        return Ok(vec![Some(float_arg(obj, "trace_max")?); n]);
    }
    let bad = || {
        setting_type_err(format!(
            "trace_max is of type {}, expected None, a float or a list of floats/None",
            type_name(obj)
        ))
    };
    if obj.is_instance_of::<PyString>() {
        return Err(bad());
    }
    let v: Vec<Option<f64>> = obj
        .try_iter()
        .map_err(|_| bad())?
        .enumerate()
        .map(|(i, item)| {
            let item = item?;
            if item.is_none() {
                Ok(None)
            } else {
                float_arg(&item, &format!("trace_max[{i}]")).map(Some)
            }
        })
        .collect::<PyResult<_>>()?;
    if v.len() != n {
        return Err(shape_err(format!(
            "trace_max has {} entries, expected {n} (one per model)",
            v.len()
        )));
    }
    Ok(v)
}

/// The mutable part of a `NampcController` object.
struct ControllerCell {
    ctrl: Controller,
    /// Reused buffers for the measurement and the reference of a tick.
    y: Vec<f64>,
    reference: Vec<f64>,
}

/// The streaming NAMPC controller (RLS + NAMPC, decimated, input held in between).
#[pyclass(name = "NampcController", module = "tlfm_rs._core", frozen)]
pub struct PyController {
    /// (n_outputs, n_inputs, horizon, moves, decimation): fixed at construction.
    dims: (usize, usize, usize, usize, usize),
    /// Work units of one control step (see [`GIL_WORK`]).
    step_work: usize,
    cell: Mutex<ControllerCell>,
}

impl PyController {
    fn lock(&self, py: Python<'_>) -> PyResult<MutexGuard<'_, ControllerCell>> {
        lock(py, &self.cell, "NampcController")
    }

    fn wrap(ctrl: Controller) -> Self {
        let s = ctrl.settings();
        let sys = ctrl.system();
        let (no, ni) = (sys.n_outputs(), sys.n_inputs());
        let nc = s.nampc.moves();
        let params: usize = sys.n_params().iter().sum();
        let step_work = s
            .nampc
            .horizon
            .saturating_mul(no)
            .saturating_mul(params.saturating_add(ni.saturating_mul(nc)))
            .saturating_mul(s.nampc.gn_iterations);
        PyController {
            dims: (no, ni, s.nampc.horizon, nc, s.decimation),
            step_work,
            cell: Mutex::new(ControllerCell {
                y: Vec::with_capacity(no),
                reference: Vec::new(),
                ctrl,
            }),
        }
    }
}

#[pymethods]
impl PyController {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (structures, thetas, *, horizon = None, moves = None, blocks = None, q = None, r_u = None, r_du = None, u_min = None, u_max = None, du_max = None, gn_iterations = None, decimation = None, forgetting = None, p0 = None, trace_max = None, adapt = None))]
    fn new(
        structures: &Bound<'_, PyAny>,
        thetas: &Bound<'_, PyAny>,
        horizon: Option<&Bound<'_, PyAny>>,
        moves: Option<&Bound<'_, PyAny>>,
        blocks: Option<&Bound<'_, PyAny>>,
        q: Option<&Bound<'_, PyAny>>,
        r_u: Option<&Bound<'_, PyAny>>,
        r_du: Option<&Bound<'_, PyAny>>,
        u_min: Option<&Bound<'_, PyAny>>,
        u_max: Option<&Bound<'_, PyAny>>,
        du_max: Option<&Bound<'_, PyAny>>,
        gn_iterations: Option<&Bound<'_, PyAny>>,
        decimation: Option<&Bound<'_, PyAny>>,
        forgetting: Option<&Bound<'_, PyAny>>,
        p0: Option<&Bound<'_, PyAny>>,
        trace_max: Option<&Bound<'_, PyAny>>,
        adapt: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let structs = structures_arg(structures)?;
            let first = structs
                .first()
                .ok_or_else(|| setting_err("structures is empty".into()))?;
            let (no, ni) = (first.n_outputs(), first.n_inputs());
            let sizes: Vec<usize> = structs.iter().map(Structure::n_params).collect();
            let th = thetas_arg(thetas, "thetas")?;
            let nampc = nampc_settings(
                no,
                ni,
                horizon,
                moves,
                blocks,
                q,
                r_u,
                r_du,
                u_min,
                u_max,
                du_max,
                gn_iterations,
            )?;
            let settings = ControllerSettings {
                nampc,
                decimation: count_or(decimation, "decimation", 10)?,
                forgetting: float_or(forgetting, "forgetting", 0.998)?,
                p0: p0_list(p0, &sizes)?,
                trace_max: trace_max_list(trace_max, sizes.len())?,
                adapt: bool_or(adapt, "adapt", true)?,
            };
            let ctrl = Controller::new(structs, &th, settings).py()?;
            Ok(PyController::wrap(ctrl))
        })
    }

    /// Fill the history with y0 / u0 (default 0), zero errors; counter = 0; hold u0.
    #[pyo3(signature = (y0, u0 = None))]
    fn reset(
        &self,
        py: Python<'_>,
        y0: &Bound<'_, PyAny>,
        u0: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        guard(|| {
            let (no, ni, ..) = self.dims;
            let y0 = arr1(y0, "y0", Some(no))?;
            let u0 = match u0 {
                Some(u) if !u.is_none() => Some(arr1(u, "u0", Some(ni))?),
                _ => None,
            };
            self.lock(py)?.ctrl.reset(&y0, u0.as_deref()).py()
        })
    }

    /// One 1 ms tick: y (n_outputs,), reference (Np, n_outputs). Returns the held input.
    fn tick<'py>(
        &self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        guard(|| {
            let (no, _, np, _, decimation) = self.dims;
            let mut guard = self.lock(py)?;
            let cell = &mut *guard;
            let shape = read_array(y, "y", &mut cell.y)?;
            if shape.len() != 1 || shape[0] != no {
                return Err(shape_err(format!(
                    "y has shape {}, expected ({no},)",
                    fmt_shape(&shape)
                )));
            }
            let shape = read_array(reference, "reference", &mut cell.reference)?;
            if shape.len() != 2 || shape[0] != np || shape[1] != no {
                return Err(shape_err(format!(
                    "reference has shape {}, expected ({np}, {no})",
                    fmt_shape(&shape)
                )));
            }
            // a control step with a long horizon runs without the GIL; hold ticks and short
            // steps keep it (releasing it would cost more than the step)
            let control = cell.ctrl.counter() % decimation as u64 == 0;
            let (ctrl, yv, rv) = (&mut cell.ctrl, &cell.y, &cell.reference);
            if control && self.step_work > GIL_WORK {
                py.allow_threads(|| ctrl.tick(yv, rv).map(|_| ())).py()?;
                Ok(out1(py, ctrl.held_input()))
            } else {
                Ok(out1(py, ctrl.tick(yv, rv).py()?))
            }
        })
    }

    /// The a-priori one-step errors (n_outputs,) the next model step would compute for the
    /// measurement y (history ending at the previous model step, current estimates). Changes
    /// no state.
    fn prediction_errors<'py>(
        &self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        guard(|| {
            let no = self.dims.0;
            let mut guard = self.lock(py)?;
            let cell = &mut *guard;
            let shape = read_array(y, "y", &mut cell.y)?;
            if shape.len() != 1 || shape[0] != no {
                return Err(shape_err(format!(
                    "y has shape {}, expected ({no},)",
                    fmt_shape(&shape)
                )));
            }
            let errors = cell.ctrl.prediction_errors(&cell.y).py()?;
            Ok(out1(py, errors))
        })
    }

    /// Replace the parameter estimates; optionally also the covariances.
    #[pyo3(signature = (thetas, *, p0 = None))]
    fn set_thetas(
        &self,
        py: Python<'_>,
        thetas: &Bound<'_, PyAny>,
        p0: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        guard(|| {
            let th = thetas_arg(thetas, "thetas")?;
            let mut cell = self.lock(py)?;
            let sizes = cell.ctrl.system().n_params();
            let p0 = match p0 {
                Some(p) if !p.is_none() => Some(p0_list(Some(p), &sizes)?),
                _ => None,
            };
            cell.ctrl.set_thetas(&th, p0).py()
        })
    }

    #[getter]
    fn thetas<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray1<f64>>>> {
        let cell = self.lock(py)?;
        Ok(cell
            .ctrl
            .rls()
            .iter()
            .map(|r| out1(py, r.theta()))
            .collect())
    }
    #[getter]
    fn covariances<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<f64>>>> {
        let cell = self.lock(py)?;
        cell.ctrl
            .rls()
            .iter()
            .map(|r| out2(py, r.covariance(), r.n_params(), r.n_params()))
            .collect()
    }
    #[getter]
    fn last_solution(&self, py: Python<'_>) -> PyResult<Option<Py<PySolution>>> {
        let (no, ni, ..) = self.dims;
        let cell = self.lock(py)?;
        cell.ctrl
            .last_solution()
            .map(|s| solution_obj(py, s, ni, no))
            .transpose()
    }
    #[getter]
    fn counter(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.lock(py)?.ctrl.counter())
    }
    #[getter]
    fn decimation(&self) -> usize {
        self.dims.4
    }
    #[getter]
    fn horizon(&self) -> usize {
        self.dims.2
    }
    #[getter]
    fn moves(&self) -> usize {
        self.dims.3
    }
    #[getter]
    fn held_input<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(out1(py, self.lock(py)?.ctrl.held_input()))
    }
    #[getter]
    fn adapt(&self, py: Python<'_>) -> PyResult<bool> {
        Ok(self.lock(py)?.ctrl.adapt())
    }
    #[setter]
    fn set_adapt(&self, py: Python<'_>, adapt: &Bound<'_, PyAny>) -> PyResult<()> {
        let adapt = bool_arg(adapt, "adapt")?;
        self.lock(py)?.ctrl.set_adapt(adapt);
        Ok(())
    }
    #[getter]
    fn n_outputs(&self) -> usize {
        self.dims.0
    }
    #[getter]
    fn n_inputs(&self) -> usize {
        self.dims.1
    }
    #[getter]
    fn system(&self, py: Python<'_>) -> PyResult<PySystem> {
        Ok(PySystem {
            inner: self.lock(py)?.ctrl.system().clone(),
        })
    }
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let cell = self.lock(py)?;
        let s = cell.ctrl.settings();
        Ok(format!(
            "NampcController(horizon={}, moves={}, decimation={}, forgetting={}, adapt={}, counter={})",
            s.nampc.horizon,
            s.nampc.moves(),
            s.decimation,
            s.forgetting,
            s.adapt,
            cell.ctrl.counter()
        ))
    }
}

// ---------------------------------------------------------------- module

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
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
