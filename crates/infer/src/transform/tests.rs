//! Tests for `transform`: the choice rule, round trips, Jacobians against finite
//! differences, the change of variables against a histogram, and boundaries.

use super::*;
use crate::prior::{Prior, PriorSpec};
use approx::assert_relative_eq;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::error::Error as _;

const INF: f64 = f64::INFINITY;

fn hint() -> ScaleHint {
    ScaleHint::new(1.5, 0.25).unwrap()
}

fn prior(spec: PriorSpec, bounds: Option<[f64; 2]>) -> Prior {
    Prior::new(spec, bounds).unwrap()
}

// ---------------------------------------------------------------- choice rule

#[test]
fn choose_follows_the_documented_rule() {
    use Scaling::{Linear, Log};
    let cases: [(Option<[f64; 2]>, Scaling, Transform); 12] = [
        (
            None,
            Linear,
            Transform::Affine {
                centre: 1.5,
                scale: 0.25,
            },
        ),
        (
            Some([-INF, INF]),
            Linear,
            Transform::Affine {
                centre: 1.5,
                scale: 0.25,
            },
        ),
        (Some([0.5, INF]), Linear, Transform::LowerLog { lower: 0.5 }),
        (
            Some([-INF, 2.0]),
            Linear,
            Transform::UpperLog { upper: 2.0 },
        ),
        (
            Some([0.0, 1.0]),
            Linear,
            Transform::ScaledLogit {
                lower: 0.0,
                upper: 1.0,
            },
        ),
        (None, Log, Transform::Log),
        (Some([0.0, INF]), Log, Transform::Log),
        (
            Some([1.0e6, INF]),
            Log,
            Transform::LowerLog { lower: 1.0e6 },
        ),
        (
            Some([0.0, 1.0e12]),
            Log,
            Transform::ScaledLogit {
                lower: 0.0,
                upper: 1.0e12,
            },
        ),
        (
            Some([1.0e8, 1.0e11]),
            Log,
            Transform::LogLogit {
                lower: 1.0e8,
                upper: 1.0e11,
            },
        ),
        (
            Some([-1.0, 1.0]),
            Linear,
            Transform::ScaledLogit {
                lower: -1.0,
                upper: 1.0,
            },
        ),
        (
            Some([-5.0, INF]),
            Linear,
            Transform::LowerLog { lower: -5.0 },
        ),
    ];
    for (bounds, scaling, expected) in cases {
        assert_eq!(
            Transform::choose(bounds, scaling, hint()).unwrap(),
            expected,
            "{bounds:?} {scaling:?}"
        );
    }
}

#[test]
fn choose_refuses_bad_bounds_and_negative_log_parameters() {
    for [lo, hi] in [[1.0, 0.0], [1.0, 1.0], [f64::NAN, 1.0], [0.0, f64::NAN]] {
        let e = Transform::choose(Some([lo, hi]), Scaling::Linear, hint()).unwrap_err();
        assert!(matches!(e, TransformError::InvalidBounds { .. }), "{e:?}");
    }
    for lo in [-1.0, -INF] {
        let e = Transform::choose(Some([lo, 10.0]), Scaling::Log, hint()).unwrap_err();
        assert_eq!(e, TransformError::LogNeedsPositive { lower: lo });
        assert!(e.to_string().contains(&lo.to_string()), "{e}");
    }
    let e = Transform::choose(Some([-1.0e308, 1.0e308]), Scaling::Linear, hint()).unwrap_err();
    assert!(matches!(e, TransformError::InvalidBounds { .. }));
}

#[test]
fn constructors_validate_their_arguments() {
    assert_eq!(
        Transform::affine(0.0, 0.0).unwrap_err(),
        TransformError::InvalidScaleHint {
            centre: 0.0,
            scale: 0.0
        }
    );
    assert!(Transform::affine(INF, 1.0).is_err());
    assert!(Transform::affine(0.0, -1.0).is_err());
    assert!(Transform::lower_log(-INF).is_err());
    assert!(Transform::upper_log(f64::NAN).is_err());
    assert!(Transform::scaled_logit(0.0, INF).is_err());
    assert!(Transform::log_logit(1.0, INF).is_err());
    assert_eq!(
        Transform::log_logit(0.0, 1.0).unwrap_err(),
        TransformError::LogNeedsPositive { lower: 0.0 }
    );
    assert!(ScaleHint::new(f64::NAN, 1.0).is_err());
    let e = ScaleHint::new(1.0, INF).unwrap_err();
    assert!(e.to_string().contains("scale = inf"), "{e}");
}

#[test]
fn for_prior_uses_the_prior_support_and_its_median_and_sd() {
    let cases = [
        (
            prior(
                PriorSpec::LogNormal {
                    median: 1.0e9,
                    sigma: 1.0,
                },
                None,
            ),
            Scaling::Log,
            Transform::Log,
        ),
        (
            prior(
                PriorSpec::Normal {
                    mean: 1.29,
                    sd: 0.11,
                },
                None,
            ),
            Scaling::Linear,
            Transform::Affine {
                centre: 1.29,
                scale: 0.11,
            },
        ),
        (
            prior(
                PriorSpec::TruncatedNormal {
                    mean: 0.3,
                    sd: 0.1,
                    lower: Some(0.0),
                    upper: Some(1.0),
                },
                None,
            ),
            Scaling::Linear,
            Transform::ScaledLogit {
                lower: 0.0,
                upper: 1.0,
            },
        ),
        (
            prior(PriorSpec::HalfNormal { sd: 0.5 }, None),
            Scaling::Linear,
            Transform::LowerLog { lower: 0.0 },
        ),
        (
            prior(
                PriorSpec::LogNormal {
                    median: 1.0e9,
                    sigma: 1.0,
                },
                Some([1.0e8, 1.0e11]),
            ),
            Scaling::Log,
            Transform::LogLogit {
                lower: 1.0e8,
                upper: 1.0e11,
            },
        ),
        (
            prior(PriorSpec::Uniform {}, Some([-2.0, 3.0])),
            Scaling::Linear,
            Transform::ScaledLogit {
                lower: -2.0,
                upper: 3.0,
            },
        ),
    ];
    for (p, scaling, expected) in cases {
        let t = Transform::for_prior(&p, scaling).unwrap();
        match (t, expected) {
            (
                Transform::Affine { centre, scale },
                Transform::Affine {
                    centre: c,
                    scale: s,
                },
            ) => {
                assert_relative_eq!(centre, c, max_relative = 1e-14);
                assert_relative_eq!(scale, s, max_relative = 1e-12);
            }
            (t, e) => assert_eq!(t, e),
        }
    }
}

// ---------------------------------------------------------------- round trips

/// A transform of kind `kind % 6` with bounds built from `a` and `width`.
fn make(kind: u8, a: f64, width: f64) -> Transform {
    match kind % 6 {
        0 => Transform::affine(a, width).unwrap(),
        1 => Transform::Log,
        2 => Transform::lower_log(a).unwrap(),
        3 => Transform::upper_log(a).unwrap(),
        4 => Transform::scaled_logit(a, a + width).unwrap(),
        _ => {
            let lo = a.abs() + 1e-3;
            Transform::log_logit(lo, lo * (1.0 + width)).unwrap()
        }
    }
}

/// A point of the domain: `u` in (0, 1) is a position, `k` in [0, 12] how close to a
/// bound (`10^-k` of the width, or `e^(±k)` steps out on a half line).
fn point(t: &Transform, u: f64, k: f64) -> f64 {
    let (lo, hi) = t.domain();
    let near = 10f64.powf(-k);
    match (lo.is_finite(), hi.is_finite()) {
        (false, false) => (u - 0.5) * 10f64.powf(k - 4.0),
        (true, false) => lo + (if u < 0.5 { near } else { 1.0 / near }) * u.max(1e-3),
        (false, true) => hi - (if u < 0.5 { near } else { 1.0 / near }) * u.max(1e-3),
        (true, true) => {
            let f = if u < 0.25 {
                near * (u + 0.1)
            } else if u > 0.75 {
                1.0 - near * (1.1 - u)
            } else {
                u
            };
            lo + (hi - lo) * f
        }
    }
}

/// Scale of the finite bounds (or the affine centre), for the unavoidable rounding of
/// `a + (b - a) σ(y)` or `c + s y`.
fn bound_scale(t: &Transform) -> f64 {
    if let Transform::Affine { centre, .. } = t {
        return centre.abs();
    }
    let (lo, hi) = t.domain();
    [lo, hi]
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// x -> y -> x recovers x to 1e-12 relative, up to a few ulps of the bounds.
    #[test]
    fn round_trip_external_internal_external(
        kind in 0u8..6,
        a in -1.0e3f64..1.0e3,
        width in 1.0e-3f64..1.0e4,
        u in 0.0f64..1.0,
        k in 0.0f64..12.0,
    ) {
        let t = make(kind, a, width);
        let x = point(&t, u, k);
        let (lo, hi) = t.domain();
        prop_assume!(x > lo && x < hi);
        let y = t.to_internal(x).unwrap();
        prop_assert!(y.is_finite());
        let back = t.to_external(y);
        let tol = 1e-12 * x.abs() + 4.0 * f64::EPSILON * bound_scale(&t);
        prop_assert!((back - x).abs() <= tol, "{:?}: {} -> {} -> {}", t, x, y, back);
    }

    /// y -> x -> y for |y| <= 10, bounds no larger than 10 widths from 0.
    #[test]
    fn round_trip_internal_external_internal(
        kind in 0u8..6,
        a in -10.0f64..10.0,
        width in 1.0f64..100.0,
        y in -10.0f64..10.0,
    ) {
        let t = make(kind, a, width);
        let back = t.to_internal(t.to_external(y)).unwrap();
        prop_assert!((back - y).abs() <= 1e-9, "{:?}: {} -> {}", t, y, back);
    }

    /// dx/dy against a central difference of to_external, ln|dx/dy| against ln of it,
    /// and the gradient of ln|dx/dy| against a central difference.
    #[test]
    fn jacobian_matches_finite_differences(
        kind in 0u8..6,
        a in -10.0f64..10.0,
        width in 1.0f64..100.0,
        y in -8.0f64..8.0,
    ) {
        let t = make(kind, a, width);
        let h = 1e-5;
        let fd = (t.to_external(y + h) - t.to_external(y - h)) / (2.0 * h);
        let d = t.dx_dy(y);
        prop_assert!((d - fd).abs() <= 1e-6 * d.abs(), "{:?} at {}: {} vs {}", t, y, d, fd);
        prop_assert!((t.ln_abs_det_jacobian(y) - d.abs().ln()).abs() <= 1e-12 * (1.0 + y.abs()));
        let g = t.grad_ln_abs_det_jacobian(y);
        let fd_g = (t.ln_abs_det_jacobian(y + h) - t.ln_abs_det_jacobian(y - h)) / (2.0 * h);
        prop_assert!((g - fd_g).abs() <= 1e-6 * (1.0 + g.abs()), "{:?} at {}: {} vs {}", t, y, g, fd_g);
    }
}

// ---------------------------------------------------------------- change of variables

/// Draws of each prior mapped to y: the fraction in each of 40 bins matches the
/// integral over the bin of exp(ln p_x(x(y)) + ln|dx/dy|), within 5 Monte Carlo
/// standard errors, and that density integrates to 1 over y.
#[test]
fn change_of_variables_matches_a_histogram_of_mapped_draws() {
    let cases = [
        (
            prior(
                PriorSpec::LogNormal {
                    median: 1.0e9,
                    sigma: 1.0,
                },
                None,
            ),
            Scaling::Log,
        ),
        (
            prior(
                PriorSpec::LogNormal {
                    median: 1.0e9,
                    sigma: 1.0,
                },
                Some([1.0e8, 1.0e11]),
            ),
            Scaling::Log,
        ),
        (
            prior(
                PriorSpec::TruncatedNormal {
                    mean: 0.3,
                    sd: 0.1,
                    lower: Some(0.0),
                    upper: Some(1.0),
                },
                None,
            ),
            Scaling::Linear,
        ),
        (
            prior(PriorSpec::HalfNormal { sd: 0.5 }, None),
            Scaling::Linear,
        ),
        (
            prior(
                PriorSpec::Normal {
                    mean: 1.29,
                    sd: 0.11,
                },
                Some([-INF, 1.4]),
            ),
            Scaling::Linear,
        ),
        (
            prior(
                PriorSpec::Normal {
                    mean: 1.29,
                    sd: 0.11,
                },
                None,
            ),
            Scaling::Linear,
        ),
        (
            prior(PriorSpec::Uniform {}, Some([2.0, 5.0])),
            Scaling::Linear,
        ),
        (
            prior(PriorSpec::Uniform {}, Some([0.0, 1.0e12])),
            Scaling::Log,
        ),
    ];
    let n = 200_000;
    for (case, (p, scaling)) in cases.iter().enumerate() {
        let t = Transform::for_prior(p, *scaling).unwrap();
        let density = |y: f64| (p.ln_pdf(t.to_external(y)) + t.ln_abs_det_jacobian(y)).exp();
        let mut rng = ChaCha8Rng::seed_from_u64(900 + case as u64);
        let ys: Vec<f64> = (0..n)
            .map(|_| t.to_internal(p.sample(&mut rng)).unwrap())
            .collect();
        let mut sorted = ys.clone();
        sorted.sort_by(f64::total_cmp);
        let (lo, hi) = (sorted[n / 1000], sorted[n - n / 1000]);
        let bins = 40;
        let w = (hi - lo) / bins as f64;
        let mut counts = vec![0usize; bins];
        for &y in &ys {
            let b = ((y - lo) / w).floor();
            if b >= 0.0 && (b as usize) < bins {
                counts[b as usize] += 1;
            }
        }
        for (b, &c) in counts.iter().enumerate() {
            let a = lo + b as f64 * w;
            let expected = simpson(density, a, a + w, 200);
            let frac = c as f64 / n as f64;
            let se = (expected * (1.0 - expected) / n as f64).sqrt();
            assert!(
                (frac - expected).abs() < 5.0 * se + 1e-6,
                "{t:?} bin {b}: fraction {frac} vs density integral {expected}"
            );
        }
        // The density in y is normalized: integrate over a range holding all but
        // ~1e-12 of it (quantiles of the prior mapped through the transform).
        let ends = |q: f64| t.to_internal(p.quantile(q).unwrap()).unwrap();
        let (y1, y2) = (ends(1e-12), ends(1.0 - 1e-12));
        let (ylo, yhi) = (y1.min(y2), y1.max(y2));
        let total = simpson(density, ylo, yhi, 20_000);
        assert!((total - 1.0).abs() < 1e-6, "{t:?}: integral {total}");
    }
}

fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let h = (b - a) / n as f64;
    let mut s = f(a) + f(b);
    for i in 1..n {
        s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(a + i as f64 * h);
    }
    s * h / 3.0
}

// ---------------------------------------------------------------- boundaries

#[test]
fn values_at_or_beyond_a_bound_are_refused() {
    let t = Transform::scaled_logit(0.0, 1.0).unwrap();
    for x in [0.0, 1.0, -0.1, 1.1, f64::NAN, INF] {
        match t.to_internal(x) {
            Err(TransformError::OutsideDomain {
                x: got,
                lower,
                upper,
            }) => {
                assert!(got.to_bits() == x.to_bits() && lower == 0.0 && upper == 1.0)
            }
            other => panic!("{x}: {other:?}"),
        }
    }
    assert!(Transform::Log.to_internal(0.0).is_err());
    assert!(Transform::lower_log(2.0).unwrap().to_internal(2.0).is_err());
    assert!(Transform::upper_log(2.0).unwrap().to_internal(2.0).is_err());
    assert!(Transform::affine(0.0, 1.0)
        .unwrap()
        .to_internal(-INF)
        .is_err());
    let e = t.to_internal(1.0).unwrap_err();
    assert!(
        e.to_string().contains("value 1 ") && e.to_string().contains("(0, 1)"),
        "{e}"
    );
}

#[test]
fn infinite_internal_values_map_to_the_bounds_and_large_ones_stay_inside() {
    let all = [
        Transform::affine(1.0, 2.0).unwrap(),
        Transform::Log,
        Transform::lower_log(-3.0).unwrap(),
        Transform::upper_log(3.0).unwrap(),
        Transform::scaled_logit(-1.0, 4.0).unwrap(),
        Transform::log_logit(1.0e8, 1.0e11).unwrap(),
    ];
    for t in all {
        let (lo, hi) = t.domain();
        let at = |y: f64| t.to_external(y);
        let (first, last) = if matches!(t, Transform::UpperLog { .. }) {
            (at(INF), at(-INF))
        } else {
            (at(-INF), at(INF))
        };
        assert_eq!((first, last), (lo, hi), "{t:?}");
        for y in [-800.0, -50.0, 50.0, 800.0] {
            let x = at(y);
            assert!(lo <= x && x <= hi, "{t:?}: x({y}) = {x}");
            assert!(t.ln_abs_det_jacobian(y).is_finite(), "{t:?} at {y}");
            assert!(!t.grad_ln_abs_det_jacobian(y).is_nan(), "{t:?} at {y}");
        }
        assert!(at(f64::NAN).is_nan());
    }
}

#[test]
fn log_logit_keeps_relative_accuracy_next_to_both_bounds() {
    let t = Transform::log_logit(1.0e8, 1.0e11).unwrap();
    for x in [1.0e8 * (1.0 + 1e-12), 1.0e11 * (1.0 - 1e-12)] {
        let back = t.to_external(t.to_internal(x).unwrap());
        assert_relative_eq!(back, x, max_relative = 1e-15);
    }
}

// ---------------------------------------------------------------- parameter space

#[test]
fn parameter_space_applies_the_transforms_componentwise() {
    let space: ParameterSpace = [
        Transform::Log,
        Transform::scaled_logit(0.0, 1.0).unwrap(),
        Transform::affine(1.29, 0.11).unwrap(),
    ]
    .into_iter()
    .collect();
    assert_eq!(space.dim(), 3);
    let x = [1.0e9, 0.3, 1.4];
    let y = space.to_internal(&x).unwrap();
    for (i, t) in space.transforms().iter().enumerate() {
        assert_relative_eq!(y[i], t.to_internal(x[i]).unwrap());
    }
    let back = space.to_external(&y).unwrap();
    for i in 0..3 {
        assert_relative_eq!(back[i], x[i], max_relative = 1e-14);
    }
    let mut buf = [0.0; 3];
    space.to_external_into(&y, &mut buf).unwrap();
    assert_eq!(buf.to_vec(), back);
    let sum: f64 = space
        .transforms()
        .iter()
        .zip(&y)
        .map(|(t, &yi)| t.ln_abs_det_jacobian(yi))
        .sum();
    assert_relative_eq!(space.ln_abs_det_jacobian(&y).unwrap(), sum);
    let d = space.dx_dy(&y).unwrap();
    assert_relative_eq!(
        d.iter().map(|v| v.abs().ln()).sum::<f64>(),
        sum,
        max_relative = 1e-14
    );
    assert_eq!(space.grad_ln_abs_det_jacobian(&y).unwrap().len(), 3);
}

#[test]
fn parameter_space_reports_the_bad_component_and_dimension() {
    let space = ParameterSpace::new(vec![
        Transform::Log,
        Transform::scaled_logit(0.0, 1.0).unwrap(),
    ]);
    assert_eq!(
        space.to_internal(&[1.0]).unwrap_err(),
        TransformError::DimensionMismatch {
            expected: 2,
            found: 1
        }
    );
    assert!(space.to_external(&[0.0, 0.0, 0.0]).is_err());
    assert!(space.ln_abs_det_jacobian(&[]).is_err());
    assert!(space.to_external_into(&[0.0, 0.0], &mut [0.0]).is_err());
    let e = space.to_internal(&[1.0, 1.5]).unwrap_err();
    match &e {
        TransformError::InParameter { index: 1, source } => assert_eq!(
            **source,
            TransformError::OutsideDomain {
                x: 1.5,
                lower: 0.0,
                upper: 1.0
            }
        ),
        other => panic!("{other:?}"),
    }
    assert_eq!(e.to_string(), "parameter 1");
    assert!(e.source().unwrap().to_string().contains("1.5"));
}

#[test]
fn parameter_space_for_priors_names_the_failing_parameter() {
    let ok = prior(PriorSpec::Normal { mean: 0.0, sd: 1.0 }, None);
    let negative = prior(PriorSpec::Normal { mean: 0.0, sd: 1.0 }, Some([-1.0, 1.0]));
    let space =
        ParameterSpace::for_priors([(&ok, Scaling::Linear), (&negative, Scaling::Linear)]).unwrap();
    assert_eq!(space.dim(), 2);
    let e = ParameterSpace::for_priors([(&ok, Scaling::Linear), (&negative, Scaling::Log)])
        .unwrap_err();
    assert!(matches!(
        e,
        TransformError::InParameter { index: 1, ref source }
            if **source == TransformError::LogNeedsPositive { lower: -1.0 }
    ));
}
