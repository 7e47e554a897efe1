//! The pixel response shared by the renderer ([`crate::camera`]) and the edge-model fit
//! ([`crate::edge`]): the recorded value of a pixel is the scene blurred by a Gaussian
//! point-spread function (standard deviation `sigma`) and integrated over the pixel's
//! square area; for a straight edge this is [`edge_fraction`], in closed form with `erf`.

use statrs::function::erf::erfc;

/// Standard normal cumulative distribution function `Phi(z)`.
pub fn norm_cdf(z: f64) -> f64 {
    0.5 * erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// Standard normal density `phi(z)`.
pub fn norm_pdf(z: f64) -> f64 {
    const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;
    INV_SQRT_2PI * (-0.5 * z * z).exp()
}

/// `G(z) = z Phi(z) + phi(z)`, the antiderivative of `Phi`; accurate for `z <= 0`.
fn phi_integral(z: f64) -> f64 {
    if z < -40.0 {
        0.0
    } else {
        z * norm_cdf(z) + norm_pdf(z)
    }
}

/// Share of a pixel's blurred aperture that lies beyond a straight edge.
///
/// The pixel is one unit wide and centred at 0; `s` is the edge position relative
/// to the pixel centre and `sigma` the Gaussian blur, both in pixels. The value is
/// `E(s) = integral over x > s of (box * Gaussian)(x) dx`, i.e. the fraction of the
/// pixel's light that comes from `x > s`:
///
/// `E(s) = sigma * [G((1/2 - s)/sigma) - G(-(s + 1/2)/sigma)]` for `s >= 0`,
/// `E(-s) = 1 - E(s)`, with `G(z) = z Phi(z) + phi(z)`. `E(0) = 1/2`,
/// `E(-inf) = 1`, `E(+inf) = 0`; for `sigma = 0`, `E(s) = clamp(1/2 - s, 0, 1)`.
///
/// A pixel lying dark left of the edge and bright right of it records
/// `dark + (bright - dark) E(s)`: this is the edge model fitted by
/// [`edge::ExtractionMethod::EdgeFit`] and the row integral of [`camera`].
pub fn edge_fraction(s: f64, sigma: f64) -> f64 {
    if sigma <= 0.0 {
        return (0.5 - s).clamp(0.0, 1.0);
    }
    let a = s.abs();
    if a >= 0.5 + SATURATION_SIGMAS * sigma {
        return if s > 0.0 { 0.0 } else { 1.0 };
    }
    let e = sigma * (phi_integral((0.5 - a) / sigma) - phi_integral(-(a + 0.5) / sigma));
    let e = e.clamp(0.0, 1.0);
    if s >= 0.0 {
        e
    } else {
        1.0 - e
    }
}

/// Beyond `|s| >= 1/2 + 7 sigma` the edge response is 0 or 1 to within 1e-12 (sigma <= 5 px).
const SATURATION_SIGMAS: f64 = 7.0;

/// [`edge_fraction`] and its derivatives together, `(E, dE/ds, dE/dsigma)`, for
/// `sigma > 0`, sharing the four special-function values; exact 0/1 and zero
/// derivatives beyond `|s| >= 1/2 + 7 sigma`.
pub fn edge_fraction_with_derivatives(s: f64, sigma: f64) -> (f64, f64, f64) {
    let a = s.abs();
    if a >= 0.5 + SATURATION_SIGMAS * sigma {
        return (if s > 0.0 { 0.0 } else { 1.0 }, 0.0, 0.0);
    }
    // u1 = (1/2 - |s|)/sigma, u2 = -(|s| + 1/2)/sigma; for s >= 0:
    // E = sigma (G(u1) - G(u2)), dE/ds = -(Phi(u1) - Phi(u2)),
    // dE/dsigma = phi(u1) - phi(u2); E and dE/dsigma are odd about 1/2, dE/ds even.
    let u1 = (0.5 - a) / sigma;
    let u2 = -(a + 0.5) / sigma;
    let (c1, c2) = (norm_cdf(u1), norm_cdf(u2));
    let (d1, d2) = (norm_pdf(u1), norm_pdf(u2));
    let e = (sigma * ((u1 * c1 + d1) - (u2 * c2 + d2))).clamp(0.0, 1.0);
    let de_ds = -(c1 - c2);
    let de_dsigma = d1 - d2;
    if s >= 0.0 {
        (e, de_ds, de_dsigma)
    } else {
        (1.0 - e, de_ds, -de_dsigma)
    }
}

/// Derivatives of [`edge_fraction`]: `(dE/ds, dE/dsigma)`, for `sigma > 0`.
///
/// `dE/ds = -[Phi((s + 1/2)/sigma) - Phi((s - 1/2)/sigma)]` (minus the blurred
/// aperture at `s`), `dE/dsigma = -[phi((s + 1/2)/sigma) - phi((s - 1/2)/sigma)]`.
pub fn edge_fraction_derivatives(s: f64, sigma: f64) -> (f64, f64) {
    let z1 = (s + 0.5) / sigma;
    let z2 = (s - 0.5) / sigma;
    // Phi(z1) - Phi(z2) computed on the side where it does not cancel.
    let aperture = if s >= 0.0 {
        norm_cdf(-z2) - norm_cdf(-z1)
    } else {
        norm_cdf(z1) - norm_cdf(z2)
    };
    (-aperture, -(norm_pdf(z1) - norm_pdf(z2)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn edge_fraction_should_be_one_half_at_the_pixel_centre_and_saturate_far_away() {
        for sigma in [0.0, 0.1, 0.6, 2.0] {
            assert_abs_diff_eq!(edge_fraction(0.0, sigma), 0.5, epsilon = 1e-14);
            assert_abs_diff_eq!(edge_fraction(-20.0, sigma), 1.0, epsilon = 1e-14);
            assert_abs_diff_eq!(edge_fraction(20.0, sigma), 0.0, epsilon = 1e-14);
        }
    }

    #[test]
    fn edge_fraction_should_match_a_brute_force_pixel_integral() {
        // Integrate the blurred step over the pixel by the midpoint rule.
        let sigma = 0.6;
        for &s in &[-1.3, -0.7, -0.2, 0.0, 0.15, 0.5, 0.9, 1.7] {
            let n = 20_000;
            let mut acc = 0.0;
            for k in 0..n {
                let x = -0.5 + (k as f64 + 0.5) / n as f64;
                // light from x' > s blurred to x: Phi((x - s)/sigma)
                acc += norm_cdf((x - s) / sigma);
            }
            assert_abs_diff_eq!(edge_fraction(s, sigma), acc / n as f64, epsilon = 1e-8);
        }
    }

    #[test]
    fn edge_fraction_derivatives_should_match_finite_differences() {
        for &sigma in &[0.2, 0.6, 1.5] {
            for &s in &[-1.1, -0.3, 0.0, 0.4, 1.2] {
                let h = 1e-6;
                let (ds, dsig) = edge_fraction_derivatives(s, sigma);
                let fd_s = (edge_fraction(s + h, sigma) - edge_fraction(s - h, sigma)) / (2.0 * h);
                let fd_sig =
                    (edge_fraction(s, sigma + h) - edge_fraction(s, sigma - h)) / (2.0 * h);
                assert_abs_diff_eq!(ds, fd_s, epsilon = 1e-7);
                assert_abs_diff_eq!(dsig, fd_sig, epsilon = 1e-7);
            }
        }
    }

    #[test]
    fn combined_evaluation_should_agree_with_the_separate_functions() {
        for &sigma in &[0.05, 0.6, 1.5] {
            for k in 0..401 {
                let s = -6.0 + 12.0 * k as f64 / 400.0;
                let (e, ds, dsig) = edge_fraction_with_derivatives(s, sigma);
                let (ds2, dsig2) = edge_fraction_derivatives(s, sigma);
                assert_abs_diff_eq!(e, edge_fraction(s, sigma), epsilon = 1e-15);
                assert_abs_diff_eq!(ds, ds2, epsilon = 1e-11);
                assert_abs_diff_eq!(dsig, dsig2, epsilon = 1e-11);
            }
        }
    }
}
