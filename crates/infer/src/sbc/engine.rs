//! Simulation-based calibration (SBC) of the sampler: Talts, Betancourt, Simpson, Vehtari &
//! Gelman (2018), "Validating Bayesian inference algorithms with simulation-based
//! calibration", arXiv:1804.06788.
//!
//! **Idea** (Talts et al. 2018, Sec. 3, Algorithm 1). Draw `theta ~ pi(theta)` from the prior,
//! simulate data `y ~ pi(y | theta)`, and draw `theta_1..theta_L` from the computed posterior
//! `pi(theta | y)`. If the posterior is right, the rank of `theta` among the `L` posterior
//! draws, `r = #{l : theta_l < theta}`, is uniform on `{0, ..., L}` (their Theorem 1), for
//! every parameter. Over many replications the rank histogram must be flat; a sampler that
//! is too narrow piles ranks at both ends, one that is too wide in the middle, a biased one
//! on one side (their Sec. 4, Figs. 3-5).
//!
//! **Thinning** (Talts et al. 2018, Sec. 5.1). Theorem 1 needs *independent* posterior draws;
//! autocorrelated draws give spiky histograms that fail the test even for a correct sampler.
//! In the spirit of their Algorithm 2 (thin to about independent draws before ranking),
//! [`run_sbc`] runs each replication's ensembles, estimates the
//! integrated autocorrelation time `tau` of every parameter (emcee's estimator,
//! [`integrated_time`]) and keeps only stored steps spaced `ceil(tau)` apart, counted back
//! from the last. At one step the walkers of an ensemble at stationarity are independent
//! draws (the ensemble's target is the product of `K` copies of the posterior; Goodman &
//! Weare 2010), so all walkers of all ensembles at a kept step are pooled. When the run is
//! too short for `L` draws at that spacing, the largest spacing that fits is used and the
//! replication is counted as *under-thinned* in the result (a warning sign, not an error).
//!
//! **Test of uniformity.** The ranks of each parameter are binned into `B` bins of (nearly)
//! equal numbers of rank values; Pearson's chi-square statistic
//! `X^2 = sum_b (O_b - E_b)^2 / E_b` against the exact expected counts has `B - 1` degrees of
//! freedom under uniformity, and its p-value is the chi-square survival function (statrs).
//!
//! **Reproducibility.** Replication `r` uses its own RNG, `ChaCha8Rng::seed_from_u64(seed)`
//! on stream `r` (as the ensembles of [`crate::sample::Sampler`] do), for the prior draw, the
//! noise, the sampler's seed and tie breaking; replications run in parallel with rayon and
//! the sampler is bit-identical at any thread count, so the result does not depend on the
//! number of threads or the order of the replications.

use std::ops::ControlFlow;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF};

use crate::sample::config::RunConfig;
use crate::sample::density::LogDensity;
use crate::sample::diagnostics::{integrated_time, DEFAULT_WINDOW_C};
use crate::sample::ensemble::Initialization;
use crate::sample::error::SampleError;
use crate::sample::storage::{ColumnNames, MemoryStorage};
use crate::sample::{SampleRng, Sampler};

/// A draw of a starting point from an ensemble's RNG (see [`Start::Draw`]).
pub type StartDraw = Box<dyn Fn(&mut SampleRng) -> Vec<f64> + Send + Sync>;

/// How the ensembles of one replication start (in the density's unconstrained space).
pub enum Start {
    /// A Gaussian ball `center + scale ⊙ N(0, I)` (e.g. around a least-squares fit).
    Ball {
        /// Centre.
        center: Vec<f64>,
        /// Standard deviation per parameter.
        scale: Vec<f64>,
    },
    /// A caller's draw (e.g. from the prior), called with each ensemble's RNG.
    Draw(StartDraw),
}

/// One SBC replication: the parameter values drawn from the prior and the posterior of the
/// data simulated at them.
pub struct Replication<D> {
    /// The drawn parameter values, in the space of [`LogDensity::user_values`] (ranks are
    /// invariant under monotone maps, so any one-to-one increasing parametrization will do).
    pub truth: Vec<f64>,
    /// The posterior of the simulated data.
    pub density: D,
    /// How its ensembles start.
    pub start: Start,
}

/// Why a model could not make a replication (the model's own error, boxed).
pub type ModelError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A generative model whose posterior is checked: prior, data model and posterior together.
pub trait SbcModel: Sync {
    /// The posterior density of one simulated data set.
    type Density: LogDensity;

    /// Names of the parameters (the first `names().len()` user values of the density).
    fn names(&self) -> Vec<String>;

    /// Draws `theta` from the prior, simulates data at `theta` with `rng`, and returns the
    /// posterior of those data. A failure is fatal for the whole study (a draw the model
    /// cannot simulate should be re-drawn inside, so that prior and posterior agree).
    fn replicate(&self, rng: &mut SampleRng) -> Result<Replication<Self::Density>, ModelError>;
}

/// Settings of an SBC study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SbcSettings {
    /// Number of replications (prior draws). Default 200.
    pub replications: usize,
    /// Base seed; replication `r` uses stream `r` of it. Default 0.
    pub seed: u64,
    /// Posterior draws `L` per replication (ranks take `L + 1` values). Default 99.
    pub draws: usize,
    /// Bins `B` of the rank histogram. Default 10 (Talts et al. suggest `(L + 1) / B`
    /// rank values per bin; with the defaults, 10).
    pub bins: usize,
    /// Sampler run of every replication (its `seed` is replaced by one drawn from the
    /// replication's RNG). Default: 4 chains, 200 warmup and 400 sampling iterations.
    pub run: RunConfig,
}

impl Default for SbcSettings {
    fn default() -> Self {
        Self {
            replications: 200,
            seed: 0,
            draws: 99,
            bins: 10,
            run: RunConfig {
                chains: 4,
                warmup: 200,
                steps: 400,
                ..RunConfig::default()
            },
        }
    }
}

/// A failed SBC study.
#[derive(Debug, thiserror::Error)]
pub enum SbcError {
    /// Bad settings.
    #[error("SBC settings: {0}")]
    Settings(String),
    /// The model could not make a replication.
    #[error("SBC replication {replication}: {source}")]
    Model {
        /// Replication index.
        replication: usize,
        /// Why.
        #[source]
        source: ModelError,
    },
    /// A shard file or folder that cannot be read ([`read_shards`]).
    #[error("{path}: {why}")]
    ShardFile {
        /// The file or folder.
        path: std::path::PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// The sampler failed.
    #[error("SBC replication {replication}: {source}")]
    Sample {
        /// Replication index.
        replication: usize,
        /// The sampler's error.
        #[source]
        source: SampleError,
    },
}

/// What one replication did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplicationInfo {
    /// The prior draw.
    pub truth: Vec<f64>,
    /// Rank of each parameter among the kept draws (`0..=L`).
    pub ranks: Vec<usize>,
    /// Largest integrated autocorrelation time over the parameters, in iterations
    /// (NaN if it could not be estimated).
    pub tau: f64,
    /// Spacing of the kept steps, in stored steps.
    pub spacing: usize,
    /// Whether the spacing had to be below `ceil(tau)` to get `L` draws.
    pub under_thinned: bool,
    /// Mean acceptance fraction of the sampling phase.
    pub acceptance: f64,
    /// Recoverable failures (failed simulations) over the run.
    pub failures: u64,
}

/// A rank histogram and its chi-square test of uniformity.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RankHistogram {
    /// Counts per bin.
    pub counts: Vec<u64>,
    /// Expected counts per bin under uniform ranks.
    pub expected: Vec<f64>,
    /// Pearson's chi-square statistic.
    pub chi_square: f64,
    /// Degrees of freedom (`bins - 1`).
    pub dof: usize,
    /// `P(X^2_dof >= chi_square)`.
    pub p_value: f64,
}

impl RankHistogram {
    /// Bins `ranks` (each in `0..=draws`) into `bins` bins and tests uniformity: rank `r`
    /// falls in bin `floor(r * bins / (draws + 1))`, and the expected count of a bin is the
    /// number of ranks times the fraction of the `draws + 1` rank values it holds.
    ///
    /// ```
    /// use beadfit_infer::sbc::RankHistogram;
    /// let h = RankHistogram::new(&[0, 1, 2, 3, 4, 5, 6, 7, 8, 9], 9, 5);
    /// assert_eq!(h.counts, vec![2, 2, 2, 2, 2]);
    /// assert_eq!(h.chi_square, 0.0);
    /// ```
    pub fn new(ranks: &[usize], draws: usize, bins: usize) -> Self {
        let values = draws + 1;
        let bin = |r: usize| (r.min(draws) * bins) / values;
        let mut counts = vec![0u64; bins];
        for &r in ranks {
            counts[bin(r)] += 1;
        }
        let mut width = vec![0usize; bins];
        for r in 0..values {
            width[bin(r)] += 1;
        }
        let n = ranks.len() as f64;
        let expected: Vec<f64> = width
            .iter()
            .map(|&w| n * w as f64 / values as f64)
            .collect();
        let (chi_square, dof, p_value) = pearson_chi_square(&counts, &expected);
        Self {
            counts,
            expected,
            chi_square,
            dof,
            p_value,
        }
    }

    /// A one-line text picture of the histogram (`#` per count, scaled to `width`).
    pub fn render(&self, width: usize) -> String {
        let max = self.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
        self.counts
            .iter()
            .zip(&self.expected)
            .enumerate()
            .map(|(b, (&c, &e))| {
                let bar = "#".repeat((c as f64 / max * width as f64).round() as usize);
                format!("  bin {b:>2}: {c:>4} (expected {e:>6.1}) {bar}\n")
            })
            .collect()
    }
}

/// Pearson's chi-square test of observed `counts` against `expected` counts (bins with
/// zero expectation are left out): returns `(X^2, dof, p)` with `dof = bins used - 1` and
/// `p = P(X^2_dof >= X^2)` from statrs' chi-square distribution.
///
/// ```
/// use beadfit_infer::sbc::pearson_chi_square;
/// // X^2 = (100 + 0 + 100) / 20 = 10 on 2 dof: p = exp(-10 / 2).
/// let (x2, dof, p) = pearson_chi_square(&[10, 20, 30], &[20.0, 20.0, 20.0]);
/// assert_eq!((x2, dof), (10.0, 2));
/// assert!((p - (-5.0f64).exp()).abs() < 1e-12);
/// ```
pub fn pearson_chi_square(counts: &[u64], expected: &[f64]) -> (f64, usize, f64) {
    let mut x2 = 0.0;
    let mut used = 0usize;
    for (&o, &e) in counts.iter().zip(expected) {
        if e > 0.0 {
            let d = o as f64 - e;
            x2 += d * d / e;
            used += 1;
        }
    }
    let dof = used.saturating_sub(1);
    let p = match ChiSquared::new(dof as f64) {
        Ok(dist) if dof > 0 => dist.sf(x2),
        _ => f64::NAN,
    };
    (x2, dof, p)
}

/// Rank of `truth` among `draws` (Talts et al. 2018, Algorithm 1): the number of draws
/// below it, plus, for draws equal to it, a uniform share drawn with `rng` (so that ties,
/// e.g. repeated values of a rejecting chain, do not bias the ranks).
pub fn rank<R: Rng + ?Sized>(truth: f64, draws: &[f64], rng: &mut R) -> usize {
    let below = draws.iter().filter(|&&d| d < truth).count();
    let equal = draws.iter().filter(|&&d| d == truth).count();
    if equal == 0 {
        below
    } else {
        below + rng.random_range(0..=equal)
    }
}

/// The result of an SBC study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SbcResult {
    /// Parameter names.
    pub names: Vec<String>,
    /// The effective settings.
    pub settings: SbcSettings,
    /// One rank histogram per parameter.
    pub histograms: Vec<RankHistogram>,
    /// Every replication, in order.
    pub replications: Vec<ReplicationInfo>,
}

impl SbcResult {
    /// Ranks of parameter `j` over the replications.
    pub fn ranks(&self, j: usize) -> Vec<usize> {
        self.replications.iter().map(|r| r.ranks[j]).collect()
    }

    /// Replications whose draws had to be spaced closer than `ceil(tau)`.
    pub fn under_thinned(&self) -> usize {
        self.replications.iter().filter(|r| r.under_thinned).count()
    }

    /// A plain-text report: per parameter the histogram, X^2 and p; then tau and
    /// acceptance ranges.
    pub fn report(&self) -> String {
        let mut s = format!(
            "SBC: {} replications, L = {} draws, {} bins\n",
            self.replications.len(),
            self.settings.draws,
            self.settings.bins
        );
        for (name, h) in self.names.iter().zip(&self.histograms) {
            s += &format!(
                "{name}: chi-square = {:.2} on {} dof, p = {:.4}\n",
                h.chi_square, h.dof, h.p_value
            );
            s += &h.render(40);
        }
        let taus: Vec<f64> = self.replications.iter().map(|r| r.tau).collect();
        let acc: Vec<f64> = self.replications.iter().map(|r| r.acceptance).collect();
        let (tmin, tmax) = min_max(&taus);
        let (amin, amax) = min_max(&acc);
        s += &format!(
            "tau: {tmin:.1}..{tmax:.1} iterations; acceptance {amin:.2}..{amax:.2}; \
             under-thinned replications: {}; failed simulations: {}\n",
            self.under_thinned(),
            self.replications.iter().map(|r| r.failures).sum::<u64>()
        );
        s
    }
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

/// The RNG of replication `r`: `ChaCha8Rng::seed_from_u64(seed)` on stream `r`.
pub fn replication_rng(seed: u64, r: usize) -> SampleRng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(r as u64);
    rng
}

impl SbcSettings {
    /// Checks the settings for a `dim`-parameter density.
    pub fn validate(&self, dim: usize) -> Result<(), SbcError> {
        if self.replications == 0 || self.draws == 0 || self.bins < 2 {
            return Err(SbcError::Settings(format!(
                "need replications >= 1, draws >= 1 and bins >= 2 (got {}, {}, {})",
                self.replications, self.draws, self.bins
            )));
        }
        if self.bins > self.draws + 1 {
            return Err(SbcError::Settings(format!(
                "{} bins for {} rank values",
                self.bins,
                self.draws + 1
            )));
        }
        let walkers = self.run.effective_walkers(dim);
        let available = self.run.chains * walkers * self.run.stored_steps() as usize;
        if available < self.draws {
            return Err(SbcError::Settings(format!(
                "the run stores {available} draws, fewer than draws = {}",
                self.draws
            )));
        }
        self.run
            .validate(dim)
            .map_err(|e| SbcError::Settings(e.to_string()))
    }
}

/// Runs an SBC study of `model` (Talts et al. 2018, Algorithms 1-2): replications in
/// parallel, each with its own RNG stream (see the [module docs](self)).
pub fn run_sbc<M: SbcModel>(model: &M, settings: &SbcSettings) -> Result<SbcResult, SbcError> {
    let shard = run_sbc_shard(model, settings, Shard::WHOLE)?;
    merge_shards(vec![shard])
}

/// Part `index` of `count` of an SBC study's replications (0-based, as a job array's task
/// id): replication `r` belongs to shard `r % count`. Each replication has its own RNG
/// stream, so the shards of a study together make exactly the unsharded study
/// ([`merge_shards`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// Number of shards, >= 1.
    pub count: usize,
}

impl Shard {
    /// The whole study as one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Parses `K/N` (`0 <= K < N`).
    ///
    /// ```
    /// use beadfit_infer::sbc::Shard;
    /// assert_eq!(Shard::parse("2/3").unwrap(), Shard { index: 2, count: 3 });
    /// assert!(Shard::parse("3/3").is_err());
    /// assert!(Shard::parse("1").is_err());
    /// ```
    pub fn parse(text: &str) -> Result<Shard, SbcError> {
        let bad = || {
            SbcError::Settings(format!(
                "shard {text:?}: expected K/N with 0 <= K < N (K 0-based, as a job array's task id)"
            ))
        };
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Checks that `indices` (the shards given to a merge, of `count` shards) hold every
    /// shard `0..count` exactly once; the message names what is wrong.
    pub fn check_complete(
        count: usize,
        indices: impl IntoIterator<Item = usize>,
    ) -> Result<(), String> {
        let mut seen = vec![false; count];
        for k in indices {
            match seen.get_mut(k) {
                Some(s @ false) => *s = true,
                Some(true) => return Err(format!("shard {k}/{count} given twice")),
                None => return Err(format!("shard {k}/{count}: index out of range")),
            }
        }
        let missing: Vec<usize> = (0..count).filter(|&k| !seen[k]).collect();
        if missing.is_empty() {
            Ok(())
        } else {
            Err(format!("shards {missing:?} of {count} are missing"))
        }
    }

    /// The replications of this shard among `total`.
    pub fn replications(&self, total: usize) -> impl Iterator<Item = usize> + '_ {
        (self.index..total).step_by(self.count.max(1))
    }
}

/// One replication of a shard, with its index; a non-finite `tau` or acceptance is
/// `None` (JSON has no NaN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardReplication {
    /// Replication index in the whole study.
    pub index: usize,
    /// The prior draw.
    pub truth: Vec<f64>,
    /// Ranks (see [`ReplicationInfo::ranks`]).
    pub ranks: Vec<usize>,
    /// [`ReplicationInfo::tau`], `None` if NaN.
    pub tau: Option<f64>,
    /// [`ReplicationInfo::spacing`].
    pub spacing: usize,
    /// [`ReplicationInfo::under_thinned`].
    pub under_thinned: bool,
    /// [`ReplicationInfo::acceptance`], `None` if not finite.
    pub acceptance: Option<f64>,
    /// [`ReplicationInfo::failures`].
    pub failures: u64,
}

impl ShardReplication {
    fn new(index: usize, r: ReplicationInfo) -> Self {
        let finite = |x: f64| x.is_finite().then_some(x);
        ShardReplication {
            index,
            truth: r.truth,
            ranks: r.ranks,
            tau: finite(r.tau),
            spacing: r.spacing,
            under_thinned: r.under_thinned,
            acceptance: finite(r.acceptance),
            failures: r.failures,
        }
    }

    fn info(self) -> ReplicationInfo {
        ReplicationInfo {
            truth: self.truth,
            ranks: self.ranks,
            tau: self.tau.unwrap_or(f64::NAN),
            spacing: self.spacing,
            under_thinned: self.under_thinned,
            acceptance: self.acceptance.unwrap_or(f64::NAN),
            failures: self.failures,
        }
    }
}

/// A shard's self-contained partial result: the study's settings and parameter names, the
/// shard, and its replications ([`merge_shards`] combines them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SbcShard {
    /// Parameter names.
    pub names: Vec<String>,
    /// The study's settings (every shard of a study has the same).
    pub settings: SbcSettings,
    /// Which part this is.
    pub shard: Shard,
    /// Its replications, in index order.
    pub replications: Vec<ShardReplication>,
}

/// Runs the replications of one shard of an SBC study (see [`Shard`]).
pub fn run_sbc_shard<M: SbcModel>(
    model: &M,
    settings: &SbcSettings,
    shard: Shard,
) -> Result<SbcShard, SbcError> {
    let names = model.names();
    settings.validate(names.len().max(1))?;
    if shard.count == 0 || shard.index >= shard.count {
        return Err(SbcError::Settings(format!(
            "shard {}/{}: expected 0 <= K < N",
            shard.index, shard.count
        )));
    }
    let indices: Vec<usize> = shard.replications(settings.replications).collect();
    let replications = indices
        .into_par_iter()
        .map(|r| {
            replicate_once(model, settings, names.len(), r).map(|i| ShardReplication::new(r, i))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(SbcShard {
        names,
        settings: settings.clone(),
        shard,
        replications,
    })
}

/// The shards `beadfit merge` is given: each input a shard file
/// (`sbc_shard_K_of_N.json`), or a folder whose `sbc_shard_*.json` files are all taken
/// (in name order), read and parsed.
///
/// # Errors
/// [`SbcError::ShardFile`] naming the file or folder: unreadable, a folder without shard
/// files, or a file that is not a shard.
pub fn read_shards(inputs: &[std::path::PathBuf]) -> Result<Vec<SbcShard>, SbcError> {
    let bad = |path: &std::path::Path, why: String| SbcError::ShardFile {
        path: path.to_path_buf(),
        why,
    };
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let found = beadfit_core::output::files_named(p, "sbc_shard_", ".json")
                .map_err(|e| bad(p, format!("cannot read the folder: {e}")))?;
            if found.is_empty() {
                return Err(bad(p, "no sbc_shard_K_of_N.json files".into()));
            }
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    files
        .iter()
        .map(|f| {
            let text =
                std::fs::read_to_string(f).map_err(|e| bad(f, format!("cannot read: {e}")))?;
            serde_json::from_str(&text).map_err(|e| bad(f, format!("not an SBC shard file: {e}")))
        })
        .collect()
}

/// Combines the shards of one SBC study into its result, equal to the unsharded run's:
/// every shard must have the same settings, names and shard count, and together they
/// must hold every replication exactly once.
pub fn merge_shards(shards: Vec<SbcShard>) -> Result<SbcResult, SbcError> {
    let first = shards
        .first()
        .ok_or_else(|| SbcError::Settings("no shards to merge".into()))?;
    let (names, settings, count) = (
        first.names.clone(),
        first.settings.clone(),
        first.shard.count,
    );
    Shard::check_complete(count, shards.iter().map(|s| s.shard.index))
        .map_err(SbcError::Settings)?;
    let mut slots: Vec<Option<ShardReplication>> = vec![None; settings.replications];
    for s in shards {
        if s.names != names || s.settings != settings || s.shard.count != count {
            return Err(SbcError::Settings(format!(
                "shard {} of {} is of another study (its settings, parameters or shard count differ from the first's)",
                s.shard.index, s.shard.count
            )));
        }
        for r in s.replications {
            let index = r.index;
            if r.ranks.len() != names.len() || index % count != s.shard.index {
                return Err(SbcError::Settings(format!(
                    "shard {}/{count}: replication {index} does not belong to it or has {} ranks for {} parameters",
                    s.shard.index,
                    r.ranks.len(),
                    names.len()
                )));
            }
            match slots.get_mut(index) {
                Some(slot @ None) => *slot = Some(r),
                _ => {
                    return Err(SbcError::Settings(format!(
                        "replication {index} is out of range or given twice"
                    )))
                }
            }
        }
    }
    let replications: Vec<ReplicationInfo> = slots
        .into_iter()
        .enumerate()
        .map(|(r, s)| {
            s.map(ShardReplication::info)
                .ok_or_else(|| SbcError::Settings(format!("replication {r} is missing")))
        })
        .collect::<Result<_, _>>()?;
    let histograms = (0..names.len())
        .map(|j| {
            let ranks: Vec<usize> = replications.iter().map(|rep| rep.ranks[j]).collect();
            RankHistogram::new(&ranks, settings.draws, settings.bins)
        })
        .collect();
    Ok(SbcResult {
        names,
        settings,
        histograms,
        replications,
    })
}

fn replicate_once<M: SbcModel>(
    model: &M,
    settings: &SbcSettings,
    np: usize,
    r: usize,
) -> Result<ReplicationInfo, SbcError> {
    let mut rng = replication_rng(settings.seed, r);
    let model_err = |source: ModelError| SbcError::Model {
        replication: r,
        source,
    };
    let rep = model.replicate(&mut rng).map_err(model_err)?;
    if rep.truth.len() != np {
        let n = rep.truth.len();
        return Err(model_err(
            format!("{n} true values for {np} parameters").into(),
        ));
    }
    let sample_err = |source| SbcError::Sample {
        replication: r,
        source,
    };
    let config = RunConfig {
        seed: rng.random(),
        ..settings.run.clone()
    };
    let init = match &rep.start {
        Start::Ball { center, scale } => Initialization::Ball {
            center: center.clone(),
            scale: scale.clone(),
        },
        Start::Draw(f) => Initialization::Draw(f.as_ref()),
    };
    let dim = rep.density.dim();
    let mut sampler = Sampler::new(&rep.density, config, &init).map_err(sample_err)?;
    let mut storage = MemoryStorage::new(ColumnNames::new(
        (0..dim).map(|i| format!("y{i}")),
        (0..rep.density.blob_len()).map(|i| format!("blob{i}")),
    ));
    let report = sampler
        .run(&mut storage, |_| ControlFlow::Continue(()))
        .map_err(sample_err)?;
    let (chains, walkers, steps) = (storage.chains(), storage.walkers(), storage.steps());
    // Column j + 1 of `draws` (after lp__) is user value j.
    let draws = storage
        .draws()
        .ok_or_else(|| model_err("the run stored no draws".into()))?;
    let tau_stored = (0..np)
        .map(|j| integrated_time(&draws.series(j + 1), DEFAULT_WINDOW_C))
        .fold(f64::NAN, f64::max);
    let per_step = chains * walkers;
    let needed_steps = settings.draws.div_ceil(per_step);
    let wanted = if tau_stored.is_finite() {
        (tau_stored.ceil() as usize).max(1)
    } else {
        steps
    };
    let fits = if needed_steps > 1 {
        (steps - 1) / (needed_steps - 1)
    } else {
        wanted
    };
    let spacing = wanted.min(fits).max(1);
    let mut ranks = Vec::with_capacity(np);
    for j in 0..np {
        let s = draws.series(j + 1);
        let mut kept = Vec::with_capacity(settings.draws);
        'outer: for i in 0..needed_steps {
            let step = steps - 1 - i * spacing;
            for c in 0..chains {
                for k in 0..walkers {
                    if kept.len() == settings.draws {
                        break 'outer;
                    }
                    kept.push(s.walker(c, k)[step]);
                }
            }
        }
        ranks.push(rank(rep.truth[j], &kept, &mut rng));
    }
    let sampling: Vec<f64> = report
        .chains
        .iter()
        .map(|c| c.sampling.mean_acceptance())
        .collect();
    Ok(ReplicationInfo {
        truth: rep.truth,
        ranks,
        tau: tau_stored * settings.run.thin as f64,
        spacing,
        under_thinned: spacing < wanted,
        acceptance: sampling.iter().sum::<f64>() / sampling.len().max(1) as f64,
        failures: report
            .chains
            .iter()
            .map(|c| c.warmup.rejected_failures + c.sampling.rejected_failures)
            .sum(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::{Evaluation, LogDensityError};
    use rand_distr::StandardNormal;

    /// Normal prior `N(0, 1)` on each of two parameters, `n` observations `N(theta_j, s^2)`
    /// of each. The density is prior x likelihood^`power`: the exact posterior for
    /// `power = 1`, a too narrow one for `power > 1`.
    struct Conjugate {
        n: usize,
        s: f64,
        power: f64,
    }

    struct ConjugatePosterior {
        sums: [f64; 2],
        n: usize,
        s: f64,
        power: f64,
    }

    impl LogDensity for ConjugatePosterior {
        fn dim(&self) -> usize {
            2
        }
        fn log_density(&self, x: &[f64]) -> Result<Evaluation, LogDensityError> {
            // sum_i (y_i - x)^2 = const - 2 x sum y + n x^2.
            let mut lp = 0.0;
            for (&xj, &sum) in x.iter().zip(&self.sums) {
                let lik = -(self.n as f64 * xj * xj - 2.0 * xj * sum) / (2.0 * self.s * self.s);
                lp += -0.5 * xj * xj + self.power * lik;
            }
            Ok(lp.into())
        }
    }

    impl SbcModel for Conjugate {
        type Density = ConjugatePosterior;
        fn names(&self) -> Vec<String> {
            vec!["theta0".into(), "theta1".into()]
        }
        fn replicate(&self, rng: &mut SampleRng) -> Result<Replication<Self::Density>, ModelError> {
            let truth: Vec<f64> = (0..2).map(|_| rng.sample(StandardNormal)).collect();
            let mut sums = [0.0; 2];
            for (sum, &t) in sums.iter_mut().zip(&truth) {
                for _ in 0..self.n {
                    let e: f64 = rng.sample(StandardNormal);
                    *sum += t + self.s * e;
                }
            }
            Ok(Replication {
                truth,
                density: ConjugatePosterior {
                    sums,
                    n: self.n,
                    s: self.s,
                    power: self.power,
                },
                // From the prior, as Talts et al. recommend (no knowledge of the truth).
                start: Start::Draw(Box::new(|rng: &mut SampleRng| {
                    (0..2).map(|_| rng.sample(StandardNormal)).collect()
                })),
            })
        }
    }

    fn settings(replications: usize) -> SbcSettings {
        SbcSettings {
            replications,
            seed: 11,
            draws: 99,
            bins: 10,
            run: RunConfig {
                chains: 2,
                warmup: 100,
                steps: 200,
                ..RunConfig::default()
            },
        }
    }

    #[test]
    fn chi_square_p_value_matches_the_closed_form_for_two_dof() {
        // On 2 dof the survival function is exp(-x / 2).
        let (x2, dof, p) = pearson_chi_square(&[10, 20, 30], &[20.0, 20.0, 20.0]);
        assert_eq!(dof, 2);
        approx::assert_relative_eq!(x2, 10.0);
        approx::assert_relative_eq!(p, (-5.0f64).exp(), max_relative = 1e-10);
    }

    #[test]
    fn chi_square_p_value_matches_the_table_for_nine_dof() {
        // Textbook critical values of chi-square on 9 dof: P(X >= 16.919) = 0.05,
        // P(X >= 21.666) = 0.01.
        let expected = vec![10.0; 10];
        let p = |x2: f64| {
            let dist = ChiSquared::new(9.0).unwrap();
            dist.sf(x2)
        };
        approx::assert_relative_eq!(p(16.919), 0.05, max_relative = 1e-3);
        approx::assert_relative_eq!(p(21.666), 0.01, max_relative = 1e-3);
        let (_, dof, p_flat) = pearson_chi_square(&[10; 10], &expected);
        assert_eq!(dof, 9);
        approx::assert_relative_eq!(p_flat, 1.0);
    }

    #[test]
    fn histogram_expected_counts_follow_the_rank_values_per_bin() {
        // L = 4: five rank values in 2 bins, 0..=2 -> bin 0 (3 values), 3..=4 -> bin 1 (2).
        let h = RankHistogram::new(&[0, 1, 2, 3, 4], 4, 2);
        assert_eq!(h.counts, vec![3, 2]);
        approx::assert_relative_eq!(h.expected[0], 3.0);
        approx::assert_relative_eq!(h.expected[1], 2.0);
        approx::assert_relative_eq!(h.chi_square, 0.0);
    }

    #[test]
    fn rank_counts_draws_below_and_breaks_ties_at_random() {
        let mut rng = replication_rng(1, 0);
        assert_eq!(rank(0.5, &[0.1, 0.9, 0.3, 0.7], &mut rng), 2);
        assert_eq!(rank(-1.0, &[0.1, 0.9], &mut rng), 0);
        assert_eq!(rank(2.0, &[0.1, 0.9], &mut rng), 2);
        let tied: Vec<usize> = (0..200).map(|_| rank(1.0, &[1.0, 1.0], &mut rng)).collect();
        for r in 0..=2 {
            assert!(tied.iter().filter(|&&t| t == r).count() > 30, "{r}");
        }
    }

    #[test]
    fn sbc_of_the_exact_conjugate_posterior_gives_uniform_ranks() {
        let model = Conjugate {
            n: 5,
            s: 0.5,
            power: 1.0,
        };
        let res = run_sbc(&model, &settings(200)).unwrap();
        println!("{}", res.report());
        for h in &res.histograms {
            assert!(h.p_value > 0.01, "{}", res.report());
        }
        assert_eq!(res.under_thinned(), 0, "{}", res.report());
    }

    #[test]
    fn sbc_detects_a_posterior_twice_too_narrow() {
        // power 4: precision 1 + 4 n / s^2 = 81 instead of 21, sd about half the true one.
        let model = Conjugate {
            n: 5,
            s: 0.5,
            power: 4.0,
        };
        let res = run_sbc(&model, &settings(200)).unwrap();
        println!("{}", res.report());
        for h in &res.histograms {
            assert!(h.p_value < 0.01, "{}", res.report());
            // Too narrow: ranks pile up in the end bins.
            let ends = h.counts[0] + h.counts[h.counts.len() - 1];
            assert!(ends as f64 > 2.0 * (h.expected[0] + h.expected[9]));
        }
    }

    #[test]
    fn sbc_results_do_not_depend_on_the_number_of_threads() {
        let model = Conjugate {
            n: 5,
            s: 0.5,
            power: 1.0,
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| run_sbc(&model, &settings(12)).unwrap())
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn settings_with_too_few_stored_draws_are_refused() {
        let mut s = settings(1);
        s.run.steps = 2;
        s.draws = 1000;
        assert!(matches!(s.validate(2), Err(SbcError::Settings(_))));
    }
}
