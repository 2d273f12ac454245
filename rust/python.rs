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

use crate::controller::{Controller, ControllerSettings};
use crate::error::CoreError;
use crate::nampc::{Nampc, NampcSettings, Solution};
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
            .map_err(|e| PyValueError::new_err(format!("{name} cannot be read: {e}")))?;
        let shape = ro.shape().to_vec();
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
        let sys = &self.inner;
        let (no, ni) = (sys.n_outputs(), sys.n_inputs());
        let (yv, n, _) = arr2(y, "y", None, Some(no))?;
        let (uv, _, _) = arr2(u, "u", Some(n), Some(ni))?;
        let ev = match e {
            Some(e) => arr2(e, "e", Some(n), Some(no))?.0,
            None => vec![0.0; n * no],
        };
        let blocks = sys.regressor_matrices(&yv, &uv, &ev, n).py()?;
        blocks
            .into_iter()
            .zip(sys.structures())
            .map(|((phi, target), s)| {
                let rows = target.len();
                Ok((out2(py, &phi, rows, s.n_params())?, out1(py, &target)))
            })
            .collect()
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

// ---------------------------------------------------------------- Nampc

/// Read the NAMPC keyword settings (per-channel values: a float or a sequence).
#[allow(clippy::too_many_arguments)]
fn nampc_settings(
    no: usize,
    ni: usize,
    horizon: i64,
    moves: i64,
    blocks: Option<Vec<i64>>,
    q: Option<&Bound<'_, PyAny>>,
    r_u: Option<&Bound<'_, PyAny>>,
    r_du: Option<&Bound<'_, PyAny>>,
    u_min: Option<&Bound<'_, PyAny>>,
    u_max: Option<&Bound<'_, PyAny>>,
    du_max: Option<&Bound<'_, PyAny>>,
    gn_iterations: i64,
) -> PyResult<NampcSettings> {
    let mut s = NampcSettings::defaults(no, ni);
    s.horizon = nonneg(horizon, "horizon")?;
    let moves = nonneg(moves, "moves")?;
    s.blocks = blocks_arg(blocks, moves)?;
    if s.blocks.len() != moves {
        return Err(setting_err(format!(
            "blocks has {} entries, expected moves = {moves}",
            s.blocks.len()
        )));
    }
    let pick = |o: Option<&Bound<'_, PyAny>>, name: &str, n: usize, dflt: &Vec<f64>| match o {
        Some(v) => per_channel(v, name, n),
        None => Ok(dflt.clone()),
    };
    s.q = pick(q, "q", no, &s.q)?;
    s.r_u = pick(r_u, "r_u", ni, &s.r_u)?;
    s.r_du = pick(r_du, "r_du", ni, &s.r_du)?;
    s.u_min = pick(u_min, "u_min", ni, &s.u_min)?;
    s.u_max = pick(u_max, "u_max", ni, &s.u_max)?;
    s.du_max = pick(du_max, "du_max", ni, &s.du_max)?;
    s.gn_iterations = nonneg(gn_iterations, "gn_iterations")?;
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

/// The NAMPC step on a NarmaxSystem.
#[pyclass(name = "Nampc", module = "tlfm_rs._core")]
pub struct PyNampc {
    inner: Nampc,
    solution: Solution,
}

#[pymethods]
impl PyNampc {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (system, *, horizon = 30, moves = 3, blocks = None, q = None, r_u = None, r_du = None, u_min = None, u_max = None, du_max = None, gn_iterations = 1))]
    fn new(
        system: &Bound<'_, PySystem>,
        horizon: i64,
        moves: i64,
        blocks: Option<Vec<i64>>,
        q: Option<&Bound<'_, PyAny>>,
        r_u: Option<&Bound<'_, PyAny>>,
        r_du: Option<&Bound<'_, PyAny>>,
        u_min: Option<&Bound<'_, PyAny>>,
        u_max: Option<&Bound<'_, PyAny>>,
        du_max: Option<&Bound<'_, PyAny>>,
        gn_iterations: i64,
    ) -> PyResult<Self> {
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
        let inner = Nampc::new(sys, settings).py()?;
        let solution = inner.new_solution();
        Ok(PyNampc { inner, solution })
    }

    /// One NAMPC step: y_hist, e_hist end at k, u_hist at k-1; reference (Np, n_outputs).
    fn solve(
        &mut self,
        py: Python<'_>,
        thetas: &Bound<'_, PyAny>,
        y_hist: &Bound<'_, PyAny>,
        u_hist: &Bound<'_, PyAny>,
        e_hist: &Bound<'_, PyAny>,
        reference: &Bound<'_, PyAny>,
    ) -> PyResult<Py<PySolution>> {
        let (no, ni) = (
            self.inner.system().n_outputs(),
            self.inner.system().n_inputs(),
        );
        let np = self.inner.settings().horizon;
        let th = thetas_arg(thetas, "thetas")?;
        let (y, u, e, rows) = histories(y_hist, u_hist, e_hist, no, ni)?;
        let (r, _, _) = arr2(reference, "reference", Some(np), Some(no))?;
        let inner = &mut self.inner;
        let solution = &mut self.solution;
        py.allow_threads(|| inner.solve(&th, &y, &u, &e, rows, &r, solution))
            .py()?;
        solution_obj(py, &self.solution, ni, no)
    }

    #[getter]
    fn system(&self) -> PySystem {
        PySystem {
            inner: self.inner.system().clone(),
        }
    }
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.settings().horizon
    }
    #[getter]
    fn moves(&self) -> usize {
        self.inner.settings().moves()
    }
    #[getter]
    fn blocks(&self) -> Vec<usize> {
        self.inner.settings().blocks.clone()
    }
    #[getter]
    fn q(&self) -> Vec<f64> {
        self.inner.settings().q.clone()
    }
    #[getter]
    fn r_u(&self) -> Vec<f64> {
        self.inner.settings().r_u.clone()
    }
    #[getter]
    fn r_du(&self) -> Vec<f64> {
        self.inner.settings().r_du.clone()
    }
    #[getter]
    fn u_min(&self) -> Vec<f64> {
        self.inner.settings().u_min.clone()
    }
    #[getter]
    fn u_max(&self) -> Vec<f64> {
        self.inner.settings().u_max.clone()
    }
    #[getter]
    fn du_max(&self) -> Vec<f64> {
        self.inner.settings().du_max.clone()
    }
    #[getter]
    fn gn_iterations(&self) -> usize {
        self.inner.settings().gn_iterations
    }
    fn __repr__(&self) -> String {
        let s = self.inner.settings();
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
    let Some(obj) = obj else {
        return Ok(vec![InitialCovariance::Scalar(100.0); sizes.len()]);
    };
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(vec![InitialCovariance::Scalar(v); sizes.len()]);
    }
    let items: Vec<Bound<'_, PyAny>> = obj
        .try_iter()
        .map_err(|_| PyTypeError::new_err("p0 must be a float or a list (one entry per model)"))?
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
        .map(|(i, (it, &n))| {
            if let Ok(v) = it.extract::<f64>() {
                Ok(InitialCovariance::Scalar(v))
            } else {
                let (m, _, _) = arr2(it, &format!("p0[{i}]"), Some(n), Some(n))?;
                Ok(InitialCovariance::Matrix(m))
            }
        })
        .collect()
}

fn trace_max_list(obj: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Vec<Option<f64>>> {
    let Some(obj) = obj else {
        return Ok(vec![None; n]);
    };
    if obj.is_none() {
        return Ok(vec![None; n]);
    }
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(vec![Some(v); n]);
    }
    let v: Vec<Option<f64>> = obj.extract().map_err(|_| {
        PyTypeError::new_err("trace_max must be None, a float or a list of floats/None")
    })?;
    if v.len() != n {
        return Err(shape_err(format!(
            "trace_max has {} entries, expected {n} (one per model)",
            v.len()
        )));
    }
    Ok(v)
}

/// The streaming NAMPC controller (RLS + NAMPC, decimated, input held in between).
#[pyclass(name = "NampcController", module = "tlfm_rs._core")]
pub struct PyController {
    inner: Controller,
    y: Vec<f64>,
    reference: Vec<f64>,
}

impl PyController {
    fn dims(&self) -> (usize, usize) {
        let s = self.inner.system();
        (s.n_outputs(), s.n_inputs())
    }
}

#[pymethods]
impl PyController {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (structures, thetas, *, horizon = 30, moves = 3, blocks = None, q = None, r_u = None, r_du = None, u_min = None, u_max = None, du_max = None, gn_iterations = 1, decimation = 10, forgetting = 0.998, p0 = None, trace_max = None, adapt = true))]
    fn new(
        structures: &Bound<'_, PyAny>,
        thetas: &Bound<'_, PyAny>,
        horizon: i64,
        moves: i64,
        blocks: Option<Vec<i64>>,
        q: Option<&Bound<'_, PyAny>>,
        r_u: Option<&Bound<'_, PyAny>>,
        r_du: Option<&Bound<'_, PyAny>>,
        u_min: Option<&Bound<'_, PyAny>>,
        u_max: Option<&Bound<'_, PyAny>>,
        du_max: Option<&Bound<'_, PyAny>>,
        gn_iterations: i64,
        decimation: i64,
        forgetting: f64,
        p0: Option<&Bound<'_, PyAny>>,
        trace_max: Option<&Bound<'_, PyAny>>,
        adapt: bool,
    ) -> PyResult<Self> {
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
            decimation: nonneg(decimation, "decimation")?,
            forgetting,
            p0: p0_list(p0, &sizes)?,
            trace_max: trace_max_list(trace_max, sizes.len())?,
            adapt,
        };
        let inner = Controller::new(structs, &th, settings).py()?;
        Ok(PyController {
            inner,
            y: Vec::with_capacity(no),
            reference: Vec::new(),
        })
    }

    /// Fill the history with y0 / u0 (default 0), zero errors; counter = 0; hold u0.
    #[pyo3(signature = (y0, u0 = None))]
    fn reset(&mut self, y0: &Bound<'_, PyAny>, u0: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let (no, ni) = self.dims();
        let y0 = arr1(y0, "y0", Some(no))?;
        let u0 = u0.map(|u| arr1(u, "u0", Some(ni))).transpose()?;
        self.inner.reset(&y0, u0.as_deref()).py()
    }

    /// One 1 ms tick: y (n_outputs,), reference (Np, n_outputs). Returns the held input.
    fn tick<'py>(
        &mut self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (no, _) = self.dims();
        let np = self.inner.settings().nampc.horizon;
        let shape = read_array(y, "y", &mut self.y)?;
        if shape.len() != 1 || shape[0] != no {
            return Err(shape_err(format!(
                "y has shape {}, expected ({no},)",
                fmt_shape(&shape)
            )));
        }
        let shape = read_array(reference, "reference", &mut self.reference)?;
        if shape.len() != 2 || shape[0] != np || shape[1] != no {
            return Err(shape_err(format!(
                "reference has shape {}, expected ({np}, {no})",
                fmt_shape(&shape)
            )));
        }
        let held = self.inner.tick(&self.y, &self.reference).py()?;
        Ok(out1(py, held))
    }

    /// The a-priori one-step errors (n_outputs,) the next model step would compute for the
    /// measurement y (history ending at the previous model step, current estimates). Changes
    /// no state.
    fn prediction_errors<'py>(
        &mut self,
        py: Python<'py>,
        y: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (no, _) = self.dims();
        let shape = read_array(y, "y", &mut self.y)?;
        if shape.len() != 1 || shape[0] != no {
            return Err(shape_err(format!(
                "y has shape {}, expected ({no},)",
                fmt_shape(&shape)
            )));
        }
        let errors = self.inner.prediction_errors(&self.y).py()?;
        Ok(out1(py, errors))
    }

    /// Replace the parameter estimates; optionally also the covariances.
    #[pyo3(signature = (thetas, *, p0 = None))]
    fn set_thetas(
        &mut self,
        thetas: &Bound<'_, PyAny>,
        p0: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let th = thetas_arg(thetas, "thetas")?;
        let sizes = self.inner.system().n_params();
        let p0 = match p0 {
            Some(p) => Some(p0_list(Some(p), &sizes)?),
            None => None,
        };
        self.inner.set_thetas(&th, p0).py()
    }

    #[getter]
    fn thetas<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray1<f64>>> {
        self.inner
            .rls()
            .iter()
            .map(|r| out1(py, r.theta()))
            .collect()
    }
    #[getter]
    fn covariances<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<f64>>>> {
        self.inner
            .rls()
            .iter()
            .map(|r| out2(py, r.covariance(), r.n_params(), r.n_params()))
            .collect()
    }
    #[getter]
    fn last_solution(&self, py: Python<'_>) -> PyResult<Option<Py<PySolution>>> {
        let (no, ni) = self.dims();
        self.inner
            .last_solution()
            .map(|s| solution_obj(py, s, ni, no))
            .transpose()
    }
    #[getter]
    fn counter(&self) -> u64 {
        self.inner.counter()
    }
    #[getter]
    fn decimation(&self) -> usize {
        self.inner.settings().decimation
    }
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.settings().nampc.horizon
    }
    #[getter]
    fn moves(&self) -> usize {
        self.inner.settings().nampc.moves()
    }
    #[getter]
    fn held_input<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.held_input())
    }
    #[getter]
    fn adapt(&self) -> bool {
        self.inner.adapt()
    }
    #[setter]
    fn set_adapt(&mut self, adapt: bool) {
        self.inner.set_adapt(adapt);
    }
    #[getter]
    fn n_outputs(&self) -> usize {
        self.dims().0
    }
    #[getter]
    fn n_inputs(&self) -> usize {
        self.dims().1
    }
    #[getter]
    fn system(&self) -> PySystem {
        PySystem {
            inner: self.inner.system().clone(),
        }
    }
    fn __repr__(&self) -> String {
        let s = self.inner.settings();
        format!(
            "NampcController(horizon={}, moves={}, decimation={}, forgetting={}, adapt={}, counter={})",
            s.nampc.horizon,
            s.nampc.moves(),
            s.decimation,
            s.forgetting,
            s.adapt,
            self.inner.counter()
        )
    }
}

// ---------------------------------------------------------------- module

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<PyStructure>()?;
    m.add_class::<PySystem>()?;
    m.add_class::<PyRls>()?;
    m.add_function(wrap_pyfunction!(py_batch_least_squares, m)?)?;
    m.add_class::<PyNampc>()?;
    m.add_class::<PySolution>()?;
    m.add_class::<PyController>()?;
    Ok(())
}
