//! Waterfall plots: one curve per bead, shifted vertically (the paper's Figs. 5 and 7).

use std::path::Path;

use plotters::style::text_anchor::{HPos, VPos};
use plotters::style::RGBColor;

use super::axis::{format_significant, Axis, Frame, FrameOptions, Scale};
use super::data::{check_len, decimate, runs_shifted};
use super::render::{
    chart, draw_legend_row, draw_run, draw_text_at, mesh, render, text_width, LegendEntry, Margins,
    MeshParts, Swatch, DEFAULT_SIZE, TICK_SIZE,
};
use super::style::{Dash, Rgb};
use super::FigureError;

/// One curve of a [`waterfall`]: a bead's measured and/or modelled signal over time.
#[derive(Debug, Clone, PartialEq)]
pub struct WaterfallTrace {
    /// Text drawn at the trace's left, e.g. "n = 2".
    pub label: String,
    /// Abscissae (SI), shared by `measured` and `model`.
    pub x: Vec<f64>,
    /// Measured values (SI), as many as `x`; drawn solid blue.
    pub measured: Option<Vec<f64>>,
    /// Model values (SI), as many as `x`; drawn dashed red.
    pub model: Option<Vec<f64>>,
}

/// Height of the legend strip under the title.
const LEGEND_STRIP: u32 = 26;

/// Draw traces shifted vertically by `offset` (SI, in the units of `y`) per trace, the
/// first trace on top, like the paper's Figs. 5 and 7 (impact side on top, wall side at
/// the bottom). Measured curves are solid blue, model curves dashed red, each trace is
/// labelled at its left, and a faint grey baseline marks each trace's zero.
///
/// The y ticks give the values of the bottom trace; the axis title states the offset.
/// The figure grows taller with many traces (900 px wide, 600 to 1600 px high).
/// `y` is always drawn linear (offsets are additive). A legend for the two line styles
/// is drawn above the plot when both measured and model curves are present.
///
/// # Errors
/// [`FigureError::NonFinite`] if `offset` is not finite,
/// [`FigureError::LengthMismatch`] if `measured` or `model` differs in length from `x`,
/// [`FigureError::Io`] if the file cannot be written.
pub fn waterfall(
    path: &Path,
    title: &str,
    x: &Axis,
    y: &Axis,
    traces: &[WaterfallTrace],
    offset: f64,
) -> Result<(), FigureError> {
    if !offset.is_finite() {
        return Err(FigureError::NonFinite {
            path: path.to_path_buf(),
            name: "offset",
            value: offset,
        });
    }
    for t in traces {
        for (kind, v) in [("measured", &t.measured), ("model", &t.model)] {
            if let Some(v) = v {
                check_len(
                    path,
                    || format!("trace {:?} {kind}", t.label),
                    t.x.len(),
                    v.len(),
                )?;
            }
        }
    }
    let y = Axis {
        scale: Scale::Linear,
        ..y.clone()
    };
    let n = traces.len();
    let shift = |i: usize| (n - 1 - i) as f64 * offset;

    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for (i, t) in traces.iter().enumerate() {
        ys.push(shift(i));
        for v in series(t) {
            for (&a, &b) in t.x.iter().zip(v) {
                if a.is_finite() && b.is_finite() {
                    xs.push(a);
                    ys.push(b + shift(i));
                }
            }
        }
    }
    let mut fx = Frame::fit(x, xs, FrameOptions::default());
    let fy = Frame::fit(&y, ys, FrameOptions::default());
    let data_lo = fx.lo();

    let height = (200 + 24 * n as u32).clamp(DEFAULT_SIZE.1, 1600);
    let size = (DEFAULT_SIZE.0, height);
    let margins = Margins::standard(&fy);
    let plot_w = size.0 as i32 - (margins.left + margins.right + margins.y_labels) as i32;
    let label_px = traces
        .iter()
        .map(|t| text_width(&t.label, TICK_SIZE))
        .max()
        .unwrap_or(0)
        + 14;
    fx.extend_low(label_px as f64 / plot_w.max(1) as f64);
    let gap = (fx.hi() - fx.lo()) * 6.0 / plot_w.max(1) as f64;

    let has_measured = traces.iter().any(|t| t.measured.is_some());
    let has_model = traces.iter().any(|t| t.model.is_some());
    let width = if n > 12 { 1 } else { 2 };
    let y_title = if offset != 0.0 {
        let sym = y.unit.symbol();
        let off = format_significant(y.unit.to_display(offset), 3);
        if sym.is_empty() {
            format!("{}, offset {off} per trace", y.title())
        } else {
            format!("{}, offset {off} {sym} per trace", y.title())
        }
    } else {
        y.title()
    };
    let x_title = x.title();

    render(path, size, title, |area| {
        let area = if has_measured && has_model {
            let (strip, rest) = area.split_vertically(LEGEND_STRIP);
            let entries = [
                LegendEntry {
                    label: "measured".into(),
                    swatch: Swatch::Line {
                        colour: Rgb::MEASURED,
                        dash: Dash::Solid,
                        width: 2,
                        markers: false,
                    },
                },
                LegendEntry {
                    label: "model".into(),
                    swatch: Swatch::Line {
                        colour: Rgb::MODEL,
                        dash: Dash::Dashed,
                        width: 2,
                        markers: false,
                    },
                },
            ];
            draw_legend_row(
                &strip,
                &entries,
                size.0 as i32 - margins.right as i32,
                LEGEND_STRIP as i32 / 2,
            )?;
            rest
        } else {
            area.clone()
        };
        let mut ch = chart(&area, &fx, &fy, margins)?;
        mesh(&mut ch, &fx, &fy, MeshParts::titled(&x_title, &y_title))?;
        let buckets = ch.plotting_area().dim_in_pixel().0 as usize;
        for (i, t) in traces.iter().enumerate() {
            let s = shift(i);
            if let Some(b) = fy.map(s) {
                draw_run(
                    &mut ch,
                    &[(data_lo, b), (fx.hi(), b)],
                    Rgb(215, 215, 215),
                    Dash::Solid,
                    1,
                )?;
            }
            for (values, colour, dash) in [
                (&t.measured, Rgb::MEASURED, Dash::Solid),
                (&t.model, Rgb::MODEL, Dash::Dashed),
            ] {
                if let Some(v) = values {
                    for run in runs_shifted(&t.x, v, s, &fx, &fy) {
                        draw_run(&mut ch, &decimate(run, buckets), colour, dash, width)?;
                    }
                }
            }
            let start = series(t)
                .into_iter()
                .find_map(|v| {
                    t.x.iter()
                        .zip(v)
                        .find(|(a, b)| a.is_finite() && b.is_finite())
                })
                .map(|(_, &b)| b)
                .unwrap_or(0.0);
            if let Some(ly) = fy.map(start + s) {
                draw_text_at(
                    &mut ch,
                    &t.label,
                    (data_lo - gap, ly),
                    TICK_SIZE,
                    HPos::Right,
                    VPos::Center,
                    RGBColor(40, 40, 40),
                )?;
            }
        }
        Ok(())
    })
}

/// The curves a trace has (measured first).
fn series(t: &WaterfallTrace) -> Vec<&[f64]> {
    [t.measured.as_deref(), t.model.as_deref()]
        .into_iter()
        .flatten()
        .collect()
}
