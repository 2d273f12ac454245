//! A small dense primal active-set QP (Nocedal & Wright, Alg. 16.3):
//! `min 1/2 x^T H x - g^T x` s.t. `A x <= b`, H strictly convex, started at the feasible x = 0
//! with an empty working set. Tie rules and tolerances: docs/core-spec.md.

/// How the solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    /// KKT point found.
    Optimal,
    /// The iteration limit `10 * (n + m)` was reached; `x` is the current feasible iterate.
    IterationLimit,
    /// H is not positive definite or a working-set system was singular.
    Failed,
}

/// Outcome of [`QpSolver::solve`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QpOutcome {
    pub status: QpStatus,
    pub iterations: usize,
    /// Size of the final working set.
    pub active: usize,
}

const TOL: f64 = 1e-12;

/// Reusable workspace for problems of up to `n` variables (grows on demand).
#[derive(Clone, Debug, Default)]
pub struct QpSolver {
    n: usize,
    chol: Vec<f64>,
    grad: Vec<f64>,
    p: Vec<f64>,
    p0: Vec<f64>,
    tmp: Vec<f64>,
    /// H^{-1} a_i for the working set, one row per member.
    z: Vec<f64>,
    s: Vec<f64>,
    s_chol: Vec<f64>,
    lam: Vec<f64>,
    rhs: Vec<f64>,
    working: Vec<usize>,
    in_w: Vec<bool>,
    /// Iteration cap (`None`: `10 * (n + m)`).
    max_iterations: Option<usize>,
}

impl QpSolver {
    pub fn new(n: usize) -> Self {
        let mut s = QpSolver::default();
        s.resize(n, 0);
        s
    }

    /// Cap the iterations below the default `10 * (n + m)` (`None` restores the default); for
    /// tests that need the `IterationLimit` path.
    pub fn set_iteration_limit(&mut self, limit: Option<usize>) {
        self.max_iterations = limit;
    }

    fn resize(&mut self, n: usize, m: usize) {
        if self.n != n || self.chol.len() != n * n {
            self.n = n;
            self.chol = vec![0.0; n * n];
            self.grad = vec![0.0; n];
            self.p = vec![0.0; n];
            self.p0 = vec![0.0; n];
            self.tmp = vec![0.0; n];
            self.z = vec![0.0; n * n];
            self.s = vec![0.0; n * n];
            self.s_chol = vec![0.0; n * n];
            self.lam = vec![0.0; n];
            self.rhs = vec![0.0; n];
            self.working = Vec::with_capacity(n);
        }
        if self.in_w.len() < m {
            self.in_w.resize(m, false);
        }
    }

    /// Solve with `h` row-major `n x n`, `a` row-major `m x n`; the solution is written to `x`.
    /// Requires `b >= 0` up to round-off (x = 0 feasible). The final working set is available
    /// from [`QpSolver::working_set`].
    pub fn solve(
        &mut self,
        h: &[f64],
        g: &[f64],
        a: &[f64],
        b: &[f64],
        x: &mut [f64],
    ) -> QpOutcome {
        let n = g.len();
        let m = b.len();
        self.resize(n, m);
        self.working.clear();
        self.in_w[..m].fill(false);
        x[..n].fill(0.0);
        let fail = |it| QpOutcome {
            status: QpStatus::Failed,
            iterations: it,
            active: 0,
        };
        if !cholesky(h, n, &mut self.chol) {
            return fail(0);
        }
        let limit = self
            .max_iterations
            .unwrap_or_else(|| n.saturating_add(m).saturating_mul(10));
        let mut iterations = 0;
        while iterations < limit {
            iterations += 1;
            // grad = H x - g
            for i in 0..n {
                self.grad[i] = dot(&h[i * n..(i + 1) * n], &x[..n]) - g[i];
            }
            // p0 = -H^{-1} grad
            for i in 0..n {
                self.tmp[i] = -self.grad[i];
            }
            chol_solve(&self.chol, n, &self.tmp[..n], &mut self.p0);
            let w = self.working.len();
            self.p[..n].copy_from_slice(&self.p0[..n]);
            if w > 0 {
                // z_r = H^{-1} a_{W[r]};  S = A_W Z^T;  S lam = A_W p0;  p = p0 - Z^T lam
                for r in 0..w {
                    let row = &a[self.working[r] * n..(self.working[r] + 1) * n];
                    chol_solve(&self.chol, n, row, &mut self.z[r * n..(r + 1) * n]);
                }
                for r in 0..w {
                    let ar = &a[self.working[r] * n..(self.working[r] + 1) * n];
                    for c in 0..w {
                        self.s[r * w + c] = dot(ar, &self.z[c * n..(c + 1) * n]);
                    }
                    self.rhs[r] = dot(ar, &self.p0[..n]);
                }
                if !cholesky(&self.s[..w * w], w, &mut self.s_chol[..w * w]) {
                    return fail(iterations);
                }
                chol_solve(&self.s_chol[..w * w], w, &self.rhs[..w], &mut self.lam[..w]);
                for r in 0..w {
                    let l = self.lam[r];
                    for i in 0..n {
                        self.p[i] -= l * self.z[r * n + i];
                    }
                }
                // one step of iterative refinement: p0 can be much larger than p, and the
                // cancellation would leave A_W p ~ eps |p0| instead of ~ eps |p|
                for r in 0..w {
                    let ar = &a[self.working[r] * n..(self.working[r] + 1) * n];
                    self.rhs[r] = dot(ar, &self.p[..n]);
                }
                chol_solve(&self.s_chol[..w * w], w, &self.rhs[..w], &mut self.tmp[..w]);
                for r in 0..w {
                    let d = self.tmp[r];
                    self.lam[r] += d;
                    for i in 0..n {
                        self.p[i] -= d * self.z[r * n + i];
                    }
                }
            }
            if !self.p[..n]
                .iter()
                .chain(self.lam[..w].iter())
                .all(|v| v.is_finite())
            {
                return fail(iterations);
            }
            let pmax = max_abs(&self.p[..n]);
            if pmax <= TOL * max_abs(&x[..n]).max(1.0) {
                if w == 0 {
                    return self.done(QpStatus::Optimal, iterations);
                }
                let lmax = max_abs(&self.lam[..w]);
                let mut drop: Option<(f64, usize, usize)> = None; // (lambda, constraint, slot)
                for r in 0..w {
                    let l = self.lam[r];
                    let ci = self.working[r];
                    if l < -TOL * (1.0 + lmax) {
                        let better = match drop {
                            None => true,
                            Some((bl, bc, _)) => l < bl || (l == bl && ci < bc),
                        };
                        if better {
                            drop = Some((l, ci, r));
                        }
                    }
                }
                match drop {
                    None => return self.done(QpStatus::Optimal, iterations),
                    Some((_, ci, r)) => {
                        self.working.remove(r);
                        self.in_w[ci] = false;
                    }
                }
            } else {
                let mut alpha = 1.0;
                let mut blocking = None;
                for i in 0..m {
                    if self.in_w[i] {
                        continue;
                    }
                    let row = &a[i * n..(i + 1) * n];
                    let ap = dot(row, &self.p[..n]);
                    if ap > TOL * pmax {
                        let ratio = ((b[i] - dot(row, &x[..n])) / ap).max(0.0);
                        if ratio < alpha {
                            alpha = ratio;
                            blocking = Some(i);
                        }
                    }
                }
                for i in 0..n {
                    x[i] += alpha * self.p[i];
                }
                if let Some(i) = blocking {
                    if self.working.len() >= n {
                        // n independent rows already fix x; a further one would be dependent
                        return fail(iterations);
                    }
                    self.working.push(i);
                    self.in_w[i] = true;
                }
            }
        }
        self.done(QpStatus::IterationLimit, iterations)
    }

    fn done(&self, status: QpStatus, iterations: usize) -> QpOutcome {
        QpOutcome {
            status,
            iterations,
            active: self.working.len(),
        }
    }

    /// Constraint indices of the final working set, in the order they were added.
    pub fn working_set(&self) -> &[usize] {
        &self.working
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[inline]
fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Lower Cholesky factor of row-major `a` (n x n) into `l`; false unless positive definite.
pub(crate) fn cholesky(a: &[f64], n: usize, l: &mut [f64]) -> bool {
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 || !s.is_finite() {
                    return false;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
        for j in (i + 1)..n {
            l[i * n + j] = 0.0;
        }
    }
    true
}

/// Solve `L L^T x = b`.
pub(crate) fn chol_solve(l: &[f64], n: usize, b: &[f64], x: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in (i + 1)..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::Lcg;

    fn objective(h: &[f64], g: &[f64], x: &[f64]) -> f64 {
        let n = g.len();
        let mut v = 0.0;
        for i in 0..n {
            v -= g[i] * x[i];
            for j in 0..n {
                v += 0.5 * x[i] * h[i * n + j] * x[j];
            }
        }
        v
    }

    /// Brute force: every subset of constraints taken as equalities, solve the KKT system,
    /// keep feasible points with non-negative multipliers; the best objective wins.
    fn brute_force(h: &[f64], g: &[f64], a: &[f64], b: &[f64]) -> Vec<f64> {
        use nalgebra::{DMatrix, DVector};
        let n = g.len();
        let m = b.len();
        let mut best: Option<(f64, Vec<f64>)> = None;
        for mask in 0u32..(1 << m) {
            let set: Vec<usize> = (0..m).filter(|i| mask & (1 << i) != 0).collect();
            let k = set.len();
            if k > n {
                continue;
            }
            let dim = n + k;
            let mut kkt = DMatrix::zeros(dim, dim);
            let mut rhs = DVector::zeros(dim);
            for i in 0..n {
                for j in 0..n {
                    kkt[(i, j)] = h[i * n + j];
                }
                rhs[i] = g[i];
            }
            for (r, &ci) in set.iter().enumerate() {
                for j in 0..n {
                    kkt[(n + r, j)] = a[ci * n + j];
                    kkt[(j, n + r)] = a[ci * n + j];
                }
                rhs[n + r] = b[ci];
            }
            let Some(sol) = kkt.lu().solve(&rhs) else {
                continue;
            };
            let x: Vec<f64> = (0..n).map(|i| sol[i]).collect();
            let feasible = (0..m).all(|i| dot(&a[i * n..(i + 1) * n], &x) <= b[i] + 1e-9);
            let duals_ok = (0..k).all(|r| sol[n + r] >= -1e-9);
            if feasible && duals_ok {
                let f = objective(h, g, &x);
                if best.as_ref().is_none_or(|(bf, _)| f < *bf) {
                    best = Some((f, x));
                }
            }
        }
        best.expect("a strictly convex feasible QP has a KKT point")
            .1
    }

    #[test]
    fn matches_brute_force_on_random_small_problems() {
        let mut rng = Lcg(42);
        let mut constrained = 0;
        for _case in 0..300 {
            let n = 1 + (rng.next().abs() * 3.0) as usize; // 1..=3
            let m = (rng.next().abs() * 6.0) as usize; // 0..=5
                                                       // H = M M^T + 0.1 I
            let mm: Vec<f64> = (0..n * n).map(|_| rng.next()).collect();
            let mut h = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    h[i * n + j] = (0..n).map(|k| mm[i * n + k] * mm[j * n + k]).sum::<f64>()
                        + if i == j { 0.1 } else { 0.0 };
                }
            }
            let g: Vec<f64> = (0..n).map(|_| 3.0 * rng.next()).collect();
            let a: Vec<f64> = (0..m * n).map(|_| rng.next()).collect();
            let b: Vec<f64> = (0..m).map(|_| rng.next().abs()).collect();
            let mut x = vec![0.0; n];
            let mut qp = QpSolver::new(n);
            let out = qp.solve(&h, &g, &a, &b, &mut x);
            assert_eq!(out.status, QpStatus::Optimal);
            if out.active > 0 {
                constrained += 1;
            }
            let want = brute_force(&h, &g, &a, &b);
            for (p, q) in x.iter().zip(&want) {
                assert!((p - q).abs() < 1e-8, "x = {x:?}, brute force {want:?}");
            }
        }
        assert!(constrained > 50, "too few constrained cases: {constrained}");
    }

    #[test]
    fn box_constraints_clip() {
        // min 1/2 |x|^2 - g^T x, |x_i| <= 1  ->  clip(g)
        let h = [1.0, 0.0, 0.0, 1.0];
        let g = [3.0, -0.5];
        let a = [1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0];
        let b = [1.0; 4];
        let mut x = [0.0; 2];
        let mut qp = QpSolver::new(2);
        let out = qp.solve(&h, &g, &a, &b, &mut x);
        assert_eq!(out.status, QpStatus::Optimal);
        assert_eq!(out.active, 1);
        assert_eq!(qp.working_set(), &[0]);
        assert!((x[0] - 1.0).abs() < 1e-14 && (x[1] + 0.5).abs() < 1e-14);
    }

    #[test]
    fn parallel_constraints_at_a_tie_do_not_break_the_working_set() {
        // from a NAMPC step: u <= u_max and du <= du_max on the first move are the same row
        // with right-hand sides 1.5e-15 apart; cancellation in p used to add both
        let h = [
            0.39856400359357236,
            0.31219762076876,
            0.0,
            0.0,
            0.31219762076876,
            0.2594286928854732,
            0.0,
            0.0,
            0.0,
            0.0,
            2.0,
            1.0,
            0.0,
            0.0,
            1.0,
            1.0,
        ];
        let g = [
            0.24645131329806985,
            0.1537117197937329,
            -0.1012519080905492,
            -0.0506259540452746,
        ];
        let rows: [[f64; 4]; 12] = [
            [1.0, 0.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0, 0.0],
            [-1.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, 0.0, -1.0],
        ];
        let a: Vec<f64> = rows.iter().flatten().copied().collect();
        let b = [
            0.05,
            0.05,
            0.049999999999998546,
            0.5500000000000014,
            0.05,
            0.05,
            0.049999999999998546,
            0.5500000000000014,
            0.05,
            0.05,
            0.05,
            0.05,
        ];
        let mut x = [0.0; 4];
        let out = QpSolver::new(4).solve(&h, &g, &a, &b, &mut x);
        assert_eq!(out.status, QpStatus::Optimal);
        let want = [0.05, 0.0, -0.05, -6.259540452745599e-4];
        for (p, q) in x.iter().zip(want) {
            assert!((p - q).abs() < 1e-12, "{x:?}");
        }
    }

    #[test]
    fn not_positive_definite_fails() {
        let h = [1.0, 2.0, 2.0, 1.0];
        let mut x = [0.0; 2];
        let out = QpSolver::new(2).solve(&h, &[1.0, 1.0], &[], &[], &mut x);
        assert_eq!(out.status, QpStatus::Failed);
    }
}
