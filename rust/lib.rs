//! tlfm-rs core: NARMAX regressors, recursive least squares and the NAMPC step.
#[cfg(feature = "python")]
mod python;
