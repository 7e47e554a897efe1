//! Criterion benchmarks of the forward model: the same cases as `beadfit bench`
//! (see `beadfit::bench`), timed by criterion. Run with `cargo bench`.

use beadfit::chain::Chain;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;
use std::path::PathBuf;

use beadfit::bench::{default_configuration, run_observables, SCALING_BEADS, STEEL_DURATION};
use beadfit::sample::LogDensity;
use beadfit::setup::Setup;
use beadfit::simulate::SimulationSettings;

fn data(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn reference_setups(c: &mut Criterion) {
    let mut g = c.benchmark_group("reference");
    for (file, name, duration) in [
        ("steel_chain.toml", "steel_reference", STEEL_DURATION),
        (
            "ptfe_chain.toml",
            "ptfe_reference",
            beadfit::bench::PTFE_DURATION,
        ),
        (
            "steel_ptfe_impurity.toml",
            "impurity_reference",
            beadfit::bench::IMPURITY_DURATION,
        ),
    ] {
        let setup = Setup::from_path(data("data/setups").join(file)).expect("setup");
        let chain = Chain::from_setup(&setup).expect("chain");
        let settings = SimulationSettings {
            duration,
            ..default_configuration(&setup)
        };
        let obs = setup.spec().observables;
        g.bench_function(name, |b| {
            b.iter(|| black_box(run_observables(&chain, &settings, &obs).expect("run")))
        });
    }
    g.finish();
}

fn chain_length(c: &mut Criterion) {
    let steel = Setup::from_path(data("data/setups/steel_chain.toml")).expect("setup");
    let mut g = c.benchmark_group("steel_chain");
    g.sample_size(20);
    for n in SCALING_BEADS {
        let mut spec = steel.spec().clone();
        spec.chain.beads = n;
        let setup = Setup::from_spec(spec, steel.path()).expect("setup");
        let chain = Chain::from_setup(&setup).expect("chain");
        let settings = SimulationSettings {
            duration: STEEL_DURATION,
            ..default_configuration(&setup)
        };
        let obs = setup.spec().observables;
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(run_observables(&chain, &settings, &obs).expect("run")))
        });
    }
    g.finish();
}

fn ptfe_log_density(c: &mut Criterion) {
    let study = beadfit::calibrate::study::Study::from_path(data("studies/ptfe_chain.toml"))
        .expect("study");
    let settings = beadfit::posterior::SampleSettings::from_study(&study).expect("settings");
    let post = beadfit::posterior::Posterior::new(&study, settings.likelihood).expect("posterior");
    let y = post
        .internal(&study.starts())
        .expect("start inside the support");
    let mut g = c.benchmark_group("ptfe_study");
    g.sample_size(10);
    g.bench_function("log_density", |b| {
        b.iter(|| black_box(post.log_density(&y).expect("evaluation")))
    });
    g.finish();
}

criterion_group!(benches, reference_setups, chain_length, ptfe_log_density);
criterion_main!(benches);
