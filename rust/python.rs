//! Thin pyo3 bindings: copy inputs into owned Rust values, call the kernels, return numpy
//! arrays. Errors become the classes of `tlfm_rs.errors`; no panic reaches Python.

use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyDict, PyList, PyTuple, PyType};

use crate::error::CoreError;
use crate::narmax::{Structure, System, Target};
use crate::rls::{batch_least_squares, InitialCovariance, Rls};

// ---------------------------------------------------------------- errors

static ERROR_CLASSES: GILOnceCell<[Py<PyType>; 4]> = GILOnceCell::new();

fn error_classes(py: Python<'_>) -> PyResult<&'static [Py<PyType>; 4]> {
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
        ])
    })
}

fn to_py(e: CoreError) -> PyErr {
    Python::with_gil(|py| {
        let idx = match e {
            CoreError::Shape(_) => 0,
            CoreError::NonFinite(_) => 1,
            CoreError::Setting(_) => 2,
            CoreError::Solver(_) => 3,
        };
        let msg = e.message().to_string();
        match error_classes(py) {
            Ok(classes) => PyErr::from_type(classes[idx].bind(py).clone(), msg),
            Err(_) => PyValueError::new_err(msg),
        }
    })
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
    to_py(CoreError::Shape(msg))
}

fn setting_err(msg: String) -> PyErr {
    to_py(CoreError::Setting(msg))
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
        let ro: PyReadonlyArrayDyn<'_, f64> = arr
            .try_readonly()
            .map_err(|e| PyValueError::new_err(format!("{name} cannot be read: {e}")))?;
        let shape = ro.shape().to_vec();
        if ro.is_c_contiguous() {
            if let Ok(s) = ro.as_slice() {
                out.extend_from_slice(s);
                return Ok(shape);
            }
        }
        out.extend(ro.as_array().iter().copied());
        return Ok(shape);
    }
    let py = obj.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", "float64")?;
    let converted = np
        .call_method("asarray", (obj,), Some(&kwargs))
        .map_err(|e| PyTypeError::new_err(format!("{name} is not an array of numbers: {e}")))?;
    let arr = converted
        .downcast::<PyArrayDyn<f64>>()
        .map_err(|_| PyTypeError::new_err(format!("{name} is not an array of numbers")))?;
    let ro = arr
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("{name} cannot be read: {e}")))?;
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
#[allow(dead_code)]
fn per_channel(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(vec![v; n]);
    }
    arr1(obj, name, Some(n))
}

/// A list of 1-D arrays (one per structure).
fn thetas_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vec<f64>>> {
    let mut out = Vec::new();
    let iter = obj
        .try_iter()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a list of 1-D arrays")))?;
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

fn blocks_arg(blocks: Option<Vec<i64>>, moves: usize) -> PyResult<Vec<usize>> {
    match blocks {
        None => Ok(vec![1; moves]),
        Some(b) => b
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                if v >= 1 {
                    Ok(v as usize)
                } else {
                    Err(setting_err(format!(
                        "blocks[{i}] is {v}, expected block lengths >= 1"
                    )))
                }
            })
            .collect(),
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
    #[pyo3(signature = (terms, *, output, n_outputs = 2, n_inputs = 2, target = "increment"))]
    fn new(
        terms: Vec<String>,
        output: i64,
        n_outputs: i64,
        n_inputs: i64,
        target: &str,
    ) -> PyResult<Self> {
        let target = Target::parse(target).py()?;
        let inner = Structure::from_names(
            &terms,
            nonneg(output, "output")?,
            nonneg(n_outputs, "n_outputs")?,
            nonneg(n_inputs, "n_inputs")?,
            target,
        )
        .py()?;
        Ok(PyStructure { inner })
    }

    /// The paper's eq. (25) structure (level target).
    #[staticmethod]
    #[pyo3(signature = (output, *, ny = 2, nu = 2, ne = 1, n_outputs = 2, n_inputs = 2))]
    fn paper(
        output: i64,
        ny: i64,
        nu: i64,
        ne: i64,
        n_outputs: i64,
        n_inputs: i64,
    ) -> PyResult<Self> {
        let inner = Structure::paper(
            nonneg(output, "output")?,
            nonneg(ny, "ny")?,
            nonneg(nu, "nu")?,
            nonneg(ne, "ne")?,
            nonneg(n_outputs, "n_outputs")?,
            nonneg(n_inputs, "n_inputs")?,
        )
        .py()?;
        Ok(PyStructure { inner })
    }

    /// The increment form (target y(t) - y(t-1)).
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (output, *, ny = 2, nu = 2, ne = 0, nonlinear = false, cross = true, n_outputs = 2, n_inputs = 2))]
    fn increment(
        output: i64,
        ny: i64,
        nu: i64,
        ne: i64,
        nonlinear: bool,
        cross: bool,
        n_outputs: i64,
        n_inputs: i64,
    ) -> PyResult<Self> {
        let inner = Structure::increment(
            nonneg(output, "output")?,
            nonneg(ny, "ny")?,
            nonneg(nu, "nu")?,
            nonneg(ne, "ne")?,
            nonlinear,
            cross,
            nonneg(n_outputs, "n_outputs")?,
            nonneg(n_inputs, "n_inputs")?,
        )
        .py()?;
        Ok(PyStructure { inner })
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
        let s = &self.inner;
        let (y, u, e, rows) = histories(y_hist, u_hist, e_hist, s.n_outputs(), s.n_inputs())?;
        let mut phi = vec![0.0; s.n_params()];
        s.regressor(&y, &u, &e, rows, &mut phi).py()?;
        Ok(out1(py, &phi))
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
        start: Option<i64>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let s = &self.inner;
        let (yv, n, _) = arr2(y, "y", None, Some(s.n_outputs()))?;
        let (uv, _, _) = arr2(u, "u", Some(n), Some(s.n_inputs()))?;
        let ev = match e {
            Some(e) => arr2(e, "e", Some(n), Some(s.n_outputs()))?.0,
            None => vec![0.0; n * s.n_outputs()],
        };
        let start = match start {
            Some(v) => nonneg(v, "start")?,
            None => s.max_lag(),
        };
        let (phi, target) = s.regressor_matrix(&yv, &uv, &ev, n, start).py()?;
        let rows = target.len();
        Ok((out2(py, &phi, rows, s.n_params())?, out1(py, &target)))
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
        .map_err(|_| PyTypeError::new_err("structures must be a list of NarmaxStructure"))?;
    let mut out = Vec::new();
    for (i, item) in iter.enumerate() {
        let item = item?;
        let s = item.downcast::<PyStructure>().map_err(|_| {
            PyTypeError::new_err(format!("structures[{i}] is not a NarmaxStructure"))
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
        let inner = System::new(structures_arg(structures)?).py()?;
        Ok(PySystem { inner })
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
        let sys = &self.inner;
        let th = thetas_arg(thetas, "thetas")?;
        let (y, u, e, rows) = histories(y_hist, u_hist, e_hist, sys.n_outputs(), sys.n_inputs())?;
        let (uf, np, _) = arr2(u_future, "u_future", None, Some(sys.n_inputs()))?;
        let yhat = sys.predict(&th, &y, &u, &e, rows, &uf, np).py()?;
        out2(py, &yhat, np, sys.n_outputs())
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
        horizon: i64,
        blocks: Option<Vec<i64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>)> {
        let sys = &self.inner;
        let th = thetas_arg(thetas, "thetas")?;
        let (y, u, e, rows) = histories(y_hist, u_hist, e_hist, sys.n_outputs(), sys.n_inputs())?;
        let (duv, _, nc) = arr2(du, "du", Some(sys.n_inputs()), None)?;
        let blocks = blocks_arg(blocks, nc)?;
        if blocks.len() != nc {
            return Err(shape_err(format!(
                "blocks has {} entries, expected {nc} (columns of du)",
                blocks.len()
            )));
        }
        let np = nonneg(horizon, "horizon")?;
        let (yhat, jac) = sys
            .predict_moves(&th, &y, &u, &e, rows, &duv, np, &blocks)
            .py()?;
        let no = sys.n_outputs();
        Ok((
            out2(py, &yhat, np, no)?,
            out3(py, &jac, np, no, sys.n_inputs() * nc)?,
        ))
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

fn p0_arg(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<InitialCovariance> {
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(InitialCovariance::Scalar(v));
    }
    let (m, _, _) = arr2(obj, "p0", Some(n), Some(n))?;
    Ok(InitialCovariance::Matrix(m))
}

/// Recursive least squares with forgetting and a trace bound.
#[pyclass(name = "Rls", module = "tlfm_rs._core")]
pub struct PyRls {
    inner: Rls,
    phi: Vec<f64>,
}

#[pymethods]
impl PyRls {
    #[new]
    #[pyo3(signature = (n_params, *, forgetting = 0.998, p0 = None, trace_max = None, theta0 = None))]
    fn new(
        n_params: i64,
        forgetting: f64,
        p0: Option<&Bound<'_, PyAny>>,
        trace_max: Option<f64>,
        theta0: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let n = nonneg(n_params, "n_params")?;
        let p0 = match p0 {
            Some(p) => p0_arg(p, n)?,
            None => InitialCovariance::Scalar(100.0),
        };
        let theta0 = theta0.map(|t| arr1(t, "theta0", Some(n))).transpose()?;
        let inner = Rls::new(n, forgetting, p0, trace_max, theta0).py()?;
        Ok(PyRls {
            inner,
            phi: Vec::new(),
        })
    }

    /// One update; returns the a-priori error y - phi^T theta.
    fn update(&mut self, phi: &Bound<'_, PyAny>, y: f64) -> PyResult<f64> {
        let shape = read_array(phi, "phi", &mut self.phi)?;
        if shape.len() != 1 {
            return Err(shape_err(format!(
                "phi has shape {}, expected a 1-D array",
                fmt_shape(&shape)
            )));
        }
        self.inner.update(&self.phi, y).py()
    }

    /// phi^T theta.
    fn predict(&self, phi: &Bound<'_, PyAny>) -> PyResult<f64> {
        let phi = arr1(phi, "phi", None)?;
        self.inner.predict(&phi).py()
    }

    #[getter]
    fn theta<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.theta())
    }
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.inner.n_params();
        out2(py, self.inner.covariance(), n, n)
    }
    #[getter]
    fn forgetting(&self) -> f64 {
        self.inner.forgetting()
    }
    #[getter]
    fn trace_max(&self) -> f64 {
        self.inner.trace_max()
    }
    #[getter]
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    #[getter]
    fn n_updates(&self) -> u64 {
        self.inner.n_updates()
    }

    fn __repr__(&self) -> String {
        format!(
            "Rls(n_params={}, forgetting={}, trace_max={}, n_updates={})",
            self.inner.n_params(),
            self.inner.forgetting(),
            self.inner.trace_max(),
            self.inner.n_updates()
        )
    }
}

/// Solve (Phi^T Phi + ridge I) theta = Phi^T y (min-norm least squares by SVD when ridge == 0).
#[pyfunction(name = "batch_least_squares")]
#[pyo3(signature = (phi, y, *, ridge = 0.0))]
fn py_batch_least_squares<'py>(
    py: Python<'py>,
    phi: &Bound<'py, PyAny>,
    y: &Bound<'py, PyAny>,
    ridge: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (p, rows, n) = arr2(phi, "phi", None, None)?;
    let yv = arr1(y, "y", Some(rows))?;
    let th = py
        .allow_threads(|| batch_least_squares(&p, rows, n, &yv, ridge))
        .py()?;
    Ok(out1(py, &th))
}

// ---------------------------------------------------------------- module

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<PyStructure>()?;
    m.add_class::<PySystem>()?;
    m.add_class::<PyRls>()?;
    m.add_function(wrap_pyfunction!(py_batch_least_squares, m)?)?;
    Ok(())
}
