//! Studies end to end: `beadfit study`, `beadfit report`, `beadfit reproduce`.
//!
//! A calibration study (a [`Study`] file) runs the least-squares fit and the posterior
//! sampler; their raw outputs (CmdStan draws, checkpoints, fit residuals) go to
//! `runs/<name>/`, which is not kept in the repository. What a report needs is gathered
//! into `reports/<name>/results.json` ([`StudyResults`]: the fit, the posterior summary,
//! thinned draws for the corner and trace plots, the posterior-predictive quantiles of
//! every observation), and `reports/<name>/report.md` with its SVG figures is rendered
//! from that file alone plus the study's inputs (setup, traces, truth, the paper's
//! numbers) ([`render`]). `beadfit report DIR` re-renders a report from `results.json`.
//!
//! A sweep study (a file with a `[sweep]` table) runs the impurity-size sweep
//! ([`crate::sweep`]) into `reports/<name>/` and writes its report.
//!
//! `beadfit reproduce` runs every `studies/*.toml` and writes `reports/index.md`;
//! `--quick` shortens every run (sampler and sweep) for the test suite.

mod paper;
mod render;
mod results;
mod run;

pub use paper::{published_rows, PublishedRow};
pub use render::render;
pub use results::{PredictiveRow, StudyResults, RESULTS_FILE};
pub use run::{
    render_dir, reproduce, run_study, ReproduceSummary, StudyKind, StudyOptions, StudyOutcome,
};

use std::path::PathBuf;

/// A failed study, report or reproduction.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The study file.
    #[error(transparent)]
    Study(#[from] crate::calibrate::study::StudyError),
    /// The fit.
    #[error(transparent)]
    Fit(#[from] crate::calibrate::fit::FitError),
    /// The sampler.
    #[error(transparent)]
    Posterior(#[from] crate::posterior::PosteriorError),
    /// The sweep.
    #[error(transparent)]
    Sweep(#[from] crate::sweep::SweepError),
    /// Reading the draws back.
    #[error(transparent)]
    Storage(#[from] crate::sample::StorageError),
    /// A figure.
    #[error(transparent)]
    Figure(#[from] crate::figure::FigureError),
    /// Writing outputs.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A setup.
    #[error(transparent)]
    Setup(#[from] crate::setup::SetupError),
    /// A dataset (traces, observations).
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// A simulation for a figure.
    #[error(transparent)]
    Simulation(#[from] crate::simulate::SimulationError),
    /// A file that cannot be read.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}
