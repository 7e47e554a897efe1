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
//! Each replica's noise is measured from its own reference frame, as eq. 1 measures the
//! data (`u(t) = x(t) - x(t0)`, `reference_frames` settings): the reference's noise is
//! then an offset common to every sample of a bead, which the second differences do
//! not see and which moves a displacement peak by its full size (on the virtual nylon
//! experiment in the paper's protocol, peak displacements scattered 1.7 times their
//! white-noise sigmas without it);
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

use beadfit_model::chain::Chain;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use beadfit_core::dataset::{
    Observation, ObservationError, ObservationKind, Observations, SamplingError, Traces,
};
use beadfit_core::observe::{
    incident_pulse_with, peak_interior, wave_speed, ContactObservation, Series,
};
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
    /// Bootstrap replicas for the sigmas. Default 200.
    pub bootstrap: usize,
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
    /// Sigma floor of arrival times, s. Default 1e-7.
    pub arrival_floor_s: f64,
    /// Relative sigma floor of peak forces. Default 0.005.
    pub force_floor_rel: f64,
    /// Sigma floor of peak displacements, m. Default 1e-7.
    pub displacement_floor_m: f64,
    /// Sigma floor of times to peak, s. Default 1e-6.
    pub time_floor_s: f64,
    /// Relative sigma floor of the wave speed. Default 0.001.
    pub speed_floor_rel: f64,
    /// The traces' displacements are measured from the mean position in this many
    /// leading frames (eq. 1's reference frame; `beadfit measure`'s
    /// `reference_frames`, default 1: the first frame), so the reference's own noise
    /// is a constant offset of every displacement of a bead, of sd `s / sqrt(m)`, that
    /// second differences cannot see. The bootstrap draws it (module docs). 0: the
    /// traces are absolute positions, with no common offset. Default 1.
    pub reference_frames: usize,
    /// Remove the noise bias of every observable by the bootstrap (module docs).
    /// Default true: with the replicas measured from their own reference frame, it
    /// halves the peak forces' noise bias (mean z +0.22 to +0.10 over 1,179 peak forces of
    /// 40 nylon virtual experiments in the paper's protocol) without adding scatter, and
    /// the fits' mean errors over 40 virtual experiments each (in fit sds) go from
    /// -0.35 / -0.68 to -0.08 / -0.26 (nylon E / alpha, paper's protocol), -0.54 / -0.62
    /// to -0.39 / -0.64 (steel) and -0.43 / +0.09 to -0.12 / +0.29 (PTFE):
    /// studies/observables/README.md and studies/protocol/README.md.
    pub bias_correction: bool,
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
            bootstrap: 200,
            seed: 1,
            noise: None,
            noise_floor_sigmas: 5.0,
            keep_merged: true,
            arrival_floor_s: 1e-7,
            force_floor_rel: 0.005,
            displacement_floor_m: 1e-7,
            time_floor_s: 1e-6,
            speed_floor_rel: 0.001,
            reference_frames: 1,
            bias_correction: true,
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
    /// Estimated displacement noise per measured bead (bead, sd in m).
    pub noise: Vec<(usize, f64)>,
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

/// Per-trace observables of one (possibly perturbed) data set.
struct Extracted {
    contacts: Vec<Option<ContactObservation>>,
    peaks: Vec<Option<(f64, f64)>>,
    speed: Option<f64>,
}

fn extract(u: &[Option<Vec<f64>>], t0: f64, dt: f64, g: &Geometry, floors: &[f64]) -> Extracted {
    let n = g.n;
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
            incident_pulse_with(series, &g.settings, floors[k], min_prominence).map(|p| {
                ContactObservation {
                    contact: k + 1,
                    arrival_time: p.arrival_time,
                    peak_force: p.peak,
                    merged: p.merged,
                }
            })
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
    let found: Vec<ContactObservation> = contacts
        .iter()
        .flatten()
        .filter(|c| !c.merged)
        .copied()
        .collect();
    let speed = wave_speed(&found, &g.positions, g.range).map(|w| w.speed);
    Extracted {
        contacts,
        peaks,
        speed,
    }
}

/// Reduces traces to observations (see the module docs).
pub fn reduce(
    traces: &Traces,
    setup: &Setup,
    settings: &ReduceSettings,
) -> Result<Reduced, ReduceError> {
    let dt = traces.sample_interval(beadfit_core::dataset::DEFAULT_SAMPLING_REL_TOL)?;
    let chain = Chain::from_setup(setup)?;
    let n = chain.len();
    // Observables need a contiguous, uniformly sampled record: the rows used are the
    // longest run (the first of equal ones) in which every bead with at least 3
    // samples has one. A dropped frame (a row of empty cells) thus splits the record
    // and nothing is interpolated across it; the rows left out are reported.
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
    let t0 = traces.time_s()[rows.start];
    let mut u: Vec<Option<Vec<f64>>> = vec![None; n];
    for (bead, cells) in &used {
        u[bead - 1] = Some(
            cells[rows.clone()]
                .iter()
                .map(|c| c.unwrap_or(0.0))
                .collect(),
        );
    }
    let noise: Vec<(usize, f64)> = u
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            s.as_ref()
                .map(|s| (i + 1, settings.noise.unwrap_or_else(|| noise_sd(s))))
        })
        .collect();
    let sd_of = |bead: usize| noise.iter().find(|(b, _)| *b == bead).map_or(0.0, |x| x.1);
    let delta_sd: Vec<f64> = (0..n)
        .map(|k| {
            if k + 1 < n {
                (sd_of(k + 1).powi(2) + sd_of(k + 2).powi(2)).sqrt()
            } else {
                sd_of(k + 1)
            }
        })
        .collect();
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
    let base = extract(&u, t0, dt, &g, &floors);

    // The observations to report, from the unperturbed data.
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
    if items.is_empty() {
        return Err(ReduceError::Empty("no pulse or peak found".into()));
    }

    // Parametric bootstrap: every replica's value of every item.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(settings.seed);
    let mut replicas = vec![Vec::with_capacity(settings.bootstrap); items.len()];
    for _ in 0..settings.bootstrap {
        let perturbed: Vec<Option<Vec<f64>>> = u
            .iter()
            .enumerate()
            .map(|(i, s)| {
                s.as_ref().map(|s| {
                    let sd = sd_of(i + 1);
                    match Normal::new(0.0, sd) {
                        Ok(d) if sd > 0.0 => {
                            let e: Vec<f64> = s.iter().map(|_| d.sample(&mut rng)).collect();
                            // The reference's noise, common to every sample (eq. 1).
                            let m = settings.reference_frames.min(e.len());
                            let offset = if m > 0 {
                                e[..m].iter().sum::<f64>() / m as f64
                            } else {
                                0.0
                            };
                            s.iter().zip(&e).map(|(x, n)| x + n - offset).collect()
                        }
                        _ => s.clone(),
                    }
                })
            })
            .collect();
        let e = extract(&perturbed, t0, dt, &g, &floors);
        for (slot, &(kind, index, _)) in replicas.iter_mut().zip(&items) {
            let v = match kind {
                ObservationKind::ArrivalTime => e.contacts[index - 1].map(|c| c.arrival_time),
                ObservationKind::PeakForce => e.contacts[index - 1].map(|c| c.peak_force),
                ObservationKind::PeakDisplacement => e.peaks[index - 1].map(|p| p.0),
                ObservationKind::TimeToPeak => e.peaks[index - 1].map(|p| p.1),
                ObservationKind::WaveSpeed => e.speed,
            };
            if let Some(v) = v {
                slot.push(v);
            }
        }
    }
    // A correction needs most replicas to have found the observable.
    let min_count = settings.bootstrap.div_ceil(2).max(2);
    let mut unstable = Vec::new();
    let observations = items
        .iter()
        .zip(&replicas)
        .filter_map(|(&(kind, index, value), r)| {
            let (bulk, fraction) = if settings.bootstrap >= 2 {
                bulk_of(r, settings.bootstrap)
            } else {
                (r.clone(), 0.0)
            };
            if fraction > UNSTABLE_FRACTION {
                unstable.push(Unstable {
                    recording: None,
                    kind,
                    index,
                    fraction,
                });
                return None;
            }
            let r = &bulk;
            let boot = sample_sd(r);
            let floor = match kind {
                ObservationKind::ArrivalTime => settings.arrival_floor_s,
                ObservationKind::PeakForce => settings.force_floor_rel * value.abs(),
                ObservationKind::PeakDisplacement => settings.displacement_floor_m,
                ObservationKind::TimeToPeak => settings.time_floor_s,
                ObservationKind::WaveSpeed => settings.speed_floor_rel * value.abs(),
            };
            let value = if settings.bias_correction && r.len() >= min_count {
                2.0 * value - median(r)
            } else {
                value
            };
            Some(Observation {
                kind,
                index,
                value,
                sigma: (boot * boot + floor * floor).sqrt().max(f64::MIN_POSITIVE),
            })
        })
        .collect::<Vec<_>>();
    if observations.is_empty() {
        return Err(ReduceError::AllUnstable(unstable));
    }
    let incomplete = if rows != (0..traces.len()) {
        let t = traces.time_s();
        vec![IncompleteRecord {
            recording: None,
            len: traces.len(),
            rows: rows.clone(),
            time_s: (t[rows.start], t[rows.end - 1]),
        }]
    } else {
        Vec::new()
    };
    Ok(Reduced {
        observations: Observations::new(observations, n)?,
        noise,
        merged,
        rows,
        incomplete,
        unstable,
    })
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
/// Recording `r` (0-based, in the order given) draws its bootstrap from the seed
/// `settings.seed + r * 0x9E3779B97F4A7C15` (wrapping), so the result does not depend on
/// the order of evaluation, and a single recording uses `settings.seed` as [`reduce`]
/// does. `noise` lists every recording's beads in recording order (a bead once per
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
    let n = setup.n_beads();
    if let Some(contacts) = &settings.contacts {
        set.check_contacts(contacts, n)?;
    }
    let recordings = set.recordings();
    if set.is_same_strike() {
        let traces = &recordings
            .first()
            .ok_or_else(|| ReduceError::Empty("no traces".into()))?
            .traces;
        return reduce(traces, setup, settings);
    }
    let mut items = Vec::new();
    let mut noise = Vec::new();
    let mut merged = Vec::new();
    let mut incomplete = Vec::new();
    let mut unstable = Vec::new();
    for (r, rec) in recordings.iter().enumerate() {
        let s = ReduceSettings {
            seed: settings
                .seed
                .wrapping_add((r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)),
            ..settings.clone()
        };
        let one = match reduce(&rec.traces, setup, &s) {
            Ok(one) => one,
            // A recording whose pulses and peaks are all unstable is left out, and
            // reported, rather than losing the other recordings.
            Err(ReduceError::AllUnstable(list)) => {
                unstable.extend(list.into_iter().map(|u| Unstable {
                    recording: Some(rec.name.clone()),
                    ..u
                }));
                // Keep `noise` one entry per filmed bead of every recording (unknown).
                noise.extend(rec.traces.bead_indices().map(|b| (b, f64::NAN)));
                continue;
            }
            Err(e) => {
                return Err(ReduceError::Recording {
                    name: rec.name.clone(),
                    file: rec.file().to_path_buf(),
                    cause: Box::new(e),
                })
            }
        };
        items.extend(one.observations.iter().map(|o| (rec.name.clone(), *o)));
        incomplete.extend(one.incomplete.into_iter().map(|i| IncompleteRecord {
            recording: Some(rec.name.clone()),
            ..i
        }));
        noise.extend(one.noise);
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
        observations: Observations::with_recordings(items, n)?,
        noise,
        merged,
        rows: 0..0,
        incomplete,
        unstable,
    })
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
