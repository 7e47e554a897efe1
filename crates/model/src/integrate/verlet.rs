//! Fixed-step velocity Verlet (Swope, Andersen, Berens & Wilson 1982), the standard
//! discrete-element scheme, with the velocity-dependent (damping) force evaluated at a
//! predicted velocity:
//!
//! ```text
//! v_half = v_n + h/2 a_n
//! u_{n+1} = u_n + h v_half
//! a_{n+1} = a(u_{n+1}, v_n + h a_n)        (predicted velocity for the damping term)
//! v_{n+1} = v_half + h/2 a_{n+1}
//! ```
//!
//! Second order for conservative forces; the damping term is evaluated at a first-order
//! velocity prediction, which keeps second-order accuracy for the small damping of the
//! reference chains. Dissipated energy is accumulated by the trapezoidal rule. Output
//! samples between steps use cubic Hermite interpolation (u from u, v; v from v, a).

use super::{IntegrateError, Integrator, IntegratorStats, MechanicalSystem, Observer, Problem};
use std::ops::ControlFlow;

/// Velocity Verlet with a fixed step.
#[derive(Debug, Clone, Copy)]
pub struct VelocityVerlet {
    /// Time step, s.
    pub step: f64,
    /// Maximum number of steps. Default 100,000,000.
    pub max_steps: u64,
}

impl VelocityVerlet {
    /// Velocity Verlet with step `h` (s).
    pub fn new(step: f64) -> Self {
        VelocityVerlet {
            step,
            max_steps: 100_000_000,
        }
    }
}

/// Cubic Hermite interpolation of x on [0, h] from values x0, x1 and slopes d0, d1.
#[inline]
fn hermite(theta: f64, h: f64, x0: f64, x1: f64, d0: f64, d1: f64) -> f64 {
    let t2 = theta * theta;
    let t3 = t2 * theta;
    let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
    let h10 = t3 - 2.0 * t2 + theta;
    let h01 = -2.0 * t3 + 3.0 * t2;
    let h11 = t3 - t2;
    h00 * x0 + h10 * h * d0 + h01 * x1 + h11 * h * d1
}

impl Integrator for VelocityVerlet {
    fn name(&self) -> &'static str {
        "verlet"
    }

    fn integrate<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        let n = sys.dof();
        p.check(n)?;
        Problem::refuse_internal(sys, self.name())?;
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(IntegrateError::InvalidRequest(format!(
                "Verlet step {} must be > 0",
                self.step
            )));
        }
        let n_steps_f = (p.t_end / self.step).ceil();
        if n_steps_f > self.max_steps as f64 {
            return Err(IntegrateError::TooManySteps {
                max_steps: self.max_steps,
                time: 0.0,
            });
        }
        let n_steps = n_steps_f as u64;
        let h = p.t_end / n_steps as f64;
        let mut stats = IntegratorStats::default();
        let (mut u, mut v) = (p.u0.to_vec(), p.v0.to_vec());
        let mut a = vec![0.0; n];
        let (mut u1, mut v1, mut a1, mut vp) = (u.clone(), v.clone(), vec![0.0; n], v.clone());
        // Outside the active window the sampled state stays the initial one.
        let (mut su, mut sv) = (u.clone(), v.clone());
        let mut m = sys.active_dof(&u, &v, 1);
        let mut power = sys.accelerations_active(0.0, &u, &v, &mut a, m);
        stats.rhs_evaluations += 1;
        let mut dissipated = 0.0;
        let n_samples = p.n_samples();
        stats.samples = 1;
        if let ControlFlow::Break(()) = obs.sample_active(0.0, &u, &v, 0.0, m) {
            stats.stopped_early = true;
            return Ok(stats);
        }
        let mut next = 1usize;
        for step in 0..n_steps {
            let t = step as f64 * h;
            let t1 = if step + 1 == n_steps { p.t_end } else { t + h };
            // Beads past the window keep their initial state in both buffers, and their
            // accelerations stay zero: nothing to copy when the window grows.
            m = sys.active_dof(&u, &v, m);
            for i in 0..m {
                let vh = v[i] + 0.5 * h * a[i];
                u1[i] = u[i] + h * vh;
                vp[i] = v[i] + h * a[i];
                v1[i] = vh;
            }
            let power1 = sys.accelerations_active(t1, &u1, &vp, &mut a1, m);
            stats.rhs_evaluations += 1;
            for i in 0..m {
                v1[i] += 0.5 * h * a1[i];
            }
            let d1 = dissipated + 0.5 * h * (power + power1);
            stats.steps += 1;
            while next < n_samples {
                let ts = p.sample_time(next).min(p.t_end);
                if ts > t1 * (1.0 + 1e-14) {
                    break;
                }
                let theta = ((ts - t) / h).clamp(0.0, 1.0);
                for i in 0..m {
                    su[i] = hermite(theta, h, u[i], u1[i], v[i], v1[i]);
                    sv[i] = hermite(theta, h, v[i], v1[i], a[i], a1[i]);
                }
                let sd = dissipated + theta * (d1 - dissipated);
                stats.samples += 1;
                next += 1;
                if let ControlFlow::Break(()) = obs.sample_active(ts, &su, &sv, sd, m) {
                    stats.stopped_early = true;
                    return Ok(stats);
                }
            }
            std::mem::swap(&mut u, &mut u1);
            std::mem::swap(&mut v, &mut v1);
            std::mem::swap(&mut a, &mut a1);
            power = power1;
            dissipated = d1;
            if !u[0].is_finite() || !v[0].is_finite() {
                return Err(IntegrateError::NonFinite { time: t1 });
            }
        }
        if u[..m].iter().chain(&v[..m]).any(|x| !x.is_finite()) {
            return Err(IntegrateError::NonFinite { time: p.t_end });
        }
        Ok(stats)
    }
}
