//! Trace storage (nuts-rs style: record, flush, finalize) and the in-memory back end.
//!
//! *Draws and their order.* Each stored step of an ensemble gives one draw per walker; a
//! back end receives one [`StoredStep`] per ensemble and stored step, in increasing
//! `index`, holding the walkers in order. Flattened, draws are **step-major, then walker**:
//! draw `r` of an ensemble is stored step `r / walkers`, walker `r % walkers`.
//!
//! *Values.* Each draw carries the log density, whether the walker's proposal was accepted at
//! that iteration, the user-space values from [`crate::sample::LogDensity::user_values`] (the
//! caller's transform; stored as given) and the blob of derived quantities.

use std::path::PathBuf;

use super::config::RunConfig;
use super::diagnostics::Draws;

/// Names of the stored columns besides `lp__` and `accept_stat__`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ColumnNames {
    /// Names of the user-space values, e.g. `material.ptfe.youngs_modulus`.
    pub parameters: Vec<String>,
    /// Names of the derived quantities (the blob), e.g. `restitution.pair_3`.
    pub derived: Vec<String>,
}

impl ColumnNames {
    /// Column names from parameter and derived-quantity names.
    pub fn new<P: Into<String>, Q: Into<String>>(
        parameters: impl IntoIterator<Item = P>,
        derived: impl IntoIterator<Item = Q>,
    ) -> Self {
        Self {
            parameters: parameters.into_iter().map(Into::into).collect(),
            derived: derived.into_iter().map(Into::into).collect(),
        }
    }

    /// Number of value columns (parameters + derived).
    pub fn len(&self) -> usize {
        self.parameters.len() + self.derived.len()
    }

    /// Whether there are no value columns.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// All names: parameters, then derived.
    pub fn all(&self) -> impl Iterator<Item = &String> {
        self.parameters.iter().chain(&self.derived)
    }

    /// Checks the names can be CSV column names (non-empty, no `,`, `"`, `#` at the start,
    /// line breaks) and are unique.
    pub fn validate(&self) -> Result<(), StorageError> {
        let mut seen = std::collections::HashSet::new();
        for name in self.all() {
            let bad = name.is_empty()
                || name.starts_with('#')
                || name.contains([',', '"', '\n', '\r'])
                || name == "lp__"
                || name == "accept_stat__";
            if bad || !seen.insert(name.as_str()) {
                return Err(StorageError::InvalidColumnName { name: name.clone() });
            }
        }
        Ok(())
    }
}

/// What a storage back end learns about the run when it begins.
#[derive(Debug, Clone, Copy)]
pub struct RunInfo<'a> {
    /// The effective configuration (walkers resolved).
    pub config: &'a RunConfig,
    /// Unconstrained dimension.
    pub dim: usize,
    /// Walkers per ensemble.
    pub walkers: usize,
    /// Length of the blobs.
    pub blob_len: usize,
    /// Version of the program writing (the crate version).
    pub version: &'a str,
}

/// One walker's draw at a stored step.
#[derive(Debug, Clone, PartialEq)]
pub struct WalkerDraw<'a> {
    /// Log density (unconstrained space) of the walker's position.
    pub log_density: f64,
    /// Whether the walker's proposal was accepted at this iteration (`accept_stat__`).
    pub accepted: bool,
    /// User-space values (from `LogDensity::user_values`).
    pub values: Vec<f64>,
    /// Derived quantities of the position.
    pub blob: &'a [f64],
}

/// All walkers of one ensemble at one stored step.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredStep<'a> {
    /// Ensemble index.
    pub chain: usize,
    /// Iteration (0-based, warmup included).
    pub iteration: u64,
    /// Stored-step index (0-based), the same for all ensembles.
    pub index: u64,
    /// The walkers, in order.
    pub walkers: &'a [WalkerDraw<'a>],
}

/// Storage errors, with the file and the values involved.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// An I/O operation failed.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A column name cannot be used.
    #[error("invalid or duplicate column name {name:?}")]
    InvalidColumnName {
        /// The name.
        name: String,
    },
    /// Two names map to the same CmdStan column name.
    #[error("{first:?} and {second:?} would both be written as CmdStan column {column:?}")]
    ColumnClash {
        /// The first name.
        first: String,
        /// The second name.
        second: String,
        /// The column name they share.
        column: String,
    },
    /// A draw has another number of values than there are column names.
    #[error(
        "chain {chain}: a draw has {found} values (user values + blob), but {expected} \
         columns are named"
    )]
    ColumnCount {
        /// Ensemble.
        chain: usize,
        /// Named columns.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// A stored step has another number of walkers than announced.
    #[error("chain {chain}: stored step has {found} walkers, expected {expected}")]
    WalkerCount {
        /// Ensemble.
        chain: usize,
        /// Announced walkers.
        expected: usize,
        /// Walkers given.
        found: usize,
    },
    /// A step arrived out of order or for an unknown chain.
    #[error("chain {chain}: stored step {found} arrived, expected {expected}")]
    OutOfOrder {
        /// Ensemble.
        chain: usize,
        /// Expected index.
        expected: u64,
        /// Index given.
        found: u64,
    },
    /// `record` was called before `begin` or after `finalize`.
    #[error("storage is not open (begin not called, or already finalized)")]
    NotOpen,
    /// Resuming needs stored steps the back end does not have.
    #[error("cannot resume at stored step {resume_at}: {reason}")]
    CannotResume {
        /// Stored step to resume at.
        resume_at: u64,
        /// Why.
        reason: String,
    },
    /// The partial file to resume has fewer rows than the checkpoint recorded.
    #[error("{path} has {found_rows} complete draw rows, the checkpoint needs {expected_rows}")]
    PartialTooShort {
        /// The file.
        path: PathBuf,
        /// Rows needed.
        expected_rows: u64,
        /// Rows present.
        found_rows: u64,
    },
    /// The file to resume was written with another configuration or columns.
    #[error("{path}: header line {line} differs: expected {expected:?}, found {found:?}")]
    HeaderMismatch {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Line expected.
        expected: String,
        /// Line found.
        found: String,
    },
    /// Neither the partial nor the final file of a chain exists when resuming.
    #[error("no file to resume for chain {chain}: {path} is missing")]
    MissingFile {
        /// Ensemble.
        chain: usize,
        /// The partial file looked for.
        path: PathBuf,
    },
    /// Reading a CmdStan CSV file failed.
    #[error("reading {path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// A trace back end. The driver calls `begin` once per `run`, then `record` for every
/// ensemble at every stored step, `flush` before each checkpoint, and `finalize` when the run
/// completes (never after an interruption or error, so an unfinished trace never looks
/// finished).
pub trait Storage {
    /// Prepares for a run. `resume_at = Some(n)`: the run continues from a checkpoint taken
    /// after `n` stored steps; the back end must drop anything it holds beyond step `n`.
    fn begin(&mut self, info: &RunInfo<'_>, resume_at: Option<u64>) -> Result<(), StorageError>;
    /// Stores one ensemble's walkers at one stored step.
    fn record(&mut self, step: &StoredStep<'_>) -> Result<(), StorageError>;
    /// Makes everything recorded so far durable (called before every checkpoint).
    fn flush(&mut self) -> Result<(), StorageError>;
    /// Marks the trace complete.
    fn finalize(&mut self) -> Result<(), StorageError>;
}

/// One ensemble's trace in memory, draws step-major then walker.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChainTrace {
    /// `lp__` per draw.
    pub log_density: Vec<f64>,
    /// `accept_stat__` per draw.
    pub accepted: Vec<bool>,
    /// Values per draw (parameters then derived), row-major.
    pub values: Vec<f64>,
}

/// In-memory back end. After a resume from a checkpoint into a *new* `MemoryStorage` it holds
/// only the steps from the resume point on ([`MemoryStorage::first_step`]); steps before it
/// live in the earlier run's storage (or in its CSV files).
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryStorage {
    names: ColumnNames,
    walkers: usize,
    first_step: u64,
    chains: Vec<ChainTrace>,
    open: bool,
    finalized: bool,
}

impl MemoryStorage {
    /// An empty in-memory storage for the given columns.
    pub fn new(names: ColumnNames) -> Self {
        Self {
            names,
            walkers: 0,
            first_step: 0,
            chains: Vec::new(),
            open: false,
            finalized: false,
        }
    }

    /// Column names.
    pub fn names(&self) -> &ColumnNames {
        &self.names
    }

    /// Walkers per ensemble.
    pub fn walkers(&self) -> usize {
        self.walkers
    }

    /// Number of ensembles.
    pub fn chains(&self) -> usize {
        self.chains.len()
    }

    /// Index of the first stored step held (0 unless resumed into a fresh storage).
    pub fn first_step(&self) -> u64 {
        self.first_step
    }

    /// Stored steps held per ensemble.
    pub fn steps(&self) -> usize {
        self.chains
            .first()
            .map_or(0, |c| c.log_density.len() / self.walkers.max(1))
    }

    /// The trace of one ensemble.
    pub fn trace(&self, chain: usize) -> &ChainTrace {
        &self.chains[chain]
    }

    /// Whether `finalize` was called.
    pub fn is_finalized(&self) -> bool {
        self.finalized
    }

    /// Value `column` (parameters then derived) of `walker` at held step `step`.
    pub fn value(&self, chain: usize, step: usize, walker: usize, column: usize) -> f64 {
        let row = step * self.walkers + walker;
        self.chains[chain].values[row * self.names.len() + column]
    }

    /// The draws as `[column][chain][walker][step]` for diagnostics, with `lp__` first, then
    /// the parameters, then the derived quantities. `None` if nothing is held.
    pub fn draws(&self) -> Option<Draws> {
        let (chains, walkers, steps) = (self.chains.len(), self.walkers, self.steps());
        if chains * walkers * steps == 0 {
            return None;
        }
        let ncol = self.names.len();
        let mut names = vec!["lp__".to_string()];
        names.extend(self.names.all().cloned());
        let mut data = Vec::with_capacity((ncol + 1) * chains * walkers * steps);
        for column in 0..=ncol {
            for trace in &self.chains {
                for k in 0..walkers {
                    for s in 0..steps {
                        let row = s * walkers + k;
                        data.push(if column == 0 {
                            trace.log_density[row]
                        } else {
                            trace.values[row * ncol + column - 1]
                        });
                    }
                }
            }
        }
        Draws::new(names, chains, walkers, steps, data).ok()
    }

    /// Acceptance fraction per ensemble and walker over the held stored steps (from
    /// `accept_stat__`; with thinning, a subsample of the iterations).
    pub fn acceptance_fractions(&self) -> Vec<Vec<f64>> {
        let steps = self.steps();
        self.chains
            .iter()
            .map(|t| {
                (0..self.walkers)
                    .map(|k| {
                        (0..steps)
                            .filter(|s| t.accepted[s * self.walkers + k])
                            .count() as f64
                            / steps as f64
                    })
                    .collect()
            })
            .collect()
    }
}

impl Storage for MemoryStorage {
    fn begin(&mut self, info: &RunInfo<'_>, resume_at: Option<u64>) -> Result<(), StorageError> {
        self.names.validate()?;
        if self.names.derived.len() != info.blob_len {
            return Err(StorageError::ColumnCount {
                chain: 0,
                expected: self.names.derived.len(),
                found: info.blob_len,
            });
        }
        let held = self.steps() as u64;
        match resume_at {
            None => {
                self.first_step = 0;
                self.chains = vec![ChainTrace::default(); info.config.chains];
            }
            Some(n) if self.chains.is_empty() || held == 0 => {
                self.first_step = n;
                self.chains = vec![ChainTrace::default(); info.config.chains];
            }
            Some(n) => {
                if self.walkers != info.walkers || self.chains.len() != info.config.chains {
                    return Err(StorageError::CannotResume {
                        resume_at: n,
                        reason: "held draws have another shape".into(),
                    });
                }
                if n < self.first_step || n > self.first_step + held {
                    return Err(StorageError::CannotResume {
                        resume_at: n,
                        reason: format!(
                            "memory holds stored steps {}..{}",
                            self.first_step,
                            self.first_step + held
                        ),
                    });
                }
                let rows = ((n - self.first_step) as usize) * info.walkers;
                let ncol = self.names.len();
                for t in &mut self.chains {
                    t.log_density.truncate(rows);
                    t.accepted.truncate(rows);
                    t.values.truncate(rows * ncol);
                }
            }
        }
        self.walkers = info.walkers;
        self.open = true;
        self.finalized = false;
        Ok(())
    }

    fn record(&mut self, step: &StoredStep<'_>) -> Result<(), StorageError> {
        if !self.open {
            return Err(StorageError::NotOpen);
        }
        let expected = self.first_step + self.steps_of(step.chain)?;
        if step.index != expected {
            return Err(StorageError::OutOfOrder {
                chain: step.chain,
                expected,
                found: step.index,
            });
        }
        if step.walkers.len() != self.walkers {
            return Err(StorageError::WalkerCount {
                chain: step.chain,
                expected: self.walkers,
                found: step.walkers.len(),
            });
        }
        let ncol = self.names.len();
        let trace = &mut self.chains[step.chain];
        for w in step.walkers {
            let found = w.values.len() + w.blob.len();
            if found != ncol || w.values.len() != self.names.parameters.len() {
                return Err(StorageError::ColumnCount {
                    chain: step.chain,
                    expected: ncol,
                    found,
                });
            }
            trace.log_density.push(w.log_density);
            trace.accepted.push(w.accepted);
            trace.values.extend_from_slice(&w.values);
            trace.values.extend_from_slice(w.blob);
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), StorageError> {
        Ok(())
    }

    fn finalize(&mut self) -> Result<(), StorageError> {
        self.open = false;
        self.finalized = true;
        Ok(())
    }
}

impl MemoryStorage {
    fn steps_of(&self, chain: usize) -> Result<u64, StorageError> {
        let t = self.chains.get(chain).ok_or(StorageError::OutOfOrder {
            chain,
            expected: 0,
            found: 0,
        })?;
        Ok((t.log_density.len() / self.walkers.max(1)) as u64)
    }
}

/// Two back ends at once (e.g. `(CmdStanCsv, MemoryStorage)`: files for the record, memory
/// for the summary). Calls go to the first, then the second.
impl<A: Storage, B: Storage> Storage for (A, B) {
    fn begin(&mut self, info: &RunInfo<'_>, resume_at: Option<u64>) -> Result<(), StorageError> {
        self.0.begin(info, resume_at)?;
        self.1.begin(info, resume_at)
    }
    fn record(&mut self, step: &StoredStep<'_>) -> Result<(), StorageError> {
        self.0.record(step)?;
        self.1.record(step)
    }
    fn flush(&mut self) -> Result<(), StorageError> {
        self.0.flush()?;
        self.1.flush()
    }
    fn finalize(&mut self) -> Result<(), StorageError> {
        self.0.finalize()?;
        self.1.finalize()
    }
}
