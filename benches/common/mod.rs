//! Shared by the bench programs: the fixture, the floor, and a replay loop.

#![allow(dead_code)]

pub mod fixture;
pub mod floor;
pub mod rls_nalgebra;

use std::hint::black_box;
use std::time::{Duration, Instant};

use _core::Controller;

pub use fixture::{Case, Fixture};

/// The controller of a case fed the case's recorded measurements one control tick per call
/// (with the case's RLS switch of that tick, if it has them, set before the timed part); at the
/// end of the record it restarts from a fresh controller (outside the timed part).
pub struct Replay {
    pub case: Case,
    fresh: Controller,
    ctl: Controller,
    k: usize,
}

impl Replay {
    pub fn new(case: Case) -> Replay {
        let fresh = case.controller();
        Replay {
            ctl: fresh.clone(),
            fresh,
            case,
            k: 0,
        }
    }

    /// One control tick, timed (the restart at the end of the record is not).
    #[inline(never)]
    pub fn tick_timed(&mut self) -> Duration {
        if self.k == self.case.y.len() {
            self.ctl = self.fresh.clone();
            self.k = 0;
        }
        if let Some(adapt) = &self.case.adapt {
            self.ctl.set_adapt(adapt[self.k]);
        }
        let (y, r) = (&self.case.y[self.k], &self.case.previews[self.k]);
        let t0 = Instant::now();
        black_box(self.ctl.tick(black_box(y), black_box(r)).unwrap()[0]);
        let d = t0.elapsed();
        self.k += 1;
        d
    }

    /// Run the whole record once; the held inputs (one per tick).
    pub fn inputs(&self) -> Vec<[f64; 2]> {
        let mut c = self.fresh.clone();
        (0..self.case.y.len())
            .map(|k| {
                if let Some(adapt) = &self.case.adapt {
                    c.set_adapt(adapt[k]);
                }
                let u = c.tick(&self.case.y[k], &self.case.previews[k]).unwrap();
                [u[0], u[1]]
            })
            .collect()
    }
}

/// The floor tick on a case's model and measurements (horizon 30, 3 moves).
pub struct FloorReplay {
    fresh: floor::Floor,
    f: floor::Floor,
    y: Vec<[f64; 2]>,
    previews: Vec<[[f64; 2]; floor::NP]>,
    k: usize,
}

impl FloorReplay {
    pub fn new(case: &Case, p0: f64, forgetting: f64, r_u: f64) -> FloorReplay {
        assert_eq!(case.horizon, floor::NP);
        let mut theta = [[0.0; floor::N]; 2];
        for (t, src) in theta.iter_mut().zip(&case.model.thetas) {
            t.copy_from_slice(src);
        }
        let fresh = floor::Floor::new(theta, p0, forgetting, r_u);
        let previews = case
            .previews
            .iter()
            .map(|p| {
                let mut a = [[0.0; 2]; floor::NP];
                for (j, row) in a.iter_mut().enumerate() {
                    *row = [p[2 * j], p[2 * j + 1]];
                }
                a
            })
            .collect();
        FloorReplay {
            f: fresh.clone(),
            fresh,
            y: case.y.clone(),
            previews,
            k: 0,
        }
    }

    #[inline(never)]
    pub fn tick_timed(&mut self) -> Duration {
        if self.k == self.y.len() {
            self.f = self.fresh.clone();
            self.k = 0;
        }
        let (y, r) = (self.y[self.k], &self.previews[self.k]);
        let t0 = Instant::now();
        black_box(self.f.tick(black_box(y), black_box(r)));
        let d = t0.elapsed();
        self.k += 1;
        d
    }
}

/// Median and the given percentiles (0..100) of durations, in microseconds.
pub fn percentiles(samples: &mut [Duration], ps: &[f64]) -> Vec<f64> {
    samples.sort_unstable();
    ps.iter()
        .map(|&p| {
            let i = ((p / 100.0) * (samples.len() - 1) as f64).round() as usize;
            samples[i].as_secs_f64() * 1e6
        })
        .collect()
}
