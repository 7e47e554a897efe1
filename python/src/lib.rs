//! `beadfit._native`: the Python bindings' native module (PyO3). The Python package
//! (`python/beadfit/__init__.py`) wraps these functions into numpy arrays, dataclasses and
//! ArviZ's InferenceData; every computation is the Rust library's, with its messages.
//!
//! Conventions: a setup is a file path or a JSON object of the setup file's tables
//! (converted to TOML and read by [`Setup::from_toml_str`], so it is validated like a
//! file); structured results cross as JSON text (fit.json's and posterior.json's own
//! serialization, so a result is the same as the binary's output file) and series as
//! lists of floats. The interpreter is released while the library computes; a posterior
//! run checks for Ctrl-C at every iteration.

use std::path::{Path, PathBuf};

use anyhow::Context;
use pyo3::exceptions::{PyKeyboardInterrupt, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use beadfit::calibrate::study::Study;
use beadfit::chain::Chain;
use beadfit::setup::Setup;

/// A library error as the binary prints it ([`beadfit::error_message`]),
/// raised as ValueError: every error here comes from the user's input or files.
fn value_error(e: anyhow::Error) -> PyErr {
    PyValueError::new_err(beadfit::error_message(&e))
}

/// The setup from a path or from a JSON object of its tables (named `name` in messages).
fn read_setup(path: Option<PathBuf>, json: Option<String>) -> anyhow::Result<Setup> {
    match (path, json) {
        (Some(p), None) => Ok(Setup::from_path(&p)?),
        (None, Some(j)) => {
            let value: toml::Value =
                serde_json::from_str(&j).context("the setup dict is not a TOML document")?;
            let text = toml::to_string(&value).context("the setup dict is not a TOML document")?;
            Ok(Setup::from_toml_str(&text, "setup (dict)")?)
        }
        _ => anyhow::bail!("give a setup: a path or a dict"),
    }
}

/// Simulates a setup: a dict of the series (sample-major lists) and the summary of
/// `beadfit simulate` (JSON text), with the incident-pulse observables.
#[pyfunction]
#[pyo3(signature = (path=None, json=None))]
fn simulate(py: Python<'_>, path: Option<PathBuf>, json: Option<String>) -> PyResult<Py<PyDict>> {
    let (setup, tr, obs, summary) = py
        .detach(|| -> anyhow::Result<_> {
            let setup = read_setup(path, json)?;
            let chain = Chain::from_setup(&setup)?;
            let tr = beadfit::simulate::simulate(&chain, &setup.spec().simulation)
                .with_context(|| format!("simulating {}", setup.path().display()))?;
            let (obs, summary) = beadfit::export::summarize_simulation(&setup, &chain, &tr);
            Ok((setup, tr, obs, summary))
        })
        .map_err(value_error)?;
    let d = PyDict::new(py);
    d.set_item("setup", setup.path().display().to_string())?;
    d.set_item("beads", tr.n)?;
    d.set_item("time", &tr.time)?;
    d.set_item("displacement", &tr.displacement)?;
    d.set_item("velocity", &tr.velocity)?;
    d.set_item("force", &tr.force)?;
    d.set_item("elastic_force", &tr.elastic_force)?;
    let energy = |f: fn(&beadfit::simulate::EnergySample) -> f64| -> Vec<f64> {
        tr.energy.iter().map(f).collect()
    };
    d.set_item("kinetic", energy(|e| e.kinetic))?;
    d.set_item("potential", energy(|e| e.potential))?;
    d.set_item("dissipated", energy(|e| e.dissipated))?;
    d.set_item("balance_error", energy(|e| e.balance_error))?;
    d.set_item("initial_energy", tr.initial_energy)?;
    d.set_item("observables", to_json(&obs)?)?;
    d.set_item("summary", to_json(&summary)?)?;
    Ok(d.unbind())
}

/// JSON text of a serializable value.
fn to_json<T: serde::Serialize>(v: &T) -> PyResult<String> {
    serde_json::to_string(v).map_err(|e| value_error(e.into()))
}

/// Observations as JSON rows (recording, kind, index, value, sigma), in their order; the
/// recording is "" for observations without a recording column (one strike).
fn observation_rows(o: &beadfit::dataset::Observations) -> Vec<serde_json::Value> {
    o.iter()
        .enumerate()
        .map(|(i, x)| {
            serde_json::json!({
                "recording": if o.has_recording_column() { o.recording_of(i) } else { "" },
                "kind": x.kind.as_str(),
                "index": x.index,
                "value": x.value,
                "sigma": x.sigma,
            })
        })
        .collect()
}

/// Reduces recordings to observations (`beadfit observe`): `files` are traces files,
/// `tables` (name, CSV text) pairs of traces given as arrays; each is one recording
/// unless `same_strike`; `at` a fit (folder or fit.json) to calibrate the noise on
/// (`observe --at`). Returns the observations as JSON (recording, kind, index,
/// value, sigma; correlations; the warnings the binary prints) and writes them to `out`
/// (with the correlations' companion file) if given.
#[pyfunction]
#[pyo3(signature = (files, tables, setup_path=None, setup_json=None, same_strike=false, out=None, at=None))]
#[allow(clippy::too_many_arguments)]
fn observe(
    py: Python<'_>,
    files: Vec<PathBuf>,
    tables: Vec<(String, String)>,
    setup_path: Option<PathBuf>,
    setup_json: Option<String>,
    same_strike: bool,
    out: Option<PathBuf>,
    at: Option<PathBuf>,
) -> PyResult<String> {
    py.detach(|| -> anyhow::Result<String> {
        let setup = read_setup(setup_path, setup_json)?;
        let mut all = beadfit::commands::observe::read_traces(&files, setup.n_beads())?;
        for (name, text) in &tables {
            let path = Path::new(name).with_extension("csv");
            all.push(beadfit::dataset::parse_traces(
                text.as_bytes(),
                &path,
                setup.n_beads(),
            )?);
        }
        let settings = beadfit::reduce::ReduceSettings::default();
        let reduced =
            beadfit::commands::observe::reduce(&setup, all, same_strike, &settings, at.as_deref())?;
        let warnings = beadfit::commands::observe::warnings(&reduced);
        let reduced = match &out {
            Some(out) => {
                beadfit::commands::observe::write(out, reduced)
                    .with_context(|| format!("writing {}", out.display()))?
                    .reduced
            }
            None => reduced,
        };
        let o = &reduced.observations;
        let rows = observation_rows(o);
        let unstable: Vec<serde_json::Value> = reduced
            .unstable
            .iter()
            .map(|u| {
                serde_json::json!({
                    "recording": u.recording,
                    "kind": u.kind.as_str(),
                    "index": u.index,
                    "fraction": u.fraction,
                })
            })
            .collect();
        let correlations: Vec<serde_json::Value> = o
            .correlations()
            .iter()
            .map(|c| serde_json::json!([c.a, c.b, c.rho]))
            .collect();
        Ok(serde_json::json!({
            "observations": rows,
            "correlations": correlations,
            "unstable": unstable,
            "merged": reduced.merged,
            "noise": reduced.noise,
            "noise_summary": reduced.noise_summary(),
            "unmodelled": reduced.unmodelled,
            "warnings": warnings,
        })
        .to_string())
    })
    .map_err(value_error)
}

/// Fits a study (`beadfit fit`): fit.json's content as JSON text; the folder `out`
/// written as the binary writes it, if given.
#[pyfunction]
#[pyo3(signature = (study, out=None))]
fn fit(py: Python<'_>, study: PathBuf, out: Option<PathBuf>) -> PyResult<String> {
    py.detach(|| -> anyhow::Result<String> {
        let study = Study::from_path(&study)?;
        let report = beadfit::calibrate::fit::run_fit(&study)
            .with_context(|| format!("fitting {}", study.path.display()))?;
        if let Some(out) = &out {
            beadfit::calibrate::fit::write_fit_dir(out, &report)
                .with_context(|| format!("writing {}", out.display()))?;
        }
        Ok(serde_json::to_string(&report)?)
    })
    .map_err(value_error)
}

/// Samples a study's posterior into `out` (`beadfit sample`): JSON text of posterior.json's
/// content (`report`) and the study's observations (`observations`, rows as `observe`
/// gives them); the draws are `out/draws_chain_K.csv`. `progress`, if given, is called
/// as `progress(iteration, total, acceptance, failures)` at every hundredth of the run
/// (and when the sampler starts again for a leave-one-out refit, with a smaller
/// iteration), in the interpreter, so a notebook shows what it prints. Ctrl-C stops the
/// run at the next iteration (its checkpoint kept, so `resume` continues it) and raises
/// KeyboardInterrupt; an exception in `progress` stops it too and is raised.
#[pyfunction]
#[pyo3(signature = (study, out, resume=false, progress=None))]
fn sample(
    py: Python<'_>,
    study: PathBuf,
    out: PathBuf,
    resume: bool,
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    let mut stopped: Option<PyErr> = None;
    let result = py.detach(|| -> anyhow::Result<String> {
        let study = Study::from_path(&study)?;
        let mut on_progress = progress_reporter(progress.as_ref(), &mut stopped);
        let report = beadfit::posterior::run_sample(&study, &out, resume, &mut on_progress)
            .with_context(|| format!("sampling {}", study.path.display()))?;
        let report = serde_json::to_value(report)?;
        Ok(serde_json::json!({
            "report": report,
            "observations": observation_rows(&study.observations),
        })
        .to_string())
    });
    finish(
        py,
        result,
        stopped,
        "sampling interrupted; its checkpoint is kept: call sample(..., resume=True) to continue",
    )
}

/// A run's result, or what stopped it: Ctrl-C as KeyboardInterrupt with `interrupted`,
/// an exception of the progress callback as itself.
fn finish(
    py: Python<'_>,
    result: anyhow::Result<String>,
    stopped: Option<PyErr>,
    interrupted: &'static str,
) -> PyResult<String> {
    if let Some(e) = stopped {
        if e.is_instance_of::<PyKeyboardInterrupt>(py) {
            return Err(PyKeyboardInterrupt::new_err(interrupted));
        }
        return Err(e);
    }
    result.map_err(value_error)
}

/// The sampler's progress handed to the interpreter (`sample`'s docs): `progress`
/// called at every hundredth of the run, Ctrl-C and an exception in `progress` stop the
/// run, kept in `stopped`.
fn progress_reporter<'a>(
    progress: Option<&'a Py<PyAny>>,
    stopped: &'a mut Option<PyErr>,
) -> impl FnMut(&beadfit::sample::Progress) -> std::ops::ControlFlow<()> + 'a {
    let mut last = (0u64, 0u64);
    move |p: &beadfit::sample::Progress| {
        let hundredth = p.iteration * 100 / p.total_iterations.max(1);
        let report =
            p.iteration < last.0 || hundredth > last.1 || p.iteration == p.total_iterations;
        let outcome = Python::attach(|py| -> PyResult<()> {
            py.check_signals()?;
            if let (true, Some(f)) = (report, progress) {
                f.call1(
                    py,
                    (p.iteration, p.total_iterations, p.acceptance, p.failures),
                )?;
            }
            Ok(())
        });
        last = (p.iteration, hundredth);
        match outcome {
            Ok(()) => std::ops::ControlFlow::Continue(()),
            Err(e) => {
                *stopped = Some(e);
                std::ops::ControlFlow::Break(())
            }
        }
    }
}

/// Runs a campaign (`beadfit calibrate`) into `out`: JSON text with every stage's line
/// (`stages`: stage, status, seconds), the warnings, and, when the report exists, its
/// folder, headline and results.json's content (`report_dir`, `headline`, `results`),
/// posterior.json's content (`posterior`, with `posterior_dir` holding the draws) and the
/// observations of the second pass (`observations`). Stage lines go to `log(line)` if
/// given; `progress` as `sample`'s. Ctrl-C stops the run (the next run resumes it) and
/// raises KeyboardInterrupt.
#[pyfunction]
#[pyo3(signature = (campaign, out, dry_run=false, progress=None, log=None))]
fn calibrate(
    py: Python<'_>,
    campaign: PathBuf,
    out: PathBuf,
    dry_run: bool,
    progress: Option<Py<PyAny>>,
    log: Option<Py<PyAny>>,
) -> PyResult<String> {
    let mut stopped: Option<PyErr> = None;
    let result = py.detach(|| -> anyhow::Result<String> {
        let mut on_progress = progress_reporter(progress.as_ref(), &mut stopped);
        let mut on_log = |line: &str| {
            if let Some(f) = log.as_ref() {
                let _ = Python::attach(|py| f.call1(py, (line,)));
            }
        };
        let c = beadfit::commands::calibrate::run(
            &campaign,
            &out,
            &beadfit::commands::calibrate::CalibrateOptions { dry_run },
            &mut on_log,
            &mut on_progress,
        )?;
        let mut value = serde_json::json!({
            "stages": c.stages,
            "warnings": beadfit::commands::Outcome::warnings(&c),
        });
        if let Some((dir, headline)) = &c.report {
            let results: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
                dir.join(beadfit::report::RESULTS_FILE),
            )?)?;
            let study = Study::from_path(out.join("study.toml"))?;
            let posterior_dir = out.join("runs").join(study.name()).join("posterior");
            let posterior: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(posterior_dir.join("posterior.json"))
                    .with_context(|| format!("reading {}", posterior_dir.display()))?,
            )?;
            value["report_dir"] = dir.display().to_string().into();
            value["headline"] = headline.clone().into();
            value["results"] = results;
            value["posterior"] = posterior;
            value["posterior_dir"] = posterior_dir.display().to_string().into();
            value["observations"] = observation_rows(&study.observations).into();
        }
        Ok(value.to_string())
    });
    finish(
        py,
        result,
        stopped,
        "calibrate interrupted; the next calibrate on the same folder resumes it",
    )
}

/// Tsuji's alpha and the coefficient of restitution e, one from the other (`beadfit
/// restitution`): returns (alpha, e).
#[pyfunction]
#[pyo3(signature = (alpha=None, e=None, clip_tensile=false))]
fn restitution(alpha: Option<f64>, e: Option<f64>, clip_tensile: bool) -> PyResult<(f64, f64)> {
    let law = beadfit::contact::ContactLaw::tsuji(clip_tensile);
    let r = match (alpha, e) {
        (Some(a), None) => beadfit::restitution::restitution(a, law).map(|e| (a, e)),
        (None, Some(e)) => beadfit::restitution::alpha_from_restitution(e, law).map(|a| (a, e)),
        _ => return Err(PyValueError::new_err("give alpha or e (one of them)")),
    };
    r.map_err(|e| value_error(e.into()))
}

/// The library's version.
#[pyfunction]
fn version() -> &'static str {
    beadfit::VERSION
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(observe, m)?)?;
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(sample, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(restitution, m)?)?;
    m.add_function(wrap_pyfunction!(version, m)?)?;
    Ok(())
}
