//! The model of one output: its terms, target, presets, regressor and regression rows.

use std::fmt;

use super::term::{Factor, SignalKind, Term};
use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_CHANNELS, MAX_FACTORS, MAX_LAG, MAX_PARAMS, MAX_POWER};

/// What a structure predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Target {
    /// `y_o(t) = phi(t)^T theta + e_o(t)`.
    Level,
    /// `y_o(t) - y_o(t-1) = phi(t)^T theta + e_o(t)`.
    Increment,
}

impl Target {
    pub fn parse(s: &str) -> Result<Target> {
        match s {
            "level" => Ok(Target::Level),
            "increment" => Ok(Target::Increment),
            other => Err(CoreError::Setting(format!(
                "target is {other:?}, expected \"level\" or \"increment\""
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Target::Level => "level",
            Target::Increment => "increment",
        }
    }
}

/// Past samples, row-major `rows x channels`, oldest row first: the outputs `y` and the
/// a-priori errors `e` (`rows x n_outputs` each) and the inputs `u` (`rows x n_inputs`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct History<'a> {
    pub y: &'a [f64],
    pub u: &'a [f64],
    pub e: &'a [f64],
    pub rows: usize,
}

impl<'a> History<'a> {
    /// `History { y, u, e, rows }`.
    pub fn new(y: &'a [f64], u: &'a [f64], e: &'a [f64], rows: usize) -> Self {
        History { y, u, e, rows }
    }
}

/// The sizes of the paper's eq. (25) preset ([`Structure::paper`]): output lags `ny`, input
/// lags `nu`, error lags `ne`, and the channel counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PaperSpec {
    pub ny: usize,
    pub nu: usize,
    pub ne: usize,
    pub n_outputs: usize,
    pub n_inputs: usize,
}

/// The two-link arm's sizes: `ny = nu = 2`, `ne = 1`, two outputs and two inputs.
impl Default for PaperSpec {
    fn default() -> Self {
        PaperSpec {
            ny: 2,
            nu: 2,
            ne: 1,
            n_outputs: 2,
            n_inputs: 2,
        }
    }
}

/// The polynomial basis preset ([`Structure::polynomial`]): lags `ny` of every output and
/// `nu` of every input, products up to `degree`, the channel counts and the target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PolynomialSpec {
    pub ny: usize,
    pub nu: usize,
    pub degree: usize,
    pub n_outputs: usize,
    pub n_inputs: usize,
    pub target: Target,
}

/// The increment-form preset ([`Structure::increment`]): `ny` lags of the output increments,
/// `nu` lags of every input, `ne` error lags; `nonlinear` adds `dy_o[k-1]*u_j[k-1]` and
/// `u_j[k-1]^2`, `cross` the other outputs' increments; the channel counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct IncrementSpec {
    pub ny: usize,
    pub nu: usize,
    pub ne: usize,
    pub nonlinear: bool,
    pub cross: bool,
    pub n_outputs: usize,
    pub n_inputs: usize,
}

/// The two-link arm's default: `ny = nu = 2`, no error terms, linear, with the other output's
/// increments, two outputs and two inputs.
impl Default for IncrementSpec {
    fn default() -> Self {
        IncrementSpec {
            ny: 2,
            nu: 2,
            ne: 0,
            nonlinear: false,
            cross: true,
            n_outputs: 2,
            n_inputs: 2,
        }
    }
}

/// The model of one output: a term list, the output it predicts and its target.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Structure {
    pub(super) terms: Vec<Term>,
    pub(super) output: usize,
    pub(super) n_outputs: usize,
    pub(super) n_inputs: usize,
    pub(super) target: Target,
    pub(super) max_lag: usize,
}

impl Structure {
    /// A validated structure.
    pub fn new(
        terms: Vec<Term>,
        output: usize,
        n_outputs: usize,
        n_inputs: usize,
        target: Target,
    ) -> Result<Structure> {
        check_channels(n_outputs, n_inputs)?;
        if output >= n_outputs {
            return Err(CoreError::Setting(format!(
                "output is {output}, expected 0 <= output < n_outputs = {n_outputs}"
            )));
        }
        if terms.is_empty() {
            return Err(CoreError::Setting(
                "terms is empty, expected at least one term".into(),
            ));
        }
        limits::check("the number of terms", terms.len(), MAX_PARAMS, "MAX_PARAMS")?;
        for term in &terms {
            if term.factors.len() > MAX_FACTORS {
                return Err(CoreError::Setting(format!(
                    "term {term}: {} factors, above the limit MAX_FACTORS = {MAX_FACTORS}",
                    term.factors.len()
                )));
            }
            for fac in &term.factors {
                if fac.lag > MAX_LAG || fac.power > MAX_POWER {
                    return Err(CoreError::Setting(format!(
                        "term {term}: lag {} / power {} above the limit MAX_LAG = {MAX_LAG} / \
                         MAX_POWER = {MAX_POWER}",
                        fac.lag, fac.power
                    )));
                }
                let (limit, what) = match fac.kind {
                    SignalKind::Input => (n_inputs, "n_inputs"),
                    _ => (n_outputs, "n_outputs"),
                };
                if fac.channel >= limit {
                    return Err(CoreError::Setting(format!(
                        "term {term}: channel {} exceeds {what} = {limit}",
                        fac.channel + 1
                    )));
                }
                if fac.lag == 0 || fac.power == 0 {
                    return Err(CoreError::Setting(format!(
                        "term {term}: lag and power must be >= 1"
                    )));
                }
            }
        }
        let terms = canonical_terms(&terms, None)?;
        let mut max_lag = terms.iter().map(Term::reach).max().unwrap_or(0);
        if target == Target::Increment {
            max_lag = max_lag.max(1);
        }
        Ok(Structure {
            terms,
            output,
            n_outputs,
            n_inputs,
            target,
            max_lag,
        })
    }

    /// Parse term names (see [`Term::parse`]).
    pub fn from_names<S: AsRef<str>>(
        names: &[S],
        output: usize,
        n_outputs: usize,
        n_inputs: usize,
        target: Target,
    ) -> Result<Structure> {
        limits::check("the number of terms", names.len(), MAX_PARAMS, "MAX_PARAMS")?;
        let terms = names
            .iter()
            .map(|n| Term::parse(n.as_ref()))
            .collect::<Result<Vec<_>>>()?;
        // duplicates named as the caller wrote them
        let originals: Vec<&str> = names.iter().map(|n| n.as_ref()).collect();
        canonical_terms(&terms, Some(&originals))?;
        Structure::new(terms, output, n_outputs, n_inputs, target)
    }

    /// The paper's eq. (25) structure (level target), term order as in core-spec.md.
    pub fn paper(output: usize, spec: PaperSpec) -> Result<Structure> {
        let PaperSpec {
            ny,
            nu,
            ne,
            n_outputs,
            n_inputs,
        } = spec;
        let f = |kind, channel, lag, power| Factor {
            kind,
            channel,
            lag,
            power,
        };
        check_preset_sizes(&[("ny", ny), ("nu", nu), ("ne", ne)], n_outputs, n_inputs)?;
        // 2 ny + 2 nu n_inputs + 4 ny nu n_inputs + ne, checked before anything is built
        let count = [
            limits::elements("paper terms", &[2, ny]),
            limits::elements("paper terms", &[2, nu, n_inputs]),
            limits::elements("paper terms", &[4, ny, nu, n_inputs]),
            Ok(ne),
        ]
        .into_iter()
        .try_fold(0usize, |acc, v| limits::add("paper terms", acc, v?))?;
        limits::check("the number of paper terms", count, MAX_PARAMS, "MAX_PARAMS")?;
        let y = |a, p| f(SignalKind::Output, output, a, p);
        let u = |j, b, p| f(SignalKind::Input, j, b, p);
        let mut terms = Vec::with_capacity(count);
        for a in 1..=ny {
            terms.push(Term::new(vec![y(a, 1)]));
            terms.push(Term::new(vec![y(a, 2)]));
        }
        for j in 0..n_inputs {
            for b in 1..=nu {
                terms.push(Term::new(vec![u(j, b, 1)]));
                terms.push(Term::new(vec![u(j, b, 2)]));
            }
        }
        for j in 0..n_inputs {
            for a in 1..=ny {
                for b in 1..=nu {
                    terms.push(Term::new(vec![y(a, 1), u(j, b, 1)]));
                    terms.push(Term::new(vec![y(a, 2), u(j, b, 1)]));
                    terms.push(Term::new(vec![y(a, 1), u(j, b, 2)]));
                    terms.push(Term::new(vec![y(a, 2), u(j, b, 2)]));
                }
            }
        }
        for c in 1..=ne {
            terms.push(Term::new(vec![f(SignalKind::Error, output, c, 1)]));
        }
        Structure::new(terms, output, n_outputs, n_inputs, Target::Level)
    }

    /// The full polynomial basis of SysIdentPy's `Polynomial` for lags `ny` (every output) and
    /// `nu` (every input) up to `degree`: the constant and every product of at most `degree`
    /// lagged signals, ordered as `itertools.combinations_with_replacement` over
    /// `[1, y1[k-1], .., y1[k-ny], y2[k-1], .., u1[k-1], .., u1[k-nu], u2[k-1], ..]` taken `degree`
    /// at a time (docs/core-spec.md).
    pub fn polynomial(output: usize, spec: PolynomialSpec) -> Result<Structure> {
        let PolynomialSpec {
            ny,
            nu,
            degree,
            n_outputs,
            n_inputs,
            target,
        } = spec;
        check_preset_sizes(&[("ny", ny), ("nu", nu)], n_outputs, n_inputs)?;
        if degree == 0 {
            return Err(CoreError::Setting("degree is 0, expected >= 1".into()));
        }
        limits::check("degree", degree, crate::limits::MAX_DEGREE, "MAX_DEGREE")?;
        let nv = limits::add(
            "polynomial variables",
            limits::elements("polynomial variables", &[ny, n_outputs])?,
            limits::elements("polynomial variables", &[nu, n_inputs])?,
        )?;
        // C(nv + degree, degree) terms, checked before anything is built
        let mut count: usize = 1;
        for k in 1..=degree {
            count = count
                .checked_mul(nv + k)
                .map(|c| c / k)
                .filter(|&c| c <= MAX_PARAMS)
                .ok_or_else(|| {
                    CoreError::Setting(format!(
                        "the polynomial basis of {nv} lagged signals up to degree {degree} has \
                         more terms than the limit MAX_PARAMS = {MAX_PARAMS}"
                    ))
                })?;
        }
        let fac = |kind, channel, lag| Factor {
            kind,
            channel,
            lag,
            power: 1,
        };
        let mut vars = Vec::with_capacity(nv);
        for o in 0..n_outputs {
            for a in 1..=ny {
                vars.push(fac(SignalKind::Output, o, a));
            }
        }
        for j in 0..n_inputs {
            for b in 1..=nu {
                vars.push(fac(SignalKind::Input, j, b));
            }
        }
        let mut terms = Vec::with_capacity(count);
        let mut idx = vec![0usize; degree]; // 0 = the constant, v + 1 = vars[v]
        loop {
            let factors = idx
                .iter()
                .filter(|&&i| i > 0)
                .map(|&i| vars[i - 1])
                .collect();
            terms.push(Term::new(factors).canonical()?);
            // the next combination with replacement (non-decreasing indices)
            match idx.iter().rposition(|&i| i < nv) {
                None => break,
                Some(p) => {
                    let v = idx[p] + 1;
                    idx[p..].fill(v);
                }
            }
        }
        Structure::new(terms, output, n_outputs, n_inputs, target)
    }

    /// The increment form (docs/model.md), term order as in docs/core-spec.md.
    pub fn increment(output: usize, spec: IncrementSpec) -> Result<Structure> {
        let IncrementSpec {
            ny,
            nu,
            ne,
            nonlinear,
            cross,
            n_outputs,
            n_inputs,
        } = spec;
        let f = |kind, channel, lag, power| Factor {
            kind,
            channel,
            lag,
            power,
        };
        check_preset_sizes(&[("ny", ny), ("nu", nu), ("ne", ne)], n_outputs, n_inputs)?;
        // ny (own) + ny (n_outputs - 1) (cross) + nu n_inputs + 2 n_inputs + ne
        let count = [
            Ok(ny),
            limits::elements("increment terms", &[ny, n_outputs.saturating_sub(1)]),
            limits::elements("increment terms", &[nu, n_inputs]),
            limits::elements("increment terms", &[2, n_inputs]),
            Ok(ne),
        ]
        .into_iter()
        .try_fold(0usize, |acc, v| limits::add("increment terms", acc, v?))?;
        limits::check(
            "the number of increment terms",
            count,
            MAX_PARAMS,
            "MAX_PARAMS",
        )?;
        let mut terms = Vec::with_capacity(count);
        for a in 1..=ny {
            terms.push(Term::new(vec![f(
                SignalKind::OutputIncrement,
                output,
                a,
                1,
            )]));
        }
        if cross {
            for a in 1..=ny {
                for other in (0..n_outputs).filter(|&o| o != output) {
                    terms.push(Term::new(vec![f(SignalKind::OutputIncrement, other, a, 1)]));
                }
            }
        }
        for j in 0..n_inputs {
            for b in 1..=nu {
                terms.push(Term::new(vec![f(SignalKind::Input, j, b, 1)]));
            }
        }
        if nonlinear {
            for j in 0..n_inputs {
                terms.push(Term::new(vec![
                    f(SignalKind::OutputIncrement, output, 1, 1),
                    f(SignalKind::Input, j, 1, 1),
                ]));
                terms.push(Term::new(vec![f(SignalKind::Input, j, 1, 2)]));
            }
        }
        for c in 1..=ne {
            terms.push(Term::new(vec![f(SignalKind::Error, output, c, 1)]));
        }
        Structure::new(terms, output, n_outputs, n_inputs, Target::Increment)
    }

    pub fn terms(&self) -> &[Term] {
        &self.terms
    }
    pub fn term_names(&self) -> Vec<String> {
        self.terms.iter().map(|t| t.to_string()).collect()
    }
    pub fn n_params(&self) -> usize {
        self.terms.len()
    }
    pub fn max_lag(&self) -> usize {
        self.max_lag
    }
    pub fn output(&self) -> usize {
        self.output
    }
    pub fn target(&self) -> Target {
        self.target
    }
    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    /// Check a history for shape, length and finiteness.
    pub fn check_history(&self, h: History<'_>) -> Result<()> {
        check_history(h, self.n_outputs, self.n_inputs, self.max_lag)
    }

    /// `phi(t)` from a history ending at `t-1` (`rows >= max_lag`).
    pub fn regressor(&self, h: History<'_>, out: &mut [f64]) -> Result<()> {
        self.check_history(h)?;
        check_len("out", out.len(), self.n_params())?;
        let (dims, rows) = ((self.n_outputs, self.n_inputs), h.rows);
        for (slot, term) in out.iter_mut().zip(&self.terms) {
            *slot = term_value(&term.factors, (h.y, h.u, h.e), dims, (rows, rows));
        }
        check_overflow("regressor result", out)
    }

    /// The regression target at time t: `y_o(t)` or `y_o(t) - y_o(t-1)`.
    pub fn target_value(&self, y_t: f64, y_prev: f64) -> f64 {
        match self.target {
            Target::Level => y_t,
            Target::Increment => y_t - y_prev,
        }
    }

    /// The level the target is measured from: 0 or `y_o(t-1)`, so that the model's one-step
    /// prediction of `y_o(t)` is `target_base(y_prev) + phi^T theta`.
    pub fn target_base(&self, y_prev: f64) -> f64 {
        match self.target {
            Target::Level => 0.0,
            Target::Increment => y_prev,
        }
    }

    /// Offline regression rows: for every `t` in `start..n` the regressor `phi(t)` from the rows
    /// before t, and the target. `y`, `e` are `n x n_outputs`, `u` is `n x n_inputs`.
    /// Returns (`phi` row-major `(n-start) x n_params`, `target`).
    pub fn regressor_matrix(
        &self,
        y: &[f64],
        u: &[f64],
        e: &[f64],
        n: usize,
        start: usize,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        check_len("y", y.len(), n * self.n_outputs)?;
        check_len("u", u.len(), n * self.n_inputs)?;
        check_len("e", e.len(), n * self.n_outputs)?;
        check_finite("y", y)?;
        check_finite("u", u)?;
        check_finite("e", e)?;
        if start < self.max_lag {
            return Err(CoreError::Setting(format!(
                "start is {start}, expected >= max_lag = {}",
                self.max_lag
            )));
        }
        let rows = n.saturating_sub(start);
        let np = self.n_params();
        let size = limits::elements("the regressor matrix (rows x n_params)", &[rows, np])?;
        let mut phi = vec![0.0; size];
        let mut target = vec![0.0; rows];
        for (r, t) in (start..n).enumerate() {
            for (k, term) in self.terms.iter().enumerate() {
                phi[r * np + k] = term_value(
                    &term.factors,
                    (y, u, e),
                    (self.n_outputs, self.n_inputs),
                    (t, t),
                );
            }
            let o = self.output;
            let prev = if t >= 1 {
                y[(t - 1) * self.n_outputs + o]
            } else {
                0.0
            };
            target[r] = self.target_value(y[t * self.n_outputs + o], prev);
        }
        check_overflow("regressor_matrix result", &phi)?;
        check_overflow("regressor_matrix target", &target)?;
        Ok((phi, target))
    }
}

impl fmt::Display for Structure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "NarmaxStructure(output={}, target={:?}, n_outputs={}, n_inputs={}, terms=[",
            self.output,
            self.target.name(),
            self.n_outputs,
            self.n_inputs
        )?;
        for (i, t) in self.terms.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{:?}", t.to_string())?;
        }
        write!(f, "])")
    }
}

pub(super) fn check_history(
    h: History<'_>,
    n_outputs: usize,
    n_inputs: usize,
    max_lag: usize,
) -> Result<()> {
    let History { y, u, e, rows } = h;
    check_len("y_hist", y.len(), rows * n_outputs)?;
    check_len("u_hist", u.len(), rows * n_inputs)?;
    check_len("e_hist", e.len(), rows * n_outputs)?;
    if rows < max_lag {
        return Err(CoreError::Shape(format!(
            "histories have {rows} rows, expected at least max_lag = {max_lag}"
        )));
    }
    check_finite("y_hist", y)?;
    check_finite("u_hist", u)?;
    check_finite("e_hist", e)?;
    Ok(())
}

/// The canonical forms of `terms`; `Err(Setting)` naming both terms (as `names` spells them,
/// else canonically) if two are the same product.
fn canonical_terms(terms: &[Term], names: Option<&[&str]>) -> Result<Vec<Term>> {
    let mut seen: std::collections::HashMap<Term, usize> =
        std::collections::HashMap::with_capacity(terms.len());
    let mut out = Vec::with_capacity(terms.len());
    for (i, t) in terms.iter().enumerate() {
        let c = t.canonical()?;
        if let Some(&j) = seen.get(&c) {
            let name = |k: usize| match names {
                Some(n) => n[k].to_string(),
                None => terms[k].to_string(),
            };
            return Err(CoreError::Setting(format!(
                "terms[{j}] {:?} and terms[{i}] {:?} are the same term {c} (duplicate terms \
                 make the regressor rank-deficient)",
                name(j),
                name(i)
            )));
        }
        seen.insert(c.clone(), i);
        out.push(c);
    }
    Ok(out)
}

/// `Err(NonFinite)` if a result computed from finite inputs overflowed.
pub(super) fn check_overflow(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(CoreError::NonFinite(format!(
            "the {what} overflows ({} at flat index {i}) for these finite inputs",
            values[i]
        ))),
    }
}

/// `n_outputs`, `n_inputs` in `1..=MAX_CHANNELS`.
fn check_channels(n_outputs: usize, n_inputs: usize) -> Result<()> {
    if n_outputs == 0 {
        return Err(CoreError::Setting("n_outputs is 0, expected >= 1".into()));
    }
    if n_inputs == 0 {
        return Err(CoreError::Setting("n_inputs is 0, expected >= 1".into()));
    }
    limits::check("n_outputs", n_outputs, MAX_CHANNELS, "MAX_CHANNELS")?;
    limits::check("n_inputs", n_inputs, MAX_CHANNELS, "MAX_CHANNELS")
}

/// Preset lag counts within `MAX_LAG` and channel counts within `MAX_CHANNELS`, checked
/// before any term is built.
fn check_preset_sizes(lags: &[(&str, usize)], n_outputs: usize, n_inputs: usize) -> Result<()> {
    for &(name, v) in lags {
        limits::check(name, v, MAX_LAG, "MAX_LAG")?;
    }
    check_channels(n_outputs, n_inputs)
}

/// Value of one factor list reading outputs/errors at row `tau_y - lag` and inputs at row
/// `tau_u - lag` (callers guarantee the rows exist).
#[inline]
fn term_value(
    factors: &[Factor],
    signals: (&[f64], &[f64], &[f64]),
    dims: (usize, usize),
    taus: (usize, usize),
) -> f64 {
    let mut v = 1.0;
    for f in factors {
        let x = factor_value(f, signals, dims, taus);
        v *= match f.power {
            1 => x,
            2 => x * x,
            p => x.powi(p as i32),
        };
    }
    v
}

/// The sample of one factor's signal (before its power): `(y, u, e)` row-major with
/// `(n_outputs, n_inputs)` columns, outputs and errors read at row `tau_y - lag`, inputs at
/// `tau_u - lag`.
#[inline]
pub(super) fn factor_value(
    f: &Factor,
    (y, u, e): (&[f64], &[f64], &[f64]),
    (no, ni): (usize, usize),
    (tau_y, tau_u): (usize, usize),
) -> f64 {
    match f.kind {
        SignalKind::Output => y[(tau_y - f.lag) * no + f.channel],
        SignalKind::OutputIncrement => {
            y[(tau_y - f.lag) * no + f.channel] - y[(tau_y - f.lag - 1) * no + f.channel]
        }
        SignalKind::Input => u[(tau_u - f.lag) * ni + f.channel],
        SignalKind::Error => e[(tau_y - f.lag) * no + f.channel],
    }
}
