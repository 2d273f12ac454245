//! The UD-factor kernels: factorisation, Bierman's measurement update (with its AVX2 build)
//! and the trace of `U D U^T`.

use super::RlsCandidate;

/// `P = U D U^T` of a symmetric row-major `p` (`U` column-major unit upper triangular); `None`
/// unless every `d_j` is finite and > 0.
pub(super) fn ud_factorise(p: &[f64], n: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let mut u = vec![0.0; n * n];
    let mut d = vec![0.0; n];
    // work on a copy of the upper triangle, last column first
    let mut a = p.to_vec();
    for j in (0..n).rev() {
        let dj = a[j * n + j];
        if !(dj.is_finite() && dj > 0.0) {
            return None;
        }
        d[j] = dj;
        for i in 0..j {
            u[j * n + i] = a[i * n + j] / dj;
        }
        for i in 0..j {
            for k in 0..=i {
                let v = a[k * n + i] - u[j * n + i] * u[j * n + k] * dj;
                a[k * n + i] = v;
                a[i * n + k] = v;
            }
        }
    }
    Some((u, d))
}

/// Lanes of the vectorised loops: independent partial sums let the compiler use SIMD without
/// reassociating a single sum (the result is fixed by this order on every target).
const LANES: usize = 4;

/// `a . b` with `LANES` partial sums.
#[inline(always)]
fn dot_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// One column of Bierman's update: `u_new = u + b mu`, `b += u v` (old `u`); returns
/// `|u_new|^2` (with `LANES` partial sums).
#[inline(always)]
fn update_column(u: &[f64], u_new: &mut [f64], b: &mut [f64], mu: f64, v: f64) -> f64 {
    let mut acc = [0.0; LANES];
    let mut cu = u.chunks_exact(LANES);
    let mut cn = u_new.chunks_exact_mut(LANES);
    let mut cb = b.chunks_exact_mut(LANES);
    for ((x, xn), bb) in (&mut cu).zip(&mut cn).zip(&mut cb) {
        for l in 0..LANES {
            let w = x[l] + bb[l] * mu;
            xn[l] = w;
            bb[l] += x[l] * v;
            acc[l] += w * w;
        }
    }
    let mut tail = 0.0;
    for ((x, xn), bb) in cu
        .remainder()
        .iter()
        .zip(cn.into_remainder())
        .zip(cb.into_remainder())
    {
        let w = x + *bb * mu;
        *xn = w;
        *bb += x * v;
        tail += w * w;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `trace(U D U^T)` for column-major `u`.
pub(super) fn factor_trace(u: &[f64], d: &[f64], n: usize) -> f64 {
    (0..n)
        .map(|j| d[j] * (1.0 + u[j * n..j * n + j].iter().map(|v| v * v).sum::<f64>()))
        .sum()
}

avx2_dispatch! {
    /// Bierman's UD measurement update with variance `lam` of `P = U D U^T` (`u`, `d`) for
    /// regressor `phi`, written to the candidate's factors; its `b` receives the unnormalised
    /// gain (`K = b / alpha`), its `f` is scratch. Returns (all new `U` entries finite,
    /// `alpha = lam + phi^T P phi`, `trace` of the new factors before forgetting). `D` is not
    /// yet divided by `lam`. Runs the AVX2 build of the same code where the CPU has it.
    pub(super) fn bierman[](
        u: &[f64],
        d: &[f64],
        phi: &[f64],
        lam: f64,
        out: &mut RlsCandidate,
    ) -> (bool, f64, f64) => bierman_body[];
}

/// The update as plain loops over contiguous columns (vectorised by the compiler; no fused
/// multiply-add, so the AVX2 and baseline builds round identically).
#[inline(always)]
fn bierman_body(
    u: &[f64],
    d: &[f64],
    phi: &[f64],
    lam: f64,
    out: &mut RlsCandidate,
) -> (bool, f64, f64) {
    let n = phi.len();
    let (u_new, d_new, f, b) = (
        &mut out.u[..],
        &mut out.d[..],
        &mut out.f[..],
        &mut out.b[..],
    );
    // f = U^T phi  (f_j = phi_j + sum_{i<j} U_ij phi_i)
    for j in 0..n {
        f[j] = phi[j] + dot_lanes(&u[j * n..j * n + j], &phi[..j]);
    }
    let mut alpha = lam;
    let mut inv_alpha = 1.0 / lam;
    let mut trace = 0.0;
    let mut sq_all = 0.0;
    for j in 0..n {
        let fj = f[j];
        let vj = d[j] * fj;
        let alpha_new = alpha + vj * fj;
        let inv_new = 1.0 / alpha_new;
        // alpha_new >= alpha > 0: d_j shrinks by alpha / alpha_new in (0, 1]
        let dj = d[j] * (alpha * inv_new);
        d_new[j] = dj;
        let mu = -fj * inv_alpha;
        let sq = update_column(
            &u[j * n..j * n + j],
            &mut u_new[j * n..j * n + j],
            &mut b[..j],
            mu,
            vj,
        );
        b[j] = vj;
        sq_all += sq;
        trace += dj * (1.0 + sq);
        alpha = alpha_new;
        inv_alpha = inv_new;
    }
    // a non-finite U entry makes its squared sum inf or NaN
    (sq_all.is_finite(), alpha, trace)
}
