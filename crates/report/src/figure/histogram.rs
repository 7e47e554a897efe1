//! Histograms of one quantity, standalone or as the diagonal of a corner plot.

use std::path::Path;

use plotters::element::Rectangle;
use plotters::style::Color;

use super::axis::{Axis, Frame, FrameOptions, Unit};
use super::data::{default_bins, histogram_counts};
use super::render::{
    chart, chart_legend, colour, draw_run, mesh, render, Chart, DrawError, LegendEntry, Margins,
    MeshParts, Occupancy, Swatch, DEFAULT_SIZE,
};
use super::style::{Dash, Rgb};
use super::FigureError;

/// Bin counts of values over an x frame, ready to draw.
pub(crate) struct Binned {
    /// Plot-coordinate bin edges, `counts.len() + 1` of them.
    pub edges: Vec<f64>,
    /// Number of values per bin.
    pub counts: Vec<usize>,
}

impl Binned {
    /// Bin SI `values` into `bins` equal bins over the drawable range of `fx` (the
    /// data range before padding, so that no bin lies outside the data).
    pub fn new(values: &[f64], fx: &Frame, data_lo: f64, data_hi: f64, bins: usize) -> Binned {
        let plot: Vec<f64> = values.iter().filter_map(|&v| fx.map(v)).collect();
        let (lo, hi) = if data_hi > data_lo {
            (data_lo, data_hi)
        } else {
            (fx.lo(), fx.hi())
        };
        let counts = histogram_counts(&plot, lo, hi, bins);
        let w = (hi - lo) / counts.len() as f64;
        let edges = (0..=counts.len()).map(|i| lo + w * i as f64).collect();
        Binned { edges, counts }
    }

    pub fn max_count(&self) -> usize {
        self.counts.iter().copied().max().unwrap_or(0)
    }
}

/// Draw bars of a binned histogram (y in counts).
pub(crate) fn draw_bars(ch: &mut Chart, b: &Binned, c: Rgb) -> Result<(), DrawError> {
    let fill = colour(c).mix(0.55).filled();
    ch.draw_series(
        b.counts
            .iter()
            .enumerate()
            .filter(|(_, &n)| n > 0)
            .map(|(i, &n)| Rectangle::new([(b.edges[i], 0.0), (b.edges[i + 1], n as f64)], fill)),
    )?;
    // An outline along the bar tops keeps narrow bars readable.
    let mut outline = Vec::with_capacity(2 * b.counts.len() + 2);
    outline.push((b.edges[0], 0.0));
    for (i, &n) in b.counts.iter().enumerate() {
        outline.push((b.edges[i], n as f64));
        outline.push((b.edges[i + 1], n as f64));
    }
    outline.push((b.edges[b.counts.len()], 0.0));
    draw_run(ch, &outline, c, Dash::Solid, 1)
}

/// The plot-coordinate range of the drawable values (`None` if there are none).
pub(crate) fn data_range(values: &[f64], fx: &Frame) -> Option<(f64, f64)> {
    values
        .iter()
        .filter_map(|&v| fx.map(v))
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Histogram of SI `values` on axis `x` (log axes get log-spaced bins), with an
/// optional vertical "truth" line. `bins` defaults to about √n, between 10 and 40.
///
/// Non-finite values are ignored; with none left the plot is empty and says "no data".
/// Constant values fall into one bar inside a widened range.
///
/// # Errors
/// [`FigureError::Io`] if the file cannot be written.
pub fn histogram(
    path: &Path,
    title: &str,
    x: &Axis,
    values: &[f64],
    bins: Option<usize>,
    truth: Option<f64>,
) -> Result<(), FigureError> {
    let with_truth: Vec<f64> = values.iter().copied().chain(truth).collect();
    let fx = Frame::fit(x, with_truth, FrameOptions::default());
    let n = values.iter().filter(|&&v| fx.map(v).is_some()).count();
    let bins = bins.unwrap_or_else(|| default_bins(n)).max(1);
    let (lo, hi) = data_range(values, &fx).unwrap_or((fx.lo(), fx.hi()));
    let binned = Binned::new(values, &fx, lo, hi, bins);
    let count_axis = Axis::new("Count", Unit::None);
    let fy = Frame::fit(
        &count_axis,
        [0.0, binned.max_count().max(1) as f64],
        FrameOptions {
            from_zero: true,
            pad: 0.05,
            ..FrameOptions::default()
        },
    );
    let fy = if n == 0 {
        Frame::fit(&count_axis, [], FrameOptions::default())
    } else {
        fy
    };
    let x_title = x.title();
    render(path, DEFAULT_SIZE, title, |area| {
        let mut ch = chart(area, &fx, &fy, Margins::standard(&fy))?;
        mesh(&mut ch, &fx, &fy, MeshParts::titled(&x_title, "Count"))?;
        let mut occ = Occupancy::new(&ch);
        if n > 0 {
            draw_bars(&mut ch, &binned, Rgb::MEASURED)?;
            for (i, &c) in binned.counts.iter().enumerate() {
                let y = c as f64;
                occ.mark_run(&ch, &[(binned.edges[i], y), (binned.edges[i + 1], y)]);
                // Bars fill the area below their tops: mark it too.
                occ.mark_run(&ch, &[(binned.edges[i], 0.0), (binned.edges[i], y)]);
            }
        }
        let mut legend = vec![LegendEntry {
            label: format!("{n} values"),
            swatch: Swatch::Band {
                colour: Rgb::MEASURED,
                opacity: 0.55,
            },
        }];
        if let Some(t) = truth.and_then(|t| fx.map(t)) {
            draw_run(
                &mut ch,
                &[(t, fy.lo()), (t, fy.hi())],
                Rgb::TRUTH,
                Dash::Dashed,
                2,
            )?;
            occ.mark_run(&ch, &[(t, fy.lo()), (t, fy.hi())]);
            legend.push(LegendEntry {
                label: "truth".into(),
                swatch: Swatch::Line {
                    colour: Rgb::TRUTH,
                    dash: Dash::Dashed,
                    width: 2,
                    markers: false,
                },
            });
        }
        chart_legend(&ch, &legend, &occ)
    })
}
