//! `Rls` and `batch_least_squares`.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use std::sync::{Mutex, MutexGuard};

use crate::rls::{batch_least_squares, InitialCovariance, Rls};

use super::convert::*;
use super::errors::*;
use super::state::*;

/// p0: a float (P0 = p0 I) or an (n, n) array.
pub(super) fn p0_arg(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<InitialCovariance> {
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
    /// weight : float, default 1.0
    ///     Sample weight (finite, > 0): the update of weighted least squares, the
    ///     measurement variance ``forgetting / weight``; 1 is the plain update.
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
    #[pyo3(signature = (phi, y, *, weight = None), text_signature = "($self, phi, y, *, weight=1.0)")]
    fn update(
        &self,
        py: Python<'_>,
        phi: &Bound<'_, PyAny>,
        y: &Bound<'_, PyAny>,
        weight: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<f64> {
        guard(|| {
            let y = float_arg(y, "y")?;
            let weight = match weight {
                Some(w) => float_arg(w, "weight")?,
                None => 1.0,
            };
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
            release_if(py, n.saturating_mul(n) > GIL_WORK, || {
                rls.update_weighted(phi, y, weight)
            })
            .py()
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
pub(super) fn py_batch_least_squares<'py>(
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
