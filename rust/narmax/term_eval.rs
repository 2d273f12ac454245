//! The per-term arithmetic of the predictor (`predictor.rs`): a general term's value and its
//! gradient by the product rule, the lag products of the Jacobian recursion, and the dot
//! product both prediction paths (`predictor.rs`, `linear.rs`) use.

use super::structure::factor_value;
use super::term::{Factor, SignalKind};

/// Value of a general term `th * prod factors` at prediction step j; with `grad`
/// (`du`, `dy_prev`, `out_grad`) also `out_grad += d value / d dU` (product rule).
#[inline]
#[allow(clippy::type_complexity)]
pub(super) fn general_term(
    factors: &[Factor],
    th: f64,
    (j, tau_y, tau_u): (usize, usize, usize),
    (no, ni, nv): (usize, usize, usize),
    (y, u, e): (&[f64], &[f64], &[f64]),
    (vals, dscale): (&mut [f64], &mut [f64]),
    grad: Option<(&[f64], &[f64], &mut [f64])>,
) -> f64 {
    let power = |f: &Factor, x: f64| match f.power {
        1 => (x, 1.0),
        2 => (x * x, 2.0 * x),
        p => (x.powi(p as i32), f64::from(p) * x.powi(p as i32 - 1)),
    };
    if factors.len() == 1 {
        // single-factor terms: no product rule needed
        let f = &factors[0];
        let (xp, ds) = power(f, factor_value(f, (y, u, e), (no, ni), (tau_y, tau_u)));
        if let Some((du, dy_prev, out_grad)) = grad {
            factor_grad(f, th * ds, j, (no, ni, nv), du, dy_prev, out_grad);
        }
        return th * xp;
    }
    let mut value = 1.0;
    for (i, f) in factors.iter().enumerate() {
        let (xp, ds) = power(f, factor_value(f, (y, u, e), (no, ni), (tau_y, tau_u)));
        vals[i] = xp;
        dscale[i] = ds;
        value *= xp;
    }
    if let Some((du, dy_prev, out_grad)) = grad {
        for (i, f) in factors.iter().enumerate() {
            // does this factor depend on the moves?
            // y/dy at row tau_y - lag is predicted iff j >= lag; u at
            // tau_u - lag = l + j + 1 - lag is a future input iff j + 1 >= lag
            let future = match f.kind {
                SignalKind::Output | SignalKind::OutputIncrement => j >= f.lag,
                SignalKind::Input => j + 1 >= f.lag,
                SignalKind::Error => false,
            };
            if !future {
                continue;
            }
            let mut coeff = th * dscale[i];
            for (m, v) in vals[..factors.len()].iter().enumerate() {
                if m != i {
                    coeff *= v;
                }
            }
            factor_grad(f, coeff, j, (no, ni, nv), du, dy_prev, out_grad);
        }
    }
    th * value
}

/// `out_grad += coeff * d signal / d dU` for one factor's signal at prediction step j
/// (`du` = d u(k+s) / d dU, `dy_prev` = d yhat / d dU of the steps before j).
#[inline]
fn factor_grad(
    f: &Factor,
    coeff: f64,
    j: usize,
    (no, ni, nv): (usize, usize, usize),
    du: &[f64],
    dy_prev: &[f64],
    out_grad: &mut [f64],
) {
    {
        match f.kind {
            SignalKind::Output => {
                if j >= f.lag {
                    let r = j - f.lag;
                    axpy(out_grad, coeff, &dy_prev[(r * no + f.channel) * nv..][..nv]);
                }
            }
            SignalKind::OutputIncrement => {
                if j >= f.lag {
                    let r = j - f.lag;
                    axpy(out_grad, coeff, &dy_prev[(r * no + f.channel) * nv..][..nv]);
                    if r >= 1 {
                        axpy(
                            out_grad,
                            -coeff,
                            &dy_prev[((r - 1) * no + f.channel) * nv..][..nv],
                        );
                    }
                }
            }
            SignalKind::Input => {
                if j + 1 >= f.lag {
                    let r = j + 1 - f.lag;
                    axpy(out_grad, coeff, &du[(r * ni + f.channel) * nv..][..nv]);
                }
            }
            SignalKind::Error => {}
        }
    }
}

/// `g += sum_i w[i] * row_i` over the rows of `rows` (`w.len()` rows of `g.len()` values) taken
/// newest (last) first, i.e. `w[0]` weighs the last row. `NV` is the row length when it is a
/// constant (0: any): the sum then lives in a fixed-size array the compiler keeps in registers.
#[inline(always)]
pub(super) fn lag_product<const NV: usize>(g: &mut [f64], w: &[f64], rows: &[f64]) {
    if NV == 0 {
        let nv = g.len();
        for (r, &c) in rows.rchunks_exact(nv).zip(w) {
            for (gi, v) in g.iter_mut().zip(r) {
                *gi += c * v;
            }
        }
        return;
    }
    let mut acc = [0.0f64; NV];
    acc.copy_from_slice(&g[..NV]);
    for (r, &c) in rows.rchunks_exact(NV).zip(w) {
        for (a, v) in acc.iter_mut().zip(r) {
            *a += c * v;
        }
    }
    g[..NV].copy_from_slice(&acc);
}

#[inline]
fn axpy(out: &mut [f64], a: f64, x: &[f64]) {
    for (o, v) in out.iter_mut().zip(x) {
        *o += a * v;
    }
}

/// `sum a_i b_i` in four interleaved partial sums (the compiler keeps them in vector lanes).
#[inline(always)]
pub(super) fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut s = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}
