//! One ensemble ("chain") of walkers and its update step — the algorithm, kept apart from the
//! loop (argmin's `Solver::next_iter`; the loop lives in [`crate::sample::driver`]).
//!
//! The update is the two-half-ensemble ("red-blue") scheme of Foreman-Mackey et al. 2013
//! (emcee, Algorithm 3) applied to the moves of Goodman & Weare 2010 (stretch) and ter Braak
//! 2006 / Nelson et al. 2014 (differential evolution). Walkers `0..K/2` form the first half
//! and `K/2..K` the second; the first half is updated against the second, then the second
//! against the (already updated) first.
//!
//! *Reproducibility.* Within one half-update every random number (move choice, complement
//! walkers, `z`, DE jitter and the acceptance uniform) is drawn sequentially, walker by walker,
//! from the ensemble's own `ChaCha8Rng` stream *before* the densities are evaluated in
//! parallel with rayon; acceptance is then decided sequentially. The draws are therefore
//! bit-identical for any number of threads.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use super::config::{ConfigError, Move};
use super::counts::{ChainStats, FailureRecord, Phase};
use super::density::{Evaluation, LogDensity, LogDensityError};
use super::error::SampleError;
use super::independence::{FitError, FittedProposal, WarmupMoments};
use super::moves::{choose_move, propose};
use super::SampleRng;

/// How the walkers start (in the unconstrained space).
pub enum Initialization<'a> {
    /// `center + scale ⊙ N(0, I)` for every walker (a small Gaussian ball); draws with
    /// `-inf` density or a recoverable failure are re-drawn up to `max_init_attempts` times.
    Ball {
        /// Centre of the ball (e.g. a MAP estimate).
        center: Vec<f64>,
        /// Standard deviation per parameter (finite, > 0).
        scale: Vec<f64>,
    },
    /// Fixed positions, `chains * walkers` of them, chain-major (`index = chain * walkers +
    /// walker`). A position with `-inf` density is refused with
    /// [`SampleError::InitialPositionRejected`] (it cannot be re-drawn).
    Positions(Vec<Vec<f64>>),
    /// A caller's draw (e.g. from the prior, mapped to the unconstrained space), re-drawn
    /// like the ball. It receives the ensemble's RNG, so initialization is reproducible.
    Draw(&'a dyn Fn(&mut SampleRng) -> Vec<f64>),
}

impl Initialization<'_> {
    /// Checks lengths and scales for `chains` ensembles of `walkers` walkers in `dim`
    /// dimensions; with `exact`, [`Initialization::Positions`] must hold exactly
    /// `chains * walkers` positions (otherwise at least that many).
    pub fn check(
        &self,
        dim: usize,
        chains: usize,
        walkers: usize,
        exact: bool,
    ) -> Result<(), SampleError> {
        match self {
            Initialization::Ball { center, scale } => {
                for (what, v) in [("center", center), ("scale", scale)] {
                    if v.len() != dim {
                        return Err(SampleError::InitDimension {
                            what,
                            expected: dim,
                            found: v.len(),
                        });
                    }
                }
                if let Some((index, &scale)) = scale
                    .iter()
                    .enumerate()
                    .find(|(_, s)| !(s.is_finite() && **s > 0.0))
                {
                    return Err(SampleError::InvalidInitScale { index, scale });
                }
                if let Some(found) = center.iter().find(|c| !c.is_finite()) {
                    return Err(SampleError::InitialPositionRejected {
                        chain: 0,
                        walker: 0,
                        reason: format!("ball center has non-finite value {found}"),
                    });
                }
            }
            Initialization::Positions(all) => {
                let expected = chains * walkers;
                if all.len() < expected || (exact && all.len() != expected) {
                    return Err(SampleError::InitPositionsCount {
                        expected,
                        found: all.len(),
                    });
                }
                if let Some(p) = all.iter().find(|p| p.len() != dim) {
                    return Err(SampleError::InitDimension {
                        what: "position",
                        expected: dim,
                        found: p.len(),
                    });
                }
            }
            Initialization::Draw(_) => {}
        }
        Ok(())
    }
}

/// One ensemble of walkers: positions, cached log densities and blobs, its RNG and its
/// statistics. Built by the driver ([`crate::sample::Sampler`]); advanced with
/// [`EnsembleState::step`].
#[derive(Debug, Clone)]
pub struct EnsembleState {
    pub(crate) chain: usize,
    pub(crate) seed: u64,
    pub(crate) dim: usize,
    pub(crate) walkers: usize,
    /// Walker positions, walker-major (`walker * dim + parameter`).
    pub(crate) positions: Vec<f64>,
    pub(crate) log_densities: Vec<f64>,
    pub(crate) blobs: Vec<Vec<f64>>,
    /// Whether each walker's proposal was accepted at the last iteration.
    pub(crate) accepted: Vec<bool>,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) iteration: u64,
    pub(crate) stats: ChainStats,
    pub(crate) max_failure_records: usize,
    /// Moments of the positions the independence move fits its proposal to (second half of
    /// warmup); `None` while none were added.
    pub(crate) moments: Option<WarmupMoments>,
    /// The independence move's proposal, fitted from `moments` at the end of warmup (not
    /// stored: a checkpoint stores `moments`, from which the same fit follows).
    pub(crate) fitted: Option<FittedProposal>,
}

/// The RNG of ensemble `chain`: `ChaCha8Rng::seed_from_u64(seed)` on stream `chain`.
pub fn chain_rng(seed: u64, chain: usize) -> SampleRng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(chain as u64);
    rng
}

enum Checked {
    Finite(Evaluation),
    Rejected(String),
    Failed(String),
}

/// Classifies one evaluation: finite, `-inf` or recoverable failure; fatal failures, NaN,
/// `+inf` and wrong blob lengths are errors.
fn check_evaluation(
    result: Result<Evaluation, LogDensityError>,
    blob_len: usize,
    chain: usize,
    iteration: Option<u64>,
    walker: usize,
    point: &[f64],
) -> Result<Checked, SampleError> {
    match result {
        Ok(ev) => {
            let lp = ev.log_density;
            if lp.is_nan() || lp == f64::INFINITY {
                return Err(SampleError::NonFiniteLogDensity {
                    chain,
                    iteration,
                    walker,
                    value: lp,
                    point: point.to_vec(),
                });
            }
            if lp == f64::NEG_INFINITY {
                return Ok(Checked::Rejected("log density is -inf".into()));
            }
            if ev.blob.len() != blob_len {
                return Err(SampleError::BlobLength {
                    chain,
                    walker,
                    expected: blob_len,
                    found: ev.blob.len(),
                });
            }
            Ok(Checked::Finite(ev))
        }
        Err(LogDensityError::Recoverable { reason }) => Ok(Checked::Failed(reason)),
        Err(source) => Err(SampleError::FatalLogDensity {
            chain,
            iteration,
            walker,
            point: point.to_vec(),
            source,
        }),
    }
}

impl EnsembleState {
    /// Builds ensemble `chain` with `walkers` walkers: draws (or takes) the initial positions
    /// with the ensemble's RNG and evaluates them in parallel.
    ///
    /// Re-drawing is done in rounds: all walkers are drawn in order, evaluated in parallel,
    /// then the refused ones are re-drawn in walker order, so initialization is reproducible
    /// at any thread count.
    #[allow(clippy::too_many_arguments)]
    pub fn initialize<D: LogDensity + ?Sized>(
        density: &D,
        chain: usize,
        seed: u64,
        walkers: usize,
        init: &Initialization<'_>,
        max_init_attempts: u32,
        max_failure_records: usize,
    ) -> Result<Self, SampleError> {
        let dim = density.dim();
        let blob_len = density.blob_len();
        init.check(dim, chain + 1, walkers, false)?;
        let mut rng = chain_rng(seed, chain);

        let draw = |rng: &mut SampleRng| -> Result<Vec<f64>, SampleError> {
            match init {
                Initialization::Ball { center, scale } => Ok(center
                    .iter()
                    .zip(scale)
                    .map(|(&c, &s)| {
                        let n: f64 = rng.sample(StandardNormal);
                        c + s * n
                    })
                    .collect()),
                Initialization::Draw(f) => {
                    let x = f(rng);
                    if x.len() != dim {
                        return Err(SampleError::InitDimension {
                            what: "draw",
                            expected: dim,
                            found: x.len(),
                        });
                    }
                    Ok(x)
                }
                Initialization::Positions(_) => unreachable!("fixed positions are not drawn"),
            }
        };

        let mut points: Vec<Vec<f64>> = match init {
            Initialization::Positions(all) => all[chain * walkers..(chain + 1) * walkers].to_vec(),
            _ => (0..walkers)
                .map(|_| draw(&mut rng))
                .collect::<Result<_, _>>()?,
        };
        let redraw_allowed = !matches!(init, Initialization::Positions(_));

        let mut evaluations: Vec<Option<Evaluation>> = vec![None; walkers];
        let mut pending: Vec<usize> = (0..walkers).collect();
        let mut attempts = vec![1u32; walkers];
        while !pending.is_empty() {
            let results: Vec<_> = pending
                .par_iter()
                .map(|&k| density.log_density(&points[k]))
                .collect();
            let mut still_pending = Vec::new();
            for (&k, result) in pending.iter().zip(results) {
                match check_evaluation(result, blob_len, chain, None, k, &points[k])? {
                    Checked::Finite(ev) => evaluations[k] = Some(ev),
                    Checked::Rejected(reason) | Checked::Failed(reason) => {
                        if !redraw_allowed {
                            return Err(SampleError::InitialPositionRejected {
                                chain,
                                walker: k,
                                reason,
                            });
                        }
                        if attempts[k] >= max_init_attempts {
                            return Err(SampleError::InitializationFailed {
                                chain,
                                walker: k,
                                attempts: attempts[k],
                                last_reason: reason,
                            });
                        }
                        attempts[k] += 1;
                        still_pending.push(k);
                    }
                }
            }
            for &k in &still_pending {
                points[k] = draw(&mut rng)?;
            }
            pending = still_pending;
        }

        // The affine moves keep a coordinate that is constant across all walkers constant.
        for p in 0..dim {
            let first = points[0][p];
            if points.iter().all(|x| x[p] == first) {
                return Err(SampleError::DegenerateEnsemble {
                    chain,
                    parameter: p,
                    value: first,
                });
            }
        }

        let mut log_densities = Vec::with_capacity(walkers);
        let mut blobs = Vec::with_capacity(walkers);
        for ev in evaluations.into_iter().flatten() {
            log_densities.push(ev.log_density);
            blobs.push(ev.blob);
        }
        Ok(Self {
            chain,
            seed,
            dim,
            walkers,
            positions: points.concat(),
            log_densities,
            blobs,
            accepted: vec![false; walkers],
            rng,
            iteration: 0,
            stats: ChainStats::new(walkers),
            max_failure_records,
            moments: None,
            fitted: None,
        })
    }

    /// Advances the ensemble by one iteration: one move is chosen from the mixture, then the
    /// first and the second half-ensemble are updated in turn (Foreman-Mackey et al. 2013,
    /// Algorithm 3). Rejections are counted under `phase`. With `fit`, the walkers'
    /// positions after the iteration are added to the moments the independence move
    /// fits its proposal to ([`crate::sample::independence`]).
    pub fn step<D: LogDensity + ?Sized>(
        &mut self,
        density: &D,
        moves: &[Move],
        phase: Phase,
        fit: bool,
    ) -> Result<(), SampleError> {
        let dim = self.dim;
        let half = self.walkers / 2;
        let blob_len = density.blob_len();
        let iteration = self.iteration;
        let mv = choose_move(moves, &mut self.rng, phase == Phase::Warmup).clone();
        // The independence move's proposal and chi-square, once per iteration (the move is
        // chosen only in sampling, after `fit_independence`).
        let independence = match mv {
            Move::Independence { dof, scale, .. } => {
                let q = self
                    .fitted
                    .as_ref()
                    .ok_or(SampleError::IndependenceProposal {
                        chain: self.chain,
                        source: FitError::NotFitted,
                    })?;
                let index = moves.iter().position(|m| *m == mv).unwrap_or(0);
                let chi = rand_distr::ChiSquared::new(dof)
                    .map_err(|_| ConfigError::InvalidIndependenceDof { index, dof })?;
                Some((q, dof, scale, chi))
            }
            _ => None,
        };
        let mut proposals = vec![0.0; half * dim];
        let mut log_factor = vec![0.0; half];
        let mut log_u = vec![0.0; half];
        for h in 0..2 {
            let (active, other) = if h == 0 {
                (0..half, half..self.walkers)
            } else {
                (half..self.walkers, 0..half)
            };
            // 1. All random numbers of this half, sequentially.
            {
                let complement = &self.positions[other.start * dim..other.end * dim];
                for (i, k) in active.clone().enumerate() {
                    let x = &self.positions[k * dim..(k + 1) * dim];
                    let out = &mut proposals[i * dim..(i + 1) * dim];
                    log_factor[i] = match &independence {
                        Some((q, dof, scale, chi)) => {
                            q.propose(&mut self.rng, x, *dof, *scale, chi, out)
                        }
                        None => propose(&mv, &mut self.rng, x, complement, out),
                    };
                    log_u[i] = self.rng.random::<f64>().ln();
                }
            }
            // 2. The expensive densities, in parallel (order of results is preserved).
            let results: Vec<_> = proposals
                .par_chunks(dim)
                .map(|y| density.log_density(y))
                .collect();
            // 3. Acceptance, sequentially.
            for ((i, k), result) in active.enumerate().zip(results) {
                let y = &proposals[i * dim..(i + 1) * dim];
                let checked =
                    check_evaluation(result, blob_len, self.chain, Some(iteration), k, y)?;
                let stats = match phase {
                    Phase::Warmup => &mut self.stats.warmup,
                    Phase::Sampling => &mut self.stats.sampling,
                };
                let accepted = match checked {
                    Checked::Finite(ev) => {
                        let log_alpha = log_factor[i] + ev.log_density - self.log_densities[k];
                        if log_u[i] < log_alpha {
                            self.positions[k * dim..(k + 1) * dim].copy_from_slice(y);
                            self.log_densities[k] = ev.log_density;
                            self.blobs[k] = ev.blob;
                            true
                        } else {
                            false
                        }
                    }
                    Checked::Rejected(_) => {
                        stats.rejected_outside_support += 1;
                        false
                    }
                    Checked::Failed(reason) => {
                        stats.rejected_failures += 1;
                        if self.stats.failures.len() < self.max_failure_records {
                            self.stats.failures.push(FailureRecord {
                                iteration,
                                walker: k,
                                point: y.to_vec(),
                                reason,
                            });
                        } else {
                            self.stats.failures_not_recorded += 1;
                        }
                        false
                    }
                };
                let stats = match phase {
                    Phase::Warmup => &mut self.stats.warmup,
                    Phase::Sampling => &mut self.stats.sampling,
                };
                stats.accepted[k] += u64::from(accepted);
                self.accepted[k] = accepted;
            }
        }
        match phase {
            Phase::Warmup => self.stats.warmup.iterations += 1,
            Phase::Sampling => self.stats.sampling.iterations += 1,
        }
        if fit {
            self.moments
                .get_or_insert_with(|| WarmupMoments::new(dim))
                .add(&self.positions);
        }
        self.iteration += 1;
        Ok(())
    }

    /// Fits the independence move's proposal to the moments gathered in warmup; called by
    /// the driver after the last warmup iteration, so that a failed fit stops the run
    /// before sampling.
    pub(crate) fn fit_independence(&mut self) -> Result<(), SampleError> {
        let fitted = FittedProposal::fit(
            self.moments
                .as_ref()
                .unwrap_or(&WarmupMoments::new(self.dim)),
        )
        .map_err(|source| SampleError::IndependenceProposal {
            chain: self.chain,
            source,
        })?;
        self.fitted = Some(fitted);
        Ok(())
    }

    /// The independence move's fitted proposal, from the end of warmup on.
    pub fn independence_proposal(&self) -> Option<&FittedProposal> {
        self.fitted.as_ref()
    }

    /// Ensemble index (also its RNG stream).
    pub fn chain(&self) -> usize {
        self.chain
    }

    /// Number of walkers.
    pub fn walkers(&self) -> usize {
        self.walkers
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Iterations made so far (warmup included).
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// Position of walker `k` (unconstrained space).
    pub fn position(&self, k: usize) -> &[f64] {
        &self.positions[k * self.dim..(k + 1) * self.dim]
    }

    /// Cached log densities of the walkers.
    pub fn log_densities(&self) -> &[f64] {
        &self.log_densities
    }

    /// Blob of walker `k`'s current position.
    pub fn blob(&self, k: usize) -> &[f64] {
        &self.blobs[k]
    }

    /// Whether walker `k`'s proposal was accepted at the last iteration.
    pub fn accepted(&self, k: usize) -> bool {
        self.accepted[k]
    }

    /// Run statistics.
    pub fn stats(&self) -> &ChainStats {
        &self.stats
    }
}
