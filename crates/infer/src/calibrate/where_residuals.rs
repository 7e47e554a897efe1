//! Where a fit's residuals are: the evidence a misfit warning states before it suggests a
//! cause (which recordings and contacts hold the chi-square, whether it grows along the
//! chain, whether it sits early or late in the record).
//!
//! Shares are of the sum of squared standardized residuals `((fitted - observed) /
//! sigma)^2` (without the correlations: what a lab reads off residuals.csv). A share is
//! *concentrated* when at most an eighth of the recordings (at least one) hold
//! [`CONCENTRATED_SHARE`] of it: a misfit growing as the square of the contact puts half
//! of it in the last quarter of the chain, which is not a few bad recordings.
//! *Along the chain* compares the contacts (or beads) of the half of the chain nearer the
//! wall with those nearer the striker; *in time*, the observations whose pulse arrives in
//! the later half of the arrivals with the earlier: a ratio of mean squared residual
//! above [`TREND_RATIO`] (or below its inverse) is a trend, which one noise-like misfit
//! (sigmas too small everywhere) does not make.

use serde::Serialize;

/// One observation against the fit, in fit.json and fit.csv.
#[derive(Debug, Clone, Serialize)]
pub struct ResidualRow {
    /// Its recording (`all` for one strike).
    pub recording: String,
    /// Kind (`arrival_time_s`, ...).
    pub kind: &'static str,
    /// Contact, bead or 0.
    pub index: usize,
    /// Observed value.
    pub observed: f64,
    /// Its sigma.
    pub sigma: f64,
    /// Fitted value.
    pub fitted: f64,
    /// (fitted - observed) / sigma.
    pub residual: f64,
}

/// Share of the chi-square that makes a few groups "hold" it (module docs).
pub const CONCENTRATED_SHARE: f64 = 0.5;

/// Ratio of mean squared residuals between the two halves that counts as a trend.
pub const TREND_RATIO: f64 = 3.0;

/// What the residuals show, for the misfit warning.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualPattern {
    /// The recordings holding [`CONCENTRATED_SHARE`] of the chi-square, largest first,
    /// with their shares, when at most an eighth of the recordings (at least one) do
    /// (else empty).
    pub recordings: Vec<(String, f64)>,
    /// Number of recordings.
    pub recording_count: usize,
    /// The largest residuals (up to three): recording, kind, index, residual in sd.
    pub largest: Vec<(String, &'static str, usize, f64)>,
    /// Share of the chi-square per observation kind, largest first.
    pub kinds: Vec<(&'static str, f64)>,
    /// Mean squared residual of the half of the chain nearer the wall over the half
    /// nearer the striker (`None` with fewer than two indices on either side).
    pub along_chain: Option<f64>,
    /// Mean squared residual of the observations whose pulse arrives late over those
    /// arriving early (`None` without arrival times).
    pub late_over_early: Option<f64>,
}

impl ResidualPattern {
    /// The pattern of `rows` (fit.json's residuals) on a chain of `n` beads.
    pub fn of(rows: &[ResidualRow], n: usize) -> ResidualPattern {
        let sq = |r: &ResidualRow| {
            if r.residual.is_finite() {
                r.residual * r.residual
            } else {
                0.0
            }
        };
        let total: f64 = rows.iter().map(sq).sum::<f64>().max(f64::MIN_POSITIVE);
        // By recording.
        let mut by_rec: Vec<(String, f64)> = Vec::new();
        for r in rows {
            match by_rec.iter_mut().find(|(n, _)| *n == r.recording) {
                Some(e) => e.1 += sq(r),
                None => by_rec.push((r.recording.clone(), sq(r))),
            }
        }
        let recording_count = by_rec.len();
        by_rec.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        let mut recordings = Vec::new();
        let mut acc = 0.0;
        for (name, s) in &by_rec {
            recordings.push((name.clone(), s / total));
            acc += s;
            if acc >= CONCENTRATED_SHARE * total {
                break;
            }
        }
        if recording_count < 2 || recordings.len() > (recording_count / 8).max(1) {
            recordings.clear();
        }
        // The largest residuals.
        let mut order: Vec<&ResidualRow> = rows.iter().filter(|r| r.residual.is_finite()).collect();
        order.sort_by(|a, b| b.residual.abs().total_cmp(&a.residual.abs()));
        let largest = order
            .iter()
            .take(3)
            .map(|r| (r.recording.clone(), r.kind, r.index, r.residual))
            .collect();
        // By kind.
        let mut kinds: Vec<(&'static str, f64)> = Vec::new();
        for r in rows {
            match kinds.iter_mut().find(|(k, _)| *k == r.kind) {
                Some(e) => e.1 += sq(r) / total,
                None => kinds.push((r.kind, sq(r) / total)),
            }
        }
        kinds.sort_by(|a, b| b.1.total_cmp(&a.1));
        // Along the chain: contacts and beads (index 0, the wave speed, has no place).
        let half = n as f64 / 2.0;
        let mean_sq = |pick: &dyn Fn(&ResidualRow) -> bool| {
            let v: Vec<f64> = rows.iter().filter(|r| pick(r)).map(sq).collect();
            (v.len() >= 2).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let ratio = |far: Option<f64>, near: Option<f64>| match (far, near) {
            (Some(f), Some(n)) if n > 0.0 => Some(f / n),
            (Some(f), Some(_)) if f > 0.0 => Some(f64::INFINITY),
            _ => None,
        };
        let along_chain = ratio(
            mean_sq(&|r| r.index > 0 && r.index as f64 > half),
            mean_sq(&|r| r.index > 0 && r.index as f64 <= half),
        );
        // In time: each observation's pulse time is its contact's observed arrival in
        // its recording (a bead's: the arrival at its contact with the next bead).
        let arrival = |rec: &str, index: usize| {
            rows.iter()
                .find(|r| r.kind == "arrival_time_s" && r.recording == rec && r.index == index)
                .map(|r| r.observed)
        };
        let timed: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| Some((arrival(&r.recording, r.index)?, sq(r))))
            .collect();
        let late_over_early = if timed.len() >= 4 {
            let mut t: Vec<f64> = timed.iter().map(|x| x.0).collect();
            t.sort_by(f64::total_cmp);
            let mid = t[t.len() / 2];
            let mean = |late: bool| {
                let v: Vec<f64> = timed
                    .iter()
                    .filter(|x| (x.0 >= mid) == late)
                    .map(|x| x.1)
                    .collect();
                (v.len() >= 2).then(|| v.iter().sum::<f64>() / v.len() as f64)
            };
            ratio(mean(true), mean(false))
        } else {
            None
        };
        ResidualPattern {
            recordings,
            recording_count,
            largest,
            kinds,
            along_chain,
            late_over_early,
        }
    }

    /// Whether a few recordings hold most of the chi-square.
    pub fn concentrated(&self) -> bool {
        !self.recordings.is_empty()
    }

    /// Whether the misfit grows (or falls) along the chain or in time.
    pub fn trend(&self) -> bool {
        let t = |r: Option<f64>| r.is_some_and(|r| !(1.0 / TREND_RATIO..=TREND_RATIO).contains(&r));
        t(self.along_chain) || t(self.late_over_early)
    }

    /// The pattern in words, then the causes it points to first.
    pub fn describe(&self) -> String {
        let pct = |x: f64| format!("{:.0} %", 100.0 * x);
        let mut parts = Vec::new();
        if self.concentrated() {
            let list: Vec<String> = self
                .recordings
                .iter()
                .map(|(n, s)| format!("{n} {}", pct(*s)))
                .collect();
            parts.push(format!(
                "{} of {} recordings hold half the chi-square ({})",
                self.recordings.len(),
                self.recording_count,
                list.join(", ")
            ));
        } else if self.recording_count > 1 {
            parts.push(format!(
                "the chi-square is spread over the {} recordings",
                self.recording_count
            ));
        }
        let largest: Vec<String> = self
            .largest
            .iter()
            .map(|(rec, kind, index, r)| {
                let at = if rec == beadfit_core::dataset::SINGLE_RECORDING {
                    String::new()
                } else {
                    format!(" of {rec}")
                };
                format!("{kind} {index}{at} {r:+.1} sd")
            })
            .collect();
        if !largest.is_empty() {
            parts.push(format!("largest: {}", largest.join(", ")));
        }
        let kinds: Vec<String> = self
            .kinds
            .iter()
            .map(|(k, s)| format!("{k} {}", pct(*s)))
            .collect();
        parts.push(format!("by kind: {}", kinds.join(", ")));
        let trend = |r: Option<f64>, more: &str, less: &str, even: &str| match r {
            Some(r) if r > TREND_RATIO => format!("{more} ({r:.1} times the mean square)"),
            Some(r) if r < 1.0 / TREND_RATIO => format!("{less} ({:.1} times)", 1.0 / r),
            Some(_) => even.to_string(),
            None => String::new(),
        };
        for s in [
            trend(
                self.along_chain,
                "growing along the chain toward the wall",
                "larger near the striker",
                "even along the chain",
            ),
            trend(
                self.late_over_early,
                "larger late in the record",
                "larger early in the record",
                "even in time",
            ),
        ] {
            if !s.is_empty() {
                parts.push(s);
            }
        }
        let cause = if self.concentrated() {
            "look at those recordings first (their traces against the model's in the \
             report: a pulse measured as another, a spoiled frame, a bead out of focus); \
             leave one out (`exclude`) to see whether the rest agree"
        } else if self.trend() {
            "a misfit that grows along the chain or in time is systematic: the contact law \
             may be wrong for this bead (compare laws: [contact] law, [speed_dependence]; \
             `beadfit compare`), or the fit stopped in a local minimum (fit from more \
             starts, [fit] starts = 8 or more)"
        } else {
            "a misfit spread evenly, like noise, means the sigmas are too small (sample a \
             [sample.noise_scale]), or the fit stopped in a local minimum (fit from more \
             starts, [fit] starts = 8 or more)"
        };
        format!("where the residuals are: {}. {}", parts.join("; "), cause)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(
        rec: &str,
        kind: &'static str,
        index: usize,
        observed: f64,
        residual: f64,
    ) -> ResidualRow {
        ResidualRow {
            recording: rec.to_string(),
            kind,
            index,
            observed,
            sigma: 1.0,
            fitted: observed + residual,
            residual,
        }
    }

    fn campaign(resid: impl Fn(usize) -> f64) -> Vec<ResidualRow> {
        (1..=16)
            .flat_map(|c| {
                let rec = format!("interface_{c:02}");
                let t = 1e-4 * c as f64;
                vec![
                    row(&rec, "arrival_time_s", c, t, resid(c)),
                    row(&rec, "peak_force_n", c, 10.0, 0.5 * resid(c)),
                ]
            })
            .collect()
    }

    #[test]
    fn one_bad_recording_is_named_and_blamed_first() {
        let rows = campaign(|c| if c == 14 { 40.0 } else { 1.0 });
        let p = ResidualPattern::of(&rows, 17);
        assert_eq!(p.recordings.len(), 1);
        assert_eq!(p.recordings[0].0, "interface_14");
        assert!(p.recordings[0].1 > 0.9);
        assert_eq!(p.largest[0].2, 14);
        let text = p.describe();
        assert!(text.contains("interface_14"), "{text}");
        assert!(text.contains("look at those recordings first"), "{text}");
    }

    #[test]
    fn a_misfit_growing_along_the_chain_points_at_the_law() {
        let rows = campaign(|c| 0.5 * c as f64);
        let p = ResidualPattern::of(&rows, 17);
        assert!(!p.concentrated(), "{:?}", p.recordings);
        assert!(p.along_chain.unwrap() > TREND_RATIO);
        assert!(p.late_over_early.unwrap() > TREND_RATIO);
        let text = p.describe();
        assert!(text.contains("growing along the chain"), "{text}");
        assert!(text.contains("contact law"), "{text}");
    }

    #[test]
    fn an_even_misfit_points_at_the_sigmas() {
        let rows = campaign(|c| if c % 2 == 0 { 3.0 } else { -3.0 });
        let p = ResidualPattern::of(&rows, 17);
        assert!(!p.concentrated() && !p.trend());
        let text = p.describe();
        assert!(text.contains("sigmas are too small"), "{text}");
        assert!(text.contains("even along the chain"), "{text}");
    }
}
