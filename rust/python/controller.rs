//! `NampcKernel`: the closed-loop kernel of a NAMPC controller.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use std::sync::{Mutex, MutexGuard};

use crate::controller::{Controller, ControllerSettings};
use crate::narmax::Structure;
use crate::rls::InitialCovariance;

use super::convert::*;
use super::errors::*;
use super::nampc::*;
use super::narmax::*;
use super::rls::*;
use super::state::*;

/// p0: a float, or a list with one float or (n, n) array per model.
pub(super) fn p0_list(
    obj: Option<&Bound<'_, PyAny>>,
    sizes: &[usize],
) -> PyResult<Vec<InitialCovariance>> {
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

pub(super) fn trace_max_list(
    obj: Option<&Bound<'_, PyAny>>,
    n: usize,
) -> PyResult<Vec<Option<f64>>> {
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

/// The closed-loop NAMPC kernel: RLS on every model and a NAMPC step every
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
/// horizon_start : int, default 1
///     First costed step N1, in model steps (1 <= N1 <= Np): the tracking errors of the steps
///     before it are not weighted (GPC's minimum costing horizon).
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
    /// First costed step N1: fixed at construction.
    horizon_start: usize,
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
            horizon_start: s.nampc.horizon_start,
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
    #[pyo3(signature = (structures, thetas, **kwargs), text_signature = "(structures, thetas, *, horizon=30, horizon_start=1, moves=3, blocks=None, q=1.0, r_u=0.3, r_du=0.0, u_min=None, u_max=None, du_max=None, gn_iterations=1, decimation=10, forgetting=0.998, p0=100.0, trace_max=None, adapt=True)")]
    fn new(
        structures: &Bound<'_, PyAny>,
        thetas: &Bound<'_, PyAny>,
        kwargs: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        guard(|| {
            let mut kw = Kwargs::new("NampcKernel()", kwargs)?;
            let nampc = NampcArgs::take(&mut kw)?;
            let decimation = kw.take("decimation")?;
            let forgetting = kw.take("forgetting")?;
            let p0 = kw.take("p0")?;
            let trace_max = kw.take("trace_max")?;
            let adapt = kw.take("adapt")?;
            kw.finish()?;
            let structs = structures_arg(structures)?;
            let first = structs
                .first()
                .ok_or_else(|| setting_err("structures is empty".into()))?;
            let (no, ni) = (first.n_outputs(), first.n_inputs());
            let sizes: Vec<usize> = structs.iter().map(Structure::n_params).collect();
            let th = thetas_arg(thetas, "thetas")?;
            let settings = ControllerSettings {
                nampc: nampc.settings(no, ni)?,
                decimation: count_or(decimation.as_ref(), "decimation", 10)?,
                forgetting: float_or(forgetting.as_ref(), "forgetting", 0.998)?,
                p0: p0_list(p0.as_ref(), &sizes)?,
                trace_max: trace_max_list(trace_max.as_ref(), sizes.len())?,
                adapt: bool_or(adapt.as_ref(), "adapt", true)?,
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
    /// First costed step N1, in model steps (int).
    #[getter]
    fn horizon_start(&self) -> usize {
        self.horizon_start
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
    /// Per model: the sample weight of its RLS updates, a copy ((n_outputs,) float64 array;
    /// settable, each finite and > 0; 1 is plain RLS). They apply to every update until set
    /// again: a weight below 1 moves the estimate less (e.g. a Huber weight on a large error).
    #[getter]
    fn update_weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(out1(py, self.lock(py)?.ctrl.update_weights()))
    }
    #[setter]
    fn set_update_weights(&self, py: Python<'_>, weights: &Bound<'_, PyAny>) -> PyResult<()> {
        let w = arr1(weights, "update_weights", Some(self.dims.0))?;
        self.lock(py)?.ctrl.set_update_weights(&w).py()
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
