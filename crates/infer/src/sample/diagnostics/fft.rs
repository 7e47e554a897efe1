//! A small iterative radix-2 complex FFT, used for autocovariances.
//!
//! Series are zero-padded to a power of two at least twice their length, so the circular
//! correlation computed through the FFT equals the linear one (no wrap-around), as in emcee's
//! `function_1d` and ArviZ's `autocov`.

use std::f64::consts::PI;

/// Smallest power of two `>= n` (1 for `n = 0`).
pub(crate) fn next_pow_two(n: usize) -> usize {
    n.max(1).next_power_of_two()
}

/// Precomputed twiddle factors `exp(-2 pi i k / n)`, `k < n/2`, for transforms of length `n`.
pub(crate) struct Fft {
    n: usize,
    cos: Vec<f64>,
    sin: Vec<f64>,
}

impl Fft {
    /// Plans transforms of length `n` (a power of two).
    pub(crate) fn new(n: usize) -> Self {
        debug_assert!(n.is_power_of_two());
        let half = n / 2;
        let (cos, sin) = (0..half)
            .map(|k| {
                let angle = -2.0 * PI * k as f64 / n as f64;
                (angle.cos(), angle.sin())
            })
            .unzip();
        Self { n, cos, sin }
    }

    /// In-place forward (`inverse = false`) or unnormalized inverse transform.
    pub(crate) fn transform(&self, re: &mut [f64], im: &mut [f64], inverse: bool) {
        let n = self.n;
        assert_eq!(re.len(), n);
        assert_eq!(im.len(), n);
        if n <= 1 {
            return;
        }
        // Bit-reversal permutation.
        let bits = n.trailing_zeros();
        for i in 0..n {
            let j = i.reverse_bits() >> (usize::BITS - bits);
            if j > i {
                re.swap(i, j);
                im.swap(i, j);
            }
        }
        let sign = if inverse { -1.0 } else { 1.0 };
        let mut len = 2;
        while len <= n {
            let stride = n / len;
            let half = len / 2;
            for start in (0..n).step_by(len) {
                for k in 0..half {
                    let wr = self.cos[k * stride];
                    let wi = sign * self.sin[k * stride];
                    let a = start + k;
                    let b = a + half;
                    let tr = re[b] * wr - im[b] * wi;
                    let ti = re[b] * wi + im[b] * wr;
                    re[b] = re[a] - tr;
                    im[b] = im[a] - ti;
                    re[a] += tr;
                    im[a] += ti;
                }
            }
            len *= 2;
        }
    }
}

/// Biased autocovariance `c_t = (1/n) sum_{i < n-t} (x_i - mu)(x_{i+t} - mu)`, `t = 0..n`,
/// about the given centre `mu`, by FFT with zero padding (Geyer 1992 recommends the biased
/// estimator).
pub(crate) fn autocovariance_about(x: &[f64], mu: f64) -> Vec<f64> {
    let n = x.len();
    if n == 0 {
        return Vec::new();
    }
    let m = next_pow_two(2 * n);
    let fft = Fft::new(m);
    let mut re = vec![0.0; m];
    let mut im = vec![0.0; m];
    for (r, &v) in re.iter_mut().zip(x) {
        *r = v - mu;
    }
    fft.transform(&mut re, &mut im, false);
    for (r, i) in re.iter_mut().zip(im.iter_mut()) {
        *r = *r * *r + *i * *i;
        *i = 0.0;
    }
    fft.transform(&mut re, &mut im, true);
    let scale = 1.0 / (m as f64 * n as f64);
    re.truncate(n);
    for r in &mut re {
        *r *= scale;
    }
    re
}

/// `sum_j w_j c_j(t)`, `t = 0..n`, where `c_j` is the biased autocovariance of series `j`
/// (length `n`) about its centre `mu_j` (see [`autocovariance_about`]).
///
/// Two real series are transformed with one complex FFT (`z = a + i b`, then
/// `A_k = (Z_k + conj Z_{m-k}) / 2`, `B_k = (Z_k - conj Z_{m-k}) / 2i`), their power spectra
/// are accumulated with the weights, and a single inverse FFT gives the weighted sum.
pub(crate) fn weighted_autocovariance_sum(series: &[(&[f64], f64, f64)], n: usize) -> Vec<f64> {
    if n == 0 || series.is_empty() {
        return vec![0.0; n];
    }
    let m = next_pow_two(2 * n);
    let fft = Fft::new(m);
    let mut power = vec![0.0; m];
    let mut re = vec![0.0; m];
    let mut im = vec![0.0; m];
    for pair in series.chunks(2) {
        re.iter_mut().for_each(|v| *v = 0.0);
        im.iter_mut().for_each(|v| *v = 0.0);
        let (a, mu_a, w_a) = pair[0];
        debug_assert_eq!(a.len(), n);
        for (r, &v) in re.iter_mut().zip(a) {
            *r = v - mu_a;
        }
        if let Some(&(b, mu_b, w_b)) = pair.get(1) {
            debug_assert_eq!(b.len(), n);
            for (i, &v) in im.iter_mut().zip(b) {
                *i = v - mu_b;
            }
            fft.transform(&mut re, &mut im, false);
            for k in 0..m {
                let nk = (m - k) % m;
                let (ar, ai) = (0.5 * (re[k] + re[nk]), 0.5 * (im[k] - im[nk]));
                let (br, bi) = (0.5 * (im[k] + im[nk]), -0.5 * (re[k] - re[nk]));
                power[k] += w_a * (ar * ar + ai * ai) + w_b * (br * br + bi * bi);
            }
        } else {
            fft.transform(&mut re, &mut im, false);
            for k in 0..m {
                power[k] += w_a * (re[k] * re[k] + im[k] * im[k]);
            }
        }
    }
    im.iter_mut().for_each(|v| *v = 0.0);
    fft.transform(&mut power, &mut im, true);
    let scale = 1.0 / (m as f64 * n as f64);
    power.truncate(n);
    for p in &mut power {
        *p *= scale;
    }
    power
}

/// Direct `O(n^2)` autocovariance, same definition as [`autocovariance_about`] (tests).
#[cfg(test)]
pub(crate) fn autocovariance_direct(x: &[f64], mu: f64) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|t| {
            (0..n - t)
                .map(|i| (x[i] - mu) * (x[i + t] - mu))
                .sum::<f64>()
                / n as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn fft_of_impulse_should_be_flat() {
        let fft = Fft::new(8);
        let mut re = vec![0.0; 8];
        let mut im = vec![0.0; 8];
        re[0] = 1.0;
        fft.transform(&mut re, &mut im, false);
        for k in 0..8 {
            assert_relative_eq!(re[k], 1.0, epsilon = 1e-15);
            assert_relative_eq!(im[k], 0.0, epsilon = 1e-15);
        }
    }

    #[test]
    fn fft_should_match_direct_dft_and_invert() {
        let n = 16;
        let x: Vec<f64> = (0..n)
            .map(|i| ((i * 7 % 5) as f64).sin() + i as f64 * 0.1)
            .collect();
        let fft = Fft::new(n);
        let mut re = x.clone();
        let mut im = vec![0.0; n];
        fft.transform(&mut re, &mut im, false);
        for k in 0..n {
            let (mut dr, mut di) = (0.0, 0.0);
            for (j, &v) in x.iter().enumerate() {
                let a = -2.0 * PI * (j * k) as f64 / n as f64;
                dr += v * a.cos();
                di += v * a.sin();
            }
            assert_relative_eq!(re[k], dr, epsilon = 1e-12);
            assert_relative_eq!(im[k], di, epsilon = 1e-12);
        }
        fft.transform(&mut re, &mut im, true);
        for k in 0..n {
            assert_relative_eq!(re[k] / n as f64, x[k], epsilon = 1e-13);
        }
    }

    #[test]
    fn paired_weighted_sum_should_match_separate_autocovariances() {
        for count in [1usize, 2, 3, 6] {
            let n = 37;
            let xs: Vec<Vec<f64>> = (0..count)
                .map(|j| {
                    (0..n)
                        .map(|i| ((i * (j + 3)) as f64 * 0.61).sin() + j as f64)
                        .collect()
                })
                .collect();
            let spec: Vec<(&[f64], f64, f64)> = xs
                .iter()
                .enumerate()
                .map(|(j, x)| (x.as_slice(), 0.1 * j as f64, 1.0 + j as f64))
                .collect();
            let sum = weighted_autocovariance_sum(&spec, n);
            let mut direct = vec![0.0; n];
            for &(x, mu, w) in &spec {
                for (d, c) in direct.iter_mut().zip(autocovariance_direct(x, mu)) {
                    *d += w * c;
                }
            }
            for (a, b) in sum.iter().zip(&direct) {
                assert_relative_eq!(a, b, epsilon = 1e-11, max_relative = 1e-11);
            }
        }
    }

    #[test]
    fn fft_autocovariance_should_match_direct_sum() {
        for n in [1usize, 2, 3, 5, 17, 100] {
            let x: Vec<f64> = (0..n).map(|i| ((i * i) as f64 * 0.37).cos()).collect();
            let mu = x.iter().sum::<f64>() / n as f64;
            let a = autocovariance_about(&x, mu);
            let b = autocovariance_direct(&x, mu);
            for (u, v) in a.iter().zip(&b) {
                assert_relative_eq!(u, v, epsilon = 1e-12);
            }
        }
    }
}
