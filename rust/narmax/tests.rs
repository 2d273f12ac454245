use super::predictor::*;
use super::*;
use crate::error::{CoreError, Result};

/// The polynomial basis of one output and one input, level target.
fn siso_polynomial(ny: usize, nu: usize, degree: usize) -> PolynomialSpec {
    PolynomialSpec {
        ny,
        nu,
        degree,
        n_outputs: 1,
        n_inputs: 1,
        target: Target::Level,
    }
}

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
    setting(
        Structure::paper(
            0,
            PaperSpec {
                ny: 1_000_000_000,
                ..PaperSpec::default()
            },
        ),
        "MAX_LAG",
    );
    setting(
        Structure::paper(
            0,
            PaperSpec {
                ny: 60,
                nu: 60,
                ..PaperSpec::default()
            },
        ),
        "MAX_PARAMS",
    );
    setting(
        Structure::increment(
            0,
            IncrementSpec {
                nu: usize::MAX,
                nonlinear: true,
                ..IncrementSpec::default()
            },
        ),
        "MAX_LAG",
    );
    setting(
        Structure::paper(
            0,
            PaperSpec {
                n_inputs: usize::MAX,
                ..PaperSpec::default()
            },
        ),
        "MAX_CHANNELS",
    );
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
    let s = Structure::polynomial(0, siso_polynomial(2, 1, 2)).unwrap();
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
    let s = Structure::polynomial(0, siso_polynomial(3, 2, 3)).unwrap();
    assert_eq!(s.n_params(), 56); // C(5 + 3, 3)
    assert!(matches!(
        Structure::polynomial(0, siso_polynomial(30, 30, 3)),
        Err(CoreError::Setting(_))
    ));
    assert!(Structure::polynomial(0, siso_polynomial(2, 2, 0)).is_err());
    assert!(Structure::polynomial(0, siso_polynomial(2, 2, 17)).is_err());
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
    let s = Structure::paper(1, PaperSpec::default()).unwrap();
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
    let s = Structure::increment(0, IncrementSpec::default()).unwrap();
    assert_eq!(
        s.term_names(),
        [
            "dy1[k-1]", "dy1[k-2]", "dy2[k-1]", "dy2[k-2]", "u1[k-1]", "u1[k-2]", "u2[k-1]",
            "u2[k-2]"
        ]
    );
    assert_eq!(s.max_lag(), 3);
    let s = Structure::increment(
        1,
        IncrementSpec {
            ny: 1,
            nu: 1,
            ne: 1,
            nonlinear: true,
            n_outputs: 3,
            ..IncrementSpec::default()
        },
    )
    .unwrap();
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
    s.regressor(History::new(&y, &u, &e, 3), &mut phi).unwrap();
    let want = [1.0, 5.0, 16.0, 2.0, 0.6 * 0.3, 0.03, 1.0];
    for (a, b) in phi.iter().zip(want) {
        assert!(close(*a, b, 1e-15), "{phi:?} vs {want:?}");
    }
    assert!(s
        .regressor(History::new(&y[..4], &u[..4], &e[..4], 2), &mut phi)
        .is_err());
    let mut yb = y;
    yb[0] = f64::NAN;
    assert!(matches!(
        s.regressor(History::new(&yb, &u, &e, 3), &mut phi),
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
    let s1 = Structure::paper(1, PaperSpec::default()).unwrap();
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
    let yhat = sys
        .predict(&th, History::new(&y, &u, &e, rows), &uf, np)
        .unwrap();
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
            s.regressor(History::new(&yh, ushift, &eh, n), &mut phi)
                .unwrap();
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
        .predict_moves(&th, History::new(&y, &u, &e, rows), &du, np, &blocks)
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
            .predict_moves(&th, History::new(&y, &u, &e, rows), &dp, np, &blocks)
            .unwrap();
        let (ym, _) = sys
            .predict_moves(&th, History::new(&y, &u, &e, rows), &dm, np, &blocks)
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
fn linear_path_matches_the_general_recursion() {
    // systems of linear terms only run the linear path (time-major windows, the Jacobian from
    // one step response per input): the same predictions and Jacobian as the general
    // recursion over every move, to round-off, for two and three inputs, increment and level
    // targets, error terms
    let inc = |o, n_inputs| {
        Structure::increment(
            o,
            IncrementSpec {
                ny: 8,
                nu: 6,
                ne: 1,
                n_inputs,
                ..IncrementSpec::default()
            },
        )
        .unwrap()
    };
    let level = Structure::from_names(
        &["y1[k-1]", "y2[k-3]", "u1[k-2]", "u3[k-1]", "e2[k-1]"],
        1,
        2,
        3,
        Target::Level,
    )
    .unwrap();
    for (sys, ni) in [
        (System::new(vec![inc(0, 2), inc(1, 2)]).unwrap(), 2),
        (System::new(vec![inc(0, 3), level]).unwrap(), 3),
    ] {
        assert!(sys.is_linear());
        let th = thetas(&sys);
        let rows = sys.max_lag();
        let hist = |w: usize, a: f64| -> Vec<f64> {
            (0..rows * w)
                .map(|i| a * ((i * 5 % 7) as f64 - 3.0))
                .collect()
        };
        let (y, u, e) = (hist(2, 0.03), hist(ni, 0.1), hist(2, 0.001));
        for blocks in [&[1][..], &[1, 1, 1], &[2, 3, 5], &[1, 1, 1, 1, 1]] {
            let mut p = Predictor::new(&sys, rows, 15, Some(blocks)).unwrap();
            p.load_history(&y, &u, &e);
            let du: Vec<f64> = (0..ni * blocks.len())
                .map(|i| 0.05 * (i as f64) - 0.1)
                .collect();
            p.set_moves(&du);
            p.run(&sys, &th, true);
            let (yhat, jac) = (p.predictions().to_vec(), p.jacobian().to_vec());
            p.dy.fill(f64::NAN);
            p.run_n::<0, _>(&sys, &th, true);
            let same = |a: &[f64], b: &[f64]| {
                a.len() == b.len() && a.iter().zip(b).all(|(x, y)| close(*x, *y, 1e-13))
            };
            assert!(same(&yhat, p.predictions()), "blocks {blocks:?}");
            assert!(same(&jac, p.jacobian()), "blocks {blocks:?}");
            assert!(jac.iter().any(|v| v.abs() > 1e-3));
            // without derivatives too, the linear path agrees with the general one
            p.run(&sys, &th, false);
            let fast = p.predictions().to_vec();
            p.dy.fill(f64::NAN);
            p.run_n::<0, _>(&sys, &th, false);
            assert!(same(&fast, p.predictions()), "blocks {blocks:?}");
        }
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
    let spec = IncrementSpec::default();
    let a = Structure::increment(0, spec).unwrap();
    let b = Structure::increment(1, spec).unwrap();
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
