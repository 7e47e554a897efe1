//! Tests for `prior`: normalization by quadrature, draws against moments and
//! quantiles (seeded Monte Carlo), tails, and every refusal.

use super::*;
use approx::assert_relative_eq;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const INF: f64 = f64::INFINITY;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn prior(spec: PriorSpec, bounds: Option<[f64; 2]>) -> Prior {
    match Prior::new(spec.clone(), bounds) {
        Ok(p) => p,
        Err(e) => panic!("valid test prior {spec:?} with {bounds:?} refused: {e}"),
    }
}

fn normal(mean: f64, sd: f64) -> PriorSpec {
    PriorSpec::Normal { mean, sd }
}

fn lognormal(median: f64, sigma: f64) -> PriorSpec {
    PriorSpec::LogNormal { median, sigma }
}

fn truncated(mean: f64, sd: f64, lower: Option<f64>, upper: Option<f64>) -> PriorSpec {
    PriorSpec::TruncatedNormal {
        mean,
        sd,
        lower,
        upper,
    }
}

fn half_normal(sd: f64) -> PriorSpec {
    PriorSpec::HalfNormal { sd }
}

/// Priors covering every family, with and without bounds, far tails and narrow
/// intervals.
fn catalogue() -> Vec<(&'static str, Prior)> {
    vec![
        ("uniform", prior(PriorSpec::Uniform {}, Some([2.0, 5.0]))),
        ("normal", prior(normal(1.29, 0.11), None)),
        (
            "normal, bounded",
            prior(normal(1.29, 0.11), Some([1.2, 1.6])),
        ),
        (
            "normal, one-sided",
            prior(normal(0.0, 1.0), Some([0.5, INF])),
        ),
        ("lognormal", prior(lognormal(1.0e9, 1.0), None)),
        (
            "lognormal, bounded",
            prior(lognormal(1.0e9, 1.0), Some([2.0e8, 5.0e9])),
        ),
        (
            "lognormal, bounds below zero",
            prior(lognormal(2.0, 0.5), Some([-1.0, 10.0])),
        ),
        (
            "truncated normal",
            prior(truncated(0.3, 0.1, Some(0.0), Some(1.0)), None),
        ),
        (
            "truncated normal, bounded",
            prior(truncated(0.3, 0.1, Some(0.0), Some(1.0)), Some([0.25, 2.0])),
        ),
        (
            "truncated normal, one-sided",
            prior(truncated(0.3, 0.1, Some(0.35), None), None),
        ),
        ("half normal", prior(half_normal(0.5), None)),
        (
            "half normal, bounded",
            prior(half_normal(0.5), Some([0.1, 2.0])),
        ),
        (
            "half normal, bounds straddle zero",
            prior(half_normal(0.5), Some([-1.0, 0.8])),
        ),
        (
            "far upper tail",
            prior(truncated(0.0, 1.0, Some(8.0), None), None),
        ),
        (
            "far tail window",
            prior(truncated(0.0, 1.0, Some(20.0), Some(21.0)), None),
        ),
        (
            "far lower tail window from bounds",
            prior(normal(0.0, 1.0), Some([-31.0, -30.0])),
        ),
        (
            "narrow window",
            prior(truncated(0.3, 0.1, Some(0.5), Some(0.5 + 1e-9)), None),
        ),
        (
            "narrow window at the mode",
            prior(normal(0.0, 1.0), Some([-1e-7, 1e-7])),
        ),
    ]
}

fn is_log(p: &Prior) -> bool {
    matches!(p.spec(), PriorSpec::LogNormal { .. })
}

/// Composite Simpson rule with `n` (even) panels.
fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let h = (b - a) / n as f64;
    let mut s = f(a) + f(b);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        s += w * f(a + i as f64 * h);
    }
    s * h / 3.0
}

/// The support with infinite ends (and a lognormal's 0) cut where under 1e-15 of the
/// mass lies beyond (of `x^2 p(x)` too, for the moments).
fn range(p: &Prior) -> (f64, f64) {
    let (lo, hi) = p.support();
    let tiny = 1e-15;
    let lo = if lo.is_finite() && !(is_log(p) && lo == 0.0) {
        lo
    } else {
        p.quantile(tiny).unwrap()
    };
    let hi = match (hi.is_finite(), p.spec()) {
        (true, _) => hi,
        // x^2 p(x) has a heavier tail than p(x): reach 12 sigma for the moments.
        (false, PriorSpec::LogNormal { median, sigma }) => median * (12.0 * sigma).exp(),
        (false, _) => p.quantile(1.0 - tiny).unwrap(),
    };
    (lo, hi)
}

/// `∫ g(x) p(x) dx` over `[a, b]` by Simpson's rule; lognormals are integrated in
/// `u = ln x` (the integrand gains the factor `e^u`).
fn integrate(p: &Prior, a: f64, b: f64, g: impl Fn(f64) -> f64) -> f64 {
    let n = 20_000;
    if is_log(p) {
        simpson(
            |u| {
                // exp(ln b) may round past b, outside the support.
                let x = u.exp().clamp(a, b);
                g(x) * p.ln_pdf(x).exp() * x
            },
            a.ln(),
            b.ln(),
            n,
        )
    } else {
        simpson(|x| g(x) * p.ln_pdf(x).exp(), a, b, n)
    }
}

/// `∫ g(x) p(x) dx` over the whole support.
fn expect(p: &Prior, g: impl Fn(f64) -> f64) -> f64 {
    let (lo, hi) = range(p);
    integrate(p, lo, hi, g)
}

// ---------------------------------------------------------------- file form

#[derive(Debug, Deserialize, Serialize, PartialEq)]
struct Wrapper {
    prior: PriorSpec,
}

fn parse(text: &str) -> Result<PriorSpec, toml::de::Error> {
    toml::from_str::<Wrapper>(text).map(|w| w.prior)
}

#[test]
fn toml_examples_parse_to_specs() {
    let cases = [
        (
            r#"prior = { distribution = "lognormal", median = 1.0e9, sigma = 1.0 }"#,
            lognormal(1.0e9, 1.0),
        ),
        (
            r#"prior = { distribution = "uniform" }"#,
            PriorSpec::Uniform {},
        ),
        (
            r#"prior = { distribution = "normal", mean = 1.29, sd = 0.11 }"#,
            normal(1.29, 0.11),
        ),
        (
            r#"prior = { distribution = "truncated_normal", mean = 0.3, sd = 0.1, lower = 0.0, upper = 1.0 }"#,
            truncated(0.3, 0.1, Some(0.0), Some(1.0)),
        ),
        (
            r#"prior = { distribution = "half_normal", sd = 0.5 }"#,
            half_normal(0.5),
        ),
    ];
    for (text, expected) in cases {
        assert_eq!(parse(text).unwrap(), expected, "{text}");
    }
}

#[test]
fn toml_accepts_integers_and_infinite_or_missing_limits() {
    assert_eq!(
        parse(r#"prior = { distribution = "normal", mean = 1, sd = 2 }"#).unwrap(),
        normal(1.0, 2.0)
    );
    assert_eq!(
        parse(r#"prior = { distribution = "truncated_normal", mean = 0.3, sd = 0.1, lower = -inf, upper = 1.0 }"#)
            .unwrap(),
        truncated(0.3, 0.1, Some(f64::NEG_INFINITY), Some(1.0))
    );
    assert_eq!(
        parse(
            r#"prior = { distribution = "truncated_normal", mean = 0.3, sd = 0.1, lower = 0.0 }"#
        )
        .unwrap(),
        truncated(0.3, 0.1, Some(0.0), None)
    );
}

#[test]
fn toml_refuses_unknown_fields_families_and_missing_fields() {
    let bad = [
        r#"prior = { distribution = "uniform", lower = 0.0 }"#,
        r#"prior = { distribution = "normal", mean = 1.0, sd = 0.1, sigma = 2.0 }"#,
        r#"prior = { distribution = "lognormal", median = 1.0, sd = 1.0 }"#,
        r#"prior = { distribution = "cauchy", location = 0.0, scale = 1.0 }"#,
        r#"prior = { distribution = "normal", mean = 1.0 }"#,
        r#"prior = { mean = 1.0, sd = 1.0 }"#,
        r#"prior = { distribution = "normal", mean = "one", sd = 1.0 }"#,
    ];
    for text in bad {
        assert!(parse(text).is_err(), "accepted: {text}");
    }
}

#[test]
fn specs_round_trip_through_toml() {
    for spec in [
        PriorSpec::Uniform {},
        normal(1.29, 0.11),
        lognormal(1.0e9, 1.0),
        truncated(0.3, 0.1, Some(0.0), Some(1.0)),
        truncated(0.3, 0.1, None, Some(1.0)),
        half_normal(0.5),
    ] {
        let text = toml::to_string(&Wrapper {
            prior: spec.clone(),
        })
        .unwrap();
        assert_eq!(parse(&text).unwrap(), spec, "{text}");
    }
}

// ---------------------------------------------------------------- densities

#[test]
fn every_ln_pdf_integrates_to_one() {
    for (name, p) in catalogue() {
        let total = expect(&p, |_| 1.0);
        assert!((total - 1.0).abs() < 1e-9, "{name}: integral {total}");
    }
}

#[test]
fn quantile_inverts_the_integrated_density() {
    for (name, p) in catalogue() {
        for prob in [0.01, 0.1, 0.5, 0.9, 0.99] {
            let q = p.quantile(prob).unwrap();
            let below = integrate(&p, range(&p).0, q, |_| 1.0);
            // A quantile is resolved to one ulp of x, which is a visible probability
            // in a window only 1e-9 wide.
            let resolution = 2.0 * f64::EPSILON * q.abs() * p.ln_pdf(q).exp();
            assert!(
                (below - prob).abs() < 1e-9 + resolution,
                "{name}: P(X <= q({prob})) = {below}"
            );
        }
    }
}

#[test]
fn mean_and_sd_match_quadrature() {
    for (name, p) in catalogue() {
        let mean = p.mean().unwrap();
        let sd = p.sd().unwrap();
        let m = expect(&p, |x| x);
        let v = expect(&p, |x| (x - m) * (x - m));
        assert!(
            (mean - m).abs() <= 1e-11 * m.abs().max(sd),
            "{name}: mean {mean} vs quadrature {m}"
        );
        assert!(
            (sd - v.sqrt()).abs() <= 1e-9 * sd,
            "{name}: sd {sd} vs quadrature {}",
            v.sqrt()
        );
    }
}

#[test]
fn known_moments_and_quantiles_of_the_standard_families() {
    let n = prior(normal(1.29, 0.11), None);
    assert_relative_eq!(n.mean().unwrap(), 1.29, max_relative = 1e-15);
    assert_relative_eq!(n.sd().unwrap(), 0.11, max_relative = 1e-14);
    assert_relative_eq!(n.median(), 1.29, max_relative = 1e-15);
    assert_relative_eq!(
        n.quantile(0.975).unwrap(),
        1.29 + 1.959_963_984_540_054 * 0.11,
        max_relative = 1e-14
    );
    assert_relative_eq!(
        n.ln_pdf(1.4),
        -0.5 - (0.11 * (2.0 * std::f64::consts::PI).sqrt()).ln(),
        max_relative = 1e-14
    );

    let h = prior(half_normal(0.5), None);
    let pi = std::f64::consts::PI;
    assert_relative_eq!(
        h.mean().unwrap(),
        0.5 * (2.0 / pi).sqrt(),
        max_relative = 1e-14
    );
    assert_relative_eq!(
        h.sd().unwrap(),
        0.5 * (1.0 - 2.0 / pi).sqrt(),
        max_relative = 1e-13
    );
    assert_relative_eq!(
        h.median(),
        0.5 * 0.674_489_750_196_081_7,
        max_relative = 1e-14
    );
    assert_relative_eq!(h.ln_pdf(0.0), (2.0 / (0.5 * (2.0 * pi).sqrt())).ln());

    let l = prior(lognormal(1.0e9, 1.0), None);
    assert_relative_eq!(
        l.mean().unwrap(),
        1.0e9 * 0.5f64.exp(),
        max_relative = 1e-14
    );
    assert_relative_eq!(
        l.sd().unwrap(),
        1.0e9 * (1.0f64.exp() * (1.0f64.exp() - 1.0)).sqrt(),
        max_relative = 1e-13
    );

    let u = prior(PriorSpec::Uniform {}, Some([2.0, 5.0]));
    assert_relative_eq!(u.ln_pdf(3.3), -(3.0f64.ln()));
    assert_relative_eq!(u.mean().unwrap(), 3.5);
    assert_relative_eq!(u.sd().unwrap(), 3.0 / 12f64.sqrt());
    assert_relative_eq!(u.quantile(0.25).unwrap(), 2.75);
}

#[test]
fn lognormal_median_is_the_median() {
    let p = prior(lognormal(1.0e9, 1.0), None);
    assert_relative_eq!(p.median(), 1.0e9, max_relative = 1e-15);
    let mut r = rng(11);
    let n = 100_000;
    let below = (0..n).filter(|_| p.sample(&mut r) <= 1.0e9).count() as f64 / n as f64;
    assert!(
        (below - 0.5).abs() < 5.0 * (0.25 / n as f64).sqrt(),
        "{below}"
    );
    // With bounds the median moves: [1e9, inf) keeps the upper half.
    let upper_half = prior(lognormal(1.0e9, 1.0), Some([1.0e9, INF]));
    assert_relative_eq!(
        upper_half.median(),
        1.0e9 * 0.674_489_750_196_081_7f64.exp(),
        max_relative = 1e-13
    );
}

#[test]
fn bounds_truncate_and_renormalize_a_normal_prior() {
    let free = prior(normal(1.29, 0.11), None);
    let bounded = prior(normal(1.29, 0.11), Some([1.2, 1.6]));
    let mass = integrate(&free, 1.2, 1.6, |_| 1.0);
    assert_relative_eq!(bounded.mass_within_bounds(), mass, max_relative = 1e-9);
    for x in [1.2, 1.3, 1.5, 1.6] {
        assert_relative_eq!(
            bounded.ln_pdf(x),
            free.ln_pdf(x) - bounded.mass_within_bounds().ln(),
            max_relative = 1e-13
        );
    }
    assert_eq!(bounded.support(), (1.2, 1.6));
    assert_eq!(bounded.bounds(), Some([1.2, 1.6]));
    // Bounds wider than the truncation cut nothing further.
    let tn = prior(truncated(0.3, 0.1, Some(0.0), Some(1.0)), Some([-5.0, 5.0]));
    assert_relative_eq!(tn.mass_within_bounds(), 1.0, max_relative = 1e-15);
    assert_eq!(tn.support(), (0.0, 1.0));
}

#[test]
fn ln_pdf_is_minus_infinity_outside_the_support_and_nan_for_nan() {
    for (name, p) in catalogue() {
        let (lo, hi) = p.support();
        if lo.is_finite() {
            assert_eq!(
                p.ln_pdf(lo - 1e-6 * (1.0 + lo.abs())),
                f64::NEG_INFINITY,
                "{name}"
            );
        }
        if hi.is_finite() {
            assert_eq!(
                p.ln_pdf(hi + 1e-6 * (1.0 + hi.abs())),
                f64::NEG_INFINITY,
                "{name}"
            );
        }
        assert_eq!(p.ln_pdf(f64::NEG_INFINITY), f64::NEG_INFINITY, "{name}");
        assert_eq!(p.ln_pdf(INF), f64::NEG_INFINITY, "{name}");
        assert!(p.ln_pdf(f64::NAN).is_nan(), "{name}");
    }
    let l = prior(lognormal(1.0, 1.0), None);
    assert_eq!(l.ln_pdf(0.0), f64::NEG_INFINITY);
    assert_eq!(l.ln_pdf(-1.0), f64::NEG_INFINITY);
}

#[test]
fn grad_ln_pdf_matches_finite_differences() {
    for (name, p) in catalogue() {
        for prob in [0.2, 0.5, 0.8] {
            let x = p.quantile(prob).unwrap();
            let h = 1e-6 * p.sd().unwrap();
            let fd = (p.ln_pdf(x + h) - p.ln_pdf(x - h)) / (2.0 * h);
            let g = p.grad_ln_pdf(x);
            assert!(
                (g - fd).abs() <= 1e-5 * (1.0 + g.abs()) / p.sd().unwrap(),
                "{name} at {x}: {g} vs {fd}"
            );
        }
    }
}

// ---------------------------------------------------------------- draws

/// Draw `n` values and check mean, variance and seven quantiles against the prior's
/// own values, within five Monte Carlo standard errors.
fn check_draws(name: &str, p: &Prior, seed: u64, n: usize) {
    let mut r = rng(seed);
    let xs: Vec<f64> = (0..n).map(|_| p.sample(&mut r)).collect();
    let (lo, hi) = p.support();
    assert!(
        xs.iter().all(|&x| lo <= x && x <= hi),
        "{name}: draw outside"
    );
    let nf = n as f64;
    let mean = xs.iter().sum::<f64>() / nf;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (nf - 1.0);
    let m4 = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / nf;
    let (mu, sd) = (p.mean().unwrap(), p.sd().unwrap());
    assert!(
        (mean - mu).abs() < 5.0 * sd / nf.sqrt(),
        "{name}: sample mean {mean} vs {mu}"
    );
    let se_var = ((m4 - var * var) / nf).sqrt();
    assert!(
        (var - sd * sd).abs() < 5.0 * se_var,
        "{name}: sample variance {var} vs {}",
        sd * sd
    );
    for prob in [0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99] {
        let q = p.quantile(prob).unwrap();
        let frac = xs.iter().filter(|&&x| x <= q).count() as f64 / nf;
        assert!(
            (frac - prob).abs() < 5.0 * (prob * (1.0 - prob) / nf).sqrt(),
            "{name}: fraction below q({prob}) = {frac}"
        );
    }
}

#[test]
fn draws_match_mean_variance_and_quantiles() {
    for (i, (name, p)) in catalogue().into_iter().enumerate() {
        check_draws(name, &p, 1000 + i as u64, 200_000);
    }
}

#[test]
fn draws_are_reproducible_from_a_seed() {
    let p = prior(truncated(0.3, 0.1, Some(0.0), Some(1.0)), None);
    let a: Vec<f64> = (0..10).map(|_| p.sample(&mut rng(5))).collect();
    let b: Vec<f64> = (0..10).map(|_| p.sample(&mut rng(5))).collect();
    assert_eq!(a, b);
    let c: Vec<f64> = rng(5).sample_iter(&p).take(10).collect();
    assert_eq!(a[0].to_bits(), c[0].to_bits());
}

#[test]
fn far_tail_mean_matches_the_mills_ratio_asymptotics() {
    // For Z > a with a large, E[Z] = a + 1/a - 2/a^3 + 10/a^5 - ...
    let a: f64 = 30.0;
    let p = prior(truncated(0.0, 1.0, Some(a), None), None);
    let asymptotic =
        a + 1.0 / a - 2.0 / a.powi(3) + 10.0 / a.powi(5) - 74.0 / a.powi(7) + 706.0 / a.powi(9);
    // The truncated series is good to ~1e-14 relative here.
    assert_relative_eq!(p.mean().unwrap(), asymptotic, max_relative = 1e-12);
    // Var = 1 + a E[Z] - E[Z]^2 = 1/a^2 - 6/a^4 + 50/a^6 - 518/a^8 + ..., good to
    // ~1e-8 relative here.
    let var_asym = 1.0 / a.powi(2) - 6.0 / a.powi(4) + 50.0 / a.powi(6) - 518.0 / a.powi(8);
    assert_relative_eq!(p.sd().unwrap().powi(2), var_asym, max_relative = 1e-7);
    check_draws("a = 30 tail", &p, 77, 100_000);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any valid truncated normal, including windows 35 sd into a tail: draws stay in
    /// the support and have finite density there.
    #[test]
    fn truncated_normal_draws_never_leave_the_support(
        mean in -10.0f64..10.0,
        sd in 1e-3f64..10.0,
        start in -35.0f64..35.0,
        width in 1e-6f64..20.0,
        one_sided in 0u8..3,
        seed in any::<u64>(),
    ) {
        let lower = mean + start * sd;
        let upper = lower + width * sd;
        let (lo, hi) = match one_sided {
            0 => (Some(lower), Some(upper)),
            1 => (Some(lower), None),
            _ => (None, Some(upper)),
        };
        let p = Prior::new(truncated(mean, sd, lo, hi), None).unwrap();
        let (slo, shi) = p.support();
        let mut r = rng(seed);
        for _ in 0..64 {
            let x = p.sample(&mut r);
            prop_assert!(slo <= x && x <= shi, "{x} outside [{slo}, {shi}]");
            prop_assert!(p.ln_pdf(x).is_finite());
        }
        let m = p.median();
        prop_assert!(slo <= m && m <= shi);
    }

    /// Quantiles are monotone in p for every family.
    #[test]
    fn quantiles_are_monotone(p1 in 0.0f64..=1.0, p2 in 0.0f64..=1.0) {
        let (a, b) = if p1 <= p2 { (p1, p2) } else { (p2, p1) };
        for (name, p) in catalogue() {
            let (qa, qb) = (p.quantile(a).unwrap(), p.quantile(b).unwrap());
            prop_assert!(qa <= qb, "{}: q({}) = {} > q({}) = {}", name, a, qa, b, qb);
        }
    }
}

// ---------------------------------------------------------------- refusals

#[test]
fn sd_and_sigma_must_be_positive() {
    for (spec, field, value) in [
        (normal(1.0, 0.0), "sd", 0.0),
        (normal(1.0, -0.1), "sd", -0.1),
        (truncated(0.3, -1.0, Some(0.0), Some(1.0)), "sd", -1.0),
        (half_normal(-0.5), "sd", -0.5),
        (lognormal(1.0, 0.0), "sigma", 0.0),
    ] {
        let e = Prior::new(spec, None).unwrap_err();
        assert_eq!(e, PriorError::NotPositive { field, value });
        let msg = e.to_string();
        assert!(
            msg.contains(field) && msg.contains(&value.to_string()),
            "{msg}"
        );
    }
}

#[test]
fn non_finite_fields_are_refused() {
    let cases = [
        (normal(f64::NAN, 1.0), "mean"),
        (normal(INF, 1.0), "mean"),
        (normal(0.0, INF), "sd"),
        (normal(0.0, f64::NAN), "sd"),
        (lognormal(INF, 1.0), "median"),
        (lognormal(1.0, f64::NAN), "sigma"),
        (half_normal(INF), "sd"),
        (truncated(f64::NAN, 1.0, None, None), "mean"),
    ];
    for (spec, field) in cases {
        match Prior::new(spec.clone(), None) {
            Err(PriorError::NonFinite { field: f, .. }) => assert_eq!(f, field, "{spec:?}"),
            other => panic!("{spec:?}: {other:?}"),
        }
    }
    let e = Prior::new(normal(INF, 1.0), None).unwrap_err();
    assert!(e.to_string().contains("`mean`") && e.to_string().contains("inf"));
}

#[test]
fn lognormal_median_must_be_positive() {
    for median in [0.0, -1.0e9] {
        let e = Prior::new(lognormal(median, 1.0), None).unwrap_err();
        assert_eq!(
            e,
            PriorError::NotPositive {
                field: "median",
                value: median
            }
        );
    }
}

#[test]
fn truncated_normal_needs_lower_below_upper() {
    for (lo, hi) in [(1.0, 0.0), (0.5, 0.5), (INF, INF), (0.0, f64::NEG_INFINITY)] {
        let e = Prior::new(truncated(0.3, 0.1, Some(lo), Some(hi)), None).unwrap_err();
        assert_eq!(
            e,
            PriorError::EmptyTruncation {
                lower: lo,
                upper: hi
            }
        );
        assert!(e.to_string().contains(&format!("lower = {lo}")));
    }
    let e = Prior::new(truncated(0.3, 0.1, Some(f64::NAN), None), None).unwrap_err();
    assert_eq!(e, PriorError::NotANumber { field: "lower" });
    let e = Prior::new(truncated(0.3, 0.1, None, Some(f64::NAN)), None).unwrap_err();
    assert_eq!(e, PriorError::NotANumber { field: "upper" });
}

#[test]
fn uniform_needs_finite_bounds() {
    for bounds in [
        None,
        Some([0.0, INF]),
        Some([f64::NEG_INFINITY, 1.0]),
        Some([-1.0e308, 1.0e308]),
    ] {
        let e = Prior::new(PriorSpec::Uniform {}, bounds).unwrap_err();
        assert_eq!(e, PriorError::UniformNeedsFiniteBounds { bounds });
    }
    let e = Prior::new(PriorSpec::Uniform {}, None).unwrap_err();
    assert!(e.to_string().contains("no bounds"), "{e}");
}

#[test]
fn invalid_bounds_are_refused() {
    for [lo, hi] in [[1.0, 0.0], [1.0, 1.0], [f64::NAN, 1.0], [0.0, f64::NAN]] {
        let e = Prior::new(normal(0.0, 1.0), Some([lo, hi])).unwrap_err();
        match e {
            PriorError::InvalidBounds { lower, upper } => {
                assert!(lower.to_bits() == lo.to_bits() && upper.to_bits() == hi.to_bits())
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn bounds_without_prior_mass_are_refused() {
    let cases = [
        (half_normal(0.5), Some([-2.0, -1.0]), "half_normal", 0.0),
        (lognormal(1.0, 1.0), Some([-1.0, 0.0]), "lognormal", 0.0),
        (normal(0.0, 1.0), Some([50.0, 60.0]), "normal", 50.0),
        (
            truncated(0.0, 1.0, Some(0.0), Some(1.0)),
            Some([2.0, 3.0]),
            "truncated_normal",
            2.0,
        ),
    ];
    for (spec, bounds, dist, lower) in cases {
        match Prior::new(spec.clone(), bounds) {
            Err(PriorError::ZeroMass {
                distribution,
                lower: l,
                ..
            }) => {
                assert_eq!(distribution, dist);
                assert_relative_eq!(l, lower);
            }
            other => panic!("{spec:?} with {bounds:?}: {other:?}"),
        }
    }
    let e = Prior::new(normal(0.0, 1.0), Some([50.0, 60.0])).unwrap_err();
    assert!(e.to_string().contains("[50, 60]"), "{e}");
}

#[test]
fn quantile_refuses_probabilities_outside_the_unit_interval() {
    let p = prior(normal(0.0, 1.0), None);
    for bad in [-0.1, 1.5, f64::NAN] {
        match p.quantile(bad) {
            Err(PriorError::ProbabilityOutOfRange { p }) => {
                assert_eq!(p.to_bits(), bad.to_bits())
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(p.quantile(0.0).unwrap(), f64::NEG_INFINITY);
    assert_eq!(p.quantile(1.0).unwrap(), INF);
}

/// statrs 0.19's `erfc` carries ~1e-10 relative error for z >= 0.5 (its interval
/// constants were truncated to 10 digits; fixed upstream in statrs PR #412). `prior`
/// therefore computes masses and moments by quadrature and uses `erfc` only for
/// quantiles and draws, whose documented accuracy (1e-9 in probability) rests on this
/// bound. Reference values: high-precision tables.
#[test]
fn statrs_erfc_accuracy() {
    use statrs::function::erf::erfc;
    for (x, exact) in [
        (0.25, 0.723_673_609_831_763_2),
        (0.5, 0.479_500_122_186_953_5),
        (1.0, 0.157_299_207_050_285_13),
        (3.0, 2.209_049_699_858_544e-5),
        (10.0, 2.088_487_583_762_545e-45),
    ] {
        assert_relative_eq!(erfc(x), exact, max_relative = 1e-9);
    }
}
