//! tlfm-rs core: NARMAX regressors, recursive least squares and the NAMPC step.
//!
//! The kernels are plain Rust on slices and small dense matrices with preallocated workspaces;
//! `python.rs` (feature `python`) wraps them thinly as `tlfm_rs._core`. Semantics are fixed by
//! `docs/core-spec.md`.

// Dense linear algebra on flat row-major buffers reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod controller;
pub mod error;
pub mod nampc;
pub mod narmax;
pub mod qp;
pub mod rls;

#[cfg(feature = "python")]
mod python;

pub use controller::{Controller, ControllerSettings};
pub use error::{CoreError, Result};
pub use nampc::{Nampc, NampcSettings, Solution, Status};
pub use narmax::{Factor, Predictor, SignalKind, Structure, System, Target, Term};
pub use qp::{QpOutcome, QpSolver, QpStatus};
pub use rls::{batch_least_squares, InitialCovariance, Rls, RlsCandidate};
