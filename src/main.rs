//! The `beadfit` command line: parses arguments, runs the library, maps errors to exit
//! codes. Everything else lives in the library.

use beadfit::chain::Chain;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;

mod cli;
use cli::{Cli, Command, MethodArg, ProtocolArg};

use beadfit::contact::ContactLaw;

fn simulate(setup: PathBuf, out: PathBuf) -> Result<()> {
    let setup = beadfit::setup::Setup::from_path(&setup)?;
    let chain = Chain::from_setup(&setup)?;
    let tr = beadfit::simulate::simulate(&chain, &setup.spec().simulation)
        .with_context(|| format!("simulating {}", setup.path().display()))?;
    let summary = beadfit::export::write_simulation_dir(&out, &setup, &chain, &tr)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    if let Some(ws) = summary.wave_speed {
        println!(
            "wave speed {:.1} m/s over contacts {}-{} (Nesterenko long-wave formula: {:.1} m/s)",
            ws.speed, ws.contacts[0], ws.contacts[1], summary.nesterenko_speed_m_s
        );
    }
    println!(
        "{}: {} steps ({} rejected), {} force evaluations, {:.1} ms; max energy balance error {:.2e} of E0",
        summary.integrator.method,
        summary.integrator.steps,
        summary.integrator.rejected_steps,
        summary.integrator.rhs_evaluations,
        summary.integrator.wall_time_s * 1e3,
        summary.max_relative_energy_error
    );
    Ok(())
}

#[derive(serde::Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
struct SynthFile {
    camera: beadfit::measure::CameraSettings,
    extraction: beadfit::measure::ExtractionSettings,
    reduce: beadfit::reduce::ReduceSettings,
}

fn read_settings(path: &Option<PathBuf>) -> Result<SynthFile> {
    match path {
        None => Ok(SynthFile::default()),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("{}", p.display()))
        }
    }
}

/// The per-interface options of `synth` (besides the trigger force).
struct StrikeOptions {
    speeds: Vec<f64>,
    interfaces: Vec<usize>,
    speed_measurement_sd: f64,
    plan: Option<PathBuf>,
}

#[allow(clippy::too_many_arguments)]
fn synth(
    setup_path: PathBuf,
    out: PathBuf,
    seed: u64,
    velocity_sd: f64,
    protocol: ProtocolArg,
    trigger_force: Option<f64>,
    strikes: StrikeOptions,
    frames: bool,
    settings: Option<PathBuf>,
) -> Result<()> {
    use beadfit::synth::{PerInterfaceSettings, Protocol};
    let protocol = match protocol {
        ProtocolArg::SameStrike => {
            anyhow::ensure!(
                trigger_force.is_none()
                    && strikes.speeds.is_empty()
                    && strikes.interfaces.is_empty()
                    && strikes.plan.is_none()
                    && strikes.speed_measurement_sd == 0.0,
                "--trigger-force, --speeds, --interfaces, --plan and --speed-measurement-sd apply to --protocol per-interface only"
            );
            Protocol::SameStrike
        }
        ProtocolArg::PerInterface => Protocol::PerInterface(PerInterfaceSettings {
            trigger_force: trigger_force.unwrap_or(beadfit::synth::DEFAULT_TRIGGER_FORCE),
            speeds: strikes.speeds,
            interfaces: strikes.interfaces,
            speed_measurement_sd: strikes.speed_measurement_sd,
            plan: match &strikes.plan {
                Some(p) => beadfit::synth::read_plan(p)?,
                None => Vec::new(),
            },
            ..PerInterfaceSettings::default()
        }),
    };
    let setup = beadfit::setup::Setup::from_path(&setup_path)?;
    let file = read_settings(&settings)?;
    let s = beadfit::synth::SynthSettings {
        seed,
        velocity_sd,
        camera: file.camera,
        extraction: file.extraction,
        reduce: file.reduce,
        write_frames: frames,
        protocol,
    };
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    if !s.protocol.is_same_strike() {
        let data = beadfit::synth::synthesize_per_interface(&setup, &s)
            .with_context(|| format!("virtual experiment of {}", setup_path.display()))?;
        beadfit::synth::write_per_interface_dataset(&out, &setup, &data, &command)
            .with_context(|| format!("writing {}", out.display()))?;
        let speeds: Vec<f64> = data
            .truth
            .recordings
            .iter()
            .map(|r| r.striker_velocity)
            .collect();
        let (lo, hi) = speeds
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        println!(
            "wrote {}: {} recordings (one strike each, striker {lo:.4}-{hi:.4} m/s), {} observations{}",
            out.display(),
            data.recordings.len(),
            data.observations.len(),
            if frames { " (with frames)" } else { "" }
        );
        return Ok(());
    }
    let data = beadfit::synth::synthesize(&setup, &s)
        .with_context(|| format!("virtual experiment of {}", setup_path.display()))?;
    beadfit::synth::write_dataset(&out, &setup, &data, &command)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote {}: striker {:.4} m/s, {} observations, {} interfaces{}",
        out.display(),
        data.truth.striker_velocity,
        data.observations.len(),
        data.interface_traces.len(),
        if frames { " (with frames)" } else { "" }
    );
    Ok(())
}

fn measure(
    frames: PathBuf,
    interface: usize,
    out: PathBuf,
    method: MethodArg,
    timing: beadfit::measure::recording::TimingOptions,
    pixel_size: f64,
    reference: beadfit::measure::recording::Reference,
) -> Result<()> {
    let method = match method {
        MethodArg::HalfIntensity => beadfit::measure::ExtractionMethod::HalfIntensity,
        MethodArg::EdgeFit => beadfit::measure::ExtractionMethod::EdgeFit,
    };
    anyhow::ensure!(
        interface >= 1,
        "--interface {interface}: interfaces are numbered from 1"
    );
    let settings = beadfit::measure::ExtractionSettings {
        method,
        pixel_size_m: pixel_size,
        ..Default::default()
    };
    let m =
        beadfit::measure::recording::measure_recording_with(&frames, timing, &settings, reference)?;
    let traces = m.to_traces(interface, usize::MAX)?;
    let side = beadfit::measure::recording::metadata_path(&out);
    beadfit::output::write_json_atomic(&side, &m.metadata)?;
    beadfit::dataset::write_traces(&out, &traces)?;
    if !m.metadata.gaps.is_empty() {
        let list: Vec<String> = m
            .metadata
            .gaps
            .iter()
            .map(|g| format!("{} (t = {:e} s)", g.index, g.time_s))
            .collect();
        eprintln!(
            "warning: {} frame(s) missing from {}: {}; traces.csv has empty cells there",
            list.len(),
            frames.display(),
            list.join(", ")
        );
    }
    if let Some(g) = m.metadata.edges_lost {
        eprintln!(
            "warning: an edge is lost from frame {} (t = {:e} s) of {} on (a bead left the view?): the traces end at the frame before",
            g.index,
            g.time_s,
            frames.display()
        );
    }
    let count = m.metadata.edge_fit;
    if count.fit_fallbacks > 0 {
        eprintln!(
            "warning: the edge fit failed in {} of {} rows of {} ({:.2} %), which kept their half-intensity crossings (pixel-phase error up to about 0.04 px); check the frames there or use --method half-intensity throughout",
            count.fit_fallbacks,
            count.rows_located,
            frames.display(),
            100.0 * count.fit_fallbacks as f64 / count.rows_located.max(1) as f64
        );
    }
    println!(
        "wrote {} and {} ({} frames, {:.6} frames/s, first frame at {:e} s from the trigger, reference the mean of the first {} frame(s), beads {} and {})",
        out.display(),
        side.display(),
        m.index.len(),
        m.metadata.frame_rate_hz,
        m.metadata.first_frame_time_s,
        m.metadata.reference_frames,
        interface,
        interface + 1
    );
    Ok(())
}

fn observe(
    traces: Vec<PathBuf>,
    same_strike: bool,
    setup: PathBuf,
    out: PathBuf,
    settings: Option<PathBuf>,
    at: Option<PathBuf>,
) -> Result<()> {
    let setup = beadfit::setup::Setup::from_path(&setup)?;
    let n = setup.n_beads();
    let mut all: Vec<beadfit::dataset::Traces> = Vec::new();
    for p in &traces {
        all.push(beadfit::dataset::read_traces(p, n)?);
    }
    let set = if same_strike {
        beadfit::dataset::RecordingSet::same_strike(all, n)?
    } else {
        beadfit::dataset::RecordingSet::per_file(all)?
    };
    let s = read_settings(&settings)?.reduce;
    let reduced = match &at {
        None => beadfit::reduce::reduce_recordings(&set, &setup, &s)?,
        Some(at) => {
            let point = beadfit::measure::fit_point::FitPoint::read(at, &setup)?;
            let model = |rec: &beadfit::dataset::Recording| point.model_traces(rec);
            beadfit::reduce::reduce_recordings_at_model(&set, &setup, &s, &model)?
        }
    };
    for (name, why) in &reduced.unmodelled {
        eprintln!("warning: left out recording {name}: {why}");
    }
    for i in &reduced.incomplete {
        eprintln!(
            "warning: {}samples are missing (dropped frames or beads recorded for part of \
             the time); observables use rows {}..{} only (t = {:e} .. {:e} s) of {}",
            i.recording
                .as_ref()
                .map(|r| format!("recording {r}: "))
                .unwrap_or_default(),
            i.rows.start,
            i.rows.end,
            i.time_s.0,
            i.time_s.1,
            i.len
        );
    }
    for c in &reduced.cut {
        eprintln!(
            "warning: left out contact {}{}: {}",
            c.contact,
            c.recording
                .as_ref()
                .map(|r| format!(" (recording {r})"))
                .unwrap_or_default(),
            c.why
        );
    }
    for u in &reduced.unstable {
        eprintln!(
            "warning: left out {} of {} {}{}: in {:.0} % of the bootstrap replicas the noise moved it to another pulse or peak, or lost it",
            u.kind.as_str(),
            match u.kind.index_kind() {
                beadfit::dataset::IndexKind::Bead => "bead",
                _ => "contact",
            },
            u.index,
            u.recording
                .as_ref()
                .map(|r| format!(" (recording {r})"))
                .unwrap_or_default(),
            100.0 * u.fraction
        );
    }
    let companion =
        beadfit::dataset::write_observations_with_correlations(&out, &reduced.observations)?;
    println!(
        "wrote {}: {} observations from {} recording(s){}",
        out.display(),
        reduced.observations.len(),
        reduced.observations.recording_count(),
        if reduced.merged.is_empty() {
            String::new()
        } else {
            format!(" (left out merged pulses at contacts {:?})", reduced.merged)
        }
    );
    println!("{}", reduced.noise_summary());
    if let Some(c) = companion {
        println!(
            "wrote {}: {} correlated pairs (observations that share a bead's trace)",
            c.display(),
            reduced.observations.correlations().len()
        );
    }
    Ok(())
}

fn design_cmd(path: PathBuf, out: PathBuf) -> Result<()> {
    use beadfit::planning::{run_design, Design, PlanReport};
    let design = Design::from_path(&path)?;
    let result = run_design(&design, &out)?;
    let line = |p: &PlanReport| {
        let sds: Vec<String> = p
            .parameters
            .iter()
            .map(|q| {
                format!(
                    "{} sd {:.4e} ({:.3} %)",
                    q.target,
                    q.expected_sd,
                    100.0 * q.expected_sd / q.nominal.abs()
                )
            })
            .collect();
        println!(
            "{}: {} strikes at {} speed(s): {}",
            p.label,
            p.strikes,
            p.speeds_used,
            sds.join(", ")
        );
    };
    line(&result.chosen);
    line(&result.unconstrained);
    line(&result.every_interface);
    if let Some(p) = &result.evaluated {
        line(p);
    }
    for p in [
        &result.chosen,
        &result.unconstrained,
        &result.every_interface,
    ] {
        if p.min_ess < beadfit::planning::MIN_ESS {
            eprintln!(
                "warning: {}: a simulated experiment's importance sample has an effective size of {:.0}",
                p.label, p.min_ess
            );
        }
    }
    for (name, why) in &result.candidates_left_out {
        eprintln!("warning: candidate {name} left out: {why}");
    }
    println!("wrote {}", out.display());
    Ok(())
}

fn fit(study: PathBuf, out: PathBuf) -> Result<()> {
    let study = beadfit::calibrate::study::Study::from_path(&study)?;
    if let Some(w) = study.recordings_warning() {
        eprintln!("warning: {w}");
    }
    if let Some(c) = &study.correlations_file {
        println!(
            "correlations: {} ({} correlated pairs)",
            c.display(),
            study.observations.correlations().len()
        );
    }
    let report = beadfit::calibrate::fit::run_fit(&study)
        .with_context(|| format!("fitting {}", study.path.display()))?;
    beadfit::calibrate::fit::write_fit_dir(&out, &report)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    for p in &report.parameters {
        println!(
            "{:<40} {:>14.6e}  sd {:>11.4e}  95% [{:.6e}, {:.6e}]{}",
            p.target,
            p.estimate,
            p.sd,
            p.ci95[0],
            p.ci95[1],
            p.bound
                .map(|b| format!("  AT {b} BOUND"))
                .unwrap_or_default()
        );
    }
    for r in &report.restitution {
        println!(
            "restitution for {}: e = {:.4} (95% [{:.4}, {:.4}])",
            r.target, r.e, r.ci95[0], r.ci95[1]
        );
    }
    for r in &report.restitution_at_speed {
        println!(
            "restitution at {:.3} m/s, contacts {}: e = {:.4} (95% [{:.4}, {:.4}])",
            r.speed,
            contact_list(&r.contacts),
            r.e,
            r.ci95[0],
            r.ci95[1]
        );
    }
    for s in &report.systematics {
        let each: Vec<String> = s
            .each
            .iter()
            .map(|(t, share)| format!("{t} {:.0} %", 100.0 * share))
            .collect();
        println!(
            "systematics carry {:.0} % of the variance of {} ({}): without them its interval would be {:.2} as wide",
            100.0 * s.share,
            s.target,
            each.join(", "),
            (1.0 - s.share).max(0.0).sqrt()
        );
    }
    println!(
        "chi-square {:.3} for {:.1} dof (reduced {:.3}, p = {:.3}{}); {} forward runs ({} failed); status {}",
        report.chi_square,
        report.dof,
        report.reduced_chi_square,
        report.chi_square_p_value,
        if report.misfit() {
            ": the model does not fit the data"
        } else {
            ""
        },
        report.forward_evaluations,
        report.failed_evaluations,
        report.status
    );
    for w in report.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(())
}

fn study(study: PathBuf, reports: PathBuf, runs: PathBuf, quick: bool) -> Result<()> {
    let options = beadfit::report::StudyOptions {
        reports,
        runs,
        quick,
    };
    let start = std::time::Instant::now();
    let mut last = 0u64;
    let mut progress = |p: &beadfit::sample::Progress| {
        if p.iteration * 10 / p.total_iterations.max(1) > last * 10 / p.total_iterations.max(1) {
            eprintln!(
                "sample: iteration {}/{} ({:.0} s)",
                p.iteration,
                p.total_iterations,
                start.elapsed().as_secs_f64()
            );
        }
        last = p.iteration;
        std::ops::ControlFlow::Continue(())
    };
    let o = beadfit::report::run_study(&study, &options, &mut progress)
        .with_context(|| format!("study {}", study.display()))?;
    println!(
        "wrote {}/report.md in {:.1} s: {}",
        o.report_dir.display(),
        o.wall_time_s,
        o.headline
    );
    Ok(())
}

fn report(dir: PathBuf) -> Result<()> {
    let headline =
        beadfit::report::render_dir(&dir).with_context(|| format!("report {}", dir.display()))?;
    println!("wrote {}/report.md: {headline}", dir.display());
    Ok(())
}

fn reproduce(
    studies: PathBuf,
    reports: PathBuf,
    runs: PathBuf,
    quick: bool,
    shard: Option<String>,
) -> Result<()> {
    let options = beadfit::report::StudyOptions {
        reports,
        runs,
        quick,
    };
    if let Some(text) = shard {
        let shard = beadfit::sbc::Shard::parse(&text)?;
        let path = beadfit::report::reproduce_shard(&studies, &options, shard, &mut |line| {
            eprintln!("{line}")
        })
        .with_context(|| format!("reproduce {} (shard {text})", studies.display()))?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    let s = beadfit::report::reproduce(&studies, &options, &mut |line| eprintln!("{line}"))
        .with_context(|| format!("reproduce {}", studies.display()))?;
    println!(
        "wrote {} ({} studies) in {:.1} s",
        s.index.display(),
        s.studies.len(),
        s.wall_time_s
    );
    Ok(())
}

fn sample(study: PathBuf, out: PathBuf, resume: bool) -> Result<()> {
    let study = beadfit::calibrate::study::Study::from_path(&study)?;
    if let Some(w) = study.recordings_warning() {
        eprintln!("warning: {w}");
    }
    let mut reporter = beadfit::progress::SampleProgress::new();
    let mut progress = |p: &beadfit::sample::Progress| {
        reporter.update(p);
        std::ops::ControlFlow::Continue(())
    };
    let report = beadfit::posterior::run_sample(&study, &out, resume, &mut progress)
        .with_context(|| format!("sampling {}", study.path.display()))?;
    reporter.finish();
    println!("wrote {}", out.display());
    println!(
        "{:<44} {:>13} {:>12} {:>13} {:>13} {:>7} {:>8}",
        "name", "mean", "sd", "q5", "q95", "rhat", "ess_bulk"
    );
    for r in report
        .summary
        .iter()
        .filter(|r| !r.name.starts_with("predicted.") && !r.name.starts_with("log_lik."))
    {
        println!(
            "{:<44} {:>13.6e} {:>12.4e} {:>13.6e} {:>13.6e} {:>7.4} {:>8.0}",
            r.name, r.mean, r.sd, r.q5, r.q95, r.rhat, r.ess_bulk
        );
    }
    for r in &report.restitution_at_speed {
        println!(
            "restitution at {:.3} m/s, contacts {}: e = {:.4} sd {:.4} (95% HDI [{:.4}, {:.4}])",
            r.speed,
            contact_list(&r.contacts),
            r.mean,
            r.sd,
            r.hdi95[0],
            r.hdi95[1]
        );
    }
    for w in &report.warnings {
        println!("warning: {w}");
    }
    println!(
        "{} evaluations ({} failed simulations rejected), {:.1} s{}, min bulk ESS/s {:.2}",
        report.evaluations,
        report.rejected_failures,
        report.wall_time_s,
        if report.loo_refit_time_s > 0.0 {
            format!(
                " ({:.1} s of it the exact leave-one-out refits, [sample] loo_refit)",
                report.loo_refit_time_s
            )
        } else {
            String::new()
        },
        report.min_ess_bulk_per_s
    );
    if let Some(l) = &report.loo {
        println!(
            "leave one recording out (PSIS-LOO, {} recordings): elpd_loo {:.2} ± {:.2}, \
             p_loo {:.2}; Pareto k above {:.2}: {}",
            l.recordings.len(),
            l.loo.elpd,
            l.loo.se,
            l.loo.p_loo,
            l.loo.good_k,
            if l.high_k.is_empty() {
                "none".to_string()
            } else {
                l.high_k.join(", ")
            }
        );
        if !l.refit.is_empty() {
            println!(
                "  refitted exactly without them (Pareto k too high for importance sampling): {}",
                l.refit.join(", ")
            );
        }
    }
    if let Some(c) = &report.ppc {
        println!("{}", c.summary_line());
    }
    if let Some(c) = &report.stop_check {
        if c.met {
            println!(
                "stopped at {} stored steps: target met (min bulk ESS {:.0}, max R-hat {:.4}, \
                 {:.0} autocorrelation times)",
                c.stored_steps,
                c.min_ess_bulk,
                c.max_rhat,
                c.stored_steps as f64 / c.max_tau
            );
        } else {
            println!(
                "warning: the stop target was not met in the maximum {} stored steps (min bulk \
                 ESS {:.0}, max R-hat {:.4}, {:.0} autocorrelation times); raise [sample] steps",
                c.stored_steps,
                c.min_ess_bulk,
                c.max_rhat,
                c.stored_steps as f64 / c.max_tau
            );
        }
    }
    Ok(())
}

fn sweep(
    setup: PathBuf,
    out: PathBuf,
    points: Option<usize>,
    settings: Option<PathBuf>,
) -> Result<()> {
    let setup = beadfit::setup::Setup::from_path(&setup)?;
    let mut settings = match settings {
        Some(path) => beadfit::sweep::SweepSettings::from_path(path)?,
        None => beadfit::sweep::SweepSettings::default(),
    };
    if let Some(n) = points {
        settings = settings.with_points(n);
    }
    let result = beadfit::sweep::run_sweep(&setup, &settings)
        .with_context(|| format!("sweeping {}", setup.path().display()))?;
    beadfit::sweep::write_sweep_dir(&out, &result)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    println!(
        "{:<14} {:>11} {:>9} {:>14} {:>12} {:>14} {:>13}",
        "material", "radius mm", "r/R", "peak u um", "t_peak ms", "peak E_loc mJ", "lifetime ms"
    );
    for r in result.rows() {
        println!(
            "{:<14} {:>11.4} {:>9.4} {:>14.2} {:>12.4} {:>14.3} {:>13.4}{}",
            r.material,
            r.radius_m * 1e3,
            r.radius_fraction,
            r.peak_displacement_m * 1e6,
            r.time_of_peak_s * 1e3,
            r.peak_localized_energy_j * 1e3,
            r.lifetime_s * 1e3,
            match r.lifetime_status {
                beadfit::sweep::LifetimeStatus::Complete => "",
                beadfit::sweep::LifetimeStatus::Censored => "  (censored: simulate longer)",
                beadfit::sweep::LifetimeStatus::NoEnergy => "  (no energy reached the impurity)",
            }
        );
    }
    println!(
        "{} points in {:.1} s",
        result.points.len(),
        result.wall_time_s
    );
    Ok(())
}

fn bench(
    setups: PathBuf,
    study: PathBuf,
    runs: usize,
    quick: bool,
    json: bool,
    posterior: bool,
    protocol_study: PathBuf,
) -> Result<()> {
    let select = beadfit::bench::SuiteSelection {
        methods: !quick,
        scaling: !quick,
        log_density: true,
    };
    if !json {
        println!(
            "{:<34} {:>5}  {:>11}  {:>8}  {:>11}  {:>10}  method",
            "case", "beads", "ms/run", "rhs", "arrival err", "peak err"
        );
    }
    let opt =
        |x: Option<f64>, scale: f64| x.map_or("-".to_string(), |v| format!("{:.2e}", v * scale));
    let cases = beadfit::bench::suite(&setups, &study, runs, select, &mut |c| {
        if !json {
            println!(
                "{:<34} {:>5}  {:>11.4}  {:>8}  {:>9} ns  {:>10}  {}",
                c.name,
                c.beads,
                c.median_s_per_run * 1e3,
                c.rhs_evaluations.map_or("-".to_string(), |e| e.to_string()),
                opt(c.arrival_error_s, 1e9),
                opt(c.peak_force_rel_error, 1.0),
                c.method
            );
        }
    })
    .context("benchmark")?;
    if !json {
        if let Some(ld) = cases.iter().find(|c| c.name.ends_with("/log_density")) {
            println!(
                "{}: {:.0} log-density evaluations/s (single thread)",
                ld.name,
                1.0 / ld.median_s_per_run
            );
        }
    }
    let mut post = Vec::new();
    if posterior {
        let mut runs = vec![(
            study.clone(),
            Some((
                beadfit::bench::POSTERIOR_WARMUP,
                beadfit::bench::POSTERIOR_STEPS,
            )),
        )];
        if protocol_study.as_os_str() != "none" {
            runs.push((protocol_study.clone(), None));
        }
        for (path, length) in runs {
            let p = beadfit::bench::posterior_case(&path, length)
                .with_context(|| format!("posterior benchmark of {}", path.display()))?;
            if !json {
                println!(
                    "{}: {} threads, {} + {} iterations{}, {} evaluations ({:.0}/s): fit {:.1} s, \
                     total {:.1} s; min bulk ESS {:.0} ({}), {:.1} ESS/s, max R-hat {:.4}",
                    p.name,
                    p.threads,
                    p.warmup,
                    p.steps,
                    match p.target_met {
                        Some(true) => " (stopped at its target)",
                        Some(false) => " (its target NOT met)",
                        None => "",
                    },
                    p.evaluations,
                    p.evaluations_per_s,
                    p.fit_s,
                    p.wall_s,
                    p.min_ess_bulk,
                    p.min_ess_parameter,
                    p.ess_bulk_per_s,
                    p.max_rhat
                );
            }
            post.push(p);
        }
    }
    if json {
        let mut out = serde_json::json!({ "cases": cases });
        if !post.is_empty() {
            out["posterior"] = serde_json::to_value(&post)?;
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}

/// `beadfit compare`: the PSIS-LOO comparison table.
fn sbc(
    study: PathBuf,
    out: PathBuf,
    replications: usize,
    seed: u64,
    draws: usize,
    bins: usize,
    shard: Option<String>,
) -> Result<()> {
    let study = beadfit::calibrate::study::Study::from_path(&study)?;
    let model = beadfit::sbc::StudyModel::new(&study)
        .with_context(|| format!("SBC of {}", study.path.display()))?;
    let run = beadfit::posterior::SampleSettings::from_study(&study)?.run;
    let settings = beadfit::sbc::SbcSettings {
        replications,
        seed,
        draws,
        bins,
        // The study's own sampler, at its fixed length (ranks need a fixed run).
        run: beadfit::sample::config::RunConfig { stop: None, ..run },
    };
    let shard = match &shard {
        Some(text) => beadfit::sbc::Shard::parse(text)?,
        None => beadfit::sbc::Shard::WHOLE,
    };
    let t0 = std::time::Instant::now();
    let part = beadfit::sbc::run_sbc_shard(&model, &settings, shard)
        .with_context(|| format!("SBC of {}", study.path.display()))?;
    if shard == beadfit::sbc::Shard::WHOLE {
        write_sbc(&out, beadfit::sbc::merge_shards(vec![part])?)?;
    } else {
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        let path = out.join(format!("sbc_shard_{}_of_{}.json", shard.index, shard.count));
        beadfit::output::write_json_atomic(&path, &part)?;
        println!(
            "wrote {}: {} of {} replications in {:.0} s",
            path.display(),
            part.replications.len(),
            settings.replications,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn write_sbc(out: &std::path::Path, result: beadfit::sbc::SbcResult) -> Result<()> {
    let dir = beadfit::output::AtomicDir::new(out)?;
    beadfit::output::write_json_atomic(&dir.path("sbc.json"), &result)?;
    let report = result.report();
    std::fs::write(dir.path("sbc.txt"), &report)
        .with_context(|| format!("writing {}", out.join("sbc.txt").display()))?;
    dir.commit()?;
    print!("{report}");
    println!("wrote {}", out.display());
    Ok(())
}

fn merge(inputs: Vec<PathBuf>, out: PathBuf) -> Result<()> {
    // A reports folder of `reproduce --shard`: its index.md from the shard records.
    if let [dir] = inputs.as_slice() {
        let reproduce_records = dir.is_dir()
            && !beadfit::output::files_named(dir, "index_shard_", "")
                .with_context(|| format!("reading {}", dir.display()))?
                .is_empty();
        if reproduce_records {
            anyhow::ensure!(
                out == *dir,
                "merging reproduce shards writes index.md into their reports folder: give --out {}",
                dir.display()
            );
            let s = beadfit::report::merge_reproduce_shards(dir)?;
            println!(
                "wrote {} ({} studies, {:.1} s in all shards)",
                s.index.display(),
                s.studies.len(),
                s.wall_time_s
            );
            return Ok(());
        }
    }
    let shards = beadfit::sbc::read_shards(&inputs)?;
    let result = beadfit::sbc::merge_shards(shards).context("merging the shards")?;
    write_sbc(&out, result)
}

fn compare(models: Vec<String>, out: Option<PathBuf>) -> Result<()> {
    let loaded = models
        .iter()
        .map(|m| beadfit::loo::load_model(m))
        .collect::<Result<Vec<_>, _>>()
        .map_err(anyhow::Error::msg)?;
    let rows = beadfit::loo::compare(&loaded)?;
    print!("{}", beadfit::loo::comparison_table(&rows));
    if let Some(path) = out {
        beadfit::output::write_file_atomic(&path, beadfit::loo::comparison_csv(&rows).as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// `beadfit restitution --setup`: e(V) of every distinct contact of the setup.
fn setup_restitution(path: PathBuf, speeds: Vec<f64>, json: bool) -> Result<()> {
    let setup = beadfit::setup::Setup::from_path(&path)?;
    let chain = Chain::from_setup(&setup)?;
    let speeds = if speeds.is_empty() {
        vec![chain.striker_velocity]
    } else {
        speeds
    };
    if let Some(bad) = speeds.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        anyhow::bail!("--speeds: {bad} is not a speed > 0 m/s");
    }
    let mut rows = Vec::new();
    for &v in &speeds {
        rows.extend(
            beadfit::restitution::chain_restitution(&chain, v)
                .with_context(|| format!("{}: collision at {v} m/s", path.display()))?,
        );
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "setup": path.display().to_string(),
                "law": chain.law.kind.name(),
                "clip_tensile": chain.law.clip_tensile,
                "mass_convention": "effective mass m* = m_a m_b/(m_a+m_b); m_N for the wall",
                "contacts": rows,
            }))?
        );
    } else {
        println!(
            "{}: contact law {}, clip_tensile = {} (effective mass m*; m_N for the wall)",
            path.display(),
            chain.law.kind,
            chain.law.clip_tensile
        );
        let second = chain.law.kind.second_parameter();
        println!(
            "speed_m_s  e         {:<11} {}contacts",
            chain.law.kind.parameter(),
            second.map_or(String::new(), |s| format!("{s:<11} "))
        );
        for r in &rows {
            let c = &r.contacts;
            let list = if c.len() > 3 {
                format!("{}-{} ({} contacts)", c[0], c[c.len() - 1], c.len())
            } else {
                format!("{c:?}")
            };
            let ratio = r.ratio.map_or(String::new(), |x| format!("{x:<11.5} "));
            println!(
                "{:<10} {:.6}  {:<11.5e} {ratio}{list}",
                r.speed, r.e, r.parameter
            );
        }
    }
    Ok(())
}

fn restitution(alpha: Option<f64>, e: Option<f64>, clip: bool, json: bool) -> Result<()> {
    let law = ContactLaw::tsuji(clip);
    let (alpha, e) = match (alpha, e) {
        (Some(a), _) => (a, beadfit::restitution::restitution(a, law)?),
        (None, Some(e)) => (beadfit::restitution::alpha_from_restitution(e, law)?, e),
        (None, None) => anyhow::bail!("give --alpha or --e"),
    };
    if json {
        println!(
            "{}",
            serde_json::json!({ "alpha": alpha, "e": e, "clip_tensile": clip, "mass_convention": "effective mass m* = m_a m_b/(m_a+m_b)" })
        );
    } else {
        println!("alpha = {alpha:.6}  e = {e:.6}  (Tsuji damping with the effective mass m*; clip_tensile = {clip})");
    }
    Ok(())
}

/// Keeps freed memory in the process's heap instead of returning it to the kernel.
///
/// A fit or a posterior runs the forward model 10^4-10^5 times, each run allocating the
/// same state and workspace vectors (2.4 MB for a 10,000-bead chain). glibc serves blocks
/// above its mmap threshold (128 KiB at start) with fresh mappings and trims the heap top
/// when they are freed, so every run paid page faults and zeroing again (12 % of a
/// 10,000-bead run). A 32 MiB mmap threshold (glibc's maximum on 64-bit) and a 1 GiB trim
/// threshold make the allocator reuse the blocks; memory use stays what the largest run
/// needs. Results do not change.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters; it is called before any thread
        // starts, and a refused value (return 0) leaves glibc's defaults in place.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        }
    }
}

fn main() -> ExitCode {
    tune_allocator();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate { setup, out } => simulate(setup, out),
        Command::Sweep {
            setup,
            out,
            points,
            settings,
        } => sweep(setup, out, points, settings),
        Command::Bench {
            setups,
            study,
            runs,
            quick,
            json,
            posterior,
            protocol_study,
        } => bench(setups, study, runs, quick, json, posterior, protocol_study),
        Command::Design { design, out } => design_cmd(design, out),
        Command::Fit { study, out } => fit(study, out),
        Command::Sample { study, out, resume } => sample(study, out, resume),
        Command::Study {
            study: file,
            outputs,
        } => study(file, outputs.reports, outputs.runs, outputs.quick),
        Command::Report { dir } => report(dir),
        Command::Reproduce {
            studies,
            outputs,
            shard,
        } => reproduce(studies, outputs.reports, outputs.runs, outputs.quick, shard),
        Command::Synth {
            setup,
            out,
            seed,
            velocity_sd,
            protocol,
            trigger_force,
            speeds,
            interfaces,
            speed_measurement_sd,
            plan,
            frames,
            settings,
        } => synth(
            setup,
            out,
            seed,
            velocity_sd,
            protocol,
            trigger_force,
            StrikeOptions {
                speeds,
                interfaces,
                speed_measurement_sd,
                plan,
            },
            frames,
            settings,
        ),
        Command::Measure {
            frames,
            interface,
            out,
            method,
            frame_rate,
            trigger_frame,
            pixel_size,
            reference_frames,
        } => {
            let timing = beadfit::measure::recording::TimingOptions {
                frame_rate,
                trigger_frame,
            };
            measure(
                frames,
                interface,
                out,
                method,
                timing,
                pixel_size,
                reference_frames,
            )
        }
        Command::Observe {
            traces,
            same_strike,
            setup,
            out,
            settings,
            at,
        } => observe(traces, same_strike, setup, out, settings, at),
        Command::Compare { models, out } => compare(models, out),
        Command::Sbc {
            study,
            out,
            replications,
            seed,
            draws,
            bins,
            shard,
        } => sbc(study, out, replications, seed, draws, bins, shard),
        Command::Merge { inputs, out } => merge(inputs, out),
        // clap refuses --alpha and --e with --setup.
        Command::Restitution {
            alpha: _,
            e: _,
            setup: Some(setup),
            speeds,
            clip_tensile: _,
            json,
        } => setup_restitution(setup, speeds, json),
        Command::Restitution {
            alpha,
            e,
            setup: None,
            speeds: _,
            clip_tensile,
            json,
        } => restitution(alpha, e, clip_tensile, json),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", beadfit::error_message(&err));
            ExitCode::from(2)
        }
    }
}

/// A list of contacts for a message: `1-46` for a long run, `[47]` for a few.
fn contact_list(c: &[usize]) -> String {
    if c.len() > 3 {
        format!("{}-{}", c[0], c[c.len() - 1])
    } else {
        format!("{c:?}")
    }
}
