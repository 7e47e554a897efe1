//! Leave-one-out cross-validation by Pareto-smoothed importance sampling (PSIS-LOO;
//! Vehtari, Gelman & Gabry 2017, *Statistics and Computing* 27:1413, and Vehtari et al.
//! 2024, *JMLR* 25:72, "Pareto smoothed importance sampling").
//!
//! For each left-out unit `i` (a recording, in `per_recording` studies) and posterior
//! draws `theta_s` (s = 1..S), the importance ratios of the leave-one-out posterior are
//! `r_s = 1 / p(y_i | theta_s)`. Their largest `M = ceil(min(S / 5, 3 sqrt(S / r_eff)))`
//! values are replaced by the expected order statistics of a generalized Pareto
//! distribution fitted to them (the empirical-Bayes estimate of Zhang & Stephens 2009,
//! *Technometrics* 51:316, with the weakly informative prior on its shape of Vehtari et
//! al.), truncated at the largest raw ratio; then
//!
//! ```text
//! elpd_loo,i = ln( sum_s w_s p(y_i | theta_s) / sum_s w_s ),   elpd_loo = sum_i elpd_loo,i,
//! se = sqrt(n var_i(elpd_loo,i)),   p_loo = sum_i ln(mean_s p(y_i | theta_s)) - elpd_loo.
//! ```
//!
//! The fitted shape `k` of unit `i` says whether its estimate can be trusted: above
//! [`good_k`] (0.7 for S >= 2200) the importance sampling is unreliable and the unit needs
//! an exact refit without it (`beadfit sample` makes it: `[sample] loo_refit`,
//! [`LooPoint::refit`]). The algorithm follows ArviZ's `psislw` and `loo` (0.23)
//! step for step, so that `az.loo` on the exported log likelihood, with the same
//! `reff`, reproduces these numbers (tests/python).

use serde::Serialize;

/// A unit's PSIS-LOO estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LooPoint {
    /// `elpd_loo,i`.
    pub elpd: f64,
    /// Its effective number of parameters, `ln mean_s p(y_i | theta_s) - elpd_loo,i`.
    pub p: f64,
    /// The fitted Pareto shape (infinite when the tail has 4 draws or fewer).
    pub pareto_k: f64,
    /// Whether `elpd` and `p` come from an exact refit without the unit (its `pareto_k`
    /// then is the importance sampling's that the refit replaced), not from PSIS.
    #[serde(default)]
    pub refit: bool,
}

/// PSIS-LOO over every unit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Loo {
    /// `elpd_loo`, the sum over the units.
    pub elpd: f64,
    /// Its standard error.
    pub se: f64,
    /// The effective number of parameters.
    pub p_loo: f64,
    /// Number of draws.
    pub draws: usize,
    /// The relative efficiency used for the tail length.
    pub reff: f64,
    /// Shapes above this are unreliable ([`good_k`]).
    pub good_k: f64,
    /// Per unit.
    pub pointwise: Vec<LooPoint>,
}

/// The Pareto shape above which importance sampling is unreliable for `draws` draws:
/// `min(1 - 1 / log10(S), 0.7)` (Vehtari et al. 2024, section 3.2.4).
pub fn good_k(draws: usize) -> f64 {
    (1.0 - 1.0 / (draws as f64).log10()).min(0.7)
}

pub(crate) fn log_sum_exp(x: &[f64]) -> f64 {
    let m = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + x.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
}

/// Zhang & Stephens' empirical-Bayes fit of a generalized Pareto distribution to the
/// sorted positive exceedances `x`, with Vehtari et al.'s prior on the shape: `(k, sigma)`.
pub fn gpd_fit(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    let prior_bs = 3.0;
    let prior_k = 10.0;
    let m = 30 + (n as f64).sqrt() as usize;
    let quartile = x[((n as f64) / 4.0 + 0.5) as usize - 1];
    let last = x[n - 1];
    let b: Vec<f64> = (1..=m)
        .map(|j| (1.0 - (m as f64 / (j as f64 - 0.5)).sqrt()) / (prior_bs * quartile) + 1.0 / last)
        .collect();
    let k_of = |bj: f64| x.iter().map(|&v| (-bj * v).ln_1p()).sum::<f64>() / n as f64;
    let ks: Vec<f64> = b.iter().map(|&bj| k_of(bj)).collect();
    let len_scale: Vec<f64> = b
        .iter()
        .zip(&ks)
        .map(|(&bj, &kj)| n as f64 * ((-(bj / kj)).ln() - kj - 1.0))
        .collect();
    // weights_j = 1 / sum_l exp(L_l - L_j)
    let mut w: Vec<f64> = len_scale
        .iter()
        .map(|&lj| 1.0 / len_scale.iter().map(|&ll| (ll - lj).exp()).sum::<f64>())
        .collect();
    let keep: Vec<bool> = w.iter().map(|&v| v >= 10.0 * f64::EPSILON).collect();
    let (mut bs, mut ws) = (Vec::new(), Vec::new());
    for ((bj, wj), k) in b.iter().zip(&w).zip(&keep) {
        if *k {
            bs.push(*bj);
            ws.push(*wj);
        }
    }
    let total: f64 = ws.iter().sum();
    w = ws.iter().map(|v| v / total).collect();
    let b_post: f64 = bs.iter().zip(&w).map(|(bj, wj)| bj * wj).sum();
    let k_post = k_of(b_post);
    let sigma = -k_post / b_post;
    let k = (n as f64 * k_post + prior_k * 0.5) / (n as f64 + prior_k);
    (k, sigma)
}

/// The generalized Pareto distribution's quantile at `p` in (0, 1).
fn gpd_quantile(p: f64, k: f64, sigma: f64) -> f64 {
    if k.abs() < f64::EPSILON {
        -sigma * (-p).ln_1p()
    } else {
        sigma * (-k * (-p).ln_1p()).exp_m1() / k
    }
}

/// Pareto-smoothed log weights of one unit from its raw log ratios (module docs), not
/// normalized, and the fitted shape.
pub fn psis_log_weights(log_ratios: &[f64], reff: f64) -> (Vec<f64>, f64) {
    let s = log_ratios.len();
    let max = log_ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut x: Vec<f64> = log_ratios.iter().map(|v| v - max).collect();
    let tail = ((s as f64 / 5.0).min(3.0 * (s as f64 / reff).sqrt())).ceil() as usize;
    let mut order: Vec<usize> = (0..s).collect();
    order.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    // The cutoff is the (tail + 1)-th largest value (ArviZ's x[sort[-tail - 1]]).
    let cutoff = if tail < s {
        x[order[s - tail - 1]]
    } else {
        f64::NEG_INFINITY
    }
    .max(f64::MIN_POSITIVE.ln());
    let exp_cutoff = cutoff.exp();
    let mut tail_idx: Vec<usize> = (0..s).filter(|&i| x[i] > cutoff).collect();
    let k = if tail_idx.len() <= 4 {
        f64::INFINITY
    } else {
        tail_idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
        let exceed: Vec<f64> = tail_idx.iter().map(|&i| x[i].exp() - exp_cutoff).collect();
        let (k, sigma) = gpd_fit(&exceed);
        if k.is_finite() && sigma > 0.0 {
            let m = tail_idx.len() as f64;
            for (j, &i) in tail_idx.iter().enumerate() {
                let p = (j as f64 + 0.5) / m;
                x[i] = (gpd_quantile(p, k, sigma) + exp_cutoff).ln().min(0.0);
            }
        }
        k
    };
    for v in &mut x {
        *v += max;
    }
    (x, k)
}

/// PSIS-LOO of `log_lik[i][s] = ln p(y_i | theta_s)` (module docs) with relative
/// efficiency `reff` (the draws' effective sample size over their number; 1 for
/// independent draws).
pub fn psis_loo(log_lik: &[Vec<f64>], reff: f64) -> Loo {
    let draws = log_lik.first().map_or(0, Vec::len);
    let mut pointwise = Vec::with_capacity(log_lik.len());
    for ll in log_lik {
        let neg: Vec<f64> = ll.iter().map(|v| -v).collect();
        let (mut lw, k) = psis_log_weights(&neg, reff);
        let norm = log_sum_exp(&lw);
        for (w, l) in lw.iter_mut().zip(ll) {
            *w += l - norm;
        }
        let elpd = log_sum_exp(&lw);
        let lpd = log_sum_exp(ll) - (ll.len() as f64).ln();
        pointwise.push(LooPoint {
            elpd,
            p: lpd - elpd,
            pareto_k: k,
            refit: false,
        });
    }
    Loo::from_pointwise(pointwise, draws, reff, good_k(draws))
}

/// The sum of `values` and its standard error `sqrt(n var)` (variance over `n`, as
/// ArviZ's `loo` and `compare` take it).
fn sum_and_se(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let total: f64 = values.iter().sum();
    let mean = total / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (total, (n * var).sqrt())
}

impl Loo {
    /// The totals of per-unit estimates: `elpd_loo`, its se and `p_loo`.
    pub fn from_pointwise(pointwise: Vec<LooPoint>, draws: usize, reff: f64, good_k: f64) -> Loo {
        let elpd: Vec<f64> = pointwise.iter().map(|p| p.elpd).collect();
        let (elpd, se) = sum_and_se(&elpd);
        Loo {
            elpd,
            se,
            p_loo: pointwise.iter().map(|p| p.p).sum(),
            draws,
            reff,
            good_k,
            pointwise,
        }
    }
}

/// One model's row of a comparison by PSIS-LOO ([`compare`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparisonRow {
    /// The model's name.
    pub model: String,
    /// Its `elpd_loo`.
    pub elpd: f64,
    /// Its standard error.
    pub se: f64,
    /// Its effective number of parameters.
    pub p_loo: f64,
    /// `elpd_loo` of the best model minus this one's (0 for the best).
    pub elpd_diff: f64,
    /// The standard error of that difference, from the pointwise differences.
    pub dse: f64,
    /// The difference in units of its standard error (`elpd_diff / dse`; 0 for the
    /// best).
    pub z: f64,
    /// Units whose Pareto shape exceeds the model's `good_k` and that were not refitted
    /// exactly.
    pub high_k: usize,
}

/// A refused comparison.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompareError {
    /// Fewer than two models.
    #[error("a comparison needs at least two models, got {0}")]
    TooFew(usize),
    /// Models left out different units.
    #[error("model `{model}` has units {theirs:?}, the first model {ours:?}: compare models of the same data")]
    Units {
        /// The model.
        model: String,
        /// Its units.
        theirs: Vec<String>,
        /// The first model's.
        ours: Vec<String>,
    },
}

/// Compares models fitted to the same units by their pointwise PSIS-LOO estimates
/// (Vehtari, Gelman & Gabry 2017, section 5.2, eq. 24; ArviZ's `compare` with
/// `method = "stacking"` left aside): the best model has the largest `elpd_loo`; each
/// other model's difference to it, `sum_i (elpd_best,i - elpd_m,i)`, has the standard
/// error `sqrt(n var_i(elpd_best,i - elpd_m,i))` (the pointwise differences are
/// correlated across models, so this is much smaller than the two se's combined).
/// Rows come sorted best first. `models`: name, unit names, and the model's [`Loo`].
///
/// # Errors
/// [`CompareError`] for fewer than two models or models of different units.
pub fn compare(models: &[(String, Vec<String>, Loo)]) -> Result<Vec<ComparisonRow>, CompareError> {
    if models.len() < 2 {
        return Err(CompareError::TooFew(models.len()));
    }
    let units = &models[0].1;
    for (name, u, _) in &models[1..] {
        if u != units {
            return Err(CompareError::Units {
                model: name.clone(),
                theirs: u.clone(),
                ours: units.clone(),
            });
        }
    }
    let best = models
        .iter()
        .max_by(|a, b| a.2.elpd.total_cmp(&b.2.elpd))
        .map(|m| &m.2)
        .ok_or(CompareError::TooFew(0))?;
    let mut rows: Vec<ComparisonRow> = models
        .iter()
        .map(|(name, _, loo)| {
            let diff: Vec<f64> = best
                .pointwise
                .iter()
                .zip(&loo.pointwise)
                .map(|(b, m)| b.elpd - m.elpd)
                .collect();
            let (total, dse) = sum_and_se(&diff);
            ComparisonRow {
                model: name.clone(),
                elpd: loo.elpd,
                se: loo.se,
                p_loo: loo.p_loo,
                elpd_diff: total,
                dse,
                z: if total == 0.0 { 0.0 } else { total / dse },
                high_k: loo
                    .pointwise
                    .iter()
                    .filter(|p| !p.refit && (p.pareto_k > loo.good_k || p.pareto_k.is_nan()))
                    .count(),
            }
        })
        .collect();
    rows.sort_by(|a, b| b.elpd.total_cmp(&a.elpd));
    Ok(rows)
}

/// The comparison as the text table `beadfit compare` prints: a header and one aligned
/// row per model, best first (the rows of [`compare`]).
pub fn comparison_table(rows: &[ComparisonRow]) -> String {
    let mut out = format!(
        "{:<24} {:>10} {:>8} {:>8} {:>10} {:>8} {:>7} {:>6}\n",
        "model", "elpd_loo", "se", "p_loo", "elpd_diff", "dse", "z", "high_k"
    );
    for r in rows {
        out.push_str(&format!(
            "{:<24} {:>10.2} {:>8.2} {:>8.2} {:>10.2} {:>8.2} {:>7.2} {:>6}\n",
            r.model, r.elpd, r.se, r.p_loo, r.elpd_diff, r.dse, r.z, r.high_k
        ));
    }
    out
}

/// The comparison as CSV (`beadfit compare --out`): `model,elpd_loo,se,p_loo,elpd_diff,
/// dse,z,high_k`, numbers in Rust's shortest round-trip form.
pub fn comparison_csv(rows: &[ComparisonRow]) -> String {
    let mut csv = String::from("model,elpd_loo,se,p_loo,elpd_diff,dse,z,high_k\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            r.model, r.elpd, r.se, r.p_loo, r.elpd_diff, r.dse, r.z, r.high_k
        ));
    }
    csv
}

/// One model of `beadfit compare`, `NAME=PATH`: its name and its loo.csv (`PATH` itself,
/// or `PATH/loo.csv` for a `beadfit sample` output folder), read by [`read_loo_csv`].
///
/// # Errors
/// A message for a spec without `=`, or as [`read_loo_csv`].
pub fn load_model(spec: &str) -> Result<(String, Vec<String>, Loo), String> {
    let (name, path) = spec
        .split_once('=')
        .ok_or_else(|| format!("{spec:?}: expected NAME=PATH"))?;
    let path = std::path::PathBuf::from(path);
    let file = if path.is_dir() {
        path.join("loo.csv")
    } else {
        path
    };
    let (units, loo) = read_loo_csv(&file)?;
    Ok((name.to_string(), units, loo))
}

/// Reads a `loo.csv` (`recording,elpd_loo,p_loo,pareto_k,refit`, as `beadfit sample`
/// writes it; `refit` 1 for a unit refitted exactly, and optional) into unit names and a [`Loo`] (`draws` and `reff` unknown: 0 and NaN; `good_k`
/// 0.7).
///
/// # Errors
/// A message naming the file and line.
pub fn read_loo_csv(path: &std::path::Path) -> Result<(Vec<String>, Loo), String> {
    let name = path.display();
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| format!("{name}: cannot read: {e}"))?;
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| format!("{name}: {e}"))?
        .iter()
        .map(str::to_string)
        .collect();
    let with_refit = match header.as_slice() {
        [a, b, c, d] if [a, b, c, d] == ["recording", "elpd_loo", "p_loo", "pareto_k"] => false,
        [a, b, c, d, e]
            if [a, b, c, d, e] == ["recording", "elpd_loo", "p_loo", "pareto_k", "refit"] =>
        {
            true
        }
        _ => {
            return Err(format!(
            "{name}: line 1: header {header:?}, expected recording,elpd_loo,p_loo,pareto_k[,refit]"
        ))
        }
    };
    let mut units = Vec::new();
    let mut pointwise = Vec::new();
    for (i, rec) in reader.records().enumerate() {
        let line = i + 2;
        let rec = rec.map_err(|e| format!("{name}: line {line}: {e}"))?;
        let num = |j: usize, what: &str| -> Result<f64, String> {
            let cell = rec.get(j).unwrap_or("");
            cell.parse::<f64>()
                .ok()
                .filter(|v| !v.is_nan())
                .ok_or_else(|| format!("{name}: line {line}: {what} {cell:?} is not a number"))
        };
        units.push(rec.get(0).unwrap_or("").to_string());
        let refit = match rec.get(4) {
            None => false,
            Some("0") if with_refit => false,
            Some("1") if with_refit => true,
            Some(cell) => return Err(format!("{name}: line {line}: refit {cell:?} is not 0 or 1")),
        };
        pointwise.push(LooPoint {
            elpd: num(1, "elpd_loo")?,
            p: num(2, "p_loo")?,
            pareto_k: num(3, "pareto_k")?,
            refit,
        });
    }
    if units.is_empty() {
        return Err(format!("{name}: no rows"));
    }
    Ok((units, Loo::from_pointwise(pointwise, 0, f64::NAN, 0.7)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn loo_of(elpd: &[f64]) -> Loo {
        let pointwise = elpd
            .iter()
            .map(|&e| LooPoint {
                elpd: e,
                p: 0.0,
                pareto_k: 0.1,
                refit: false,
            })
            .collect();
        Loo::from_pointwise(pointwise, 4000, 1.0, 0.7)
    }

    #[test]
    fn a_refitted_unit_is_read_back_and_not_counted_as_high_k() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loo.csv");
        std::fs::write(
            &path,
            "recording,elpd_loo,p_loo,pareto_k,refit\na,-1.5,0.2,0.9,1\nb,-2,0.1,0.95,0\n",
        )
        .unwrap();
        let (units, loo) = read_loo_csv(&path).unwrap();
        assert_eq!(units, ["a", "b"]);
        assert!(loo.pointwise[0].refit && !loo.pointwise[1].refit);
        assert_eq!(loo.elpd, -3.5);
        let other = loo_of(&[-1.0, -1.0]);
        let rows =
            compare(&[("m".into(), units.clone(), loo), ("n".into(), units, other)]).unwrap();
        let m = rows.iter().find(|r| r.model == "m").unwrap();
        assert_eq!(m.high_k, 1, "only b, not the refitted a");
        std::fs::write(
            &path,
            "recording,elpd_loo,p_loo,pareto_k,refit\na,-1.5,0.2,0.9,yes\n",
        )
        .unwrap();
        let e = read_loo_csv(&path).unwrap_err();
        assert!(e.contains("line 2") && e.contains("yes"), "{e}");
    }

    #[test]
    fn the_comparison_s_se_comes_from_the_pointwise_differences() {
        let units: Vec<String> = (0..4).map(|i| format!("r{i}")).collect();
        let a = loo_of(&[-1.0, -2.0, -3.0, -4.0]);
        // b is a worse by 0.5 on every unit but one: elpd_diff 1.5 + 0.0.
        let b = loo_of(&[-1.5, -2.5, -3.5, -4.0]);
        let rows = compare(&[
            ("b".into(), units.clone(), b),
            ("a".into(), units.clone(), a),
        ])
        .unwrap();
        assert_eq!(rows[0].model, "a");
        assert_eq!(rows[0].elpd_diff, 0.0);
        assert!((rows[1].elpd_diff - 1.5).abs() < 1e-12);
        // Differences 0.5, 0.5, 0.5, 0: mean 0.375, var 0.046875, se sqrt(4 var).
        assert!((rows[1].dse - (4.0f64 * 0.046875).sqrt()).abs() < 1e-12);
        assert!((rows[1].z - 1.5 / rows[1].dse).abs() < 1e-12);
        let other: Vec<String> = (1..5).map(|i| format!("r{i}")).collect();
        assert!(matches!(
            compare(&[
                ("a".into(), units, loo_of(&[0.0; 4])),
                ("c".into(), other, loo_of(&[0.0; 4]))
            ]),
            Err(CompareError::Units { .. })
        ));
    }
    use rand_distr::{Distribution, Normal};

    #[test]
    fn loo_of_a_normal_mean_matches_its_exact_leave_one_out_predictive() {
        // y_i ~ N(mu, 1), flat prior: mu | y ~ N(ybar, 1/n), and leaving y_i out,
        // y_i | y_-i ~ N(ybar_-i, 1 + 1/(n - 1)) exactly.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 20;
        let y: Vec<f64> = (0..n)
            .map(|_| Normal::new(0.3, 1.0).unwrap().sample(&mut rng))
            .collect();
        let ybar = y.iter().sum::<f64>() / n as f64;
        let post = Normal::new(ybar, (1.0 / n as f64).sqrt()).unwrap();
        let mus: Vec<f64> = (0..4000).map(|_| post.sample(&mut rng)).collect();
        let ln_n = |x: f64, m: f64, v: f64| {
            -0.5 * (x - m).powi(2) / v - 0.5 * (2.0 * std::f64::consts::PI * v).ln()
        };
        let log_lik: Vec<Vec<f64>> = y
            .iter()
            .map(|&yi| mus.iter().map(|&m| ln_n(yi, m, 1.0)).collect())
            .collect();
        let loo = psis_loo(&log_lik, 1.0);
        let exact: Vec<f64> = y
            .iter()
            .map(|&yi| {
                let m = (ybar * n as f64 - yi) / (n as f64 - 1.0);
                ln_n(yi, m, 1.0 + 1.0 / (n as f64 - 1.0))
            })
            .collect();
        let total: f64 = exact.iter().sum();
        // Monte Carlo error of 4000 draws: about 0.01 per point here.
        for (p, e) in loo.pointwise.iter().zip(&exact) {
            assert!((p.elpd - e).abs() < 0.03, "{} vs exact {e}", p.elpd);
            assert!(p.pareto_k < 0.5, "k {}", p.pareto_k);
        }
        assert!((loo.elpd - total).abs() < 0.1, "{} vs {total}", loo.elpd);
        // One parameter: p_loo about 1.
        assert!((loo.p_loo - 1.0).abs() < 0.25, "p_loo {}", loo.p_loo);
    }

    #[test]
    fn the_ratios_tail_shape_is_recovered_through_the_smoothing() {
        // Importance ratios drawn from a generalized Pareto with shape k: the tail that
        // psis_log_weights selects and fits has that shape (with the prior's pull
        // towards 0.5 of weight 10 / (M + 10), M = 190 draws here).
        let u = rand_distr::Uniform::new(0.0, 1.0).unwrap();
        for (k_true, seed) in [(0.2, 1), (0.9, 2)] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let log_ratios: Vec<f64> = (0..4000)
                .map(|_| (1.0 + gpd_quantile(u.sample(&mut rng), k_true, 1.0)).ln())
                .collect();
            let (lw, k) = psis_log_weights(&log_ratios, 1.0);
            assert!((k - k_true).abs() < 0.15, "k {k} for {k_true}");
            // Smoothed weights never exceed the largest raw one.
            let max = log_ratios.iter().copied().fold(f64::MIN, f64::max);
            assert!(lw.iter().all(|&w| w <= max + 1e-12));
            assert_eq!(k > good_k(4000), k_true > 0.7);
        }
    }

    #[test]
    fn the_gpd_fit_recovers_a_known_shape() {
        // 4000 draws of a generalized Pareto with k = 0.3, sigma = 2 by inversion.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let u = rand_distr::Uniform::new(0.0, 1.0).unwrap();
        let mut x: Vec<f64> = (0..4000)
            .map(|_| gpd_quantile(u.sample(&mut rng), 0.3, 2.0))
            .collect();
        x.sort_by(f64::total_cmp);
        let (k, sigma) = gpd_fit(&x);
        assert!((k - 0.3).abs() < 0.06, "k {k}");
        assert!((sigma / 2.0 - 1.0).abs() < 0.08, "sigma {sigma}");
    }
}
