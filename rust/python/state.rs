//! Plain-value states of the objects for pickle and copy.

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyList, PyString};

use crate::controller::state::{status_from_name, ControllerState, OutlierState, RingState};
use crate::controller::{Controller, ControllerSettings};
use crate::nampc::{NampcSettings, Solution};
use crate::narmax::{Structure, System, Target};
use crate::rls::{InitialCovariance, Rls};

use super::controller::*;
use super::convert::*;
use super::errors::*;
use super::nampc::*;

/// Version of the pickled state of the compiled classes: 2 added the NAMPC settings'
/// `horizon_start`; a version-1 state (without it) still loads, with every step costed.
const STATE_VERSION: i64 = 2;
/// The oldest state version that still loads.
const OLDEST_STATE_VERSION: i64 = 1;

/// `d[key]` of a state dict, or a `SettingError` naming the missing key.
pub(super) fn state_item<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| setting_err(format!("state is missing {key:?}")))
}

/// The state dict, checked for its version.
pub(super) fn state_dict<'py>(
    state: &Bound<'py, PyAny>,
    what: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let d = state.downcast::<PyDict>().map_err(|_| {
        setting_type_err(format!(
            "{what} state is of type {}, expected a dict",
            type_name(state)
        ))
    })?;
    let version = int_arg(&state_item(d, "version")?, "state version")?;
    if !(OLDEST_STATE_VERSION..=STATE_VERSION).contains(&version) {
        return Err(setting_err(format!(
            "{what} state has version {version}, expected {OLDEST_STATE_VERSION} to \
             {STATE_VERSION}"
        )));
    }
    Ok(d.clone())
}

pub(super) fn new_state(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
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

pub(super) fn structures_state<'py>(py: Python<'py>, sys: &System) -> PyResult<Bound<'py, PyList>> {
    let items = sys
        .structures()
        .iter()
        .map(|s| structure_state(py, s))
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, items)
}

pub(super) fn structures_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Structure>> {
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

pub(super) fn nampc_settings_state<'py>(
    py: Python<'py>,
    s: &NampcSettings,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("horizon", s.horizon)?;
    d.set_item("horizon_start", s.horizon_start)?;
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

pub(super) fn nampc_settings_from_state(
    d: &Bound<'_, PyDict>,
    no: usize,
    ni: usize,
) -> PyResult<NampcSettings> {
    let blocks = state_item(d, "blocks")?;
    let moves = blocks.len()?;
    NampcArgs {
        horizon: Some(state_item(d, "horizon")?),
        // absent from version-1 states: every step costed
        horizon_start: d.get_item("horizon_start")?,
        moves: Some(moves.into_pyobject(d.py())?.into_any()),
        blocks: Some(blocks),
        q: Some(state_item(d, "q")?),
        r_u: Some(state_item(d, "r_u")?),
        r_du: Some(state_item(d, "r_du")?),
        u_min: Some(state_item(d, "u_min")?),
        u_max: Some(state_item(d, "u_max")?),
        du_max: Some(state_item(d, "du_max")?),
        gn_iterations: Some(state_item(d, "gn_iterations")?),
    }
    .settings(no, ni)
}

/// The exact state of one estimator in plain values: theta, the covariance factors as stored
/// (U unit upper triangular packed by columns, `u[j*n + i]` = U[i, j] for i < j; D > 0) and
/// the update count.
pub(super) fn rls_state<'py>(py: Python<'py>, r: &Rls) -> PyResult<Bound<'py, PyDict>> {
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
pub(super) fn rls_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Rls> {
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

pub(super) fn controller_state<'py>(
    py: Python<'py>,
    c: &Controller,
) -> PyResult<Bound<'py, PyDict>> {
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
    d.set_item("update_weights", st.update_weights.clone())?;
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

pub(super) fn controller_from_state(obj: &Bound<'_, PyAny>) -> PyResult<Controller> {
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
        // a state written before the weights existed: plain RLS (weight 1)
        update_weights: match d.get_item("update_weights")? {
            Some(w) => arr1(&w, "update_weights", Some(no))?,
            None => vec![1.0; no],
        },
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
