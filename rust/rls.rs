//! Recursive least squares with forgetting (paper eqs. 26-28), a symmetric covariance and a
//! trace bound against wind-up; offline batch least squares (ridge, or SVD when ridge == 0).

use nalgebra::{DMatrix, DVector};

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_PARAMS};

/// Initial covariance: `p0 * I` or a full SPD matrix (row-major `n x n`).
#[derive(Clone, Debug, PartialEq)]
pub enum InitialCovariance {
    Scalar(f64),
    Matrix(Vec<f64>),
}

/// RLS state. `P` is stored row-major and kept exactly symmetric.
#[derive(Clone, Debug, PartialEq)]
pub struct Rls {
    n: usize,
    forgetting: f64,
    trace_max: f64,
    theta: Vec<f64>,
    p: Vec<f64>,
    /// An upper bound on `max |P_ij|` (see [`Rls::prepare`]): lets the update skip the
    /// per-entry finiteness test while the bound proves every entry finite.
    p_bound: f64,
    n_updates: u64,
    scratch: RlsCandidate,
}

/// A computed but not yet applied update (see [`Rls::prepare`] and [`Rls::commit`]).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct RlsCandidate {
    theta: Vec<f64>,
    p: Vec<f64>,
    p_bound: f64,
    pphi: Vec<f64>,
    eps: f64,
}

impl RlsCandidate {
    pub fn new(n: usize) -> Self {
        RlsCandidate {
            theta: vec![0.0; n],
            p: vec![0.0; n * n],
            p_bound: 0.0,
            pphi: vec![0.0; n],
            eps: 0.0,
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
        let p = match p0 {
            InitialCovariance::Scalar(v) => {
                if !(v.is_finite() && v > 0.0) {
                    return Err(CoreError::Setting(format!(
                        "p0 is {v}, expected a finite value > 0"
                    )));
                }
                let mut p = vec![0.0; n * n];
                for i in 0..n {
                    p[i * n + i] = v;
                }
                p
            }
            InitialCovariance::Matrix(m) => check_spd("p0", m, n)?,
        };
        let trace: f64 = (0..n).map(|i| p[i * n + i]).sum();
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
        let p_bound = max_abs(&p);
        Ok(Rls {
            n,
            forgetting,
            trace_max,
            theta,
            p,
            p_bound,
            n_updates: 0,
            scratch: RlsCandidate::new(n),
        })
    }

    /// Defaults of core-spec.md: forgetting 0.998, p0 = 100, trace_max = trace(P0).
    pub fn with_defaults(n: usize) -> Result<Rls> {
        Rls::new(n, 0.998, InitialCovariance::Scalar(100.0), None, None)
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
    /// Row-major `n x n`.
    pub fn covariance(&self) -> &[f64] {
        &self.p
    }
    pub fn n_updates(&self) -> u64 {
        self.n_updates
    }
    pub fn trace(&self) -> f64 {
        (0..self.n).map(|i| self.p[i * self.n + i]).sum()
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
        let n = self.n;
        let m = match p {
            InitialCovariance::Scalar(v) => {
                if !(v.is_finite() && v > 0.0) {
                    return Err(CoreError::Setting(format!(
                        "p0 is {v}, expected a finite value > 0"
                    )));
                }
                let mut m = vec![0.0; n * n];
                for i in 0..n {
                    m[i * n + i] = v;
                }
                m
            }
            InitialCovariance::Matrix(m) => check_spd("p0", m, n)?,
        };
        self.p_bound = max_abs(&m);
        self.p = m;
        Ok(())
    }

    /// `phi^T theta`.
    pub fn predict(&self, phi: &[f64]) -> Result<f64> {
        check_len("phi", phi.len(), self.n)?;
        check_finite("phi", phi)?;
        Ok(dot(phi, &self.theta))
    }

    /// The a-priori error `y - phi^T theta` (no update).
    pub fn error(&self, phi: &[f64], y: f64) -> Result<f64> {
        let p = self.predict(phi)?;
        check_finite("y", &[y])?;
        Ok(y - p)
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
    pub fn prepare(&self, phi: &[f64], y: f64, cand: &mut RlsCandidate) -> Result<f64> {
        let n = self.n;
        check_len("phi", phi.len(), n)?;
        check_finite("phi", phi)?;
        check_finite("y", &[y])?;
        if cand.theta.len() != n {
            *cand = RlsCandidate::new(n);
        }
        let lam = self.forgetting;
        let eps = y - dot(phi, &self.theta);
        covariance_times(&self.p, phi, &mut cand.pphi);
        let denom = lam + dot(phi, &cand.pphi);
        let inv = 1.0 / denom;
        let mut bad = !(eps.is_finite() && denom.is_finite());
        for i in 0..n {
            let gi = cand.pphi[i] * inv;
            let t = self.theta[i] + gi * eps;
            cand.theta[i] = t;
            bad |= !t.is_finite();
        }
        // P <- (P - g (P phi)^T) / lam, symmetrised. With h = P phi, g h^T = h h^T / denom;
        // computing (h_i h_j) / denom makes the result exactly symmetric (P is), which is
        // the symmetrised update up to rounding.
        // The wind-up guard rescales P so that its trace is at most trace_max. The new trace is
        // known before the O(n^2) pass, trace(P') = (trace(P) - |h|^2 / denom) / lam, so the
        // scale folds into the pass instead of costing a second one.
        let h = &cand.pphi;
        let trace_old: f64 = (0..n).map(|i| self.p[i * n + i]).sum();
        let trace_new = (trace_old - dot(h, h) * inv) / lam;
        let scale = if trace_new > self.trace_max {
            self.trace_max / trace_new
        } else {
            1.0
        };
        // Finiteness of the new P without testing every entry: the committed P is finite with
        // |P_ij| <= p_bound, so with h, 1/denom and s = scale/lam finite every new entry obeys
        // |P'_ij| <= (p_bound + max|h|^2 |1/denom|) s (times 1 + a few ulps of rounding). While
        // that bound is far below f64::MAX no entry can overflow, and without overflow finite
        // operands give finite results (no inf - inf, no 0 * inf). When the bound is not small
        // enough (it grows by 1/lam per update without the trace guard) the entries are tested
        // one by one and the bound is reset to the exact max |P'_ij|.
        let s = scale / lam;
        let h_max = h.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let h_finite = h.iter().all(|v| v.is_finite());
        let bound = (self.p_bound + h_max * h_max * inv.abs()) * s * (1.0 + 1e-12);
        let fast = h_finite && s.is_finite() && inv.is_finite() && bound < f64::MAX / 16.0;
        let (trace, nonfinite, p_max) = covariance_downdate(&self.p, h, inv, s, !fast, &mut cand.p);
        cand.p_bound = if fast { bound } else { p_max };
        bad |= nonfinite != 0 || !trace.is_finite() || !trace_new.is_finite();
        if bad || denom <= 0.0 {
            return Err(CoreError::NonFinite(format!(
                "RLS update with this phi and y = {y} would make theta or P non-finite \
                 (phi^T P phi + forgetting = {denom}); state left unchanged"
            )));
        }
        cand.eps = eps;
        Ok(eps)
    }

    /// Apply a candidate computed by [`Rls::prepare`] on this state.
    pub fn commit(&mut self, cand: &mut RlsCandidate) {
        std::mem::swap(&mut self.theta, &mut cand.theta);
        std::mem::swap(&mut self.p, &mut cand.p);
        self.p_bound = cand.p_bound;
        self.n_updates += 1;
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

const EXP_MASK: u64 = 0x7ff0_0000_0000_0000;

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
}

// The two O(n^2) passes of the update. They are plain loops over contiguous rows that the
// compiler vectorises; on x86-64 the same code is also compiled for AVX2 and picked at run time
// (the wheel targets baseline x86-64, whose SSE2 vectors are half as wide). No fused multiply-add
// is used, so both variants round identically.

/// `out = P phi` for a symmetric row-major `P` (sum of rows `phi_j P[j, :]`).
#[inline(always)]
fn covariance_times_body(p: &[f64], phi: &[f64], out: &mut [f64]) {
    let n = phi.len();
    out.fill(0.0);
    for (j, &pj) in phi.iter().enumerate() {
        let row = &p[j * n..(j + 1) * n];
        for (acc, v) in out.iter_mut().zip(row) {
            *acc += pj * v;
        }
    }
}

/// `dst = (P - h h^T * inv) * inv_lam`; returns the trace of `dst` and, when `CHECK`, a
/// nonzero flag if any entry is inf or NaN and the largest |entry| (else 0 and 0).
/// `h h^T` keeps `dst` exactly symmetric when `P` is.
#[inline(always)]
fn covariance_downdate_body<const CHECK: bool>(
    p: &[f64],
    h: &[f64],
    inv: f64,
    inv_lam: f64,
    dst: &mut [f64],
) -> (f64, u64, f64) {
    let n = h.len();
    let mut trace = 0.0;
    let mut nonfinite = 0u64;
    let mut p_max = 0.0_f64;
    for i in 0..n {
        let hi = h[i];
        let src = &p[i * n..(i + 1) * n];
        let row = &mut dst[i * n..(i + 1) * n];
        for ((d, &pv), &hj) in row.iter_mut().zip(src).zip(h.iter()) {
            let v = (pv - (hi * hj) * inv) * inv_lam;
            *d = v;
            if CHECK {
                // exponent bits all ones <=> inf or NaN (integer OR vectorises)
                nonfinite |= u64::from(v.to_bits() & EXP_MASK == EXP_MASK);
                p_max = p_max.max(v.abs());
            }
        }
        trace += row[i];
    }
    (trace, nonfinite, p_max)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn covariance_times_avx2(p: &[f64], phi: &[f64], out: &mut [f64]) {
    covariance_times_body(p, phi, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn covariance_downdate_avx2(
    p: &[f64],
    h: &[f64],
    inv: f64,
    inv_lam: f64,
    check: bool,
    dst: &mut [f64],
) -> (f64, u64, f64) {
    if check {
        covariance_downdate_body::<true>(p, h, inv, inv_lam, dst)
    } else {
        covariance_downdate_body::<false>(p, h, inv, inv_lam, dst)
    }
}

fn covariance_times(p: &[f64], phi: &[f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the only precondition of calling a `#[target_feature(enable = "avx2")]`
        // function is that the running CPU supports AVX2, which the line above just checked.
        // The function body is safe code (slice indexing is bounds-checked).
        return unsafe { covariance_times_avx2(p, phi, out) };
    }
    covariance_times_body(p, phi, out)
}

fn covariance_downdate(
    p: &[f64],
    h: &[f64],
    inv: f64,
    inv_lam: f64,
    check: bool,
    dst: &mut [f64],
) -> (f64, u64, f64) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: as in `covariance_times`: AVX2 support was checked on the line above, and
        // that is the only precondition of the call; the body is safe code.
        return unsafe { covariance_downdate_avx2(p, h, inv, inv_lam, check, dst) };
    }
    if check {
        covariance_downdate_body::<true>(p, h, inv, inv_lam, dst)
    } else {
        covariance_downdate_body::<false>(p, h, inv, inv_lam, dst)
    }
}

/// Largest |entry| of a finite matrix.
fn max_abs(m: &[f64]) -> f64 {
    m.iter().fold(0.0_f64, |acc, v| acc.max(v.abs()))
}

#[cfg(test)]
mod overflow_tests {
    use super::*;

    #[test]
    fn overflow_of_p_is_caught_on_the_fast_and_the_slow_path() {
        // No trace bound, forgetting 0.5, phi = 0: P doubles on every update. The entry-free
        // finiteness proof (p_bound) covers the first ~1020 updates; near f64::MAX the entries
        // are tested one by one, and the update that would overflow is refused.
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
