//! The incident pulse by a local rule: everything the rule reads lies in a bounded window
//! around the pulse (docs/model.md, "What a recording is": an observable of a pulse depends on
//! the samples near it only). [`super::incident_pulse`] and its variants, which the data
//! reduction and the forward model share, are this rule with the settings' window.
//!
//! **The rule.** The incident pulse is the first local maximum that reaches
//! `min_peak_fraction` of the record's largest value and stands out by at least
//! `prominence` of its height (and the caller's floor) above its base, the higher of
//! the lowest values on either side within the window, before the series rises above
//! the peak. A candidate peak at `t_p` reads the samples in `[t_p - W, t_p + W]`,
//! `W = window_rises` times its rise `tau` (the time from the rising crossing of half
//! its peak, above zero, to the peak; at least [`MIN_PULSE_WINDOW`] samples), and the
//! `crossing_fit_half_width` samples around its crossings; the bases are the lowest
//! values of the series interpolated linearly over the window, so they are continuous in
//! the window's edges. The arrival (FWHM centre above the base), the refined crossings
//! and the peak fit are those of [`super::incident_pulse`].
//!
//! **Locality.** Nothing outside the window depends on the record: a record extended or
//! cut outside it, or given more frames at rest before the pulse, gives the same pulse
//! (to the bit for an extension or a cut; up to the rounding of shifted indices for
//! frames added before). A pulse whose window the record cuts is not measured
//! ([`NoPulse`]): cut by the end when the window or a crossing's line reaches past the
//! last sample; cut by the start when the window reaches before the first sample and
//! the scan of its left base neither stops at a sample above the peak nor meets an open
//! contact (a force of exactly 0: the record starts at rest, as the forward model's does
//! at impact, and samples before it read as 0); cut by a gap when a sample it reads is
//! missing.
//!
//! **The one global test.** Which local maxima are candidates at all is decided against
//! the whole record: `min_peak_fraction` of its largest value (and the caller's floor).
//! Judged by its own window alone, a bump at rest is a pulse of its own: the forward
//! model's precursor ahead of the wave carries integration wiggles of 1e-10 N, which a
//! window-local threshold took for PTFE's incident pulses at contacts 41-47 (2.4 ms
//! early). The test is discrete: a change of the record far from a pulse moves no value
//! the pulse gives, and changes which pulse is found only where a candidate's peak lies
//! within a hair of the threshold (a reflection 50 times the incident pulse, say).
//!
//! **Before this rule** the bases reached to the next rise above the peak or the record's
//! end, so on the PTFE chain, which stays compressed between the incident pulse and the
//! wall's reflection, cutting a noise-free record from 9 to 7 ms moved the arrivals of
//! contacts 26-43 by 3-40 us.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::{
    finite_max, fitted_peak, parabola_vertex, refined_crossing_padded, ObservableSettings, Pulse,
    Series, PEAK_FIT_MAX_HALF_WIDTH,
};

/// Default window of [`incident_pulse_outcome`], in rises: 4, two full widths at half
/// maximum of a symmetric pulse on each side of its peak. A smooth pulse's force falls
/// to its base within it (a solitary wave's, to 1e-3 of its peak); a damped pulse's long
/// tail is cut there, by both data and model alike.
pub const DEFAULT_PULSE_WINDOW: f64 = 4.0;

/// Why [`incident_pulse_outcome`] measured no incident pulse.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoPulse {
    /// No local maximum passes the rule within the record.
    NotFound,
    /// The first candidate's window reaches before the record's first sample, and the
    /// record does not start at rest there (module docs, "The pulse's window").
    CutByStart,
    /// The first candidate's window, or the samples its crossings' lines read, reach past
    /// the record's last sample: more samples could change the pulse.
    CutByEnd,
    /// A sample the pulse's window reads is missing or not finite (a gap in the record).
    CutByGap,
    /// Found, but a window twice as wide would reach past the record's end: measured
    /// data leave such a pulse out (`beadfit_measure::reduce`), since the model at
    /// parameters a little away from the data's would find its window cut.
    NearEnd,
    /// Found, but a larger pulse rises above it within a window twice its own: near the
    /// wall or an impurity the incident pulse rides into another, and which one the rule
    /// takes can differ between data and model. Measured data leave it out.
    Ambiguous,
}

impl NoPulse {
    /// Whether the record cut the pulse (start, end or a gap), rather than held none.
    pub fn is_cut(self) -> bool {
        !matches!(self, NoPulse::NotFound)
    }
}

impl fmt::Display for NoPulse {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NoPulse::NotFound => "no pulse in the record",
            NoPulse::CutByStart => "the pulse's window starts before the record",
            NoPulse::CutByEnd => "the pulse's window ends after the record",
            NoPulse::CutByGap => "the pulse's window holds a missing or non-finite sample",
            NoPulse::NearEnd => {
                "a window twice the pulse's would end after the record (too near its end)"
            }
            NoPulse::Ambiguous => {
                "a larger pulse rises above it within twice its window (the data's and the \
                 model's pulse could differ)"
            }
        })
    }
}

/// The incident pulse of a force series by the local rule (module docs), with a window of
/// `window_rises` rises on each side of the peak ([`DEFAULT_PULSE_WINDOW`]), saying why
/// there is none: none in the record, or one the record cuts. The result depends on the samples of
/// the first candidate's window (and those before it) only: it is the same in every
/// extension of the series past that window, and in every series that holds the same
/// samples there.
///
/// # Errors
/// [`NoPulse`].
pub fn incident_pulse_outcome(
    s: Series,
    settings: &ObservableSettings,
    window_rises: f64,
    floor: f64,
    min_prominence: impl Fn(f64) -> f64,
) -> Result<Pulse, NoPulse> {
    let f = s.values;
    let n = f.len();
    if n < 3 {
        return Err(NoPulse::NotFound);
    }
    let max = finite_max(f);
    if max.is_nan() || max <= 0.0 {
        return Err(NoPulse::NotFound);
    }
    // Eligibility: min_peak_fraction of the record's largest value (module docs, "The
    // one global test").
    let threshold = (settings.min_peak_fraction * max).max(floor);
    let h = settings.crossing_fit_half_width;
    let mut p = 1;
    while p + 1 < n {
        let fp = f[p];
        if !(fp.is_finite() && fp > 0.0 && fp >= threshold && fp >= f[p - 1] && fp > f[p + 1]) {
            p += 1;
            continue;
        }
        let window = pulse_window(f, p, window_rises)?;
        let left = window_min(f, p, window.lo, -1)?;
        if !left.complete {
            return Err(NoPulse::CutByStart);
        }
        // The window must end in the record, with the sample after its edge for the
        // interpolated base (the peak fit, which reads up to PEAK_FIT_MAX_HALF_WIDTH + 1
        // samples past the peak, lies inside it).
        let end = window.hi.ceil();
        if end > (n - 1) as f64 {
            return Err(NoPulse::CutByEnd);
        }
        let right = window_min(f, p, window.hi, 1)?;
        if !right.complete {
            return Err(NoPulse::CutByEnd);
        }
        let base = left.min.max(right.min);
        if fp - base < (settings.prominence * fp).max(min_prominence(fp)) {
            // A shoulder or a noise bump, not a pulse.
            p += 1;
            continue;
        }
        let peak = fitted_peak(f, p, base, settings.peak_fit_level);
        // Half maximum above the higher base: the classic FWHM when the force returns to
        // zero, the width above the plateau when the chain stays compressed.
        let half = base + 0.5 * (peak - base);
        // The peak's position, continuous in the data (where the largest sample moves to
        // a neighbour, both three-sample parabolas put the vertex half-way between them):
        // the crossing lines stay on their own flank.
        let x_peak = p as f64 + parabola_vertex(f, p).unwrap_or(0.0);
        let mut i = p;
        while i > 0 && f[i - 1] >= half {
            i -= 1;
        }
        // Both bases lie below `half`, so each crossing lies inside the window.
        if i == 0 {
            return Err(NoPulse::CutByStart);
        }
        let left_half = {
            let (a, b) = (f[i - 1], f[i]);
            let x = (i - 1) as f64 + (half - a) / (b - a);
            // The line reads up to `h` samples before the crossing: recorded ones, or a
            // record that starts at rest, read as at rest before its first sample.
            if x - h < 0.0 && !left.at_rest {
                return Err(NoPulse::CutByStart);
            }
            s.time(refined_crossing_padded(f, x, half, x_peak, h, left.at_rest).unwrap_or(x))
        };
        let mut j = p;
        while j + 1 < n && f[j + 1] >= half {
            j += 1;
        }
        if j + 1 >= n {
            return Err(NoPulse::CutByEnd);
        }
        let right_half = {
            let (a, b) = (f[j], f[j + 1]);
            let x = j as f64 + (a - half) / (a - b);
            // The line reads up to `h` samples past the crossing: they must be recorded.
            if (x + h).ceil() > (n - 1) as f64 {
                return Err(NoPulse::CutByEnd);
            }
            s.time(refined_crossing_padded(f, x, half, x_peak, h, false).unwrap_or(x))
        };
        return Ok(Pulse {
            peak_index: p,
            peak_time: s.time(p as f64),
            peak,
            left_half,
            right_half,
            arrival_time: 0.5 * (left_half + right_half),
            merged: right.min >= 0.5 * fp,
            overlapped: right.above,
        });
    }
    // Still rising at the record's end, above the floor: a pulse may peak after it.
    let (last, before) = (f[n - 1], f[n - 2]);
    if last > floor.max(0.0) && last >= before {
        return Err(NoPulse::CutByEnd);
    }
    Err(NoPulse::NotFound)
}

/// The window of a candidate peak at sample `p`, as fractional sample indices (module
/// docs, "The pulse's window").
#[derive(Debug, Clone, Copy)]
struct PulseWindow {
    lo: f64,
    hi: f64,
}

/// The window `[x_p - W, x_p + W]` of the candidate peak at `p`: `W = K tau`, at least
/// [`MIN_PULSE_WINDOW`] samples, with `K = window` and `tau` the time from the rising
/// crossing of half the peak to the peak (`x_p` the three-sample vertex). A rise that
/// does not start below half the peak within the record (the record starts on the pulse,
/// or the chain is precompressed above half of it) takes its crossing at the lowest
/// sample before the peak, or the record's start.
///
/// # Errors
/// [`NoPulse::CutByGap`] for a non-finite sample on the rise.
fn pulse_window(f: &[f64], p: usize, window: f64) -> Result<PulseWindow, NoPulse> {
    let fp = f[p];
    let level = 0.5 * fp;
    let mut i = p;
    while i > 0 && f[i - 1] > level {
        if !f[i - 1].is_finite() {
            return Err(NoPulse::CutByGap);
        }
        if f[i - 1] > fp {
            break;
        }
        i -= 1;
    }
    let x_cross = if i > 0 && f[i - 1] <= level {
        let (a, b) = (f[i - 1], f[i]);
        (i - 1) as f64 + if b > a { (level - a) / (b - a) } else { 1.0 }
    } else {
        i as f64
    };
    let x_peak = p as f64 + parabola_vertex(f, p).unwrap_or(0.0);
    let w = (window * (x_peak - x_cross)).max(MIN_PULSE_WINDOW);
    Ok(PulseWindow {
        lo: x_peak - w,
        hi: x_peak + w,
    })
}

/// Fewest samples on each side of a pulse's peak in its window: room for the peak fit
/// ([`PEAK_FIT_MAX_HALF_WIDTH`]) and a sample more.
pub const MIN_PULSE_WINDOW: f64 = PEAK_FIT_MAX_HALF_WIDTH as f64 + 2.0;

/// A base of a pulse: the lowest value of the series on one side of the peak within the
/// window.
#[derive(Debug, Clone, Copy)]
struct WindowMin {
    min: f64,
    /// The window's side lies in the record, or the scan ended before leaving it at a
    /// sample above the peak; on the left, also a scan that met an open contact (a force
    /// of exactly 0: the record starts at rest, read as at rest before it).
    complete: bool,
    /// The scan met a sample of exactly 0.
    at_rest: bool,
    /// The scan stopped at a sample above the peak inside the window.
    above: bool,
}

/// The lowest value of the piecewise-linear series `f` from the peak at `p` to the
/// window's edge `edge` (fractional index) in direction `dir` (-1 left, +1 right),
/// stopping before the first sample above the peak: the samples inside and the series
/// interpolated at the edge, so that the base is continuous in the edge's position.
///
/// # Errors
/// [`NoPulse::CutByGap`] for a non-finite sample within the scan.
fn window_min(f: &[f64], p: usize, edge: f64, dir: i64) -> Result<WindowMin, NoPulse> {
    let fp = f[p];
    let n = f.len() as i64;
    let mut min = fp;
    let mut at_rest = false;
    let mut j = p as i64;
    loop {
        let next = j + dir;
        // Past the edge: interpolate between j and next at the edge.
        let beyond = if dir > 0 {
            next as f64 > edge
        } else {
            (next as f64) < edge
        };
        if next < 0 || next >= n {
            // The record ends inside the window (or exactly at its edge).
            let inside = if dir > 0 {
                edge <= j as f64
            } else {
                edge >= j as f64
            };
            return Ok(WindowMin {
                min,
                complete: inside || (dir < 0 && at_rest),
                at_rest,
                above: false,
            });
        }
        let x = f[next as usize];
        if !x.is_finite() {
            return Err(NoPulse::CutByGap);
        }
        if beyond {
            let a = f[j as usize];
            let frac = (edge - j as f64).abs();
            let v = a + frac * (x - a);
            return Ok(WindowMin {
                min: min.min(v),
                complete: true,
                at_rest,
                above: false,
            });
        }
        if x > fp {
            return Ok(WindowMin {
                min,
                complete: true,
                at_rest,
                above: true,
            });
        }
        if x == 0.0 {
            at_rest = true;
        }
        min = min.min(x);
        j = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn gaussian_pulses(dt: f64, n: usize, pulses: &[(f64, f64, f64)]) -> Vec<f64> {
        (0..n)
            .map(|j| {
                let t = j as f64 * dt;
                pulses
                    .iter()
                    .map(|&(c, w, a)| a * (-0.5 * ((t - c) / w).powi(2)).exp())
                    .sum::<f64>()
            })
            .collect()
    }

    fn outcome(v: &[f64], floor: f64) -> Result<Pulse, NoPulse> {
        incident_pulse_outcome(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: v,
            },
            &ObservableSettings::default(),
            DEFAULT_PULSE_WINDOW,
            floor,
            |_| floor,
        )
    }

    /// Random force-like series: rest (exact zeros, or noise clipped at 0), an incident
    /// pulse of random shape, then a plateau, reflections or more noise.
    fn random_record(rng: &mut impl rand::Rng, n: usize) -> Vec<f64> {
        let start = rng.random_range(5.0..60.0);
        let width = rng.random_range(2.0..25.0);
        let plateau = if rng.random_bool(0.4) {
            rng.random_range(0.0..0.7)
        } else {
            0.0
        };
        let noise = if rng.random_bool(0.5) {
            rng.random_range(0.0..0.03)
        } else {
            0.0
        };
        let refl_at = start + rng.random_range(6.0..30.0) * width;
        let refl = rng.random_range(0.0..5.0);
        (0..n)
            .map(|j| {
                let x = j as f64 - start;
                let rise = if x < 0.0 {
                    0.0
                } else {
                    let y = x / width;
                    y * y * (2.0 * (1.0 - y)).exp()
                };
                let fall = if x > width { plateau } else { 0.0 };
                let r = refl * (-0.5 * ((j as f64 - refl_at) / width).powi(2)).exp();
                let e: f64 = noise * (rng.random::<f64>() - 0.5) * 3.4;
                (rise.max(fall) + r + e).max(0.0)
            })
            .collect()
    }

    #[test]
    fn a_pulse_is_the_same_in_every_record_that_holds_its_window() {
        use rand::{Rng, SeedableRng};
        let settings = ObservableSettings::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let (mut found, mut cut) = (0, 0);
        for case in 0..2000 {
            let n = 600;
            let f = random_record(&mut rng, n);
            let full = incident_pulse_outcome(
                Series {
                    t0: 0.0,
                    dt: 1.0,
                    values: &f,
                },
                &settings,
                DEFAULT_PULSE_WINDOW,
                0.05,
                |_| 0.05,
            );
            let Ok(pulse) = full else { continue };
            found += 1;
            // Every prefix either gives the same pulse to the bit, or says it is cut.
            let end = rng.random_range(pulse.peak_index + 1..n);
            let prefix = Series {
                t0: 0.0,
                dt: 1.0,
                values: &f[..end],
            };
            match incident_pulse_outcome(prefix, &settings, DEFAULT_PULSE_WINDOW, 0.05, |_| 0.05) {
                Ok(p) => assert_eq!(p, pulse, "case {case}, cut at {end}"),
                Err(NoPulse::CutByEnd) => cut += 1,
                Err(e) => panic!("case {case}, cut at {end}: {e}"),
            }
            // Frames at rest before the record (on the same clock) change nothing.
            let k = rng.random_range(1..50);
            let mut padded = vec![0.0; k];
            padded.extend(&f);
            let p = incident_pulse_outcome(
                Series {
                    t0: -(k as f64),
                    dt: 1.0,
                    values: &padded,
                },
                &settings,
                DEFAULT_PULSE_WINDOW,
                0.05,
                |_| 0.05,
            )
            .unwrap_or_else(|e| panic!("case {case}, {k} rest frames before: {e}"));
            // The same samples at indices shifted by k: equal up to the rounding of the
            // shifted index arithmetic.
            assert_relative_eq!(p.arrival_time, pulse.arrival_time, max_relative = 1e-12);
            assert_relative_eq!(p.peak, pulse.peak, max_relative = 1e-12);
            assert_eq!(p.merged, pulse.merged, "case {case}");
        }
        // Both branches were exercised many times.
        assert!(found > 1500, "{found} pulses found");
        assert!(cut > 100 && cut < found - 100, "{cut} of {found} cut");
    }

    #[test]
    fn a_record_that_starts_on_the_pulse_cuts_it() {
        let f = gaussian_pulses(1.0, 200, &[(30.0, 6.0, 10.0)]);
        let settings = ObservableSettings::default();
        // From sample 20 on, the rise is there but not the rest before it.
        let late = Series {
            t0: 20.0,
            dt: 1.0,
            values: &f[20..],
        };
        assert_eq!(
            incident_pulse_outcome(late, &settings, DEFAULT_PULSE_WINDOW, 0.0, |_| 0.0),
            Err(NoPulse::CutByStart)
        );
        // A gap inside the window is a cut as well; a gap far after it is not read.
        let mut g = f.clone();
        g[40] = f64::NAN;
        let s = |v: &[f64]| {
            incident_pulse_outcome(
                Series {
                    t0: 0.0,
                    dt: 1.0,
                    values: v,
                },
                &settings,
                DEFAULT_PULSE_WINDOW,
                0.0,
                |_| 0.0,
            )
        };
        assert_eq!(s(&g), Err(NoPulse::CutByGap));
        let mut g = f.clone();
        g[150] = f64::NAN;
        assert_eq!(s(&g), s(&f));
        assert!(s(&f).is_ok());
    }

    #[test]
    fn a_pulse_found_is_the_same_in_every_continuation_of_the_series() {
        use rand::{Rng, SeedableRng};
        // A broad pulse, then the contact open until its window ends.
        let head: Vec<f64> = (0..140)
            .map(|j| (1.0 - ((j as f64 - 50.3) / 18.0).powi(2)).max(0.0))
            .collect();
        let expected = outcome(&head, 0.0).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let mut f = head.clone();
            let len = rng.random_range(1..200);
            // Reflections up to 40 times the pulse (below 1 / min_peak_fraction, the one
            // global test), zeros, noise-free plateaus and shoulders.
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
            assert_eq!(outcome(&f, 0.0), Ok(expected), "continuation {case}");
        }
        // Cut while the record ends inside the window.
        for cut in [55, 66, 100] {
            assert_eq!(
                outcome(&head[..cut], 0.0),
                Err(NoPulse::CutByEnd),
                "cut at {cut}"
            );
        }
        // Agrees with the unbounded rule where the force returns to zero in the window.
        let unbounded = crate::observe::incident_pulse(
            Series {
                t0: 0.0,
                dt: 1.0,
                values: &head,
            },
            &ObservableSettings::default(),
        )
        .unwrap();
        assert_relative_eq!(
            expected.arrival_time,
            unbounded.arrival_time,
            epsilon = 1e-12
        );
        assert_relative_eq!(expected.peak, unbounded.peak, epsilon = 1e-12);
    }
}
