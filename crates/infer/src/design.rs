//! Planning an experiment: the information one recording of the paper's protocol carries
//! about the shared parameters (docs/model.md, "The experiment's protocol").
//!
//! **Information of a recording.** A recording of interface `i` in a strike at speed `V`
//! whose first frame is exposed `phase` s after the trigger gives observations
//! `y = p(x, V, phase) + e`, `e ~ N(0, S R S)` (`S` the sigmas, `R` their correlations:
//! the per-recording likelihood of [`crate::recordings`]), with `x` the shared
//! parameters, `V` the strike's speed (measured with sd `speed_sd`) and `phase` known
//! with sd `phase_sd` (uniform over a frame: `dt / sqrt(12)`). With `J = L^-1 S^-1 dp/d(x, V, phase)`
//! (`L L^T = R`, the columns by central differences of the predictions; each one's
//! trigger delay recomputed, [`beadfit_model::protocol::SharedSolve::trigger_delay`]),
//! the Fisher information of `(x, V, phase)` is `J^T J` plus the nuisances' prior
//! precisions, and that about `x` with the recording's own speed and clock
//! marginalized is its Schur complement
//!
//! ```text
//! I_x = J_x^T J_x - J_x^T J_n (J_n^T J_n + P_n)^-1 J_n^T J_x,   P_n = diag(1/speed_sd^2, 1/phase_sd^2)
//! ```
//!
//! (Laplace approximation of the per-recording marginal likelihood with Gaussian
//! nuisance priors). Recordings are independent given `x`, so the information of a plan
//! is the sum over its recordings.
//!
//! **The phase window.** The fit marginalizes each phase over its window `[0, dt)`
//! exactly ([`crate::recordings::ln_normal_interval`]); a Gaussian of sd `dt / sqrt(12)`
//! is only its second moment. Where the speed and clock trade off against the modulus
//! (the striker-speed symmetry), the window's edges inform E, and the fit's sd of E lies
//! between this information's with no phase prior and with the Gaussian one (on the
//! twelve-bead polymer chain with speeds measured to 0.01 m/s: 1.32e7 and 6.85e6 Pa
//! against the fit's 9.76e6; alpha within 0.6 % of the fit's in both).
//!
//! No curvature describes the window: given `x` the data put each phase to a few per
//! cent of a frame, so at the truth the window's log probability is flat (its
//! curvature there is zero, and the information is the no-prior one), while a change
//! of E moves every phase until one meets an edge. The posterior is flat-topped, and
//! its width falls like `1 / n` with the recordings. The design's sds therefore come
//! from simulated experiments of the linearized model with the windows exact
//! ([`linear`]); on the twelve-bead chain its posterior sds agree with quadrature of
//! the marginal posterior to 1 % (E 6.54e6 against 6.57e6 Pa; test
//! `the_information_of_recordings_gives_the_fit_s_covariance`). The Gaussian window
//! (`phase_sd = dt / sqrt(12)`) is close to it there (6.85e6) and ranks candidates in
//! the plan's search ([`plan`]).

use beadfit_core::dataset::{Observations, Whitener};
use beadfit_model::forward::ForwardError;
use beadfit_model::protocol::RecordingsModel;
use nalgebra::DMatrix;

/// The nuisances of one recording and what is known of them beforehand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Strike {
    /// The strike's speed, m/s.
    pub speed: f64,
    /// The sd of its measurement (or of its prior), m/s.
    pub speed_sd: f64,
    /// The force on the sensor contact that triggers the camera, N.
    pub trigger_force: f64,
    /// The delay of the first frame after the trigger, s (in `[0, dt)`).
    pub phase: f64,
    /// The sd of what is known of the phase beforehand, s: `dt / sqrt(12)` for a phase
    /// uniform over a frame ([`Strike::uniform_phase_sd`]), infinite for none.
    pub phase_sd: f64,
}

impl Strike {
    /// The sd `dt / sqrt(12)` of a phase uniform over a frame of `dt` s.
    pub fn uniform_phase_sd(dt: f64) -> f64 {
        dt / 12f64.sqrt()
    }
}

/// Relative step of the central differences in the shared parameters (absolute at a
/// parameter at zero).
pub const PARAMETER_STEP: f64 = 1e-4;
/// Relative step of the central differences in the speed.
pub const SPEED_STEP: f64 = 1e-5;
/// Step of the central differences in the phase, in frames.
pub const PHASE_STEP: f64 = 1e-3;

/// The whitened sensitivities of recording `plan` of `model` in `strike` at `x`: rows
/// `L^-1 S^-1 dp/d(x, V, phase)` (module docs), `np + 2` columns, by central differences
/// (each prediction with its own trigger delay; the strike's `speed_sd` and `phase_sd`
/// are not used).
///
/// # Errors
/// The forward model's, for a parameter point or strike it cannot simulate or predict.
pub fn recording_jacobian(
    model: &RecordingsModel,
    observations: &Observations,
    x: &[f64],
    plan: usize,
    strike: &Strike,
) -> Result<DMatrix<f64>, ForwardError> {
    let solves = shared_solves(model, x)?;
    recording_jacobian_with(model, observations, &solves, plan, strike)
}

/// The shared solves a recording's sensitivities need: at `x` and at `x` with each
/// coordinate moved up and down by [`PARAMETER_STEP`] (relative), with the steps.
#[derive(Debug)]
pub struct SharedSolves {
    at: beadfit_model::protocol::SharedSolve,
    moved: Vec<(
        beadfit_model::protocol::SharedSolve,
        beadfit_model::protocol::SharedSolve,
        f64,
    )>,
}

/// The [`SharedSolves`] of `model` at `x`: `2 len(x) + 1` solves, reused by every
/// recording.
///
/// # Errors
/// The forward model's, for a point it cannot simulate.
pub fn shared_solves(model: &RecordingsModel, x: &[f64]) -> Result<SharedSolves, ForwardError> {
    let mut moved = Vec::with_capacity(x.len());
    for j in 0..x.len() {
        // Relative, or absolute at a parameter at zero.
        let step = PARAMETER_STEP * if x[j] != 0.0 { x[j].abs() } else { 1.0 };
        let (mut up, mut down) = (x.to_vec(), x.to_vec());
        up[j] += step;
        down[j] -= step;
        moved.push((model.solve(&up)?, model.solve(&down)?, step));
    }
    Ok(SharedSolves {
        at: model.solve(x)?,
        moved,
    })
}

/// [`recording_jacobian`] from solves made once ([`shared_solves`]).
///
/// # Errors
/// The forward model's, for a strike it cannot predict.
pub fn recording_jacobian_with(
    model: &RecordingsModel,
    observations: &Observations,
    solves: &SharedSolves,
    plan: usize,
    strike: &Strike,
) -> Result<DMatrix<f64>, ForwardError> {
    let plan = &model.plans()[plan];
    let rows = &plan.rows;
    let sigmas: Vec<f64> = rows
        .iter()
        .map(|&r| observations.as_slice()[r].sigma)
        .collect();
    let whitener = Whitener::new(observations, rows);
    let dt = model.frame_interval();
    let predict = |solve: &beadfit_model::protocol::SharedSolve,
                   speed: f64,
                   phase: f64|
     -> Result<Vec<f64>, ForwardError> {
        let origin = solve.trigger_delay(speed, strike.trigger_force)? + phase;
        solve.predict(plan, speed, origin)
    };
    // A central difference of the predictions, standardized and whitened.
    let column = |up: Vec<f64>, down: Vec<f64>, step: f64| -> Vec<f64> {
        let mut c: Vec<f64> = up
            .iter()
            .zip(&down)
            .zip(&sigmas)
            .map(|((u, d), s)| (u - d) / (2.0 * step) / s)
            .collect();
        whitener.whiten(&mut c);
        c
    };
    let np = solves.moved.len();
    let mut columns = Vec::with_capacity(np + 2);
    for (up, down, step) in &solves.moved {
        let pu = predict(up, strike.speed, strike.phase)?;
        let pd = predict(down, strike.speed, strike.phase)?;
        columns.push(column(pu, pd, *step));
    }
    let solve = &solves.at;
    let dv = SPEED_STEP * strike.speed;
    columns.push(column(
        predict(solve, strike.speed + dv, strike.phase)?,
        predict(solve, strike.speed - dv, strike.phase)?,
        dv,
    ));
    let dp = PHASE_STEP * dt;
    columns.push(column(
        predict(solve, strike.speed, strike.phase + dp)?,
        predict(solve, strike.speed, strike.phase - dp)?,
        dp,
    ));
    let n = rows.len();
    Ok(DMatrix::from_fn(n, np + 2, |r, c| columns[c][r]))
}

/// The information about the shared parameters `x` (the targets of `model`, in their
/// units) of recording `plan` of `model` (whose rows in `observations` give the sigmas
/// and correlations) in `strike`, its speed and clock marginalized with Gaussian priors
/// of sds `strike.speed_sd` and `strike.phase_sd` (module docs).
///
/// # Errors
/// The forward model's, for a parameter point or strike it cannot simulate or predict.
pub fn recording_information(
    model: &RecordingsModel,
    observations: &Observations,
    x: &[f64],
    plan: usize,
    strike: &Strike,
) -> Result<DMatrix<f64>, ForwardError> {
    let j = recording_jacobian(model, observations, x, plan, strike)?;
    Ok(conditional_information(
        &(j.transpose() * &j),
        x.len(),
        strike.speed_sd.powi(-2),
        strike.phase_sd.powi(-2),
    ))
}

/// The information about the first `np` coordinates of `full` (`J^T J` of a recording,
/// its last two coordinates the speed and the phase) with the speed and phase
/// marginalized under Gaussian priors of precisions `speed_precision` and
/// `phase_precision` (an infinite phase precision: the phase known): the Schur
/// complement of the module docs.
pub fn conditional_information(
    full: &DMatrix<f64>,
    np: usize,
    speed_precision: f64,
    phase_precision: f64,
) -> DMatrix<f64> {
    if phase_precision.is_infinite() {
        let kept = full.view((0, 0), (np + 1, np + 1)).into_owned();
        let mut kept = kept;
        kept[(np, np)] += speed_precision;
        return marginal_information(&kept, np);
    }
    let mut f = full.clone();
    f[(np, np)] += speed_precision;
    f[(np + 1, np + 1)] += phase_precision;
    marginal_information(&f, np)
}

/// The Schur complement of the last block of `full` (the first `np` coordinates' share
/// with the others marginalized): `A - B D^-1 B^T`.
pub fn marginal_information(full: &DMatrix<f64>, np: usize) -> DMatrix<f64> {
    let m = full.nrows() - np;
    let a = full.view((0, 0), (np, np)).into_owned();
    let b = full.view((0, np), (np, m)).into_owned();
    let d = full.view((np, np), (m, m)).into_owned();
    match d.clone().cholesky() {
        Some(ch) => a - &b * ch.solve(&b.transpose()),
        // A singular nuisance block (no prior on a nuisance the data do not see): its
        // pseudo-inverse, the marginalization over the directions the data inform.
        None => match d.pseudo_inverse(1e-12) {
            Ok(pinv) => a - &b * pinv * b.transpose(),
            Err(_) => a,
        },
    }
}

pub mod linear;
pub mod plan;
