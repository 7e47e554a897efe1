//! Running a study's fit and reporting it (`beadfit fit STUDY.toml --out DIR`).
//!
//! The fit is a bounded Levenberg-Marquardt fit ([`crate::calibrate::solver`]) of the
//! study's [`Objective`] in the internal space. Uncertainty is the Gauss-Newton
//! covariance at the optimum, `(J^T J)^-1` in the internal space, mapped to the user's
//! units by the delta method (`C_x = D C_y D`, `D = diag(dx/dy)`); 95 % intervals are
//! `y +- 1.96 sd_y` mapped back (asymmetric for log-scaled moduli, clamped to the bounds).
//! The covariance is not rescaled by the reduced chi-square: the observations' sigmas are
//! taken as given, and the reduced chi-square is reported so a user can judge them.

use rand::SeedableRng;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::calibrate::objective::{prior_residual, Objective};
use crate::calibrate::solver::{
    finite_difference_jacobian, fit_bounded, gauss_newton_covariance, multi_start,
    nelder_mead_bounded, AtBound, Bounds, FitOutcome, Matrix, ResidualProblem, SolverError, Vector,
};
use crate::calibrate::study::{FitMode, FitSettings, Study, StudyError};
use crate::calibrate::where_residuals::ResidualPattern;
use beadfit_core::dataset::ObservationKind;
use beadfit_core::output::{write_file_atomic, write_json_atomic, AtomicDir, OutputError};

/// Why a fit could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// The study is refused.
    #[error(transparent)]
    Study(#[from] Box<StudyError>),
    /// The solver failed (bad start, fatal evaluation, ...).
    #[error("fit failed: {0}")]
    Solver(#[from] SolverError),
    /// The outputs could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// One parameter's estimate in fit.json.
#[derive(Debug, Clone, Serialize)]
pub struct ParameterEstimate {
    /// Setup path, as in the study file.
    pub target: String,
    /// Estimate (user units).
    pub estimate: f64,
    /// Standard deviation (delta method). With a parameter at a bound, the covariance
    /// carries that parameter's curvature at the bound ([`BoundCovariance::Added`]), so
    /// the bound parameter's own sd is that of its one-sided interval's Gaussian.
    pub sd: f64,
    /// When some parameter is at a bound: this free parameter's sd with the bound ones
    /// held exactly there (the conditional covariance), for the warning that says what
    /// the bound does to it; absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sd_bounds_fixed: Option<f64>,
    /// 95 % interval.
    pub ci95: [f64; 2],
    /// Whether the estimate is at a bound.
    pub at_bound: bool,
    /// Which bound, if any: "lower" or "upper".
    pub bound: Option<&'static str>,
    /// The bounds.
    pub bounds: [f64; 2],
    /// The start of the fit.
    pub start: f64,
}

/// How much of a parameter's variance the systematics carry, in the fit's Gaussian
/// approximation (covariance `C`): `1 - (C_ii - C_iS C_SS^-1 C_Si) / C_ii` for all of
/// them `S` together, the variance that knowing them exactly would remove, and for each
/// one alone `C_ij^2 / (C_ii C_jj)`, its squared correlation with the parameter (shares
/// of correlated systematics need not add up). The interval's width without the
/// systematics is `sqrt(1 - share)` of the reported one.
#[derive(Debug, Clone, Serialize)]
pub struct SystematicShare {
    /// The parameter's target.
    pub target: String,
    /// Share of its variance carried by all the systematics together, in [0, 1].
    pub share: f64,
    /// Each systematic's own share: (its target, share).
    pub each: Vec<(String, f64)>,
}

/// [`SystematicShare`]s of the parameters that are not systematics (`systematic[i]`).
pub fn systematic_shares(
    targets: &[String],
    systematic: &[bool],
    cov: &[Vec<f64>],
) -> Vec<SystematicShare> {
    let s: Vec<usize> = (0..targets.len()).filter(|&j| systematic[j]).collect();
    if s.is_empty() {
        return Vec::new();
    }
    let css = nalgebra::DMatrix::from_fn(s.len(), s.len(), |a, b| cov[s[a]][s[b]]);
    let inv = css
        .clone()
        .pseudo_inverse(1e-12 * css.norm().max(f64::MIN_POSITIVE))
        .ok();
    (0..targets.len())
        .filter(|&i| !systematic[i] && cov[i][i] > 0.0)
        .map(|i| {
            let cis = nalgebra::DVector::from_fn(s.len(), |a, _| cov[i][s[a]]);
            let explained = inv
                .as_ref()
                .map_or(0.0, |m| (cis.transpose() * m * &cis)[(0, 0)]);
            SystematicShare {
                target: targets[i].clone(),
                share: (explained / cov[i][i]).clamp(0.0, 1.0),
                each: s
                    .iter()
                    .map(|&j| {
                        let share = if cov[j][j] > 0.0 {
                            (cov[i][j] * cov[i][j] / (cov[i][i] * cov[j][j])).clamp(0.0, 1.0)
                        } else {
                            0.0
                        };
                        (targets[j].clone(), share)
                    })
                    .collect(),
            }
        })
        .collect()
}

/// The restitution coefficient equivalent to a fitted alpha.
#[derive(Debug, Clone, Serialize)]
pub struct RestitutionEstimate {
    /// The alpha's target.
    pub target: String,
    /// e(alpha) at the estimate.
    pub e: f64,
    /// e at the ends of alpha's 95 % interval (e decreases with alpha).
    pub ci95: [f64; 2],
}

/// The restitution of one kind of contact at one impact speed, for a law or setup whose
/// restitution depends on the speed (Kuwabara-Kono, the standard linear solid,
/// `[speed_dependence]`; [`speed_restitution`]).
#[derive(Debug, Clone, Serialize)]
pub struct SpeedRestitution {
    /// The contacts (1-based; contact N is the wall's) of this kind.
    pub contacts: Vec<usize>,
    /// Relative impact speed, m/s.
    pub speed: f64,
    /// e at the fitted parameters.
    pub e: f64,
    /// Its standard deviation by the delta method (the fit's covariance of the setup
    /// parameters and e's central-difference gradient).
    pub sd: f64,
    /// `e -/+ 1.96 sd`, clamped to `[0, 1]`.
    pub ci95: [f64; 2],
}

/// e of every distinct contact kind of `setup` with `targets = values`, struck at `speed`
/// (so that `[speed_dependence]` fields take their values there) in a two-body collision
/// ([`beadfit_model::restitution::chain_restitution`]); `None` where the setup or a
/// collision fails.
pub fn restitution_at(
    setup: &beadfit_model::setup::Setup,
    targets: &[String],
    values: &[f64],
    speed: f64,
) -> Option<Vec<beadfit_model::restitution::ContactRestitution>> {
    let mut s = beadfit_model::forward::setup_with(setup, targets, values).ok()?;
    s.set("striker.velocity", speed).ok()?;
    let chain = beadfit_model::chain::Chain::from_setup(&s).ok()?;
    beadfit_model::restitution::chain_restitution(&chain, speed).ok()
}

/// Whether e of `setup`'s contacts depends on the impact speed: a law that is not
/// scale-free (Kuwabara-Kono, the standard linear solid) or `[speed_dependence]`.
pub fn restitution_depends_on_speed(setup: &beadfit_model::setup::Setup) -> bool {
    !setup.contact_law().kind.is_scale_free() || setup.is_speed_dependent()
}

/// The speeds at which a speed-dependent restitution is reported: the slowest, median
/// and fastest of the recordings' `speeds` (duplicates dropped), or `default` (the
/// setup's striker speed) without recordings.
pub fn report_speeds(mut speeds: Vec<f64>, default: f64) -> Vec<f64> {
    speeds.retain(|v| v.is_finite());
    speeds.sort_by(f64::total_cmp);
    match speeds.len() {
        0 => vec![default],
        n => {
            let mut v = vec![speeds[0], speeds[n / 2], speeds[n - 1]];
            v.dedup();
            v
        }
    }
}

/// Relative step, in sds, of [`speed_restitution`]'s central differences.
const RESTITUTION_STEP_SDS: f64 = 0.1;

/// e(V) of every distinct contact kind of `targets = values` applied to `setup`, at each
/// of `speeds`, with sds from `cov` (the targets' covariance) by the delta method:
/// `sd^2 = g^T C g`, `g` by central differences of `RESTITUTION_STEP_SDS` sd, one-sided
/// inwards where a step leaves the setup's domain (a parameter at its bound; a target
/// with zero sd is skipped). The setup is struck at each speed before the chain
/// is built, so `[speed_dependence]` fields take their values there. Empty where a
/// collision fails.
pub fn speed_restitution(
    setup: &beadfit_model::setup::Setup,
    targets: &[String],
    values: &[f64],
    cov: &[Vec<f64>],
    speeds: &[f64],
) -> Vec<SpeedRestitution> {
    let at = |vals: &[f64], speed: f64| restitution_at(setup, targets, vals, speed);
    let mut out = Vec::new();
    for &speed in speeds {
        let Some(base) = at(values, speed) else {
            continue;
        };
        let mut grad = vec![vec![0.0; targets.len()]; base.len()];
        let mut ok = true;
        for (i, row) in cov.iter().enumerate().take(targets.len()) {
            let sd = row[i].max(0.0).sqrt();
            if sd == 0.0 {
                continue;
            }
            let h = RESTITUTION_STEP_SDS * sd;
            let (mut up, mut down) = (values.to_vec(), values.to_vec());
            up[i] += h;
            down[i] -= h;
            let same = |x: &Option<Vec<beadfit_model::restitution::ContactRestitution>>| {
                x.as_ref().filter(|v| v.len() == base.len()).cloned()
            };
            // Central where both points are valid; one-sided, inwards, where a step would
            // leave the setup's domain (a damping term at its bound 0).
            match (same(&at(&up, speed)), same(&at(&down, speed))) {
                (Some(a), Some(b)) => {
                    for (k, g) in grad.iter_mut().enumerate() {
                        g[i] = (a[k].e - b[k].e) / (2.0 * h);
                    }
                }
                (Some(a), None) => {
                    for (k, g) in grad.iter_mut().enumerate() {
                        g[i] = (a[k].e - base[k].e) / h;
                    }
                }
                (None, Some(b)) => {
                    for (k, g) in grad.iter_mut().enumerate() {
                        g[i] = (base[k].e - b[k].e) / h;
                    }
                }
                (None, None) => ok = false,
            }
        }
        if !ok {
            continue;
        }
        for (c, g) in base.iter().zip(&grad) {
            let var: f64 = (0..g.len())
                .flat_map(|i| (0..g.len()).map(move |j| (i, j)))
                .map(|(i, j)| g[i] * cov[i][j] * g[j])
                .sum();
            let sd = var.max(0.0).sqrt();
            out.push(SpeedRestitution {
                contacts: c.contacts.clone(),
                speed,
                e: c.e,
                sd,
                ci95: [(c.e - 1.96 * sd).max(0.0), (c.e + 1.96 * sd).min(1.0)],
            });
        }
    }
    out
}

pub use super::where_residuals::ResidualRow;

/// fit.json.
#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    /// beadfit version.
    pub beadfit_version: &'static str,
    /// Study name.
    pub study: String,
    /// Study file.
    pub study_file: PathBuf,
    /// Joint or sequential.
    pub mode: FitMode,
    /// Solver status of the (last) fit.
    pub status: String,
    /// Whether it converged.
    pub converged: bool,
    /// Estimates.
    pub parameters: Vec<ParameterEstimate>,
    /// Whether any parameter is at a bound.
    pub any_at_bound: bool,
    /// Covariance (user units), parameter order.
    pub covariance: Vec<Vec<f64>>,
    /// Correlation matrix.
    pub correlation: Vec<Vec<f64>>,
    /// Restitution coefficients of fitted alphas.
    pub restitution: Vec<RestitutionEstimate>,
    /// Where the restitution depends on the impact speed (a rate-dependent law or
    /// `[speed_dependence]`): e of every contact kind at the slowest, median and fastest
    /// fitted strike (per-recording mode; else at the setup's striker speed), with the
    /// fit's uncertainty ([`speed_restitution`]). Empty otherwise.
    pub restitution_at_speed: Vec<SpeedRestitution>,
    /// For every parameter that is not a systematic, the share of its variance that the
    /// study's systematics carry ([`SystematicShare`]); empty without systematics.
    pub systematics: Vec<SystematicShare>,
    /// Data chi-square `z^T R^{-1} z` with `z = (fitted - observed)/sigma` and `R` the
    /// observations' correlations (`sum z^2` without).
    pub chi_square: f64,
    /// Prior part of the objective (0 without prior residuals).
    pub prior_chi_square: f64,
    /// Degrees of freedom: observations - free parameters, and in `per_recording` mode
    /// minus the degrees of freedom each recording's fitted speed and phase take
    /// ([`RecordingFit::fitted_dof`](crate::recordings::RecordingFit::fitted_dof): a
    /// speed pinned by a precise measurement takes almost none), so not an integer then.
    /// The study's own free parameters count one each.
    pub dof: f64,
    /// chi_square / dof.
    pub reduced_chi_square: f64,
    /// `P(X >= chi_square)` for `X ~ chi-square(dof)`: the fit's goodness of fit, a
    /// misfit below [`crate::ppc::CHECK_LEVEL`] ([`FitReport::misfit`]). NaN without
    /// degrees of freedom.
    pub chi_square_p_value: f64,
    /// Residuals per observation.
    pub residuals: Vec<ResidualRow>,
    /// Forward simulations run.
    pub forward_evaluations: u64,
    /// Of which failed (rejected trial points).
    pub failed_evaluations: u64,
    /// Solver iterations (summed over stages/starts).
    pub iterations: u64,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// Effective fit settings.
    pub settings: FitSettings,
    /// Joint mode: the objective (data plus prior chi-square) that the fit reached from
    /// each start, in start order (start 0 is the study's start, the others its
    /// `[fit] seed`'s prior draws); `null` where a start failed. Empty in sequential mode.
    pub start_objectives: Vec<Option<f64>>,
    /// In `per_recording` mode, every recording's nuisances at their conditional mode
    /// given the fitted shared parameters (also listed in `parameters` as
    /// `recording.<name>.striker_velocity` and `recording.<name>.frame_phase`, with
    /// conditional sds: the shared parameters' uncertainty is not propagated into them
    /// here; the posterior's draws carry it). Empty otherwise.
    pub recordings: Vec<RecordingEstimate>,
    /// In `per_recording` mode, how the estimates and covariance were moved from the
    /// least-squares fit to the log marginal's mode and curvature
    /// ([`crate::calibrate::marginal`]); `null` otherwise.
    pub marginal: Option<MarginalSummary>,
    /// What the covariance does with parameters at a bound.
    pub bound_covariance: BoundCovariance,
}

/// How the reported covariance treats parameters at a bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundCovariance {
    /// No parameter is at a bound.
    NoneAtBound,
    /// Their uncertainty is added back from the curvature at the bound
    /// ([`crate::calibrate::solver::with_bound_parameters`]): the other parameters'
    /// intervals include it, and the bound ones' intervals are one-sided.
    Added,
    /// The data and priors give a bound parameter no curvature: its direction is dropped
    /// and the other intervals are conditional on it sitting exactly at its bound.
    Dropped,
}

/// The step from the least-squares fit to the log marginal's mode (`per_recording`
/// mode; [`crate::calibrate::marginal`]).
#[derive(Debug, Clone, Serialize)]
pub struct MarginalSummary {
    /// Newton steps taken.
    pub newton_steps: usize,
    /// Whether the predicted decrease fell below the tolerance, or the search stalled
    /// at settled widths.
    pub converged: bool,
    /// Stalled: no backtracked Newton step lowered the log marginal's `psi` at settled
    /// widths (a minimum along the Newton direction; [`crate::calibrate::marginal`]).
    pub stalled: bool,
    /// The least-squares fit's estimates of the study's parameters (user units).
    pub least_squares: Vec<f64>,
    /// Their sds (user units), for comparison with the reported ones.
    pub least_squares_sd: Vec<f64>,
    /// How far each parameter moved from the least-squares fit, in its reported sds.
    pub moved_sds: Vec<f64>,
    /// Why the mode was not found, if it was not (the least-squares fit is reported).
    pub error: Option<String>,
}

/// One recording's nuisances at the fit (`per_recording` mode).
#[derive(Debug, Clone, Serialize)]
pub struct RecordingEstimate {
    /// The recording.
    pub name: String,
    /// Striker speed, m/s.
    pub striker_velocity: f64,
    /// Its conditional sd, m/s.
    pub striker_velocity_sd: f64,
    /// Frame phase, s.
    pub frame_phase: f64,
    /// Its conditional sd, s (0 when known).
    pub frame_phase_sd: f64,
    /// Trigger delay after impact at this speed, s.
    pub trigger_delay_s: f64,
    /// The recording's data chi-square.
    pub chi_square: f64,
}

/// Reduced chi-square above which [`FitReport::goodness_of_fit_warning`] warns: the
/// sigmas would have to be more than twice too small to explain it. On the PTFE
/// reference a single start from the prior's centre stopped once in 40 virtual
/// experiments at a local minimum (alpha 0.66, striker 1.81 m/s) with reduced
/// chi-square 742; the global fits have 1 to 2.5.
pub const SUSPICIOUS_REDUCED_CHI_SQUARE: f64 = 4.0;

/// `P(X >= chi_square)` for `X ~ chi-square(dof)` (any positive, also non-integer,
/// `dof`); NaN without degrees of freedom.
pub fn chi_square_p_value(chi_square: f64, dof: f64) -> f64 {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    match ChiSquared::new(dof) {
        Ok(d) if dof > 0.0 && chi_square.is_finite() => d.sf(chi_square.max(0.0)),
        _ => f64::NAN,
    }
}

/// Two starts reached the same minimum when their objectives differ by less than this, or
/// by less than [`SAME_MINIMUM_RELATIVE`] of the best (the objective's noise from the
/// integrator's tolerance is far below either).
pub const SAME_MINIMUM_ABSOLUTE: f64 = 0.1;
/// See [`SAME_MINIMUM_ABSOLUTE`].
pub const SAME_MINIMUM_RELATIVE: f64 = 1.0e-4;

impl FitReport {
    fn with_start_objectives(mut self, objectives: Vec<Option<f64>>) -> Self {
        self.start_objectives = objectives;
        self
    }

    /// Whether the fit's chi-square test rejects the model: its p-value
    /// ([`FitReport::chi_square_p_value`]) below [`crate::ppc::CHECK_LEVEL`]. A check
    /// of the model at its best fit; the posterior's predictive checks
    /// ([`crate::ppc`]) are the fuller one.
    pub fn misfit(&self) -> bool {
        self.chi_square_p_value < crate::ppc::CHECK_LEVEL
    }

    /// Every warning about the fit: [`FitReport::goodness_of_fit_warning`] and
    /// [`FitReport::multistart_warnings`].
    pub fn warnings(&self) -> Vec<String> {
        self.goodness_of_fit_warning()
            .into_iter()
            .chain(self.bound_warnings())
            .chain(self.multistart_warnings())
            .chain(self.marginal.as_ref().filter(|m| m.stalled).map(|_| {
                "the log marginal likelihood is not quadratic over one sd of the fit (no \
                 Newton step from its mode along the curvature's direction lowers it): the \
                 fit's intervals are Laplace's and can be too narrow or too wide here (on a \
                 flat-topped marginal of six recordings, E's sd 0.86 of the posterior's); \
                 sample the posterior (`beadfit sample`)"
                    .to_string()
            }))
            .chain(self.marginal.as_ref().and_then(|m| {
                m.error.as_ref().map(|e| {
                    format!(
                        "the fit's intervals are the least-squares curvature, not the log \
                         marginal's ({e}); they can be wider than the posterior's: compare \
                         with `beadfit sample`"
                    )
                })
            }))
            .collect()
    }

    /// One warning per parameter the fit left at a bound, saying what the covariance does
    /// with it ([`BoundCovariance`]) and, where its uncertainty is added back, how much
    /// narrower the others' intervals would be with it held exactly there (on a
    /// per-recording nylon study whose trigger threshold went to its 0 N bound, holding it
    /// there took 61 % off E's sd, and E's 95 % interval then missed the truth by 5.5 sd).
    pub fn bound_warnings(&self) -> Vec<String> {
        bound_warnings(&self.parameters, self.bound_covariance)
    }

    /// Warnings from the starts' objectives: the study's own start stopped in a local
    /// minimum that another start beats (the reported fit is the best, but a single start
    /// would have been wrong), or only one of three or more starts reached the reported
    /// minimum (a lower one may exist).
    pub fn multistart_warnings(&self) -> Vec<String> {
        multistart_warnings(&self.start_objectives, self.settings.starts)
    }

    /// A plain warning when the fit does not describe the data (the chi-square test
    /// rejects it, [`FitReport::misfit`], or the reduced chi-square is above
    /// [`SUSPICIOUS_REDUCED_CHI_SQUARE`]): where the residuals are ([`ResidualPattern`]:
    /// which recordings and contacts, along the chain, early or late), then the causes
    /// that pattern points to; `None` otherwise.
    pub fn goodness_of_fit_warning(&self) -> Option<String> {
        let r = self.reduced_chi_square;
        (self.misfit() || r > SUSPICIOUS_REDUCED_CHI_SQUARE).then(|| {
            let n = self.residuals.iter().map(|x| x.index).max().unwrap_or(0);
            format!(
                "reduced chi-square {r:.1} (chi-square {:.1} for {:.1} dof, {} starts): the \
                 fit does not describe the data; {}",
                self.chi_square,
                self.dof,
                self.settings.starts,
                ResidualPattern::of(&self.residuals, n).describe()
            )
        })
    }
}

/// [`FitReport::bound_warnings`] of these estimates, whose covariance treats the bound
/// ones as `how` says.
pub fn bound_warnings(parameters: &[ParameterEstimate], how: BoundCovariance) -> Vec<String> {
    // The study's free parameters (each recording's nuisances, listed after them as
    // `recording.<name>.…` with conditional sds, are not what a lab reads here).
    let free: Vec<&ParameterEstimate> = parameters
        .iter()
        .filter(|p| !p.at_bound && !p.target.starts_with("recording."))
        .collect();
    // What holding the bound ones fixed would do to the others, largest effect first.
    let mut effects: Vec<(f64, &str)> = free
        .iter()
        .filter_map(|p| {
            let fixed = p.sd_bounds_fixed?;
            (p.sd > 0.0).then(|| (fixed / p.sd, p.target.as_str()))
        })
        .filter(|(ratio, _)| *ratio < 0.99)
        .collect();
    effects.sort_by(|a, b| a.0.total_cmp(&b.0));
    let effects = effects
        .iter()
        .take(4)
        .map(|(ratio, t)| {
            format!(
                "{t}'s sd would be {:.0} % of the reported one",
                100.0 * ratio
            )
        })
        .collect::<Vec<_>>()
        .join(", ");
    let others = if free.is_empty() {
        "the other parameters".to_string()
    } else {
        free.iter()
            .map(|p| p.target.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let n_bound = parameters.iter().filter(|p| p.at_bound).count();
    parameters
        .iter()
        .filter(|p| p.at_bound)
        .map(|p| {
            let side = p.bound.unwrap_or("lower");
            let value = match p.bound {
                Some("upper") => p.bounds[1],
                _ => p.bounds[0],
            };
            let head = format!("{} is at its {side} bound {value:e}", p.target);
            match how {
                BoundCovariance::Dropped | BoundCovariance::NoneAtBound => format!(
                    "{head}: the curvature over all parameters there is rank-deficient (the \
                     data and priors do not inform it, or some direction is degenerate), so the \
                     fit's covariance drops that direction and the intervals of {others} hold \
                     only if {} is exactly there (too narrow otherwise); give it a prior the lab \
                     can state (its own number with an sd), move the bound if it is not \
                     physical, or sample the posterior (`beadfit sample`), whose intervals keep \
                     the bound",
                    p.target
                ),
                BoundCovariance::Added => format!(
                    "{head}: its 95 % interval is one-sided, and the covariance keeps its \
                     curvature at the bound, so the intervals of {others} include its \
                     uncertainty{}; if the bound is not physical, move it; a prior the lab can \
                     state (its own number with an sd) narrows them, and `beadfit sample` keeps \
                     the bound exactly",
                    if effects.is_empty() {
                        String::new()
                    } else if n_bound > 1 {
                        format!(" (with all {n_bound} held exactly at their bounds, {effects})")
                    } else {
                        format!(" (held exactly at the bound, {effects})")
                    }
                ),
            }
        })
        .collect()
}

/// The warnings of [`FitReport::multistart_warnings`] from the objectives reached from
/// each start (start 0 the study's own) and the `[fit] starts` setting.
pub fn multistart_warnings(start_objectives: &[Option<f64>], starts: usize) -> Vec<String> {
    let reached: Vec<f64> = start_objectives.iter().flatten().copied().collect();
    let Some(best) = reached.iter().copied().reduce(f64::min) else {
        return Vec::new();
    };
    let tol = SAME_MINIMUM_ABSOLUTE.max(SAME_MINIMUM_RELATIVE * best);
    let mut out = Vec::new();
    if let Some(Some(first)) = start_objectives.first() {
        if *first > best + tol {
            out.push(format!(
                "the fit from the study's start stopped in a local minimum (objective \
                 {first:.1}); another of the {} starts reached {best:.1}, which is \
                 reported. The objective has several minima here: keep [fit] starts \
                 (now {}) at 8 or more",
                start_objectives.len(),
                starts
            ));
        }
    }
    let at_best = reached.iter().filter(|&&c| c <= best + tol).count();
    if start_objectives.len() >= 3 && at_best == 1 {
        out.push(format!(
            "only 1 of {} starts reached the reported minimum (objective {best:.1}): a \
             lower one may exist; raise [fit] starts",
            start_objectives.len()
        ));
    }
    out
}

/// Internal-space result of a fit.
struct Solution {
    y: Vec<f64>,
    outcome: FitOutcome,
    iterations: u64,
    /// Objective reached from each start (`None` where the start failed).
    starts: Vec<Option<f64>>,
}

fn lm_with_fallback(
    obj: &Objective,
    y0: &[f64],
    bounds: &Bounds,
    fs: &FitSettings,
) -> Result<Solution, SolverError> {
    let mut iterations = 0;
    let start_values: Vec<Option<f64>>;
    let mut outcome = if fs.starts > 1 {
        let mut starts = vec![y0.to_vec()];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(fs.seed);
        let free: Vec<usize> = (0..obj.n_params()).collect();
        for _ in 1..fs.starts {
            let x: Vec<f64> = obj
                .parameters()
                .iter()
                .map(|p| p.prior.sample(&mut rng))
                .collect();
            let y = obj.internal(&x);
            starts.push(free.iter().map(|&j| y[j]).collect());
        }
        let ms = multi_start(obj, bounds, starts, &fs.solver)?;
        iterations += ms
            .outcomes
            .iter()
            .filter_map(|o| o.as_ref().ok())
            .map(|o| o.iterations)
            .sum::<u64>();
        start_values = ms
            .outcomes
            .iter()
            .map(|o| o.as_ref().ok().map(|f| f.chi_square))
            .collect();
        ms.best
    } else {
        let o = fit_bounded(obj, y0, bounds, &fs.solver)?;
        iterations += o.iterations;
        start_values = vec![Some(o.chi_square)];
        o
    };
    if !outcome.status.is_converged() && fs.fallback {
        let nm = nelder_mead_bounded(obj, outcome.x.as_slice(), bounds, &fs.solver)?;
        iterations += nm.iterations;
        let start: Vec<f64> = bounds.clamp(&nm.x).iter().copied().collect();
        if let Ok(o) = fit_bounded(obj, &start, bounds, &fs.solver) {
            iterations += o.iterations;
            if o.chi_square <= outcome.chi_square {
                outcome = o;
            }
        }
    }
    Ok(Solution {
        y: outcome.x.iter().copied().collect(),
        outcome,
        iterations,
        starts: start_values,
    })
}

/// Stage of a parameter in the sequential mode (0: moduli and nuisances, 1:
/// same-material alphas and the wall's, 2: interface alphas).
pub fn sequential_stage(target: &str) -> usize {
    let parts: Vec<&str> = target.split('.').collect();
    match parts.as_slice() {
        ["damping", a, b, "alpha"] if a == b => 1,
        ["damping", _, _, "alpha"] => 2,
        ["wall", "alpha"] => 1,
        _ => 0,
    }
}

/// Observation kinds each sequential stage fits.
pub fn stage_kinds(stage: usize) -> &'static [ObservationKind] {
    match stage {
        0 => &[ObservationKind::ArrivalTime, ObservationKind::WaveSpeed],
        1 => &[ObservationKind::PeakForce],
        _ => &[
            ObservationKind::PeakDisplacement,
            ObservationKind::TimeToPeak,
        ],
    }
}

/// Fits a study.
pub fn run_fit(study: &Study) -> Result<FitReport, FitError> {
    let t0 = Instant::now();
    let fs = study.spec.fit.clone();
    let mut obj = Objective::new(study).map_err(Box::new)?;
    let n = study.parameters.len();
    let y_start = obj.internal(&study.starts());
    let mut iterations = 0;
    let mut sequential_sweeps: Option<Result<usize, usize>> = None;
    let mut start_objectives: Vec<Option<f64>> = Vec::new();

    let (y_final, final_outcome) = match fs.mode {
        FitMode::Joint => {
            let bounds = obj.bounds()?;
            let sol = lm_with_fallback(&obj, &y_start, &bounds, &fs)?;
            iterations += sol.iterations;
            start_objectives = sol.starts;
            (sol.y, Some(sol.outcome))
        }
        FitMode::Sequential => {
            let (y, sweeps) = sequential_fit(&mut obj, study, &fs, &y_start, &mut iterations)?;
            sequential_sweeps = Some(sweeps);
            (y, None)
        }
    };

    // Final Jacobian and covariance on the full problem at the final point.
    obj.restrict(
        (0..n).collect(),
        (0..obj.observations().len()).collect(),
        y_final.clone(),
    );
    let bounds = obj.bounds()?;
    let yv = Vector::from_vec(y_final.clone());
    let r0 = obj
        .residuals(&yv)
        .map_err(|e| SolverError::StartEvaluationFailed {
            x: y_final.clone(),
            reason: e.to_string(),
        })?;
    let (jac, at_bound, status, converged) = match &final_outcome {
        Some(o) => (
            o.jacobian.clone(),
            o.at_bound.clone(),
            format!("{:?}", o.status),
            o.status.is_converged(),
        ),
        None => {
            let je = finite_difference_jacobian(
                &obj,
                &yv,
                &r0,
                &bounds,
                fs.solver.finite_difference,
                fs.solver.effective_relative_step(),
            );
            let j = je.result.map_err(|e| SolverError::StartJacobianFailed {
                x: y_final.clone(),
                column: 0,
                reason: e.to_string(),
            })?;
            let ab =
                crate::calibrate::solver::classify_bounds(&yv, &bounds, fs.solver.bound_tolerance);
            match sequential_sweeps {
                Some(Ok(k)) => (
                    j,
                    ab,
                    format!("Sequential: converged after {k} sweeps"),
                    true,
                ),
                _ => (
                    j,
                    ab,
                    format!("Sequential: not converged after {} sweeps", fs.max_sweeps),
                    false,
                ),
            }
        }
    };
    let (mut cov, cov_jacobian) =
        curvature_covariance(&obj, &yv, &r0, &bounds, jac, &at_bound, &fs);
    // In per_recording mode: the log marginal's mode and curvature
    // (crate::calibrate::marginal), from the least-squares fit.
    let mut y_final = y_final;
    let marginal = if obj.per_recording().is_some() && fs.marginal_mode {
        Some(marginal_fit(
            &obj,
            &mut y_final,
            &mut cov,
            &at_bound,
            &bounds,
        ))
    } else {
        None
    };
    // A parameter at a bound: its own uncertainty is added back to the others'
    // (solver::with_bound_parameters), so that it does not shrink their intervals.
    let given_bounds = cov.matrix.clone();
    let bound_added = match crate::calibrate::solver::with_bound_parameters(
        &cov.matrix,
        &cov_jacobian,
        &at_bound,
        fs.solver.covariance_rcond,
    ) {
        Some(m) => {
            cov.matrix = m;
            true
        }
        None => false,
    };
    let mut out = report(
        study,
        &obj,
        &y_final,
        &cov.matrix,
        &at_bound,
        status,
        converged,
        iterations,
        t0,
    )
    .with_start_objectives(start_objectives);
    out.marginal = marginal;
    if at_bound.iter().any(|b| *b != AtBound::Free) {
        for (i, p) in out.parameters.iter_mut().enumerate().take(n) {
            if at_bound[i] == AtBound::Free {
                let dxdy = obj.transforms()[i].dx_dy(y_final[i]).abs();
                p.sd_bounds_fixed = Some(dxdy * given_bounds[(i, i)].max(0.0).sqrt());
            }
        }
        out.bound_covariance = if bound_added {
            BoundCovariance::Added
        } else {
            BoundCovariance::Dropped
        };
    }
    Ok(out)
}

/// The Gauss-Newton covariance at the fit, its Jacobian taken over the covariance's own
/// width ([`FitSettings::covariance_step_sds`]; a parameter at a bound, whose conditional
/// sd is 0, over the width of its own curvature there, all columns, which its uncertainty
/// added back will use) where that width is > 0; and the Jacobian it comes from.
fn curvature_covariance(
    obj: &Objective,
    yv: &Vector,
    r0: &Vector,
    bounds: &Bounds,
    jac: Matrix,
    at_bound: &[AtBound],
    fs: &FitSettings,
) -> (crate::calibrate::solver::Covariance, Matrix) {
    let n = at_bound.len();
    let mut cov = gauss_newton_covariance(&jac, at_bound, fs.solver.covariance_rcond);
    let mut cov_jacobian = jac;
    // (Validated finite and >= 0 when the study is read.)
    if fs.covariance_step_sds <= 0.0 {
        return (cov, cov_jacobian);
    }
    // The curvature over the covariance's own width (FitSettings::covariance_step_sds);
    // a parameter at a bound, whose conditional sd is 0, over the width of its own
    // curvature there (all columns), which its uncertainty added back will use.
    let mut widths = cov.standard_errors();
    if at_bound.iter().any(|b| *b != AtBound::Free) {
        let all = gauss_newton_covariance(
            &cov_jacobian,
            &vec![AtBound::Free; n],
            fs.solver.covariance_rcond,
        );
        if all.status == crate::calibrate::solver::CovarianceStatus::FullRank {
            let sd = all.standard_errors();
            for (j, b) in at_bound.iter().enumerate() {
                if *b != AtBound::Free {
                    widths[j] = sd[j];
                }
            }
        }
    }
    let steps = crate::calibrate::solver::curvature_steps(
        obj,
        yv,
        &widths,
        fs.covariance_step_sds,
        fs.solver.effective_relative_step(),
    );
    let je = crate::calibrate::solver::jacobian_with_steps(
        obj,
        yv,
        r0,
        bounds,
        crate::calibrate::solver::FiniteDifference::Central,
        &steps,
    );
    if let Ok(j) = je.result {
        cov = gauss_newton_covariance(&j, at_bound, fs.solver.covariance_rcond);
        cov_jacobian = j;
    }
    (cov, cov_jacobian)
}

/// The sequential mode's fit: block coordinate descent over the stages, repeated until a
/// whole sweep moves no parameter by more than `sequential_tolerance` of its stage
/// standard deviation (or `max_sweeps` sweeps). Returns the internal point and the sweeps
/// it took (`Err(max_sweeps)` if it did not converge); adds its iterations.
fn sequential_fit(
    obj: &mut Objective,
    study: &Study,
    fs: &FitSettings,
    y_start: &[f64],
    iterations: &mut u64,
) -> Result<(Vec<f64>, Result<usize, usize>), FitError> {
    let n = study.parameters.len();
    // Block coordinate descent over the stages, repeated until a whole sweep moves
    // no parameter by more than `sequential_tolerance` of its stage standard
    // deviation (or `max_sweeps` sweeps).
    let mut y = y_start.to_vec();
    let mut converged_sweeps = None;
    for sweep in 0..fs.max_sweeps {
        let mut moved = 0.0f64;
        for stage in 0..3 {
            let free: Vec<usize> = (0..n)
                .filter(|&j| sequential_stage(&study.parameters[j].target) == stage)
                .collect();
            let kinds = stage_kinds(stage);
            let rows: Vec<usize> = obj
                .observations()
                .iter()
                .enumerate()
                .filter(|(_, o)| kinds.contains(&o.kind))
                .map(|(i, _)| i)
                .collect();
            if free.is_empty() || rows.is_empty() {
                continue;
            }
            obj.restrict(free.clone(), rows, y.clone());
            let bounds = obj.bounds()?;
            let y0: Vec<f64> = free.iter().map(|&j| y[j]).collect();
            let sol = lm_with_fallback(obj, &y0, &bounds, fs)?;
            *iterations += sol.iterations;
            let sd = sol.outcome.covariance.standard_errors();
            for (i, (&j, v)) in free.iter().zip(&sol.y).enumerate() {
                let scale = if sd[i] > 0.0 { sd[i] } else { 1e-12 };
                moved = moved.max((v - y[j]).abs() / scale);
                y[j] = *v;
            }
        }
        if moved <= fs.sequential_tolerance {
            converged_sweeps = Some(sweep + 1);
            break;
        }
    }
    Ok((y, converged_sweeps.ok_or(fs.max_sweeps)))
}

/// In `per_recording` mode, the log marginal's mode and curvature
/// ([`crate::calibrate::marginal`]) from the least-squares fit at `y_final` with its
/// covariance `cov`, which it replaces when Newton's method converges.
fn marginal_fit(
    obj: &Objective,
    y_final: &mut Vec<f64>,
    cov: &mut crate::calibrate::solver::Covariance,
    at_bound: &[AtBound],
    bounds: &Bounds,
) -> MarginalSummary {
    let n = y_final.len();
    let y_ls = y_final.clone();
    let ls_sd: Vec<f64> = {
        let sd = cov.standard_errors();
        obj.transforms()
            .iter()
            .zip(y_final.iter())
            .zip(&sd)
            .map(|((t, &v), s)| t.dx_dy(v).abs() * s)
            .collect()
    };
    let least_squares = obj.external(&y_ls);
    let summary = |steps, converged, stalled, moved_sds, error| MarginalSummary {
        newton_steps: steps,
        converged,
        stalled,
        least_squares: least_squares.clone(),
        least_squares_sd: ls_sd.clone(),
        moved_sds,
        error,
    };
    match crate::calibrate::marginal::marginal_mode(obj, y_final, &cov.matrix, at_bound, bounds) {
        Ok(Some(m)) if !m.converged => summary(
            m.steps,
            false,
            m.stalled,
            vec![0.0; n],
            Some(format!(
                "Newton's method on the log marginal did not converge in {} steps \
                     (at most {}); the least-squares fit is reported",
                m.steps,
                crate::calibrate::marginal::MAX_ITERATIONS
            )),
        ),
        Ok(Some(m)) => {
            let moved = (0..n)
                .map(|j| {
                    let sd = m.covariance[(j, j)].max(0.0).sqrt();
                    if sd > 0.0 {
                        (m.y[j] - y_final[j]) / sd
                    } else {
                        0.0
                    }
                })
                .collect();
            y_final.clone_from(&m.y);
            cov.matrix = m.covariance;
            summary(m.steps, true, m.stalled, moved, None)
        }
        Ok(None) => summary(
            0,
            false,
            false,
            vec![0.0; n],
            Some("no free parameter".into()),
        ),
        Err(e) => summary(0, false, false, vec![0.0; n], Some(e.to_string())),
    }
}

#[allow(clippy::too_many_arguments)]
fn report(
    study: &Study,
    obj: &Objective,
    y: &[f64],
    cov_y: &Matrix,
    at_bound: &[AtBound],
    status: String,
    converged: bool,
    iterations: u64,
    t0: Instant,
) -> FitReport {
    let n = y.len();
    let x = obj.external(y);
    let dxdy: Vec<f64> = obj
        .transforms()
        .iter()
        .zip(y)
        .map(|(t, &v)| t.dx_dy(v))
        .collect();
    let cov: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| dxdy[i] * cov_y[(i, j)] * dxdy[j]).collect())
        .collect();
    let sd: Vec<f64> = (0..n).map(|i| cov[i][i].max(0.0).sqrt()).collect();
    let correlation = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    if sd[i] > 0.0 && sd[j] > 0.0 {
                        cov[i][j] / (sd[i] * sd[j])
                    } else if i == j {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    let parameters: Vec<ParameterEstimate> = (0..n)
        .map(|i| {
            let p = &study.parameters[i];
            let t = &obj.transforms()[i];
            let sdy = cov_y[(i, i)].max(0.0).sqrt();
            let [lo, hi] = p.bounds;
            let ci = [
                t.to_external(y[i] - 1.96 * sdy).clamp(lo, hi),
                t.to_external(y[i] + 1.96 * sdy).clamp(lo, hi),
            ];
            let bound = match at_bound[i] {
                AtBound::Free => None,
                AtBound::Lower => Some("lower"),
                AtBound::Upper => Some("upper"),
            };
            ParameterEstimate {
                target: p.target.clone(),
                estimate: x[i],
                sd: sd[i],
                ci95: ci,
                at_bound: bound.is_some(),
                bound,
                bounds: p.bounds,
                start: p.start,
                sd_bounds_fixed: None,
            }
        })
        .collect();
    let law = study.setup.contact_law();
    let restitution = parameters
        .iter()
        .filter(|p| crate::calibrate::study::is_tsuji_alpha(&p.target))
        .filter_map(|p| {
            let e = beadfit_model::restitution::restitution(p.estimate, law).ok()?;
            let e_hi = beadfit_model::restitution::restitution(p.ci95[0], law).ok()?;
            let e_lo = beadfit_model::restitution::restitution(p.ci95[1], law).ok()?;
            Some(RestitutionEstimate {
                target: p.target.clone(),
                e,
                ci95: [e_lo, e_hi],
            })
        })
        .collect();
    let pred = obj
        .predict(&x)
        .unwrap_or_else(|_| vec![f64::NAN; obj.observations().len()]);
    let residuals: Vec<ResidualRow> = obj
        .observations()
        .iter()
        .zip(&pred)
        .enumerate()
        .map(|(row, (o, &f))| ResidualRow {
            recording: study.observations.recording_of(row).to_string(),
            kind: o.kind.as_str(),
            index: o.index,
            observed: o.value,
            sigma: o.sigma,
            fitted: f,
            residual: (f - o.value) / o.sigma,
        })
        .collect();
    // With correlated observations, the whitened residuals' sum of squares.
    let chi_square: f64 = obj.chi_square_of(&pred);
    let prior_chi_square = if study.spec.fit.prior_residuals {
        study
            .parameters
            .iter()
            .zip(&x)
            .filter_map(|(p, &v)| prior_residual(p.prior.spec(), v))
            .map(|r| r * r)
            .sum()
    } else {
        0.0
    };
    let free = at_bound.iter().filter(|a| **a == AtBound::Free).count() as i64;
    let mut dof = (residuals.len() as i64 - free) as f64;
    let mut parameters = parameters;
    let mut recordings = Vec::new();
    if let (Some(pr), Some(Ok(eval))) = (obj.per_recording(), obj.recordings_at(&x)) {
        recordings = recording_estimates(pr, &eval, &mut parameters);
        // Each recording's speed and (unknown, informed) phase are fitted too, each
        // taking the share of a degree of freedom its data, not its priors, determine.
        dof -= eval.fits.iter().map(|f| f.fitted_dof).sum::<f64>();
    }
    let restitution_at_speed = {
        let setup = obj.data_model().setup();
        if !restitution_depends_on_speed(setup) {
            Vec::new()
        } else {
            let speeds = report_speeds(
                recordings.iter().map(|r| r.striker_velocity).collect(),
                setup.spec().striker.velocity,
            );
            let k = study.n_setup_parameters();
            let sub: Vec<Vec<f64>> = cov[..k].iter().map(|r| r[..k].to_vec()).collect();
            speed_restitution(setup, &study.setup_targets(), &x[..k], &sub, &speeds)
        }
    };
    let (evals, failed) = obj.evaluations();
    let systematics = {
        // The covariance's parameters: the study's (the recordings' nuisances listed
        // after them have conditional sds only).
        let targets: Vec<String> = parameters
            .iter()
            .take(cov.len())
            .map(|p| p.target.clone())
            .collect();
        let flags: Vec<bool> = targets
            .iter()
            .map(|t| {
                study
                    .parameters
                    .iter()
                    .any(|p| p.target == *t && p.systematic)
            })
            .collect();
        systematic_shares(&targets, &flags, &cov)
    };
    FitReport {
        beadfit_version: beadfit_core::VERSION,
        study: study.name().to_string(),
        study_file: study.path.clone(),
        mode: study.spec.fit.mode,
        status,
        converged,
        any_at_bound: parameters.iter().any(|p| p.at_bound),
        parameters,
        systematics,
        covariance: cov,
        correlation,
        restitution,
        restitution_at_speed,
        chi_square,
        prior_chi_square,
        dof,
        reduced_chi_square: if dof > 0.0 {
            chi_square / dof
        } else {
            f64::NAN
        },
        chi_square_p_value: chi_square_p_value(chi_square, dof),
        residuals,
        forward_evaluations: evals,
        failed_evaluations: failed,
        iterations,
        wall_time_s: t0.elapsed().as_secs_f64(),
        settings: study.spec.fit.clone(),
        start_objectives: Vec::new(),
        recordings,
        marginal: None,
        bound_covariance: BoundCovariance::NoneAtBound,
    }
}

/// Every recording's speed and phase at its conditional mode (per-recording studies), and
/// each as a parameter row after the study's (`parameters`).
fn recording_estimates(
    pr: &crate::recordings::PerRecording,
    eval: &crate::recordings::Evaluation,
    parameters: &mut Vec<ParameterEstimate>,
) -> Vec<RecordingEstimate> {
    let mut recordings = Vec::new();
    let phase_window = pr.config().phase_window();
    for (plan, f) in pr.model().plans().iter().zip(&eval.fits) {
        let sd_v = f.covariance[0][0].max(0.0).sqrt();
        let sd_p = f.covariance[1][1].max(0.0).sqrt();
        recordings.push(RecordingEstimate {
            name: plan.name.clone(),
            striker_velocity: f.velocity,
            striker_velocity_sd: sd_v,
            frame_phase: f.phase,
            frame_phase_sd: sd_p,
            trigger_delay_s: f.trigger_delay,
            chi_square: f.residuals.iter().map(|r| r * r).sum(),
        });
        parameters.push(ParameterEstimate {
            target: format!("recording.{}.striker_velocity", plan.name),
            estimate: f.velocity,
            sd: sd_v,
            ci95: [f.velocity - 1.96 * sd_v, f.velocity + 1.96 * sd_v],
            at_bound: false,
            bound: None,
            bounds: [0.0, f64::INFINITY],
            start: f.velocity,
            sd_bounds_fixed: None,
        });
        if let Some([a, b]) = phase_window {
            parameters.push(ParameterEstimate {
                target: format!("recording.{}.frame_phase", plan.name),
                estimate: f.phase,
                sd: sd_p,
                ci95: [
                    (f.phase - 1.96 * sd_p).clamp(a, b),
                    (f.phase + 1.96 * sd_p).clamp(a, b),
                ],
                at_bound: false,
                bound: None,
                bounds: [a, b],
                start: 0.5 * (a + b),
                sd_bounds_fixed: None,
            });
        }
    }
    recordings
}

/// Writes DIR/fit.json and DIR/fit.csv (observed vs fitted), atomically.
pub fn write_fit_dir(dir: &Path, report: &FitReport) -> Result<(), FitError> {
    let out = AtomicDir::new(dir)?;
    write_fit_files(&out, report)?;
    out.commit()?;
    Ok(())
}

/// Writes fit.json and fit.csv into a folder under construction.
pub fn write_fit_files(out: &AtomicDir, report: &FitReport) -> Result<(), FitError> {
    write_json_atomic(&out.path("fit.json"), report)?;
    let mut csv = String::from("kind,index,observed,sigma,fitted,residual\n");
    for r in &report.residuals {
        csv.push_str(&format!(
            "{},{},{},{},{},{}\n",
            r.kind,
            r.index,
            beadfit_core::output::fmt_f64(r.observed),
            beadfit_core::output::fmt_f64(r.sigma),
            beadfit_core::output::fmt_f64(r.fitted),
            beadfit_core::output::fmt_f64(r.residual)
        ));
    }
    write_file_atomic(&out.path("fit.csv"), csv.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_study_start_beaten_by_another_start_is_flagged() {
        // The nylon case: the study's start stops at 116.4, the truth's basin has 83.6.
        let w = multistart_warnings(&[Some(116.4), Some(83.6), Some(83.62), None], 8);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("local minimum (objective 116.4)"), "{}", w[0]);
        assert!(w[0].contains("reached 83.6"), "{}", w[0]);
    }

    #[test]
    fn a_minimum_reached_by_one_start_only_is_flagged() {
        let w = multistart_warnings(&[Some(50.0), Some(10.0), Some(60.0)], 3);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w[1].contains("only 1 of 3 starts"), "{}", w[1]);
    }

    #[test]
    fn a_parameter_at_its_bound_is_named_with_what_it_does_to_the_others() {
        let estimate = |target: &str, bound: Option<&'static str>, sd: f64, fixed: Option<f64>| {
            super::ParameterEstimate {
                target: target.into(),
                estimate: 0.0,
                sd,
                ci95: [0.0, 0.0],
                at_bound: bound.is_some(),
                bound,
                bounds: [0.0, 40.0],
                start: 5.0,
                sd_bounds_fixed: fixed,
            }
        };
        let e = "material.nylon.youngs_modulus";
        let threshold = "recordings.trigger_force";
        let free = [
            estimate(e, None, 2.0, None),
            estimate(threshold, None, 1.0, None),
        ];
        assert!(super::bound_warnings(&free, BoundCovariance::NoneAtBound).is_empty());
        let pinned = [
            estimate(e, None, 2.0, Some(0.78)),
            estimate(threshold, Some("lower"), 1.0, None),
        ];
        let w = super::bound_warnings(&pinned, BoundCovariance::Added);
        assert_eq!(w.len(), 1);
        assert!(
            w[0].starts_with("recordings.trigger_force is at its lower bound 0e0"),
            "{}",
            w[0]
        );
        assert!(w[0].contains("one-sided"), "{}", w[0]);
        assert!(
            w[0].contains("material.nylon.youngs_modulus's sd would be 39 % of the reported one"),
            "{}",
            w[0]
        );
        let w = super::bound_warnings(&pinned, BoundCovariance::Dropped);
        assert!(
            w[0].contains("intervals of material.nylon.youngs_modulus hold only if"),
            "{}",
            w[0]
        );
        let upper = [estimate("damping.a.a.alpha", Some("upper"), 0.0, None)];
        assert!(
            super::bound_warnings(&upper, BoundCovariance::Dropped)[0].contains("upper bound 4e1")
        );
    }

    #[test]
    fn starts_agreeing_within_the_tolerance_give_no_warning() {
        // 0.05 apart at chi-square 30: the same minimum (tolerance 0.1).
        assert!(multistart_warnings(&[Some(30.05), Some(30.0), Some(30.02)], 3).is_empty());
        // 1e-4 relative at a large chi-square.
        assert!(multistart_warnings(&[Some(5000.4), Some(5000.0), Some(5000.1)], 3).is_empty());
        // One start, or none that succeeded: nothing to compare.
        assert!(multistart_warnings(&[Some(7.0)], 1).is_empty());
        assert!(multistart_warnings(&[None, None], 2).is_empty());
    }

    /// e(V) of a rate-dependent law with the delta method: the value is the collision's,
    /// it falls with speed, and its sd is the covariance's quadratic form in e's gradient
    /// (checked against a one-sided difference of a ten times smaller step, and doubled
    /// with the sds).
    #[test]
    fn speed_restitution_propagates_the_fit_s_covariance() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../data/setups/ptfe_chain_kuwabara_kono.toml"
        );
        let setup = beadfit_model::setup::Setup::from_path(path).unwrap();
        let targets = vec![
            "material.ptfe.youngs_modulus".to_string(),
            "damping.ptfe.ptfe.gamma".to_string(),
        ];
        let values = [856.4e6, 3.27e-5];
        let (se, sg, rho) = (0.4e6, 0.08e-6, -0.3);
        let cov = vec![vec![se * se, rho * se * sg], vec![rho * se * sg, sg * sg]];
        let speeds = [0.8, 1.8];
        let rows = speed_restitution(&setup, &targets, &values, &cov, &speeds);
        // Bead-bead and bead-wall contacts at each speed.
        assert_eq!(rows.len(), 4);
        let chain = beadfit_model::chain::Chain::from_setup(&setup).unwrap();
        let direct = beadfit_model::restitution::chain_restitution(&chain, 0.8).unwrap();
        assert_eq!(rows[0].e, direct[0].e);
        assert!(rows[0].e > rows[2].e, "e falls with the speed");
        // Independent gradient: one-sided steps of 0.01 sd.
        let e_at = |e: f64, g: f64| {
            let mut s = beadfit_model::forward::setup_with(&setup, &targets, &[e, g]).unwrap();
            s.set("striker.velocity", 0.8).unwrap();
            let c = beadfit_model::chain::Chain::from_setup(&s).unwrap();
            beadfit_model::restitution::chain_restitution(&c, 0.8).unwrap()[0].e
        };
        let e0 = e_at(values[0], values[1]);
        let ge = (e_at(values[0] + 0.01 * se, values[1]) - e0) / (0.01 * se);
        let gg = (e_at(values[0], values[1] + 0.01 * sg) - e0) / (0.01 * sg);
        let var = ge * ge * se * se + 2.0 * ge * gg * rho * se * sg + gg * gg * sg * sg;
        let sd = var.sqrt();
        println!("e(0.8) = {e0}, sd {} (independent {sd})", rows[0].sd);
        assert!(
            (rows[0].sd - sd).abs() < 0.02 * sd,
            "{} vs {sd}",
            rows[0].sd
        );
        assert!((rows[0].ci95[0] - (e0 - 1.96 * sd)).abs() < 0.05 * sd);
        let doubled: Vec<Vec<f64>> = cov
            .iter()
            .map(|r| r.iter().map(|c| 4.0 * c).collect())
            .collect();
        let wide = speed_restitution(&setup, &targets, &values, &doubled, &speeds);
        assert!((wide[0].sd / rows[0].sd - 2.0).abs() < 0.01);
        // A damping time at its bound 0 with the uncertainty the fit adds back there: the
        // step below 0 is refused by the setup, so the difference is one-sided (inwards),
        // and every speed still gets its e(V) and a positive sd.
        let at_zero = [856.4e6, 0.0];
        let rows = speed_restitution(&setup, &targets, &at_zero, &cov, &speeds);
        assert_eq!(rows.len(), 4);
        assert!(
            rows.iter().all(|r| r.sd > 0.0 && r.sd.is_finite()),
            "{rows:?}"
        );
    }
}
