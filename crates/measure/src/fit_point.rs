//! A fitted point read back from a fit's fit.json, for the noise calibration on the
//! fitted model (`beadfit observe --at FIT`, [`crate::reduce::reduce_recordings_at_model`]):
//! the setup at the fit's estimates, and each recording's striker speed and time origin
//! (trigger delay plus frame phase) when the fit was per recording.

use std::path::{Path, PathBuf};

use beadfit_core::dataset::{Recording, Traces};
use beadfit_model::setup::{Setup, SetupError};

use crate::reduce::{model_traces, ReduceError};

/// Why a fit.json could not be read as a fitted point.
#[derive(Debug, thiserror::Error)]
pub enum FitPointError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a fit.json, or lacks a key.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An estimate could not be set on the setup.
    #[error("{path}: parameter {target} = {value}: {source}")]
    Parameter {
        /// The file.
        path: PathBuf,
        /// The parameter's target.
        target: String,
        /// Its estimate.
        value: f64,
        /// The setup's refusal.
        source: Box<SetupError>,
    },
}

/// A fitted point (see the module docs).
#[derive(Debug, Clone)]
pub struct FitPoint {
    /// The nominal setup at the fit's estimates.
    pub setup: Setup,
    /// Per recording: (name, striker speed m/s, time origin s).
    pub recordings: Vec<(String, f64, f64)>,
}

impl FitPoint {
    /// Reads `path` (a fit folder or its fit.json) onto the `nominal` setup.
    pub fn read(path: &Path, nominal: &Setup) -> Result<FitPoint, FitPointError> {
        let file = if path.is_dir() {
            path.join("fit.json")
        } else {
            path.to_path_buf()
        };
        let text = std::fs::read_to_string(&file).map_err(|source| FitPointError::Read {
            path: file.clone(),
            source,
        })?;
        let bad = |message: String| FitPointError::Format {
            path: file.clone(),
            message,
        };
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("not a fit.json: {e}")))?;
        let params = json["parameters"]
            .as_array()
            .ok_or_else(|| bad("no parameters array".into()))?;
        let mut setup = nominal.clone();
        for p in params {
            let (Some(target), Some(value)) = (p["target"].as_str(), p["estimate"].as_f64()) else {
                return Err(bad("a parameter without target and estimate".into()));
            };
            if target.starts_with("recording.") || target.starts_with("recordings.") {
                continue;
            }
            setup
                .set(target, value)
                .map_err(|source| FitPointError::Parameter {
                    path: file.clone(),
                    target: target.to_string(),
                    value,
                    source: Box::new(source),
                })?;
        }
        let mut recordings = Vec::new();
        for r in json["recordings"].as_array().into_iter().flatten() {
            let f = |key: &str| {
                r[key]
                    .as_f64()
                    .ok_or_else(|| bad(format!("a recording without {key}")))
            };
            let name = r["name"]
                .as_str()
                .ok_or_else(|| bad("a recording without a name".into()))?;
            recordings.push((
                name.to_string(),
                f("striker_velocity")?,
                f("trigger_delay_s")? + f("frame_phase")?,
            ));
        }
        Ok(FitPoint { setup, recordings })
    }

    /// The fitted model's noise-free traces of `rec`: at its own speed and origin when
    /// the fit was per recording (its clock starts at the first frame), else the
    /// fitted setup's strike with the clock at impact.
    pub fn model_traces(&self, rec: &Recording) -> Result<Traces, ReduceError> {
        match self.recordings.iter().find(|(n, _, _)| *n == rec.name) {
            Some((_, v, origin)) => {
                let mut setup = self.setup.clone();
                setup
                    .set("striker.velocity", *v)
                    .map_err(|e| ReduceError::Model(e.to_string()))?;
                let t0 = rec.traces.time_s().first().copied().unwrap_or(0.0);
                model_traces(&setup, &rec.traces, origin - t0)
            }
            None if self.recordings.is_empty() => model_traces(&self.setup, &rec.traces, 0.0),
            None => Err(ReduceError::NoModel(format!(
                "the fit has no recording {:?}: its data had no observation of it",
                rec.name
            ))),
        }
    }
}
