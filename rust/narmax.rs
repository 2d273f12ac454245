//! Polynomial NARMAX structures as data, regressors, Np-step prediction and the exact
//! forward-mode Jacobian of the predictions with respect to blocked input moves.
//!
//! Conventions (docs/core-spec.md): histories are row-major `rows x channels`, oldest row first.
//! A factor `(kind, channel, lag, power)` reads `signal(t - lag)^power`; a term is a product of
//! factors (none = the constant 1).

use std::fmt;

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{
    self, MAX_CHANNELS, MAX_DECISIONS, MAX_FACTORS, MAX_HORIZON, MAX_LAG, MAX_MOVES, MAX_PARAMS,
    MAX_POWER,
};

/// The signals a regressor may read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SignalKind {
    /// `y_i(t)`.
    Output,
    /// `y_i(t) - y_i(t-1)`.
    OutputIncrement,
    /// `u_j(t)`.
    Input,
    /// `e_i(t)`, the a-priori one-step error of model i (0 in the future).
    Error,
}

impl SignalKind {
    fn prefix(self) -> &'static str {
        match self {
            SignalKind::Output => "y",
            SignalKind::OutputIncrement => "dy",
            SignalKind::Input => "u",
            SignalKind::Error => "e",
        }
    }
}

/// `signal_kind[channel](t - lag) ^ power`, channel 0-based (names are 1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Factor {
    pub kind: SignalKind,
    pub channel: usize,
    pub lag: usize,
    pub power: u32,
}

impl Factor {
    /// How far back the factor reads (a `dy` at lag L reads y at L + 1).
    pub fn reach(&self) -> usize {
        match self.kind {
            SignalKind::OutputIncrement => self.lag + 1,
            _ => self.lag,
        }
    }

    fn parse(text: &str, whole: &str) -> Result<Factor> {
        let bad = |why: &str| CoreError::Setting(format!("term {whole:?}: factor {text:?} {why}"));
        let (kind, rest) = if let Some(r) = text.strip_prefix("dy") {
            (SignalKind::OutputIncrement, r)
        } else if let Some(r) = text.strip_prefix('y') {
            (SignalKind::Output, r)
        } else if let Some(r) = text.strip_prefix('u') {
            (SignalKind::Input, r)
        } else if let Some(r) = text.strip_prefix('e') {
            (SignalKind::Error, r)
        } else {
            return Err(bad("does not start with y, dy, u or e"));
        };
        let open = rest.find('[').ok_or_else(|| bad("has no '[k-lag]' part"))?;
        let channel = parse_uint(&rest[..open]).ok_or_else(|| bad("has no channel number"))?;
        if channel == 0 {
            return Err(bad("has channel 0 (channels are numbered from 1)"));
        }
        if channel > MAX_CHANNELS as u128 {
            return Err(bad(&format!(
                "has channel {channel}, above the limit MAX_CHANNELS = {MAX_CHANNELS}"
            )));
        }
        let rest = &rest[open..];
        let rest = rest
            .strip_prefix("[k-")
            .ok_or_else(|| bad("must write the lag as [k-L]"))?;
        let close = rest.find(']').ok_or_else(|| bad("has no closing ']'"))?;
        let lag = parse_uint(&rest[..close]).ok_or_else(|| bad("has no lag number"))?;
        if lag == 0 {
            return Err(bad("has lag 0 (lags start at 1)"));
        }
        if lag > MAX_LAG as u128 {
            return Err(bad(&format!(
                "has lag {lag}, above the limit MAX_LAG = {MAX_LAG}"
            )));
        }
        let rest = &rest[close + 1..];
        let power = if rest.is_empty() {
            1
        } else {
            let p = rest
                .strip_prefix('^')
                .and_then(parse_uint)
                .ok_or_else(|| bad("has trailing text that is not '^power'"))?;
            if p == 1 {
                return Err(bad("writes power 1 (names omit '^1')"));
            }
            if p > u128::from(MAX_POWER) {
                return Err(bad(&format!(
                    "has power {p}, above the limit MAX_POWER = {MAX_POWER}"
                )));
            }
            p as u32
        };
        let (channel, lag) = (channel as usize, lag as usize);
        Ok(Factor {
            kind,
            channel: channel - 1,
            lag,
            power,
        })
    }
}

/// Order of the signal kinds in canonical terms.
fn kind_rank(k: SignalKind) -> u8 {
    match k {
        SignalKind::Output => 0,
        SignalKind::OutputIncrement => 1,
        SignalKind::Input => 2,
        SignalKind::Error => 3,
    }
}

/// A decimal number as names write it: digits only, no leading zero. Numbers too long for a
/// `u128` saturate at `u128::MAX` (every limit check then rejects them by value).
fn parse_uint(s: &str) -> Option<u128> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) || s.starts_with('0') {
        return None;
    }
    Some(s.parse().unwrap_or(u128::MAX))
}

impl fmt::Display for Factor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}{}[k-{}]",
            self.kind.prefix(),
            self.channel + 1,
            self.lag
        )?;
        if self.power != 1 {
            write!(f, "^{}", self.power)?;
        }
        Ok(())
    }
}

/// A product of factors; no factors is the constant `1`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Default)]
pub struct Term {
    pub factors: Vec<Factor>,
}

impl Term {
    pub fn new(factors: Vec<Factor>) -> Self {
        Term { factors }
    }

    /// Parse a readable name such as `y1[k-1]*u2[k-2]^2` (whitespace ignored) or `1`.
    pub fn parse(name: &str) -> Result<Term> {
        let compact: String = name.chars().filter(|c| !c.is_whitespace()).collect();
        if compact.is_empty() {
            return Err(CoreError::Setting(format!("term {name:?} is empty")));
        }
        if compact == "1" {
            return Ok(Term::default());
        }
        let factors = compact
            .split('*')
            .map(|part| {
                if part.is_empty() {
                    Err(CoreError::Setting(format!(
                        "term {name:?} has an empty factor"
                    )))
                } else {
                    Factor::parse(part, name)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Term { factors })
    }

    /// The canonical form: factors sorted by (kind y, dy, u, e; channel; lag) and equal signals
    /// merged into one power (`y1[k-1]*y1[k-1]` is `y1[k-1]^2`), so equal products compare
    /// equal. `Err(Setting)` if a merged power exceeds `MAX_POWER`.
    pub fn canonical(&self) -> Result<Term> {
        let mut f = self.factors.clone();
        f.sort_by_key(|x| (kind_rank(x.kind), x.channel, x.lag));
        let mut out: Vec<Factor> = Vec::with_capacity(f.len());
        for x in f {
            match out.last_mut() {
                Some(last)
                    if last.kind == x.kind && last.channel == x.channel && last.lag == x.lag =>
                {
                    let p = last.power.saturating_add(x.power);
                    if p > MAX_POWER {
                        return Err(CoreError::Setting(format!(
                            "term {self}: the power of {} is {p}, above the limit MAX_POWER = \
                             {MAX_POWER}",
                            Factor { power: 1, ..x }
                        )));
                    }
                    last.power = p;
                }
                _ => out.push(x),
            }
        }
        Ok(Term { factors: out })
    }

    /// Largest reach of any factor (0 for the constant).
    pub fn reach(&self) -> usize {
        self.factors.iter().map(Factor::reach).max().unwrap_or(0)
    }
}

impl fmt::Display for Term {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.factors.is_empty() {
            return write!(f, "1");
        }
        for (i, fac) in self.factors.iter().enumerate() {
            if i > 0 {
                write!(f, "*")?;
            }
            write!(f, "{fac}")?;
        }
        Ok(())
    }
}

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

/// The model of one output: a term list, the output it predicts and its target.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Structure {
    terms: Vec<Term>,
    output: usize,
    n_outputs: usize,
    n_inputs: usize,
    target: Target,
    max_lag: usize,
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
    pub fn paper(
        output: usize,
        ny: usize,
        nu: usize,
        ne: usize,
        n_outputs: usize,
        n_inputs: usize,
    ) -> Result<Structure> {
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
    #[allow(clippy::too_many_arguments)]
    pub fn polynomial(
        output: usize,
        ny: usize,
        nu: usize,
        degree: usize,
        n_outputs: usize,
        n_inputs: usize,
        target: Target,
    ) -> Result<Structure> {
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
    #[allow(clippy::too_many_arguments)]
    pub fn increment(
        output: usize,
        ny: usize,
        nu: usize,
        ne: usize,
        nonlinear: bool,
        cross: bool,
        n_outputs: usize,
        n_inputs: usize,
    ) -> Result<Structure> {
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

    /// Check a history triple (row-major, `rows` rows each) for shape, length and finiteness.
    pub fn check_history(&self, y: &[f64], u: &[f64], e: &[f64], rows: usize) -> Result<()> {
        check_history(y, u, e, rows, self.n_outputs, self.n_inputs, self.max_lag)
    }

    /// `phi(t)` from histories ending at `t-1` (row-major, `rows` rows, `rows >= max_lag`).
    pub fn regressor(
        &self,
        y: &[f64],
        u: &[f64],
        e: &[f64],
        rows: usize,
        out: &mut [f64],
    ) -> Result<()> {
        self.check_history(y, u, e, rows)?;
        check_len("out", out.len(), self.n_params())?;
        for (slot, term) in out.iter_mut().zip(&self.terms) {
            *slot = term_value(
                &term.factors,
                y,
                u,
                e,
                self.n_outputs,
                self.n_inputs,
                rows,
                rows,
            );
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
                phi[r * np + k] =
                    term_value(&term.factors, y, u, e, self.n_outputs, self.n_inputs, t, t);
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

fn check_history(
    y: &[f64],
    u: &[f64],
    e: &[f64],
    rows: usize,
    n_outputs: usize,
    n_inputs: usize,
    max_lag: usize,
) -> Result<()> {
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
fn check_overflow(what: &str, values: &[f64]) -> Result<()> {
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
#[allow(clippy::too_many_arguments)]
fn term_value(
    factors: &[Factor],
    y: &[f64],
    u: &[f64],
    e: &[f64],
    no: usize,
    ni: usize,
    tau_y: usize,
    tau_u: usize,
) -> f64 {
    let mut v = 1.0;
    for f in factors {
        let x = factor_value(f, y, u, e, no, ni, tau_y, tau_u);
        v *= match f.power {
            1 => x,
            2 => x * x,
            p => x.powi(p as i32),
        };
    }
    v
}

#[inline]
#[allow(clippy::too_many_arguments)]
fn factor_value(
    f: &Factor,
    y: &[f64],
    u: &[f64],
    e: &[f64],
    no: usize,
    ni: usize,
    tau_y: usize,
    tau_u: usize,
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

/// Several structures, structure `i` predicting output `i`; parameters are concatenated.
#[derive(Clone, Debug, PartialEq)]
pub struct System {
    structures: Vec<Structure>,
    n_outputs: usize,
    n_inputs: usize,
    max_lag: usize,
    // flattened form for the hot loop
    factors: Vec<Factor>,
    term_ranges: Vec<(usize, usize)>,
    struct_terms: Vec<(usize, usize)>,
    /// One op per term (parallel to `term_ranges`): the single-factor, power-1 terms of
    /// y / dy / u get a direct form, everything else the general product.
    ops: Vec<TermOp>,
    max_factors: usize,
    /// Per structure, its linear terms as dense lag blocks and the list of the others.
    plans: Vec<Plan>,
}

/// The signal a dense block reads (from the predictor's channel-major buffers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BlockSignal {
    Increment,
    Output,
    Input,
    Error,
}

/// The single-factor, power-1 terms of one signal and channel of a structure as a dense lag
/// window: coefficients `coef[off .. off + lags]` hold lags `lags, lags - 1, .., 1` (so they
/// line up with the signal's samples oldest first), zero where the structure has no term.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Block {
    signal: BlockSignal,
    ch: usize,
    lags: usize,
    off: usize,
}

/// How the prediction loop evaluates one structure: `sum_blocks dot(coef, window)` plus the
/// general terms (products, powers) one by one.
#[derive(Clone, Debug, PartialEq, Default)]
struct Plan {
    blocks: Vec<Block>,
    /// Per term of the structure: its slot in the dense coefficients, `None` for a general term.
    slots: Vec<Option<usize>>,
    /// Length of the structure's dense coefficient vector.
    width: usize,
    /// The general terms: (index into the structure's terms, first factor, end factor).
    general: Vec<(usize, usize, usize)>,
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

/// `sum a_i b_i` in four interleaved partial sums (the compiler keeps them in vector lanes).
#[inline(always)]
fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut s = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

/// A term compiled for the prediction loop.
#[derive(Clone, Copy, Debug, PartialEq)]
enum TermOp {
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

    /// Check a prediction-time history triple (`rows` rows each).
    pub fn check_history(&self, y: &[f64], u: &[f64], e: &[f64], rows: usize) -> Result<()> {
        check_history(y, u, e, rows, self.n_outputs, self.n_inputs, self.max_lag)
    }

    /// Np-step prediction for given future inputs (`u_future` row-major `np x n_inputs`).
    /// Returns `yhat` row-major `np x n_outputs`.
    #[allow(clippy::too_many_arguments)]
    pub fn predict<T: AsRef<[f64]>>(
        &self,
        thetas: &[T],
        y: &[f64],
        u: &[f64],
        e: &[f64],
        rows: usize,
        u_future: &[f64],
        np: usize,
    ) -> Result<Vec<f64>> {
        self.check_thetas(thetas)?;
        self.check_history(y, u, e, rows)?;
        check_len("u_future", u_future.len(), np * self.n_inputs)?;
        check_finite("u_future", u_future)?;
        let mut p = Predictor::new(self, rows, np, None)?;
        p.load_history(y, u, e);
        p.set_future_inputs(u_future);
        p.run(self, thetas, false);
        check_overflow("predict result", p.predictions())?;
        Ok(p.predictions().to_vec())
    }

    /// Predictions and exact Jacobian for the move vector `du` (input-major, `n_inputs x nc`).
    /// Returns (`yhat` `np x n_outputs`, `jac` `np x n_outputs x (n_inputs*nc)`), row-major.
    #[allow(clippy::too_many_arguments)]
    pub fn predict_moves<T: AsRef<[f64]>>(
        &self,
        thetas: &[T],
        y: &[f64],
        u: &[f64],
        e: &[f64],
        rows: usize,
        du: &[f64],
        np: usize,
        blocks: &[usize],
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        self.check_thetas(thetas)?;
        self.check_history(y, u, e, rows)?;
        check_len("du", du.len(), blocks.len() * self.n_inputs)?;
        check_finite("du", du)?;
        let mut p = Predictor::new(self, rows, np, Some(blocks))?;
        p.load_history(y, u, e);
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
    dy: Vec<f64>,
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

    /// Run the recursion (thetas unchecked: one per structure, right lengths). With
    /// `jacobian`, also propagate the derivatives with respect to the moves.
    pub fn run<T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T], jacobian: bool) {
        // the derivative rows are `nv` long: common sizes (nv = 2, 3, 4, 6, 8, 10, e.g. 2 inputs
        // x 1-5 moves) get a copy with `nv` a constant (fully unrolled row updates), everything
        // else the general one
        if !(jacobian && self.nv > 0) {
            return self.run_n::<0, T>(sys, thetas, false);
        }
        match self.nv {
            2 => self.run_jacobian::<2, T>(sys, thetas),
            3 => self.run_jacobian::<3, T>(sys, thetas),
            4 => self.run_jacobian::<4, T>(sys, thetas),
            6 => self.run_jacobian::<6, T>(sys, thetas),
            8 => self.run_jacobian::<8, T>(sys, thetas),
            10 => self.run_jacobian::<10, T>(sys, thetas),
            _ => self.run_jacobian::<0, T>(sys, thetas),
        }
    }

    /// The run with derivatives, in its AVX2 build where the CPU has it (the same operations
    /// in the same order, only wider vectors for the derivative rows: identical results).
    fn run_jacobian<const NV: usize, T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the only precondition of calling a `#[target_feature(enable = "avx2")]`
            // function is that the running CPU supports AVX2, which the line above just
            // checked. The function body is safe code (slice indexing is bounds-checked).
            return unsafe { self.run_jacobian_avx2::<NV, T>(sys, thetas) };
        }
        self.run_n::<NV, T>(sys, thetas, true)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_jacobian_avx2<const NV: usize, T: AsRef<[f64]>>(&mut self, sys: &System, thetas: &[T]) {
        self.run_n::<NV, T>(sys, thetas, true)
    }

    /// [`Predictor::run`] with `nv == NV` (`NV = 0`: any `nv`).
    #[inline(always)]
    fn run_n<const NV: usize, T: AsRef<[f64]>>(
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
        for (s, (&(t0, t1), theta)) in sys.struct_terms.iter().zip(thetas).enumerate() {
            self.dense.fill(0.0);
            let (dy, du) = self.dense.split_at_mut(no * w);
            if sys.structures[s].target == Target::Increment {
                dy[s * w + 1] += 1.0;
            }
            for (&op, &th) in sys.ops[t0..t1].iter().zip(theta.as_ref()) {
                match op {
                    TermOp::Output { ch, lag, .. } => dy[ch * w + lag] += th,
                    TermOp::OutputIncrement { ch, lag, .. } => {
                        dy[ch * w + lag] += th;
                        dy[ch * w + lag + 1] -= th;
                    }
                    TermOp::Input { ch, lag, .. } => du[ch * w + lag] += th,
                    TermOp::General { .. } => {}
                }
            }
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

/// Value of a general term `th * prod factors` at prediction step j; with `grad`
/// (`du`, `dy_prev`, `out_grad`) also `out_grad += d value / d dU` (product rule).
#[inline]
#[allow(clippy::type_complexity)]
fn general_term(
    factors: &[Factor],
    th: f64,
    (j, tau_y, tau_u): (usize, usize, usize),
    (no, ni, nv): (usize, usize, usize),
    (y, u, e): (&[f64], &[f64], &[f64]),
    (vals, dscale): (&mut [f64], &mut [f64]),
    grad: Option<(&[f64], &[f64], &mut [f64])>,
) -> f64 {
    let power = |f: &Factor, x: f64| match f.power {
        1 => (x, 1.0),
        2 => (x * x, 2.0 * x),
        p => (x.powi(p as i32), f64::from(p) * x.powi(p as i32 - 1)),
    };
    if factors.len() == 1 {
        // single-factor terms: no product rule needed
        let f = &factors[0];
        let (xp, ds) = power(f, factor_value(f, y, u, e, no, ni, tau_y, tau_u));
        if let Some((du, dy_prev, out_grad)) = grad {
            factor_grad(f, th * ds, j, (no, ni, nv), du, dy_prev, out_grad);
        }
        return th * xp;
    }
    let mut value = 1.0;
    for (i, f) in factors.iter().enumerate() {
        let (xp, ds) = power(f, factor_value(f, y, u, e, no, ni, tau_y, tau_u));
        vals[i] = xp;
        dscale[i] = ds;
        value *= xp;
    }
    if let Some((du, dy_prev, out_grad)) = grad {
        for (i, f) in factors.iter().enumerate() {
            // does this factor depend on the moves?
            // y/dy at row tau_y - lag is predicted iff j >= lag; u at
            // tau_u - lag = l + j + 1 - lag is a future input iff j + 1 >= lag
            let future = match f.kind {
                SignalKind::Output | SignalKind::OutputIncrement => j >= f.lag,
                SignalKind::Input => j + 1 >= f.lag,
                SignalKind::Error => false,
            };
            if !future {
                continue;
            }
            let mut coeff = th * dscale[i];
            for (m, v) in vals[..factors.len()].iter().enumerate() {
                if m != i {
                    coeff *= v;
                }
            }
            factor_grad(f, coeff, j, (no, ni, nv), du, dy_prev, out_grad);
        }
    }
    th * value
}

/// `out_grad += coeff * d signal / d dU` for one factor's signal at prediction step j
/// (`du` = d u(k+s) / d dU, `dy_prev` = d yhat / d dU of the steps before j).
#[inline]
fn factor_grad(
    f: &Factor,
    coeff: f64,
    j: usize,
    (no, ni, nv): (usize, usize, usize),
    du: &[f64],
    dy_prev: &[f64],
    out_grad: &mut [f64],
) {
    {
        match f.kind {
            SignalKind::Output => {
                if j >= f.lag {
                    let r = j - f.lag;
                    axpy(out_grad, coeff, &dy_prev[(r * no + f.channel) * nv..][..nv]);
                }
            }
            SignalKind::OutputIncrement => {
                if j >= f.lag {
                    let r = j - f.lag;
                    axpy(out_grad, coeff, &dy_prev[(r * no + f.channel) * nv..][..nv]);
                    if r >= 1 {
                        axpy(
                            out_grad,
                            -coeff,
                            &dy_prev[((r - 1) * no + f.channel) * nv..][..nv],
                        );
                    }
                }
            }
            SignalKind::Input => {
                if j + 1 >= f.lag {
                    let r = j + 1 - f.lag;
                    axpy(out_grad, coeff, &du[(r * ni + f.channel) * nv..][..nv]);
                }
            }
            SignalKind::Error => {}
        }
    }
}

/// `g += sum_i w[i] * row_i` over the rows of `rows` (`w.len()` rows of `g.len()` values) taken
/// newest (last) first, i.e. `w[0]` weighs the last row. `NV` is the row length when it is a
/// constant (0: any): the sum then lives in a fixed-size array the compiler keeps in registers.
#[inline(always)]
fn lag_product<const NV: usize>(g: &mut [f64], w: &[f64], rows: &[f64]) {
    if NV == 0 {
        let nv = g.len();
        for (r, &c) in rows.rchunks_exact(nv).zip(w) {
            for (gi, v) in g.iter_mut().zip(r) {
                *gi += c * v;
            }
        }
        return;
    }
    let mut acc = [0.0f64; NV];
    acc.copy_from_slice(&g[..NV]);
    for (r, &c) in rows.rchunks_exact(NV).zip(w) {
        for (a, v) in acc.iter_mut().zip(r) {
            *a += c * v;
        }
    }
    g[..NV].copy_from_slice(&acc);
}

#[inline]
fn axpy(out: &mut [f64], a: f64, x: &[f64]) {
    for (o, v) in out.iter_mut().zip(x) {
        *o += a * v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn parse_format_round_trip() {
        for name in [
            "1",
            "y1[k-1]",
            "y1[k-1]*u2[k-2]^2",
            "dy2[k-3]^3*e1[k-1]",
            "u1[k-1]*u1[k-1]",
        ] {
            let t = Term::parse(name).unwrap();
            assert_eq!(t.to_string(), name);
        }
        let t = Term::parse(" y1 [k-1] * u2[k-2] ^ 2 ").unwrap();
        assert_eq!(t.to_string(), "y1[k-1]*u2[k-2]^2");
        assert_eq!(t.factors[1].channel, 1);
        assert_eq!(t.factors[1].power, 2);
        for bad in [
            "",
            "x1[k-1]",
            "y0[k-1]",
            "y1[k-0]",
            "y1[k+1]",
            "y1[k-1]^0",
            "y1[k-1]^",
            "y1*u1",
            "y1[k-1]**u1[k-1]",
            "y[k-1]",
            "1*y1[k-1]",
            "y1[k-1]x",
        ] {
            assert!(Term::parse(bad).is_err(), "{bad:?} should not parse");
        }
    }

    #[test]
    fn sizes_above_the_limits_are_setting_errors() {
        let setting = |r: Result<Structure>, limit: &str| match r {
            Err(CoreError::Setting(m)) => assert!(m.contains(limit), "{m}"),
            other => panic!("expected a SettingError naming {limit}, got {other:?}"),
        };
        setting(
            Structure::from_names(&["y1[k-4294967295]"], 0, 1, 1, Target::Level),
            "MAX_LAG",
        );
        setting(
            Structure::from_names(&["dy1[k-18446744073709551615]"], 0, 1, 1, Target::Level),
            "MAX_LAG",
        );
        setting(
            Structure::from_names(&["y1[k-1]^2147483648"], 0, 1, 1, Target::Level),
            "MAX_POWER",
        );
        setting(Structure::paper(0, 1_000_000_000, 2, 1, 2, 2), "MAX_LAG");
        setting(Structure::paper(0, 60, 60, 1, 2, 2), "MAX_PARAMS");
        setting(
            Structure::increment(0, 2, usize::MAX, 0, true, true, 2, 2),
            "MAX_LAG",
        );
        setting(Structure::paper(0, 2, 2, 1, 2, usize::MAX), "MAX_CHANNELS");
        let f = Factor {
            kind: SignalKind::OutputIncrement,
            channel: 0,
            lag: usize::MAX,
            power: 1,
        };
        setting(
            Structure::new(vec![Term::new(vec![f])], 0, 1, 1, Target::Level),
            "MAX_LAG",
        );
        let s = Structure::from_names(&["y1[k-1]"], 0, 1, 1, Target::Level).unwrap();
        let sys = System::new(vec![s]).unwrap();
        assert!(matches!(
            Predictor::new(&sys, 1, usize::MAX, None),
            Err(CoreError::Setting(_))
        ));
        // block lengths whose sum wraps around are not a short horizon
        assert!(move_starts(&[usize::MAX, 2], 10).is_err());
    }

    #[test]
    fn canonical_terms_and_duplicates() {
        let a = Structure::from_names(&["u1[k-1]*y1[k-1]"], 0, 1, 1, Target::Level).unwrap();
        let b = Structure::from_names(&["y1[k-1]*u1[k-1]"], 0, 1, 1, Target::Level).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.term_names(), ["y1[k-1]*u1[k-1]"]);
        let c = Structure::from_names(&["y1[k-1]*y1[k-1]"], 0, 1, 1, Target::Level).unwrap();
        assert_eq!(c.term_names(), ["y1[k-1]^2"]);
        for names in [
            &["y1[k-1]", "y1[k-1]"][..],
            &["y1[k-1]^2", "y1[k-1]*y1[k-1]"],
            &["1", "1"],
            &["u1[k-1]*y1[k-1]", "u1[k-2]", "y1[k-1]*u1[k-1]"],
        ] {
            match Structure::from_names(names, 0, 1, 1, Target::Level) {
                Err(CoreError::Setting(m)) => {
                    assert!(m.contains(&format!("{:?}", names[0])), "{m}");
                    assert!(m.contains(&format!("{:?}", names[names.len() - 1])), "{m}");
                }
                other => panic!("{names:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn polynomial_basis() {
        let s = Structure::polynomial(0, 2, 1, 2, 1, 1, Target::Level).unwrap();
        assert_eq!(
            s.term_names(),
            [
                "1",
                "y1[k-1]",
                "y1[k-2]",
                "u1[k-1]",
                "y1[k-1]^2",
                "y1[k-1]*y1[k-2]",
                "y1[k-1]*u1[k-1]",
                "y1[k-2]^2",
                "y1[k-2]*u1[k-1]",
                "u1[k-1]^2"
            ]
        );
        let s = Structure::polynomial(0, 3, 2, 3, 1, 1, Target::Level).unwrap();
        assert_eq!(s.n_params(), 56); // C(5 + 3, 3)
        assert!(matches!(
            Structure::polynomial(0, 30, 30, 3, 1, 1, Target::Level),
            Err(CoreError::Setting(_))
        ));
        assert!(Structure::polynomial(0, 2, 2, 0, 1, 1, Target::Level).is_err());
        assert!(Structure::polynomial(0, 2, 2, 17, 1, 1, Target::Level).is_err());
    }

    #[test]
    fn structure_validation() {
        assert!(Structure::from_names(&["y3[k-1]"], 0, 2, 2, Target::Level).is_err());
        assert!(Structure::from_names(&["u3[k-1]"], 0, 2, 2, Target::Level).is_err());
        assert!(Structure::from_names(&["u1[k-1]"], 2, 2, 2, Target::Level).is_err());
        let empty: [&str; 0] = [];
        assert!(Structure::from_names(&empty, 0, 2, 2, Target::Level).is_err());
        let s = Structure::from_names(&["dy1[k-2]", "u2[k-1]"], 0, 2, 2, Target::Level).unwrap();
        assert_eq!(s.max_lag(), 3);
        let s = Structure::from_names(&["1"], 0, 2, 2, Target::Increment).unwrap();
        assert_eq!(s.max_lag(), 1);
        let s = Structure::from_names(&["1"], 0, 2, 2, Target::Level).unwrap();
        assert_eq!(s.max_lag(), 0);
    }

    #[test]
    fn paper_preset() {
        let s = Structure::paper(1, 2, 2, 1, 2, 2).unwrap();
        // 2*ny + 2*nu*ni + 4*ny*nu*ni + ne
        assert_eq!(s.n_params(), 4 + 8 + 32 + 1);
        let names = s.term_names();
        assert_eq!(
            &names[..4],
            ["y2[k-1]", "y2[k-1]^2", "y2[k-2]", "y2[k-2]^2"]
        );
        assert_eq!(
            &names[4..8],
            ["u1[k-1]", "u1[k-1]^2", "u1[k-2]", "u1[k-2]^2"]
        );
        assert_eq!(
            &names[12..16],
            [
                "y2[k-1]*u1[k-1]",
                "y2[k-1]^2*u1[k-1]",
                "y2[k-1]*u1[k-1]^2",
                "y2[k-1]^2*u1[k-1]^2"
            ]
        );
        assert_eq!(names[16], "y2[k-1]*u1[k-2]");
        assert_eq!(names[28], "y2[k-1]*u2[k-1]");
        assert_eq!(names[44], "e2[k-1]");
        assert_eq!(s.target(), Target::Level);
        assert_eq!(s.max_lag(), 2);
    }

    #[test]
    fn increment_preset() {
        let s = Structure::increment(0, 2, 2, 0, false, true, 2, 2).unwrap();
        assert_eq!(
            s.term_names(),
            [
                "dy1[k-1]", "dy1[k-2]", "dy2[k-1]", "dy2[k-2]", "u1[k-1]", "u1[k-2]", "u2[k-1]",
                "u2[k-2]"
            ]
        );
        assert_eq!(s.max_lag(), 3);
        let s = Structure::increment(1, 1, 1, 1, true, true, 3, 2).unwrap();
        assert_eq!(
            s.term_names(),
            [
                "dy2[k-1]",
                "dy1[k-1]",
                "dy3[k-1]",
                "u1[k-1]",
                "u2[k-1]",
                "dy2[k-1]*u1[k-1]",
                "u1[k-1]^2",
                "dy2[k-1]*u2[k-1]",
                "u2[k-1]^2",
                "e2[k-1]"
            ]
        );
        assert_eq!(s.target(), Target::Increment);
    }

    #[test]
    fn regressor_hand_computed() {
        let s = Structure::from_names(
            &[
                "1",
                "y1[k-1]",
                "y2[k-2]^2",
                "dy1[k-1]",
                "u2[k-1]*u1[k-2]",
                "e1[k-2]",
                "y1[k-3]^3",
            ],
            0,
            2,
            2,
            Target::Level,
        )
        .unwrap();
        // rows: t-3, t-2, t-1
        let y = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let u = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        let e = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06];
        let mut phi = [0.0; 7];
        s.regressor(&y, &u, &e, 3, &mut phi).unwrap();
        let want = [1.0, 5.0, 16.0, 2.0, 0.6 * 0.3, 0.03, 1.0];
        for (a, b) in phi.iter().zip(want) {
            assert!(close(*a, b, 1e-15), "{phi:?} vs {want:?}");
        }
        assert!(s.regressor(&y[..4], &u[..4], &e[..4], 2, &mut phi).is_err());
        let mut yb = y;
        yb[0] = f64::NAN;
        assert!(matches!(
            s.regressor(&yb, &u, &e, 3, &mut phi),
            Err(CoreError::NonFinite(_))
        ));
    }

    fn test_system() -> System {
        let s0 = Structure::from_names(
            &[
                "dy1[k-1]",
                "dy2[k-1]",
                "u1[k-1]",
                "u2[k-2]",
                "dy1[k-1]*u1[k-1]",
                "u1[k-1]^2",
                "y2[k-1]^2*u2[k-1]",
                "e1[k-1]",
                "1",
            ],
            0,
            2,
            2,
            Target::Increment,
        )
        .unwrap();
        let s1 = Structure::paper(1, 2, 2, 1, 2, 2).unwrap();
        System::new(vec![s0, s1]).unwrap()
    }

    fn thetas(sys: &System) -> Vec<Vec<f64>> {
        sys.n_params()
            .iter()
            .enumerate()
            .map(|(i, &n)| {
                (0..n)
                    .map(|k| 0.05 * (((i * 7 + k * 13) % 11) as f64 - 5.0) / 5.0)
                    .collect()
            })
            .collect()
    }

    #[test]
    fn predict_matches_one_step_regressors() {
        let sys = test_system();
        let th = thetas(&sys);
        let rows = 3;
        let y = [0.1, 0.2, 0.15, 0.25, 0.18, 0.27];
        let u = [0.3, -0.2, 0.1, 0.05, -0.1, 0.2];
        let e = [0.01, -0.02, 0.0, 0.01, 0.02, 0.0];
        let np = 4;
        let uf = [0.2, 0.1, 0.0, -0.1, 0.3, 0.2, -0.2, 0.1];
        let yhat = sys.predict(&th, &y, &u, &e, rows, &uf, np).unwrap();
        // manual recursion with growing histories
        let mut yh = y.to_vec();
        let mut uh = u.to_vec();
        let mut eh = e.to_vec();
        for j in 0..np {
            // regressor for time k+j+1: y, e end at k+j and so does u once u(k+j) is appended;
            // u then has one row more than y, so its oldest row is dropped
            uh.extend_from_slice(&uf[j * 2..j * 2 + 2]);
            let n = yh.len() / 2;
            let ushift = &uh[2..];
            let mut next = [0.0; 2];
            for (o, s) in sys.structures().iter().enumerate() {
                let mut phi = vec![0.0; s.n_params()];
                s.regressor(&yh, ushift, &eh, n, &mut phi).unwrap();
                let v: f64 = phi.iter().zip(&th[o]).map(|(a, b)| a * b).sum();
                next[o] = match s.target() {
                    Target::Level => v,
                    Target::Increment => yh[(n - 1) * 2 + o] + v,
                };
            }
            yh.extend_from_slice(&next);
            eh.extend_from_slice(&[0.0, 0.0]);
            assert!(close(yhat[j * 2], next[0], 1e-14));
            assert!(close(yhat[j * 2 + 1], next[1], 1e-14));
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let sys = test_system();
        let th = thetas(&sys);
        let rows = 3;
        let y = [0.1, 0.2, 0.15, 0.25, 0.18, 0.27];
        let u = [0.3, -0.2, 0.1, 0.05, -0.1, 0.2];
        let e = [0.01, -0.02, 0.0, 0.01, 0.02, 0.0];
        let np = 8;
        let blocks = [1, 2, 3];
        let du = [0.1, -0.05, 0.02, -0.1, 0.2, 0.05];
        let (yhat, jac) = sys
            .predict_moves(&th, &y, &u, &e, rows, &du, np, &blocks)
            .unwrap();
        assert_eq!(yhat.len(), np * 2);
        assert_eq!(jac.len(), np * 2 * 6);
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for v in 0..6 {
            let mut dp = du;
            dp[v] += h;
            let mut dm = du;
            dm[v] -= h;
            let (yp, _) = sys
                .predict_moves(&th, &y, &u, &e, rows, &dp, np, &blocks)
                .unwrap();
            let (ym, _) = sys
                .predict_moves(&th, &y, &u, &e, rows, &dm, np, &blocks)
                .unwrap();
            for r in 0..np * 2 {
                let fd = (yp[r] - ym[r]) / (2.0 * h);
                let an = jac[r * 6 + v];
                worst = worst.max((fd - an).abs() / (1.0 + an.abs()));
            }
        }
        assert!(worst < 1e-7, "jacobian mismatch {worst}");
        // some entries must be nonzero (the test must be able to fail)
        assert!(jac.iter().any(|v| v.abs() > 1e-3));
    }

    #[test]
    fn fixed_width_and_general_jacobian_runs_agree() {
        // every dispatched row width (2, 4, 6, 8 with two inputs) and undispatched ones (10),
        // against the general build (NV = 0, no AVX2): same operations, so bit-identical
        let sys = test_system();
        let th = thetas(&sys);
        let y = [0.1, 0.2, 0.15, 0.25, 0.18, 0.27];
        let u = [0.3, -0.2, 0.1, 0.05, -0.1, 0.2];
        let e = [0.01, -0.02, 0.0, 0.01, 0.02, 0.0];
        for blocks in [
            &[3][..],
            &[1, 2],
            &[1, 2, 3],
            &[2, 1, 1, 3],
            &[1, 1, 1, 1, 2],
        ] {
            let mut p = Predictor::new(&sys, 3, 12, Some(blocks)).unwrap();
            p.load_history(&y, &u, &e);
            let du: Vec<f64> = (0..2 * blocks.len())
                .map(|i| 0.07 * (i as f64) - 0.1)
                .collect();
            p.set_moves(&du);
            p.run(&sys, &th, true);
            let (yhat, jac) = (p.predictions().to_vec(), p.jacobian().to_vec());
            p.dy.fill(f64::NAN);
            p.run_n::<0, _>(&sys, &th, true);
            assert_eq!(yhat, p.predictions(), "blocks {blocks:?}");
            assert_eq!(jac, p.jacobian(), "blocks {blocks:?}");
            assert!(jac.iter().any(|v| v.abs() > 1e-3));
            // the values do not depend on whether derivatives are propagated
            p.run(&sys, &th, false);
            assert_eq!(yhat, p.predictions(), "blocks {blocks:?}");
        }
    }

    #[test]
    fn moves_define_the_input_trajectory() {
        let sys = test_system();
        let mut p = Predictor::new(&sys, 3, 7, Some(&[2, 1, 3])).unwrap();
        let y = [0.0; 6];
        let u = [0.0, 0.0, 0.0, 0.0, 1.0, 2.0];
        p.load_history(&y, &u, &y);
        p.set_moves(&[0.1, 0.2, 0.3, -1.0, -2.0, -3.0]);
        let want0 = [1.1, 1.1, 1.3, 1.6, 1.6, 1.6, 1.6];
        let want1 = [1.0, 1.0, -1.0, -4.0, -4.0, -4.0, -4.0];
        for s in 0..7 {
            assert!(close(p.future_input(s)[0], want0[s], 1e-15));
            assert!(close(p.future_input(s)[1], want1[s], 1e-15));
        }
        assert!(Predictor::new(&sys, 3, 5, Some(&[2, 1, 3])).is_err());
        assert!(Predictor::new(&sys, 3, 5, Some(&[])).is_err());
        assert!(Predictor::new(&sys, 3, 5, Some(&[0, 1])).is_err());
        assert!(Predictor::new(&sys, 1, 5, Some(&[1])).is_err());
    }

    #[test]
    fn system_validation() {
        let a = Structure::increment(0, 2, 2, 0, false, true, 2, 2).unwrap();
        let b = Structure::increment(1, 2, 2, 0, false, true, 2, 2).unwrap();
        assert!(System::new(vec![b.clone(), a.clone()]).is_err());
        assert!(System::new(vec![a.clone()]).is_err());
        let sys = System::new(vec![a, b]).unwrap();
        assert_eq!(sys.max_lag(), 3);
        let th = vec![vec![0.0; 8], vec![0.0; 7]];
        let err = sys.check_thetas(&th).unwrap_err();
        assert_eq!(
            err,
            CoreError::Shape("thetas[1] has length 7, expected 8".into())
        );
    }
}
