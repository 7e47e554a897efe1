//! Tests of the figure module: display units and ticks, every figure's SVG output,
//! degenerate inputs, and the atomic write.

use std::fs;
use std::path::{Path, PathBuf};

use approx::assert_relative_eq;

use super::axis::{format_interval, format_significant, nice_step, Frame, FrameOptions};
use super::data::{decimate, quantile, runs};
use super::*;

// ---------------------------------------------------------------------------------
// A minimal SVG reader: enough to check what plotters wrote.

struct Svg {
    raw: String,
}

impl Svg {
    fn read(path: &Path) -> Svg {
        let raw = fs::read_to_string(path).expect("figure file should exist");
        assert!(
            raw.starts_with("<svg"),
            "not an SVG: {}",
            &raw[..raw.len().min(80)]
        );
        assert!(raw.trim_end().ends_with("</svg>"), "SVG not closed");
        Svg { raw }
    }

    /// Unescaped contents of all `<text>` elements.
    fn texts(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut rest = self.raw.as_str();
        while let Some(i) = rest.find("<text") {
            rest = &rest[i..];
            let open_end = rest.find('>').expect("text tag closes");
            let close = rest.find("</text>").expect("text element closes");
            out.push(unescape(rest[open_end + 1..close].trim()));
            rest = &rest[close + 7..];
        }
        out
    }

    fn has_text(&self, t: &str) -> bool {
        self.texts().iter().any(|x| x == t)
    }

    fn count(&self, tag: &str) -> usize {
        self.raw.matches(&format!("<{tag} ")).count()
    }

    /// Number of drawn marks: paths, circles, polygons.
    fn marks(&self) -> usize {
        self.count("polyline") + self.count("circle") + self.count("polygon") + self.count("line")
    }
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

fn time() -> Axis {
    Axis::new("Time", Unit::Millisecond)
}

fn disp() -> Axis {
    Axis::new("Displacement", Unit::Micrometre)
}

fn ramp(n: usize, dx: f64) -> Vec<f64> {
    (0..n).map(|i| i as f64 * dx).collect()
}

fn only_entries(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

// ---------------------------------------------------------------------------------
// Units and ticks.

#[test]
fn millisecond_unit_scales_seconds_by_a_thousand() {
    assert_relative_eq!(
        Unit::Millisecond.to_display(1.5e-3),
        1.5,
        max_relative = 1e-12
    );
    assert_relative_eq!(Unit::Micrometre.to_display(2e-6), 2.0, max_relative = 1e-12);
    assert_relative_eq!(
        Unit::Megapascal.to_display(1.46e9),
        1460.0,
        max_relative = 1e-12
    );
    assert_relative_eq!(
        Unit::Millijoule.to_display(0.025),
        25.0,
        max_relative = 1e-12
    );
    let custom = Unit::Custom {
        scale: 1e-3,
        symbol: "kN".into(),
    };
    assert_relative_eq!(custom.to_display(2500.0), 2.5, max_relative = 1e-12);
    assert_eq!(custom.symbol(), "kN");
}

#[test]
fn axis_title_shows_the_unit_symbol_only_when_there_is_one() {
    assert_eq!(time().title(), "Time (ms)");
    assert_eq!(disp().title(), "Displacement (µm)");
    assert_eq!(Axis::new("Bead number", Unit::None).title(), "Bead number");
    assert_eq!(Axis::new("F", Unit::Newton).log().scale, Scale::Log);
}

#[test]
fn a_1_5e_minus_3_s_tick_reads_1_5_on_a_millisecond_axis() {
    let f = Frame::fit(&time(), [0.0, 3e-3], FrameOptions::default());
    let labels: Vec<String> = f.ticks().iter().map(|&t| f.label(t)).collect();
    assert!(labels.contains(&"1.5".to_string()), "{labels:?}");
    assert!(labels.contains(&"0.0".to_string()), "{labels:?}");
    assert!(
        f.lo() < 0.0 && f.hi() > 3.0,
        "padded range in ms: {}..{}",
        f.lo(),
        f.hi()
    );
}

#[test]
fn millisecond_axis_in_the_svg_shows_1_5_and_the_unit() {
    let dir = tmp();
    let p = dir.path().join("ms.svg");
    let t = vec![0.0, 1e-3, 2e-3, 3e-3];
    let u = vec![0.0, 1e-6, 2e-6, 1e-6];
    lines(
        &p,
        "Unit check",
        &time(),
        &disp(),
        &[LineSeries::new("u", t, u)],
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(svg.has_text("1.5"), "{:?}", svg.texts());
    assert!(svg.has_text("Time (ms)"));
    assert!(svg.has_text("Displacement (µm)"));
    assert!(svg.has_text("Unit check"));
    // The SI value must not leak into the labels.
    assert!(!svg.texts().iter().any(|t| t.contains("0.0015")));
}

#[test]
fn nice_steps_are_1_2_2_5_or_5_times_a_power_of_ten() {
    assert_relative_eq!(nice_step(0.37), 0.5, max_relative = 1e-12);
    assert_relative_eq!(nice_step(1.0), 1.0, max_relative = 1e-12);
    assert_relative_eq!(nice_step(1.7), 2.0, max_relative = 1e-12);
    assert_relative_eq!(nice_step(2.2), 2.5, max_relative = 1e-12);
    assert_relative_eq!(nice_step(7.0), 10.0, max_relative = 1e-12);
    assert_relative_eq!(nice_step(0.0), 1.0, max_relative = 1e-12);
    assert_relative_eq!(nice_step(f64::NAN), 1.0, max_relative = 1e-12);
}

#[test]
fn log_axis_ticks_sit_on_decades() {
    let a = Axis::new("Energy", Unit::Joule).log();
    let f = Frame::fit(&a, [1e-3, 0.5, 100.0, -1.0, 0.0], FrameOptions::default());
    let labels: Vec<String> = f.ticks().iter().map(|&t| f.label(t)).collect();
    assert_eq!(labels, ["0.001", "0.01", "0.1", "1", "10", "100"]);
}

#[test]
fn narrow_log_axis_gets_1_2_5_ticks() {
    let a = Axis::new("Energy", Unit::Joule).log();
    let f = Frame::fit(&a, [1.5, 9.0], FrameOptions::default());
    let labels: Vec<String> = f.ticks().iter().map(|&t| f.label(t)).collect();
    assert_eq!(labels, ["2", "5"]);
}

#[test]
fn constant_data_get_a_widened_range() {
    let a = Axis::new("x", Unit::None);
    let f = Frame::fit(&a, [5.0, 5.0, 5.0], FrameOptions::default());
    assert!(f.lo() < 5.0 && f.hi() > 5.0);
    assert!(f.ticks().len() >= 2);
    let z = Frame::fit(&a, [0.0], FrameOptions::default());
    assert_relative_eq!(z.lo(), -1.0);
    assert_relative_eq!(z.hi(), 1.0);
    let l = Frame::fit(&a.clone().log(), [10.0, 10.0], FrameOptions::default());
    assert_relative_eq!(l.lo(), 0.5);
    assert_relative_eq!(l.hi(), 1.5);
    assert!(!f.is_empty() && !z.is_empty() && !l.is_empty());
}

#[test]
fn non_finite_values_are_ignored_when_fitting() {
    let a = Axis::new("x", Unit::None);
    let f = Frame::fit(
        &a,
        [f64::NAN, 1.0, f64::INFINITY, 2.0, f64::NEG_INFINITY],
        FrameOptions::default(),
    );
    assert!(f.lo() > 0.9 && f.hi() < 2.1);
    let e = Frame::fit(&a, [f64::NAN], FrameOptions::default());
    assert!(e.is_empty());
}

#[test]
fn tiny_and_huge_values_get_scientific_tick_labels() {
    let a = Axis::new("x", Unit::None);
    let f = Frame::fit(&a, [1e-7, 3e-7], FrameOptions::default());
    assert!(f.ticks().iter().all(|&t| f.label(t).contains('e')));
    let g = Frame::fit(&a, [2e8, 5e8], FrameOptions::default());
    assert!(g.ticks().iter().all(|&t| g.label(t).contains('e')));
}

#[test]
fn zero_tick_is_never_written_as_minus_zero() {
    let a = Axis::new("x", Unit::None);
    let f = Frame::fit(&a, [-1.0, 1.0], FrameOptions::default());
    let labels: Vec<String> = f.ticks().iter().map(|&t| f.label(t)).collect();
    assert!(labels.iter().any(|l| l == "0.0" || l == "0"), "{labels:?}");
    assert!(!labels
        .iter()
        .any(|l| l.starts_with("-0") && l.trim_start_matches(['-', '0', '.']).is_empty()));
}

#[test]
fn significant_and_interval_formatting_read_naturally() {
    assert_eq!(format_significant(0.001, 3), "0.001");
    assert_eq!(format_significant(1460.0, 3), "1460");
    assert_eq!(format_significant(2e-5, 3), "2e-5");
    assert_eq!(
        format_interval(0.267, 0.3, 0.332),
        ["0.300", "0.267", "0.332"]
    );
    assert_eq!(
        format_interval(1397.2, 1460.4, 1526.0),
        ["1460", "1397", "1526"]
    );
}

// ---------------------------------------------------------------------------------
// Data helpers.

#[test]
fn runs_break_at_points_that_cannot_be_drawn() {
    let a = Axis::new("x", Unit::None);
    let fx = Frame::fit(&a, [0.0, 4.0], FrameOptions::default());
    let fy = Frame::fit(&a.clone().log(), [1.0, 10.0], FrameOptions::default());
    let x = [0.0, 1.0, 2.0, 3.0, 4.0];
    let y = [1.0, 2.0, f64::NAN, -1.0, 5.0];
    let r = runs(&x, &y, &fx, &fy);
    assert_eq!(r.len(), 2);
    assert_eq!(r[0].len(), 2);
    assert_eq!(r[1].len(), 1);
}

#[test]
fn decimation_keeps_the_extremes_of_long_monotone_runs() {
    let run: Vec<(f64, f64)> = (0..10_000)
        .map(|i| {
            (
                i as f64,
                if i == 5_555 {
                    100.0
                } else {
                    (i as f64 * 0.01).sin()
                },
            )
        })
        .collect();
    let d = decimate(run.clone(), 100);
    assert!(d.len() <= 200, "{}", d.len());
    assert!(d.iter().any(|p| p.1 == 100.0));
    let min = run.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    assert!(d.iter().any(|p| p.1 == min));
    // Non-monotone x (a phase portrait) is left alone.
    let circle: Vec<(f64, f64)> = (0..1000)
        .map(|i| ((i as f64).cos(), (i as f64).sin()))
        .collect();
    assert_eq!(decimate(circle, 10).len(), 1000);
}

#[test]
fn quantiles_interpolate_between_order_statistics() {
    let v = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert_relative_eq!(quantile(&v, 0.5).unwrap(), 3.0);
    assert_relative_eq!(quantile(&v, 0.25).unwrap(), 2.0);
    assert_relative_eq!(quantile(&v, 0.1).unwrap(), 1.4, max_relative = 1e-12);
    assert!(quantile(&[], 0.5).is_none());
}

#[test]
fn colour_map_runs_from_dark_purple_to_green() {
    let (a, b) = (colour_map(0.0), colour_map(1.0));
    assert_eq!(a, Rgb(68, 1, 84));
    assert!(b.1 > 200 && b.2 < 60, "{b:?}");
    assert_eq!(colour_map(f64::NAN), colour_map(0.5));
    assert_eq!(palette(10), palette(0));
}

// ---------------------------------------------------------------------------------
// Figures.

fn wave(n: usize, t0: f64) -> (Vec<f64>, Vec<f64>) {
    let t = ramp(n, 1e-5);
    let u = t
        .iter()
        .map(|&t| 5e-5 * (0.5 + 0.5 * ((t - t0) / 5e-5).tanh()))
        .collect();
    (t, u)
}

#[test]
fn waterfall_writes_title_axis_titles_trace_labels_and_curves() {
    let dir = tmp();
    let p = dir.path().join("w.svg");
    let traces: Vec<WaterfallTrace> = (1..=3)
        .map(|k| {
            let (t, u) = wave(100, k as f64 * 3e-4);
            WaterfallTrace {
                label: format!("n = {}", 2 * k),
                x: t,
                measured: Some(u.iter().map(|v| v * 1.05).collect()),
                model: Some(u),
            }
        })
        .collect();
    waterfall(&p, "Displacements", &time(), &disp(), &traces, 60e-6).unwrap();
    let svg = Svg::read(&p);
    assert!(svg.has_text("Displacements"));
    assert!(svg.has_text("Time (ms)"));
    assert!(
        svg.has_text("Displacement (µm), offset 60 µm per trace"),
        "{:?}",
        svg.texts()
    );
    for label in ["n = 2", "n = 4", "n = 6", "measured", "model"] {
        assert!(svg.has_text(label), "missing {label}");
    }
    // 3 solid curves + 3 dashed curves (many dashes) + 3 baselines.
    assert!(
        svg.count("polyline") >= 3 + 3 * 5,
        "{}",
        svg.count("polyline")
    );
    assert!(
        svg.raw.contains("stroke=\"#1F77B4\""),
        "measured curves are blue"
    );
    assert!(
        svg.raw.contains("stroke=\"#D62728\""),
        "model curves are red"
    );
}

#[test]
fn waterfall_puts_the_first_trace_on_top() {
    let dir = tmp();
    let p = dir.path().join("order.svg");
    let (t, u) = wave(50, 2e-4);
    let tr = |l: &str| WaterfallTrace {
        label: l.into(),
        x: t.clone(),
        measured: Some(u.clone()),
        model: None,
    };
    waterfall(
        &p,
        "order",
        &time(),
        &disp(),
        &[tr("first"), tr("last")],
        1e-4,
    )
    .unwrap();
    let raw = fs::read_to_string(&p).unwrap();
    let y_of = |label: &str| -> i32 {
        let i = raw.find(&format!("{label}\n</text>")).unwrap();
        let tag = &raw[raw[..i].rfind("<text").unwrap()..i];
        let y = tag.split("y=\"").nth(1).unwrap().split('"').next().unwrap();
        y.parse().unwrap()
    };
    assert!(
        y_of("first") < y_of("last"),
        "first trace should be drawn higher"
    );
    // Only measured curves: no legend.
    assert!(!Svg::read(&p).has_text("model"));
}

#[test]
fn waterfall_rejects_a_non_finite_offset_and_mismatched_lengths() {
    let dir = tmp();
    let p = dir.path().join("bad.svg");
    let tr = WaterfallTrace {
        label: "n = 2".into(),
        x: vec![0.0, 1.0],
        measured: Some(vec![0.0]),
        model: None,
    };
    match waterfall(
        &p,
        "bad",
        &time(),
        &disp(),
        std::slice::from_ref(&tr),
        f64::NAN,
    ) {
        Err(FigureError::NonFinite { name, path, .. }) => {
            assert_eq!(name, "offset");
            assert_eq!(path, p);
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }
    match waterfall(&p, "bad", &time(), &disp(), &[tr], 1.0) {
        Err(e @ FigureError::LengthMismatch { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("n = 2") && msg.contains("measured"), "{msg}");
            assert!(msg.contains("bad.svg"), "{msg}");
        }
        other => panic!("expected LengthMismatch, got {other:?}"),
    }
    assert!(
        only_entries(dir.path()).is_empty(),
        "nothing written on error"
    );
}

fn band_data(n: usize) -> BandFigure {
    let x: Vec<f64> = (1..=n).map(|i| i as f64).collect();
    let m: Vec<f64> = x.iter().map(|b| 1e-4 + b * 1.6e-4).collect();
    BandFigure {
        observed: Some(Observations {
            label: "measured".into(),
            x: x.clone(),
            y: m.iter().map(|v| v * 1.01).collect(),
            sigma: Some(vec![2e-5; n]),
        }),
        model: Some(Curve {
            label: "posterior mean".into(),
            x: x.clone(),
            y: m.clone(),
        }),
        band: Some(Band {
            label: "90 % predictive".into(),
            x: x.clone(),
            lower: m.iter().map(|v| v - 5e-5).collect(),
            upper: m.iter().map(|v| v + 5e-5).collect(),
        }),
        truth: Some(Curve {
            label: "truth".into(),
            x,
            y: m,
        }),
    }
}

#[test]
fn points_with_band_draws_points_error_bars_band_and_legend() {
    let dir = tmp();
    let p = dir.path().join("band.svg");
    let bead = Axis::new("Bead number n", Unit::None);
    let arrival = Axis::new("Arrival time", Unit::Millisecond);
    points_with_band(&p, "Arrival time", &bead, &arrival, &band_data(12)).unwrap();
    let svg = Svg::read(&p);
    for t in [
        "Arrival time",
        "Bead number n",
        "Arrival time (ms)",
        "measured",
        "posterior mean",
        "90 % predictive",
        "truth",
    ] {
        assert!(svg.has_text(t), "missing {t}");
    }
    // 12 markers + 1 legend marker; 12 bars with two caps each; one band polygon.
    assert!(svg.count("circle") >= 13, "{}", svg.count("circle"));
    assert!(svg.count("polyline") >= 36, "{}", svg.count("polyline"));
    assert!(svg.count("polygon") >= 1);
    assert!(svg.raw.contains("opacity=\"0.22\""), "band is translucent");
}

#[test]
fn a_band_with_a_nan_bound_is_split_where_it_is_missing() {
    let dir = tmp();
    let p = dir.path().join("split.svg");
    let mut data = band_data(10);
    if let Some(b) = data.band.as_mut() {
        b.upper[4] = f64::NAN;
    }
    data.observed = None;
    points_with_band(
        &p,
        "split",
        &Axis::new("n", Unit::None),
        &Axis::new("t", Unit::Second),
        &data,
    )
    .unwrap();
    assert_eq!(Svg::read(&p).count("polygon"), 2);
}

#[test]
fn lines_draws_every_series_and_a_legend_for_two_or_more() {
    let dir = tmp();
    let p = dir.path().join("lines.svg");
    let t = ramp(200, 1e-5);
    let e1: Vec<f64> = t.iter().map(|t| 0.02 + t).collect();
    let e2: Vec<f64> = t.iter().map(|t| 0.01 + 0.5 * t).collect();
    let energy = Axis::new("Energy", Unit::Millijoule);
    lines(
        &p,
        "Energies",
        &time(),
        &energy,
        &[
            LineSeries::new("kinetic", t.clone(), e1),
            LineSeries::new("potential", t, e2).with_style(LineStyle::dashed(Rgb(44, 160, 44))),
        ],
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(svg.has_text("kinetic") && svg.has_text("potential"));
    assert!(svg.has_text("Energy (mJ)"));
    assert!(svg.count("polyline") >= 2);
    assert!(svg.raw.contains("stroke=\"#2CA02C\""));

    let q = dir.path().join("one.svg");
    lines(
        &q,
        "One",
        &time(),
        &energy,
        &[LineSeries::new("only", ramp(3, 1.0), vec![1.0, 2.0, 3.0])],
    )
    .unwrap();
    assert!(
        !Svg::read(&q).has_text("only"),
        "a single series needs no legend"
    );
}

#[test]
fn log_y_lines_skip_values_that_are_not_positive() {
    let dir = tmp();
    let p = dir.path().join("log.svg");
    let x = ramp(6, 1.0);
    let y = vec![1e-3, 0.0, -5.0, 1e-1, 1.0, 10.0];
    lines(
        &p,
        "log",
        &Axis::new("x", Unit::None),
        &Axis::new("E", Unit::Joule).log(),
        &[LineSeries::new("e", x, y)],
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(
        svg.has_text("0.001") && svg.has_text("10"),
        "{:?}",
        svg.texts()
    );
    // Two runs: the lone 1e-3 point (drawn as a dot) and the last three points.
    assert!(svg.count("polyline") >= 1);
}

#[test]
fn the_legend_avoids_the_corner_where_the_data_are() {
    let dir = tmp();
    let p = dir.path().join("legend.svg");
    // Both lines hug the top edge on the right half: the legend must go left or down.
    let x = ramp(50, 1.0);
    let y1: Vec<f64> = x
        .iter()
        .map(|&v| if v > 20.0 { 10.0 } else { 0.0 })
        .collect();
    let y2: Vec<f64> = x
        .iter()
        .map(|&v| if v > 20.0 { 9.8 } else { 0.2 })
        .collect();
    let a = Axis::new("x", Unit::None);
    lines(
        &p,
        "legend",
        &a,
        &a,
        &[
            LineSeries::new("a", x.clone(), y1),
            LineSeries::new("b", x, y2),
        ],
    )
    .unwrap();
    let raw = fs::read_to_string(&p).unwrap();
    let tag_start = raw
        .find("opacity=\"0.9\" fill=\"#FFFFFF\"")
        .expect("legend box");
    let tag = &raw[raw[..tag_start].rfind("<rect").unwrap()..tag_start];
    let field = |k: &str| -> i32 {
        tag.split(&format!("{k}=\""))
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let (x0, y0) = (field("x"), field("y"));
    assert!(
        !(x0 > 450 && y0 < 200),
        "legend at ({x0}, {y0}) covers the data"
    );
}

#[test]
fn sweep_colours_curves_by_parameter_and_ticks_the_colour_bar_at_each_value() {
    let dir = tmp();
    let p = dir.path().join("sweep.svg");
    let t = ramp(100, 1e-5);
    let members: Vec<SweepSeries> = [1e-3, 2e-3, 3.5e-3]
        .iter()
        .map(|&r| SweepSeries {
            parameter: r,
            x: t.clone(),
            y: t.iter().map(|t| r * (t * 1e4).sin()).collect(),
        })
        .collect();
    let radius = Axis::new("Impurity radius", Unit::Millimetre);
    sweep(&p, "Sweep", &time(), &disp(), &radius, &members).unwrap();
    let svg = Svg::read(&p);
    assert!(svg.has_text("Impurity radius (mm)"));
    for t in ["1.0", "2.0", "3.5"] {
        assert!(
            svg.has_text(t),
            "colour bar tick {t} missing: {:?}",
            svg.texts()
        );
    }
    let strokes: std::collections::BTreeSet<&str> = svg
        .raw
        .split("<polyline ")
        .skip(1)
        .filter_map(|s| s.split("stroke=\"").nth(1)?.split('"').next())
        .collect();
    assert!(strokes.len() >= 3, "one colour per member: {strokes:?}");
    assert!(svg.count("rect") >= 100, "colour bar strips");
}

fn posterior(n: usize) -> Vec<Vec<f64>> {
    let e: Vec<f64> = (0..n)
        .map(|i| 1.4e9 + 1e8 * ((i as f64 * 0.37).sin()))
        .collect();
    let a: Vec<f64> = (0..n)
        .map(|i| 0.3 + 0.02 * ((i as f64 * 0.91).cos()))
        .collect();
    vec![e, a]
}

#[test]
fn corner_draws_histograms_scatter_truth_and_captions_in_display_units() {
    let dir = tmp();
    let p = dir.path().join("corner.svg");
    let params = [
        Axis::new("E", Unit::Megapascal),
        Axis::new("alpha", Unit::None),
    ];
    corner(
        &p,
        "Posterior",
        &params,
        &posterior(500),
        Some(&[1.4e9, 0.3]),
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(svg.has_text("Posterior"));
    assert!(svg.has_text("E (MPa)") && svg.has_text("alpha"));
    assert!(
        svg.texts()
            .iter()
            .any(|t| t.starts_with("E = ") && t.ends_with(" MPa")),
        "{:?}",
        svg.texts()
    );
    assert!(svg.texts().iter().any(|t| t.starts_with("alpha = ")));
    assert!(svg.has_text("truth") && svg.has_text("500 draws"));
    // 500 scatter points + the truth marker.
    assert!(svg.count("circle") >= 501, "{}", svg.count("circle"));
    // Tick labels in MPa, not Pa.
    assert!(
        svg.texts()
            .iter()
            .any(|t| t == "1400" || t == "1350" || t == "1450"),
        "{:?}",
        svg.texts()
    );
}

#[test]
fn corner_thins_the_scatter_to_at_most_2000_points() {
    let dir = tmp();
    let p = dir.path().join("thin.svg");
    let params = [
        Axis::new("E", Unit::Megapascal),
        Axis::new("alpha", Unit::None),
    ];
    corner(&p, "thin", &params, &posterior(10_000), None).unwrap();
    let circles = Svg::read(&p).count("circle");
    assert!(circles <= CORNER_MAX_POINTS, "{circles}");
    assert!(circles >= CORNER_MAX_POINTS * 9 / 10, "{circles}");
}

#[test]
fn corner_rejects_inconsistent_shapes() {
    let dir = tmp();
    let p = dir.path().join("c.svg");
    let params = [
        Axis::new("E", Unit::Megapascal),
        Axis::new("alpha", Unit::None),
    ];
    let mut d = posterior(10);
    d[1].pop();
    assert!(matches!(
        corner(&p, "c", &params, &d, None),
        Err(FigureError::LengthMismatch {
            expected: 10,
            found: 9,
            ..
        })
    ));
    assert!(matches!(
        corner(&p, "c", &params[..1], &posterior(10), None),
        Err(FigureError::LengthMismatch { .. })
    ));
    assert!(matches!(
        corner(&p, "c", &params, &posterior(10), Some(&[1.0])),
        Err(FigureError::LengthMismatch { .. })
    ));
}

#[test]
fn traces_draw_one_line_per_chain_in_one_panel_per_parameter() {
    let dir = tmp();
    let p = dir.path().join("traces.svg");
    let params = [
        Axis::new("E", Unit::Megapascal),
        Axis::new("alpha", Unit::None),
    ];
    let chains: Vec<Vec<Vec<f64>>> = (0..3).map(|c| posterior(300 + 10 * c)).collect();
    traces(&p, "Traces", &params, &chains).unwrap();
    let svg = Svg::read(&p);
    for t in ["Traces", "E (MPa)", "alpha", "Draw", "chain 1", "chain 3"] {
        assert!(svg.has_text(t), "missing {t}");
    }
    // 3 chains x 2 panels + 3 legend samples.
    assert!(svg.count("polyline") >= 9, "{}", svg.count("polyline"));
}

#[test]
fn long_chains_are_reduced_to_the_figure_resolution() {
    let dir = tmp();
    let p = dir.path().join("long.svg");
    let draws: Vec<f64> = (0..200_000).map(|i| ((i as f64) * 0.1).sin()).collect();
    traces(&p, "long", &[Axis::new("a", Unit::None)], &[vec![draws]]).unwrap();
    let size = fs::metadata(&p).unwrap().len();
    assert!(size < 100_000, "SVG is {size} bytes");
}

#[test]
fn histogram_draws_a_bar_per_occupied_bin_and_the_truth() {
    let dir = tmp();
    let p = dir.path().join("h.svg");
    let v: Vec<f64> = (0..1000)
        .map(|i| 0.25 + 0.1 * (i as f64 / 1000.0))
        .collect();
    histogram(
        &p,
        "alpha",
        &Axis::new("alpha", Unit::None),
        &v,
        Some(10),
        Some(0.3),
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(svg.has_text("Count") && svg.has_text("alpha") && svg.has_text("truth"));
    assert!(svg.has_text("1000 values"));
    // background + 10 bars + legend box, border and swatch.
    assert!(svg.count("rect") >= 11, "{}", svg.count("rect"));
}

// ---------------------------------------------------------------------------------
// Degenerate inputs.

/// Run every figure function on one data vector (x is 0, 1, ...).
fn every_figure(dir: &Path, tag: &str, y: &[f64]) -> Vec<PathBuf> {
    let x: Vec<f64> = (0..y.len()).map(|i| i as f64 * 1e-4).collect();
    let a = Axis::new("a", Unit::Micrometre);
    let mut out = Vec::new();
    let mut path = |name: &str| {
        let p = dir.join(format!("{tag}-{name}.svg"));
        out.push(p.clone());
        p
    };
    let tr = WaterfallTrace {
        label: "n".into(),
        x: x.clone(),
        measured: Some(y.to_vec()),
        model: Some(y.to_vec()),
    };
    waterfall(
        &path("waterfall"),
        tag,
        &time(),
        &a,
        &[tr.clone(), tr],
        1e-5,
    )
    .unwrap();
    let curve = Curve {
        label: "c".into(),
        x: x.clone(),
        y: y.to_vec(),
    };
    let data = BandFigure {
        observed: Some(Observations {
            label: "o".into(),
            x: x.clone(),
            y: y.to_vec(),
            sigma: Some(y.to_vec()),
        }),
        model: Some(curve.clone()),
        band: Some(Band {
            label: "b".into(),
            x: x.clone(),
            lower: y.to_vec(),
            upper: y.to_vec(),
        }),
        truth: Some(curve),
    };
    points_with_band(&path("band"), tag, &time(), &a, &data).unwrap();
    let s = [
        LineSeries::new("s", x.clone(), y.to_vec()),
        LineSeries::new("t", x.clone(), y.to_vec()).with_style(LineStyle::default().with_markers()),
    ];
    lines(&path("lines"), tag, &time(), &a, &s).unwrap();
    lines(&path("lines-log"), tag, &time(), &a.clone().log(), &s).unwrap();
    let m = [
        SweepSeries {
            parameter: 1.0,
            x: x.clone(),
            y: y.to_vec(),
        },
        SweepSeries {
            parameter: f64::NAN,
            x: x.clone(),
            y: y.to_vec(),
        },
    ];
    sweep(
        &path("sweep"),
        tag,
        &time(),
        &a,
        &Axis::new("p", Unit::None),
        &m,
    )
    .unwrap();
    corner(
        &path("corner"),
        tag,
        &[a.clone(), a.clone()],
        &[y.to_vec(), y.to_vec()],
        Some(&[f64::NAN, 1.0]),
    )
    .unwrap();
    corner(
        &path("corner1"),
        tag,
        std::slice::from_ref(&a),
        &[y.to_vec()],
        None,
    )
    .unwrap();
    traces(
        &path("traces"),
        tag,
        std::slice::from_ref(&a),
        &[vec![y.to_vec()], vec![y.to_vec()]],
    )
    .unwrap();
    histogram(&path("hist"), tag, &a, y, None, Some(f64::NAN)).unwrap();
    histogram(&path("hist-log"), tag, &a.clone().log(), y, Some(0), None).unwrap();
    out
}

#[test]
fn empty_data_give_labelled_plots_that_say_no_data() {
    let dir = tmp();
    for p in every_figure(dir.path(), "empty", &[]) {
        let svg = Svg::read(&p);
        assert!(svg.has_text("empty"), "{} lacks its title", p.display());
        assert!(
            svg.has_text("no data"),
            "{} lacks the no-data note",
            p.display()
        );
    }
    // No series / parameters / chains at all.
    let a = Axis::new("a", Unit::None);
    let p = dir.path().join("none.svg");
    waterfall(&p, "none", &time(), &a, &[], 1.0).unwrap();
    lines(&p, "none", &time(), &a, &[]).unwrap();
    sweep(&p, "none", &time(), &a, &a, &[]).unwrap();
    points_with_band(&p, "none", &time(), &a, &BandFigure::default()).unwrap();
    corner(&p, "none", &[], &[], None).unwrap();
    traces(&p, "none", &[], &[]).unwrap();
    traces(&p, "none", std::slice::from_ref(&a), &[]).unwrap();
    assert!(Svg::read(&p).has_text("no data"));
}

#[test]
fn nan_constant_single_and_huge_data_do_not_panic() {
    let dir = tmp();
    let cases: [(&str, Vec<f64>); 7] = [
        ("extreme", vec![f64::MAX, -f64::MAX, f64::MIN_POSITIVE, 1.0]),
        ("nan", vec![f64::NAN; 20]),
        (
            "mixed",
            vec![
                1e-6,
                f64::NAN,
                3e-6,
                f64::INFINITY,
                -2e-6,
                f64::NEG_INFINITY,
                5e-6,
            ],
        ),
        ("constant", vec![4e-6; 50]),
        ("zero", vec![0.0; 5]),
        ("single", vec![2e-6]),
        ("huge", vec![1e300, -1e300, 1e-300, 5e299]),
    ];
    for (tag, y) in cases {
        for p in every_figure(dir.path(), tag, &y) {
            let svg = Svg::read(&p);
            assert!(svg.has_text(tag), "{}", p.display());
            assert!(svg.marks() > 0);
        }
    }
}

#[test]
fn thirty_parameters_fit_and_more_are_a_typed_error() {
    let dir = tmp();
    let p = dir.path().join("many.svg");
    let params: Vec<Axis> = (0..31)
        .map(|i| Axis::new(format!("p{i}"), Unit::None))
        .collect();
    let draws: Vec<Vec<f64>> = (0..31).map(|i| ramp(50, 1.0 + i as f64)).collect();
    corner(&p, "thirty", &params[..30], &draws[..30], None).unwrap();
    assert!(Svg::read(&p).has_text("thirty"));
    let chains = vec![draws.clone()];
    assert!(matches!(
        corner(&p, "many", &params, &draws, None),
        Err(FigureError::TooManyPanels {
            count: 31,
            max: 30,
            ..
        })
    ));
    assert!(matches!(
        traces(&p, "many", &params, &chains),
        Err(FigureError::TooManyPanels { count: 31, .. })
    ));
}

#[test]
fn nan_points_are_skipped_not_drawn_at_zero() {
    let dir = tmp();
    let p = dir.path().join("gaps.svg");
    let x = ramp(5, 1.0);
    let y = vec![1.0, 2.0, f64::NAN, 4.0, 5.0];
    let a = Axis::new("a", Unit::None);
    lines(&p, "gaps", &a, &a, &[LineSeries::new("y", x, y)]).unwrap();
    let svg = Svg::read(&p);
    // Two runs of two points: two data polylines with two vertices each.
    let data_lines: Vec<&str> = svg
        .raw
        .split("<polyline ")
        .skip(1)
        .filter(|s| s.contains("stroke=\"#1F77B4\""))
        .collect();
    assert_eq!(data_lines.len(), 2, "{data_lines:?}");
    for l in data_lines {
        let pts = l
            .split("points=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        assert_eq!(pts.split_whitespace().count(), 2);
    }
}

// ---------------------------------------------------------------------------------
// Files.

#[test]
fn atomic_write_leaves_no_temporary_file_and_replaces_old_figures() {
    let dir = tmp();
    let p = dir.path().join("fig.svg");
    fs::write(&p, "old").unwrap();
    let a = Axis::new("a", Unit::None);
    lines(
        &p,
        "new",
        &a,
        &a,
        &[LineSeries::new("y", vec![0.0, 1.0], vec![0.0, 1.0])],
    )
    .unwrap();
    assert_eq!(only_entries(dir.path()), vec![p.clone()]);
    assert!(Svg::read(&p).has_text("new"));
    assert!(render::temp_path(&p)
        .to_string_lossy()
        .ends_with(&format!("fig.svg.tmp-{}", std::process::id())));
}

#[test]
fn a_missing_directory_is_an_io_error_that_names_the_path() {
    let dir = tmp();
    let p = dir.path().join("no/such/dir/fig.svg");
    let a = Axis::new("a", Unit::None);
    match histogram(&p, "h", &a, &[1.0, 2.0], None, None) {
        Err(e @ FigureError::Io { .. }) => {
            assert!(e.to_string().contains("no/such/dir/fig.svg"), "{e}");
            assert!(std::error::Error::source(&e).is_some());
        }
        other => panic!("expected Io, got {other:?}"),
    }
    assert!(only_entries(dir.path()).is_empty());
}

#[test]
fn text_is_xml_escaped() {
    let dir = tmp();
    let p = dir.path().join("esc.svg");
    let a = Axis::new("a < b & \"c\"", Unit::None);
    lines(
        &p,
        "E < 2 GPa & α > 0",
        &a,
        &a,
        &[LineSeries::new("y", vec![0.0, 1.0], vec![0.0, 1.0])],
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(svg.raw.contains("E &lt; 2 GPa &amp; α &gt; 0"));
    assert!(svg.has_text("E < 2 GPa & α > 0"));
    assert!(svg.has_text("a < b & \"c\""));
}

#[test]
fn svg_text_needs_no_font_files() {
    let dir = tmp();
    let p = dir.path().join("fonts.svg");
    let a = Axis::new("a", Unit::None);
    lines(
        &p,
        "fonts",
        &a,
        &a,
        &[LineSeries::new("y", vec![0.0, 1.0], vec![0.0, 1.0])],
    )
    .unwrap();
    let svg = Svg::read(&p);
    assert!(!svg.raw.contains("@font-face") && !svg.raw.contains("url("));
    assert!(svg.count("text") >= 5);
    assert!(
        svg.raw.matches("font-family=\"").count()
            == svg.raw.matches("font-family=\"sans-serif\"").count()
    );
}
