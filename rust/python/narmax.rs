//! `NarmaxStructure` and `NarmaxSystem`.

use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use crate::narmax::{History, IncrementSpec, PaperSpec, PolynomialSpec, Structure, System, Target};

use super::convert::*;
use super::errors::*;

/// The predictions `(Np, n_outputs)` and Jacobian `(Np, n_outputs, n_decisions)` of
/// `predict_moves`.
type PredictionsAndJacobian<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>);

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
            let output = count_arg(output, "output")?;
            let d = PaperSpec::default();
            let spec = PaperSpec {
                ny: count_or(ny, "ny", d.ny)?,
                nu: count_or(nu, "nu", d.nu)?,
                ne: count_or(ne, "ne", d.ne)?,
                n_outputs: count_or(n_outputs, "n_outputs", d.n_outputs)?,
                n_inputs: count_or(n_inputs, "n_inputs", d.n_inputs)?,
            };
            let inner = Structure::paper(output, spec).py()?;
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
            let output = count_arg(output, "output")?;
            let spec = PolynomialSpec {
                ny: count_arg(ny, "ny")?,
                nu: count_arg(nu, "nu")?,
                degree: count_arg(degree, "degree")?,
                n_outputs: count_or(n_outputs, "n_outputs", 1)?,
                n_inputs: count_or(n_inputs, "n_inputs", 1)?,
                target,
            };
            let inner = Structure::polynomial(output, spec).py()?;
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
    #[pyo3(signature = (output, **kwargs), text_signature = "(output, *, ny=2, nu=2, ne=0, nonlinear=False, cross=True, n_outputs=2, n_inputs=2)")]
    fn increment(output: &Bound<'_, PyAny>, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        guard(|| {
            let output = count_arg(output, "output")?;
            let mut kw = Kwargs::new("increment()", kwargs)?;
            let d = IncrementSpec::default();
            let mut count = |name, default| count_or(kw.take(name)?.as_ref(), name, default);
            let (ny, nu, ne) = (count("ny", d.ny)?, count("nu", d.nu)?, count("ne", d.ne)?);
            let (n_outputs, n_inputs) = (
                count("n_outputs", d.n_outputs)?,
                count("n_inputs", d.n_inputs)?,
            );
            let nonlinear = bool_or(kw.take("nonlinear")?.as_ref(), "nonlinear", d.nonlinear)?;
            let cross = bool_or(kw.take("cross")?.as_ref(), "cross", d.cross)?;
            kw.finish()?;
            let spec = IncrementSpec {
                ny,
                nu,
                ne,
                nonlinear,
                cross,
                n_outputs,
                n_inputs,
            };
            let inner = Structure::increment(output, spec).py()?;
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
            s.regressor(
                History {
                    y: &y,
                    u: &u,
                    e: &e,
                    rows,
                },
                &mut phi,
            )
            .py()?;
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

pub(super) fn structures_arg(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Structure>> {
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
    pub(super) inner: System,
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
                sys.predict(
                    &th,
                    History {
                        y: &y,
                        u: &u,
                        e: &e,
                        rows,
                    },
                    &uf,
                    np,
                )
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
    #[pyo3(signature = (thetas, y_hist, u_hist, e_hist, du, **kwargs), text_signature = "($self, thetas, y_hist, u_hist, e_hist, du, *, horizon, blocks=None)")]
    fn predict_moves<'py>(
        &self,
        thetas: &Bound<'py, PyAny>,
        y_hist: &Bound<'py, PyAny>,
        u_hist: &Bound<'py, PyAny>,
        e_hist: &Bound<'py, PyAny>,
        du: &Bound<'py, PyAny>,
        kwargs: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<PredictionsAndJacobian<'py>> {
        let py = thetas.py();
        guard(|| {
            let mut kw = Kwargs::new("predict_moves()", kwargs)?;
            let horizon = kw.required("horizon")?;
            let blocks = kw.take("blocks")?;
            kw.finish()?;
            let sys = &self.inner;
            let th = thetas_arg(thetas, "thetas")?;
            let (y, u, e, rows) =
                histories(y_hist, u_hist, e_hist, sys.n_outputs(), sys.n_inputs())?;
            let (duv, _, nc) = arr2(du, "du", Some(sys.n_inputs()), None)?;
            let blocks = blocks_arg(blocks.as_ref(), nc)?;
            if blocks.len() != nc {
                return Err(shape_err(format!(
                    "blocks has {} entries, expected {nc} (columns of du)",
                    blocks.len()
                )));
            }
            let np = count_arg(&horizon, "horizon")?;
            let work = np
                .saturating_mul(sys.n_params().iter().sum::<usize>())
                .saturating_mul(nc.max(1));
            let (yhat, jac) = release_if(py, work > GIL_WORK, || {
                sys.predict_moves(
                    &th,
                    History {
                        y: &y,
                        u: &u,
                        e: &e,
                        rows,
                    },
                    &duv,
                    np,
                    &blocks,
                )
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
