//! Savitzky-Golay smoothing and differentiation of uniformly sampled series.
//!
//! The paper low-pass filters measured displacements before differentiating them into
//! velocities ("Digital Image Processing"). beadfit uses a Savitzky-Golay filter
//! (Savitzky & Golay, *Anal. Chem.* 36 (1964) 1627): at each sample, a polynomial of
//! degree `order` is fitted by least squares to the `2 * half_window + 1` samples around
//! it and evaluated (or differentiated) there. Near the ends the window is shifted inward
//! (same width, asymmetric), so no sample is lost and no padding is invented. The filter
//! passes polynomials of degree <= `order` exactly — the property the tests check.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Savitzky-Golay settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SavitzkyGolay {
    /// Samples on each side of the centre. Default 3 (a 7-sample window: 63 us at the
    /// paper's 111,111 frames/s, well below the PTFE pulse width and about the steel one).
    pub half_window: usize,
    /// Polynomial degree. Default 3.
    pub order: usize,
}

impl Default for SavitzkyGolay {
    fn default() -> Self {
        SavitzkyGolay {
            half_window: 3,
            order: 3,
        }
    }
}

/// A bad filter request.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SmoothError {
    /// The window is too small for the degree, or the series too short for the window.
    #[error("a Savitzky-Golay filter of degree {order} needs a window of more than {order} samples and a series at least as long (window {window}, series {len})")]
    Window {
        /// Degree.
        order: usize,
        /// Window length.
        window: usize,
        /// Series length.
        len: usize,
    },
}

impl SavitzkyGolay {
    /// Weights that give the `deriv`-th derivative at offset `at` (in samples, relative to
    /// the window's first sample) from the window's samples, for sample spacing `dt`.
    fn weights(&self, at: usize, deriv: usize, dt: f64) -> Vec<f64> {
        let w = 2 * self.half_window + 1;
        let p = self.order + 1;
        // Vandermonde in units of samples, centred at `at`.
        let v = DMatrix::from_fn(w, p, |i, j| (i as f64 - at as f64).powi(j as i32));
        // Least-squares coefficients c = (V^T V)^-1 V^T y; the derivative at the centre is
        // deriv! c_deriv / dt^deriv.
        let vt = v.transpose();
        let gram = &vt * &v;
        let inv = gram.try_inverse().unwrap_or_else(|| DMatrix::zeros(p, p));
        let row = inv.row(deriv) * vt;
        let fact: f64 = (1..=deriv).map(|k| k as f64).product();
        row.iter()
            .map(|x| x * fact / dt.powi(deriv as i32))
            .collect()
    }

    /// Filters `y` (spacing `dt`): `deriv = 0` smooths, `1` gives the first derivative.
    ///
    /// ```
    /// use beadfit_measure::smooth::SavitzkyGolay;
    /// let y: Vec<f64> = (0..20).map(|j| 2.0 * j as f64 * 0.1).collect();
    /// let v = SavitzkyGolay::default().apply(&y, 0.1, 1).unwrap();
    /// assert!(v.iter().all(|d| (d - 2.0).abs() < 1e-9));
    /// ```
    pub fn apply(&self, y: &[f64], dt: f64, deriv: usize) -> Result<Vec<f64>, SmoothError> {
        let w = 2 * self.half_window + 1;
        if self.order >= w || y.len() < w || deriv > self.order {
            return Err(SmoothError::Window {
                order: self.order,
                window: w,
                len: y.len(),
            });
        }
        let h = self.half_window;
        let centre = self.weights(h, deriv, dt);
        let mut out = vec![0.0; y.len()];
        for (j, o) in out.iter_mut().enumerate() {
            let (start, weights) = if j < h {
                (0, None)
            } else if j + h >= y.len() {
                (y.len() - w, None)
            } else {
                (j - h, Some(&centre))
            };
            let owned;
            let wts = match weights {
                Some(c) => c,
                None => {
                    owned = self.weights(j - start, deriv, dt);
                    &owned
                }
            };
            let window = DVector::from_column_slice(&y[start..start + w]);
            *o = wts.iter().zip(window.iter()).map(|(a, b)| a * b).sum();
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn cubic_polynomials_pass_exactly_with_their_derivative() {
        let dt = 9e-6;
        let f = |t: f64| 1e-5 + 3.0 * t - 2e4 * t * t + 5e8 * t * t * t;
        let df = |t: f64| 3.0 - 4e4 * t + 1.5e9 * t * t;
        let y: Vec<f64> = (0..40).map(|j| f(j as f64 * dt)).collect();
        let sg = SavitzkyGolay::default();
        let s = sg.apply(&y, dt, 0).unwrap();
        let d = sg.apply(&y, dt, 1).unwrap();
        for j in 0..40 {
            let t = j as f64 * dt;
            assert_relative_eq!(s[j], f(t), max_relative = 1e-9);
            assert_relative_eq!(d[j], df(t), max_relative = 1e-6, epsilon = 1e-9);
        }
    }

    #[test]
    fn smoothing_reduces_white_noise_variance() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let y: Vec<f64> = (0..5000).map(|_| noise.sample(&mut rng)).collect();
        let s = SavitzkyGolay::default().apply(&y, 1.0, 0).unwrap();
        let var = s[10..4990].iter().map(|x| x * x).sum::<f64>() / 4980.0;
        // Variance reduction of a 7-point cubic SG filter: sum of squared weights = 0.333.
        assert!((var - 0.333).abs() < 0.03, "variance {var}");
    }

    #[test]
    fn bad_windows_are_errors() {
        let sg = SavitzkyGolay {
            half_window: 1,
            order: 3,
        };
        assert!(sg.apply(&[0.0; 10], 1.0, 0).is_err());
        assert!(SavitzkyGolay::default().apply(&[0.0; 4], 1.0, 0).is_err());
    }
}
