//! Polynomial NARMAX structures as data, regressors, Np-step prediction and the exact
//! forward-mode Jacobian of the predictions with respect to blocked input moves.
//!
//! Conventions (docs/core-spec.md): histories are row-major `rows x channels`, oldest row first.
//! A factor `(kind, channel, lag, power)` reads `signal(t - lag)^power`; a term is a product of
//! factors (none = the constant 1).

mod linear;
mod predictor;
mod structure;
mod system;
mod term;
mod term_eval;

#[cfg(test)]
mod tests;

pub use predictor::{move_starts, Predictor};
pub use structure::{History, IncrementSpec, PaperSpec, PolynomialSpec, Structure, Target};
pub use system::System;
pub use term::{Factor, SignalKind, Term};
