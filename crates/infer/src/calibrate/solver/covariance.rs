//! Gauss–Newton covariance `(JᵀJ)⁻¹` at the solution.
//!
//! With residuals weighted by their standard deviations, `(JᵀJ)⁻¹` is the usual
//! linearised covariance of the fitted parameters (Press et al., *Numerical Recipes*,
//! 3rd ed., §15.5); it is *not* rescaled by `χ²/(m - n)`. It is computed from the SVD
//! `J = U Σ Vᵀ` as `V Σ⁻² Vᵀ` (squaring `J` is avoided, which keeps the accuracy of `J`),
//! which is also the Moore–Penrose pseudo-inverse of `JᵀJ` when singular values are
//! dropped.
//!
//! Parameters at an active bound: [`gauss_newton_covariance`] treats them as fixed. Its
//! covariance is that of the free parameters given the bound ones (the SVD is of the free
//! columns `J_F` only), and the rows and columns of bound parameters are zero.
//! [`Covariance::free`] lists the parameters that were used. That conditional form is too
//! narrow for every free parameter correlated with a bound one whenever the truth is not
//! exactly at the bound, so the fit reports [`with_bound_parameters`] instead: the same
//! conditional covariance plus the bound parameters' own uncertainty, taken from the
//! curvature of all columns at the bound (the Laplace form of the likelihood there).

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

/// A covariance conditional on the bound parameters (`conditional`, zero rows and columns
/// for them, as [`gauss_newton_covariance`] gives it or the log marginal's curvature over
/// the free parameters) with the bound parameters' own uncertainty added back.
///
/// With `Σ = (JᵀJ)⁻¹` over all columns, split into free `F` and bound `B` parameters, the
/// result is
///
/// ```text
/// C_FF = conditional_FF + Σ_FB Σ_BB⁻¹ Σ_BF,   C_FB = Σ_FB,   C_BB = Σ_BB,
/// ```
///
/// the law of total variance for a Gaussian: the spread given `x_B`, plus what a spread
/// `Σ_BB` of `x_B` carries into `x_F` through the regression `Σ_FB Σ_BB⁻¹`. When
/// `conditional` is the least-squares one, `(J_FᵀJ_F)⁻¹ = Σ_FF − Σ_FB Σ_BB⁻¹ Σ_BF` (the
/// Schur complement) and the result is `Σ` itself. It is the Laplace form of a likelihood
/// that the bound truncates: a parameter pinned at its bound with its truth inside biases
/// every correlated parameter by up to `Σ_FB Σ_BB⁻¹ (x_B − x_B*)`, which the conditional
/// form does not cover and this one does (checked by coverage over repeated linear
/// experiments in the tests). A bound parameter's interval is one-sided (clipped at the
/// bound by the caller).
///
/// In per-recording mode `conditional` is the log marginal's curvature at its mode while
/// `Σ` is the least-squares one; the least-squares curvature is the wider of the two there
/// (`crate::calibrate::marginal`), so the added term errs on the wide side, and the result
/// keeps `conditional` as its conditional covariance (a valid Gaussian either way).
///
/// `None` when no parameter is at a bound, or when `J` over all columns is rank-deficient
/// (a bound parameter the data and prior do not inform: there is no curvature to add);
/// the caller keeps `conditional` and says so.
pub fn with_bound_parameters(
    conditional: &Matrix,
    jacobian: &Matrix,
    at_bound: &[AtBound],
    rcond: Option<f64>,
) -> Option<Matrix> {
    let n = jacobian.ncols();
    let bound: Vec<usize> = (0..n)
        .filter(|&j| at_bound.get(j).copied().unwrap_or(AtBound::Free) != AtBound::Free)
        .collect();
    if bound.is_empty() || conditional.shape() != (n, n) {
        return None;
    }
    let full = gauss_newton_covariance(jacobian, &vec![AtBound::Free; n], rcond);
    if full.status != CovarianceStatus::FullRank {
        return None;
    }
    let s = &full.matrix;
    let free: Vec<usize> = (0..n).filter(|j| !bound.contains(j)).collect();
    let s_bb = Matrix::from_fn(bound.len(), bound.len(), |a, b| s[(bound[a], bound[b])]);
    let s_fb = Matrix::from_fn(free.len(), bound.len(), |a, b| s[(free[a], bound[b])]);
    let chol = nalgebra::Cholesky::new(s_bb.clone())?;
    // Σ_FB Σ_BB⁻¹ Σ_BF = Σ_FB (Σ_BB⁻¹ Σ_BF).
    let carried = &s_fb * chol.solve(&s_fb.transpose());
    let mut out = Matrix::zeros(n, n);
    for (a, &i) in free.iter().enumerate() {
        for (b, &j) in free.iter().enumerate() {
            out[(i, j)] = conditional[(i, j)] + carried[(a, b)];
        }
        for (b, &j) in bound.iter().enumerate() {
            out[(i, j)] = s_fb[(a, b)];
            out[(j, i)] = s_fb[(a, b)];
        }
    }
    for (a, &i) in bound.iter().enumerate() {
        for (b, &j) in bound.iter().enumerate() {
            out[(i, j)] = s_bb[(a, b)];
        }
    }
    Some(out)
}
