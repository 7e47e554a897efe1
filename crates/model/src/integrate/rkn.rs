//! Fixed-step Runge-Kutta-Nyström method of order 4 for the general second-order system
//! `u'' = a(t, u, u')` (velocity-dependent forces such as Tsuji damping allowed).
//!
//! The scheme is Nyström's fourth-order formula as tabulated by Abramowitz & Stegun,
//! *Handbook of Mathematical Functions* (1964), eq. 25.5.20 (also Kreyszig, *Advanced
//! Engineering Mathematics*, "Runge-Kutta-Nyström method"), written with accelerations
//! `a_i` instead of `k_i = h a_i`:
//!
//! ```text
//! a1 = a(t,       u,                          v)
//! a2 = a(t + h/2, u + h/2 v + h^2/8 a1,       v + h/2 a1)
//! a3 = a(t + h/2, u + h/2 v + h^2/8 a1,       v + h/2 a2)     (same u as a2)
//! a4 = a(t + h,   u + h v   + h^2/2 a3,       v + h a3)
//! u_{n+1} = u + h v + h^2/6 (a1 + a2 + a3)
//! v_{n+1} = v + h/6 (a1 + 2 a2 + 2 a3 + a4)
//! ```
//!
//! Four force evaluations per step, local error O(h^5), global error O(h^4) for smooth
//! forces (checked by `rkn4_is_fourth_order` on the damped oscillator). The dissipated
//! energy `D` is integrated with the velocity weights, `D_{n+1} = D + h/6 (P1 + 2 P2 +
//! 2 P3 + P4)` with `P_i` the dissipated power at stage i (the quadrature of RK4).
//!
//! The step divides the output interval: `h = interval / ceil(interval / max_step)`, so
//! every output time is a step end point and no dense output is needed; the run ends at
//! the last output time (`<= t_end`). A Hertz contact that opens or closes inside a step
//! (force `~ delta^(3/2)`, whose second derivative is singular at `delta = 0`) lowers the
//! local order of that step; at the step sizes of the forward model this stays below the
//! observables' required accuracy (`beadfit bench`, rows `steel_reference/rkn4_*`).

use super::{IntegrateError, Integrator, IntegratorStats, MechanicalSystem, Observer, Problem};
use std::ops::ControlFlow;

/// Fixed-step fourth-order Runge-Kutta-Nyström (Abramowitz & Stegun 25.5.20).
#[derive(Debug, Clone, Copy)]
pub struct Rkn4 {
    /// Largest step, s; the step used is the largest that divides the output interval.
    pub max_step: f64,
    /// Maximum number of steps. Default 100,000,000.
    pub max_steps: u64,
}

impl Rkn4 {
    /// RKN4 with steps of at most `max_step` (s).
    pub fn new(max_step: f64) -> Self {
        Rkn4 {
            max_step,
            max_steps: 100_000_000,
        }
    }

    /// Steps per output interval and the step for `interval`.
    pub fn steps_per_interval(&self, interval: f64) -> (u64, f64) {
        let k = (interval / self.max_step * (1.0 - 1e-12)).ceil().max(1.0) as u64;
        (k, interval / k as f64)
    }
}

impl Integrator for Rkn4 {
    fn name(&self) -> &'static str {
        "rkn4"
    }

    /// On x86-64 CPUs with AVX2 (detected at run time) the whole integration runs compiled
    /// for AVX2 (`Rkn4::integrate_avx2`): 4-lane vectors in the stage loops, no FMA, so
    /// every value is the same IEEE sum and product as in the baseline (SSE2) build.
    fn integrate<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        avx2_or_baseline!(
            self.integrate_avx2(sys, p, obs),
            self.integrate_kernel(sys, p, obs),
        )
    }
}

impl Rkn4 {
    /// [`Rkn4::integrate_kernel`] compiled for AVX2 (see [`Integrator::integrate`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn integrate_avx2<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        self.integrate_kernel(sys, p, obs)
    }

    /// The integration (module docs).
    #[inline(always)]
    fn integrate_kernel<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        let n = sys.dof();
        p.check(n)?;
        Problem::refuse_internal(sys, self.name())?;
        if !(self.max_step.is_finite() && self.max_step > 0.0) {
            return Err(IntegrateError::InvalidRequest(format!(
                "RKN step {} must be > 0",
                self.max_step
            )));
        }
        let n_samples = p.n_samples();
        let (per, h) = self.steps_per_interval(p.interval);
        let total = (n_samples as u64 - 1).saturating_mul(per);
        if total > self.max_steps {
            return Err(IntegrateError::TooManySteps {
                max_steps: self.max_steps,
                time: 0.0,
            });
        }
        let mut stats = IntegratorStats::default();
        let (mut u, mut v) = (p.u0.to_vec(), p.v0.to_vec());
        // Beads past the active window keep their initial state in every buffer and zero
        // accelerations, so nothing is copied when the window grows.
        let (mut us, mut vs) = (u.clone(), v.clone());
        let (mut a1, mut a2, mut a3, mut a4) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut dissipated = 0.0;
        let mut m = sys.active_dof(&u, &v, 1);
        stats.samples = 1;
        if let ControlFlow::Break(()) = obs.sample_active(0.0, &u, &v, 0.0, m) {
            stats.stopped_early = true;
            return Ok(stats);
        }
        let (h2, h6, hh8, hh2, hh6) = (0.5 * h, h / 6.0, h * h / 8.0, h * h / 2.0, h * h / 6.0);
        for j in 1..n_samples {
            let t_prev = p.sample_time(j - 1);
            for s in 0..per {
                let t = t_prev + s as f64 * h;
                m = sys.active_dof(&u, &v, m);
                let p1 = sys.accelerations_active(t, &u, &v, &mut a1, m);
                // The loops run over slices of the window's length `m`, so they have no
                // bounds checks and vectorize.
                stage_state(
                    &mut us[..m],
                    &mut vs[..m],
                    &u[..m],
                    &v[..m],
                    &a1[..m],
                    h2,
                    hh8,
                );
                let p2 = sys.accelerations_active(t + h2, &us, &vs, &mut a2, m);
                for (vs, (v, a2)) in vs[..m].iter_mut().zip(v[..m].iter().zip(&a2[..m])) {
                    *vs = v + h2 * a2;
                }
                let p3 = sys.accelerations_active(t + h2, &us, &vs, &mut a3, m);
                stage_state(
                    &mut us[..m],
                    &mut vs[..m],
                    &u[..m],
                    &v[..m],
                    &a3[..m],
                    h,
                    hh2,
                );
                let p4 = sys.accelerations_active(t + h, &us, &vs, &mut a4, m);
                {
                    let (a1, a2, a3, a4) = (&a1[..m], &a2[..m], &a3[..m], &a4[..m]);
                    let (u, v) = (&mut u[..m], &mut v[..m]);
                    for i in 0..m {
                        u[i] += h * v[i] + hh6 * (a1[i] + a2[i] + a3[i]);
                        v[i] += h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
                    }
                }
                dissipated += h6 * (p1 + 2.0 * (p2 + p3) + p4);
                stats.rhs_evaluations += 4;
                stats.steps += 1;
            }
            // A fold without early exit, so it vectorizes.
            let finite = u[..m]
                .iter()
                .zip(&v[..m])
                .fold(true, |ok, (x, y)| ok & x.is_finite() & y.is_finite());
            if !finite {
                return Err(IntegrateError::NonFinite {
                    time: p.sample_time(j),
                });
            }
            stats.samples += 1;
            let ts = p.sample_time(j).min(p.t_end);
            if let ControlFlow::Break(()) = obs.sample_active(ts, &u, &v, dissipated, m) {
                stats.stopped_early = true;
                return Ok(stats);
            }
        }
        Ok(stats)
    }
}

/// A stage's state `(u + c v + c2 a, v + c a)` (A&S 25.5.20: `c = h/2, c2 = h^2/8` for
/// stages 2 and 3, `c = h, c2 = h^2/2` for stage 4), over slices of one length so the loop
/// has no bounds checks and vectorizes.
#[inline(always)]
fn stage_state(us: &mut [f64], vs: &mut [f64], u: &[f64], v: &[f64], a: &[f64], c: f64, c2: f64) {
    let m = us.len();
    let (vs, u, v, a) = (&mut vs[..m], &u[..m], &v[..m], &a[..m]);
    for i in 0..m {
        us[i] = u[i] + c * v[i] + c2 * a[i];
        vs[i] = v[i] + c * a[i];
    }
}
