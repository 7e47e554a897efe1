//! Prior distributions for calibrated parameters.
//!
//! A study file gives each calibrated parameter a prior as an inline TOML table whose
//! `distribution` key picks the family ([`PriorSpec`] is the file form):
//!
//! ```toml
//! prior = { distribution = "uniform" }                 # uses the parameter's bounds
//! prior = { distribution = "normal", mean = 1.29, sd = 0.11 }
//! prior = { distribution = "lognormal", median = 1.0e9, sigma = 1.0 }
//! prior = { distribution = "truncated_normal", mean = 0.3, sd = 0.1, lower = 0.0, upper = 1.0 }
//! prior = { distribution = "half_normal", sd = 0.5 }   # on [0, inf)
//! ```
//!
//! Unknown keys are refused. In `truncated_normal`, `lower` and `upper` may each be left
//! out (that side is then unbounded) or written as TOML's `-inf` / `inf`.
//!
//! # How a prior and the parameter's bounds combine
//!
//! [`Prior::new`] takes the spec and the parameter's bounds (`Option<[f64; 2]>`, a closed
//! interval `[lower, upper]`; `None` or infinite ends mean unbounded). The rule is:
//!
//! * The **support** is the family's own support intersected with the bounds:
//!   `normal` (-inf, inf); `lognormal` (0, inf); `half_normal` [0, inf);
//!   `truncated_normal` [lower, upper]; `uniform` is exactly the bounds, which must then
//!   be finite.
//! * The **density** is the family's density restricted to the support and
//!   renormalized there, so [`Prior::ln_pdf`] always integrates to 1 over
//!   [`Prior::support`]. A `normal` prior with bounds is therefore a normal truncated to
//!   the bounds, and a `lognormal` with bounds a lognormal truncated to them.
//! * If the support is empty, or holds no probability mass that an `f64` can represent
//!   (for example a normal prior whose bounds lie 40 sd away from its mean), construction
//!   fails with [`PriorError::ZeroMass`]. A large but representable loss is not an
//!   error; [`Prior::mass_within_bounds`] reports it so a caller can warn.
//! * The support is treated as closed: `ln_pdf` is finite at a finite bound (the
//!   lognormal at `x = 0` is the exception, where its density is `-inf` anyway).
//!
//! # Draws and accuracy
//!
//! Untruncated normal, lognormal and half-normal priors draw with `rand_distr`'s
//! ziggurat standard normal. Truncated priors draw by inverting the CDF: one uniform
//! number and one inverse-complementary-error-function evaluation per draw, whatever
//! the truncation, so draws are exact (up to rounding) and cost the same in the far
//! tails as in the bulk. The CDF is evaluated on the side of the mode where it is
//! small, which keeps the tails accurate; a window too narrow for a CDF difference is
//! inverted by Newton's method on a quadrature CDF. Every draw is clamped into the
//! support, so rounding can never put a draw outside it.
//!
//! The normalizing mass of a truncated normal, and the mean and standard deviation,
//! are computed by Gauss-Legendre quadrature of the standard normal density, accurate
//! to about 1e-14 relative in the bulk, in tails 35 sd out and in windows of any
//! width. Quantiles go through statrs 0.19's `erfc` / `erfc_inv`, whose error is about
//! 1e-10 relative, so a quantile's probability is good to about 1e-9.
//!
//! Errors name the offending field and value but not the parameter: the study loader
//! adds the parameter's name as context.

use rand::distr::{Distribution, Open01};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use statrs::consts::LN_SQRT_2PI;
use statrs::function::erf::{erfc, erfc_inv};
use std::f64::consts::SQRT_2;

/// Errors from building a [`Prior`] or from asking it an invalid question.
///
/// Every variant carries the bad value and names the field of the prior table it came
/// from (`mean`, `sd`, `median`, `sigma`, `lower`, `upper`) or the bounds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorError {
    /// A field that must be a finite number is infinite or NaN.
    #[error("prior field `{field}` must be a finite number, got {value}")]
    NonFinite {
        /// Name of the field in the prior table.
        field: &'static str,
        /// The value given.
        value: f64,
    },
    /// A field that must be strictly positive (`sd`, `sigma`, `median`) is not.
    #[error("prior field `{field}` must be > 0, got {value}")]
    NotPositive {
        /// Name of the field in the prior table.
        field: &'static str,
        /// The value given.
        value: f64,
    },
    /// A truncation limit (`lower` or `upper`) is NaN.
    #[error("prior field `{field}` must not be NaN")]
    NotANumber {
        /// Name of the field in the prior table.
        field: &'static str,
    },
    /// A `truncated_normal` whose `lower` is not below its `upper`.
    #[error("truncated normal needs lower < upper, got lower = {lower}, upper = {upper}")]
    EmptyTruncation {
        /// The `lower` field.
        lower: f64,
        /// The `upper` field.
        upper: f64,
    },
    /// The parameter's bounds are not an interval with `lower < upper`.
    #[error(
        "parameter bounds must be [lower, upper] with lower < upper and no NaN, \
         got [{lower}, {upper}]"
    )]
    InvalidBounds {
        /// Lower bound given.
        lower: f64,
        /// Upper bound given.
        upper: f64,
    },
    /// A `uniform` prior on a parameter without finite bounds of finite width.
    #[error(
        "a uniform prior needs finite parameter bounds of finite width, got {}",
        describe_bounds(.bounds)
    )]
    UniformNeedsFiniteBounds {
        /// The bounds given (`None`: no bounds).
        bounds: Option<[f64; 2]>,
    },
    /// The part of the family's support inside the bounds is empty, or holds no
    /// probability mass representable in `f64`.
    #[error(
        "the {distribution} prior has no probability mass on [{lower}, {upper}], \
         the part of its support inside the parameter's bounds"
    )]
    ZeroMass {
        /// Family name as written in the study file.
        distribution: &'static str,
        /// Lower end of the intersected support.
        lower: f64,
        /// Upper end of the intersected support.
        upper: f64,
    },
    /// A probability outside `[0, 1]` (or NaN) passed to [`Prior::quantile`].
    #[error("probability must be in [0, 1], got {p}")]
    ProbabilityOutOfRange {
        /// The value given.
        p: f64,
    },
}

fn describe_bounds(bounds: &Option<[f64; 2]>) -> String {
    match bounds {
        None => "no bounds".to_string(),
        Some([lo, hi]) => format!("[{lo}, {hi}]"),
    }
}

/// A prior as written in the study file (unvalidated).
///
/// Deserializes from an inline table tagged by `distribution`; see the
/// [module docs](self) for the file form. Turn it into a usable [`Prior`] with
/// [`Prior::new`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "distribution", deny_unknown_fields)]
pub enum PriorSpec {
    /// Uniform on the parameter's bounds, which must be finite.
    #[serde(rename = "uniform")]
    Uniform {},
    /// Normal with the given mean and standard deviation.
    #[serde(rename = "normal")]
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation, > 0.
        sd: f64,
    },
    /// Lognormal: `ln x` is normal with mean `ln(median)` and standard deviation `sigma`.
    #[serde(rename = "lognormal")]
    LogNormal {
        /// Median of `x` (> 0); `ln(median)` is the mean of `ln x`.
        median: f64,
        /// Standard deviation of `ln x`, > 0.
        sigma: f64,
    },
    /// Normal(mean, sd) truncated to `[lower, upper]`.
    #[serde(rename = "truncated_normal")]
    TruncatedNormal {
        /// Mean of the untruncated normal.
        mean: f64,
        /// Standard deviation of the untruncated normal, > 0.
        sd: f64,
        /// Lower truncation limit; `None` (left out) means `-inf`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        lower: Option<f64>,
        /// Upper truncation limit; `None` (left out) means `+inf`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        upper: Option<f64>,
    },
    /// Half-normal on `[0, inf)`: the density of `|N(0, sd)|`.
    #[serde(rename = "half_normal")]
    HalfNormal {
        /// Scale: standard deviation of the underlying normal, > 0.
        sd: f64,
    },
}

impl PriorSpec {
    /// The family name as written after `distribution =` in the study file.
    pub fn name(&self) -> &'static str {
        match self {
            PriorSpec::Uniform {} => "uniform",
            PriorSpec::Normal { .. } => "normal",
            PriorSpec::LogNormal { .. } => "lognormal",
            PriorSpec::TruncatedNormal { .. } => "truncated_normal",
            PriorSpec::HalfNormal { .. } => "half_normal",
        }
    }
}

/// A validated prior: a spec combined with the parameter's bounds.
///
/// See the [module docs](self) for how the bounds combine with the spec.
#[derive(Debug, Clone, PartialEq)]
pub struct Prior {
    spec: PriorSpec,
    bounds: Option<[f64; 2]>,
    lower: f64,
    upper: f64,
    shape: Shape,
    mass_within_bounds: f64,
}

#[derive(Debug, Clone, PartialEq)]
enum Shape {
    /// Uniform on `[lower, upper]`; `ln_width = ln(upper - lower)`.
    Uniform { ln_width: f64 },
    /// `x = mu + sigma z`, z a truncated standard normal.
    Normal(Gauss),
    /// `ln x = mu + sigma z`, z a truncated standard normal.
    LogNormal(Gauss),
}

/// A normal `mu + sigma z` with `z` a standard normal truncated to `[alpha, beta]`.
#[derive(Debug, Clone, PartialEq)]
struct Gauss {
    mu: f64,
    sigma: f64,
    trunc: TruncStd,
    /// `ln(sqrt(2 pi)) + ln(sigma) + ln(mass)`: the density's normalizing term.
    ln_norm: f64,
}

impl Gauss {
    /// `lo < hi` are the truncation limits of `v = mu + sigma z` and `width` is
    /// `hi - lo` computed without cancellation (it matters only for narrow windows).
    fn new(mu: f64, sigma: f64, lo: f64, hi: f64, width: f64) -> Option<Gauss> {
        let trunc = TruncStd::new((lo - mu) / sigma, (hi - mu) / sigma, width / sigma)?;
        Some(Gauss {
            mu,
            sigma,
            ln_norm: LN_SQRT_2PI + sigma.ln() + trunc.mass.ln(),
            trunc,
        })
    }

    /// ln density of the underlying variable `v = mu + sigma z` (x or ln x).
    fn ln_pdf_v(&self, v: f64) -> f64 {
        let z = (v - self.mu) / self.sigma;
        -0.5 * z * z - self.ln_norm
    }

    fn v_of_z(&self, z: f64) -> f64 {
        self.mu + self.sigma * z
    }
}

impl Prior {
    /// Validates `spec` and combines it with the parameter's `bounds`.
    ///
    /// `bounds` is the closed interval `[lower, upper]` the parameter is confined to
    /// (`None`: unbounded; infinite ends allowed). The result's support is the family's
    /// support intersected with the bounds, and its density is renormalized there (see
    /// the [module docs](self)).
    ///
    /// # Errors
    /// [`PriorError`] naming the field and value: a non-finite `mean`, `median`, `sd`
    /// or `sigma`; `sd`, `sigma` or `median` not > 0; a NaN truncation limit or
    /// `lower >= upper`; invalid bounds; `uniform` without finite bounds; or a support
    /// with no probability mass.
    ///
    /// ```
    /// use beadfit_infer::prior::{Prior, PriorSpec};
    /// let spec = PriorSpec::Normal { mean: 1.29, sd: 0.11 };
    /// let prior = Prior::new(spec, Some([1.0, 1.6])).unwrap();
    /// assert_eq!(prior.support(), (1.0, 1.6));
    /// assert!(prior.ln_pdf(0.9).is_infinite());
    /// ```
    pub fn new(spec: PriorSpec, bounds: Option<[f64; 2]>) -> Result<Prior, PriorError> {
        let (blo, bhi) = match bounds {
            None => (f64::NEG_INFINITY, f64::INFINITY),
            Some([lo, hi]) => {
                // `!(lo < hi)` is also true when either is NaN.
                if lo.is_nan() || hi.is_nan() || lo >= hi {
                    return Err(PriorError::InvalidBounds {
                        lower: lo,
                        upper: hi,
                    });
                }
                (lo, hi)
            }
        };
        let name = spec.name();
        let zero_mass = |lower: f64, upper: f64| PriorError::ZeroMass {
            distribution: name,
            lower,
            upper,
        };
        let (lower, upper, shape, mass_within_bounds) = match spec {
            PriorSpec::Uniform {} => {
                let width = bhi - blo;
                if bounds.is_none() || !blo.is_finite() || !bhi.is_finite() || !width.is_finite() {
                    return Err(PriorError::UniformNeedsFiniteBounds { bounds });
                }
                (
                    blo,
                    bhi,
                    Shape::Uniform {
                        ln_width: width.ln(),
                    },
                    1.0,
                )
            }
            PriorSpec::Normal { mean, sd } => {
                finite("mean", mean)?;
                positive("sd", sd)?;
                let g =
                    Gauss::new(mean, sd, blo, bhi, bhi - blo).ok_or_else(|| zero_mass(blo, bhi))?;
                let m = g.trunc.mass;
                (blo, bhi, Shape::Normal(g), m)
            }
            PriorSpec::TruncatedNormal {
                mean,
                sd,
                lower,
                upper,
            } => {
                finite("mean", mean)?;
                positive("sd", sd)?;
                let tlo = lower.unwrap_or(f64::NEG_INFINITY);
                let thi = upper.unwrap_or(f64::INFINITY);
                if tlo.is_nan() {
                    return Err(PriorError::NotANumber { field: "lower" });
                }
                if thi.is_nan() {
                    return Err(PriorError::NotANumber { field: "upper" });
                }
                if tlo >= thi {
                    return Err(PriorError::EmptyTruncation {
                        lower: tlo,
                        upper: thi,
                    });
                }
                let (lo, hi) = (tlo.max(blo), thi.min(bhi));
                let g = Gauss::new(mean, sd, lo, hi, hi - lo).ok_or_else(|| zero_mass(lo, hi))?;
                let own = std_mass((tlo - mean) / sd, (thi - mean) / sd, (thi - tlo) / sd);
                let m = g.trunc.mass / own;
                (lo, hi, Shape::Normal(g), m)
            }
            PriorSpec::HalfNormal { sd } => {
                positive("sd", sd)?;
                let (lo, hi) = (blo.max(0.0), bhi);
                let g = Gauss::new(0.0, sd, lo, hi, hi - lo).ok_or_else(|| zero_mass(lo, hi))?;
                let m = g.trunc.mass / 0.5;
                (lo, hi, Shape::Normal(g), m)
            }
            PriorSpec::LogNormal { median, sigma } => {
                positive("median", median)?;
                positive("sigma", sigma)?;
                let (lo, hi) = (blo.max(0.0), bhi);
                // ln(0) = -inf, so a lower end at 0 is no truncation in ln-space.
                let ln_width = if lo > 0.0 {
                    ((hi - lo) / lo).ln_1p()
                } else {
                    f64::INFINITY
                };
                let g = Gauss::new(median.ln(), sigma, lo.ln(), hi.ln(), ln_width)
                    .ok_or_else(|| zero_mass(lo, hi))?;
                let m = g.trunc.mass;
                (lo, hi, Shape::LogNormal(g), m)
            }
        };
        Ok(Prior {
            spec,
            bounds,
            lower,
            upper,
            shape,
            mass_within_bounds,
        })
    }

    /// The spec this prior was built from.
    pub fn spec(&self) -> &PriorSpec {
        &self.spec
    }

    /// The parameter bounds this prior was built with.
    pub fn bounds(&self) -> Option<[f64; 2]> {
        self.bounds
    }

    /// The support `(lower, upper)`: the family's support intersected with the bounds.
    ///
    /// Ends may be infinite. The density is finite at a finite end, except for the
    /// lognormal at 0.
    pub fn support(&self) -> (f64, f64) {
        (self.lower, self.upper)
    }

    /// Probability that a draw from the spec's own distribution (ignoring the
    /// parameter's bounds) falls inside the bounds; 1 for `uniform` and for a prior
    /// whose bounds cut nothing off. A small value usually means a prior and bounds
    /// that disagree.
    pub fn mass_within_bounds(&self) -> f64 {
        self.mass_within_bounds
    }

    /// Natural log of the normalized density at `x`.
    ///
    /// Returns `-inf` outside the support and NaN for a NaN `x`.
    pub fn ln_pdf(&self, x: f64) -> f64 {
        if x.is_nan() {
            return f64::NAN;
        }
        if x < self.lower || x > self.upper {
            return f64::NEG_INFINITY;
        }
        match &self.shape {
            Shape::Uniform { ln_width } => -ln_width,
            Shape::Normal(g) => g.ln_pdf_v(x),
            Shape::LogNormal(g) => {
                if x <= 0.0 {
                    return f64::NEG_INFINITY;
                }
                let l = x.ln();
                g.ln_pdf_v(l) - l
            }
        }
    }

    /// Derivative of [`ln_pdf`](Self::ln_pdf) with respect to `x` (for gradient-based
    /// samplers). Defined inside the support (one-sided at a finite end); NaN outside
    /// it and at the lognormal's `x = 0`.
    pub fn grad_ln_pdf(&self, x: f64) -> f64 {
        if x.is_nan() || x < self.lower || x > self.upper {
            return f64::NAN;
        }
        match &self.shape {
            Shape::Uniform { .. } => 0.0,
            Shape::Normal(g) => -(x - g.mu) / (g.sigma * g.sigma),
            Shape::LogNormal(g) => {
                if x <= 0.0 {
                    return f64::NAN;
                }
                -((x.ln() - g.mu) / (g.sigma * g.sigma) + 1.0) / x
            }
        }
    }

    /// The `p`-quantile: the `x` with `P(X <= x) = p`.
    ///
    /// `quantile(0)` and `quantile(1)` are the ends of the support (possibly infinite).
    ///
    /// # Errors
    /// [`PriorError::ProbabilityOutOfRange`] if `p` is outside `[0, 1]` or NaN.
    pub fn quantile(&self, p: f64) -> Result<f64, PriorError> {
        if !(0.0..=1.0).contains(&p) {
            return Err(PriorError::ProbabilityOutOfRange { p });
        }
        Ok(self.quantile_unchecked(p))
    }

    /// Quantile for `p` already known to lie in `[0, 1]`.
    fn quantile_unchecked(&self, p: f64) -> f64 {
        match &self.shape {
            Shape::Uniform { .. } => self.clamp(self.lower + p * (self.upper - self.lower)),
            Shape::Normal(g) => self.clamp(g.v_of_z(g.trunc.quantile(p))),
            Shape::LogNormal(g) => self.clamp(g.v_of_z(g.trunc.quantile(p)).exp()),
        }
    }

    /// The median, `quantile(0.5)`.
    pub fn median(&self) -> f64 {
        self.quantile_unchecked(0.5)
    }

    /// The mean, or `None` where it is not finite in `f64` (a lognormal with a huge
    /// `sigma` overflows) or cannot be computed reliably.
    pub fn mean(&self) -> Option<f64> {
        let m = match &self.shape {
            Shape::Uniform { .. } => 0.5 * (self.lower + self.upper),
            Shape::Normal(g) => g.mu + g.sigma * g.trunc.moments().0,
            Shape::LogNormal(g) => lognormal_raw_moment(g, 1.0)?,
        };
        m.is_finite().then_some(m)
    }

    /// The standard deviation, or `None` where it is not finite in `f64` or cannot be
    /// computed reliably (see [`mean`](Self::mean)).
    pub fn sd(&self) -> Option<f64> {
        let v = match &self.shape {
            Shape::Uniform { .. } => {
                let w = self.upper - self.lower;
                w * w / 12.0
            }
            Shape::Normal(g) => g.sigma * g.sigma * g.trunc.moments().1,
            Shape::LogNormal(g) => lognormal_variance(g)?,
        };
        (v.is_finite() && v > 0.0).then(|| v.sqrt())
    }

    /// One exact draw from the prior, always inside [`support`](Self::support) (and
    /// strictly positive for a lognormal).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        match &self.shape {
            Shape::Uniform { .. } => {
                let u: f64 = rng.random();
                self.clamp(self.lower + u * (self.upper - self.lower))
            }
            Shape::Normal(g) => self.clamp(g.v_of_z(g.trunc.sample(rng))),
            Shape::LogNormal(g) => {
                let x = g.v_of_z(g.trunc.sample(rng)).exp();
                x.clamp(self.lower.max(f64::MIN_POSITIVE), self.upper)
            }
        }
    }

    fn clamp(&self, x: f64) -> f64 {
        // lower < upper and neither is NaN (checked in `new`), so `clamp` cannot panic.
        x.clamp(self.lower, self.upper)
    }
}

impl Distribution<f64> for Prior {
    fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        Prior::sample(self, rng)
    }
}

fn finite(field: &'static str, value: f64) -> Result<(), PriorError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(PriorError::NonFinite { field, value })
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), PriorError> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(PriorError::NotPositive { field, value })
    }
}

/// `E[X^k]` of a (truncated) lognormal, computed in logs:
/// `exp(k mu + k^2 sigma^2 / 2) * M(alpha - k sigma, beta - k sigma) / M(alpha, beta)`,
/// with `M` the standard normal mass of an interval. Returns `(ln E[X^k], ln M_k)`.
fn lognormal_ln_raw_moment(g: &Gauss, k: f64) -> Option<(f64, f64)> {
    let t = &g.trunc;
    let shifted = std_mass(t.alpha - k * g.sigma, t.beta - k * g.sigma, t.width);
    if shifted.is_nan() || shifted <= 0.0 {
        return None;
    }
    let ln_shifted = shifted.ln();
    let ln_m = k * g.mu + 0.5 * k * k * g.sigma * g.sigma + ln_shifted - t.mass.ln();
    ln_m.is_finite().then_some((ln_m, ln_shifted))
}

fn lognormal_raw_moment(g: &Gauss, k: f64) -> Option<f64> {
    let m = lognormal_ln_raw_moment(g, k)?.0.exp();
    m.is_finite().then_some(m)
}

/// `Var X = E[X]^2 * expm1(sigma^2 + ln M_2 + ln M_0 - 2 ln M_1)`, which avoids the
/// cancellation of `E[X^2] - E[X]^2`.
fn lognormal_variance(g: &Gauss) -> Option<f64> {
    let (ln_m1, ln_mass1) = lognormal_ln_raw_moment(g, 1.0)?;
    let (_, ln_mass2) = lognormal_ln_raw_moment(g, 2.0)?;
    let arg = g.sigma * g.sigma + ln_mass2 + g.trunc.mass.ln() - 2.0 * ln_mass1;
    Some((2.0 * ln_m1).exp() * arg.exp_m1())
}

/// A standard normal truncated to `[alpha, beta]` (ends may be infinite).
#[derive(Debug, Clone, PartialEq)]
struct TruncStd {
    alpha: f64,
    beta: f64,
    /// `beta - alpha`, computed from the unstandardized limits without cancellation.
    width: f64,
    /// `Phi(beta) - Phi(alpha)` by quadrature: accurate to rounding everywhere.
    mass: f64,
    /// `Phi(alpha)` and `1 - Phi(beta)` (through statrs's `erfc`), for inversion.
    cdf_alpha: f64,
    sf_beta: f64,
    /// The window holds under 10 % of the tail beyond its nearer end, so a CDF
    /// difference would lose digits: quantiles use Newton's method on the quadrature
    /// CDF instead.
    narrow: bool,
}

impl TruncStd {
    /// `None` if the interval is empty or its mass is not a normal positive `f64`.
    fn new(alpha: f64, beta: f64, width: f64) -> Option<TruncStd> {
        if alpha.is_nan() || beta.is_nan() || alpha >= beta {
            return None;
        }
        let width = if width.is_finite() && width > 0.0 {
            width
        } else {
            beta - alpha
        };
        let mass = std_mass(alpha, beta, width);
        if mass.is_nan() || mass < f64::MIN_POSITIVE {
            return None;
        }
        let reference = if alpha >= 0.0 {
            std_sf(alpha)
        } else if beta <= 0.0 {
            std_cdf(beta)
        } else {
            1.0
        };
        Some(TruncStd {
            alpha,
            beta,
            width,
            mass,
            cdf_alpha: std_cdf(alpha),
            sf_beta: std_sf(beta),
            narrow: mass < 0.1 * reference,
        })
    }

    /// Quantile by inversion of the CDF.
    fn quantile(&self, p: f64) -> f64 {
        if p <= 0.0 {
            return self.alpha;
        }
        if p >= 1.0 {
            return self.beta;
        }
        if self.narrow {
            return self.narrow_quantile(p);
        }
        // Invert on whichever side of the mode the CDF is small, through erfc.
        let below = self.cdf_alpha + p * self.mass;
        let z = if below <= 0.5 {
            -SQRT_2 * erfc_inv(2.0 * below)
        } else {
            let above = self.sf_beta + (1.0 - p) * self.mass;
            SQRT_2 * erfc_inv(2.0 * above)
        };
        z.clamp(self.alpha, self.beta)
    }

    /// Newton's method on `F(z) = (1/mass) * integral of phi from alpha to z = p`, with
    /// the integral by Gauss-Legendre. The density varies by under ~25 % across a
    /// narrow window, so four steps from the linear guess reach rounding level.
    fn narrow_quantile(&self, p: f64) -> f64 {
        let mut t = p * self.width;
        for _ in 0..4 {
            let f = gl5(phi, self.alpha, t) / self.mass - p;
            let slope = phi(self.alpha + t) / self.mass;
            t = (t - f / slope).clamp(0.0, self.width);
        }
        (self.alpha + t).clamp(self.alpha, self.beta)
    }

    fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        if self.alpha == f64::NEG_INFINITY && self.beta == f64::INFINITY {
            rng.sample(StandardNormal)
        } else if self.alpha == 0.0 && self.beta == f64::INFINITY {
            let z: f64 = rng.sample(StandardNormal);
            z.abs()
        } else {
            // Open01 never returns 0 or 1, so the quantile is never an infinite end.
            let u: f64 = rng.sample(Open01);
            self.quantile(u)
        }
    }

    /// Mean and variance, by quadrature (the closed forms in terms of the CDF amplify
    /// its rounding error by about `alpha^4` in a tail).
    fn moments(&self) -> (f64, f64) {
        let mean = std_integral(|z| z, self.alpha, self.beta, self.width) / self.mass;
        let var = std_integral(
            |z| (z - mean) * (z - mean),
            self.alpha,
            self.beta,
            self.width,
        ) / self.mass;
        (mean, var)
    }
}

/// Standard normal density (0 at infinite arguments).
fn phi(z: f64) -> f64 {
    (-0.5 * z * z - LN_SQRT_2PI).exp()
}

fn std_cdf(z: f64) -> f64 {
    0.5 * erfc(-z / SQRT_2)
}

fn std_sf(z: f64) -> f64 {
    0.5 * erfc(z / SQRT_2)
}

/// Standard normal mass of `[a, b]`; `w = b - a` computed without cancellation.
fn std_mass(a: f64, b: f64, w: f64) -> f64 {
    if a.is_nan() || b.is_nan() || a >= b {
        return 0.0;
    }
    std_integral(|_| 1.0, a, b, w)
}

/// `integral of g(z) phi(z) dz` over `[a, b]` for a slowly varying `g` (polynomial of
/// low degree), by 64-panel Gauss-Legendre over the part of `[a, b]` where `phi` is
/// within `e^-40` of its maximum on `[a, b]`: the rest holds under 1e-17 of the mass.
///
/// In a tail (`a >= 0`) the density falls by `e^-40` at `a + t*`,
/// `a t* + t*^2 / 2 = 40`; each panel then spans at most a factor `e^-0.63`, where
/// 5-point Gauss-Legendre is exact to rounding. Quadrature rather than `erfc`
/// differences keeps the mass accurate in tails and narrow windows alike (and
/// independent of statrs 0.19's `erfc`, which is good only to about 1e-10 relative; see
/// the `statrs_erfc_accuracy` test).
fn std_integral(g: impl Fn(f64) -> f64, a: f64, b: f64, w: f64) -> f64 {
    const PANELS: usize = 64;
    let reach = |edge: f64| -edge + (edge * edge + 80.0).sqrt();
    let (lo, hi) = if a >= 0.0 {
        (a, b.min(a + reach(a)))
    } else if b <= 0.0 {
        (a.max(b - reach(-b)), b)
    } else {
        let r = reach(0.0);
        (a.max(-r), b.min(r))
    };
    // Keep the cancellation-free width when the whole window is integrated.
    let len = if lo == a && hi == b && w.is_finite() {
        w
    } else {
        hi - lo
    };
    let panel = len / PANELS as f64;
    (0..PANELS)
        .map(|i| gl5(|z| g(z) * phi(z), lo + i as f64 * panel, panel))
        .sum()
}

/// 5-point Gauss-Legendre quadrature of `f` over `[a, a + w]`, `w` finite.
fn gl5(f: impl Fn(f64) -> f64, a: f64, w: f64) -> f64 {
    const NODES: [f64; 5] = [
        0.0,
        0.538_469_310_105_683_1,
        -0.538_469_310_105_683_1,
        0.906_179_845_938_664,
        -0.906_179_845_938_664,
    ];
    const WEIGHTS: [f64; 5] = [
        0.568_888_888_888_888_9,
        0.478_628_670_499_366_47,
        0.478_628_670_499_366_47,
        0.236_926_885_056_189_08,
        0.236_926_885_056_189_08,
    ];
    let half = 0.5 * w;
    let mid = a + half;
    half * NODES
        .iter()
        .zip(WEIGHTS)
        .map(|(&t, w)| w * f(mid + half * t))
        .sum::<f64>()
}

#[cfg(test)]
mod tests;
