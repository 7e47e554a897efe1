//! How the data relate to the model: the likelihood of a study's protocol, built once
//! per study (when the study is loaded) and held by the fit, the
//! sampler, the predictive checks, leave-one-out and the design.
//!
//! - **One strike** (`[recordings] mode = "same_strike"`, the default): one forward solve
//!   at the parameters predicts every observation; the residuals
//!   `(predicted - observed) / sigma` are whitened by the observations' correlations
//!   (docs/model.md, "The experiment's protocol").
//! - **Each recording its own strike** (`mode = "per_recording"`, the paper's protocol):
//!   every recording's striker speed, frame phase and trigger delay are nuisances at their
//!   conditional mode, marginalized by Laplace's method ([`crate::recordings`]).
//!
//! Both answer the same questions (predictions, least-squares residuals, the log
//! likelihood with its derived draws); the callers do not branch on the protocol.

use serde::{Deserialize, Serialize};

use crate::recordings::{PerRecording, RecordingsConfig};
use beadfit_core::dataset::{Observation, Observations, Whitener};
use beadfit_model::forward::{ForwardError, ForwardModel, Sampling};
use beadfit_model::setup::Setup;

/// The likelihood of the observations given the predictions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Likelihood {
    /// Gaussian with the observations' sigmas (default).
    #[default]
    Gaussian,
    /// Student-t with `nu` degrees of freedom and scale sigma (robust to outliers).
    StudentT {
        /// Degrees of freedom (> 0).
        nu: f64,
    },
}

/// One strike predicts every observation (module docs).
#[derive(Debug, Clone)]
pub struct SameStrike {
    model: ForwardModel,
    observations: Vec<Observation>,
    /// Whitening of every row's standardized residual by the observations' correlations.
    whitener: Whitener,
}

/// How the data relate to the model (module docs): the protocol's likelihood.
#[derive(Debug, Clone)]
pub enum DataModel {
    /// One strike filmed everywhere.
    SameStrike(SameStrike),
    /// Each recording its own strike, its nuisances marginalized.
    PerRecording(PerRecording),
}

/// The likelihood's share of one log-density evaluation, besides the log density itself
/// (which [`DataModel::add_log_likelihood`] adds to its accumulator).
#[derive(Debug, Clone, Default)]
pub struct LikelihoodDraws {
    /// The prediction of every observation (per recording: at the draw's own speed,
    /// phase and trigger delay).
    pub predictions: Vec<f64>,
    /// Per recording: its striker speed, frame phase and trigger delay drawn from their
    /// conditional posterior (empty for one strike).
    pub recordings: Vec<[f64; 3]>,
    /// Per recording: its pointwise log likelihood (empty for one strike).
    pub log_lik: Vec<f64>,
}

impl DataModel {
    /// The data model of observations of `setup`, predicted from the values of `targets`
    /// (dotted setup paths), per recording when `recordings` is given.
    ///
    /// # Errors
    /// A model that cannot be built (a bad target, frame rate or window; a setup that
    /// breaks the striker-speed symmetry in per-recording mode).
    pub fn new(
        setup: Setup,
        targets: Vec<String>,
        observations: &Observations,
        sampling: Sampling,
        recordings: Option<&RecordingsConfig>,
    ) -> Result<DataModel, ForwardError> {
        Ok(match recordings {
            Some(config) => DataModel::PerRecording(PerRecording::new(
                setup,
                targets,
                observations,
                sampling,
                config.clone(),
            )?),
            None => DataModel::SameStrike(SameStrike {
                model: ForwardModel::new(setup, targets, observations, sampling)?,
                observations: observations.iter().copied().collect(),
                whitener: Whitener::new(observations, &(0..observations.len()).collect::<Vec<_>>()),
            }),
        })
    }

    /// The nominal setup (the parameters' values are those of the setup file).
    pub fn setup(&self) -> &Setup {
        match self {
            DataModel::SameStrike(s) => s.model.setup(),
            DataModel::PerRecording(pr) => pr.model().setup(),
        }
    }

    /// The per-recording likelihood, for what only recordings have (their speeds, plans
    /// and leave-one-recording-out); `None` for one strike.
    pub fn per_recording(&self) -> Option<&PerRecording> {
        match self {
            DataModel::PerRecording(pr) => Some(pr),
            DataModel::SameStrike(_) => None,
        }
    }

    /// The one-strike forward model; `None` per recording.
    pub fn same_strike(&self) -> Option<&ForwardModel> {
        match self {
            DataModel::SameStrike(s) => Some(&s.model),
            DataModel::PerRecording(_) => None,
        }
    }

    /// Predictions of every observation at the model inputs `x` (per recording at every
    /// recording's conditional mode, with each row's sigma multiplied by `sigma_scale`;
    /// empty: all 1).
    ///
    /// # Errors
    /// A failed simulation.
    pub fn predict(&self, x: &[f64], sigma_scale: &[f64]) -> Result<Vec<f64>, ForwardError> {
        match self {
            DataModel::SameStrike(s) => s.model.predict(x),
            DataModel::PerRecording(pr) => Ok(pr.predictions(&pr.evaluate(x, sigma_scale)?)),
        }
    }

    /// Number of least-squares residuals beyond the observations' (per recording: its
    /// speed and phase terms, [`PerRecording::n_extra_rows`]).
    pub fn n_extra_rows(&self) -> usize {
        match self {
            DataModel::SameStrike(_) => 0,
            DataModel::PerRecording(pr) => pr.n_extra_rows(),
        }
    }

    /// The least-squares residuals at `x`: for one strike, rows `rows` of the
    /// standardized residuals whitened by `whitener` (the rows' own); per recording,
    /// every row's profiled residuals and its recordings' extra rows (the sequential mode,
    /// which restricts rows, is refused there).
    ///
    /// # Errors
    /// A failed simulation.
    pub fn fit_residuals(
        &self,
        x: &[f64],
        rows: &[usize],
        whitener: &Whitener,
    ) -> Result<Vec<f64>, ForwardError> {
        match self {
            DataModel::SameStrike(s) => {
                let pred = s.model.predict(x)?;
                Ok(s.standardized_rows(&pred, rows, whitener))
            }
            DataModel::PerRecording(pr) => Ok(pr.fit_residuals(&pr.evaluate(x, &[])?)),
        }
    }

    /// Adds the log likelihood at the model inputs `x` to `lp`, with noise scales: row
    /// `i`'s sigma is multiplied by `scales[i]`, for the rows `scaled[i]` flags (1 for the
    /// others). `seed` keys the per-recording conditional draws (the draw's own point).
    ///
    /// The sum is accumulated in the order the terms are computed, so that the same
    /// point gives the same bits whichever caller asks.
    ///
    /// # Errors
    /// A failed simulation.
    pub fn add_log_likelihood(
        &self,
        lp: &mut f64,
        x: &[f64],
        scales: &[f64],
        scaled: &[bool],
        likelihood: Likelihood,
        seed: u64,
    ) -> Result<LikelihoodDraws, ForwardError> {
        match self {
            DataModel::PerRecording(pr) => {
                let eval = pr.evaluate(x, scales)?;
                *lp += pr.ln_likelihood(&eval);
                // The Gaussian normalization of a scaled sigma (constant otherwise).
                *lp -= scales.iter().map(|s| s.ln()).sum::<f64>();
                let recordings = pr.conditional_draws(&eval, x, seed);
                let log_lik = pr.pointwise_log_likelihood(&eval, scales);
                Ok(LikelihoodDraws {
                    predictions: pr.predictions_at(&eval, &recordings),
                    recordings,
                    log_lik,
                })
            }
            DataModel::SameStrike(s) => {
                let pred = s.model.predict(x)?;
                let mut z = Vec::with_capacity(pred.len());
                for (((o, &f), &scale), &is_scaled) in
                    s.observations.iter().zip(&pred).zip(scales).zip(scaled)
                {
                    z.push((f - o.value) / (o.sigma * scale));
                    if is_scaled {
                        *lp -= scale.ln();
                    }
                }
                // Correlated errors: -1/2 z^T R^-1 z (Student-t is refused with them).
                s.whitener.whiten(&mut z);
                for r in z {
                    *lp += match likelihood {
                        Likelihood::Gaussian => -0.5 * r * r,
                        Likelihood::StudentT { nu } => -0.5 * (nu + 1.0) * (r * r / nu).ln_1p(),
                    };
                }
                Ok(LikelihoodDraws {
                    predictions: pred,
                    ..LikelihoodDraws::default()
                })
            }
        }
    }

    /// Values a draw stores beyond the predictions: per recording its speed, phase,
    /// trigger delay and log likelihood (4 each); none for one strike.
    pub fn derived_len(&self) -> usize {
        self.per_recording()
            .map_or(0, |pr| 4 * pr.model().plans().len())
    }

    /// Prepares the per-recording inner searches for sampling near `x` (a fitted point;
    /// [`PerRecording::sample_near`]); nothing for one strike.
    pub fn sample_near(&mut self, x: &[f64]) {
        if let DataModel::PerRecording(pr) = self {
            pr.sample_near(x);
        }
    }
}

impl SameStrike {
    /// `(pred - obs) / sigma` of rows `rows`, whitened by `whitener`.
    fn standardized_rows(&self, pred: &[f64], rows: &[usize], whitener: &Whitener) -> Vec<f64> {
        let mut z: Vec<f64> = rows
            .iter()
            .map(|&i| {
                let o = &self.observations[i];
                (pred[i] - o.value) / o.sigma
            })
            .collect();
        whitener.whiten(&mut z);
        z
    }
}
