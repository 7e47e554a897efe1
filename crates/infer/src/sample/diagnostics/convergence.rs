//! Rank-normalized split R-hat, bulk and tail ESS (Vehtari, Gelman, Simpson, Carpenter &
//! Bürkner 2021, "Rank-normalization, folding, and localization: An improved R-hat for
//! assessing convergence of MCMC", Bayesian Analysis 16(2)), generalized to ensembles.
//!
//! # Ensembles as chains
//! The *independent ensembles* are the chains of R-hat and ESS. Walkers of one ensemble are
//! not independent of each other (every proposal is built from other walkers), so treating
//! each walker as a chain, as ArviZ's `from_emcee` does, compares chains that share
//! information: an ensemble whose walkers all sit in one mode looks "mixed". Between-chain
//! variance is therefore taken between ensembles (after splitting each in two halves in time),
//! and within-chain quantities pool all walkers of an ensemble:
//!
//! * chain `m` holds `N = walkers * n` draws (`n` steps per split half); its mean and sample
//!   variance are over all `N` (Vehtari et al. 2021, Eqs. 1–4 with `N` draws per chain);
//! * its lag-`t` autocovariance is the walker average
//!   `c_{m,t} = (1/K) sum_k (1/n) sum_i (x_{k,i} - xbar_m)(x_{k,i+t} - xbar_m)`,
//!   centred on the chain mean (emcee likewise averages autocorrelations over walkers,
//!   Foreman-Mackey et al. 2013 Sec. 3); Geyer's initial monotone sequence is applied to
//!   `rho_t = 1 - (W - mean_m c_{m,t}) / var_plus` (Eq. 10) and `ESS = M N / tau`.
//!
//! With one walker per chain these are exactly the formulas of posterior/ArviZ (checked
//! against arviz-stats in the tests). [`crate::sample::diagnostics::rhat_walkers`] gives the
//! walker-as-chain variant as a secondary check for stuck walkers.

use statrs::distribution::{ContinuousCDF, Normal};

use super::fft::weighted_autocovariance_sum;
use super::stats::quantile;
use super::Series;

/// Owned `[chain][walker][step]` block of draws (after splitting / transforming).
#[derive(Debug, Clone)]
pub(crate) struct Block {
    pub(crate) data: Vec<f64>,
    pub(crate) chains: usize,
    pub(crate) walkers: usize,
    pub(crate) steps: usize,
}

impl Block {
    fn from_series(s: &Series<'_>) -> Self {
        Self {
            data: s.values().to_vec(),
            chains: s.chains(),
            walkers: s.walkers(),
            steps: s.steps(),
        }
    }

    fn chain(&self, m: usize) -> &[f64] {
        let len = self.walkers * self.steps;
        &self.data[m * len..(m + 1) * len]
    }

    fn map(&self, f: impl Fn(f64) -> f64) -> Self {
        Self {
            data: self.data.iter().map(|&v| f(v)).collect(),
            ..*self
        }
    }

    /// Splits every chain into its first and last `floor(n/2)` steps (the middle step of an
    /// odd-length chain is dropped, as in posterior and ArviZ); first halves come first.
    fn split(&self) -> Self {
        let half = self.steps / 2;
        let mut data = Vec::with_capacity(2 * self.chains * self.walkers * half);
        for second in [false, true] {
            for m in 0..self.chains {
                for k in 0..self.walkers {
                    let start = (m * self.walkers + k) * self.steps;
                    let offset = if second { self.steps - half } else { 0 };
                    data.extend_from_slice(&self.data[start + offset..start + offset + half]);
                }
            }
        }
        Self {
            data,
            chains: 2 * self.chains,
            walkers: self.walkers,
            steps: half,
        }
    }
}

/// Average ranks (1-based, ties get their mean rank).
fn average_ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut ranks = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let r = (i + j) as f64 / 2.0 + 1.0;
        for &id in &idx[i..=j] {
            ranks[id] = r;
        }
        i = j + 1;
    }
    ranks
}

/// Rank normalization (Vehtari et al. 2021, Eq. 14): pooled average ranks `r` mapped to
/// `Phi^-1((r - 3/8) / (S + 1/4))` (Blom 1958).
pub(crate) fn z_scale(values: &[f64]) -> Vec<f64> {
    let s = values.len() as f64;
    let normal = Normal::standard();
    average_ranks(values)
        .into_iter()
        .map(|r| normal.inverse_cdf((r - 0.375) / (s + 0.25)))
        .collect()
}

fn all_finite(x: &[f64]) -> bool {
    x.iter().all(|v| v.is_finite())
}

fn is_constant(x: &[f64]) -> bool {
    let (lo, hi) = x
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    hi - lo < 1e-15
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn var_ddof1(x: &[f64]) -> f64 {
    let m = mean(x);
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() as f64 - 1.0)
}

/// Basic (non-split, non-normalized) potential scale reduction factor of a block
/// (Vehtari et al. 2021, Eqs. 1–4).
fn rhat_basic(b: &Block) -> f64 {
    let n = (b.walkers * b.steps) as f64;
    if b.chains < 2 || n < 2.0 {
        return f64::NAN;
    }
    let means: Vec<f64> = (0..b.chains).map(|m| mean(b.chain(m))).collect();
    let vars: Vec<f64> = (0..b.chains).map(|m| var_ddof1(b.chain(m))).collect();
    let between = n * var_ddof1(&means);
    let within = mean(&vars);
    ((between / within + n - 1.0) / n).sqrt()
}

/// Basic effective sample size of a block (Vehtari et al. 2021, Eqs. 10–11, with Geyer's
/// initial monotone sequence; the loop follows ArviZ `_ess`).
fn ess_basic(b: &Block) -> f64 {
    let (chains, walkers, n) = (b.chains, b.walkers, b.steps);
    if n < 2 || !all_finite(&b.data) || is_constant(&b.data) {
        return f64::NAN;
    }
    let draws_per_chain = (walkers * n) as f64;
    let chain_means: Vec<f64> = (0..chains).map(|m| mean(b.chain(m))).collect();
    // Mean over chains and walkers of the walker autocovariances about the chain mean.
    let weight = 1.0 / (chains * walkers) as f64;
    let spec: Vec<(&[f64], f64, f64)> = (0..chains)
        .flat_map(|m| {
            let chain = b.chain(m);
            let mu = chain_means[m];
            (0..walkers).map(move |k| (&chain[k * n..(k + 1) * n], mu, weight))
        })
        .collect();
    let acov_mean = weighted_autocovariance_sum(&spec, n);
    let mean_var = acov_mean[0] * draws_per_chain / (draws_per_chain - 1.0);
    let mut var_plus = mean_var * (draws_per_chain - 1.0) / draws_per_chain;
    if chains > 1 {
        var_plus += var_ddof1(&chain_means);
    }
    let rho_at = |t: usize| 1.0 - (mean_var - acov_mean[t]) / var_plus;

    let mut rho = vec![0.0; n];
    let mut rho_even = 1.0;
    rho[0] = rho_even;
    let mut rho_odd = rho_at(1);
    rho[1] = rho_odd;
    // Geyer's initial positive sequence.
    let mut t = 1;
    while t + 3 < n && rho_even + rho_odd > 0.0 {
        rho_even = rho_at(t + 1);
        rho_odd = rho_at(t + 2);
        if rho_even + rho_odd >= 0.0 {
            rho[t + 1] = rho_even;
            rho[t + 2] = rho_odd;
        }
        t += 2;
    }
    // `t` starts at 1, so `max_t = t - 2` is -1 when the loop never ran: work in i64.
    let max_t = t as i64 - 2;
    if rho_even > 0.0 {
        rho[(max_t + 1) as usize] = rho_even;
    }
    // Geyer's initial monotone sequence.
    let mut t: i64 = 1;
    while t <= max_t - 2 {
        let tu = t as usize;
        if rho[tu + 1] + rho[tu + 2] > rho[tu - 1] + rho[tu] {
            rho[tu + 1] = (rho[tu - 1] + rho[tu]) / 2.0;
            rho[tu + 2] = rho[tu + 1];
        }
        t += 2;
    }
    let total = chains as f64 * draws_per_chain;
    let upto = (max_t + 1).max(0) as usize;
    let mut tau = -1.0 + 2.0 * rho[..upto].iter().sum::<f64>();
    if upto < n {
        tau += rho[upto];
    }
    let tau = tau.max(1.0 / total.log10());
    if rho.iter().any(|r| r.is_nan()) {
        return f64::NAN;
    }
    total / tau
}

/// Rank-normalized split R-hat: `max(bulk, tail)` where bulk uses the z-scaled split
/// chains and tail the z-scaled folded draws `|x - median|` (Vehtari et al. 2021, Sec. 4.2,
/// Eqs. 14–16). Ensembles are the chains (see the module docs). `NaN` if a draw is not
/// finite, there are fewer than 4 steps, or the draws are constant.
pub fn rhat(series: &Series<'_>) -> f64 {
    if series.steps() < 4 || !all_finite(series.values()) || is_constant(series.values()) {
        return f64::NAN;
    }
    let split = Block::from_series(series).split();
    let bulk = Block {
        data: z_scale(&split.data),
        ..split
    };
    let median = quantile(&split.data, 0.5);
    let folded = split.map(|v| (v - median).abs());
    let tail = Block {
        data: z_scale(&folded.data),
        ..folded
    };
    rhat_basic(&bulk).max(rhat_basic(&tail))
}

/// Rank-normalized split R-hat with every walker of every ensemble as a chain (ArviZ's
/// convention for emcee output). Stricter than [`rhat`] (each walker must be long compared
/// with the autocorrelation time) and sensitive to stuck walkers; reported as a secondary
/// check.
pub fn rhat_walkers(series: &Series<'_>) -> f64 {
    rhat(&series.walkers_as_chains())
}

/// Bulk effective sample size: ESS of the rank-normalized split chains (Vehtari et al.
/// 2021, Sec. 4.3).
pub fn ess_bulk(series: &Series<'_>) -> f64 {
    if series.steps() < 4 || !all_finite(series.values()) {
        return f64::NAN;
    }
    let split = Block::from_series(series).split();
    let z = Block {
        data: z_scale(&split.data),
        ..split
    };
    ess_basic(&z)
}

/// ESS of the split chains without rank normalization: the ESS that governs the Monte
/// Carlo error of the mean (posterior `ess_mean`).
pub fn ess_mean(series: &Series<'_>) -> f64 {
    if series.steps() < 4 {
        return f64::NAN;
    }
    ess_basic(&Block::from_series(series).split())
}

/// ESS of the indicator `x <= q_p` with `q_p` the pooled type-7 quantile (Vehtari et al.
/// 2021, Sec. 4.3, "quantile ESS").
pub fn ess_quantile(series: &Series<'_>, prob: f64) -> f64 {
    if series.steps() < 4 || !all_finite(series.values()) {
        return f64::NAN;
    }
    let q = quantile(series.values(), prob);
    let indicator = Block::from_series(series).map(|v| if v <= q { 1.0 } else { 0.0 });
    ess_basic(&indicator.split())
}

/// Tail effective sample size: `min(ESS(q_0.05), ESS(q_0.95))` (Vehtari et al. 2021,
/// Sec. 4.3).
pub fn ess_tail(series: &Series<'_>) -> f64 {
    ess_quantile(series, 0.05).min(ess_quantile(series, 0.95))
}

/// Monte Carlo standard error of the mean: `sd / sqrt(ess_mean)`.
pub fn mcse_mean(series: &Series<'_>) -> f64 {
    super::stats::sd(series.values()) / ess_mean(series).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_should_average_ties() {
        assert_eq!(
            average_ranks(&[3.0, 1.0, 3.0, 2.0]),
            vec![3.5, 1.0, 3.5, 2.0]
        );
    }

    #[test]
    fn split_should_drop_the_middle_of_odd_chains() {
        let b = Block {
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0],
            chains: 1,
            walkers: 2,
            steps: 5,
        };
        let s = b.split();
        assert_eq!((s.chains, s.walkers, s.steps), (2, 2, 2));
        assert_eq!(s.data, vec![1.0, 2.0, 10.0, 20.0, 4.0, 5.0, 40.0, 50.0]);
    }
}
