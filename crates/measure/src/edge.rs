//! Edge extraction: from a frame sequence to the displacement traces of the two
//! beads (seed paper, "Digital Image Processing", eqs. 1-2).
//!
//! For each pixel row `y` of each frame `t` the row profile is dark | bright |
//! dark. Its rising edge `x_r(t, y)` is bead n's right boundary and its falling
//! edge `x_f(t, y)` bead n+1's left boundary. Eq. 1 gives the displacements
//! relative to the reference frame `t0`,
//! `u_n(t, y) = x_r(t, y) - x_r(t0, y)` and `u_{n+1}(t, y) = x_f(t, y) - x_f(t0, y)`,
//! and eq. 2 averages them over the upper half of the rows (32 of 64),
//! `u_n(t) = 1/32 sum_y u_n(t, y)`, where the gap is wide and well lit.
//!
//! Two ways to place an edge inside a row are offered ([`ExtractionMethod`]):
//! - [`ExtractionMethod::HalfIntensity`] (the paper's): the row is interpolated by
//!   a cubic ([`Interpolant`]; the paper used MATLAB's piecewise splines) and the
//!   edge is where it crosses the half-intensity level `(dark + I0) / 2`, found by
//!   a safeguarded Newton-bisection root search inside the bracketing pixel pair.
//!   This is `I0 / 2` when the shadows are black. The levels come from the
//!   reference frame, see [`IntensityLevels::estimate`]. Where the edge falls
//!   inside a pixel biases the crossing (pixel-phase bias).
//! - [`ExtractionMethod::EdgeFit`]: the row's pixels from `fit_half_width_px`
//!   left of the rising crossing to as far right of the falling one are fitted by
//!   least squares (a hand-written Levenberg-Marquardt) with the image model of
//!   the virtual camera: a bright gap between two Gaussian-blurred edges,
//!   integrated over the pixel area ([`crate::pixel::edge_fraction`], erf model). Each
//!   edge has its position and blur width; the dark and bright levels are shared
//!   (6 parameters per row). It is the brief's 4-parameter edge fit for both
//!   edges at once: fitting them together keeps each edge's tail out of the
//!   other's fit where the gap narrows near the contact. It removes the
//!   pixel-phase bias of the half-intensity crossing; the crossings seed it.
//!
//! # Accuracy (tests in this file; numbers with the defaults)
//! With the paper's optics and 2 grey levels of read noise both methods are
//! noise-limited once eq. 2 averages 32 rows: the curved edges put each row at
//! another pixel phase, so the half-intensity bias (up to 0.04 px in a single
//! row) averages down to < 0.002 px, and both estimators come within 15 % of the
//! Cramer-Rao bound of the row-averaged position (0.0033 px). The edge fit is
//! then only slightly better (2-3 % in RMS); its gain is in bias, which matters
//! for single rows, 16-bit frames and low noise. Half the RMS error of eq. 1 is
//! the noise of the one reference frame; `reference_frames` > 1 (beads at rest)
//! removes most of it.

use crate::displacement::DisplacementTraces;
use crate::frame::Frame;
use crate::pixel::edge_fraction_with_derivatives;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How an edge is located inside a pixel row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExtractionMethod {
    /// Half-intensity crossing of a cubic interpolant of the row (the paper's
    /// method).
    HalfIntensity,
    /// Least-squares fit of a blurred, pixel-integrated step (erf model) to the
    /// pixels around the edge.
    EdgeFit,
}

/// Cubic interpolant of a row profile for [`ExtractionMethod::HalfIntensity`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interpolant {
    /// Natural cubic spline through all pixels of the row (twice continuously
    /// differentiable; away from the row ends the same as MATLAB's `spline`).
    NaturalSpline,
    /// Catmull-Rom cubic (local: each interval uses its 4 nearest pixels).
    CatmullRom,
}

/// Which pixel rows eq. 2 averages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RowSelection {
    /// Rows `0..height / 2`: the upper half of the frame (paper, eq. 2: rows
    /// 0..32 of 64).
    UpperHalf,
    /// Rows `start..end` (half-open; row 0 is the top of the frame).
    Range {
        /// First row.
        start: usize,
        /// One past the last row.
        end: usize,
    },
}

impl RowSelection {
    /// The half-open row range for a frame of `height` rows, or an error when it
    /// is empty or does not fit.
    pub fn resolve(&self, height: usize) -> Result<std::ops::Range<usize>, EdgeError> {
        let (start, end) = match *self {
            RowSelection::UpperHalf => (0, height / 2),
            RowSelection::Range { start, end } => (start, end),
        };
        if start >= end || end > height {
            return Err(EdgeError::RowsOutOfRange { start, end, height });
        }
        Ok(start..end)
    }
}

/// Settings of the edge extraction. Defaults are the paper's where it gives one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExtractionSettings {
    /// How edges are located. Default [`ExtractionMethod::EdgeFit`]: the paper's
    /// half-intensity crossing keeps, after eq. 2's row average, a pixel-phase error of
    /// about 0.0008 px (36 nm) that depends on the displacement within a pixel. On the
    /// steel chain it put every arrival about 41 ns late (+0.19 of its sigma, on
    /// noise-free frames as on noisy ones: each crossing of a pulse's half maximum falls
    /// where the two beads' errors differ) and E 0.6 of its sd low over 40 virtual
    /// experiments; a rig whose interfaces sit at other pixel phases gets a fixed
    /// error of either sign per contact instead, which no sigma describes. The edge
    /// fit removes it (arrival error -0.006 sigma) at no cost in noise, for about
    /// twice the extraction time.
    pub method: ExtractionMethod,
    /// Interpolant for the half-intensity crossing (also gives the starting point
    /// of the edge fit). Default [`Interpolant::NaturalSpline`] (paper: splines).
    pub interpolant: Interpolant,
    /// Rows averaged by eq. 2. Default [`RowSelection::UpperHalf`] (paper).
    pub rows: RowSelection,
    /// Pixel size Delta in the object plane, metres. Default 47.15e-6 m (paper).
    pub pixel_size_m: f64,
    /// Frame rate, Hz: frame `k` is at `start_time_s + k / frame_rate_hz`. Default
    /// 111,111 Hz (paper).
    pub frame_rate_hz: f64,
    /// Time of frame 0, seconds. Default 0 s.
    pub start_time_s: f64,
    /// Number of leading frames whose edge positions, averaged, form the reference
    /// `x(t0, y)` of eq. 1 (the beads must be at rest in them). Default 1 (paper:
    /// the first frame).
    pub reference_frames: usize,
    /// How far the fitted window reaches beyond each edge into the shadow, pixels
    /// (the window spans the whole gap between the edges). Default 4 px (ours:
    /// enough dark pixels to fix the dark level at the paper's blur).
    pub fit_half_width_px: f64,
    /// Iteration limit of each edge fit. Default 50.
    pub fit_max_iterations: usize,
}

/// The paper's pixel size, m (47.15 um; the default of [`ExtractionSettings::pixel_size_m`]
/// and of `beadfit measure --pixel-size`).
pub const DEFAULT_PIXEL_SIZE_M: f64 = 47.15e-6;

impl Default for ExtractionSettings {
    fn default() -> Self {
        Self {
            method: ExtractionMethod::EdgeFit,
            interpolant: Interpolant::NaturalSpline,
            rows: RowSelection::UpperHalf,
            pixel_size_m: DEFAULT_PIXEL_SIZE_M,
            frame_rate_hz: 111_111.0,
            start_time_s: 0.0,
            reference_frames: 1,
            fit_half_width_px: 4.0,
            fit_max_iterations: 50,
        }
    }
}

impl ExtractionSettings {
    /// Checks every field; the error names the first bad field and its value.
    pub fn validate(&self) -> Result<(), EdgeError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(EdgeError::InvalidSetting {
                field,
                value,
                reason,
            })
        };
        if !(self.pixel_size_m.is_finite() && self.pixel_size_m > 0.0) {
            return bad(
                "pixel_size_m",
                self.pixel_size_m,
                "must be positive and finite",
            );
        }
        if !(self.frame_rate_hz.is_finite() && self.frame_rate_hz > 0.0) {
            return bad(
                "frame_rate_hz",
                self.frame_rate_hz,
                "must be positive and finite",
            );
        }
        if !self.start_time_s.is_finite() {
            return bad("start_time_s", self.start_time_s, "must be finite");
        }
        if self.reference_frames == 0 {
            return bad("reference_frames", 0.0, "must be at least 1");
        }
        if !(self.fit_half_width_px.is_finite() && self.fit_half_width_px >= 2.0) {
            return bad(
                "fit_half_width_px",
                self.fit_half_width_px,
                "must be finite and at least 2 px",
            );
        }
        if self.fit_max_iterations == 0 {
            return bad("fit_max_iterations", 0.0, "must be at least 1");
        }
        Ok(())
    }
}

/// Which boundary of the bright gap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeKind {
    /// Dark to bright, left to right: bead n's right boundary `x_r`.
    Rising,
    /// Bright to dark, left to right: bead n+1's left boundary `x_f`.
    Falling,
}

impl std::fmt::Display for EdgeKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            EdgeKind::Rising => "rising (bead n)",
            EdgeKind::Falling => "falling (bead n+1)",
        })
    }
}

/// Why an edge-model fit gave no edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitFailure {
    /// Fewer than 8 pixels in the window.
    TooFewPixels,
    /// The iteration limit was reached.
    NotConverged,
    /// The fitted edge lies outside the fitted window.
    OutOfWindow,
    /// The fitted bright level is not above the dark level.
    NoContrast,
}

impl std::fmt::Display for FitFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FitFailure::TooFewPixels => "fewer than 8 pixels in the window",
            FitFailure::NotConverged => "iteration limit reached",
            FitFailure::OutOfWindow => "fitted edge outside the window",
            FitFailure::NoContrast => "no contrast between dark and bright",
        })
    }
}

/// Errors of the edge extraction.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EdgeError {
    /// No frames were given.
    #[error("no frames to extract edges from")]
    EmptySequence,
    /// A setting is out of range.
    #[error("invalid extraction setting {field} = {value}: {reason}")]
    InvalidSetting {
        /// Name of the field.
        field: &'static str,
        /// The bad value.
        value: f64,
        /// What the field must satisfy.
        reason: &'static str,
    },
    /// The selected rows are empty or outside the frame.
    #[error("rows {start}..{end} do not fit a frame of {height} rows")]
    RowsOutOfRange {
        /// First row.
        start: usize,
        /// One past the last row.
        end: usize,
        /// Frame height.
        height: usize,
    },
    /// A frame differs in size or bit depth from frame 0.
    #[error("frame {frame} is {found:?} (width, height, bits), frame 0 is {expected:?}")]
    FrameMismatch {
        /// Index of the frame.
        frame: usize,
        /// Frame 0's (width, height, bits).
        expected: (usize, usize, u8),
        /// This frame's (width, height, bits).
        found: (usize, usize, u8),
    },
    /// More reference frames requested than frames given.
    #[error("{requested} reference frames requested but only {available} frames given")]
    TooFewFrames {
        /// `reference_frames`.
        requested: usize,
        /// Frames given.
        available: usize,
    },
    /// The reference frame shows no contrast to set the half-intensity level.
    #[error("reference frame has no contrast (dark {dark}, bright {bright})")]
    NoContrast {
        /// Estimated dark level.
        dark: f64,
        /// Estimated bright level.
        bright: f64,
    },
    /// A row has no rising or no falling half-intensity crossing.
    #[error("frame {frame}, row {row}: {edge} edge not found")]
    EdgeNotFound {
        /// Frame index in the sequence.
        frame: usize,
        /// Pixel row (0 = top).
        row: usize,
        /// Which edge.
        edge: EdgeKind,
    },
    /// The edge-model fit failed for a row.
    #[error("frame {frame}, row {row}: {edge} edge fit failed: {reason}")]
    FitFailed {
        /// Frame index in the sequence.
        frame: usize,
        /// Pixel row (0 = top).
        row: usize,
        /// Which edge.
        edge: EdgeKind,
        /// Why.
        reason: FitFailure,
    },
}

impl EdgeError {
    /// Index of the frame the error concerns, where there is one.
    pub fn frame(&self) -> Option<usize> {
        match self {
            EdgeError::FrameMismatch { frame, .. }
            | EdgeError::EdgeNotFound { frame, .. }
            | EdgeError::FitFailed { frame, .. } => Some(*frame),
            EdgeError::NoContrast { .. } => Some(0),
            _ => None,
        }
    }
}

/// Dark and bright levels of a sequence, in the frames' sample units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IntensityLevels {
    /// Level in the bead shadows.
    pub dark: f64,
    /// Light level I0 of the bright gap.
    pub bright: f64,
}

impl IntensityLevels {
    /// Estimates the levels from the selected rows of the reference frame (the
    /// paper's I0 is the light level of the bright gap): `bright` is the median
    /// over rows of each row's largest 3-pixel running mean (the bright plateau,
    /// lightly smoothed against noise); `dark` is the median of the pixels below
    /// the middle between the darkest pixel and `bright` (the shadows).
    pub fn estimate(frame: &Frame, rows: std::ops::Range<usize>) -> Self {
        let mut all: Vec<f64> = Vec::new();
        let mut peaks: Vec<f64> = Vec::new();
        for r in rows {
            let Some(row) = frame.row(r) else { continue };
            let row: Vec<f64> = row.iter().map(|&v| f64::from(v)).collect();
            all.extend_from_slice(&row);
            let (_, peak) = smoothed_peak(&row);
            peaks.push(peak);
        }
        let bright = median(&mut peaks);
        let darkest = all.iter().copied().fold(f64::INFINITY, f64::min);
        let split = 0.5 * (darkest + bright);
        let mut shadow: Vec<f64> = all.into_iter().filter(|&v| v < split).collect();
        Self {
            dark: median(&mut shadow),
            bright,
        }
    }

    /// The half-intensity level `(dark + bright) / 2` (the paper's `I0 / 2` for
    /// black shadows).
    pub fn threshold(&self) -> f64 {
        0.5 * (self.dark + self.bright)
    }
}

/// Edge positions in one pixel row, pixels from the frame's left edge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RowEdges {
    /// Rising edge `x_r` (bead n's right boundary).
    pub rising: f64,
    /// Falling edge `x_f` (bead n+1's left boundary).
    pub falling: f64,
}

/// Edge positions of every selected row in every frame (the data behind the
/// paper's Fig. 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeTracks {
    /// The rows, in order.
    pub rows: Vec<usize>,
    /// `edges[frame][i]` is row `rows[i]` of frame `frame`.
    pub edges: Vec<Vec<RowEdges>>,
    /// Levels used for the half-intensity crossing.
    pub levels: IntensityLevels,
    /// Rows (frame x row) whose edge fit failed and which kept their half-intensity
    /// crossings ([`ExtractionMethod::EdgeFit`] only).
    pub fit_fallbacks: usize,
}

impl EdgeTracks {
    /// Per-row displacements in pixels relative to the reference (eq. 1):
    /// `(u_n(t, y), u_{n+1}(t, y))` as `[frame][row]`, the reference being the mean
    /// position over the first `reference_frames` frames.
    pub fn row_displacements_px(&self, reference_frames: usize) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let nref = reference_frames.clamp(1, self.edges.len().max(1));
        let nrows = self.rows.len();
        let mut ref_r = vec![0.0; nrows];
        let mut ref_f = vec![0.0; nrows];
        for frame in self.edges.iter().take(nref) {
            for (i, e) in frame.iter().enumerate() {
                ref_r[i] += e.rising / nref as f64;
                ref_f[i] += e.falling / nref as f64;
            }
        }
        let left = self
            .edges
            .iter()
            .map(|f| f.iter().zip(&ref_r).map(|(e, r)| e.rising - r).collect())
            .collect();
        let right = self
            .edges
            .iter()
            .map(|f| f.iter().zip(&ref_f).map(|(e, r)| e.falling - r).collect())
            .collect();
        (left, right)
    }
}

/// Locates the rising and falling edges of every selected row in every frame.
///
/// The intensity levels come from frame 0 ([`IntensityLevels::estimate`]). Fails
/// on the first row whose edge is not found, naming the frame and the row.
pub fn track_edges(
    frames: &[Frame],
    settings: &ExtractionSettings,
) -> Result<EdgeTracks, EdgeError> {
    settings.validate()?;
    let first = frames.first().ok_or(EdgeError::EmptySequence)?;
    let shape = |f: &Frame| (f.width(), f.height(), f.bit_depth().bits());
    let expected = shape(first);
    if let Some((frame, f)) = frames
        .iter()
        .enumerate()
        .find(|(_, f)| shape(f) != expected)
    {
        return Err(EdgeError::FrameMismatch {
            frame,
            expected,
            found: shape(f),
        });
    }
    if settings.reference_frames > frames.len() {
        return Err(EdgeError::TooFewFrames {
            requested: settings.reference_frames,
            available: frames.len(),
        });
    }
    let rows = settings.rows.resolve(first.height())?;
    let levels = IntensityLevels::estimate(first, rows.clone());
    if levels.bright.is_nan() || levels.dark.is_nan() || levels.bright <= levels.dark {
        return Err(EdgeError::NoContrast {
            dark: levels.dark,
            bright: levels.bright,
        });
    }
    let locator = RowLocator::new(settings, levels.threshold(), first.width());
    let mut edges = Vec::with_capacity(frames.len());
    let mut profile = vec![0.0; first.width()];
    let mut scratch = SplineScratch::new(first.width());
    // Each row's last fit seeds its next one (blur and levels change little).
    let mut warm: Vec<Option<[f64; NP]>> = vec![None; rows.len()];
    let mut fit_fallbacks = 0;
    for (index, frame) in frames.iter().enumerate() {
        let mut this = Vec::with_capacity(rows.len());
        for (slot, row) in rows.clone().enumerate() {
            let samples = frame.row(row).ok_or(EdgeError::RowsOutOfRange {
                start: rows.start,
                end: rows.end,
                height: frame.height(),
            })?;
            for (p, &v) in profile.iter_mut().zip(samples) {
                *p = f64::from(v);
            }
            let (found, fell_back) = locator
                .locate(&profile, &mut scratch, &mut warm[slot])
                .map_err(|failure| failure.into_error(index, row))?;
            fit_fallbacks += usize::from(fell_back);
            this.push(found);
        }
        edges.push(this);
    }
    Ok(EdgeTracks {
        rows: rows.collect(),
        edges,
        levels,
        fit_fallbacks,
    })
}

/// Displacement traces of the two beads from a frame sequence (eqs. 1-2): each
/// row's edge positions relative to the reference frame(s), averaged over the
/// selected rows, in metres; frame `k` is at `start_time_s + k / frame_rate_hz`.
pub fn extract_displacements(
    frames: &[Frame],
    settings: &ExtractionSettings,
) -> Result<DisplacementTraces, EdgeError> {
    extract_displacements_counted(frames, settings).map(|(traces, _)| traces)
}

/// How the edges of a sequence were located: of `rows_located` rows (frames x
/// selected rows), `fit_fallbacks` kept their half-intensity crossings because the
/// edge fit failed there ([`ExtractionMethod::EdgeFit`] only; the crossings carry the
/// pixel-phase error the fit removes, so a large share of them biases the traces).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct EdgeFitCount {
    /// Rows located, frames x selected rows.
    pub rows_located: usize,
    /// Of them, rows whose edge fit failed and which kept their crossings.
    pub fit_fallbacks: usize,
}

/// [`extract_displacements`], with how many rows fell back from the edge fit to the
/// crossings ([`EdgeFitCount`]).
pub fn extract_displacements_counted(
    frames: &[Frame],
    settings: &ExtractionSettings,
) -> Result<(DisplacementTraces, EdgeFitCount), EdgeError> {
    let tracks = track_edges(frames, settings)?;
    let count = EdgeFitCount {
        rows_located: tracks.rows.len() * tracks.edges.len(),
        fit_fallbacks: tracks.fit_fallbacks,
    };
    let (left, right) = tracks.row_displacements_px(settings.reference_frames);
    let px = settings.pixel_size_m;
    let mean = |rows: &Vec<f64>| rows.iter().sum::<f64>() / rows.len().max(1) as f64;
    let time_s = (0..frames.len())
        .map(|k| settings.start_time_s + k as f64 / settings.frame_rate_hz)
        .collect();
    Ok((
        DisplacementTraces {
            time_s,
            u_left: left.iter().map(|r| mean(r) * px).collect(),
            u_right: right.iter().map(|r| mean(r) * px).collect(),
        },
        count,
    ))
}

/// Why one row failed, before the frame and row are known.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RowFailure {
    NotFound(EdgeKind),
    Fit(EdgeKind, FitFailure),
}

impl RowFailure {
    fn into_error(self, frame: usize, row: usize) -> EdgeError {
        match self {
            RowFailure::NotFound(edge) => EdgeError::EdgeNotFound { frame, row, edge },
            RowFailure::Fit(edge, reason) => EdgeError::FitFailed {
                frame,
                row,
                edge,
                reason,
            },
        }
    }
}

/// Work space for the natural spline (reused across rows).
struct SplineScratch {
    second: Vec<f64>,
    c: Vec<f64>,
    d: Vec<f64>,
}

impl SplineScratch {
    fn new(n: usize) -> Self {
        Self {
            second: vec![0.0; n],
            c: vec![0.0; n],
            d: vec![0.0; n],
        }
    }

    /// Second derivatives of the natural cubic spline through `y` at unit spacing.
    fn natural_spline(&mut self, y: &[f64]) {
        let n = y.len();
        self.second.resize(n, 0.0);
        self.c.resize(n, 0.0);
        self.d.resize(n, 0.0);
        self.second.fill(0.0);
        if n < 3 {
            return;
        }
        // Interior equations: M[i-1] + 4 M[i] + M[i+1] = 6 (y[i+1] - 2 y[i] + y[i-1]),
        // M[0] = M[n-1] = 0; Thomas algorithm.
        for i in 1..n - 1 {
            let rhs = 6.0 * (y[i + 1] - 2.0 * y[i] + y[i - 1]);
            let (cp, dp) = if i == 1 {
                (0.0, 0.0)
            } else {
                (self.c[i - 1], self.d[i - 1])
            };
            let denom = 4.0 - cp;
            self.c[i] = 1.0 / denom;
            self.d[i] = (rhs - dp) / denom;
        }
        for i in (1..n - 1).rev() {
            let next = if i + 1 < n - 1 {
                self.second[i + 1]
            } else {
                0.0
            };
            self.second[i] = self.d[i] - self.c[i] * next;
        }
    }
}

/// Locates the two edges of one row profile.
struct RowLocator {
    method: ExtractionMethod,
    interpolant: Interpolant,
    threshold: f64,
    half_width: f64,
    max_iterations: usize,
    width: usize,
}

impl RowLocator {
    fn new(settings: &ExtractionSettings, threshold: f64, width: usize) -> Self {
        Self {
            method: settings.method,
            interpolant: settings.interpolant,
            threshold,
            half_width: settings.fit_half_width_px,
            max_iterations: settings.fit_max_iterations,
            width,
        }
    }

    /// Both edges of the row profile `y`, and whether the edge fit fell back to the
    /// half-intensity crossings. For the edge fit, `warm` holds the row's previous fit
    /// (its blur and levels seed this one) and receives this fit.
    fn locate(
        &self,
        y: &[f64],
        scratch: &mut SplineScratch,
        warm: &mut Option<[f64; NP]>,
    ) -> Result<(RowEdges, bool), RowFailure> {
        let (rise_k, fall_k) = self.brackets(y)?;
        if self.interpolant == Interpolant::NaturalSpline {
            scratch.natural_spline(y);
        }
        let cubic = |k: usize| self.interval_cubic(y, &scratch.second, k);
        let rising = rise_k as f64 + 0.5 + cubic_root(&cubic(rise_k), self.threshold);
        let falling = fall_k as f64 + 0.5 + cubic_root(&cubic(fall_k), self.threshold);
        let crossing = RowEdges { rising, falling };
        match self.method {
            ExtractionMethod::HalfIntensity => Ok((crossing, false)),
            // A row whose fit fails (a gap too narrow for the two-edge model where it
            // closes near the contact) keeps its half-intensity crossings: its share
            // of eq. 2's average then carries the crossing's pixel-phase error (up to
            // 0.04 px in one row, 1/32 of it in the average). Counted in
            // [`EdgeTracks::fit_fallbacks`].
            ExtractionMethod::EdgeFit => match self.fit_row(y, rising, falling, warm) {
                Ok(e) => Ok((e, false)),
                Err(RowFailure::Fit(..)) => {
                    *warm = None;
                    Ok((crossing, true))
                }
                Err(e) => Err(e),
            },
        }
    }

    /// Left pixel index `k` of the pixel pair `(k, k+1)` that brackets each
    /// half-intensity crossing, searching outward from the brightest part of the row.
    fn brackets(&self, y: &[f64]) -> Result<(usize, usize), RowFailure> {
        let n = y.len();
        let th = self.threshold;
        let (mut p, _) = smoothed_peak(y);
        if y[p] < th {
            // The smoothed peak may sit next to the brightest pixel.
            let lo = p.saturating_sub(1);
            let hi = (p + 1).min(n - 1);
            p = (lo..=hi)
                .max_by(|&a, &b| y[a].total_cmp(&y[b]))
                .unwrap_or(p);
        }
        if y[p] < th {
            return Err(RowFailure::NotFound(EdgeKind::Rising));
        }
        let mut i = p;
        while i > 0 && y[i - 1] >= th {
            i -= 1;
        }
        if i == 0 {
            return Err(RowFailure::NotFound(EdgeKind::Rising));
        }
        let mut j = p;
        while j + 1 < n && y[j + 1] >= th {
            j += 1;
        }
        if j + 1 >= n {
            return Err(RowFailure::NotFound(EdgeKind::Falling));
        }
        Ok((i - 1, j))
    }

    /// Coefficients `[c0, c1, c2, c3]` of the interpolant on pixel centres `k..k+1`
    /// as a polynomial in `t = x - (k + 0.5)`, `t` in `[0, 1]`.
    fn interval_cubic(&self, y: &[f64], second: &[f64], k: usize) -> [f64; 4] {
        let n = y.len();
        let (y0, y1) = (y[k], y[k + 1]);
        match self.interpolant {
            Interpolant::NaturalSpline => {
                // S(t) = (1-t) y0 + t y1 + ((1-t)^3 - (1-t)) M0/6 + (t^3 - t) M1/6
                let (m0, m1) = (second[k], second[k + 1]);
                [y0, y1 - y0 - m0 / 3.0 - m1 / 6.0, m0 / 2.0, (m1 - m0) / 6.0]
            }
            Interpolant::CatmullRom => {
                let ym = if k > 0 { y[k - 1] } else { 2.0 * y0 - y1 };
                let y2 = if k + 2 < n { y[k + 2] } else { 2.0 * y1 - y0 };
                let (d0, d1) = (0.5 * (y1 - ym), 0.5 * (y2 - y0));
                [
                    y0,
                    d0,
                    3.0 * (y1 - y0) - 2.0 * d0 - d1,
                    2.0 * (y0 - y1) + d0 + d1,
                ]
            }
        }
    }

    /// Fits the two-edge model to the row window `[rising - w, falling + w]`,
    /// starting from the half-intensity crossings (and from `warm`'s blur and
    /// levels when given). Returns the fitted edges and stores the fit in `warm`.
    fn fit_row(
        &self,
        y: &[f64],
        rising: f64,
        falling: f64,
        warm: &mut Option<[f64; NP]>,
    ) -> Result<RowEdges, RowFailure> {
        let first = (rising - self.half_width - 0.5).ceil().max(0.0) as usize;
        let last =
            ((falling + self.half_width - 0.5).floor().max(0.0) as usize).min(self.width - 1);
        if last < first || last - first + 1 < 8 {
            return Err(RowFailure::Fit(EdgeKind::Rising, FitFailure::TooFewPixels));
        }
        let xs: Vec<f64> = (first..=last).map(|i| i as f64 + 0.5).collect();
        let ys = &y[first..=last];
        let lo_v = ys.iter().copied().fold(f64::INFINITY, f64::min);
        let hi_v = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let model = RowModel { xs: &xs, ys };
        let cold = [
            rising,
            falling,
            INITIAL_SIGMA_PX,
            INITIAL_SIGMA_PX,
            lo_v,
            hi_v,
        ];
        let start = match *warm {
            Some([_, _, sa, sb, d, b]) => [rising, falling, sa, sb, d, b],
            None => cold,
        };
        // A fit that stalls from the previous frame's blur and levels (a gap closing
        // fast near the contact) is retried once from the cold start with a longer
        // budget before the row fails.
        let fit = levenberg_marquardt(&model, start, self.max_iterations)
            .or_else(|_| levenberg_marquardt(&model, cold, COLD_RETRY_FACTOR * self.max_iterations))
            .map_err(|f| RowFailure::Fit(EdgeKind::Rising, f))?;
        let [a, b, _, _, d, bright] = fit;
        if bright.is_nan() || d.is_nan() || bright <= d {
            return Err(RowFailure::Fit(EdgeKind::Rising, FitFailure::NoContrast));
        }
        let (lo_x, hi_x) = (xs[0] - 0.5, xs[xs.len() - 1] + 0.5);
        if !(a > lo_x && a < hi_x) {
            return Err(RowFailure::Fit(EdgeKind::Rising, FitFailure::OutOfWindow));
        }
        if !(b > lo_x && b < hi_x && b > a) {
            return Err(RowFailure::Fit(EdgeKind::Falling, FitFailure::OutOfWindow));
        }
        *warm = Some(fit);
        Ok(RowEdges {
            rising: a,
            falling: b,
        })
    }
}

/// Starting blur width of the edge fit, pixels.
const INITIAL_SIGMA_PX: f64 = 0.7;

/// Iteration budget, in units of `fit_max_iterations`, of the edge fit's retry from the
/// cold start.
const COLD_RETRY_FACTOR: usize = 4;
/// Smallest blur width the edge fit may take, pixels.
const MIN_SIGMA_PX: f64 = 0.05;
/// Number of parameters of the row model.
const NP: usize = 6;

/// The row model of [`ExtractionMethod::EdgeFit`]: a bright interval `[a, b]`
/// between two shadows, each edge blurred by its own Gaussian (`sigma_a`,
/// `sigma_b`) and integrated over the pixel area,
/// `m(x) = dark + (bright - dark) * (E(a - x; sigma_a) - E(b - x; sigma_b))`,
/// with [`crate::pixel::edge_fraction`] `E` (the pixel's share of light right of an
/// edge). Parameters `[a, b, sigma_a, sigma_b, dark, bright]` in pixels and sample
/// units. Fitting both edges together keeps each edge's blur from being mistaken
/// for the other's where the gap narrows near the contact.
struct RowModel<'a> {
    xs: &'a [f64],
    ys: &'a [f64],
}

impl RowModel<'_> {
    /// Sum of squared residuals; fills the normal equations `J^T J`, `J^T r` when
    /// given.
    fn evaluate(
        &self,
        p: &[f64; NP],
        mut normal: Option<(&mut [[f64; NP]; NP], &mut [f64; NP])>,
    ) -> f64 {
        let [a, b, sa, sb, d, bright] = *p;
        let contrast = bright - d;
        if let Some((jtj, jtr)) = normal.as_mut() {
            **jtj = [[0.0; NP]; NP];
            **jtr = [0.0; NP];
        }
        let mut cost = 0.0;
        for (&x, &y) in self.xs.iter().zip(self.ys) {
            // Share right of a, and share left of b (= E(x - b) by symmetry).
            let (ea, ea_s, ea_sig) = edge_fraction_with_derivatives(a - x, sa);
            let (eb, eb_s, eb_sig) = edge_fraction_with_derivatives(b - x, sb);
            let left_of_b = 1.0 - eb;
            let t = ea + left_of_b - 1.0;
            let r = d + contrast * t - y;
            cost += r * r;
            if let Some((jtj, jtr)) = normal.as_mut() {
                let j = [
                    contrast * ea_s,
                    -contrast * eb_s,
                    contrast * ea_sig,
                    -contrast * eb_sig,
                    1.0 - t,
                    t,
                ];
                for row in 0..NP {
                    if j[row] == 0.0 {
                        continue;
                    }
                    jtr[row] += j[row] * r;
                    for col in 0..NP {
                        jtj[row][col] += j[row] * j[col];
                    }
                }
            }
        }
        cost
    }
}

/// Levenberg-Marquardt with Marquardt's diagonal scaling. Each trial point is
/// evaluated with its normal equations, so an accepted step costs one model
/// evaluation. Converged when the edge steps are below 1e-5 px (0.5 nm at the
/// paper's pixel size) and the other steps are small, or when no damping gives a
/// downhill step (a minimum to machine precision).
fn levenberg_marquardt(
    model: &RowModel<'_>,
    start: [f64; NP],
    max_iterations: usize,
) -> Result<[f64; NP], FitFailure> {
    let mut p = start;
    let mut jtj = [[0.0; NP]; NP];
    let mut jtr = [0.0; NP];
    let mut cost = model.evaluate(&p, Some((&mut jtj, &mut jtr)));
    let mut trial_jtj = [[0.0; NP]; NP];
    let mut trial_jtr = [0.0; NP];
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let mut accepted = None;
        while lambda < 1e12 {
            let mut m = jtj;
            for (k, row) in m.iter_mut().enumerate() {
                row[k] += lambda * jtj[k][k].max(1e-12);
            }
            let rhs = jtr.map(|g| -g);
            let Some(step) = solve(m, rhs) else {
                lambda *= 10.0;
                continue;
            };
            let mut trial = p;
            for (t, s) in trial.iter_mut().zip(&step) {
                *t += s;
            }
            trial[2] = trial[2].max(MIN_SIGMA_PX);
            trial[3] = trial[3].max(MIN_SIGMA_PX);
            let trial_cost = model.evaluate(&trial, Some((&mut trial_jtj, &mut trial_jtr)));
            if trial_cost.is_finite() && trial_cost <= cost {
                accepted = Some((trial, trial_cost, step));
                lambda = (lambda / 3.0).max(1e-12);
                break;
            }
            lambda *= 4.0;
        }
        let Some((trial, trial_cost, step)) = accepted else {
            return Ok(p);
        };
        let scale = (p[5] - p[4]).abs().max(1.0);
        let small = step[0].abs() < 1e-5
            && step[1].abs() < 1e-5
            && step[2].abs() < 1e-4
            && step[3].abs() < 1e-4
            && step[4].abs() < 1e-4 * scale
            && step[5].abs() < 1e-4 * scale;
        let stalled = cost - trial_cost <= 1e-14 * cost && step[0].abs().max(step[1].abs()) < 1e-4;
        p = trial;
        cost = trial_cost;
        jtj = trial_jtj;
        jtr = trial_jtr;
        if small || stalled {
            return Ok(p);
        }
    }
    Err(FitFailure::NotConverged)
}

/// Solves `m x = rhs` by Gaussian elimination with partial pivoting; `None` when
/// singular.
fn solve<const N: usize>(mut m: [[f64; N]; N], mut rhs: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let pivot = (col..N).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        let size = m[pivot][col].abs();
        if size.is_nan() || size <= 1e-300 {
            return None;
        }
        m.swap(col, pivot);
        rhs.swap(col, pivot);
        let pivot_row = m[col];
        for r in col + 1..N {
            let f = m[r][col] / pivot_row[col];
            for (v, p) in m[r].iter_mut().zip(&pivot_row).skip(col) {
                *v -= f * p;
            }
            rhs[r] -= f * rhs[col];
        }
    }
    let mut x = [0.0; N];
    for r in (0..N).rev() {
        let tail: f64 = m[r].iter().zip(&x).skip(r + 1).map(|(a, b)| a * b).sum();
        x[r] = (rhs[r] - tail) / m[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Root of `c0 + c1 t + c2 t^2 + c3 t^3 = level` in `[0, 1]`, where the cubic takes
/// the values on either side of `level` at the ends (safeguarded Newton-bisection).
fn cubic_root(c: &[f64; 4], level: f64) -> f64 {
    let f = |t: f64| c[0] - level + t * (c[1] + t * (c[2] + t * c[3]));
    let df = |t: f64| c[1] + t * (2.0 * c[2] + t * 3.0 * c[3]);
    let (mut lo, mut hi) = (0.0, 1.0);
    let (flo, fhi) = (f(lo), f(hi));
    if flo == 0.0 {
        return lo;
    }
    if fhi == 0.0 {
        return hi;
    }
    if flo.signum() == fhi.signum() {
        // Not bracketed (cannot happen for interpolants through the bracketing
        // pixels); fall back to linear interpolation between the ends.
        let span = fhi - flo;
        return if span != 0.0 {
            (-flo / span).clamp(0.0, 1.0)
        } else {
            0.5
        };
    }
    let increasing = fhi > flo;
    // Start from the linear interpolation between the ends.
    let mut t = (-flo / (fhi - flo)).clamp(0.0, 1.0);
    for _ in 0..100 {
        let v = f(t);
        if v == 0.0 {
            return t;
        }
        if (v > 0.0) == increasing {
            hi = t;
        } else {
            lo = t;
        }
        let d = df(t);
        let newton = t - v / d;
        t = if d != 0.0 && newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if hi - lo < 1e-14 || (v / d).abs() < 1e-14 {
            return t;
        }
    }
    t
}

/// Index and value of the largest 3-pixel running mean of `y` (ends use the
/// pixels available).
fn smoothed_peak(y: &[f64]) -> (usize, f64) {
    let n = y.len();
    let mut best = (0, f64::NEG_INFINITY);
    for i in 0..n {
        let lo = i.saturating_sub(1);
        let hi = (i + 1).min(n - 1);
        let slice = &y[lo..=hi];
        let m = slice.iter().sum::<f64>() / slice.len() as f64;
        if m > best.1 {
            best = (i, m);
        }
    }
    best
}

/// Median (mean of the middle two for an even count); NaN for no values.
fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::BitDepth;
    use crate::pixel::edge_fraction;
    use approx::assert_abs_diff_eq;

    fn settings(method: ExtractionMethod) -> ExtractionSettings {
        ExtractionSettings {
            method,
            ..Default::default()
        }
    }

    /// A synthetic 2-row frame (both rows equal) with ideal pixel-integrated
    /// edges at `a`, `b`.
    fn row_frame(a: f64, b: f64, sigma: f64, width: usize) -> Frame {
        let row: Vec<u16> = (0..width)
            .map(|i| {
                let x = i as f64 + 0.5;
                let t = edge_fraction(a - x, sigma) - edge_fraction(b - x, sigma);
                (10.0 + 200.0 * t).round() as u16
            })
            .collect();
        Frame::new(width, 2, BitDepth::Eight, [row.clone(), row].concat()).expect("frame")
    }

    #[test]
    fn natural_spline_should_reproduce_a_straight_line_and_interpolate_the_nodes() {
        let y: Vec<f64> = (0..10).map(|i| 3.0 + 2.0 * i as f64).collect();
        let mut s = SplineScratch::new(10);
        s.natural_spline(&y);
        assert!(s.second.iter().all(|m| m.abs() < 1e-12));
        let y: Vec<f64> = (0..10).map(|i| ((i as f64) * 0.7).sin()).collect();
        s.natural_spline(&y);
        let loc = RowLocator::new(&ExtractionSettings::default(), 0.0, 10);
        for k in 0..9 {
            let c = loc.interval_cubic(&y, &s.second, k);
            assert_abs_diff_eq!(c[0], y[k], epsilon = 1e-14);
            assert_abs_diff_eq!(c.iter().sum::<f64>(), y[k + 1], epsilon = 1e-12);
        }
    }

    #[test]
    fn cubic_root_should_find_the_bracketed_crossing() {
        // (t - 0.3) * (1 + t^2) = t^3 - 0.3 t^2 + t - 0.3
        let c = [-0.3, 1.0, -0.3, 1.0];
        assert_abs_diff_eq!(cubic_root(&c, 0.0), 0.3, epsilon = 1e-13);
        // Decreasing: 1 - 2t, level 0.5 -> t = 0.25
        assert_abs_diff_eq!(
            cubic_root(&[1.0, -2.0, 0.0, 0.0], 0.5),
            0.25,
            epsilon = 1e-13
        );
    }

    #[test]
    fn edge_fit_should_recover_an_ideal_edge_exactly() {
        // 16-bit-like precision: use the model directly, no rounding.
        let sigma = 0.6;
        let (a, b) = (20.37, 41.81);
        let y: Vec<f64> = (0..64)
            .map(|i| {
                let x = i as f64 + 0.5;
                10.0 + 200.0 * (edge_fraction(a - x, sigma) - edge_fraction(b - x, sigma))
            })
            .collect();
        let loc = RowLocator::new(&settings(ExtractionMethod::EdgeFit), 110.0, 64);
        let mut s = SplineScratch::new(64);
        let (e, fell_back) = loc.locate(&y, &mut s, &mut None).expect("edges");
        assert!(!fell_back);
        assert_abs_diff_eq!(e.rising, a, epsilon = 1e-6);
        assert_abs_diff_eq!(e.falling, b, epsilon = 1e-6);
        // The half-intensity crossing is close but biased.
        let loc = RowLocator::new(&settings(ExtractionMethod::HalfIntensity), 110.0, 64);
        let (h, _) = loc.locate(&y, &mut s, &mut None).expect("edges");
        assert_abs_diff_eq!(h.rising, a, epsilon = 0.05);
        assert_abs_diff_eq!(h.falling, b, epsilon = 0.05);
    }

    #[test]
    fn a_row_the_edge_fit_cannot_fit_keeps_its_half_intensity_crossings() {
        let sigma = 0.6;
        let (a, b) = (30.3, 33.6);
        let y: Vec<f64> = (0..64)
            .map(|i| {
                let x = i as f64 + 0.5;
                10.0 + 200.0 * (edge_fraction(a - x, sigma) - edge_fraction(b - x, sigma))
            })
            .collect();
        // A window of 1 px beyond each edge holds too few pixels for the 6-parameter fit.
        let narrow = ExtractionSettings {
            fit_half_width_px: 1.0,
            ..settings(ExtractionMethod::EdgeFit)
        };
        let mut s = SplineScratch::new(64);
        let (e, fell_back) = RowLocator::new(&narrow, 110.0, 64)
            .locate(&y, &mut s, &mut None)
            .expect("edges");
        let (h, _) = RowLocator::new(&settings(ExtractionMethod::HalfIntensity), 110.0, 64)
            .locate(&y, &mut s, &mut None)
            .expect("edges");
        assert!(fell_back);
        assert_eq!(e, h);
        // With the default window the same row is fitted.
        let (_, fell_back) = RowLocator::new(&settings(ExtractionMethod::EdgeFit), 110.0, 64)
            .locate(&y, &mut s, &mut None)
            .expect("edges");
        assert!(!fell_back);
    }

    #[test]
    fn a_row_without_a_falling_edge_should_report_frame_and_row() {
        // Bright from column 30 to the right end: no falling edge.
        let frame = row_frame(30.2, 200.0, 0.6, 64);
        let s = ExtractionSettings {
            rows: RowSelection::Range { start: 1, end: 2 },
            ..Default::default()
        };
        let frames = vec![row_frame(30.2, 50.0, 0.6, 64), frame];
        match track_edges(&frames, &s) {
            Err(EdgeError::EdgeNotFound {
                frame: 1,
                row: 1,
                edge: EdgeKind::Falling,
            }) => {}
            other => panic!("expected EdgeNotFound, got {other:?}"),
        }
    }

    #[test]
    fn bad_settings_and_sequences_should_be_refused() {
        assert!(matches!(
            track_edges(&[], &ExtractionSettings::default()),
            Err(EdgeError::EmptySequence)
        ));
        let s = ExtractionSettings {
            pixel_size_m: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(EdgeError::InvalidSetting {
                field: "pixel_size_m",
                ..
            })
        ));
        let f = row_frame(20.0, 40.0, 0.6, 64);
        let s = ExtractionSettings {
            rows: RowSelection::Range { start: 1, end: 5 },
            ..Default::default()
        };
        assert!(matches!(
            track_edges(std::slice::from_ref(&f), &s),
            Err(EdgeError::RowsOutOfRange { .. })
        ));
        let g = row_frame(20.0, 40.0, 0.6, 32);
        assert!(matches!(
            track_edges(&[f.clone(), g], &ExtractionSettings::default()),
            Err(EdgeError::FrameMismatch { frame: 1, .. })
        ));
        let s = ExtractionSettings {
            reference_frames: 3,
            ..Default::default()
        };
        assert!(matches!(
            track_edges(&[f], &s),
            Err(EdgeError::TooFewFrames { .. })
        ));
    }
}

/// End-to-end accuracy of the extraction on frames from the virtual camera. The
/// numbers are printed (`cargo test --release -- --nocapture accuracy`).
#[cfg(test)]
mod accuracy {
    use super::*;
    use crate::camera::{Camera, CameraSettings, InterfaceGeometry};
    use crate::frame::BitDepth;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const PX: f64 = 47.15e-6;

    fn with_method(method: ExtractionMethod) -> ExtractionSettings {
        ExtractionSettings {
            method,
            ..Default::default()
        }
    }

    fn smoothstep(x: f64) -> f64 {
        let x = x.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    }

    /// A smooth push of bead n by `amplitude` followed, a little later and 20 %
    /// smaller, by bead n+1 (so the contact is compressed in between), sampled 10
    /// times per frame over `frames` frames at 111,111 frames/s.
    fn push(amplitude: f64, frames: usize) -> DisplacementTraces {
        let duration = (frames - 1) as f64 / 111_111.0;
        let n = frames * 10;
        let t: Vec<f64> = (0..n)
            .map(|k| k as f64 * duration / (n - 1) as f64)
            .collect();
        let ul = t
            .iter()
            .map(|&t| amplitude * smoothstep((t / duration - 0.2) / 0.3))
            .collect();
        let ur = t
            .iter()
            .map(|&t| 0.8 * amplitude * smoothstep((t / duration - 0.25) / 0.3))
            .collect();
        DisplacementTraces::new(t, ul, ur).expect("valid traces")
    }

    /// RMS error in pixels of (u_left, u_right) against the truth at the true
    /// exposure times, relative to frame 0 (eq. 1).
    fn rms_px(
        truth: &DisplacementTraces,
        times: &[f64],
        measured: &DisplacementTraces,
    ) -> (f64, f64) {
        let (l0, r0) = truth.sample(times[0]);
        let (mut sl, mut sr) = (0.0, 0.0);
        for (k, &t) in times.iter().enumerate() {
            let (l, r) = truth.sample(t);
            sl += ((measured.u_left[k] - (l - l0)) / PX).powi(2);
            sr += ((measured.u_right[k] - (r - r0)) / PX).powi(2);
        }
        let n = times.len() as f64;
        ((sl / n).sqrt(), (sr / n).sqrt())
    }

    #[test]
    fn half_intensity_rms_should_stay_below_0_02_px_for_45_um_and_300_um_pushes() {
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        for (amplitude, seed) in [(45e-6, 1u64), (300e-6, 2)] {
            let truth = push(amplitude, 600);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let rec = camera.render_sequence(&truth, &mut rng).expect("render");
            let hi =
                extract_displacements(&rec.frames, &with_method(ExtractionMethod::HalfIntensity))
                    .expect("half intensity");
            let fit = extract_displacements(&rec.frames, &with_method(ExtractionMethod::EdgeFit))
                .expect("fit");
            let (hl, hr) = rms_px(&truth, &rec.exposure_times_s, &hi);
            let (fl, fr) = rms_px(&truth, &rec.exposure_times_s, &fit);
            eprintln!(
                "push {:.0} um: RMS half-intensity {hl:.5} / {hr:.5} px, edge fit {fl:.5} / {fr:.5} px (bead n / n+1)",
                amplitude * 1e6
            );
            for v in [hl, hr, fl, fr] {
                assert!(v <= 0.02, "RMS {v} px above 0.02 px");
            }
        }
    }

    /// At 2 grey levels of read noise both estimators sit close to the Cramer-Rao
    /// bound of the row-averaged edge position, so neither can beat the other by
    /// much: the fit's gain is in bias, not in noise.
    #[test]
    fn both_methods_should_be_near_the_cramer_rao_bound_and_the_fit_no_noisier() {
        let settings = CameraSettings::default();
        let camera = Camera::new(settings.clone(), InterfaceGeometry::default()).expect("camera");
        // Fisher information of u_left (in pixels) from rows 0..32, nuisance known.
        let h = 1e-3;
        let m0 = camera.expected_image(0.0, 0.0);
        let mp = camera.expected_image(h * PX, 0.0);
        let mm = camera.expected_image(-h * PX, 0.0);
        let info: f64 = (0..64 * 32)
            .map(|i| {
                let d = (mp[i] - mm[i]) / (2.0 * h);
                let var =
                    settings.read_noise.powi(2) + m0[i] / settings.electrons_per_grey + 1.0 / 12.0;
                d * d / var
            })
            .sum();
        let bound = 1.0 / info.sqrt();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let frames: Vec<Frame> = (0..1000)
            .map(|_| camera.render_frame(0.0, 0.0, &mut rng).expect("frame"))
            .collect();
        let sd = |method| {
            let tracks = track_edges(&frames, &with_method(method)).expect("tracks");
            let avg: Vec<f64> = tracks
                .edges
                .iter()
                .map(|e| e.iter().map(|r| r.rising).sum::<f64>() / e.len() as f64)
                .collect();
            let n = avg.len() as f64;
            let mean = avg.iter().sum::<f64>() / n;
            (avg.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        };
        let (hi, fit) = (
            sd(ExtractionMethod::HalfIntensity),
            sd(ExtractionMethod::EdgeFit),
        );
        eprintln!("row-averaged edge sd: bound {bound:.5} px, half-intensity {hi:.5} px, edge fit {fit:.5} px");
        assert!(
            hi >= 0.95 * bound && hi <= 1.3 * bound,
            "half intensity {hi} vs bound {bound}"
        );
        assert!(
            fit >= 0.95 * bound && fit <= 1.3 * bound,
            "fit {fit} vs bound {bound}"
        );
        assert!(
            fit <= 1.02 * hi,
            "fit {fit} noisier than half intensity {hi}"
        );
    }

    /// Moves both beads by 0..1 px in 40 steps without noise and returns, per
    /// method, the largest |bias| over the steps of (any single row, the average
    /// over rows 0..32), in pixels.
    fn sweep(depth: BitDepth, method: ExtractionMethod) -> (f64, f64) {
        let settings = CameraSettings {
            bit_depth: depth,
            ..CameraSettings::noiseless()
        };
        let camera = Camera::new(settings, InterfaceGeometry::default()).expect("camera");
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let frames: Vec<Frame> = (0..=40)
            .map(|k| {
                let s = k as f64 / 40.0 * PX;
                camera.render_frame(s, s, &mut rng).expect("frame")
            })
            .collect();
        let tracks = track_edges(&frames, &with_method(method)).expect("tracks");
        let (left, right) = tracks.row_displacements_px(1);
        let (mut worst_row, mut worst_avg) = (0.0f64, 0.0f64);
        for k in 0..=40 {
            let s = k as f64 / 40.0;
            for (l, r) in left[k].iter().zip(&right[k]) {
                worst_row = worst_row.max((l - s).abs()).max((r - s).abs());
            }
            let n = left[k].len() as f64;
            let al = left[k].iter().sum::<f64>() / n;
            let ar = right[k].iter().sum::<f64>() / n;
            worst_avg = worst_avg.max((al - s).abs()).max((ar - s).abs());
        }
        (worst_row, worst_avg)
    }

    #[test]
    fn the_sub_pixel_sweep_should_show_the_half_intensity_bias_and_the_fit_should_remove_it() {
        for depth in [BitDepth::Eight, BitDepth::Sixteen] {
            let (hi_row, hi_avg) = sweep(depth, ExtractionMethod::HalfIntensity);
            let (fit_row, fit_avg) = sweep(depth, ExtractionMethod::EdgeFit);
            eprintln!(
                "{}-bit sweep max |bias|: half-intensity row {hi_row:.5} px, averaged {hi_avg:.5} px; \
                 edge fit row {fit_row:.5} px, averaged {fit_avg:.5} px",
                depth.bits()
            );
            // The pixel-phase bias of the half-intensity crossing is visible per row.
            assert!(hi_row > 0.02, "half-intensity bias {hi_row}");
            // Averaging rows of different pixel phase (the edges are curved) hides it.
            assert!(hi_avg < 0.005 && fit_avg < 0.005);
            match depth {
                // 8-bit quantization limits the fit: still 3x smaller per row.
                BitDepth::Eight => assert!(fit_row < hi_row / 3.0, "fit {fit_row} vs {hi_row}"),
                BitDepth::Sixteen => {
                    assert!(fit_row < 1e-3, "fit {fit_row}");
                    assert!(fit_avg < hi_avg / 10.0, "fit {fit_avg} vs {hi_avg}");
                }
            }
        }
    }

    #[test]
    fn a_closed_gap_near_the_contact_should_be_reported_with_frame_and_row() {
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // Frame 1 is compressed by 1 px: the gap closes about 14 px above the axis.
        let frames = vec![
            camera.render_frame(0.0, 5.0 * PX, &mut rng).expect("frame"),
            camera.render_frame(PX, 0.0, &mut rng).expect("frame"),
        ];
        let settings = ExtractionSettings {
            rows: RowSelection::Range { start: 0, end: 64 },
            method: ExtractionMethod::HalfIntensity,
            ..Default::default()
        };
        match extract_displacements(&frames, &settings) {
            Err(EdgeError::EdgeNotFound { frame, row, .. }) => {
                assert_eq!(frame, 1);
                assert!((45..64).contains(&row), "row {row}");
            }
            other => panic!("expected EdgeNotFound, got {other:?}"),
        }
        // The edge fit stops a row earlier, where the gap is too narrow to fit.
        let fit = ExtractionSettings {
            method: ExtractionMethod::EdgeFit,
            ..settings
        };
        match extract_displacements(&frames, &fit) {
            Err(EdgeError::FitFailed { frame, row, .. }) => {
                assert_eq!(frame, 1);
                assert!((40..64).contains(&row), "row {row}");
            }
            Err(EdgeError::EdgeNotFound { frame, row, .. }) => {
                assert_eq!(frame, 1);
                assert!((45..64).contains(&row), "row {row}");
            }
            other => panic!("expected a failure at frame 1, got {other:?}"),
        }
    }
}
