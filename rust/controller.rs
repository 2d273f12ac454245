//! The streaming NAMPC controller: one call per 1 ms tick, model/control update every
//! `decimation` ticks (RLS on every model, then the NAMPC step), torque held in between.

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::nampc::{Nampc, NampcSettings, Solution, Status};
use crate::narmax::{Structure, System, Target};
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
    /// Copy rows oldest..newest into `out` (cap * width), skipping the first `skip` rows and
    /// leaving room for `extra` rows at the end.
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
        self.y_ring.copy_into(&mut self.lin_y, 0);
        self.u_ring.copy_into(&mut self.lin_u, 0);
        self.e_ring.copy_into(&mut self.lin_e, 0);
        let y_prev = self.y_ring.newest();
        for (i, s) in self.nampc.system().structures().iter().enumerate() {
            let phi = &mut self.phi[i];
            s.regressor(&self.lin_y, &self.lin_u, &self.lin_e, l, phi)?;
            let target = match s.target() {
                Target::Level => y[i],
                Target::Increment => y[i] - y_prev[i],
            };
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

    fn control_step(&mut self, y: &[f64], reference: &[f64]) -> Result<()> {
        let l = self.rows;
        let no = self.y_ring.width;
        let ni = self.u_ring.width;
        // 1. regressors from the history ending at k-1; a-priori errors; candidate updates
        self.y_ring.copy_into(&mut self.lin_y, 0);
        self.u_ring.copy_into(&mut self.lin_u, 0);
        self.e_ring.copy_into(&mut self.lin_e, 0);
        let y_prev = self.y_ring.newest();
        for (i, s) in self.nampc.system().structures().iter().enumerate() {
            let phi = &mut self.phi[i];
            s.regressor(&self.lin_y, &self.lin_u, &self.lin_e, l, phi)?;
            let base = match s.target() {
                Target::Level => 0.0,
                Target::Increment => y_prev[i],
            };
            let target = y[i] - base;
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
                    .prepare(phi, target, &mut self.cands[i])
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
mod tests {
    use super::*;
    use crate::nampc::Status;

    fn default_controller(decimation: usize) -> Controller {
        let s0 = Structure::increment(0, 2, 2, 0, false, true, 2, 2).unwrap();
        let s1 = Structure::increment(1, 2, 2, 0, false, true, 2, 2).unwrap();
        let th0 = vec![0.5, -0.1, 0.02, 0.0, 0.3, 0.1, 0.05, 0.0];
        let th1 = vec![0.4, -0.1, 0.01, 0.0, 0.05, 0.0, 0.4, 0.1];
        let mut nampc = NampcSettings::defaults(2, 2);
        nampc.u_min = vec![-1.0, -1.0];
        nampc.u_max = vec![1.0, 1.0];
        let settings = ControllerSettings {
            nampc,
            decimation,
            forgetting: 0.998,
            p0: vec![InitialCovariance::Scalar(1.0); 2],
            trace_max: vec![None; 2],
            adapt: true,
        };
        Controller::new(vec![s0, s1], &[th0, th1], settings).unwrap()
    }

    /// The plant is the model itself (a linear increment ARX), so the loop should track.
    fn plant_step(y: &mut [f64; 2], dy: &mut [[f64; 2]; 2], u: &[[f64; 2]; 2]) {
        // u[0] = u(k-1), u[1] = u(k-2); dy[0] = dy(k-1), dy[1] = dy(k-2)
        let d0 = 0.5 * dy[0][0] - 0.1 * dy[1][0]
            + 0.02 * dy[0][1]
            + 0.3 * u[0][0]
            + 0.1 * u[1][0]
            + 0.05 * u[0][1];
        let d1 = 0.4 * dy[0][1] - 0.1 * dy[1][1]
            + 0.01 * dy[0][0]
            + 0.05 * u[0][0]
            + 0.4 * u[0][1]
            + 0.1 * u[1][1];
        dy[1] = dy[0];
        dy[0] = [d0, d1];
        y[0] += d0;
        y[1] += d1;
    }

    #[test]
    fn tracks_a_step_on_its_own_model_and_decimates() {
        let m = 5;
        let mut c = default_controller(m);
        let np = 30;
        let target = [0.3, -0.2];
        let reference: Vec<f64> = (0..np).flat_map(|_| target).collect();
        let mut y = [0.0; 2];
        let mut dy = [[0.0; 2]; 2];
        let mut u = [[0.0; 2]; 2];
        for k in 0..400 * m {
            let held = c.tick(&y, &reference).unwrap().to_vec();
            assert!(held.iter().all(|v| v.abs() <= 1.0 + 1e-12));
            if k % m == 0 {
                // one model step per control period
                u[1] = u[0];
                u[0] = [held[0], held[1]];
                plant_step(&mut y, &mut dy, &u);
            } else {
                assert_eq!(held, c.last_solution().unwrap().u);
            }
        }
        assert_eq!(c.counter(), 400 * m as u64);
        assert!((y[0] - target[0]).abs() < 0.02, "{y:?}");
        assert!((y[1] - target[1]).abs() < 0.02, "{y:?}");
        assert!(c.rls()[0].n_updates() == 400);
        assert_ne!(c.last_solution().unwrap().status, Status::Fallback);
    }

    #[test]
    fn rejected_tick_changes_nothing() {
        let mut c = default_controller(1);
        let r = vec![0.1; 60];
        c.tick(&[0.01, 0.02], &r).unwrap();
        let th: Vec<Vec<f64>> = c.rls().iter().map(|r| r.theta().to_vec()).collect();
        let p: Vec<Vec<f64>> = c.rls().iter().map(|r| r.covariance().to_vec()).collect();
        let counter = c.counter();
        let held = c.held_input().to_vec();
        assert!(matches!(
            c.tick(&[f64::NAN, 0.0], &r),
            Err(CoreError::NonFinite(_))
        ));
        assert!(matches!(c.tick(&[0.0], &r), Err(CoreError::Shape(_))));
        assert!(matches!(
            c.tick(&[0.0, 0.0], &r[..58]),
            Err(CoreError::Shape(_))
        ));
        assert_eq!(c.counter(), counter);
        assert_eq!(c.held_input(), &held[..]);
        for i in 0..2 {
            assert_eq!(c.rls()[i].theta(), &th[i][..]);
            assert_eq!(c.rls()[i].covariance(), &p[i][..]);
        }
        // the next valid tick matches a fresh controller fed the same data
        let mut d = default_controller(1);
        d.tick(&[0.01, 0.02], &r).unwrap();
        let a = c.tick(&[0.02, 0.01], &r).unwrap().to_vec();
        let b = d.tick(&[0.02, 0.01], &r).unwrap().to_vec();
        assert_eq!(a, b);

        // non-physical measurements are outliers: not fed to RLS, the loop goes on
        let mut c = default_controller(1);
        c.tick(&[1e300, -1e300], &r).unwrap();
        assert_eq!(c.last_solution().unwrap().status, Status::Outlier);
        assert_eq!(c.rejected(), &[true, true]);
        assert_eq!(c.rls()[0].n_updates(), 0);
        // absurd estimates: every tick gives a finite input or is refused atomically
        let mut c = default_controller(1);
        c.set_thetas(&[vec![1e300; 8], vec![1e300; 8]], None)
            .unwrap();
        for k in 0..20 {
            let before = c.clone();
            let v = 10f64.powi(k % 6);
            match c.tick(&[v, -v], &r) {
                Ok(held) => assert!(held.iter().all(|h| h.is_finite())),
                Err(e) => {
                    assert!(matches!(e, CoreError::NonFinite(_)), "{e}");
                    assert_eq!(c.counter(), before.counter());
                    assert_eq!(c.held_input(), before.held_input());
                    assert_eq!(c.rejected(), before.rejected());
                    for i in 0..2 {
                        assert_eq!(c.rls()[i], before.rls()[i]);
                    }
                    break;
                }
            }
        }
    }

    #[test]
    fn prediction_errors_are_the_next_model_steps_and_change_nothing() {
        let m = 3;
        let r = vec![0.1; 60];
        for adapt in [true, false] {
            let mut c = default_controller(m);
            c.set_adapt(adapt);
            let mut twin = c.clone();
            for k in 0..40 {
                let y = [0.01 * k as f64, -0.003 * (k * k) as f64 / 7.0];
                let pred = c.prediction_errors(&y).unwrap().to_vec();
                assert!(pred.iter().all(|v| v.is_finite()));
                // no state change: the tick matches a twin that never asked
                let a = c.tick(&y, &r).unwrap().to_vec();
                let b = twin.tick(&y, &r).unwrap().to_vec();
                assert_eq!(a, b);
                for i in 0..2 {
                    assert_eq!(c.rls()[i].theta(), twin.rls()[i].theta());
                    assert_eq!(c.rls()[i].covariance(), twin.rls()[i].covariance());
                }
                assert_eq!(c.counter(), twin.counter());
                if k % m == 0 {
                    // the model step used exactly these errors
                    assert_eq!(c.eps, pred);
                }
            }
        }
        let mut c = default_controller(1);
        assert!(matches!(
            c.prediction_errors(&[f64::NAN, 0.0]),
            Err(CoreError::NonFinite(_))
        ));
        assert!(matches!(
            c.prediction_errors(&[0.0]),
            Err(CoreError::Shape(_))
        ));
    }

    #[test]
    fn an_absurd_measurement_is_rejected_and_the_loop_recovers() {
        let m = 1;
        let np = 30;
        let target = [0.3, -0.2];
        let reference: Vec<f64> = (0..np).flat_map(|_| target).collect();
        let run = |glitch: Option<(usize, (usize, f64))>| {
            let mut c = default_controller(m);
            let (mut y, mut dy, mut u) = ([0.0; 2], [[0.0; 2]; 2], [[0.0; 2]; 2]);
            let mut statuses = Vec::new();
            for k in 0..300 {
                let mut meas = y;
                if let Some((at, (ch, v))) = glitch {
                    if k == at {
                        meas[ch] = v;
                    }
                }
                let held = c.tick(&meas, &reference).unwrap().to_vec();
                assert!(held.iter().all(|v| v.is_finite() && v.abs() <= 1.0 + 1e-12));
                statuses.push(c.last_solution().unwrap().status);
                u[1] = u[0];
                u[0] = [held[0], held[1]];
                plant_step(&mut y, &mut dy, &u);
            }
            (c, y, statuses)
        };
        let (clean, y_clean, _) = run(None);
        assert_eq!(clean.n_outliers(), 0);
        for glitch in [(0, 1e200), (1, -1e7), (0, 50.0)] {
            let (c, y, statuses) = run(Some((100, glitch)));
            assert_eq!(statuses[100], Status::Outlier, "{glitch:?}");
            assert_eq!(c.n_outliers(), 1, "{glitch:?}");
            assert!(statuses[101..].iter().all(|s| *s != Status::Outlier));
            // recovered without reset: tracks as well as the clean run
            for i in 0..2 {
                assert!((y[i] - target[i]).abs() < 0.02, "{glitch:?}: {y:?}");
                assert!((y[i] - y_clean[i]).abs() < 0.02);
            }
            assert!(c.rls()[0].theta().iter().all(|v| v.abs() < 10.0));
        }
    }

    #[test]
    fn a_lasting_jump_is_accepted_after_a_run_of_rejections() {
        let mut c = default_controller(1);
        let r = vec![0.0; 60];
        for _ in 0..30 {
            c.tick(&[0.0, 0.0], &r).unwrap();
        }
        let mut rejected = 0;
        for _ in 0..30 {
            c.tick(&[5.0, 0.0], &r).unwrap();
            rejected += usize::from(c.rejected()[0]);
        }
        assert_eq!(rejected as u32, OUTLIER_RUN);
    }

    #[test]
    fn reset_validates_and_keeps_estimates() {
        let mut c = default_controller(2);
        let r = vec![0.1; 60];
        for _ in 0..6 {
            c.tick(&[0.01, 0.02], &r).unwrap();
        }
        let th = c.rls()[0].theta().to_vec();
        assert!(c.reset(&[0.0, 0.0], Some(&[2.0, 0.0])).is_err());
        assert!(c.reset(&[0.0], None).is_err());
        c.reset(&[0.1, 0.2], Some(&[0.5, -0.5])).unwrap();
        assert_eq!(c.counter(), 0);
        assert_eq!(c.held_input(), &[0.5, -0.5]);
        assert_eq!(c.rls()[0].theta(), &th[..]);
        assert!(c.last_solution().is_none());
    }
}
