//! Gauss–Newton covariance `(JᵀJ)⁻¹` at the solution.
//!
//! With residuals weighted by their standard deviations, `(JᵀJ)⁻¹` is the usual
//! linearised covariance of the fitted parameters (Press et al., *Numerical Recipes*,
//! 3rd ed., §15.5); it is *not* rescaled by `χ²/(m - n)`. It is computed from the SVD
//! `J = U Σ Vᵀ` as `V Σ⁻² Vᵀ` (squaring `J` is avoided, which keeps the accuracy of `J`),
//! which is also the Moore–Penrose pseudo-inverse of `JᵀJ` when singular values are
//! dropped.
//!
//! Parameters at an active bound: the linearisation says nothing about how far they could
//! move outwards, so they are treated as fixed. The covariance is that of the free
//! parameters given the bound ones (the SVD is of the free columns `J_F` only), and the
//! rows and columns of bound parameters are zero. [`Covariance::free`] lists the
//! parameters that were used.

use super::{AtBound, Matrix};
use serde::{Deserialize, Serialize};

/// Whether the free-parameter Jacobian had full column rank.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CovarianceStatus {
    /// `J_F` has full column rank: the matrix is `(J_FᵀJ_F)⁻¹`.
    FullRank,
    /// Some singular values were below `rcond * σ_max`: the matrix is the pseudo-inverse,
    /// and the parameter combinations along the dropped singular vectors are not
    /// determined by the data.
    RankDeficient {
        /// Numerical rank of `J_F`.
        rank: usize,
        /// Number of free parameters.
        n_free: usize,
    },
    /// Every parameter is at a bound; the matrix is zero.
    NoFreeParameters,
}

/// The Gauss–Newton covariance at `x*`.
#[derive(Debug, Clone, PartialEq)]
pub struct Covariance {
    /// `n × n`; rows and columns of parameters at a bound are zero.
    pub matrix: Matrix,
    /// Indices of the free parameters (those not at a bound), increasing.
    pub free: Vec<usize>,
    /// Numerical rank of the free-parameter Jacobian.
    pub rank: usize,
    /// Full rank, rank-deficient or no free parameters.
    pub status: CovarianceStatus,
}

impl Covariance {
    /// Standard deviations `sqrt(C_jj)` (zero for parameters at a bound).
    pub fn standard_errors(&self) -> Vec<f64> {
        (0..self.matrix.nrows())
            .map(|j| self.matrix[(j, j)].max(0.0).sqrt())
            .collect()
    }
}

/// Gauss–Newton covariance from the Jacobian at the solution.
///
/// `rcond`: singular values `σ_i <= rcond * σ_max` are dropped; `None` means
/// `eps * max(m, n_free)`.
pub fn gauss_newton_covariance(
    jacobian: &Matrix,
    at_bound: &[AtBound],
    rcond: Option<f64>,
) -> Covariance {
    let (m, n) = jacobian.shape();
    let free: Vec<usize> = (0..n)
        .filter(|&j| at_bound.get(j).copied().unwrap_or(AtBound::Free) == AtBound::Free)
        .collect();
    let nf = free.len();
    let mut matrix = Matrix::zeros(n, n);
    if nf == 0 {
        return Covariance {
            matrix,
            free,
            rank: 0,
            status: CovarianceStatus::NoFreeParameters,
        };
    }
    let jf = Matrix::from_fn(m, nf, |i, a| jacobian[(i, free[a])]);
    let svd = jf.svd(false, true);
    let Some(v_t) = svd.v_t.as_ref() else {
        // nalgebra always returns V when asked; treat the impossible case as rank zero.
        return Covariance {
            matrix,
            free,
            rank: 0,
            status: CovarianceStatus::RankDeficient {
                rank: 0,
                n_free: nf,
            },
        };
    };
    let sigma = &svd.singular_values;
    let sigma_max = sigma.iter().fold(0.0_f64, |a, &s| a.max(s));
    let rcond = rcond.unwrap_or(f64::EPSILON * m.max(nf) as f64);
    let cutoff = rcond * sigma_max;
    let mut rank = 0;
    // C_F = Σ_k v_k v_kᵀ / σ_k² over the kept singular values, in index order.
    let mut cf = Matrix::zeros(nf, nf);
    for (k, &s) in sigma.iter().enumerate() {
        if s > cutoff && s > 0.0 {
            rank += 1;
            let w = 1.0 / (s * s);
            for a in 0..nf {
                for b in a..nf {
                    let c = w * v_t[(k, a)] * v_t[(k, b)];
                    cf[(a, b)] += c;
                    if b != a {
                        cf[(b, a)] += c;
                    }
                }
            }
        }
    }
    for a in 0..nf {
        for b in 0..nf {
            matrix[(free[a], free[b])] = cf[(a, b)];
        }
    }
    let status = if rank == nf {
        CovarianceStatus::FullRank
    } else {
        CovarianceStatus::RankDeficient { rank, n_free: nf }
    };
    Covariance {
        matrix,
        free,
        rank,
        status,
    }
}
