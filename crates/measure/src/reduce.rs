//! Data reduction: measured displacement traces to observations with uncertainties
//! (`beadfit observe TRACES.csv --setup SETUP.toml --out observations.csv`).
//!
//! For each contact whose two beads are measured (contact N, the wall, needs bead N only):
//! relative approach `delta = [u_n - u_{n+1}]_+` (paper eq. 3) and Hertz force
//! `F = A delta^(3/2)` (eq. 4) with the setup's nominal `A`; then the same observables as
//! the simulation ([`beadfit_core::observe`]): arrival time (FWHM centre), peak force, and for
//! each measured bead its peak displacement and time of peak. Velocities (for figures)
//! come from a Savitzky-Golay derivative ([`crate::smooth`]).
//!
//! **Uncertainty.** The displacement noise of each bead is estimated from the data: the
//! robust standard deviation of the second differences, `1.4826 MAD(d2 u) / sqrt(6)`
//! (white noise of sd s gives second differences of sd s sqrt(6); the motion's own
//! curvature contributes little at camera rates). A parametric bootstrap adds noise of
//! that size to the traces `bootstrap` times (seeded) and recomputes every observable.
//! What the replicas draw is the camera's noise as [`noise`] models it: neighbouring
//! filmed beads' errors correlated as their second differences are, each frame's draw
//! keyed by the frame (common random numbers: a record extended or cut keeps every
//! other frame's replicas), and, where the traces are displacements from a reference
//! (eq. 1, `u(t) = x(t) - x(t0)`; read from the traces, `reference_frames`), each
//! replica measured from its own reference: the reference's noise is then an offset
//! common to every sample of a bead, which the second differences do not see and which
//! moves a displacement peak by its full size (on the virtual nylon experiment in the
//! paper's protocol, peak displacements scattered 1.7 times their white-noise sigmas
//! without it);
//! an observation whose replicas jump to another pulse or peak, or lose it, in more than
//! [`UNSTABLE_FRACTION`] of them is left out and reported ([`Reduced::unstable`]), and
//! the few jumped replicas of the others are left out of their sigma;
//! the observation's sigma is the bootstrap standard deviation combined in quadrature
//! with a floor per kind (the sampling and model error a noise-free trace still has).
//!
//! **Bias correction.** Noise biases nonlinear observables: the largest of noisy samples
//! sits above the largest of the true ones, and a noisy half-maximum level moves a
//! pulse's FWHM centre. The forward model sees noise-free samples, so the bias would go
//! straight into the parameters (on the PTFE reference, alpha came out 1 % low, outside
//! its interval). The bootstrap estimates the bias as the shift of its replicas from the
//! data's value (Efron & Tibshirani, *An Introduction to the Bootstrap*, 1993, sec. 10.6)
//! and the corrected value is `2 value - median(replicas)`. The median, not the mean:
//! a replica in which noise moves the detection to another pulse must not drag the
//! correction. The correction removes the bias to first order in the noise variance; a
//! bias linear in the noise sd is removed in part (about 40 %).
//! The sigma is the bootstrap sd of the replicas.
//!
//! **Correlations.** Observations computed from the same bead's trace share its noise:
//! contact `k`'s approach `u_k - u_{k+1}` and contact `k + 1`'s both contain bead
//! `k + 1`, with opposite signs, and a contact's arrival and peak use the same samples.
//! The replicas carry this (each draws one noise series per bead for every
//! observable), so the correlation of every pair that shares a bead is their Pearson
//! correlation over the replicas in which both lie in their bulk, referred to the
//! sigmas (the floors are independent); pairs without a common bead are independent
//! by construction and left out. A matrix that sampling noise makes indefinite is
//! shrunk toward the identity (`CORRELATION_SHRINK`). They are written to the
//! observations' companion file ([`beadfit_core::dataset::correlations_path_for`]),
//! which a study reads by default. On 20 PTFE virtual experiments (0.17 um noise) the
//! bootstrap's mean correlations of neighbouring peak forces, of neighbouring arrivals
//! and of a contact's arrival with its peak (-0.33, -0.03, +0.09) matched the
//! correlations of the observations' actual errors over the experiments (-0.39, -0.02,
//! +0.08), and E's errors, which scattered by 0.47 of its reported sd when the
//! observations were treated as independent, scattered by 0.77 with them (its sd 30-40 %
//! smaller).
//!
//! **Calibration on a model.** The bootstrap perturbs data that already carry the noise,
//! so its replicas have twice the data's noise variance: `2 value - median` removes a
//! bias quadratic in the noise sd, a sd measured there is that of the doubled variance,
//! and a bias of another shape is not removed at all (the FWHM arrivals far down a PTFE
//! chain, late by +0.25 of their sigma at 0.17 um of white noise, whose bias is not even
//! monotone in the noise: +0.25, +0.17, -0.15 sigma at 0.085, 0.17 and 0.34 um).
//! [`reduce_at_model`] instead adds the noise to the noise-free traces of a model of the
//! data (the fitted one: [`model_traces`], `beadfit observe --at FIT`): each observable's
//! bias is `mean(replicas) - op(model)` at the data's own noise level, subtracted from
//! the data's value, and its sigma and correlations are the replicas' there. This is the
//! synthetic likelihood of Wood (2010, *Nature* 466:1102) with its mean shift and
//! covariance frozen at the fitted point (they change slowly with the parameters). Each
//! bead's noise is then estimated from the second differences of the data minus the
//! model, which the motion's curvature does not inflate (from the data alone it came
//! out about 8 % high on steel's pulses, a few frames wide). The model's replicas cannot
//! tell whether the data's own detection is stable, so a second bootstrap perturbs the
//! data as without a model, and an observation is left out (as unstable) where more than
//! [`UNSTABLE_FRACTION`] of those replicas jump or lose it, or the data's value lies
//! outside their bulk: the noise, not the bead, then decides which feature the data show
//! (a virtual experiment's second pass once took a noise wiggle at a pulse's foot for the
//! pulse, 0.21 +- 0.12 N against the model's 6 N, and its fit stopped at chi-square
//! 17,682 for 40 dof). The noise model stays Gaussian and white in time (the virtual
//! camera's edge noise is: lag-1 and lag-2 autocorrelations within 0.015, the same sd
//! at rest and at a pulse's peak, kurtosis 3.0-3.1, a flat spectrum), correlated only
//! between neighbouring beads at one frame; noise of another structure is calibrated
//! only as far as it is that.

pub mod noise;

use beadfit_model::chain::Chain;
use serde::{Deserialize, Serialize};

use beadfit_core::dataset::{
    Correlation, Observation, ObservationError, ObservationKind, Observations, SamplingError,
    Traces,
};
use beadfit_core::observe::{peak_interior, wave_speed_observable, ContactObservation, Series};
use beadfit_model::setup::{Setup, SetupError};

/// Settings of the reduction. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReduceSettings {
    /// Observation kinds to produce. Default: arrival times, peak forces, peak
    /// displacements and times to peak. The wave speed is a linear function of the
    /// arrival times, so using both counts the same information twice; it is off by
    /// default.
    pub kinds: Vec<ObservationKind>,
    /// Beads whose peak displacement and time to peak are reported; default (`None`):
    /// every measured bead.
    pub beads: Option<Vec<usize>>,
    /// Contacts whose arrival and peak force are reported; default: every measurable one.
    pub contacts: Option<Vec<usize>>,
    /// Bootstrap replicas for the sigmas, bias and correlations. Default (`None`):
    /// [`auto_replicas`] of the record's observations, `max(1000, 40 p)` for `p`
    /// observations. The correlations are estimated from them and the likelihood
    /// inverts their matrix, whose sampling error inflates the chi-square and shrinks the
    /// intervals where strong correlations nearly cancel (neighbouring peak forces share
    /// a bead with opposite signs, so a smooth sum of them is known far better than
    /// each), and moves the fit with the seed: on 40 PTFE virtual experiments at one
    /// truth (0.17 um of noise, `observe --at` the truth), 200 replicas gave a mean
    /// reduced chi-square of 1.13 and errors of E, alpha and V scattering by 1.34, 1.35
    /// and 1.27 of their sds; 1000 gave 1.04 and 1.07, 1.25, 1.24, and 2000 or 8000 no
    /// better (1.04, 1.03). Reseeding the bootstrap of the shipped PTFE record (102
    /// observations, 247 correlated pairs) moved E, alpha and V by up to 0.22 sd from
    /// their mean over 8 seeds at 1000 replicas, almost all of it through the
    /// correlations (the values alone: 0.035 sd), and by 0.10-0.15 sd between two seeds at
    /// 4000; a 29-recording campaign (3-4 observations per recording) by up to 0.13 sd at
    /// 1000. The error of an inverted sample covariance grows as `p / replicas`, hence
    /// the rule. A 47-bead record takes about 1.3 s per 1000 replicas on one core; the
    /// replicas run in parallel.
    pub bootstrap: Option<usize>,
    /// Seed of the bootstrap. Default 1.
    pub seed: u64,
    /// Displacement noise sd (m) to use instead of the estimate from the data.
    pub noise: Option<f64>,
    /// A pulse peak must exceed the force of this many sds of the relative approach, and
    /// its prominence this many sds of the force noise at its level. Default 5.
    pub noise_floor_sigmas: f64,
    /// Keep pulses whose force does not fall to half the peak before the next rise
    /// (their FWHM is measured above the plateau, see [`beadfit_core::observe`]). Default true.
    pub keep_merged: bool,
    /// Sigma floor of arrival times, s. Default 1e-8: the forward model's stated
    /// accuracy (arrivals within 10 ns, `beadfit bench`). The floors stand for the error a
    /// noise-free trace still has against the model; a larger one (it was 1e-7, and 0.5 %
    /// for forces) dominated the bootstrap sigma of early contacts and left steel's alpha
    /// intervals 1.6 times too wide over 40 virtual experiments (errors scattering by 0.64
    /// of their sd; 0.72 with these floors). A lab that knows its model error is larger
    /// says so here or samples a noise scale.
    pub arrival_floor_s: f64,
    /// Relative sigma floor of peak forces. Default 1e-4: the forward model's stated
    /// accuracy (see `arrival_floor_s`).
    pub force_floor_rel: f64,
    /// Sigma floor of peak displacements, m. Default 1e-7.
    pub displacement_floor_m: f64,
    /// Sigma floor of times to peak, s. Default 1e-6.
    pub time_floor_s: f64,
    /// Relative sigma floor of the wave speed. Default 0.001.
    pub speed_floor_rel: f64,
    /// The traces' displacements are measured from the mean position in this many
    /// leading frames (eq. 1's reference; `beadfit measure --reference-frames`), so
    /// the reference's own noise is a constant offset of every displacement of a bead,
    /// of sd `s / sqrt(m)`, that second differences cannot see. The bootstrap draws it
    /// (module docs). 0: the traces carry no common offset (absolute positions, or
    /// noise added to a true motion). Default (`None`): read from each trace, as the
    /// number of leading samples that sum to zero ([`noise::detect_reference_frames`]):
    /// 1 for the paper's eq. 1, `m` for `beadfit measure`'s mean of `m` resting frames,
    /// 0 for white noise about a true motion, for which drawing an offset made the PTFE
    /// fits' sds 1.2-1.5 times too large.
    pub reference_frames: Option<usize>,
    /// Remove the noise bias of every observable by the bootstrap (module docs).
    /// Default true: with the replicas measured from their own reference frame, it
    /// halves the peak forces' noise bias (mean z +0.22 to +0.10 over 1,179 peak forces of
    /// 40 nylon virtual experiments in the paper's protocol) without adding scatter, and
    /// the fits' mean errors over 40 virtual experiments each (in fit sds) go from
    /// -0.35 / -0.68 to -0.08 / -0.26 (nylon E / alpha, paper's protocol), -0.54 / -0.62
    /// to -0.39 / -0.64 (steel) and -0.43 / +0.09 to -0.12 / +0.29 (PTFE):
    /// studies/observables/README.md and studies/protocol/README.md.
    pub bias_correction: bool,
    /// Estimate the correlations between observations that share a bead's trace from
    /// the bootstrap replicas (module docs, "Correlations"), written to
    /// `correlations.csv`. Default true.
    pub correlations: bool,
}

impl Default for ReduceSettings {
    fn default() -> Self {
        ReduceSettings {
            kinds: vec![
                ObservationKind::ArrivalTime,
                ObservationKind::PeakForce,
                ObservationKind::PeakDisplacement,
                ObservationKind::TimeToPeak,
            ],
            beads: None,
            contacts: None,
            bootstrap: None,
            seed: 1,
            noise: None,
            noise_floor_sigmas: 5.0,
            keep_merged: true,
            arrival_floor_s: 1e-8,
            force_floor_rel: 1e-4,
            displacement_floor_m: 1e-7,
            time_floor_s: 1e-6,
            speed_floor_rel: 0.001,
            reference_frames: None,
            bias_correction: true,
            correlations: true,
        }
    }
}

/// A failed reduction.
#[derive(Debug, thiserror::Error)]
pub enum ReduceError {
    /// The traces are not uniformly sampled.
    #[error(transparent)]
    Sampling(#[from] SamplingError),
    /// The setup cannot be built.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The observations do not validate (an index out of the setup's range).
    #[error(transparent)]
    Observations(#[from] ObservationError),
    /// Nothing could be observed.
    #[error("no observation could be extracted from the traces ({0})")]
    Empty(String),
    /// Pulses and peaks were found, but the noise decides what each measures
    /// ([`UNSTABLE_FRACTION`]): none is left.
    #[error("no observation could be extracted from the traces (every pulse and peak found is unstable under the noise)")]
    AllUnstable(Vec<Unstable>),
    /// The record cuts every pulse it holds (its start, its end or a gap cuts each
    /// pulse's window), and it has no usable peak.
    #[error(
        "no observation could be extracted from the traces (the record cuts every pulse it holds)"
    )]
    AllCut(Vec<CutPulse>),
    /// The model's traces given for the calibration do not fit the data's.
    #[error("the model's traces: {0}")]
    Model(String),
    /// The model has no point for this recording (a fit whose data had no observation
    /// of it): [`reduce_recordings_at_model`] leaves the recording out
    /// ([`Reduced::unmodelled`]).
    #[error("the model has no point for this recording ({0})")]
    NoModel(String),
    /// A recording gave no usable pulse or peak, or failed otherwise.
    #[error("recording {name:?}{}: {cause}", file_phrase(.file))]
    Recording {
        /// The recording.
        name: String,
        /// Its traces file (empty for traces built in memory).
        file: std::path::PathBuf,
        /// Why.
        cause: Box<ReduceError>,
    },
    /// The recordings cannot be combined (a contact across recordings, a name).
    #[error(transparent)]
    Recordings(#[from] beadfit_core::dataset::DatasetError),
}

fn file_phrase(file: &std::path::Path) -> String {
    if file.as_os_str().is_empty() {
        String::new()
    } else {
        format!(" ({})", file.display())
    }
}

/// The reduced data.
#[derive(Debug, Clone)]
pub struct Reduced {
    /// Observations with sigmas.
    pub observations: Observations,
    /// Contacts whose incident pulse the record cuts, not measured (of the contacts the
    /// settings ask for whose beads are filmed).
    pub cut: Vec<CutPulse>,
    /// Estimated displacement noise per measured bead (bead, sd in m).
    pub noise: Vec<(usize, f64)>,
    /// The estimated correlation of every pair of neighbouring filmed beads' noise
    /// ([`noise`] module), which the bootstrap draws.
    pub bead_correlations: Vec<BeadCorrelation>,
    /// Each filmed bead's reference length, in the order of `noise` (bead, frames; 0:
    /// no reference offset), read from the traces or stated (`reference_frames`).
    pub reference_frames: Vec<(usize, usize)>,
    /// Contacts left out because their pulse merged with the next.
    pub merged: Vec<usize>,
    /// Rows of the traces used (the longest run where every measured bead has a
    /// sample); the whole record unless samples are missing. `0..0` for several
    /// recordings reduced apart ([`reduce_recordings`]): see `incomplete`.
    pub rows: std::ops::Range<usize>,
    /// Every record (one per recording) of which only part of the rows could be used.
    pub incomplete: Vec<IncompleteRecord>,
    /// Observations left out because the noise changes what they measure
    /// ([`UNSTABLE_FRACTION`]).
    pub unstable: Vec<Unstable>,
    /// Recordings left out of a calibration on a model because the model has no point
    /// for them ([`ReduceError::NoModel`]), with the reason.
    pub unmodelled: Vec<(String, String)>,
}

impl Reduced {
    /// One line on the camera's noise as observe measured it: the range of the beads'
    /// noise sds, of the neighbouring beads' correlations, and the reference frames the
    /// displacements are measured from (the line `beadfit observe` prints, and Python's
    /// `Observations.noise_summary`). Recordings left out (no estimate) are skipped.
    pub fn noise_summary(&self) -> String {
        let r = self;
        let range = |v: &[f64]| {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (lo, hi)
        };
        let sds: Vec<f64> = r
            .noise
            .iter()
            .map(|x| x.1)
            .filter(|x| x.is_finite())
            .collect();
        let rs: Vec<f64> = r.bead_correlations.iter().map(|c| c.r).collect();
        // Recordings left out have no estimate (NaN sd): their reference says nothing.
        let mut refs: Vec<usize> = r
            .reference_frames
            .iter()
            .zip(&r.noise)
            .filter(|(_, n)| n.1.is_finite())
            .map(|(x, _)| x.1)
            .collect();
        refs.sort_unstable();
        refs.dedup();
        let (lo, hi) = range(&sds);
        let mut line = if sds.is_empty() {
            "noise: none estimated".to_string()
        } else {
            format!("noise: bead sd {:.4} to {:.4} um", lo * 1e6, hi * 1e6)
        };
        if !rs.is_empty() {
            let (a, b) = range(&rs);
            line += &format!(
                "; neighbouring beads' correlation {a:+.3} to {b:+.3} ({} pairs)",
                rs.len()
            );
        }
        let refs: Vec<String> = refs.iter().map(|m| m.to_string()).collect();
        line += &format!(
            "; displacements measured from the mean of the first {} frame(s) (0: no reference offset)",
            refs.join("/")
        );
        line
    }
}

/// The correlation of two neighbouring filmed beads' position noise.
#[derive(Debug, Clone, PartialEq)]
pub struct BeadCorrelation {
    /// Its recording (`None` for traces reduced as one strike).
    pub recording: Option<String>,
    /// The two beads (`b`, `b + 1`).
    pub beads: (usize, usize),
    /// The correlation (after any shrinking to a positive definite set).
    pub r: f64,
}

/// An observation left out: in a fraction of the bootstrap replicas the operator found
/// no value, or one far from the others (another pulse or peak taken for it).
#[derive(Debug, Clone, PartialEq)]
pub struct Unstable {
    /// Its recording (`None` for traces reduced as one strike).
    pub recording: Option<String>,
    /// Kind.
    pub kind: ObservationKind,
    /// Contact or bead.
    pub index: usize,
    /// Fraction of the replicas that jumped or lost it.
    pub fraction: f64,
}

/// The bootstrap's default replicas for a record of `observations` observations:
/// `max(`[`MIN_REPLICAS`]`, `[`REPLICAS_PER_OBSERVATION`]` observations)` (see
/// [`ReduceSettings::bootstrap`]).
pub fn auto_replicas(observations: usize) -> usize {
    (REPLICAS_PER_OBSERVATION * observations).max(MIN_REPLICAS)
}

/// Fewest default replicas ([`auto_replicas`]).
pub const MIN_REPLICAS: usize = 1000;

/// Default replicas per observation of a record ([`auto_replicas`]).
pub const REPLICAS_PER_OBSERVATION: usize = 40;

/// An observation is left out when more than this fraction of its bootstrap replicas
/// jump (lie beyond [`JUMP_MADS`] robust sds of their median) or lose it: the noise then
/// decides which pulse or peak it measures, a step no Gaussian sigma describes. Below
/// it, the jumped replicas are left out of the sigma (a Gaussian fit to the bulk).
pub const UNSTABLE_FRACTION: f64 = 0.05;

/// A replica beyond this many robust sds (1.4826 MAD) of the replicas' median has
/// jumped ([`UNSTABLE_FRACTION`]).
pub const JUMP_MADS: f64 = 8.0;

/// The replicas' bulk: those within [`JUMP_MADS`] robust sds of their median, and the
/// fraction of `total` replicas that jumped or are missing.
fn bulk_of(r: &[f64], total: usize) -> (Vec<f64>, f64) {
    if r.is_empty() {
        return (Vec::new(), 1.0);
    }
    let med = median(r);
    let dev: Vec<f64> = r.iter().map(|x| (x - med).abs()).collect();
    let mad = 1.4826 * median(&dev);
    let bulk: Vec<f64> = if mad > 0.0 {
        r.iter()
            .copied()
            .filter(|x| (x - med).abs() <= JUMP_MADS * mad)
            .collect()
    } else {
        r.to_vec()
    };
    let lost = total.saturating_sub(bulk.len());
    (bulk, lost as f64 / total.max(1) as f64)
}

/// A record of which observables use only some rows (dropped frames, or beads recorded
/// for part of the time).
#[derive(Debug, Clone, PartialEq)]
pub struct IncompleteRecord {
    /// Its recording (`None` for traces reduced as one strike).
    pub recording: Option<String>,
    /// Rows in the record.
    pub len: usize,
    /// The rows used.
    pub rows: std::ops::Range<usize>,
    /// Times of the first and last row used, s.
    pub time_s: (f64, f64),
}

/// Merges several traces files of one strike into one: the union of their beads, each
/// bead from the first file that has it; the files must share the time grid (the
/// shortest is used). See [`beadfit_core::dataset::RecordingSet`] for files of several strikes.
pub fn merge_traces(
    list: &[Traces],
    n_beads: usize,
) -> Result<Traces, beadfit_core::dataset::TracesError> {
    beadfit_core::dataset::merge_same_strike(list, n_beads)
}

/// Robust sd of white noise from second differences (see the module docs).
pub fn noise_sd(u: &[f64]) -> f64 {
    let mut d2: Vec<f64> = u
        .windows(3)
        .filter(|w| w.iter().all(|x| x.is_finite()))
        .map(|w| (w[0] - 2.0 * w[1] + w[2]).abs())
        .collect();
    if d2.is_empty() {
        return 0.0;
    }
    let mid = d2.len() / 2;
    let (_, m, _) = d2.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    1.4826 * *m / 6f64.sqrt()
}

/// Whether a displacement peak of height `peak` stands out from a trace's noise (sd `sd`)
/// by `k` sds (`noise_floor_sigmas`, default 5), measured from the bead's rest: the
/// median of the first [`REST_SAMPLES`] samples (before the wave reaches a bead, its
/// trace is noise about its rest position), and on both sides from the lowest sample
/// before and after the largest. A trace of pure noise, or of a bead the wave never
/// reached, rises about 3.3 sd above its median in a thousand samples: at 5 sd such a
/// trace gives a peak with probability about 1.4e-3 (a simulation of 20,000 traces).
pub fn significant_peak(values: &[f64], peak: f64, sd: f64, k: f64) -> bool {
    let finite: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if finite.len() < 3 || !(sd.is_finite() && peak.is_finite()) {
        return false;
    }
    let margin = k * sd;
    let mut head: Vec<f64> = finite.iter().take(REST_SAMPLES).copied().collect();
    let mid = head.len() / 2;
    let (_, rest, _) = head.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    let j = finite
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(j, _)| j);
    let low = |xs: &[f64]| xs.iter().copied().fold(f64::INFINITY, f64::min);
    peak - *rest >= margin
        && peak - low(&finite[..j]) >= margin
        && peak - low(&finite[j + 1..]) >= margin
}

/// Samples at the start of a trace that give the bead's rest position (see
/// [`significant_peak`]).
pub const REST_SAMPLES: usize = 10;

struct Geometry {
    hertz: Vec<f64>,
    /// Noise sd of each bead's displacement, m (0 where the bead is not measured).
    bead_sd: Vec<f64>,
    /// Noise sd of each contact's relative approach, m.
    delta_sd: Vec<f64>,
    /// Noise multiple of the floors.
    sigmas: f64,
    positions: Vec<f64>,
    n: usize,
    range: [usize; 2],
    settings: beadfit_core::observe::ObservableSettings,
}

/// A contact whose incident pulse the record cuts (its start, its end or a gap cuts the
/// pulse's window; [`beadfit_core::observe::local`]): not measured.
#[derive(Debug, Clone, PartialEq)]
pub struct CutPulse {
    /// Its recording (`None` for traces reduced as one strike).
    pub recording: Option<String>,
    /// The contact.
    pub contact: usize,
    /// What cut it.
    pub why: beadfit_core::observe::local::NoPulse,
}

/// Per-trace observables of one (possibly perturbed) data set.
struct Extracted {
    /// Contacts whose pulse the record cuts (0-based), with the cause.
    cut: Vec<(usize, beadfit_core::observe::local::NoPulse)>,
    contacts: Vec<Option<ContactObservation>>,
    peaks: Vec<Option<(f64, f64)>>,
    speed: Option<f64>,
}

/// The observables of one data set. With `margin` (the data's own extraction, whose
/// pulses decide what is observed), a pulse that a window twice as wide would find cut
/// by the record's end is left out as [`NoPulse::NearEnd`] (the forward model at a point
/// a little away from the data's would cut it, and a fit could not step there), and one
/// that a larger pulse overtakes within that wider window as [`NoPulse::Ambiguous`]
/// (near the wall the incident pulse rides into the reflection, and the data and the
/// model could take different ones: once a second pass measured contact 17's arrival
/// 34 us before the model's, +42.7 sd).
///
/// [`NoPulse::NearEnd`]: beadfit_core::observe::local::NoPulse::NearEnd
/// [`NoPulse::Ambiguous`]: beadfit_core::observe::local::NoPulse::Ambiguous
fn extract(
    u: &[Option<Vec<f64>>],
    t0: f64,
    dt: f64,
    g: &Geometry,
    floors: &[f64],
    margin: bool,
) -> Extracted {
    use beadfit_core::observe::local::{incident_pulse_outcome, NoPulse};
    let n = g.n;
    let mut cut = Vec::new();
    let contacts = (0..n)
        .map(|k| {
            let left = u[k].as_ref()?;
            let delta: Vec<f64> = if k + 1 < n {
                let right = u[k + 1].as_ref()?;
                left.iter().zip(right).map(|(a, b)| a - b).collect()
            } else {
                left.clone()
            };
            let f: Vec<f64> = delta
                .iter()
                .map(|&d| {
                    if d > 0.0 {
                        g.hertz[k] * d * d.sqrt()
                    } else {
                        0.0
                    }
                })
                .collect();
            // Force noise at force F: dF = 1.5 A^(2/3) F^(1/3) sd(delta) (eq. 4 linearized).
            let (a, sd, kk) = (g.hertz[k], g.delta_sd[k], g.sigmas);
            let min_prominence = |fp: f64| kk * 1.5 * a.powf(2.0 / 3.0) * fp.cbrt() * sd;
            let series = Series { t0, dt, values: &f };
            let w = g.settings.pulse_window;
            let outcome = incident_pulse_outcome(series, &g.settings, w, floors[k], min_prominence)
                .and_then(|p| {
                    if !margin {
                        return Ok(p);
                    }
                    let wide = incident_pulse_outcome(
                        series,
                        &g.settings,
                        2.0 * w,
                        floors[k],
                        min_prominence,
                    );
                    match wide {
                        Err(NoPulse::CutByEnd) => Err(NoPulse::NearEnd),
                        Ok(q) if q.overlapped || p.overlapped => Err(NoPulse::Ambiguous),
                        _ => Ok(p),
                    }
                });
            match outcome {
                Ok(p) => Some(ContactObservation {
                    contact: k + 1,
                    arrival_time: p.arrival_time,
                    peak_force: p.peak,
                    merged: p.merged,
                }),
                Err(why) => {
                    if why.is_cut() {
                        cut.push((k, why));
                    }
                    None
                }
            }
        })
        .collect::<Vec<_>>();
    let peaks = u
        .iter()
        .zip(&g.bead_sd)
        .map(|(s, &sd)| {
            let s = s.as_ref()?;
            let peak = peak_interior(Series { t0, dt, values: s })?;
            significant_peak(s, peak.0, sd, g.sigmas).then_some(peak)
        })
        .collect();
    let speed = wave_speed_observable(&contacts, &g.positions, g.range).map(|w| w.speed);
    Extracted {
        cut,
        contacts,
        peaks,
        speed,
    }
}

/// Simulation steps stored per sample interval of the data for [`model_traces`].
pub const MODEL_STEPS_PER_SAMPLE: usize = 8;

/// The noise-free traces of `like`'s beads, at `like`'s sample times, of `setup` (its
/// parameters and striker speed; a fitted setup for [`reduce_at_model`]): the displacement
/// at `time_origin + t` since impact for each sample time `t` (0 when the recording's
/// clock starts at impact), measured from the first sample as a camera measures from its
/// first frame (eq. 1), each sample the mean over `like`'s stated exposure (none: the
/// instant). Simulated with the setup's integrator at its forward-model
/// tolerance, stored at [`MODEL_STEPS_PER_SAMPLE`] steps per sample and interpolated.
///
/// # Errors
/// [`ReduceError::Model`] for a simulation that fails or times before impact or beyond
/// what the setup can simulate; the sampling error of `like`.
pub fn model_traces(setup: &Setup, like: &Traces, time_origin: f64) -> Result<Traces, ReduceError> {
    let dt = like.sample_interval(beadfit_core::dataset::DEFAULT_SAMPLING_REL_TOL)?;
    let times: Vec<f64> = like.time_s().iter().map(|t| t + time_origin).collect();
    let last = times.last().copied().unwrap_or(0.0);
    let chain = Chain::from_setup(setup)?;
    let base = setup.spec().simulation;
    let settings = beadfit_model::settings::SimulationSettings {
        duration: last.max(dt) + 2.0 * dt,
        output_interval: dt / MODEL_STEPS_PER_SAMPLE as f64,
        rtol: base.forward_tolerance,
        atol: base.forward_tolerance,
        ..base
    };
    let model = |e: &dyn std::fmt::Display| ReduceError::Model(e.to_string());
    let reference = beadfit_model::scaling::ReferenceMotion::simulate(&chain, &settings)
        .map_err(|e| model(&e))?;
    let motion = reference
        .at_speed(chain.striker_velocity)
        .map_err(|e| model(&e))?;
    let beads: Vec<usize> = like.bead_indices().collect();
    let raw = motion
        .traces(
            &beads,
            &times,
            time_origin,
            like.exposure_s().unwrap_or(0.0),
        )
        .map_err(|e| model(&e))?;
    // Measured from the first sample (eq. 1), with the data's empty cells kept empty,
    // and scaled as the camera measures them (`observables.displacement_scale`).
    let scale = setup.spec().observables.displacement_scale;
    let series = raw
        .beads()
        .iter()
        .map(|(b, cells)| {
            let first = cells.first().copied().flatten().unwrap_or(0.0);
            let data = like.bead(*b).unwrap_or(&[]);
            let out = cells
                .iter()
                .zip(data)
                .map(|(c, d)| d.and(c.map(|x| scale * (x - first))))
                .collect();
            (*b, out)
        })
        .collect();
    Traces::new(like.time_s().to_vec(), series, setup.n_beads())
        .map_err(|e| ReduceError::Model(e.to_string()))
}

/// The observable `(kind, index)` of extracted features.
fn pick(e: &Extracted, kind: ObservationKind, index: usize) -> Option<f64> {
    match kind {
        ObservationKind::ArrivalTime => e.contacts[index - 1].map(|c| c.arrival_time),
        ObservationKind::PeakForce => e.contacts[index - 1].map(|c| c.peak_force),
        ObservationKind::PeakDisplacement => e.peaks[index - 1].map(|p| p.0),
        ObservationKind::TimeToPeak => e.peaks[index - 1].map(|p| p.1),
        ObservationKind::WaveSpeed => e.speed,
    }
}

/// Reduces traces to observations (see the module docs).
pub fn reduce(
    traces: &Traces,
    setup: &Setup,
    settings: &ReduceSettings,
) -> Result<Reduced, ReduceError> {
    reduce_with_model(traces, None, setup, settings)
}

/// Reduces traces to observations with the noise calibrated on a model of them (module
/// docs, "Calibration on a model"): `model` holds the noise-free traces of the same
/// beads at the same sample times (the fitted model's, [`model_traces`]). The bootstrap
/// adds its noise to them instead of to the data, so each observation's bias
/// `mean(replicas) - op(model)` and its scatter and correlations are those of the data's
/// noise level, and the value reported is `op(data) - bias`.
///
/// # Errors
/// As [`reduce`]; [`ReduceError::Model`] when the model's traces do not match the
/// data's beads and times, or the operator misses on them an observable the data have.
pub fn reduce_at_model(
    traces: &Traces,
    model: &Traces,
    setup: &Setup,
    settings: &ReduceSettings,
) -> Result<Reduced, ReduceError> {
    reduce_with_model(traces, Some(model), setup, settings)
}

fn reduce_with_model(
    traces: &Traces,
    model: Option<&Traces>,
    setup: &Setup,
    settings: &ReduceSettings,
) -> Result<Reduced, ReduceError> {
    let dt = traces.sample_interval(beadfit_core::dataset::DEFAULT_SAMPLING_REL_TOL)?;
    let chain = Chain::from_setup(setup)?;
    let n = chain.len();
    let (used, rows, u) = usable_series(traces, n)?;
    let t0 = traces.time_s()[rows.start];
    // The series the bootstrap perturbs: the data's, or the model's on the same rows.
    let model_series = match model {
        None => None,
        Some(m) => Some(model_on_rows(m, traces, &used, &rows, dt, n)?),
    };
    let noise = bead_noise(&u, model_series.as_deref(), settings);
    let sd_of = |bead: usize| noise.iter().find(|(b, _)| *b == bead).map_or(0.0, |x| x.1);
    // Neighbouring beads' correlation from the same residuals as the sds, each trace's
    // reference from the data (the `noise` module).
    let residual = residual_series(&u, model_series.as_deref());
    let camera = noise::NoiseModel::estimate(&u, &residual, sd_of, settings.reference_frames);
    let delta_sd: Vec<f64> = (0..n).map(|k| camera.approach_sd(k)).collect();
    let floors: Vec<f64> = (0..n)
        .map(|k| {
            let d = settings.noise_floor_sigmas * delta_sd[k];
            chain.hertz[k] * d * d.sqrt()
        })
        .collect();
    let g = Geometry {
        hertz: chain.hertz.clone(),
        bead_sd: (1..=n).map(sd_of).collect(),
        delta_sd,
        sigmas: settings.noise_floor_sigmas,
        positions: chain.contact_position.clone(),
        n,
        range: setup.spec().observables.wave_speed_range(n),
        settings: setup.spec().observables,
    };
    let base = extract(&u, t0, dt, &g, &floors, true);
    let model_base = model_series
        .as_ref()
        .map(|mu| extract(mu, t0, dt, &g, &floors, false));
    let source: &[Option<Vec<f64>>] = model_series.as_deref().unwrap_or(&u);

    // The observations to report, from the unperturbed data.
    let (items, merged) = items_to_report(&base, settings);
    if items.is_empty() {
        // Pulses there were, but the record cuts every one: left out, and named.
        if !base.cut.is_empty() {
            return Err(ReduceError::AllCut(
                base.cut
                    .iter()
                    .map(|&(k, why)| CutPulse {
                        recording: None,
                        contact: k + 1,
                        why,
                    })
                    .collect(),
            ));
        }
        return Err(ReduceError::Empty("no pulse or peak found".into()));
    }

    // Parametric bootstrap: every replica's value of every item.
    // Aligned by replica (None where a replica lost the observable), for the
    // correlations.
    // The recording's frame index of its first row: each replica's noise at a frame is
    // keyed by the frame (common random numbers, the `noise` module).
    let first_frame = (t0 / dt).round() as i64;
    let count = settings
        .bootstrap
        .unwrap_or_else(|| auto_replicas(items.len()));
    let boot = Bootstrap {
        camera: &camera,
        seed: settings.seed,
        first_frame,
        rows: rows.len(),
        t0,
        dt,
        geometry: &g,
        floors: &floors,
        count,
    };
    let aligned = boot.replicas(source, 0, &items);
    // Calibrated on a model, the replicas perturb the model's traces and cannot see
    // whether the data's own value is a stable detection: the same noise on the data
    // (a second bootstrap, on its own stream) must find it in its bulk, as without a
    // model. Else the noise decided which feature the data show (a wiggle on a pulse's
    // foot taken for the pulse, say), and the observation is left out as unstable.
    let data_unstable: Vec<Option<f64>> = if model_series.is_some() && count >= 2 {
        unstable_on_the_data(&boot.replicas(&u, 1, &items), &items, count)
    } else {
        vec![None; items.len()]
    };
    let replicas: Vec<Vec<f64>> = aligned
        .iter()
        .map(|r| r.iter().flatten().copied().collect())
        .collect();
    let (observations, unstable, kept) = observations_from_replicas(
        &items,
        &replicas,
        count,
        &data_unstable,
        model_base.as_ref(),
        settings,
    );
    if observations.is_empty() {
        return Err(ReduceError::AllUnstable(unstable));
    }
    // The frames the observations come from: the model is predicted over the same ones
    // (docs/model.md, "What a recording is").
    let window = beadfit_core::dataset::RecordWindow {
        first_time_s: t0,
        frame_interval_s: dt,
        frames: rows.len(),
        exposure_s: traces.exposure_s().unwrap_or(0.0),
    };
    let mut observations = Observations::new(observations, n)?
        .with_windows([(beadfit_core::dataset::SINGLE_RECORDING.to_string(), window)].into())?;
    if settings.correlations && count >= 3 {
        let list = bootstrap_correlations(&items, &aligned, &kept, &observations, n);
        observations = observations.with_correlations(list)?;
    }
    let incomplete = incomplete_record(traces, &rows);
    let cut = cut_pulses(&base, settings);
    let bead_correlations = neighbour_correlations(&camera, n);
    let reference_frames = noise
        .iter()
        .map(|&(b, _)| (b, camera.reference[b - 1]))
        .collect();
    Ok(Reduced {
        observations,
        cut,
        noise,
        bead_correlations,
        reference_frames,
        merged,
        rows,
        incomplete,
        unstable,
        unmodelled: Vec::new(),
    })
}

/// [`usable_series`]: the beads used (with their cells), the rows, the series.
type Usable<'a> = (
    Vec<(usize, &'a Vec<Option<f64>>)>,
    std::ops::Range<usize>,
    Vec<Option<Vec<f64>>>,
);

/// The series a record's observables are computed from (module docs): the beads with at
/// least 3 samples, the rows used, and each bead's samples on them (index `bead - 1`).
/// Observables need a contiguous, uniformly sampled record: the rows used are the
/// longest run (the first of equal ones) in which every such bead has a sample. A
/// dropped frame (a row of empty cells) thus splits the record and nothing is
/// interpolated across it; the rows left out are reported.
fn usable_series(traces: &Traces, n: usize) -> Result<Usable<'_>, ReduceError> {
    let used: Vec<(usize, &Vec<Option<f64>>)> = traces
        .beads()
        .iter()
        .filter(|(bead, cells)| {
            (1..=n).contains(bead) && cells.iter().filter(|c| c.is_some()).count() >= 3
        })
        .map(|(bead, cells)| (*bead, cells))
        .collect();
    let rows = complete_run(traces.len(), &used);
    if rows.len() < 3 {
        return Err(ReduceError::Empty("fewer than 3 contiguous samples".into()));
    }
    let mut u: Vec<Option<Vec<f64>>> = vec![None; n];
    for (bead, cells) in &used {
        u[bead - 1] = Some(
            cells[rows.clone()]
                .iter()
                .map(|c| c.unwrap_or(0.0))
                .collect(),
        );
    }
    Ok((used, rows, u))
}

/// Each filmed bead's noise sd from its second differences: of the data, or, calibrated
/// on a model, of the data minus the model, which the motion's own curvature (about 8 %
/// of the estimate on steel's short pulses) does not reach; `settings.noise` if stated.
fn bead_noise(
    u: &[Option<Vec<f64>>],
    model_series: Option<&[Option<Vec<f64>>]>,
    settings: &ReduceSettings,
) -> Vec<(usize, f64)> {
    u.iter()
        .enumerate()
        .filter_map(|(i, s)| {
            s.as_ref().map(|s| {
                let estimate = || match model_series.and_then(|mu| mu[i].as_ref()) {
                    Some(m) => {
                        let r: Vec<f64> = s.iter().zip(m).map(|(x, y)| x - y).collect();
                        noise_sd(&r)
                    }
                    None => noise_sd(s),
                };
                (i + 1, settings.noise.unwrap_or_else(estimate))
            })
        })
        .collect()
}

/// The series the noise is estimated from: the data, or the data minus the model.
fn residual_series<'a>(
    u: &'a [Option<Vec<f64>>],
    model_series: Option<&[Option<Vec<f64>>]>,
) -> std::borrow::Cow<'a, [Option<Vec<f64>>]> {
    match model_series {
        Some(mu) => u
            .iter()
            .zip(mu)
            .map(|(s, m)| match (s, m) {
                (Some(s), Some(m)) => Some(s.iter().zip(m).map(|(x, y)| x - y).collect()),
                _ => None,
            })
            .collect::<Vec<_>>()
            .into(),
        None => u.into(),
    }
}

/// The record used in part (its rows `rows` only), if it is.
fn incomplete_record(traces: &Traces, rows: &std::ops::Range<usize>) -> Vec<IncompleteRecord> {
    if *rows != (0..traces.len()) {
        let t = traces.time_s();
        vec![IncompleteRecord {
            recording: None,
            len: traces.len(),
            rows: rows.clone(),
            time_s: (t[rows.start], t[rows.end - 1]),
        }]
    } else {
        Vec::new()
    }
}

/// The contacts (of those the settings ask for) whose incident pulse the record cuts.
fn cut_pulses(base: &Extracted, settings: &ReduceSettings) -> Vec<CutPulse> {
    base.cut
        .iter()
        .filter(|(k, _)| {
            settings
                .contacts
                .as_ref()
                .is_none_or(|c| c.contains(&(k + 1)))
        })
        .map(|&(k, why)| CutPulse {
            recording: None,
            contact: k + 1,
            why,
        })
        .collect()
}

/// The estimated correlation of every pair of neighbouring filmed beads' noise.
fn neighbour_correlations(camera: &noise::NoiseModel, n: usize) -> Vec<BeadCorrelation> {
    (0..n.saturating_sub(1))
        .filter(|&i| camera.sd[i] > 0.0 && camera.sd[i + 1] > 0.0)
        .map(|i| BeadCorrelation {
            recording: None,
            beads: (i + 1, i + 2),
            r: camera.next[i],
        })
        .collect()
}

/// A kept observation's bootstrap: its item, the range of its replicas' bulk and their sd.
type Kept = (usize, [f64; 2], f64);

/// The observations from the items' values and their replicas (module docs,
/// "Uncertainty", "Bias correction", "Calibration on a model"): each item's sigma from
/// its replicas' bulk and its kind's floor, its value corrected for the operator's bias;
/// an item the noise moves (its data replicas, `data_unstable`, or its own) or the model
/// lacks is left out as unstable.
fn observations_from_replicas(
    items: &[(ObservationKind, usize, f64)],
    replicas: &[Vec<f64>],
    count: usize,
    data_unstable: &[Option<f64>],
    model_base: Option<&Extracted>,
    settings: &ReduceSettings,
) -> (Vec<Observation>, Vec<Unstable>, Vec<Kept>) {
    // A correction needs most replicas to have found the observable.
    let min_count = count.div_ceil(2).max(2);
    let mut unstable = Vec::new();
    // Per kept observation: its item, the bulk's range and bootstrap sd.
    let mut kept: Vec<(usize, [f64; 2], f64)> = Vec::new();
    let observations = items
        .iter()
        .zip(replicas)
        .enumerate()
        .filter_map(|(item, (&(kind, index, value), r))| {
            let (bulk, fraction) = if count >= 2 {
                bulk_of(r, count)
            } else {
                (r.clone(), 0.0)
            };
            if let Some(fraction) =
                data_unstable[item].or((fraction > UNSTABLE_FRACTION).then_some(fraction))
            {
                unstable.push(Unstable {
                    recording: None,
                    kind,
                    index,
                    fraction,
                });
                return None;
            }
            // With a model: the operator's value on it (the observation is left out,
            // as unstable, where the model shows no such pulse or peak).
            let model_value = model_base.map(|mb| pick(mb, kind, index));
            if let Some(None) = model_value {
                unstable.push(Unstable {
                    recording: None,
                    kind,
                    index,
                    fraction: 1.0,
                });
                return None;
            }
            let model_value = model_value.flatten();
            let r = &bulk;
            let boot = sample_sd(r);
            let floor = match kind {
                ObservationKind::ArrivalTime => settings.arrival_floor_s,
                ObservationKind::PeakForce => settings.force_floor_rel * value.abs(),
                ObservationKind::PeakDisplacement => settings.displacement_floor_m,
                ObservationKind::TimeToPeak => settings.time_floor_s,
                ObservationKind::WaveSpeed => settings.speed_floor_rel * value.abs(),
            };
            let range = r
                .iter()
                .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], &x| {
                    [lo.min(x), hi.max(x)]
                });
            kept.push((item, range, boot));
            let value = match model_base {
                // The bias of the operator at the data's noise level, on the model.
                Some(_) => value - (r.iter().sum::<f64>() / r.len() as f64 - model_value?),
                None if settings.bias_correction && r.len() >= min_count => 2.0 * value - median(r),
                None => value,
            };
            Some(Observation {
                kind,
                index,
                value,
                sigma: (boot * boot + floor * floor).sqrt().max(f64::MIN_POSITIVE),
            })
        })
        .collect::<Vec<_>>();
    (observations, unstable, kept)
}

/// What every replica of the parametric bootstrap needs (module docs, "Uncertainty"):
/// the camera's noise, drawn per frame and keyed by the recording's first frame, and the
/// operator's settings.
struct Bootstrap<'a> {
    camera: &'a noise::NoiseModel,
    seed: u64,
    /// The recording's frame index of its first row used.
    first_frame: i64,
    /// Rows used.
    rows: usize,
    t0: f64,
    dt: f64,
    geometry: &'a Geometry,
    floors: &'a [f64],
    /// Replicas.
    count: usize,
}

impl Bootstrap<'_> {
    /// Every replica's value of every item of `source` perturbed by the camera's noise
    /// on stream `stream`, aligned by item (None where a replica lost the observable).
    /// Each replica's noise is keyed by its index, so the replicas run in parallel and
    /// give the same values whatever the number of threads.
    fn replicas(
        &self,
        source: &[Option<Vec<f64>>],
        stream: u64,
        items: &[(ObservationKind, usize, f64)],
    ) -> Vec<Vec<Option<f64>>> {
        use rayon::prelude::*;
        let per_replica: Vec<Vec<Option<f64>>> = (0..self.count)
            .into_par_iter()
            .map(|replica| {
                let e = self.camera.draw(
                    self.seed,
                    stream,
                    replica as u64,
                    self.first_frame,
                    self.rows,
                );
                let perturbed: Vec<Option<Vec<f64>>> = source
                    .iter()
                    .zip(&e)
                    .map(|(s, e)| {
                        s.as_ref().map(|s| match e {
                            Some(e) => s.iter().zip(e).map(|(x, n)| x + n).collect(),
                            None => s.clone(),
                        })
                    })
                    .collect();
                let e = extract(
                    &perturbed,
                    self.t0,
                    self.dt,
                    self.geometry,
                    self.floors,
                    false,
                );
                items
                    .iter()
                    .map(|&(kind, index, _)| pick(&e, kind, index))
                    .collect()
            })
            .collect();
        let mut aligned: Vec<Vec<Option<f64>>> = vec![Vec::with_capacity(self.count); items.len()];
        for row in per_replica {
            for (slot, v) in aligned.iter_mut().zip(row) {
                slot.push(v);
            }
        }
        aligned
    }
}

/// Per item: the data's detection judged by replicas of the data (`replicas`, aligned by
/// item): the unstable fraction where more than [`UNSTABLE_FRACTION`] of them jump or
/// lose it, 1 where the data's value lies outside their bulk, else None.
fn unstable_on_the_data(
    replicas: &[Vec<Option<f64>>],
    items: &[(ObservationKind, usize, f64)],
    count: usize,
) -> Vec<Option<f64>> {
    replicas
        .iter()
        .zip(items)
        .map(|(r, &(_, _, value))| {
            let r: Vec<f64> = r.iter().flatten().copied().collect();
            let (bulk, fraction) = bulk_of(&r, count);
            // An empty bulk has fraction 1 and is unstable anyway.
            let lo = bulk.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = bulk.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let inside = (lo..=hi).contains(&value);
            if fraction > UNSTABLE_FRACTION {
                Some(fraction)
            } else if !inside {
                Some(1.0)
            } else {
                None
            }
        })
        .collect()
}

/// The model's traces of the beads `used`, on the data's rows `rows` (the same times).
///
/// # Errors
/// [`ReduceError::Model`] for other times, or a bead the model lacks or leaves empty.
fn model_on_rows(
    m: &Traces,
    traces: &Traces,
    used: &[(usize, &Vec<Option<f64>>)],
    rows: &std::ops::Range<usize>,
    dt: f64,
    n: usize,
) -> Result<Vec<Option<Vec<f64>>>, ReduceError> {
    let mismatch = |what: String| ReduceError::Model(what);
    if m.len() != traces.len()
        || m.time_s()
            .iter()
            .zip(traces.time_s())
            .any(|(a, b)| (a - b).abs() > 1e-9 * dt.max(f64::MIN_POSITIVE) + 1e-12)
    {
        return Err(mismatch(format!(
            "the model's traces have {} samples where the data have {}, or other times",
            m.len(),
            traces.len()
        )));
    }
    let mut mu: Vec<Option<Vec<f64>>> = vec![None; n];
    for (bead, _) in used {
        let cells = m
            .bead(*bead)
            .ok_or_else(|| mismatch(format!("the model's traces lack bead {bead}")))?;
        let series: Option<Vec<f64>> = cells[rows.clone()].iter().copied().collect();
        mu[bead - 1] = Some(series.ok_or_else(|| {
            mismatch(format!("the model's trace of bead {bead} has empty cells"))
        })?);
    }
    Ok(mu)
}

/// The observations to report from the data's own extraction `base`, as (kind, index,
/// value), and the contacts left out because their pulse merged with the next.
fn items_to_report(
    base: &Extracted,
    settings: &ReduceSettings,
) -> (Vec<(ObservationKind, usize, f64)>, Vec<usize>) {
    let want = |k: ObservationKind| settings.kinds.contains(&k);
    let contact_ok = |c: usize| settings.contacts.as_ref().is_none_or(|v| v.contains(&c));
    let bead_ok = |b: usize| settings.beads.as_ref().is_none_or(|v| v.contains(&b));
    let mut merged = Vec::new();
    let mut items: Vec<(ObservationKind, usize, f64)> = Vec::new();
    for c in base.contacts.iter().flatten() {
        if c.merged && !settings.keep_merged {
            merged.push(c.contact);
            continue;
        }
        if !contact_ok(c.contact) {
            continue;
        }
        if want(ObservationKind::ArrivalTime) {
            items.push((ObservationKind::ArrivalTime, c.contact, c.arrival_time));
        }
        if want(ObservationKind::PeakForce) {
            items.push((ObservationKind::PeakForce, c.contact, c.peak_force));
        }
    }
    for (i, p) in base.peaks.iter().enumerate() {
        if let Some((v, t)) = p {
            if !bead_ok(i + 1) {
                continue;
            }
            if want(ObservationKind::PeakDisplacement) {
                items.push((ObservationKind::PeakDisplacement, i + 1, *v));
            }
            if want(ObservationKind::TimeToPeak) {
                items.push((ObservationKind::TimeToPeak, i + 1, *t));
            }
        }
    }
    if want(ObservationKind::WaveSpeed) {
        if let Some(s) = base.speed {
            items.push((ObservationKind::WaveSpeed, 0, s));
        }
    }
    (items, merged)
}

/// The beads (an inclusive range) whose traces an observation is computed from: contact
/// `c`'s approach uses beads `c` and `c + 1` (the wall contact `N` bead `N` alone, eq. 3),
/// a bead's peak its own trace, the wave speed every contact.
fn beads_of(kind: ObservationKind, index: usize, n: usize) -> (usize, usize) {
    match kind {
        ObservationKind::ArrivalTime | ObservationKind::PeakForce => (index, (index + 1).min(n)),
        ObservationKind::PeakDisplacement | ObservationKind::TimeToPeak => (index, index),
        ObservationKind::WaveSpeed => (1, n),
    }
}

/// Each off-diagonal entry of a correlation matrix that is not positive definite is
/// multiplied by this until it is (shrinkage toward independence).
const CORRELATION_SHRINK: f64 = 0.95;

/// The correlations of the kept observations (module docs, "Correlations"): for every
/// pair that shares a bead's trace, the Pearson correlation over the replicas in which
/// both lie in their bulk, referred to the sigmas (the floors are independent). Pairs
/// without a common bead are independent by construction (each bead's noise is its
/// own) and left at 0, which also keeps the estimate free of the sampling noise of
/// thousands of null pairs. Shrunk toward 0 until positive definite.
fn bootstrap_correlations(
    items: &[(ObservationKind, usize, f64)],
    aligned: &[Vec<Option<f64>>],
    kept: &[(usize, [f64; 2], f64)],
    observations: &Observations,
    n: usize,
) -> Vec<Correlation> {
    let rows = observations.as_slice();
    let mut list = Vec::new();
    for a in 0..kept.len() {
        let (ia, ra, sa) = kept[a];
        let (lo_a, hi_a) = beads_of(items[ia].0, items[ia].1, n);
        for b in a + 1..kept.len() {
            let (ib, rb, sb) = kept[b];
            let (lo_b, hi_b) = beads_of(items[ib].0, items[ib].1, n);
            if hi_a < lo_b || hi_b < lo_a || sa <= 0.0 || sb <= 0.0 {
                continue;
            }
            let inside = |x: f64, r: [f64; 2]| x >= r[0] && x <= r[1];
            let pairs: Vec<(f64, f64)> = aligned[ia]
                .iter()
                .zip(&aligned[ib])
                .filter_map(|(x, y)| match (x, y) {
                    (Some(x), Some(y)) if inside(*x, ra) && inside(*y, rb) => Some((*x, *y)),
                    _ => None,
                })
                .collect();
            let Some(rho) = pearson(&pairs) else { continue };
            let rho = rho * sa * sb / (rows[a].sigma * rows[b].sigma);
            if rho != 0.0 && rho.is_finite() {
                list.push(Correlation {
                    a,
                    b,
                    rho: rho.clamp(-0.999, 0.999),
                });
            }
        }
    }
    for _ in 0..200 {
        if observations.clone().with_correlations(list.clone()).is_ok() {
            return list;
        }
        for c in &mut list {
            c.rho *= CORRELATION_SHRINK;
        }
    }
    Vec::new()
}

/// Pearson correlation of pairs (None for fewer than 3 or a constant coordinate).
fn pearson(pairs: &[(f64, f64)]) -> Option<f64> {
    if pairs.len() < 3 {
        return None;
    }
    let k = pairs.len() as f64;
    let (mx, my) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / k, b + y / k));
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for (x, y) in pairs {
        sxx += (x - mx) * (x - mx);
        syy += (y - my) * (y - my);
        sxy += (x - mx) * (y - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// The longest run of rows `0..len` in which every series has a sample (the first
/// of equal ones).
fn complete_run(len: usize, series: &[(usize, &Vec<Option<f64>>)]) -> std::ops::Range<usize> {
    let complete = |i: usize| {
        series
            .iter()
            .all(|(_, c)| c.get(i).is_some_and(Option::is_some))
    };
    let mut best = 0..0;
    let mut start = 0;
    for i in 0..=len {
        if i == len || !complete(i) {
            if i - start > best.len() {
                best = start..i;
            }
            start = i + 1;
        }
    }
    best
}

/// Reduces each recording of `set` on its own (see [`beadfit_core::dataset::RecordingSet`]):
/// a contact's force and arrival come only from two beads of the same recording, and a
/// bead filmed in several recordings gives observations in each. The observations are
/// named by recording (the `recording` column of observations.csv) unless the set is
/// one merged strike ([`RecordingSet::same_strike`](beadfit_core::dataset::RecordingSet::same_strike)),
/// which reduces exactly as [`reduce`] of the merged traces.
///
/// Recording `name` draws its bootstrap from the seed [`recording_seed`]`(settings.seed,
/// name)`, keyed by its name and never by its position, and the set lists its recordings
/// in name order: the same files given in another order give the same observations to
/// the bit. One merged strike uses `settings.seed` as [`reduce`] does. `noise` lists every recording's beads in recording order (a bead once per
/// recording that films it); `merged` the contacts left out in any recording.
///
/// # Errors
/// [`ReduceError::Recordings`] for a requested contact (`settings.contacts`) whose two
/// beads are filmed only in different recordings (naming both);
/// [`ReduceError::Recording`] naming the recording and its file when one gives no
/// usable pulse or peak or is not uniformly sampled. A recording whose pulses and peaks
/// are all unstable under the noise ([`UNSTABLE_FRACTION`]) is left out instead, listed
/// in `unstable` (its beads' noise entries are NaN).
pub fn reduce_recordings(
    set: &beadfit_core::dataset::RecordingSet,
    setup: &Setup,
    settings: &ReduceSettings,
) -> Result<Reduced, ReduceError> {
    reduce_recordings_with(set, setup, settings, None)
}

/// The model traces of a recording, for [`reduce_recordings_at_model`].
pub type ModelOf<'a> =
    &'a (dyn Fn(&beadfit_core::dataset::Recording) -> Result<Traces, ReduceError> + Sync);

/// [`reduce_recordings`] with the noise calibrated on a model of each recording
/// ([`reduce_at_model`]): `model` gives the noise-free traces of a recording (the fitted
/// model's, e.g. by [`model_traces`] at its striker speed and time origin).
///
/// # Errors
/// As [`reduce_recordings`] and [`reduce_at_model`], naming the recording.
pub fn reduce_recordings_at_model(
    set: &beadfit_core::dataset::RecordingSet,
    setup: &Setup,
    settings: &ReduceSettings,
    model: ModelOf<'_>,
) -> Result<Reduced, ReduceError> {
    reduce_recordings_with(set, setup, settings, Some(model))
}

fn reduce_recordings_with(
    set: &beadfit_core::dataset::RecordingSet,
    setup: &Setup,
    settings: &ReduceSettings,
    model: Option<ModelOf<'_>>,
) -> Result<Reduced, ReduceError> {
    let n = setup.n_beads();
    if let Some(contacts) = &settings.contacts {
        set.check_contacts(contacts, n)?;
    }
    let recordings = set.recordings();
    let one_of = |rec: &beadfit_core::dataset::Recording, s: &ReduceSettings| match model {
        None => reduce(&rec.traces, setup, s),
        Some(m) => reduce_at_model(&rec.traces, &m(rec)?, setup, s),
    };
    if set.is_same_strike() {
        let rec = recordings
            .first()
            .ok_or_else(|| ReduceError::Empty("no traces".into()))?;
        return one_of(rec, settings);
    }
    let mut items = Vec::new();
    let mut noise = Vec::new();
    let mut merged = Vec::new();
    let mut incomplete = Vec::new();
    let mut unstable = Vec::new();
    let mut unmodelled = Vec::new();
    let mut correlations = Vec::new();
    let mut bead_correlations = Vec::new();
    let mut reference_frames = Vec::new();
    let mut windows = std::collections::BTreeMap::new();
    let mut cut = Vec::new();
    for rec in recordings {
        let s = ReduceSettings {
            seed: recording_seed(settings.seed, &rec.name),
            ..settings.clone()
        };
        let one = match one_of(rec, &s) {
            Ok(one) => Some(one),
            // A recording whose pulses and peaks are all unstable is left out, and
            // reported, rather than losing the other recordings.
            Err(ReduceError::AllUnstable(list)) => {
                unstable.extend(list.into_iter().map(|u| Unstable {
                    recording: Some(rec.name.clone()),
                    ..u
                }));
                None
            }
            // A recording whose every pulse the record cuts is left out, and reported.
            Err(ReduceError::AllCut(list)) => {
                cut.extend(list.into_iter().map(|c| CutPulse {
                    recording: Some(rec.name.clone()),
                    ..c
                }));
                None
            }
            // A recording the model has no point for (it gave the fit no observation).
            Err(ReduceError::NoModel(why)) => {
                unmodelled.push((rec.name.clone(), why));
                None
            }
            Err(e) => {
                return Err(ReduceError::Recording {
                    name: rec.name.clone(),
                    file: rec.file().to_path_buf(),
                    cause: Box::new(e),
                })
            }
        };
        let Some(one) = one else {
            // A recording left out keeps one entry per filmed bead in `noise` (unknown)
            // and in `reference_frames`.
            noise.extend(rec.traces.bead_indices().map(|b| (b, f64::NAN)));
            reference_frames.extend(rec.traces.bead_indices().map(|b| (b, 0)));
            continue;
        };
        let offset = items.len();
        correlations.extend(one.observations.correlations().iter().map(|c| Correlation {
            a: c.a + offset,
            b: c.b + offset,
            rho: c.rho,
        }));
        items.extend(one.observations.iter().map(|o| (rec.name.clone(), *o)));
        if let Some(w) = one
            .observations
            .window(beadfit_core::dataset::SINGLE_RECORDING)
        {
            windows.insert(rec.name.clone(), *w);
        }
        cut.extend(one.cut.into_iter().map(|c| CutPulse {
            recording: Some(rec.name.clone()),
            ..c
        }));
        incomplete.extend(one.incomplete.into_iter().map(|i| IncompleteRecord {
            recording: Some(rec.name.clone()),
            ..i
        }));
        noise.extend(one.noise);
        reference_frames.extend(one.reference_frames);
        bead_correlations.extend(one.bead_correlations.into_iter().map(|c| BeadCorrelation {
            recording: Some(rec.name.clone()),
            ..c
        }));
        unstable.extend(one.unstable.into_iter().map(|u| Unstable {
            recording: Some(rec.name.clone()),
            ..u
        }));
        for c in one.merged {
            if !merged.contains(&c) {
                merged.push(c);
            }
        }
    }
    if items.is_empty() {
        return Err(ReduceError::Empty("no recordings".into()));
    }
    merged.sort_unstable();
    Ok(Reduced {
        cut,
        observations: Observations::with_recordings(items, n)?
            .with_correlations(correlations)?
            .with_windows(windows)?,
        noise,
        bead_correlations,
        reference_frames,
        merged,
        rows: 0..0,
        incomplete,
        unstable,
        unmodelled,
    })
}

/// The bootstrap seed of the recording `name` under the study's `seed`: the 64-bit
/// FNV-1a hash of the name's bytes, xor the seed, through the SplitMix64 finalizer
/// (Steele, Lea & Flood 2014), so nearby seeds and names give unrelated streams. A
/// recording's random stream is keyed by what it is, never by where it stands in a list.
pub fn recording_seed(seed: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut z = (h ^ seed).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Sample standard deviation (0 with fewer than two values).
fn sample_sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Median of a non-empty slice.
fn median(v: &[f64]) -> f64 {
    let mut w = v.to_vec();
    w.sort_by(|a, b| a.total_cmp(b));
    let n = w.len();
    if n % 2 == 1 {
        w[n / 2]
    } else {
        0.5 * (w[n / 2 - 1] + w[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn pure_noise_gives_no_significant_peak_and_a_real_one_does() {
        let sd = 0.5e-6;
        let d = Normal::new(0.0, sd).unwrap();
        let (mut noise_peaks, mut real_peaks) = (0, 0);
        for seed in 0..200 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            // A bead the wave never reached: 1000 samples of noise about its rest.
            let flat: Vec<f64> = (0..1000).map(|_| d.sample(&mut rng)).collect();
            let top = flat.iter().copied().fold(f64::MIN, f64::max);
            noise_peaks += usize::from(significant_peak(&flat, top, noise_sd(&flat), 5.0));
            // A bead with a pulse of 8 sd at sample 500.
            let bump: Vec<f64> = (0..1000)
                .map(|i| {
                    let x = (i as f64 - 500.0) / 40.0;
                    8.0 * sd * (-0.5 * x * x).exp() + d.sample(&mut rng)
                })
                .collect();
            let top = bump.iter().copied().fold(f64::MIN, f64::max);
            real_peaks += usize::from(significant_peak(&bump, top, noise_sd(&bump), 5.0));
        }
        // A noise trace passes with probability ~1.4e-3, so 3 or more of 200 happen
        // with probability ~3e-3; 8 sd pulses sit 3 sd above the margin.
        assert!(noise_peaks <= 2, "{noise_peaks} of 200");
        assert!(real_peaks >= 198, "{real_peaks} of 200");
    }

    #[test]
    fn noise_sd_of_white_noise_on_a_smooth_signal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let d = Normal::new(0.0, 1e-6).unwrap();
        let u: Vec<f64> = (0..5000)
            .map(|j| 4e-5 * (1.0 - (-(j as f64) / 300.0).exp()) + d.sample(&mut rng))
            .collect();
        let s = noise_sd(&u);
        assert!((s / 1e-6 - 1.0).abs() < 0.05, "estimated {s:e}");
    }

    #[test]
    fn the_rows_used_should_be_the_longest_run_with_every_bead_present() {
        let a: Vec<Option<f64>> = vec![Some(0.0); 10];
        let mut b = a.clone();
        b[3] = None; // a dropped frame
        assert_eq!(complete_run(10, &[(1, &a), (2, &b)]), 4..10);
        b[8] = None;
        assert_eq!(complete_run(10, &[(1, &a), (2, &b)]), 4..8);
        b[8] = Some(0.0);
        b[7] = None;
        assert_eq!(
            complete_run(10, &[(1, &a), (2, &b)]),
            0..3,
            "first of the longest"
        );
        assert_eq!(complete_run(10, &[(1, &a)]), 0..10);
    }
}
