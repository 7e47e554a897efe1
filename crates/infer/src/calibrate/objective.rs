//! The least-squares objective of a study: residuals `(simulated - observed) / sigma` for
//! every observation (simulated through the same sampling operator as the measurement,
//! see [`beadfit_model::forward`]), plus optional prior residuals, in a well-scaled internal
//! parameter space.
//!
//! Internal space: `y = ln x` for log-scaled parameters (moduli), `y = (x - start) / s`
//! otherwise, with `s` the prior's standard deviation (or a quarter of the bounds' width,
//! or |start|). The box bounds are mapped to the internal space, so the solver's bounds
//! are the user's bounds.
//!
//! Prior residuals (a penalized, MAP fit): normal and truncated normal
//! `(x - mean) / sd`, lognormal `(ln x - ln median) / sigma`, half-normal `x / sd`;
//! uniform priors add none.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::calibrate::solver::{Bounds, EvalFailure, ResidualProblem, SolverError, Vector};
use crate::calibrate::study::{Parameter, Study};
use crate::data_model::DataModel;
use crate::prior::PriorSpec;
use crate::recordings::{Evaluation as RecordingsEvaluation, PerRecording};
use crate::transform::{Scaling, Transform};
use beadfit_core::dataset::{Observation, Observations, Whitener};
use beadfit_model::forward::ForwardError;

/// A failed evaluation of the objective.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ObjectiveError(#[from] pub ForwardError);

impl EvalFailure for ObjectiveError {
    fn is_recoverable(&self) -> bool {
        self.0.is_recoverable()
    }
}

/// `(f - y) / sigma` of observation `o` at prediction `f`.
fn standardized(o: &Observation, f: f64) -> f64 {
    (f - o.value) / o.sigma
}

/// The internal-space transform of a parameter for the least-squares fit.
pub fn fit_transform(p: &Parameter) -> Transform {
    match p.scaling {
        Scaling::Log => Transform::Log,
        Scaling::Linear => {
            let [lo, hi] = p.bounds;
            let scale = p
                .prior
                .sd()
                .filter(|s| s.is_finite() && *s > 0.0)
                .or_else(|| (lo.is_finite() && hi.is_finite()).then_some(0.25 * (hi - lo)))
                .unwrap_or_else(|| p.start.abs().max(1e-12));
            // Validated inputs: the start is finite and the scale > 0.
            Transform::affine(p.start, scale).unwrap_or(Transform::Affine {
                centre: p.start,
                scale: 1.0,
            })
        }
    }
}

fn to_internal(t: &Transform, x: f64) -> f64 {
    match t {
        Transform::Log if x <= 0.0 => f64::NEG_INFINITY,
        _ => t.to_internal(x).unwrap_or(if x > 0.0 {
            f64::INFINITY
        } else {
            f64::NEG_INFINITY
        }),
    }
}

/// A prior as a Gaussian residual, if it is informative.
pub fn prior_residual(spec: &PriorSpec, x: f64) -> Option<f64> {
    match *spec {
        PriorSpec::Uniform {} => None,
        PriorSpec::Normal { mean, sd } => Some((x - mean) / sd),
        PriorSpec::TruncatedNormal { mean, sd, .. } => Some((x - mean) / sd),
        PriorSpec::LogNormal { median, sigma } => {
            Some((x.max(f64::MIN_POSITIVE).ln() - median.ln()) / sigma)
        }
        PriorSpec::HalfNormal { sd } => Some(x / sd),
    }
}

/// The study's objective, optionally restricted to a subset of parameters and
/// observations (the sequential mode's stages).
pub struct Objective {
    /// How the data relate to the model (the study's, [`DataModel`]).
    data: DataModel,
    params: Vec<Parameter>,
    transforms: Vec<Transform>,
    prior_residuals: bool,
    free: Vec<usize>,
    rows: Vec<usize>,
    /// The observations with their correlations (for the whitening of a subset).
    all: Observations,
    /// Whitening of the selected rows' standardized residuals.
    whitener: Whitener,
    fixed: Vec<f64>,
    evaluations: AtomicU64,
    failures: AtomicU64,
}

impl Objective {
    /// The full objective of a study (all parameters, all observations).
    pub fn new(study: &Study) -> Result<Objective, crate::calibrate::study::StudyError> {
        let params = study.parameters.clone();
        let transforms: Vec<Transform> = params.iter().map(fit_transform).collect();
        let fixed = params
            .iter()
            .zip(&transforms)
            .map(|(p, t)| to_internal(t, p.start))
            .collect();
        Ok(Objective {
            data: study.data_model().clone(),
            free: (0..params.len()).collect(),
            rows: (0..study.observations.len()).collect(),
            all: study.observations.clone(),
            whitener: Whitener::new(
                &study.observations,
                &(0..study.observations.len()).collect::<Vec<_>>(),
            ),
            params,
            transforms,
            prior_residuals: study.spec.fit.prior_residuals,
            fixed,
            evaluations: AtomicU64::new(0),
            failures: AtomicU64::new(0),
        })
    }

    /// Restricts the fit to parameters `free` and observation rows `rows`; the other
    /// parameters stay at the internal values `fixed` (all parameters, internal space).
    pub fn restrict(&mut self, free: Vec<usize>, rows: Vec<usize>, fixed: Vec<f64>) {
        self.free = free;
        self.whitener = Whitener::new(&self.all, &rows);
        self.rows = rows;
        self.fixed = fixed;
    }

    /// The transforms (internal space), one per parameter.
    pub fn transforms(&self) -> &[Transform] {
        &self.transforms
    }

    /// The parameters.
    pub fn parameters(&self) -> &[Parameter] {
        &self.params
    }

    /// The observations.
    pub fn observations(&self) -> &[Observation] {
        self.all.as_slice()
    }

    /// How the data relate to the model.
    pub fn data_model(&self) -> &DataModel {
        &self.data
    }

    /// Internal values of all parameters at external values `x`.
    pub fn internal(&self, x: &[f64]) -> Vec<f64> {
        self.transforms
            .iter()
            .zip(x)
            .map(|(t, &v)| to_internal(t, v))
            .collect()
    }

    /// External values of all parameters at internal values `y`.
    pub fn external(&self, y: &[f64]) -> Vec<f64> {
        self.transforms
            .iter()
            .zip(y)
            .map(|(t, &v)| t.to_external(v))
            .collect()
    }

    /// Internal values of all parameters when the free ones are `y_free`.
    pub fn full_internal(&self, y_free: &[f64]) -> Vec<f64> {
        let mut y = self.fixed.clone();
        for (&j, &v) in self.free.iter().zip(y_free) {
            y[j] = v;
        }
        y
    }

    /// The box bounds of the free parameters in the internal space.
    pub fn bounds(&self) -> Result<Bounds, SolverError> {
        let (lo, hi): (Vec<f64>, Vec<f64>) = self
            .free
            .iter()
            .map(|&j| {
                let t = &self.transforms[j];
                let [a, b] = self.params[j].bounds;
                (to_internal(t, a), to_internal(t, b))
            })
            .unzip();
        Bounds::new(lo, hi)
    }

    /// Number of residuals that come from priors.
    fn n_prior(&self) -> usize {
        if !self.prior_residuals {
            return 0;
        }
        self.free
            .iter()
            .filter(|&&j| {
                prior_residual(self.params[j].prior.spec(), self.params[j].start).is_some()
            })
            .count()
    }

    /// Predicted values of all observations at external parameter values `x` (in
    /// `per_recording` mode, at every recording's conditional mode).
    pub fn predict(&self, x: &[f64]) -> Result<Vec<f64>, ForwardError> {
        self.data.predict(x, &[])
    }

    /// Whether informative priors are residuals ([`crate::calibrate::study::FitSettings::prior_residuals`]).
    pub fn prior_residuals(&self) -> bool {
        self.prior_residuals
    }

    /// The per-recording likelihood, in `per_recording` mode.
    pub fn per_recording(&self) -> Option<&PerRecording> {
        self.data.per_recording()
    }

    /// Every recording's conditional mode at `x`, in `per_recording` mode.
    pub fn recordings_at(&self, x: &[f64]) -> Option<Result<RecordingsEvaluation, ForwardError>> {
        self.data.per_recording().map(|pr| pr.evaluate(x, &[]))
    }

    /// Forward evaluations so far (and how many failed).
    pub fn evaluations(&self) -> (u64, u64) {
        (
            self.evaluations.load(Ordering::Relaxed),
            self.failures.load(Ordering::Relaxed),
        )
    }

    /// Data residuals of the selected rows from predictions: `(pred - obs) / sigma`,
    /// whitened by the rows' correlations ([`Whitener`]; unchanged without).
    pub fn data_residuals(&self, pred: &[f64]) -> Vec<f64> {
        let mut z: Vec<f64> = self
            .rows
            .iter()
            .map(|&i| standardized(&self.all.as_slice()[i], pred[i]))
            .collect();
        self.whitener.whiten(&mut z);
        z
    }

    /// The data chi-square of predictions of every row: the sum of squares of the
    /// whitened residuals (`z^T R^{-1} z`).
    pub fn chi_square_of(&self, pred: &[f64]) -> f64 {
        let rows: Vec<usize> = (0..self.all.len()).collect();
        let mut z: Vec<f64> = self
            .all
            .iter()
            .zip(pred)
            .map(|(o, &f)| standardized(o, f))
            .collect();
        Whitener::new(&self.all, &rows).whiten(&mut z);
        z.iter().map(|r| r * r).sum()
    }
}

impl ResidualProblem for Objective {
    type Error = ObjectiveError;

    fn n_params(&self) -> usize {
        self.free.len()
    }

    fn n_residuals(&self) -> usize {
        self.rows.len() + self.data.n_extra_rows() + self.n_prior()
    }

    fn residuals(&self, y_free: &Vector) -> Result<Vector, ObjectiveError> {
        let y = self.full_internal(y_free.as_slice());
        let x = self.external(&y);
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        let failed = |_: &ForwardError| {
            self.failures.fetch_add(1, Ordering::Relaxed);
        };
        let mut r = self
            .data
            .fit_residuals(&x, &self.rows, &self.whitener)
            .inspect_err(failed)?;
        if self.prior_residuals {
            for &j in &self.free {
                if let Some(v) = prior_residual(self.params[j].prior.spec(), x[j]) {
                    r.push(v);
                }
            }
        }
        Ok(Vector::from_vec(r))
    }

    fn typical_magnitude(&self, _index: usize) -> f64 {
        1.0
    }
}
