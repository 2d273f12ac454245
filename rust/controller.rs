//! The closed-loop NAMPC kernel: one call per 1 ms tick, model/control update every
//! `decimation` ticks (RLS on every model, then the NAMPC step), torque held in between.

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::nampc::{Nampc, NampcSettings, Solution, Status};
use crate::narmax::{History, Structure, System};
use crate::rls::{check_forgetting, InitialCovariance, Rls, RlsCandidate};

/// A measurement with `|y_i|` above this is not physical (tip angles, rad): always an outlier.
pub const MAX_MEASUREMENT: f64 = 1e6;
/// A sample is an outlier when its a-priori error exceeds this multiple of the running error
/// scale of its model.
pub const OUTLIER_FACTOR: f64 = 1e4;
/// Floor of the running error scale (output units): errors below `OUTLIER_FACTOR` times this are
/// never outliers, however well the model has fitted so far.
pub const ERROR_SCALE_FLOOR: f64 = 1e-6;
/// Accepted model steps before the error-scale test is active (non-physical values are
/// rejected from the first step).
pub const OUTLIER_WARMUP: u32 = 10;
/// After this many consecutive rejections by the error-scale test the scale restarts (warm-up
/// again), so a genuine jump of the output is eventually accepted.
pub const OUTLIER_RUN: u32 = 10;
/// Weight of a new squared error in the running mean square.
const SCALE_WEIGHT: f64 = 0.05;

/// Settings beyond the NAMPC step's.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerSettings {
    pub nampc: NampcSettings,
    pub decimation: usize,
    pub forgetting: f64,
    /// One initial covariance per model.
    pub p0: Vec<InitialCovariance>,
    /// One trace bound per model (`None`: trace(P0)).
    pub trace_max: Vec<Option<f64>>,
    pub adapt: bool,
}

/// A fixed-capacity ring of rows (oldest first when linearised).
#[derive(Clone, Debug)]
struct Ring {
    cap: usize,
    width: usize,
    head: usize,
    data: Vec<f64>,
}

impl Ring {
    fn new(cap: usize, width: usize) -> Self {
        Ring {
            cap,
            width,
            head: 0,
            data: vec![0.0; cap * width],
        }
    }
    fn fill(&mut self, row: &[f64]) {
        for r in 0..self.cap {
            self.data[r * self.width..(r + 1) * self.width].copy_from_slice(row);
        }
        self.head = 0;
    }
    /// Drop the oldest row, append `row` as the newest.
    fn push(&mut self, row: &[f64]) {
        if self.cap == 0 {
            return;
        }
        let w = self.width;
        self.data[self.head * w..(self.head + 1) * w].copy_from_slice(row);
        self.head = (self.head + 1) % self.cap;
    }
    /// Row `i` counted from the oldest.
    fn row(&self, i: usize) -> &[f64] {
        let r = (self.head + i) % self.cap;
        &self.data[r * self.width..(r + 1) * self.width]
    }
    /// Copy the rows `skip..cap` (counted from the oldest) to the front of `out`, oldest first
    /// (`out` holds at least `(cap - skip) * width` values; the rest is left as it is).
    fn copy_into(&self, out: &mut [f64], skip: usize) {
        let w = self.width;
        for i in skip..self.cap {
            let dst = (i - skip) * w;
            out[dst..dst + w].copy_from_slice(self.row(i));
        }
    }
    fn newest(&self) -> &[f64] {
        self.row(self.cap - 1)
    }
}

/// The NAMPC controller with two (or n) RLS models.
#[derive(Clone, Debug)]
pub struct Controller {
    nampc: Nampc,
    rls: Vec<Rls>,
    cands: Vec<RlsCandidate>,
    settings: ControllerSettings,
    rows: usize,
    y_ring: Ring,
    u_ring: Ring,
    e_ring: Ring,
    lin_y: Vec<f64>,
    lin_u: Vec<f64>,
    lin_e: Vec<f64>,
    phi: Vec<Vec<f64>>,
    eps: Vec<f64>,
    /// The sample pushed into the history (the measurement, or the prediction for an outlier).
    y_used: Vec<f64>,
    /// Running mean square of the accepted a-priori errors, per model; accepted-step counts and
    /// current runs of rejections; and the next values of these (committed with the tick).
    err_ms: Vec<f64>,
    err_n: Vec<u32>,
    err_run: Vec<u32>,
    next_ms: Vec<f64>,
    next_n: Vec<u32>,
    next_run: Vec<u32>,
    rejected: Vec<bool>,
    next_rejected: Vec<bool>,
    /// Per model: the sample weight of its RLS updates (1: plain RLS).
    update_weights: Vec<f64>,
    n_outliers: u64,
    /// Output buffer of `prediction_errors` (not state).
    pred: Vec<f64>,
    held: Vec<f64>,
    counter: u64,
    solution: Solution,
    has_solution: bool,
}

impl Controller {
    /// A controller; `thetas` are the initial estimates (one per structure).
    pub fn new<T: AsRef<[f64]>>(
        structures: Vec<Structure>,
        thetas: &[T],
        settings: ControllerSettings,
    ) -> Result<Controller> {
        let system = System::new(structures)?;
        let (no, ni) = (system.n_outputs(), system.n_inputs());
        if settings.decimation == 0 {
            return Err(CoreError::Setting("decimation is 0, expected >= 1".into()));
        }
        check_forgetting(settings.forgetting)?;
        system.check_thetas(thetas)?;
        if settings.p0.len() != no {
            return Err(CoreError::Shape(format!(
                "p0 has {} entries, expected {no} (one per model)",
                settings.p0.len()
            )));
        }
        if settings.trace_max.len() != no {
            return Err(CoreError::Shape(format!(
                "trace_max has {} entries, expected {no} (one per model)",
                settings.trace_max.len()
            )));
        }
        let mut rls = Vec::with_capacity(no);
        for (i, s) in system.structures().iter().enumerate() {
            let r = Rls::new(
                s.n_params(),
                settings.forgetting,
                settings.p0[i].clone(),
                settings.trace_max[i],
                Some(thetas[i].as_ref().to_vec()),
            )
            .map_err(|e| prefix(e, &format!("model {i}: ")))?;
            rls.push(r);
        }
        let cands = system
            .structures()
            .iter()
            .map(|s| RlsCandidate::new(s.n_params()))
            .collect();
        let phi = system
            .structures()
            .iter()
            .map(|s| vec![0.0; s.n_params()])
            .collect();
        let nampc = Nampc::new(system, settings.nampc.clone())?;
        let rows = nampc.history_rows();
        let solution = nampc.new_solution();
        let mut c = Controller {
            nampc,
            rls,
            cands,
            settings,
            rows,
            y_ring: Ring::new(rows, no),
            u_ring: Ring::new(rows, ni),
            e_ring: Ring::new(rows, no),
            lin_y: vec![0.0; rows * no],
            lin_u: vec![0.0; rows * ni],
            lin_e: vec![0.0; rows * no],
            phi,
            eps: vec![0.0; no],
            y_used: vec![0.0; no],
            err_ms: vec![0.0; no],
            err_n: vec![0; no],
            err_run: vec![0; no],
            next_ms: vec![0.0; no],
            next_n: vec![0; no],
            next_run: vec![0; no],
            rejected: vec![false; no],
            next_rejected: vec![false; no],
            update_weights: vec![1.0; no],
            n_outliers: 0,
            pred: vec![0.0; no],
            held: vec![0.0; ni],
            counter: 0,
            solution,
            has_solution: false,
        };
        c.reset(&vec![0.0; no], None)?;
        Ok(c)
    }

    pub fn system(&self) -> &System {
        self.nampc.system()
    }
    pub fn settings(&self) -> &ControllerSettings {
        &self.settings
    }
    pub fn rls(&self) -> &[Rls] {
        &self.rls
    }
    pub fn counter(&self) -> u64 {
        self.counter
    }
    pub fn held_input(&self) -> &[f64] {
        &self.held
    }
    pub fn adapt(&self) -> bool {
        self.settings.adapt
    }
    pub fn set_adapt(&mut self, adapt: bool) {
        self.settings.adapt = adapt;
    }
    /// Per model: the sample weight its RLS updates use (see [`Rls::prepare_weighted`]).
    pub fn update_weights(&self) -> &[f64] {
        &self.update_weights
    }
    /// Set the sample weights of the next RLS updates, one per model (each finite, > 0);
    /// they stay until set again (a reset keeps them). On error nothing changes.
    pub fn set_update_weights(&mut self, weights: &[f64]) -> Result<()> {
        self.check_update_weights(weights)?;
        self.update_weights.copy_from_slice(weights);
        Ok(())
    }
    /// One weight per model, each finite and > 0 (the error names the entry).
    fn check_update_weights(&self, weights: &[f64]) -> Result<()> {
        check_len("update_weights", weights.len(), self.update_weights.len())?;
        for (i, &w) in weights.iter().enumerate() {
            crate::rls::check_weight(w)
                .map_err(|e| prefix(e, &format!("update_weights[{i}]: ")))?;
        }
        Ok(())
    }
    pub fn last_solution(&self) -> Option<&Solution> {
        self.has_solution.then_some(&self.solution)
    }
    /// Per output: was the last model step's measurement rejected as an outlier?
    pub fn rejected(&self) -> &[bool] {
        &self.rejected
    }
    /// Measurements rejected as outliers so far (per output and model step).
    pub fn n_outliers(&self) -> u64 {
        self.n_outliers
    }
    /// History rows kept (the system's max_lag, at least 1).
    pub fn history_rows(&self) -> usize {
        self.rows
    }

    /// Fill the history with `y0`, `u0` (default 0) and zero errors; zero the counter; hold `u0`.
    pub fn reset(&mut self, y0: &[f64], u0: Option<&[f64]>) -> Result<()> {
        let sys = self.nampc.system();
        let (no, ni) = (sys.n_outputs(), sys.n_inputs());
        check_len("y0", y0.len(), no)?;
        check_finite("y0", y0)?;
        let zeros = vec![0.0; ni];
        let u0 = u0.unwrap_or(&zeros);
        check_len("u0", u0.len(), ni)?;
        check_finite("u0", u0)?;
        self.nampc.check_u_prev(u0).map_err(|e| {
            CoreError::Setting(format!("u0 outside [u_min, u_max]: {}", e.message()))
        })?;
        self.y_ring.fill(y0);
        self.u_ring.fill(u0);
        self.e_ring.fill(&vec![0.0; no]);
        self.held.copy_from_slice(u0);
        self.counter = 0;
        self.has_solution = false;
        self.rejected.fill(false);
        Ok(())
    }

    /// Replace the parameter estimates (covariances kept unless `p0` is given).
    pub fn set_thetas<T: AsRef<[f64]>>(
        &mut self,
        thetas: &[T],
        p0: Option<Vec<InitialCovariance>>,
    ) -> Result<()> {
        self.nampc.system().check_thetas(thetas)?;
        if let Some(p) = &p0 {
            if p.len() != self.rls.len() {
                return Err(CoreError::Shape(format!(
                    "p0 has {} entries, expected {} (one per model)",
                    p.len(),
                    self.rls.len()
                )));
            }
            // validate all before changing any
            let mut trial = self.rls.clone();
            for (i, (r, p)) in trial.iter_mut().zip(p).enumerate() {
                r.set_covariance(p.clone())
                    .map_err(|e| prefix(e, &format!("model {i}: ")))?;
            }
            for (r, t) in self.rls.iter_mut().zip(trial) {
                *r = t;
            }
        }
        for (r, t) in self.rls.iter_mut().zip(thetas) {
            r.set_theta(t.as_ref())?;
        }
        Ok(())
    }

    /// One 1 ms tick: `y` (n_outputs) measured, `reference` `Np x n_outputs`. Returns the held
    /// input. Atomic: on error nothing changes.
    pub fn tick(&mut self, y: &[f64], reference: &[f64]) -> Result<&[f64]> {
        let no = self.nampc.system().n_outputs();
        check_len("y", y.len(), no)?;
        check_finite("y", y)?;
        let np = self.settings.nampc.horizon;
        if reference.len() != np * no {
            return Err(CoreError::Shape(format!(
                "reference has {} values, expected horizon x n_outputs = {np} x {no}",
                reference.len()
            )));
        }
        check_finite("reference", reference)?;
        if self.counter % self.settings.decimation as u64 == 0 {
            self.control_step(y, reference)?;
        }
        self.counter += 1;
        Ok(&self.held)
    }

    /// The a-priori one-step errors `eps_i = target_i(y) - phi_i^T theta_i` (n_outputs) that
    /// the next model step would compute for the measurement `y`: `phi_i` from the history
    /// ending at the previous model step, `target_i` = `y_i` (level) or `y_i - y_i(k-1)`
    /// (increment), the current estimates. Changes no state (only scratch buffers); `y` is
    /// validated as in `tick`.
    pub fn prediction_errors(&mut self, y: &[f64]) -> Result<&[f64]> {
        let no = self.nampc.system().n_outputs();
        check_len("y", y.len(), no)?;
        check_finite("y", y)?;
        let l = self.rows;
        self.linearise_rings();
        let y_prev = self.y_ring.newest();
        let history = History::new(&self.lin_y, &self.lin_u, &self.lin_e, l);
        for (i, s) in self.nampc.system().structures().iter().enumerate() {
            let phi = &mut self.phi[i];
            s.regressor(history, phi)?;
            let target = s.target_value(y[i], y_prev[i]);
            let eps = self.rls[i]
                .error(phi, target)
                .map_err(|e| prefix(e, &format!("model {i}: ")))?;
            if !eps.is_finite() {
                return Err(CoreError::NonFinite(format!(
                    "model {i}: a-priori error is not finite"
                )));
            }
            self.pred[i] = eps;
        }
        Ok(&self.pred)
    }

    /// The rings, oldest row first, in the linear buffers the regressors read (the history
    /// ending at the previous model step).
    fn linearise_rings(&mut self) {
        self.y_ring.copy_into(&mut self.lin_y, 0);
        self.u_ring.copy_into(&mut self.lin_u, 0);
        self.e_ring.copy_into(&mut self.lin_e, 0);
    }

    fn control_step(&mut self, y: &[f64], reference: &[f64]) -> Result<()> {
        let l = self.rows;
        let no = self.y_ring.width;
        let ni = self.u_ring.width;
        // 1. regressors from the history ending at k-1; a-priori errors; candidate updates
        self.linearise_rings();
        let y_prev = self.y_ring.newest();
        let history = History::new(&self.lin_y, &self.lin_u, &self.lin_e, l);
        for (i, s) in self.nampc.system().structures().iter().enumerate() {
            let phi = &mut self.phi[i];
            s.regressor(history, phi)?;
            let base = s.target_base(y_prev[i]);
            let target = s.target_value(y[i], y_prev[i]);
            // the one-step prediction of y_i and the a-priori error
            let fit = self.rls[i]
                .predict(phi)
                .map_err(|e| prefix(e, &format!("model {i}: ")))?;
            let eps = target - fit;
            // outlier test (docs/core-spec.md, "Controller tick"): non-physical, or an error
            // far beyond the running scale of this model's accepted errors
            let scale = self.err_ms[i].sqrt().max(ERROR_SCALE_FLOOR);
            let nonphysical = y[i].abs() > MAX_MEASUREMENT || !eps.is_finite();
            let absurd = self.err_n[i] >= OUTLIER_WARMUP && eps.abs() > OUTLIER_FACTOR * scale;
            let outlier = nonphysical || absurd;
            self.next_rejected[i] = outlier;
            (self.next_ms[i], self.next_n[i], self.next_run[i]) =
                (self.err_ms[i], self.err_n[i], 0);
            if outlier {
                // the model's prediction stands in for the measurement (the last sample if the
                // prediction is not physical either); no error term, no update
                let y_hat = base + fit;
                self.y_used[i] = if y_hat.abs() <= MAX_MEASUREMENT {
                    y_hat
                } else {
                    y_prev[i]
                };
                self.eps[i] = 0.0;
                if absurd {
                    self.next_run[i] = self.err_run[i] + 1;
                    if self.next_run[i] >= OUTLIER_RUN {
                        // a lasting jump, not a glitch: restart the scale
                        (self.next_ms[i], self.next_n[i], self.next_run[i]) = (0.0, 0, 0);
                    }
                }
                self.rls[i].prepare_hold(&mut self.cands[i]);
                continue;
            }
            self.y_used[i] = y[i];
            self.next_ms[i] = if self.err_n[i] == 0 {
                eps * eps
            } else {
                (1.0 - SCALE_WEIGHT) * self.err_ms[i] + SCALE_WEIGHT * eps * eps
            };
            self.next_n[i] = self.err_n[i].saturating_add(1);
            self.eps[i] = if self.settings.adapt {
                self.rls[i]
                    .prepare_weighted(phi, target, self.update_weights[i], &mut self.cands[i])
                    .map_err(|e| prefix(e, &format!("model {i}: ")))?
            } else {
                eps
            };
        }
        // 2. the NAMPC history: y, e end at k (with the new row), u ends at k-1
        {
            let (yb, ub, eb) = self.nampc.history_mut();
            if l > 0 {
                self.y_ring.copy_into(yb, 1);
                yb[(l - 1) * no..l * no].copy_from_slice(&self.y_used);
                self.e_ring.copy_into(eb, 1);
                eb[(l - 1) * no..l * no].copy_from_slice(&self.eps);
                ub[..l * ni].copy_from_slice(&self.lin_u);
            }
        }
        // 3. solve with the updated estimates, then commit everything
        if self.settings.adapt {
            self.nampc
                .solve_loaded(&self.cands, reference, &mut self.solution);
            for (r, c) in self.rls.iter_mut().zip(self.cands.iter_mut()) {
                r.commit(c);
            }
        } else {
            self.nampc
                .solve_loaded(&self.rls, reference, &mut self.solution);
        }
        self.has_solution = true;
        self.rejected.copy_from_slice(&self.next_rejected);
        if self.rejected.iter().any(|&r| r) {
            self.solution.status = Status::Outlier;
            self.n_outliers += self.rejected.iter().filter(|&&r| r).count() as u64;
        }
        self.err_ms.copy_from_slice(&self.next_ms);
        self.err_n.copy_from_slice(&self.next_n);
        self.err_run.copy_from_slice(&self.next_run);
        self.y_ring.push(&self.y_used);
        self.e_ring.push(&self.eps);
        self.u_ring.push(&self.solution.u);
        self.held.copy_from_slice(&self.solution.u);
        Ok(())
    }
}

fn prefix(e: CoreError, p: &str) -> CoreError {
    match e {
        CoreError::Shape(m) => CoreError::Shape(format!("{p}{m}")),
        CoreError::NonFinite(m) => CoreError::NonFinite(format!("{p}{m}")),
        CoreError::Setting(m) => CoreError::Setting(format!("{p}{m}")),
        CoreError::Solver(m) => CoreError::Solver(format!("{p}{m}")),
    }
}

pub mod state;

#[cfg(test)]
mod tests;
