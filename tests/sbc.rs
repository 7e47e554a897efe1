//! Simulation-based calibration (Talts et al. 2018, arXiv:1804.06788) of the posterior
//! sampler on a cheap granular chain. Slow (minutes): run with
//! `cargo test --release --test sbc -- --ignored --nocapture`.
//! `SBC_REPLICATIONS` overrides the number of replications (default 100); with `SBC_OUT`
//! set, the full result (every replication's truth, ranks, tau, acceptance) is written there
//! as JSON.

mod common;
use common::write_case;

use beadfit::sample::{Move, RunConfig};
use beadfit::sbc::StudyModel;
use beadfit::sbc::{run_sbc, SbcSettings};

/// 10 chrome-steel beads (striker included) against the wall, 0.4 ms (the incident pulse reaches the wall).
fn ten_bead_setup() -> String {
    common::reference_text("steel_chain")
        .replace("beads = 47", "beads = 10")
        .replace("duration = 2.0e-3", "duration = 4.0e-4")
        .replace("[simulation]", "[simulation]\nrtol = 1e-8\natol = 1e-8")
}

/// Proper priors on E and alpha; the data inform both well inside them.
const PARAMS: &str = r#"
[[parameter]]
target = "material.chrome_steel.youngs_modulus"
bounds = [1.0e11, 4.0e11]
prior = { distribution = "lognormal", median = 2.0e11, sigma = 0.1 }
[[parameter]]
target = "damping.chrome_steel.chrome_steel.alpha"
bounds = [0.0, 0.05]
prior = { distribution = "uniform" }
"#;

#[test]
#[ignore = "slow: SBC with 100 replications of an ensemble run on a 10-bead chain"]
fn sbc_of_e_and_alpha_on_a_ten_bead_chain_gives_uniform_ranks() {
    let t0 = std::time::Instant::now();
    let dir = tempfile::tempdir().unwrap();
    // Arrival times (1 us) and peak forces (1 %) of every contact, wall included.
    let contacts: Vec<usize> = (1..=10).collect();
    let study = write_case(
        dir.path(),
        &ten_bead_setup(),
        &contacts,
        &[],
        PARAMS,
        "[sample]\ninit = \"fit\"",
    );
    let model = StudyModel::new(&study).unwrap();
    let replications = std::env::var("SBC_REPLICATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100);
    let settings = SbcSettings {
        replications,
        seed: 2018,
        draws: 99,
        bins: 10,
        run: RunConfig {
            chains: 4,
            walkers: Some(8),
            warmup: 100,
            steps: 150,
            // The shipped studies' move mixture, so SBC checks the sampler they run.
            moves: vec![
                Move::differential_evolution().with_weight(0.4),
                Move::stretch(2.0).with_weight(0.1),
                Move::independence().with_weight(0.5),
            ],
            ..RunConfig::default()
        },
    };
    let res = run_sbc(&model, &settings).unwrap();
    println!("{}", res.report());
    println!("wall time: {:.0} s", t0.elapsed().as_secs_f64());
    if let Ok(path) = std::env::var("SBC_OUT") {
        std::fs::write(&path, serde_json::to_string_pretty(&res).unwrap()).unwrap();
    }
    for (name, h) in res.names.iter().zip(&res.histograms) {
        assert!(h.p_value > 0.01, "{name}: p = {}", h.p_value);
    }
}

/// Sharded by replication index, an SBC study is the same study: its 3 shards, run apart
/// (each on one thread, as separate jobs would) and merged, give the unsharded result
/// serialized byte for byte; merging refuses a missing shard, a shard twice and a shard
/// of another run.
#[test]
fn sharded_sbc_merges_into_the_unsharded_result() {
    use beadfit::sbc::{merge_shards, run_sbc_shard, Shard};
    let dir = tempfile::tempdir().unwrap();
    let contacts: Vec<usize> = (1..=10).collect();
    let study = write_case(
        dir.path(),
        &ten_bead_setup(),
        &contacts,
        &[],
        PARAMS,
        "[sample]\ninit = \"fit\"",
    );
    let model = StudyModel::new(&study).unwrap();
    let settings = SbcSettings {
        replications: 5,
        seed: 7,
        draws: 19,
        bins: 4,
        run: RunConfig {
            chains: 2,
            walkers: Some(8),
            warmup: 30,
            steps: 40,
            ..RunConfig::default()
        },
    };
    let whole = serde_json::to_string(&run_sbc(&model, &settings).unwrap()).unwrap();
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let shards: Vec<_> = (0..3)
        .map(|k| {
            let shard = Shard { index: k, count: 3 };
            let part = one_thread.install(|| run_sbc_shard(&model, &settings, shard).unwrap());
            // Through its file's JSON, as `beadfit merge` reads it.
            serde_json::from_str::<beadfit::sbc::SbcShard>(&serde_json::to_string(&part).unwrap())
                .unwrap()
        })
        .collect();
    assert_eq!(
        shards
            .iter()
            .map(|s| s.replications.len())
            .collect::<Vec<_>>(),
        [2, 2, 1]
    );
    // In any order.
    let reversed: Vec<_> = shards.iter().rev().cloned().collect();
    let merged = serde_json::to_string(&merge_shards(reversed).unwrap()).unwrap();
    assert_eq!(merged, whole);

    let missing = merge_shards(shards[..2].to_vec()).unwrap_err().to_string();
    assert!(missing.contains("shards [2] of 3 are missing"), "{missing}");
    let twice = vec![shards[0].clone(), shards[0].clone(), shards[1].clone()];
    let twice = merge_shards(twice).unwrap_err().to_string();
    assert!(twice.contains("given twice"), "{twice}");
    let mut other = shards.clone();
    other[1].settings.seed = 8;
    let other = merge_shards(other).unwrap_err().to_string();
    assert!(other.contains("of another study"), "{other}");
}

/// `beadfit merge`'s inputs are read in the library: a folder without shard files and a
/// file that is not a shard are refused naming the path.
#[test]
fn shard_inputs_that_are_not_shards_are_refused_with_their_path() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let err = beadfit::sbc::read_shards(std::slice::from_ref(&empty))
        .unwrap_err()
        .to_string();
    assert!(err.starts_with(&empty.display().to_string()), "{err}");
    assert!(err.contains("no sbc_shard_K_of_N.json files"), "{err}");
    let junk = tmp.path().join("sbc_shard_0_of_2.json");
    std::fs::write(&junk, "{\"not\": \"a shard\"}").unwrap();
    let err = beadfit::sbc::read_shards(std::slice::from_ref(&junk))
        .unwrap_err()
        .to_string();
    assert!(err.starts_with(&junk.display().to_string()), "{err}");
    assert!(err.contains("not an SBC shard file"), "{err}");
    // The folder now holds a file named as a shard: it is taken, and refused as above.
    let err = beadfit::sbc::read_shards(&[tmp.path().to_path_buf()]).unwrap_err();
    assert!(err.to_string().contains("not an SBC shard file"), "{err}");
}
