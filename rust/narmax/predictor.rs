//! Np-step prediction and the exact forward-mode Jacobian of the predictions with respect
//! to blocked input moves, on preallocated buffers.

use super::linear::{Buffers, JacobianOut, LinearPlan};
use super::structure::Target;
use super::system::{BlockSignal, System};
use super::term_eval::{dot4, general_term, lag_product};
use crate::error::{CoreError, Result};
use crate::limits::{self, MAX_DECISIONS, MAX_HORIZON, MAX_MOVES};

/// Validate `blocks` against the horizon and return the move start steps.
pub fn move_starts(blocks: &[usize], np: usize) -> Result<Vec<usize>> {
    if blocks.is_empty() {
        return Err(CoreError::Setting("moves (Nc) is 0, expected >= 1".into()));
    }
    limits::check("moves (Nc)", blocks.len(), MAX_MOVES, "MAX_MOVES")?;
    limits::check("horizon (Np)", np, MAX_HORIZON, "MAX_HORIZON")?;
    if let Some(i) = blocks.iter().position(|&b| b == 0) {
        return Err(CoreError::Setting(format!(
            "blocks[{i}] is 0, expected block lengths >= 1"
        )));
    }
    // checked: huge block lengths must not wrap around to a small sum
    let total = blocks
        .iter()
        .try_fold(0usize, |acc, &b| acc.checked_add(b))
        .unwrap_or(usize::MAX);
    if total > np {
        return Err(CoreError::Setting(format!(
            "blocks sum to {total}, expected <= horizon (Np) = {np}"
        )));
    }
    let mut starts = Vec::with_capacity(blocks.len());
    let mut s = 0;
    for &b in blocks {
        starts.push(s);
        s += b;
    }
    Ok(starts)
}

/// Preallocated buffers for repeated predictions over a fixed history length and horizon.
///
/// Layout: output/error buffers hold rows for times `k-L+1 .. k+Np` (the last `Np` rows are the
/// future), the input buffer rows for times `k-L .. k+Np-1` (the last `Np` rows are `u(k+s)`).
#[derive(Clone, Debug)]
pub struct Predictor {
    rows: usize,
    np: usize,
    no: usize,
    ni: usize,
    nc: usize,
    nv: usize,
    starts: Vec<usize>,
    ybuf: Vec<f64>,
    ubuf: Vec<f64>,
    ebuf: Vec<f64>,
    /// d yhat(k+j+1) / d dU: `np x no x nv`.
    pub(super) dy: Vec<f64>,
    /// d u(k+s) / d dU: `np x ni x nv` (constant for given blocks).
    du: Vec<f64>,
    vals: Vec<f64>,
    dscale: Vec<f64>,
    /// Per-run derivative coefficients of the linear terms on the predicted output levels
    /// (see `linear_coefficients`): `lvl[(s * no + ch) * lm + lag - 1]`, lags `1..=lm`.
    lvl: Vec<f64>,
    lm: usize,
    /// Per structure (`yjac_ranges`), the outputs with a nonzero `lvl` coefficient as
    /// `(lvl offset, first jcm row)`.
    yjac: Vec<(usize, usize)>,
    yjac_ranges: Vec<(usize, usize)>,
    /// The rows of `dy` channel-major with `lm` zero rows in front (the history's derivatives):
    /// row `ch * (lm + np) + lm + j` is `d yhat_ch(k+j+1) / d dU` (`nv` each).
    jcm: Vec<f64>,
    /// Prefix sums over the lags of the input coefficients, per structure and input:
    /// `ucum[(s * ni + ch) * uw + n] = sum_{lag = 1..=n} c(ch, lag)` (`uw` entries each).
    ucum: Vec<f64>,
    uw: usize,
    /// Per structure (`ujac_ranges`), the inputs it has terms of as `(ucum offset, first
    /// column of the input's moves)`.
    ujac: Vec<(usize, usize)>,
    ujac_ranges: Vec<(usize, usize)>,
    dense: Vec<f64>,
    /// Channel-major copies of the signals for the dense blocks, `rows + np` samples per
    /// channel (time as in `ybuf` / `ubuf`): output levels, output increments, inputs, errors.
    /// One buffer, `[y (no), dy (no), u (ni), e (no)] x (rows + np)`.
    cm: Vec<f64>,
    /// Per structure (`seg_ranges`), its blocks as `(coefficient offset, lags, start)`: at
    /// step j the block's window is `cm[start + j .. start + j + lags]`.
    segs: Vec<(usize, usize, usize)>,
    seg_ranges: Vec<(usize, usize)>,
    /// The dense block coefficients of every structure for the thetas of the run.
    coef: Vec<f64>,
    coef_ranges: Vec<(usize, usize)>,
    /// Scratch of `shift_linear` (`nv`).
    delta: Vec<f64>,
    /// The path of a system of linear terms only ([`System::is_linear`]), which every run of
    /// such a system takes.
    linear: Option<LinearPlan>,
}

impl Predictor {
    /// Buffers for `system`, history length `rows` (>= max_lag), horizon `np`, and optional
    /// move blocking (`None`: future inputs are given directly).
    pub fn new(system: &System, rows: usize, np: usize, blocks: Option<&[usize]>) -> Result<Self> {
        if rows < system.max_lag {
            return Err(CoreError::Shape(format!(
                "histories have {rows} rows, expected at least max_lag = {}",
                system.max_lag
            )));
        }
        if np == 0 {
            return Err(CoreError::Setting(
                "horizon (Np) is 0, expected >= 1".into(),
            ));
        }
        limits::check("horizon (Np)", np, MAX_HORIZON, "MAX_HORIZON")?;
        let (no, ni) = (system.n_outputs, system.n_inputs);
        let starts = match blocks {
            Some(b) => move_starts(b, np)?,
            None => Vec::new(),
        };
        let nc = starts.len();
        let nv = ni * nc;
        limits::check(
            "the decision variables (n_inputs x moves)",
            nv,
            MAX_DECISIONS,
            "MAX_DECISIONS",
        )?;
        // every buffer size below, checked before the first allocation
        let total_rows = limits::add("history rows + horizon", rows, np)?;
        limits::elements("the output prediction buffer", &[total_rows, no])?;
        limits::elements("the input prediction buffer", &[total_rows, ni])?;
        limits::elements(
            "the prediction Jacobian (Np x n_outputs x n_decisions)",
            &[np, no, nv],
        )?;
        limits::elements(
            "the input Jacobian (Np x n_inputs x n_decisions)",
            &[np, ni, nv],
        )?;
        let mut du = vec![0.0; np * ni * nv];
        for s in 0..np {
            for j in 0..ni {
                for (m, &sm) in starts.iter().enumerate() {
                    if sm <= s {
                        du[(s * ni + j) * nv + j * nc + m] = 1.0;
                    }
                }
            }
        }
        // the block windows in the channel-major buffer (see `cm`)
        let tl = rows + np;
        let mut segs = Vec::new();
        let mut seg_ranges = Vec::with_capacity(no);
        for plan in &system.plans {
            let s0 = segs.len();
            for b in &plan.blocks {
                let (first, tau) = match b.signal {
                    BlockSignal::Output => (0, rows),
                    BlockSignal::Increment => (no, rows),
                    BlockSignal::Input => (2 * no, rows + 1),
                    BlockSignal::Error => (2 * no + ni, rows),
                };
                segs.push((b.off, b.lags, (first + b.ch) * tl + tau - b.lags));
            }
            seg_ranges.push((s0, segs.len()));
        }
        Ok(Predictor {
            rows,
            np,
            no,
            ni,
            nc,
            nv,
            starts,
            ybuf: vec![0.0; total_rows * no],
            ubuf: vec![0.0; total_rows * ni],
            ebuf: vec![0.0; total_rows * no],
            dy: vec![0.0; np * no * nv],
            du,
            vals: vec![0.0; system.max_factors.max(1)],
            dscale: vec![0.0; system.max_factors.max(1)],
            lvl: vec![0.0; no * no * (system.max_lag + 1)],
            lm: system.max_lag + 1,
            yjac: Vec::with_capacity(no * no),
            yjac_ranges: Vec::with_capacity(no),
            jcm: vec![0.0; no * (system.max_lag + 1 + np) * nv],
            ucum: vec![0.0; no * ni * (system.max_lag + 2)],
            uw: system.max_lag + 2,
            ujac: Vec::with_capacity(no * ni),
            ujac_ranges: Vec::with_capacity(no),
            dense: vec![0.0; (no + ni) * (system.max_lag + 2)],
            cm: vec![0.0; (rows + np) * (3 * no + ni)],
            segs,
            seg_ranges,
            coef: vec![0.0; system.plans.iter().map(|p| p.width).sum()],
            coef_ranges: Vec::with_capacity(no),
            delta: vec![0.0; nv],
            linear: system
                .is_linear()
                .then(|| LinearPlan::new(system, rows, np)),
        })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }
    pub fn horizon(&self) -> usize {
        self.np
    }
    pub fn n_decisions(&self) -> usize {
        self.nv
    }
    pub fn starts(&self) -> &[usize] {
        &self.starts
    }

    /// Copy the histories (unchecked lengths: `rows` rows each). The future error rows are zeroed.
    pub fn load_history(&mut self, y: &[f64], u: &[f64], e: &[f64]) {
        let (l, no, ni) = (self.rows, self.no, self.ni);
        self.ybuf[..l * no].copy_from_slice(&y[..l * no]);
        self.ubuf[..l * ni].copy_from_slice(&u[..l * ni]);
        self.ebuf[..l * no].copy_from_slice(&e[..l * no]);
        self.ebuf[l * no..].fill(0.0);
    }

    /// Mutable views of the history parts of the buffers (for callers that fill them in place,
    /// e.g. from a ring buffer). Call [`Predictor::clear_future_errors`] afterwards.
    pub fn history_mut(&mut self) -> (&mut [f64], &mut [f64], &mut [f64]) {
        let (l, no, ni) = (self.rows, self.no, self.ni);
        (
            &mut self.ybuf[..l * no],
            &mut self.ubuf[..l * ni],
            &mut self.ebuf[..l * no],
        )
    }

    pub fn clear_future_errors(&mut self) {
        let l = self.rows * self.no;
        self.ebuf[l..].fill(0.0);
    }

    /// The last input of the history, `u(k-1)`.
    pub fn u_prev(&self) -> &[f64] {
        let l = self.rows;
        if l == 0 {
            &self.ubuf[..0]
        } else {
            &self.ubuf[(l - 1) * self.ni..l * self.ni]
        }
    }

    /// Future inputs directly (`np x ni`).
    pub fn set_future_inputs(&mut self, u_future: &[f64]) {
        let off = self.rows * self.ni;
        self.ubuf[off..].copy_from_slice(&u_future[..self.np * self.ni]);
    }

    /// Future inputs from moves: `u_j(k+s) = u_j(k-1) + sum_{m: s_m <= s} du[j*nc+m]`.
    /// With an empty history `u(k-1)` is taken as 0.
    pub fn set_moves(&mut self, du: &[f64]) {
        let (l, ni, nc) = (self.rows, self.ni, self.nc);
        for j in 0..ni {
            let mut level = if l == 0 {
                0.0
            } else {
                self.ubuf[(l - 1) * ni + j]
            };
            let mut m = 0;
            for s in 0..self.np {
                while m < nc && self.starts[m] == s {
                    level += du[j * nc + m];
                    m += 1;
                }
                self.ubuf[(l + s) * ni + j] = level;
            }
        }
    }

    /// Future input row `s` (`u(k+s)`).
    pub fn future_input(&self, s: usize) -> &[f64] {
        let off = (self.rows + s) * self.ni;
        &self.ubuf[off..off + self.ni]
    }

    /// Predictions `np x no` from the last [`Predictor::run`].
    pub fn predictions(&self) -> &[f64] {
        &self.ybuf[self.rows * self.no..]
    }

    /// Jacobian `np x no x nv` from the last [`Predictor::run`] with `jacobian = true`.
    pub fn jacobian(&self) -> &[f64] {
        &self.dy
    }

    /// Run the recursion (thetas unchecked: one per structure, right lengths; `sys` the system
    /// of [`Predictor::new`]). With `jacobian`, also propagate the derivatives with respect to
    /// the moves. A system of linear terms only runs the linear path (`narmax/linear.rs`).
    pub fn run<T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T], jacobian: bool) {
        // the derivative rows are `nv` long: common sizes (nv = 2, 3, 4, 6, 8, 10, e.g. 2 inputs
        // x 1-5 moves) get a copy with `nv` a constant (fully unrolled row updates), everything
        // else the general one
        let with_jacobian = jacobian && self.nv > 0;
        if let Some(plan) = &mut self.linear {
            let buffers = Buffers {
                rows: self.rows,
                np: self.np,
                ybuf: &mut self.ybuf,
                ubuf: &self.ubuf,
                ebuf: &self.ebuf,
            };
            let out = with_jacobian.then_some(JacobianOut {
                starts: &self.starts,
                dy: &mut self.dy,
            });
            return plan.run(sys, thetas, buffers, out);
        }
        if !with_jacobian {
            return self.run_n::<0, T>(sys, thetas, false);
        }
        match self.nv {
            2 => run_jacobian::<2, T>(self, sys, thetas),
            3 => run_jacobian::<3, T>(self, sys, thetas),
            4 => run_jacobian::<4, T>(self, sys, thetas),
            6 => run_jacobian::<6, T>(self, sys, thetas),
            8 => run_jacobian::<8, T>(self, sys, thetas),
            10 => run_jacobian::<10, T>(self, sys, thetas),
            _ => run_jacobian::<0, T>(self, sys, thetas),
        }
    }

    /// [`Predictor::run`] with `nv == NV` (`NV = 0`: any `nv`).
    #[inline(always)]
    pub(super) fn run_n<const NV: usize, T: AsRef<[f64]>>(
        &mut self,
        sys: &System,
        thetas: &[T],
        jacobian: bool,
    ) {
        debug_assert!(NV == 0 || NV == self.nv);
        let nv = if NV == 0 { self.nv } else { NV };
        let (l, no, ni, nc) = (self.rows, self.no, self.ni, self.nc);
        let jac = jacobian && nv > 0;
        if jac {
            self.linear_coefficients(sys, thetas);
        }
        self.block_coefficients(sys, thetas);
        self.load_channel_major();
        let tl = l + self.np;
        for j in 0..self.np {
            let tau_y = l + j;
            let tau_u = l + j + 1;
            let (dy_prev, dy_rest) = self.dy.split_at_mut(j * no * nv);
            let dy_row = &mut dy_rest[..no * nv];
            if jac {
                dy_row.fill(0.0);
            }
            for (s, (&(t0, t1), theta)) in sys.struct_terms.iter().zip(thetas).enumerate() {
                let theta = &theta.as_ref()[..t1 - t0];
                let plan = &sys.plans[s];
                let out_grad = &mut dy_row[s * nv..(s + 1) * nv];
                if jac {
                    // the linear terms and the increment base, merged per (output, lag): a
                    // dense product of the coefficients with the derivative rows of the
                    // `lm` steps before j (zero rows before the horizon), newest first
                    let lm = self.lm;
                    let (a0, a1) = self.yjac_ranges[s];
                    for &(w0, r0) in &self.yjac[a0..a1] {
                        let w = &self.lvl[w0..w0 + lm];
                        let rows = &self.jcm[(r0 + j) * nv..(r0 + j + lm) * nv];
                        lag_product::<NV>(out_grad, w, rows);
                    }
                    // d u_ch(k+r) / d dU is 1 at the moves of input ch started by step r, so
                    // move m of input ch collects the input coefficients of the lags
                    // 1 ..= j + 1 - start_m: one prefix sum
                    let uw = self.uw;
                    let (b0, b1) = self.ujac_ranges[s];
                    for &(c0, col) in &self.ujac[b0..b1] {
                        let cum = &self.ucum[c0..c0 + uw];
                        let g = &mut out_grad[col..col + nc];
                        for (gm, &sm) in g.iter_mut().zip(&self.starts) {
                            if sm <= j {
                                *gm += cum[(j + 1 - sm).min(uw - 1)];
                            }
                        }
                    }
                }
                let base = match sys.structures[s].target {
                    Target::Level => 0.0,
                    Target::Increment => self.ybuf[(tau_y - 1) * no + s],
                };
                // the linear terms: one dense dot product per (signal, channel) block over
                // its window of samples before row tau_y (outputs) / tau_u (inputs)
                let (k0, k1) = self.coef_ranges[s];
                let coef = &self.coef[k0..k1];
                let mut acc = 0.0;
                let (g0, g1) = self.seg_ranges[s];
                for &(off, lags, start) in &self.segs[g0..g1] {
                    acc += dot4(
                        &coef[off..off + lags],
                        &self.cm[start + j..start + j + lags],
                    );
                }
                for &(k, f0, f1) in &plan.general {
                    acc += general_term(
                        &sys.factors[f0..f1],
                        theta[k],
                        (j, tau_y, tau_u),
                        (no, ni, nv),
                        (&self.ybuf, &self.ubuf, &self.ebuf),
                        (&mut self.vals, &mut self.dscale),
                        jac.then_some((&self.du[..], &*dy_prev, &mut *out_grad)),
                    );
                }
                if jac {
                    let row = s * (self.lm + self.np) + self.lm + j;
                    self.jcm[row * nv..(row + 1) * nv].copy_from_slice(out_grad);
                }
                let v = base + acc;
                self.ybuf[tau_y * no + s] = v;
                self.cm[s * tl + tau_y] = v;
                self.cm[(no + s) * tl + tau_y] = v - self.ybuf[(tau_y - 1) * no + s];
            }
        }
    }

    /// The dense block coefficients of every structure for `thetas` (see [`Block`]).
    fn block_coefficients<T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T]) {
        self.coef.fill(0.0);
        self.coef_ranges.clear();
        let mut k0 = 0;
        for (plan, theta) in sys.plans.iter().zip(thetas) {
            let coef = &mut self.coef[k0..k0 + plan.width];
            for (slot, &th) in plan.slots.iter().zip(theta.as_ref()) {
                if let Some(i) = *slot {
                    coef[i] += th;
                }
            }
            self.coef_ranges.push((k0, k0 + plan.width));
            k0 += plan.width;
        }
    }

    /// Copy the history and the future inputs into the channel-major buffers (the predicted
    /// rows are written by the run itself; the future errors are zero).
    fn load_channel_major(&mut self) {
        let (l, no, ni) = (self.rows, self.no, self.ni);
        let tl = l + self.np;
        let (y, rest) = self.cm.split_at_mut(no * tl);
        let (dy, rest) = rest.split_at_mut(no * tl);
        let (u, e) = rest.split_at_mut(ni * tl);
        for ch in 0..no {
            let (y, dy, e) = (
                &mut y[ch * tl..(ch + 1) * tl],
                &mut dy[ch * tl..(ch + 1) * tl],
                &mut e[ch * tl..(ch + 1) * tl],
            );
            for t in 0..l {
                y[t] = self.ybuf[t * no + ch];
                e[t] = self.ebuf[t * no + ch];
            }
            dy[0] = 0.0;
            for t in 1..l {
                dy[t] = y[t] - y[t - 1];
            }
            e[l..].fill(0.0);
        }
        for ch in 0..ni {
            for (t, v) in u[ch * tl..(ch + 1) * tl].iter_mut().enumerate() {
                *v = self.ubuf[t * ni + ch];
            }
        }
    }

    /// For a system of linear terms only ([`System::is_linear`]), whose predictions are affine
    /// in the moves: move the predictions of the last run with derivatives, made at the moves
    /// `from`, to the moves `to` along its Jacobian (exact up to rounding), and set the future
    /// inputs to `to`. Replaces a second run at `to`.
    pub fn shift_linear(&mut self, from: &[f64], to: &[f64]) {
        for ((d, a), b) in self.delta.iter_mut().zip(from).zip(to) {
            *d = b - a;
        }
        match self.nv {
            6 => self.shift_rows::<6>(),
            10 => self.shift_rows::<10>(),
            _ => self.shift_rows::<0>(),
        }
        self.set_moves(to);
    }

    /// `yhat += J delta` row by row (`NV`: the row length when constant, 0: any).
    fn shift_rows<const NV: usize>(&mut self) {
        let nv = if NV == 0 { self.nv } else { NV };
        let off = self.rows * self.no;
        let delta = &self.delta[..nv];
        for (y, row) in self.ybuf[off..].iter_mut().zip(self.dy.chunks_exact(nv)) {
            let mut acc = 0.0;
            for (a, b) in row.iter().zip(delta) {
                acc += a * b;
            }
            *y += acc;
        }
    }

    /// The derivative coefficients of the linear terms (and the increment base) for `thetas`:
    /// per structure and output the dense coefficients over the lags on the predicted
    /// `d y / d dU` rows (equal (output, lag) pairs merged), and the prefix sums of the input
    /// coefficients over the lags.
    fn linear_coefficients<T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T]) {
        let (no, ni) = (self.no, self.ni);
        let w = sys.max_lag + 2;
        self.yjac.clear();
        self.yjac_ranges.clear();
        self.ujac.clear();
        self.ujac_ranges.clear();
        for (s, theta) in thetas.iter().enumerate().take(sys.struct_terms.len()) {
            self.dense.fill(0.0);
            let (dy, du) = self.dense.split_at_mut(no * w);
            sys.linear_coefficients(
                s,
                theta.as_ref(),
                |ch, lag, v| dy[ch * w + lag] += v,
                |ch, lag, v| du[ch * w + lag] += v,
            );
            let (lm, np) = (self.lm, self.np);
            let a0 = self.yjac.len();
            for ch in 0..no {
                let w0 = (s * no + ch) * lm;
                let lvl = &mut self.lvl[w0..w0 + lm];
                lvl.copy_from_slice(&dy[ch * w + 1..ch * w + 1 + lm]);
                if lvl.iter().any(|&c| c != 0.0) {
                    self.yjac.push((w0, ch * (lm + np)));
                }
            }
            self.yjac_ranges.push((a0, self.yjac.len()));
            let b0 = self.ujac.len();
            for ch in 0..ni {
                let cum = &mut self.ucum[(s * ni + ch) * w..][..w];
                let mut acc = 0.0;
                let mut any = false;
                cum[0] = 0.0;
                for lag in 1..w {
                    let c = du[ch * w + lag];
                    any |= c != 0.0;
                    acc += c;
                    cum[lag] = acc;
                }
                if any {
                    self.ujac.push(((s * ni + ch) * w, ch * self.nc));
                }
            }
            self.ujac_ranges.push((b0, self.ujac.len()));
        }
    }
}

avx2_dispatch! {
    /// [`Predictor::run`] with derivatives (`nv == NV`, 0: any), in its AVX2 build where the
    /// CPU has it (the same operations in the same order, only wider vectors for the
    /// derivative rows: identical results).
    fn run_jacobian[const NV: usize, T: AsRef<[f64]>](p: &mut Predictor, sys: &System, thetas: &[T])
        => run_jacobian_body[NV, T];
}

#[inline(always)]
fn run_jacobian_body<const NV: usize, T: AsRef<[f64]>>(
    p: &mut Predictor,
    sys: &System,
    thetas: &[T],
) {
    p.run_n::<NV, T>(sys, thetas, true)
}
