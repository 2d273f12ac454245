//! Several structures as one model, compiled for the prediction loop.

use super::predictor::Predictor;
use super::structure::{check_history, check_overflow, History, Structure, Target};
use super::term::{Factor, SignalKind, Term};
use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_CHANNELS};

/// Several structures, structure `i` predicting output `i`; parameters are concatenated.
#[derive(Clone, Debug, PartialEq)]
pub struct System {
    pub(super) structures: Vec<Structure>,
    pub(super) n_outputs: usize,
    pub(super) n_inputs: usize,
    pub(super) max_lag: usize,
    // flattened form for the hot loop
    pub(super) factors: Vec<Factor>,
    pub(super) term_ranges: Vec<(usize, usize)>,
    pub(super) struct_terms: Vec<(usize, usize)>,
    /// One op per term (parallel to `term_ranges`): the single-factor, power-1 terms of
    /// y / dy / u get a direct form, everything else the general product.
    pub(super) ops: Vec<TermOp>,
    pub(super) max_factors: usize,
    /// Per structure, its linear terms as dense lag blocks and the list of the others.
    pub(super) plans: Vec<Plan>,
}

/// The signal a dense block reads (from the predictor's channel-major buffers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum BlockSignal {
    Increment,
    Output,
    Input,
    Error,
}

/// The single-factor, power-1 terms of one signal and channel of a structure as a dense lag
/// window: coefficients `coef[off .. off + lags]` hold lags `lags, lags - 1, .., 1` (so they
/// line up with the signal's samples oldest first), zero where the structure has no term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Block {
    pub(super) signal: BlockSignal,
    pub(super) ch: usize,
    pub(super) lags: usize,
    pub(super) off: usize,
}

/// How the prediction loop evaluates one structure: `sum_blocks dot(coef, window)` plus the
/// general terms (products, powers) one by one.
#[derive(Clone, Debug, PartialEq, Default)]
pub(super) struct Plan {
    pub(super) blocks: Vec<Block>,
    /// Per term of the structure: its slot in the dense coefficients, `None` for a general term.
    pub(super) slots: Vec<Option<usize>>,
    /// Length of the structure's dense coefficient vector.
    pub(super) width: usize,
    /// The general terms: (index into the structure's terms, first factor, end factor).
    pub(super) general: Vec<(usize, usize, usize)>,
}

impl Plan {
    fn new(terms: &[Term], f_start: usize) -> Plan {
        let signal = |f: &Factor| match f.kind {
            SignalKind::OutputIncrement => BlockSignal::Increment,
            SignalKind::Output => BlockSignal::Output,
            SignalKind::Input => BlockSignal::Input,
            SignalKind::Error => BlockSignal::Error,
        };
        let linear = |t: &Term| match t.factors.as_slice() {
            [f] if f.power == 1 => Some(*f),
            _ => None,
        };
        // blocks in the order of their first term, each as long as its largest lag
        let mut blocks: Vec<Block> = Vec::new();
        for f in terms.iter().filter_map(linear) {
            match blocks
                .iter_mut()
                .find(|b| b.signal == signal(&f) && b.ch == f.channel)
            {
                Some(b) => b.lags = b.lags.max(f.lag),
                None => blocks.push(Block {
                    signal: signal(&f),
                    ch: f.channel,
                    lags: f.lag,
                    off: 0,
                }),
            }
        }
        let mut width = 0;
        for b in &mut blocks {
            b.off = width;
            width += b.lags;
        }
        let mut slots = Vec::with_capacity(terms.len());
        let mut general = Vec::new();
        let mut f0 = f_start;
        for (k, t) in terms.iter().enumerate() {
            let f1 = f0 + t.factors.len();
            match linear(t) {
                Some(f) => {
                    let b = blocks
                        .iter()
                        .find(|b| b.signal == signal(&f) && b.ch == f.channel)
                        .copied()
                        .unwrap_or(Block {
                            signal: signal(&f),
                            ch: f.channel,
                            lags: f.lag,
                            off: 0,
                        });
                    slots.push(Some(b.off + b.lags - f.lag));
                }
                None => {
                    slots.push(None);
                    general.push((k, f0, f1));
                }
            }
            f0 = f1;
        }
        Plan {
            blocks,
            slots,
            width,
            general,
        }
    }
}

/// A term compiled for the prediction loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum TermOp {
    /// `y_ch(t - lag)`.
    Output { ch: usize, lag: usize },
    /// `y_ch(t - lag) - y_ch(t - lag - 1)`.
    OutputIncrement { ch: usize, lag: usize },
    /// `u_ch(t - lag)`.
    Input { ch: usize, lag: usize },
    /// The product of `factors[f0..f1]` (any powers, error factors, constants).
    General { f0: usize, f1: usize },
}

impl System {
    pub fn new(structures: Vec<Structure>) -> Result<System> {
        let first = structures
            .first()
            .ok_or_else(|| CoreError::Setting("structures is empty".into()))?;
        let (n_outputs, n_inputs) = (first.n_outputs, first.n_inputs);
        limits::check(
            "the number of structures",
            structures.len(),
            MAX_CHANNELS,
            "MAX_CHANNELS",
        )?;
        if structures.len() != n_outputs {
            return Err(CoreError::Setting(format!(
                "structures has {} entries, expected one per output (n_outputs = {n_outputs})",
                structures.len()
            )));
        }
        for (i, s) in structures.iter().enumerate() {
            if s.n_outputs != n_outputs || s.n_inputs != n_inputs {
                return Err(CoreError::Setting(format!(
                    "structures[{i}] has n_outputs={}, n_inputs={}, expected {n_outputs}, {n_inputs}",
                    s.n_outputs, s.n_inputs
                )));
            }
            if s.output != i {
                return Err(CoreError::Setting(format!(
                    "structures[{i}] predicts output {}, expected {i}",
                    s.output
                )));
            }
        }
        let max_lag = structures.iter().map(|s| s.max_lag).max().unwrap_or(0);
        let mut factors = Vec::new();
        let mut term_ranges = Vec::new();
        let mut struct_terms = Vec::new();
        let mut ops = Vec::new();
        let mut max_factors = 0;
        for s in &structures {
            let t0 = term_ranges.len();
            for term in &s.terms {
                let f0 = factors.len();
                factors.extend_from_slice(&term.factors);
                term_ranges.push((f0, factors.len()));
                max_factors = max_factors.max(term.factors.len());
                ops.push(match term.factors.as_slice() {
                    [f] if f.power == 1 => match f.kind {
                        SignalKind::Output => TermOp::Output {
                            ch: f.channel,
                            lag: f.lag,
                        },
                        SignalKind::OutputIncrement => TermOp::OutputIncrement {
                            ch: f.channel,
                            lag: f.lag,
                        },
                        SignalKind::Input => TermOp::Input {
                            ch: f.channel,
                            lag: f.lag,
                        },
                        SignalKind::Error => TermOp::General {
                            f0,
                            f1: factors.len(),
                        },
                    },
                    _ => TermOp::General {
                        f0,
                        f1: factors.len(),
                    },
                });
            }
            struct_terms.push((t0, term_ranges.len()));
        }
        let plans = structures
            .iter()
            .zip(&struct_terms)
            .map(|(s, &(t0, _))| Plan::new(&s.terms, term_ranges[t0].0))
            .collect();
        Ok(System {
            structures,
            n_outputs,
            n_inputs,
            max_lag,
            factors,
            term_ranges,
            struct_terms,
            ops,
            max_factors,
            plans,
        })
    }

    /// Whether every term is a single signal sample (`y`, `dy`, `u` or `e` at a lag, power
    /// 1): then the predictions are affine in the future inputs.
    pub fn is_linear(&self) -> bool {
        self.plans.iter().all(|p| p.general.is_empty())
    }

    /// The coefficients of structure `s`'s linear terms at `theta` on the signal levels:
    /// `output(ch, lag, c)` for each coefficient on `y_ch(t - lag)` (an increment term
    /// `dy_ch(t - lag)` gives `+c` at `lag` and `-c` at `lag + 1`, and an increment target its
    /// base `y_s(t - 1)` with 1, first), `input(ch, lag, c)` for each on `u_ch(t - lag)`, in
    /// term order; product, power, error and constant terms give none. The derivative
    /// coefficients of both prediction paths are built from it.
    pub(super) fn linear_coefficients(
        &self,
        s: usize,
        theta: &[f64],
        mut output: impl FnMut(usize, usize, f64),
        mut input: impl FnMut(usize, usize, f64),
    ) {
        if self.structures[s].target == Target::Increment {
            output(s, 1, 1.0);
        }
        let (t0, t1) = self.struct_terms[s];
        for (&op, &th) in self.ops[t0..t1].iter().zip(theta) {
            match op {
                TermOp::Output { ch, lag } => output(ch, lag, th),
                TermOp::OutputIncrement { ch, lag } => {
                    output(ch, lag, th);
                    output(ch, lag + 1, -th);
                }
                TermOp::Input { ch, lag } => input(ch, lag, th),
                TermOp::General { .. } => {}
            }
        }
    }

    pub fn structures(&self) -> &[Structure] {
        &self.structures
    }
    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }
    pub fn max_lag(&self) -> usize {
        self.max_lag
    }
    /// Parameter counts per structure.
    pub fn n_params(&self) -> Vec<usize> {
        self.structures.iter().map(Structure::n_params).collect()
    }

    /// One theta per structure, right length, finite.
    pub fn check_thetas<T: AsRef<[f64]>>(&self, thetas: &[T]) -> Result<()> {
        if thetas.len() != self.structures.len() {
            return Err(CoreError::Shape(format!(
                "thetas has {} entries, expected {} (one per structure)",
                thetas.len(),
                self.structures.len()
            )));
        }
        for (i, (th, s)) in thetas.iter().zip(&self.structures).enumerate() {
            let th = th.as_ref();
            check_len(&format!("thetas[{i}]"), th.len(), s.n_params())?;
            check_finite(&format!("thetas[{i}]"), th)?;
        }
        Ok(())
    }

    /// Check a prediction-time history.
    pub fn check_history(&self, h: History<'_>) -> Result<()> {
        check_history(h, self.n_outputs, self.n_inputs, self.max_lag)
    }

    /// Np-step prediction for given future inputs (`u_future` row-major `np x n_inputs`).
    /// Returns `yhat` row-major `np x n_outputs`.
    pub fn predict<T: AsRef<[f64]>>(
        &self,
        thetas: &[T],
        h: History<'_>,
        u_future: &[f64],
        np: usize,
    ) -> Result<Vec<f64>> {
        self.check_thetas(thetas)?;
        self.check_history(h)?;
        check_len("u_future", u_future.len(), np * self.n_inputs)?;
        check_finite("u_future", u_future)?;
        let mut p = Predictor::new(self, h.rows, np, None)?;
        p.load_history(h.y, h.u, h.e);
        p.set_future_inputs(u_future);
        p.run(self, thetas, false);
        check_overflow("predict result", p.predictions())?;
        Ok(p.predictions().to_vec())
    }

    /// Predictions and exact Jacobian for the move vector `du` (input-major, `n_inputs x nc`).
    /// Returns (`yhat` `np x n_outputs`, `jac` `np x n_outputs x (n_inputs*nc)`), row-major.
    pub fn predict_moves<T: AsRef<[f64]>>(
        &self,
        thetas: &[T],
        h: History<'_>,
        du: &[f64],
        np: usize,
        blocks: &[usize],
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        self.check_thetas(thetas)?;
        self.check_history(h)?;
        check_len("du", du.len(), blocks.len() * self.n_inputs)?;
        check_finite("du", du)?;
        let mut p = Predictor::new(self, h.rows, np, Some(blocks))?;
        p.load_history(h.y, h.u, h.e);
        p.set_moves(du);
        p.run(self, thetas, true);
        check_overflow("predict result", p.predictions())?;
        check_overflow("predict_moves Jacobian", p.jacobian())?;
        Ok((p.predictions().to_vec(), p.jacobian().to_vec()))
    }
}

impl System {
    /// Offline regression rows of every structure for t in max_lag..n (the system's max_lag):
    /// one (`phi` row-major, `target`) per structure. Needs `n > max_lag`.
    pub fn regressor_matrices(
        &self,
        y: &[f64],
        u: &[f64],
        e: &[f64],
        n: usize,
    ) -> Result<Vec<(Vec<f64>, Vec<f64>)>> {
        if n <= self.max_lag {
            return Err(CoreError::Shape(format!(
                "y has {n} rows, expected more than max_lag = {}",
                self.max_lag
            )));
        }
        let rows = n - self.max_lag;
        let total = self.structures.iter().try_fold(0usize, |acc, s| {
            limits::add("regressor matrices", acc, s.n_params())
        })?;
        limits::elements(
            "the regressor matrices (rows x total n_params)",
            &[rows, total],
        )?;
        self.structures
            .iter()
            .map(|s| s.regressor_matrix(y, u, e, n, self.max_lag))
            .collect()
    }
}
