//! The NAMPC step: Gauss-Newton on the tracking cost over blocked input moves of all inputs at
//! once (one MIMO problem), each iteration a small box-constrained QP.

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_CHANNELS, MAX_DECISIONS, MAX_GN_ITERATIONS, MAX_HORIZON, MAX_MOVES};
use crate::narmax::{move_starts, History, Predictor, System};
use crate::qp::{QpSolver, QpStatus};

/// Settings of the NAMPC step (per-output `q`, per-input everything else).
#[derive(Clone, Debug, PartialEq)]
pub struct NampcSettings {
    pub horizon: usize,
    /// First predicted step whose tracking error is costed (1-based, GPC's N1): the steps
    /// before it, where the fast dynamics the inputs cannot steer dominate, are left free.
    pub horizon_start: usize,
    pub blocks: Vec<usize>,
    pub q: Vec<f64>,
    pub r_u: Vec<f64>,
    pub r_du: Vec<f64>,
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
    pub du_max: Vec<f64>,
    pub gn_iterations: usize,
}

impl NampcSettings {
    /// The defaults of the Python API for `n_outputs` / `n_inputs`: Np = 30 (every step
    /// costed), Nc = 3, Q = 1, R_u = 0.3, R_du = 0, no limits, one Gauss-Newton iteration.
    pub fn defaults(n_outputs: usize, n_inputs: usize) -> Self {
        NampcSettings {
            horizon: 30,
            horizon_start: 1,
            blocks: vec![1; 3],
            q: vec![1.0; n_outputs],
            r_u: vec![0.3; n_inputs],
            r_du: vec![0.0; n_inputs],
            u_min: vec![f64::NEG_INFINITY; n_inputs],
            u_max: vec![f64::INFINITY; n_inputs],
            du_max: vec![f64::INFINITY; n_inputs],
            gn_iterations: 1,
        }
    }

    pub fn moves(&self) -> usize {
        self.blocks.len()
    }

    /// Check every setting against the system's sizes.
    pub fn validate(&self, n_outputs: usize, n_inputs: usize) -> Result<()> {
        if self.horizon == 0 {
            return Err(CoreError::Setting(
                "horizon (Np) is 0, expected >= 1".into(),
            ));
        }
        limits::check("horizon (Np)", self.horizon, MAX_HORIZON, "MAX_HORIZON")?;
        limits::check("moves (Nc)", self.blocks.len(), MAX_MOVES, "MAX_MOVES")?;
        limits::check(
            "gn_iterations",
            self.gn_iterations,
            MAX_GN_ITERATIONS,
            "MAX_GN_ITERATIONS",
        )?;
        limits::check("n_outputs", n_outputs, MAX_CHANNELS, "MAX_CHANNELS")?;
        limits::check("n_inputs", n_inputs, MAX_CHANNELS, "MAX_CHANNELS")?;
        let nv = n_inputs.saturating_mul(self.blocks.len());
        limits::check(
            "the decision variables (n_inputs x moves)",
            nv,
            MAX_DECISIONS,
            "MAX_DECISIONS",
        )?;
        limits::elements(
            "the prediction Jacobian (Np x n_outputs x n_decisions)",
            &[self.horizon, n_outputs, nv],
        )?;
        limits::elements(
            "the input Jacobian (Np x n_inputs x n_decisions)",
            &[self.horizon, n_inputs, nv],
        )?;
        if self.blocks.len() > self.horizon {
            return Err(CoreError::Setting(format!(
                "moves (Nc) is {}, expected <= horizon (Np) = {}",
                self.blocks.len(),
                self.horizon
            )));
        }
        move_starts(&self.blocks, self.horizon)?;
        if self.horizon_start == 0 || self.horizon_start > self.horizon {
            return Err(CoreError::Setting(format!(
                "horizon_start (N1) is {}, expected 1 <= horizon_start <= horizon (Np) = {}",
                self.horizon_start, self.horizon
            )));
        }
        if self.gn_iterations == 0 {
            return Err(CoreError::Setting(
                "gn_iterations is 0, expected >= 1".into(),
            ));
        }
        check_len("q", self.q.len(), n_outputs)?;
        for (name, v) in [
            ("r_u", &self.r_u),
            ("r_du", &self.r_du),
            ("u_min", &self.u_min),
        ] {
            check_len(name, v.len(), n_inputs)?;
        }
        check_len("u_max", self.u_max.len(), n_inputs)?;
        check_len("du_max", self.du_max.len(), n_inputs)?;
        for (name, v) in [("q", &self.q), ("r_u", &self.r_u), ("r_du", &self.r_du)] {
            for (i, &w) in v.iter().enumerate() {
                if !(w.is_finite() && w >= 0.0) {
                    return Err(CoreError::Setting(format!(
                        "{name}[{i}] is {w}, expected a finite weight >= 0"
                    )));
                }
            }
        }
        for j in 0..n_inputs {
            let (lo, hi, d) = (self.u_min[j], self.u_max[j], self.du_max[j]);
            if lo.is_nan() || hi.is_nan() || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
                return Err(CoreError::Setting(format!(
                    "u_min[{j}] = {lo}, u_max[{j}] = {hi}: expected u_min < inf, u_max > -inf"
                )));
            }
            if lo > hi {
                return Err(CoreError::Setting(format!(
                    "u_min[{j}] = {lo} exceeds u_max[{j}] = {hi}"
                )));
            }
            if d.is_nan() || d <= 0.0 {
                return Err(CoreError::Setting(format!(
                    "du_max[{j}] is {d}, expected > 0 (inf for no limit)"
                )));
            }
        }
        Ok(())
    }
}

/// How a step ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Optimal,
    Constrained,
    IterationLimit,
    Fallback,
    /// Set by the controller tick: a measurement was rejected as an outlier (not fed to RLS or
    /// the error terms; the model's prediction stood in for it). Overrides the step's status.
    Outlier,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Optimal => "optimal",
            Status::Constrained => "constrained",
            Status::IterationLimit => "iteration_limit",
            Status::Fallback => "fallback",
            Status::Outlier => "outlier",
        }
    }
}

/// Result of one NAMPC step.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// Moves, input-major `n_inputs x Nc`.
    pub du: Vec<f64>,
    /// The first move's input `u(k)`.
    pub u: Vec<f64>,
    /// Predictions at the final moves, `Np x n_outputs`.
    pub predicted: Vec<f64>,
    pub cost: f64,
    pub status: Status,
    pub iterations: usize,
}

impl Solution {
    pub fn empty(ni: usize, nc: usize, np: usize, no: usize) -> Self {
        Solution {
            du: vec![0.0; ni * nc],
            u: vec![0.0; ni],
            predicted: vec![0.0; np * no],
            cost: 0.0,
            status: Status::Optimal,
            iterations: 0,
        }
    }
}

/// One constraint row in the QP: kind and the (input, move) it belongs to.
#[derive(Clone, Copy, Debug)]
enum Limit {
    DuUpper,
    DuLower,
    UUpper,
    ULower,
}

/// The NAMPC step with its preallocated workspace.
#[derive(Clone, Debug)]
pub struct Nampc {
    system: System,
    settings: NampcSettings,
    predictor: Predictor,
    qp: QpSolver,
    // constraint layout (fixed by the settings) and data
    limits: Vec<(Limit, usize, usize)>,
    a: Vec<f64>,
    b: Vec<f64>,
    h: Vec<f64>,
    g: Vec<f64>,
    x: Vec<f64>,
    du: Vec<f64>,
    /// The moves of the last linearisation (the predictor's last run with derivatives).
    du_lin: Vec<f64>,
    u_prev: Vec<f64>,
    /// All terms linear: the predictions at the final moves follow from the last
    /// linearisation exactly (no second run).
    linear: bool,
}

impl Nampc {
    pub fn new(system: System, settings: NampcSettings) -> Result<Nampc> {
        let (no, ni) = (system.n_outputs(), system.n_inputs());
        settings.validate(no, ni)?;
        let rows = system.max_lag().max(1);
        let predictor = Predictor::new(&system, rows, settings.horizon, Some(&settings.blocks))?;
        let nc = settings.moves();
        let nv = ni * nc;
        let mut limits = Vec::new();
        for j in 0..ni {
            for m in 0..nc {
                if settings.du_max[j].is_finite() {
                    limits.push((Limit::DuUpper, j, m));
                    limits.push((Limit::DuLower, j, m));
                }
                if settings.u_max[j].is_finite() {
                    limits.push((Limit::UUpper, j, m));
                }
                if settings.u_min[j].is_finite() {
                    limits.push((Limit::ULower, j, m));
                }
            }
        }
        let mut a = vec![0.0; limits.len() * nv];
        for (r, &(kind, j, m)) in limits.iter().enumerate() {
            let row = &mut a[r * nv..(r + 1) * nv];
            match kind {
                Limit::DuUpper => row[j * nc + m] = 1.0,
                Limit::DuLower => row[j * nc + m] = -1.0,
                Limit::UUpper => row[j * nc..=j * nc + m].fill(1.0),
                Limit::ULower => row[j * nc..=j * nc + m].fill(-1.0),
            }
        }
        let nlim = limits.len();
        Ok(Nampc {
            settings,
            predictor,
            qp: QpSolver::new(nv),
            limits,
            a,
            b: vec![0.0; nlim],
            h: vec![0.0; nv * nv],
            g: vec![0.0; nv],
            x: vec![0.0; nv],
            du: vec![0.0; nv],
            du_lin: vec![0.0; nv],
            u_prev: vec![0.0; ni],
            linear: system.is_linear(),
            system,
        })
    }

    /// Cap the QP's iterations (`None`: its default `10 * (n + m)`); tests use it to force the
    /// `IterationLimit` path.
    pub fn set_qp_iteration_limit(&mut self, limit: Option<usize>) {
        self.qp.set_iteration_limit(limit);
    }

    pub fn system(&self) -> &System {
        &self.system
    }
    pub fn settings(&self) -> &NampcSettings {
        &self.settings
    }
    pub fn history_rows(&self) -> usize {
        self.predictor.rows()
    }

    /// A fresh solution buffer of the right sizes.
    pub fn new_solution(&self) -> Solution {
        Solution::empty(
            self.system.n_inputs(),
            self.settings.moves(),
            self.settings.horizon,
            self.system.n_outputs(),
        )
    }

    /// Validate and solve. History: `y`, `e` end at k, `u` ends at k-1; `reference` is
    /// `Np x n_outputs` (`r(k+1) .. r(k+Np)`).
    pub fn solve<T: AsRef<[f64]>>(
        &mut self,
        thetas: &[T],
        h: History<'_>,
        reference: &[f64],
        out: &mut Solution,
    ) -> Result<()> {
        let (no, ni) = (self.system.n_outputs(), self.system.n_inputs());
        self.system.check_thetas(thetas)?;
        self.system.check_history(h)?;
        let History { y, u, e, rows } = h;
        if rows == 0 {
            return Err(CoreError::Shape(
                "histories have 0 rows, expected at least 1 (u_hist[-1] is u(k-1))".into(),
            ));
        }
        check_len("reference", reference.len(), self.settings.horizon * no)?;
        check_finite("reference", reference)?;
        let u_prev = &u[(rows - 1) * ni..rows * ni];
        self.check_u_prev(u_prev)?;
        if rows != self.predictor.rows() {
            self.predictor = Predictor::new(
                &self.system,
                rows,
                self.settings.horizon,
                Some(&self.settings.blocks),
            )?;
        }
        self.predictor.load_history(y, u, e);
        *out = self.new_solution();
        self.solve_loaded(thetas, reference, out);
        Ok(())
    }

    /// `u_prev` within `[u_min, u_max]`.
    pub fn check_u_prev(&self, u_prev: &[f64]) -> Result<()> {
        for (j, &v) in u_prev.iter().enumerate() {
            let (lo, hi) = (self.settings.u_min[j], self.settings.u_max[j]);
            if !(v >= lo && v <= hi) {
                return Err(CoreError::Setting(format!(
                    "u_prev (the last row of u_hist) input {j} is {v}, outside [u_min, u_max] = [{lo}, {hi}]"
                )));
            }
        }
        Ok(())
    }

    /// Access to the predictor's history buffers (`rows = history_rows()`), for callers that
    /// fill them in place before [`Nampc::solve_loaded`].
    pub fn history_mut(&mut self) -> (&mut [f64], &mut [f64], &mut [f64]) {
        self.predictor.history_mut()
    }

    /// Solve with the history already loaded into the predictor; inputs are trusted (validated
    /// by the caller): thetas of the right lengths, finite reference of `Np x n_outputs`, `u_prev`
    /// within limits. Never fails: numerical trouble gives `Status::Fallback`.
    pub fn solve_loaded<T: AsRef<[f64]>>(
        &mut self,
        thetas: &[T],
        reference: &[f64],
        out: &mut Solution,
    ) {
        let ni = self.system.n_inputs();
        let nc = self.settings.moves();
        let nv = ni * nc;
        self.predictor.clear_future_errors();
        self.u_prev.copy_from_slice(self.predictor.u_prev());
        // constraint right-hand sides (x = 0 is feasible since u_prev is within limits)
        for (r, &(kind, j, _)) in self.limits.iter().enumerate() {
            let s = &self.settings;
            self.b[r] = match kind {
                Limit::DuUpper | Limit::DuLower => s.du_max[j],
                Limit::UUpper => s.u_max[j] - self.u_prev[j],
                Limit::ULower => self.u_prev[j] - s.u_min[j],
            };
        }
        self.du.fill(0.0);
        let mut iterations = 0;
        let mut hit_limit = false;
        let mut active = 0;
        let mut failed = false;
        for _ in 0..self.settings.gn_iterations {
            self.predictor.set_moves(&self.du);
            self.predictor.run(&self.system, thetas, true);
            let yhat = self.predictor.predictions();
            let jac = self.predictor.jacobian();
            if !yhat.iter().chain(jac.iter()).all(|v| v.is_finite()) {
                failed = true;
                break;
            }
            // H = J^T Q J + T^T Ru T + Rdu ;  g = J^T Q (r - yhat + J du) - T^T Ru u_prev
            self.h.fill(0.0);
            self.g.fill(0.0);
            let q = &self.settings.q;
            // the rows of the uncosted leading steps drop out (a whole number of steps, so the
            // row index modulo n_outputs still names the output)
            let skip = (self.settings.horizon_start - 1) * q.len();
            let (jac, yhat, reference) = (&jac[skip * nv..], &yhat[skip..], &reference[skip..]);
            let (h, g, du) = (&mut self.h[..], &mut self.g[..], &self.du[..]);
            match nv {
                2 => gauss_newton_sums::<2>(h, g, jac, yhat, reference, du, q),
                3 => gauss_newton_sums::<3>(h, g, jac, yhat, reference, du, q),
                4 => gauss_newton_sums::<4>(h, g, jac, yhat, reference, du, q),
                6 => gauss_newton_sums::<6>(h, g, jac, yhat, reference, du, q),
                8 => gauss_newton_sums::<8>(h, g, jac, yhat, reference, du, q),
                10 => gauss_newton_sums::<10>(h, g, jac, yhat, reference, du, q),
                _ => gauss_newton_sums::<0>(h, g, jac, yhat, reference, du, q),
            }
            for j in 0..ni {
                let (ru, rdu, up) = (self.settings.r_u[j], self.settings.r_du[j], self.u_prev[j]);
                for a in 0..nc {
                    let ia = j * nc + a;
                    for b in a..nc {
                        self.h[ia * nv + j * nc + b] += ru * (nc - b) as f64;
                    }
                    self.h[ia * nv + ia] += rdu;
                    self.g[ia] -= ru * up * (nc - a) as f64;
                }
            }
            for a in 0..nv {
                for b in 0..a {
                    self.h[a * nv + b] = self.h[b * nv + a];
                }
            }
            let outcome = self
                .qp
                .solve(&self.h, &self.g, &self.a, &self.b, &mut self.x);
            iterations += 1;
            match outcome.status {
                QpStatus::Failed => {
                    failed = true;
                    iterations -= 1;
                    break;
                }
                QpStatus::IterationLimit => hit_limit = true,
                QpStatus::Optimal => {}
            }
            if !self.x.iter().all(|v| v.is_finite()) {
                failed = true;
                iterations -= 1;
                break;
            }
            active = outcome.active;
            self.du_lin.copy_from_slice(&self.du);
            self.du.copy_from_slice(&self.x);
        }
        if !failed {
            // Whatever the QP returned (an iterate cut off by its iteration limit, or a point
            // whose working-set rows drifted by rounding), the applied moves satisfy every box.
            self.make_feasible();
            if self.linear {
                // affine in the moves: yhat(du) = yhat(du_lin) + J (du - du_lin)
                self.predictor.shift_linear(&self.du_lin, &self.du);
            } else {
                self.predictor.set_moves(&self.du);
                self.predictor.run(&self.system, thetas, false);
            }
            failed = !self.predictor.predictions().iter().all(|v| v.is_finite());
        }
        if failed {
            self.du.fill(0.0);
            self.predictor.set_moves(&self.du);
            self.predictor.run(&self.system, thetas, false);
        }
        out.status = if failed {
            Status::Fallback
        } else if hit_limit {
            Status::IterationLimit
        } else if active > 0 {
            Status::Constrained
        } else {
            Status::Optimal
        };
        out.iterations = iterations;
        out.du.copy_from_slice(&self.du);
        // clip: only removes rounding at an active bound, so u(k) passes the next u_prev check
        for j in 0..ni {
            let v = self.u_prev[j] + self.du[j * nc];
            out.u[j] = v.max(self.settings.u_min[j]).min(self.settings.u_max[j]);
        }
        out.predicted.copy_from_slice(self.predictor.predictions());
        out.cost = self.cost(reference);
    }

    /// Move `self.du` into the feasible set, leaving a feasible point unchanged: for each input,
    /// move by move, clip `dU` to `[-du_max, du_max]` intersected with the step that keeps the
    /// input level in `[u_min, u_max]`. The intersection always contains 0 (the previous level
    /// is within the limits, by induction from `u_prev`), so the clipped point is feasible.
    fn make_feasible(&mut self) {
        let nc = self.settings.moves();
        for j in 0..self.system.n_inputs() {
            let (lo, hi) = (self.settings.u_min[j], self.settings.u_max[j]);
            let dmax = self.settings.du_max[j];
            let mut level = self.u_prev[j];
            for m in 0..nc {
                let d = &mut self.du[j * nc + m];
                let down = (-dmax).max(lo - level).min(0.0);
                let up = dmax.min(hi - level).max(0.0);
                *d = d.max(down).min(up);
                // the clipped level, kept inside the box against rounding of level + d
                level = (level + *d).max(lo).min(hi);
            }
        }
    }

    /// The cost at the current moves with the predictor's (nonlinear) predictions.
    fn cost(&self, reference: &[f64]) -> f64 {
        let no = self.system.n_outputs();
        let ni = self.system.n_inputs();
        let nc = self.settings.moves();
        let yhat = self.predictor.predictions();
        let skip = (self.settings.horizon_start - 1) * no;
        let mut j = 0.0;
        for (i, (r, y)) in reference.iter().zip(yhat).enumerate().skip(skip) {
            let d = r - y;
            j += self.settings.q[i % no] * d * d;
        }
        for jn in 0..ni {
            let mut level = self.u_prev[jn];
            for m in 0..nc {
                let d = self.du[jn * nc + m];
                level += d;
                j += self.settings.r_u[jn] * level * level + self.settings.r_du[jn] * d * d;
            }
        }
        j
    }
}

avx2_dispatch! {
    /// `h += J^T Q J` (whole rows; only the upper triangle is used afterwards) and
    /// `g += J^T Q (r - yhat + J du)` over the `Np x n_outputs` rows of `jac`, with `Q` the
    /// per-output weights `q`. `NV` is the row length `du.len()` when it is a constant (0: any).
    /// Runs the AVX2 build of the same code where the CPU has it (identical results).
    fn gauss_newton_sums[const NV: usize](
        h: &mut [f64],
        g: &mut [f64],
        jac: &[f64],
        yhat: &[f64],
        reference: &[f64],
        du: &[f64],
        q: &[f64],
    ) => gauss_newton_sums_body[NV];
}

#[inline(always)]
fn gauss_newton_sums_body<const NV: usize>(
    h: &mut [f64],
    g: &mut [f64],
    jac: &[f64],
    yhat: &[f64],
    reference: &[f64],
    du: &[f64],
    q: &[f64],
) {
    debug_assert!(NV == 0 || NV == du.len());
    let nv = if NV == 0 { du.len() } else { NV };
    let no = q.len();
    let (h, g, du) = (&mut h[..nv * nv], &mut g[..nv], &du[..nv]);
    for (jo, (row, (&rj, &yj))) in jac
        .chunks_exact(nv)
        .zip(reference.iter().zip(yhat))
        .enumerate()
    {
        let qo = q[jo % no];
        if qo == 0.0 {
            continue;
        }
        let lin: f64 = row.iter().zip(du).map(|(a, b)| a * b).sum();
        let resid = qo * (rj - yj + lin);
        for (h_row, &ja) in h.chunks_exact_mut(nv).zip(row) {
            let ra = qo * ja;
            for (hb, &jb) in h_row.iter_mut().zip(row) {
                *hb += ra * jb;
            }
        }
        for (ga, &ja) in g.iter_mut().zip(row) {
            *ga += ja * resid;
        }
    }
}

#[cfg(test)]
mod tests;
