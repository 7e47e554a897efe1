//! Generic line plots ([`lines`]) and parameter sweeps coloured by the parameter
//! ([`sweep`], the paper's Fig. 11 impurity-size study).

use std::path::Path;

use plotters::chart::ChartBuilder;
use plotters::element::Rectangle;
use plotters::style::{Color, RGBColor};

use super::axis::{Axis, Frame, FrameOptions, Unit};
use super::data::{check_len, decimate, drawable_pairs, runs};
use super::render::{
    chart, chart_legend, draw_markers, draw_run, mesh, render, text_style, y_label_area, Area,
    DrawError, LegendEntry, Margins, MeshParts, Occupancy, Swatch, DEFAULT_SIZE, DESC_SIZE,
    TICK_SIZE,
};
use super::style::{colour_map, palette, Dash, LineStyle, Rgb};
use super::FigureError;

/// One line of a [`lines`] figure: SI values and how to draw them.
#[derive(Debug, Clone, PartialEq)]
pub struct LineSeries {
    /// Legend text.
    pub label: String,
    /// Abscissae (SI).
    pub x: Vec<f64>,
    /// Ordinates (SI), as many as `x`.
    pub y: Vec<f64>,
    /// Colour, dash, width and markers.
    pub style: LineStyle,
}

impl LineSeries {
    /// A series with the default style (next palette colour, solid, 2 px).
    pub fn new(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        LineSeries {
            label: label.into(),
            x,
            y,
            style: LineStyle::default(),
        }
    }

    /// The same series drawn with `style`.
    pub fn with_style(mut self, style: LineStyle) -> Self {
        self.style = style;
        self
    }
}

/// Plot several lines on common axes, e.g. impurity displacements or kinetic,
/// potential and total energies (the paper's Figs. 9 and 10). Use [`Axis::log`] on `y`
/// for a log scale (non-positive values are then skipped).
///
/// A legend is drawn when there are two or more labelled series, in the corner of the
/// plot that hides the least data. Non-finite values leave gaps; series without any
/// drawable point give an empty plot marked "no data".
///
/// # Errors
/// [`FigureError::LengthMismatch`] if a series' `x` and `y` differ in length;
/// [`FigureError::Io`] if the file cannot be written.
pub fn lines(
    path: &Path,
    title: &str,
    x: &Axis,
    y: &Axis,
    series: &[LineSeries],
) -> Result<(), FigureError> {
    for s in series {
        check_len(
            path,
            || format!("series {:?} y", s.label),
            s.x.len(),
            s.y.len(),
        )?;
    }
    let pairs = || series.iter().flat_map(|s| drawable_pairs(x, y, &s.x, &s.y));
    let fx = Frame::fit(x, pairs().map(|p| p.0), FrameOptions::default());
    let fy = Frame::fit(y, pairs().map(|p| p.1), FrameOptions::default());
    let (x_title, y_title) = (x.title(), y.title());
    render(path, DEFAULT_SIZE, title, |area| {
        let mut ch = chart(area, &fx, &fy, Margins::standard(&fy))?;
        mesh(&mut ch, &fx, &fy, MeshParts::titled(&x_title, &y_title))?;
        let mut occ = Occupancy::new(&ch);
        let buckets = ch.plotting_area().dim_in_pixel().0 as usize;
        let mut legend = Vec::new();
        for (i, s) in series.iter().enumerate() {
            let c = s.style.colour.unwrap_or(palette(i));
            for run in runs(&s.x, &s.y, &fx, &fy) {
                let run = if s.style.markers {
                    run
                } else {
                    decimate(run, buckets)
                };
                draw_run(&mut ch, &run, c, s.style.dash, s.style.width)?;
                if s.style.markers {
                    draw_markers(&mut ch, &run, c, 3)?;
                }
                occ.mark_run(&ch, &run);
            }
            if !s.label.is_empty() {
                legend.push(LegendEntry {
                    label: s.label.clone(),
                    swatch: Swatch::Line {
                        colour: c,
                        dash: s.style.dash,
                        width: s.style.width,
                        markers: s.style.markers,
                    },
                });
            }
        }
        chart_legend(&ch, &legend, &occ)
    })
}

/// One member of a parameter sweep: the parameter value (SI) and its curve (SI).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSeries {
    /// The swept parameter, e.g. an impurity radius in metres.
    pub parameter: f64,
    /// Abscissae (SI).
    pub x: Vec<f64>,
    /// Ordinates (SI), as many as `x`.
    pub y: Vec<f64>,
}

/// Width of the colour bar strip at the right of a [`sweep`] figure.
const BAR_STRIP: u32 = 130;
/// Width of the colour bar itself.
const BAR_WIDTH: u32 = 22;

/// Plot a family of curves coloured by a swept parameter, with a colour bar, e.g. the
/// impurity displacement u23(t) or localized energy for several impurity radii
/// (the paper's Fig. 11).
///
/// Colours run from dark purple (smallest parameter) to green (largest) along the
/// `parameter` axis (which may be [`Axis::log`]). With at most ten distinct parameter
/// values the colour bar has a tick at each one, so every curve can be read off exactly;
/// otherwise it has ordinary ticks. Curves whose parameter is not finite are drawn grey.
///
/// # Errors
/// [`FigureError::LengthMismatch`] if a member's `x` and `y` differ in length;
/// [`FigureError::Io`] if the file cannot be written.
pub fn sweep(
    path: &Path,
    title: &str,
    x: &Axis,
    y: &Axis,
    parameter: &Axis,
    series: &[SweepSeries],
) -> Result<(), FigureError> {
    for s in series {
        check_len(
            path,
            || format!("sweep member at parameter {} y", s.parameter),
            s.x.len(),
            s.y.len(),
        )?;
    }
    let pairs = || series.iter().flat_map(|s| drawable_pairs(x, y, &s.x, &s.y));
    let fx = Frame::fit(x, pairs().map(|p| p.0), FrameOptions::default());
    let fy = Frame::fit(y, pairs().map(|p| p.1), FrameOptions::default());
    let no_pad = FrameOptions {
        pad: 0.0,
        ticks: 8,
        from_zero: false,
    };
    let mut fp = Frame::fit(parameter, series.iter().map(|s| s.parameter), no_pad);
    let mut distinct: Vec<f64> = series.iter().filter_map(|s| fp.map(s.parameter)).collect();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    if !distinct.is_empty() && distinct.len() <= 10 {
        fp = fp.with_ticks_at(series.iter().map(|s| s.parameter));
    }
    let colour_of = |p: f64| match fp.map(p) {
        Some(v) => colour_map((v - fp.lo()) / (fp.hi() - fp.lo())),
        None => Rgb::GREY,
    };
    let (x_title, y_title, p_title) = (x.title(), y.title(), parameter.title());
    let size = DEFAULT_SIZE;
    render(path, size, title, |area| {
        let (main, bar) = area.split_horizontally(size.0 - BAR_STRIP);
        let margins = Margins {
            right: 12,
            ..Margins::standard(&fy)
        };
        let mut ch = chart(&main, &fx, &fy, margins)?;
        mesh(&mut ch, &fx, &fy, MeshParts::titled(&x_title, &y_title))?;
        let buckets = ch.plotting_area().dim_in_pixel().0 as usize;
        // Draw the largest parameter first so that the smallest (usually the most
        // striking response) ends up on top.
        let mut order: Vec<usize> = (0..series.len()).collect();
        order.sort_by(|&a, &b| series[b].parameter.total_cmp(&series[a].parameter));
        for i in order {
            let s = &series[i];
            let c = colour_of(s.parameter);
            for run in runs(&s.x, &s.y, &fx, &fy) {
                draw_run(&mut ch, &decimate(run, buckets), c, Dash::Solid, 2)?;
            }
        }
        colour_bar(&bar, &fp, &p_title, margins)
    })
}

/// A vertical colour bar for `fp` in `area`, aligned with a main chart laid out with
/// `main` margins (same top and bottom so the bar spans the plot's height).
fn colour_bar(area: &Area, fp: &Frame, title: &str, main: Margins) -> Result<(), DrawError> {
    let unit = Frame::fit(
        &Axis::new("", Unit::None),
        [0.0, 1.0],
        FrameOptions {
            pad: 0.0,
            ..FrameOptions::default()
        },
    )
    .without_ticks();
    let label_area = y_label_area(fp, true).min(BAR_STRIP - 6 - BAR_WIDTH);
    let mut ch = ChartBuilder::on(area)
        .margin_top(main.top)
        .margin_bottom(main.bottom + main.x_labels)
        .margin_left(6)
        .margin_right(BAR_STRIP - 6 - BAR_WIDTH - label_area)
        .right_y_label_area_size(label_area)
        .build_cartesian_2d(unit, fp.clone())?;
    let strips = 120;
    let (lo, hi) = (fp.lo(), fp.hi());
    ch.draw_series((0..strips).map(|k| {
        let y0 = lo + (hi - lo) * k as f64 / strips as f64;
        let y1 = lo + (hi - lo) * (k + 1) as f64 / strips as f64;
        let c = colour_map((k as f64 + 0.5) / strips as f64).rgb();
        Rectangle::new([(0.0, y0), (1.0, y1)], c.filled())
    }))?;
    let fmt = |v: &f64| fp.label(*v);
    ch.configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .disable_y_mesh()
        .y_label_formatter(&fmt)
        .label_style(text_style(TICK_SIZE))
        .axis_desc_style(text_style(DESC_SIZE))
        .axis_style(RGBColor(60, 60, 60))
        .y_desc(title)
        .draw()?;
    Ok(())
}
