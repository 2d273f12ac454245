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

use crate::controller::state::{status_from_name, ControllerState, OutlierState, RingState};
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

/// One output's polynomial NARMAX model: its terms, the output it predicts and its target.
///
/// A term is a product of factors such as ``y1[k-2]``, ``dy2[k-1]^2``, ``u1[k-1]`` or ``e1[k-1]``
/// (output, output increment, input and a-priori prediction error, 1-based channel numbers, lag
/// >= 1), or the constant ``"1"``. Outputs are in the units of the measured signals (rad for the
/// arm's tip angles), inputs in those of the actuators (N m for its joint torques). Immutable,
/// hashable and picklable.
///
/// Parameters
/// ----------
/// terms : list of str
///     Term names, e.g. ``["y1[k-1]", "u1[k-1]*y1[k-1]", "1"]``.
/// output : int
///     The predicted output, 0-based (``y{output+1}`` in names).
/// n_outputs, n_inputs : int, default 2
///     Channels of the system the structure belongs to.
/// target : {"increment", "level"}, default "increment"
///     ``"level"``: ``y(t) = phi(t)^T theta + e(t)``; ``"increment"``:
///     ``y(t) - y(t-1) = phi(t)^T theta + e(t)``.
///
/// Raises
/// ------
/// SettingError
///     For an unknown or malformed term, a channel out of range or a size above its limit.
#[pyclass(name = "NarmaxStructure", module = "tlfm_rs._core", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PyStructure {
    inner: Structure,
}

#[pymethods]
impl PyStructure {
    #[new]
    #[pyo3(signature = (terms, *, output, n_outputs = None, n_inputs = None, target = None), text_signature = "(terms, *, output, n_outputs=2, n_inputs=2, target='increment')")]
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

    /// The paper's eq. (25) structure for one output (level target).
    ///
    /// Parameters
    /// ----------
    /// output : int
    ///     The predicted output, 0-based.
    /// ny, nu, ne : int, default 2, 2, 1
    ///     Lags of the own output, of every input and of the prediction error.
    /// n_outputs, n_inputs : int, default 2
    ///     Channels of the system.
    ///
    /// Returns
    /// -------
    /// NarmaxStructure
    #[staticmethod]
    #[pyo3(signature = (output, *, ny = None, nu = None, ne = None, n_outputs = None, n_inputs = None), text_signature = "(output, *, ny=2, nu=2, ne=1, n_outputs=2, n_inputs=2)")]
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

    /// The full polynomial basis (as SysIdentPy's ``Polynomial``): the constant and every
    /// product of at most ``degree`` lagged outputs ``y[k-1..ny]`` and inputs ``u[k-1..nu]``.
    ///
    /// Parameters
    /// ----------
    /// output : int
    ///     The predicted output, 0-based.
    /// ny, nu : int
    ///     Lags of every output and of every input.
    /// degree : int
    ///     Largest number of lagged signals in one term (>= 1).
    /// n_outputs, n_inputs : int, default 1
    ///     Channels of the system.
    /// target : str, default "level"
    ///     ``"level"`` or ``"increment"``.
    ///
    /// Returns
    /// -------
    /// NarmaxStructure
    ///     Terms ordered as ``itertools.combinations_with_replacement`` over
    ///     ``[1, y1[k-1], .., y1[k-ny], .., u1[k-1], .., u1[k-nu], ..]`` taken ``degree`` at a time.
    #[staticmethod]
    #[pyo3(signature = (output, *, ny, nu, degree, n_outputs = None, n_inputs = None, target = None), text_signature = "(output, *, ny, nu, degree, n_outputs=1, n_inputs=1, target='level')")]
    #[allow(clippy::too_many_arguments)]
    fn polynomial(
        output: &Bound<'_, PyAny>,
        ny: &Bound<'_, PyAny>,
        nu: &Bound<'_, PyAny>,
        degree: &Bound<'_, PyAny>,
        n_outputs: Option<&Bound<'_, PyAny>>,
        n_inputs: Option<&Bound<'_, PyAny>>,
        target: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let target = match target {
                Some(t) if !t.is_none() => Target::parse(&str_arg(t, "target")?).py()?,
                _ => Target::Level,
            };
            let inner = Structure::polynomial(
                count_arg(output, "output")?,
                count_arg(ny, "ny")?,
                count_arg(nu, "nu")?,
                count_arg(degree, "degree")?,
                count_or(n_outputs, "n_outputs", 1)?,
                count_or(n_inputs, "n_inputs", 1)?,
                target,
            )
            .py()?;
            Ok(PyStructure { inner })
        })
    }

    /// The increment form: target ``y(t) - y(t-1)``, regressors in output increments.
    ///
    /// Parameters
    /// ----------
    /// output : int
    ///     The predicted output, 0-based.
    /// ny, nu, ne : int, default 2, 2, 0
    ///     Lags of the output increments, of every input and of the prediction error.
    /// nonlinear : bool, default False
    ///     Add ``dy[k-1]*uj[k-1]`` and ``uj[k-1]^2`` for every input j.
    /// cross : bool, default True
    ///     Add the increments of the other outputs.
    /// n_outputs, n_inputs : int, default 2
    ///     Channels of the system.
    ///
    /// Returns
    /// -------
    /// NarmaxStructure
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (output, *, ny = None, nu = None, ne = None, nonlinear = None, cross = None, n_outputs = None, n_inputs = None), text_signature = "(output, *, ny=2, nu=2, ne=0, nonlinear=False, cross=True, n_outputs=2, n_inputs=2)")]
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

    /// The term names, in regressor order (list of str).
    #[getter]
    fn term_names(&self) -> Vec<String> {
        self.inner.term_names()
    }
    /// Number of terms = parameters (int).
    #[getter]
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    /// History rows a regressor needs: the largest lag, +1 for ``dy`` factors (int).
    #[getter]
    fn max_lag(&self) -> usize {
        self.inner.max_lag()
    }
    /// The predicted output, 0-based (int).
    #[getter]
    fn output(&self) -> usize {
        self.inner.output()
    }
    /// ``"level"`` or ``"increment"`` (str).
    #[getter]
    fn target(&self) -> &'static str {
        self.inner.target().name()
    }
    /// Outputs of the system (int).
    #[getter]
    fn n_outputs(&self) -> usize {
        self.inner.n_outputs()
    }
    /// Inputs of the system (int).
    #[getter]
    fn n_inputs(&self) -> usize {
        self.inner.n_inputs()
    }

    /// The regressor phi(t) from histories ending at t-1.
    ///
    /// Parameters
    /// ----------
    /// y_hist : (rows, n_outputs) array
    ///     Outputs, oldest first, rows >= max_lag.
    /// u_hist : (rows, n_inputs) array
    ///     Inputs at the same times.
    /// e_hist : (rows, n_outputs) array
    ///     A-priori prediction errors at the same times (zeros if unknown).
    ///
    /// Returns
    /// -------
    /// (n_params,) float64 array
    #[pyo3(text_signature = "($self, y_hist, u_hist, e_hist)")]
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

    /// Regression rows phi(t) and targets for every t in start..N-1 (offline identification).
    ///
    /// Runs without the GIL.
    ///
    /// Parameters
    /// ----------
    /// y : (N, n_outputs) array
    ///     Outputs, oldest first.
    /// u : (N, n_inputs) array
    ///     Inputs at the same times.
    /// e : (N, n_outputs) array or None, default None
    ///     Prediction errors; None: zeros.
    /// start : int or None, default None
    ///     First row; None: ``max_lag``.
    ///
    /// Returns
    /// -------
    /// phi : (N - start, n_params) float64 array
    /// target : (N - start,) float64 array
    ///     ``y(t)`` (level) or ``y(t) - y(t-1)`` (increment) of the structure's output.
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (y, u, e = None, *, start = None), text_signature = "($self, y, u, e=None, *, start=None)")]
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

    /// Consistent with ``==``: equal structures have equal terms, output, sizes and target.
    fn __hash__(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let s = &self.inner;
        let mut h = std::collections::hash_map::DefaultHasher::new();
        s.term_names().hash(&mut h);
        (s.output(), s.n_outputs(), s.n_inputs(), s.target().name()).hash(&mut h);
        h.finish()
    }

    fn __copy__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (memo = None))]
    fn __deepcopy__(slf: Py<Self>, memo: Option<&Bound<'_, PyAny>>) -> Py<Self> {
        let _ = memo;
        slf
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

/// One :class:`NarmaxStructure` per output (structure i predicts output i): multi-step
/// predictions and their exact Jacobian with respect to the input moves.
///
/// Parameters
/// ----------
/// structures : list of NarmaxStructure
///     ``structures[i].output == i``; all with the same ``n_outputs`` and ``n_inputs``.
///
/// Raises
/// ------
/// SettingError
///     If the structures do not form a system (order, sizes).
#[pyclass(name = "NarmaxSystem", module = "tlfm_rs._core", frozen)]
pub struct PySystem {
    inner: System,
}

#[pymethods]
impl PySystem {
    #[new]
    #[pyo3(text_signature = "(structures)")]
    fn new(structures: &Bound<'_, PyAny>) -> PyResult<Self> {
        guard(|| {
            let inner = System::new(structures_arg(structures)?).py()?;
            Ok(PySystem { inner })
        })
    }

    /// The structures, one per output (list of NarmaxStructure).
    #[getter]
    fn structures(&self) -> Vec<PyStructure> {
        self.inner
            .structures()
            .iter()
            .map(|s| PyStructure { inner: s.clone() })
            .collect()
    }
    /// Outputs (int).
    #[getter]
    fn n_outputs(&self) -> usize {
        self.inner.n_outputs()
    }
    /// Inputs (int).
    #[getter]
    fn n_inputs(&self) -> usize {
        self.inner.n_inputs()
    }
    /// History rows a prediction needs: the largest ``max_lag`` of the structures (int).
    #[getter]
    fn max_lag(&self) -> usize {
        self.inner.max_lag()
    }
    /// Parameters per structure (list of int).
    #[getter]
    fn n_params(&self) -> Vec<usize> {
        self.inner.n_params()
    }

    /// Multi-step predictions for given future inputs.
    ///
    /// Parameters
    /// ----------
    /// thetas : list of arrays
    ///     Parameters, one array per structure.
    /// y_hist, e_hist : (rows, n_outputs) arrays
    ///     Outputs and prediction errors, oldest first, ending at time k.
    /// u_hist : (rows, n_inputs) array
    ///     Inputs ending at time k-1 (the ones already applied).
    /// u_future : (Np, n_inputs) array
    ///     ``u(k) .. u(k+Np-1)``.
    ///
    /// Returns
    /// -------
    /// (Np, n_outputs) float64 array
    ///     ``yhat(k+1) .. yhat(k+Np)``.
    #[pyo3(text_signature = "($self, thetas, y_hist, u_hist, e_hist, u_future)")]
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

    /// Predictions and their exact Jacobian for blocked input moves.
    ///
    /// Parameters
    /// ----------
    /// thetas : list of arrays
    ///     Parameters, one array per structure.
    /// y_hist, u_hist, e_hist : arrays
    ///     Histories as in :meth:`predict`.
    /// du : (n_inputs, Nc) array
    ///     Input moves, in input units (N m).
    /// horizon : int
    ///     Np, in model steps.
    /// blocks : list of int or None, default None
    ///     Move lengths in model steps (Nc entries); None: all 1.
    ///
    /// Returns
    /// -------
    /// predictions : (Np, n_outputs) float64 array
    /// jacobian : (Np, n_outputs, n_inputs * Nc) float64 array
    ///     d prediction / d du, input-major columns.
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    #[pyo3(signature = (thetas, y_hist, u_hist, e_hist, du, *, horizon, blocks = None), text_signature = "($self, thetas, y_hist, u_hist, e_hist, du, *, horizon, blocks=None)")]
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

    /// Regression rows of every structure for t in max_lag..N-1 (the system's max_lag).
    ///
    /// Runs without the GIL.
    ///
    /// Parameters
    /// ----------
    /// y : (N, n_outputs) array
    /// u : (N, n_inputs) array
    /// e : (N, n_outputs) array or None, default None
    ///     Prediction errors; None: zeros.
    ///
    /// Returns
    /// -------
    /// list of (phi, target)
    ///     One pair per structure, as :meth:`NarmaxStructure.regressor_matrix` returns.
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (y, u, e = None), text_signature = "($self, y, u, e=None)")]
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

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Vec<PyStructure>,))> {
        let structures = slf.get().structures();
        Ok((slf.get_type().into_any(), (structures,)))
    }

    fn __copy__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (memo = None))]
    fn __deepcopy__(slf: Py<Self>, memo: Option<&Bound<'_, PyAny>>) -> Py<Self> {
        let _ = memo;
        slf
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

/// Recursive least squares with exponential forgetting and a covariance trace bound.
///
/// ``eps = y - phi^T theta``, ``theta <- theta + P phi eps / (lam + phi^T P phi)``,
/// ``P <- (P - P phi phi^T P / (lam + phi^T P phi)) / lam``, and ``P`` is scaled down whenever its
/// trace exceeds ``trace_max`` (no wind-up while the data are not exciting). A rejected update
/// changes nothing. Thread-safe (calls on one object serialise) and picklable.
///
/// Parameters
/// ----------
/// n_params : int
///     Number of parameters (>= 1).
/// forgetting : float, default 0.998
///     Forgetting factor lam in (0, 1]; the memory is about ``1 / (1 - lam)`` updates.
/// p0 : float or (n_params, n_params) array, default 100.0
///     Initial covariance: ``p0 * I`` or a symmetric positive definite matrix, in units of
///     theta squared.
/// trace_max : float or None, default None
///     Bound on ``trace(P)``; None: ``trace(P0)``; ``inf``: no bound.
/// theta0 : (n_params,) array or None, default None
///     Initial estimate; None: zeros.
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
    #[pyo3(signature = (n_params, *, forgetting = None, p0 = None, trace_max = None, theta0 = None), text_signature = "(n_params, *, forgetting=0.998, p0=100.0, trace_max=None, theta0=None)")]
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

    /// An estimator from its exact state: theta (n,), the covariance factors U (n, n) unit upper
    /// triangular and D (n,) > 0 (as read from `factors`), so that its next update is
    /// bit-identical to the original's.
    ///
    /// Parameters
    /// ----------
    /// theta : (n_params,) array
    /// u : (n_params, n_params) array, unit upper triangular
    /// d : (n_params,) array, all > 0
    /// forgetting : float, in (0, 1]
    /// trace_max : float, > 0 (inf: no bound)
    /// n_updates : int
    ///
    /// Returns
    /// -------
    /// Rls
    #[staticmethod]
    #[pyo3(signature = (theta, u, d, *, forgetting, trace_max, n_updates = None))]
    #[pyo3(text_signature = "(theta, u, d, *, forgetting, trace_max, n_updates=0)")]
    fn from_factors(
        theta: &Bound<'_, PyAny>,
        u: &Bound<'_, PyAny>,
        d: &Bound<'_, PyAny>,
        forgetting: &Bound<'_, PyAny>,
        trace_max: &Bound<'_, PyAny>,
        n_updates: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let n_updates = count_or(n_updates, "n_updates", 0)? as u64;
            let theta = arr1(theta, "theta", None)?;
            let n = theta.len();
            crate::limits::check("n_params", n, crate::limits::MAX_PARAMS, "MAX_PARAMS").py()?;
            let (full, _, _) = arr2(u, "u", Some(n), Some(n))?;
            let d = arr1(d, "d", Some(n))?;
            let mut packed = vec![0.0; n * n];
            for i in 0..n {
                if full[i * n + i] != 1.0 || (0..i).any(|j| full[i * n + j] != 0.0) {
                    return Err(setting_err(format!(
                        "u row {i} is not that of a unit upper triangular matrix"
                    )));
                }
                for j in (i + 1)..n {
                    packed[j * n + i] = full[i * n + j];
                }
            }
            let forgetting = float_arg(forgetting, "forgetting")?;
            let trace_max = float_arg(trace_max, "trace_max")?;
            let inner = Rls::from_state(forgetting, trace_max, theta, packed, d, n_updates).py()?;
            Ok(PyRls {
                cell: Mutex::new(RlsCell {
                    rls: inner,
                    phi: Vec::new(),
                }),
            })
        })
    }

    /// One update with the regressor phi and the measurement y.
    ///
    /// Parameters
    /// ----------
    /// phi : (n_params,) array
    /// y : float
    ///
    /// Returns
    /// -------
    /// float
    ///     The a-priori error ``y - phi^T theta`` (before the update).
    ///
    /// Raises
    /// ------
    /// ShapeError, NonFiniteError
    ///     For a wrong or non-finite input, or an update that would not be finite; nothing changes.
    #[pyo3(text_signature = "($self, phi, y)")]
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

    /// ``phi^T theta`` with the current estimate.
    ///
    /// Parameters
    /// ----------
    /// phi : (n_params,) array
    ///
    /// Returns
    /// -------
    /// float
    #[pyo3(text_signature = "($self, phi)")]
    fn predict(&self, py: Python<'_>, phi: &Bound<'_, PyAny>) -> PyResult<f64> {
        guard(|| {
            let phi = arr1(phi, "phi", None)?;
            let v = self.lock(py)?.rls.predict(&phi).py()?;
            finite_out("predict", &[v])?;
            Ok(v)
        })
    }

    /// The current estimate, a copy ((n_params,) float64 array).
    #[getter]
    fn theta<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(out1(py, self.lock(py)?.rls.theta()))
    }
    /// The covariance P, a copy ((n_params, n_params) float64 array, symmetric).
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let cell = self.lock(py)?;
        let n = cell.rls.n_params();
        out2(py, &cell.rls.covariance(), n, n)
    }
    /// The factors of the covariance, ``P = U diag(D) U^T``: U (n_params, n_params) unit upper
    /// triangular and D (n_params,) all > 0, copies (the RLS update keeps P in this form).
    #[getter]
    #[allow(clippy::type_complexity)]
    fn factors<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let cell = self.lock(py)?;
        let n = cell.rls.n_params();
        let (u, d) = cell.rls.factors();
        let mut full = vec![0.0; n * n];
        for i in 0..n {
            full[i * n + i] = 1.0;
            for j in (i + 1)..n {
                full[i * n + j] = u[j * n + i];
            }
        }
        Ok((out2(py, &full, n, n)?, out1(py, d)))
    }
    /// The forgetting factor in (0, 1] (float).
    #[getter]
    fn forgetting(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.lock(py)?.rls.forgetting())
    }
    /// The bound on trace(P) (float; inf: none).
    #[getter]
    fn trace_max(&self, py: Python<'_>) -> PyResult<f64> {
        Ok(self.lock(py)?.rls.trace_max())
    }
    /// Number of parameters (int).
    #[getter]
    fn n_params(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.lock(py)?.rls.n_params())
    }
    /// Updates applied so far (int).
    #[getter]
    fn n_updates(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.lock(py)?.rls.n_updates())
    }

    /// Private: the estimator from the plain-value state of `__reduce__` (validated).
    #[staticmethod]
    fn _from_state(state: &Bound<'_, PyAny>) -> PyResult<Self> {
        guard(|| {
            Ok(PyRls {
                cell: Mutex::new(RlsCell {
                    rls: rls_from_state(state)?,
                    phi: Vec::new(),
                }),
            })
        })
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let state = rls_state(py, &slf.get().lock(py)?.rls)?;
        Ok((slf.get_type().getattr("_from_state")?, (state,)))
    }

    fn __copy__(&self, py: Python<'_>) -> PyResult<Self> {
        let rls = self.lock(py)?.rls.clone();
        Ok(PyRls {
            cell: Mutex::new(RlsCell {
                rls,
                phi: Vec::new(),
            }),
        })
    }

    #[pyo3(signature = (memo = None))]
    fn __deepcopy__(&self, py: Python<'_>, memo: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let _ = memo;
        self.__copy__(py)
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

/// Solve ``(Phi^T Phi + ridge I) theta = Phi^T y``.
///
/// With ``ridge == 0`` the minimum-norm least-squares solution (SVD). Runs without the GIL.
///
/// Parameters
/// ----------
/// phi : (rows, n) array
///     Regression rows.
/// y : (rows,) array
///     Targets.
/// ridge : float, default 0.0
///     Tikhonov weight (>= 0), in units of phi squared.
///
/// Returns
/// -------
/// (n,) float64 array
#[pyfunction(name = "batch_least_squares")]
#[pyo3(signature = (phi, y, *, ridge = None), text_signature = "(phi, y, *, ridge=0.0)")]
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

/// Result of one NAMPC step (read-only).
///
/// ``du`` are the input moves, ``u`` the input to apply now, ``predicted`` the model's predictions
/// along the horizon, ``status`` how the step ended.
#[pyclass(name = "NampcSolution", module = "tlfm_rs._core", frozen)]
pub struct PySolution {
    inner: Solution,
    n_inputs: usize,
    n_outputs: usize,
}

#[pymethods]
impl PySolution {
    /// The input moves, input-major ((n_inputs, Nc) float64 array, input units: N m).
    #[getter]
    fn du<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let nc = self.inner.du.len() / self.n_inputs.max(1);
        out2(py, &self.inner.du, self.n_inputs, nc)
    }
    /// u(k), the input after the first move ((n_inputs,) float64 array, N m).
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, &self.inner.u)
    }
    /// Predictions with the final moves ((Np, n_outputs) float64 array, output units: rad).
    #[getter]
    fn predicted<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let np = self.inner.predicted.len() / self.n_outputs.max(1);
        out2(py, &self.inner.predicted, np, self.n_outputs)
    }
    /// The cost at the final moves with the nonlinear predictions (float).
    #[getter]
    fn cost(&self) -> f64 {
        self.inner.cost
    }
    /// ``"optimal"``, ``"constrained"`` (a limit active), ``"iteration_limit"``, ``"fallback"`` (no usable step: moves 0, input held) or, from a controller tick, ``"outlier"`` (the measurement was rejected as an outlier; the model's prediction stood in for it) (str).
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.name()
    }
    /// Gauss-Newton iterations done (int).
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

/// The NAMPC step: Gauss-Newton on the tracking cost over blocked input moves of all inputs,
/// each iteration a box-constrained QP.
///
/// Cost: ``sum_j sum_o q_o (r_o(k+j) - yhat_o(k+j))^2 + sum r_u u^2 + sum r_du du^2`` over the
/// horizon's model steps and the moves. One model step is the model period of the data the system
/// was identified on (10 ms in the study: ``decimation`` ticks of the 1 ms loop). Per-channel
/// settings take a float (every channel) or one value per channel. Thread-safe and picklable.
///
/// Parameters
/// ----------
/// system : NarmaxSystem
///     The prediction model.
/// horizon : int, default 30
///     Prediction horizon Np, in model steps.
/// moves : int, default 3
///     Control horizon Nc: number of input moves per input.
/// blocks : list of int or None, default None
///     Length of each move in model steps (``moves`` entries, sum <= horizon); None: all 1.
/// q : float or sequence, default 1.0
///     Weight per output on the squared tracking error, in 1/(output unit)^2 (1/rad^2).
/// r_u : float or sequence, default 0.3
///     Weight per input on the squared input level, in 1/(input unit)^2 (1/(N m)^2).
/// r_du : float or sequence, default 0.0
///     Weight per input on the squared input move, in 1/(input unit)^2 (1/(N m)^2).
/// u_min, u_max : float, sequence or None, default None
///     Input limits per input, in input units (N m); None: no limit.
/// du_max : float, sequence or None, default None
///     Largest move per input and model step, in input units (N m); None: no limit.
/// gn_iterations : int, default 1
///     Gauss-Newton iterations per step (1 with no active limit: the paper's closed form).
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
    #[pyo3(signature = (system, *, horizon = None, moves = None, blocks = None, q = None, r_u = None, r_du = None, u_min = None, u_max = None, du_max = None, gn_iterations = None), text_signature = "(system, *, horizon=30, moves=3, blocks=None, q=1.0, r_u=0.3, r_du=0.0, u_min=None, u_max=None, du_max=None, gn_iterations=1)")]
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

    /// One NAMPC step at time k. Runs without the GIL.
    ///
    /// Parameters
    /// ----------
    /// thetas : list of arrays
    ///     Parameters, one array per structure.
    /// y_hist, e_hist : (rows, n_outputs) arrays
    ///     Outputs (rad) and prediction errors, oldest first, ending at time k.
    /// u_hist : (rows, n_inputs) array
    ///     Inputs (N m) ending at time k-1; its last row must lie within [u_min, u_max].
    /// reference : (horizon, n_outputs) array
    ///     ``r(k+1) .. r(k+Np)``, in output units (rad).
    ///
    /// Returns
    /// -------
    /// NampcSolution
    #[pyo3(text_signature = "($self, thetas, y_hist, u_hist, e_hist, reference)")]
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

    /// The prediction model (NarmaxSystem).
    #[getter]
    fn system(&self) -> PySystem {
        PySystem {
            inner: self.system.clone(),
        }
    }
    /// Prediction horizon Np, in model steps (int).
    #[getter]
    fn horizon(&self) -> usize {
        self.settings.horizon
    }
    /// Control horizon Nc: moves per input (int).
    #[getter]
    fn moves(&self) -> usize {
        self.settings.moves()
    }
    /// Move lengths in model steps (list of int).
    #[getter]
    fn blocks(&self) -> Vec<usize> {
        self.settings.blocks.clone()
    }
    /// Tracking-error weight per output, 1/(output unit)^2 (list of float).
    #[getter]
    fn q(&self) -> Vec<f64> {
        self.settings.q.clone()
    }
    /// Input-level weight per input, 1/(input unit)^2 (list of float).
    #[getter]
    fn r_u(&self) -> Vec<f64> {
        self.settings.r_u.clone()
    }
    /// Input-move weight per input, 1/(input unit)^2 (list of float).
    #[getter]
    fn r_du(&self) -> Vec<f64> {
        self.settings.r_du.clone()
    }
    /// Lower input limit per input, input units (list of float; -inf: none).
    #[getter]
    fn u_min(&self) -> Vec<f64> {
        self.settings.u_min.clone()
    }
    /// Upper input limit per input, input units (list of float; inf: none).
    #[getter]
    fn u_max(&self) -> Vec<f64> {
        self.settings.u_max.clone()
    }
    /// Largest move per input and model step, input units (list of float; inf: none).
    #[getter]
    fn du_max(&self) -> Vec<f64> {
        self.settings.du_max.clone()
    }
    /// Gauss-Newton iterations per step (int).
    #[getter]
    fn gn_iterations(&self) -> usize {
        self.settings.gn_iterations
    }
    /// Private: the NAMPC step from the plain-value state of `__reduce__` (validated).
    #[staticmethod]
    fn _from_state(state: &Bound<'_, PyAny>) -> PyResult<Self> {
        guard(|| {
            let d = state_dict(state, "Nampc")?;
            let sys = System::new(structures_from_state(&state_item(&d, "structures")?)?).py()?;
            let settings_obj = state_item(&d, "settings")?;
            let settings_d = settings_obj
                .downcast::<PyDict>()
                .map_err(|_| setting_type_err("state settings is not a dict".into()))?;
            let settings = nampc_settings_from_state(settings_d, sys.n_outputs(), sys.n_inputs())?;
            let nampc = Nampc::new(sys.clone(), settings.clone()).py()?;
            let solution = nampc.new_solution();
            Ok(PyNampc {
                system: sys,
                settings,
                cell: Mutex::new(NampcCell { nampc, solution }),
            })
        })
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let me = slf.get();
        let state = new_state(py)?;
        state.set_item("structures", structures_state(py, &me.system)?)?;
        state.set_item("settings", nampc_settings_state(py, &me.settings)?)?;
        Ok((slf.get_type().getattr("_from_state")?, (state,)))
    }

    fn __copy__(&self, py: Python<'_>) -> PyResult<Self> {
        let cell = lock(py, &self.cell, "Nampc")?;
        Ok(PyNampc {
            system: self.system.clone(),
            settings: self.settings.clone(),
            cell: Mutex::new(NampcCell {
                nampc: cell.nampc.clone(),
                solution: cell.solution.clone(),
            }),
        })
    }

    #[pyo3(signature = (memo = None))]
    fn __deepcopy__(&self, py: Python<'_>, memo: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let _ = memo;
        self.__copy__(py)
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

// ---------------------------------------------------------------- NampcKernel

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

/// The mutable part of a `NampcKernel` object.
struct ControllerCell {
    ctrl: Controller,
    /// Reused buffers for the measurement and the reference of a tick.
    y: Vec<f64>,
    reference: Vec<f64>,
}

/// The streaming NAMPC controller: RLS on every model and a NAMPC step every
/// ``decimation`` ticks, the input held in between.
///
/// Call :meth:`tick` once per tick of the control loop (1 ms in the study) with the measured
/// outputs (rad) and the reference over the horizon; it returns the input to apply (N m). A model
/// step (every ``decimation`` ticks) updates each model by RLS with the new measurement, then solves
/// the NAMPC step with the updated estimates. Thread-safe and picklable (a copy continues
/// bit-identically).
///
/// Parameters
/// ----------
/// structures : list of NarmaxStructure
///     One per output (structure i predicts output i).
/// thetas : list of arrays
///     Initial parameter estimates, one per structure.
/// horizon : int, default 30
///     Prediction horizon Np, in model steps (``decimation`` ticks each: 0.3 s with the defaults).
/// moves : int, default 3
///     Control horizon Nc: input moves per input.
/// blocks : list of int or None, default None
///     Length of each move in model steps; None: all 1.
/// q : float or sequence, default 1.0
///     Weight per output on the squared tracking error, in 1/(output unit)^2 (1/rad^2).
/// r_u : float or sequence, default 0.3
///     Weight per input on the squared input level, in 1/(input unit)^2 (1/(N m)^2).
/// r_du : float or sequence, default 0.0
///     Weight per input on the squared move, in 1/(input unit)^2 (1/(N m)^2).
/// u_min, u_max : float, sequence or None, default None
///     Input limits per input, in input units (N m); None: no limit.
/// du_max : float, sequence or None, default None
///     Largest move per input and model step (N m); None: no limit.
/// gn_iterations : int, default 1
///     Gauss-Newton iterations per model step.
/// decimation : int, default 10
///     Ticks per model step (the model period in ticks).
/// forgetting : float, default 0.998
///     RLS forgetting factor in (0, 1].
/// p0 : float or list, default 100.0
///     Initial RLS covariance: a float for every model, or one float or matrix per model.
/// trace_max : float, list or None, default None
///     RLS trace bound per model; None: trace(P0).
/// adapt : bool, default True
///     Update the models online; False keeps the estimates fixed.
#[pyclass(name = "NampcKernel", module = "tlfm_rs._core", frozen)]
pub struct PyController {
    /// (n_outputs, n_inputs, horizon, moves, decimation): fixed at construction.
    dims: (usize, usize, usize, usize, usize),
    /// Work units of one control step (see [`GIL_WORK`]).
    step_work: usize,
    cell: Mutex<ControllerCell>,
}

impl PyController {
    fn lock(&self, py: Python<'_>) -> PyResult<MutexGuard<'_, ControllerCell>> {
        lock(py, &self.cell, "NampcKernel")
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
    #[pyo3(signature = (structures, thetas, *, horizon = None, moves = None, blocks = None, q = None, r_u = None, r_du = None, u_min = None, u_max = None, du_max = None, gn_iterations = None, decimation = None, forgetting = None, p0 = None, trace_max = None, adapt = None), text_signature = "(structures, thetas, *, horizon=30, moves=3, blocks=None, q=1.0, r_u=0.3, r_du=0.0, u_min=None, u_max=None, du_max=None, gn_iterations=1, decimation=10, forgetting=0.998, p0=100.0, trace_max=None, adapt=True)")]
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

    /// Start over from rest: fill the history with y0, u0 and zero errors, zero the tick
    /// counter and hold u0. The parameter estimates are kept.
    ///
    /// Parameters
    /// ----------
    /// y0 : (n_outputs,) array
    ///     Outputs (rad).
    /// u0 : (n_inputs,) array or None, default None
    ///     Inputs (N m), within [u_min, u_max]; None: zeros.
    #[pyo3(signature = (y0, u0 = None), text_signature = "($self, y0, u0=None)")]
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

    /// One tick of the control loop.
    ///
    /// On a model step (every ``decimation`` ticks) update the models with y and solve the NAMPC step;
    /// otherwise hold the last input. Control steps with long horizons run without the GIL.
    ///
    /// Parameters
    /// ----------
    /// y : (n_outputs,) array
    ///     The measured outputs now (rad).
    /// reference : (horizon, n_outputs) array
    ///     ``r(k+1) .. r(k+Np)`` at the model period (rad).
    ///
    /// Returns
    /// -------
    /// (n_inputs,) float64 array
    ///     The input to apply (N m).
    ///
    /// Raises
    /// ------
    /// ShapeError, NonFiniteError
    ///     For a wrong or non-finite input; nothing changes.
    #[pyo3(text_signature = "($self, y, reference)")]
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

    /// The a-priori one-step errors the next model step would compute for y (changes nothing).
    ///
    /// Parameters
    /// ----------
    /// y : (n_outputs,) array
    ///     A measurement (rad).
    ///
    /// Returns
    /// -------
    /// (n_outputs,) float64 array
    ///     ``target_i(y) - phi_i^T theta_i`` per model, in output units (rad).
    #[pyo3(text_signature = "($self, y)")]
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

    /// Replace the parameter estimates, and the covariances if p0 is given.
    ///
    /// Parameters
    /// ----------
    /// thetas : list of arrays
    ///     One per structure.
    /// p0 : float, list or None, default None
    ///     New covariances as for the constructor's p0; None: keep them.
    #[pyo3(signature = (thetas, *, p0 = None), text_signature = "($self, thetas, *, p0=None)")]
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

    /// The current estimates, copies (list of float64 arrays).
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
    /// The RLS covariances, copies (list of float64 arrays).
    #[getter]
    fn covariances<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<f64>>>> {
        let cell = self.lock(py)?;
        cell.ctrl
            .rls()
            .iter()
            .map(|r| out2(py, &r.covariance(), r.n_params(), r.n_params()))
            .collect()
    }
    /// The solution of the last model step, None before the first one (NampcSolution or None).
    #[getter]
    fn last_solution(&self, py: Python<'_>) -> PyResult<Option<Py<PySolution>>> {
        let (no, ni, ..) = self.dims;
        let cell = self.lock(py)?;
        cell.ctrl
            .last_solution()
            .map(|s| solution_obj(py, s, ni, no))
            .transpose()
    }
    /// Ticks since construction or reset (int).
    #[getter]
    fn counter(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.lock(py)?.ctrl.counter())
    }
    /// Measurements rejected as outliers so far, counted per output and model step (int).
    #[getter]
    fn n_outliers(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.lock(py)?.ctrl.n_outliers())
    }
    /// Ticks per model step (int).
    #[getter]
    fn decimation(&self) -> usize {
        self.dims.4
    }
    /// Prediction horizon Np, in model steps (int).
    #[getter]
    fn horizon(&self) -> usize {
        self.dims.2
    }
    /// Control horizon Nc: moves per input (int).
    #[getter]
    fn moves(&self) -> usize {
        self.dims.3
    }
    /// The input being applied, a copy ((n_inputs,) float64 array, N m).
    #[getter]
    fn held_input<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(out1(py, self.lock(py)?.ctrl.held_input()))
    }
    /// Whether the models are updated online (bool; settable).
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
    /// Outputs (int).
    #[getter]
    fn n_outputs(&self) -> usize {
        self.dims.0
    }
    /// Inputs (int).
    #[getter]
    fn n_inputs(&self) -> usize {
        self.dims.1
    }
    /// The prediction model (NarmaxSystem).
    #[getter]
    fn system(&self, py: Python<'_>) -> PyResult<PySystem> {
        Ok(PySystem {
            inner: self.lock(py)?.ctrl.system().clone(),
        })
    }
    /// Private: the controller from the plain-value state of `__reduce__` (validated).
    #[staticmethod]
    fn _from_state(state: &Bound<'_, PyAny>) -> PyResult<Self> {
        guard(|| Ok(PyController::wrap(controller_from_state(state)?)))
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let state = controller_state(py, &slf.get().lock(py)?.ctrl)?;
        Ok((slf.get_type().getattr("_from_state")?, (state,)))
    }

    fn __copy__(&self, py: Python<'_>) -> PyResult<Self> {
        let ctrl = self.lock(py)?.ctrl.clone();
        Ok(PyController::wrap(ctrl))
    }

    #[pyo3(signature = (memo = None))]
    fn __deepcopy__(&self, py: Python<'_>, memo: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let _ = memo;
        self.__copy__(py)
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let cell = self.lock(py)?;
        let s = cell.ctrl.settings();
        Ok(format!(
            "NampcKernel(horizon={}, moves={}, decimation={}, forgetting={}, adapt={}, counter={})",
            s.nampc.horizon,
            s.nampc.moves(),
            s.decimation,
            s.forgetting,
            s.adapt,
            cell.ctrl.counter()
        ))
    }
}

// ---------------------------------------------------------------- state (pickle and copy)

/// Version of the pickled state of the compiled classes.
const STATE_VERSION: i64 = 1;

/// `d[key]` of a state dict, or a `SettingError` naming the missing key.
fn state_item<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| setting_err(format!("state is missing {key:?}")))
}

/// The state dict, checked for its version.
fn state_dict<'py>(state: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PyDict>> {
    let d = state.downcast::<PyDict>().map_err(|_| {
        setting_type_err(format!(
            "{what} state is of type {}, expected a dict",
            type_name(state)
        ))
    })?;
    let version = int_arg(&state_item(d, "version")?, "state version")?;
    if version != STATE_VERSION {
        return Err(setting_err(format!(
            "{what} state has version {version}, expected {STATE_VERSION}"
        )));
    }
    Ok(d.clone())
}

fn new_state(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("version", STATE_VERSION)?;
    Ok(d)
}

fn structure_state<'py>(py: Python<'py>, s: &Structure) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("terms", s.term_names())?;
    d.set_item("output", s.output())?;
    d.set_item("n_outputs", s.n_outputs())?;
    d.set_item("n_inputs", s.n_inputs())?;
    d.set_item("target", s.target().name())?;
    Ok(d)
}

fn structure_from_state(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Structure> {
    let d = obj.downcast::<PyDict>().map_err(|_| {
        setting_type_err(format!(
            "{name} is of type {}, expected a dict",
            type_name(obj)
        ))
    })?;
    let terms = str_list_arg(&state_item(d, "terms")?, &format!("{name} terms"))?;
    let target = Target::parse(&str_arg(&state_item(d, "target")?, "target")?).py()?;
    Structure::from_names(
        &terms,
        count_arg(&state_item(d, "output")?, "output")?,
        count_arg(&state_item(d, "n_outputs")?, "n_outputs")?,
        count_arg(&state_item(d, "n_inputs")?, "n_inputs")?,
        target,
    )
    .py()
}

fn structures_state<'py>(py: Python<'py>, sys: &System) -> PyResult<Bound<'py, PyList>> {
    let items = sys
        .structures()
        .iter()
        .map(|s| structure_state(py, s))
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, items)
}

fn structures_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Structure>> {
    if obj.is_instance_of::<PyString>() {
        return Err(setting_type_err(
            "state structures is a str, expected a list".into(),
        ));
    }
    obj.try_iter()
        .map_err(|_| setting_type_err("state structures is not a list".into()))?
        .enumerate()
        .map(|(i, item)| structure_from_state(&item?, &format!("structures[{i}]")))
        .collect()
}

fn nampc_settings_state<'py>(py: Python<'py>, s: &NampcSettings) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("horizon", s.horizon)?;
    d.set_item("blocks", s.blocks.clone())?;
    d.set_item("q", s.q.clone())?;
    d.set_item("r_u", s.r_u.clone())?;
    d.set_item("r_du", s.r_du.clone())?;
    d.set_item("u_min", s.u_min.clone())?;
    d.set_item("u_max", s.u_max.clone())?;
    d.set_item("du_max", s.du_max.clone())?;
    d.set_item("gn_iterations", s.gn_iterations)?;
    Ok(d)
}

fn nampc_settings_from_state(
    d: &Bound<'_, PyDict>,
    no: usize,
    ni: usize,
) -> PyResult<NampcSettings> {
    let blocks = state_item(d, "blocks")?;
    let moves = blocks.len()?;
    nampc_settings(
        no,
        ni,
        Some(&state_item(d, "horizon")?),
        Some(&moves.into_pyobject(d.py())?.into_any()),
        Some(&blocks),
        Some(&state_item(d, "q")?),
        Some(&state_item(d, "r_u")?),
        Some(&state_item(d, "r_du")?),
        Some(&state_item(d, "u_min")?),
        Some(&state_item(d, "u_max")?),
        Some(&state_item(d, "du_max")?),
        Some(&state_item(d, "gn_iterations")?),
    )
}

/// The exact state of one estimator in plain values: theta, the covariance factors as stored
/// (U unit upper triangular packed by columns, `u[j*n + i]` = U[i, j] for i < j; D > 0) and
/// the update count.
fn rls_state<'py>(py: Python<'py>, r: &Rls) -> PyResult<Bound<'py, PyDict>> {
    let d = new_state(py)?;
    let (u, dd) = r.factors();
    d.set_item("n_params", r.n_params())?;
    d.set_item("forgetting", r.forgetting())?;
    d.set_item("trace_max", r.trace_max())?;
    d.set_item("theta", r.theta().to_vec())?;
    d.set_item("u", u.to_vec())?;
    d.set_item("d", dd.to_vec())?;
    d.set_item("n_updates", r.n_updates())?;
    Ok(d)
}

/// An estimator from [`rls_state`], validated (lengths, finiteness, D > 0, settings in range).
fn rls_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Rls> {
    let d = state_dict(obj, "Rls")?;
    let n = count_arg(&state_item(&d, "n_params")?, "n_params")?;
    crate::limits::check("n_params", n, crate::limits::MAX_PARAMS, "MAX_PARAMS").py()?;
    let forgetting = float_arg(&state_item(&d, "forgetting")?, "forgetting")?;
    let trace_max = float_arg(&state_item(&d, "trace_max")?, "trace_max")?;
    let theta = arr1(&state_item(&d, "theta")?, "theta", Some(n))?;
    let u = arr1(&state_item(&d, "u")?, "u", Some(n * n))?;
    let dd = arr1(&state_item(&d, "d")?, "d", Some(n))?;
    let n_updates = count_arg(&state_item(&d, "n_updates")?, "n_updates")? as u64;
    Rls::from_state(forgetting, trace_max, theta, u, dd, n_updates).py()
}

fn ring_state<'py>(py: Python<'py>, r: &RingState) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("head", r.head)?;
    d.set_item("data", r.data.clone())?;
    Ok(d)
}

fn ring_from_state(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<RingState> {
    let d = obj.downcast::<PyDict>().map_err(|_| {
        setting_type_err(format!(
            "{name} is of type {}, expected a dict",
            type_name(obj)
        ))
    })?;
    Ok(RingState {
        head: count_arg(&state_item(d, "head")?, &format!("{name} head"))?,
        data: arr1(&state_item(d, "data")?, &format!("{name} data"), None)?,
    })
}

fn solution_state<'py>(py: Python<'py>, s: &Solution) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("du", s.du.clone())?;
    d.set_item("u", s.u.clone())?;
    d.set_item("predicted", s.predicted.clone())?;
    d.set_item("cost", s.cost)?;
    d.set_item("status", s.status.name())?;
    d.set_item("iterations", s.iterations)?;
    Ok(d)
}

fn solution_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Solution> {
    let d = obj.downcast::<PyDict>().map_err(|_| {
        setting_type_err(format!(
            "solution is of type {}, expected a dict",
            type_name(obj)
        ))
    })?;
    Ok(Solution {
        du: arr1(&state_item(d, "du")?, "solution du", None)?,
        u: arr1(&state_item(d, "u")?, "solution u", None)?,
        predicted: arr1(&state_item(d, "predicted")?, "solution predicted", None)?,
        cost: float_arg(&state_item(d, "cost")?, "solution cost")?,
        status: status_from_name(&str_arg(&state_item(d, "status")?, "solution status")?).py()?,
        iterations: count_arg(&state_item(d, "iterations")?, "solution iterations")?,
    })
}

fn controller_state<'py>(py: Python<'py>, c: &Controller) -> PyResult<Bound<'py, PyDict>> {
    let d = new_state(py)?;
    let s = c.settings();
    d.set_item("structures", structures_state(py, c.system())?)?;
    d.set_item("settings", nampc_settings_state(py, &s.nampc)?)?;
    d.set_item("decimation", s.decimation)?;
    d.set_item("forgetting", s.forgetting)?;
    let p0 =
        s.p0.iter()
            .map(|p| match p {
                InitialCovariance::Scalar(v) => Ok(PyFloat::new(py, *v).into_any()),
                InitialCovariance::Matrix(m) => {
                    let n = (m.len() as f64).sqrt().round() as usize;
                    Ok(PyList::new(py, m.chunks(n.max(1)).map(|r| r.to_vec()))?.into_any())
                }
            })
            .collect::<PyResult<Vec<_>>>()?;
    d.set_item("p0", p0)?;
    d.set_item("trace_max", s.trace_max.clone())?;
    let st = c.state();
    d.set_item("counter", st.counter)?;
    d.set_item("adapt", st.adapt)?;
    d.set_item("held", st.held.clone())?;
    d.set_item("y_ring", ring_state(py, &st.y_ring)?)?;
    d.set_item("u_ring", ring_state(py, &st.u_ring)?)?;
    d.set_item("e_ring", ring_state(py, &st.e_ring)?)?;
    match &st.solution {
        Some(sol) => d.set_item("solution", solution_state(py, sol)?)?,
        None => d.set_item("solution", py.None())?,
    }
    let rls = st
        .rls
        .iter()
        .map(|r| rls_state(py, r))
        .collect::<PyResult<Vec<_>>>()?;
    d.set_item("rls", rls)?;
    let o = PyDict::new(py);
    o.set_item("err_ms", st.outliers.err_ms.clone())?;
    o.set_item("err_n", st.outliers.err_n.clone())?;
    o.set_item("err_run", st.outliers.err_run.clone())?;
    o.set_item("rejected", st.outliers.rejected.clone())?;
    o.set_item("n_outliers", st.outliers.n_outliers)?;
    d.set_item("outliers", o)?;
    Ok(d)
}

/// The outlier statistics of a controller state (see `controller_state`).
fn outliers_from_state(obj: &Bound<'_, PyAny>) -> PyResult<OutlierState> {
    let d = obj
        .downcast::<PyDict>()
        .map_err(|_| setting_type_err("state outliers is not a dict".into()))?;
    let counts = |name: &str| -> PyResult<Vec<u32>> {
        state_item(d, name)?
            .extract::<Vec<u32>>()
            .map_err(|_| setting_err(format!("state outliers {name} is not a list of counts")))
    };
    Ok(OutlierState {
        err_ms: arr1(&state_item(d, "err_ms")?, "err_ms", None)?,
        err_n: counts("err_n")?,
        err_run: counts("err_run")?,
        rejected: state_item(d, "rejected")?
            .extract::<Vec<bool>>()
            .map_err(|_| setting_err("state outliers rejected is not a list of bools".into()))?,
        n_outliers: count_arg(&state_item(d, "n_outliers")?, "n_outliers")? as u64,
    })
}

fn controller_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Controller> {
    let d = state_dict(obj, "NampcKernel")?;
    let structs = structures_from_state(&state_item(&d, "structures")?)?;
    let first = structs
        .first()
        .ok_or_else(|| setting_err("state structures is empty".into()))?;
    let (no, ni) = (first.n_outputs(), first.n_inputs());
    let sizes: Vec<usize> = structs.iter().map(Structure::n_params).collect();
    let settings_obj = state_item(&d, "settings")?;
    let settings_d = settings_obj
        .downcast::<PyDict>()
        .map_err(|_| setting_type_err("state settings is not a dict".into()))?;
    let settings = ControllerSettings {
        nampc: nampc_settings_from_state(settings_d, no, ni)?,
        decimation: count_arg(&state_item(&d, "decimation")?, "decimation")?,
        forgetting: float_arg(&state_item(&d, "forgetting")?, "forgetting")?,
        p0: p0_list(Some(&state_item(&d, "p0")?), &sizes)?,
        trace_max: trace_max_list(Some(&state_item(&d, "trace_max")?), sizes.len())?,
        adapt: bool_arg(&state_item(&d, "adapt")?, "adapt")?,
    };
    let rls_obj = state_item(&d, "rls")?;
    let rls = rls_obj
        .try_iter()
        .map_err(|_| setting_type_err("state rls is not a list".into()))?
        .map(|item| rls_from_state(&item?))
        .collect::<PyResult<Vec<Rls>>>()?;
    let thetas: Vec<&[f64]> = rls.iter().map(|r| r.theta()).collect();
    let mut ctrl = Controller::new(structs, &thetas, settings).py()?;
    let solution = state_item(&d, "solution")?;
    let state = ControllerState {
        counter: {
            let c = int_arg(&state_item(&d, "counter")?, "counter")?;
            u64::try_from(c).map_err(|_| setting_err(format!("counter is {c}, expected >= 0")))?
        },
        adapt: bool_arg(&state_item(&d, "adapt")?, "adapt")?,
        held: arr1(&state_item(&d, "held")?, "held", None)?,
        y_ring: ring_from_state(&state_item(&d, "y_ring")?, "y history")?,
        u_ring: ring_from_state(&state_item(&d, "u_ring")?, "u history")?,
        e_ring: ring_from_state(&state_item(&d, "e_ring")?, "e history")?,
        solution: if solution.is_none() {
            None
        } else {
            Some(solution_from_state(&solution)?)
        },
        rls,
        outliers: outliers_from_state(&state_item(&d, "outliers")?)?,
    };
    ctrl.restore_state(state).py()?;
    Ok(ctrl)
}

// ---------------------------------------------------------------- module

/// Compiled core of tlfm-rs: NARMAX structures and systems, recursive least squares, the NAMPC
/// step and the streaming NAMPC controller. Histories are 2-D float arrays, rows = time (oldest
/// first), columns = channels; errors are the classes of ``tlfm_rs.errors``.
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
