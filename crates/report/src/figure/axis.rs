//! Axes in display units: the [`Unit`] a quantity is shown in, the [`Axis`] a caller
//! describes, and the internal [`Frame`] that turns SI data into a plotted range with
//! readable ticks.

use std::ops::Range;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};

/// The unit an axis is displayed in.
///
/// Callers always pass SI values (s, m, m/s, N, J, Pa, kg); the axis multiplies them by
/// [`Unit::scale`] and writes [`Unit::symbol`] into the axis label, so a 1.5e-3 s tick
/// on a [`Unit::Millisecond`] axis reads "1.5" under "Time (ms)".
#[derive(Debug, Clone, PartialEq)]
pub enum Unit {
    /// Dimensionless (bead number, damping coefficient, counts): scale 1, no symbol.
    None,
    /// Seconds.
    Second,
    /// Milliseconds (s × 1e3).
    Millisecond,
    /// Microseconds (s × 1e6).
    Microsecond,
    /// Metres.
    Metre,
    /// Millimetres (m × 1e3).
    Millimetre,
    /// Micrometres (m × 1e6), written "µm".
    Micrometre,
    /// Metres per second.
    MetrePerSecond,
    /// Newtons.
    Newton,
    /// Joules.
    Joule,
    /// Millijoules (J × 1e3).
    Millijoule,
    /// Microjoules (J × 1e6), written "µJ".
    Microjoule,
    /// Pascals.
    Pascal,
    /// Megapascals (Pa × 1e-6).
    Megapascal,
    /// Gigapascals (Pa × 1e-9).
    Gigapascal,
    /// Kilograms.
    Kilogram,
    /// Grams (kg × 1e3).
    Gram,
    /// Any other unit: display value = SI value × `scale`, labelled `symbol`
    /// (an empty symbol is treated like [`Unit::None`] in labels).
    Custom {
        /// Factor from the SI value to the displayed value.
        scale: f64,
        /// Unit symbol written in the axis label.
        symbol: String,
    },
}

impl Unit {
    /// Factor from an SI value to the displayed value.
    pub fn scale(&self) -> f64 {
        match self {
            Unit::None
            | Unit::Second
            | Unit::Metre
            | Unit::MetrePerSecond
            | Unit::Newton
            | Unit::Joule
            | Unit::Pascal
            | Unit::Kilogram => 1.0,
            Unit::Millisecond | Unit::Millimetre | Unit::Millijoule | Unit::Gram => 1e3,
            Unit::Microsecond | Unit::Micrometre | Unit::Microjoule => 1e6,
            Unit::Megapascal => 1e-6,
            Unit::Gigapascal => 1e-9,
            Unit::Custom { scale, .. } => *scale,
        }
    }

    /// The symbol written in axis labels ("" for [`Unit::None`]).
    pub fn symbol(&self) -> &str {
        match self {
            Unit::None => "",
            Unit::Second => "s",
            Unit::Millisecond => "ms",
            Unit::Microsecond => "µs",
            Unit::Metre => "m",
            Unit::Millimetre => "mm",
            Unit::Micrometre => "µm",
            Unit::MetrePerSecond => "m/s",
            Unit::Newton => "N",
            Unit::Joule => "J",
            Unit::Millijoule => "mJ",
            Unit::Microjoule => "µJ",
            Unit::Pascal => "Pa",
            Unit::Megapascal => "MPa",
            Unit::Gigapascal => "GPa",
            Unit::Kilogram => "kg",
            Unit::Gram => "g",
            Unit::Custom { symbol, .. } => symbol,
        }
    }

    /// Convert an SI value to this display unit.
    pub fn to_display(&self, si: f64) -> f64 {
        si * self.scale()
    }
}

/// How values are spaced along an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scale {
    /// Evenly spaced values (the default).
    #[default]
    Linear,
    /// Base-10 logarithmic; values that are not strictly positive are skipped.
    Log,
}

/// One axis of a figure: what is plotted, in which display unit, on which scale.
///
/// ```
/// use beadfit_report::figure::{Axis, Unit};
/// let t = Axis::new("Time", Unit::Millisecond);
/// assert_eq!(t.title(), "Time (ms)");
/// let n = Axis::new("Bead number", Unit::None);
/// assert_eq!(n.title(), "Bead number");
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Name of the quantity, e.g. "Time" or "Young's modulus E".
    pub label: String,
    /// Display unit; data are always given in SI.
    pub unit: Unit,
    /// Linear (default) or logarithmic.
    pub scale: Scale,
}

impl Axis {
    /// A linear axis showing `label` in `unit`.
    pub fn new(label: impl Into<String>, unit: Unit) -> Self {
        Axis {
            label: label.into(),
            unit,
            scale: Scale::Linear,
        }
    }

    /// The same axis on a base-10 logarithmic scale.
    pub fn log(mut self) -> Self {
        self.scale = Scale::Log;
        self
    }

    /// The axis title as drawn: "label (symbol)", or just "label" without a symbol.
    pub fn title(&self) -> String {
        let symbol = self.unit.symbol();
        if symbol.is_empty() {
            self.label.clone()
        } else {
            format!("{} ({})", self.label, symbol)
        }
    }
}

/// Options for fitting a [`Frame`] to data.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FrameOptions {
    /// Fraction of the data span added on each side.
    pub pad: f64,
    /// Wanted number of major ticks (a guide, not exact).
    pub ticks: usize,
    /// Start a linear axis at zero when all data are non-negative (histogram counts).
    pub from_zero: bool,
}

impl Default for FrameOptions {
    fn default() -> Self {
        FrameOptions {
            pad: 0.03,
            ticks: 7,
            from_zero: false,
        }
    }
}

/// A fitted axis in plot coordinates: display units, or log10 of display units on a
/// log axis. It is also the plotters coordinate type, with our own tick positions.
#[derive(Debug, Clone)]
pub(crate) struct Frame {
    scale: f64,
    log: bool,
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
    minor: Vec<f64>,
    /// Decimal places of linear tick labels; `None` means scientific notation.
    decimals: Option<usize>,
    /// True when no finite data were given: the range is a placeholder.
    empty: bool,
    /// Ticks sit at given values (not a nice grid): label them with 3 significant
    /// digits, all with the same number of decimals when that is `Some`.
    exact: Option<Option<usize>>,
}

impl Frame {
    /// Fit an axis to SI values (non-finite ones, and non-positive ones on a log axis,
    /// are ignored).
    pub fn fit(axis: &Axis, si: impl IntoIterator<Item = f64>, opts: FrameOptions) -> Frame {
        let log = axis.scale == Scale::Log;
        let scale = axis.unit.scale();
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for v in si {
            if let Some(p) = to_plot(v, scale, log) {
                // Beyond ±1e300 the span itself would overflow: treat as the limit.
                let p = p.clamp(-1e300, 1e300);
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        let empty = lo > hi;
        if empty {
            lo = 0.0;
            hi = 1.0;
        }
        Frame::from_plot_range(scale, log, lo, hi, empty, opts)
    }

    /// Build a frame from a range already in plot coordinates.
    fn from_plot_range(
        scale: f64,
        log: bool,
        mut lo: f64,
        mut hi: f64,
        empty: bool,
        opts: FrameOptions,
    ) -> Frame {
        // Constant (or numerically constant) data: widen to a visible range.
        if hi - lo <= 1e-9 * lo.abs().max(hi.abs()) || hi - lo < f64::MIN_POSITIVE {
            let mid = 0.5 * (lo + hi);
            let half = if log {
                0.5
            } else if mid != 0.0 {
                0.1 * mid.abs()
            } else {
                1.0
            };
            lo = mid - half;
            hi = mid + half;
        } else {
            let pad = opts.pad * (hi - lo);
            let keep_zero = opts.from_zero && !log && lo >= 0.0;
            lo = if keep_zero { 0.0 } else { lo - pad };
            hi += pad;
        }
        if opts.from_zero && !log && lo > 0.0 {
            lo = 0.0;
        }
        let mut frame = Frame {
            scale,
            log,
            lo,
            hi,
            ticks: Vec::new(),
            minor: Vec::new(),
            decimals: Some(0),
            empty,
            exact: None,
        };
        if log {
            frame.log_ticks(opts.ticks.max(2));
        } else {
            frame.linear_ticks(opts.ticks.max(2));
        }
        frame
    }

    fn linear_ticks(&mut self, target: usize) {
        let step = nice_step((self.hi - self.lo) / target as f64);
        let (ticks, minor) = ticks_with_step(self.lo, self.hi, step);
        self.ticks = ticks;
        self.minor = minor;
        let big = self.lo.abs().max(self.hi.abs());
        self.decimals = if !(1e-3..1e6).contains(&big) {
            None
        } else {
            Some(decimals_of(step))
        };
    }

    fn log_ticks(&mut self, target: usize) {
        let first = self.lo.ceil() as i64;
        let last = self.hi.floor() as i64;
        let decades: Vec<i64> = (first..=last).collect();
        if decades.len() >= 2 {
            let stride = decades.len().div_ceil(target.max(1)).max(1) as i64;
            self.ticks = decades
                .iter()
                .filter(|k| k.rem_euclid(stride) == 0)
                .map(|&k| k as f64)
                .collect();
            if stride == 1 {
                let k0 = self.lo.floor() as i64;
                let k1 = self.hi.ceil() as i64;
                for k in k0..=k1 {
                    for m in 2..=9 {
                        let v = (m as f64).log10() + k as f64;
                        if v >= self.lo && v <= self.hi {
                            self.minor.push(v);
                        }
                    }
                }
            }
            return;
        }
        // Less than two decades in view: ticks at 1, 2 and 5 times powers of ten.
        let k0 = self.lo.floor() as i64;
        let k1 = self.hi.ceil() as i64;
        let mut ticks = Vec::new();
        for k in k0..=k1 {
            for m in [1.0f64, 2.0, 5.0] {
                let v = m.log10() + k as f64;
                if v >= self.lo && v <= self.hi {
                    ticks.push(v);
                }
            }
        }
        if ticks.len() < 2 {
            // A very narrow log range: evenly spaced ticks in log space.
            let step = nice_step((self.hi - self.lo) / target as f64);
            ticks = ticks_with_step(self.lo, self.hi, step).0;
        }
        self.ticks = ticks;
    }

    /// SI value to plot coordinate, or `None` if it cannot be shown on this axis.
    pub fn map(&self, si: f64) -> Option<f64> {
        to_plot(si, self.scale, self.log)
    }

    /// Plot coordinate to a display value (undoes the log on a log axis).
    pub fn display_value(&self, plot: f64) -> f64 {
        if self.log {
            10f64.powf(plot)
        } else {
            plot
        }
    }

    /// The tick label for a plot coordinate.
    pub fn label(&self, plot: f64) -> String {
        match self.exact {
            Some(Some(d)) if !self.log => return clean_negative_zero(format!("{plot:.d$}")),
            Some(_) => return format_significant(self.display_value(plot), 3),
            None => {}
        }
        if self.log {
            return format_significant(self.display_value(plot), 3);
        }
        let v = if plot.abs() < 1e-12 * (self.hi - self.lo).abs() {
            0.0
        } else {
            plot
        };
        match self.decimals {
            Some(d) => clean_negative_zero(format!("{v:.d$}")),
            None => format_scientific(v, self.step()),
        }
    }

    fn step(&self) -> f64 {
        if self.ticks.len() >= 2 {
            self.ticks[1] - self.ticks[0]
        } else {
            self.hi - self.lo
        }
    }

    /// Lower end of the plotted range (plot coordinates).
    pub fn lo(&self) -> f64 {
        self.lo
    }

    /// Upper end of the plotted range (plot coordinates).
    pub fn hi(&self) -> f64 {
        self.hi
    }

    /// Major tick positions (plot coordinates).
    pub fn ticks(&self) -> &[f64] {
        &self.ticks
    }

    /// True when the frame was fitted to no usable data.
    pub fn is_empty(&self) -> bool {
        self.empty
    }

    /// Extend the lower end so that the data occupy `1 - fraction` of the axis (used to
    /// make room for labels); ticks left of the old lower end are dropped.
    pub fn extend_low(&mut self, fraction: f64) {
        let fraction = fraction.clamp(0.0, 0.6);
        let data_lo = self.lo;
        let span = self.hi - self.lo;
        self.lo -= span * fraction / (1.0 - fraction);
        self.ticks.retain(|&t| t >= data_lo);
        self.minor.retain(|&t| t >= data_lo);
    }

    /// Drop all ticks (an axis that only shows its title).
    pub fn without_ticks(mut self) -> Frame {
        self.ticks.clear();
        self.minor.clear();
        self
    }

    /// Replace the major ticks with the given SI values (those inside the range),
    /// for example the parameter values of a sweep on its colour bar.
    pub fn with_ticks_at(mut self, si: impl IntoIterator<Item = f64>) -> Frame {
        let mut ticks: Vec<f64> = si
            .into_iter()
            .filter_map(|v| self.map(v))
            .filter(|&p| p >= self.lo && p <= self.hi)
            .collect();
        ticks.sort_by(f64::total_cmp);
        ticks.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * (self.hi - self.lo));
        // One decimal count for all labels: the most any value needs at 3 significant
        // digits (none if some value needs scientific notation).
        let labels: Vec<String> = ticks.iter().map(|&t| format_significant(t, 3)).collect();
        let decimals = if labels.iter().any(|l| l.contains('e')) {
            None
        } else {
            labels
                .iter()
                .map(|l| l.split_once('.').map_or(0, |(_, f)| f.len()))
                .max()
        };
        self.ticks = ticks;
        self.exact = Some(decimals);
        self.minor.clear();
        self
    }
}

impl Ranged for Frame {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let t = (*value - self.lo) / (self.hi - self.lo);
        // Keep wild values from turning into absurd pixel coordinates.
        let t = if t.is_finite() {
            t.clamp(-1.0, 2.0)
        } else {
            0.5
        };
        limit.0 + ((limit.1 - limit.0) as f64 * t).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.minor.clone()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

/// SI value to plot coordinate on `axis`, or `None` if it cannot be shown there.
pub(crate) fn plot_coord(axis: &Axis, si: f64) -> Option<f64> {
    to_plot(si, axis.unit.scale(), axis.scale == Scale::Log)
}

/// SI value to plot coordinate for an axis with the given scale factor.
fn to_plot(si: f64, scale: f64, log: bool) -> Option<f64> {
    let d = si * scale;
    if !d.is_finite() {
        return None;
    }
    if log {
        if d > 0.0 {
            Some(d.log10())
        } else {
            None
        }
    } else {
        Some(d)
    }
}

/// A "nice" step (1, 2, 2.5 or 5 times a power of ten) not smaller than `raw`.
pub(crate) fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let nice = if norm <= 1.0 + 1e-9 {
        1.0
    } else if norm <= 2.0 + 1e-9 {
        2.0
    } else if norm <= 2.5 + 1e-9 {
        2.5
    } else if norm <= 5.0 + 1e-9 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// Major ticks at multiples of `step` inside `[lo, hi]`, and minor ticks between them.
fn ticks_with_step(lo: f64, hi: f64, step: f64) -> (Vec<f64>, Vec<f64>) {
    let eps = 1e-9;
    let k0 = (lo / step - eps).ceil() as i64;
    let k1 = (hi / step + eps).floor() as i64;
    if !(step.is_finite() && step > 0.0) || k1.saturating_sub(k0) > 1000 {
        // Cannot happen for a step fitted to the range; never loop over absurd counts.
        return (Vec::new(), Vec::new());
    }
    let ticks: Vec<f64> = (k0..=k1.max(k0 - 1)).map(|k| k as f64 * step).collect();
    let mantissa = step / 10f64.powf(step.log10().floor());
    let sub = if (mantissa - 2.0).abs() < 1e-6 { 4 } else { 5 };
    let minor_step = step / sub as f64;
    let m0 = (lo / minor_step - eps).ceil() as i64;
    let m1 = (hi / minor_step + eps).floor() as i64;
    let minor = (m0..=m1.max(m0 - 1))
        .filter(|m| m.rem_euclid(sub) != 0)
        .map(|m| m as f64 * minor_step)
        .collect();
    (ticks, minor)
}

/// Decimal places needed to write multiples of `step` exactly.
fn decimals_of(step: f64) -> usize {
    for d in 0..=12usize {
        let s = step * 10f64.powi(d as i32);
        if (s - s.round()).abs() < 1e-6 * s.abs().max(1.0) {
            return d;
        }
    }
    12
}

fn clean_negative_zero(s: String) -> String {
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Scientific notation with enough mantissa digits for ticks `step` apart: "1.5e-4".
fn format_scientific(v: f64, step: f64) -> String {
    if v == 0.0 {
        return "0".to_string();
    }
    let exp = v.abs().log10().floor() as i32;
    let d = decimals_of(step / 10f64.powi(exp)).min(6);
    let mantissa = v / 10f64.powi(exp);
    format!("{mantissa:.d$}e{exp}")
}

/// A number with `sig` significant digits, in plain notation for moderate magnitudes
/// and scientific notation otherwise; trailing zeros are trimmed ("0.001", "2e-5", "150").
pub(crate) fn format_significant(v: f64, sig: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".to_string();
    }
    let exp = v.abs().log10().floor() as i32;
    if (-3..6).contains(&exp) {
        let d = (sig as i32 - 1 - exp).max(0) as usize;
        trim_zeros(format!("{v:.d$}"))
    } else {
        let d = sig.saturating_sub(1);
        let s = format!("{v:.d$e}");
        match s.split_once('e') {
            Some((m, e)) => format!("{}e{}", trim_zeros(m.to_string()), e),
            None => s,
        }
    }
}

/// A median and interval `[lo, hi]` written with the decimals that the interval's width
/// calls for (two significant digits of the width), e.g. "0.300", "0.267", "0.332".
/// Returned as `[mid, lo, hi]`.
pub(crate) fn format_interval(lo: f64, mid: f64, hi: f64) -> [String; 3] {
    let width = (hi - lo).abs();
    let big = lo.abs().max(mid.abs()).max(hi.abs());
    if !(width > 0.0 && width.is_finite() && (1e-3..1e6).contains(&big)) {
        return [mid, lo, hi].map(|v| format_significant(v, 3));
    }
    let d = (-(width / 10.0).log10().floor()).clamp(0.0, 12.0) as usize;
    [mid, lo, hi].map(|v| clean_negative_zero(format!("{v:.d$}")))
}

fn trim_zeros(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}
