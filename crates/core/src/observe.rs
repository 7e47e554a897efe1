//! Observables, defined once and applied alike to simulated and measured data (docs/model.md,
//! "Observables").
//!
//! Everything here works on uniformly sampled series (`t_j = t0 + j dt`), so the same
//! sampling operator applies to a simulation sampled at the camera's frame rate and to a
//! measurement: the sampling bias of a peak cancels instead of biasing the fit.
//!
//! - **Incident pulse** at a contact: the first force pulse to pass ([`incident_pulse`]):
//!   the first local maximum that reaches `min_peak_fraction` of the largest value in
//!   its window and stands out by at least `prominence` of its height above its *base* —
//!   the higher of the lowest values on either side within its window, before the series
//!   rises above the peak again (a topographic prominence bounded by the window).
//!   Shoulders and noise bumps fail that test. **The rule is local** ([`local`], docs/model.md
//!   "What a recording is"): everything it reads lies within `pulse_window` rises of the
//!   peak, so a record extended or cut outside that window gives the same pulse to the
//!   bit, and a pulse whose window the record cuts is not measured.
//! - **Arrival time**: centre of the pulse's full width at half maximum (the paper's
//!   choice), measured above the base: the classic FWHM when the force returns to zero
//!   between pulses, the width above the plateau when the chain stays compressed between
//!   the incident pulse and the wall reflection (PTFE). Each crossing is first found by
//!   linear interpolation between the two samples that bracket the half level, walking
//!   out from the peak (the paper's operator), then refined by the weighted straight line
//!   through the samples within `crossing_fit_half_width` of it, on its side of the peak
//!   (`refined_crossing`).
//!   Walking out from the peak stops at the *innermost* of the crossings that noise makes
//!   on a shallow flank, so the bracketing crossing is biased towards the peak, most on
//!   the long falling flank of a broad, damped pulse: on the PTFE reference it made the
//!   arrivals early down the chain and took E 0.6 posterior sd high and alpha 0.75 low
//!   (40 virtual experiments, studies/observables/README.md); the line averages the
//!   flank's noise instead. The result is continuous in the data. A pulse whose
//!   force never falls to half of its peak before the next rise is marked `merged`
//!   (information only).
//! - **Peak force**: the vertex value of a weighted least-squares parabola through the
//!   pulse's largest sample, its two neighbours and the samples within
//!   [`PEAK_FIT_MAX_HALF_WIDTH`] of it that rise above `peak_fit_level` of it (weights
//!   ramping from 0 at that level to 1 at the top, so the estimate is continuous). The paper takes the largest sample
//!   (`peak_fit_level = 1`); with camera noise the largest of several noisy samples near
//!   the top is biased high by a good fraction of its own sd, and the bias grows down a
//!   damped chain as the peaks fall (it took alpha 1 % low on the PTFE reference). A
//!   least-squares fit is linear in the samples, so noise averages out instead of being
//!   selected. Like the largest sample, the fit is biased when the pulse is coarsely
//!   sampled; the same operator applied to the simulation at the camera's frame times
//!   reproduces that bias. The half-maximum level of the arrival time uses this peak.
//! - **Wave speed**: least-squares slope of contact position against arrival time over a
//!   range of contacts ([`wave_speed`]).
//! - **Peak displacement** of a bead and its time: the largest sample refined by a
//!   least-squares parabola as for peak forces ([`peak_parabolic`]); it counts only when
//!   the series falls below `DEFAULT_PEAK_FIT_LEVEL` of the peak (above the series'
//!   minimum) on both sides within the record ([`peak_interior`]): a bead still moving
//!   when the record ends has its "peak" at or near the record's end, set by the record
//!   length and by which noisy sample happens to be largest, not by the motion. The
//!   reduction of measured traces applies that test; the forward model takes the peak of
//!   every bead it is asked for, so a peak the data show is always predicted.

use serde::{Deserialize, Serialize};

pub mod local;

/// `[observables]` settings of a setup file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservableSettings {
    /// Contacts `[first, last]` (1-based, inclusive) used for the wave-speed fit. Default
    /// (`None`): from `round(0.1 N)` (at least 1) to `N - round(0.1 N)`, which leaves out
    /// the striker's formation zone and the wall.
    pub wave_speed_contacts: Option<[usize; 2]>,
    /// A pulse peak must reach this fraction of the series' largest value. Default 0.02
    /// (low, because near the wall the reflection can be many times the incident pulse).
    pub min_peak_fraction: f64,
    /// Smallest prominence of a pulse, relative to its peak. Default 0.2.
    pub prominence: f64,
    /// Samples at or above this fraction of the largest one (above the pulse's base)
    /// enter the peak-force parabola (module docs); 1 takes the largest sample itself,
    /// the paper's operator. Default 0.8.
    pub peak_fit_level: f64,
    /// Half-width, in samples, of the weighted straight line that refines each
    /// half-maximum crossing of the arrival time (module docs); 0 keeps the linear
    /// interpolation between the two samples that bracket the crossing, the paper's
    /// operator. Default 3 ([`DEFAULT_CROSSING_FIT_HALF_WIDTH`]).
    pub crossing_fit_half_width: f64,
    /// Half-width of a pulse's window, in units of its rise (the time from the rising
    /// crossing of half its peak to the peak): everything the pulse rule reads lies in
    /// `[t_peak - W, t_peak + W]`, `W` this many rises ([`local`]). Default 4
    /// ([`local::DEFAULT_PULSE_WINDOW`]).
    pub pulse_window: f64,
    /// Measured displacements are this factor times the true ones: the pixel size's
    /// relative error (eq. 2 converts pixels with the calibrated pixel size). The
    /// predictions of what a camera measures scale with it ([`scale_measured`]). Default 1.
    /// No dataset can reveal it: a factor `c` is exactly equivalent to a striker `c`
    /// times faster and an `E` divided by `sqrt(c)` (displacements scale as
    /// `V^(4/5) A^(-2/5)`, times as `V^(-1/5) A^(-2/5)`; docs/model.md, "The scaling
    /// symmetry"), so a study gives it a prior (`observables.displacement_scale`, a
    /// systematic parameter) and the fit reports its share of each interval. Written to
    /// a setup file only when it is not 1.
    #[serde(skip_serializing_if = "is_unit")]
    pub displacement_scale: f64,
}

fn is_unit(x: &f64) -> bool {
    *x == 1.0
}

/// A camera-measured observable of a motion whose displacements are measured `scale`
/// times their true size ([`ObservableSettings::displacement_scale`]): a peak force,
/// `A_nom delta^(3/2)` of the measured approach (eq. 4), by `scale^(3/2)`, a peak
/// displacement by `scale`; times (arrivals, times to peak) and the wave speed are
/// unchanged (a FWHM centre and an argmax do not move when a series is scaled, and the
/// operator's thresholds are relative).
pub fn scale_measured(kind: crate::dataset::ObservationKind, value: f64, scale: f64) -> f64 {
    use crate::dataset::ObservationKind as K;
    if scale == 1.0 {
        return value;
    }
    match kind {
        K::PeakForce => value * scale * scale.sqrt(),
        K::PeakDisplacement => value * scale,
        K::ArrivalTime | K::TimeToPeak | K::WaveSpeed => value,
    }
}

/// Default of [`ObservableSettings::peak_fit_level`], also used for peak displacements.
pub const DEFAULT_PEAK_FIT_LEVEL: f64 = 0.8;

/// Default of [`ObservableSettings::crossing_fit_half_width`], in samples. Chosen by a
/// calibration study of the observables (studies/observables/README.md): over 40
/// independent PTFE virtual experiments the fitted E, alpha and striker speed are biased
/// by +0.54, -0.76 and -0.56 posterior sd with the bracketing interpolation (0), and by
/// -0.15, -0.06 and -0.01 (each +-0.10) with 3; on steel it changes nothing (E and alpha
/// stay about 0.5 sd low, a bias whose cause is elsewhere: see that README).
pub const DEFAULT_CROSSING_FIT_HALF_WIDTH: f64 = 3.0;

/// Most samples on each side of the largest one in the peak-force parabola.
pub const PEAK_FIT_MAX_HALF_WIDTH: usize = 6;

impl Default for ObservableSettings {
    fn default() -> Self {
        ObservableSettings {
            wave_speed_contacts: None,
            min_peak_fraction: 0.02,
            prominence: 0.2,
            peak_fit_level: DEFAULT_PEAK_FIT_LEVEL,
            crossing_fit_half_width: DEFAULT_CROSSING_FIT_HALF_WIDTH,
            pulse_window: local::DEFAULT_PULSE_WINDOW,
            displacement_scale: 1.0,
        }
    }
}

impl ObservableSettings {
    /// Checks the settings for a chain of `n` beads; on error returns (key, value, reason).
    pub fn validate(&self, n: usize) -> Result<(), (String, String, String)> {
        if let Some([a, b]) = self.wave_speed_contacts {
            if a < 1 || b > n || b <= a {
                return Err((
                    "wave_speed_contacts".into(),
                    format!("[{a}, {b}]"),
                    format!("need 1 <= first < last <= {n}"),
                ));
            }
        }
        if !(self.peak_fit_level > 0.0 && self.peak_fit_level <= 1.0) {
            return Err((
                "peak_fit_level".into(),
                format!("{}", self.peak_fit_level),
                "must lie in (0, 1]".into(),
            ));
        }
        let c = self.displacement_scale;
        if !(c.is_finite() && c > 0.5 && c < 2.0) {
            return Err((
                "displacement_scale".into(),
                format!("{c}"),
                "must lie in (0.5, 2): a factor on measured displacements near 1".into(),
            ));
        }
        let h = self.crossing_fit_half_width;
        if !(h.is_finite() && (h == 0.0 || (1.0..=20.0).contains(&h))) {
            return Err((
                "crossing_fit_half_width".into(),
                format!("{h}"),
                "must be 0 (no refinement) or lie in [1, 20] samples".into(),
            ));
        }
        let w = self.pulse_window;
        if !(w.is_finite() && (2.0..=50.0).contains(&w)) {
            return Err((
                "pulse_window".into(),
                format!("{w}"),
                "must lie in [2, 50] rises of the pulse".into(),
            ));
        }
        for (k, x) in [
            ("min_peak_fraction", self.min_peak_fraction),
            ("prominence", self.prominence),
        ] {
            if !(x.is_finite() && x > 0.0 && x < 1.0) {
                return Err((k.into(), format!("{x}"), "must lie in (0, 1)".into()));
            }
        }
        Ok(())
    }

    /// The wave-speed contact range `[first, last]` (1-based) for a chain of `n` beads.
    pub fn wave_speed_range(&self, n: usize) -> [usize; 2] {
        self.wave_speed_contacts.unwrap_or_else(|| {
            let m = ((0.1 * n as f64).round() as usize).max(1);
            let last = n.saturating_sub(m).max(m + 1).min(n);
            [m.min(last.saturating_sub(1)).max(1), last]
        })
    }
}

/// A uniformly sampled series.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// First sample time, s.
    pub t0: f64,
    /// Sampling interval, s.
    pub dt: f64,
    /// Values.
    pub values: &'a [f64],
}

impl Series<'_> {
    #[inline]
    fn time(&self, j: f64) -> f64 {
        self.t0 + j * self.dt
    }
}

/// The incident pulse found in a force series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pulse {
    /// Index of the peak sample.
    pub peak_index: usize,
    /// Time of the peak sample, s.
    pub peak_time: f64,
    /// Peak value (largest sample of the pulse).
    pub peak: f64,
    /// Rising half-maximum crossing, s.
    pub left_half: f64,
    /// Falling half-maximum crossing, s.
    pub right_half: f64,
    /// Arrival time: centre of the full width at half maximum, s.
    pub arrival_time: f64,
    /// The force does not fall to half the peak before the next rise (or the end).
    pub merged: bool,
    /// A larger pulse rises above this one's peak within its window (the wall's
    /// reflection close behind the incident pulse, say).
    #[serde(default)]
    pub overlapped: bool,
}

/// Finds the incident pulse of a force series (see the module docs for the rule).
///
/// ```
/// use beadfit_core::observe::{incident_pulse, ObservableSettings, Series};
/// // A symmetric pulse centred at t = 5 s on a 1 s grid, then a larger one.
/// let f = [0.0, 0.0, 1.0, 3.0, 6.0, 8.0, 6.0, 3.0, 1.0, 0.0, 5.0, 12.0, 5.0, 0.0];
/// let p = incident_pulse(Series { t0: 0.0, dt: 1.0, values: &f }, &ObservableSettings::default()).unwrap();
/// assert_eq!(p.peak, 8.0);
/// assert!((p.arrival_time - 5.0).abs() < 1e-12);
/// assert!(!p.merged);
/// ```
pub fn incident_pulse(s: Series, settings: &ObservableSettings) -> Option<Pulse> {
    incident_pulse_above(s, settings, 0.0)
}

/// [`incident_pulse`] with an absolute floor on the peak and on its prominence as well
/// (for measured data: a multiple of the force noise, so noise spikes before the pulse,
/// or noise bumps on a rising flank, are not taken for it).
pub fn incident_pulse_above(s: Series, settings: &ObservableSettings, floor: f64) -> Option<Pulse> {
    incident_pulse_with(s, settings, floor, |_| floor)
}

/// [`incident_pulse`] with an absolute floor on the peak and a peak-dependent floor on
/// its prominence, `min_prominence(peak)` (for measured data: a multiple of the force
/// noise at that force level, which grows with the force for a Hertz contact).
pub fn incident_pulse_with(
    s: Series,
    settings: &ObservableSettings,
    floor: f64,
    min_prominence: impl Fn(f64) -> f64,
) -> Option<Pulse> {
    local::incident_pulse_outcome(s, settings, settings.pulse_window, floor, min_prominence).ok()
}

/// Accumulators of the scans below. Minimum and maximum are exact in any order, so the
/// lanes change only the speed (the loops vectorize), not the result.
const SCAN_LANES: usize = 8;

/// The largest finite value of `f`; `-inf` when there is none (NaN and infinities are
/// skipped).
fn finite_max(f: &[f64]) -> f64 {
    let pick = |a: f64, x: f64| if x.is_finite() && x > a { x } else { a };
    let mut acc = [f64::NEG_INFINITY; SCAN_LANES];
    let chunks = f.chunks_exact(SCAN_LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a = pick(*a, x);
        }
    }
    rest.iter()
        .fold(acc.into_iter().fold(f64::NEG_INFINITY, pick), |a, &x| {
            pick(a, x)
        })
}

/// A half-maximum crossing refined by a straight line (module docs, "Arrival time").
///
/// `x` is the crossing (fractional sample index) found by linear interpolation between
/// the two samples that bracket `level`, walking out from the peak at `x_peak`. The
/// weighted least-squares line `y - level = a + b (j - x)` through the samples `j` with
/// triangular weights `w_j = max(0, 1 - |j - x| / h_e)` meets the level at `x - a / b`;
/// the half-width `h_e = min(h, |x_peak - x|)` keeps the line on the crossing's flank.
/// Weights are continuous in `x` and `x_peak`, so the estimate is continuous in the data:
/// when `h_e` shrinks to the bracketing pair the line through them is the bracketing
/// interpolation itself. `None` (keep `x`) when `h = 0`, fewer than two samples carry
/// weight, the line is flat or slopes the wrong way for the flank, or its crossing
/// leaves the window.
///
/// With `rest_before`, samples before the record's start read as 0 (a record that starts
/// at rest, [`local`]), else the line uses recorded samples only.
fn refined_crossing_padded(
    f: &[f64],
    x: f64,
    level: f64,
    x_peak: f64,
    h: f64,
    rest_before: bool,
) -> Option<f64> {
    let h = h.min((x_peak - x).abs());
    if h.is_nan() || h <= 0.0 {
        return None;
    }
    let rising = x < x_peak;
    let first = (x - h).ceil() as i64;
    let j0 = if rest_before { first } else { first.max(0) };
    let j1 = ((x + h).floor() as i64).min(f.len() as i64 - 1);
    let (mut s0, mut s1, mut s2, mut t0, mut t1) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for j in j0..=j1 {
        let v = if j < 0 { 0.0 } else { f[j as usize] };
        let d = j as f64 - x;
        let w = 1.0 - d.abs() / h;
        if w <= 0.0 {
            continue;
        }
        if !v.is_finite() {
            return None;
        }
        s0 += w;
        s1 += w * d;
        s2 += w * d * d;
        t0 += w * (v - level);
        t1 += w * d * (v - level);
    }
    let det = s0 * s2 - s1 * s1;
    if det.is_nan() || det <= 1e-9 * s0 * s0 {
        return None;
    }
    let b = (s0 * t1 - s1 * t0) / det;
    let a = (t0 - b * s1) / s0;
    if !((rising && b > 0.0) || (!rising && b < 0.0)) {
        return None;
    }
    let d = -a / b;
    (d.abs() <= h).then_some(x + d)
}

/// Whether the incident pulse of a series of contact forces is final: [`incident_pulse`]
/// finds it, and finds the same pulse (same peak, arrival, flag) in every continuation of
/// the series. Used to stop a simulation early once every pulse it must deliver is
/// complete (see the model's `simulate::simulate_forces_for`).
///
/// The rule is local ([`local`]): once it finds a pulse it has read every sample it will
/// ever read (the first qualifying candidate's window and those before it), and a longer
/// record holds the same samples there; and the one global test, eligibility against
/// `min_peak_fraction` of the record's largest value, cannot drop it when the future
/// forces stay below `future_max` and its peak sample is at least `min_peak_fraction`
/// of that. So such a pulse found is final.
pub fn incident_pulse_is_final(s: Series, settings: &ObservableSettings, future_max: f64) -> bool {
    incident_pulse(s, settings).is_some_and(|p| {
        future_max.is_finite() && s.values[p.peak_index] >= settings.min_peak_fraction * future_max
    })
}

/// Peak of the pulse whose largest sample is `f[p]` above `base` (module docs):
/// `f[p] + g (v - f[p])`, where `v` is the vertex value of the weighted least-squares
/// parabola through the contiguous samples around `p` above
/// `cut = base + level (f[p] - base)` (about [`PEAK_FIT_MAX_HALF_WIDTH`] on each
/// side), each sample weighted by `w_j = (f_j - cut) / (f[p] - cut)` clamped to
/// `[0, 1]` times a taper of the window's edge (one sample wide, centred
/// `PEAK_FIT_MAX_HALF_WIDTH + 1/2` from the three-sample vertex), and `g = clamp((sum w - 3) / 2, 0, 1)` blends from the largest sample (a
/// narrow pulse: the fit would interpolate three samples and jump whenever the largest
/// sample moves to a neighbour) to the fit (a broad top of five or more samples' weight,
/// where noise averages out). Samples enter with vanishing weight, at the cut and at the
/// window's edge, so the estimate is continuous in the data: a least-squares objective
/// with jumps stalls a Gauss-Newton step, and a jump between the two points of a
/// finite-difference Jacobian column shrinks the Laplace interval (before the taper,
/// 2 of 20 noisy PTFE fits had alpha's sd 2-5 times too small).
fn fitted_peak(f: &[f64], p: usize, base: f64, level: f64) -> f64 {
    fitted_vertex(f, p, base, level).map_or(f[p], |(_, v, g)| f[p] + g * (v - f[p]))
}

/// The fit of [`fitted_peak`] as (offset of the vertex from `p` in samples, vertex
/// value, blend `g`); `None` when `g = 0`, `level >= 1`, at the series' ends, with
/// non-finite samples near the peak, or when the fit is not a maximum within its window.
fn fitted_vertex(f: &[f64], p: usize, base: f64, level: f64) -> Option<(f64, f64, f64)> {
    let fp = f[p];
    if level >= 1.0 || p == 0 || p + 1 >= f.len() {
        return None;
    }
    let cut = base + level * (fp - base);
    let span = fp - cut;
    // The window's edge tapers over one sample around PEAK_FIT_MAX_HALF_WIDTH from the
    // three-sample vertex `xc` (continuous where the largest sample moves to a
    // neighbour), so samples enter and leave the window with vanishing weight.
    let xc = p as f64 + parabola_vertex(f, p).unwrap_or(0.0);
    let reach = PEAK_FIT_MAX_HALF_WIDTH as f64 + 0.5;
    let weight = |j: usize| {
        let v = f[j];
        if span > 0.0 && v.is_finite() {
            ((v - cut) / span).clamp(0.0, 1.0) * (reach - (j as f64 - xc).abs()).clamp(0.0, 1.0)
        } else {
            0.0
        }
    };
    // The contiguous run around p of samples above the cut (a later hump is not this
    // pulse's top), within the window.
    let mut lo = p;
    while lo > 0 && weight(lo - 1) > 0.0 {
        lo -= 1;
    }
    let mut hi = p;
    while hi + 1 < f.len() && weight(hi + 1) > 0.0 {
        hi += 1;
    }
    let total: f64 = (lo..=hi).map(weight).sum();
    let g = ((total - 3.0) / 2.0).clamp(0.0, 1.0);
    if g.is_nan() || g <= 0.0 {
        return None;
    }
    // Weighted least squares in x = j - p, y = f - fp (centred, for digits): normal
    // equations of y = a + b x + c x^2.
    let (mut s0, mut s1, mut s2, mut s3, mut s4) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut t0, mut t1, mut t2) = (0.0, 0.0, 0.0);
    for (j, &v) in f.iter().enumerate().take(hi + 1).skip(lo) {
        if !v.is_finite() {
            return None;
        }
        let w = weight(j);
        let x = j as f64 - p as f64;
        let y = v - fp;
        let x2 = x * x;
        s0 += w;
        s1 += w * x;
        s2 += w * x2;
        s3 += w * x2 * x;
        s4 += w * x2 * x2;
        t0 += w * y;
        t1 += w * x * y;
        t2 += w * x2 * y;
    }
    let m = nalgebra::Matrix3::new(s0, s1, s2, s1, s2, s3, s2, s3, s4);
    let coef = m.lu().solve(&nalgebra::Vector3::new(t0, t1, t2))?;
    let (a, b, c) = (coef[0], coef[1], coef[2]);
    if c.is_nan() || c >= 0.0 {
        return None;
    }
    let xv = -b / (2.0 * c);
    if !(xv >= lo as f64 - p as f64 && xv <= (hi - p) as f64) {
        return None;
    }
    let v = fp + a + b * xv + c * xv * xv;
    v.is_finite().then_some((xv, v, g))
}

/// Offset (in samples, within +-0.5) of the vertex of the parabola through samples
/// `p - 1, p, p + 1`, when they form a maximum.
fn parabola_vertex(f: &[f64], p: usize) -> Option<f64> {
    if p == 0 || p + 1 >= f.len() {
        return None;
    }
    let (a, b, c) = (f[p - 1], f[p], f[p + 1]);
    let denom = a - 2.0 * b + c;
    if denom.is_nan() || denom >= 0.0 {
        return None;
    }
    Some((0.5 * (a - c) / denom).clamp(-0.5, 0.5))
}

/// The peak of a series and its time: the vertex of the parabola through the largest
/// sample and its two neighbours, blended into the weighted least-squares fit of the
/// samples near the top above [`DEFAULT_PEAK_FIT_LEVEL`] of it (above the series'
/// minimum) as for peak forces (module docs): on a broad top noise averages out instead
/// of being selected. `None` for an empty or all-NaN series.
pub fn peak_parabolic(s: Series) -> Option<(f64, f64)> {
    let f = s.values;
    let (mut jm, mut fm) = (None, f64::NEG_INFINITY);
    for (j, &x) in f.iter().enumerate() {
        if x.is_finite() && x > fm {
            fm = x;
            jm = Some(j);
        }
    }
    let j = jm?;
    let base = f
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::INFINITY, f64::min);
    let fit = fitted_vertex(f, j, base, DEFAULT_PEAK_FIT_LEVEL);
    let (v3, x3) = match parabola_vertex(f, j) {
        Some(off) if f[j - 1].is_finite() && f[j + 1].is_finite() => {
            let (a, c) = (f[j - 1], f[j + 1]);
            (fm - 0.25 * (a - c) * off, off)
        }
        _ => (fm, 0.0),
    };
    // Blend from the three-sample parabola to the broad-top fit as for peak forces.
    let (v, x) = match fit {
        Some((xv, vv, g)) => (v3 + g * (vv - v3), x3 + g * (xv - x3)),
        None => (v3, x3),
    };
    Some((v, s.time(j as f64 + x)))
}

/// [`peak_parabolic`] of a series that falls below [`DEFAULT_PEAK_FIT_LEVEL`] of its
/// largest sample (above its minimum) on both sides of it; `None` otherwise (see the
/// module docs).
pub fn peak_interior(s: Series) -> Option<(f64, f64)> {
    let f = s.values;
    let (j, fp) = f
        .iter()
        .copied()
        .enumerate()
        .filter(|x| x.1.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    let base = f
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::INFINITY, f64::min);
    let cut = base + DEFAULT_PEAK_FIT_LEVEL * (fp - base);
    let below = |x: &f64| *x < cut;
    if !(f[..j].iter().any(below) && f[j + 1..].iter().any(below)) {
        return None;
    }
    peak_parabolic(s)
}

/// One contact's incident-pulse observables.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactObservation {
    /// Contact number (1-based; contact N is the wall).
    pub contact: usize,
    /// Arrival time (FWHM centre), s.
    pub arrival_time: f64,
    /// Peak force, N.
    pub peak_force: f64,
    /// The pulse merged with the next one (see [`incident_pulse`]).
    pub merged: bool,
}

/// Incident-pulse observables of every contact whose pulse is found. `forces[k]` is the
/// series of contact k + 1.
pub fn contact_observations(
    t0: f64,
    dt: f64,
    forces: &[Vec<f64>],
    settings: &ObservableSettings,
) -> Vec<ContactObservation> {
    forces
        .iter()
        .enumerate()
        .filter_map(|(k, f)| {
            incident_pulse(Series { t0, dt, values: f }, settings).map(|p| ContactObservation {
                contact: k + 1,
                arrival_time: p.arrival_time,
                peak_force: p.peak,
                merged: p.merged,
            })
        })
        .collect()
}

/// A least-squares wave-speed fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WaveSpeedFit {
    /// Slope of position against arrival time, m/s.
    pub speed: f64,
    /// First and last contact used (1-based, inclusive).
    pub contacts: [usize; 2],
    /// Number of contacts with an arrival inside the range.
    pub points: usize,
    /// Standard error of the slope from the fit residuals, m/s (NaN with 2 points).
    pub speed_se: f64,
}

/// The wave-speed observable, the same on measured and simulated data: [`wave_speed`]
/// of the found contacts whose pulse did not merge with the next one (a merged pulse's
/// arrival is the centre of a width that spans two pulses), over `range`. Data and model
/// must leave out the same contacts, so both sides call this.
pub fn wave_speed_observable(
    contacts: &[Option<ContactObservation>],
    positions: &[f64],
    range: [usize; 2],
) -> Option<WaveSpeedFit> {
    let found: Vec<ContactObservation> = contacts
        .iter()
        .flatten()
        .filter(|c| !c.merged)
        .copied()
        .collect();
    wave_speed(&found, positions, range)
}

/// Least-squares slope of contact position against arrival time over contacts
/// `range = [first, last]` (1-based, inclusive). `positions[k]` is contact k+1's position.
/// Returns `None` with fewer than two arrivals in range.
pub fn wave_speed(
    observations: &[ContactObservation],
    positions: &[f64],
    range: [usize; 2],
) -> Option<WaveSpeedFit> {
    let pts: Vec<(f64, f64)> = observations
        .iter()
        .filter(|o| o.contact >= range[0] && o.contact <= range[1] && o.contact <= positions.len())
        .map(|o| (o.arrival_time, positions[o.contact - 1]))
        .collect();
    let m = pts.len();
    if m < 2 {
        return None;
    }
    let tm = pts.iter().map(|p| p.0).sum::<f64>() / m as f64;
    let xm = pts.iter().map(|p| p.1).sum::<f64>() / m as f64;
    let stt: f64 = pts.iter().map(|p| (p.0 - tm).powi(2)).sum();
    let stx: f64 = pts.iter().map(|p| (p.0 - tm) * (p.1 - xm)).sum();
    if stt.is_nan() || stt <= 0.0 {
        return None;
    }
    let speed = stx / stt;
    let speed_se = if m > 2 {
        let ssr: f64 = pts
            .iter()
            .map(|p| (p.1 - xm - speed * (p.0 - tm)).powi(2))
            .sum();
        (ssr / (m - 2) as f64 / stt).sqrt()
    } else {
        f64::NAN
    };
    Some(WaveSpeedFit {
        speed,
        contacts: range,
        points: m,
        speed_se,
    })
}

/// Nesterenko's long-wave solitary-wave speed for a uniform chain (docs/model.md; paper eq. 8):
/// `V = (16/25)^(1/5) (2R) (v A^2 / m^2)^(1/5)`, with `v` the particle velocity
/// (0.682 V_s for a striker identical to the beads), `A` the bead-bead Hertz coefficient
/// and `m` the bead mass.
pub fn nesterenko_speed(radius: f64, hertz: f64, mass: f64, particle_velocity: f64) -> f64 {
    (16.0f64 / 25.0).powf(0.2)
        * 2.0
        * radius
        * (particle_velocity * hertz * hertz / (mass * mass)).powf(0.2)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_lane_maximum_equals_the_sample_by_sample_maximum() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for case in 0..3000 {
            let n = rng.random_range(0..40);
            let f: Vec<f64> = (0..n)
                .map(|_| match rng.random_range(0..20) {
                    0 => f64::NAN,
                    1 => f64::INFINITY,
                    2 => 0.0,
                    _ => rng.random_range(-1.0..3.0_f64).round() * 0.5,
                })
                .collect();
            let naive_max = f
                .iter()
                .copied()
                .filter(|x| x.is_finite())
                .fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(super::finite_max(&f), naive_max, "case {case}: {f:?}");
        }
    }

    use super::*;
    use approx::assert_relative_eq;

    /// A PTFE-like pulse: 1 - ((t - 50.3) / 18)^2 clipped at 0, on a unit grid, and the
    /// contact open until its window ends.
    fn broad_pulse() -> Vec<f64> {
        (0..140)
            .map(|j| (1.0 - ((j as f64 - 50.3) / 18.0).powi(2)).max(0.0))
            .collect()
    }

    #[test]
    fn the_fitted_peak_is_exact_on_a_parabola_and_averages_noise_out() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let f = broad_pulse();
        let s = ObservableSettings::default();
        let p = incident_pulse(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &f,
            },
            &s,
        )
        .unwrap();
        assert_relative_eq!(p.peak, 1.0, epsilon = 1e-12);
        let paper = ObservableSettings {
            peak_fit_level: 1.0,
            ..s
        };
        // Noise of sd 0.01: the largest sample is biased high by a good part of an sd,
        // the fitted peak is not (mean over 2000 seeded replicas).
        let noise = Normal::new(0.0, 0.01).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut fit, mut max) = (0.0, 0.0);
        let m = 2000;
        for _ in 0..m {
            // A Hertz force of a noisy overlap: zero while the contact is open.
            let g: Vec<f64> = f
                .iter()
                .map(|x| (x + noise.sample(&mut rng)).max(0.0))
                .collect();
            let series = Series {
                t0: 0.0,
                dt: 1.0,
                values: &g,
            };
            // A floor of 5 noise sds, as for measured data (reduce).
            fit += incident_pulse_above(series, &s, 0.05).unwrap().peak - 1.0;
            max += incident_pulse_above(series, &paper, 0.05).unwrap().peak - 1.0;
        }
        let (fit, max) = (fit / m as f64, max / m as f64);
        assert!(max > 0.005, "largest-sample bias {max}");
        assert!(fit.abs() < 0.001, "fitted-peak bias {fit}");
    }

    /// A damped pulse as PTFE's down the chain: `(x / 20)^2 exp(2 (1 - x / 20))` from
    /// `x = j - 30.3 = 0`, peak 1 at `x = 20`; the rise to half takes about 14 samples,
    /// the fall to half about 28.
    fn skewed_pulse() -> Vec<f64> {
        (0..400)
            .map(|j| {
                let x = (j as f64 - 30.3).max(0.0) / 20.0;
                x * x * (2.0 * (1.0 - x)).exp()
            })
            .collect()
    }

    #[test]
    fn a_refined_crossing_is_exact_on_straight_flanks() {
        // Trapezoid: rises linearly 10 -> 30, flat to 40, falls linearly 40 -> 80; half
        // crossings at 20.25 + 0.3 and 60 + 0.3 (a sub-sample shift of 0.3).
        let f: Vec<f64> = (0..130)
            .map(|j| {
                let x = j as f64 - 0.3;
                if !(10.0..=80.0).contains(&x) {
                    0.0
                } else if x < 30.0 {
                    (x - 10.0) / 20.0
                } else if x <= 40.0 {
                    1.0
                } else {
                    (80.0 - x) / 40.0
                }
            })
            .collect();
        for h in [0.0, 3.0, 6.0] {
            let s = ObservableSettings {
                crossing_fit_half_width: h,
                peak_fit_level: 1.0,
                ..ObservableSettings::default()
            };
            let series = Series {
                t0: 0.0,
                dt: 1.0,
                values: &f,
            };
            let p = incident_pulse(series, &s).unwrap();
            assert_relative_eq!(p.left_half, 20.3, epsilon = 1e-9);
            assert_relative_eq!(p.right_half, 60.3, epsilon = 1e-9);
        }
    }

    #[test]
    fn the_refined_crossing_removes_the_bias_of_the_innermost_crossing() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let f = skewed_pulse();
        let noise = Normal::new(0.0, 0.02).unwrap();
        let bias = |h: f64| {
            let s = ObservableSettings {
                crossing_fit_half_width: h,
                ..ObservableSettings::default()
            };
            let at = |g: &[f64]| {
                incident_pulse_above(
                    Series {
                        t0: 0.0,
                        dt: 1.0,
                        values: g,
                    },
                    &s,
                    0.1,
                )
                .unwrap()
                .arrival_time
            };
            let clean = at(&f);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let m = 16000;
            let mut sum = 0.0;
            let mut sum2 = 0.0;
            for _ in 0..m {
                // A Hertz force of a noisy overlap: zero while the contact is open.
                let g: Vec<f64> = f
                    .iter()
                    .map(|x| (x + noise.sample(&mut rng)).max(0.0))
                    .collect();
                let e = at(&g) - clean;
                sum += e;
                sum2 += e * e;
            }
            let mean = sum / m as f64;
            (
                mean,
                (sum2 / m as f64 - mean * mean).sqrt() / (m as f64).sqrt(),
            )
        };
        let (b0, se0) = bias(0.0);
        let (b3, se3) = bias(DEFAULT_CROSSING_FIT_HALF_WIDTH);
        // Noise of 2 % of the peak, 16000 seeded replicas: the bracketing crossing stops at
        // the innermost noisy crossing of the long falling flank, so the arrival is early
        // by many of its standard errors (measured -0.041 +- 0.005 samples) ...
        assert!(b0 < -5.0 * se0, "bracketing bias {b0} +- {se0}");
        // ... and the line through the flank removes most of it (-0.011 +- 0.003).
        assert!(
            b3.abs() < 0.5 * b0.abs(),
            "refined bias {b3} +- {se3}, bracketing {b0} +- {se0}"
        );
    }

    #[test]
    fn a_series_still_rising_at_its_end_has_no_interior_peak() {
        let rising: Vec<f64> = (0..50).map(|j| 1.0 - (-(j as f64) / 10.0).exp()).collect();
        let s = Series {
            t0: 0.0,
            dt: 1.0,
            values: &rising,
        };
        assert!(peak_interior(s).is_none());
        assert!(peak_parabolic(s).is_some());
        let f = broad_pulse();
        let (v, t) = peak_interior(Series {
            t0: 0.0,
            dt: 1.0,
            values: &f,
        })
        .unwrap();
        assert_relative_eq!(v, 1.0, epsilon = 1e-12);
        assert_relative_eq!(t, 50.3, epsilon = 1e-9);
    }

    fn gaussian_pulses(dt: f64, n: usize, pulses: &[(f64, f64, f64)], floor: f64) -> Vec<f64> {
        (0..n)
            .map(|j| {
                let t = j as f64 * dt;
                floor
                    + pulses
                        .iter()
                        .map(|&(c, w, a)| a * (-0.5 * ((t - c) / w).powi(2)).exp())
                        .sum::<f64>()
            })
            .collect()
    }

    #[test]
    fn arrival_of_a_symmetric_pulse_is_its_centre_at_any_sampling_phase() {
        for phase in [0.0, 0.13, 0.5, 0.77] {
            let dt = 1.0;
            let c = 40.0 + phase;
            let f = gaussian_pulses(dt, 200, &[(c, 6.0, 10.0), (150.0, 6.0, 20.0)], 0.0);
            let p = incident_pulse(
                Series {
                    t0: 0.0,
                    dt,
                    values: &f,
                },
                &ObservableSettings::default(),
            )
            .unwrap();
            // Linear interpolation of a Gaussian flank: error far below a sample.
            assert!(
                (p.arrival_time - c).abs() < 0.02,
                "phase {phase}: {}",
                p.arrival_time
            );
            assert!(!p.merged);
            assert!(p.peak <= 10.0 && p.peak > 9.5);
        }
    }

    #[test]
    fn a_final_pulse_is_the_same_in_every_continuation_of_the_series() {
        use rand::{Rng, SeedableRng};
        let settings = ObservableSettings::default();
        // The incident pulse, then the contact opens.
        let head = broad_pulse();
        fn series(v: &[f64]) -> Series<'_> {
            Series {
                t0: 0.0,
                dt: 1.0,
                values: v,
            }
        }
        assert!(incident_pulse_is_final(series(&head), &settings, 40.0));
        // A continuation could make the pulse ineligible (a reflection 60 times it).
        assert!(!incident_pulse_is_final(series(&head), &settings, 60.0));
        let expected = incident_pulse(series(&head), &settings).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let mut f = head.clone();
            let len = rng.random_range(1..200);
            // Reflections up to 40 times the pulse (below 1 / min_peak_fraction), zeros,
            // noise-free plateaus and shoulders.
            let (centre, width) = (
                rng.random_range(0.0..len as f64),
                rng.random_range(1.0..30.0),
            );
            let height = rng.random_range(0.0..=40.0);
            let floor = if case % 3 == 0 {
                rng.random_range(0.0..1.0)
            } else {
                0.0
            };
            f.extend((0..len).map(|j| {
                let x = (j as f64 - centre) / width;
                (height * (-x * x).exp()).max(floor)
            }));
            assert_eq!(
                incident_pulse(series(&f), &settings),
                Some(expected),
                "continuation {case}"
            );
        }
        // Not final while the pulse's window is not in the record.
        for cut in [55, 66, 100] {
            assert!(!incident_pulse_is_final(
                series(&head[..cut]),
                &settings,
                40.0
            ));
        }
    }

    #[test]
    fn the_reflection_is_not_taken_for_the_incident_pulse_even_when_larger() {
        let f = gaussian_pulses(1.0, 300, &[(50.0, 5.0, 8.0), (120.0, 5.0, 30.0)], 0.0);
        let p = incident_pulse(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &f,
            },
            &ObservableSettings::default(),
        )
        .unwrap();
        assert_relative_eq!(p.arrival_time, 50.0, epsilon = 0.05);
    }

    #[test]
    fn a_pulse_on_a_compressed_plateau_is_merged_and_still_found() {
        // Incident pulse, then the chain stays compressed at 60 % of it until a larger
        // reflection arrives: the force never falls to half maximum in between.
        let mut f = gaussian_pulses(1.0, 300, &[(50.0, 5.0, 10.0), (150.0, 8.0, 14.0)], 0.0);
        for (j, x) in f.iter_mut().enumerate() {
            if j > 50 && j < 150 {
                *x = x.max(6.0);
            }
        }
        let p = incident_pulse(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &f,
            },
            &ObservableSettings::default(),
        )
        .unwrap();
        assert!(p.merged);
        assert!((p.arrival_time - 50.0).abs() < 0.6, "{}", p.arrival_time);
    }

    #[test]
    fn small_ripples_before_the_pulse_are_ignored() {
        let mut f = gaussian_pulses(1.0, 200, &[(80.0, 5.0, 10.0)], 0.0);
        let settings = ObservableSettings::default();
        fn series(f: &[f64]) -> Series<'_> {
            Series {
                t0: 0.0,
                dt: 1.0,
                values: f,
            }
        }
        let p = incident_pulse(series(&f), &settings).unwrap();
        assert_relative_eq!(p.arrival_time, 80.0, epsilon = 0.05);
        // A spike at rest, long before the pulse, is a pulse to the noise-free rule (the
        // threshold reads no sample outside a candidate's window) unless a noise floor
        // excludes it, as the reduction of measured traces sets one.
        f[10] = 0.5;
        assert_eq!(
            incident_pulse(series(&f), &settings).unwrap().peak_index,
            10
        );
        let p = incident_pulse_above(series(&f), &settings, 1.0).unwrap();
        assert_relative_eq!(p.arrival_time, 80.0, epsilon = 0.05);
    }

    #[test]
    fn a_shoulder_on_the_rising_flank_is_not_a_peak() {
        let mut f = gaussian_pulses(1.0, 200, &[(80.0, 6.0, 10.0)], 0.0);
        // Make a tiny local max on the rising flank at j = 74.
        f[74] = f[75] + 0.01;
        let p = incident_pulse(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &f,
            },
            &ObservableSettings::default(),
        )
        .unwrap();
        assert_eq!(p.peak_index, 80);
    }

    #[test]
    fn parabolic_peak_recovers_a_parabola_exactly() {
        let f: Vec<f64> = (0..20).map(|j| 5.0 - (j as f64 - 7.3).powi(2)).collect();
        let (v, t) = peak_parabolic(Series {
            t0: 1.0,
            dt: 0.5,
            values: &f,
        })
        .unwrap();
        assert_relative_eq!(v, 5.0, epsilon = 1e-12);
        assert_relative_eq!(t, 1.0 + 0.5 * 7.3, epsilon = 1e-12);
    }

    #[test]
    fn wave_speed_of_a_linear_arrival_pattern() {
        let obs: Vec<ContactObservation> = (1..=20)
            .map(|k| ContactObservation {
                contact: k,
                arrival_time: 1e-4 + k as f64 * 0.02 / 700.0,
                peak_force: 1.0,
                merged: false,
            })
            .collect();
        let pos: Vec<f64> = (1..=20).map(|k| k as f64 * 0.02).collect();
        let fit = wave_speed(&obs, &pos, [3, 17]).unwrap();
        assert_relative_eq!(fit.speed, 700.0, max_relative = 1e-10);
        assert_eq!(fit.points, 15);
    }

    /// Data and model leave out the same contacts: a merged pulse's arrival (here far off
    /// the line) does not enter the wave-speed observable, and a missing contact is skipped.
    #[test]
    fn the_wave_speed_observable_leaves_out_merged_pulses() {
        let mut contacts: Vec<Option<ContactObservation>> = (1..=20)
            .map(|k| {
                Some(ContactObservation {
                    contact: k,
                    arrival_time: 1e-4 + k as f64 * 0.02 / 700.0,
                    peak_force: 1.0,
                    merged: false,
                })
            })
            .collect();
        contacts[9] = None;
        if let Some(c) = contacts[7].as_mut() {
            c.arrival_time += 2e-4;
            c.merged = true;
        }
        let pos: Vec<f64> = (1..=20).map(|k| k as f64 * 0.02).collect();
        let fit = wave_speed_observable(&contacts, &pos, [3, 17]).unwrap();
        assert_relative_eq!(fit.speed, 700.0, max_relative = 1e-10);
        assert_eq!(fit.points, 13);
        let all: Vec<ContactObservation> = contacts.iter().flatten().copied().collect();
        assert!((wave_speed(&all, &pos, [3, 17]).unwrap().speed - 700.0).abs() > 1.0);
    }

    #[test]
    fn default_wave_speed_range_for_the_reference_chain() {
        assert_eq!(ObservableSettings::default().wave_speed_range(47), [5, 42]);
        let r = ObservableSettings::default().wave_speed_range(3);
        assert!(r[0] >= 1 && r[1] <= 3 && r[0] < r[1]);
    }
}
