//! What an ensemble counts as it runs: proposals accepted and rejected per phase, and the
//! recoverable failures (nuts-rs's habit: a failed evaluation is a rejected proposal,
//! counted and reported, not an abort). Kept apart from the update step ([`super::ensemble`])
//! so that storage, checkpoints and diagnostics can read the counts without the algorithm.

use serde::{Deserialize, Serialize};

/// Which part of the run an iteration belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Burn-in: not stored, statistics kept separately.
    Warmup,
    /// Sampling: stored every `thin`-th iteration.
    Sampling,
}

/// Acceptance and rejection counts of one phase of one ensemble.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseStats {
    /// Iterations made in this phase (each gives every walker one proposal).
    pub iterations: u64,
    /// Accepted proposals per walker.
    pub accepted: Vec<u64>,
    /// Proposals rejected because the log density was `-inf`.
    pub rejected_outside_support: u64,
    /// Proposals rejected because of a recoverable failure.
    pub rejected_failures: u64,
}

impl PhaseStats {
    pub(crate) fn new(walkers: usize) -> Self {
        Self {
            accepted: vec![0; walkers],
            ..Default::default()
        }
    }

    /// Acceptance fraction of every walker (Foreman-Mackey et al. 2013, Sec. 4: should be
    /// roughly 0.2–0.5). `NaN` before the first iteration.
    pub fn acceptance_fractions(&self) -> Vec<f64> {
        self.accepted
            .iter()
            .map(|&a| a as f64 / self.iterations as f64)
            .collect()
    }

    /// Acceptance fraction over all walkers.
    pub fn mean_acceptance(&self) -> f64 {
        let total: u64 = self.accepted.iter().sum();
        total as f64 / (self.iterations as f64 * self.accepted.len() as f64)
    }

    /// Number of proposals made (`iterations * walkers`).
    pub fn proposals(&self) -> u64 {
        self.iterations * self.accepted.len() as u64
    }
}

/// Where and why a proposal failed recoverably.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureRecord {
    /// Iteration (0-based, warmup included).
    pub iteration: u64,
    /// Walker whose proposal failed.
    pub walker: usize,
    /// The proposed unconstrained point.
    pub point: Vec<f64>,
    /// The failure's reason.
    pub reason: String,
}

/// Run statistics of one ensemble.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChainStats {
    /// Warmup counts.
    pub warmup: PhaseStats,
    /// Sampling counts (what acceptance diagnostics use).
    pub sampling: PhaseStats,
    /// The first `max_failure_records` recoverable failures, in order.
    pub failures: Vec<FailureRecord>,
    /// Recoverable failures counted but not recorded because the list was full.
    pub failures_not_recorded: u64,
}

impl ChainStats {
    pub(crate) fn new(walkers: usize) -> Self {
        Self {
            warmup: PhaseStats::new(walkers),
            sampling: PhaseStats::new(walkers),
            failures: Vec::new(),
            failures_not_recorded: 0,
        }
    }

    /// Counts of the given phase.
    pub fn phase(&self, phase: Phase) -> &PhaseStats {
        match phase {
            Phase::Warmup => &self.warmup,
            Phase::Sampling => &self.sampling,
        }
    }

    /// All recoverable failures of the run (warmup and sampling).
    pub fn total_failures(&self) -> u64 {
        self.warmup.rejected_failures + self.sampling.rejected_failures
    }

    /// All `-inf` rejections of the run.
    pub fn total_outside_support(&self) -> u64 {
        self.warmup.rejected_outside_support + self.sampling.rejected_outside_support
    }
}
