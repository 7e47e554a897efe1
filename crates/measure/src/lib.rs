//! # beadfit-measure: frames to traces to observations
//!
//! The measurement layer, in the order data flow through it:
//! - [`frames`]: reads a folder of PNG/TIFF frames (8/16-bit grey);
//! - [`cine`]: reads Phantom .cine recordings (8/16-bit and packed 10/12-bit grey);
//! - [`recording`]: frame times from a recording's own frame numbers, trigger and stamps,
//!   with dropped frames as gaps;
//! - [`edge`]: the bead edges in each frame, hence the two beads' displacement traces
//!   (paper eqs. 1-2);
//! - [`camera`]: the virtual Phantom v7.1 that renders such frames from a simulated motion;
//! - [`smooth`]: Savitzky-Golay smoothing and derivatives of traces;
//! - [`reduce`]: traces to observations with sigmas, through the shared observation
//!   operator ([`beadfit_core::observe`]);
//! - [`synth`]: a virtual experiment (simulate, film, extract, reduce).
//!
//! It builds on `beadfit-core` (data files, the observation operator) and `beadfit-model`
//! (the setup and the forward model); nothing here imports inference or reports.
//!
//! Measurement: from high-speed-camera frames of one bead-bead contact to bead
//! displacement traces (seed paper, "Digital Image Processing", eqs. 1-2), and the
//! virtual camera that produces such frames from simulated traces.
//!
//! The module is built so that simulated and measured data go through the same
//! extraction code (docs/model.md, "Observables"): [`camera`] renders the frames a
//! Phantom v7.1 would have recorded of a simulated motion, [`edge`] turns frames
//! (rendered or read from disk by [`frames`]) back into displacement traces.
//! [`cine`] reads Phantom `.cine` files; [`recording`] times a recording's frames
//! from its own numbering (file-name numbers, or the cine file's stamps) and keeps
//! its missing frames as gaps.
//!
//! # Frame geometry (shared by all submodules)
//! - A frame is `width x height` pixels, row-major, row 0 at the top, column 0 at
//!   the left. Image `+x` (to the right) is the chain direction toward the wall,
//!   so displacements are positive to the right.
//! - Positions inside a frame are measured in pixels from the frame's left edge:
//!   pixel column `i` covers `[i, i + 1)` and its centre is at `i + 0.5`.
//! - Bead n (left) shows its right edge, bead n+1 (right) its left edge; between
//!   them is the bright gap. The gap's left boundary is the *rising* edge
//!   (`x_r`, bead n), its right boundary the *falling* edge (`x_f`, bead n+1).
//! - Intensities in camera settings are grey levels of the 8-bit scale (0..255)
//!   whatever the bit depth: a 16-bit frame stores the same signal times 257.
//!
//! # Pixel response (used by the renderer and by the edge-model fit)
//! The recorded value of a pixel is the scene blurred by a Gaussian point-spread
//! function (standard deviation `sigma`) and integrated over the pixel's square
//! area. For a straight edge this reduces to [`edge_fraction`], the share of a
//! pixel's blurred aperture beyond the edge, in closed form with `erf`.

#![warn(missing_docs)]

pub mod camera;
pub mod cine;
pub mod edge;
pub mod fit_point;
pub mod frames;
pub mod recording;
pub mod reduce;
pub mod smooth;
pub mod synth;

pub use camera::{
    render_frame, render_sequence, Camera, CameraError, CameraSettings, InterfaceGeometry,
    Recording,
};
pub use edge::{
    extract_displacements, extract_displacements_counted, track_edges, EdgeError, EdgeFitCount,
    EdgeKind, EdgeTracks, ExtractionMethod, ExtractionSettings, FitFailure, IntensityLevels,
    Interpolant, RowEdges, RowSelection,
};
pub use frames::{
    read_frames, read_frames_with_paths, write_frames, FrameFileFormat, FrameIoError,
};

use serde::{Deserialize, Serialize};
use statrs::function::erf::erfc;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of [`extract_displacements_from_folder`]: reading the frames, or
/// extracting edges from them (then naming the frame file concerned).
#[derive(Debug, Error)]
pub enum MeasureError {
    /// The frames could not be read.
    #[error(transparent)]
    Frames(#[from] FrameIoError),
    /// Edge extraction failed; `path` is the frame file concerned (or the folder
    /// when the error concerns no single frame).
    #[error("{}: {source}", path.display())]
    Edge {
        /// The frame file, or the folder.
        path: PathBuf,
        /// The extraction error.
        #[source]
        source: EdgeError,
    },
}

/// Reads a folder of frames ([`frames::read_frames`]) and extracts the two beads'
/// displacement traces from them ([`edge::extract_displacements`], eqs. 1-2).
pub fn extract_displacements_from_folder(
    dir: &Path,
    settings: &ExtractionSettings,
) -> Result<DisplacementTraces, MeasureError> {
    let (paths, frames) = read_frames_with_paths(dir)?;
    extract_displacements(&frames, settings).map_err(|source| {
        let path = source
            .frame()
            .and_then(|k| paths.get(k))
            .cloned()
            .unwrap_or_else(|| dir.to_path_buf());
        MeasureError::Edge { path, source }
    })
}

/// Bit depth of a frame's samples.
///
/// The paper's camera records 8-bit frames (`I = 2^8 - 1 = 255` at full light);
/// 16-bit is offered for cameras and file formats that keep more levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub enum BitDepth {
    /// 8 bits per sample, values `0..=255`.
    Eight,
    /// 16 bits per sample, values `0..=65535`.
    Sixteen,
}

impl BitDepth {
    /// Largest sample value: 255 or 65535.
    pub fn max_value(self) -> u16 {
        match self {
            BitDepth::Eight => u8::MAX as u16,
            BitDepth::Sixteen => u16::MAX,
        }
    }

    /// Number of bits, 8 or 16.
    pub fn bits(self) -> u8 {
        match self {
            BitDepth::Eight => 8,
            BitDepth::Sixteen => 16,
        }
    }

    /// Factor from grey levels of the 8-bit scale to this depth's sample values
    /// (1 for 8-bit, 257 for 16-bit, so that 255 maps to 65535).
    pub fn scale_from_8bit(self) -> f64 {
        f64::from(self.max_value()) / 255.0
    }
}

impl TryFrom<u8> for BitDepth {
    type Error = String;
    fn try_from(bits: u8) -> Result<Self, Self::Error> {
        match bits {
            8 => Ok(BitDepth::Eight),
            16 => Ok(BitDepth::Sixteen),
            other => Err(format!("bit depth must be 8 or 16, got {other}")),
        }
    }
}

impl From<BitDepth> for u8 {
    fn from(depth: BitDepth) -> u8 {
        depth.bits()
    }
}

/// Why a [`Frame`] could not be built.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// Width or height is zero.
    #[error("frame size must be at least 1 x 1 pixels, got {width} x {height}")]
    EmptyFrame {
        /// Requested width in pixels.
        width: usize,
        /// Requested height in pixels.
        height: usize,
    },
    /// The sample buffer does not hold `width * height` samples.
    #[error("frame of {width} x {height} pixels needs {expected} samples, got {found}")]
    WrongLength {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Length of the buffer given.
        found: usize,
    },
    /// A sample exceeds the bit depth's maximum (only possible for 8-bit frames).
    #[error("sample {value} at index {index} exceeds the {bits}-bit maximum")]
    SampleOutOfRange {
        /// Index of the sample in row-major order.
        index: usize,
        /// The offending value.
        value: u16,
        /// Bit depth of the frame.
        bits: u8,
    },
}

/// One grayscale camera frame: `width x height` samples in row-major order, row 0
/// at the top (see the module docs for the coordinate convention).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    width: usize,
    height: usize,
    bit_depth: BitDepth,
    data: Vec<u16>,
}

impl Frame {
    /// Builds a frame, checking the buffer length and that every sample fits the
    /// bit depth.
    pub fn new(
        width: usize,
        height: usize,
        bit_depth: BitDepth,
        data: Vec<u16>,
    ) -> Result<Self, FrameError> {
        if width == 0 || height == 0 {
            return Err(FrameError::EmptyFrame { width, height });
        }
        let expected = width.saturating_mul(height);
        if data.len() != expected {
            return Err(FrameError::WrongLength {
                width,
                height,
                expected,
                found: data.len(),
            });
        }
        let max = bit_depth.max_value();
        if let Some((index, &value)) = data.iter().enumerate().find(|(_, &v)| v > max) {
            return Err(FrameError::SampleOutOfRange {
                index,
                value,
                bits: bit_depth.bits(),
            });
        }
        Ok(Self {
            width,
            height,
            bit_depth,
            data,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Bit depth of the samples.
    pub fn bit_depth(&self) -> BitDepth {
        self.bit_depth
    }

    /// All samples, row-major, row 0 at the top.
    pub fn data(&self) -> &[u16] {
        &self.data
    }

    /// The samples of pixel row `row` (0 = top); `None` past the last row.
    pub fn row(&self, row: usize) -> Option<&[u16]> {
        if row >= self.height {
            return None;
        }
        let start = row * self.width;
        self.data.get(start..start + self.width)
    }

    /// The sample at column `x`, row `y`; `None` outside the frame.
    pub fn get(&self, x: usize, y: usize) -> Option<u16> {
        if x >= self.width {
            return None;
        }
        self.row(y).map(|r| r[x])
    }
}

/// Why a [`DisplacementTraces`] could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TraceError {
    /// The three arrays have different lengths.
    #[error("trace arrays differ in length: time {time}, u_left {u_left}, u_right {u_right}")]
    LengthMismatch {
        /// Length of `time_s`.
        time: usize,
        /// Length of `u_left`.
        u_left: usize,
        /// Length of `u_right`.
        u_right: usize,
    },
    /// No samples at all.
    #[error("a trace needs at least one sample")]
    Empty,
    /// A value is NaN or infinite.
    #[error("{field}[{index}] = {value} is not finite")]
    NotFinite {
        /// Which array.
        field: &'static str,
        /// Index of the sample.
        index: usize,
        /// The value.
        value: f64,
    },
    /// Times do not strictly increase.
    #[error("time_s must increase strictly: time_s[{index}] = {value} follows {previous}")]
    NotIncreasing {
        /// Index of the offending sample.
        index: usize,
        /// Its time in seconds.
        value: f64,
        /// The previous time in seconds.
        previous: f64,
    },
}

/// Displacements of the two beads seen at one interface, sampled in time.
///
/// `u_left` is bead n (its right edge is the rising edge `x_r`), `u_right` is bead
/// n+1 (its left edge is the falling edge `x_f`); both in metres, positive toward
/// the wall (+x), as in eq. 1-2 of the paper. The same type is the input of the
/// virtual camera and the output of the edge extraction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisplacementTraces {
    /// Sample times in seconds, strictly increasing.
    pub time_s: Vec<f64>,
    /// Displacement of bead n (left), metres.
    pub u_left: Vec<f64>,
    /// Displacement of bead n+1 (right), metres.
    pub u_right: Vec<f64>,
}

impl DisplacementTraces {
    /// Builds a trace set, checking equal lengths, finiteness and strictly
    /// increasing times.
    pub fn new(time_s: Vec<f64>, u_left: Vec<f64>, u_right: Vec<f64>) -> Result<Self, TraceError> {
        let traces = Self {
            time_s,
            u_left,
            u_right,
        };
        traces.validate()?;
        Ok(traces)
    }

    /// Checks the invariants that [`DisplacementTraces::new`] enforces (the fields
    /// are public, so a hand-built or deserialized value may break them).
    pub fn validate(&self) -> Result<(), TraceError> {
        let (n, nl, nr) = (self.time_s.len(), self.u_left.len(), self.u_right.len());
        if n != nl || n != nr {
            return Err(TraceError::LengthMismatch {
                time: n,
                u_left: nl,
                u_right: nr,
            });
        }
        if n == 0 {
            return Err(TraceError::Empty);
        }
        for (field, values) in [
            ("time_s", &self.time_s),
            ("u_left", &self.u_left),
            ("u_right", &self.u_right),
        ] {
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(TraceError::NotFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        for (index, w) in self.time_s.windows(2).enumerate() {
            if w[1] <= w[0] {
                return Err(TraceError::NotIncreasing {
                    index: index + 1,
                    value: w[1],
                    previous: w[0],
                });
            }
        }
        Ok(())
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Both displacements at time `t` (seconds) by linear interpolation, held at
    /// the first / last sample outside the sampled span (the beads are at rest
    /// before the recording starts and the trace is taken to end at rest).
    ///
    /// Requires a valid trace set (see [`DisplacementTraces::validate`]).
    pub fn sample(&self, t: f64) -> (f64, f64) {
        let n = self.time_s.len();
        if n == 0 {
            return (0.0, 0.0);
        }
        if t <= self.time_s[0] {
            return (self.u_left[0], self.u_right[0]);
        }
        if t >= self.time_s[n - 1] {
            return (self.u_left[n - 1], self.u_right[n - 1]);
        }
        // First index with time > t; 1 <= hi <= n - 1 here.
        let hi = self.time_s.partition_point(|&x| x <= t);
        let lo = hi - 1;
        let (t0, t1) = (self.time_s[lo], self.time_s[hi]);
        let f = (t - t0) / (t1 - t0);
        (
            self.u_left[lo] + f * (self.u_left[hi] - self.u_left[lo]),
            self.u_right[lo] + f * (self.u_right[hi] - self.u_right[lo]),
        )
    }
}

/// Standard normal cumulative distribution function `Phi(z)`.
pub fn norm_cdf(z: f64) -> f64 {
    0.5 * erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// Standard normal density `phi(z)`.
pub fn norm_pdf(z: f64) -> f64 {
    const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;
    INV_SQRT_2PI * (-0.5 * z * z).exp()
}

/// `G(z) = z Phi(z) + phi(z)`, the antiderivative of `Phi`; accurate for `z <= 0`.
fn phi_integral(z: f64) -> f64 {
    if z < -40.0 {
        0.0
    } else {
        z * norm_cdf(z) + norm_pdf(z)
    }
}

/// Share of a pixel's blurred aperture that lies beyond a straight edge.
///
/// The pixel is one unit wide and centred at 0; `s` is the edge position relative
/// to the pixel centre and `sigma` the Gaussian blur, both in pixels. The value is
/// `E(s) = integral over x > s of (box * Gaussian)(x) dx`, i.e. the fraction of the
/// pixel's light that comes from `x > s`:
///
/// `E(s) = sigma * [G((1/2 - s)/sigma) - G(-(s + 1/2)/sigma)]` for `s >= 0`,
/// `E(-s) = 1 - E(s)`, with `G(z) = z Phi(z) + phi(z)`. `E(0) = 1/2`,
/// `E(-inf) = 1`, `E(+inf) = 0`; for `sigma = 0`, `E(s) = clamp(1/2 - s, 0, 1)`.
///
/// A pixel lying dark left of the edge and bright right of it records
/// `dark + (bright - dark) E(s)`: this is the edge model fitted by
/// [`edge::ExtractionMethod::EdgeFit`] and the row integral of [`camera`].
pub fn edge_fraction(s: f64, sigma: f64) -> f64 {
    if sigma <= 0.0 {
        return (0.5 - s).clamp(0.0, 1.0);
    }
    let a = s.abs();
    if a >= 0.5 + SATURATION_SIGMAS * sigma {
        return if s > 0.0 { 0.0 } else { 1.0 };
    }
    let e = sigma * (phi_integral((0.5 - a) / sigma) - phi_integral(-(a + 0.5) / sigma));
    let e = e.clamp(0.0, 1.0);
    if s >= 0.0 {
        e
    } else {
        1.0 - e
    }
}

/// Beyond `|s| >= 1/2 + 7 sigma` the edge response is 0 or 1 to within 1e-12 (sigma <= 5 px).
const SATURATION_SIGMAS: f64 = 7.0;

/// [`edge_fraction`] and its derivatives together, `(E, dE/ds, dE/dsigma)`, for
/// `sigma > 0`, sharing the four special-function values; exact 0/1 and zero
/// derivatives beyond `|s| >= 1/2 + 7 sigma`.
pub fn edge_fraction_with_derivatives(s: f64, sigma: f64) -> (f64, f64, f64) {
    let a = s.abs();
    if a >= 0.5 + SATURATION_SIGMAS * sigma {
        return (if s > 0.0 { 0.0 } else { 1.0 }, 0.0, 0.0);
    }
    // u1 = (1/2 - |s|)/sigma, u2 = -(|s| + 1/2)/sigma; for s >= 0:
    // E = sigma (G(u1) - G(u2)), dE/ds = -(Phi(u1) - Phi(u2)),
    // dE/dsigma = phi(u1) - phi(u2); E and dE/dsigma are odd about 1/2, dE/ds even.
    let u1 = (0.5 - a) / sigma;
    let u2 = -(a + 0.5) / sigma;
    let (c1, c2) = (norm_cdf(u1), norm_cdf(u2));
    let (d1, d2) = (norm_pdf(u1), norm_pdf(u2));
    let e = (sigma * ((u1 * c1 + d1) - (u2 * c2 + d2))).clamp(0.0, 1.0);
    let de_ds = -(c1 - c2);
    let de_dsigma = d1 - d2;
    if s >= 0.0 {
        (e, de_ds, de_dsigma)
    } else {
        (1.0 - e, de_ds, -de_dsigma)
    }
}

/// Derivatives of [`edge_fraction`]: `(dE/ds, dE/dsigma)`, for `sigma > 0`.
///
/// `dE/ds = -[Phi((s + 1/2)/sigma) - Phi((s - 1/2)/sigma)]` (minus the blurred
/// aperture at `s`), `dE/dsigma = -[phi((s + 1/2)/sigma) - phi((s - 1/2)/sigma)]`.
pub fn edge_fraction_derivatives(s: f64, sigma: f64) -> (f64, f64) {
    let z1 = (s + 0.5) / sigma;
    let z2 = (s - 0.5) / sigma;
    // Phi(z1) - Phi(z2) computed on the side where it does not cancel.
    let aperture = if s >= 0.0 {
        norm_cdf(-z2) - norm_cdf(-z1)
    } else {
        norm_cdf(z1) - norm_cdf(z2)
    };
    (-aperture, -(norm_pdf(z1) - norm_pdf(z2)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn edge_fraction_should_be_one_half_at_the_pixel_centre_and_saturate_far_away() {
        for sigma in [0.0, 0.1, 0.6, 2.0] {
            assert_abs_diff_eq!(edge_fraction(0.0, sigma), 0.5, epsilon = 1e-14);
            assert_abs_diff_eq!(edge_fraction(-20.0, sigma), 1.0, epsilon = 1e-14);
            assert_abs_diff_eq!(edge_fraction(20.0, sigma), 0.0, epsilon = 1e-14);
        }
    }

    #[test]
    fn edge_fraction_should_match_a_brute_force_pixel_integral() {
        // Integrate the blurred step over the pixel by the midpoint rule.
        let sigma = 0.6;
        for &s in &[-1.3, -0.7, -0.2, 0.0, 0.15, 0.5, 0.9, 1.7] {
            let n = 20_000;
            let mut acc = 0.0;
            for k in 0..n {
                let x = -0.5 + (k as f64 + 0.5) / n as f64;
                // light from x' > s blurred to x: Phi((x - s)/sigma)
                acc += norm_cdf((x - s) / sigma);
            }
            assert_abs_diff_eq!(edge_fraction(s, sigma), acc / n as f64, epsilon = 1e-8);
        }
    }

    #[test]
    fn edge_fraction_derivatives_should_match_finite_differences() {
        for &sigma in &[0.2, 0.6, 1.5] {
            for &s in &[-1.1, -0.3, 0.0, 0.4, 1.2] {
                let h = 1e-6;
                let (ds, dsig) = edge_fraction_derivatives(s, sigma);
                let fd_s = (edge_fraction(s + h, sigma) - edge_fraction(s - h, sigma)) / (2.0 * h);
                let fd_sig =
                    (edge_fraction(s, sigma + h) - edge_fraction(s, sigma - h)) / (2.0 * h);
                assert_abs_diff_eq!(ds, fd_s, epsilon = 1e-7);
                assert_abs_diff_eq!(dsig, fd_sig, epsilon = 1e-7);
            }
        }
    }

    #[test]
    fn combined_evaluation_should_agree_with_the_separate_functions() {
        for &sigma in &[0.05, 0.6, 1.5] {
            for k in 0..401 {
                let s = -6.0 + 12.0 * k as f64 / 400.0;
                let (e, ds, dsig) = edge_fraction_with_derivatives(s, sigma);
                let (ds2, dsig2) = edge_fraction_derivatives(s, sigma);
                assert_abs_diff_eq!(e, edge_fraction(s, sigma), epsilon = 1e-15);
                assert_abs_diff_eq!(ds, ds2, epsilon = 1e-11);
                assert_abs_diff_eq!(dsig, dsig2, epsilon = 1e-11);
            }
        }
    }

    #[test]
    fn frame_new_should_refuse_wrong_length_and_out_of_range_samples() {
        assert!(matches!(
            Frame::new(2, 2, BitDepth::Eight, vec![0; 3]),
            Err(FrameError::WrongLength { .. })
        ));
        assert!(matches!(
            Frame::new(2, 1, BitDepth::Eight, vec![0, 256]),
            Err(FrameError::SampleOutOfRange {
                index: 1,
                value: 256,
                ..
            })
        ));
        assert!(matches!(
            Frame::new(0, 1, BitDepth::Eight, vec![]),
            Err(FrameError::EmptyFrame { .. })
        ));
        assert!(Frame::new(2, 1, BitDepth::Sixteen, vec![0, 65535]).is_ok());
    }

    #[test]
    fn traces_should_refuse_non_increasing_time_and_interpolate_linearly() {
        assert!(matches!(
            DisplacementTraces::new(vec![0.0, 0.0], vec![0.0; 2], vec![0.0; 2]),
            Err(TraceError::NotIncreasing { index: 1, .. })
        ));
        assert!(matches!(
            DisplacementTraces::new(vec![0.0], vec![0.0; 2], vec![0.0]),
            Err(TraceError::LengthMismatch { .. })
        ));
        assert!(matches!(
            DisplacementTraces::new(vec![0.0, 1.0], vec![0.0, f64::NAN], vec![0.0; 2]),
            Err(TraceError::NotFinite {
                field: "u_left",
                index: 1,
                ..
            })
        ));
        let tr = DisplacementTraces::new(
            vec![0.0, 1.0, 2.0],
            vec![0.0, 2.0, 2.0],
            vec![1.0, 0.0, 0.0],
        )
        .expect("valid traces");
        let (l, r) = tr.sample(0.25);
        assert_abs_diff_eq!(l, 0.5, epsilon = 1e-15);
        assert_abs_diff_eq!(r, 0.75, epsilon = 1e-15);
        assert_eq!(tr.sample(-1.0), (0.0, 1.0));
        assert_eq!(tr.sample(5.0), (2.0, 0.0));
    }

    #[test]
    fn a_folder_with_a_frame_without_edges_should_name_that_frame_file() {
        use rand::SeedableRng;
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let lit = camera.render_frame(0.0, 0.0, &mut rng).expect("frame");
        // The lamp went out: a uniformly dark frame has no edges at all.
        let dark = Frame::new(64, 64, BitDepth::Eight, vec![10; 64 * 64]).expect("frame");
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("run");
        write_frames(&dir, &[lit.clone(), lit, dark], FrameFileFormat::Png).expect("write");
        let err = extract_displacements_from_folder(&dir, &ExtractionSettings::default())
            .expect_err("no edges");
        match &err {
            MeasureError::Edge {
                path,
                source:
                    EdgeError::EdgeNotFound {
                        frame: 2, row: 0, ..
                    },
            } => assert_eq!(path, &dir.join("frame_00002.png")),
            other => panic!("expected EdgeNotFound in frame 2, got {other:?}"),
        }
        assert!(err.to_string().contains("frame_00002.png"), "{err}");
        let missing = extract_displacements_from_folder(
            &tmp.path().join("none"),
            &ExtractionSettings::default(),
        );
        assert!(matches!(
            missing,
            Err(MeasureError::Frames(FrameIoError::MissingFolder { .. }))
        ));
    }

    #[test]
    fn bit_depth_should_deserialize_only_from_8_or_16() {
        assert_eq!(BitDepth::try_from(8u8), Ok(BitDepth::Eight));
        assert_eq!(BitDepth::try_from(16u8), Ok(BitDepth::Sixteen));
        assert!(BitDepth::try_from(12u8).is_err());
        assert_abs_diff_eq!(BitDepth::Sixteen.scale_from_8bit(), 257.0, epsilon = 1e-12);
    }
}
