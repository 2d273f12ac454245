//! `Nampc` (one NAMPC step) and `NampcSolution`.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Mutex;

use crate::nampc::{Nampc, NampcSettings, Solution};
use crate::narmax::{History, System};

use super::convert::*;
use super::errors::*;
use super::narmax::*;
use super::state::*;

/// The NAMPC keyword arguments as the caller gave them (`None`: the default).
pub(super) struct NampcArgs<'py> {
    pub(super) horizon: Option<Bound<'py, PyAny>>,
    pub(super) horizon_start: Option<Bound<'py, PyAny>>,
    pub(super) moves: Option<Bound<'py, PyAny>>,
    pub(super) blocks: Option<Bound<'py, PyAny>>,
    pub(super) q: Option<Bound<'py, PyAny>>,
    pub(super) r_u: Option<Bound<'py, PyAny>>,
    pub(super) r_du: Option<Bound<'py, PyAny>>,
    pub(super) u_min: Option<Bound<'py, PyAny>>,
    pub(super) u_max: Option<Bound<'py, PyAny>>,
    pub(super) du_max: Option<Bound<'py, PyAny>>,
    pub(super) gn_iterations: Option<Bound<'py, PyAny>>,
}

impl<'py> NampcArgs<'py> {
    /// Take the NAMPC settings from the keywords of a call.
    pub(super) fn take(kw: &mut Kwargs<'py>) -> PyResult<Self> {
        Ok(NampcArgs {
            horizon: kw.take("horizon")?,
            horizon_start: kw.take("horizon_start")?,
            moves: kw.take("moves")?,
            blocks: kw.take("blocks")?,
            q: kw.take("q")?,
            r_u: kw.take("r_u")?,
            r_du: kw.take("r_du")?,
            u_min: kw.take("u_min")?,
            u_max: kw.take("u_max")?,
            du_max: kw.take("du_max")?,
            gn_iterations: kw.take("gn_iterations")?,
        })
    }

    /// The validated settings (per-channel values: a float or a sequence).
    pub(super) fn settings(&self, no: usize, ni: usize) -> PyResult<NampcSettings> {
        let NampcArgs {
            horizon,
            horizon_start,
            moves,
            blocks,
            q,
            r_u,
            r_du,
            u_min,
            u_max,
            du_max,
            gn_iterations,
        } = self;
        let (horizon, moves, blocks, gn_iterations) = (
            horizon.as_ref(),
            moves.as_ref(),
            blocks.as_ref(),
            gn_iterations.as_ref(),
        );
        let mut s = NampcSettings::defaults(no, ni);
        s.horizon = count_or(horizon, "horizon", s.horizon)?;
        if let Some(v) = horizon_start.as_ref().filter(|v| !v.is_none()) {
            // a negative value here (a count's ">= 0" would be the wrong bound for N1); the
            // range itself is NampcSettings::validate's
            let n = int_arg(v, "horizon_start")?;
            s.horizon_start = usize::try_from(n)
                .map_err(|_| setting_err(format!("horizon_start (N1) is {n}, expected >= 1")))?;
        }
        let moves = count_or(moves, "moves", s.moves())?;
        s.blocks = blocks_arg(blocks, moves)?;
        if s.blocks.len() != moves {
            return Err(setting_err(format!(
                "blocks has {} entries, expected moves = {moves}",
                s.blocks.len()
            )));
        }
        let pick = |o: &Option<Bound<'_, PyAny>>, name: &str, n: usize, dflt: &Vec<f64>| match o {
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

pub(super) fn solution_obj(
    py: Python<'_>,
    sol: &Solution,
    ni: usize,
    no: usize,
) -> PyResult<Py<PySolution>> {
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
/// horizon's model steps ``j = horizon_start..horizon`` and the moves. One model step is the model period of the data the system
/// was identified on (10 ms in the study: ``decimation`` ticks of the 1 ms loop). Per-channel
/// settings take a float (every channel) or one value per channel. Thread-safe and picklable.
///
/// Parameters
/// ----------
/// system : NarmaxSystem
///     The prediction model.
/// horizon : int, default 30
///     Prediction horizon Np, in model steps.
/// horizon_start : int, default 1
///     First costed step N1, in model steps (1 <= N1 <= Np): the tracking errors of the steps
///     before it are not weighted (GPC's minimum costing horizon).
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
    #[pyo3(signature = (system, **kwargs), text_signature = "(system, *, horizon=30, horizon_start=1, moves=3, blocks=None, q=1.0, r_u=0.3, r_du=0.0, u_min=None, u_max=None, du_max=None, gn_iterations=1)")]
    fn new(system: &Bound<'_, PyAny>, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        guard(|| {
            let mut kw = Kwargs::new("Nampc()", kwargs)?;
            let args = NampcArgs::take(&mut kw)?;
            kw.finish()?;
            let system = system.downcast::<PySystem>().map_err(|_| {
                setting_type_err(format!(
                    "system is of type {}, expected a NarmaxSystem",
                    type_name(system)
                ))
            })?;
            let sys = system.get().inner.clone();
            let settings = args.settings(sys.n_outputs(), sys.n_inputs())?;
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
            py.allow_threads(|| {
                nampc.solve(
                    &th,
                    History {
                        y: &y,
                        u: &u,
                        e: &e,
                        rows,
                    },
                    &r,
                    solution,
                )
            })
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
    /// First costed step N1, in model steps (int).
    #[getter]
    fn horizon_start(&self) -> usize {
        self.settings.horizon_start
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
            "Nampc(horizon={}, horizon_start={}, moves={}, blocks={:?}, q={:?}, r_u={:?}, r_du={:?}, gn_iterations={})",
            s.horizon,
            s.horizon_start,
            s.moves(),
            s.blocks,
            s.q,
            s.r_u,
            s.r_du,
            s.gn_iterations
        )
    }
}
