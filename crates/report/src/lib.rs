//! # beadfit-report: what a user reads
//!
//! The top layer:
//! - [`figure`]: SVG figures (lines, bands, histograms, corner and trace plots,
//!   waterfalls);
//! - [`report`]: a study run end to end (fit, posterior, report.md with figures,
//!   results.json) and `reproduce`;
//! - [`sweep`]: the impurity-size sweep of transient breathers (the paper's Fig. 11);
//! - [`planning`]: `beadfit design`, planning which recordings to make.
//!
//! It builds on every layer below.

pub mod figure;
pub mod planning;
pub mod report;
pub mod sweep;
