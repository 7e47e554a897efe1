//! Data preparation shared by the figures: finite runs, decimation, histograms, quantiles.

use std::path::Path;

use super::axis::{plot_coord, Axis, Frame};
use super::FigureError;

/// A polyline in plot coordinates.
pub(crate) type Run = Vec<(f64, f64)>;

/// Map SI pairs through two frames and split them into runs of drawable points:
/// a point that cannot be shown (NaN, infinite, non-positive on a log axis) ends a run,
/// so lines have gaps there instead of jumping.
pub(crate) fn runs(x: &[f64], y: &[f64], fx: &Frame, fy: &Frame) -> Vec<Run> {
    runs_shifted(x, y, 0.0, fx, fy)
}

/// Like [`runs`], adding `shift` (SI) to every y value first (waterfall offsets).
pub(crate) fn runs_shifted(x: &[f64], y: &[f64], shift: f64, fx: &Frame, fy: &Frame) -> Vec<Run> {
    let mut out = Vec::new();
    let mut cur: Run = Vec::new();
    for (&xi, &yi) in x.iter().zip(y) {
        match (fx.map(xi), fy.map(yi + shift)) {
            (Some(px), Some(py)) => cur.push((px, py)),
            _ => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Reduce a long run with increasing x to at most about `2 * buckets` points by keeping,
/// in order, the minimum and maximum of each of `buckets` equal slices. Lines drawn from
/// the result look like the full line at the figure's resolution. Runs that are short or
/// whose x is not non-decreasing are returned unchanged.
pub(crate) fn decimate(run: Run, buckets: usize) -> Run {
    if buckets == 0 || run.len() <= 4 * buckets || !run.windows(2).all(|w| w[0].0 <= w[1].0) {
        return run;
    }
    let n = run.len();
    let mut out = Vec::with_capacity(2 * buckets + 2);
    for b in 0..buckets {
        let (s, e) = (b * n / buckets, (b + 1) * n / buckets);
        if s >= e {
            continue;
        }
        let slice = &run[s..e];
        let (mut imin, mut imax) = (0, 0);
        for (i, p) in slice.iter().enumerate() {
            if p.1 < slice[imin].1 {
                imin = i;
            }
            if p.1 > slice[imax].1 {
                imax = i;
            }
        }
        let (a, b) = if imin <= imax {
            (imin, imax)
        } else {
            (imax, imin)
        };
        out.push(slice[a]);
        if b != a {
            out.push(slice[b]);
        }
    }
    out
}

/// Counts of `values` (plot coordinates) in `bins` equal bins over `[lo, hi]`;
/// values outside the range or non-finite are not counted.
pub(crate) fn histogram_counts(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<usize> {
    let mut counts = vec![0usize; bins.max(1)];
    let width = (hi - lo) / counts.len() as f64;
    if !(width.is_finite() && width > 0.0) {
        return counts;
    }
    for &v in values {
        if v.is_finite() && v >= lo && v <= hi {
            let i = (((v - lo) / width) as usize).min(counts.len() - 1);
            counts[i] += 1;
        }
    }
    counts
}

/// Default number of histogram bins for `n` values: about √n, between 10 and 40.
pub(crate) fn default_bins(n: usize) -> usize {
    ((n as f64).sqrt().ceil() as usize).clamp(10, 40)
}

/// The `q`-quantile (0..=1) of sorted finite values, by linear interpolation.
pub(crate) fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let i = pos.floor() as usize;
    let j = (i + 1).min(sorted.len() - 1);
    let f = pos - i as f64;
    Some(sorted[i] + f * (sorted[j] - sorted[i]))
}

/// Stride that keeps at most `max` of `n` items (every stride-th one).
pub(crate) fn thinning_stride(n: usize, max: usize) -> usize {
    if max == 0 {
        return usize::MAX;
    }
    n.div_ceil(max).max(1)
}

/// Check that a parallel array has the expected length.
pub(crate) fn check_len(
    path: &Path,
    what: impl FnOnce() -> String,
    expected: usize,
    found: usize,
) -> Result<(), FigureError> {
    if expected == found {
        Ok(())
    } else {
        Err(FigureError::LengthMismatch {
            path: path.to_path_buf(),
            what: what(),
            expected,
            found,
        })
    }
}

/// The SI pairs of `x`, `y` that can be shown on the two axes (both finite, positive on
/// a log axis), for fitting frames to what will actually be drawn.
pub(crate) fn drawable_pairs<'a>(
    xa: &'a Axis,
    ya: &'a Axis,
    x: &'a [f64],
    y: &'a [f64],
) -> impl Iterator<Item = (f64, f64)> + 'a {
    x.iter()
        .zip(y)
        .map(|(&a, &b)| (a, b))
        .filter(move |&(a, b)| plot_coord(xa, a).is_some() && plot_coord(ya, b).is_some())
}
