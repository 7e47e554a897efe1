//! The independence move's proposal ([`Move::Independence`](super::Move::Independence)): a
//! multivariate Student-t fitted to one ensemble's walker positions over the second half of
//! warmup, then fixed for the whole sampling phase.
//!
//! # Why it is exact
//!
//! The proposal density `q` depends neither on the walker's position nor on the other
//! walkers, and it never changes during sampling, so an update of walker `k` is the
//! independence Metropolis-Hastings kernel of Tierney (1994, Sec. 2.3.3) for the target
//! `p(x_k)`: proposal `y ~ q`, acceptance `min(1, p(y) q(x_k) / (p(x_k) q(y)))`. It keeps
//! `p` invariant for each walker, hence the ensemble's product target, whatever the other
//! moves of the mixture do. If `p / q` is bounded the kernel is uniformly ergodic
//! (Mengersen & Tweedie 1996, Thm. 2.1): a Student-t proposal's polynomial tails bound it
//! for targets with Gaussian tails, which a Gaussian proposal of the same covariance does
//! not guarantee.
//!
//! # The proposal
//!
//! With `mu` and `Sigma = L L^T` the sample mean and covariance of the fitted positions,
//! `dof = nu` and the move's `scale = c`:
//!
//! ```text
//! y = mu + c L z sqrt(nu / w),   z ~ N(0, I_d),  w ~ chi^2(nu),
//! log q(y) = -(nu + d)/2 ln(1 + r^2 / nu) + const,   r = L^-1 (y - mu) / c
//! ```
//!
//! (the multivariate t of Kotz & Nadarajah 2004, Eq. 1.1, with location `mu` and scale
//! matrix `c^2 Sigma`); the constant cancels in the acceptance ratio.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::{ChiSquared, StandardNormal};
use serde::{Deserialize, Serialize};

use super::exact_f64;

/// Running first and second moments of walker positions, about a fixed shift (the first
/// position added) so that a posterior far from the origin and narrow (log E near 20.6 with
/// a relative width of 1e-4) keeps its digits in the covariance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WarmupMoments {
    /// Positions added.
    pub count: u64,
    /// The shift (the first position added); empty before any.
    #[serde(with = "exact_f64")]
    pub shift: Vec<f64>,
    /// `sum (x - shift)`.
    #[serde(with = "exact_f64")]
    pub sum: Vec<f64>,
    /// `sum (x - shift)(x - shift)^T`, row-major, `dim x dim`.
    #[serde(with = "exact_f64")]
    pub cross: Vec<f64>,
}

impl WarmupMoments {
    /// No positions yet, dimension `dim`.
    pub fn new(dim: usize) -> Self {
        WarmupMoments {
            count: 0,
            shift: Vec::new(),
            sum: vec![0.0; dim],
            cross: vec![0.0; dim * dim],
        }
    }

    /// Adds every walker position of `positions` (walker-major, `dim` values each).
    pub fn add(&mut self, positions: &[f64]) {
        let dim = self.sum.len();
        if dim == 0 {
            return;
        }
        for x in positions.chunks_exact(dim) {
            if self.shift.is_empty() {
                self.shift = x.to_vec();
            }
            let d: Vec<f64> = x.iter().zip(&self.shift).map(|(v, s)| v - s).collect();
            for ((sum, row), &di) in self
                .sum
                .iter_mut()
                .zip(self.cross.chunks_exact_mut(dim))
                .zip(&d)
            {
                *sum += di;
                for (c, &dj) in row.iter_mut().zip(&d) {
                    *c += di * dj;
                }
            }
            self.count += 1;
        }
    }
}

/// Why the independence move's proposal could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer positions than `dim + 1`.
    #[error("{count} warmup positions cannot fit a covariance in dimension {dim}")]
    TooFewPositions {
        /// Positions added.
        count: u64,
        /// Dimension.
        dim: usize,
    },
    /// The covariance has a zero or negative Cholesky pivot.
    #[error(
        "the covariance of the warmup positions is not positive definite (a parameter did \
         not move in the second half of warmup)"
    )]
    NotPositiveDefinite,
    /// Sampling reached the move without a fitted proposal (the end of warmup did not fit
    /// one).
    #[error("no proposal was fitted at the end of warmup")]
    NotFitted,
    /// The moments' arrays do not have the lengths of their dimension (a corrupt
    /// checkpoint).
    #[error("moments of inconsistent lengths for dimension {dim}")]
    Inconsistent {
        /// Dimension of `sum`.
        dim: usize,
    },
}

impl WarmupMoments {
    /// Whether the arrays have the lengths of dimension `dim` (`shift` empty only before
    /// any position).
    pub fn is_consistent(&self, dim: usize) -> bool {
        self.sum.len() == dim
            && self.cross.len() == dim * dim
            && self.shift.len() == if self.count == 0 { 0 } else { dim }
    }
}

/// The fitted proposal: mean and Cholesky factor of the covariance of [`WarmupMoments`].
#[derive(Debug, Clone, PartialEq)]
pub struct FittedProposal {
    mean: DVector<f64>,
    /// Lower Cholesky factor of the sample covariance.
    lower: DMatrix<f64>,
}

impl FittedProposal {
    /// Fits mean and covariance (divisor `count - 1`); fails with fewer than `dim + 1`
    /// positions or a covariance that is not positive definite (a coordinate that did not
    /// move in the fitted half of warmup).
    pub fn fit(m: &WarmupMoments) -> Result<Self, FitError> {
        let dim = m.sum.len();
        if !m.is_consistent(dim) {
            return Err(FitError::Inconsistent { dim });
        }
        if m.count < dim as u64 + 1 {
            return Err(FitError::TooFewPositions {
                count: m.count,
                dim,
            });
        }
        let n = m.count as f64;
        let offset = DVector::from_iterator(dim, m.sum.iter().map(|s| s / n));
        let mean = DVector::from_column_slice(&m.shift) + &offset;
        let cov = DMatrix::from_fn(dim, dim, |i, j| {
            (m.cross[i * dim + j] - n * offset[i] * offset[j]) / (n - 1.0)
        });
        let lower = cov.cholesky().ok_or(FitError::NotPositiveDefinite)?.l();
        Ok(FittedProposal { mean, lower })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Proposal mean (the warmup positions' mean).
    pub fn mean(&self) -> &[f64] {
        self.mean.as_slice()
    }

    /// Sample covariance of the fitted positions.
    pub fn covariance(&self) -> DMatrix<f64> {
        &self.lower * self.lower.transpose()
    }

    /// `log q(x)` up to its constant, for Student-t `dof` and scale factor `scale` (module
    /// docs).
    pub fn log_kernel(&self, x: &[f64], dof: f64, scale: f64) -> f64 {
        let d = self.dim() as f64;
        let diff = DVector::from_column_slice(x) - &self.mean;
        let r = self
            .lower
            .solve_lower_triangular(&diff)
            .unwrap_or_else(|| DVector::from_element(self.dim(), f64::INFINITY));
        let r2 = r.norm_squared() / (scale * scale);
        -0.5 * (dof + d) * (r2 / dof).ln_1p()
    }

    /// Draws `y ~ q` into `out` (d standard normals, then one chi-square, from `rng`) and
    /// returns the log Hastings factor `log q(x) - log q(y)`.
    pub fn propose<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        x: &[f64],
        dof: f64,
        scale: f64,
        chi: &ChiSquared<f64>,
        out: &mut [f64],
    ) -> f64 {
        let z = DVector::from_iterator(
            self.dim(),
            (0..self.dim()).map(|_| rng.sample(StandardNormal)),
        );
        let w: f64 = rng.sample(chi);
        let y = &self.mean + &self.lower * z * (scale * (dof / w).sqrt());
        out.copy_from_slice(y.as_slice());
        self.log_kernel(x, dof, scale) - self.log_kernel(out, dof, scale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The multivariate t log density with location `mu`, scale matrix `shape` and `dof`
    /// degrees of freedom, from the matrix inverse and determinant (Kotz & Nadarajah 2004,
    /// Eq. 1.1): an implementation independent of the Cholesky solve above.
    fn t_ln_pdf(x: &[f64], mu: &[f64], shape: &DMatrix<f64>, dof: f64) -> f64 {
        use statrs::function::gamma::ln_gamma;
        let d = mu.len() as f64;
        let diff = DVector::from_column_slice(x) - DVector::from_column_slice(mu);
        let q = (diff.transpose() * shape.clone().try_inverse().unwrap() * &diff)[(0, 0)];
        ln_gamma((dof + d) / 2.0)
            - ln_gamma(dof / 2.0)
            - 0.5 * d * (dof * std::f64::consts::PI).ln()
            - 0.5 * shape.determinant().ln()
            - 0.5 * (dof + d) * (q / dof).ln_1p()
    }

    fn moments_of(points: &[Vec<f64>]) -> WarmupMoments {
        let mut m = WarmupMoments::new(points[0].len());
        m.add(&points.concat());
        m
    }

    #[test]
    fn the_fit_is_the_sample_mean_and_covariance_even_far_from_the_origin() {
        // Narrow and far from zero, like log E: the shifted sums keep the covariance's
        // digits where raw sums of squares (about 4e2 each) would leave about 6.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let points: Vec<Vec<f64>> = (0..500)
            .map(|_| {
                let a: f64 = rng.sample(StandardNormal);
                let b: f64 = rng.sample(StandardNormal);
                vec![20.6 + 1e-4 * a, -3.0 + 1e-4 * (0.6 * a + 0.8 * b)]
            })
            .collect();
        let fit = FittedProposal::fit(&moments_of(&points)).unwrap();
        let n = points.len() as f64;
        let mean: Vec<f64> = (0..2)
            .map(|i| points.iter().map(|p| p[i]).sum::<f64>() / n)
            .collect();
        let cov = |i: usize, j: usize| {
            points
                .iter()
                .map(|p| (p[i] - mean[i]) * (p[j] - mean[j]))
                .sum::<f64>()
                / (n - 1.0)
        };
        for (i, &m) in mean.iter().enumerate() {
            assert!((fit.mean()[i] - m).abs() < 1e-12 * m.abs());
            for j in 0..2 {
                let c = fit.covariance()[(i, j)];
                assert!(
                    (c - cov(i, j)).abs() < 1e-9 * cov(0, 0),
                    "{i}{j}: {c} vs {}",
                    cov(i, j)
                );
            }
        }
    }

    #[test]
    fn no_fit_from_too_few_or_degenerate_positions() {
        assert_eq!(
            FittedProposal::fit(&moments_of(&[vec![0.0, 1.0], vec![1.0, 0.0]])),
            Err(FitError::TooFewPositions { count: 2, dim: 2 })
        );
        let flat: Vec<Vec<f64>> = (0..20).map(|i| vec![i as f64, 3.0]).collect();
        assert_eq!(
            FittedProposal::fit(&moments_of(&flat)),
            Err(FitError::NotPositiveDefinite)
        );
        let mut corrupt = moments_of(&flat);
        corrupt.cross.pop();
        assert_eq!(
            FittedProposal::fit(&corrupt),
            Err(FitError::Inconsistent { dim: 2 })
        );
    }

    /// The Hastings factor is the ratio of the multivariate t densities (normalized, from
    /// the inverse and determinant of the scale matrix).
    #[test]
    fn the_hastings_factor_is_the_ratio_of_student_t_densities() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let points: Vec<Vec<f64>> = (0..200)
            .map(|_| {
                let a: f64 = rng.sample(StandardNormal);
                let b: f64 = rng.sample(StandardNormal);
                let c: f64 = rng.sample(StandardNormal);
                vec![1.0 + a, -2.0 + 0.5 * a + 0.3 * b, 0.2 * c - 0.1 * b]
            })
            .collect();
        let fit = FittedProposal::fit(&moments_of(&points)).unwrap();
        let (dof, scale) = (5.0, 1.3);
        let shape = fit.covariance() * (scale * scale);
        let chi = ChiSquared::new(dof).unwrap();
        let x = [0.5, -1.0, 0.3];
        let mut y = [0.0; 3];
        for _ in 0..50 {
            let log_factor = fit.propose(&mut rng, &x, dof, scale, &chi, &mut y);
            let expected =
                t_ln_pdf(&x, fit.mean(), &shape, dof) - t_ln_pdf(&y, fit.mean(), &shape, dof);
            assert!(
                (log_factor - expected).abs() < 1e-10 * (1.0 + expected.abs()),
                "{log_factor} vs {expected}"
            );
        }
    }

    /// Draws have the t's mean and covariance `scale^2 dof/(dof-2) Sigma`.
    #[test]
    fn draws_have_the_proposal_s_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let points: Vec<Vec<f64>> = (0..400)
            .map(|_| {
                let a: f64 = rng.sample(StandardNormal);
                let b: f64 = rng.sample(StandardNormal);
                vec![2.0 * a, a + b]
            })
            .collect();
        let fit = FittedProposal::fit(&moments_of(&points)).unwrap();
        let (dof, scale) = (8.0, 1.2);
        let chi = ChiSquared::new(dof).unwrap();
        let n = 200_000;
        let mut draws = WarmupMoments::new(2);
        let mut y = [0.0; 2];
        for _ in 0..n {
            fit.propose(&mut rng, &[0.0, 0.0], dof, scale, &chi, &mut y);
            draws.add(&y);
        }
        let got = FittedProposal::fit(&draws).unwrap();
        let want = fit.covariance() * (scale * scale * dof / (dof - 2.0));
        for i in 0..2 {
            let sd = want[(i, i)].sqrt();
            // Standard error of a mean: sd / sqrt(n), about 0.0022 sd here.
            assert!((got.mean()[i] - fit.mean()[i]).abs() < 0.012 * sd);
            for j in 0..2 {
                let rel = (got.covariance()[(i, j)] - want[(i, j)]).abs() / want[(i, i)];
                // The t(8)'s variance estimate has a relative standard error of about
                // sqrt((2 + excess kurtosis 6 / (dof - 4)) / n) = 0.004.
                assert!(rel < 0.03, "{i}{j}: {rel}");
            }
        }
    }
}
