//! Signals, factors and terms: the readable names of regressors and their canonical form.

use std::fmt;

use crate::error::{CoreError, Result};
use crate::limits::{MAX_CHANNELS, MAX_LAG, MAX_POWER};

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
