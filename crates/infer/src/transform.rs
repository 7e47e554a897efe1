//! Unconstrained parameterizations of calibrated parameters.
//!
//! Calibration (optimizers, the MCMC sampler) works on an internal vector `y` in
//! `R^n`; the model sees the external, physical vector `x`. Each parameter has a
//! [`Transform`] `x = x(y)` that maps the whole real line onto the parameter's open
//! domain, and a [`ParameterSpace`] holds one per parameter.
//!
//! # Change of variables
//!
//! A density `p_x` on `x` becomes, in `y`,
//!
//! ```text
//! ln p_y(y) = ln p_x(x(y)) + ln |dx/dy|
//! ```
//!
//! and [`Transform::ln_abs_det_jacobian`] is the second term (for a `ParameterSpace`,
//! the sum over parameters, the Jacobian being diagonal).
//!
//! # The transforms
//!
//! | variant | domain of x | `y = ` | `x = ` | `ln|dx/dy|` |
//! |---|---|---|---|---|
//! | `Affine { centre c, scale s }` | (-inf, inf) | `(x - c) / s` | `c + s y` | `ln s` |
//! | `Log` | (0, inf) | `ln x` | `e^y` | `y` |
//! | `LowerLog { lower a }` | (a, inf) | `ln(x - a)` | `a + e^y` | `y` |
//! | `UpperLog { upper b }` | (-inf, b) | `ln(b - x)` | `b - e^y` | `y` |
//! | `ScaledLogit { lower a, upper b }` | (a, b) | `logit((x - a)/(b - a))` | `a + (b - a) σ(y)` | `ln(b - a) + ln σ(y) + ln σ(-y)` |
//! | `LogLogit { lower a, upper b }` | (a, b), 0 < a | `logit(ln(x/a) / ln(b/a))` | `a (b/a)^σ(y)` | `ln x + ln ln(b/a) + ln σ(y) + ln σ(-y)` |
//!
//! with `σ(y) = 1 / (1 + e^-y)`. Every formula is evaluated in a form that keeps
//! relative accuracy next to either bound (`ln(x - a) - ln(b - x)` rather than the
//! logit of a rounded ratio; `x = b - (b - a) σ(-y)` for `y > 0`).
//!
//! # Choosing a transform
//!
//! [`Transform::choose`] picks one from the parameter's bounds and its [`Scaling`]:
//!
//! * [`Scaling::Linear`] (most parameters): bounds `(a, b)` finite → `ScaledLogit`;
//!   `(a, inf)` → `LowerLog`; `(-inf, b)` → `UpperLog`; unbounded → `Affine` centred
//!   and scaled by the [`ScaleHint`], so that `y` is of order 1.
//! * [`Scaling::Log`] (strictly positive parameters that span decades, such as
//!   moduli): unbounded above with lower bound 0 (or none) → `Log`; `(a, inf)` with
//!   `a > 0` → `LowerLog`; `(0, b)` → `ScaledLogit` (which is `ln x - ln(b - x)`,
//!   logarithmic at small x); `(a, b)` with `a > 0` → `LogLogit`, a logit in `ln x`. A
//!   negative lower bound is refused.
//!
//! [`Transform::for_prior`] applies the same rule to a prior's support (the bounds
//! intersected with the family's support: a lognormal's is `(0, inf)`), with the
//! prior's median and standard deviation as the scale hint.
//!
//! # Boundaries
//!
//! The domain is the *open* interval: [`Transform::to_internal`] refuses `x` at a bound
//! (it would map to `±inf`), outside the domain, or NaN, with
//! [`TransformError::OutsideDomain`]. [`Transform::to_external`] is total: `y = ±inf`
//! maps to the bound (the limit), NaN to NaN, and a very large `|y|` (beyond about 37
//! for the logits, 709 for the logs) may round to the bound itself or overflow to
//! `inf`, which a prior treats as its closed support's end or as outside.

use crate::prior::Prior;
use serde::Serialize;

/// Errors from building or applying transforms.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    /// Bounds that are not an interval `lower < upper` (NaN, reversed, equal), or whose
    /// width overflows where a finite width is needed.
    #[error("transform bounds must satisfy lower < upper with a finite width where both are finite, got [{lower}, {upper}]")]
    InvalidBounds {
        /// Lower bound given.
        lower: f64,
        /// Upper bound given.
        upper: f64,
    },
    /// [`Scaling::Log`] for a parameter whose lower bound is negative.
    #[error("a log-scaled parameter must be positive, but its lower bound is {lower}")]
    LogNeedsPositive {
        /// Lower bound given.
        lower: f64,
    },
    /// A scale hint with a non-finite centre or a scale that is not finite and > 0.
    #[error("scale hint needs a finite centre and a finite scale > 0, got centre = {centre}, scale = {scale}")]
    InvalidScaleHint {
        /// Centre given.
        centre: f64,
        /// Scale given.
        scale: f64,
    },
    /// An external value outside the transform's open domain (at a bound, beyond it,
    /// infinite or NaN).
    #[error("value {x} is outside the open domain ({lower}, {upper}) of the transform")]
    OutsideDomain {
        /// The value given.
        x: f64,
        /// Lower end of the domain.
        lower: f64,
        /// Upper end of the domain.
        upper: f64,
    },
    /// A vector whose length differs from the number of parameters.
    #[error("expected a vector of {expected} parameters, got {found}")]
    DimensionMismatch {
        /// Number of parameters in the space.
        expected: usize,
        /// Length of the vector given.
        found: usize,
    },
    /// An error about one parameter of a [`ParameterSpace`] (0-based index); the
    /// cause is the error's `source`.
    #[error("parameter {index}")]
    InParameter {
        /// 0-based index of the parameter.
        index: usize,
        /// What went wrong with it.
        #[source]
        source: Box<TransformError>,
    },
}

/// How a parameter varies: the kind of parameter, for [`Transform::choose`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Scaling {
    /// Varies on a linear scale (velocities, damping coefficients, offsets).
    Linear,
    /// Strictly positive and spans decades (moduli): transformed through `ln x`.
    Log,
}

/// Typical value and spread of a parameter, used to centre and scale an unbounded
/// linear parameter so that its internal value is of order 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScaleHint {
    centre: f64,
    scale: f64,
}

impl ScaleHint {
    /// A hint with the given centre (finite) and scale (finite, > 0).
    ///
    /// # Errors
    /// [`TransformError::InvalidScaleHint`] otherwise.
    pub fn new(centre: f64, scale: f64) -> Result<ScaleHint, TransformError> {
        if centre.is_finite() && scale.is_finite() && scale > 0.0 {
            Ok(ScaleHint { centre, scale })
        } else {
            Err(TransformError::InvalidScaleHint { centre, scale })
        }
    }

    /// The prior's median as centre and its standard deviation as scale (or, where the
    /// sd is not finite, the interquartile range / 1.349, the sd of a normal with that
    /// range).
    ///
    /// # Errors
    /// [`TransformError::InvalidScaleHint`] if neither gives a finite positive scale.
    pub fn from_prior(prior: &Prior) -> Result<ScaleHint, TransformError> {
        let centre = prior.median();
        let scale = match prior.sd() {
            Some(sd) if sd > 0.0 => sd,
            _ => {
                let q = |p| prior.quantile(p).unwrap_or(f64::NAN);
                (q(0.75) - q(0.25)) / 1.349
            }
        };
        ScaleHint::new(centre, scale)
    }

    /// Typical value.
    pub fn centre(&self) -> f64 {
        self.centre
    }

    /// Typical spread, > 0.
    pub fn scale(&self) -> f64 {
        self.scale
    }
}

/// A smooth increasing (or, for `UpperLog`, decreasing) bijection from the real line
/// onto a parameter's open domain; see the [module docs](self) for the formulas.
///
/// Build with the validating constructors ([`Transform::choose`],
/// [`Transform::scaled_logit`], ...); a variant written out by hand must satisfy the
/// same conditions (the methods assume them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "transform", rename_all = "snake_case")]
pub enum Transform {
    /// `x = centre + scale * y` on the whole line; `scale > 0`.
    Affine {
        /// Value of x at y = 0.
        centre: f64,
        /// dx/dy, finite and > 0.
        scale: f64,
    },
    /// `x = e^y` on `(0, inf)`.
    Log,
    /// `x = lower + e^y` on `(lower, inf)`; `lower` finite.
    LowerLog {
        /// Lower end of the domain.
        lower: f64,
    },
    /// `x = upper - e^y` on `(-inf, upper)`; `upper` finite.
    UpperLog {
        /// Upper end of the domain.
        upper: f64,
    },
    /// `x = lower + (upper - lower) σ(y)` on `(lower, upper)`; both finite, finite width.
    ScaledLogit {
        /// Lower end of the domain.
        lower: f64,
        /// Upper end of the domain.
        upper: f64,
    },
    /// `ln x = ln lower + ln(upper / lower) σ(y)` on `(lower, upper)`;
    /// `0 < lower < upper < inf`.
    LogLogit {
        /// Lower end of the domain, > 0.
        lower: f64,
        /// Upper end of the domain.
        upper: f64,
    },
}

impl Transform {
    /// Chooses the transform for a parameter from its bounds (`None`: unbounded; a
    /// closed `[lower, upper]`, infinite ends allowed) and its scaling, by the rule in
    /// the [module docs](self). `hint` centres and scales the unbounded linear case and
    /// is otherwise unused.
    ///
    /// # Errors
    /// [`TransformError::InvalidBounds`] for bounds that are not an interval,
    /// [`TransformError::LogNeedsPositive`] for a log-scaled parameter with a negative
    /// (or `-inf`) lower bound.
    ///
    /// ```
    /// use beadfit_infer::transform::{ScaleHint, Scaling, Transform};
    /// let hint = ScaleHint::new(1.0e9, 5.0e8).unwrap();
    /// let t = Transform::choose(Some([1.0e8, 1.0e11]), Scaling::Log, hint).unwrap();
    /// assert_eq!(t, Transform::LogLogit { lower: 1.0e8, upper: 1.0e11 });
    /// let y = t.to_internal(1.0e9).unwrap();
    /// assert!((t.to_external(y) / 1.0e9 - 1.0).abs() < 1e-12);
    /// ```
    pub fn choose(
        bounds: Option<[f64; 2]>,
        scaling: Scaling,
        hint: ScaleHint,
    ) -> Result<Transform, TransformError> {
        let [lo, hi] = bounds.unwrap_or(match scaling {
            Scaling::Linear => [f64::NEG_INFINITY, f64::INFINITY],
            Scaling::Log => [0.0, f64::INFINITY],
        });
        check_interval(lo, hi)?;
        match scaling {
            Scaling::Linear => match (lo.is_finite(), hi.is_finite()) {
                (false, false) => Transform::affine(hint.centre, hint.scale),
                (true, false) => Transform::lower_log(lo),
                (false, true) => Transform::upper_log(hi),
                (true, true) => Transform::scaled_logit(lo, hi),
            },
            Scaling::Log => {
                if lo < 0.0 {
                    return Err(TransformError::LogNeedsPositive { lower: lo });
                }
                match (lo > 0.0, hi.is_finite()) {
                    (false, false) => Ok(Transform::Log),
                    (true, false) => Transform::lower_log(lo),
                    (false, true) => Transform::scaled_logit(0.0, hi),
                    (true, true) => Transform::log_logit(lo, hi),
                }
            }
        }
    }

    /// [`Transform::choose`] applied to the prior's support (see
    /// [`Prior::support`]), with [`ScaleHint::from_prior`] as the hint.
    ///
    /// # Errors
    /// As [`Transform::choose`] and [`ScaleHint::from_prior`].
    pub fn for_prior(prior: &Prior, scaling: Scaling) -> Result<Transform, TransformError> {
        let (lo, hi) = prior.support();
        Transform::choose(Some([lo, hi]), scaling, ScaleHint::from_prior(prior)?)
    }

    /// `x = centre + scale * y`.
    ///
    /// # Errors
    /// [`TransformError::InvalidScaleHint`] unless `centre` is finite and `scale` finite
    /// and > 0.
    pub fn affine(centre: f64, scale: f64) -> Result<Transform, TransformError> {
        ScaleHint::new(centre, scale)?;
        Ok(Transform::Affine { centre, scale })
    }

    /// `x = lower + e^y`.
    ///
    /// # Errors
    /// [`TransformError::InvalidBounds`] unless `lower` is finite.
    pub fn lower_log(lower: f64) -> Result<Transform, TransformError> {
        if lower.is_finite() {
            Ok(Transform::LowerLog { lower })
        } else {
            Err(TransformError::InvalidBounds {
                lower,
                upper: f64::INFINITY,
            })
        }
    }

    /// `x = upper - e^y`.
    ///
    /// # Errors
    /// [`TransformError::InvalidBounds`] unless `upper` is finite.
    pub fn upper_log(upper: f64) -> Result<Transform, TransformError> {
        if upper.is_finite() {
            Ok(Transform::UpperLog { upper })
        } else {
            Err(TransformError::InvalidBounds {
                lower: f64::NEG_INFINITY,
                upper,
            })
        }
    }

    /// `x = lower + (upper - lower) σ(y)`.
    ///
    /// # Errors
    /// [`TransformError::InvalidBounds`] unless both are finite, `lower < upper` and
    /// `upper - lower` is finite.
    pub fn scaled_logit(lower: f64, upper: f64) -> Result<Transform, TransformError> {
        check_interval(lower, upper)?;
        if !(upper - lower).is_finite() {
            return Err(TransformError::InvalidBounds { lower, upper });
        }
        Ok(Transform::ScaledLogit { lower, upper })
    }

    /// `ln x = ln lower + ln(upper / lower) σ(y)`.
    ///
    /// # Errors
    /// [`TransformError::InvalidBounds`] unless `lower < upper` are both finite, and
    /// [`TransformError::LogNeedsPositive`] unless `lower > 0`.
    pub fn log_logit(lower: f64, upper: f64) -> Result<Transform, TransformError> {
        check_interval(lower, upper)?;
        if !(lower.is_finite() && upper.is_finite()) {
            return Err(TransformError::InvalidBounds { lower, upper });
        }
        if lower <= 0.0 {
            return Err(TransformError::LogNeedsPositive { lower });
        }
        Ok(Transform::LogLogit { lower, upper })
    }

    /// Short name, as used in reports (`"scaled_logit"`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Transform::Affine { .. } => "affine",
            Transform::Log => "log",
            Transform::LowerLog { .. } => "lower_log",
            Transform::UpperLog { .. } => "upper_log",
            Transform::ScaledLogit { .. } => "scaled_logit",
            Transform::LogLogit { .. } => "log_logit",
        }
    }

    /// The open domain `(lower, upper)` of `x`.
    pub fn domain(&self) -> (f64, f64) {
        match *self {
            Transform::Affine { .. } => (f64::NEG_INFINITY, f64::INFINITY),
            Transform::Log => (0.0, f64::INFINITY),
            Transform::LowerLog { lower } => (lower, f64::INFINITY),
            Transform::UpperLog { upper } => (f64::NEG_INFINITY, upper),
            Transform::ScaledLogit { lower, upper } | Transform::LogLogit { lower, upper } => {
                (lower, upper)
            }
        }
    }

    /// External `x` to internal `y`.
    ///
    /// # Errors
    /// [`TransformError::OutsideDomain`] if `x` is not strictly inside the open domain
    /// (a bound itself, beyond it, infinite or NaN).
    pub fn to_internal(&self, x: f64) -> Result<f64, TransformError> {
        let (lower, upper) = self.domain();
        if !(x > lower && x < upper && x.is_finite()) {
            return Err(TransformError::OutsideDomain { x, lower, upper });
        }
        Ok(match *self {
            Transform::Affine { centre, scale } => (x - centre) / scale,
            Transform::Log => x.ln(),
            Transform::LowerLog { lower } => (x - lower).ln(),
            Transform::UpperLog { upper } => (upper - x).ln(),
            Transform::ScaledLogit { lower, upper } => (x - lower).ln() - (upper - x).ln(),
            Transform::LogLogit { lower, upper } => {
                // ln(x / lower) and ln(upper / x), accurate next to either bound.
                let above = ((x - lower) / lower).ln_1p();
                let below = ((upper - x) / x).ln_1p();
                above.ln() - below.ln()
            }
        })
    }

    /// Internal `y` to external `x`. Total: `±inf` map to the domain's ends and NaN to
    /// NaN; see the [module docs](self) on rounding at large `|y|`.
    pub fn to_external(&self, y: f64) -> f64 {
        match *self {
            Transform::Affine { centre, scale } => centre + scale * y,
            Transform::Log => y.exp(),
            Transform::LowerLog { lower } => lower + y.exp(),
            Transform::UpperLog { upper } => upper - y.exp(),
            Transform::ScaledLogit { lower, upper } => {
                if y <= 0.0 {
                    lower + (upper - lower) * sigmoid(y)
                } else {
                    upper - (upper - lower) * sigmoid(-y)
                }
            }
            Transform::LogLogit { lower, upper } => {
                let span = ln_ratio(upper, lower);
                if y <= 0.0 {
                    lower * (span * sigmoid(y)).exp()
                } else {
                    upper * (-span * sigmoid(-y)).exp()
                }
            }
        }
    }

    /// `ln |dx/dy|` at `y`: the change-of-variables term of the log density in `y`.
    /// Finite for every finite `y` (no overflow at large `|y|`).
    pub fn ln_abs_det_jacobian(&self, y: f64) -> f64 {
        match *self {
            Transform::Affine { scale, .. } => scale.ln(),
            Transform::Log | Transform::LowerLog { .. } | Transform::UpperLog { .. } => y,
            Transform::ScaledLogit { lower, upper } => (upper - lower).ln() + ln_sigmoid_pair(y),
            Transform::LogLogit { lower, upper } => {
                let span = ln_ratio(upper, lower);
                let ln_x = lower.ln() + span * sigmoid(y);
                ln_x + span.ln() + ln_sigmoid_pair(y)
            }
        }
    }

    /// `dx/dy` at `y` (signed: negative for `UpperLog`).
    pub fn dx_dy(&self, y: f64) -> f64 {
        let magnitude = self.ln_abs_det_jacobian(y).exp();
        match self {
            Transform::UpperLog { .. } => -magnitude,
            _ => magnitude,
        }
    }

    /// `d/dy ln |dx/dy|`, for gradient-based samplers.
    pub fn grad_ln_abs_det_jacobian(&self, y: f64) -> f64 {
        match *self {
            Transform::Affine { .. } => 0.0,
            Transform::Log | Transform::LowerLog { .. } | Transform::UpperLog { .. } => 1.0,
            // d/dy [ln σ(y) + ln σ(-y)] = σ(-y) - σ(y).
            Transform::ScaledLogit { .. } => sigmoid(-y) - sigmoid(y),
            Transform::LogLogit { lower, upper } => {
                let span = ln_ratio(upper, lower);
                span * sigmoid(y) * sigmoid(-y) + sigmoid(-y) - sigmoid(y)
            }
        }
    }
}

fn check_interval(lower: f64, upper: f64) -> Result<(), TransformError> {
    if lower.is_nan() || upper.is_nan() || lower >= upper {
        Err(TransformError::InvalidBounds { lower, upper })
    } else {
        Ok(())
    }
}

/// `ln(upper / lower)` for `0 < lower < upper`, accurate when they are close.
fn ln_ratio(upper: f64, lower: f64) -> f64 {
    ((upper - lower) / lower).ln_1p()
}

/// Logistic function without overflow.
fn sigmoid(y: f64) -> f64 {
    if y >= 0.0 {
        1.0 / (1.0 + (-y).exp())
    } else {
        let e = y.exp();
        e / (1.0 + e)
    }
}

/// `ln σ(y) + ln σ(-y) = -|y| - 2 ln(1 + e^-|y|)`.
fn ln_sigmoid_pair(y: f64) -> f64 {
    let a = y.abs();
    -a - 2.0 * (-a).exp().ln_1p()
}

/// One [`Transform`] per calibrated parameter, applied componentwise.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParameterSpace {
    transforms: Vec<Transform>,
}

impl ParameterSpace {
    /// A space with the given transforms, in parameter order.
    pub fn new(transforms: Vec<Transform>) -> ParameterSpace {
        ParameterSpace { transforms }
    }

    /// One [`Transform::for_prior`] per `(prior, scaling)` pair, in order.
    ///
    /// # Errors
    /// [`TransformError::InParameter`] naming the first parameter whose transform could
    /// not be built.
    pub fn for_priors<'a>(
        params: impl IntoIterator<Item = (&'a Prior, Scaling)>,
    ) -> Result<ParameterSpace, TransformError> {
        let transforms = params
            .into_iter()
            .enumerate()
            .map(|(index, (prior, scaling))| {
                Transform::for_prior(prior, scaling).map_err(|e| in_parameter(index, e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ParameterSpace { transforms })
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.transforms.len()
    }

    /// The transforms, in parameter order.
    pub fn transforms(&self) -> &[Transform] {
        &self.transforms
    }

    /// Componentwise [`Transform::to_internal`].
    ///
    /// # Errors
    /// [`TransformError::DimensionMismatch`], or [`TransformError::InParameter`] around
    /// the first component outside its domain.
    pub fn to_internal(&self, x: &[f64]) -> Result<Vec<f64>, TransformError> {
        self.check_len(x.len())?;
        self.transforms
            .iter()
            .zip(x)
            .enumerate()
            .map(|(index, (t, &xi))| t.to_internal(xi).map_err(|e| in_parameter(index, e)))
            .collect()
    }

    /// Componentwise [`Transform::to_external`].
    ///
    /// # Errors
    /// [`TransformError::DimensionMismatch`].
    pub fn to_external(&self, y: &[f64]) -> Result<Vec<f64>, TransformError> {
        let mut x = vec![0.0; self.dim()];
        self.to_external_into(y, &mut x)?;
        Ok(x)
    }

    /// Componentwise [`Transform::to_external`] into a caller's buffer (no allocation,
    /// for inner loops).
    ///
    /// # Errors
    /// [`TransformError::DimensionMismatch`] if either slice has the wrong length.
    pub fn to_external_into(&self, y: &[f64], x: &mut [f64]) -> Result<(), TransformError> {
        self.check_len(y.len())?;
        self.check_len(x.len())?;
        for ((t, &yi), xi) in self.transforms.iter().zip(y).zip(x.iter_mut()) {
            *xi = t.to_external(yi);
        }
        Ok(())
    }

    /// `ln |det dx/dy|`: the sum of the components' [`Transform::ln_abs_det_jacobian`]
    /// (the Jacobian is diagonal).
    ///
    /// # Errors
    /// [`TransformError::DimensionMismatch`].
    pub fn ln_abs_det_jacobian(&self, y: &[f64]) -> Result<f64, TransformError> {
        self.check_len(y.len())?;
        Ok(self
            .transforms
            .iter()
            .zip(y)
            .map(|(t, &yi)| t.ln_abs_det_jacobian(yi))
            .sum())
    }

    /// The diagonal of the Jacobian `dx/dy`.
    ///
    /// # Errors
    /// [`TransformError::DimensionMismatch`].
    pub fn dx_dy(&self, y: &[f64]) -> Result<Vec<f64>, TransformError> {
        self.check_len(y.len())?;
        Ok(self
            .transforms
            .iter()
            .zip(y)
            .map(|(t, &yi)| t.dx_dy(yi))
            .collect())
    }

    /// Gradient of [`ParameterSpace::ln_abs_det_jacobian`] with respect to `y`.
    ///
    /// # Errors
    /// [`TransformError::DimensionMismatch`].
    pub fn grad_ln_abs_det_jacobian(&self, y: &[f64]) -> Result<Vec<f64>, TransformError> {
        self.check_len(y.len())?;
        Ok(self
            .transforms
            .iter()
            .zip(y)
            .map(|(t, &yi)| t.grad_ln_abs_det_jacobian(yi))
            .collect())
    }

    fn check_len(&self, found: usize) -> Result<(), TransformError> {
        if found == self.dim() {
            Ok(())
        } else {
            Err(TransformError::DimensionMismatch {
                expected: self.dim(),
                found,
            })
        }
    }
}

impl FromIterator<Transform> for ParameterSpace {
    fn from_iter<I: IntoIterator<Item = Transform>>(iter: I) -> Self {
        ParameterSpace::new(iter.into_iter().collect())
    }
}

fn in_parameter(index: usize, source: TransformError) -> TransformError {
    TransformError::InParameter {
        index,
        source: Box::new(source),
    }
}

#[cfg(test)]
mod tests;
