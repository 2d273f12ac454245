//! Criterion benches of the per-tick kernels on the study's models (`cargo bench --bench core`),
//! from the fixture `benches/study_models.json` (`benches/make_fixture.py`): the RLS update
//! (n = 28) of the core's flat buffers and the same update on nalgebra types
//! (`benches/common/rls_nalgebra.rs`) in one group, the prediction + Jacobian (horizon 30, 3 moves), the control tick at horizon 30
//! with 3 and 5 moves, the same with the input-nonlinear models, the decimation-1 tick at
//! horizon 300 with 3 blocked moves, and the plain-Rust floor (`benches/common/floor.rs`) in
//! the same group as the ticks; and in the group `product_tick` the control tick of the
//! product's NAMPC (the model `make_controller("nampc")` runs on: 20 ms period, averaged
//! samples; the tuned preset: horizon 24 from step 6, 4 moves) replaying what its kernel got
//! in the product's closed loop, with the dead zone's RLS switches of that loop and with the
//! RLS on at every step. `cargo bench --bench floor` prints the tick and floor medians of one
//! interleaved run of the study cases.

mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};

use _core::{InitialCovariance, Predictor, Rls};
use common::rls_nalgebra::NalgebraRls;
use common::{Fixture, FloorReplay, Replay};
use nalgebra::DVector;

/// Regression rows of the study's models along the recorded closed loop of `case`.
fn study_regressors(fx: &Fixture, case: &str) -> Vec<(Vec<f64>, Vec<f64>, usize)> {
    let replay = Replay::new(fx.case(case));
    let u: Vec<f64> = replay.inputs().into_iter().flatten().collect();
    let y: Vec<f64> = replay.case.y.iter().flatten().copied().collect();
    let n = replay.case.y.len();
    let e = vec![0.0; y.len()];
    let sys = replay.case.model.system();
    sys.regressor_matrices(&y, &u, &e, n)
        .unwrap()
        .into_iter()
        .map(|(phi, t)| (phi, t, sys.structures()[0].n_params()))
        .collect()
}

fn rls_update(c: &mut Criterion) {
    let fx = Fixture::load();
    let (p0, lam, _) = fx.floor_params();
    let rows = study_regressors(&fx, "np30_nc3");
    let (phi, target, n) = &rows[0];
    let theta = fx.model("study").thetas[0].clone();
    let m = target.len();
    let fresh = Rls::new(
        *n,
        lam,
        InitialCovariance::Scalar(p0),
        None,
        Some(theta.clone()),
    )
    .unwrap();
    let fresh_na = NalgebraRls::new(&theta, lam, p0);
    let phis: Vec<DVector<f64>> = (0..m)
        .map(|k| DVector::from_column_slice(&phi[k * n..(k + 1) * n]))
        .collect();
    // the same update: the two forms agree along the whole record before either is timed
    let (mut a, mut b) = (fresh.clone(), fresh_na.clone());
    for k in 0..m {
        a.update(&phi[k * n..(k + 1) * n], target[k]).unwrap();
        b.update(&phis[k], target[k]).unwrap();
    }
    let scale = a.theta().iter().fold(1.0f64, |s, v| s.max(v.abs()));
    for (x, y) in a.theta().iter().zip(b.theta()) {
        assert!(
            (x - y).abs() <= 1e-9 * scale,
            "nalgebra form differs: {x} vs {y}"
        );
    }
    // both restart at the end of the record (outside the timed part)
    let mut g = c.benchmark_group("study_rls_update_n28");
    let (mut rls, mut k) = (fresh.clone(), 0);
    g.bench_function("flat_buffers", |bch| {
        bch.iter_custom(|iters| {
            let mut t = Duration::ZERO;
            for _ in 0..iters {
                if k == m {
                    (rls, k) = (fresh.clone(), 0);
                }
                let t0 = Instant::now();
                black_box(
                    rls.update(black_box(&phi[k * n..(k + 1) * n]), target[k])
                        .unwrap(),
                );
                t += t0.elapsed();
                k += 1;
            }
            t
        })
    });
    let (mut rls, mut k) = (fresh_na.clone(), 0);
    g.bench_function("nalgebra", |bch| {
        bch.iter_custom(|iters| {
            let mut t = Duration::ZERO;
            for _ in 0..iters {
                if k == m {
                    (rls, k) = (fresh_na.clone(), 0);
                }
                let t0 = Instant::now();
                black_box(rls.update(black_box(&phis[k]), target[k]).unwrap());
                t += t0.elapsed();
                k += 1;
            }
            t
        })
    });
    g.finish();
}

fn predict_jacobian(c: &mut Criterion) {
    let fx = Fixture::load();
    let replay = Replay::new(fx.case("np30_nc3"));
    let u = replay.inputs();
    let sys = replay.case.model.system();
    let th = &replay.case.model.thetas;
    let rows = sys.max_lag();
    // the history at control tick k (mid-move): y, e end at k, u at k-1
    let k = 200;
    let y: Vec<f64> = replay.case.y[k + 1 - rows..=k]
        .iter()
        .flatten()
        .copied()
        .collect();
    let uh: Vec<f64> = u[k - rows..k].iter().flatten().copied().collect();
    let e = vec![0.0; y.len()];
    let mut p = Predictor::new(&sys, rows, 30, Some(&[1, 1, 1])).unwrap();
    p.load_history(&y, &uh, &e);
    let du = [0.01, 0.0, -0.01, 0.02, 0.0, 0.0];
    c.bench_function("study_predict_jacobian_np30_nc3", |b| {
        b.iter(|| {
            p.set_moves(black_box(&du));
            p.run(&sys, th, true);
            black_box(p.jacobian()[7])
        })
    });
}

fn ticks(c: &mut Criterion) {
    let fx = Fixture::load();
    let (p0, lam, r_u) = fx.floor_params();
    let mut g = c.benchmark_group("study_tick");
    let mut floor = FloorReplay::new(&fx.case("np30_nc3"), p0, lam, r_u);
    g.bench_function("floor_np30_nc3", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| floor.tick_timed()).sum())
    });
    for name in [
        "np30_nc3",
        "np30_nc5",
        "nonlinear_np30_nc3",
        "dec1_np300_nc3_blocked",
    ] {
        let mut r = Replay::new(fx.case(name));
        g.bench_function(format!("control_tick_{name}"), |b| {
            b.iter_custom(|iters| (0..iters).map(|_| r.tick_timed()).sum())
        });
    }
    g.finish();
}

/// The product's control tick: `product_tick/control_tick_product_np24_nc4` replays the record
/// as the product ran it (the dead zone's RLS switch of each model step; in the nominal loop
/// recorded it never opens), `..._rls_on` the same samples with the RLS update on every step
/// (what a model step costs once the dead zone opens, as after a payload change).
fn product_tick(c: &mut Criterion) {
    let fx = Fixture::load();
    let name = "product_np24_nc4";
    let mut r = Replay::new(fx.product_case(name));
    // the replay is the product's loop: the kernel returns the torques the product's did
    let want = r.case.u.clone().unwrap();
    for (k, (got, want)) in r.inputs().iter().zip(&want).enumerate() {
        for i in 0..2 {
            assert!(
                (got[i] - want[i]).abs() <= 1e-6,
                "model step {k}: torque {i} {} N m, the product's {} N m",
                got[i],
                want[i]
            );
        }
    }
    let mut rls_on = fx.product_case(name);
    rls_on.adapt = None;
    let mut rls_on = Replay::new(rls_on);
    let mut g = c.benchmark_group("product_tick");
    g.bench_function(format!("control_tick_{name}"), |b| {
        b.iter_custom(|iters| (0..iters).map(|_| r.tick_timed()).sum())
    });
    g.bench_function(format!("control_tick_{name}_rls_on"), |b| {
        b.iter_custom(|iters| (0..iters).map(|_| rls_on.tick_timed()).sum())
    });
    g.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
}

criterion_group! {
    name = benches;
    config = config();
    targets = rls_update, predict_jacobian, ticks, product_tick
}
criterion_main!(benches);
