//! The drawing machinery shared by all figures: an in-memory SVG canvas written
//! atomically, titles, charts with our own ticks, line drawing, and legends that are
//! placed where they cover the least data.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use plotters::backend::SVGBackend;
use plotters::chart::{ChartBuilder, ChartContext};
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::Shift;
use plotters::drawing::{DrawingArea, DrawingAreaErrorKind, IntoDrawingArea};
use plotters::element::{Circle, DashedPathElement, PathElement, Polygon, Rectangle, Text};
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{Color, IntoFont, RGBColor, ShapeStyle, TextStyle, WHITE};

use super::axis::Frame;
use super::style::{Dash, Rgb};
use super::FigureError;

/// Default figure size in pixels (width, height).
pub const DEFAULT_SIZE: (u32, u32) = (900, 600);

pub(crate) const FONT: &str = "sans-serif";
// plotters' SVG backend writes font-size = size / 1.24, so these give about
// 21, 16, 14 and 14 px text.
pub(crate) const TITLE_SIZE: f64 = 26.0;
pub(crate) const DESC_SIZE: f64 = 20.0;
pub(crate) const TICK_SIZE: f64 = 17.0;
pub(crate) const LEGEND_SIZE: f64 = 17.0;
/// Height of the title strip.
pub(crate) const TITLE_STRIP: u32 = 44;

pub(crate) type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
pub(crate) type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<Frame, Frame>>;

/// A drawing failure inside plotters, turned into [`FigureError::Draw`] by [`render`].
#[derive(Debug)]
pub(crate) struct DrawError(pub String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        DrawError(e.to_string())
    }
}

/// Draw a figure of `size` pixels with `title` on top, then write it to `path`
/// atomically. `draw` receives the area below the title.
pub(crate) fn render(
    path: &Path,
    size: (u32, u32),
    title: &str,
    draw: impl FnOnce(&Area) -> Result<(), DrawError>,
) -> Result<(), FigureError> {
    let mut svg = String::new();
    let drawn = (|| -> Result<(), DrawError> {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(TITLE_STRIP);
        top.draw_text(
            title,
            &text_style(TITLE_SIZE).pos(Pos::new(HPos::Center, VPos::Center)),
            (size.0 as i32 / 2, TITLE_STRIP as i32 / 2 + 2),
        )?;
        draw(&body)?;
        root.present()?;
        Ok(())
    })();
    drawn.map_err(|DrawError(message)| FigureError::Draw {
        path: path.to_path_buf(),
        message,
    })?;
    write_atomic(path, svg.as_bytes())
}

/// The temporary file a figure is written to before it is renamed into place.
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_os_string();
    name.push(format!(".tmp-{}", std::process::id()));
    PathBuf::from(name)
}

/// Write `bytes` to `path.tmp-<pid>`, flush it to disk, then rename it over `path`, so a
/// reader never sees a half-written figure. The temporary file is removed on failure.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FigureError> {
    let tmp = temp_path(path);
    let result = (|| -> std::io::Result<()> {
        let mut file = fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    result.map_err(|source| {
        let _ = fs::remove_file(&tmp);
        FigureError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

pub(crate) fn text_style(size: f64) -> TextStyle<'static> {
    (FONT, size).into_font().into()
}

pub(crate) fn colour(c: Rgb) -> RGBColor {
    c.rgb()
}

/// Room for a frame's tick labels and the rotated axis title, in pixels.
pub(crate) fn y_label_area(fy: &Frame, with_title: bool) -> u32 {
    let longest = fy
        .ticks()
        .iter()
        .map(|&t| fy.label(t).chars().count())
        .max()
        .unwrap_or(1);
    let ticks = (longest as f64 * 0.5 * TICK_SIZE).ceil() as u32 + 14;
    ticks + if with_title { 30 } else { 0 }
}

/// Height of the x label area: tick labels plus, optionally, the axis title.
pub(crate) fn x_label_area(with_title: bool) -> u32 {
    if with_title {
        58
    } else {
        30
    }
}

/// Margins and label areas of one chart, in pixels.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Margins {
    pub top: u32,
    pub right: u32,
    pub bottom: u32,
    pub left: u32,
    pub x_labels: u32,
    pub y_labels: u32,
}

impl Margins {
    /// The usual single chart: x title and y title drawn.
    pub fn standard(fy: &Frame) -> Margins {
        Margins {
            top: 8,
            right: 24,
            bottom: 6,
            left: 10,
            x_labels: x_label_area(true),
            y_labels: y_label_area(fy, true),
        }
    }
}

/// Build a chart over `area` with the frames as coordinates.
pub(crate) fn chart<'a, 'b>(
    area: &'a Area<'b>,
    fx: &Frame,
    fy: &Frame,
    m: Margins,
) -> Result<Chart<'a, 'b>, DrawError> {
    let chart = ChartBuilder::on(area)
        .margin_top(m.top)
        .margin_right(m.right)
        .margin_bottom(m.bottom)
        .margin_left(m.left)
        .x_label_area_size(m.x_labels)
        .y_label_area_size(m.y_labels)
        .build_cartesian_2d(fx.clone(), fy.clone())?;
    Ok(chart)
}

/// Which parts of the mesh to draw.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MeshParts<'s> {
    pub x_desc: Option<&'s str>,
    pub y_desc: Option<&'s str>,
    pub x_tick_labels: bool,
    pub y_tick_labels: bool,
}

impl<'s> MeshParts<'s> {
    pub fn titled(x_desc: &'s str, y_desc: &'s str) -> Self {
        MeshParts {
            x_desc: Some(x_desc),
            y_desc: Some(y_desc),
            x_tick_labels: true,
            y_tick_labels: true,
        }
    }
}

/// Grid lines, axes, tick labels in display units and axis titles; "no data" in the
/// middle when either frame was fitted to nothing.
pub(crate) fn mesh(
    chart: &mut Chart,
    fx: &Frame,
    fy: &Frame,
    parts: MeshParts,
) -> Result<(), DrawError> {
    let fmt_x = |v: &f64| {
        if parts.x_tick_labels {
            fx.label(*v)
        } else {
            String::new()
        }
    };
    let fmt_y = |v: &f64| {
        if parts.y_tick_labels {
            fy.label(*v)
        } else {
            String::new()
        }
    };
    let mut m = chart.configure_mesh();
    m.x_label_formatter(&fmt_x)
        .y_label_formatter(&fmt_y)
        .label_style(text_style(TICK_SIZE))
        .axis_desc_style(text_style(DESC_SIZE))
        .bold_line_style(RGBColor(222, 222, 222))
        .light_line_style(RGBColor(243, 243, 243))
        .axis_style(RGBColor(60, 60, 60));
    if let Some(d) = parts.x_desc {
        m.x_desc(d);
    }
    if let Some(d) = parts.y_desc {
        m.y_desc(d);
    }
    m.draw()?;
    if fx.is_empty() || fy.is_empty() {
        let area = chart.plotting_area().strip_coord_spec();
        let (w, h) = area.dim_in_pixel();
        area.draw_text(
            "no data",
            &text_style(DESC_SIZE)
                .color(&RGBColor(120, 120, 120))
                .pos(Pos::new(HPos::Center, VPos::Center)),
            (w as i32 / 2, h as i32 / 2),
        )?;
    }
    Ok(())
}

/// Stroke a run (plot coordinates). A run of one point is drawn as a dot so that
/// isolated finite values between NaNs stay visible.
pub(crate) fn draw_run(
    chart: &mut Chart,
    run: &[(f64, f64)],
    c: Rgb,
    dash: Dash,
    width: u32,
) -> Result<(), DrawError> {
    let style = colour(c).stroke_width(width.max(1));
    match run.len() {
        0 => {}
        1 => {
            chart.draw_series(std::iter::once(Circle::new(
                run[0],
                width.max(1) + 1,
                colour(c).filled(),
            )))?;
        }
        _ => match dash {
            Dash::Solid => {
                chart.draw_series(std::iter::once(PathElement::new(run.to_vec(), style)))?;
            }
            Dash::Dashed => {
                let (on, off) = (8 + 2 * width as i32, 4 + 2 * width as i32);
                chart.draw_series(std::iter::once(DashedPathElement::new(
                    run.iter().copied(),
                    on,
                    off,
                    style,
                )))?;
            }
            Dash::Dotted => {
                let (on, off) = (width.max(1) as i32, 2 + 2 * width as i32);
                chart.draw_series(std::iter::once(DashedPathElement::new(
                    run.iter().copied(),
                    on,
                    off,
                    style,
                )))?;
            }
        },
    }
    Ok(())
}

/// Filled markers at every point of a run.
pub(crate) fn draw_markers(
    chart: &mut Chart,
    run: &[(f64, f64)],
    c: Rgb,
    radius: u32,
) -> Result<(), DrawError> {
    let style = colour(c).filled();
    chart.draw_series(run.iter().map(|&p| Circle::new(p, radius, style)))?;
    Ok(())
}

/// What a legend entry shows next to its label.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Swatch {
    /// A line sample.
    Line {
        colour: Rgb,
        dash: Dash,
        width: u32,
        markers: bool,
    },
    /// A marker, optionally with a vertical error bar.
    Point { colour: Rgb, error_bar: bool },
    /// A translucent box (a band).
    Band { colour: Rgb, opacity: f64 },
}

/// One legend row.
#[derive(Debug, Clone)]
pub(crate) struct LegendEntry {
    pub label: String,
    pub swatch: Swatch,
}

const LEGEND_PAD: i32 = 8;
const LEGEND_SAMPLE: i32 = 30;
const LEGEND_ROW: i32 = 20;

/// Estimated width of `text` at font `size` (plotters' own estimate for SVG output).
pub(crate) fn text_width(text: &str, size: f64) -> i32 {
    (text.chars().count() as f64 * 0.5 * size).ceil() as i32
}

/// Pixel size of a boxed, vertical legend.
pub(crate) fn legend_size(entries: &[LegendEntry]) -> (i32, i32) {
    let text = entries
        .iter()
        .map(|e| text_width(&e.label, LEGEND_SIZE))
        .max()
        .unwrap_or(0);
    (
        3 * LEGEND_PAD + LEGEND_SAMPLE + text,
        2 * LEGEND_PAD + LEGEND_ROW * entries.len() as i32 - 4,
    )
}

fn draw_swatch(area: &Area, swatch: Swatch, x: i32, y: i32) -> Result<(), DrawError> {
    match swatch {
        Swatch::Line {
            colour: c,
            dash,
            width,
            markers,
        } => {
            let style = colour(c).stroke_width(width.max(1));
            match dash {
                Dash::Solid => {
                    area.draw(&PathElement::new(
                        vec![(x, y), (x + LEGEND_SAMPLE, y)],
                        style,
                    ))?;
                }
                Dash::Dashed => {
                    for s in [0, 12, 24] {
                        let e = (s + 8).min(LEGEND_SAMPLE);
                        area.draw(&PathElement::new(vec![(x + s, y), (x + e, y)], style))?;
                    }
                }
                Dash::Dotted => {
                    for s in (0..LEGEND_SAMPLE).step_by(5) {
                        area.draw(&PathElement::new(vec![(x + s, y), (x + s + 2, y)], style))?;
                    }
                }
            }
            if markers {
                area.draw(&Circle::new(
                    (x + LEGEND_SAMPLE / 2, y),
                    3,
                    colour(c).filled(),
                ))?;
            }
        }
        Swatch::Point {
            colour: c,
            error_bar,
        } => {
            let mx = x + LEGEND_SAMPLE / 2;
            if error_bar {
                let s = colour(c).stroke_width(1);
                area.draw(&PathElement::new(vec![(mx, y - 7), (mx, y + 7)], s))?;
                area.draw(&PathElement::new(vec![(mx - 3, y - 7), (mx + 3, y - 7)], s))?;
                area.draw(&PathElement::new(vec![(mx - 3, y + 7), (mx + 3, y + 7)], s))?;
            }
            area.draw(&Circle::new((mx, y), 4, colour(c).filled()))?;
        }
        Swatch::Band { colour: c, opacity } => {
            area.draw(&Rectangle::new(
                [(x, y - 6), (x + LEGEND_SAMPLE, y + 6)],
                colour(c).mix(opacity).filled(),
            ))?;
        }
    }
    Ok(())
}

/// Draw a boxed legend with its top-left corner at `at` (pixels in `area`).
pub(crate) fn draw_legend_at(
    area: &Area,
    entries: &[LegendEntry],
    at: (i32, i32),
) -> Result<(), DrawError> {
    let (w, h) = legend_size(entries);
    area.draw(&Rectangle::new(
        [at, (at.0 + w, at.1 + h)],
        WHITE.mix(0.9).filled(),
    ))?;
    area.draw(&Rectangle::new(
        [at, (at.0 + w, at.1 + h)],
        ShapeStyle::from(RGBColor(150, 150, 150)).stroke_width(1),
    ))?;
    let style = text_style(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center));
    for (i, e) in entries.iter().enumerate() {
        let y = at.1 + LEGEND_PAD + LEGEND_ROW * i as i32 + LEGEND_ROW / 2 - 2;
        draw_swatch(area, e.swatch, at.0 + LEGEND_PAD, y)?;
        area.draw_text(&e.label, &style, (at.0 + 2 * LEGEND_PAD + LEGEND_SAMPLE, y))?;
    }
    Ok(())
}

/// Draw a one-row legend without a box, right-aligned at `right` and centred on `y`
/// (for headers above crowded plots).
pub(crate) fn draw_legend_row(
    area: &Area,
    entries: &[LegendEntry],
    right: i32,
    y: i32,
) -> Result<(), DrawError> {
    let widths: Vec<i32> = entries
        .iter()
        .map(|e| LEGEND_SAMPLE + 6 + text_width(&e.label, LEGEND_SIZE) + 18)
        .collect();
    let mut x = right - widths.iter().sum::<i32>();
    let style = text_style(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center));
    for (e, w) in entries.iter().zip(widths) {
        draw_swatch(area, e.swatch, x, y)?;
        area.draw_text(&e.label, &style, (x + LEGEND_SAMPLE + 6, y))?;
        x += w;
    }
    Ok(())
}

/// A coarse record of which pixels of a chart's plotting area hold data, used to put
/// the legend where it hides the least.
pub(crate) struct Occupancy {
    cols: i32,
    rows: i32,
    cells: Vec<u32>,
    base: (i32, i32),
    size: (i32, i32),
}

const CELL: i32 = 8;

impl Occupancy {
    pub fn new(chart: &Chart) -> Occupancy {
        let area = chart.plotting_area();
        let (w, h) = area.dim_in_pixel();
        let (w, h) = (w as i32, h as i32);
        let cols = (w / CELL + 1).max(1);
        let rows = (h / CELL + 1).max(1);
        Occupancy {
            cols,
            rows,
            cells: vec![0; (cols * rows) as usize],
            base: area.get_base_pixel(),
            size: (w, h),
        }
    }

    fn px(&self, chart: &Chart, p: (f64, f64)) -> (i32, i32) {
        let (x, y) = chart.backend_coord(&p);
        (x - self.base.0, y - self.base.1)
    }

    fn mark_px(&mut self, (x, y): (i32, i32)) {
        if x < 0 || y < 0 {
            return;
        }
        let (c, r) = (x / CELL, y / CELL);
        if c < self.cols && r < self.rows {
            self.cells[(r * self.cols + c) as usize] += 1;
        }
    }

    /// Record a polyline (plot coordinates).
    pub fn mark_run(&mut self, chart: &Chart, run: &[(f64, f64)]) {
        let mut prev: Option<(i32, i32)> = None;
        for &p in run {
            let q = self.px(chart, p);
            match prev {
                Some(a) => {
                    let steps = ((q.0 - a.0).abs().max((q.1 - a.1).abs()) / (CELL / 2)).max(1);
                    for s in 1..=steps {
                        let t = s as f64 / steps as f64;
                        self.mark_px((
                            a.0 + ((q.0 - a.0) as f64 * t).round() as i32,
                            a.1 + ((q.1 - a.1) as f64 * t).round() as i32,
                        ));
                    }
                }
                None => self.mark_px(q),
            }
            prev = Some(q);
        }
    }

    /// Record single points (plot coordinates), each weighted like a short line.
    pub fn mark_points(&mut self, chart: &Chart, points: &[(f64, f64)]) {
        for &p in points {
            let q = self.px(chart, p);
            for _ in 0..4 {
                self.mark_px(q);
            }
        }
    }

    fn count(&self, x0: i32, y0: i32, w: i32, h: i32) -> u64 {
        let (c0, c1) = ((x0 / CELL).max(0), ((x0 + w) / CELL).min(self.cols - 1));
        let (r0, r1) = ((y0 / CELL).max(0), ((y0 + h) / CELL).min(self.rows - 1));
        let mut n = 0u64;
        for r in r0..=r1 {
            for c in c0..=c1 {
                n += self.cells[(r * self.cols + c) as usize] as u64;
            }
        }
        n
    }

    /// Top-left corner (relative to the plotting area) of the least-covered legend
    /// position among the corners and edge centres; ties go to the upper right.
    pub fn best_spot(&self, (w, h): (i32, i32)) -> (i32, i32) {
        let m = 10;
        let (pw, ph) = self.size;
        let right = (pw - w - m).max(0);
        let bottom = (ph - h - m).max(0);
        let centre_x = ((pw - w) / 2).max(0);
        let candidates = [
            (right, m),
            (m, m),
            (right, bottom),
            (m, bottom),
            (centre_x, m),
            (centre_x, bottom),
            (right, ((ph - h) / 2).max(0)),
            (m, ((ph - h) / 2).max(0)),
        ];
        let mut best = candidates[0];
        let mut best_n = u64::MAX;
        for c in candidates {
            let n = self.count(c.0, c.1, w, h);
            if n < best_n {
                best_n = n;
                best = c;
            }
        }
        best
    }
}

/// Draw a boxed legend inside the chart where it covers the least recorded data.
/// Nothing is drawn for fewer than two entries.
pub(crate) fn chart_legend(
    chart: &Chart,
    entries: &[LegendEntry],
    occ: &Occupancy,
) -> Result<(), DrawError> {
    if entries.len() < 2 {
        return Ok(());
    }
    let at = occ.best_spot(legend_size(entries));
    let area = chart.plotting_area().strip_coord_spec();
    draw_legend_at(&area, entries, at)
}

/// Draw a filled polygon (plot coordinates) with the given opacity.
pub(crate) fn draw_polygon(
    chart: &mut Chart,
    points: Vec<(f64, f64)>,
    c: Rgb,
    opacity: f64,
) -> Result<(), DrawError> {
    if points.len() >= 3 {
        chart.draw_series(std::iter::once(Polygon::new(
            points,
            colour(c).mix(opacity).filled(),
        )))?;
    }
    Ok(())
}

/// Text in plot coordinates, anchored as given.
pub(crate) fn draw_text_at(
    chart: &mut Chart,
    text: &str,
    at: (f64, f64),
    size: f64,
    h: HPos,
    v: VPos,
    c: RGBColor,
) -> Result<(), DrawError> {
    let style = text_style(size).color(&c).pos(Pos::new(h, v));
    chart.draw_series(std::iter::once(Text::new(text.to_string(), at, style)))?;
    Ok(())
}
