use super::*;
use nalgebra::{DMatrix, DVector};

use crate::narmax::{History, Structure, Target};
use crate::test_support::Lcg;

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
        s.regressor(History::new(&y[..t], &u[..t], &e[..t], t), &mut phi)
            .unwrap();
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
    assert!(Rls::from_state(0.99, 9.0, vec![0.0; 3], u.to_vec(), vec![1.0, 0.0, 1.0], 0).is_err());
}

#[test]
fn weighted_updates_equal_weighted_ridge_least_squares() {
    // With forgetting 1 and no trace bound, RLS from theta0 = 0, P0 = p0 I over samples of
    // weights w_k is weighted ridge least squares in closed form:
    // theta = (Phi^T W Phi + I / p0)^-1 Phi^T W y.
    let (n, m, p0) = (4, 60, 50.0);
    let mut rng = Lcg(11);
    let mut rls = Rls::new(
        n,
        1.0,
        InitialCovariance::Scalar(p0),
        Some(f64::INFINITY),
        None,
    )
    .unwrap();
    let mut info = DMatrix::<f64>::identity(n, n) / p0;
    let mut rhs = DVector::<f64>::zeros(n);
    for k in 0..m {
        let phi: Vec<f64> = (0..n).map(|_| rng.next()).collect();
        let y = phi
            .iter()
            .enumerate()
            .map(|(j, v)| (j as f64 - 1.5) * v)
            .sum::<f64>()
            + 0.3 * rng.next();
        // weights across four decades, and exactly 1 on every third sample
        let w = if k % 3 == 0 {
            1.0
        } else {
            10f64.powf(-2.0 * (0.5 + 0.5 * rng.next()))
        };
        rls.update_weighted(&phi, y, w).unwrap();
        let x = DVector::from_column_slice(&phi);
        info += w * &x * x.transpose();
        rhs += w * y * &x;
    }
    let exact = info.clone().lu().solve(&rhs).unwrap();
    for j in 0..n {
        assert!((rls.theta()[j] - exact[j]).abs() < 1e-10, "theta[{j}]");
    }
    let p_exact = info.try_inverse().unwrap();
    let p = rls.covariance();
    for i in 0..n {
        for j in 0..n {
            assert!(
                (p[i * n + j] - p_exact[(i, j)]).abs() < 1e-10 * p0,
                "P[{i}, {j}]"
            );
        }
    }
}

#[test]
fn unit_weight_is_the_textbook_update_and_bad_weights_change_nothing() {
    // weight 1 from P0 = p0 I: the textbook update g = P phi / (lam + phi^T P phi),
    // P <- (P - g phi^T P) / lam
    let (lam, p0) = (0.97, 10.0);
    let mut b = Rls::new(
        3,
        lam,
        InitialCovariance::Scalar(p0),
        Some(f64::INFINITY),
        None,
    )
    .unwrap();
    let (phi, y) = ([0.3, -1.2, 0.7], 0.4);
    b.update_weighted(&phi, y, 1.0).unwrap();
    let r = p0 * phi.iter().map(|v| v * v).sum::<f64>();
    for i in 0..3 {
        assert!((b.theta()[i] - p0 * phi[i] * y / (lam + r)).abs() < 1e-14);
        for j in 0..3 {
            let want =
                (if i == j { p0 } else { 0.0 } - p0 * p0 * phi[i] * phi[j] / (lam + r)) / lam;
            assert!(
                (b.covariance()[i * 3 + j] - want).abs() < 1e-12,
                "P[{i}, {j}]"
            );
        }
    }
    let a = b.clone();
    for w in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-320] {
        let before = b.clone();
        match b.update_weighted(&[1.0, 2.0, 3.0], 1.0, w) {
            Err(CoreError::Setting(m)) if w.is_finite() => assert!(m.contains("weight"), "{m}"),
            Err(CoreError::NonFinite(m)) if !w.is_finite() => assert!(m.contains("weight"), "{m}"),
            other => panic!("weight {w}: {other:?}"),
        }
        assert_eq!(b, before, "weight {w}");
    }
    // a smaller weight moves the estimate less along the same regressor
    let (mut lo, mut hi) = (a.clone(), a.clone());
    let theta0 = a.theta().to_vec();
    lo.update_weighted(&[1.0, 0.0, 0.0], 5.0, 0.1).unwrap();
    hi.update_weighted(&[1.0, 0.0, 0.0], 5.0, 0.9).unwrap();
    assert!((lo.theta()[0] - theta0[0]).abs() < (hi.theta()[0] - theta0[0]).abs());
}
