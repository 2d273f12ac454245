//! tlfm-rs core: NARMAX regressors, recursive least squares and the NAMPC step.
//!
//! The kernels are plain Rust on slices and small dense matrices with preallocated workspaces;
//! `python/` (feature `python`) wraps them thinly as `tlfm_rs._core`. Semantics are fixed by
//! `docs/core-spec.md`.
//!
//! Identify a small NARX model online: the structure is data (term names), the regressor comes
//! from a history buffer (rows oldest first), and RLS recovers the coefficients.
//!
//! ```
//! use _core::{History, InitialCovariance, Rls, Structure, Target};
//!
//! // y1(t) = 0.5 y1(t-1) + 0.2 u1(t-1) - 0.1 y1(t-1) u1(t-1)
//! let names = ["y1[k-1]", "u1[k-1]", "y1[k-1]*u1[k-1]"];
//! let s = Structure::from_names(&names, 0, 1, 1, Target::Level).unwrap();
//! let mut rls = Rls::new(s.n_params(), 1.0, InitialCovariance::Scalar(1e6), None, None).unwrap();
//! let (mut y, mut phi) = (0.0_f64, vec![0.0; s.n_params()]);
//! for k in 0..200 {
//!     let u = (0.7 * k as f64).sin();
//!     let h = History { y: &[y], u: &[u], e: &[0.0], rows: 1 };
//!     s.regressor(h, &mut phi).unwrap();
//!     y = 0.5 * y + 0.2 * u - 0.1 * y * u;
//!     rls.update(&phi, y).unwrap();
//! }
//! for (got, want) in rls.theta().iter().zip([0.5, 0.2, -0.1]) {
//!     assert!((got - want).abs() < 1e-6, "{got} vs {want}");
//! }
//! ```

// Dense linear algebra on flat row-major buffers reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

#[macro_use]
mod avx2;
pub mod controller;
pub mod error;
pub mod limits;
pub mod nampc;
pub mod narmax;
pub mod qp;
pub mod rls;

#[cfg(feature = "python")]
mod python;
#[cfg(test)]
mod test_support;

pub use controller::{Controller, ControllerSettings};
pub use error::{CoreError, Result};
pub use nampc::{Nampc, NampcSettings, Solution, Status};
pub use narmax::{
    Factor, History, IncrementSpec, PaperSpec, PolynomialSpec, Predictor, SignalKind, Structure,
    System, Target, Term,
};
pub use qp::{QpOutcome, QpSolver, QpStatus};
pub use rls::{batch_least_squares, InitialCovariance, Rls, RlsCandidate};
