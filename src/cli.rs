//! The command line's flags (clap), parsed into plain data; `main.rs` runs them.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// `measure --method`: how an edge is located inside a pixel row.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum MethodArg {
    /// Least-squares fit of a blurred, pixel-integrated step (removes the half-intensity
    /// crossing's pixel-phase bias).
    EdgeFit,
    /// The half-intensity crossing (the paper's).
    HalfIntensity,
}

/// `synth --protocol`: what a virtual experiment films.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ProtocolArg {
    /// One strike filmed at every interface (traces.csv).
    SameStrike,
    /// The paper's protocol: one strike, speed, trigger and frame phase per interface
    /// (interface_NN.csv).
    PerInterface,
}

#[derive(Parser)]
#[command(
    name = "beadfit",
    version,
    about = "Calibrate bead materials for granular crystals"
)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Simulate a setup and write trajectories, forces, energies and observables.
    Simulate {
        /// The setup file (TOML).
        setup: PathBuf,
        /// Output folder (replaced atomically when complete).
        #[arg(long)]
        out: PathBuf,
    },
    /// Virtual experiment: simulate a setup and measure it with the virtual camera.
    Synth(SynthArgs),
    /// Extract the two beads' displacement traces from one interface's frames.
    Measure(MeasureArgs),
    /// Reduce traces to observations (arrival times, peak forces, peaks, sigmas).
    Observe {
        /// traces.csv files, each one recording (one strike) named by its file stem,
        /// unless --same-strike.
        #[arg(required = true)]
        traces: Vec<PathBuf>,
        /// All files film one strike (a multi-camera rig, a full-field view): merge
        /// them, each bead from the first file that has it.
        #[arg(long)]
        same_strike: bool,
        /// The setup (nominal contact coefficients).
        #[arg(long)]
        setup: PathBuf,
        /// observations.csv to write.
        #[arg(long)]
        out: PathBuf,
        /// Settings file (TOML) with [reduce] overrides.
        #[arg(long)]
        settings: Option<PathBuf>,
        /// Calibrate the sigmas, correlations and bias on the model fitted to these data
        /// (a fit's folder or its fit.json): the bootstrap's noise is added to the fitted
        /// model's noise-free traces instead of to the data, so every observable's noise
        /// is that of the data's level, not of twice its variance. Fit again afterwards.
        #[arg(long)]
        at: Option<PathBuf>,
    },
    /// Plan an experiment: which interfaces to film, at which speeds, how often, for the
    /// budget of strikes; writes DIR/design.json, DIR/plan.csv and DIR/report.md.
    Design {
        /// The design file (TOML).
        design: PathBuf,
        /// Output folder (replaced atomically when complete).
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a campaign from the camera files to the report: measure every recording,
    /// observe, fit, the second pass, then fit, sample and report. Each stage's outputs
    /// land in DIR under a stable name; a stage whose inputs and outputs are unchanged is
    /// not run again, and an interrupted run resumes where it stopped.
    Calibrate {
        /// The campaign file (TOML).
        campaign: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// List what would run and why; change nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// Write a campaign file for the recordings in FOLDER (.cine files, frame folders,
    /// traces files): interfaces from their names, headers as comments, the setup's bead
    /// material's E and alpha as parameters. Read and complete it before `calibrate`.
    Init {
        /// The folder of recordings.
        folder: PathBuf,
        /// The setup file of the chain filmed.
        #[arg(long)]
        setup: PathBuf,
        /// The campaign file to write (not replaced if it exists).
        #[arg(long, default_value = "campaign.toml")]
        out: PathBuf,
    },
    /// Fit the study's parameters (bounded least squares); writes DIR/fit.json and DIR/fit.csv.
    Fit {
        /// The study file (TOML).
        study: PathBuf,
        /// Output folder (replaced atomically when complete).
        #[arg(long)]
        out: PathBuf,
    },
    /// Sample the posterior of the study's parameters (ensemble MCMC).
    Sample {
        /// The study file (TOML).
        study: PathBuf,
        /// Output folder: draws_chain_K.csv, summary.csv, posterior.json, checkpoint.json.
        #[arg(long)]
        out: PathBuf,
        /// Continue an interrupted run in --out from its checkpoint.
        #[arg(long)]
        resume: bool,
    },
    /// Run a study end to end: fit + posterior + report into REPORTS/<name>/ (raw sampler
    /// outputs in RUNS/<name>/), or the impurity-size sweep for a file with [sweep].
    Study {
        /// The study file (TOML).
        study: PathBuf,
        #[command(flatten)]
        outputs: ReportOutputs,
    },
    /// Re-render DIR/report.md and its figures from the saved results in DIR.
    Report {
        /// A report folder written by `beadfit study`.
        dir: PathBuf,
    },
    /// Run every study in STUDIES (*.toml) and write REPORTS/index.md.
    Reproduce {
        /// Folder of the study files.
        #[arg(long, default_value = "studies")]
        studies: PathBuf,
        #[command(flatten)]
        outputs: ReportOutputs,
        /// Run only shard K of N (0-based K, as $SLURM_ARRAY_TASK_ID): the studies of
        /// index i % N == K in file-name order, with REPORTS/index_shard_K_of_N.json
        /// instead of index.md; `beadfit merge REPORTS --out REPORTS` writes index.md.
        #[arg(long)]
        shard: Option<String>,
    },
    /// Impurity-size sweep (paper Fig. 11): breather displacement, localized energy and
    /// lifetime for each impurity material and radius; writes DIR/sweep.csv, sweep.json
    /// and SVG figures.
    Sweep {
        /// The setup file (TOML); its impurity bead is replaced at each point.
        setup: PathBuf,
        /// Output folder (replaced atomically when complete).
        #[arg(long)]
        out: PathBuf,
        /// Number of radii: R/N, 2R/N, ..., R (default: the settings' radii, R/40 to R).
        #[arg(long)]
        points: Option<usize>,
        /// Sweep settings file (TOML; every key optional, see beadfit::sweep::SweepSettings).
        #[arg(long)]
        settings: Option<PathBuf>,
    },
    /// Time the forward model on the reference setups at a stated accuracy.
    Bench(BenchArgs),
    /// Simulation-based calibration of a study's posterior (Talts et al. 2018): prior
    /// draws, data simulated at them with the observations' noise, and the rank of each
    /// truth among its posterior's draws (the study's `[sample]` run, fixed length).
    /// Writes sbc.json and sbc.txt into --out, or with --shard K/N the shard's part,
    /// sbc_shard_K_of_N.json, for `beadfit merge`.
    Sbc(SbcArgs),
    /// Merge the shards of a sharded SBC run (sbc_shard_K_of_N.json files, or folders
    /// holding them) into sbc.json and sbc.txt, equal to the unsharded run's; or, given a
    /// reports folder of `reproduce --shard` (and --out the same folder), write its
    /// index.md.
    Merge {
        /// Shard files or folders.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Compare models fitted to the same recordings by leave-one-recording-out PSIS-LOO:
    /// elpd, its difference to the best model and that difference's standard error.
    Compare {
        /// `NAME=PATH` per model: PATH a `beadfit sample` output folder (its loo.csv)
        /// or a loo.csv.
        #[arg(required = true, num_args = 2..)]
        models: Vec<String>,
        /// Also write the table as CSV here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Convert between Tsuji's alpha and the coefficient of restitution e, or print e(V)
    /// of every kind of contact of a setup (any contact law).
    Restitution {
        /// Tsuji damping coefficient: print e(alpha).
        #[arg(long, conflicts_with_all = ["e", "setup"], required_unless_present_any = ["e", "setup"])]
        alpha: Option<f64>,
        /// Coefficient of restitution: print alpha(e).
        #[arg(long, conflicts_with = "setup")]
        e: Option<f64>,
        /// A setup: print e of each distinct contact (same m*, A and damping) in a
        /// two-body collision at each of `--speeds`, with the setup's contact law and
        /// clipping.
        #[arg(long)]
        setup: Option<PathBuf>,
        /// Relative impact speeds for `--setup`, m/s, comma-separated. Default: the
        /// setup's striker speed.
        #[arg(long, value_delimiter = ',', requires = "setup")]
        speeds: Vec<f64>,
        /// Clip tensile contact forces at zero (default: Tsuji's law as written; with
        /// `--setup`, the setup's setting).
        #[arg(long)]
        clip_tensile: bool,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// The flags of `beadfit synth`.
#[derive(clap::Args)]
pub struct SynthArgs {
    /// The setup file (TOML): the truth.
    pub setup: PathBuf,
    /// Dataset folder to write (setup.toml, truth.json, traces.csv, observations.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Striker-speed scatter (sd, m/s) around the setup's value, per strike; 0 keeps
    /// it fixed.
    #[arg(long, default_value_t = 0.10)]
    pub velocity_sd: f64,
    /// `same-strike` (one strike filmed at every interface; traces.csv) or
    /// `per-interface` (the paper's protocol: one strike, speed, trigger and frame
    /// phase per interface; interface_NN.csv).
    #[arg(long, value_enum, default_value_t = ProtocolArg::SameStrike)]
    pub protocol: ProtocolArg,
    /// Per-interface: the threshold of the sensor's reading (docs/model.md, "The
    /// experiment's protocol") that triggers the camera, N; 0 = the contact instant.
    /// Default 5 N.
    #[arg(long)]
    pub trigger_force: Option<f64>,
    /// Per-interface: nominal striker speeds of several ramp heights, m/s,
    /// comma-separated; every filmed interface is struck once per speed (recordings
    /// `v1_interface_NN`, ...). Default: the setup's speed.
    #[arg(long, value_delimiter = ',')]
    pub speeds: Vec<f64>,
    /// Per-interface: the interfaces filmed, comma-separated. Default: every one.
    #[arg(long, value_delimiter = ',')]
    pub interfaces: Vec<usize>,
    /// Per-interface: sd of each strike's measured speed, m/s; > 0 writes
    /// strikes.csv (`[recordings] measured`). Default 0: not measured.
    #[arg(long, default_value_t = 0.0)]
    pub speed_measurement_sd: f64,
    /// Per-interface: a plan of strikes (CSV with `interface` and `speed` columns, one
    /// row per strike, repeats allowed; `beadfit design` writes plan.csv), instead of
    /// --speeds x --interfaces.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Also write the frames (PNG) into DATASET/frames/interface_NN/.
    #[arg(long)]
    pub frames: bool,
    /// Settings file (TOML) overriding [camera], [extraction], [reduce] defaults.
    #[arg(long)]
    pub settings: Option<PathBuf>,
}

/// The flags of `beadfit measure`.
#[derive(clap::Args)]
pub struct MeasureArgs {
    /// Folder of frames (PNG or TIFF, 8/16-bit grayscale; the number in each
    /// file name is the frame index), or a Phantom .cine file.
    pub frames: PathBuf,
    /// Interface number n: the frames show beads n and n+1.
    #[arg(long)]
    pub interface: usize,
    /// traces.csv to write (`time_s,bead_n,bead_n+1`).
    #[arg(long)]
    pub out: PathBuf,
    /// Edge method: `edge-fit` (default: removes the half-intensity crossing's
    /// pixel-phase bias) or `half-intensity` (the paper's).
    #[arg(long, value_enum, default_value_t = MethodArg::EdgeFit)]
    pub method: MethodArg,
    /// Frame rate of a folder's frames, frames/s (default: recording.toml beside
    /// the frames, else 111,111). A .cine file gives its own.
    #[arg(long, alias = "fps")]
    pub frame_rate: Option<f64>,
    /// File-name index of the trigger frame (time 0) of a folder's frames
    /// (default: recording.toml, else 0).
    #[arg(long, allow_negative_numbers = true)]
    pub trigger_frame: Option<i64>,
    /// Each frame's exposure of a folder's frames, s, centred on its time (default:
    /// recording.toml, else none stated: taken as instantaneous). A .cine file gives
    /// its own. A frame records the beads' mean position over its exposure, and the
    /// model predicts that mean.
    #[arg(long)]
    pub exposure: Option<f64>,
    /// Pixel size, m.
    #[arg(long, default_value_t = beadfit::measure::edge::DEFAULT_PIXEL_SIZE_M)]
    pub pixel_size: f64,
    /// The reference of eq. 1: `rest` (default: the mean of the resting frames
    /// before the trigger, at least the first frame) or a number of leading frames
    /// (1 is the paper's first frame). Averaging m frames divides the reference's
    /// noise, an offset of every displacement, by sqrt(m).
    #[arg(long, default_value = "rest")]
    pub reference_frames: beadfit::measure::recording::Reference,
}

/// The flags of `beadfit bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Folder of reference setups.
    #[arg(long, default_value = "data/setups")]
    pub setups: PathBuf,
    /// Study whose posterior's log density is timed.
    #[arg(long, default_value = "studies/ptfe_chain.toml")]
    pub study: PathBuf,
    /// Timed runs per case (the median is reported).
    #[arg(long, default_value_t = 21)]
    pub runs: usize,
    /// Only the reference setups and the log density (no method comparison, no
    /// cost-growth cases).
    #[arg(long)]
    pub quick: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also run the study's sampler (its fit, walkers and moves; 50 warmup and 450
    /// stored iterations) and report effective samples per second of wall time; and
    /// the paper's-protocol study's (--protocol-study) to its own stop rule.
    #[arg(long)]
    pub posterior: bool,
    /// Per-recording study that --posterior runs to its stop rule (bulk ESS 1000,
    /// R-hat <= 1.01); "none" skips it.
    #[arg(long, default_value = "studies/ptfe_per_interface.toml")]
    pub protocol_study: PathBuf,
}

/// The flags of `beadfit sbc`.
#[derive(clap::Args)]
pub struct SbcArgs {
    /// The study file (TOML).
    pub study: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Replications (prior draws).
    #[arg(long, default_value_t = 100)]
    pub replications: usize,
    /// Base seed: replication r uses stream r of it.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Posterior draws ranked per replication (ranks take draws + 1 values).
    #[arg(long, default_value_t = 99)]
    pub draws: usize,
    /// Bins of the rank histograms.
    #[arg(long, default_value_t = 10)]
    pub bins: usize,
    /// Run only shard K of N (0-based K, as $SLURM_ARRAY_TASK_ID): replications r with
    /// r % N == K.
    #[arg(long)]
    pub shard: Option<String>,
}

/// Where `study` and `reproduce` write, and how long they run.
#[derive(clap::Args)]
pub struct ReportOutputs {
    /// Folder of the reports.
    #[arg(long, default_value = "reports")]
    pub reports: PathBuf,
    /// Folder of the raw outputs (draws, checkpoints, fit residuals).
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Shortened sampler and sweep (for tests; the numbers are not for reading).
    #[arg(long)]
    pub quick: bool,
}

impl ReportOutputs {
    /// The library's options for these flags.
    pub fn options(self) -> beadfit::report::StudyOptions {
        beadfit::report::StudyOptions {
            reports: self.reports,
            runs: self.runs,
            quick: self.quick,
        }
    }
}

impl SynthArgs {
    /// The library's request (`command`: the command line, recorded in the dataset).
    pub fn request(self, command: String) -> beadfit::commands::synth::SynthRequest {
        beadfit::commands::synth::SynthRequest {
            setup: self.setup,
            out: self.out,
            seed: self.seed,
            velocity_sd: self.velocity_sd,
            same_strike: self.protocol == ProtocolArg::SameStrike,
            strikes: beadfit::commands::synth::StrikeOptions {
                trigger_force: self.trigger_force,
                speeds: self.speeds,
                interfaces: self.interfaces,
                speed_measurement_sd: self.speed_measurement_sd,
                plan: self.plan,
            },
            frames: self.frames,
            settings: self.settings,
            command,
        }
    }
}

impl MeasureArgs {
    /// The library's request.
    pub fn request(self) -> beadfit::commands::measure::MeasureRequest {
        beadfit::commands::measure::MeasureRequest {
            frames: self.frames,
            interface: self.interface,
            out: self.out,
            method: match self.method {
                MethodArg::HalfIntensity => beadfit::measure::ExtractionMethod::HalfIntensity,
                MethodArg::EdgeFit => beadfit::measure::ExtractionMethod::EdgeFit,
            },
            timing: beadfit::measure::recording::TimingOptions {
                frame_rate: self.frame_rate,
                trigger_frame: self.trigger_frame,
                exposure_s: self.exposure,
            },
            pixel_size: self.pixel_size,
            reference: self.reference_frames,
        }
    }
}

impl BenchArgs {
    /// The library's request.
    pub fn request(self) -> beadfit::commands::bench::BenchRequest {
        beadfit::commands::bench::BenchRequest {
            setups: self.setups,
            study: self.study,
            runs: self.runs,
            quick: self.quick,
            json: self.json,
            posterior: self.posterior,
            protocol_study: self.protocol_study,
        }
    }
}

impl SbcArgs {
    /// The library's request.
    pub fn request(self) -> beadfit::commands::sbc::SbcRequest {
        beadfit::commands::sbc::SbcRequest {
            study: self.study,
            out: self.out,
            replications: self.replications,
            seed: self.seed,
            draws: self.draws,
            bins: self.bins,
            shard: self.shard,
        }
    }
}
