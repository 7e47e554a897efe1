//! Colours and line styles, kept free of plotters types so callers need not depend on it.

use plotters::style::RGBColor;

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// Measured data (the paper's solid blue curves and blue circles).
    pub const MEASURED: Rgb = Rgb(31, 119, 180);
    /// Model predictions (the paper's dashed red curves).
    pub const MODEL: Rgb = Rgb(214, 39, 40);
    /// Known truth in synthetic studies.
    pub const TRUTH: Rgb = Rgb(0, 0, 0);
    /// Black.
    pub const BLACK: Rgb = Rgb(0, 0, 0);
    /// Mid grey.
    pub const GREY: Rgb = Rgb(128, 128, 128);

    pub(crate) fn rgb(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// Ten well-separated colours (the "tab10" palette) for series without an explicit colour.
pub const PALETTE: [Rgb; 10] = [
    Rgb(31, 119, 180),
    Rgb(214, 39, 40),
    Rgb(44, 160, 44),
    Rgb(255, 127, 14),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
];

/// The palette colour for series number `i` (wrapping around).
pub fn palette(i: usize) -> Rgb {
    PALETTE[i % PALETTE.len()]
}

/// Viridis, sampled at 0, 0.1, ..., 1.
const VIRIDIS: [Rgb; 11] = [
    Rgb(68, 1, 84),
    Rgb(72, 36, 117),
    Rgb(65, 68, 135),
    Rgb(53, 95, 141),
    Rgb(42, 120, 142),
    Rgb(33, 145, 140),
    Rgb(34, 168, 132),
    Rgb(68, 191, 112),
    Rgb(122, 209, 81),
    Rgb(189, 223, 38),
    Rgb(253, 231, 37),
];

/// A colour from a perceptually uniform dark-purple-to-green map for `t` in [0, 1].
///
/// The map stops short of viridis' pale yellow end so that every line stays visible
/// on a white background. Non-finite `t` gives the middle colour.
pub fn colour_map(t: f64) -> Rgb {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.5
    };
    let u = 0.9 * t * (VIRIDIS.len() - 1) as f64;
    let i = (u.floor() as usize).min(VIRIDIS.len() - 2);
    let f = u - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let mix = |x: u8, y: u8| (x as f64 + f * (y as f64 - x as f64)).round() as u8;
    Rgb(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// How a line is stroked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dash {
    /// Continuous line.
    #[default]
    Solid,
    /// Long dashes (the paper's model curves).
    Dashed,
    /// Dots.
    Dotted,
}

/// Appearance of one line series.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LineStyle {
    /// Colour; `None` takes the next [`PALETTE`] colour by series position.
    pub colour: Option<Rgb>,
    /// Stroke pattern.
    pub dash: Dash,
    /// Stroke width in pixels.
    pub width: u32,
    /// Draw a small circle at every data point as well.
    pub markers: bool,
}

impl Default for LineStyle {
    /// Palette colour, solid, 2 px, no markers.
    fn default() -> Self {
        LineStyle {
            colour: None,
            dash: Dash::Solid,
            width: 2,
            markers: false,
        }
    }
}

impl LineStyle {
    /// A solid line in `colour`.
    pub fn solid(colour: Rgb) -> Self {
        LineStyle {
            colour: Some(colour),
            ..LineStyle::default()
        }
    }

    /// A dashed line in `colour`.
    pub fn dashed(colour: Rgb) -> Self {
        LineStyle {
            colour: Some(colour),
            dash: Dash::Dashed,
            ..LineStyle::default()
        }
    }

    /// The same style with markers at the data points.
    pub fn with_markers(mut self) -> Self {
        self.markers = true;
        self
    }

    /// The same style with another stroke width.
    pub fn with_width(mut self, width: u32) -> Self {
        self.width = width;
        self
    }
}
