//! Criterion benches of the per-tick kernels (`cargo bench`). Targets (2-core machine):
//! RLS update n = 28 <= 0.5 us; controller tick at defaults <= 10 us; decimation 1 with
//! Np = 300, Nc = 3 blocked moves <= 100 us.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};

use _core::{
    Controller, ControllerSettings, InitialCovariance, NampcSettings, Rls, Structure, System,
};

fn rls_update(c: &mut Criterion) {
    let n = 28;
    let mut rls = Rls::new(n, 0.998, InitialCovariance::Scalar(100.0), None, None).unwrap();
    let phis: Vec<Vec<f64>> = (0..64)
        .map(|k| {
            (0..n)
                .map(|i| ((k * 31 + i * 17) % 23) as f64 / 23.0 - 0.5)
                .collect()
        })
        .collect();
    let mut k = 0;
    c.bench_function("rls_update_n28", |b| {
        b.iter(|| {
            k = (k + 1) % phis.len();
            black_box(rls.update(black_box(&phis[k]), 0.1).unwrap())
        })
    });
}

fn structures() -> Vec<Structure> {
    (0..2)
        .map(|o| Structure::increment(o, 2, 2, 0, false, true, 2, 2).unwrap())
        .collect()
}

fn thetas() -> Vec<Vec<f64>> {
    vec![
        vec![0.5, -0.1, 0.02, 0.0, 0.3, 0.1, 0.05, 0.0],
        vec![0.4, -0.1, 0.01, 0.0, 0.05, 0.0, 0.4, 0.1],
    ]
}

fn predict_jacobian(c: &mut Criterion) {
    let sys = System::new(structures()).unwrap();
    let th = thetas();
    let y = [0.0, 0.0, 0.01, 0.0, 0.02, 0.01];
    let u = [0.0, 0.0, 0.1, 0.05, 0.1, 0.05];
    let e = [0.0; 6];
    let mut p = _core::Predictor::new(&sys, 3, 30, Some(&[1, 1, 1])).unwrap();
    p.load_history(&y, &u, &e);
    let du = [0.01, 0.0, -0.01, 0.02, 0.0, 0.0];
    c.bench_function("narmax_predict_jacobian_np30_nc3", |b| {
        b.iter(|| {
            p.set_moves(black_box(&du));
            p.run(&sys, &th, true);
            black_box(p.jacobian()[7])
        })
    });
}

fn controller(decimation: usize, horizon: usize, blocks: Vec<usize>) -> Controller {
    let mut nampc = NampcSettings::defaults(2, 2);
    nampc.horizon = horizon;
    nampc.blocks = blocks;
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
    Controller::new(structures(), &thetas(), settings).unwrap()
}

/// A slowly varying measurement so the RLS keeps working.
fn measurement(k: usize) -> [f64; 2] {
    let t = k as f64 * 1e-3;
    [0.1 * (3.0 * t).sin(), 0.05 * (2.0 * t).cos()]
}

fn controller_ticks(c: &mut Criterion) {
    let reference: Vec<f64> = (0..30).flat_map(|_| [0.2, -0.1]).collect();
    // decimation 10: a control tick (RLS + NAMPC solve) ...
    let mut ctl = controller(1, 30, vec![1, 1, 1]);
    let mut k = 0;
    c.bench_function("controller_control_tick_np30_nc3", |b| {
        b.iter(|| {
            k += 1;
            black_box(ctl.tick(&measurement(k), &reference).unwrap()[0])
        })
    });
    // ... and the amortised 1 ms tick (one control tick in ten)
    let mut ctl = controller(10, 30, vec![1, 1, 1]);
    let mut k = 0;
    c.bench_function("controller_tick_amortised_dec10_np30_nc3", |b| {
        b.iter(|| {
            for _ in 0..10 {
                k += 1;
                black_box(ctl.tick(&measurement(k), &reference).unwrap()[0]);
            }
        })
    });
    // a 1 ms model period: Np = 300, Nc = 3 blocked moves
    let reference: Vec<f64> = (0..300).flat_map(|_| [0.2, -0.1]).collect();
    let mut ctl = controller(1, 300, vec![10, 40, 100]);
    let mut k = 0;
    c.bench_function("controller_tick_dec1_np300_nc3_blocked", |b| {
        b.iter(|| {
            k += 1;
            black_box(ctl.tick(&measurement(k), &reference).unwrap()[0])
        })
    });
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
    targets = rls_update, predict_jacobian, controller_ticks
}
criterion_main!(benches);
