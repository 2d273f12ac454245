//! The core's RLS update (`_core::Rls`: Bierman's UD measurement update with forgetting, the
//! trace bound on `D`, the transactional candidate and its finiteness checks) written on
//! nalgebra types, `U` a `DMatrix` (column-major, the layout of the core's flat buffer) and
//! the vectors `DVector`s, with column views and nalgebra's `dot` / `axpy` / `norm_squared`
//! in place of the core's fused loops. For `cargo bench --bench core`, which times both in one
//! run on the study's regressors; it is checked against the core before it is timed.

// plain indexed loops over the columns, as the algorithm is written
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};

/// Smallest diagonal factor kept (as in the core).
const D_MIN: f64 = f64::MIN_POSITIVE;

/// State: `theta` and the factors of `P = U D U^T`.
#[derive(Clone)]
pub struct NalgebraRls {
    forgetting: f64,
    trace_max: f64,
    theta: DVector<f64>,
    u: DMatrix<f64>,
    d: DVector<f64>,
    cand: Candidate,
}

/// A computed, not yet applied update.
#[derive(Clone)]
struct Candidate {
    theta: DVector<f64>,
    u: DMatrix<f64>,
    d: DVector<f64>,
    f: DVector<f64>,
    b: DVector<f64>,
}

impl NalgebraRls {
    /// `P0 = p0 I`, `trace_max = trace(P0)`.
    pub fn new(theta: &[f64], forgetting: f64, p0: f64) -> Self {
        let n = theta.len();
        let cand = Candidate {
            theta: DVector::zeros(n),
            u: DMatrix::zeros(n, n),
            d: DVector::zeros(n),
            f: DVector::zeros(n),
            b: DVector::zeros(n),
        };
        NalgebraRls {
            forgetting,
            trace_max: p0 * n as f64,
            theta: DVector::from_column_slice(theta),
            u: DMatrix::zeros(n, n),
            d: DVector::from_element(n, p0),
            cand,
        }
    }

    pub fn theta(&self) -> &[f64] {
        self.theta.as_slice()
    }

    /// One update; `None` (state unchanged) when the result would not be finite.
    pub fn update(&mut self, phi: &DVector<f64>, y: f64) -> Option<f64> {
        if !(phi.iter().all(|v| v.is_finite()) && y.is_finite()) {
            return None;
        }
        let n = phi.len();
        let lam = self.forgetting;
        let eps = y - self.theta.dot(phi);
        let c = &mut self.cand;
        // f = U^T phi (unit diagonal)
        for j in 0..n {
            c.f[j] = phi[j] + self.u.column(j).rows(0, j).dot(&phi.rows(0, j));
        }
        let (mut alpha, mut inv_alpha) = (lam, 1.0 / lam);
        let (mut trace, mut sq_all) = (0.0, 0.0);
        for j in 0..n {
            let fj = c.f[j];
            let vj = self.d[j] * fj;
            let alpha_new = alpha + vj * fj;
            let inv_new = 1.0 / alpha_new;
            let dj = self.d[j] * (alpha * inv_new);
            c.d[j] = dj;
            let mu = -fj * inv_alpha;
            let old = self.u.column(j);
            let old = old.rows(0, j);
            let mut new_col = c.u.column_mut(j);
            let mut new = new_col.rows_mut(0, j);
            new.copy_from(&old);
            new.axpy(mu, &c.b.rows(0, j), 1.0);
            c.b.rows_mut(0, j).axpy(vj, &old, 1.0);
            let sq = new.norm_squared();
            c.b[j] = vj;
            sq_all += sq;
            trace += dj * (1.0 + sq);
            alpha = alpha_new;
            inv_alpha = inv_new;
        }
        let trace_new = trace / lam;
        let scale = if trace_new > self.trace_max {
            self.trace_max / trace_new
        } else {
            1.0
        };
        let d_factor = scale / lam;
        let mut bad =
            !(sq_all.is_finite() && eps.is_finite() && alpha.is_finite() && trace_new.is_finite());
        for dj in c.d.iter_mut() {
            let v = *dj * d_factor;
            bad |= !v.is_finite();
            *dj = v.max(D_MIN);
        }
        c.theta.copy_from(&self.theta);
        c.theta.axpy(eps / alpha, &c.b, 1.0);
        bad |= !c.theta.iter().all(|v| v.is_finite());
        if bad {
            return None;
        }
        std::mem::swap(&mut self.theta, &mut c.theta);
        std::mem::swap(&mut self.u, &mut c.u);
        std::mem::swap(&mut self.d, &mut c.d);
        Some(eps)
    }
}
