//! Simulation-based calibration of a study's posterior ([`crate::posterior::Posterior`]
//! sampled by the ensemble sampler), with the machinery of [`super::engine`]
//! (Talts et al. 2018, arXiv:1804.06788).
//!
//! A [`StudyModel`] turns a study into a generative model: `theta` is drawn from the
//! study's priors (truncated to its bounds), the forward model predicts every observation
//! of the study at `theta` (noise-free), and Gaussian noise with each observation's sigma
//! (as in the study's observations file) and their correlations (its correlations file,
//! if any) is added. The posterior of those observations is
//! the study's [`Posterior`] with the study's likelihood, and its ensembles start as the
//! study's `[sample] init` says: from prior draws, or from draws of the Laplace
//! approximation at the least-squares fit of the simulated data, as a study starts (the fit
//! sees only the data, never `theta`).
//!
//! *Unsimulable draws.* Where the forward model fails (a diverged simulation, or a pulse
//! not found at an observed contact), the posterior rejects the point, so its support is
//! the prior's support minus those points. To keep prior and posterior consistent, a prior
//! draw whose simulation fails is re-drawn (up to [`MAX_PRIOR_ATTEMPTS`] times): SBC then
//! checks the posterior of the prior restricted to the simulable region, which is what the
//! sampler targets.

use rand::Rng;
use rand_distr::StandardNormal;

use crate::calibrate::fit::{run_fit, FitError};
use crate::calibrate::study::Study;
use crate::posterior::{
    gaussian_draw, laplace_start, InitKind, Posterior, PosteriorError, SampleSettings,
};
use crate::prior::Prior;
use crate::sample::SampleRng;
use crate::sbc::engine::{ModelError, Replication, SbcModel, Start};
use crate::transform::Transform;
use beadfit_model::forward::ForwardModel;

/// Most prior draws tried for one replication before it fails.
pub const MAX_PRIOR_ATTEMPTS: usize = 100;

/// A study as a generative model for SBC.
pub struct StudyModel {
    study: Study,
    model: ForwardModel,
    priors: Vec<Prior>,
    transforms: Vec<Transform>,
    settings: SampleSettings,
    /// The observations' correlations, to draw correlated noise.
    coloring: beadfit_core::dataset::Whitener,
}

impl StudyModel {
    /// The generative model of `study`: its priors, forward model, observation sigmas and
    /// `[sample]` table (likelihood and init; the run configuration is the SBC's).
    pub fn new(study: &Study) -> Result<Self, PosteriorError> {
        let settings = SampleSettings::from_study(study)?;
        let post = Posterior::new(study, settings.likelihood)?;
        let model = study
            .forward_model()
            .map_err(|e| FitError::Study(Box::new(e)))?;
        Ok(Self {
            study: study.clone(),
            model,
            priors: study.parameters.iter().map(|p| p.prior.clone()).collect(),
            transforms: post.transforms().to_vec(),
            coloring: beadfit_core::dataset::Whitener::new(
                &study.observations,
                &(0..study.observations.len()).collect::<Vec<_>>(),
            ),
            settings,
        })
    }

    /// Draws `theta` from the priors and the noise-free predictions there, re-drawing
    /// `theta` where the forward model fails.
    fn draw_simulable(&self, rng: &mut SampleRng) -> Result<(Vec<f64>, Vec<f64>), String> {
        let mut last = String::new();
        for _ in 0..MAX_PRIOR_ATTEMPTS {
            let theta: Vec<f64> = self.priors.iter().map(|p| p.sample(rng)).collect();
            match self.model.predict(&theta) {
                Ok(pred) => return Ok((theta, pred)),
                Err(e) if e.is_recoverable() => last = e.to_string(),
                Err(e) => return Err(e.to_string()),
            }
        }
        Err(format!(
            "no simulable prior draw in {MAX_PRIOR_ATTEMPTS} attempts (last: {last})"
        ))
    }
}

impl SbcModel for StudyModel {
    type Density = Posterior;

    fn names(&self) -> Vec<String> {
        self.study.targets()
    }

    fn replicate(&self, rng: &mut SampleRng) -> Result<Replication<Posterior>, ModelError> {
        let (theta, pred) = self.draw_simulable(rng)?;
        // Noise with the observations' correlations: sigma * (L e), e standard normal.
        let mut e: Vec<f64> = (0..pred.len())
            .map(|_| rng.sample::<f64, _>(StandardNormal))
            .collect();
        self.coloring.color(&mut e);
        let noisy: Vec<f64> = self
            .study
            .observations
            .iter()
            .zip(&pred)
            .zip(&e)
            .map(|((o, &f), &e)| f + o.sigma * e)
            .collect();
        // Same rows, recordings and sigmas; simulated values.
        let simulated = self
            .study
            .observations
            .with_values(&noisy)
            .map_err(|e| format!("simulated observations: {e}"))?;
        let study = self
            .study
            .with_observations(simulated)
            .map_err(|e| format!("simulated observations: {e}"))?;
        let density = Posterior::new(&study, self.settings.likelihood)?;
        let start = match self.settings.init {
            InitKind::Fit => fit_start(&study, &density).unwrap_or_else(|| self.prior_start()),
            InitKind::Prior => self.prior_start(),
        };
        Ok(Replication {
            truth: theta,
            density,
            start,
        })
    }
}

impl StudyModel {
    fn prior_start(&self) -> Start {
        let priors = self.priors.clone();
        let transforms = self.transforms.clone();
        Start::Draw(Box::new(move |rng: &mut SampleRng| {
            priors
                .iter()
                .zip(&transforms)
                .map(|(p, t)| t.to_internal(p.sample(rng)).unwrap_or(0.0))
                .collect()
        }))
    }
}

/// Draws of the Laplace approximation at the least-squares fit of `study`'s data, in the
/// posterior's unconstrained space, as the studies start ([`crate::posterior`]'s
/// `laplace_start`; `None` if the fit fails). The fit sees only the data, never `theta`.
fn fit_start(study: &Study, post: &Posterior) -> Option<Start> {
    let fit = run_fit(study).ok()?;
    let (mean, factor) = laplace_start(&fit, post, study, &[]);
    Some(Start::Draw(Box::new(gaussian_draw(mean, factor))))
}
