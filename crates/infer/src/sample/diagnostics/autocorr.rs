//! Integrated autocorrelation time with emcee's windowed estimator (Foreman-Mackey et al.
//! 2013, Sec. 3; Goodman & Weare 2010, Sec. 3; Sokal 1997, "Monte Carlo methods in
//! statistical mechanics", p. 16, automatic window with `c = 5`).
//!
//! For an ensemble the normalized autocorrelation function is estimated for every walker
//! (by FFT, zero-padded to a power of two at least twice the length) and *averaged over the
//! walkers* of all ensembles; `tau(M) = 1 + 2 sum_{t=1}^{M} rho(t)` is evaluated at the
//! smallest window `M >= c tau(M)`. This is `emcee.autocorr.integrated_time` (emcee >= 3),
//! which DFM recommends over estimating from the ensemble-mean chain
//! ([`integrated_time_mean_chain`], Goodman & Weare's original suggestion, kept for
//! comparison).

use super::fft::{autocovariance_about, weighted_autocovariance_sum};
use super::Series;

/// Sokal's window constant used by emcee.
pub const DEFAULT_WINDOW_C: f64 = 5.0;

/// Normalized autocorrelation function `rho(t) = c_t / c_0` of one series (emcee
/// `function_1d`). All `NaN` for a constant series.
pub fn autocorrelation(x: &[f64]) -> Vec<f64> {
    let mu = x.iter().sum::<f64>() / x.len() as f64;
    let mut ac = autocovariance_about(x, mu);
    let c0 = ac.first().copied().unwrap_or(f64::NAN);
    for a in &mut ac {
        *a /= c0;
    }
    ac
}

/// Index of the automatic window: the first `M` with `M >= c * taus[M]`, or the last index
/// (emcee `auto_window`).
pub fn auto_window(taus: &[f64], c: f64) -> usize {
    taus.iter()
        .enumerate()
        .position(|(m, &tau)| (m as f64) >= c * tau)
        .unwrap_or(taus.len().saturating_sub(1))
}

fn tau_from_acf(acf: &[f64], c: f64) -> f64 {
    if acf.is_empty() || acf.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    let mut taus = Vec::with_capacity(acf.len());
    let mut cumulative = 0.0;
    for &r in acf {
        cumulative += r;
        taus.push(2.0 * cumulative - 1.0);
    }
    taus[auto_window(&taus, c)]
}

/// Integrated autocorrelation time of one series, in steps.
pub fn integrated_time_1d(x: &[f64], c: f64) -> f64 {
    tau_from_acf(&autocorrelation(x), c)
}

/// Integrated autocorrelation time of an ensemble run (in stored steps), averaging the
/// walkers' normalized autocorrelation functions over all walkers of all ensembles, as
/// `emcee.autocorr.integrated_time(x, c)` does for one ensemble. Walkers whose draws are
/// constant (a stuck walker) have no autocorrelation function and are left out; `NaN` if all
/// are constant or there are no steps.
pub fn integrated_time(series: &Series<'_>, c: f64) -> f64 {
    let n = series.steps();
    if n == 0 {
        return f64::NAN;
    }
    // Each walker's autocovariance is normalized by its own variance c_0 (emcee divides each
    // autocorrelation function by acf[0]), then averaged: weights 1 / (c_0 * used).
    let mut spec: Vec<(&[f64], f64, f64)> = Vec::new();
    for m in 0..series.chains() {
        for k in 0..series.walkers() {
            let x = series.walker(m, k);
            let mu = x.iter().sum::<f64>() / n as f64;
            let c0 = x.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / n as f64;
            if c0 > 0.0 && c0.is_finite() {
                spec.push((x, mu, 1.0 / c0));
            }
        }
    }
    if spec.is_empty() {
        return f64::NAN;
    }
    let used = spec.len() as f64;
    for s in &mut spec {
        s.2 /= used;
    }
    tau_from_acf(&weighted_autocovariance_sum(&spec, n), c)
}

/// Integrated autocorrelation time of the walker-averaged ("ensemble mean") chain, one per
/// ensemble, averaged over ensembles (Goodman & Weare 2010, Sec. 3; emcee tutorial
/// `autocorr_gw2010`). Noisier than [`integrated_time`]; provided for comparison.
pub fn integrated_time_mean_chain(series: &Series<'_>, c: f64) -> f64 {
    let n = series.steps();
    let mut taus = Vec::new();
    for m in 0..series.chains() {
        let mut avg = vec![0.0; n];
        for k in 0..series.walkers() {
            for (a, v) in avg.iter_mut().zip(series.walker(m, k)) {
                *a += v / series.walkers() as f64;
            }
        }
        taus.push(integrated_time_1d(&avg, c));
    }
    taus.iter().sum::<f64>() / taus.len() as f64
}
