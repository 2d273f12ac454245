//! The floor: the arithmetic of one NAMPC control tick on the study's models written as plain
//! fixed-size Rust (arrays only, no crates, no checks, no general structure handling), to
//! measure how fast the tick could be on this machine.
//!
//! One tick is: 2 RLS updates with n = 28 parameters (full covariance, forgetting), the
//! prediction of 2 outputs over 30 steps with the Jacobian with respect to 6 moves (2 inputs x
//! 3 moves), the Gauss-Newton normal equations (6 x 6) and their Cholesky solve. The models are
//! the study's increment form: `y_i(t) = y_i(t-1) + sum_l a_il dy_1(t-l) + sum_l b_il dy_2(t-l)
//! + sum_l c_il u_1(t-l) + sum_l d_il u_2(t-l)` with 8 output and 6 input lags per channel.

// plain indexed loops on fixed-size arrays, on purpose: this is the baseline
#![allow(clippy::needless_range_loop)]

pub const N: usize = 28;
pub const NY: usize = 8;
pub const NU: usize = 6;
pub const NP: usize = 30;
pub const NC: usize = 3;
pub const NV: usize = 2 * NC;

/// State and workspace of the floor tick.
#[derive(Clone)]
pub struct Floor {
    /// Parameters per output: `[a_own (8), b_other (8), c_u1 (6), d_u2 (6)]` in the order of
    /// the study's term lists (own output's increments first).
    pub theta: [[f64; N]; 2],
    pub p: [[[f64; N]; N]; 2],
    pub lambda: f64,
    pub r_u: f64,
    /// Past increments `dy` (newest last) and inputs (newest last), per channel.
    pub dy_hist: [[f64; NY]; 2],
    pub u_hist: [[f64; NU]; 2],
    pub y_last: [f64; 2],
}

impl Floor {
    pub fn new(theta: [[f64; N]; 2], p0: f64, lambda: f64, r_u: f64) -> Floor {
        let mut p = [[[0.0; N]; N]; 2];
        for pi in &mut p {
            for (i, row) in pi.iter_mut().enumerate() {
                row[i] = p0;
            }
        }
        Floor {
            theta,
            p,
            lambda,
            r_u,
            dy_hist: [[0.0; NY]; 2],
            u_hist: [[0.0; NU]; 2],
            y_last: [0.0; 2],
        }
    }

    /// The regressor of output `i` from the history.
    fn regressor(&self, i: usize) -> [f64; N] {
        let mut phi = [0.0; N];
        let other = 1 - i;
        for l in 0..NY {
            phi[l] = self.dy_hist[i][NY - 1 - l];
            phi[NY + l] = self.dy_hist[other][NY - 1 - l];
        }
        for l in 0..NU {
            phi[2 * NY + l] = self.u_hist[0][NU - 1 - l];
            phi[2 * NY + NU + l] = self.u_hist[1][NU - 1 - l];
        }
        phi
    }

    /// One RLS update of model `i` with target `t`.
    fn rls(&mut self, i: usize, phi: &[f64; N], t: f64) {
        let p = &mut self.p[i];
        let th = &mut self.theta[i];
        let mut h = [0.0; N];
        for (hr, row) in h.iter_mut().zip(p.iter()) {
            let mut s = 0.0;
            for c in 0..N {
                s += row[c] * phi[c];
            }
            *hr = s;
        }
        let mut denom = self.lambda;
        let mut pred = 0.0;
        for c in 0..N {
            denom += phi[c] * h[c];
            pred += phi[c] * th[c];
        }
        let inv = 1.0 / denom;
        let eps = t - pred;
        for c in 0..N {
            th[c] += h[c] * inv * eps;
        }
        let s = 1.0 / self.lambda;
        for r in 0..N {
            let hr = h[r] * inv;
            for c in 0..N {
                p[r][c] = (p[r][c] - hr * h[c]) * s;
            }
        }
    }

    /// One control tick with measurement `y`, preview `reference` (NP x 2); returns `u(k)`.
    pub fn tick(&mut self, y: [f64; 2], reference: &[[f64; 2]; NP]) -> [f64; 2] {
        // 1. RLS on both models
        let phis = [self.regressor(0), self.regressor(1)];
        for i in 0..2 {
            let t = y[i] - self.y_last[i];
            self.rls(i, &phis[i], t);
        }
        for i in 0..2 {
            self.dy_hist[i].copy_within(1.., 0);
            self.dy_hist[i][NY - 1] = y[i] - self.y_last[i];
        }
        self.y_last = y;
        // 2. free prediction and Jacobian (moves 0 at the linearisation point)
        let mut dy = [[0.0; NY + NP]; 2];
        let mut u = [[0.0; NU + NP]; 2];
        // d dy_i(k+j) / d dU and d u_ch(k+s) / d dU
        let mut ddy = [[[0.0; NV]; NY + NP]; 2];
        let mut du = [[[0.0; NV]; NU + NP]; 2];
        for i in 0..2 {
            dy[i][..NY].copy_from_slice(&self.dy_hist[i]);
            u[i][..NU].copy_from_slice(&self.u_hist[i]);
            for s in 0..NP {
                u[i][NU + s] = self.u_hist[i][NU - 1];
                for m in 0..NC.min(s + 1) {
                    du[i][NU + s][i * NC + m] = 1.0;
                }
            }
        }
        let mut yhat = [[0.0; 2]; NP];
        let mut jac = [[[0.0; NV]; 2]; NP];
        let mut level = self.y_last;
        let mut jlevel = [[0.0; NV]; 2];
        for j in 0..NP {
            for i in 0..2 {
                let th = &self.theta[i];
                let other = 1 - i;
                let t = NY + j;
                let tu = NU + j;
                let mut v = 0.0;
                let mut g = [0.0; NV];
                for l in 0..NY {
                    let (a, b) = (th[l], th[NY + l]);
                    v += a * dy[i][t - 1 - l] + b * dy[other][t - 1 - l];
                    for c in 0..NV {
                        g[c] += a * ddy[i][t - 1 - l][c] + b * ddy[other][t - 1 - l][c];
                    }
                }
                for l in 0..NU {
                    let (c1, c2) = (th[2 * NY + l], th[2 * NY + NU + l]);
                    v += c1 * u[0][tu - l] + c2 * u[1][tu - l];
                    for c in 0..NV {
                        g[c] += c1 * du[0][tu - l][c] + c2 * du[1][tu - l][c];
                    }
                }
                dy[i][t] = v;
                ddy[i][t] = g;
            }
            for i in 0..2 {
                level[i] += dy[i][NY + j];
                for c in 0..NV {
                    jlevel[i][c] += ddy[i][NY + j][c];
                }
                yhat[j][i] = level[i];
                jac[j][i] = jlevel[i];
            }
        }
        // 3. Gauss-Newton normal equations: H = J^T J + R_u T^T T, g = J^T (r - yhat) - ...
        let mut h = [[0.0; NV]; NV];
        let mut g = [0.0; NV];
        for j in 0..NP {
            for i in 0..2 {
                let row = &jac[j][i];
                let e = reference[j][i] - yhat[j][i];
                for a in 0..NV {
                    g[a] += row[a] * e;
                    for b in 0..NV {
                        h[a][b] += row[a] * row[b];
                    }
                }
            }
        }
        for ch in 0..2 {
            let up = self.u_hist[ch][NU - 1];
            for a in 0..NC {
                for b in 0..NC {
                    h[ch * NC + a][ch * NC + b] += self.r_u * (NC - a.max(b)) as f64;
                }
                g[ch * NC + a] -= self.r_u * up * (NC - a) as f64;
            }
        }
        // 4. Cholesky solve of the 6 x 6 system
        let mut l = [[0.0; NV]; NV];
        for r in 0..NV {
            for c in 0..=r {
                let mut s = h[r][c];
                for k in 0..c {
                    s -= l[r][k] * l[c][k];
                }
                l[r][c] = if r == c { s.sqrt() } else { s / l[c][c] };
            }
        }
        let mut z = [0.0; NV];
        for r in 0..NV {
            let mut s = g[r];
            for k in 0..r {
                s -= l[r][k] * z[k];
            }
            z[r] = s / l[r][r];
        }
        let mut x = [0.0; NV];
        for r in (0..NV).rev() {
            let mut s = z[r];
            for k in r + 1..NV {
                s -= l[k][r] * x[k];
            }
            x[r] = s / l[r][r];
        }
        let mut out = [0.0; 2];
        for ch in 0..2 {
            out[ch] = (self.u_hist[ch][NU - 1] + x[ch * NC]).clamp(-2.0, 2.0);
            self.u_hist[ch].copy_within(1.., 0);
            self.u_hist[ch][NU - 1] = out[ch];
        }
        out
    }
}
