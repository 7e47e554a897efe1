//! Benchmarks of the forward model (`beadfit bench`): time per run at a stated accuracy.
//!
//! Each case simulates a setup to a fixed end time, sampled like the camera samples it
//! (the forward model's sampling, [`crate::forward::Sampling`]), and extracts the incident
//! pulses' arrival times and peak forces; the accuracy is measured against a converged
//! reference (DOP853 at rtol = atol = 1e-13, sampled the same way) and printed beside the
//! time. Times are medians over repeated runs of the calling thread's CPU time (see
//! [`CpuTimer`]): the machines are shared and noisy, and CPU time does not count the time
//! the thread waits for a core.
//!
//! The suite ([`suite`]):
//! - `steel_reference`, `ptfe_reference`, `impurity_reference`: the reference setups of
//!   `data/setups` with the forward model's default settings, to the end of the incident
//!   wave (steel 1.2 ms, PTFE 9 ms as in the PTFE study, impurity 2 ms);
//! - `steel_reference/<method>`: other integrator configurations on the steel case;
//! - `steel_chain_<N>` for N = 47, 200, 1000, 10000: the steel setup with more beads over
//!   the 47-bead crossing time (1.2 ms), the cost growth with N;
//! - `ptfe_study/log_density`: log-density evaluations of the PTFE study's posterior
//!   ([`crate::posterior::Posterior`]) at its starting point; with the method
//!   comparison also `ptfe_study/log_density_early_stop` and `.../log_density_full_run`,
//!   the same with the forward model's early stop forced on and off
//!   (`forward_early_stop`); `ptfe_study/forward_solve`, the forward solve alone at the
//!   same point ([`forward_solve_case`]).
//! - `<case>/rkn4_<k>_per_frame`: the fixed-step RKN4 integrator at k steps per camera
//!   frame (steel, PTFE and impurity reference setups);
//! - `<case>/rkn43_<tol>`: the adaptive RKN 4(3) integrator at rtol = atol = tol (the
//!   three reference setups at [`RKN43_TOLERANCES`], steel also at 1e-5 to 3e-7).
//! - `<case>/rkn64_<tol>`: the adaptive RKN 6(4) pair of the momentum form at
//!   rtol = atol = tol ([`RKN64_TOLERANCES`]; the forward model's default `auto` runs it
//!   at 5e-5 on lightly damped chains, [`crate::simulate::resolve_integrator`]).
//!
//!
//! Effective samples per second of the PTFE posterior ([`posterior_case`], `beadfit bench
//! --posterior`): a full run of the study's sampler (its fit, walkers, moves and seed) with
//! [`POSTERIOR_WARMUP`] and [`POSTERIOR_STEPS`] iterations, timed by the wall clock on every
//! core rayon uses; the smallest bulk ESS of the study's parameters and noise scales over
//! the wall time, fit included. And the paper's protocol: the PTFE study of 46 recordings
//! (`studies/ptfe_per_interface.toml`) run with its own `[sample]` settings to its stop
//! rule (bulk ESS 1000 of E and alpha, R-hat <= 1.01): the wall time to get there.

use serde::Serialize;
use std::path::Path;
use std::time::Instant;

use crate::chain::Chain;
use crate::forward::{forward_settings, Sampling};
use crate::integrate::IntegratorKind;
use crate::observe::{contact_observations, ContactObservation, ObservableSettings};
use crate::setup::{Setup, SetupError};
use crate::simulate::{
    resolve_integrator, simulate_forces, simulate_forces_for, SimulationError, SimulationSettings,
};

/// End time of the steel cases: the incident wave reaches the wall of a 47-bead chain.
pub const STEEL_DURATION: f64 = 1.2e-3;
/// End time of the PTFE case: the PTFE study's duration (incident wave at the wall near
/// 7.6 ms and past it).
pub const PTFE_DURATION: f64 = 9.0e-3;
/// End time of the impurity case (the setup's duration).
pub const IMPURITY_DURATION: f64 = 2.0e-3;
/// Chain lengths of the cost-growth cases.
pub const SCALING_BEADS: [usize; 4] = [47, 200, 1000, 10_000];

/// One benchmark result.
#[derive(Debug, Clone, Serialize)]
pub struct BenchCase {
    /// Case name.
    pub name: String,
    /// Number of beads.
    pub beads: usize,
    /// Integrator and its accuracy setting.
    pub method: String,
    /// Median CPU time of the thread per run, s (see [`CpuTimer`]).
    pub median_s_per_run: f64,
    /// Runs timed.
    pub runs: usize,
    /// Right-hand-side evaluations per run (None for log-density cases).
    pub rhs_evaluations: Option<u64>,
    /// Largest arrival-time error against the converged reference, s (None where no
    /// reference applies).
    pub arrival_error_s: Option<f64>,
    /// Largest relative peak-force error against the converged reference.
    pub peak_force_rel_error: Option<f64>,
    /// Integrator of the case (`dop853`, `rkn43`, ...; `None` for log-density cases,
    /// which use the study setup's).
    pub integrator: Option<String>,
    /// Whether the case runs the forward model's default configuration (the setup's
    /// settings sampled at the camera rate, [`default_configuration`]).
    pub default_configuration: bool,
    /// Whether the accuracy reached meets the forward model's requirement (arrivals
    /// within [`ARRIVAL_TARGET_S`], peak forces within [`PEAK_FORCE_TARGET`] of the
    /// converged reference); `None` where no reference applies.
    pub meets_accuracy: Option<bool>,
}

/// Required accuracy of predicted arrival times against the converged reference, s.
pub const ARRIVAL_TARGET_S: f64 = 10e-9;
/// Required relative accuracy of predicted peak forces against the converged reference.
pub const PEAK_FORCE_TARGET: f64 = 1e-4;

/// A benchmark that could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A setup could not be read or built.
    #[error("{0}")]
    Setup(#[from] SetupError),
    /// A simulation failed.
    #[error("{0}")]
    Simulation(#[from] SimulationError),
    /// The study could not be read or its posterior built.
    #[error("study {path}: {message}")]
    Study {
        /// The study file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// Observables of one run.
pub fn run_observables(
    chain: &Chain,
    settings: &SimulationSettings,
    obs: &ObservableSettings,
) -> Result<(Vec<ContactObservation>, u64), SimulationError> {
    let rec = simulate_forces(chain, settings)?;
    // Contacts the motion never reached have constant series, hence no pulse.
    let forces: Vec<Vec<f64>> = (0..rec.reached()).map(|k| rec.force_series(k)).collect();
    Ok((
        contact_observations(0.0, rec.interval, &forces, obs),
        rec.stats.rhs_evaluations,
    ))
}

/// Largest arrival and relative peak differences between two observation lists (by
/// contact; a contact found in only one list counts as an infinite error).
pub fn observation_errors(
    a: &[ContactObservation],
    reference: &[ContactObservation],
) -> (f64, f64) {
    let (mut dt, mut df) = (0.0f64, 0.0f64);
    for r in reference {
        match a.iter().find(|o| o.contact == r.contact) {
            Some(o) => {
                dt = dt.max((o.arrival_time - r.arrival_time).abs());
                df = df.max(((o.peak_force - r.peak_force) / r.peak_force).abs());
            }
            None => return (f64::INFINITY, f64::INFINITY),
        }
    }
    (dt, df)
}

/// The calling thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`; wall time where that clock
/// is unavailable).
#[derive(Debug, Clone, Copy)]
pub struct CpuTimer {
    start_cpu: Option<f64>,
    start_wall: Instant,
}

impl CpuTimer {
    fn thread_cpu_s() -> Option<f64> {
        #[cfg(unix)]
        {
            let mut ts = libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            };
            // SAFETY: clock_gettime writes one timespec through a valid pointer.
            let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
            (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
        }
        #[cfg(not(unix))]
        {
            None
        }
    }

    /// Starts a timer.
    pub fn start() -> Self {
        CpuTimer {
            start_cpu: Self::thread_cpu_s(),
            start_wall: Instant::now(),
        }
    }

    /// Seconds since [`CpuTimer::start`].
    pub fn elapsed_s(&self) -> f64 {
        match (self.start_cpu, Self::thread_cpu_s()) {
            (Some(a), Some(b)) => b - a,
            _ => self.start_wall.elapsed().as_secs_f64(),
        }
    }
}

/// Median of a non-empty list of times.
fn median(mut times: Vec<f64>) -> f64 {
    times.sort_by(|a, b| a.total_cmp(b));
    times[times.len() / 2]
}

/// The converged reference configuration: DOP853 at rtol = atol = 1e-13, sampled like
/// `settings`.
pub fn reference_settings(settings: &SimulationSettings) -> SimulationSettings {
    SimulationSettings {
        integrator: IntegratorKind::Dop853,
        rtol: 1e-13,
        atol: 1e-13,
        max_step: None,
        ..*settings
    }
}

/// Times `method` (a name and settings; its duration is replaced by `duration`) on
/// `setup` against the converged reference.
pub fn bench_case(
    name: &str,
    setup: &Setup,
    duration: f64,
    method: (&str, SimulationSettings),
    runs: usize,
) -> Result<BenchCase, BenchError> {
    let chain = Chain::from_setup(setup)?;
    let obs_settings = setup.spec().observables;
    let settings = SimulationSettings {
        duration,
        ..method.1
    };
    let (ref_obs, _) = run_observables(&chain, &reference_settings(&settings), &obs_settings)?;
    let mut times = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs.max(1) {
        let start = CpuTimer::start();
        let r = run_observables(&chain, &settings, &obs_settings)?;
        times.push(start.elapsed_s());
        last = Some(r);
    }
    let (obs, evals) = last.unwrap_or_default();
    let (dt, df) = observation_errors(&obs, &ref_obs);
    let default = SimulationSettings {
        duration,
        ..default_configuration(setup)
    };
    Ok(BenchCase {
        name: name.to_string(),
        beads: chain.len(),
        method: method_label(&resolve_integrator(&chain, &settings)),
        runs: times.len(),
        median_s_per_run: median(times),
        rhs_evaluations: Some(evals),
        arrival_error_s: Some(dt),
        peak_force_rel_error: Some(df),
        integrator: Some(
            resolve_integrator(&chain, &settings)
                .integrator
                .name()
                .to_string(),
        ),
        default_configuration: settings == default,
        meets_accuracy: Some(dt <= ARRIVAL_TARGET_S && df <= PEAK_FORCE_TARGET),
    })
}

/// A short description of an integrator configuration.
pub fn method_label(s: &SimulationSettings) -> String {
    let sampling = format!("out {:.3} us", s.output_interval * 1e6);
    match s.integrator {
        IntegratorKind::Verlet => format!("verlet h={:e} s, {sampling}", s.verlet_step),
        IntegratorKind::Rkn4 => format!(
            "rkn4 h={:e} s, {sampling}",
            crate::integrate::rkn::Rkn4::new(s.rkn_step)
                .steps_per_interval(s.output_interval)
                .1
        ),
        k => format!(
            "{} rtol={:e} atol={:e}, {sampling}",
            k.name(),
            s.rtol,
            s.atol
        ),
    }
}

/// The forward model's default configuration for `setup` (the one `steel_reference`
/// times): the setup's settings sampled at the paper's frame rate.
pub fn default_configuration(setup: &Setup) -> SimulationSettings {
    forward_settings(&setup.spec().simulation, &Sampling::default())
}

/// Other configurations compared on the steel reference (name suffix, settings).
pub fn methods(base: &SimulationSettings) -> Vec<(String, SimulationSettings)> {
    let mut v = Vec::new();
    for tol in [1e-6, 1e-8, 1e-10] {
        v.push((
            format!("dop853_{tol:e}"),
            SimulationSettings {
                integrator: IntegratorKind::Dop853,
                rtol: tol,
                atol: tol,
                ..*base
            },
        ));
    }
    for tol in [1e-5, 3e-6, 1e-6, 3e-7] {
        v.push((format!("rkn43_{tol:e}"), rkn43_at(base, tol)));
    }
    for tol in RKN64_TOLERANCES {
        v.push((format!("rkn64_{tol:e}"), rkn64_at(base, tol)));
    }
    v.push((
        "dopri5_1e-8".into(),
        SimulationSettings {
            integrator: IntegratorKind::Dopri5,
            rtol: 1e-8,
            atol: 1e-8,
            ..*base
        },
    ));
    for (label, h) in [("0.1us", 1e-7), ("0.02us", 2e-8)] {
        v.push((
            format!("verlet_{label}"),
            SimulationSettings {
                integrator: IntegratorKind::Verlet,
                verlet_step: h,
                ..*base
            },
        ));
    }
    for k in [2u32, 3, 4, 6] {
        v.push((format!("rkn4_{k}_per_frame"), rkn4_per_frame(base, k)));
    }
    v.push((
        "default_out_1us".into(),
        SimulationSettings {
            output_interval: 1e-6,
            ..*base
        },
    ));
    v
}

/// Tolerances (rtol = atol) of the adaptive RKN 4(3) rows on the three reference setups.
pub const RKN43_TOLERANCES: [f64; 2] = [1e-6, 3e-7];

/// `base` with the adaptive RKN 4(3) integrator at rtol = atol = `tol`.
pub fn rkn43_at(base: &SimulationSettings, tol: f64) -> SimulationSettings {
    SimulationSettings {
        integrator: IntegratorKind::Rkn43,
        rtol: tol,
        atol: tol,
        ..*base
    }
}

/// Tolerances (rtol = atol) of the RKN 6(4) rows.
pub const RKN64_TOLERANCES: [f64; 4] = [1e-4, 5e-5, 1e-5, 1e-6];

/// `base` with the momentum form's RKN 6(4) at rtol = atol = `tol`.
pub fn rkn64_at(base: &SimulationSettings, tol: f64) -> SimulationSettings {
    SimulationSettings {
        integrator: IntegratorKind::Rkn64,
        rtol: tol,
        atol: tol,
        ..*base
    }
}

/// `base` with the fixed-step RKN4 integrator at `k` steps per output interval.
pub fn rkn4_per_frame(base: &SimulationSettings, k: u32) -> SimulationSettings {
    SimulationSettings {
        integrator: IntegratorKind::Rkn4,
        // Just above interval / k, so the step is exactly interval / k.
        rkn_step: base.output_interval / f64::from(k) * (1.0 + 1e-9),
        ..*base
    }
}

/// Which parts of the suite to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SuiteSelection {
    /// The alternative integrator configurations on the steel case.
    pub methods: bool,
    /// The cost-growth cases (up to 10,000 beads).
    pub scaling: bool,
    /// The PTFE study's log density.
    pub log_density: bool,
}

impl Default for SuiteSelection {
    fn default() -> Self {
        SuiteSelection {
            methods: true,
            scaling: true,
            log_density: true,
        }
    }
}

/// Runs the benchmark suite on the setups of `setups` (a folder holding
/// `steel_chain.toml`, `ptfe_chain.toml` and `steel_ptfe_impurity.toml`) and the study
/// file `study`; `report` sees each case as it finishes.
pub fn suite(
    setups: &Path,
    study: &Path,
    runs: usize,
    select: SuiteSelection,
    report: &mut dyn FnMut(&BenchCase),
) -> Result<Vec<BenchCase>, BenchError> {
    let mut cases = Vec::new();
    let mut push = |c: BenchCase, cases: &mut Vec<BenchCase>| {
        report(&c);
        cases.push(c);
    };
    let steel = Setup::from_path(setups.join("steel_chain.toml"))?;
    let base = default_configuration(&steel);
    push(
        bench_case("steel_reference", &steel, STEEL_DURATION, ("", base), runs)?,
        &mut cases,
    );
    for (file, name, duration) in [
        ("ptfe_chain.toml", "ptfe_reference", PTFE_DURATION),
        (
            "steel_ptfe_impurity.toml",
            "impurity_reference",
            IMPURITY_DURATION,
        ),
    ] {
        let s = Setup::from_path(setups.join(file))?;
        let c = bench_case(name, &s, duration, ("", default_configuration(&s)), runs)?;
        push(c, &mut cases);
        if select.methods {
            let base = default_configuration(&s);
            let variants = [3u32, 4]
                .into_iter()
                .map(|k| (format!("rkn4_{k}_per_frame"), rkn4_per_frame(&base, k)))
                .chain(
                    RKN64_TOLERANCES
                        .into_iter()
                        .map(|tol| (format!("rkn64_{tol:e}"), rkn64_at(&base, tol))),
                )
                .chain(
                    RKN43_TOLERANCES
                        .into_iter()
                        .map(|tol| (format!("rkn43_{tol:e}"), rkn43_at(&base, tol))),
                );
            for (suffix, settings) in variants {
                let c = bench_case(
                    &format!("{name}/{suffix}"),
                    &s,
                    duration,
                    (&suffix, settings),
                    runs,
                )?;
                push(c, &mut cases);
            }
        }
    }
    if select.methods {
        for (suffix, settings) in methods(&base) {
            let name = format!("steel_reference/{suffix}");
            let c = bench_case(&name, &steel, STEEL_DURATION, (&suffix, settings), runs)?;
            push(c, &mut cases);
        }
    }
    if select.scaling {
        for n in SCALING_BEADS {
            let mut spec = steel.spec().clone();
            spec.chain.beads = n;
            let s = Setup::from_spec(spec, steel.path())?;
            let c = bench_case(
                &format!("steel_chain_{n}"),
                &s,
                STEEL_DURATION,
                ("", default_configuration(&s)),
                runs,
            )?;
            push(c, &mut cases);
        }
    }
    if select.log_density {
        push(log_density_case(study, runs)?, &mut cases);
        push(forward_solve_case(study, runs)?, &mut cases);
        if select.methods {
            for flag in [true, false] {
                push(log_density_case_with(study, runs, Some(flag))?, &mut cases);
            }
        }
    }
    Ok(cases)
}

/// A study that could not be benchmarked.
fn study_error(study_path: &Path, message: String) -> BenchError {
    BenchError::Study {
        path: study_path.display().to_string(),
        message,
    }
}

/// Reads the study file of a benchmark.
fn load_study(study_path: &Path) -> Result<crate::calibrate::study::Study, BenchError> {
    crate::calibrate::study::Study::from_path(study_path)
        .map_err(|e| study_error(study_path, e.to_string()))
}

/// Times log-density evaluations of a study's posterior at the study's starting point.
pub fn log_density_case(study_path: &Path, runs: usize) -> Result<BenchCase, BenchError> {
    log_density_case_with(study_path, runs, None)
}

/// [`log_density_case`] with the forward model's early stop forced on or off
/// (`Some(flag)`; `"_early_stop"` or `"_full_run"` appended to the name) instead of the
/// study setup's `forward_early_stop`.
pub fn log_density_case_with(
    study_path: &Path,
    runs: usize,
    early_stop: Option<bool>,
) -> Result<BenchCase, BenchError> {
    use crate::sample::LogDensity;
    let err = |message: String| study_error(study_path, message);
    let mut study = load_study(study_path)?;
    if let Some(flag) = early_stop {
        let mut spec = study.setup.spec().clone();
        spec.simulation.forward_early_stop = flag;
        study = study
            .with_setup(Setup::from_spec(spec, study.setup.path())?)
            .map_err(|e| err(e.to_string()))?;
    }
    let settings =
        crate::posterior::SampleSettings::from_study(&study).map_err(|e| err(e.to_string()))?;
    let post = crate::posterior::Posterior::new(&study, settings.likelihood)
        .map_err(|e| err(e.to_string()))?;
    let y = post
        .internal(&study.starts())
        .ok_or_else(|| err("the starting point is outside the prior's support".into()))?;
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let start = CpuTimer::start();
        let e = post.log_density(&y).map_err(|e| err(e.to_string()))?;
        times.push(start.elapsed_s());
        std::hint::black_box(e);
    }
    Ok(BenchCase {
        name: format!(
            "{}_study/log_density{}",
            study.name().trim_end_matches("_chain"),
            match early_stop {
                None => "",
                Some(true) => "_early_stop",
                Some(false) => "_full_run",
            }
        ),
        beads: study.setup.n_beads(),
        method: "forward model defaults".into(),
        runs: times.len(),
        median_s_per_run: median(times),
        rhs_evaluations: None,
        arrival_error_s: None,
        peak_force_rel_error: None,
        integrator: None,
        default_configuration: early_stop.is_none(),
        meets_accuracy: None,
    })
}

/// Times the forward solve alone of a study's log density: the chain of the study's setup
/// at its starting point integrated and recorded as a prediction does
/// ([`simulate_forces_for`] with the forward model's settings at the default camera rate
/// and what its predictions record, [`crate::forward::ForwardModel::record_options`]), without the
/// observables and the likelihood.
pub fn forward_solve_case(study_path: &Path, runs: usize) -> Result<BenchCase, BenchError> {
    let err = |message: String| study_error(study_path, message);
    let study = load_study(study_path)?;
    let model = study.forward_model().map_err(|e| err(e.to_string()))?;
    let setup = model
        .setup_at(&study.starts())
        .map_err(|e| err(e.to_string()))?;
    let chain = Chain::from_setup(&setup)?;
    let settings = default_configuration(&setup);
    let options = model.record_options(&setup);
    let mut times = Vec::with_capacity(runs);
    let mut evals = 0;
    for _ in 0..runs.max(1) {
        let start = CpuTimer::start();
        let rec = simulate_forces_for(&chain, &settings, None, options)?;
        times.push(start.elapsed_s());
        evals = rec.stats.rhs_evaluations;
        std::hint::black_box(rec);
    }
    Ok(BenchCase {
        name: format!(
            "{}_study/forward_solve",
            study.name().trim_end_matches("_chain")
        ),
        beads: chain.len(),
        method: method_label(&resolve_integrator(&chain, &settings)),
        runs: times.len(),
        median_s_per_run: median(times),
        rhs_evaluations: Some(evals),
        arrival_error_s: None,
        peak_force_rel_error: None,
        integrator: Some(
            resolve_integrator(&chain, &settings)
                .integrator
                .name()
                .to_string(),
        ),
        default_configuration: true,
        meets_accuracy: None,
    })
}

/// Warmup iterations of the posterior benchmark: the walkers start from draws of the fit's
/// Laplace approximation, so a few autocorrelation times suffice (tau ~ 15 on the PTFE
/// study with its move mixture).
pub const POSTERIOR_WARMUP: u64 = 50;
/// Sampling iterations of the posterior benchmark: with the PTFE study's 4 ensembles of 16
/// walkers and tau ~ 15, about 1000 bulk effective samples of every parameter.
pub const POSTERIOR_STEPS: u64 = 450;

/// One timed posterior run ([`posterior_case`]).
#[derive(Debug, Clone, Serialize)]
pub struct PosteriorBench {
    /// Case name, `<study>_study/posterior`.
    pub name: String,
    /// Threads of the rayon pool that ran the ensembles.
    pub threads: usize,
    /// Warmup iterations.
    pub warmup: u64,
    /// Sampling iterations made (with a stop rule: up to where it stopped).
    pub steps: u64,
    /// With the study's stop rule: whether its target (bulk ESS, R-hat) was met before
    /// its largest `steps`; `None` for a fixed length.
    pub target_met: Option<bool>,
    /// Log-density evaluations (forward simulations) of the sampler.
    pub evaluations: u64,
    /// Wall time of the least-squares fit that starts the walkers, s.
    pub fit_s: f64,
    /// Wall time of the whole run (fit, sampling, diagnostics), s.
    pub wall_s: f64,
    /// Evaluations per second of sampling wall time (fit excluded).
    pub evaluations_per_s: f64,
    /// Smallest bulk ESS over the sampled parameters.
    pub min_ess_bulk: f64,
    /// The parameter with the smallest bulk ESS.
    pub min_ess_parameter: String,
    /// `min_ess_bulk / wall_s`.
    pub ess_bulk_per_s: f64,
    /// Largest rank-normalized split R-hat over the sampled parameters.
    pub max_rhat: f64,
}

/// Runs the sampler of the study at `study_path` as `beadfit sample` would, into a
/// temporary folder that is removed afterwards, and times it by the wall clock: with
/// `Some((warmup, steps))`, that many iterations instead of the study's (a fixed length);
/// with `None`, the study's own `[sample]` settings, its stop rule included (the time to
/// its target ESS and R-hat).
pub fn posterior_case(
    study_path: &Path,
    length: Option<(u64, u64)>,
) -> Result<PosteriorBench, BenchError> {
    let err = |message: String| study_error(study_path, message);
    let mut study = load_study(study_path)?;
    if let Some((warmup, steps)) = length {
        study.spec.sample.warmup = Some(warmup);
        study.spec.sample.steps = Some(steps);
        study.spec.sample.thin = Some(1);
    }
    let dir = std::env::temp_dir().join(format!(
        "beadfit-bench-posterior-{}-{}",
        std::process::id(),
        study.name()
    ));
    let t0 = Instant::now();
    let run = crate::posterior::run_sample(&study, &dir, false, &mut |_| {
        std::ops::ControlFlow::Continue(())
    });
    let wall_s = t0.elapsed().as_secs_f64();
    let removed = std::fs::remove_dir_all(&dir);
    let report = run.map_err(|e| err(e.to_string()))?;
    removed.map_err(|e| err(format!("removing {}: {e}", dir.display())))?;
    let names: Vec<String> = report
        .summary
        .iter()
        .filter(|r| {
            study.parameters.iter().any(|p| p.target == r.name)
                || r.name.starts_with("noise_scale.")
        })
        .map(|r| r.name.clone())
        .collect();
    let rows = || report.summary.iter().filter(|r| names.contains(&r.name));
    let (min_ess_bulk, min_ess_parameter) = rows().map(|r| (r.ess_bulk, r.name.clone())).fold(
        (f64::INFINITY, String::new()),
        |a, b| if b.0 < a.0 { b } else { a },
    );
    let max_rhat = rows().map(|r| r.rhat).fold(f64::NEG_INFINITY, f64::max);
    let settings = &report.settings.run;
    let (warmup, steps) = match &report.stop_check {
        Some(check) => (settings.warmup, check.stored_steps * settings.thin),
        None => (settings.warmup, settings.steps),
    };
    Ok(PosteriorBench {
        name: format!(
            "{}_study/posterior",
            study.name().trim_end_matches("_chain")
        ),
        threads: rayon::current_num_threads(),
        warmup,
        steps,
        target_met: report.stop_check.as_ref().map(|c| c.met),
        evaluations: report.evaluations,
        fit_s: report.fit_time_s,
        wall_s,
        evaluations_per_s: report.evaluations as f64 / (report.wall_time_s - report.fit_time_s),
        min_ess_bulk,
        min_ess_parameter,
        ess_bulk_per_s: min_ess_bulk / wall_s,
        max_rhat,
    })
}
