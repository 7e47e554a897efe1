//! `beadfit synth SETUP --out DIR`: a virtual experiment, in either protocol.

use std::fmt;
use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::synth::{PerInterfaceSettings, Protocol};

/// The options of `synth` that apply to the per-interface protocol only.
#[derive(Debug, Clone, Default)]
pub struct StrikeOptions {
    /// The trigger threshold on the sensor's reading, N (default
    /// [`crate::synth::DEFAULT_TRIGGER_FORCE`]).
    pub trigger_force: Option<f64>,
    /// Striker speeds, m/s, one per strike (default: the setup's).
    pub speeds: Vec<f64>,
    /// Interfaces filmed (default: every one).
    pub interfaces: Vec<usize>,
    /// Sd of each strike's measured speed, m/s (0: not measured).
    pub speed_measurement_sd: f64,
    /// A plan file of strikes (interface, speed).
    pub plan: Option<PathBuf>,
}

/// What `synth` is asked for.
#[derive(Debug, Clone)]
pub struct SynthRequest {
    /// The setup file.
    pub setup: PathBuf,
    /// The dataset folder to write.
    pub out: PathBuf,
    /// Seed of every random draw.
    pub seed: u64,
    /// Relative sd of the striker's speed between strikes.
    pub velocity_sd: f64,
    /// Same strike, or one strike per filmed interface.
    pub same_strike: bool,
    /// Per-interface options (refused with the same-strike protocol).
    pub strikes: StrikeOptions,
    /// Write the camera frames as well.
    pub frames: bool,
    /// A `--settings` file (`[camera]`, `[extraction]`, `[reduce]`).
    pub settings: Option<PathBuf>,
    /// The command line, recorded in the dataset.
    pub command: String,
}

/// What `synth` wrote.
#[derive(Debug)]
pub enum Synthesized {
    /// A same-strike dataset.
    SameStrike {
        /// The dataset folder.
        out: PathBuf,
        /// The striker's speed, m/s.
        striker_velocity: f64,
        /// Observations written.
        observations: usize,
        /// Interfaces filmed.
        interfaces: usize,
        /// Frames written too.
        frames: bool,
    },
    /// A per-interface dataset.
    PerInterface {
        /// The dataset folder.
        out: PathBuf,
        /// Recordings (one strike each).
        recordings: usize,
        /// Slowest and fastest strike, m/s.
        speeds: (f64, f64),
        /// Observations written.
        observations: usize,
        /// Frames written too.
        frames: bool,
    },
}

fn protocol(same_strike: bool, strikes: &StrikeOptions) -> Result<Protocol> {
    if same_strike {
        anyhow::ensure!(
            strikes.trigger_force.is_none()
                && strikes.speeds.is_empty()
                && strikes.interfaces.is_empty()
                && strikes.plan.is_none()
                && strikes.speed_measurement_sd == 0.0,
            "--trigger-force, --speeds, --interfaces, --plan and --speed-measurement-sd apply to --protocol per-interface only"
        );
        return Ok(Protocol::SameStrike);
    }
    Ok(Protocol::PerInterface(PerInterfaceSettings {
        trigger_force: strikes
            .trigger_force
            .unwrap_or(crate::synth::DEFAULT_TRIGGER_FORCE),
        speeds: strikes.speeds.clone(),
        interfaces: strikes.interfaces.clone(),
        speed_measurement_sd: strikes.speed_measurement_sd,
        plan: match &strikes.plan {
            Some(p) => crate::synth::read_plan(p)?,
            None => Vec::new(),
        },
        ..PerInterfaceSettings::default()
    }))
}

/// Runs the virtual experiment and writes its dataset folder.
pub fn run(r: &SynthRequest) -> Result<Synthesized> {
    let protocol = protocol(r.same_strike, &r.strikes)?;
    let setup = crate::setup::Setup::from_path(&r.setup)?;
    let file = super::SettingsFile::read(r.settings.as_deref())?;
    let s = crate::synth::SynthSettings {
        seed: r.seed,
        velocity_sd: r.velocity_sd,
        camera: file.camera,
        extraction: file.extraction,
        reduce: file.reduce,
        write_frames: r.frames,
        protocol,
    };
    let what = || format!("virtual experiment of {}", r.setup.display());
    let writing = || format!("writing {}", r.out.display());
    if !s.protocol.is_same_strike() {
        let data = crate::synth::synthesize_per_interface(&setup, &s).with_context(what)?;
        crate::synth::write_per_interface_dataset(&r.out, &setup, &data, &r.command)
            .with_context(writing)?;
        let speeds = data
            .truth
            .recordings
            .iter()
            .map(|r| r.striker_velocity)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        return Ok(Synthesized::PerInterface {
            out: r.out.clone(),
            recordings: data.recordings.len(),
            speeds,
            observations: data.observations.len(),
            frames: r.frames,
        });
    }
    let data = crate::synth::synthesize(&setup, &s).with_context(what)?;
    crate::synth::write_dataset(&r.out, &setup, &data, &r.command).with_context(writing)?;
    Ok(Synthesized::SameStrike {
        out: r.out.clone(),
        striker_velocity: data.truth.striker_velocity,
        observations: data.observations.len(),
        interfaces: data.interface_traces.len(),
        frames: r.frames,
    })
}

/// ` (with frames)` or nothing.
fn with_frames(frames: bool) -> &'static str {
    if frames {
        " (with frames)"
    } else {
        ""
    }
}

impl fmt::Display for Synthesized {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Synthesized::PerInterface {
                out,
                recordings,
                speeds: (lo, hi),
                observations,
                frames,
            } => writeln!(
                f,
                "wrote {}: {recordings} recordings (one strike each, striker {lo:.4}-{hi:.4} m/s), {observations} observations{}",
                out.display(),
                with_frames(*frames)
            ),
            Synthesized::SameStrike {
                out,
                striker_velocity,
                observations,
                interfaces,
                frames,
            } => writeln!(
                f,
                "wrote {}: striker {striker_velocity:.4} m/s, {observations} observations, {interfaces} interfaces{}",
                out.display(),
                with_frames(*frames)
            ),
        }
    }
}

impl super::Outcome for Synthesized {}
