//! Studies end to end: `beadfit study`, `beadfit report`, `beadfit reproduce`.
//!
//! A calibration study (a [`Study`](beadfit_infer::calibrate::study::Study) file) runs the
//! least-squares fit and the posterior sampler; their raw outputs (CmdStan draws,
//! checkpoints, fit residuals) go to `runs/<name>/`, which is not kept in the repository.
//! What a report needs is gathered into `reports/<name>/results.json` ([`StudyResults`]:
//! the fit, the posterior summary, thinned draws for the corner and trace plots, the
//! posterior-predictive quantiles of every observation), and `reports/<name>/report.md`
//! with its SVG figures is rendered from that file alone plus the study's inputs (setup,
//! traces, truth, the paper's numbers) ([`render`]). `beadfit report DIR` re-renders a
//! report from `results.json`.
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
pub use render::{headline, render};
pub use results::{PredictiveRow, StudyResults, RESULTS_FILE};
pub use run::{
    merge_reproduce_shards, render_dir, reproduce, reproduce_shard, run_study, ReproduceShard,
    ReproduceSummary, StudyKind, StudyOptions, StudyOutcome,
};

use std::path::PathBuf;

/// A failed study, report or reproduction.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The study file.
    #[error(transparent)]
    Study(Box<beadfit_infer::calibrate::study::StudyError>),
    /// The fit.
    #[error(transparent)]
    Fit(Box<beadfit_infer::calibrate::fit::FitError>),
    /// The sampler.
    #[error(transparent)]
    Posterior(Box<beadfit_infer::posterior::PosteriorError>),
    /// The sweep.
    #[error(transparent)]
    Sweep(Box<crate::sweep::SweepError>),
    /// Reading the draws back.
    #[error(transparent)]
    Storage(Box<beadfit_infer::sample::StorageError>),
    /// A figure.
    #[error(transparent)]
    Figure(Box<crate::figure::FigureError>),
    /// Writing outputs.
    #[error(transparent)]
    Output(Box<beadfit_core::output::OutputError>),
    /// A setup.
    #[error(transparent)]
    Setup(Box<beadfit_model::setup::SetupError>),
    /// A dataset (traces, observations).
    #[error(transparent)]
    Dataset(Box<beadfit_core::dataset::DatasetError>),
    /// A simulation for a figure.
    #[error(transparent)]
    Simulation(Box<beadfit_model::simulate::SimulationError>),
    /// A file that cannot be read.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl From<beadfit_infer::calibrate::study::StudyError> for ReportError {
    fn from(e: beadfit_infer::calibrate::study::StudyError) -> Self {
        ReportError::Study(Box::new(e))
    }
}

impl From<beadfit_infer::calibrate::fit::FitError> for ReportError {
    fn from(e: beadfit_infer::calibrate::fit::FitError) -> Self {
        ReportError::Fit(Box::new(e))
    }
}

impl From<beadfit_infer::posterior::PosteriorError> for ReportError {
    fn from(e: beadfit_infer::posterior::PosteriorError) -> Self {
        ReportError::Posterior(Box::new(e))
    }
}

impl From<crate::sweep::SweepError> for ReportError {
    fn from(e: crate::sweep::SweepError) -> Self {
        ReportError::Sweep(Box::new(e))
    }
}

impl From<beadfit_model::setup::SetupError> for ReportError {
    fn from(e: beadfit_model::setup::SetupError) -> Self {
        ReportError::Setup(Box::new(e))
    }
}

impl From<beadfit_core::dataset::DatasetError> for ReportError {
    fn from(e: beadfit_core::dataset::DatasetError) -> Self {
        ReportError::Dataset(Box::new(e))
    }
}

impl From<beadfit_model::simulate::SimulationError> for ReportError {
    fn from(e: beadfit_model::simulate::SimulationError) -> Self {
        ReportError::Simulation(Box::new(e))
    }
}

impl From<beadfit_infer::sample::StorageError> for ReportError {
    fn from(e: beadfit_infer::sample::StorageError) -> Self {
        ReportError::Storage(Box::new(e))
    }
}

impl From<crate::figure::FigureError> for ReportError {
    fn from(e: crate::figure::FigureError) -> Self {
        ReportError::Figure(Box::new(e))
    }
}

impl From<beadfit_core::output::OutputError> for ReportError {
    fn from(e: beadfit_core::output::OutputError) -> Self {
        ReportError::Output(Box::new(e))
    }
}
