//! Observations with error bars against a model curve and its predictive band
//! (the paper's Figs. 6 and 8: arrival time and peak force versus bead number).

use std::path::Path;

use plotters::element::{EmptyElement, PathElement};
use plotters::style::Color;

use super::axis::{Axis, Frame, FrameOptions};
use super::data::{check_len, drawable_pairs, runs};
use super::render::{
    chart, chart_legend, colour, draw_markers, draw_polygon, draw_run, mesh, render, Chart,
    DrawError, LegendEntry, Margins, MeshParts, Occupancy, Swatch, DEFAULT_SIZE,
};
use super::style::{Dash, Rgb};
use super::FigureError;

/// Measured points, optionally with a standard deviation each (error bars ±sigma).
#[derive(Debug, Clone, PartialEq)]
pub struct Observations {
    /// Legend text, e.g. "measured".
    pub label: String,
    /// Abscissae (SI).
    pub x: Vec<f64>,
    /// Values (SI), as many as `x`.
    pub y: Vec<f64>,
    /// Standard deviations (SI), as many as `x`; non-finite or negative ones draw no bar.
    pub sigma: Option<Vec<f64>>,
}

/// A curve given by SI points.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// Abscissae (SI).
    pub x: Vec<f64>,
    /// Values (SI), as many as `x`.
    pub y: Vec<f64>,
}

/// A shaded interval, e.g. the 90 % posterior-predictive interval.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// Legend text, e.g. "90 % predictive".
    pub label: String,
    /// Abscissae (SI), increasing.
    pub x: Vec<f64>,
    /// Lower bound (SI), as many as `x`.
    pub lower: Vec<f64>,
    /// Upper bound (SI), as many as `x`.
    pub upper: Vec<f64>,
}

/// Everything [`points_with_band`] can draw; absent parts are skipped.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BandFigure {
    /// Blue points with error bars.
    pub observed: Option<Observations>,
    /// Red model curve (e.g. the posterior-mean prediction).
    pub model: Option<Curve>,
    /// Translucent red band around the model.
    pub band: Option<Band>,
    /// Black dashed curve of the known truth (synthetic studies).
    pub truth: Option<Curve>,
}

/// Opacity of the band fill.
const BAND_OPACITY: f64 = 0.22;
/// Half width of error-bar caps in pixels.
const CAP: i32 = 4;

/// Draw observations as blue points with ±sigma error bars over a red model curve and a
/// translucent band, with an optional dashed black truth curve (Figs. 6 and 8: the
/// paper's blue circles and red curves). The band is a filled polygon; where a bound
/// is not finite the band is split there. A legend is drawn when two or more parts are
/// present.
///
/// # Errors
/// [`FigureError::LengthMismatch`] if any part's arrays differ in length;
/// [`FigureError::Io`] if the file cannot be written.
pub fn points_with_band(
    path: &Path,
    title: &str,
    x: &Axis,
    y: &Axis,
    data: &BandFigure,
) -> Result<(), FigureError> {
    if let Some(o) = &data.observed {
        check_len(path, || "observed y".into(), o.x.len(), o.y.len())?;
        if let Some(s) = &o.sigma {
            check_len(path, || "observed sigma".into(), o.x.len(), s.len())?;
        }
    }
    for (name, c) in [("model", &data.model), ("truth", &data.truth)] {
        if let Some(c) = c {
            check_len(path, || format!("{name} y"), c.x.len(), c.y.len())?;
        }
    }
    if let Some(b) = &data.band {
        check_len(path, || "band lower".into(), b.x.len(), b.lower.len())?;
        check_len(path, || "band upper".into(), b.x.len(), b.upper.len())?;
    }

    let mut px = Vec::new();
    let mut py = Vec::new();
    let mut take = |xv: &[f64], yv: &[f64]| {
        for (a, b) in drawable_pairs(x, y, xv, yv) {
            px.push(a);
            py.push(b);
        }
    };
    if let Some(o) = &data.observed {
        take(&o.x, &o.y);
        if let Some(s) = &o.sigma {
            let hi: Vec<f64> = o.y.iter().zip(s).map(|(v, s)| v + s).collect();
            let lo: Vec<f64> = o.y.iter().zip(s).map(|(v, s)| v - s).collect();
            take(&o.x, &hi);
            take(&o.x, &lo);
        }
    }
    for c in [&data.model, &data.truth].into_iter().flatten() {
        take(&c.x, &c.y);
    }
    if let Some(b) = &data.band {
        take(&b.x, &b.lower);
        take(&b.x, &b.upper);
    }
    let fx = Frame::fit(x, px, FrameOptions::default());
    let fy = Frame::fit(y, py, FrameOptions::default());
    let (x_title, y_title) = (x.title(), y.title());

    render(path, DEFAULT_SIZE, title, |area| {
        let mut ch = chart(area, &fx, &fy, Margins::standard(&fy))?;
        mesh(&mut ch, &fx, &fy, MeshParts::titled(&x_title, &y_title))?;
        let mut occ = Occupancy::new(&ch);
        let mut legend = Vec::new();
        if let Some(b) = &data.band {
            for poly in band_polygons(b, &fx, &fy) {
                let n = poly.len() / 2;
                occ.mark_run(&ch, &poly[..n]);
                occ.mark_run(&ch, &poly[n..]);
                draw_polygon(&mut ch, poly, Rgb::MODEL, BAND_OPACITY)?;
            }
            legend.push(LegendEntry {
                label: b.label.clone(),
                swatch: Swatch::Band {
                    colour: Rgb::MODEL,
                    opacity: BAND_OPACITY,
                },
            });
        }
        for (c, colour, dash) in [
            (&data.model, Rgb::MODEL, Dash::Solid),
            (&data.truth, Rgb::TRUTH, Dash::Dashed),
        ] {
            if let Some(c) = c {
                for run in runs(&c.x, &c.y, &fx, &fy) {
                    draw_run(&mut ch, &run, colour, dash, 2)?;
                    occ.mark_run(&ch, &run);
                }
                legend.push(LegendEntry {
                    label: c.label.clone(),
                    swatch: Swatch::Line {
                        colour,
                        dash,
                        width: 2,
                        markers: false,
                    },
                });
            }
        }
        if let Some(o) = &data.observed {
            if let Some(s) = &o.sigma {
                error_bars(&mut ch, o, s, &fx, &fy, &mut occ)?;
            }
            let points: Vec<(f64, f64)> = runs(&o.x, &o.y, &fx, &fy).concat();
            draw_markers(&mut ch, &points, Rgb::MEASURED, 4)?;
            occ.mark_points(&ch, &points);
            legend.push(LegendEntry {
                label: o.label.clone(),
                swatch: Swatch::Point {
                    colour: Rgb::MEASURED,
                    error_bar: o.sigma.is_some(),
                },
            });
        }
        // Legend rows: observations first, then band, model and truth.
        legend.rotate_right(usize::from(data.observed.is_some()));
        chart_legend(&ch, &legend, &occ)
    })
}

/// Closed polygons (upper bound forward, lower bound back) over the runs where x and
/// both bounds can be drawn.
fn band_polygons(b: &Band, fx: &Frame, fy: &Frame) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut upper: Vec<(f64, f64)> = Vec::new();
    let mut lower: Vec<(f64, f64)> = Vec::new();
    let mut flush = |upper: &mut Vec<(f64, f64)>, lower: &mut Vec<(f64, f64)>| {
        if upper.len() >= 2 {
            let mut poly = std::mem::take(upper);
            poly.extend(lower.drain(..).rev());
            out.push(poly);
        }
        upper.clear();
        lower.clear();
    };
    for i in 0..b.x.len() {
        match (fx.map(b.x[i]), fy.map(b.lower[i]), fy.map(b.upper[i])) {
            (Some(x), Some(lo), Some(hi)) => {
                upper.push((x, hi));
                lower.push((x, lo));
            }
            _ => flush(&mut upper, &mut lower),
        }
    }
    flush(&mut upper, &mut lower);
    out
}

/// Vertical ±sigma bars with small caps. On a log axis a lower end at or below zero
/// is drawn to the bottom of the plot.
fn error_bars(
    ch: &mut Chart,
    o: &Observations,
    sigma: &[f64],
    fx: &Frame,
    fy: &Frame,
    occ: &mut Occupancy,
) -> Result<(), DrawError> {
    let style = colour(Rgb::MEASURED).stroke_width(1);
    for ((&xi, &yi), &s) in o.x.iter().zip(&o.y).zip(sigma) {
        if !(s.is_finite() && s > 0.0) {
            continue;
        }
        let (Some(x), Some(_)) = (fx.map(xi), fy.map(yi)) else {
            continue;
        };
        let Some(hi) = fy.map(yi + s) else {
            continue;
        };
        let lo = fy.map(yi - s).unwrap_or(fy.lo());
        ch.draw_series(std::iter::once(PathElement::new(
            vec![(x, lo), (x, hi)],
            style,
        )))?;
        for end in [lo, hi] {
            ch.draw_series(std::iter::once(
                EmptyElement::at((x, end)) + PathElement::new(vec![(-CAP, 0), (CAP, 0)], style),
            ))?;
        }
        occ.mark_run(ch, &[(x, lo), (x, hi)]);
    }
    Ok(())
}
