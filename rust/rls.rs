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

use nalgebra::{DMatrix, DVector};

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_PARAMS};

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

/// `P = U D U^T` of a symmetric row-major `p` (`U` column-major unit upper triangular); `None`
/// unless every `d_j` is finite and > 0.
fn ud_factorise(p: &[f64], n: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let mut u = vec![0.0; n * n];
    let mut d = vec![0.0; n];
    // work on a copy of the upper triangle, last column first
    let mut a = p.to_vec();
    for j in (0..n).rev() {
        let dj = a[j * n + j];
        if !(dj.is_finite() && dj > 0.0) {
            return None;
        }
        d[j] = dj;
        for i in 0..j {
            u[j * n + i] = a[i * n + j] / dj;
        }
        for i in 0..j {
            for k in 0..=i {
                let v = a[k * n + i] - u[j * n + i] * u[j * n + k] * dj;
                a[k * n + i] = v;
                a[i * n + k] = v;
            }
        }
    }
    Some((u, d))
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
                "a-priori error y - phi^T theta overflows ({e}) for y = {y}"
            )));
        }
        Ok(e)
    }

    /// One RLS update; returns the a-priori error. On any error the state is unchanged.
    pub fn update(&mut self, phi: &[f64], y: f64) -> Result<f64> {
        let mut cand = std::mem::take(&mut self.scratch);
        let res = self.prepare(phi, y, &mut cand);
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
        let n = self.n;
        check_len("phi", phi.len(), n)?;
        check_finite("phi", phi)?;
        check_finite("y", &[y])?;
        if cand.theta.len() != n || cand.u.len() != n * n {
            *cand = RlsCandidate::new(n);
        }
        let lam = self.forgetting;
        let eps = y - dot(phi, &self.theta);
        let (ok, alpha, trace) = bierman(
            &self.u,
            &self.d,
            phi,
            lam,
            &mut cand.u,
            &mut cand.d,
            &mut cand.f,
            &mut cand.b,
        );
        // forgetting and the wind-up guard act on D only: trace(P) is linear in D
        let trace_new = trace / lam;
        let scale = if trace_new > self.trace_max {
            self.trace_max / trace_new
        } else {
            1.0
        };
        let s = scale / lam;
        let mut bad = !(ok && eps.is_finite() && alpha.is_finite() && trace_new.is_finite());
        for dj in cand.d.iter_mut() {
            let v = *dj * s;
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
                "RLS update with this phi and y = {y} would overflow theta or P \
                 (a-priori error {eps}, phi^T P phi + forgetting = {alpha}); state left unchanged"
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

/// Lanes of the vectorised loops: independent partial sums let the compiler use SIMD without
/// reassociating a single sum (the result is fixed by this order on every target).
const LANES: usize = 4;

/// `a . b` with `LANES` partial sums.
#[inline(always)]
fn dot_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// One column of Bierman's update: `u_new = u + b mu`, `b += u v` (old `u`); returns
/// `|u_new|^2` (with `LANES` partial sums).
#[inline(always)]
fn update_column(u: &[f64], u_new: &mut [f64], b: &mut [f64], mu: f64, v: f64) -> f64 {
    let mut acc = [0.0; LANES];
    let mut cu = u.chunks_exact(LANES);
    let mut cn = u_new.chunks_exact_mut(LANES);
    let mut cb = b.chunks_exact_mut(LANES);
    for ((x, xn), bb) in (&mut cu).zip(&mut cn).zip(&mut cb) {
        for l in 0..LANES {
            let w = x[l] + bb[l] * mu;
            xn[l] = w;
            bb[l] += x[l] * v;
            acc[l] += w * w;
        }
    }
    let mut tail = 0.0;
    for ((x, xn), bb) in cu
        .remainder()
        .iter()
        .zip(cn.into_remainder())
        .zip(cb.into_remainder())
    {
        let w = x + *bb * mu;
        *xn = w;
        *bb += x * v;
        tail += w * w;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `trace(U D U^T)` for column-major `u`.
fn factor_trace(u: &[f64], d: &[f64], n: usize) -> f64 {
    (0..n)
        .map(|j| d[j] * (1.0 + u[j * n..j * n + j].iter().map(|v| v * v).sum::<f64>()))
        .sum()
}

/// Bierman's UD measurement update with variance `lam` of `P = U D U^T` for regressor `phi`,
/// written to (`u_new`, `d_new`); `b` receives the unnormalised gain (`K = b / alpha`), `f`
/// is scratch. Returns (all new `U` entries finite, `alpha = lam + phi^T P phi`, `trace` of the
/// new factors before forgetting). `D` is not yet divided by `lam`.
#[allow(clippy::too_many_arguments)]
fn bierman(
    u: &[f64],
    d: &[f64],
    phi: &[f64],
    lam: f64,
    u_new: &mut [f64],
    d_new: &mut [f64],
    f: &mut [f64],
    b: &mut [f64],
) -> (bool, f64, f64) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the only precondition of calling a `#[target_feature(enable = "avx2")]`
        // function is that the running CPU supports AVX2, which the line above just checked.
        // The function body is safe code (slice indexing is bounds-checked).
        return unsafe { bierman_avx2(u, d, phi, lam, u_new, d_new, f, b) };
    }
    bierman_body(u, d, phi, lam, u_new, d_new, f, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn bierman_avx2(
    u: &[f64],
    d: &[f64],
    phi: &[f64],
    lam: f64,
    u_new: &mut [f64],
    d_new: &mut [f64],
    f: &mut [f64],
    b: &mut [f64],
) -> (bool, f64, f64) {
    bierman_body(u, d, phi, lam, u_new, d_new, f, b)
}

/// The update as plain loops over contiguous columns (vectorised by the compiler; no fused
/// multiply-add, so the AVX2 and baseline builds round identically).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn bierman_body(
    u: &[f64],
    d: &[f64],
    phi: &[f64],
    lam: f64,
    u_new: &mut [f64],
    d_new: &mut [f64],
    f: &mut [f64],
    b: &mut [f64],
) -> (bool, f64, f64) {
    let n = phi.len();
    // f = U^T phi  (f_j = phi_j + sum_{i<j} U_ij phi_i)
    for j in 0..n {
        f[j] = phi[j] + dot_lanes(&u[j * n..j * n + j], &phi[..j]);
    }
    let mut alpha = lam;
    let mut inv_alpha = 1.0 / lam;
    let mut trace = 0.0;
    let mut sq_all = 0.0;
    for j in 0..n {
        let fj = f[j];
        let vj = d[j] * fj;
        let alpha_new = alpha + vj * fj;
        let inv_new = 1.0 / alpha_new;
        // alpha_new >= alpha > 0: d_j shrinks by alpha / alpha_new in (0, 1]
        let dj = d[j] * (alpha * inv_new);
        d_new[j] = dj;
        let mu = -fj * inv_alpha;
        let sq = update_column(
            &u[j * n..j * n + j],
            &mut u_new[j * n..j * n + j],
            &mut b[..j],
            mu,
            vj,
        );
        b[j] = vj;
        sq_all += sq;
        trace += dj * (1.0 + sq);
        alpha = alpha_new;
        inv_alpha = inv_new;
    }
    // a non-finite U entry makes its squared sum inf or NaN
    (sq_all.is_finite(), alpha, trace)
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

/// Solve `(Phi^T Phi + ridge I) theta = Phi^T y` (`phi` row-major `rows x n`); with
/// `ridge == 0` the minimum-norm least-squares solution by SVD (numpy `lstsq` cut-off).
pub fn batch_least_squares(
    phi: &[f64],
    rows: usize,
    n: usize,
    y: &[f64],
    ridge: f64,
) -> Result<Vec<f64>> {
    if rows == 0 || n == 0 {
        return Err(CoreError::Shape(format!(
            "phi has shape ({rows}, {n}), expected at least one row and one column"
        )));
    }
    limits::check("the number of columns of phi", n, MAX_PARAMS, "MAX_PARAMS")?;
    let size = rows.checked_mul(n).ok_or_else(|| {
        CoreError::Shape(format!("phi shape ({rows}, {n}) overflows the size type"))
    })?;
    check_len("phi", phi.len(), size)?;
    check_len("y", y.len(), rows)?;
    check_finite("phi", phi)?;
    check_finite("y", y)?;
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(CoreError::Setting(format!(
            "ridge is {ridge}, expected a finite value >= 0"
        )));
    }
    let a = DMatrix::from_row_slice(rows, n, phi);
    let b = DVector::from_column_slice(y);
    let theta = if ridge > 0.0 {
        let mut normal = a.transpose() * &a;
        for i in 0..n {
            normal[(i, i)] += ridge;
        }
        let rhs = a.transpose() * &b;
        match normal.clone().cholesky() {
            Some(ch) => ch.solve(&rhs),
            None => normal
                .lu()
                .solve(&rhs)
                .ok_or_else(|| CoreError::Solver("ridge normal equations are singular".into()))?,
        }
    } else {
        let svd = a.svd(true, true);
        let smax = svd.singular_values.iter().fold(0.0f64, |m, v| m.max(*v));
        let tol = f64::EPSILON * (rows.max(n) as f64) * smax;
        let u = svd
            .u
            .as_ref()
            .ok_or_else(|| CoreError::Solver("SVD did not return U".into()))?;
        let vt = svd
            .v_t
            .as_ref()
            .ok_or_else(|| CoreError::Solver("SVD did not return V^T".into()))?;
        let utb = u.transpose() * &b;
        let mut x = DVector::zeros(n);
        for (k, &s) in svd.singular_values.iter().enumerate() {
            if s > tol {
                let c = utb[k] / s;
                for i in 0..n {
                    x[i] += vt[(k, i)] * c;
                }
            }
        }
        x
    };
    let out: Vec<f64> = theta.iter().copied().collect();
    check_finite("solution", &out).map_err(|_| {
        CoreError::Solver("batch least squares produced a non-finite solution".into())
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    use crate::narmax::{Structure, Target};

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    #[test]
    fn settings_are_validated() {
        use InitialCovariance::*;
        assert!(Rls::new(0, 0.99, Scalar(1.0), None, None).is_err());
        for n in [100_000, 1 << 31, 1 << 32, usize::MAX] {
            match Rls::new(n, 0.99, Scalar(1.0), None, None) {
                Err(CoreError::Setting(m)) => assert!(m.contains("MAX_PARAMS"), "{m}"),
                other => panic!("{other:?}"),
            }
        }
        assert!(Rls::new(3, 0.0, Scalar(1.0), None, None).is_err());
        assert!(Rls::new(3, 1.01, Scalar(1.0), None, None).is_err());
        assert!(Rls::new(3, f64::NAN, Scalar(1.0), None, None).is_err());
        assert!(Rls::new(3, 1.0, Scalar(0.0), None, None).is_err());
        assert!(Rls::new(3, 1.0, Scalar(1.0), Some(-1.0), None).is_err());
        assert!(Rls::new(3, 1.0, Scalar(1.0), None, Some(vec![0.0; 2])).is_err());
        let not_sym = vec![1.0, 0.5, 0.0, 1.0];
        assert!(Rls::new(2, 1.0, Matrix(not_sym), None, None).is_err());
        let not_pd = vec![1.0, 2.0, 2.0, 1.0];
        assert!(Rls::new(2, 1.0, Matrix(not_pd), None, None).is_err());
        let ok = Rls::new(2, 1.0, Matrix(vec![2.0, 0.5, 0.5, 1.0]), None, None).unwrap();
        assert_eq!(ok.trace_max(), 3.0);
    }

    #[test]
    fn rejected_update_leaves_state_untouched() {
        let mut r = Rls::with_defaults(3).unwrap();
        r.update(&[1.0, 2.0, 3.0], 1.0).unwrap();
        let before = r.clone();
        let e = r.update(&[1.0, 2.0], 1.0).unwrap_err();
        assert_eq!(e, CoreError::Shape("phi has length 2, expected 3".into()));
        assert!(matches!(
            r.update(&[1.0, f64::NAN, 3.0], 1.0),
            Err(CoreError::NonFinite(_))
        ));
        assert!(matches!(
            r.update(&[1.0, 2.0, 3.0], f64::INFINITY),
            Err(CoreError::NonFinite(_))
        ));
        // finite input, non-finite result
        assert!(matches!(
            r.update(&[1e200, 1e200, 1e200], 1.0),
            Err(CoreError::NonFinite(_))
        ));
        assert_eq!(r.theta(), before.theta());
        assert_eq!(r.covariance(), before.covariance());
        assert_eq!(r.n_updates(), 1);
    }

    #[test]
    fn one_update_matches_the_formulas() {
        let mut r = Rls::new(2, 0.9, InitialCovariance::Scalar(2.0), Some(100.0), None).unwrap();
        let phi = [1.0, 2.0];
        let eps = r.update(&phi, 3.0).unwrap();
        assert_eq!(eps, 3.0);
        // P phi = [2, 4], denom = 0.9 + 10 = 10.9, g = [2,4]/10.9
        let g = [2.0 / 10.9, 4.0 / 10.9];
        assert!((r.theta()[0] - 3.0 * g[0]).abs() < 1e-15);
        assert!((r.theta()[1] - 3.0 * g[1]).abs() < 1e-15);
        let p01 = (0.0 - g[0] * 4.0) / 0.9;
        assert!((r.covariance()[1] - p01).abs() < 1e-14);
        assert!((r.covariance()[2] - p01).abs() < 1e-14);
        let p00 = (2.0 - g[0] * 2.0) / 0.9;
        assert!((r.covariance()[0] - p00).abs() < 1e-14);
    }

    #[test]
    fn recovers_a_known_narx_system() {
        // y(t) = 0.6 y(t-1) - 0.1 y(t-2) + 0.5 u(t-1) + 0.2 y(t-1) u(t-1) + 0.05 u(t-2)^2
        let s = Structure::from_names(
            &[
                "y1[k-1]",
                "y1[k-2]",
                "u1[k-1]",
                "y1[k-1]*u1[k-1]",
                "u1[k-2]^2",
            ],
            0,
            1,
            1,
            Target::Level,
        )
        .unwrap();
        let truth = [0.6, -0.1, 0.5, 0.2, 0.05];
        let mut rng = Lcg(7);
        let n = 3000;
        let mut y = vec![0.0; n];
        let mut u = vec![0.0; n];
        let e = vec![0.0; n];
        for v in u.iter_mut() {
            *v = rng.next();
        }
        for t in 2..n {
            y[t] = truth[0] * y[t - 1]
                + truth[1] * y[t - 2]
                + truth[2] * u[t - 1]
                + truth[3] * y[t - 1] * u[t - 1]
                + truth[4] * u[t - 2] * u[t - 2]
                + 1e-3 * rng.next();
        }
        let mut rls = Rls::new(5, 0.999, InitialCovariance::Scalar(1000.0), None, None).unwrap();
        let mut phi = [0.0; 5];
        for t in 2..n {
            s.regressor(&y[..t], &u[..t], &e[..t], t, &mut phi).unwrap();
            rls.update(&phi, y[t]).unwrap();
        }
        for (a, b) in rls.theta().iter().zip(truth) {
            assert!((a - b).abs() < 5e-3, "{:?} vs {truth:?}", rls.theta());
        }
        // the batch fit agrees
        let (phi_m, target) = s.regressor_matrix(&y, &u, &e, n, 2).unwrap();
        for ridge in [0.0, 1e-9] {
            let th = batch_least_squares(&phi_m, n - 2, 5, &target, ridge).unwrap();
            for (a, b) in th.iter().zip(truth) {
                assert!((a - b).abs() < 5e-3, "{th:?}");
            }
        }
    }

    #[test]
    fn constant_regressor_stays_bounded_for_a_million_updates() {
        let n = 8;
        let mut rls = Rls::new(n, 0.99, InitialCovariance::Scalar(10.0), None, None).unwrap();
        let phi: Vec<f64> = (0..n).map(|i| 0.1 * (i as f64 + 1.0)).collect();
        for _ in 0..1_000_000 {
            rls.update(&phi, 0.3).unwrap();
        }
        let p = rls.covariance();
        let p = &p[..];
        assert!(p.iter().all(|v| v.is_finite()));
        for i in 0..n {
            for j in 0..n {
                assert_eq!(p[i * n + j], p[j * n + i]);
            }
        }
        assert!(rls.trace() <= rls.trace_max() * (1.0 + 1e-12));
        let m = DMatrix::from_row_slice(n, n, p);
        assert!(m.cholesky().is_some(), "P lost positive definiteness");
        let fit = rls.predict(&phi).unwrap();
        assert!((fit - 0.3).abs() < 0.3 * 1e-3, "fit {fit}");
    }

    #[test]
    fn batch_least_squares_rank_deficient_is_minimum_norm() {
        // two identical columns: min-norm solution splits the weight equally
        let phi = [1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
        let y = [2.0, 4.0, 6.0];
        let th = batch_least_squares(&phi, 3, 2, &y, 0.0).unwrap();
        assert!(
            (th[0] - 1.0).abs() < 1e-12 && (th[1] - 1.0).abs() < 1e-12,
            "{th:?}"
        );
        assert!(batch_least_squares(&phi, 3, 2, &y, -1.0).is_err());
        assert!(batch_least_squares(&phi, 3, 2, &y[..2], 0.0).is_err());
        assert!(batch_least_squares(&[], 0, 2, &[], 0.0).is_err());
    }

    /// The textbook update (covariance form, symmetrised, trace guard) as the oracle.
    struct Textbook {
        lam: f64,
        trace_max: f64,
        theta: Vec<f64>,
        p: DMatrix<f64>,
    }

    impl Textbook {
        fn update(&mut self, phi: &[f64], y: f64) {
            let n = phi.len();
            let ph = DVector::from_column_slice(phi);
            let eps = y - ph.dot(&DVector::from_column_slice(&self.theta));
            let h = &self.p * &ph;
            let denom = self.lam + ph.dot(&h);
            for i in 0..n {
                self.theta[i] += h[i] / denom * eps;
            }
            let mut p = (&self.p - &h * h.transpose() / denom) / self.lam;
            p = (&p + p.transpose()) * 0.5;
            let tr = p.trace();
            if tr > self.trace_max {
                p *= self.trace_max / tr;
            }
            self.p = p;
        }
    }

    #[test]
    fn agrees_with_the_textbook_update_on_well_conditioned_data() {
        let mut rng = Lcg(11);
        for &(n, lam, p0, tmax) in &[
            (1, 1.0, 10.0, None),
            (4, 0.98, 1.0, None),
            (8, 0.995, 100.0, Some(50.0)),
            (28, 0.998, 100.0, None),
        ] {
            let mut r = Rls::new(n, lam, InitialCovariance::Scalar(p0), tmax, None).unwrap();
            let mut t = Textbook {
                lam,
                trace_max: r.trace_max(),
                theta: vec![0.0; n],
                p: DMatrix::identity(n, n) * p0,
            };
            let mut worst: f64 = 0.0;
            for _ in 0..300 {
                let phi: Vec<f64> = (0..n).map(|_| rng.next()).collect();
                let y = rng.next();
                r.update(&phi, y).unwrap();
                t.update(&phi, y);
                let p = r.covariance();
                let pmax = t.p.amax();
                for i in 0..n {
                    worst = worst.max((r.theta()[i] - t.theta[i]).abs() / (1.0 + t.theta[i].abs()));
                    for j in 0..n {
                        worst = worst.max((p[i * n + j] - t.p[(i, j)]).abs() / pmax);
                    }
                }
            }
            assert!(worst < 1e-10, "n = {n}: worst relative difference {worst}");
        }
    }

    fn assert_spd_factors(r: &Rls) {
        let (u, d) = r.factors();
        assert!(d.iter().all(|v| v.is_finite() && *v > 0.0), "D = {d:?}");
        assert!(u.iter().all(|v| v.is_finite()));
        let n = r.n_params();
        for j in 0..n {
            assert!(u[j * n + j..(j + 1) * n].iter().all(|v| *v == 0.0));
        }
    }

    #[test]
    fn large_constant_regressor_is_never_refused() {
        // before the factorised form, P lost definiteness and every update from the 6th on was
        // refused
        let mut r = Rls::with_defaults(28).unwrap();
        let phi = vec![1e6; 28];
        for k in 0..2000 {
            r.update(&phi, 1.0 + 1e-3 * (k % 7) as f64)
                .unwrap_or_else(|e| panic!("update {k} refused: {e}"));
            assert_spd_factors(&r);
        }
        assert!(r.trace() <= r.trace_max() * (1.0 + 1e-12));
        assert!((r.predict(&phi).unwrap() - 1.003).abs() < 0.01);
    }

    #[test]
    fn column_scales_from_1e_minus_8_to_1e8_are_never_refused() {
        let n = 9;
        let scales: Vec<f64> = (0..n).map(|i| 10f64.powi(-8 + 2 * i as i32)).collect();
        let truth: Vec<f64> = (0..n).map(|i| (i as f64 - 4.0) / scales[i]).collect();
        let mut rng = Lcg(5);
        let mut r = Rls::new(n, 0.9, InitialCovariance::Scalar(100.0), None, None).unwrap();
        for k in 0..20_000 {
            let phi: Vec<f64> = (0..n).map(|i| scales[i] * rng.next()).collect();
            let y = dot(&phi, &truth);
            r.update(&phi, y)
                .unwrap_or_else(|e| panic!("update {k} refused: {e}"));
        }
        assert_spd_factors(&r);
        assert!(r.trace() > 0.0 && r.trace() <= r.trace_max() * (1.0 + 1e-12));
        // with a scale-aware P0 the estimate converges in every column
        let p0: Vec<f64> = (0..n * n)
            .map(|k| {
                if k % (n + 1) == 0 {
                    100.0 / scales[k / n].powi(2)
                } else {
                    0.0
                }
            })
            .collect();
        let mut r = Rls::new(n, 0.9, InitialCovariance::Matrix(p0), None, None).unwrap();
        for _ in 0..500 {
            let phi: Vec<f64> = (0..n).map(|i| scales[i] * rng.next()).collect();
            r.update(&phi, dot(&phi, &truth)).unwrap();
        }
        assert_spd_factors(&r);
        for i in 0..n {
            let rel = (r.theta()[i] - truth[i]).abs() / truth[i].abs().max(1.0 / scales[i]);
            assert!(rel < 1e-6, "column {i}: {} vs {}", r.theta()[i], truth[i]);
        }
    }

    #[test]
    fn factors_round_trip() {
        let m = vec![4.0, 1.0, 0.5, 1.0, 3.0, -0.2, 0.5, -0.2, 2.0];
        let r = Rls::new(3, 0.99, InitialCovariance::Matrix(m.clone()), None, None).unwrap();
        for (a, b) in r.covariance().iter().zip(&m) {
            assert!((a - b).abs() < 1e-14, "{:?}", r.covariance());
        }
        assert!((r.trace() - 9.0).abs() < 1e-14);
        let (u, d) = r.factors();
        let copy = Rls::from_state(0.99, 9.0, vec![0.0; 3], u.to_vec(), d.to_vec(), 0).unwrap();
        assert_eq!(copy, r);
        assert!(
            Rls::from_state(0.99, 9.0, vec![0.0; 3], u.to_vec(), vec![1.0, 0.0, 1.0], 0).is_err()
        );
    }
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
