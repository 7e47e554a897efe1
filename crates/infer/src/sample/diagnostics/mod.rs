//! Convergence and efficiency diagnostics, and the per-quantity summary (`summary.csv`).
//!
//! * [`integrated_time`]: emcee's integrated autocorrelation time (Sokal window, `c = 5`);
//! * [`rhat`], [`ess_bulk`], [`ess_tail`]: rank-normalized split R-hat and ESS of Vehtari et
//!   al. 2021 with the independent ensembles as chains (module [`convergence`] explains
//!   why), plus [`rhat_walkers`] (walkers as chains) as a secondary check;
//! * [`quantile`], [`hdi`], [`mean`], [`sd`];
//! * [`DiagnosticWarning`]: problems as data, each with a message and a suggestion.
//!
//! Every diagnostic is a plain function of a [`Series`] (one quantity, shaped
//! `[chain][walker][step]`), so it applies to draws held in memory or read back from CSV.

mod autocorr;
pub mod convergence;
mod fft;
mod stats;

use std::fmt;
use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

pub use autocorr::{
    auto_window, autocorrelation, integrated_time, integrated_time_1d, integrated_time_mean_chain,
    DEFAULT_WINDOW_C,
};
pub use convergence::{ess_bulk, ess_mean, ess_quantile, ess_tail, mcse_mean, rhat, rhat_walkers};
pub use stats::{hdi, hdi_sorted, mean, quantile, quantile_sorted, sd, variance};

use super::counts::ChainStats;

/// Errors building draws or writing a summary.
#[derive(Debug, thiserror::Error)]
pub enum DiagnosticsError {
    /// The data length does not match `columns * chains * walkers * steps`.
    #[error("draws hold {found} values, expected {expected} (columns * chains * walkers * steps)")]
    Shape {
        /// Expected number of values.
        expected: usize,
        /// Number given.
        found: usize,
    },
    /// There are no draws.
    #[error("no draws: chains = {chains}, walkers = {walkers}, steps = {steps}")]
    Empty {
        /// Chains.
        chains: usize,
        /// Walkers.
        walkers: usize,
        /// Steps.
        steps: usize,
    },
    /// Writing `summary.csv` failed.
    #[error("writing summary {path}: {source}")]
    Io {
        /// File written.
        path: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// CSV serialization failed.
    #[error("writing summary CSV: {0}")]
    Csv(#[from] csv::Error),
}

/// One quantity's draws, shaped `[chain][walker][step]` (borrowed).
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    data: &'a [f64],
    chains: usize,
    walkers: usize,
    steps: usize,
}

impl<'a> Series<'a> {
    /// A series of `chains` ensembles with `walkers` walkers and `steps` steps each;
    /// `data[(chain * walkers + walker) * steps + step]`. Plain MCMC chains have
    /// `walkers = 1`.
    pub fn new(
        data: &'a [f64],
        chains: usize,
        walkers: usize,
        steps: usize,
    ) -> Result<Self, DiagnosticsError> {
        let expected = chains * walkers * steps;
        if expected == 0 {
            return Err(DiagnosticsError::Empty {
                chains,
                walkers,
                steps,
            });
        }
        if data.len() != expected {
            return Err(DiagnosticsError::Shape {
                expected,
                found: data.len(),
            });
        }
        Ok(Self {
            data,
            chains,
            walkers,
            steps,
        })
    }

    /// All values, `[chain][walker][step]`.
    pub fn values(&self) -> &'a [f64] {
        self.data
    }

    /// Number of ensembles.
    pub fn chains(&self) -> usize {
        self.chains
    }

    /// Walkers per ensemble.
    pub fn walkers(&self) -> usize {
        self.walkers
    }

    /// Steps per walker.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The trace of one walker.
    pub fn walker(&self, chain: usize, walker: usize) -> &'a [f64] {
        let start = (chain * self.walkers + walker) * self.steps;
        &self.data[start..start + self.steps]
    }

    /// The same data with every walker as a chain of its own (one walker per chain).
    pub fn walkers_as_chains(&self) -> Series<'a> {
        Series {
            data: self.data,
            chains: self.chains * self.walkers,
            walkers: 1,
            steps: self.steps,
        }
    }
}

/// Stored draws of several quantities, `[column][chain][walker][step]` (owned).
#[derive(Debug, Clone, PartialEq)]
pub struct Draws {
    names: Vec<String>,
    chains: usize,
    walkers: usize,
    steps: usize,
    data: Vec<f64>,
}

impl Draws {
    /// Draws of `names.len()` quantities;
    /// `data[((column * chains + chain) * walkers + walker) * steps + step]`.
    pub fn new(
        names: Vec<String>,
        chains: usize,
        walkers: usize,
        steps: usize,
        data: Vec<f64>,
    ) -> Result<Self, DiagnosticsError> {
        if chains * walkers * steps == 0 {
            return Err(DiagnosticsError::Empty {
                chains,
                walkers,
                steps,
            });
        }
        let expected = names.len() * chains * walkers * steps;
        if data.len() != expected {
            return Err(DiagnosticsError::Shape {
                expected,
                found: data.len(),
            });
        }
        Ok(Self {
            names,
            chains,
            walkers,
            steps,
            data,
        })
    }

    /// Quantity names, in column order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of ensembles.
    pub fn chains(&self) -> usize {
        self.chains
    }

    /// Walkers per ensemble.
    pub fn walkers(&self) -> usize {
        self.walkers
    }

    /// Stored steps per walker.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Index of the quantity called `name`.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// The draws of quantity `column`.
    pub fn series(&self, column: usize) -> Series<'_> {
        let len = self.chains * self.walkers * self.steps;
        Series {
            data: &self.data[column * len..(column + 1) * len],
            chains: self.chains,
            walkers: self.walkers,
            steps: self.steps,
        }
    }
}

/// Thresholds of the warnings, with the usual recommendations as defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiagnosticThresholds {
    /// Largest acceptable R-hat (Vehtari et al. 2021, Sec. 4.1). Default 1.01.
    pub rhat_max: f64,
    /// Smallest acceptable bulk and tail ESS (Vehtari et al. 2021, Sec. 4.3). Default 400.
    pub ess_min: f64,
    /// Minimum run length in autocorrelation times (emcee `integrated_time(tol=50)`).
    /// Default 50.
    pub tau_multiple: f64,
    /// Lowest acceptable acceptance fraction of a walker. Default 0.1.
    pub acceptance_min: f64,
    /// Highest acceptable acceptance fraction of a walker. Default 0.7 (1, no bound, for a
    /// run with an independence move: [`DiagnosticThresholds::for_run`]).
    pub acceptance_max: f64,
    /// Largest acceptable fraction of proposals failing recoverably. Default 0.05.
    pub failure_fraction_max: f64,
}

impl Default for DiagnosticThresholds {
    fn default() -> Self {
        Self {
            rhat_max: 1.01,
            ess_min: 400.0,
            tau_multiple: 50.0,
            acceptance_min: 0.1,
            acceptance_max: 0.7,
            failure_fraction_max: 0.05,
        }
    }
}

impl DiagnosticThresholds {
    /// The defaults for the run `config`: with an independence move
    /// ([`crate::sample::Move::Independence`]) no upper acceptance bound (`acceptance_max =
    /// 1`), since a high acceptance is what a well-fitted independence proposal gives, not
    /// a sign of a too-tight start; the lower bound still flags stuck walkers.
    pub fn for_run(config: &crate::sample::RunConfig) -> Self {
        let mut t = Self::default();
        if config.has_independence_move() {
            t.acceptance_max = 1.0;
        }
        t
    }
}

/// Which effective sample size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EssKind {
    /// Bulk ESS (rank-normalized).
    Bulk,
    /// Tail ESS (5 % and 95 % quantiles).
    Tail,
}

/// A diagnostic problem, as data; [`message`](DiagnosticWarning::message) says what is wrong
/// and [`suggestion`](DiagnosticWarning::suggestion) what to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DiagnosticWarning {
    /// R-hat above the threshold: the ensembles have not mixed.
    HighRhat {
        /// Quantity.
        quantity: String,
        /// Its R-hat.
        rhat: f64,
        /// Threshold.
        threshold: f64,
    },
    /// Bulk or tail ESS below the threshold.
    LowEss {
        /// Quantity.
        quantity: String,
        /// Which ESS.
        which: EssKind,
        /// Its value.
        ess: f64,
        /// Threshold.
        threshold: f64,
    },
    /// The run is shorter than `tau_multiple` autocorrelation times, so `tau` (and the ESS)
    /// cannot be trusted.
    RunTooShort {
        /// Quantity.
        quantity: String,
        /// Estimated autocorrelation time (stored steps).
        tau: f64,
        /// Stored steps per walker.
        steps: usize,
        /// Steps needed: `tau_multiple * tau`.
        required: f64,
    },
    /// A diagnostic could not be computed (constant or non-finite draws).
    Undefined {
        /// Quantity.
        quantity: String,
        /// Which diagnostic.
        diagnostic: String,
    },
    /// Walkers whose acceptance fraction is outside `[low, high]`.
    AcceptanceOutOfRange {
        /// Ensemble.
        chain: usize,
        /// Offending walkers.
        walkers: Vec<usize>,
        /// Their acceptance fractions.
        fractions: Vec<f64>,
        /// Lower bound.
        low: f64,
        /// Upper bound.
        high: f64,
    },
    /// Many proposals failed recoverably (e.g. the simulation diverged).
    FrequentFailures {
        /// Ensemble.
        chain: usize,
        /// Failed proposals (warmup and sampling).
        failures: u64,
        /// All proposals.
        proposals: u64,
        /// Threshold on the fraction.
        threshold: f64,
    },
}

impl DiagnosticWarning {
    /// The quantity a per-quantity warning is about (`None` for per-ensemble ones).
    pub fn quantity(&self) -> Option<&str> {
        match self {
            Self::HighRhat { quantity, .. }
            | Self::LowEss { quantity, .. }
            | Self::RunTooShort { quantity, .. }
            | Self::Undefined { quantity, .. } => Some(quantity),
            Self::AcceptanceOutOfRange { .. } | Self::FrequentFailures { .. } => None,
        }
    }

    /// What is wrong.
    pub fn message(&self) -> String {
        match self {
            Self::HighRhat {
                quantity,
                rhat,
                threshold,
            } => format!(
                "{quantity}: R-hat = {rhat:.4} > {threshold} (the independent ensembles \
                 disagree: not converged or not mixed)"
            ),
            Self::LowEss {
                quantity,
                which,
                ess,
                threshold,
            } => {
                let w = match which {
                    EssKind::Bulk => "bulk",
                    EssKind::Tail => "tail",
                };
                format!("{quantity}: {w} ESS = {ess:.0} < {threshold}")
            }
            Self::RunTooShort {
                quantity,
                tau,
                steps,
                required,
            } => format!(
                "{quantity}: {steps} stored steps per walker is fewer than {required:.0} \
                 (= 50 autocorrelation times, tau = {tau:.1}); tau and ESS are unreliable"
            ),
            Self::Undefined {
                quantity,
                diagnostic,
            } => {
                format!("{quantity}: {diagnostic} is undefined (draws are constant or not finite)")
            }
            Self::AcceptanceOutOfRange {
                chain,
                walkers,
                fractions,
                low,
                high,
            } => {
                let min = fractions.iter().copied().fold(f64::INFINITY, f64::min);
                let max = fractions.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                format!(
                    "chain {chain}: {} walker(s) with acceptance fraction outside [{low}, \
                     {high}] (range {min:.3}..{max:.3}; walkers {walkers:?})",
                    walkers.len()
                )
            }
            Self::FrequentFailures {
                chain,
                failures,
                proposals,
                threshold,
            } => format!(
                "chain {chain}: {failures} of {proposals} proposals ({:.1} %) failed \
                 recoverably (threshold {:.1} %)",
                100.0 * *failures as f64 / *proposals as f64,
                100.0 * threshold
            ),
        }
    }

    /// What to do about it.
    pub fn suggestion(&self) -> String {
        match self {
            Self::HighRhat { .. } => "run longer (more warmup and steps); if it persists, \
                start the ensembles from a better, common region (e.g. around the MAP) or \
                check for multiple modes"
                .into(),
            Self::LowEss { .. } => "run longer (ESS grows with steps) or use more walkers \
                or chains; thinning does not help"
                .into(),
            Self::RunTooShort { .. } => "run longer: at least 50 autocorrelation times of \
                stored steps per walker"
                .into(),
            Self::Undefined { .. } => "check that the quantity varies and that the model \
                returns finite values"
                .into(),
            Self::AcceptanceOutOfRange { .. } => "a very low acceptance means stuck walkers \
                or a poor start: start from a better, tighter ball or use more walkers; a \
                very high acceptance means a start that is too tight or a flat density: \
                run a longer warmup or start from a wider ball"
                .into(),
            Self::FrequentFailures { .. } => "inspect the recorded failure locations; \
                restrict the prior to where the simulation is stable or fix the simulation"
                .into(),
        }
    }
}

impl fmt::Display for DiagnosticWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}. Suggestion: {}", self.message(), self.suggestion())
    }
}

/// One line of `summary.csv`.
///
/// `tau` is in stored steps; `rhat`, `ess_bulk`, `ess_tail` treat the ensembles as chains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryRow {
    /// Quantity name.
    pub name: String,
    /// Posterior mean.
    pub mean: f64,
    /// Posterior standard deviation.
    pub sd: f64,
    /// 5 % quantile (type 7).
    pub q5: f64,
    /// Median.
    pub q50: f64,
    /// 95 % quantile.
    pub q95: f64,
    /// Lower end of the 95 % HDI.
    pub hdi95_low: f64,
    /// Upper end of the 95 % HDI.
    pub hdi95_high: f64,
    /// Rank-normalized split R-hat.
    pub rhat: f64,
    /// Bulk ESS.
    pub ess_bulk: f64,
    /// Tail ESS.
    pub ess_tail: f64,
    /// Integrated autocorrelation time (stored steps).
    pub tau: f64,
}

impl SummaryRow {
    /// Summary of one quantity.
    pub fn compute(name: &str, series: &Series<'_>) -> Self {
        let values = series.values();
        let (q5, q50, q95, (hdi95_low, hdi95_high)) = match stats::sorted(values) {
            Some(s) => (
                quantile_sorted(&s, 0.05),
                quantile_sorted(&s, 0.5),
                quantile_sorted(&s, 0.95),
                hdi_sorted(&s, 0.95),
            ),
            None => (f64::NAN, f64::NAN, f64::NAN, (f64::NAN, f64::NAN)),
        };
        Self {
            name: name.to_string(),
            mean: mean(values),
            sd: sd(values),
            q5,
            q50,
            q95,
            hdi95_low,
            hdi95_high,
            rhat: rhat(series),
            ess_bulk: ess_bulk(series),
            ess_tail: ess_tail(series),
            tau: integrated_time(series, DEFAULT_WINDOW_C),
        }
    }

    /// Warnings for this row (R-hat, ESS, run length, undefined values).
    pub fn warnings(&self, steps: usize, t: &DiagnosticThresholds) -> Vec<DiagnosticWarning> {
        let mut w = Vec::new();
        let quantity = || self.name.clone();
        for (diagnostic, value) in [
            ("R-hat", self.rhat),
            ("bulk ESS", self.ess_bulk),
            ("tail ESS", self.ess_tail),
            ("tau", self.tau),
        ] {
            if value.is_nan() {
                w.push(DiagnosticWarning::Undefined {
                    quantity: quantity(),
                    diagnostic: diagnostic.into(),
                });
            }
        }
        if self.rhat > t.rhat_max {
            w.push(DiagnosticWarning::HighRhat {
                quantity: quantity(),
                rhat: self.rhat,
                threshold: t.rhat_max,
            });
        }
        for (which, ess) in [
            (EssKind::Bulk, self.ess_bulk),
            (EssKind::Tail, self.ess_tail),
        ] {
            if ess < t.ess_min {
                w.push(DiagnosticWarning::LowEss {
                    quantity: quantity(),
                    which,
                    ess,
                    threshold: t.ess_min,
                });
            }
        }
        let required = t.tau_multiple * self.tau;
        if (steps as f64) < required {
            w.push(DiagnosticWarning::RunTooShort {
                quantity: quantity(),
                tau: self.tau,
                steps,
                required,
            });
        }
        w
    }
}

/// Summary rows of all quantities and the warnings they raise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// One row per quantity, in column order.
    pub rows: Vec<SummaryRow>,
    /// Warnings, row by row, then run-level ones added by the caller.
    pub warnings: Vec<DiagnosticWarning>,
}

/// Summarizes every quantity of `draws` (rows are computed in parallel with rayon).
pub fn summarize(draws: &Draws, thresholds: &DiagnosticThresholds) -> Summary {
    use rayon::prelude::*;
    let rows: Vec<SummaryRow> = (0..draws.names().len())
        .into_par_iter()
        .map(|c| SummaryRow::compute(&draws.names()[c], &draws.series(c)))
        .collect();
    let warnings = rows
        .iter()
        .flat_map(|r| r.warnings(draws.steps(), thresholds))
        .collect();
    Summary { rows, warnings }
}

/// Acceptance-fraction warnings, one per ensemble with walkers outside
/// `[acceptance_min, acceptance_max]`. `fractions[chain][walker]`.
pub fn acceptance_warnings(
    fractions: &[Vec<f64>],
    thresholds: &DiagnosticThresholds,
) -> Vec<DiagnosticWarning> {
    let (low, high) = (thresholds.acceptance_min, thresholds.acceptance_max);
    fractions
        .iter()
        .enumerate()
        .filter_map(|(chain, f)| {
            let bad: Vec<(usize, f64)> = f
                .iter()
                .copied()
                .enumerate()
                .filter(|(_, a)| !(low..=high).contains(a))
                .collect();
            (!bad.is_empty()).then(|| DiagnosticWarning::AcceptanceOutOfRange {
                chain,
                walkers: bad.iter().map(|b| b.0).collect(),
                fractions: bad.iter().map(|b| b.1).collect(),
                low,
                high,
            })
        })
        .collect()
}

/// Run-level warnings from the ensembles' statistics: sampling-phase acceptance fractions
/// and the fraction of recoverable failures.
pub fn run_warnings(
    stats: &[ChainStats],
    thresholds: &DiagnosticThresholds,
) -> Vec<DiagnosticWarning> {
    let fractions: Vec<Vec<f64>> = stats
        .iter()
        .map(|s| s.sampling.acceptance_fractions())
        .collect();
    let mut w = acceptance_warnings(&fractions, thresholds);
    for (chain, s) in stats.iter().enumerate() {
        let proposals = s.warmup.proposals() + s.sampling.proposals();
        let failures = s.total_failures();
        if proposals > 0 && failures as f64 > thresholds.failure_fraction_max * proposals as f64 {
            w.push(DiagnosticWarning::FrequentFailures {
                chain,
                failures,
                proposals,
                threshold: thresholds.failure_fraction_max,
            });
        }
    }
    w
}

/// Writes summary rows as CSV with the header
/// `name,mean,sd,q5,q50,q95,hdi95_low,hdi95_high,rhat,ess_bulk,ess_tail,tau`.
pub fn write_summary_csv<W: Write>(rows: &[SummaryRow], writer: W) -> Result<(), DiagnosticsError> {
    let mut w = csv::Writer::from_writer(writer);
    for r in rows {
        w.serialize(r)?;
    }
    w.flush().map_err(|source| DiagnosticsError::Io {
        path: "<writer>".into(),
        source,
    })?;
    Ok(())
}

/// Writes `summary.csv` atomically (temporary file, then rename).
pub fn write_summary_file(rows: &[SummaryRow], path: &Path) -> Result<(), DiagnosticsError> {
    let io = |source| DiagnosticsError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("csv.tmp");
    let file = std::fs::File::create(&tmp).map_err(io)?;
    write_summary_csv(rows, std::io::BufWriter::new(&file))?;
    file.sync_all().map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}
