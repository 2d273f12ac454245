//! Recursive least squares with forgetting (paper eqs. 26-28) in UD-factorised form (Bierman's
//! measurement update), with a trace bound against wind-up; offline batch least squares (ridge,
//! or SVD when ridge == 0).
//!
//! The covariance is kept as `P = U D U^T` with `U` unit upper triangular and `D` diagonal. One
//! update runs Bierman's algorithm with "measurement variance" `lam`, which gives the factors of
//! `P - P phi phi^T P / (lam + phi^T P phi)` exactly in exact arithmetic, then divides `D` by
//! `lam`. Every new `d_j = d_j alpha_{j-1} / alpha_j` with `alpha_j = alpha_{j-1} + d_j f_j^2 >=
//! alpha_{j-1} >= lam > 0`, so `D` stays positive and `P` symmetric positive definite by
//! construction, for any finite regressor and scaling (no subtraction of two covariances).

mod batch;
#[cfg(test)]
mod tests;
mod ud;

use nalgebra::DMatrix;

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_PARAMS};
use ud::{bierman, factor_trace, ud_factorise};

pub use batch::batch_least_squares;

/// Initial covariance: `p0 * I` or a full SPD matrix (row-major `n x n`).
#[derive(Clone, Debug, PartialEq)]
pub enum InitialCovariance {
    Scalar(f64),
    Matrix(Vec<f64>),
}

/// Smallest diagonal factor kept (the smallest normal f64): `D` never underflows to 0.
const D_MIN: f64 = f64::MIN_POSITIVE;

/// RLS state: `theta` and the factors of `P = U D U^T`.
#[derive(Clone, Debug, PartialEq)]
pub struct Rls {
    n: usize,
    forgetting: f64,
    trace_max: f64,
    theta: Vec<f64>,
    /// `U` column-major `n x n`: column `j` is `u[j*n .. j*n + j]` (the entries above the unit
    /// diagonal); the rest of the buffer is unused (zero).
    u: Vec<f64>,
    d: Vec<f64>,
    n_updates: u64,
    scratch: RlsCandidate,
}

/// A computed but not yet applied update (see [`Rls::prepare`] and [`Rls::commit`]).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct RlsCandidate {
    theta: Vec<f64>,
    u: Vec<f64>,
    d: Vec<f64>,
    /// `U^T phi`.
    f: Vec<f64>,
    /// Bierman's unnormalised gain `P phi` (the gain is `b / (lam + phi^T P phi)`).
    b: Vec<f64>,
    eps: f64,
    /// Set by [`Rls::prepare_hold`]: the commit leaves the state unchanged.
    hold: bool,
}

impl RlsCandidate {
    pub fn new(n: usize) -> Self {
        RlsCandidate {
            theta: vec![0.0; n],
            u: vec![0.0; n * n],
            d: vec![0.0; n],
            f: vec![0.0; n],
            b: vec![0.0; n],
            eps: 0.0,
            hold: false,
        }
    }
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }
    pub fn eps(&self) -> f64 {
        self.eps
    }
}

impl AsRef<[f64]> for RlsCandidate {
    fn as_ref(&self) -> &[f64] {
        &self.theta
    }
}

impl AsRef<[f64]> for Rls {
    fn as_ref(&self) -> &[f64] {
        &self.theta
    }
}

/// Validate an initial covariance and return its UD factors (`U` column-major, `D`).
fn initial_factors(p0: InitialCovariance, n: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    match p0 {
        InitialCovariance::Scalar(v) => {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::Setting(format!(
                    "p0 is {v}, expected a finite value > 0"
                )));
            }
            Ok((vec![0.0; n * n], vec![v; n]))
        }
        InitialCovariance::Matrix(m) => {
            let p = check_spd("p0", m, n)?;
            ud_factorise(&p, n).ok_or_else(|| {
                CoreError::Setting("p0 is not positive definite (UD factorisation failed)".into())
            })
        }
    }
}

impl Rls {
    /// Validated RLS; `trace_max` defaults to `trace(P0)`, `theta0` to zeros.
    pub fn new(
        n: usize,
        forgetting: f64,
        p0: InitialCovariance,
        trace_max: Option<f64>,
        theta0: Option<Vec<f64>>,
    ) -> Result<Rls> {
        if n == 0 {
            return Err(CoreError::Setting("n_params is 0, expected >= 1".into()));
        }
        limits::check("n_params", n, MAX_PARAMS, "MAX_PARAMS")?;
        check_forgetting(forgetting)?;
        let (u, d) = initial_factors(p0, n)?;
        let trace = factor_trace(&u, &d, n);
        let trace_max = trace_max.unwrap_or(trace);
        if trace_max.is_nan() || trace_max <= 0.0 {
            return Err(CoreError::Setting(format!(
                "trace_max is {trace_max}, expected a value > 0 (inf: no bound)"
            )));
        }
        let theta = match theta0 {
            Some(t) => {
                check_len("theta0", t.len(), n)?;
                check_finite("theta0", &t)?;
                t
            }
            None => vec![0.0; n],
        };
        Ok(Rls {
            n,
            forgetting,
            trace_max,
            theta,
            u,
            d,
            n_updates: 0,
            scratch: RlsCandidate::new(n),
        })
    }

    /// Defaults of core-spec.md: forgetting 0.998, p0 = 100, trace_max = trace(P0).
    pub fn with_defaults(n: usize) -> Result<Rls> {
        Rls::new(n, 0.998, InitialCovariance::Scalar(100.0), None, None)
    }

    /// An RLS from its exact state (as read by [`Rls::factors`], [`Rls::theta`], ...), for
    /// copies that must continue bit-identically. Validated: `u` column-major `n x n` unit upper
    /// triangular (only the entries above the diagonal are read), finite; `d` finite and > 0.
    pub fn from_state(
        forgetting: f64,
        trace_max: f64,
        theta: Vec<f64>,
        u: Vec<f64>,
        d: Vec<f64>,
        n_updates: u64,
    ) -> Result<Rls> {
        let n = theta.len();
        let mut r = Rls::new(
            n,
            forgetting,
            InitialCovariance::Scalar(1.0),
            Some(trace_max),
            Some(theta),
        )?;
        r.set_factors(&u, &d)?;
        r.n_updates = n_updates;
        Ok(r)
    }

    pub fn n_params(&self) -> usize {
        self.n
    }
    pub fn forgetting(&self) -> f64 {
        self.forgetting
    }
    pub fn trace_max(&self) -> f64 {
        self.trace_max
    }
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }
    /// `P = U D U^T`, row-major `n x n` (computed; exactly symmetric).
    pub fn covariance(&self) -> Vec<f64> {
        let n = self.n;
        let mut p = vec![0.0; n * n];
        // P_ik = sum_{j >= max(i,k)} U_ij d_j U_kj  (U_jj = 1)
        for i in 0..n {
            for k in i..n {
                let mut s = 0.0;
                for j in k..n {
                    let uij = if i == j { 1.0 } else { self.u[j * n + i] };
                    let ukj = if k == j { 1.0 } else { self.u[j * n + k] };
                    s += uij * self.d[j] * ukj;
                }
                p[i * n + k] = s;
                p[k * n + i] = s;
            }
        }
        p
    }
    /// The factors of `P = U D U^T`: `U` column-major `n x n` (unit upper triangular; entries
    /// on and below the diagonal are stored as 0) and `D` (all > 0).
    pub fn factors(&self) -> (&[f64], &[f64]) {
        (&self.u, &self.d)
    }
    pub fn n_updates(&self) -> u64 {
        self.n_updates
    }
    /// `trace(P) = sum_j d_j (1 + sum_{i<j} U_ij^2)`.
    pub fn trace(&self) -> f64 {
        factor_trace(&self.u, &self.d, self.n)
    }

    /// Replace theta (validated; P untouched).
    pub fn set_theta(&mut self, theta: &[f64]) -> Result<()> {
        check_len("theta", theta.len(), self.n)?;
        check_finite("theta", theta)?;
        self.theta.copy_from_slice(theta);
        Ok(())
    }

    /// Replace P (validated like `p0`).
    pub fn set_covariance(&mut self, p: InitialCovariance) -> Result<()> {
        let (u, d) = initial_factors(p, self.n)?;
        self.u = u;
        self.d = d;
        Ok(())
    }

    /// Replace the factors (validated as in [`Rls::from_state`]).
    pub fn set_factors(&mut self, u: &[f64], d: &[f64]) -> Result<()> {
        let n = self.n;
        check_len("u", u.len(), n * n)?;
        check_len("d", d.len(), n)?;
        check_finite("u", u)?;
        if let Some(j) = d.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(CoreError::Setting(format!(
                "d[{j}] is {}, expected a finite value > 0",
                d[j]
            )));
        }
        let mut clean = vec![0.0; n * n];
        for j in 0..n {
            clean[j * n..j * n + j].copy_from_slice(&u[j * n..j * n + j]);
        }
        self.u = clean;
        self.d.copy_from_slice(d);
        Ok(())
    }

    /// `phi^T theta`.
    pub fn predict(&self, phi: &[f64]) -> Result<f64> {
        check_len("phi", phi.len(), self.n)?;
        check_finite("phi", phi)?;
        let v = dot(phi, &self.theta);
        if !v.is_finite() {
            return Err(CoreError::NonFinite(format!(
                "predict: phi^T theta overflows ({v}) for this finite phi"
            )));
        }
        Ok(v)
    }

    /// The a-priori error `y - phi^T theta` (no update).
    pub fn error(&self, phi: &[f64], y: f64) -> Result<f64> {
        let p = self.predict(phi)?;
        check_finite("y", &[y])?;
        let e = y - p;
        if !e.is_finite() {
            return Err(CoreError::NonFinite(format!(
                "a-priori error y - phi^T theta overflows ({e:e}) for y = {y:e}"
            )));
        }
        Ok(e)
    }

    /// One RLS update; returns the a-priori error. On any error the state is unchanged.
    pub fn update(&mut self, phi: &[f64], y: f64) -> Result<f64> {
        self.update_weighted(phi, y, 1.0)
    }

    /// One weighted RLS update (see [`Rls::prepare_weighted`]); returns the a-priori error.
    /// On any error the state is unchanged.
    pub fn update_weighted(&mut self, phi: &[f64], y: f64, weight: f64) -> Result<f64> {
        let mut cand = std::mem::take(&mut self.scratch);
        let res = self.prepare_weighted(phi, y, weight, &mut cand);
        if res.is_ok() {
            self.commit(&mut cand);
        }
        self.scratch = cand;
        res
    }

    /// Compute the update into `cand` without touching the state.
    ///
    /// Refused (an error, nothing changed) only for a wrong-length or non-finite `phi` / `y`, or
    /// when the result would overflow (theta, the gain or a factor not finite); never for a loss
    /// of definiteness, which the factorised update cannot produce.
    pub fn prepare(&self, phi: &[f64], y: f64, cand: &mut RlsCandidate) -> Result<f64> {
        self.prepare_weighted(phi, y, 1.0, cand)
    }

    /// [`Rls::prepare`] for a sample of weight `weight` (finite, > 0): the update of weighted
    /// least squares, `theta += P phi eps / (lam / weight + phi^T P phi)` and
    /// `P <- (P - P phi phi^T P / (lam / weight + phi^T P phi)) / lam`. Weight 1 is the plain
    /// update (bit for bit); a weight below 1 moves the estimate less and keeps more of `P`
    /// (a sample trusted less, e.g. a Huber weight on a large error).
    pub fn prepare_weighted(
        &self,
        phi: &[f64],
        y: f64,
        weight: f64,
        cand: &mut RlsCandidate,
    ) -> Result<f64> {
        let n = self.n;
        check_len("phi", phi.len(), n)?;
        check_finite("phi", phi)?;
        check_finite("y", &[y])?;
        check_weight(weight)?;
        if cand.theta.len() != n || cand.u.len() != n * n {
            *cand = RlsCandidate::new(n);
        }
        let lam = self.forgetting;
        let eps = y - dot(phi, &self.theta);
        // Bierman's "measurement variance" lam / weight (exactly lam for a unit weight: the
        // forgetting division below then gives the usual update)
        let variance = lam / weight;
        if !variance.is_finite() {
            return Err(CoreError::Setting(format!(
                "weight {weight:e} is too small for forgetting {lam} (lam / weight overflows)"
            )));
        }
        let (ok, alpha, trace) = bierman(&self.u, &self.d, phi, variance, cand);
        // forgetting and the wind-up guard act on D only: trace(P) is linear in D
        let trace_new = trace / lam;
        let scale = if trace_new > self.trace_max {
            self.trace_max / trace_new
        } else {
            1.0
        };
        // one factor on D: the division by the forgetting factor and the wind-up rescale
        let d_factor = scale / lam;
        let mut bad = !(ok && eps.is_finite() && alpha.is_finite() && trace_new.is_finite());
        for dj in cand.d.iter_mut() {
            let v = *dj * d_factor;
            bad |= !v.is_finite();
            *dj = v.max(D_MIN);
        }
        let k = eps / alpha;
        for ((t, &th), &bi) in cand.theta.iter_mut().zip(&self.theta).zip(&cand.b) {
            let v = th + bi * k;
            bad |= !v.is_finite();
            *t = v;
        }
        if bad {
            return Err(CoreError::NonFinite(format!(
                "RLS update with this phi and y = {y:e} would overflow theta or P \
                 (a-priori error {eps:e}, phi^T P phi + forgetting = {alpha:e}); state left unchanged"
            )));
        }
        cand.eps = eps;
        cand.hold = false;
        Ok(eps)
    }

    /// A candidate that keeps the current estimate (its `theta` is the current one; committing
    /// it changes nothing): for a sample that must not update the model.
    pub fn prepare_hold(&self, cand: &mut RlsCandidate) {
        if cand.theta.len() != self.n || cand.u.len() != self.n * self.n {
            *cand = RlsCandidate::new(self.n);
        }
        cand.theta.copy_from_slice(&self.theta);
        cand.eps = 0.0;
        cand.hold = true;
    }

    /// Apply a candidate computed by [`Rls::prepare`] on this state.
    pub fn commit(&mut self, cand: &mut RlsCandidate) {
        if cand.hold {
            return;
        }
        std::mem::swap(&mut self.theta, &mut cand.theta);
        std::mem::swap(&mut self.u, &mut cand.u);
        std::mem::swap(&mut self.d, &mut cand.d);
        self.n_updates += 1;
    }
}

/// A sample weight: finite and > 0.
pub(crate) fn check_weight(weight: f64) -> Result<()> {
    if !weight.is_finite() {
        Err(CoreError::NonFinite(format!(
            "weight is {weight}, expected a finite value > 0"
        )))
    } else if weight > 0.0 {
        Ok(())
    } else {
        Err(CoreError::Setting(format!(
            "weight is {weight}, expected a finite value > 0"
        )))
    }
}

pub(crate) fn check_forgetting(forgetting: f64) -> Result<()> {
    if forgetting > 0.0 && forgetting <= 1.0 {
        Ok(())
    } else {
        Err(CoreError::Setting(format!(
            "forgetting is {forgetting}, expected a value in (0, 1]"
        )))
    }
}

fn check_spd(name: &str, m: Vec<f64>, n: usize) -> Result<Vec<f64>> {
    check_len(name, m.len(), n * n)?;
    check_finite(name, &m)?;
    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let mut s = m;
    for i in 0..n {
        for j in (i + 1)..n {
            let (a, b) = (s[i * n + j], s[j * n + i]);
            if (a - b).abs() > 1e-12 * scale {
                return Err(CoreError::Setting(format!(
                    "{name} is not symmetric: [{i}, {j}] = {a} but [{j}, {i}] = {b}"
                )));
            }
            let avg = 0.5 * (a + b);
            s[i * n + j] = avg;
            s[j * n + i] = avg;
        }
    }
    let mat = DMatrix::from_row_slice(n, n, &s);
    if mat.cholesky().is_none() {
        return Err(CoreError::Setting(format!(
            "{name} is not positive definite"
        )));
    }
    Ok(s)
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod overflow_tests {
    use super::*;

    #[test]
    fn overflow_of_p_is_refused() {
        // No trace bound, forgetting 0.5, phi = 0: P doubles on every update; the update that
        // would overflow is refused and the state stays at the last finite P.
        let inf = f64::INFINITY;
        let mut rls = Rls::new(1, 0.5, InitialCovariance::Scalar(1.0), Some(inf), None).unwrap();
        let mut refused_at = None;
        for k in 0..1100 {
            if rls.update(&[0.0], 0.0).is_err() {
                refused_at = Some(k);
                break;
            }
        }
        let k = refused_at.expect("an overflowing update must be refused");
        assert_eq!(k, 1023, "P = 2^k overflows at the 1024th doubling");
        assert_eq!(rls.covariance()[0], 2f64.powi(1023));
        assert_eq!(rls.n_updates(), 1023);
    }
}
