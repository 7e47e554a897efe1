//! CmdStan CSV layout: comment header, column header, row order and count, partial files.

use std::ops::ControlFlow;

use super::harness::CorrelatedGaussian;
use crate::sample::{
    read_cmdstan_csv, CmdStanCsv, ColumnNames, Evaluation, Initialization, LogDensity,
    LogDensityError, MemoryStorage, RunConfig, RunStatus, Sampler, StorageError,
};

struct WithBlob;

impl LogDensity for WithBlob {
    fn dim(&self) -> usize {
        2
    }
    fn blob_len(&self) -> usize {
        1
    }
    fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
        let lp = CorrelatedGaussian { rho: 0.5 }.log_density(x)?.log_density;
        Ok(Evaluation::with_blob(lp, vec![0.8 + 0.01 * x[0]]))
    }
    fn user_values(&self, x: &[f64]) -> Vec<f64> {
        // Young's modulus in Pa and a damping coefficient, from unconstrained values.
        vec![(x[0] + 21.0).exp(), 1.0 / (1.0 + (-x[1]).exp())]
    }
}

fn names() -> ColumnNames {
    ColumnNames::new(
        ["material.ptfe.youngs_modulus", "material.ptfe.tsuji_alpha"],
        ["restitution.pair_1"],
    )
}

#[test]
fn cmdstan_csv_should_have_header_comments_columns_and_one_row_per_draw() {
    let dir = tempfile::tempdir().unwrap();
    let config = RunConfig {
        chains: 2,
        walkers: Some(6),
        warmup: 10,
        steps: 25,
        thin: 5,
        seed: 77,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.0, 0.0],
        scale: vec![0.5, 0.5],
    };
    let mut sampler = Sampler::new(&WithBlob, config, &init).unwrap();
    let csv = CmdStanCsv::new(dir.path(), "ptfe", "ptfe_chain", names()).unwrap();
    let mut storage = (csv, MemoryStorage::new(names()));
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .unwrap();
    assert_eq!(report.status, RunStatus::Completed);

    for chain in 0..2 {
        let path = dir.path().join(format!("ptfe_{chain}.csv"));
        assert!(!dir
            .path()
            .join(format!("ptfe_{chain}.csv.partial"))
            .exists());
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let comments: Vec<&str> = lines
            .iter()
            .copied()
            .take_while(|l| l.starts_with("# "))
            .collect();
        for expected in [
            "# model = ptfe_chain",
            "# seed = 77",
            &format!("# chain_id = {chain}"),
            "# chains = 2",
            "# walkers = 6",
            "# warmup = 10",
            "# steps = 25",
            "# thin = 5",
            "# stored_steps = 5",
            "# moves = stretch(a=2, weight=1)",
            &format!("# version = {}", crate::sample::VERSION),
        ] {
            assert!(
                comments.contains(&expected),
                "missing {expected:?} in {comments:#?}"
            );
        }
        assert!(comments.iter().any(|l| l.starts_with("# config = {")));
        let header = lines[comments.len()];
        // CmdStan identifiers (a dot would be read as an array index), with the mapping
        // back to the dotted names in the comments.
        assert_eq!(
            header,
            "lp__,accept_stat__,material__ptfe__youngs_modulus,material__ptfe__tsuji_alpha,\
             restitution__pair_1"
        );
        for expected in [
            "# column material__ptfe__youngs_modulus = material.ptfe.youngs_modulus",
            "# column material__ptfe__tsuji_alpha = material.ptfe.tsuji_alpha",
            "# column restitution__pair_1 = restitution.pair_1",
        ] {
            assert!(comments.contains(&expected), "missing {expected:?}");
        }
        let rows = &lines[comments.len() + 1..];
        assert_eq!(rows.len(), 5 * 6, "stored steps * walkers rows");
        for row in rows {
            let fields: Vec<&str> = row.split(',').collect();
            assert_eq!(fields.len(), 5);
            assert!(fields[1] == "0" || fields[1] == "1");
            let e: f64 = fields[2].parse().unwrap();
            assert!(e > 1e6 && e < 1e12, "user-space Young's modulus {e}");
        }
        // Row order: walker-major (all 5 stored steps of walker 0, then walker 1, ...), same
        // values as the memory storage.
        let mem = &storage.1;
        for (r, row) in rows.iter().enumerate() {
            let (walker, step) = (r / 5, r % 5);
            let fields: Vec<f64> = row.split(',').map(|f| f.parse().unwrap()).collect();
            let trace = mem.trace(chain);
            assert_eq!(
                fields[0].to_bits(),
                trace.log_density[step * 6 + walker].to_bits()
            );
            for col in 0..3 {
                assert_eq!(
                    fields[2 + col].to_bits(),
                    mem.value(chain, step, walker, col).to_bits()
                );
            }
        }
    }

    // Reading the files back gives the memory storage's draws bit for bit.
    let paths: Vec<_> = (0..2)
        .map(|c| dir.path().join(format!("ptfe_{c}.csv")))
        .collect();
    let back = read_cmdstan_csv(&paths).unwrap();
    assert_eq!(back.draws, storage.1.draws().unwrap());
    assert_eq!(back.acceptance, storage.1.acceptance_fractions());
}

#[test]
fn interrupted_run_should_leave_only_partial_files() {
    let dir = tempfile::tempdir().unwrap();
    let config = RunConfig {
        chains: 2,
        warmup: 5,
        steps: 50,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.0, 0.0],
        scale: vec![0.5, 0.5],
    };
    let mut sampler = Sampler::new(&WithBlob, config, &init).unwrap();
    let mut csv = CmdStanCsv::new(dir.path(), "ptfe", "ptfe_chain", names()).unwrap();
    let report = sampler
        .run(&mut csv, |p| {
            if p.iteration == 20 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
    assert_eq!(report.status, RunStatus::Interrupted);
    for c in 0..2 {
        assert!(dir.path().join(format!("ptfe_{c}.csv.partial")).exists());
        assert!(!dir.path().join(format!("ptfe_{c}.csv")).exists());
    }
}

#[test]
fn bad_column_names_and_counts_should_be_typed_errors() {
    let bad = ColumnNames::new(["a,b"], Vec::<String>::new());
    assert!(matches!(
        CmdStanCsv::new("/tmp", "x", "m", bad),
        Err(StorageError::InvalidColumnName { .. })
    ));
    let dup = ColumnNames::new(["a", "a"], Vec::<String>::new());
    assert!(matches!(
        CmdStanCsv::new("/tmp", "x", "m", dup),
        Err(StorageError::InvalidColumnName { .. })
    ));
    // Three parameter names for two user values.
    let dir = tempfile::tempdir().unwrap();
    let wrong = ColumnNames::new(["a", "b", "c"], ["r"]);
    let config = RunConfig {
        chains: 1,
        warmup: 0,
        steps: 3,
        ..Default::default()
    };
    let init = Initialization::Ball {
        center: vec![0.0, 0.0],
        scale: vec![0.5, 0.5],
    };
    let mut sampler = Sampler::new(&WithBlob, config, &init).unwrap();
    let mut csv = CmdStanCsv::new(dir.path(), "w", "m", wrong).unwrap();
    let err = sampler
        .run(&mut csv, |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(
        matches!(
            err,
            crate::sample::SampleError::Storage(StorageError::ColumnCount { .. })
        ),
        "{err}"
    );
}
