//! tlfm-rs core: NARMAX regressors, recursive least squares and the NAMPC step.
//!
//! The kernels are plain Rust on slices and nalgebra types; `python.rs` (feature `python`)
//! wraps them thinly for `tlfm_rs._core`. Semantics: `docs/core-spec.md`.

pub mod error;
pub mod narmax;
pub mod rls;

#[cfg(feature = "python")]
mod python;

pub use error::{CoreError, Result};
pub use narmax::{Factor, Predictor, SignalKind, Structure, System, Target, Term};
pub use rls::{batch_least_squares, Rls, RlsCandidate};
