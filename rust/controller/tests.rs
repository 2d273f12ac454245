use super::*;
use crate::nampc::Status;
use crate::narmax::IncrementSpec;

fn default_controller(decimation: usize) -> Controller {
    let spec = IncrementSpec::default();
    let s0 = Structure::increment(0, spec).unwrap();
    let s1 = Structure::increment(1, spec).unwrap();
    let th0 = vec![0.5, -0.1, 0.02, 0.0, 0.3, 0.1, 0.05, 0.0];
    let th1 = vec![0.4, -0.1, 0.01, 0.0, 0.05, 0.0, 0.4, 0.1];
    let mut nampc = NampcSettings::defaults(2, 2);
    nampc.u_min = vec![-1.0, -1.0];
    nampc.u_max = vec![1.0, 1.0];
    let settings = ControllerSettings {
        nampc,
        decimation,
        forgetting: 0.998,
        p0: vec![InitialCovariance::Scalar(1.0); 2],
        trace_max: vec![None; 2],
        adapt: true,
    };
    Controller::new(vec![s0, s1], &[th0, th1], settings).unwrap()
}

/// The plant is the model itself (a linear increment ARX), so the loop should track.
fn plant_step(y: &mut [f64; 2], dy: &mut [[f64; 2]; 2], u: &[[f64; 2]; 2]) {
    // u[0] = u(k-1), u[1] = u(k-2); dy[0] = dy(k-1), dy[1] = dy(k-2)
    let d0 = 0.5 * dy[0][0] - 0.1 * dy[1][0]
        + 0.02 * dy[0][1]
        + 0.3 * u[0][0]
        + 0.1 * u[1][0]
        + 0.05 * u[0][1];
    let d1 = 0.4 * dy[0][1] - 0.1 * dy[1][1]
        + 0.01 * dy[0][0]
        + 0.05 * u[0][0]
        + 0.4 * u[0][1]
        + 0.1 * u[1][1];
    dy[1] = dy[0];
    dy[0] = [d0, d1];
    y[0] += d0;
    y[1] += d1;
}

#[test]
fn tracks_a_step_on_its_own_model_and_decimates() {
    let m = 5;
    let mut c = default_controller(m);
    let np = 30;
    let target = [0.3, -0.2];
    let reference: Vec<f64> = (0..np).flat_map(|_| target).collect();
    let mut y = [0.0; 2];
    let mut dy = [[0.0; 2]; 2];
    let mut u = [[0.0; 2]; 2];
    for k in 0..400 * m {
        let held = c.tick(&y, &reference).unwrap().to_vec();
        assert!(held.iter().all(|v| v.abs() <= 1.0 + 1e-12));
        if k % m == 0 {
            // one model step per control period
            u[1] = u[0];
            u[0] = [held[0], held[1]];
            plant_step(&mut y, &mut dy, &u);
        } else {
            assert_eq!(held, c.last_solution().unwrap().u);
        }
    }
    assert_eq!(c.counter(), 400 * m as u64);
    assert!((y[0] - target[0]).abs() < 0.02, "{y:?}");
    assert!((y[1] - target[1]).abs() < 0.02, "{y:?}");
    assert!(c.rls()[0].n_updates() == 400);
    assert_ne!(c.last_solution().unwrap().status, Status::Fallback);
}

#[test]
fn rejected_tick_changes_nothing() {
    let mut c = default_controller(1);
    let r = vec![0.1; 60];
    c.tick(&[0.01, 0.02], &r).unwrap();
    let th: Vec<Vec<f64>> = c.rls().iter().map(|r| r.theta().to_vec()).collect();
    let p: Vec<Vec<f64>> = c.rls().iter().map(|r| r.covariance().to_vec()).collect();
    let counter = c.counter();
    let held = c.held_input().to_vec();
    assert!(matches!(
        c.tick(&[f64::NAN, 0.0], &r),
        Err(CoreError::NonFinite(_))
    ));
    assert!(matches!(c.tick(&[0.0], &r), Err(CoreError::Shape(_))));
    assert!(matches!(
        c.tick(&[0.0, 0.0], &r[..58]),
        Err(CoreError::Shape(_))
    ));
    assert_eq!(c.counter(), counter);
    assert_eq!(c.held_input(), &held[..]);
    for i in 0..2 {
        assert_eq!(c.rls()[i].theta(), &th[i][..]);
        assert_eq!(c.rls()[i].covariance(), &p[i][..]);
    }
    // the next valid tick matches a fresh controller fed the same data
    let mut d = default_controller(1);
    d.tick(&[0.01, 0.02], &r).unwrap();
    let a = c.tick(&[0.02, 0.01], &r).unwrap().to_vec();
    let b = d.tick(&[0.02, 0.01], &r).unwrap().to_vec();
    assert_eq!(a, b);

    // non-physical measurements are outliers: not fed to RLS, the loop goes on
    let mut c = default_controller(1);
    c.tick(&[1e300, -1e300], &r).unwrap();
    assert_eq!(c.last_solution().unwrap().status, Status::Outlier);
    assert_eq!(c.rejected(), &[true, true]);
    assert_eq!(c.rls()[0].n_updates(), 0);
    // absurd estimates: every tick gives a finite input or is refused atomically
    let mut c = default_controller(1);
    c.set_thetas(&[vec![1e300; 8], vec![1e300; 8]], None)
        .unwrap();
    for k in 0..20 {
        let before = c.clone();
        let v = 10f64.powi(k % 6);
        match c.tick(&[v, -v], &r) {
            Ok(held) => assert!(held.iter().all(|h| h.is_finite())),
            Err(e) => {
                assert!(matches!(e, CoreError::NonFinite(_)), "{e}");
                assert_eq!(c.counter(), before.counter());
                assert_eq!(c.held_input(), before.held_input());
                assert_eq!(c.rejected(), before.rejected());
                for i in 0..2 {
                    assert_eq!(c.rls()[i], before.rls()[i]);
                }
                break;
            }
        }
    }
}

#[test]
fn prediction_errors_are_the_next_model_steps_and_change_nothing() {
    let m = 3;
    let r = vec![0.1; 60];
    for adapt in [true, false] {
        let mut c = default_controller(m);
        c.set_adapt(adapt);
        let mut twin = c.clone();
        for k in 0..40 {
            let y = [0.01 * k as f64, -0.003 * (k * k) as f64 / 7.0];
            let pred = c.prediction_errors(&y).unwrap().to_vec();
            assert!(pred.iter().all(|v| v.is_finite()));
            // no state change: the tick matches a twin that never asked
            let a = c.tick(&y, &r).unwrap().to_vec();
            let b = twin.tick(&y, &r).unwrap().to_vec();
            assert_eq!(a, b);
            for i in 0..2 {
                assert_eq!(c.rls()[i].theta(), twin.rls()[i].theta());
                assert_eq!(c.rls()[i].covariance(), twin.rls()[i].covariance());
            }
            assert_eq!(c.counter(), twin.counter());
            if k % m == 0 {
                // the model step used exactly these errors
                assert_eq!(c.eps, pred);
            }
        }
    }
    let mut c = default_controller(1);
    assert!(matches!(
        c.prediction_errors(&[f64::NAN, 0.0]),
        Err(CoreError::NonFinite(_))
    ));
    assert!(matches!(
        c.prediction_errors(&[0.0]),
        Err(CoreError::Shape(_))
    ));
}

#[test]
fn an_absurd_measurement_is_rejected_and_the_loop_recovers() {
    let m = 1;
    let np = 30;
    let target = [0.3, -0.2];
    let reference: Vec<f64> = (0..np).flat_map(|_| target).collect();
    let run = |glitch: Option<(usize, (usize, f64))>| {
        let mut c = default_controller(m);
        let (mut y, mut dy, mut u) = ([0.0; 2], [[0.0; 2]; 2], [[0.0; 2]; 2]);
        let mut statuses = Vec::new();
        for k in 0..300 {
            let mut meas = y;
            if let Some((at, (ch, v))) = glitch {
                if k == at {
                    meas[ch] = v;
                }
            }
            let held = c.tick(&meas, &reference).unwrap().to_vec();
            assert!(held.iter().all(|v| v.is_finite() && v.abs() <= 1.0 + 1e-12));
            statuses.push(c.last_solution().unwrap().status);
            u[1] = u[0];
            u[0] = [held[0], held[1]];
            plant_step(&mut y, &mut dy, &u);
        }
        (c, y, statuses)
    };
    let (clean, y_clean, _) = run(None);
    assert_eq!(clean.n_outliers(), 0);
    for glitch in [(0, 1e200), (1, -1e7), (0, 50.0)] {
        let (c, y, statuses) = run(Some((100, glitch)));
        assert_eq!(statuses[100], Status::Outlier, "{glitch:?}");
        assert_eq!(c.n_outliers(), 1, "{glitch:?}");
        assert!(statuses[101..].iter().all(|s| *s != Status::Outlier));
        // recovered without reset: tracks as well as the clean run
        for i in 0..2 {
            assert!((y[i] - target[i]).abs() < 0.02, "{glitch:?}: {y:?}");
            assert!((y[i] - y_clean[i]).abs() < 0.02);
        }
        assert!(c.rls()[0].theta().iter().all(|v| v.abs() < 10.0));
    }
}

#[test]
fn a_lasting_jump_is_accepted_after_a_run_of_rejections() {
    let mut c = default_controller(1);
    let r = vec![0.0; 60];
    for _ in 0..30 {
        c.tick(&[0.0, 0.0], &r).unwrap();
    }
    let mut rejected = 0;
    for _ in 0..30 {
        c.tick(&[5.0, 0.0], &r).unwrap();
        rejected += usize::from(c.rejected()[0]);
    }
    assert_eq!(rejected as u32, OUTLIER_RUN);
}

#[test]
fn reset_validates_and_keeps_estimates() {
    let mut c = default_controller(2);
    let r = vec![0.1; 60];
    for _ in 0..6 {
        c.tick(&[0.01, 0.02], &r).unwrap();
    }
    let th = c.rls()[0].theta().to_vec();
    assert!(c.reset(&[0.0, 0.0], Some(&[2.0, 0.0])).is_err());
    assert!(c.reset(&[0.0], None).is_err());
    c.reset(&[0.1, 0.2], Some(&[0.5, -0.5])).unwrap();
    assert_eq!(c.counter(), 0);
    assert_eq!(c.held_input(), &[0.5, -0.5]);
    assert_eq!(c.rls()[0].theta(), &th[..]);
    assert!(c.last_solution().is_none());
}
