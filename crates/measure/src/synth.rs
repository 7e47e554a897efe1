//! Virtual experiments (`beadfit synth SETUP.toml --out DATASET_DIR`): simulate a setup,
//! then measure it as the paper's rig would, so every step of the measurement is tested
//! against known truth.
//!
//! Two protocols: one strike filmed at every interface at once (the default, below),
//! and the paper's, one strike per interface with its own speed, trigger delay and
//! frame phase (`--protocol per-interface`, [`synthesize_per_interface`]).
//!
//! 1. The striker speed is drawn from a normal distribution around the setup's nominal
//!    value (sd `velocity_sd`, default 0.10 m/s: the paper's 1.49 +- 0.10 m/s steel,
//!    1.29 +- 0.11 m/s PTFE) unless `velocity_sd = 0` (fixed).
//! 2. The chain is simulated at the truth and sampled at four times the frame rate.
//! 3. Every interface n = 1..N-1 (beads n and n+1) is filmed in its own recording by
//!    the virtual camera ([`crate::camera`]): the frames are rendered with the
//!    paper's optics and noise, and the edges extracted ([`crate::edge`]).
//! 4. traces.csv holds one column per bead: bead 1 from interface 1 (left bead), bead
//!    i >= 2 from interface i - 1 (right bead) — the first recording that shows it, the
//!    same rule `beadfit observe --same-strike` uses to merge several traces files of one
//!    strike.
//! 5. observations.csv is `beadfit observe` of traces.csv ([`crate::reduce`]).
//!
//! Everything is drawn from one seed: interface n's camera noise uses the ChaCha8 stream
//! `n`, the striker speed stream 0, so the dataset is reproducible.

use beadfit_model::chain::Chain;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::camera::{Camera, CameraError, CameraSettings, InterfaceGeometry};
use crate::displacement::DisplacementTraces;
use crate::edge::{extract_displacements, EdgeError, ExtractionSettings};
use crate::frames::{write_frames, FrameFileFormat, FrameIoError};
use crate::reduce::{reduce, ReduceError, ReduceSettings};
use beadfit_core::dataset::{
    write_observations_with_correlations, write_traces, DatasetError, Observation, Traces,
    TracesError,
};
use beadfit_core::output::{write_file_atomic, write_json_atomic, AtomicDir, OutputError};
use beadfit_model::forward::{ForwardModel, Sampling};
use beadfit_model::setup::{Setup, SetupError};
use beadfit_model::simulate::{simulate_forces, SimulationError, SimulationSettings};

mod per_interface;
pub use per_interface::{
    plan_strikes, read_plan, recording_name, synthesize_per_interface, write_per_interface_dataset,
    PerInterfaceDataset, PerInterfaceSettings, PerInterfaceTruth, PlanName, PlannedStrike,
    Protocol, RecordingTruth, DEFAULT_TRIGGER_FORCE, REPEAT_STREAM_STRIDE, STRIKE_STREAM,
};

/// Settings of a virtual experiment. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthSettings {
    /// Seed of every random draw. Default 1.
    pub seed: u64,
    /// Standard deviation of the striker speed around the nominal value, m/s; 0 keeps
    /// it fixed. Default 0.10.
    pub velocity_sd: f64,
    /// The camera (paper's defaults).
    pub camera: CameraSettings,
    /// Edge extraction (paper's defaults).
    pub extraction: ExtractionSettings,
    /// Reduction to observations.
    pub reduce: ReduceSettings,
    /// Write the frames (PNG) into `frames/interface_NN/`. Default false.
    pub write_frames: bool,
    /// How the interfaces are filmed: one strike for all (default, [`synthesize`]) or
    /// one strike per interface ([`synthesize_per_interface`]). Left out of truth.json
    /// when it is the default.
    #[serde(skip_serializing_if = "Protocol::is_same_strike")]
    pub protocol: Protocol,
}

impl Default for SynthSettings {
    fn default() -> Self {
        SynthSettings {
            seed: 1,
            velocity_sd: 0.10,
            camera: CameraSettings::default(),
            extraction: ExtractionSettings::default(),
            reduce: ReduceSettings::default(),
            write_frames: false,
            protocol: Protocol::SameStrike,
        }
    }
}

/// A failed virtual experiment.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The setup.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The simulation.
    #[error(transparent)]
    Simulation(#[from] SimulationError),
    /// The camera.
    #[error("camera: {0}")]
    Camera(#[from] CameraError),
    /// Edge extraction of interface `interface`.
    #[error("interface {interface}: {source}")]
    Edge {
        /// The interface.
        interface: usize,
        /// The cause.
        source: EdgeError,
    },
    /// Frames could not be written.
    #[error(transparent)]
    Frames(#[from] FrameIoError),
    /// Traces could not be assembled.
    #[error(transparent)]
    Traces(#[from] TracesError),
    /// The reduction.
    #[error(transparent)]
    Reduce(#[from] ReduceError),
    /// Writing the dataset.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Writing the dataset.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// A bad setting.
    #[error("{0}")]
    Settings(String),
}

/// truth.json of a virtual experiment.
#[derive(Debug, Clone, Serialize)]
pub struct Truth {
    /// beadfit version.
    pub beadfit_version: &'static str,
    /// The seed.
    pub seed: u64,
    /// The striker speed used, m/s.
    pub striker_velocity: f64,
    /// The nominal striker speed of setup.toml, m/s.
    pub nominal_striker_velocity: f64,
    /// Every numeric material and damping field of the true setup, by target path.
    pub parameters: Vec<(String, f64)>,
    /// The noise-free observations (the truth sampled by the camera without noise),
    /// same kinds and indices as observations.csv.
    pub noise_free_observations: Vec<Observation>,
    /// Observations the noisy data gave that the noise-free truth does not have (e.g. a
    /// noise bump taken for a pulse at a contact the wave has not reached yet).
    pub spurious_observations: Vec<Observation>,
    /// Estimated displacement noise per bead (bead, m).
    pub displacement_noise_m: Vec<(usize, f64)>,
    /// Contacts left out because their pulse merged with the wall reflection.
    pub merged_contacts: Vec<usize>,
    /// The effective settings.
    pub settings: SynthSettings,
}

/// A virtual experiment in memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The measured traces.
    pub traces: Traces,
    /// The observations.
    pub observations: beadfit_core::dataset::Observations,
    /// The truth.
    pub truth: Truth,
    /// Per-interface recordings (when frames were kept).
    pub frames: Vec<(usize, Vec<crate::frame::Frame>)>,
    /// Per-interface extracted traces.
    pub interface_traces: Vec<(usize, DisplacementTraces)>,
}

/// Every numeric material and damping field of a setup, by target path.
pub fn material_parameters(setup: &Setup) -> Vec<(String, f64)> {
    let spec = setup.spec();
    let mut v = Vec::new();
    for m in &spec.materials {
        v.push((
            format!("material.{}.youngs_modulus", m.name),
            m.youngs_modulus,
        ));
        v.push((format!("material.{}.density", m.name), m.density));
        v.push((
            format!("material.{}.poisson_ratio", m.name),
            m.poisson_ratio,
        ));
    }
    for d in &spec.dampings {
        for (name, value) in [
            ("alpha", d.alpha),
            ("gamma", d.gamma),
            ("ratio", d.ratio),
            ("tau", d.tau),
        ] {
            if let Some(x) = value {
                v.push((format!("damping.{}.{}.{name}", d.pair[0], d.pair[1]), x));
            }
        }
    }
    v.push(("striker.velocity".into(), spec.striker.velocity));
    v
}

/// Largest memory the rendered frames of a virtual experiment may take, bytes (4 GB).
pub const MAX_FRAME_BYTES: f64 = 4e9;

/// Refuses a virtual experiment whose frames would take more than [`MAX_FRAME_BYTES`]
/// before any is rendered: one recording of `simulation.duration` at the camera's frame
/// rate per interface, 2 bytes per pixel, all interfaces' recordings kept with
/// `write_frames`, one at a time otherwise.
fn check_frame_memory(
    setup: &Setup,
    settings: &SynthSettings,
    interfaces: usize,
) -> Result<(), SynthError> {
    let c = &settings.camera;
    let duration = setup.spec().simulation.duration;
    let frames = (duration * c.frame_rate_hz).floor() + 1.0;
    let kept = if settings.write_frames {
        interfaces as f64
    } else {
        1.0
    };
    let bytes = frames * kept * (c.width as f64) * (c.height as f64) * 2.0;
    if bytes > MAX_FRAME_BYTES {
        return Err(SynthError::Settings(format!(
            "{}: simulation.duration = {duration:e} s: {frames:e} frames per interface at \
             {} frames/s, {} kept ({} interfaces{}), about {} of {}x{} 16-bit frames; at \
             most {}",
            setup.path().display(),
            c.frame_rate_hz,
            if settings.write_frames {
                "all"
            } else {
                "one recording"
            },
            interfaces,
            if settings.write_frames {
                ", --frames"
            } else {
                ""
            },
            beadfit_core::output::format_bytes(bytes),
            c.width,
            c.height,
            beadfit_core::output::format_bytes(MAX_FRAME_BYTES)
        )));
    }
    Ok(())
}

/// Runs a virtual experiment of `nominal` (see the module docs): one strike filmed at
/// every interface. The paper's protocol, one strike per interface, is
/// [`synthesize_per_interface`].
pub fn synthesize(nominal: &Setup, settings: &SynthSettings) -> Result<Dataset, SynthError> {
    if !settings.protocol.is_same_strike() {
        return Err(SynthError::Settings(
            "synthesize films one strike; use synthesize_per_interface for the per-interface protocol"
                .into(),
        ));
    }
    if !(settings.velocity_sd.is_finite() && settings.velocity_sd >= 0.0) {
        return Err(SynthError::Settings(format!(
            "velocity_sd = {} must be finite and >= 0",
            settings.velocity_sd
        )));
    }
    settings.camera.validate()?;
    let rate = settings.camera.frame_rate_hz;
    let v_nom = nominal.spec().striker.velocity;
    let mut rng0 = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
    let v_true = if settings.velocity_sd > 0.0 {
        let d = Normal::new(v_nom, settings.velocity_sd)
            .map_err(|e| SynthError::Settings(e.to_string()))?;
        // Redraw a non-physical (<= 0) speed; with the paper's scatter this never happens.
        (0..100)
            .map(|_| d.sample(&mut rng0))
            .find(|v| *v > 0.0)
            .unwrap_or(v_nom)
    } else {
        v_nom
    };
    let mut truth_setup = nominal.clone();
    truth_setup.set("striker.velocity", v_true)?;
    let chain = Chain::from_setup(&truth_setup)?;
    let n = chain.len();
    let sim = SimulationSettings {
        output_interval: 0.25 / rate,
        ..truth_setup.spec().simulation
    };
    let rec = simulate_forces(&chain, &sim)?;
    let time: Vec<f64> = (0..rec.samples())
        .map(|j| j as f64 * rec.interval)
        .collect();
    let extraction = ExtractionSettings {
        frame_rate_hz: rate,
        pixel_size_m: settings.camera.pixel_size_m,
        ..settings.extraction.clone()
    };
    check_frame_memory(nominal, settings, n - 1)?;
    let mut interface_traces = Vec::with_capacity(n - 1);
    let mut frames_kept = Vec::new();
    for iface in 1..n {
        let truth_pair = DisplacementTraces::new(
            time.clone(),
            // `simulate_forces` records the displacements.
            rec.displacement_series(iface - 1).unwrap_or_default(),
            rec.displacement_series(iface).unwrap_or_default(),
        )
        .map_err(|e| SynthError::Settings(e.to_string()))?;
        let camera = Camera::new(
            settings.camera.clone(),
            InterfaceGeometry {
                radius_left_m: chain.radius[iface - 1],
                radius_right_m: chain.radius[iface],
            },
        )?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
        rng.set_stream(iface as u64);
        let recording = camera.render_sequence(&truth_pair, &mut rng)?;
        let measured = extract_displacements(&recording.frames, &extraction).map_err(|source| {
            SynthError::Edge {
                interface: iface,
                source,
            }
        })?;
        if settings.write_frames {
            frames_kept.push((iface, recording.frames));
        }
        interface_traces.push((iface, measured));
    }
    let traces = merge_interfaces(&interface_traces, n)?;
    let reduced = reduce(&traces, nominal, &settings.reduce)?;
    // Noise-free observations: the truth through the camera's sampling, no noise.
    let model = ForwardModel::new(
        truth_setup.clone(),
        vec![],
        &reduced.observations,
        Sampling { frame_rate: rate },
    )
    .map_err(|e| SynthError::Settings(e.to_string()))?;
    let sim = model
        .observables_of(&truth_setup)
        .map_err(|e| SynthError::Settings(e.to_string()))?;
    let mut noise_free_observations = Vec::new();
    let mut spurious_observations = Vec::new();
    for o in reduced.observations.iter() {
        match beadfit_model::forward::pick(&sim, o.kind, o.index) {
            Ok(v) => noise_free_observations.push(Observation { value: v, ..*o }),
            Err(_) => spurious_observations.push(*o),
        }
    }
    Ok(Dataset {
        traces,
        truth: Truth {
            beadfit_version: beadfit_core::VERSION,
            seed: settings.seed,
            striker_velocity: v_true,
            nominal_striker_velocity: v_nom,
            parameters: material_parameters(&truth_setup),
            noise_free_observations,
            spurious_observations,
            displacement_noise_m: reduced.noise.clone(),
            merged_contacts: reduced.merged.clone(),
            settings: settings.clone(),
        },
        observations: reduced.observations,
        frames: frames_kept,
        interface_traces,
    })
}

/// One column per bead from per-interface traces (interface n shows beads n and n+1):
/// each bead from the first interface, in the order given, that shows it — the same
/// merge as `beadfit observe` ([`crate::reduce::merge_traces`]).
pub fn merge_interfaces(
    list: &[(usize, DisplacementTraces)],
    n_beads: usize,
) -> Result<Traces, TracesError> {
    let per_interface = list
        .iter()
        .map(|(iface, t)| {
            let cells = |u: &[f64]| u.iter().map(|x| Some(*x)).collect::<Vec<_>>();
            Traces::new(
                t.time_s.clone(),
                vec![(*iface, cells(&t.u_left)), (*iface + 1, cells(&t.u_right))],
                n_beads,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    crate::reduce::merge_traces(&per_interface, n_beads)
}

/// Writes a dataset folder atomically: setup.toml (nominal), truth.json, traces.csv,
/// observations.csv, and frames/interface_NN/ when kept.
pub fn write_dataset(
    dir: &Path,
    nominal: &Setup,
    data: &Dataset,
    command: &str,
) -> Result<PathBuf, SynthError> {
    let out = AtomicDir::new(dir)?;
    write_file_atomic(&out.path("setup.toml"), nominal.to_toml_string().as_bytes())?;
    #[derive(Serialize)]
    struct TruthFile<'a> {
        command: &'a str,
        #[serde(flatten)]
        truth: &'a Truth,
    }
    write_json_atomic(
        &out.path("truth.json"),
        &TruthFile {
            command,
            truth: &data.truth,
        },
    )?;
    write_traces(&out.path("traces.csv"), &data.traces)?;
    write_observations_with_correlations(&out.path("observations.csv"), &data.observations)?;
    if !data.frames.is_empty() {
        let frames_dir = out.path("frames");
        std::fs::create_dir_all(&frames_dir).map_err(|source| OutputError::Io {
            path: frames_dir.clone(),
            source,
        })?;
        for (iface, frames) in &data.frames {
            write_frames(
                &frames_dir.join(format!("interface_{iface:02}")),
                frames,
                FrameFileFormat::Png,
            )?;
        }
    }
    Ok(out.commit()?)
}
