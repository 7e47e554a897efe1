//! Calibration: fit E, alpha and nuisance parameters to observations.
//!
//! - [`study`]: the study file (TOML), validated once;
//! - [`objective`]: weighted residuals through the forward observation operator;
//! - [`solver`]: bounded Levenberg-Marquardt (argmin + clarabel), Nelder-Mead, multi-start;
//! - [`marginal`]: a `per_recording` fit at its log marginal's mode, with its curvature;
//! - [`fit`]: joint or sequential fits, intervals, restitution, fit.json / fit.csv.

pub mod fit;
pub mod marginal;
pub mod objective;
pub mod solver;
pub mod study;
pub mod where_residuals;
