//! Simulated experiments of the locally linear model: the posterior of the shared
//! parameters with each recording's phase window exact.
//!
//! The information of [`super::recording_information`] is a curvature, and the phase
//! window makes the posterior of the modulus anything but Gaussian: given
//! the parameters, each recording's data put its phase to a few per cent of a frame,
//! while a change of E moves every recording's phase along the striker-speed symmetry
//! until one of them meets an edge of its window `[0, dt)`. The window is then a wall,
//! and `n` recordings leave E an intersection of `n` intervals, whose width falls like
//! `1 / n`, not `1 / sqrt(n)` (on the twelve-bead polymer chain the curvature at the
//! truth says 1.32e7 Pa, the fit 9.76e6). So the design's sds are those of simulated
//! experiments of the model linearized at the design point (Chaloner & Verdinelli 1995,
//! *Stat. Sci.* 10:273: Bayesian design criteria as expected posterior utilities; here
//! the expected posterior variance, by simulation).
//!
//! **The model.** Recording `r`'s whitened observations and its speed's prior,
//! stacked, are `z = A_x d + A_n eta + eps`, `eps ~ N(0, I)`, with `d = x - x_true`,
//! `eta = (V, phi) - (V, phi)_true` and `A` the rows of [`super::recording_jacobian`]
//! plus the prior row `(0, sqrt(P_V), 0)`; the true phase `phi_r` is uniform on the
//! frame. Given `d`, the nuisances' Gaussian integral leaves
//!
//! ```text
//! ln p(z_r | d) = -|M (eps - A_x d)|^2 / 2 + ln P(-phi_r < eta_phi < dt - phi_r),
//! eta_phi ~ N(a_r - b_r^T d, G_phiphi),   G = (A_n^T A_n)^-1,  M = I - A_n G A_n^T,
//! a_r = (G A_n^T eps)_phi,  b_r = (G A_n^T A_x)_phi^T
//! ```
//!
//! (the per-recording Laplace marginal of [`crate::recordings`], exact in this
//! model). The posterior of `d` is the Gaussian part times the windows' probabilities,
//! and the analysis prior to second order about the truth ([`LocalPrior`]). Its mean
//! and covariance are computed by importance sampling: the first proposal takes each
//! window as a normal of its variance, widened by 1.5; while the effective sample is
//! below a quarter of the draws, up to two more passes refit the proposal to the
//! previous pass's moments (widened by 1.5), and the pass with the largest effective
//! sample is kept. Without windows the posterior is Gaussian and exact.

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use crate::recordings::ln_normal_interval;

/// One recording of the linear model (module docs), precomputed.
#[derive(Debug, Clone)]
pub struct LinearRecording {
    /// `A_x^T M` (`np x (n + 1)`).
    cx: DMatrix<f64>,
    /// `A_x^T M A_x`: the recording's information without its window.
    free: DMatrix<f64>,
    /// The phase row of `G A_n^T` (length `n + 1`); None when the phase is known.
    c_phi: Option<DVector<f64>>,
    /// `b_r`.
    b: DVector<f64>,
    /// `sqrt(G_phiphi)`, s.
    s: f64,
    /// Rows of `z`.
    rows: usize,
}

impl LinearRecording {
    /// From the whitened sensitivities `j` (`n x (np + 2)`: the parameters, the speed,
    /// the phase; [`super::recording_jacobian`]), the speed's prior precision, and
    /// whether the phase has a window (false: known).
    pub fn new(j: &DMatrix<f64>, speed_precision: f64, window: bool) -> LinearRecording {
        let (n, cols) = j.shape();
        let np = cols - 2;
        let nn = if window { 2 } else { 1 };
        let mut a_x = DMatrix::zeros(n + 1, np);
        let mut a_n = DMatrix::zeros(n + 1, nn);
        a_x.view_mut((0, 0), (n, np))
            .copy_from(&j.view((0, 0), (n, np)));
        a_n.view_mut((0, 0), (n, nn))
            .copy_from(&j.view((0, np), (n, nn)));
        a_n[(n, 0)] = speed_precision.sqrt();
        let ata = a_n.transpose() * &a_n;
        let g = ata
            .clone()
            .try_inverse()
            .or_else(|| ata.pseudo_inverse(1e-12).ok())
            .unwrap_or_else(|| DMatrix::zeros(nn, nn));
        let gat = &g * a_n.transpose();
        let m = DMatrix::identity(n + 1, n + 1) - &a_n * &gat;
        let cx = a_x.transpose() * &m;
        let free = &cx * &a_x;
        let s_phi = g[(1.min(nn - 1), 1.min(nn - 1))].max(0.0).sqrt();
        // A phase the data fix exactly (or a singular block) has no window to speak of.
        let (c_phi, b, s) = if window && s_phi > 0.0 && s_phi.is_finite() {
            let c = gat.row(1).transpose();
            let b = (gat.row(1) * &a_x).transpose();
            (Some(c), b, s_phi)
        } else {
            (None, DVector::zeros(np), 0.0)
        };
        LinearRecording {
            cx,
            free,
            c_phi,
            b,
            s,
            rows: n + 1,
        }
    }

    /// The information about the parameters without the window.
    pub fn free_information(&self) -> &DMatrix<f64> {
        &self.free
    }
}

/// The posterior of one simulated experiment: the error of its mean (`mean - x_true`),
/// its covariance, and the importance sample's effective size.
#[derive(Debug, Clone)]
pub struct SimulatedPosterior {
    /// Posterior mean minus the truth.
    pub error: DVector<f64>,
    /// Posterior covariance.
    pub covariance: DMatrix<f64>,
    /// Effective sample size of the importance sample.
    pub ess: f64,
}

/// The analysis prior about the truth, to second order: `ln p(x_true + d) = const +
/// g^T d - d^T P d / 2` (its gradient `g` and precision `P` at the truth), so the prior
/// pulls the posterior mean where it is informative.
#[derive(Debug, Clone)]
pub struct LocalPrior {
    /// `P`.
    pub precision: DMatrix<f64>,
    /// `g`.
    pub gradient: DVector<f64>,
}

impl LocalPrior {
    /// A prior of precision `precision` centred on the truth (`g = 0`).
    pub fn centred(precision: DMatrix<f64>) -> LocalPrior {
        let n = precision.nrows();
        LocalPrior {
            precision,
            gradient: DVector::zeros(n),
        }
    }
}

/// Draws of the importance sample per simulated experiment.
pub const DRAWS: usize = 4000;

/// The posterior of one experiment of `recordings` (with `counts[r]` repeats of
/// recording `r`), frame `dt`, prior precision `prior`: the true phases uniform on the
/// frame and the noise normal, from the ChaCha8 stream `stream` of `seed` (module docs).
pub fn simulate_experiment(
    recordings: &[LinearRecording],
    counts: &[usize],
    dt: f64,
    prior: &LocalPrior,
    seed: u64,
    stream: u64,
) -> SimulatedPosterior {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    let mut draws = Vec::new();
    for (rec, &count) in recordings.iter().zip(counts) {
        for _ in 0..count {
            let eps = DVector::from_fn(rec.rows, |_, _| StandardNormal.sample(&mut rng));
            let u: f64 = rand::Rng::random(&mut rng);
            draws.push((rec, u * dt, eps));
        }
    }
    posterior(&draws, dt, prior, &mut rng)
}

/// The posterior of noise-free data of `recordings` at their true phases (s), by
/// importance sampling from the stream 0 of `seed`.
pub fn noise_free_posterior(
    recordings: &[(LinearRecording, f64)],
    dt: f64,
    prior: &LocalPrior,
    seed: u64,
) -> SimulatedPosterior {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let draws: Vec<_> = recordings
        .iter()
        .map(|(r, phase)| (r, *phase, DVector::zeros(r.rows)))
        .collect();
    posterior(&draws, dt, prior, &mut rng)
}

/// The posterior of recordings `(recording, true phase, noise)` (module docs).
fn posterior(
    recordings: &[(&LinearRecording, f64, DVector<f64>)],
    dt: f64,
    prior: &LocalPrior,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> SimulatedPosterior {
    let np = prior.precision.nrows();
    let mut precision = prior.precision.clone();
    let mut score = prior.gradient.clone();
    // Per window: a_r, b_r, s_r and the bounds of eta_phi.
    let mut windows: Vec<(f64, &DVector<f64>, f64, f64, f64)> = Vec::new();
    for (rec, phase, eps) in recordings {
        precision += &rec.free;
        score += &rec.cx * eps;
        if let Some(c) = &rec.c_phi {
            windows.push((c.dot(eps), &rec.b, rec.s, -phase, dt - phase));
        }
    }
    let Some(chol) = precision.clone().cholesky() else {
        return SimulatedPosterior {
            error: DVector::from_element(np, f64::NAN),
            covariance: DMatrix::from_element(np, np, f64::INFINITY),
            ess: 0.0,
        };
    };
    let centre = chol.solve(&score);
    let covariance = chol.inverse();
    if windows.is_empty() {
        // Gaussian: exact.
        return SimulatedPosterior {
            error: centre,
            covariance,
            ess: f64::INFINITY,
        };
    }
    // ln of the windows' probabilities at d.
    let ln_windows = |d: &DVector<f64>| -> f64 {
        windows
            .iter()
            .map(|&(a, b, s, lo, hi)| {
                let m = a - b.dot(d);
                ln_normal_interval((lo - m) / s, (hi - m) / s)
            })
            .sum()
    };
    let gaussian = |d: &DVector<f64>| -> f64 {
        let r = d - &centre;
        -0.5 * (r.transpose() * &precision * &r)[(0, 0)]
    };
    // The first proposal: each window as a normal of its variance dt^2/12 about its
    // centre, on top of the Gaussian part, widened by 1.5 (the windows bind more
    // tightly than normals of their variance, so the target is inside).
    let mut approx = precision.clone();
    let mut rhs = score.clone();
    for &(a, b, s, lo, hi) in &windows {
        let v = s * s + (hi - lo) * (hi - lo) / 12.0;
        approx += b * b.transpose() / v;
        rhs += b * ((a - 0.5 * (lo + hi)) / v);
    }
    let mut proposal = match approx.cholesky() {
        Some(c) => (c.solve(&rhs), c.inverse() * 2.25),
        None => (centre.clone(), covariance.clone()),
    };
    let mut result = None;
    for pass in 0..3 {
        let Some(l) = proposal.1.clone().cholesky() else {
            break;
        };
        let l = l.l();
        let inv = proposal
            .1
            .clone()
            .try_inverse()
            .unwrap_or_else(|| precision.clone());
        let mut draws = Vec::with_capacity(DRAWS);
        let mut lw = Vec::with_capacity(DRAWS);
        for _ in 0..DRAWS {
            let z = DVector::from_fn(np, |_, _| StandardNormal.sample(rng));
            let d = &proposal.0 + &l * z;
            let r = &d - &proposal.0;
            let ln_q = -0.5 * (r.transpose() * &inv * &r)[(0, 0)];
            lw.push(gaussian(&d) + ln_windows(&d) - ln_q);
            draws.push(d);
        }
        let max = lw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !max.is_finite() {
            break;
        }
        let w: Vec<f64> = lw.iter().map(|x| (x - max).exp()).collect();
        let sum: f64 = w.iter().sum();
        let ess = sum * sum / w.iter().map(|x| x * x).sum::<f64>();
        let mut mean = DVector::zeros(np);
        for (d, wi) in draws.iter().zip(&w) {
            mean += d * (wi / sum);
        }
        let mut cov = DMatrix::zeros(np, np);
        for (d, wi) in draws.iter().zip(&w) {
            let r = d - &mean;
            cov += &r * r.transpose() * (wi / sum);
        }
        // Keep the pass with the largest effective sample.
        if result
            .as_ref()
            .is_none_or(|r: &SimulatedPosterior| ess > r.ess)
        {
            result = Some(SimulatedPosterior {
                error: mean.clone(),
                covariance: cov.clone(),
                ess,
            });
        }
        if ess >= DRAWS as f64 / 4.0 || pass == 2 {
            break;
        }
        // Refine: a proposal from this pass's moments, widened.
        proposal = (mean, cov * 2.25);
    }
    result.unwrap_or(SimulatedPosterior {
        error: centre,
        covariance,
        ess: 0.0,
    })
}

/// The summary of simulated experiments: the expected posterior covariance (the
/// average of the experiments' covariances) and the scatter of their means about the
/// truth (the covariance of the errors), with the number of experiments.
#[derive(Debug, Clone)]
pub struct SimulationSummary {
    /// Average posterior covariance.
    pub expected_covariance: DMatrix<f64>,
    /// Covariance of the posterior means' errors.
    pub error_covariance: DMatrix<f64>,
    /// Experiments averaged.
    pub experiments: usize,
    /// The smallest importance sample's effective size.
    pub min_ess: f64,
}

/// `experiments` simulated experiments of a plan (`counts` of `recordings`), each from
/// its own stream of `seed` (experiment `m` uses stream `m`, so the result does not
/// depend on the number of threads); `recordings_of(m)` gives experiment `m`'s
/// recordings and prior (a design draw's).
pub fn simulate_plan<'a, F>(
    recordings_of: F,
    counts: &[usize],
    dt: f64,
    experiments: usize,
    seed: u64,
) -> SimulationSummary
where
    F: Fn(usize) -> (&'a [LinearRecording], &'a LocalPrior) + Sync,
{
    let posts: Vec<SimulatedPosterior> = (0..experiments)
        .into_par_iter()
        .map(|m| {
            let (recs, prior) = recordings_of(m);
            simulate_experiment(recs, counts, dt, prior, seed, m as u64)
        })
        .collect();
    let np = posts.first().map_or(0, |p| p.error.len());
    let mut expected = DMatrix::zeros(np, np);
    let mut errors = DMatrix::zeros(np, np);
    for p in &posts {
        expected += &p.covariance;
        errors += &p.error * p.error.transpose();
    }
    let n = posts.len().max(1) as f64;
    SimulationSummary {
        expected_covariance: expected / n,
        error_covariance: errors / n,
        experiments: posts.len(),
        min_ess: posts.iter().map(|p| p.ess).fold(f64::INFINITY, f64::min),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_windows_the_simulated_posterior_is_the_inverse_information() {
        // A known phase: the posterior is Gaussian with covariance (sum free + P0)^-1,
        // and the errors scatter by it.
        let j = DMatrix::from_fn(8, 4, |r, c| {
            ((r * 5 + c * 3) % 7) as f64 - 3.0 + 0.2 * c as f64
        });
        let rec = LinearRecording::new(&j, 4.0, false);
        let prior = LocalPrior::centred(DMatrix::identity(2, 2) * 1e-3);
        let recs = [rec.clone()];
        let s = simulate_plan(|_| (&recs[..], &prior), &[3], 1.0, 4000, 7);
        let want = (rec.free_information() * 3.0 + &prior.precision)
            .try_inverse()
            .unwrap();
        for i in 0..2 {
            assert!((s.expected_covariance[(i, i)] / want[(i, i)] - 1.0).abs() < 1e-12);
            // The scatter of 4000 means: within 10 % (about 4.5 standard errors of
            // the variance).
            assert!(
                (s.error_covariance[(i, i)] / want[(i, i)] - 1.0).abs() < 0.1,
                "{} vs {}",
                s.error_covariance[(i, i)],
                want[(i, i)]
            );
        }
    }

    #[test]
    fn an_informative_prior_pulls_the_means_by_its_gradient() {
        // Gaussian: the error is C (g + A^T M eps), C = (I + P)^-1, so its second
        // moment is C I C + C g g^T C.
        let j = DMatrix::from_fn(6, 3, |r, c| {
            ((r * 3 + c * 5) % 7) as f64 - 3.0 + 0.1 * c as f64
        });
        let rec = LinearRecording::new(&j, 4.0, false);
        let prior = LocalPrior {
            precision: DMatrix::from_element(1, 1, 2.0),
            gradient: DVector::from_element(1, 1.5),
        };
        let recs = [rec.clone()];
        let s = simulate_plan(|_| (&recs[..], &prior), &[1], 1.0, 4000, 11);
        let info = rec.free_information()[(0, 0)];
        let c = 1.0 / (info + 2.0);
        let want = c * info * c + (c * 1.5).powi(2);
        assert!(
            (s.error_covariance[(0, 0)] / want - 1.0).abs() < 0.1,
            "{} vs {want}",
            s.error_covariance[(0, 0)]
        );
        assert!((s.expected_covariance[(0, 0)] / c - 1.0).abs() < 1e-12);
    }

    #[test]
    fn windows_that_bind_shrink_the_posterior_like_one_over_n() {
        // One parameter and a phase that trades off with it exactly (the speed
        // symmetry): the phase column equals the parameter's, and the data fix their
        // sum to 1 % of a frame. The windows then bound the parameter: n uniform
        // intervals of width dt intersect in a width of about 2 dt / (n + 1).
        let dt = 1.0;
        let n = 40;
        let mut j = DMatrix::zeros(4, 3);
        for r in 0..4 {
            j[(r, 0)] = 50.0;
            j[(r, 2)] = 50.0;
        }
        let rec = LinearRecording::new(&j, 1e6, true);
        let prior = LocalPrior::centred(DMatrix::identity(1, 1) * 1e-6);
        let recs = [rec];
        let s = simulate_plan(|_| (&recs[..], &prior), &[n], dt, 400, 3);
        // The intersection of n intervals: its length L ~ dt Beta(n-1, 2)-like, with
        // E[L] = 2 dt / (n + 1); a uniform posterior on it has variance L^2 / 12.
        let sd = s.expected_covariance[(0, 0)].sqrt();
        let want = (2.0 / ((n as f64 + 1.0) * (n as f64 + 2.0)) * 3.0 / 12.0).sqrt() * dt;
        assert!((sd / want - 1.0).abs() < 0.1, "sd {sd} vs {want}");
    }
}
