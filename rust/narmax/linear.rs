//! The prediction of a system of linear terms only ([`System::is_linear`]) on time-major
//! windows, and its Jacobian from one step response per input.
//!
//! Every term of such a system is one signal sample (`y`, `dy`, `u` or `e` of a channel at a
//! lag). The signals the system reads are kept time-major, one row per time with one column per
//! (signal, channel) read: the regressor of every output at a step is then one contiguous window
//! of rows, and its prediction one dot product with a dense coefficient window (zeros where the
//! structure has no term).
//!
//! The derivatives of the predictions with respect to the input moves do not involve the
//! predicted values and follow the same recursion, with the same coefficients, at every step;
//! the derivative of the future input `u_ch(k+s)` with respect to move m of input ch is a unit
//! step starting at `s = start_m`. So the Jacobian column of move m of input ch is the response
//! of the predicted outputs to a unit step of input ch from step 0, delayed by `start_m` steps
//! (zero before): one response per input instead of one derivative per move.

use super::structure::Target;
use super::system::System;
use super::term::SignalKind;
use super::term_eval::dot4;

/// A column of the time-major signal rows: the signal kind and its channel.
type Column = (SignalKind, usize);

/// Buffers and coefficient layout of the linear path for one system, history length and
/// horizon.
#[derive(Clone, Debug)]
pub(super) struct LinearPlan {
    /// Columns of a signal row.
    cols: Vec<Column>,
    /// Rows of the value window: the largest lag of any term.
    lw: usize,
    /// Per structure and term, the term's place in its structure's coefficient window
    /// (`coef_ranges`): `(lw - lag) * cols + column`.
    slots: Vec<usize>,
    slot_ranges: Vec<(usize, usize)>,
    /// The value coefficient windows (`lw x cols` per structure) for the thetas of the run.
    coef: Vec<f64>,
    /// The signal rows: row `t` holds the signals at the time of output row `t` of the
    /// predictor (`(rows + np) x cols`).
    sig: Vec<f64>,
    /// Rows of the step-response window (`max_lag + 1`).
    lm: usize,
    /// Per structure, the derivative coefficients on the predicted output levels as a window
    /// (`lm x no`, oldest lag first): a `y` term at lag L weighs L, a `dy` term +theta at L and
    /// -theta at L + 1, an increment target +1 at lag 1.
    lcoef: Vec<f64>,
    /// Per structure and input, the prefix sums over the lags of the input coefficients
    /// (`uw` entries: `ucum[n] = sum_{lag = 1..=n} c(lag)`).
    ucum: Vec<f64>,
    uw: usize,
    /// Per input, the step responses time-major with `lm` zero rows in front: row `lm + j`
    /// holds `d yhat(k+j+1) / d (unit step of the input from step 0)`, one value per output.
    step: Vec<f64>,
}

/// The predictor buffers a linear run reads and writes (see `Predictor`).
pub(super) struct Buffers<'a> {
    pub(super) rows: usize,
    pub(super) np: usize,
    pub(super) ybuf: &'a mut [f64],
    pub(super) ubuf: &'a [f64],
    pub(super) ebuf: &'a [f64],
}

/// Where a run with derivatives writes the Jacobian (`np x no x nv`, input-major columns).
pub(super) struct JacobianOut<'a> {
    pub(super) starts: &'a [usize],
    pub(super) dy: &'a mut [f64],
}

impl LinearPlan {
    /// The plan of a linear `sys` (see [`System::is_linear`]) for `rows` history rows and
    /// horizon `np`.
    pub(super) fn new(sys: &System, rows: usize, np: usize) -> LinearPlan {
        let (no, ni) = (sys.n_outputs, sys.n_inputs);
        let mut cols: Vec<Column> = Vec::new();
        let mut lw = 1;
        // the column of every term, structure by structure and term by term
        let mut term_cols = Vec::new();
        for s in &sys.structures {
            for t in &s.terms {
                let f = &t.factors[0];
                lw = lw.max(f.lag);
                let c = match cols.iter().position(|&c| c == (f.kind, f.channel)) {
                    Some(c) => c,
                    None => {
                        cols.push((f.kind, f.channel));
                        cols.len() - 1
                    }
                };
                term_cols.push(c);
            }
        }
        let w = cols.len();
        let mut slots = Vec::new();
        let mut slot_ranges = Vec::with_capacity(no);
        let mut next_col = term_cols.iter();
        for s in &sys.structures {
            let a = slots.len();
            for (t, &c) in s.terms.iter().zip(&mut next_col) {
                slots.push((lw - t.factors[0].lag) * w + c);
            }
            slot_ranges.push((a, slots.len()));
        }
        let lm = sys.max_lag + 1;
        let uw = sys.max_lag + 2;
        LinearPlan {
            lw,
            slots,
            slot_ranges,
            coef: vec![0.0; no * lw * w],
            sig: vec![0.0; (rows + np) * w],
            lm,
            lcoef: vec![0.0; no * lm * no],
            ucum: vec![0.0; no * ni * uw],
            uw,
            step: vec![0.0; ni * (lm + np) * no],
            cols,
        }
    }

    /// Predict (and with `jac`, the Jacobian) for the histories and future inputs in `b`.
    pub(super) fn run<T: AsRef<[f64]>>(
        &mut self,
        sys: &System,
        thetas: &[T],
        b: Buffers<'_>,
        jac: Option<JacobianOut<'_>>,
    ) {
        run_avx2(self, sys, thetas, b, jac)
    }

    fn load_coefficients<T: AsRef<[f64]>>(&mut self, thetas: &[T]) {
        let size = self.lw * self.cols.len();
        self.coef.fill(0.0);
        for (s, (&(a, z), theta)) in self.slot_ranges.iter().zip(thetas).enumerate() {
            let coef = &mut self.coef[s * size..(s + 1) * size];
            for (&slot, &th) in self.slots[a..z].iter().zip(theta.as_ref()) {
                coef[slot] += th;
            }
        }
    }

    /// The signal value of column `c` at output row `t` (inputs of the same time are input
    /// row `t + 1`; the increment at row 0 is never read and set to 0).
    #[inline(always)]
    fn signal(c: Column, t: usize, b: &Buffers<'_>, (no, ni): (usize, usize)) -> f64 {
        match c {
            (SignalKind::Output, ch) => b.ybuf[t * no + ch],
            (SignalKind::OutputIncrement, ch) => {
                if t == 0 {
                    0.0
                } else {
                    b.ybuf[t * no + ch] - b.ybuf[(t - 1) * no + ch]
                }
            }
            (SignalKind::Input, ch) => b.ubuf.get((t + 1) * ni + ch).copied().unwrap_or(0.0),
            (SignalKind::Error, ch) => b.ebuf[t * no + ch],
        }
    }

    #[inline(always)]
    fn run_body<T: AsRef<[f64]>>(
        &mut self,
        sys: &System,
        thetas: &[T],
        b: Buffers<'_>,
        jac: Option<JacobianOut<'_>>,
    ) {
        let (no, ni) = (sys.n_outputs, sys.n_inputs);
        let (l, np, w, lw) = (b.rows, b.np, self.cols.len(), self.lw);
        self.load_coefficients(thetas);
        // every row's signals; the outputs of the future rows are rewritten as predicted
        for t in 0..l + np {
            for (c, &col) in self.cols.iter().enumerate() {
                self.sig[t * w + c] = Self::signal(col, t, &b, (no, ni));
            }
        }
        let size = lw * w;
        for tau in l..l + np {
            let window = &self.sig[(tau - lw) * w..tau * w];
            for (s, st) in sys.structures.iter().enumerate() {
                let base = match st.target {
                    Target::Level => 0.0,
                    Target::Increment => b.ybuf[(tau - 1) * no + s],
                };
                b.ybuf[tau * no + s] = base + dot4(&self.coef[s * size..(s + 1) * size], window);
            }
            for (c, &col) in self.cols.iter().enumerate() {
                if matches!(col.0, SignalKind::Output | SignalKind::OutputIncrement) {
                    self.sig[tau * w + c] = Self::signal(col, tau, &b, (no, ni));
                }
            }
        }
        if let Some(out) = jac {
            self.derivative_coefficients(sys, thetas);
            self.step_responses(out, no, ni, np);
        }
    }

    /// `lcoef` and `ucum` for `thetas`.
    fn derivative_coefficients<T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T]) {
        let (no, ni, lm, uw) = (sys.n_outputs, sys.n_inputs, self.lm, self.uw);
        self.lcoef.fill(0.0);
        self.ucum.fill(0.0);
        for (s, theta) in thetas.iter().enumerate().take(sys.structures.len()) {
            let lc = &mut self.lcoef[s * lm * no..(s + 1) * lm * no];
            let uc = &mut self.ucum[s * ni * uw..(s + 1) * ni * uw];
            sys.linear_coefficients(
                s,
                theta.as_ref(),
                // window row of lag L: lm - L
                |ch, lag, v| lc[(lm - lag) * no + ch] += v,
                // the coefficient of lag L, summed below
                |ch, lag, v| uc[ch * uw + lag] += v,
            );
            for cum in uc.chunks_exact_mut(uw) {
                for n in 1..uw {
                    cum[n] += cum[n - 1];
                }
            }
        }
    }

    /// The step response of every output to every input over the horizon, written into the
    /// Jacobian: column (input i, move m) at step j is the response to input i at step
    /// `j - start_m`, and 0 before the move starts.
    fn step_responses(&mut self, out: JacobianOut<'_>, no: usize, ni: usize, np: usize) {
        let (lm, uw) = (self.lm, self.uw);
        let nc = out.starts.len();
        let nv = ni * nc;
        let dy = &mut out.dy[..np * no * nv];
        for (m, &sm) in out.starts.iter().enumerate() {
            for j in 0..sm.min(np) {
                for o in 0..no {
                    for i in 0..ni {
                        dy[(j * no + o) * nv + i * nc + m] = 0.0;
                    }
                }
            }
        }
        let size = lm * no;
        let per_input = (lm + np) * no;
        for j in 0..np {
            let un = (j + 1).min(uw - 1);
            // the rows before the horizon are zero: only the last min(j, lm) rows count
            let skip = lm - j.min(lm);
            for i in 0..ni {
                let (past, rest) =
                    self.step[i * per_input..(i + 1) * per_input].split_at_mut((lm + j) * no);
                let window = &past[(j + skip) * no..];
                for (s, g) in rest[..no].iter_mut().enumerate() {
                    let coef = &self.lcoef[s * size + skip * no..(s + 1) * size];
                    let v = dot4(coef, window) + self.ucum[(s * ni + i) * uw + un];
                    *g = v;
                    for (m, &sm) in out.starts.iter().enumerate() {
                        if let Some(d) = dy.get_mut(((j + sm) * no + s) * nv + i * nc + m) {
                            *d = v;
                        }
                    }
                }
            }
        }
    }
}

avx2_dispatch! {
    /// [`LinearPlan::run`] in its AVX2 build where the CPU has it (identical results).
    fn run_avx2[T: AsRef<[f64]>](
        plan: &mut LinearPlan,
        sys: &System,
        thetas: &[T],
        b: Buffers<'_>,
        jac: Option<JacobianOut<'_>>,
    ) => run_body_of[T];
}

#[inline(always)]
fn run_body_of<T: AsRef<[f64]>>(
    plan: &mut LinearPlan,
    sys: &System,
    thetas: &[T],
    b: Buffers<'_>,
    jac: Option<JacobianOut<'_>>,
) {
    plan.run_body(sys, thetas, b, jac)
}
