//! The `beadfit` command line: parses arguments, calls one library function per command
//! ([`beadfit::commands`]), prints its outcome and maps errors to exit codes. Every rule
//! and message lives in the library.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

mod cli;
use cli::{Cli, Command};

use beadfit::commands::{self, Outcome};

/// Prints an outcome: its summary on standard output, its warnings on standard error.
fn emit<O: Outcome>(outcome: Result<O>) -> Result<()> {
    let o = outcome?;
    print!("{o}");
    for w in o.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(())
}

/// The sampler's progress for `beadfit study`: a line every tenth of the run.
fn study_progress() -> impl FnMut(&beadfit::sample::Progress) -> std::ops::ControlFlow<()> {
    let start = std::time::Instant::now();
    let mut last = 0u64;
    move |p: &beadfit::sample::Progress| {
        let total = p.total_iterations.max(1);
        if p.iteration * 10 / total > last * 10 / total {
            eprintln!(
                "sample: iteration {}/{} ({:.0} s)",
                p.iteration,
                p.total_iterations,
                start.elapsed().as_secs_f64()
            );
        }
        last = p.iteration;
        std::ops::ControlFlow::Continue(())
    }
}

fn sample(study: &std::path::Path, out: &std::path::Path, resume: bool) -> Result<()> {
    let mut reporter = beadfit::progress::SampleProgress::new();
    let mut progress = |p: &beadfit::sample::Progress| {
        reporter.update(p);
        std::ops::ControlFlow::Continue(())
    };
    let outcome = commands::sample::run(study, out, resume, &mut progress);
    reporter.finish();
    emit(outcome)
}

/// `beadfit calibrate`: stage lines and the sampler's progress on standard error.
fn calibrate(campaign: &std::path::Path, out: &std::path::Path, dry_run: bool) -> Result<()> {
    let mut reporter = beadfit::progress::SampleProgress::new();
    let mut progress = |p: &beadfit::sample::Progress| {
        reporter.update(p);
        std::ops::ControlFlow::Continue(())
    };
    let outcome = commands::calibrate::run(
        campaign,
        out,
        &commands::calibrate::CalibrateOptions { dry_run },
        &mut |line| eprintln!("{line}"),
        &mut progress,
    );
    reporter.finish();
    emit(outcome)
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
        Command::Simulate { setup, out } => emit(commands::simulate::run(&setup, &out)),
        Command::Sweep {
            setup,
            out,
            points,
            settings,
        } => emit(commands::sweep::run(
            &setup,
            &out,
            points,
            settings.as_deref(),
        )),
        Command::Bench(args) => {
            commands::bench::run(&args.request(), &mut |line| println!("{line}"))
        }
        Command::Design { design, out } => emit(commands::design::run(&design, &out)),
        Command::Calibrate {
            campaign,
            out,
            dry_run,
        } => calibrate(&campaign, &out, dry_run),
        Command::Init { folder, setup, out } => emit(commands::init::run(&folder, &setup, &out)),
        Command::Fit { study, out } => emit(commands::fit::run(&study, &out)),
        Command::Sample { study, out, resume } => sample(&study, &out, resume),
        Command::Study {
            study: file,
            outputs,
        } => emit(commands::study::run_study(
            &file,
            &outputs.options(),
            &mut study_progress(),
        )),
        Command::Report { dir } => emit(commands::study::render(&dir)),
        Command::Reproduce {
            studies,
            outputs,
            shard,
        } => emit(commands::study::reproduce(
            &studies,
            &outputs.options(),
            shard.as_deref(),
            &mut |line| eprintln!("{line}"),
        )),
        Command::Synth(args) => {
            let command = std::env::args().collect::<Vec<_>>().join(" ");
            emit(commands::synth::run(&args.request(command)))
        }
        Command::Measure(args) => emit(commands::measure::run(&args.request())),
        Command::Observe {
            traces,
            same_strike,
            setup,
            out,
            settings,
            at,
        } => emit(commands::observe::run(
            &traces,
            same_strike,
            &setup,
            &out,
            settings.as_deref(),
            at.as_deref(),
        )),
        Command::Compare { models, out } => emit(commands::compare::run(&models, out.as_deref())),
        Command::Sbc(args) => emit(commands::sbc::run(&args.request())),
        Command::Merge { inputs, out } => emit(commands::sbc::merge(&inputs, &out)),
        // clap refuses --alpha and --e with --setup.
        Command::Restitution {
            setup: Some(setup),
            speeds,
            json,
            ..
        } => emit(commands::restitution::of_setup(&setup, &speeds, json)),
        Command::Restitution {
            alpha,
            e,
            setup: None,
            clip_tensile,
            json,
            ..
        } => emit(commands::restitution::tsuji(alpha, e, clip_tensile, json)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", beadfit::error_message(&err));
            ExitCode::from(2)
        }
    }
}
