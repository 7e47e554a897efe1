//! Run configuration: one settings struct with a documented default per field
//! (Clarabel-style; `serde(default)` so a config file overrides only what it names).

use serde::{Deserialize, Serialize};

use super::diagnostics::{ess_bulk, integrated_time, rhat, Series, DEFAULT_WINDOW_C};

/// Settings of one ensemble-MCMC run.
///
/// Every field has a documented default, and unknown fields are rejected, so a TOML table
/// such as
///
/// ```toml
/// chains = 4
/// steps = 5000
/// moves = [{ kind = "stretch", a = 2.0, weight = 0.8 },
///          { kind = "differential_evolution", weight = 0.2 }]
/// ```
///
/// overrides only what it names.
///
/// *Iterations*: the run makes `warmup + steps` iterations; in one iteration every walker of
/// every ensemble gets one proposal. Warmup (burn-in) iterations are discarded; of the
/// `steps` sampling iterations, every `thin`-th is stored (sampling iterations
/// `thin-1, 2*thin-1, ...`), so `steps / thin` (rounded down) steps are stored per ensemble,
/// each contributing one draw per walker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Number of independent ensembles ("chains"), each with its own RNG stream
    /// (`ChaCha8Rng::seed_from_u64(seed)` + `set_stream(chain)`). Default 4.
    pub chains: usize,
    /// Walkers per ensemble; must be even and at least `2 * dim`. Default (`None`):
    /// [`default_walkers`]`(dim)` = `max(2 * dim + 2, 16)`, rounded up to even.
    pub walkers: Option<usize>,
    /// Warmup (burn-in) iterations, not stored. Default 1000.
    pub warmup: u64,
    /// Sampling iterations after warmup. Default 4000.
    pub steps: u64,
    /// Store every `thin`-th sampling iteration. Default 1 (store all).
    pub thin: u64,
    /// Seed of every ensemble's RNG (the ensemble index selects the stream). Default 0, so
    /// runs are reproducible by default; change it for an independent replicate.
    pub seed: u64,
    /// Proposal moves and their weights; one move is drawn per iteration with probability
    /// proportional to its weight (as emcee's `moves=[(move, weight), ...]`).
    /// Default: a single stretch move with `a = 2`.
    pub moves: Vec<Move>,
    /// Write a checkpoint every this many iterations (warmup included) when the driver has a
    /// checkpoint file; 0 writes one only when the run stops. Default 100.
    pub checkpoint_every: u64,
    /// How many times one initial walker is re-drawn (ball or prior draws) before
    /// initialization fails. Default 100.
    pub max_init_attempts: u32,
    /// Per ensemble, at most this many recoverable failures are recorded with their location
    /// (all are counted). Default 100.
    pub max_failure_records: usize,
    /// Stop on a target instead of a fixed length: with `Some(stop)`, the run ends at the
    /// first check ([`StopRule::check_every`] stored steps apart) where every sampled
    /// coordinate meets the rule, and `steps` is only the maximum. Default `None`: all
    /// `steps` are made. (A study's `[sample]` sets it by default; see docs/formats.md,
    /// "Study files".)
    pub stop: Option<StopRule>,
}

/// When a run has enough draws (Vehtari et al. 2021, Secs. 4.1 and 4.3; emcee's
/// `integrated_time(tol = 50)`): every sampled coordinate has a rank-normalized bulk ESS of
/// at least `target_ess` over all walkers of all ensembles, a rank-normalized split R-hat
/// (ensembles as chains) of at most `rhat_max`, and the stored steps span at least
/// `tau_multiple` integrated autocorrelation times. Evaluated on the sampler's own
/// (unconstrained) coordinates: bulk ESS and R-hat are rank-based, so a monotone map to
/// user space does not change them. The decision depends on the draws alone, so it is the
/// same at any number of threads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopRule {
    /// Smallest bulk ESS of every coordinate. Default 1000.
    pub target_ess: f64,
    /// Largest R-hat of every coordinate. Default 1.01.
    pub rhat_max: f64,
    /// Smallest run length in autocorrelation times. Default 50.
    pub tau_multiple: f64,
    /// Stored steps between checks. Default 100.
    pub check_every: u64,
}

impl Default for StopRule {
    fn default() -> Self {
        Self {
            target_ess: 1000.0,
            rhat_max: 1.01,
            tau_multiple: 50.0,
            check_every: 100,
        }
    }
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            chains: 4,
            walkers: None,
            warmup: 1000,
            steps: 4000,
            thin: 1,
            seed: 0,
            moves: vec![Move::default()],
            checkpoint_every: 100,
            max_init_attempts: 100,
            max_failure_records: 100,
            stop: None,
        }
    }
}

/// Default number of walkers for a `dim`-dimensional problem: `max(2 * dim + 2, 16)`,
/// rounded up to an even number.
///
/// With the two-half-ensemble scheme (Foreman-Mackey et al. 2013, Algorithm 3) each half
/// proposes along lines through walkers of the other half, so each half needs at least
/// `dim + 1` walkers to span the space affinely (Goodman & Weare 2010, Sec. 3); `2 dim + 2`
/// gives exactly that, and 16 keeps small problems from running with a handful of walkers.
pub fn default_walkers(dim: usize) -> usize {
    let w = (2 * dim + 2).max(16);
    w + w % 2
}

/// Default stretch scale `a` (Goodman & Weare 2010, Eq. 9; emcee's default).
pub const DEFAULT_STRETCH_A: f64 = 2.0;
/// Default relative jitter of the differential-evolution scale (emcee `DEMove`, `sigma`).
pub const DEFAULT_DE_SIGMA: f64 = 1.0e-5;
/// Default degrees of freedom of the independence move's Student-t proposal.
pub const DEFAULT_INDEPENDENCE_DOF: f64 = 8.0;
/// Default factor on the independence move's proposal scale (on the warmup's standard
/// deviations).
pub const DEFAULT_INDEPENDENCE_SCALE: f64 = 1.2;
/// Fewest warmup positions per dimension from which the independence move fits its
/// proposal: the second half of warmup must hold at least `10 dim` walker positions.
pub const MIN_INDEPENDENCE_POINTS_PER_DIM: u64 = 10;

fn default_a() -> f64 {
    DEFAULT_STRETCH_A
}
fn default_sigma() -> f64 {
    DEFAULT_DE_SIGMA
}
fn default_weight() -> f64 {
    1.0
}
fn default_dof() -> f64 {
    DEFAULT_INDEPENDENCE_DOF
}
fn default_independence_scale() -> f64 {
    DEFAULT_INDEPENDENCE_SCALE
}

/// One proposal move of the affine-invariant ensemble sampler and its mixture weight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Move {
    /// The stretch move (Goodman & Weare 2010, Eqs. 7 and 9): `y = x_j + z (x_k - x_j)` with
    /// `g(z) ∝ 1/sqrt(z)` on `[1/a, a]`, accepted with probability
    /// `min(1, z^(d-1) p(y) / p(x_k))`.
    Stretch {
        /// Scale `a > 1`. Default 2.
        #[serde(default = "default_a")]
        a: f64,
        /// Mixture weight (> 0). Default 1.
        #[serde(default = "default_weight")]
        weight: f64,
    },
    /// Differential-evolution move (ter Braak 2006; emcee `DEMove` after Nelson et al. 2014):
    /// `y = x_k + gamma (x_a - x_b)` with two distinct walkers `a, b` of the other half and
    /// `gamma = gamma0 (1 + sigma N(0, 1))`. Symmetric, so no Hastings factor.
    DifferentialEvolution {
        /// Base scale; `None` (default) uses `2.38 / sqrt(2 dim)` (ter Braak 2006, Sec. 3).
        #[serde(default)]
        gamma0: Option<f64>,
        /// Relative jitter of `gamma` (>= 0). Default 1e-5.
        #[serde(default = "default_sigma")]
        sigma: f64,
        /// Mixture weight (> 0). Default 1.
        #[serde(default = "default_weight")]
        weight: f64,
    },
    /// Independence Metropolis-Hastings move (Tierney 1994, Sec. 2.3.3; Robert & Casella
    /// 2004, Sec. 7.4) from a multivariate Student-t fitted to this ensemble's warmup:
    /// `y = mu + scale L z sqrt(dof / w)`, `z ~ N(0, I)`, `w ~ chi^2(dof)`, with `mu` and
    /// `L L^T` the mean and covariance of the ensemble's walker positions over the second
    /// half of warmup, accepted with probability `min(1, p(y) q(x) / (p(x) q(y)))`.
    ///
    /// The proposal is fixed once sampling starts (it never adapts to sampled draws), so
    /// every update is an ordinary Metropolis-Hastings step for its walker and the ensemble's
    /// product target is kept exactly. During warmup the move is not used (the other moves
    /// of the mixture are, by their weights), so a mixture with an independence move needs
    /// another move and a warmup whose second half holds at least
    /// [`MIN_INDEPENDENCE_POINTS_PER_DIM`] positions per dimension.
    ///
    /// On a near-Gaussian posterior most proposals are accepted and consecutive draws are
    /// nearly independent; the Student-t's heavier tails keep the ratio `p / q` bounded
    /// where the target's tails are Gaussian (the chain is then uniformly ergodic, Mengersen
    /// & Tweedie 1996). Mixed with local moves it serves curved posteriors too, at lower
    /// acceptance.
    Independence {
        /// Degrees of freedom of the Student-t proposal (finite, >= 1). Default 8.
        #[serde(default = "default_dof")]
        dof: f64,
        /// Factor on the fitted covariance's square root (finite, > 0). Default 1.2.
        #[serde(default = "default_independence_scale")]
        scale: f64,
        /// Mixture weight (> 0). Default 1.
        #[serde(default = "default_weight")]
        weight: f64,
    },
}

impl Default for Move {
    fn default() -> Self {
        Self::Stretch {
            a: DEFAULT_STRETCH_A,
            weight: 1.0,
        }
    }
}

impl Move {
    /// A stretch move with scale `a` and weight 1.
    pub fn stretch(a: f64) -> Self {
        Self::Stretch { a, weight: 1.0 }
    }

    /// A differential-evolution move with emcee's defaults (`gamma0 = 2.38/sqrt(2 d)`,
    /// `sigma = 1e-5`) and weight 1.
    pub fn differential_evolution() -> Self {
        Self::DifferentialEvolution {
            gamma0: None,
            sigma: DEFAULT_DE_SIGMA,
            weight: 1.0,
        }
    }

    /// An independence move with the default proposal (Student-t with
    /// [`DEFAULT_INDEPENDENCE_DOF`] degrees of freedom, scale factor
    /// [`DEFAULT_INDEPENDENCE_SCALE`]) and weight 1.
    pub fn independence() -> Self {
        Self::Independence {
            dof: DEFAULT_INDEPENDENCE_DOF,
            scale: DEFAULT_INDEPENDENCE_SCALE,
            weight: 1.0,
        }
    }

    /// The same move with another mixture weight.
    pub fn with_weight(mut self, w: f64) -> Self {
        match &mut self {
            Self::Stretch { weight, .. }
            | Self::DifferentialEvolution { weight, .. }
            | Self::Independence { weight, .. } => *weight = w,
        }
        self
    }

    /// The mixture weight.
    pub fn weight(&self) -> f64 {
        match self {
            Self::Stretch { weight, .. }
            | Self::DifferentialEvolution { weight, .. }
            | Self::Independence { weight, .. } => *weight,
        }
    }

    /// Whether the move is usable during warmup (every move but the independence move,
    /// whose proposal is fitted to the warmup).
    pub fn used_in_warmup(&self) -> bool {
        !matches!(self, Self::Independence { .. })
    }

    /// A short human-readable description, e.g. `stretch(a=2, weight=1)`.
    pub fn describe(&self) -> String {
        match self {
            Self::Stretch { a, weight } => format!("stretch(a={a}, weight={weight})"),
            Self::DifferentialEvolution {
                gamma0,
                sigma,
                weight,
            } => match gamma0 {
                Some(g) => format!("de(gamma0={g}, sigma={sigma}, weight={weight})"),
                None => format!("de(gamma0=2.38/sqrt(2d), sigma={sigma}, weight={weight})"),
            },
            Self::Independence { dof, scale, weight } => {
                format!("independence(dof={dof}, scale={scale}, weight={weight})")
            }
        }
    }
}

/// Largest memory the stored draws of a run may take, bytes (4 GB).
pub const MAX_DRAW_BYTES: u64 = 4_000_000_000;
/// Bytes per stored value of a draw (one f64).
pub const BYTES_PER_DRAW_VALUE: usize = 8;

/// An invalid [`RunConfig`]; each variant carries the offending value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The density has no parameters.
    #[error("the log density has dimension 0")]
    ZeroDimension,
    /// `chains` is zero.
    #[error("chains must be at least 1 (got 0)")]
    ZeroChains,
    /// `walkers` is odd (the two-half-ensemble scheme needs two equal halves).
    #[error("walkers must be even (got {walkers})")]
    OddWalkers {
        /// The requested number of walkers.
        walkers: usize,
    },
    /// Fewer than `max(2 dim, 4)` walkers (emcee refuses fewer than `2 dim`).
    #[error("walkers = {walkers} is too few for dimension {dim}: need at least {minimum}")]
    TooFewWalkers {
        /// The requested number of walkers.
        walkers: usize,
        /// Problem dimension.
        dim: usize,
        /// Minimum accepted.
        minimum: usize,
    },
    /// The stored draws would take more memory than [`MAX_DRAW_BYTES`].
    #[error(
        "chains = {chains}, walkers = {walkers}, steps = {steps} with thin = {thin} store \
         {draws:e} draws of {dim} parameters, about {bytes_text} ({BYTES_PER_DRAW_VALUE} bytes \
         per value, the log density included); at most {limit_text}: use fewer steps, a \
         larger thin or fewer walkers"
    )]
    TooLarge {
        /// Ensembles.
        chains: usize,
        /// Walkers per ensemble.
        walkers: usize,
        /// Sampling iterations.
        steps: u64,
        /// Thinning.
        thin: u64,
        /// Problem dimension.
        dim: usize,
        /// Stored draws (chains x walkers x steps / thin).
        draws: f64,
        /// The estimate, formatted.
        bytes_text: String,
        /// The limit, formatted.
        limit_text: String,
    },
    /// `thin` is zero.
    #[error("thin must be at least 1 (got 0)")]
    ZeroThin,
    /// `steps / thin` is zero, so nothing would be stored.
    #[error("steps = {steps} with thin = {thin} stores no draws")]
    NoStoredDraws {
        /// Sampling iterations.
        steps: u64,
        /// Thinning.
        thin: u64,
    },
    /// No move given.
    #[error("at least one move is required")]
    NoMoves,
    /// A stop rule's setting is out of range.
    #[error("stop.{key} = {value}: {reason}")]
    InvalidStopRule {
        /// The setting.
        key: &'static str,
        /// Its value.
        value: f64,
        /// The range it must lie in.
        reason: &'static str,
    },
    /// A move weight is not finite and positive.
    #[error("move {index} has weight {weight}; weights must be finite and > 0")]
    InvalidMoveWeight {
        /// Index in `moves`.
        index: usize,
        /// The weight.
        weight: f64,
    },
    /// Stretch scale `a` not finite or not > 1.
    #[error("move {index}: stretch scale a = {a} must be finite and > 1")]
    InvalidStretchScale {
        /// Index in `moves`.
        index: usize,
        /// The scale.
        a: f64,
    },
    /// DE `gamma0` not finite or not > 0.
    #[error("move {index}: differential-evolution gamma0 = {gamma0} must be finite and > 0")]
    InvalidDeGamma {
        /// Index in `moves`.
        index: usize,
        /// The scale.
        gamma0: f64,
    },
    /// DE `sigma` not finite or negative.
    #[error("move {index}: differential-evolution sigma = {sigma} must be finite and >= 0")]
    InvalidDeSigma {
        /// Index in `moves`.
        index: usize,
        /// The jitter.
        sigma: f64,
    },
    /// Independence-move `dof` not finite or below 1.
    #[error("move {index}: independence dof = {dof} must be finite and >= 1")]
    InvalidIndependenceDof {
        /// Index in `moves`.
        index: usize,
        /// The degrees of freedom.
        dof: f64,
    },
    /// Independence-move `scale` not finite or not > 0.
    #[error("move {index}: independence scale = {scale} must be finite and > 0")]
    InvalidIndependenceScale {
        /// Index in `moves`.
        index: usize,
        /// The scale.
        scale: f64,
    },
    /// A mixture of independence moves only: warmup, which fits their proposal, has no
    /// move to run.
    #[error(
        "the moves are all independence moves, which warmup does not use (it fits their \
         proposal): add a stretch or differential_evolution move"
    )]
    IndependenceOnly,
    /// The second half of warmup holds too few walker positions to fit the independence
    /// move's proposal.
    #[error(
        "an independence move fits its proposal to the second half of warmup: {warmup} warmup \
         iterations x {walkers} walkers give {points} positions, fewer than the {needed} \
         ({per_dim} per dimension, dimension {dim}) it needs; raise warmup or walkers"
    )]
    IndependenceWarmupTooShort {
        /// Warmup iterations.
        warmup: u64,
        /// Walkers per ensemble.
        walkers: usize,
        /// Positions in the second half of warmup.
        points: u64,
        /// Positions needed.
        needed: u64,
        /// Positions needed per dimension.
        per_dim: u64,
        /// Dimension.
        dim: usize,
    },
    /// `max_init_attempts` is zero.
    #[error("max_init_attempts must be at least 1 (got 0)")]
    ZeroInitAttempts,
    /// The configuration does not survive a JSON round trip bit for bit (a float written with
    /// more digits than the JSON reader restores exactly); checkpoints could then not resume
    /// exactly.
    #[error("the configuration does not round-trip exactly through JSON: {detail}")]
    NotExactlySerializable {
        /// What differed.
        detail: String,
    },
}

impl RunConfig {
    /// Walkers per ensemble for a `dim`-dimensional problem: the configured value or
    /// [`default_walkers`].
    pub fn effective_walkers(&self, dim: usize) -> usize {
        self.walkers.unwrap_or_else(|| default_walkers(dim))
    }

    /// Number of stored steps per ensemble: `steps / thin`.
    pub fn stored_steps(&self) -> u64 {
        self.steps.checked_div(self.thin).unwrap_or(0)
    }

    /// Total iterations: `warmup + steps`.
    pub fn total_iterations(&self) -> u64 {
        self.warmup + self.steps
    }

    /// Whether the mixture has an independence move ([`Move::Independence`]).
    pub fn has_independence_move(&self) -> bool {
        self.moves.iter().any(|m| !m.used_in_warmup())
    }

    /// The warmup iterations after which the ensemble's positions enter the independence
    /// move's fit: the second half of warmup (0-based iteration indices).
    pub fn independence_fit_iterations(&self) -> std::ops::Range<u64> {
        self.warmup / 2..self.warmup
    }

    /// Checks the configuration for a `dim`-dimensional density.
    pub fn validate(&self, dim: usize) -> Result<(), ConfigError> {
        if dim == 0 {
            return Err(ConfigError::ZeroDimension);
        }
        if self.chains == 0 {
            return Err(ConfigError::ZeroChains);
        }
        let walkers = self.effective_walkers(dim);
        if walkers % 2 != 0 {
            return Err(ConfigError::OddWalkers { walkers });
        }
        let minimum = (2 * dim).max(4);
        if walkers < minimum {
            return Err(ConfigError::TooFewWalkers {
                walkers,
                dim,
                minimum,
            });
        }
        if self.thin == 0 {
            return Err(ConfigError::ZeroThin);
        }
        if self.stored_steps() == 0 {
            return Err(ConfigError::NoStoredDraws {
                steps: self.steps,
                thin: self.thin,
            });
        }
        let draws = self.chains as f64 * walkers as f64 * self.stored_steps() as f64;
        let bytes = draws * (dim + 1) as f64 * BYTES_PER_DRAW_VALUE as f64;
        if bytes > MAX_DRAW_BYTES as f64 {
            return Err(ConfigError::TooLarge {
                chains: self.chains,
                walkers,
                steps: self.steps,
                thin: self.thin,
                dim,
                draws,
                bytes_text: beadfit_core::output::format_bytes(bytes),
                limit_text: beadfit_core::output::format_bytes(MAX_DRAW_BYTES as f64),
            });
        }
        if self.max_init_attempts == 0 {
            return Err(ConfigError::ZeroInitAttempts);
        }
        if self.moves.is_empty() {
            return Err(ConfigError::NoMoves);
        }
        if let Some(stop) = &self.stop {
            let bad = |key, value, reason| ConfigError::InvalidStopRule { key, value, reason };
            if !(stop.target_ess.is_finite() && stop.target_ess > 0.0) {
                return Err(bad("target_ess", stop.target_ess, "must be finite and > 0"));
            }
            if !(stop.rhat_max.is_finite() && stop.rhat_max > 1.0) {
                return Err(bad("rhat_max", stop.rhat_max, "must be finite and > 1"));
            }
            if !(stop.tau_multiple.is_finite() && stop.tau_multiple >= 0.0) {
                return Err(bad(
                    "tau_multiple",
                    stop.tau_multiple,
                    "must be finite and >= 0",
                ));
            }
            if stop.check_every == 0 {
                return Err(bad("check_every", 0.0, "must be at least 1"));
            }
        }
        for (index, m) in self.moves.iter().enumerate() {
            let weight = m.weight();
            if !(weight.is_finite() && weight > 0.0) {
                return Err(ConfigError::InvalidMoveWeight { index, weight });
            }
            match *m {
                Move::Stretch { a, .. } => {
                    if !(a.is_finite() && a > 1.0) {
                        return Err(ConfigError::InvalidStretchScale { index, a });
                    }
                }
                Move::DifferentialEvolution { gamma0, sigma, .. } => {
                    if let Some(g) = gamma0 {
                        if !(g.is_finite() && g > 0.0) {
                            return Err(ConfigError::InvalidDeGamma { index, gamma0: g });
                        }
                    }
                    if !(sigma.is_finite() && sigma >= 0.0) {
                        return Err(ConfigError::InvalidDeSigma { index, sigma });
                    }
                }
                Move::Independence { dof, scale, .. } => {
                    if !(dof.is_finite() && dof >= 1.0) {
                        return Err(ConfigError::InvalidIndependenceDof { index, dof });
                    }
                    if !(scale.is_finite() && scale > 0.0) {
                        return Err(ConfigError::InvalidIndependenceScale { index, scale });
                    }
                }
            }
        }
        if self.has_independence_move() {
            if !self.moves.iter().any(Move::used_in_warmup) {
                return Err(ConfigError::IndependenceOnly);
            }
            let points = self.independence_fit_iterations().count() as u64 * walkers as u64;
            let needed = MIN_INDEPENDENCE_POINTS_PER_DIM * dim as u64;
            if points < needed {
                return Err(ConfigError::IndependenceWarmupTooShort {
                    warmup: self.warmup,
                    walkers,
                    points,
                    needed,
                    per_dim: MIN_INDEPENDENCE_POINTS_PER_DIM,
                    dim,
                });
            }
        }
        self.check_json_round_trip()
    }

    /// Checks that serializing to JSON and reading back gives a bit-identical configuration
    /// (checkpoints store the configuration as JSON).
    fn check_json_round_trip(&self) -> Result<(), ConfigError> {
        let text =
            serde_json::to_string(self).map_err(|e| ConfigError::NotExactlySerializable {
                detail: e.to_string(),
            })?;
        let back: RunConfig =
            serde_json::from_str(&text).map_err(|e| ConfigError::NotExactlySerializable {
                detail: e.to_string(),
            })?;
        if back != *self {
            return Err(ConfigError::NotExactlySerializable {
                detail: format!("{text} reads back as {back:?}"),
            });
        }
        Ok(())
    }
}

/// One evaluation of a [`StopRule`] over the stored steps so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StopCheck {
    /// Stored steps per ensemble at the check.
    pub stored_steps: u64,
    /// Smallest bulk ESS over the coordinates.
    pub min_ess_bulk: f64,
    /// Largest R-hat over the coordinates.
    pub max_rhat: f64,
    /// Largest integrated autocorrelation time over the coordinates, in stored steps.
    pub max_tau: f64,
    /// Whether the rule was met (the run stopped here).
    pub met: bool,
}

impl StopCheck {
    /// Evaluates `rule` on `trail`: per ensemble, the stored positions `[step][walker][dim]`.
    /// Not-a-number statistics (too few steps, constant draws) never meet the rule.
    pub fn evaluate(rule: &StopRule, trail: &[Vec<f64>], walkers: usize, dim: usize) -> Self {
        let chains = trail.len();
        let steps = trail
            .first()
            .map_or(0, |t| t.len() / (walkers * dim).max(1));
        let (mut min_ess, mut max_rhat, mut max_tau) = (f64::INFINITY, 0.0f64, 0.0f64);
        let mut column = vec![0.0; chains * walkers * steps];
        for j in 0..dim {
            for (c, t) in trail.iter().enumerate() {
                for w in 0..walkers {
                    for s in 0..steps {
                        column[(c * walkers + w) * steps + s] = t[(s * walkers + w) * dim + j];
                    }
                }
            }
            let (e, r, tau) = match Series::new(&column, chains, walkers, steps) {
                Ok(series) => (
                    ess_bulk(&series),
                    rhat(&series),
                    integrated_time(&series, DEFAULT_WINDOW_C),
                ),
                Err(_) => (f64::NAN, f64::NAN, f64::NAN),
            };
            // NaN propagates: a NaN statistic makes the rule fail below.
            min_ess = if e.is_nan() { f64::NAN } else { min_ess.min(e) };
            max_rhat = if r.is_nan() || max_rhat.is_nan() {
                f64::NAN
            } else {
                max_rhat.max(r)
            };
            max_tau = if tau.is_nan() || max_tau.is_nan() {
                f64::NAN
            } else {
                max_tau.max(tau)
            };
        }
        let met = min_ess >= rule.target_ess
            && max_rhat <= rule.rhat_max
            && steps as f64 >= rule.tau_multiple * max_tau;
        Self {
            stored_steps: steps as u64,
            min_ess_bulk: min_ess,
            max_rhat,
            max_tau,
            met,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_walkers_should_be_even_and_at_least_16() {
        assert_eq!(default_walkers(1), 16);
        assert_eq!(default_walkers(7), 16);
        assert_eq!(default_walkers(8), 18);
        assert_eq!(default_walkers(20), 42);
        for d in 1..50 {
            assert_eq!(default_walkers(d) % 2, 0);
            assert!(default_walkers(d) >= 2 * d + 2);
        }
    }

    #[test]
    fn defaults_should_validate_and_be_documented_values() {
        let c = RunConfig::default();
        assert_eq!(c.chains, 4);
        assert_eq!(c.warmup, 1000);
        assert_eq!(c.steps, 4000);
        assert_eq!(c.thin, 1);
        assert_eq!(c.checkpoint_every, 100);
        assert_eq!(c.moves, vec![Move::stretch(2.0)]);
        c.validate(3).unwrap();
    }

    #[test]
    fn partial_json_should_override_only_named_fields() {
        let c: RunConfig = serde_json::from_str(
            r#"{"steps": 10, "moves": [{"kind": "stretch", "a": 3.0},
                {"kind": "differential_evolution", "weight": 0.5}]}"#,
        )
        .unwrap();
        assert_eq!(c.steps, 10);
        assert_eq!(c.chains, 4);
        assert_eq!(
            c.moves,
            vec![
                Move::stretch(3.0),
                Move::differential_evolution().with_weight(0.5)
            ]
        );
    }

    #[test]
    fn unknown_fields_should_be_rejected() {
        assert!(serde_json::from_str::<RunConfig>(r#"{"stepz": 10}"#).is_err());
        assert!(
            serde_json::from_str::<RunConfig>(r#"{"moves": [{"kind": "stretch", "b": 2.0}]}"#)
                .is_err()
        );
    }

    #[test]
    fn invalid_values_should_be_typed_errors_with_data() {
        let d = 3;
        let c = RunConfig {
            walkers: Some(7),
            ..Default::default()
        };
        assert_eq!(c.validate(d), Err(ConfigError::OddWalkers { walkers: 7 }));
        let c = RunConfig {
            walkers: Some(4),
            ..Default::default()
        };
        assert_eq!(
            c.validate(d),
            Err(ConfigError::TooFewWalkers {
                walkers: 4,
                dim: 3,
                minimum: 6
            })
        );
        let c = RunConfig {
            moves: vec![Move::stretch(1.0)],
            ..Default::default()
        };
        assert_eq!(
            c.validate(d),
            Err(ConfigError::InvalidStretchScale { index: 0, a: 1.0 })
        );
        let c = RunConfig {
            steps: 3,
            thin: 5,
            ..Default::default()
        };
        assert_eq!(
            c.validate(d),
            Err(ConfigError::NoStoredDraws { steps: 3, thin: 5 })
        );
    }

    #[test]
    fn an_independence_move_needs_a_local_move_and_enough_warmup() {
        let d = 3;
        let with = |moves: Vec<Move>, warmup: u64| RunConfig {
            warmup,
            moves,
            ..Default::default()
        };
        let mixture = || vec![Move::stretch(2.0), Move::independence()];
        assert_eq!(
            with(vec![Move::independence()], 100).validate(d),
            Err(ConfigError::IndependenceOnly)
        );
        // Default walkers for d = 3: 16; the fit takes iterations warmup/2..warmup and needs
        // 30 positions: warmup 3 gives 2 x 16, warmup 2 only 16.
        assert_eq!(with(mixture(), 3).validate(d), Ok(()));
        for warmup in [0, 2] {
            assert_eq!(
                with(mixture(), warmup).validate(d),
                Err(ConfigError::IndependenceWarmupTooShort {
                    warmup,
                    walkers: 16,
                    points: 16 * (warmup - warmup / 2),
                    needed: 30,
                    per_dim: 10,
                    dim: 3,
                })
            );
        }
        let bad = Move::Independence {
            dof: 0.5,
            scale: 1.0,
            weight: 1.0,
        };
        assert_eq!(
            with(vec![Move::stretch(2.0), bad], 100).validate(d),
            Err(ConfigError::InvalidIndependenceDof { index: 1, dof: 0.5 })
        );
        let bad = Move::Independence {
            dof: 4.0,
            scale: 0.0,
            weight: 1.0,
        };
        assert_eq!(
            with(vec![Move::stretch(2.0), bad], 100).validate(d),
            Err(ConfigError::InvalidIndependenceScale {
                index: 1,
                scale: 0.0
            })
        );
        // A study file names the move by its kind, with defaults.
        let c: RunConfig =
            serde_json::from_str(r#"{"moves": [{"kind": "independence", "weight": 0.5}]}"#)
                .unwrap();
        assert_eq!(c.moves, vec![Move::independence().with_weight(0.5)]);
    }
}
