//! Offline batch least squares (ridge, or SVD when ridge == 0).

use nalgebra::{DMatrix, DVector};

use crate::error::{check_finite, check_len, CoreError, Result};
use crate::limits::{self, MAX_PARAMS};

/// Solve `(Phi^T Phi + ridge I) theta = Phi^T y` (`phi` row-major `rows x n`); with
/// `ridge == 0` the minimum-norm least-squares solution by SVD (numpy `lstsq` cut-off).
pub fn batch_least_squares(
    phi: &[f64],
    rows: usize,
    n: usize,
    y: &[f64],
    ridge: f64,
) -> Result<Vec<f64>> {
    if rows == 0 || n == 0 {
        return Err(CoreError::Shape(format!(
            "phi has shape ({rows}, {n}), expected at least one row and one column"
        )));
    }
    limits::check("the number of columns of phi", n, MAX_PARAMS, "MAX_PARAMS")?;
    let size = rows.checked_mul(n).ok_or_else(|| {
        CoreError::Shape(format!("phi shape ({rows}, {n}) overflows the size type"))
    })?;
    check_len("phi", phi.len(), size)?;
    check_len("y", y.len(), rows)?;
    check_finite("phi", phi)?;
    check_finite("y", y)?;
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(CoreError::Setting(format!(
            "ridge is {ridge}, expected a finite value >= 0"
        )));
    }
    let a = DMatrix::from_row_slice(rows, n, phi);
    let b = DVector::from_column_slice(y);
    let theta = if ridge > 0.0 {
        let mut normal = a.transpose() * &a;
        for i in 0..n {
            normal[(i, i)] += ridge;
        }
        let rhs = a.transpose() * &b;
        match normal.clone().cholesky() {
            Some(ch) => ch.solve(&rhs),
            None => normal
                .lu()
                .solve(&rhs)
                .ok_or_else(|| CoreError::Solver("ridge normal equations are singular".into()))?,
        }
    } else {
        let svd = a.svd(true, true);
        let smax = svd.singular_values.iter().fold(0.0f64, |m, v| m.max(*v));
        let tol = f64::EPSILON * (rows.max(n) as f64) * smax;
        let u = svd
            .u
            .as_ref()
            .ok_or_else(|| CoreError::Solver("SVD did not return U".into()))?;
        let vt = svd
            .v_t
            .as_ref()
            .ok_or_else(|| CoreError::Solver("SVD did not return V^T".into()))?;
        let utb = u.transpose() * &b;
        let mut x = DVector::zeros(n);
        for (k, &s) in svd.singular_values.iter().enumerate() {
            if s > tol {
                let c = utb[k] / s;
                for i in 0..n {
                    x[i] += vt[(k, i)] * c;
                }
            }
        }
        x
    };
    let out: Vec<f64> = theta.iter().copied().collect();
    check_finite("solution", &out).map_err(|_| {
        CoreError::Solver("batch least squares produced a non-finite solution".into())
    })?;
    Ok(out)
}
