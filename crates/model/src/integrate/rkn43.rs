//! Adaptive Runge-Kutta 4(3) pair in Nyström form for `u'' = a(t, u, u')` (forces that
//! depend on the velocity, such as Tsuji damping, allowed), with quintic Hermite dense
//! output (`integrator = "rkn43"`).
//!
//! **Stages.** The classical fourth-order Runge-Kutta method (Hairer, Nørsett & Wanner,
//! *Solving ODEs I*, 2nd ed., section II.1, table 1.2, left; Abramowitz & Stegun 25.5.10)
//! applied to the first-order system `y = (u, v)`, `y' = (v, a(t, u, v))`, written with
//! accelerations only (the velocity stages of the first-order form are linear in the
//! accelerations, so they are not stored):
//!
//! ```text
//! a1 = a(t,       u,                     v)
//! a2 = a(t + h/2, u + h/2 v,             v + h/2 a1)
//! a3 = a(t + h/2, u + h/2 v + h^2/4 a1,  v + h/2 a2)
//! a4 = a(t + h,   u + h v + h^2/2 a2,    v + h a3)
//! u_new = u + h v + h^2/6 (a1 + a2 + a3)
//! v_new = v + h/6 (a1 + 2 a2 + 2 a3 + a4)
//! a5 = a(t + h, u_new, v_new)            (first same as last: the next step's a1)
//! ```
//!
//! The dissipated energy `D` is integrated with the velocity weights,
//! `D_new = D + h/6 (P1 + 2 P2 + 2 P3 + P4)` (`P_i` the dissipated power of stage i), so the
//! energy balance `K + P + D = E0` (docs/model.md, "Energy bookkeeping") checks the method.
//!
//! **Error estimate.** The embedded solution `y^ = y + h/6 (k1 + 2 k2 + 2 k3 + k5)`, with
//! `k5 = f(y_new)` the FSAL stage, satisfies the order conditions up to order 3 (HNW II.2,
//! order conditions: `sum b = 1`, `sum b c = 1/2`, `sum b c^2 = 1/3`, `sum b a c = 1/6`) but not
//! `sum b a c^2 = 1/12`, so `y_new - y^ = h/6 (k4 - k5)` is a third-order estimate of the
//! local error (HNW II.4, "embedded formulas"; on `y' = lambda y` it is `z^4/72 y`,
//! `z = h lambda`):
//!
//! ```text
//! err_u = h/6 (v4 - v_new),   v4 = v + h a3
//! err_v = h/6 (a4 - a5)
//! err_D = h/6 (P4 - P5)
//! ```
//!
//! It costs no force evaluation beyond the FSAL stage, which the next step reuses: four
//! evaluations per step. Error control as in [`super::rk`]: component weights
//! `atol * scale + rtol * max(|y|, |y_new|)` with the system's length, velocity and energy
//! scales, the max norm over components, `h_new = h clamp(0.9 err^(-1/4), 0.2, 5)` and no
//! growth right after a rejection (HNW II.4, "Automatic step size control").
//!
//! **Contacts that open and close.** The Tsuji force `~ delta^(1/4) d(delta)/dt` (docs/model.md,
//! "Contact law") is not smooth where a contact opens or closes, and a fixed step is only
//! first order there ([`super::rkn::Rkn4`]). The estimate sees part of that
//! non-smoothness (the acceleration at the step's end, `a5`, differs from the stage's
//! `a4` by the singular term), so the steps shrink around those events. Measured on the
//! reference setups at the camera's sampling (`beadfit bench`, rows `*/rkn43_*`): at
//! rtol = atol = 3e-7 arrivals within 9 ns and peak forces within 1e-5 of DOP853 at 1e-13
//! on steel, PTFE and the impurity chain; at 1e-6 the PTFE arrivals miss by 26 ns. Ending
//! steps at the sign changes of the overlaps (linear root between the step's ends) was
//! tried and changed the errors by less than 20 % at up to 1.7x the force evaluations,
//! so it is not done.
//!
//! **Dense output.** Samples inside a step are read from the quintic Hermite interpolant of
//! `u` through `(u, v, a)` at both ends (error `O(h^6)`; HNW II.6, "Hermite
//! interpolation"), the velocity from its derivative (`O(h^5)`) and `D` from the cubic
//! through `(D, P)`: no extra force evaluations, whatever the number of samples per step.
//!
//! On x86-64 CPUs with AVX2 (detected at run time) the integration runs compiled for AVX2
//! (4-lane vectors in the stage loops, no FMA, so the values are those of the baseline
//! build).

use super::rk::RkSettings;
use super::{IntegrateError, Integrator, IntegratorStats, MechanicalSystem, Observer, Problem};
use std::ops::ControlFlow;

/// Adaptive Runge-Kutta 4(3) in Nyström form with quintic Hermite dense output (module
/// docs). Uses `rtol`, `atol`, `initial_step`, `max_step` and `max_steps` of its
/// [`RkSettings`]; the dense output is always the Hermite interpolant.
#[derive(Debug, Clone, Copy, Default)]
pub struct Rkn43 {
    /// Settings.
    pub settings: RkSettings,
}

impl Rkn43 {
    /// An RKN 4(3) integrator with the given settings.
    pub fn new(settings: RkSettings) -> Self {
        Rkn43 { settings }
    }
}

/// Largest step growth factor per accepted step.
const MAX_GROWTH: f64 = 5.0;
/// Smallest step factor after a rejection.
const MIN_SHRINK: f64 = 0.2;
/// Safety factor of the step-size controller.
const SAFETY: f64 = 0.9;

impl Integrator for Rkn43 {
    fn name(&self) -> &'static str {
        "rkn43"
    }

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

/// Buffers of one integration (nothing is allocated per step).
struct Buffers {
    u: Vec<f64>,
    v: Vec<f64>,
    us: Vec<f64>,
    vs: Vec<f64>,
    u_new: Vec<f64>,
    v_new: Vec<f64>,
    a1: Vec<f64>,
    a2: Vec<f64>,
    a3: Vec<f64>,
    a4: Vec<f64>,
    a5: Vec<f64>,
    out_u: Vec<f64>,
    out_v: Vec<f64>,
}

impl Rkn43 {
    /// [`Rkn43::integrate_kernel`] compiled for AVX2 (see [`Integrator::integrate`]).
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
        let s = &self.settings;
        s.validate()
            .map_err(|(k, v, r)| IntegrateError::InvalidRequest(format!("{k} = {v}: {r}")))?;
        let scales = sys.scales();
        let (atol_u, atol_v, atol_d) = (
            s.atol * scales.length,
            s.atol * scales.velocity,
            s.atol * scales.energy,
        );
        let rtol = s.rtol;
        let mut stats = IntegratorStats::default();
        let n_samples = p.n_samples();
        // Beads past the active window keep their initial state in every buffer and zero
        // accelerations, so nothing is copied when the window grows.
        let zeros = vec![0.0; n];
        let mut b = Buffers {
            u: p.u0.to_vec(),
            v: p.v0.to_vec(),
            us: p.u0.to_vec(),
            vs: p.v0.to_vec(),
            u_new: p.u0.to_vec(),
            v_new: p.v0.to_vec(),
            a1: zeros.clone(),
            a2: zeros.clone(),
            a3: zeros.clone(),
            a4: zeros.clone(),
            a5: zeros,
            out_u: p.u0.to_vec(),
            out_v: p.v0.to_vec(),
        };
        let mut m = sys.active_dof(&b.u, &b.v, 1);
        stats.samples = 1;
        if let ControlFlow::Break(()) = obs.sample_active(0.0, &b.u, &b.v, 0.0, m) {
            stats.stopped_early = true;
            return Ok(stats);
        }
        let mut next_sample = 1usize;
        if next_sample >= n_samples {
            return Ok(stats);
        }
        let super::rk::StepBounds {
            first: mut h,
            max: max_step,
            min: h_min,
        } = s.step_bounds(scales.time, p.t_end);
        let mut t = 0.0;
        let mut dissipated = 0.0;
        let mut p1 = sys.accelerations_active(t, &b.u, &b.v, &mut b.a1, m);
        stats.rhs_evaluations += 1;
        let mut just_rejected = false;
        while t < p.t_end {
            if stats.steps + stats.rejected_steps >= s.max_steps {
                return Err(IntegrateError::TooManySteps {
                    max_steps: s.max_steps,
                    time: t,
                });
            }
            let grown = sys.active_dof(&b.u, &b.v, m);
            if grown != m {
                // The beads entering the window are at rest and feel no force: a1 is
                // zero there already, and so is their share of the dissipated power.
                m = grown;
            }
            let last = t + h >= p.t_end * (1.0 - 1e-14);
            if last {
                h = p.t_end - t;
            }
            let (p5, err) = attempt(
                sys,
                &mut b,
                m,
                t,
                h,
                p1,
                dissipated,
                (atol_u, atol_v, atol_d),
                rtol,
            );
            stats.rhs_evaluations += 4;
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
            if err > 1.0 {
                stats.rejected_steps += 1;
                h *= (SAFETY * err.powf(-0.25)).clamp(MIN_SHRINK, 1.0);
                just_rejected = true;
                if h < h_min {
                    return Err(IntegrateError::StepSizeTooSmall { time: t, step: h });
                }
                continue;
            }
            let t_new = if last { p.t_end } else { t + h };
            let d_new = dissipated + p5.1;
            stats.steps += 1;
            // Samples inside (t, t_new], from the Hermite interpolant of the step.
            while next_sample < n_samples {
                let ts = p.sample_time(next_sample).min(p.t_end);
                if ts > t_new * (1.0 + 1e-14) {
                    break;
                }
                let theta = ((ts - t) / h).clamp(0.0, 1.0);
                dense(&mut b, m, h, theta);
                let d_out = hermite_cubic(dissipated, d_new, p1, p5.0, h, theta);
                stats.samples += 1;
                next_sample += 1;
                if let ControlFlow::Break(()) = obs.sample_active(ts, &b.out_u, &b.out_v, d_out, m)
                {
                    stats.stopped_early = true;
                    return Ok(stats);
                }
            }
            std::mem::swap(&mut b.u, &mut b.u_new);
            std::mem::swap(&mut b.v, &mut b.v_new);
            std::mem::swap(&mut b.a1, &mut b.a5);
            p1 = p5.0;
            dissipated = d_new;
            t = t_new;
            let mut factor = if err == 0.0 {
                MAX_GROWTH
            } else {
                (SAFETY * err.powf(-0.25)).clamp(MIN_SHRINK, MAX_GROWTH)
            };
            if just_rejected {
                factor = factor.min(1.0);
            }
            just_rejected = false;
            h = (h * factor).min(max_step);
        }
        Ok(stats)
    }
}

/// One trial step from `(u, v)` with `a1` (power `p1`, dissipated energy `dissipated`)
/// over the window `m`: fills
/// `u_new, v_new, a5` and returns `((P5, D_new - D), err)` with `err` the scaled max-norm
/// error (NaN or infinite for a non-finite trial state).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attempt<S: MechanicalSystem>(
    sys: &S,
    b: &mut Buffers,
    m: usize,
    t: f64,
    h: f64,
    p1: f64,
    dissipated: f64,
    atol: (f64, f64, f64),
    rtol: f64,
) -> ((f64, f64), f64) {
    let (h2, h6, hh2, hh4, hh6) = (0.5 * h, h / 6.0, 0.5 * h * h, 0.25 * h * h, h * h / 6.0);
    // The loops run over slices of the window's length `m`: no bounds checks, vectorized.
    {
        let (us, vs, u, v, a1) = (
            &mut b.us[..m],
            &mut b.vs[..m],
            &b.u[..m],
            &b.v[..m],
            &b.a1[..m],
        );
        for i in 0..m {
            us[i] = u[i] + h2 * v[i];
            vs[i] = v[i] + h2 * a1[i];
        }
    }
    let p2 = sys.accelerations_active(t + h2, &b.us, &b.vs, &mut b.a2, m);
    {
        let (us, vs, u, v, a1, a2) = (
            &mut b.us[..m],
            &mut b.vs[..m],
            &b.u[..m],
            &b.v[..m],
            &b.a1[..m],
            &b.a2[..m],
        );
        for i in 0..m {
            us[i] = u[i] + h2 * v[i] + hh4 * a1[i];
            vs[i] = v[i] + h2 * a2[i];
        }
    }
    let p3 = sys.accelerations_active(t + h2, &b.us, &b.vs, &mut b.a3, m);
    {
        let (us, vs, u, v, a2, a3) = (
            &mut b.us[..m],
            &mut b.vs[..m],
            &b.u[..m],
            &b.v[..m],
            &b.a2[..m],
            &b.a3[..m],
        );
        for i in 0..m {
            us[i] = u[i] + h * v[i] + hh2 * a2[i];
            vs[i] = v[i] + h * a3[i];
        }
    }
    let p4 = sys.accelerations_active(t + h, &b.us, &b.vs, &mut b.a4, m);
    {
        let (un, vn, u, v) = (&mut b.u_new[..m], &mut b.v_new[..m], &b.u[..m], &b.v[..m]);
        let (a1, a2, a3, a4) = (&b.a1[..m], &b.a2[..m], &b.a3[..m], &b.a4[..m]);
        for i in 0..m {
            un[i] = u[i] + h * v[i] + hh6 * (a1[i] + a2[i] + a3[i]);
            vn[i] = v[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
        }
    }
    let p5 = sys.accelerations_active(t + h, &b.u_new, &b.v_new, &mut b.a5, m);
    let dd = h6 * (p1 + 2.0 * (p2 + p3) + p4);
    // err_u = h/6 (v4 - v_new) with v4 = vs (stage 4's velocity), err_v = h/6 (a4 - a5):
    // the max over components of |err| / weight, as a fold without early exit (it
    // vectorizes; a NaN anywhere makes the result NaN through the `ok` flag).
    let (atol_u, atol_v, atol_d) = atol;
    let mut worst = 0.0f64;
    let mut finite = true;
    {
        let (u, v, un, vn, v4) = (
            &b.u[..m],
            &b.v[..m],
            &b.u_new[..m],
            &b.v_new[..m],
            &b.vs[..m],
        );
        let (a4, a5) = (&b.a4[..m], &b.a5[..m]);
        for i in 0..m {
            let wu = atol_u + rtol * u[i].abs().max(un[i].abs());
            let wv = atol_v + rtol * v[i].abs().max(vn[i].abs());
            let eu = (h6 * (v4[i] - vn[i])).abs() / wu;
            let ev = (h6 * (a4[i] - a5[i])).abs() / wv;
            finite &= eu.is_finite() & ev.is_finite();
            worst = worst.max(eu).max(ev);
        }
    }
    let wd = atol_d + rtol * dissipated.abs().max((dissipated + dd).abs());
    let ed = (h6 * (p4 - p5)).abs() / wd;
    finite &= ed.is_finite() & p5.is_finite() & dd.is_finite();
    worst = worst.max(ed);
    ((p5, dd), if finite { worst } else { f64::NAN })
}

/// The quintic Hermite interpolant of `u` through `(u, v, a1)` at the step's start and
/// `(u_new, v_new, a5)` at its end, at `theta` in [0, 1], into `out_u`, and its derivative
/// into `out_v` (HNW II.6): with `D0 = u_new - u - h v - h^2/2 a1`,
/// `D1 = h (v_new - v - h a1)`, `D2 = h^2 (a5 - a1)`,
/// `u(theta) = u + theta h v + theta^2 h^2/2 a1 + c3 theta^3 + c4 theta^4 + c5 theta^5`,
/// `c3 = 10 D0 - 4 D1 + D2/2`, `c4 = -15 D0 + 7 D1 - D2`, `c5 = 6 D0 - 3 D1 + D2/2`.
#[inline(always)]
fn dense(b: &mut Buffers, m: usize, h: f64, theta: f64) {
    let (th, th2) = (theta * h, 0.5 * theta * theta * h * h);
    let (t2, t3) = (theta * theta, theta * theta * theta);
    let (t4, t5) = (t3 * theta, t3 * theta * theta);
    let hh = h * h;
    let inv_h = 1.0 / h;
    let (ou, ov) = (&mut b.out_u[..m], &mut b.out_v[..m]);
    let (u, v, un, vn) = (&b.u[..m], &b.v[..m], &b.u_new[..m], &b.v_new[..m]);
    let (a0, a1) = (&b.a1[..m], &b.a5[..m]);
    for i in 0..m {
        let d0 = un[i] - u[i] - h * v[i] - 0.5 * hh * a0[i];
        let d1 = h * (vn[i] - v[i] - h * a0[i]);
        let d2 = hh * (a1[i] - a0[i]);
        let c3 = 10.0 * d0 - 4.0 * d1 + 0.5 * d2;
        let c4 = -15.0 * d0 + 7.0 * d1 - d2;
        let c5 = 6.0 * d0 - 3.0 * d1 + 0.5 * d2;
        ou[i] = u[i] + th * v[i] + th2 * a0[i] + (c3 * t3 + c4 * t4 + c5 * t5);
        ov[i] = v[i] + th * a0[i] + inv_h * (3.0 * c3 * t2 + 4.0 * c4 * t3 + 5.0 * c5 * t4);
    }
}

/// Cubic Hermite interpolation on [0, h] of x from values `x0, x1` and slopes `d0, d1`
/// (HNW II.6, eq. 6.7).
#[inline(always)]
pub(super) fn hermite_cubic(x0: f64, x1: f64, d0: f64, d1: f64, h: f64, theta: f64) -> f64 {
    let t1 = theta - 1.0;
    (1.0 - theta) * x0
        + theta * x1
        + theta * t1 * ((1.0 - 2.0 * theta) * (x1 - x0) + t1 * h * d0 + theta * h * d1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hermite_interpolants_are_exact_for_their_degree() {
        // Quintic through (u, v, a) at both ends reproduces a quintic polynomial.
        let poly =
            |t: f64| 1.0 + 2.0 * t - 3.0 * t * t + 0.5 * t.powi(3) - t.powi(4) + 0.7 * t.powi(5);
        let d1 = |t: f64| 2.0 - 6.0 * t + 1.5 * t * t - 4.0 * t.powi(3) + 3.5 * t.powi(4);
        let d2 = |t: f64| -6.0 + 3.0 * t - 12.0 * t * t + 14.0 * t.powi(3);
        let h = 0.7;
        let one = |x: f64| vec![x];
        let mut b = Buffers {
            u: one(poly(0.0)),
            v: one(d1(0.0)),
            us: one(0.0),
            vs: one(0.0),
            u_new: one(poly(h)),
            v_new: one(d1(h)),
            a1: one(d2(0.0)),
            a2: one(0.0),
            a3: one(0.0),
            a4: one(0.0),
            a5: one(d2(h)),
            out_u: one(0.0),
            out_v: one(0.0),
        };
        for theta in [0.0, 0.13, 0.5, 0.91, 1.0] {
            dense(&mut b, 1, h, theta);
            assert!((b.out_u[0] - poly(theta * h)).abs() < 1e-13, "u at {theta}");
            assert!((b.out_v[0] - d1(theta * h)).abs() < 1e-12, "v at {theta}");
        }
        let cubic = |t: f64| 0.3 - t + 2.0 * t * t - 0.4 * t.powi(3);
        let dc = |t: f64| -1.0 + 4.0 * t - 1.2 * t * t;
        for theta in [0.0, 0.3, 0.77, 1.0] {
            let x = hermite_cubic(cubic(0.0), cubic(h), dc(0.0), dc(h), h, theta);
            assert!((x - cubic(theta * h)).abs() < 1e-13, "cubic at {theta}");
        }
    }
}
