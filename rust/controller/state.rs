//! The exact state of a [`Controller`] in plain values, for pickling and copying: what a
//! controller carries from one tick to the next (histories, held input, counter, the last
//! solution, the estimators). Workspaces are not state: every tick overwrites them.

use super::{Controller, Ring};
use crate::error::{check_finite, CoreError, Result};
use crate::nampc::{Solution, Status};
use crate::rls::Rls;

/// One history ring: the row written next (`head`) and its rows as stored.
#[derive(Clone, Debug, PartialEq)]
pub struct RingState {
    pub head: usize,
    pub data: Vec<f64>,
}

/// Everything a controller carries between ticks beyond its construction arguments.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerState {
    pub counter: u64,
    pub adapt: bool,
    /// Per model: the sample weight of its RLS updates.
    pub update_weights: Vec<f64>,
    pub held: Vec<f64>,
    pub y_ring: RingState,
    pub u_ring: RingState,
    pub e_ring: RingState,
    /// The last solution, `None` before the first control step (or after `reset`).
    pub solution: Option<Solution>,
    /// One estimator per output.
    pub rls: Vec<Rls>,
    /// The outlier test's running statistics (docs/core-spec.md, "Controller tick").
    pub outliers: OutlierState,
}

/// Per output: mean square of the accepted a-priori errors, accepted steps, current run of
/// rejections, last rejection flag; and the total count of rejected samples.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct OutlierState {
    pub err_ms: Vec<f64>,
    pub err_n: Vec<u32>,
    pub err_run: Vec<u32>,
    pub rejected: Vec<bool>,
    pub n_outliers: u64,
}

impl Ring {
    fn state(&self) -> RingState {
        RingState {
            head: self.head,
            data: self.data.clone(),
        }
    }

    fn check(&self, name: &str, s: &RingState) -> Result<()> {
        if s.data.len() != self.data.len() {
            return Err(CoreError::Shape(format!(
                "{name} holds {} values, expected {} ({} rows x {} channels)",
                s.data.len(),
                self.data.len(),
                self.cap,
                self.width
            )));
        }
        if s.head >= self.cap.max(1) {
            return Err(CoreError::Setting(format!(
                "{name} head is {}, expected < {}",
                s.head,
                self.cap.max(1)
            )));
        }
        check_finite(name, &s.data)
    }
}

impl Controller {
    /// The state to carry over to a copy.
    pub fn state(&self) -> ControllerState {
        ControllerState {
            counter: self.counter,
            adapt: self.settings.adapt,
            update_weights: self.update_weights.clone(),
            held: self.held.clone(),
            y_ring: self.y_ring.state(),
            u_ring: self.u_ring.state(),
            e_ring: self.e_ring.state(),
            solution: self.has_solution.then(|| self.solution.clone()),
            rls: self.rls.clone(),
            outliers: OutlierState {
                err_ms: self.err_ms.clone(),
                err_n: self.err_n.clone(),
                err_run: self.err_run.clone(),
                rejected: self.rejected.clone(),
                n_outliers: self.n_outliers,
            },
        }
    }

    /// Replace this controller's state by `s` (validated first; on error nothing changes).
    /// `self` must have been built with the same structures and settings as the original.
    pub fn restore_state(&mut self, s: ControllerState) -> Result<()> {
        let ni = self.held.len();
        if s.held.len() != ni {
            return Err(CoreError::Shape(format!(
                "held input has {} values, expected {ni}",
                s.held.len()
            )));
        }
        check_finite("held input", &s.held)?;
        self.nampc
            .check_u_prev(&s.held)
            .map_err(|e| CoreError::Setting(format!("held input: {}", e.message())))?;
        self.check_update_weights(&s.update_weights)?;
        self.y_ring.check("y history", &s.y_ring)?;
        self.u_ring.check("u history", &s.u_ring)?;
        self.e_ring.check("e history", &s.e_ring)?;
        if let Some(sol) = &s.solution {
            let want = &self.solution;
            for (name, got, exp) in [
                ("solution du", sol.du.len(), want.du.len()),
                ("solution u", sol.u.len(), want.u.len()),
                (
                    "solution predicted",
                    sol.predicted.len(),
                    want.predicted.len(),
                ),
            ] {
                if got != exp {
                    return Err(CoreError::Shape(format!(
                        "{name} has {got} values, expected {exp}"
                    )));
                }
            }
        }
        if s.rls.len() != self.rls.len() {
            return Err(CoreError::Shape(format!(
                "{} estimators, expected {} (one per output)",
                s.rls.len(),
                self.rls.len()
            )));
        }
        for (i, (got, have)) in s.rls.iter().zip(&self.rls).enumerate() {
            if got.n_params() != have.n_params() {
                return Err(CoreError::Shape(format!(
                    "estimator {i} has {} parameters, expected {}",
                    got.n_params(),
                    have.n_params()
                )));
            }
        }
        let no = self.err_ms.len();
        let o = &s.outliers;
        if o.err_ms.len() != no || o.err_n.len() != no || o.err_run.len() != no {
            return Err(CoreError::Shape(format!(
                "outlier statistics need {no} values per field (one per output)"
            )));
        }
        if o.rejected.len() != no {
            return Err(CoreError::Shape(format!(
                "outlier flags have {} values, expected {no}",
                o.rejected.len()
            )));
        }
        if o.err_ms.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(CoreError::Setting(
                "outlier error mean squares must be finite and >= 0".into(),
            ));
        }
        self.err_ms.clone_from(&o.err_ms);
        self.err_n.clone_from(&o.err_n);
        self.err_run.clone_from(&o.err_run);
        self.rejected.clone_from(&o.rejected);
        self.n_outliers = o.n_outliers;
        self.counter = s.counter;
        self.settings.adapt = s.adapt;
        self.update_weights = s.update_weights;
        self.held = s.held;
        self.y_ring.head = s.y_ring.head;
        self.y_ring.data = s.y_ring.data;
        self.u_ring.head = s.u_ring.head;
        self.u_ring.data = s.u_ring.data;
        self.e_ring.head = s.e_ring.head;
        self.e_ring.data = s.e_ring.data;
        match s.solution {
            Some(sol) => {
                self.solution = sol;
                self.has_solution = true;
            }
            None => self.has_solution = false,
        }
        self.rls = s.rls;
        Ok(())
    }
}

/// The status of a solution from its name.
pub fn status_from_name(name: &str) -> Result<Status> {
    [
        Status::Optimal,
        Status::Constrained,
        Status::IterationLimit,
        Status::Fallback,
        Status::Outlier,
    ]
    .into_iter()
    .find(|s| s.name() == name)
    .ok_or_else(|| {
        CoreError::Setting(format!(
            "solution status is {name:?}, expected optimal, constrained, iteration_limit, fallback or outlier"
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerSettings;
    use crate::nampc::NampcSettings;
    use crate::narmax::{IncrementSpec, Structure};
    use crate::rls::InitialCovariance;

    fn build() -> Controller {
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
            decimation: 3,
            forgetting: 0.99,
            p0: vec![InitialCovariance::Scalar(1.0); 2],
            trace_max: vec![None; 2],
            adapt: true,
        };
        Controller::new(vec![s0, s1], &[th0, th1], settings).unwrap()
    }

    fn run(c: &mut Controller, from: usize, to: usize) -> Vec<Vec<f64>> {
        let reference = vec![0.1; 60];
        (from..to)
            .map(|k| {
                let y = [0.01 * (k as f64).sin(), -0.02 * (k as f64).cos()];
                c.tick(&y, &reference).unwrap().to_vec()
            })
            .collect()
    }

    #[test]
    fn a_restored_state_continues_bit_identically() {
        let mut a = build();
        run(&mut a, 0, 17);
        let mut b = build();
        b.restore_state(a.state()).unwrap();
        assert_eq!(b.state(), a.state());
        assert_eq!(run(&mut b, 17, 40), run(&mut a, 17, 40));
        assert_eq!(b.state(), a.state());
    }

    #[test]
    fn a_bad_state_changes_nothing() {
        let mut a = build();
        run(&mut a, 0, 5);
        let before = a.state();
        let mut bad = before.clone();
        bad.y_ring.head = 99;
        assert!(a.restore_state(bad).is_err());
        let mut bad = before.clone();
        bad.held = vec![3.0, 0.0];
        assert!(a.restore_state(bad).is_err());
        let mut bad = before.clone();
        bad.rls.pop();
        assert!(a.restore_state(bad).is_err());
        assert_eq!(a.state(), before);
        assert_eq!(status_from_name("fallback").unwrap(), Status::Fallback);
        assert!(status_from_name("nope").is_err());
    }
}
