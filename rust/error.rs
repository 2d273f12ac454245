//! The one error type of the core. Every message names the argument and the problem.

use std::fmt;

/// What went wrong, with a message that names the offending argument.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CoreError {
    /// An array has the wrong number of dimensions or the wrong length.
    Shape(String),
    /// An input holds NaN or infinity (or a computation would produce one).
    NonFinite(String),
    /// A setting is outside its admissible range.
    Setting(String),
    /// A numerical routine could not produce a usable result.
    Solver(String),
}

impl CoreError {
    /// The message without the kind.
    pub fn message(&self) -> &str {
        match self {
            CoreError::Shape(m)
            | CoreError::NonFinite(m)
            | CoreError::Setting(m)
            | CoreError::Solver(m) => m,
        }
    }
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self {
            CoreError::Shape(_) => "shape error",
            CoreError::NonFinite(_) => "non-finite value",
            CoreError::Setting(_) => "invalid setting",
            CoreError::Solver(_) => "solver failure",
        };
        write!(f, "{kind}: {}", self.message())
    }
}

impl std::error::Error for CoreError {}

/// Result alias of the core.
pub type Result<T> = std::result::Result<T, CoreError>;

/// `Err(Shape)` unless `len == expected`.
pub(crate) fn check_len(name: &str, len: usize, expected: usize) -> Result<()> {
    if len == expected {
        Ok(())
    } else {
        Err(CoreError::Shape(format!(
            "{name} has length {len}, expected {expected}"
        )))
    }
}

/// `Err(NonFinite)` naming the first non-finite entry.
pub(crate) fn check_finite(name: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(CoreError::NonFinite(format!(
            "{name} holds a non-finite value ({}) at flat index {i}",
            values[i]
        ))),
    }
}
