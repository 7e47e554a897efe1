//! The fit of a `per_recording` study at the mode of its log marginal likelihood, with
//! that function's own curvature (the Laplace approximation the sampler's posterior is
//! close to).
//!
//! The least-squares fit of a `per_recording` study
//! ([`crate::recordings`], module docs) minimizes the residuals of every recording at its
//! conditional mode plus one row `sqrt(-2 ln P_r)` per recording for its phase window.
//! Two things make its Gauss-Newton answer differ from the posterior's:
//!
//! - the window rows are far from linear: a Gauss-Newton curvature `J^T J` of a row
//!   `r = sqrt(-2 ln P)` leaves out `r r''`, which is large where the window cuts into the
//!   phase's conditional normal. On the PTFE reference in the paper's protocol (46
//!   recordings) the fit's sd of E was 1.7 to 2 times the sampler's, and the
//!   Levenberg-Marquardt search stopped short of the mode (its own objective lower by 0.8
//!   one fit sd away in alpha);
//! - the least-squares objective leaves out the Laplace normalization `-ln det H_r / 2`
//!   of each recording, which the marginal has.
//!
//! So after the least-squares fit, Newton's method on
//! `psi(y) = -2 sum_r ln p(y_r | theta(y))` plus the prior rows' squares (the sampler's
//! log density up to the prior's exact form and the Jacobian of its coordinates, which
//! differ from the fit's; [`crate::recordings`]) finds its mode,
//! and the covariance is `2 psi''^-1` there: the Laplace approximation of the posterior
//! (Tierney & Kadane 1986, *JASA* 81:82). The gradient and Hessian are central
//! differences with steps of [`STEP_SDS`] of each parameter's current sd (the curvature
//! over the width it describes, not at the scale of the frame grid's kinks), in the
//! fit's internal coordinates. Steps are at most [`MAX_STEP`] sds long and backtracked
//! until `psi` decreases; the iteration stops when the full Newton step's predicted
//! decrease is below [`TOLERANCE`] (the mode within 0.03 sd) and the sds have settled
//! within [`WIDTH_TOLERANCE`], or when no backtracked step lowers `psi` at settled
//! widths (the smoothed gradient can point past a mode of `psi` itself, between the
//! difference points; `stalled`). The mode and covariance reported are those of the last
//! point where the derivatives were taken; when the iterations run out the iteration
//! has not converged and the fit reports its least-squares point instead
//! ([`crate::calibrate::fit`]). A free parameter within one sd of a bound has no central
//! difference: the least-squares fit is reported then too.

use rayon::prelude::*;

use crate::calibrate::objective::{prior_residual, Objective};
use crate::calibrate::solver::{AtBound, Bounds, Matrix};
use crate::recordings::PerRecording;

/// Finite-difference steps of the Newton iteration, in sds of each parameter (from the
/// previous iteration's covariance; the first from the least-squares fit's). At 1 sd the
/// widths are a fixed point of "the curvature over the width it describes": for a
/// Gaussian the exact sd, and where the windows make the marginal flat-topped (few
/// recordings, or a vague speed prior) the half-width over which `psi` rises by about 1,
/// not the curvature of the flat top.
pub const STEP_SDS: f64 = 1.0;

/// The widths are settled when no sd changes by more than this fraction in an
/// iteration.
pub const WIDTH_TOLERANCE: f64 = 0.05;

/// A Newton step is at most this long, in sds of the current covariance (a trust
/// region: a flat-topped marginal's curvature would otherwise send it far away).
pub const MAX_STEP: f64 = 1.0;

/// The iteration stops when the full Newton step would lower `psi` (a chi-square)
/// by less than this.
pub const TOLERANCE: f64 = 1e-3;

/// Most Newton iterations.
pub const MAX_ITERATIONS: usize = 12;

/// The marginal's mode and curvature.
#[derive(Debug, Clone)]
pub struct MarginalMode {
    /// Internal coordinates of every parameter at the mode.
    pub y: Vec<f64>,
    /// `2 psi''^-1` (internal coordinates); rows and columns of parameters at a bound
    /// are zero.
    pub covariance: Matrix,
    /// Newton steps taken.
    pub steps: usize,
    /// Whether the predicted decrease fell below [`TOLERANCE`], or the search stalled
    /// with settled widths (`stalled`).
    pub converged: bool,
    /// No backtracked Newton step (down to 1/128 of it) lowered `psi` at settled
    /// widths: the point is a minimum of `psi` along the Newton direction, which the
    /// differences over a whole sd (a smoothed gradient) do not resolve.
    pub stalled: bool,
    /// `psi` at the mode.
    pub objective: f64,
}

/// Why the marginal's mode could not be found (the least-squares fit is kept).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarginalError {
    /// An evaluation failed.
    #[error("the log marginal likelihood could not be evaluated at {y:?}: {reason}")]
    Evaluation {
        /// Internal coordinates.
        y: Vec<f64>,
        /// Why.
        reason: String,
    },
    /// A parameter's sd, and so its difference step, is zero or not finite.
    #[error("parameter {index}'s sd {sd} gives no difference step")]
    Width {
        /// Parameter index.
        index: usize,
        /// The sd (internal units).
        sd: f64,
    },
    /// A difference point left the bounds.
    #[error("parameter {index}'s difference step of {step} leaves its bounds")]
    Bounds {
        /// Parameter index.
        index: usize,
        /// The step (internal units).
        step: f64,
    },
    /// The curvature is not positive definite.
    #[error("the log marginal's curvature is not positive definite at {y:?}")]
    NotPositive {
        /// Internal coordinates.
        y: Vec<f64>,
    },
}

/// `psi(y)` (module docs) for the free parameters `free` at internal `y`.
fn psi(
    obj: &Objective,
    pr: &PerRecording,
    free: &[usize],
    y: &[f64],
) -> Result<f64, MarginalError> {
    let x = obj.external(y);
    let eval = pr
        .evaluate(&x, &[])
        .map_err(|e| MarginalError::Evaluation {
            y: y.to_vec(),
            reason: e.to_string(),
        })?;
    let mut v = -2.0 * pr.ln_likelihood(&eval);
    if obj.prior_residuals() {
        for &j in free {
            if let Some(r) = prior_residual(obj.parameters()[j].prior.spec(), x[j]) {
                v += r * r;
            }
        }
    }
    if v.is_finite() {
        Ok(v)
    } else {
        Err(MarginalError::Evaluation {
            y: y.to_vec(),
            reason: format!("objective {v}"),
        })
    }
}

/// Value, gradient and Hessian of `psi` in the free coordinates by central differences
/// with steps `h`: `1 + 2 n + 2 n (n - 1)` evaluations, in parallel (each is
/// deterministic, so the result does not depend on the number of threads).
fn derivatives(
    obj: &Objective,
    pr: &PerRecording,
    free: &[usize],
    y: &[f64],
    h: &[f64],
    bounds: &Bounds,
) -> Result<(f64, Vec<f64>, Matrix), MarginalError> {
    let n = free.len();
    // Offsets as (index a, sign, index b, sign); a == usize::MAX is the centre.
    let mut offsets: Vec<[(usize, f64); 2]> = vec![[(usize::MAX, 0.0); 2]];
    for a in 0..n {
        for s in [1.0, -1.0] {
            offsets.push([(a, s), (usize::MAX, 0.0)]);
        }
    }
    for a in 0..n {
        for b in a + 1..n {
            for (sa, sb) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                offsets.push([(a, sa), (b, sb)]);
            }
        }
    }
    for (a, &j) in free.iter().enumerate() {
        if y[j] - h[a] < bounds.lower()[j] || y[j] + h[a] > bounds.upper()[j] {
            return Err(MarginalError::Bounds {
                index: j,
                step: h[a],
            });
        }
    }
    let values: Vec<Result<f64, MarginalError>> = offsets
        .par_iter()
        .map(|off| {
            let mut yt = y.to_vec();
            for &(a, s) in off {
                if a != usize::MAX {
                    yt[free[a]] += s * h[a];
                }
            }
            psi(obj, pr, free, &yt)
        })
        .collect();
    let values = values.into_iter().collect::<Result<Vec<f64>, _>>()?;
    let f0 = values[0];
    let mut g = vec![0.0; n];
    let mut hess = Matrix::zeros(n, n);
    for a in 0..n {
        let (fp, fm) = (values[1 + 2 * a], values[2 + 2 * a]);
        g[a] = (fp - fm) / (2.0 * h[a]);
        hess[(a, a)] = (fp - 2.0 * f0 + fm) / (h[a] * h[a]);
    }
    let mut k = 1 + 2 * n;
    for a in 0..n {
        for b in a + 1..n {
            let (pp, pm, mp, mm) = (values[k], values[k + 1], values[k + 2], values[k + 3]);
            k += 4;
            let c = (pp - pm - mp + mm) / (4.0 * h[a] * h[b]);
            hess[(a, b)] = c;
            hess[(b, a)] = c;
        }
    }
    Ok((f0, g, hess))
}

/// Newton's method on `psi` from the least-squares fit `y0` with covariance `cov0`
/// (module docs). Parameters at a bound stay there. The searches of the recordings'
/// nuisances start at their modes at `y0` ([`PerRecording::sample_near`]).
///
/// # Errors
/// An evaluation fails, a difference step leaves the bounds, or the curvature is not
/// positive definite: the caller keeps the least-squares fit.
pub fn marginal_mode(
    obj: &Objective,
    y0: &[f64],
    cov0: &Matrix,
    at_bound: &[AtBound],
    bounds: &Bounds,
) -> Result<Option<MarginalMode>, MarginalError> {
    let Some(pr) = obj.per_recording() else {
        return Ok(None);
    };
    let mut pr = pr.clone();
    pr.sample_near(&obj.external(y0));
    let free: Vec<usize> = (0..y0.len())
        .filter(|&j| at_bound.get(j).copied().unwrap_or(AtBound::Free) == AtBound::Free)
        .collect();
    let n = free.len();
    if n == 0 {
        return Ok(None);
    }
    let mut y = y0.to_vec();
    let mut sd: Vec<f64> = free.iter().map(|&j| cov0[(j, j)].max(0.0).sqrt()).collect();
    let mut steps = 0;
    let (mut converged, mut stalled) = (false, false);
    // Where the last derivatives were taken: the point the covariance and objective
    // belong to, and the one reported.
    let mut y_eval = y.clone();
    let (mut f0, mut cov_free) = (f64::NAN, Matrix::zeros(n, n));
    for _ in 0..MAX_ITERATIONS {
        let h: Vec<f64> = sd.iter().map(|s| STEP_SDS * s).collect();
        if let Some(a) = h.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
            return Err(MarginalError::Width {
                index: free[a],
                sd: sd[a],
            });
        }
        let (f, g, hess) = derivatives(obj, &pr, &free, &y, &h, bounds)?;
        if !(f.is_finite() && g.iter().all(|x| x.is_finite()) && hess.iter().all(|x| x.is_finite()))
        {
            return Err(MarginalError::NotPositive { y: y.clone() });
        }
        f0 = f;
        y_eval.clone_from(&y);
        let inv = nalgebra::Cholesky::new(hess.clone())
            .ok_or_else(|| MarginalError::NotPositive { y: y.clone() })?
            .inverse();
        cov_free = &inv * 2.0;
        let new_sd: Vec<f64> = (0..n).map(|a| cov_free[(a, a)].max(0.0).sqrt()).collect();
        // The widths' fixed point: the curvature over the width it gives.
        let settled = new_sd
            .iter()
            .zip(&sd)
            .all(|(a, b)| (a / b - 1.0).abs() < WIDTH_TOLERANCE);
        // Damped (the geometric mean of the widths used and found): the same fixed
        // point, reached where the plain iteration oscillates (a flat-topped marginal's
        // curvature falls as the width grows).
        sd = sd
            .iter()
            .zip(&new_sd)
            .map(|(a, b)| (a * b).sqrt())
            .collect();
        let gv = nalgebra::DVector::from_vec(g);
        let mut d = -(&inv * &gv);
        let predicted = -0.5 * gv.dot(&d);
        if predicted < TOLERANCE {
            if settled {
                converged = true;
                break;
            }
            // Only the widths move.
            continue;
        }
        // A trust region: at most MAX_STEP sds (d^T C^-1 d = d^T psi'' d / 2).
        let length = (0.5 * d.dot(&(&hess * &d))).max(0.0).sqrt();
        if length > MAX_STEP {
            d *= MAX_STEP / length;
        }
        let mut t = 1.0;
        let mut moved = false;
        for _ in 0..8 {
            let mut yt = y.clone();
            for (a, &j) in free.iter().enumerate() {
                yt[j] = (y[j] + t * d[a]).clamp(bounds.lower()[j], bounds.upper()[j]);
            }
            if matches!(psi(obj, &pr, &free, &yt), Ok(v) if v < f0) {
                y = yt;
                steps += 1;
                moved = true;
                break;
            }
            t *= 0.5;
        }
        // No step lowers psi: the smoothed gradient (differences over a whole sd) points
        // past a mode of psi itself, between the difference points. With settled widths
        // the next iteration would repeat this one: stop here, at a minimum of psi along
        // the Newton direction. Otherwise the widths move and the differences with them.
        if !moved && settled {
            converged = true;
            stalled = true;
            break;
        }
    }
    let mut covariance = Matrix::zeros(y0.len(), y0.len());
    for (a, &i) in free.iter().enumerate() {
        for (b, &j) in free.iter().enumerate() {
            covariance[(i, j)] = cov_free[(a, b)];
        }
    }
    Ok(Some(MarginalMode {
        y: y_eval,
        covariance,
        steps,
        converged,
        stalled,
        objective: f0,
    }))
}
