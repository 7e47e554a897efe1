//! SVG figures for beadfit reports: waterfalls of bead signals, observations against
//! posterior-predictive bands, line plots and parameter sweeps, histograms, and the
//! posterior corner and trace plots.
//!
//! Every function takes plain data in SI units plus [`Axis`] descriptions that say in
//! which display [`Unit`] to show them, and writes one SVG file atomically (to
//! `path.tmp-<pid>`, then renamed over `path`). Figures are 900 × 600 px unless a
//! layout needs more room (waterfalls with many traces, corner plots, many trace
//! panels). Text is written as SVG `<text>` elements, so no font files are needed.
//!
//! # Data that cannot be drawn
//! - NaN and infinite values are skipped; lines have a gap there.
//! - On a log axis, values that are not strictly positive are skipped.
//! - Constant data get a widened range (±10 %, or ±1 around zero, or ±half a decade).
//! - A figure with no drawable data at all is still written: labelled axes with
//!   "no data" in the middle.
//! - Inconsistent shapes (arrays that should be parallel but differ in length) are a
//!   [`FigureError::LengthMismatch`], never a panic.
//!
//! ```
//! use beadfit_report::figure::{lines, Axis, LineSeries, Unit};
//! let dir = tempfile::tempdir().unwrap();
//! let t: Vec<f64> = (0..100).map(|i| i as f64 * 3e-5).collect(); // s
//! let u: Vec<f64> = t.iter().map(|t| 1e-4 * (t / 1e-3).tanh()).collect(); // m
//! lines(
//!     &dir.path().join("u.svg"),
//!     "Impurity displacement",
//!     &Axis::new("Time", Unit::Millisecond),
//!     &Axis::new("Displacement", Unit::Micrometre),
//!     &[LineSeries::new("u23", t, u)],
//! )
//! .unwrap();
//! ```

mod axis;
mod band;
mod data;
mod error;
mod histogram;
mod lines;
mod mcmc;
mod render;
mod style;
mod waterfall;

#[cfg(test)]
mod tests;

pub use axis::{Axis, Scale, Unit};
pub use band::{points_with_band, Band, BandFigure, Curve, Observations};
pub use error::FigureError;
pub use histogram::histogram;
pub use lines::{lines, sweep, LineSeries, SweepSeries};
pub use mcmc::{corner, traces, CORNER_MAX_POINTS, MAX_PANEL_PARAMETERS};
pub use render::DEFAULT_SIZE;
pub use style::{colour_map, palette, Dash, LineStyle, Rgb, PALETTE};
pub use waterfall::{waterfall, WaterfallTrace};
