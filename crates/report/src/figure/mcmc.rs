//! Posterior figures: the corner plot of the draws and per-chain trace plots.

use std::path::Path;

use plotters::element::Circle;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::Color;

use super::axis::{format_interval, Axis, Frame, FrameOptions, Unit};
use super::data::{check_len, decimate, default_bins, quantile, runs, thinning_stride};
use super::histogram::{data_range, draw_bars, Binned};
use super::render::{
    chart, colour, draw_legend_at, draw_legend_row, draw_run, mesh, render, text_style,
    x_label_area, y_label_area, Area, DrawError, LegendEntry, Margins, MeshParts, Swatch,
    DEFAULT_SIZE, LEGEND_SIZE, TICK_SIZE, TITLE_STRIP,
};
use super::style::{palette, Dash, Rgb};
use super::FigureError;

/// Most scatter points drawn in one corner-plot panel.
pub const CORNER_MAX_POINTS: usize = 2000;

/// Most parameters a [`corner`] or [`traces`] figure accepts (panels would be a few
/// tens of pixels at most beyond this).
pub const MAX_PANEL_PARAMETERS: usize = 30;

fn check_panels(path: &Path, count: usize) -> Result<(), FigureError> {
    if count > MAX_PANEL_PARAMETERS {
        return Err(FigureError::TooManyPanels {
            path: path.to_path_buf(),
            count,
            max: MAX_PANEL_PARAMETERS,
        });
    }
    Ok(())
}

const TRUTH_COLOUR: Rgb = Rgb(214, 39, 40);
const QUANTILE_COLOUR: Rgb = Rgb(20, 60, 110);
/// Space above each corner panel for the diagonal captions.
const CAPTION: u32 = 26;
const PANEL_MARGIN: u32 = 6;

/// Median and 5 % / 95 % quantiles of the drawable values (display/plot coordinates).
fn summary(values: &[f64], f: &Frame) -> Option<(f64, f64, f64)> {
    let mut v: Vec<f64> = values.iter().filter_map(|&x| f.map(x)).collect();
    v.sort_by(f64::total_cmp);
    Some((quantile(&v, 0.05)?, quantile(&v, 0.5)?, quantile(&v, 0.95)?))
}

/// Corner plot of posterior draws: a histogram of each parameter on the diagonal with
/// its median (solid) and 5 %/95 % quantiles (dashed) and a caption
/// "name = median [q5, q95] unit"; below the diagonal, scatter plots of each pair
/// thinned to at most [`CORNER_MAX_POINTS`] points (every k-th draw, so the result is
/// deterministic); optional truth values as red lines and markers.
///
/// `params[i]` names parameter `i` and its display unit (e.g. `Unit::Megapascal` for a
/// modulus given in Pa, or [`Unit::Custom`] for any scale); `draws[i]` holds its draws,
/// all parameters the same number, draw `k` of every parameter belonging to the same
/// posterior sample. A draw that is not finite for a parameter is left out of that
/// parameter's histogram and of the scatter plots involving it. With no parameters the
/// figure is an empty plot marked "no data".
///
/// # Errors
/// [`FigureError::TooManyPanels`] for more than [`MAX_PANEL_PARAMETERS`] parameters;
/// [`FigureError::LengthMismatch`] if `draws` or `truth` does not have one entry per
/// parameter, or the parameters have different numbers of draws;
/// [`FigureError::Io`] if the file cannot be written.
pub fn corner(
    path: &Path,
    title: &str,
    params: &[Axis],
    draws: &[Vec<f64>],
    truth: Option<&[f64]>,
) -> Result<(), FigureError> {
    let n = params.len();
    check_panels(path, n)?;
    check_len(
        path,
        || "draws (one vector per parameter)".into(),
        n,
        draws.len(),
    )?;
    if let Some(t) = truth {
        check_len(
            path,
            || "truth (one value per parameter)".into(),
            n,
            t.len(),
        )?;
    }
    let n_draws = draws.first().map_or(0, Vec::len);
    for (i, d) in draws.iter().enumerate() {
        check_len(
            path,
            || format!("draws of {:?}", params[i].label),
            n_draws,
            d.len(),
        )?;
    }
    let truth_of = |i: usize| truth.map(|t| t[i]);
    let side = (220 * n as u32 + 140).clamp(DEFAULT_SIZE.1, 1600);
    let size = (side, side);
    let body_w = side as i32;
    let body_h = (side - TITLE_STRIP) as i32;
    let panel_px = ((body_w - 100) / n.max(1) as i32).max(60);
    let opts = FrameOptions {
        pad: 0.04,
        ticks: (panel_px as usize / 50).clamp(4, 6),
        from_zero: false,
    };
    let frames: Vec<Frame> = (0..n)
        .map(|i| {
            Frame::fit(
                &params[i],
                draws[i].iter().copied().chain(truth_of(i)),
                opts,
            )
        })
        .collect();

    if n == 0 {
        let empty = Frame::fit(&Axis::new("", Unit::None), [], FrameOptions::default());
        return render(path, DEFAULT_SIZE, title, |area| {
            let mut ch = chart(area, &empty, &empty, Margins::standard(&empty))?;
            mesh(
                &mut ch,
                &empty,
                &empty,
                MeshParts::titled("parameter", "parameter"),
            )
        });
    }

    // Scatter thinning: every stride-th draw that is finite for the pair.
    let stride = thinning_stride(n_draws, CORNER_MAX_POINTS);

    render(path, size, title, |area| {
        let left = frames
            .iter()
            .skip(1)
            .map(|f| y_label_area(f, true))
            .max()
            .unwrap_or(40) as i32;
        let bottom = x_label_area(true) as i32;
        let right_pad = 14;
        let w = (body_w - left - right_pad) / n as i32;
        let h = (body_h - bottom) / n as i32;
        let xs: Vec<i32> = (1..n as i32).map(|j| left + j * w).collect();
        let ys: Vec<i32> = (1..n as i32).map(|i| i * h).collect();
        let panels = area.split_by_breakpoints(xs, ys);
        let extra_right = (body_w - left - n as i32 * w) as u32;
        let extra_bottom = (body_h - bottom - n as i32 * h) as u32;
        for i in 0..n {
            for j in 0..n {
                let panel = &panels[i * n + j];
                let margins = Margins {
                    top: CAPTION,
                    right: PANEL_MARGIN + if j == n - 1 { extra_right } else { 0 },
                    bottom: PANEL_MARGIN + if i == n - 1 { extra_bottom } else { 0 },
                    left: PANEL_MARGIN,
                    x_labels: if i == n - 1 { bottom as u32 } else { 0 },
                    y_labels: if j == 0 { left as u32 } else { 0 },
                };
                let x_title = params[j].title();
                let y_title = params[i].title();
                let parts = MeshParts {
                    x_desc: (i == n - 1).then_some(x_title.as_str()),
                    y_desc: (j == 0 && i > 0).then_some(y_title.as_str()),
                    x_tick_labels: i == n - 1,
                    y_tick_labels: j == 0 && i > 0,
                };
                if j > i {
                    if i == 0 && j == n - 1 {
                        corner_key(panel, n_draws, stride, truth.is_some())?;
                    }
                } else if j == i {
                    diagonal_panel(
                        panel,
                        &params[i],
                        &draws[i],
                        &frames[i],
                        truth_of(i),
                        margins,
                        parts,
                    )?;
                } else {
                    let pair = PairPanel {
                        fx: &frames[j],
                        fy: &frames[i],
                        x: &draws[j],
                        y: &draws[i],
                        truth: (truth_of(j), truth_of(i)),
                        stride,
                    };
                    scatter_panel(panel, &pair, margins, parts)?;
                }
            }
        }
        Ok(())
    })
}

fn diagonal_panel(
    panel: &Area,
    param: &Axis,
    values: &[f64],
    fx: &Frame,
    truth: Option<f64>,
    margins: Margins,
    parts: MeshParts,
) -> Result<(), DrawError> {
    let n = values.iter().filter(|&&v| fx.map(v).is_some()).count();
    let (lo, hi) = data_range(values, fx).unwrap_or((fx.lo(), fx.hi()));
    let binned = Binned::new(values, fx, lo, hi, default_bins(n));
    let count_axis = Axis::new("Count", Unit::None);
    let fy = if n == 0 {
        Frame::fit(&count_axis, [], FrameOptions::default())
    } else {
        Frame::fit(
            &count_axis,
            [0.0, binned.max_count().max(1) as f64],
            FrameOptions {
                pad: 0.08,
                ticks: 4,
                from_zero: true,
            },
        )
    };
    let mut ch = chart(panel, fx, &fy, margins)?;
    mesh(&mut ch, fx, &fy, parts)?;
    if n > 0 {
        draw_bars(&mut ch, &binned, Rgb::MEASURED)?;
    }
    if let Some((q05, q50, q95)) = summary(values, fx) {
        for (q, dash) in [(q05, Dash::Dashed), (q50, Dash::Solid), (q95, Dash::Dashed)] {
            draw_run(
                &mut ch,
                &[(q, fy.lo()), (q, fy.hi())],
                QUANTILE_COLOUR,
                dash,
                1,
            )?;
        }
        let sym = param.unit.symbol();
        let [mid, lo, hi] = format_interval(
            fx.display_value(q05),
            fx.display_value(q50),
            fx.display_value(q95),
        );
        let caption = format!(
            "{} = {mid} [{lo}, {hi}]{}{sym}",
            param.label,
            if sym.is_empty() { "" } else { " " },
        );
        let plot = ch.plotting_area().strip_coord_spec();
        let (w, _) = plot.dim_in_pixel();
        plot.draw_text(
            &caption,
            &text_style(TICK_SIZE).pos(Pos::new(HPos::Center, VPos::Center)),
            (w as i32 / 2, -(CAPTION as i32) / 2),
        )?;
    }
    if let Some(t) = truth.and_then(|t| fx.map(t)) {
        draw_run(
            &mut ch,
            &[(t, fy.lo()), (t, fy.hi())],
            TRUTH_COLOUR,
            Dash::Solid,
            2,
        )?;
    }
    Ok(())
}

/// The data of one below-diagonal panel.
struct PairPanel<'a> {
    fx: &'a Frame,
    fy: &'a Frame,
    x: &'a [f64],
    y: &'a [f64],
    truth: (Option<f64>, Option<f64>),
    stride: usize,
}

fn scatter_panel(
    panel: &Area,
    p: &PairPanel,
    margins: Margins,
    parts: MeshParts,
) -> Result<(), DrawError> {
    let mut ch = chart(panel, p.fx, p.fy, margins)?;
    mesh(&mut ch, p.fx, p.fy, parts)?;
    let points: Vec<(f64, f64)> =
        p.x.iter()
            .zip(p.y)
            .step_by(p.stride.max(1))
            .filter_map(|(&a, &b)| Some((p.fx.map(a)?, p.fy.map(b)?)))
            .collect();
    let style = colour(Rgb::MEASURED).mix(0.35).filled();
    ch.draw_series(points.iter().map(|&q| Circle::new(q, 2, style)))?;
    let (tx, ty) = (
        p.truth.0.and_then(|t| p.fx.map(t)),
        p.truth.1.and_then(|t| p.fy.map(t)),
    );
    if let Some(tx) = tx {
        draw_run(
            &mut ch,
            &[(tx, p.fy.lo()), (tx, p.fy.hi())],
            TRUTH_COLOUR,
            Dash::Solid,
            1,
        )?;
    }
    if let Some(ty) = ty {
        draw_run(
            &mut ch,
            &[(p.fx.lo(), ty), (p.fx.hi(), ty)],
            TRUTH_COLOUR,
            Dash::Solid,
            1,
        )?;
    }
    if let (Some(tx), Some(ty)) = (tx, ty) {
        ch.draw_series(std::iter::once(Circle::new(
            (tx, ty),
            4,
            colour(TRUTH_COLOUR).filled(),
        )))?;
    }
    Ok(())
}

/// The key in the top-right (empty) corner panel: what the marks mean and how the
/// scatter was thinned.
fn corner_key(panel: &Area, n_draws: usize, stride: usize, truth: bool) -> Result<(), DrawError> {
    let shown = n_draws.div_ceil(stride.max(1));
    let mut entries = vec![
        LegendEntry {
            label: "median".into(),
            swatch: Swatch::Line {
                colour: QUANTILE_COLOUR,
                dash: Dash::Solid,
                width: 1,
                markers: false,
            },
        },
        LegendEntry {
            label: "5 % / 95 %".into(),
            swatch: Swatch::Line {
                colour: QUANTILE_COLOUR,
                dash: Dash::Dashed,
                width: 1,
                markers: false,
            },
        },
    ];
    if truth {
        entries.push(LegendEntry {
            label: "truth".into(),
            swatch: Swatch::Line {
                colour: TRUTH_COLOUR,
                dash: Dash::Solid,
                width: 2,
                markers: false,
            },
        });
    }
    let x = 24;
    let style = text_style(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center));
    panel.draw_text(
        &format!("{n_draws} draws"),
        &style,
        (x, CAPTION as i32 + 10),
    )?;
    let note = if stride > 1 {
        format!("scatter: every {stride}th ({shown})")
    } else {
        "scatter: all draws".to_string()
    };
    panel.draw_text(&note, &style, (x, CAPTION as i32 + 32))?;
    draw_legend_at(panel, &entries, (x, CAPTION as i32 + 50))
}

/// Trace plots of MCMC chains: one panel per parameter (stacked, sharing the draw-index
/// axis), one colour per chain, values in each parameter's display unit.
///
/// `chains[c][p]` holds the draws of parameter `p` in chain `c`; chains may have
/// different lengths. Long chains are reduced to the minimum and maximum per pixel
/// column, which looks the same as drawing every draw. Non-finite draws leave gaps.
/// A legend of the chains is drawn above the panels when there is more than one.
///
/// # Errors
/// [`FigureError::TooManyPanels`] for more than [`MAX_PANEL_PARAMETERS`] parameters;
/// [`FigureError::LengthMismatch`] if a chain does not hold one vector per parameter;
/// [`FigureError::Io`] if the file cannot be written.
pub fn traces(
    path: &Path,
    title: &str,
    params: &[Axis],
    chains: &[Vec<Vec<f64>>],
) -> Result<(), FigureError> {
    let n = params.len();
    check_panels(path, n)?;
    for (c, chain) in chains.iter().enumerate() {
        check_len(
            path,
            || format!("chain {c} (one vector per parameter)"),
            n,
            chain.len(),
        )?;
    }
    let longest = chains
        .iter()
        .flat_map(|ch| ch.iter().map(Vec::len))
        .max()
        .unwrap_or(0);
    let draw_axis = Axis::new("Draw", Unit::None);
    let fx = if longest == 0 {
        Frame::fit(&draw_axis, [], FrameOptions::default())
    } else {
        Frame::fit(
            &draw_axis,
            [0.0, (longest - 1) as f64],
            FrameOptions {
                pad: 0.0,
                ..FrameOptions::default()
            },
        )
    };
    let opts = FrameOptions {
        pad: 0.05,
        ticks: 5,
        from_zero: false,
    };
    let frames: Vec<Frame> = (0..n)
        .map(|p| {
            Frame::fit(
                &params[p],
                chains.iter().flat_map(|ch| ch[p].iter().copied()),
                opts,
            )
        })
        .collect();
    let height = (80 + 190 * n as u32).clamp(DEFAULT_SIZE.1, 1600);
    let size = (DEFAULT_SIZE.0, height);
    let x_title = draw_axis.title();

    render(path, size, title, |area| {
        let area = if chains.len() > 1 {
            let strip = 26;
            let (top, rest) = area.split_vertically(strip);
            let entries: Vec<LegendEntry> = (0..chains.len())
                .map(|c| LegendEntry {
                    label: format!("chain {}", c + 1),
                    swatch: Swatch::Line {
                        colour: palette(c),
                        dash: Dash::Solid,
                        width: 2,
                        markers: false,
                    },
                })
                .collect();
            draw_legend_row(&top, &entries, size.0 as i32 - 24, strip / 2)?;
            rest
        } else {
            area.clone()
        };
        if n == 0 {
            let empty = Frame::fit(&Axis::new("", Unit::None), [], FrameOptions::default());
            let mut ch = chart(&area, &fx, &empty, Margins::standard(&empty))?;
            return mesh(
                &mut ch,
                &fx,
                &empty,
                MeshParts::titled(&x_title, "parameter"),
            );
        }
        let (_, body_h) = area.dim_in_pixel();
        let bottom = x_label_area(true) as i32;
        let left = frames
            .iter()
            .map(|f| y_label_area(f, true))
            .max()
            .unwrap_or(60);
        let h = (body_h as i32 - bottom) / n as i32;
        let ys: Vec<i32> = (1..n as i32).map(|i| i * h).collect();
        let panels = area.split_by_breakpoints(Vec::<i32>::new(), ys);
        for (p, panel) in panels.iter().enumerate() {
            let last = p == n - 1;
            let margins = Margins {
                top: 8,
                right: 24,
                bottom: 6,
                left: 10,
                x_labels: if last { bottom as u32 } else { 0 },
                y_labels: left,
            };
            let y_title = params[p].title();
            let parts = MeshParts {
                x_desc: last.then_some(x_title.as_str()),
                y_desc: Some(&y_title),
                x_tick_labels: last,
                y_tick_labels: true,
            };
            let mut ch = chart(panel, &fx, &frames[p], margins)?;
            mesh(&mut ch, &fx, &frames[p], parts)?;
            let buckets = ch.plotting_area().dim_in_pixel().0 as usize;
            for (c, chain) in chains.iter().enumerate() {
                let values = &chain[p];
                let index: Vec<f64> = (0..values.len()).map(|d| d as f64).collect();
                for run in runs(&index, values, &fx, &frames[p]) {
                    draw_run(&mut ch, &decimate(run, buckets), palette(c), Dash::Solid, 1)?;
                }
            }
        }
        Ok(())
    })
}
