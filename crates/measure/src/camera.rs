//! The virtual high-speed camera: renders the frames that the paper's Phantom v7.1
//! records of one bead-bead contact ("Experimental Approach" and "Digital Image
//! Processing", Fig. 2), from the displacements of the two beads.
//!
//! # Scene
//! Backlit beads cast dark circular shadows of radius `R` (each bead its own
//! radius). At `u_left = u_right = 0` the two circles touch at the contact point,
//! which lies on the chain axis `axis_below_frame_m` below the bottom edge of the
//! frame and `contact_offset_m` right of the frame centre. A displacement `u`
//! (eq. 1) moves a silhouette rigidly along `+x`. At height `y` above the axis the
//! rising edge (bead n's right boundary) is at `x_c + u_left - R_l + sqrt(R_l^2 -
//! y^2)` and the falling edge (bead n+1's left boundary) at `x_c + u_right + R_r -
//! sqrt(R_r^2 - y^2)`; light reaches the sensor outside both shadows (the far sides
//! of the beads are handled too, though they lie outside a 64-px frame).
//!
//! # Image formation
//! 1. Light: `dark_level + (light_level - dark_level) * T`, where `T` is the
//!    transmitted fraction (0 in a shadow, 1 in the gap). `dark_level` is the light
//!    that the camera records in a shadow (stray light, sensor offset).
//! 2. Optics: Gaussian blur of standard deviation `blur_sigma_m`, in both x and y.
//! 3. Pixel-area integration over each square pixel. Blur and pixel box together
//!    form a separable kernel. Along x the integral is exact in closed form
//!    ([`crate::pixel::edge_fraction`], tabulated with cubic Hermite interpolation and
//!    cut off where it is within 2e-8 of 0 or 1). Along y it is a tensor
//!    Gauss-Legendre (pixel box) x Gauss-Hermite (blur) rule of 3 x 4 sub-rows,
//!    which follows the true curvature of the silhouettes; rows where a compressed
//!    contact's gap closes (a kink in y) use a composite Gauss-Legendre rule split
//!    at the kink and the pixel edges. Against 24 x 24 / 48-point rules the image
//!    differs by < 4e-4 grey levels (tested). Because a displacement shifts a
//!    silhouette rigidly, each row's response summed over its sub-rows is a fixed
//!    function of the edge position, tabulated once per camera: an open row costs
//!    one table look-up per pixel and edge.
//! 4. Noise: shot noise with the Poisson variance of `electrons_per_grey` electrons
//!    per grey level (drawn as a Gaussian: even the dark level holds hundreds of
//!    electrons at the defaults) plus Gaussian read noise `read_noise`, drawn
//!    together as one Gaussian of the summed variance (one draw per pixel).
//! 5. Quantization: scaled to the bit depth (x1 for 8-bit, x257 for 16-bit),
//!    rounded to the nearest integer and clamped to `0..=max`.
//!
//! The exposure is taken as instantaneous (no motion blur within a frame): at the
//! paper's 111,111 frames/s the shutter is open under 9 us, and a smear during a
//! short exposure leaves an edge at its mid-exposure position to first order, so
//! the frame time stands for the middle of the exposure. Frame `k` of a
//! recording samples the motion at `t_first + offset + k / frame_rate`, where
//! `offset` is one Gaussian draw of standard deviation `exposure_jitter_s` per
//! recording (the camera's trigger jitter).

use crate::displacement::{DisplacementTraces, TraceError};
use crate::frame::{BitDepth, Frame};
use crate::pixel::edge_fraction;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Largest number of frames [`Camera::render_sequence`] renders in one call
/// (100,000 frames of 64 x 64 px hold 800 MB; the paper records about 3,000).
pub const MAX_FRAMES: usize = 100_000;

/// Largest frame, in pixels (width times height), that a camera accepts.
pub const MAX_PIXELS: usize = 1 << 24;

/// Camera and optics of the virtual experiment. Defaults are the paper's camera
/// (64 x 64 px, 8-bit, 111,111 frames/s, 47.15 um pixels); noise and blur are ours
/// where the paper gives no number.
///
/// A config file overrides only the fields it names (`serde(default)`); unknown
/// fields are an error. Check the values with [`CameraSettings::validate`] or build
/// a [`Camera`], which validates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSettings {
    /// Frame width in pixels, along the chain (x). Default 64 (paper).
    pub width: usize,
    /// Frame height in pixels, across the chain (y). Default 64 (paper).
    pub height: usize,
    /// Width and height of one pixel in the object plane, metres. Default
    /// 47.15e-6 m (the paper's calibrated Delta).
    pub pixel_size_m: f64,
    /// Frames per second, Hz. Default 111,111 (paper).
    pub frame_rate_hz: f64,
    /// Light level I0 in the bright gap, grey levels of the 8-bit scale. Default
    /// 220 (the paper's bright areas are "close to 255"; ours keeps headroom so
    /// that noise does not clip).
    pub light_level: f64,
    /// Level recorded inside a bead's shadow, grey levels of the 8-bit scale.
    /// Default 10 (ours).
    pub dark_level: f64,
    /// Standard deviation of the Gaussian optical blur (point-spread function) in
    /// the object plane, metres. Default 0.6 px = 28.29e-6 m (ours: the paper's
    /// edges spread over about two pixels, Fig. 2c).
    pub blur_sigma_m: f64,
    /// Standard deviation of the Gaussian read noise, grey levels of the 8-bit
    /// scale. Default 2 (ours).
    pub read_noise: f64,
    /// Whether to add shot (photon) noise. Default true.
    pub shot_noise: bool,
    /// Sensor gain for shot noise, electrons per grey level of the 8-bit scale:
    /// a pixel at mean level `m` has shot-noise variance `m / electrons_per_grey`
    /// (grey levels squared). Default 50 (ours: about 12,750 electrons at full
    /// scale, typical of a CMOS high-speed sensor; 2.1 grey levels at I0 = 220).
    pub electrons_per_grey: f64,
    /// Bit depth of the recorded frames, 8 or 16. Default 8 (paper).
    pub bit_depth: BitDepth,
    /// Standard deviation of the exposure-start offset, seconds: one Gaussian draw
    /// per recording shifts every frame time. Default 0 s.
    pub exposure_jitter_s: f64,
    /// Distance of the chain axis (the contact point) below the bottom edge of the
    /// frame, metres; negative puts it inside the frame. Default 0 m (the axis on
    /// the bottom edge: the gap is about 20 px wide in row 0 with the defaults).
    pub axis_below_frame_m: f64,
    /// Horizontal position of the contact point relative to the frame centre,
    /// metres, positive toward the wall (+x). Default 0 m (centred).
    pub contact_offset_m: f64,
}

impl Default for CameraSettings {
    fn default() -> Self {
        Self {
            width: 64,
            height: 64,
            pixel_size_m: 47.15e-6,
            frame_rate_hz: 111_111.0,
            light_level: 220.0,
            dark_level: 10.0,
            blur_sigma_m: 0.6 * 47.15e-6,
            read_noise: 2.0,
            shot_noise: true,
            electrons_per_grey: 50.0,
            bit_depth: BitDepth::Eight,
            exposure_jitter_s: 0.0,
            axis_below_frame_m: 0.0,
            contact_offset_m: 0.0,
        }
    }
}

impl CameraSettings {
    /// The paper's optics without any noise (read noise 0, no shot noise); frames
    /// are still quantized to the bit depth.
    pub fn noiseless() -> Self {
        Self {
            read_noise: 0.0,
            shot_noise: false,
            ..Self::default()
        }
    }

    /// The settings, if every field is valid ([`CameraSettings::validate`]).
    pub fn validated(self) -> Result<Self, CameraError> {
        self.validate()?;
        Ok(self)
    }

    /// Checks every field; the error names the first bad field and its value.
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(CameraError::InvalidSetting {
                field,
                value,
                reason,
            })
        };
        if self.width == 0 {
            return bad("width", 0.0, "must be at least 1 pixel");
        }
        if self.height == 0 {
            return bad("height", 0.0, "must be at least 1 pixel");
        }
        if self.width.saturating_mul(self.height) > MAX_PIXELS {
            return bad(
                "width",
                self.width as f64,
                "width * height exceeds 2^24 pixels",
            );
        }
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
        if !(self.dark_level.is_finite() && self.dark_level >= 0.0) {
            return bad("dark_level", self.dark_level, "must be finite and >= 0");
        }
        if !(self.light_level.is_finite() && self.light_level > self.dark_level) {
            return bad(
                "light_level",
                self.light_level,
                "must be finite and above dark_level",
            );
        }
        let max_sigma = self.width.max(self.height) as f64 * self.pixel_size_m;
        if !(self.blur_sigma_m.is_finite()
            && self.blur_sigma_m >= 0.0
            && self.blur_sigma_m <= max_sigma)
        {
            return bad(
                "blur_sigma_m",
                self.blur_sigma_m,
                "must be >= 0 and at most the frame size",
            );
        }
        if !(self.read_noise.is_finite() && self.read_noise >= 0.0) {
            return bad("read_noise", self.read_noise, "must be finite and >= 0");
        }
        if !(self.electrons_per_grey.is_finite() && self.electrons_per_grey > 0.0) {
            return bad(
                "electrons_per_grey",
                self.electrons_per_grey,
                "must be positive and finite",
            );
        }
        if !(self.exposure_jitter_s.is_finite() && self.exposure_jitter_s >= 0.0) {
            return bad(
                "exposure_jitter_s",
                self.exposure_jitter_s,
                "must be finite and >= 0",
            );
        }
        if !self.axis_below_frame_m.is_finite() {
            return bad(
                "axis_below_frame_m",
                self.axis_below_frame_m,
                "must be finite",
            );
        }
        if !self.contact_offset_m.is_finite() {
            return bad("contact_offset_m", self.contact_offset_m, "must be finite");
        }
        Ok(())
    }
}

/// The two beads seen at the interface: bead n (left) and bead n+1 (right).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InterfaceGeometry {
    /// Radius of bead n (left), metres. Default 9.525e-3 m (paper).
    pub radius_left_m: f64,
    /// Radius of bead n+1 (right), metres. Default 9.525e-3 m (paper).
    pub radius_right_m: f64,
}

impl Default for InterfaceGeometry {
    fn default() -> Self {
        Self {
            radius_left_m: 9.525e-3,
            radius_right_m: 9.525e-3,
        }
    }
}

impl InterfaceGeometry {
    /// Checks that both radii are positive and finite.
    pub fn validate(&self) -> Result<(), CameraError> {
        for (field, value) in [
            ("radius_left_m", self.radius_left_m),
            ("radius_right_m", self.radius_right_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CameraError::InvalidSetting {
                    field,
                    value,
                    reason: "must be positive and finite",
                });
            }
        }
        Ok(())
    }
}

/// Errors of the virtual camera.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CameraError {
    /// A camera setting or geometry field is out of range.
    #[error("invalid camera setting {field} = {value}: {reason}")]
    InvalidSetting {
        /// Name of the field, as in the config file.
        field: &'static str,
        /// The bad value (sizes converted to f64).
        value: f64,
        /// What the field must satisfy.
        reason: &'static str,
    },
    /// The traces to render are malformed.
    #[error("invalid traces: {0}")]
    Traces(#[from] TraceError),
    /// A displacement to render is NaN or infinite.
    #[error("displacement {which} = {value} m is not finite")]
    NonFiniteDisplacement {
        /// `u_left` or `u_right`.
        which: &'static str,
        /// The value.
        value: f64,
    },
    /// The traces span more frames than [`MAX_FRAMES`].
    #[error("traces span {frames} frames, more than the limit of {limit}")]
    TooManyFrames {
        /// Frames the time span would need.
        frames: f64,
        /// [`MAX_FRAMES`].
        limit: usize,
    },
}

/// A rendered recording: the frames and the true times they sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The frames, in time order.
    pub frames: Vec<Frame>,
    /// True sampling time of each frame, seconds: `t_first + start_offset_s + k /
    /// frame_rate_hz` (the extraction only knows the nominal `k / frame_rate_hz`).
    pub exposure_times_s: Vec<f64>,
    /// The exposure-start offset drawn for this recording, seconds.
    pub start_offset_s: f64,
}

/// Half width (beyond the pixel half-width) of the horizontal response, in blur
/// standard deviations: past it a pixel's share differs from 0 or 1 by < 2e-8
/// (4e-6 grey levels at the default contrast).
const RESPONSE_REACH_SIGMAS: f64 = 5.5;

/// Half width (beyond the pixel half-height) of the vertical kernel integrated by
/// the split rule, in blur sigmas (the Gaussian mass beyond is 2e-9).
const KERNEL_SUPPORT_SIGMAS: f64 = 6.0;

/// Orders of the vertical quadrature rules.
#[derive(Debug, Clone, Copy)]
struct Quadrature {
    /// Gauss-Legendre sub-rows across the pixel height.
    box_order: usize,
    /// Gauss-Hermite sub-rows across the vertical blur.
    blur_order: usize,
    /// Gauss-Legendre points per piece where a compressed gap closes in a row.
    piece_order: usize,
    /// Half width (beyond the pixel half-height) of the vertical kernel within
    /// which a gap closure switches a row to the split rule, in blur sigmas.
    kink_reach_sigmas: f64,
}

impl Quadrature {
    /// 3 x 4 sub-rows; 8 points per piece; kinks within 3 sigma. Within 4e-4 grey
    /// levels of 24 x 24 / 48-point rules with kinks within 6 sigma (tested).
    const DEFAULT: Quadrature = Quadrature {
        box_order: 3,
        blur_order: 4,
        piece_order: 8,
        kink_reach_sigmas: 3.0,
    };
}

/// A validated camera looking at one interface, with its precomputed pixel
/// response. Build once, render many frames.
#[derive(Debug, Clone)]
pub struct Camera {
    settings: CameraSettings,
    geometry: InterfaceGeometry,
    radius_left_px: f64,
    radius_right_px: f64,
    contact_x_px: f64,
    axis_px: f64,
    response: ResponseTable,
    /// Vertical sub-row offsets (px, relative to the row centre) and weights.
    sub_rows: Vec<(f64, f64)>,
    sigma_px: f64,
    /// Gauss-Legendre rule on [-1, 1] for each piece of the split rule.
    piece_rule: (Vec<f64>, Vec<f64>),
    /// Rows whose kernel support (`1/2 + this * sigma` around the centre) holds a
    /// gap closure use the split rule.
    kink_reach_sigmas: f64,
    /// Per-row responses to a rigid shift (blurred cameras only).
    rows: Option<FastRows>,
}

/// The fast path of the renderer. A displacement moves a silhouette rigidly along
/// x, so within one pixel row the sub-row edge positions keep fixed offsets from
/// the edge at the row centre. The row's response to its edge, summed over the
/// sub-rows, is then a fixed function of one variable, tabulated once per row and
/// bead; a frame costs one table look-up per pixel and edge. Rows where the gap
/// closes (compressed contact) and frames where a bead's far side is in view use
/// the sub-row sum instead.
#[derive(Debug, Clone)]
struct FastRows {
    /// `left[row](s)`: share of a pixel's light right of bead n's edge, for the
    /// edge at the row centre `s` px right of the pixel centre.
    left: Vec<Tabulated>,
    /// `right[row](s)`: the same for bead n+1's edge.
    right: Vec<Tabulated>,
    /// Smallest half chord of each bead over all sub-rows (px): bounds the far
    /// sides of the silhouettes.
    min_chord: (f64, f64),
}

impl Camera {
    /// Validates the settings and geometry and precomputes the pixel response.
    pub fn new(settings: CameraSettings, geometry: InterfaceGeometry) -> Result<Self, CameraError> {
        Self::with_quadrature(settings, geometry, Quadrature::DEFAULT)
    }

    fn with_quadrature(
        settings: CameraSettings,
        geometry: InterfaceGeometry,
        quadrature: Quadrature,
    ) -> Result<Self, CameraError> {
        let Quadrature {
            box_order,
            blur_order,
            piece_order,
            kink_reach_sigmas,
        } = quadrature;
        settings.validate()?;
        geometry.validate()?;
        let px = settings.pixel_size_m;
        let sigma_px = settings.blur_sigma_m / px;
        let (gl_x, gl_w) = gauss_legendre(box_order.max(1));
        let (gh_x, gh_w) = if sigma_px > 0.0 {
            gauss_hermite_probabilists(blur_order.max(1))
        } else {
            (vec![0.0], vec![1.0])
        };
        let mut sub_rows = Vec::with_capacity(gl_x.len() * gh_x.len());
        for (&u, &wu) in gl_x.iter().zip(&gl_w) {
            for (&z, &wz) in gh_x.iter().zip(&gh_w) {
                // Legendre nodes on [-1, 1] map to the pixel height [-1/2, 1/2].
                sub_rows.push((0.5 * u + sigma_px * z, 0.5 * wu * wz));
            }
        }
        let mut camera = Self {
            radius_left_px: geometry.radius_left_m / px,
            radius_right_px: geometry.radius_right_m / px,
            contact_x_px: 0.5 * settings.width as f64 + settings.contact_offset_m / px,
            axis_px: settings.axis_below_frame_m / px,
            response: ResponseTable::new(sigma_px),
            sub_rows,
            sigma_px,
            piece_rule: gauss_legendre(piece_order.max(1)),
            kink_reach_sigmas,
            rows: None,
            settings,
            geometry,
        };
        camera.rows = camera.fast_rows();
        Ok(camera)
    }

    /// Tabulates each row's response to its edges (see [`FastRows`]); `None`
    /// without blur (the response then has kinks a cubic table cannot follow) or
    /// when some sub-row lies outside a bead's silhouette.
    fn fast_rows(&self) -> Option<FastRows> {
        if self.sigma_px <= 0.0 {
            return None;
        }
        let (rl, rr) = (self.radius_left_px, self.radius_right_px);
        let mut left = Vec::with_capacity(self.settings.height);
        let mut right = Vec::with_capacity(self.settings.height);
        let mut min_chord = (f64::INFINITY, f64::INFINITY);
        for row in 0..self.settings.height {
            let yc = self.row_height_px(row);
            let (hl0, hr0) = (half_chord(rl, yc)?, half_chord(rr, yc)?);
            // Offsets of the sub-row edges from the centre-row edge, with weights.
            let mut dl = Vec::with_capacity(self.sub_rows.len());
            let mut dr = Vec::with_capacity(self.sub_rows.len());
            for &(dy, w) in &self.sub_rows {
                let (hl, hr) = (half_chord(rl, yc + dy)?, half_chord(rr, yc + dy)?);
                min_chord = (min_chord.0.min(hl), min_chord.1.min(hr));
                dl.push((hl - hl0, w));
                // Bead n+1's edge is at centre - chord.
                dr.push((hr0 - hr, w));
            }
            left.push(self.row_table(&dl));
            right.push(self.row_table(&dr));
        }
        Some(FastRows {
            left,
            right,
            min_chord,
        })
    }

    /// Table of `R(s) = sum_k w_k E(s + d_k)` for sub-row offsets and weights `d`.
    fn row_table(&self, d: &[(f64, f64)]) -> Tabulated {
        let spread = d.iter().map(|(o, _)| o.abs()).fold(0.0, f64::max);
        let reach = self.response.reach() + spread;
        Tabulated::new(-reach, reach, ROW_TABLE_STEP_PX, |s| {
            d.iter().fold((0.0, 0.0), |(v, dv), &(o, w)| {
                let (e, de) = self.response.eval_with_slope(s + o);
                (v + w * e, dv + w * de)
            })
        })
    }

    /// The camera settings.
    pub fn settings(&self) -> &CameraSettings {
        &self.settings
    }

    /// The interface geometry.
    pub fn geometry(&self) -> &InterfaceGeometry {
        &self.geometry
    }

    /// Height of the centre of pixel row `row` above the chain axis, pixels.
    pub fn row_height_px(&self, row: usize) -> f64 {
        self.settings.height as f64 - row as f64 - 0.5 + self.axis_px
    }

    /// True positions (pixels from the frame's left edge) of the rising edge `x_r`
    /// (bead n) and the falling edge `x_f` (bead n+1) at the centre height of pixel
    /// row `row`, for displacements in metres (eq. 1's `x_r(t, y)`, `x_f(t, y)`).
    /// `None` for an edge whose bead does not reach that height.
    pub fn true_edges_px(
        &self,
        row: usize,
        u_left: f64,
        u_right: f64,
    ) -> (Option<f64>, Option<f64>) {
        let y = self.row_height_px(row);
        let px = self.settings.pixel_size_m;
        let cl = self.contact_x_px + u_left / px - self.radius_left_px;
        let cr = self.contact_x_px + u_right / px + self.radius_right_px;
        (
            half_chord(self.radius_left_px, y).map(|h| cl + h),
            half_chord(self.radius_right_px, y).map(|h| cr - h),
        )
    }

    /// The noiseless image: mean grey level of each pixel on the 8-bit scale,
    /// before noise and quantization, row-major. Displacements in metres
    /// (non-finite ones give NaN pixels).
    pub fn expected_image(&self, u_left: f64, u_right: f64) -> Vec<f64> {
        self.image(u_left, u_right, true)
    }

    /// [`Camera::expected_image`], optionally without the fast path.
    fn image(&self, u_left: f64, u_right: f64, allow_fast: bool) -> Vec<f64> {
        let (w, h) = (self.settings.width, self.settings.height);
        let px = self.settings.pixel_size_m;
        let cl = self.contact_x_px + u_left / px - self.radius_left_px;
        let cr = self.contact_x_px + u_right / px + self.radius_right_px;
        let (dark, light) = (self.settings.dark_level, self.settings.light_level);
        let mut image = vec![0.0; w * h];
        let mut shadow = vec![0.0; w];
        let mut full = vec![0.0; w + 1];
        let closure = self.gap_closure_height(cl, cr);
        let mut split_rule = Vec::new();
        let fast = if allow_fast { self.rows.as_ref() } else { None };
        // The fast path ignores the beads' far sides: they must be out of view.
        let fast = fast.filter(|f| {
            let reach = self.response.reach();
            cl - f.min_chord.0 < 0.5 - reach && cr + f.min_chord.1 > w as f64 - 0.5 + reach
        });
        for (row, out) in image.chunks_exact_mut(w).enumerate() {
            let yc = self.row_height_px(row);
            let kink = match closure {
                Some(y0) => self.split_rule(yc, y0, &mut split_rule),
                None => false,
            };
            if let (Some(f), false) = (fast, kink) {
                if closure.is_some_and(|y0| yc.abs() < y0) {
                    // Every sub-row lies where the silhouettes overlap: no light.
                    out.fill(dark);
                } else {
                    let xr = cl + half_chord(self.radius_left_px, yc).unwrap_or(0.0);
                    let xf = cr - half_chord(self.radius_right_px, yc).unwrap_or(0.0);
                    let (tl, tr) = (&f.left[row], &f.right[row]);
                    for (i, o) in out.iter_mut().enumerate() {
                        let x = i as f64 + 0.5;
                        let transmitted = (tl.eval(xr - x) - tr.eval(xf - x)).clamp(0.0, 1.0);
                        *o = dark + (light - dark) * transmitted;
                    }
                }
                continue;
            }
            shadow.fill(0.0);
            full.fill(0.0);
            let rule = if kink { &split_rule } else { &self.sub_rows };
            for &(dy, weight) in rule {
                let y = yc + dy;
                let left = half_chord(self.radius_left_px, y).map(|c| (cl - c, cl + c));
                let right = half_chord(self.radius_right_px, y).map(|c| (cr - c, cr + c));
                if let Some((p, q)) = left {
                    self.add_interval(&mut shadow, &mut full, p, q, weight);
                }
                if let Some((p, q)) = right {
                    self.add_interval(&mut shadow, &mut full, p, q, weight);
                }
                // Overlapping silhouettes (compressed contact) shadow once.
                if let (Some((p1, q1)), Some((p2, q2))) = (left, right) {
                    let (p, q) = (p1.max(p2), q1.min(q2));
                    if q > p {
                        self.add_interval(&mut shadow, &mut full, p, q, -weight);
                    }
                }
            }
            let mut running = 0.0;
            for (s, f) in shadow.iter_mut().zip(&full) {
                running += f;
                *s += running;
            }
            for (o, &s) in out.iter_mut().zip(&shadow) {
                let transmitted = (1.0 - s).clamp(0.0, 1.0);
                *o = dark + (light - dark) * transmitted;
            }
        }
        image
    }

    /// Height above the axis (px) below which the silhouettes overlap, when the
    /// contact is compressed; `None` when the gap stays open down to the axis.
    /// `cl`, `cr` are the bead centres in pixels.
    fn gap_closure_height(&self, cl: f64, cr: f64) -> Option<f64> {
        let (rl, rr) = (self.radius_left_px, self.radius_right_px);
        let gap = |y: f64| {
            let hl = half_chord(rl, y).unwrap_or(0.0);
            let hr = half_chord(rr, y).unwrap_or(0.0);
            (cr - hr) - (cl + hl)
        };
        if gap(0.0) >= 0.0 {
            return None;
        }
        // The gap widens with |y|: bisect for its zero.
        let (mut lo, mut hi) = (0.0, rl.min(rr));
        if gap(hi) <= 0.0 {
            return Some(hi);
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if gap(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
            if hi - lo < 1e-13 * hi.max(1.0) {
                break;
            }
        }
        Some(0.5 * (lo + hi))
    }

    /// Fills `rule` with sub-rows for a row centred at height `yc` whose kernel
    /// support contains a gap closure at height `+-y0` (where the row profile has a
    /// kink in y): composite Gauss-Legendre over the support, split at the kinks and
    /// at the pixel edges, weighted by the vertical kernel (pixel box convolved
    /// with the blur). Returns false when no kink lies inside the support.
    fn split_rule(&self, yc: f64, y0: f64, rule: &mut Vec<(f64, f64)>) -> bool {
        let near = 0.5 + self.kink_reach_sigmas * self.sigma_px;
        let inside = |y: f64| (y - yc).abs() < near;
        if !(inside(y0) || inside(-y0)) {
            return false;
        }
        let reach = 0.5 + KERNEL_SUPPORT_SIGMAS * self.sigma_px;
        let (lo, hi) = (yc - reach, yc + reach);
        let mut breaks = vec![lo, hi, y0, -y0];
        // Split at the pixel edges too, where the kernel changes fastest.
        if self.sigma_px > 0.0 {
            breaks.push(yc - 0.5);
            breaks.push(yc + 0.5);
        }
        breaks.retain(|&b| b >= lo && b <= hi);
        breaks.sort_by(f64::total_cmp);
        breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
        let sigma = self.sigma_px;
        let kernel = |d: f64| {
            if sigma > 0.0 {
                crate::pixel::norm_cdf((d + 0.5) / sigma)
                    - crate::pixel::norm_cdf((d - 0.5) / sigma)
            } else if d.abs() <= 0.5 {
                1.0
            } else {
                0.0
            }
        };
        rule.clear();
        let (x, w) = &self.piece_rule;
        for pair in breaks.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let half = 0.5 * (b - a);
            for (&xk, &wk) in x.iter().zip(w) {
                let y = a + half * (xk + 1.0);
                let d = y - yc;
                let weight = half * wk * kernel(d);
                if weight > 0.0 {
                    rule.push((d, weight));
                }
            }
        }
        true
    }

    /// Adds `weight` times the share of each pixel's blurred aperture that falls in
    /// `[p, q]` (pixels) to `acc`; the pixels fully inside go into the difference
    /// array `full` (length `acc.len() + 1`), prefix-summed by the caller.
    fn add_interval(&self, acc: &mut [f64], full: &mut [f64], p: f64, q: f64, weight: f64) {
        let reach = self.response.reach();
        let n = acc.len() as isize;
        // Pixel i (centre i + 1/2) sees the interval iff p - reach < i + 1/2 < q + reach
        // (float-to-int casts saturate, so far-away intervals are safe).
        let lo = ((p - reach - 0.5).floor() as isize).max(0);
        let hi = (((q + reach - 0.5).ceil() as isize).saturating_add(1)).min(n);
        if hi <= lo {
            return;
        }
        // Fully covered: p + reach <= i + 1/2 <= q - reach.
        let full_lo = ((p + reach - 0.5).ceil() as isize).clamp(lo, hi);
        let full_hi = (((q - reach - 0.5).floor() as isize).saturating_add(1)).clamp(lo, hi);
        let mut partial = |range: std::ops::Range<isize>| {
            for i in range {
                let x = i as f64 + 0.5;
                let share = self.response.eval(p - x) - self.response.eval(q - x);
                acc[i as usize] += weight * share;
            }
        };
        if full_hi > full_lo {
            // Left of the fully covered run only p matters, right of it only q.
            for i in lo..full_lo {
                acc[i as usize] += weight * self.response.eval(p - (i as f64 + 0.5));
            }
            for i in full_hi..hi {
                acc[i as usize] += weight * (1.0 - self.response.eval(q - (i as f64 + 0.5)));
            }
            full[full_lo as usize] += weight;
            full[full_hi as usize] -= weight;
        } else {
            partial(lo..hi);
        }
    }

    /// Renders one frame for displacements `u_left`, `u_right` (metres, eq. 1),
    /// with shot and read noise drawn from `rng` and quantization to the bit depth.
    /// Refuses non-finite displacements.
    pub fn render_frame(
        &self,
        u_left: f64,
        u_right: f64,
        rng: &mut impl Rng,
    ) -> Result<Frame, CameraError> {
        for (which, value) in [("u_left", u_left), ("u_right", u_right)] {
            if !value.is_finite() {
                return Err(CameraError::NonFiniteDisplacement { which, value });
            }
        }
        Ok(self.render_finite(u_left, u_right, rng))
    }

    /// [`Camera::render_frame`] for displacements known to be finite.
    fn render_finite(&self, u_left: f64, u_right: f64, rng: &mut impl Rng) -> Frame {
        let mean = self.expected_image(u_left, u_right);
        self.quantize_with_noise(&mean, rng)
    }

    fn quantize_with_noise(&self, mean: &[f64], rng: &mut impl Rng) -> Frame {
        let s = &self.settings;
        let depth = s.bit_depth;
        let scale = depth.scale_from_8bit();
        let max = f64::from(depth.max_value());
        let data = mean
            .iter()
            .map(|&m| {
                // Shot and read noise are independent Gaussians: draw their sum.
                let shot_var = if s.shot_noise {
                    m.max(0.0) / s.electrons_per_grey
                } else {
                    0.0
                };
                let sd = (shot_var + s.read_noise * s.read_noise).sqrt();
                let v = if sd > 0.0 {
                    let z: f64 = rng.sample(StandardNormal);
                    m + sd * z
                } else {
                    m
                };
                // Round half up by truncating a non-negative value (the clamp keeps
                // it in 0..=max, so the cast is exact).
                ((v * scale).clamp(0.0, max) + 0.5).min(max) as u16
            })
            .collect();
        Frame::from_valid_samples(s.width, s.height, depth, data)
    }

    /// Renders a recording of the motion in `traces` (eq. 1's `u_n(t)`,
    /// `u_{n+1}(t)`, metres). Frame `k` samples the traces, linearly interpolated,
    /// at `t_first + offset + k / frame_rate_hz` for every `k` with `k /
    /// frame_rate_hz <= t_last - t_first`; `offset` is drawn once per recording
    /// with standard deviation `exposure_jitter_s` (always drawn, so that the noise
    /// stream does not depend on the jitter setting). Outside the sampled span the
    /// first / last sample holds.
    pub fn render_sequence(
        &self,
        traces: &DisplacementTraces,
        rng: &mut impl Rng,
    ) -> Result<Recording, CameraError> {
        traces.validate()?;
        let n = traces.len();
        let (t_first, t_last) = (traces.time_s[0], traces.time_s[n - 1]);
        let rate = self.settings.frame_rate_hz;
        // A relative tolerance keeps a frame that falls on t_last despite rounding.
        let span_frames = ((t_last - t_first) * rate * (1.0 + 1e-12)).floor() + 1.0;
        if span_frames.is_nan() || span_frames > MAX_FRAMES as f64 {
            return Err(CameraError::TooManyFrames {
                frames: span_frames,
                limit: MAX_FRAMES,
            });
        }
        let frames_count = span_frames as usize;
        let z: f64 = rng.sample(StandardNormal);
        let offset = self.settings.exposure_jitter_s * z;
        let mut frames = Vec::with_capacity(frames_count);
        let mut times = Vec::with_capacity(frames_count);
        for k in 0..frames_count {
            let t = t_first + offset + k as f64 / rate;
            let (ul, ur) = traces.sample(t);
            // Validated traces interpolate to finite values.
            frames.push(self.render_finite(ul, ur, rng));
            times.push(t);
        }
        Ok(Recording {
            frames,
            exposure_times_s: times,
            start_offset_s: offset,
        })
    }
}

/// Renders one frame: validates `settings` and `geometry`, builds a [`Camera`] and
/// calls [`Camera::render_frame`]. To render many frames, build the camera once.
pub fn render_frame(
    settings: &CameraSettings,
    geometry: &InterfaceGeometry,
    u_left: f64,
    u_right: f64,
    rng: &mut impl Rng,
) -> Result<Frame, CameraError> {
    Camera::new(settings.clone(), geometry.clone())?.render_frame(u_left, u_right, rng)
}

/// Renders a whole recording: see [`Camera::render_sequence`].
pub fn render_sequence(
    settings: &CameraSettings,
    geometry: &InterfaceGeometry,
    traces: &DisplacementTraces,
    rng: &mut impl Rng,
) -> Result<Recording, CameraError> {
    Camera::new(settings.clone(), geometry.clone())?.render_sequence(traces, rng)
}

/// Half the chord of a circle of radius `r` at height `y` from its centre line.
fn half_chord(r: f64, y: f64) -> Option<f64> {
    let d = r * r - y * y;
    (d > 0.0).then(|| d.sqrt())
}

/// Step of the per-row response tables, pixels (cubic Hermite error ~1e-8).
const ROW_TABLE_STEP_PX: f64 = 1.0 / 32.0;

/// A function tabulated with its derivative on `[lo, hi]`, evaluated by cubic
/// Hermite interpolation and held constant outside.
#[derive(Debug, Clone)]
struct Tabulated {
    lo: f64,
    hi: f64,
    step: f64,
    inv_step: f64,
    values: Vec<f64>,
    slopes: Vec<f64>,
}

impl Tabulated {
    /// Tabulates `f(s) -> (value, slope)` on `[lo, hi]` with a step of at most
    /// `max_step`.
    fn new(lo: f64, hi: f64, max_step: f64, f: impl Fn(f64) -> (f64, f64)) -> Self {
        let intervals = ((hi - lo) / max_step).ceil().max(1.0) as usize;
        let step = (hi - lo) / intervals as f64;
        let (values, slopes) = (0..=intervals).map(|k| f(lo + k as f64 * step)).unzip();
        Self {
            lo,
            hi,
            step,
            inv_step: 1.0 / step,
            values,
            slopes,
        }
    }

    /// Interval index and position in it, for `lo < s < hi`.
    #[inline]
    fn locate(&self, s: f64) -> (usize, f64) {
        let t = (s - self.lo) * self.inv_step;
        let k = (t as usize).min(self.values.len() - 2);
        (k, t - k as f64)
    }

    #[inline]
    fn eval(&self, s: f64) -> f64 {
        if s <= self.lo {
            return self.values[0];
        }
        if s >= self.hi {
            return self.values[self.values.len() - 1];
        }
        let (k, f) = self.locate(s);
        let (f2, f3) = (f * f, f * f * f);
        let h00 = 2.0 * f3 - 3.0 * f2 + 1.0;
        let h10 = f3 - 2.0 * f2 + f;
        let h01 = -2.0 * f3 + 3.0 * f2;
        let h11 = f3 - f2;
        h00 * self.values[k]
            + h10 * self.step * self.slopes[k]
            + h01 * self.values[k + 1]
            + h11 * self.step * self.slopes[k + 1]
    }

    /// Value and derivative of the interpolant.
    fn eval_with_slope(&self, s: f64) -> (f64, f64) {
        if s <= self.lo {
            return (self.values[0], 0.0);
        }
        if s >= self.hi {
            return (self.values[self.values.len() - 1], 0.0);
        }
        let (k, f) = self.locate(s);
        let f2 = f * f;
        let d00 = 6.0 * f2 - 6.0 * f;
        let d10 = 3.0 * f2 - 4.0 * f + 1.0;
        let d01 = -6.0 * f2 + 6.0 * f;
        let d11 = 3.0 * f2 - 2.0 * f;
        let slope = (d00 * self.values[k] + d01 * self.values[k + 1]) * self.inv_step
            + d10 * self.slopes[k]
            + d11 * self.slopes[k + 1];
        (self.eval(s), slope)
    }
}

/// [`edge_fraction`] for one blur width, tabulated with its exact derivative and
/// cut off where it is within 2e-8 of 0 or 1.
#[derive(Debug, Clone)]
struct ResponseTable {
    /// Beyond `|s| >= reach` the response is 0 or 1 to within 2e-8.
    reach: f64,
    table: Option<Tabulated>,
}

impl ResponseTable {
    fn new(sigma: f64) -> Self {
        if sigma <= 0.0 {
            return Self {
                reach: 0.5,
                table: None,
            };
        }
        let reach = 0.5 + RESPONSE_REACH_SIGMAS * sigma;
        let step = (1.0 / 256.0f64).min(sigma / 48.0);
        let table = Tabulated::new(-reach, reach, step, |s| {
            (
                edge_fraction(s, sigma),
                crate::pixel::edge_fraction_derivatives(s, sigma).0,
            )
        });
        Self {
            reach,
            table: Some(table),
        }
    }

    fn reach(&self) -> f64 {
        self.reach
    }

    #[inline]
    fn eval(&self, s: f64) -> f64 {
        match &self.table {
            Some(t) if s > -self.reach && s < self.reach => t.eval(s),
            Some(_) => {
                if s <= -self.reach {
                    1.0
                } else {
                    0.0
                }
            }
            None => (0.5 - s).clamp(0.0, 1.0),
        }
    }

    fn eval_with_slope(&self, s: f64) -> (f64, f64) {
        match &self.table {
            Some(t) if s > -self.reach && s < self.reach => t.eval_with_slope(s),
            _ => (self.eval(s), 0.0),
        }
    }
}

/// Gauss-Legendre nodes and weights on `[-1, 1]` (weights sum to 2).
fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let m = n.div_ceil(2);
    for i in 0..m {
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut pp = 1.0;
        for _ in 0..100 {
            let (mut p1, mut p2) = (1.0, 0.0);
            for j in 1..=n {
                let p3 = p2;
                p2 = p1;
                p1 = ((2.0 * j as f64 - 1.0) * z * p2 - (j as f64 - 1.0) * p3) / j as f64;
            }
            pp = n as f64 * (z * p1 - p2) / (z * z - 1.0);
            let dz = p1 / pp;
            z -= dz;
            if dz.abs() < 1e-15 {
                break;
            }
        }
        x[i] = -z;
        x[n - 1 - i] = z;
        let wi = 2.0 / ((1.0 - z * z) * pp * pp);
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    (x, w)
}

/// Gauss-Hermite nodes and weights for the standard normal density (weights sum
/// to 1): `E[f(Z)] ~ sum w_k f(x_k)`.
fn gauss_hermite_probabilists(n: usize) -> (Vec<f64>, Vec<f64>) {
    // Physicists' rule (weight exp(-x^2)) by Newton's method on orthonormal Hermite
    // polynomials (Numerical Recipes' gauher), then x -> sqrt(2) x, w -> w / sqrt(pi).
    const PIM4: f64 = 0.751_125_544_464_942_5; // pi^(-1/4)
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let nf = n as f64;
    let m = n.div_ceil(2);
    let mut z = 0.0;
    for i in 0..m {
        z = match i {
            0 => (2.0 * nf + 1.0).sqrt() - 1.85575 * (2.0 * nf + 1.0).powf(-0.16667),
            1 => z - 1.14 * nf.powf(0.426) / z,
            2 => 1.86 * z - 0.86 * x[0],
            3 => 1.91 * z - 0.91 * x[1],
            _ => 2.0 * z - x[i - 2],
        };
        let mut pp = 1.0;
        for _ in 0..100 {
            let (mut p1, mut p2) = (PIM4, 0.0);
            for j in 1..=n {
                let p3 = p2;
                p2 = p1;
                let jf = j as f64;
                p1 = z * (2.0 / jf).sqrt() * p2 - ((jf - 1.0) / jf).sqrt() * p3;
            }
            pp = (2.0 * nf).sqrt() * p2;
            let dz = p1 / pp;
            z -= dz;
            if dz.abs() < 1e-14 {
                break;
            }
        }
        x[i] = z;
        x[n - 1 - i] = -z;
        let wi = 2.0 / (pp * pp);
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    let norm = std::f64::consts::PI.sqrt();
    let x = x.iter().map(|v| v * std::f64::consts::SQRT_2).collect();
    let w = w.iter().map(|v| v / norm).collect();
    (x, w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::{assert_abs_diff_eq, assert_relative_eq};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn quadrature_rules_should_integrate_polynomial_moments_exactly() {
        let (x, w) = gauss_legendre(5);
        assert_relative_eq!(w.iter().sum::<f64>(), 2.0, epsilon = 1e-14);
        let m4: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(4)).sum();
        assert_relative_eq!(m4, 2.0 / 5.0, epsilon = 1e-14);
        for n in [1usize, 2, 5, 8, 20] {
            let (x, w) = gauss_hermite_probabilists(n);
            assert_relative_eq!(w.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
            let m2: f64 = x.iter().zip(&w).map(|(x, w)| w * x * x).sum();
            if n >= 2 {
                assert_relative_eq!(m2, 1.0, epsilon = 1e-12);
            }
            if n >= 3 {
                let m4: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(4)).sum();
                assert_relative_eq!(m4, 3.0, epsilon = 1e-11);
            }
        }
    }

    #[test]
    fn response_table_should_match_the_closed_form_to_1e_8() {
        for sigma in [0.05, 0.6, 2.5] {
            let table = ResponseTable::new(sigma);
            let mut worst: f64 = 0.0;
            for k in 0..20_001 {
                let s = -4.0 - 5.0 * sigma + k as f64 * (8.0 + 10.0 * sigma) / 20_000.0;
                worst = worst.max((table.eval(s) - edge_fraction(s, sigma)).abs());
            }
            assert!(worst < 1e-8, "sigma {sigma}: worst {worst}");
        }
    }

    #[test]
    fn default_settings_should_validate_and_bad_fields_should_be_named() {
        assert!(CameraSettings::default().validate().is_ok());
        let cases: Vec<(CameraSettings, &str)> = vec![
            (
                CameraSettings {
                    width: 0,
                    ..Default::default()
                },
                "width",
            ),
            (
                CameraSettings {
                    pixel_size_m: -1.0,
                    ..Default::default()
                },
                "pixel_size_m",
            ),
            (
                CameraSettings {
                    frame_rate_hz: f64::NAN,
                    ..Default::default()
                },
                "frame_rate_hz",
            ),
            (
                CameraSettings {
                    light_level: 5.0,
                    ..Default::default()
                },
                "light_level",
            ),
            (
                CameraSettings {
                    blur_sigma_m: -1e-6,
                    ..Default::default()
                },
                "blur_sigma_m",
            ),
            (
                CameraSettings {
                    read_noise: -2.0,
                    ..Default::default()
                },
                "read_noise",
            ),
            (
                CameraSettings {
                    electrons_per_grey: 0.0,
                    ..Default::default()
                },
                "electrons_per_grey",
            ),
            (
                CameraSettings {
                    exposure_jitter_s: f64::INFINITY,
                    ..Default::default()
                },
                "exposure_jitter_s",
            ),
        ];
        for (settings, name) in cases {
            match settings.validate() {
                Err(CameraError::InvalidSetting { field, .. }) => assert_eq!(field, name),
                other => panic!("{name}: expected InvalidSetting, got {other:?}"),
            }
        }
        let geometry = InterfaceGeometry {
            radius_right_m: 0.0,
            ..Default::default()
        };
        let err = Camera::new(CameraSettings::default(), geometry).expect_err("zero radius");
        assert!(err.to_string().contains("radius_right_m = 0"), "{err}");
    }

    #[test]
    fn settings_should_deserialize_partially_and_refuse_unknown_fields() {
        // No config-format crate here: drive the derived impl with serde's own
        // map deserializer (what a TOML table with one key amounts to).
        use serde::de::value::{Error as DeError, MapDeserializer};
        let map = vec![("width", 32usize)];
        let de: MapDeserializer<'_, _, DeError> = MapDeserializer::new(map.into_iter());
        let s = CameraSettings::deserialize(de).expect("partial settings");
        assert_eq!(s.width, 32);
        assert_eq!(s.height, 64);
        let map = vec![("widht", 32usize)];
        let de: MapDeserializer<'_, _, DeError> = MapDeserializer::new(map.into_iter());
        assert!(CameraSettings::deserialize(de).is_err());
    }

    #[test]
    fn gap_should_be_about_20_px_wide_in_the_top_row_with_the_defaults() {
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        let (r, f) = camera.true_edges_px(0, 0.0, 0.0);
        let gap = f.expect("falling") - r.expect("rising");
        assert!((19.0..22.0).contains(&gap), "gap {gap}");
        // Symmetric about the frame centre.
        assert_abs_diff_eq!(
            r.expect("rising") + f.expect("falling"),
            64.0,
            epsilon = 1e-12
        );
    }

    #[test]
    fn expected_image_should_converge_with_the_vertical_quadrature() {
        let reference = Quadrature {
            box_order: 24,
            blur_order: 24,
            piece_order: 48,
            kink_reach_sigmas: 6.0,
        };
        let fine = Camera::with_quadrature(
            CameraSettings::default(),
            InterfaceGeometry::default(),
            reference,
        )
        .expect("camera");
        let coarse =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        for &(ul, ur) in &[
            (0.0, 0.0),
            (13.7e-6, -4.1e-6),
            (150e-6, 120e-6),
            (20e-6, 19.99e-6),
            (7e-6, 0.0),
        ] {
            let a = fine.expected_image(ul, ur);
            let b = coarse.expected_image(ul, ur);
            let worst = a
                .iter()
                .zip(&b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            eprintln!("quadrature convergence ({ul}, {ur}): worst {worst:.2e} grey levels");
            assert!(worst < 1e-3, "worst difference {worst} grey levels");
            // Also against the sub-row sum (no per-row tables) of the fine rule.
            let slow = fine.image(ul, ur, false);
            let worst = slow
                .iter()
                .zip(&b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-3,
                "worst difference {worst} grey levels (slow path)"
            );
        }
    }

    #[test]
    fn the_fast_row_tables_should_match_the_sub_row_sum() {
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        assert!(camera.rows.is_some());
        let cases = [
            (0.0, 0.0),
            (13.7e-6, -4.1e-6),
            (150e-6, 120e-6),
            (-3e-6, 2e-6),
            (45e-6, 0.0),
        ];
        for &(ul, ur) in &cases {
            let fast = camera.image(ul, ur, true);
            let slow = camera.image(ul, ur, false);
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-5, "({ul}, {ur}): worst {worst} grey levels");
        }
        // Different radii and an off-centre contact.
        let geometry = InterfaceGeometry {
            radius_left_m: 6e-3,
            radius_right_m: 12e-3,
        };
        let settings = CameraSettings {
            contact_offset_m: 5.0 * 47.15e-6,
            ..Default::default()
        };
        let camera = Camera::new(settings, geometry).expect("camera");
        for &(ul, ur) in &cases {
            let fast = camera.image(ul, ur, true);
            let slow = camera.image(ul, ur, false);
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-5, "({ul}, {ur}): worst {worst} grey levels");
        }
    }

    #[test]
    fn expected_image_should_be_dark_in_the_shadows_and_bright_in_the_gap() {
        let s = CameraSettings::default();
        let camera = Camera::new(s.clone(), InterfaceGeometry::default()).expect("camera");
        let img = camera.expected_image(0.0, 0.0);
        assert_abs_diff_eq!(img[0], s.dark_level, epsilon = 1e-9);
        assert_abs_diff_eq!(img[63], s.dark_level, epsilon = 1e-9);
        // Row 0 centre is in the middle of a 20-px gap.
        assert_abs_diff_eq!(img[32], s.light_level, epsilon = 1e-6);
        // Energy conservation: the bright area equals the true gap width (the blur
        // and the pixel box preserve light along a row up to the curvature term).
        let row0_light: f64 = img[..64]
            .iter()
            .map(|v| (v - s.dark_level) / (s.light_level - s.dark_level))
            .sum();
        let (r, f) = camera.true_edges_px(0, 0.0, 0.0);
        let gap = f.expect("falling") - r.expect("rising");
        assert_abs_diff_eq!(row0_light, gap, epsilon = 0.02);
    }

    #[test]
    fn a_rigid_shift_of_both_beads_by_whole_pixels_should_shift_the_image_exactly() {
        let camera =
            Camera::new(CameraSettings::noiseless(), InterfaceGeometry::default()).expect("camera");
        let px = camera.settings().pixel_size_m;
        let a = camera.expected_image(0.0, 0.0);
        let b = camera.expected_image(3.0 * px, 3.0 * px);
        for row in 0..64 {
            for col in 0..58 {
                assert_abs_diff_eq!(a[row * 64 + col], b[row * 64 + col + 3], epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn same_seed_should_give_the_same_frames_and_another_seed_other_frames() {
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        let t: Vec<f64> = (0..50).map(|k| k as f64 * 1e-6).collect();
        let ul: Vec<f64> = t.iter().map(|t| 0.5 * t).collect();
        let ur: Vec<f64> = t.iter().map(|t| 0.2 * t).collect();
        let traces = DisplacementTraces::new(t, ul, ur).expect("traces");
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            camera.render_sequence(&traces, &mut rng).expect("render")
        };
        let (a, b, c) = (run(7), run(7), run(8));
        assert_eq!(a.frames.len(), 6); // 49 us at 9 us per frame: frames 0..=5
        assert_eq!(a, b);
        assert_ne!(a.frames, c.frames);
    }

    #[test]
    fn jitter_should_shift_all_frame_times_by_one_offset() {
        let s = CameraSettings {
            exposure_jitter_s: 1e-6,
            ..Default::default()
        };
        let camera = Camera::new(s, InterfaceGeometry::default()).expect("camera");
        let traces =
            DisplacementTraces::new(vec![0.0, 1e-4], vec![0.0; 2], vec![0.0; 2]).expect("traces");
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let rec = camera.render_sequence(&traces, &mut rng).expect("render");
        assert_eq!(rec.frames.len(), 12);
        assert!(rec.start_offset_s != 0.0);
        for (k, t) in rec.exposure_times_s.iter().enumerate() {
            assert_relative_eq!(
                *t,
                rec.start_offset_s + k as f64 / 111_111.0,
                epsilon = 1e-12
            );
        }
    }

    #[test]
    fn noise_should_have_the_documented_variance() {
        // Flat bright region: many pixels of row 0 around the centre of the gap.
        let s = CameraSettings {
            bit_depth: BitDepth::Sixteen,
            ..Default::default()
        };
        let camera = Camera::new(s.clone(), InterfaceGeometry::default()).expect("camera");
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut samples = Vec::new();
        for _ in 0..400 {
            let f = camera.render_frame(0.0, 0.0, &mut rng).expect("frame");
            for col in 28..36 {
                samples.push(f64::from(f.get(col, 0).expect("pixel")) / 257.0);
            }
        }
        let n = samples.len() as f64;
        let mean = samples.iter().sum::<f64>() / n;
        let var = samples.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        let expected = s.read_noise.powi(2) + s.light_level / s.electrons_per_grey;
        assert_relative_eq!(mean, s.light_level, epsilon = 0.05);
        assert_relative_eq!(var, expected, max_relative = 0.06);
    }

    #[test]
    fn too_long_traces_should_be_refused_not_allocated() {
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        let traces =
            DisplacementTraces::new(vec![0.0, 10.0], vec![0.0; 2], vec![0.0; 2]).expect("traces");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert!(matches!(
            camera.render_sequence(&traces, &mut rng),
            Err(CameraError::TooManyFrames { .. })
        ));
        assert!(matches!(
            camera.render_frame(f64::NAN, 0.0, &mut rng),
            Err(CameraError::NonFiniteDisplacement {
                which: "u_left",
                ..
            })
        ));
    }
}
