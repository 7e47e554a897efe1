//! Posterior predictive checks: does the fitted model reproduce the data it was fitted
//! to, within the likelihood's noise?
//!
//! **Replicates.** Under the posterior, a replicate of observation `i` is
//! `y_rep,i = f_i(theta_s) + s_k,s sigma_i eps`, with `f_i(theta_s)` the draw's
//! prediction (the draws' `predicted.*`; in `per_recording` mode at the draw's own
//! speed, phase and trigger delay of the recording), `s_k,s` the draw's noise scale of
//! the observation's kind (1 when not sampled) and `eps` the likelihood's standard
//! normal (Gelman, Meng & Stern 1996, *Statistica Sinica* 6:733; Gelman et al.,
//! *Bayesian Data Analysis*, 3rd ed., ch. 6).
//!
//! **One observation.** Its predictive p-value is two-sided,
//! `p_i = 2 min(u_i, 1 - u_i)` with `u_i = P(y_rep,i <= y_i | y) =
//! mean_s Phi((y_i - f_i(theta_s)) / (s sigma_i))`, computed exactly per draw; it is
//! flagged below [`CHECK_LEVEL`]. With `n` observations, about `n x` [`CHECK_LEVEL`] are
//! flagged by chance: the summary gives that count beside the flagged one.
//!
//! **Groups.** A calibrated score of a set of observations (a kind, a recording, all):
//! the discrepancy `T(y, theta) = |w|^2` of its whitened residuals
//! `w = L^-1 (y - f(theta)) / (s sigma)` (`R = L L^T` the recording's correlations,
//! [`Whitener`]), whose replicate is exactly chi-square with as many degrees of freedom
//! as observations, so that `p = P(T(y_rep, theta) >= T(y, theta) | y) =
//! mean_s Q_chi2(n; T(y, theta_s))` needs no simulation. A kind's rows are whitened
//! within each recording by their own correlations, so a kind is scored by its own
//! residuals (a shifted arrival time is not blamed on a correlated peak force). Under a
//! Student-t likelihood each residual enters as `Phi^-1(F_nu(r))`, standard normal
//! under the model (the sampler refuses Student-t with correlations). These
//! p-values are conservative (the data helped choose `theta`), so a flag is strong
//! evidence: a kind, or all the data, is flagged below [`CHECK_LEVEL`] divided by the
//! number of such tests (kinds plus one; Bonferroni), and the study then reports a
//! misfit; a recording is flagged below [`CHECK_LEVEL`] divided by the number of
//! recordings.
//!
//! At most [`CHECK_DRAWS`] draws, evenly spaced over the stored ones, enter; the
//! replicates of the quantiles are drawn serially from one seeded stream, so the checks
//! do not depend on the number of threads.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF, Normal, StudentsT};

use beadfit_core::dataset::{Observations, Whitener};

/// Level of every check (module docs): an observation below it is flagged; a group
/// below it divided by the number of tests of its family.
pub const CHECK_LEVEL: f64 = 0.01;

/// Most posterior draws a check uses (evenly spaced over the stored draws).
pub const CHECK_DRAWS: usize = 4000;

/// The check of one observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationCheck {
    /// Row in the observations.
    pub row: usize,
    /// Its recording (empty for a dataset without recordings).
    pub recording: String,
    /// Kind (`arrival_time_s`, ...).
    pub kind: String,
    /// Contact or bead.
    pub index: usize,
    /// Observed value (SI).
    pub value: f64,
    /// Its sigma (SI), as in the observations file.
    pub sigma: f64,
    /// Median of the model's prediction over the posterior.
    pub model_median: f64,
    /// Mean and sd of the posterior predictive (model plus noise).
    pub predictive_mean: f64,
    /// See `predictive_mean`.
    pub predictive_sd: f64,
    /// 5 % and 95 % quantiles of the posterior predictive (one replicate per draw).
    pub predictive_q5: f64,
    /// See `predictive_q5`.
    pub predictive_q95: f64,
    /// Two-sided predictive p-value (module docs).
    pub p_value: f64,
    /// `p_value < CHECK_LEVEL`.
    pub flagged: bool,
}

/// The calibrated score of a group of observations (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupCheck {
    /// The kind, the recording, or `all`.
    pub name: String,
    /// Number of observations (the discrepancy's degrees of freedom).
    pub observations: usize,
    /// Posterior mean of the observed discrepancy `T(y, theta)`; its replicate's mean
    /// is `observations`.
    pub discrepancy: f64,
    /// `P(T(y_rep) >= T(y) | y)`.
    pub p_value: f64,
    /// Below its family's level (module docs).
    pub flagged: bool,
}

/// Every posterior predictive check of a study's draws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictiveChecks {
    /// [`CHECK_LEVEL`].
    pub level: f64,
    /// Draws used.
    pub draws: usize,
    /// All observations together.
    pub all: GroupCheck,
    /// One per kind of observation, in the order they first appear.
    pub kinds: Vec<GroupCheck>,
    /// One per recording, in the observations' order (empty without recordings).
    pub recordings: Vec<GroupCheck>,
    /// Observations flagged.
    pub flagged_observations: usize,
    /// How many a correct model flags by chance (`n x level`).
    pub expected_flagged: f64,
    /// Whether a kind or all the data are flagged: the model does not reproduce them.
    pub misfit: bool,
    /// Every observation's check, in row order.
    pub observations: Vec<ObservationCheck>,
}

impl PredictiveChecks {
    /// One line for the study's output.
    pub fn summary_line(&self) -> String {
        let kinds: Vec<String> = self
            .kinds
            .iter()
            .map(|k| format!("{} p = {:.3}", k.name, k.p_value))
            .collect();
        let flagged: Vec<&str> = self
            .kinds
            .iter()
            .chain(std::iter::once(&self.all))
            .filter(|g| g.flagged)
            .map(|g| g.name.as_str())
            .collect();
        let recordings: Vec<&str> = self
            .recordings
            .iter()
            .filter(|g| g.flagged)
            .map(|g| g.name.as_str())
            .collect();
        format!(
            "posterior predictive checks: {}, all p = {:.3}; {} of {} observations outside \
             their {:.0} % predictive interval ({:.1} expected by chance){}; {}",
            kinds.join(", "),
            self.all.p_value,
            self.flagged_observations,
            self.observations.len(),
            100.0 * (1.0 - self.level),
            self.expected_flagged,
            if recordings.is_empty() {
                String::new()
            } else {
                format!("; recordings flagged: {}", recordings.join(", "))
            },
            if self.misfit {
                format!("MISFIT in {}", flagged.join(", "))
            } else {
                "no misfit flagged".to_string()
            }
        )
    }

    /// ppc.csv: one row per observation.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "recording,kind,index,value,sigma,model_median,predictive_mean,predictive_sd,\
             predictive_q5,predictive_q95,p_value,flagged\n",
        );
        for o in &self.observations {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{}\n",
                o.recording,
                o.kind,
                o.index,
                o.value,
                o.sigma,
                o.model_median,
                o.predictive_mean,
                o.predictive_sd,
                o.predictive_q5,
                o.predictive_q95,
                o.p_value,
                o.flagged
            ));
        }
        s
    }
}

/// The noise of the likelihood the draws were made under.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Noise {
    /// Gaussian with the rows' (scaled) sigmas and the observations' correlations.
    Gaussian,
    /// Independent Student-t with `nu` degrees of freedom and scale sigma (the sampler
    /// refuses it with correlations). A residual `r` enters the groups' discrepancy as
    /// `Phi^-1(F_nu(r))`, a standard normal under the model, so the chi-square tails hold.
    StudentT {
        /// Degrees of freedom.
        nu: f64,
    },
}

/// The checks of `observations` (module docs): `predicted[row]` and `scale[row]` (the
/// noise scale of the row's kind, `None` when not sampled) are the rows' draws, in one
/// common order. The recordings are the observations' own (one group without any);
/// residuals are whitened within a recording, and a kind's within the recording by its
/// own rows' correlations, so that a kind is scored by its own residuals. `seed` seeds
/// the replicates of the quantiles.
pub fn predictive_checks(
    observations: &Observations,
    predicted: &[&[f64]],
    scale: &[Option<&[f64]>],
    noise: Noise,
    seed: u64,
) -> PredictiveChecks {
    let rows = observations.as_slice();
    let total = predicted.iter().map(|p| p.len()).min().unwrap_or(0);
    // Evenly spaced draws, at most CHECK_DRAWS.
    let m_draws = total.min(CHECK_DRAWS);
    let draws: Vec<usize> = (0..m_draws).map(|i| i * total / m_draws).collect();
    let m = draws.len().max(1) as f64;
    let unit = Normal::standard();
    let student = match noise {
        Noise::StudentT { nu } => StudentsT::new(0.0, 1.0, nu).ok(),
        Noise::Gaussian => None,
    };
    let student_draw = match noise {
        Noise::StudentT { nu } => rand_distr::StudentT::new(nu).ok(),
        Noise::Gaussian => None,
    };
    // The noise's CDF at a standardized residual, and its variance.
    let cdf = |r: f64| student.as_ref().map_or_else(|| unit.cdf(r), |t| t.cdf(r));
    let noise_var = match noise {
        Noise::StudentT { nu } if nu > 2.0 => nu / (nu - 2.0),
        Noise::StudentT { .. } => f64::INFINITY,
        Noise::Gaussian => 1.0,
    };
    // A standardized residual as a standard normal deviate.
    let gaussian = |r: f64| match &student {
        None => r,
        Some(t) => unit.inverse_cdf(t.cdf(r).clamp(1e-300, 1.0 - 1e-16)),
    };
    let s_of = |row: usize, d: usize| scale[row].map_or(1.0, |s| s[d]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x7070_6300);
    // Without a recording column every row is one recording, named "" here.
    let recording_of = |row: usize| {
        if observations.has_recording_column() {
            observations.recording_of(row).to_string()
        } else {
            String::new()
        }
    };

    // One observation at a time.
    let checks: Vec<ObservationCheck> = rows
        .iter()
        .enumerate()
        .map(|(row, o)| {
            let f: Vec<f64> = draws.iter().map(|&d| predicted[row][d]).collect();
            let (mut u, mut mean, mut second) = (0.0, 0.0, 0.0);
            let mut reps = Vec::with_capacity(draws.len());
            for (&d, &fd) in draws.iter().zip(&f) {
                let sd = s_of(row, d) * o.sigma;
                u += cdf((o.value - fd) / sd);
                mean += fd;
                second += fd * fd + sd * sd * noise_var;
                let z: f64 = match &student_draw {
                    None => StandardNormal.sample(&mut rng),
                    Some(t) => t.sample(&mut rng),
                };
                reps.push(fd + sd * z);
            }
            let (u, mean) = (u / m, mean / m);
            let var = (second / m - mean * mean).max(0.0);
            let p = (2.0 * u.min(1.0 - u)).clamp(0.0, 1.0);
            ObservationCheck {
                row,
                recording: recording_of(row),
                kind: o.kind.as_str().to_string(),
                index: o.index,
                value: o.value,
                sigma: o.sigma,
                model_median: quantile(f),
                predictive_mean: mean,
                predictive_sd: var.sqrt(),
                predictive_q5: quantile_at(&mut reps, 0.05),
                predictive_q95: quantile_at(&mut reps, 0.95),
                p_value: p,
                flagged: p < CHECK_LEVEL,
            }
        })
        .collect();

    // The recordings (groups of rows) and, within each, the rows of each kind, with
    // their whitenings.
    let mut kinds: Vec<&str> = Vec::new();
    for o in rows {
        if !kinds.contains(&o.kind.as_str()) {
            kinds.push(o.kind.as_str());
        }
    }
    let kind_of: Vec<usize> = rows
        .iter()
        .map(|o| {
            kinds
                .iter()
                .position(|k| *k == o.kind.as_str())
                .unwrap_or(0)
        })
        .collect();
    let mut names: Vec<String> = Vec::new();
    let mut members: Vec<Vec<usize>> = Vec::new();
    for row in 0..rows.len() {
        let name = recording_of(row);
        match names.iter().position(|n| *n == name) {
            Some(g) => members[g].push(row),
            None => {
                names.push(name);
                members.push(vec![row]);
            }
        }
    }
    struct Block {
        kind: usize,
        rows: Vec<usize>,
        whitener: Whitener,
    }
    let group_whiteners: Vec<Whitener> = members
        .iter()
        .map(|m| Whitener::new(observations, m))
        .collect();
    let kind_of_ref = &kind_of;
    let blocks: Vec<Block> = members
        .iter()
        .flat_map(|m| {
            (0..kinds.len()).filter_map(move |k| {
                let r: Vec<usize> = m
                    .iter()
                    .copied()
                    .filter(|&row| kind_of_ref[row] == k)
                    .collect();
                (!r.is_empty()).then(|| Block {
                    kind: k,
                    whitener: Whitener::new(observations, &r),
                    rows: r,
                })
            })
        })
        .collect();
    let n_kind: Vec<usize> = (0..kinds.len())
        .map(|k| kind_of.iter().filter(|&&x| x == k).count())
        .collect();
    let upper = |n: usize, t: f64| -> f64 {
        if n == 0 {
            return 1.0;
        }
        ChiSquared::new(n as f64).map_or(f64::NAN, |c| c.sf(t))
    };
    let residuals = |rows_in: &[usize], w: &Whitener, d: usize| -> f64 {
        let mut z: Vec<f64> = rows_in
            .iter()
            .map(|&row| {
                let o = &rows[row];
                gaussian((o.value - predicted[row][d]) / (s_of(row, d) * o.sigma))
            })
            .collect();
        w.whiten(&mut z);
        z.iter().map(|x| x * x).sum()
    };
    // Sums over the draws of T and of its chi-square tail, per kind, per recording and
    // for all.
    let (mut t_kind, mut p_kind) = (vec![0.0; kinds.len()], vec![0.0; kinds.len()]);
    let (mut t_group, mut p_group) = (vec![0.0; names.len()], vec![0.0; names.len()]);
    let (mut t_all, mut p_all) = (0.0, 0.0);
    for &d in &draws {
        let mut per_kind = vec![0.0; kinds.len()];
        for b in &blocks {
            per_kind[b.kind] += residuals(&b.rows, &b.whitener, d);
        }
        let mut all = 0.0;
        for (g, m) in members.iter().enumerate() {
            let t = residuals(m, &group_whiteners[g], d);
            t_group[g] += t;
            p_group[g] += upper(m.len(), t);
            all += t;
        }
        for k in 0..kinds.len() {
            t_kind[k] += per_kind[k];
            p_kind[k] += upper(n_kind[k], per_kind[k]);
        }
        t_all += all;
        p_all += upper(rows.len(), all);
    }
    let family = (kinds.len() + 1) as f64;
    let group = |name: &str, n: usize, t: f64, p: f64, level: f64| {
        let p = (p / m).clamp(0.0, 1.0);
        GroupCheck {
            name: name.to_string(),
            observations: n,
            discrepancy: t / m,
            p_value: p,
            flagged: p < level,
        }
    };
    let kind_checks: Vec<GroupCheck> = kinds
        .iter()
        .enumerate()
        .map(|(k, name)| group(name, n_kind[k], t_kind[k], p_kind[k], CHECK_LEVEL / family))
        .collect();
    let all = group("all", rows.len(), t_all, p_all, CHECK_LEVEL / family);
    let with_recordings = names.len() > 1 || names.iter().any(|n| !n.is_empty());
    let recordings: Vec<GroupCheck> = if with_recordings {
        let level = CHECK_LEVEL / names.len() as f64;
        names
            .iter()
            .enumerate()
            .map(|(g, name)| group(name, members[g].len(), t_group[g], p_group[g], level))
            .collect()
    } else {
        Vec::new()
    };
    let misfit = all.flagged || kind_checks.iter().any(|k| k.flagged);
    PredictiveChecks {
        level: CHECK_LEVEL,
        draws: draws.len(),
        flagged_observations: checks.iter().filter(|c| c.flagged).count(),
        expected_flagged: CHECK_LEVEL * rows.len() as f64,
        misfit,
        all,
        kinds: kind_checks,
        recordings,
        observations: checks,
    }
}

/// Median of finite values (NaN without any).
fn quantile(mut v: Vec<f64>) -> f64 {
    quantile_at(&mut v, 0.5)
}

/// The `q` quantile of the finite values of `v` (linear between order statistics).
fn quantile_at(v: &mut Vec<f64>, q: f64) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let h = q * (v.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

#[cfg(test)]
mod tests {
    use super::*;
    use beadfit_core::dataset::{Observation, ObservationKind};
    use rand::Rng;

    fn obs(kind: ObservationKind, index: usize, value: f64, sigma: f64) -> Observation {
        Observation {
            kind,
            index,
            value,
            sigma,
        }
    }

    /// A Gaussian location model with known answer: y_i ~ N(mu_i, sigma^2) with a
    /// posterior of each mu_i equal to a point at the truth, so that every replicate is
    /// exactly N(mu_i, sigma^2).
    fn setup(n: usize, seed: u64, shift: f64) -> (Vec<Observation>, Vec<Vec<f64>>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut o = Vec::new();
        let mut pred = Vec::new();
        for i in 0..n {
            let kind = if i % 2 == 0 {
                ObservationKind::ArrivalTime
            } else {
                ObservationKind::PeakForce
            };
            let mu = 1.0 + i as f64;
            let z: f64 = rng.sample(StandardNormal);
            let extra = if kind == ObservationKind::PeakForce {
                shift
            } else {
                0.0
            };
            o.push(obs(kind, i + 1, mu + 0.1 * z + extra, 0.1));
            pred.push(vec![mu; 50]);
        }
        (o, pred)
    }

    fn run(o: &[Observation], pred: &[Vec<f64>]) -> PredictiveChecks {
        let obs = Observations::new(o.to_vec(), 60).unwrap();
        let p: Vec<&[f64]> = pred.iter().map(|v| v.as_slice()).collect();
        predictive_checks(&obs, &p, &vec![None; o.len()], Noise::Gaussian, 3)
    }

    #[test]
    fn an_exact_model_gives_uniform_p_values_and_no_misfit() {
        // Over 200 data sets of 40 observations from the model itself, the p-values of
        // all the data are uniform (a point posterior makes them exact): the fraction
        // below 0.1 is 0.1 within 4.2 binomial sds, and the misfit flag (level 0.01/3
        // per test, 3 tests) fires in at most 5 (expected about 1.7).
        let (mut low, mut misfits, mut flagged) = (0, 0, 0);
        for seed in 0..200 {
            let (o, pred) = setup(40, seed, 0.0);
            let c = run(&o, &pred);
            low += usize::from(c.all.p_value < 0.1);
            misfits += usize::from(c.misfit);
            flagged += c.flagged_observations;
            assert!(c.recordings.is_empty());
            assert_eq!(c.kinds.len(), 2);
            assert_eq!(c.kinds[0].observations + c.kinds[1].observations, 40);
        }
        let sd = (200.0f64 * 0.1 * 0.9).sqrt();
        assert!(
            (low as f64 - 20.0).abs() <= 4.2 * sd,
            "{low} of 200 below 0.1"
        );
        assert!(misfits <= 5, "{misfits} false misfits");
        // 8000 observations at level 0.01: 80 expected, sd 8.9.
        assert!(
            (flagged as f64 - 80.0).abs() < 4.2 * 8.9,
            "{flagged} flagged"
        );
    }

    #[test]
    fn student_t_noise_is_scored_by_its_own_distribution() {
        // Data with t_3 noise (heavy tails) from a point posterior at the truth: scored
        // as Student-t, at most 5 false misfits in 200 (as for the Gaussian); scored as
        // Gaussian, the tails give many more.
        let t3 = rand_distr::StudentT::new(3.0).unwrap();
        let (mut as_t, mut as_gauss) = (0, 0);
        for seed in 0..200u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let o: Vec<Observation> = (0..40)
                .map(|i| {
                    let z: f64 = t3.sample(&mut rng);
                    obs(
                        ObservationKind::ArrivalTime,
                        i + 1,
                        1.0 + i as f64 + 0.1 * z,
                        0.1,
                    )
                })
                .collect();
            let pred: Vec<Vec<f64>> = (0..40).map(|i| vec![1.0 + i as f64; 20]).collect();
            let obs = Observations::new(o, 60).unwrap();
            let p: Vec<&[f64]> = pred.iter().map(|v| v.as_slice()).collect();
            let none = vec![None; 40];
            as_t += usize::from(
                predictive_checks(&obs, &p, &none, Noise::StudentT { nu: 3.0 }, 1).misfit,
            );
            as_gauss += usize::from(predictive_checks(&obs, &p, &none, Noise::Gaussian, 1).misfit);
        }
        assert!(as_t <= 5, "{as_t} false misfits under the t likelihood");
        assert!(
            as_gauss >= 40,
            "{as_gauss} misfits when t noise is scored as Gaussian"
        );
    }

    #[test]
    fn a_shifted_kind_is_flagged_and_the_other_is_not() {
        // Peak forces 3 sigma off: their kind's discrepancy is about 20 x 10 on 20
        // degrees of freedom.
        let (o, pred) = setup(40, 7, 0.3);
        let c = run(&o, &pred);
        assert!(c.misfit);
        let force = c.kinds.iter().find(|k| k.name == "peak_force_n").unwrap();
        let arrival = c.kinds.iter().find(|k| k.name == "arrival_time_s").unwrap();
        assert!(force.flagged && force.p_value < 1e-10, "{force:?}");
        assert!(!arrival.flagged, "{arrival:?}");
        assert!(c.flagged_observations >= 10);
        assert!(c.summary_line().contains("MISFIT in peak_force_n"));
    }

    #[test]
    fn one_observation_s_p_value_and_interval_match_the_normal_s() {
        // A prediction spread over draws as N(0, 0.3^2) plus noise 0.4: the predictive
        // is N(0, 0.5^2), so y = 1 has u = Phi(2), p = 2 (1 - Phi(2)) = 0.0455.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let f: Vec<f64> = (0..200_000)
            .map(|_| 0.3 * rng.sample::<f64, _>(StandardNormal))
            .collect();
        let o = Observations::with_recordings(
            vec![(
                "a".to_string(),
                obs(ObservationKind::ArrivalTime, 1, 1.0, 0.4),
            )],
            5,
        )
        .unwrap();
        let c = predictive_checks(&o, &[&f], &[None], Noise::Gaussian, 1);
        let x = &c.observations[0];
        assert_eq!(c.draws, 4000);
        assert!((x.p_value - 0.0455).abs() < 0.004, "{x:?}");
        assert!((x.predictive_sd - 0.5).abs() < 0.02, "{x:?}");
        assert!((x.predictive_q95 - 0.5 * 1.6449).abs() < 0.04, "{x:?}");
        assert!(!x.flagged);
        assert_eq!(c.recordings.len(), 1);
        assert_eq!(c.recordings[0].name, "a");
        assert_eq!(x.recording, "a");
    }
}
