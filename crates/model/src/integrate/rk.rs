//! Embedded explicit Runge-Kutta pairs with error control and dense output.
//!
//! The mechanical system is integrated as the first-order system `y = [u, v, D, z]`,
//! `y' = [v, M^-1 F(u, v, z), P_diss, g(u, v, z)]`, so the dissipated energy `D` is
//! integrated to the same accuracy as the motion (docs/model.md, "Energy bookkeeping"); `z` is
//! the system's internal state, if any ([`MechanicalSystem::internal_dof`]: the relaxing
//! part of a viscoelastic contact law), error-controlled on its own scale.
//!
//! Error control (Hairer, Nørsett & Wanner, *Solving ODEs I*, II.4): component weights
//! `sc_i = atol * scale_i + rtol * max(|y_i|, |y_new_i|)`, where `scale_i` is the system's
//! length scale for displacements, velocity scale for velocities and energy scale for `D`
//! ([`Scales`]), so `atol` is dimensionless. The error is measured in the **max norm** over
//! components, not Hairer's RMS norm: a solitary wave's error sits at a handful of
//! contacts, and an RMS over the whole chain would dilute it by about sqrt(2N + 1). Step update
//! `h_new = h * clamp(0.9 * err^(-1/(q+1)), 0.2, 10)` with `q` the order of the embedded
//! estimate; no growth right after a rejection.

// The coefficient tables are quoted with all the digits of `dop853.f`.
#![allow(clippy::excessive_precision)]

use super::{
    IntegrateError, Integrator, IntegratorStats, MechanicalSystem, Observer, Problem, Scales,
};
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;

/// Settings of the adaptive Runge-Kutta integrators.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RkSettings {
    /// Relative tolerance. Default 1e-10 (energy balance better than 1e-8 on the steel
    /// reference chain).
    pub rtol: f64,
    /// Absolute tolerance, relative to the system's scales (dimensionless). Default 1e-10.
    pub atol: f64,
    /// First step, s; default (`None`): 1e-3 of the system's time scale.
    pub initial_step: Option<f64>,
    /// Largest step, s; default (`None`): unlimited.
    pub max_step: Option<f64>,
    /// Maximum number of steps (accepted + rejected). Default 10,000,000.
    pub max_steps: u64,
    /// How output samples between steps are computed. Default: the method's own dense
    /// output ([`DenseOutput::Method`]).
    pub dense_output: DenseOutput,
}

/// Dense output of the adaptive integrators: how the state at an output time inside a
/// step is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DenseOutput {
    /// The method's continuous extension (DOP853: 7th order, 3 extra force evaluations
    /// per step with output; Dopri5: Shampine's 4th order, free). Default.
    #[default]
    Method,
    /// Hermite interpolation from the step's end points, no extra force evaluations:
    /// quintic in the displacements (u, u' = v, u'' = a at both ends; error O(h^6)),
    /// cubic in the velocities (v, a) and in the dissipated energy (D, P_diss)
    /// (Hairer, Nørsett & Wanner, *Solving ODEs I*, II.6, "Hermite interpolation").
    /// For the forward model, which reads only displacements at the camera rate.
    Hermite,
}

impl Default for RkSettings {
    fn default() -> Self {
        RkSettings {
            rtol: 1e-10,
            atol: 1e-10,
            initial_step: None,
            max_step: None,
            max_steps: 10_000_000,
            dense_output: DenseOutput::Method,
        }
    }
}

/// The step limits of one adaptive integration ([`RkSettings::step_bounds`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StepBounds {
    /// First step, s: `initial_step`, else 1e-3 of the system's time scale, at most
    /// `max_step` and the run's length.
    pub(crate) first: f64,
    /// Largest step, s (`max_step`, else unlimited).
    pub(crate) max: f64,
    /// Smallest step before the run fails: 1e-14 of the larger of the time scale and
    /// 1e-6 of the run's length.
    pub(crate) min: f64,
}

impl RkSettings {
    /// The step limits of a run of length `t_end` on a system of time scale `time_scale`
    /// (the same for every adaptive method).
    pub(crate) fn step_bounds(&self, time_scale: f64, t_end: f64) -> StepBounds {
        let max = self.max_step.unwrap_or(f64::INFINITY);
        StepBounds {
            first: self
                .initial_step
                .unwrap_or(1e-3 * time_scale)
                .min(max)
                .min(t_end),
            max,
            min: 1e-14 * time_scale.max(t_end * 1e-6),
        }
    }

    /// Checks the settings; returns (key, value, reason) on error.
    pub fn validate(&self) -> Result<(), (String, String, String)> {
        let pos = |k: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err((
                    k.to_string(),
                    format!("{x:e}"),
                    "must be a finite number > 0".to_string(),
                ))
            }
        };
        pos("rtol", self.rtol)?;
        pos("atol", self.atol)?;
        if let Some(h) = self.initial_step {
            pos("initial_step", h)?;
        }
        if let Some(h) = self.max_step {
            pos("max_step", h)?;
        }
        if self.max_steps == 0 {
            return Err(("max_steps".into(), "0".into(), "must be >= 1".into()));
        }
        Ok(())
    }
}

/// The method-specific part of an embedded pair: stages, error estimate, dense output.
trait Method {
    const NAME: &'static str;
    /// Number of stage slots (including FSAL and dense-output stages).
    const SLOTS: usize;
    /// Slot holding f(t + h, y_new) after `attempt` (first-same-as-last).
    const FSAL: usize;
    /// Evaluations per attempted step (excluding the FSAL reuse).
    const EVALS_PER_STEP: u64;
    /// Extra evaluations to build the dense output of a step.
    const EVALS_DENSE: u64;
    /// Order q of the error estimator (step exponent 1/(q+1)).
    const ERROR_ORDER: f64;
    /// Number of dense-output coefficient vectors.
    const DENSE_VECS: usize;

    /// From k[0] = f(t, y): fills the other stages and y_new, k[FSAL] = f(t+h, y_new), and
    /// returns the scaled error norm.
    fn attempt<S: MechanicalSystem>(ws: &mut Workspace, sys: &S, t: f64, h: f64) -> f64;
    /// Builds the dense-output coefficients of the step just accepted (y -> y_new).
    fn dense_prepare<S: MechanicalSystem>(ws: &mut Workspace, sys: &S, t: f64, h: f64);
    /// Evaluates the dense output at theta in [0, 1] into the active components of `out`
    /// (the others stay at their initial values).
    fn dense_eval(ws: &Workspace, theta: f64, out: &mut [f64]);
}

/// Preallocated buffers: nothing is allocated per step.
struct Workspace {
    n: usize,
    dim: usize,
    y: Vec<f64>,
    y_new: Vec<f64>,
    tmp: Vec<f64>,
    /// Stage derivatives, slot-major: k[s * dim + i].
    k: Vec<f64>,
    /// Dense-output coefficients, vector-major.
    dense: Vec<f64>,
    /// Error-estimate buffers.
    err_a: Vec<f64>,
    err_b: Vec<f64>,
    /// Absolute tolerance per component (atol * scale).
    atol: Vec<f64>,
    rtol: f64,
    /// Active degrees of freedom (see `MechanicalSystem::active_dof`): only components
    /// `u[..m]`, `v[..m]`, `D` and `z` change.
    m: usize,
    /// Internal state variables (all integrated, whatever the window).
    nz: usize,
    /// Whether the dense output computes velocities ([`Observer::needs_velocities`]).
    dense_velocities: bool,
}

impl Workspace {
    fn new(
        n: usize,
        nz: usize,
        slots: usize,
        dense_vecs: usize,
        scales: Scales,
        internal_scale: f64,
        s: &RkSettings,
    ) -> Self {
        let dim = 2 * n + 1 + nz;
        let mut atol = vec![s.atol * scales.length; dim];
        for x in &mut atol[n..2 * n] {
            *x = s.atol * scales.velocity;
        }
        atol[2 * n] = s.atol * scales.energy;
        for x in &mut atol[2 * n + 1..] {
            *x = s.atol * internal_scale;
        }
        Workspace {
            n,
            dim,
            y: vec![0.0; dim],
            y_new: vec![0.0; dim],
            tmp: vec![0.0; dim],
            k: vec![0.0; slots * dim],
            dense: vec![0.0; dense_vecs * dim],
            err_a: vec![0.0; dim],
            err_b: vec![0.0; dim],
            atol,
            rtol: s.rtol,
            m: n,
            nz,
            dense_velocities: true,
        }
    }

    /// The components that change: `u[..m]`, `v[..m]`, `D` and all of `z`.
    #[inline]
    fn active_ranges(&self) -> [std::ops::Range<usize>; 3] {
        let (n, m) = (self.n, self.m);
        [0..m, n..n + m, 2 * n..2 * n + 1 + self.nz]
    }

    /// The components the dense output computes: [`Workspace::active_ranges`] without the
    /// velocities for an observer that does not read them.
    #[inline]
    fn dense_ranges(&self) -> [std::ops::Range<usize>; 3] {
        let mut r = self.active_ranges();
        if !self.dense_velocities {
            r[1] = self.n..self.n;
        }
        r
    }

    /// dy = f(t, y) for y = [u, v, D, z], on the active window `m` (the other components
    /// of dy are left at zero).
    #[inline]
    fn rhs<S: MechanicalSystem>(sys: &S, n: usize, m: usize, t: f64, y: &[f64], dy: &mut [f64]) {
        let (du, rest) = dy.split_at_mut(n);
        let (dv, rest) = rest.split_at_mut(n);
        let (dd, dz) = rest.split_at_mut(1);
        du[..m].copy_from_slice(&y[n..n + m]);
        dd[0] = if dz.is_empty() {
            sys.accelerations_active(t, &y[..n], &y[n..2 * n], dv, m)
        } else {
            sys.accelerations_internal(t, &y[..n], &y[n..2 * n], &y[2 * n + 1..], dv, dz, m)
        };
    }

    /// tmp = y + h * sum_j a[j] k[j]; then k[slot] = f(t + c h, tmp). The stage's
    /// velocities are written straight into `k[slot]`'s displacement derivatives, which
    /// they are (`u' = v`), and read from there by the force evaluation: `tmp`'s
    /// velocities are not written. The same values as [`Workspace::rhs`] on a full `tmp`,
    /// without copying the velocities once per stage. Beyond the window `k[slot]` holds
    /// zeros (the window only grows), the velocities of beads at rest.
    #[inline]
    fn stage<S: MechanicalSystem>(&mut self, sys: &S, t: f64, h: f64, a: &[f64], slot: usize) {
        let w = Weights::new(a, h);
        let (n, m, dim) = (self.n, self.m, self.dim);
        let [ru, rv, rz] = self.active_ranges();
        for r in [ru, rz] {
            lincomb(&mut self.tmp, Some(&self.y), &self.k, dim, r, w.as_slice());
        }
        let (before, after) = self.k.split_at_mut(slot * dim);
        let out = &mut after[..dim];
        lincomb_to(out, 0, Some(&self.y), before, dim, rv, w.as_slice());
        let (v, rest) = out.split_at_mut(n);
        let (dv, rest) = rest.split_at_mut(n);
        let (dd, dz) = rest.split_at_mut(1);
        let u = &self.tmp[..n];
        dd[0] = if dz.is_empty() {
            sys.accelerations_active(t, u, v, dv, m)
        } else {
            sys.accelerations_internal(t, u, v, &self.tmp[2 * n + 1..], dv, dz, m)
        };
    }

    /// y_new = y + h * sum_j b[j] k[j].
    #[inline]
    fn combine_into_new(&mut self, h: f64, b: &[f64]) {
        let w = Weights::new(b, h);
        for r in self.active_ranges() {
            lincomb(
                &mut self.y_new,
                Some(&self.y),
                &self.k,
                self.dim,
                r,
                w.as_slice(),
            );
        }
    }

    /// Error estimates `err_a = sum_j ea[j] k[j]` and `err_b = sum_j eb[j] k[j]` scaled by the
    /// error weights: returns (max_i (err_a_i / sc_i)^2, max_i (err_b_i / sc_i)^2), the max
    /// norm (see the module docs). `eb` may be empty.
    #[inline]
    fn weighted_sq(&mut self, ea: &[f64], eb: &[f64]) -> (f64, f64) {
        let (wa, wb) = (Weights::new(ea, 1.0), Weights::new(eb, 1.0));
        let (mut acc_a, mut acc_b) = (0.0f64, 0.0f64);
        for r in self.active_ranges() {
            lincomb(
                &mut self.err_a,
                None,
                &self.k,
                self.dim,
                r.clone(),
                wa.as_slice(),
            );
            lincomb(
                &mut self.err_b,
                None,
                &self.k,
                self.dim,
                r.clone(),
                wb.as_slice(),
            );
            let (buf_a, buf_b) = (&self.err_a[r.clone()], &self.err_b[r.clone()]);
            let (y, yn, at) = (
                &self.y[r.clone()],
                &self.y_new[r.clone()],
                &self.atol[r.clone()],
            );
            for i in 0..buf_a.len() {
                let inv = 1.0 / (at[i] + self.rtol * y[i].abs().max(yn[i].abs()));
                let (ra, rb) = (buf_a[i] * inv, buf_b[i] * inv);
                acc_a = acc_a.max(ra * ra);
                acc_b = acc_b.max(rb * rb);
            }
        }
        (acc_a, acc_b)
    }
}

/// The nonzero weights `h * a[j]` of a linear combination of stages, as (slot, weight).
struct Weights {
    w: [(usize, f64); 16],
    len: usize,
}

impl Weights {
    #[inline]
    fn new(a: &[f64], h: f64) -> Self {
        let mut w = [(0, 0.0); 16];
        let mut len = 0;
        for (j, &aj) in a.iter().enumerate() {
            if aj != 0.0 {
                w[len] = (j, h * aj);
                len += 1;
            }
        }
        Weights { w, len }
    }

    #[inline]
    fn as_slice(&self) -> &[(usize, f64)] {
        &self.w[..self.len]
    }
}

/// Lanes of [`lincomb`]'s blocks: four AVX2 registers, so that four sums run side by side
/// (one register's sum waits on its previous addition; with 8 lanes, two registers, the
/// PTFE chain's forward solve took about 6 % longer).
const LANES: usize = 16;

/// `out[i] = base[i] + sum_(j, c) c * k[j * dim + i]` over `range` (`base` zero if `None`),
/// the terms added in the order of `w` (so the result is that of one `axpy` per stage).
/// Works in blocks of [`LANES`] components held in registers: one pass over `out` instead
/// of one per stage, and fixed-length inner loops the compiler vectorizes without bounds
/// checks.
///
/// On x86-64 CPUs with AVX2 (detected at run time) the same code runs compiled for AVX2
/// ([`lincomb_avx2`]): 4-lane vectors, no FMA, so every value is the same IEEE product
/// and sum as in the baseline (SSE2) build.
#[inline]
fn lincomb(
    out: &mut [f64],
    base: Option<&[f64]>,
    k: &[f64],
    dim: usize,
    range: std::ops::Range<usize>,
    w: &[(usize, f64)],
) {
    let start = range.start;
    lincomb_to(out, start, base, k, dim, range, w)
}

/// [`lincomb`] into `out[out_start..]` instead of `out[range]`: component `i` of `range`
/// goes to `out[out_start + i - range.start]` (`base` and `k` are indexed by `i`). `k`
/// holds at least the slots `w` names.
#[inline]
fn lincomb_to(
    out: &mut [f64],
    out_start: usize,
    base: Option<&[f64]>,
    k: &[f64],
    dim: usize,
    range: std::ops::Range<usize>,
    w: &[(usize, f64)],
) {
    avx2_or_baseline!(
        lincomb_avx2(out, out_start, base, k, dim, range, w),
        lincomb_kernel(out, out_start, base, k, dim, range, w),
    )
}

/// [`lincomb_kernel`] compiled for AVX2 (see [`lincomb`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lincomb_avx2(
    out: &mut [f64],
    out_start: usize,
    base: Option<&[f64]>,
    k: &[f64],
    dim: usize,
    range: std::ops::Range<usize>,
    w: &[(usize, f64)],
) {
    lincomb_kernel(out, out_start, base, k, dim, range, w)
}

/// The body of [`lincomb_to`].
#[inline(always)]
fn lincomb_kernel(
    out: &mut [f64],
    out_start: usize,
    base: Option<&[f64]>,
    k: &[f64],
    dim: usize,
    range: std::ops::Range<usize>,
    w: &[(usize, f64)],
) {
    let len = range.end - range.start;
    let out = &mut out[out_start..out_start + len];
    let base = base.map(|b| &b[range.clone()]);
    let mut i = 0;
    while i + LANES <= len {
        lincomb_block(out, base, k, dim, range.start, i, w);
        i += LANES;
    }
    if i < len && len >= LANES {
        // The last partial block: recompute a full block ending at the range's end (the
        // overlap gets the same values again; `out` and `base` are different buffers).
        lincomb_block(out, base, k, dim, range.start, len - LANES, w);
        return;
    }
    for i in i..len {
        let mut acc = base.map_or(0.0, |b| b[i]);
        for &(j, c) in w {
            acc += c * k[j * dim + range.start + i];
        }
        out[i] = acc;
    }
}

/// One block of [`lincomb_kernel`]: components `i..i + LANES` of the range starting at
/// `start` (`out` and `base` sliced to the range, `k` not).
#[inline(always)]
fn lincomb_block(
    out: &mut [f64],
    base: Option<&[f64]>,
    k: &[f64],
    dim: usize,
    start: usize,
    i: usize,
    w: &[(usize, f64)],
) {
    let mut acc = [0.0; LANES];
    if let Some(b) = base {
        acc.copy_from_slice(&b[i..i + LANES]);
    }
    for &(j, c) in w {
        let at = j * dim + start + i;
        let kj: &[f64; LANES] = k[at..at + LANES].try_into().expect("a block of LANES");
        for l in 0..LANES {
            acc[l] += c * kj[l];
        }
    }
    out[i..i + LANES].copy_from_slice(&acc);
}

/// [`DenseOutput::Hermite`] at `theta` of the step `y -> y_new` of length `h`, from the
/// derivatives `k[0] = f(t, y)` and `k[fsal] = f(t + h, y_new)`, into the active
/// components of `out`. Displacements: quintic Hermite from (u, v, a) at both ends;
/// velocities, D and the internal state: cubic Hermite from values and derivatives at
/// both ends.
fn hermite_eval(ws: &Workspace, fsal: usize, theta: f64, h: f64, out: &mut [f64]) {
    let (n, dim, m) = (ws.n, ws.dim, ws.m);
    let t = theta;
    let (t2, t3) = (t * t, t * t * t);
    let (t4, t5) = (t3 * t, t3 * t2);
    // Quintic Hermite basis on [0, 1].
    let q0 = 1.0 - 10.0 * t3 + 15.0 * t4 - 6.0 * t5;
    let q1 = (t - 6.0 * t3 + 8.0 * t4 - 3.0 * t5) * h;
    let q2 = 0.5 * (t2 - 3.0 * t3 + 3.0 * t4 - t5) * h * h;
    let q3 = 10.0 * t3 - 15.0 * t4 + 6.0 * t5;
    let q4 = (-4.0 * t3 + 7.0 * t4 - 3.0 * t5) * h;
    let q5 = 0.5 * (t3 - 2.0 * t4 + t5) * h * h;
    // Cubic Hermite basis.
    let c0 = 2.0 * t3 - 3.0 * t2 + 1.0;
    let c1 = (t3 - 2.0 * t2 + t) * h;
    let c2 = -2.0 * t3 + 3.0 * t2;
    let c3 = (t3 - t2) * h;
    let (y, y1) = (&ws.y, &ws.y_new);
    let (k0, k1) = (&ws.k[..dim], &ws.k[fsal * dim..(fsal + 1) * dim]);
    for i in 0..m {
        // u' = v is k[.][i], u'' = a is k[.][n + i].
        out[i] = q0 * y[i] + q1 * k0[i] + q2 * k0[n + i] + q3 * y1[i] + q4 * k1[i] + q5 * k1[n + i];
    }
    if ws.dense_velocities {
        for i in n..n + m {
            out[i] = c0 * y[i] + c1 * k0[i] + c2 * y1[i] + c3 * k1[i];
        }
    }
    for d in 2 * n..dim {
        out[d] = c0 * y[d] + c1 * k0[d] + c2 * y1[d] + c3 * k1[d];
    }
}

/// Runs an embedded pair over a problem.
fn drive<M: Method, S: MechanicalSystem, O: Observer>(
    settings: &RkSettings,
    sys: &S,
    p: &Problem,
    obs: &mut O,
) -> Result<IntegratorStats, IntegrateError> {
    let n = sys.dof();
    let nz = sys.internal_dof();
    p.check(n)?;
    if !(p.z0.is_empty() || p.z0.len() == nz) {
        return Err(IntegrateError::InvalidRequest(format!(
            "internal state of length {} does not match the system's {nz}",
            p.z0.len()
        )));
    }
    settings
        .validate()
        .map_err(|(k, v, r)| IntegrateError::InvalidRequest(format!("{k} = {v}: {r}")))?;
    let scales = sys.scales();
    let mut ws = Workspace::new(
        n,
        nz,
        M::SLOTS,
        M::DENSE_VECS,
        scales,
        sys.internal_scale(),
        settings,
    );
    ws.y[..n].copy_from_slice(p.u0);
    ws.y[n..2 * n].copy_from_slice(p.v0);
    ws.y[2 * n] = 0.0;
    if !p.z0.is_empty() {
        ws.y[2 * n + 1..].copy_from_slice(p.z0);
    }
    // Components outside the active window never change: y, y_new and out hold their
    // initial values there, and only the window is copied or evaluated below.
    ws.y_new.copy_from_slice(&ws.y);
    let mut stats = IntegratorStats::default();
    let n_samples = p.n_samples();
    let mut out = ws.y.clone();
    ws.dense_velocities = obs.needs_velocities();
    if !ws.dense_velocities {
        // Velocities the dense output does not compute: never a stale value.
        out[n..2 * n].fill(f64::NAN);
    }

    // Sample 0: the initial state.
    stats.samples = 1;
    let active0 = sys.active_dof(p.u0, p.v0, 1);
    if let ControlFlow::Break(()) =
        obs.sample_internal(0.0, p.u0, p.v0, &ws.y[2 * n + 1..], 0.0, active0)
    {
        stats.stopped_early = true;
        return Ok(stats);
    }
    let mut next_sample = 1usize;
    if next_sample >= n_samples {
        return Ok(stats);
    }

    let StepBounds {
        first: mut h,
        max: max_step,
        min: h_min,
    } = settings.step_bounds(scales.time, p.t_end);
    let mut t = 0.0;
    {
        let dim = ws.dim;
        ws.m = sys.active_dof(&ws.y[..n], &ws.y[n..2 * n], 1);
        let (k0, _) = ws.k.split_at_mut(dim);
        Workspace::rhs(sys, n, ws.m, t, &ws.y, k0);
    }
    stats.rhs_evaluations += 1;
    let mut just_rejected = false;
    let exponent = -1.0 / (M::ERROR_ORDER + 1.0);

    while t < p.t_end {
        if stats.steps + stats.rejected_steps >= settings.max_steps {
            return Err(IntegrateError::TooManySteps {
                max_steps: settings.max_steps,
                time: t,
            });
        }
        ws.m = sys.active_dof(&ws.y[..n], &ws.y[n..2 * n], ws.m);
        let last = t + h >= p.t_end * (1.0 - 1e-14);
        if last {
            h = p.t_end - t;
        }
        let err = M::attempt(&mut ws, sys, t, h);
        stats.rhs_evaluations += M::EVALS_PER_STEP;
        if !err.is_finite() {
            // Non-finite trial state: shrink hard; fail if the step is already tiny.
            stats.rejected_steps += 1;
            h *= 0.1;
            just_rejected = true;
            if h < h_min {
                return Err(IntegrateError::NonFinite { time: t });
            }
            continue;
        }
        if err <= 1.0 {
            let t_new = if last { p.t_end } else { t + h };
            stats.steps += 1;
            // Emit the samples inside (t, t_new].
            let mut dense_ready = false;
            while next_sample < n_samples {
                let ts = p.sample_time(next_sample).min(p.t_end);
                if ts > t_new * (1.0 + 1e-14) {
                    break;
                }
                let theta = ((ts - t) / h).clamp(0.0, 1.0);
                if settings.dense_output == DenseOutput::Hermite {
                    hermite_eval(&ws, M::FSAL, theta, h, &mut out);
                } else {
                    if !dense_ready {
                        M::dense_prepare(&mut ws, sys, t, h);
                        stats.rhs_evaluations += M::EVALS_DENSE;
                        dense_ready = true;
                    }
                    M::dense_eval(&ws, theta, &mut out);
                }
                stats.samples += 1;
                next_sample += 1;
                if let ControlFlow::Break(()) = obs.sample_internal(
                    ts,
                    &out[..n],
                    &out[n..2 * n],
                    &out[2 * n + 1..],
                    out[2 * n],
                    ws.m,
                ) {
                    stats.stopped_early = true;
                    return Ok(stats);
                }
            }
            // Accept: y <- y_new, k0 <- k[FSAL].
            std::mem::swap(&mut ws.y, &mut ws.y_new);
            let dim = ws.dim;
            let mut finite = true;
            for r in ws.active_ranges() {
                ws.k.copy_within(M::FSAL * dim + r.start..M::FSAL * dim + r.end, r.start);
                finite &= ws.y[r].iter().all(|x| x.is_finite());
            }
            if !finite {
                return Err(IntegrateError::NonFinite { time: t_new });
            }
            t = t_new;
            let mut factor = if err == 0.0 {
                10.0
            } else {
                (0.9 * err.powf(exponent)).clamp(0.2, 10.0)
            };
            if just_rejected {
                factor = factor.min(1.0);
            }
            just_rejected = false;
            h = (h * factor).min(max_step);
        } else {
            stats.rejected_steps += 1;
            h *= (0.9 * err.powf(exponent)).clamp(0.2, 1.0);
            just_rejected = true;
            if h < h_min {
                return Err(IntegrateError::StepSizeTooSmall { time: t, step: h });
            }
        }
    }
    Ok(stats)
}

// ---------------------------------------------------------------------------------------
// Dormand-Prince 5(4)
// ---------------------------------------------------------------------------------------

/// Dormand & Prince (1980) 5(4) pair, FSAL, with Shampine's 4th-order dense output
/// (Hairer et al., *Solving ODEs I*, table II.5.2 and eq. II.6.12; `dopri5.f`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Dopri5 {
    /// Settings.
    pub settings: RkSettings,
}

impl Dopri5 {
    /// A Dopri5 integrator with the given settings.
    pub fn new(settings: RkSettings) -> Self {
        Dopri5 { settings }
    }
}

const DP5_C: [f64; 7] = [0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];
const DP5_A: [[f64; 6]; 7] = [
    [0.0; 6],
    [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// b - b_hat (5th minus 4th order weights), 7 stages.
const DP5_E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];
/// Shampine's dense-output weights (`dopri5.f`, d1..d7).
const DP5_D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];

struct Dp5Method;

impl Method for Dp5Method {
    const NAME: &'static str = "dopri5";
    const SLOTS: usize = 7;
    const FSAL: usize = 6;
    const EVALS_PER_STEP: u64 = 6;
    const EVALS_DENSE: u64 = 0;
    const ERROR_ORDER: f64 = 4.0;
    const DENSE_VECS: usize = 4;

    fn attempt<S: MechanicalSystem>(ws: &mut Workspace, sys: &S, t: f64, h: f64) -> f64 {
        for s in 1..7 {
            ws.stage(sys, t + DP5_C[s] * h, h, &DP5_A[s][..s], s);
        }
        // The 7th stage point is y_new itself (FSAL): tmp holds its active displacements,
        // D and internal state, k[6] its velocities (see [`Workspace::stage`]).
        let [ru, rv, rz] = ws.active_ranges();
        for r in [ru, rz] {
            ws.y_new[r.clone()].copy_from_slice(&ws.tmp[r]);
        }
        let k6 = 6 * ws.dim;
        ws.y_new[rv.clone()].copy_from_slice(&ws.k[k6..k6 + rv.len()]);
        let (sq, _) = ws.weighted_sq(&DP5_E, &[]);
        h.abs() * sq.sqrt()
    }

    fn dense_prepare<S: MechanicalSystem>(ws: &mut Workspace, _sys: &S, _t: f64, h: f64) {
        // rcont2..rcont5 of `dopri5.f` in dense[0..4]; rcont1 (= y) is read from ws.y.
        let dim = ws.dim;
        for r in ws.dense_ranges() {
            let (k0, k6) = (&ws.k[r.clone()], &ws.k[6 * dim + r.start..6 * dim + r.end]);
            for (o, i) in r.clone().enumerate() {
                let ydiff = ws.y_new[i] - ws.y[i];
                let bspl = h * k0[o] - ydiff;
                ws.dense[i] = ydiff;
                ws.dense[dim + i] = bspl;
                ws.dense[2 * dim + i] = ydiff - h * k6[o] - bspl;
            }
            let d4 = &mut ws.dense[3 * dim + r.start..3 * dim + r.end];
            d4.fill(0.0);
            for (s, &ds) in DP5_D.iter().enumerate() {
                if ds != 0.0 {
                    let hd = h * ds;
                    for (x, k) in d4.iter_mut().zip(&ws.k[s * dim + r.start..s * dim + r.end]) {
                        *x += hd * k;
                    }
                }
            }
        }
    }

    fn dense_eval(ws: &Workspace, theta: f64, out: &mut [f64]) {
        let dim = ws.dim;
        let th1 = 1.0 - theta;
        let r = &ws.dense;
        for range in ws.dense_ranges() {
            for i in range {
                out[i] = ws.y[i]
                    + theta
                        * (r[i]
                            + th1 * (r[dim + i] + theta * (r[2 * dim + i] + th1 * r[3 * dim + i])));
            }
        }
    }
}

impl Integrator for Dopri5 {
    fn name(&self) -> &'static str {
        Dp5Method::NAME
    }
    fn integrate<S: MechanicalSystem, O: Observer>(
        &self,
        system: &S,
        problem: &Problem,
        observer: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        drive::<Dp5Method, S, O>(&self.settings, system, problem, observer)
    }
}

// ---------------------------------------------------------------------------------------
// Dormand-Prince 8(5,3)
// ---------------------------------------------------------------------------------------

/// Dormand-Prince 8(5,3) (Hairer et al., *Solving ODEs I*, section II.10; coefficients of
/// Hairer's `dop853.f`): 12 stages, FSAL, error estimate combining the 5th- and 3rd-order
/// embedded solutions, 7th-order dense output with 3 extra stages.
#[derive(Debug, Clone, Copy, Default)]
pub struct Dop853 {
    /// Settings.
    pub settings: RkSettings,
}

impl Dop853 {
    /// A DOP853 integrator with the given settings.
    pub fn new(settings: RkSettings) -> Self {
        Dop853 { settings }
    }
}

const D8_C: [f64; 16] = [
    0.0,
    0.526001519587677318785587544488e-01,
    0.789002279381515978178381316732e-01,
    0.118350341907227396726757197510,
    0.281649658092772603273242802490,
    0.333333333333333333333333333333,
    0.25,
    0.307692307692307692307692307692,
    0.651282051282051282051282051282,
    0.6,
    0.857142857142857142857142857142,
    1.0,
    1.0,
    0.1,
    0.2,
    0.777777777777777777777777777778,
];

/// Lower-triangular A of the 16 (12 + FSAL + 3 dense) stages, row s has s entries.
const D8_A: [[f64; 15]; 16] = {
    let mut a = [[0.0; 15]; 16];
    a[1][0] = 5.26001519587677318785587544488e-2;
    a[2][0] = 1.97250569845378994544595329183e-2;
    a[2][1] = 5.91751709536136983633785987549e-2;
    a[3][0] = 2.95875854768068491816892993775e-2;
    a[3][2] = 8.87627564304205475450678981324e-2;
    a[4][0] = 2.41365134159266685502369798665e-1;
    a[4][2] = -8.84549479328286085344864962717e-1;
    a[4][3] = 9.24834003261792003115737966543e-1;
    a[5][0] = 3.7037037037037037037037037037e-2;
    a[5][3] = 1.70828608729473871279604482173e-1;
    a[5][4] = 1.25467687566822425016691814123e-1;
    a[6][0] = 3.7109375e-2;
    a[6][3] = 1.70252211019544039314978060272e-1;
    a[6][4] = 6.02165389804559606850219397283e-2;
    a[6][5] = -1.7578125e-2;
    a[7][0] = 3.70920001185047927108779319836e-2;
    a[7][3] = 1.70383925712239993810214054705e-1;
    a[7][4] = 1.07262030446373284651809199168e-1;
    a[7][5] = -1.53194377486244017527936158236e-2;
    a[7][6] = 8.27378916381402288758473766002e-3;
    a[8][0] = 6.24110958716075717114429577812e-1;
    a[8][3] = -3.36089262944694129406857109825;
    a[8][4] = -8.68219346841726006818189891453e-1;
    a[8][5] = 2.75920996994467083049415600797e1;
    a[8][6] = 2.01540675504778934086186788979e1;
    a[8][7] = -4.34898841810699588477366255144e1;
    a[9][0] = 4.77662536438264365890433908527e-1;
    a[9][3] = -2.48811461997166764192642586468;
    a[9][4] = -5.90290826836842996371446475743e-1;
    a[9][5] = 2.12300514481811942347288949897e1;
    a[9][6] = 1.52792336328824235832596922938e1;
    a[9][7] = -3.32882109689848629194453265587e1;
    a[9][8] = -2.03312017085086261358222928593e-2;
    a[10][0] = -9.3714243008598732571704021658e-1;
    a[10][3] = 5.18637242884406370830023853209;
    a[10][4] = 1.09143734899672957818500254654;
    a[10][5] = -8.14978701074692612513997267357;
    a[10][6] = -1.85200656599969598641566180701e1;
    a[10][7] = 2.27394870993505042818970056734e1;
    a[10][8] = 2.49360555267965238987089396762;
    a[10][9] = -3.0467644718982195003823669022;
    a[11][0] = 2.27331014751653820792359768449;
    a[11][3] = -1.05344954667372501984066689879e1;
    a[11][4] = -2.00087205822486249909675718444;
    a[11][5] = -1.79589318631187989172765950534e1;
    a[11][6] = 2.79488845294199600508499808837e1;
    a[11][7] = -2.85899827713502369474065508674;
    a[11][8] = -8.87285693353062954433549289258;
    a[11][9] = 1.23605671757943030647266201528e1;
    a[11][10] = 6.43392746015763530355970484046e-1;
    // Row 12: the 8th-order weights b (y_new), FSAL stage.
    a[12][0] = 5.42937341165687622380535766363e-2;
    a[12][5] = 4.45031289275240888144113950566;
    a[12][6] = 1.89151789931450038304281599044;
    a[12][7] = -5.8012039600105847814672114227;
    a[12][8] = 3.1116436695781989440891606237e-1;
    a[12][9] = -1.52160949662516078556178806805e-1;
    a[12][10] = 2.01365400804030348374776537501e-1;
    a[12][11] = 4.47106157277725905176885569043e-2;
    // Rows 13-15: extra stages of the dense output.
    a[13][0] = 5.61675022830479523392909219681e-2;
    a[13][6] = 2.53500210216624811088794765333e-1;
    a[13][7] = -2.46239037470802489917441475441e-1;
    a[13][8] = -1.24191423263816360469010140626e-1;
    a[13][9] = 1.5329179827876569731206322685e-1;
    a[13][10] = 8.20105229563468988491666602057e-3;
    a[13][11] = 7.56789766054569976138603589584e-3;
    a[13][12] = -8.298e-3;
    a[14][0] = 3.18346481635021405060768473261e-2;
    a[14][5] = 2.83009096723667755288322961402e-2;
    a[14][6] = 5.35419883074385676223797384372e-2;
    a[14][7] = -5.49237485713909884646569340306e-2;
    a[14][10] = -1.08347328697249322858509316994e-4;
    a[14][11] = 3.82571090835658412954920192323e-4;
    a[14][12] = -3.40465008687404560802977114492e-4;
    a[14][13] = 1.41312443674632500278074618366e-1;
    a[15][0] = -4.28896301583791923408573538692e-1;
    a[15][5] = -4.69762141536116384314449447206;
    a[15][6] = 7.68342119606259904184240953878;
    a[15][7] = 4.06898981839711007970213554331;
    a[15][8] = 3.56727187455281109270669543021e-1;
    a[15][12] = -1.39902416515901462129418009734e-3;
    a[15][13] = 2.9475147891527723389556272149;
    a[15][14] = -9.15095847217987001081870187138;
    a
};

/// Error weights of the 5th-order estimate (over the 12 stages; stage 12 weight 0).
const D8_E5: [f64; 12] = [
    0.1312004499419488073250102996e-1,
    0.0,
    0.0,
    0.0,
    0.0,
    -0.1225156446376204440720569753e1,
    -0.4957589496572501915214079952,
    0.1664377182454986536961530415e1,
    -0.3503288487499736816886487290,
    0.3341791187130174790297318841,
    0.8192320648511571246570742613e-1,
    -0.2235530786388629525884427845e-1,
];

/// Error weights of the 3rd-order estimate: b - (bhat3), `dop853.f` er/bhh.
const D8_E3: [f64; 12] = {
    let mut e = [0.0; 12];
    let mut j = 0;
    while j < 12 {
        e[j] = D8_A[12][j];
        j += 1;
    }
    e[0] -= 0.244094488188976377952755905512;
    e[8] -= 0.733846688281611857341361741547;
    e[11] -= 0.220588235294117647058823529412e-1;
    e
};

/// Dense-output weights for coefficients 4..7 (`dop853.f` d4..d7), over 16 stages.
const D8_D: [[f64; 16]; 4] = {
    let mut d = [[0.0; 16]; 4];
    d[0][0] = -0.84289382761090128651353491142e1;
    d[0][5] = 0.56671495351937776962531783590;
    d[0][6] = -0.30689499459498916912797304727e1;
    d[0][7] = 0.23846676565120698287728149680e1;
    d[0][8] = 0.21170345824450282767155149946e1;
    d[0][9] = -0.87139158377797299206789907490;
    d[0][10] = 0.22404374302607882758541771650e1;
    d[0][11] = 0.63157877876946881815570249290;
    d[0][12] = -0.88990336451333310820698117400e-1;
    d[0][13] = 0.18148505520854727256656404962e2;
    d[0][14] = -0.91946323924783554000451984436e1;
    d[0][15] = -0.44360363875948939664310572000e1;
    d[1][0] = 0.10427508642579134603413151009e2;
    d[1][5] = 0.24228349177525818288430175319e3;
    d[1][6] = 0.16520045171727028198505394887e3;
    d[1][7] = -0.37454675472269020279518312152e3;
    d[1][8] = -0.22113666853125306036270938578e2;
    d[1][9] = 0.77334326684722638389603898808e1;
    d[1][10] = -0.30674084731089398182061213626e2;
    d[1][11] = -0.93321305264302278729567221706e1;
    d[1][12] = 0.15697238121770843886131091075e2;
    d[1][13] = -0.31139403219565177677282850411e2;
    d[1][14] = -0.93529243588444783865713862664e1;
    d[1][15] = 0.35816841486394083752465898540e2;
    d[2][0] = 0.19985053242002433820987653617e2;
    d[2][5] = -0.38703730874935176555105901742e3;
    d[2][6] = -0.18917813819516756882830838328e3;
    d[2][7] = 0.52780815920542364900561016686e3;
    d[2][8] = -0.11573902539959630126141871134e2;
    d[2][9] = 0.68812326946963000169666922661e1;
    d[2][10] = -0.10006050966910838403183860980e1;
    d[2][11] = 0.77771377980534432092869265740;
    d[2][12] = -0.27782057523535084065932004339e1;
    d[2][13] = -0.60196695231264120758267380846e2;
    d[2][14] = 0.84320405506677161018159903784e2;
    d[2][15] = 0.11992291136182789328035130030e2;
    d[3][0] = -0.25693933462703749003312586129e2;
    d[3][5] = -0.15418974869023643374053993627e3;
    d[3][6] = -0.23152937917604549567536039109e3;
    d[3][7] = 0.35763911791061412378285349910e3;
    d[3][8] = 0.93405324183624310003907691704e2;
    d[3][9] = -0.37458323136451633156875139351e2;
    d[3][10] = 0.10409964950896230045147246184e3;
    d[3][11] = 0.29840293426660503123344363579e2;
    d[3][12] = -0.43533456590011143754432175058e2;
    d[3][13] = 0.96324553959188282948394950600e2;
    d[3][14] = -0.39177261675615439165231486172e2;
    d[3][15] = -0.14972683625798562581422125276e3;
    d
};

struct D853Method;

impl Method for D853Method {
    const NAME: &'static str = "dop853";
    const SLOTS: usize = 16;
    const FSAL: usize = 12;
    const EVALS_PER_STEP: u64 = 12;
    const EVALS_DENSE: u64 = 3;
    const ERROR_ORDER: f64 = 7.0;
    const DENSE_VECS: usize = 7;

    fn attempt<S: MechanicalSystem>(ws: &mut Workspace, sys: &S, t: f64, h: f64) -> f64 {
        for s in 1..12 {
            ws.stage(sys, t + D8_C[s] * h, h, &D8_A[s][..s], s);
        }
        ws.combine_into_new(h, &D8_A[12][..12]);
        {
            let dim = ws.dim;
            let (_, after) = ws.k.split_at_mut(12 * dim);
            Workspace::rhs(sys, ws.n, ws.m, t + h, &ws.y_new, &mut after[..dim]);
        }
        let (e5, e3) = ws.weighted_sq(&D8_E5, &D8_E3);
        if e5 == 0.0 && e3 == 0.0 {
            return 0.0;
        }
        let denom = e5 + 0.01 * e3;
        h.abs() * e5 / denom.sqrt()
    }

    fn dense_prepare<S: MechanicalSystem>(ws: &mut Workspace, sys: &S, t: f64, h: f64) {
        for s in 13..16 {
            ws.stage(sys, t + D8_C[s] * h, h, &D8_A[s][..s], s);
        }
        let dim = ws.dim;
        for r in ws.dense_ranges() {
            for i in r.clone() {
                let dy = ws.y_new[i] - ws.y[i];
                let (f_old, f_new) = (ws.k[i], ws.k[12 * dim + i]);
                ws.dense[i] = dy;
                ws.dense[dim + i] = h * f_old - dy;
                ws.dense[2 * dim + i] = 2.0 * dy - h * (f_new + f_old);
            }
            for (row, drow) in D8_D.iter().enumerate() {
                let w = Weights::new(drow, h);
                let out = &mut ws.dense[(3 + row) * dim..(4 + row) * dim];
                lincomb(out, None, &ws.k, dim, r.clone(), w.as_slice());
            }
        }
    }

    fn dense_eval(ws: &Workspace, theta: f64, out: &mut [f64]) {
        avx2_or_baseline!(
            d853_dense_eval_avx2(ws, theta, out),
            d853_dense_eval(ws, theta, out),
        )
    }
}

/// [`d853_dense_eval`] compiled for AVX2 (no FMA: the same values, see [`lincomb`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn d853_dense_eval_avx2(ws: &Workspace, theta: f64, out: &mut [f64]) {
    d853_dense_eval(ws, theta, out)
}

/// DOP853's dense output at `theta` into the active components of `out` (`dop853.f`'s
/// contd8).
#[inline(always)]
fn d853_dense_eval(ws: &Workspace, theta: f64, out: &mut [f64]) {
    let dim = ws.dim;
    let th1 = 1.0 - theta;
    for range in ws.dense_ranges() {
        // The seven coefficient vectors over `range`, all sliced to the length of `out` so
        // the loop below has no bounds checks and vectorizes.
        let out = &mut out[range.clone()];
        let len = out.len();
        let c = |j: usize| &ws.dense[j * dim + range.start..j * dim + range.start + len];
        let (r0, r1, r2, r3, r4, r5, r6) = (c(0), c(1), c(2), c(3), c(4), c(5), c(6));
        let y0 = &ws.y[range.start..range.start + len];
        for i in 0..len {
            // Horner-like nesting of `dop853.f`'s contd8.
            let mut y = r6[i];
            y = (y * theta) + r5[i];
            y = (y * th1) + r4[i];
            y = (y * theta) + r3[i];
            y = (y * th1) + r2[i];
            y = (y * theta) + r1[i];
            y = (y * th1) + r0[i];
            out[i] = y0[i] + y * theta;
        }
    }
}

impl Integrator for Dop853 {
    fn name(&self) -> &'static str {
        D853Method::NAME
    }
    fn integrate<S: MechanicalSystem, O: Observer>(
        &self,
        system: &S,
        problem: &Problem,
        observer: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        drive::<D853Method, S, O>(&self.settings, system, problem, observer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn dop853_weights_are_consistent() {
        // Row sums of A equal c (consistency), and the weights b sum to 1.
        for s in 1..16 {
            let sum: f64 = D8_A[s][..s].iter().sum();
            assert_relative_eq!(sum, D8_C[s], epsilon = 1e-14);
        }
        let b: f64 = D8_A[12][..12].iter().sum();
        assert_relative_eq!(b, 1.0, epsilon = 1e-14);
        // Error estimators are differences of solutions: weights sum to 0.
        assert!(D8_E5.iter().sum::<f64>().abs() < 1e-14);
        assert!(D8_E3.iter().sum::<f64>().abs() < 1e-14);
    }

    #[test]
    fn dopri5_weights_are_consistent() {
        for s in 1..7 {
            let sum: f64 = DP5_A[s][..s].iter().sum();
            assert_relative_eq!(sum, DP5_C[s], epsilon = 1e-14);
        }
        assert!(DP5_E.iter().sum::<f64>().abs() < 1e-15);
    }
}
