//! Python values in (scalars, arrays, settings) and numpy arrays out.

use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyComplex, PyDict, PyFloat, PyInt, PyString};

use super::errors::*;

// ---------------------------------------------------------------- scalars in

pub(super) fn type_name(obj: &Bound<'_, PyAny>) -> String {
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
pub(super) fn is_scalar(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    Ok(obj.is_instance_of::<PyFloat>()
        || obj.is_instance_of::<PyInt>()
        || obj.is_instance_of::<PyComplex>()
        || numpy_scalar_kind(obj)?.is_some())
}

/// A real number: a Python float or int (not a bool), or a numpy integer/float scalar.
pub(super) fn float_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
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
pub(super) fn int_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<i64> {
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
pub(super) fn count_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    nonneg(int_arg(obj, name)?, name)
}

/// A non-negative integer setting with a default (`None` or absent: the default).
pub(super) fn count_or(
    obj: Option<&Bound<'_, PyAny>>,
    name: &str,
    default: usize,
) -> PyResult<usize> {
    match obj {
        Some(o) if !o.is_none() => count_arg(o, name),
        _ => Ok(default),
    }
}

/// A real setting with a default (`None` or absent: the default).
pub(super) fn float_or(obj: Option<&Bound<'_, PyAny>>, name: &str, default: f64) -> PyResult<f64> {
    match obj {
        Some(o) if !o.is_none() => float_arg(o, name),
        _ => Ok(default),
    }
}

/// A bool setting with a default (`None` or absent: the default).
pub(super) fn bool_or(obj: Option<&Bound<'_, PyAny>>, name: &str, default: bool) -> PyResult<bool> {
    match obj {
        Some(o) if !o.is_none() => bool_arg(o, name),
        _ => Ok(default),
    }
}

/// A bool: Python `True`/`False` or a numpy bool (not an int).
pub(super) fn bool_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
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
pub(super) fn str_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<String> {
    match obj.downcast::<PyString>() {
        Ok(s) => Ok(s.to_cow()?.into_owned()),
        Err(_) => Err(setting_type_err(format!(
            "{name} is of type {}, expected a str",
            type_name(obj)
        ))),
    }
}

/// A list (any iterable but a str) of strings.
pub(super) fn str_list_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<String>> {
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

pub(super) fn fmt_shape(shape: &[usize]) -> String {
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
pub(super) fn read_array(
    obj: &Bound<'_, PyAny>,
    name: &str,
    out: &mut Vec<f64>,
) -> PyResult<Vec<usize>> {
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
pub(super) fn arr1(obj: &Bound<'_, PyAny>, name: &str, len: Option<usize>) -> PyResult<Vec<f64>> {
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
pub(super) fn arr2(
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
pub(super) fn per_channel(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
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
pub(super) fn thetas_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vec<f64>>> {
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
pub(super) type Histories = (Vec<f64>, Vec<f64>, Vec<f64>, usize);

/// Histories with the same number of rows. Returns (y, u, e, rows).
pub(super) fn histories(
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

// ---------------------------------------------------------------- keyword arguments

/// The keyword-only arguments of one call (its `**kwargs`), taken by name: the bindings with
/// many settings declare them this way instead of one Rust parameter each, and keep the
/// Python signature (`text_signature`) of named keyword-only parameters. Each
/// [`Kwargs::take`] removes one name; [`Kwargs::finish`] refuses whatever is left with the
/// `TypeError` Python raises for an unknown keyword.
pub(super) struct Kwargs<'py> {
    /// The function as Python names it in a `TypeError`, e.g. `"Nampc()"`.
    func: &'static str,
    /// A copy of the caller's keywords (not yet taken).
    dict: Option<Bound<'py, PyDict>>,
}

impl<'py> Kwargs<'py> {
    pub(super) fn new(func: &'static str, kwargs: Option<&Bound<'py, PyDict>>) -> PyResult<Self> {
        let dict = kwargs.map(|d| d.copy()).transpose()?;
        Ok(Kwargs { func, dict })
    }

    /// The value given for `name` (`None` when it was not given).
    pub(super) fn take(&mut self, name: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
        let Some(d) = &self.dict else {
            return Ok(None);
        };
        let v = d.get_item(name)?;
        if v.is_some() {
            d.del_item(name)?;
        }
        Ok(v)
    }

    /// The value given for the required keyword `name`.
    pub(super) fn required(&mut self, name: &str) -> PyResult<Bound<'py, PyAny>> {
        self.take(name)?.ok_or_else(|| {
            PyTypeError::new_err(format!(
                "{} missing 1 required keyword-only argument: '{name}'",
                self.func
            ))
        })
    }

    /// Refuse the keywords no `take` asked for.
    pub(super) fn finish(self) -> PyResult<()> {
        if let Some((key, _)) = self.dict.as_ref().and_then(|d| d.iter().next()) {
            return Err(PyTypeError::new_err(format!(
                "{} got an unexpected keyword argument {}",
                self.func,
                key.repr()?
            )));
        }
        Ok(())
    }
}

pub(super) fn blocks_arg(blocks: Option<&Bound<'_, PyAny>>, moves: usize) -> PyResult<Vec<usize>> {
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
pub(super) const GIL_WORK: usize = 20_000;

/// Run `f` without the GIL when `release` (long computations), with it otherwise.
pub(super) fn release_if<T: Send>(
    py: Python<'_>,
    release: bool,
    f: impl FnOnce() -> T + Send,
) -> T {
    if release {
        py.allow_threads(f)
    } else {
        f()
    }
}

/// `NonFiniteError` when a computation on finite inputs overflowed to inf or NaN.
pub(super) fn finite_out(what: &str, values: &[f64]) -> PyResult<()> {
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

pub(super) fn out1<'py>(py: Python<'py>, data: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, data)
}

pub(super) fn out2<'py>(
    py: Python<'py>,
    data: &[f64],
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = PyArray1::from_slice(py, data);
    a.reshape([rows, cols])
}

pub(super) fn out3<'py>(
    py: Python<'py>,
    data: &[f64],
    d0: usize,
    d1: usize,
    d2: usize,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let a = PyArray1::from_slice(py, data);
    a.reshape([d0, d1, d2])
}
