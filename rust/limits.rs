//! Upper limits on every size the core allocates for (docs/core-spec.md, "Limits").
//!
//! Each limit is checked before any allocation that depends on it, and every size computed from
//! user values uses checked arithmetic, so an absurd setting is a [`CoreError::Setting`] that
//! names the limit instead of a failed allocation (which aborts the process) or a wrapped index.

use crate::error::{CoreError, Result};

/// Outputs (`n_outputs`) or inputs (`n_inputs`) of a structure or system.
pub const MAX_CHANNELS: usize = 64;
/// Terms of one structure = parameters of one RLS model (`n_params`, batch fit columns).
pub const MAX_PARAMS: usize = 1024;
/// Factors in one term.
pub const MAX_FACTORS: usize = 32;
/// Lag of a factor (`y1[k-L]`), preset lag counts (`ny`, `nu`, `ne`) and so history rows.
pub const MAX_LAG: usize = 10_000;
/// Power of a factor (`y1[k-1]^p`).
pub const MAX_POWER: u32 = 64;
/// Degree of a polynomial basis (factors per term, powers counted).
pub const MAX_DEGREE: usize = 16;
/// Prediction horizon `Np`.
pub const MAX_HORIZON: usize = 10_000;
/// Input moves `Nc`.
pub const MAX_MOVES: usize = 1_000;
/// Decision variables of the NAMPC QP (`n_inputs * Nc`).
pub const MAX_DECISIONS: usize = 256;
/// Gauss-Newton iterations of one NAMPC step.
pub const MAX_GN_ITERATIONS: usize = 1_000;
/// Elements (f64) of one work buffer (prediction Jacobian, regressor matrix, histories):
/// 2^27 values = 1 GiB.
pub const MAX_ELEMENTS: usize = 1 << 27;

/// All limits as (name, value), in the order of the docs table.
pub const ALL: [(&str, usize); 11] = [
    ("MAX_CHANNELS", MAX_CHANNELS),
    ("MAX_PARAMS", MAX_PARAMS),
    ("MAX_FACTORS", MAX_FACTORS),
    ("MAX_LAG", MAX_LAG),
    ("MAX_POWER", MAX_POWER as usize),
    ("MAX_DEGREE", MAX_DEGREE),
    ("MAX_HORIZON", MAX_HORIZON),
    ("MAX_MOVES", MAX_MOVES),
    ("MAX_DECISIONS", MAX_DECISIONS),
    ("MAX_GN_ITERATIONS", MAX_GN_ITERATIONS),
    ("MAX_ELEMENTS", MAX_ELEMENTS),
];

/// `Err(Setting)` unless `value <= limit`, naming the value and the limit.
pub(crate) fn check(name: &str, value: usize, limit: usize, limit_name: &str) -> Result<()> {
    if value <= limit {
        Ok(())
    } else {
        Err(over(name, &value.to_string(), limit, limit_name))
    }
}

/// The error of a value above a limit (value pre-formatted: it may not fit a usize).
pub(crate) fn over(name: &str, value: &str, limit: usize, limit_name: &str) -> CoreError {
    CoreError::Setting(format!(
        "{name} is {value}, above the limit {limit_name} = {limit}"
    ))
}

/// The product of `factors` if it fits in `MAX_ELEMENTS` (checked: no wrap-around), else an
/// `Err(Setting)` naming `what`.
pub(crate) fn elements(what: &str, factors: &[usize]) -> Result<usize> {
    let mut n: usize = 1;
    for &f in factors {
        n = match n.checked_mul(f) {
            Some(v) => v,
            None => {
                return Err(CoreError::Setting(format!(
                    "{what} needs more than {} elements (size overflow), above the limit \
                     MAX_ELEMENTS = {MAX_ELEMENTS}",
                    usize::MAX
                )))
            }
        };
    }
    if n > MAX_ELEMENTS {
        return Err(CoreError::Setting(format!(
            "{what} needs {n} elements, above the limit MAX_ELEMENTS = {MAX_ELEMENTS}"
        )));
    }
    Ok(n)
}

/// Checked `a + b` as a size, `Err(Setting)` naming `what` on overflow.
pub(crate) fn add(what: &str, a: usize, b: usize) -> Result<usize> {
    a.checked_add(b).ok_or_else(|| {
        CoreError::Setting(format!(
            "{what} overflows the size type ({a} + {b}), above the limit MAX_ELEMENTS = {MAX_ELEMENTS}"
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_are_checked() {
        assert_eq!(elements("x", &[3, 4]).unwrap(), 12);
        assert!(elements("x", &[usize::MAX, 2]).is_err());
        assert!(elements("x", &[MAX_ELEMENTS, 2]).is_err());
        assert!(add("x", usize::MAX, 1).is_err());
        let e = check("horizon (Np)", 10_001, MAX_HORIZON, "MAX_HORIZON").unwrap_err();
        assert_eq!(
            e.message(),
            "horizon (Np) is 10001, above the limit MAX_HORIZON = 10000"
        );
    }
}
