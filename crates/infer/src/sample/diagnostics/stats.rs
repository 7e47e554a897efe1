//! Point summaries of pooled draws: mean, standard deviation, quantiles and the highest
//! density interval.

/// Arithmetic mean (`NaN` for no values).
pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample variance with denominator `n - 1` (`NaN` for fewer than 2 values).
pub fn variance(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 2 {
        return f64::NAN;
    }
    let m = mean(x);
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n as f64 - 1.0)
}

/// Sample standard deviation (denominator `n - 1`).
pub fn sd(x: &[f64]) -> f64 {
    variance(x).sqrt()
}

/// A sorted copy of `x`, or `None` if it is empty or holds a `NaN`.
pub(crate) fn sorted(x: &[f64]) -> Option<Vec<f64>> {
    if x.is_empty() || x.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    Some(s)
}

/// Quantile of already sorted values by linear interpolation between order statistics
/// (Hyndman & Fan 1996 type 7: R's and NumPy's default, used by posterior and ArviZ).
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 || !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    let h = (n as f64 - 1.0) * p;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let frac = h - lo as f64;
    if frac == 0.0 {
        sorted[lo]
    } else {
        sorted[lo] + frac * (sorted[hi] - sorted[lo])
    }
}

/// Type-7 quantile of `x` (`NaN` if `x` is empty or holds a `NaN`).
pub fn quantile(x: &[f64], p: f64) -> f64 {
    match sorted(x) {
        Some(s) => quantile_sorted(&s, p),
        None => f64::NAN,
    }
}

/// Highest density interval: the shortest interval between two draws that contains
/// `floor(prob * n) + 1` of the `n` draws (ArviZ `hdi(method="nearest")`; Chen & Shao 1999).
/// Returns `(NaN, NaN)` if there are too few draws or a `NaN`.
pub fn hdi(x: &[f64], prob: f64) -> (f64, f64) {
    match sorted(x) {
        Some(s) => hdi_sorted(&s, prob),
        None => (f64::NAN, f64::NAN),
    }
}

/// [`hdi`] of already sorted values.
pub fn hdi_sorted(sorted: &[f64], prob: f64) -> (f64, f64) {
    let n = sorted.len();
    let inc = (prob * n as f64).floor() as usize;
    if n == 0 || inc >= n || !(0.0..=1.0).contains(&prob) {
        return (f64::NAN, f64::NAN);
    }
    let mut best = 0;
    let mut best_width = f64::INFINITY;
    for i in 0..n - inc {
        let w = sorted[i + inc] - sorted[i];
        if w < best_width {
            best_width = w;
            best = i;
        }
    }
    (sorted[best], sorted[best + inc])
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn type7_quantiles_should_match_numpy() {
        // numpy.quantile([3, 1, 4, 1, 5, 9, 2, 6], [0.05, 0.5, 0.95])
        //   = [1.0, 3.5, 7.95]
        let x = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0];
        assert_relative_eq!(quantile(&x, 0.05), 1.0, epsilon = 1e-12);
        assert_relative_eq!(quantile(&x, 0.5), 3.5, epsilon = 1e-12);
        assert_relative_eq!(quantile(&x, 0.95), 7.95, epsilon = 1e-12);
        assert_relative_eq!(quantile(&x, 0.0), 1.0);
        assert_relative_eq!(quantile(&x, 1.0), 9.0);
    }

    #[test]
    fn hdi_should_be_the_shortest_interval() {
        // 10 points; 50% interval spans 5 + 1 points: the dense cluster 0..=5.
        let x = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 20.0, 40.0, 60.0, 80.0];
        assert_eq!(hdi(&x, 0.5), (0.0, 5.0));
        // skewed: HDI is shifted to the dense side compared with the equal-tailed interval.
        let y: Vec<f64> = (1..=1000).map(|i| (i as f64 / 1001.0).powi(3)).collect();
        let (lo, hi) = hdi(&y, 0.9);
        assert_eq!(lo, y[0]);
        assert!(hi < quantile(&y, 0.95));
    }

    #[test]
    fn variance_should_use_n_minus_one() {
        assert_relative_eq!(variance(&[1.0, 2.0, 3.0, 4.0]), 5.0 / 3.0, epsilon = 1e-15);
        assert!(variance(&[1.0]).is_nan());
    }
}
