//! Coefficient of restitution of the Hertz + Tsuji contact (MODEL.md, "Restitution").
//!
//! One two-body collision is integrated in the relative coordinate `delta` (overlap):
//!
//! ```text
//! m* delta'' = -F(delta, delta'),   delta(0) = 0,   delta'(0) = v0,
//! F = A delta^(3/2) + alpha sqrt(m* A) delta^(1/4) delta'        (paper eqs. 5, 7)
//! ```
//!
//! until the bodies separate (`delta` returns to 0); `e = -delta'(t_sep) / v0`.
//! Substituting `delta = L x`, `t = T s` with `L = (m* v0^2 / A)^(2/5)`, `T = L / v0`
//! removes m*, A and v0: **e depends on alpha alone** (and on whether tension is clipped).
//!
//! **Mass convention.** beadfit's alpha multiplies `sqrt(m* A)` with the *effective* mass
//! `m* = m_a m_b / (m_a + m_b)` of the pair (`m_N` for the wall), as in MODEL.md and the
//! paper's eq. 7. Tables that tabulate Tsuji's alpha against e with the particle mass in
//! place of m* (or with a linear-spring stiffness) give other numbers for the same e.

use std::ops::ControlFlow;

use argmin::core::{CostFunction, Executor};
use argmin::solver::brent::BrentRoot;

use crate::contact::ContactLaw;
use crate::integrate::rk::{Dop853, RkSettings};
use crate::integrate::{IntegrateError, Integrator, MechanicalSystem, Problem, Scales};

/// Failures of the restitution computations.
#[derive(Debug, thiserror::Error)]
pub enum RestitutionError {
    /// alpha must be finite and >= 0.
    #[error("alpha = {alpha} is not allowed: it must be a finite number >= 0")]
    BadAlpha {
        /// The value given.
        alpha: f64,
    },
    /// e must be in (e_min, 1].
    #[error("e = {e} is out of range: this contact law gives e in [{e_min:.6}, 1] for alpha in [0, {alpha_max}]")]
    BadRestitution {
        /// The value given.
        e: f64,
        /// The smallest e reachable with alpha <= alpha_max.
        e_min: f64,
        /// The search's upper limit on alpha.
        alpha_max: f64,
    },
    /// The bodies did not separate within the integration window.
    #[error("the bodies did not separate within {periods} Hertz contact times (alpha = {alpha})")]
    NoSeparation {
        /// alpha of the collision.
        alpha: f64,
        /// Window length in contact times.
        periods: f64,
    },
    /// The integrator failed.
    #[error("collision integration failed: {0}")]
    Integrate(#[from] IntegrateError),
    /// The root finder failed.
    #[error("root finding for alpha failed: {0}")]
    Root(String),
}

/// Upper limit of the alpha search in [`alpha_from_restitution`]: 2.0 for Tsuji's law as
/// written (the rebound vanishes near alpha = 2: e(2) is about 0.002, and past it the
/// tensile damping force holds the bodies together), 10.0 with clipped tension.
pub fn alpha_max(law: ContactLaw) -> f64 {
    if law.clip_tensile {
        10.0
    } else {
        2.0
    }
}

/// Hertz contact duration of an undamped collision, `2.9432 (m*^2 / (A^2 v0))^(1/5)`
/// (Johnson, *Contact Mechanics*, eq. 11.24, in terms of A = 4/3 E* sqrt(R*)).
pub fn hertz_contact_time(m_star: f64, hertz: f64, v0: f64) -> f64 {
    2.943_2 * (m_star * m_star / (hertz * hertz * v0)).powf(0.2)
}

/// The relative-coordinate two-body system.
struct Collision {
    m_star: f64,
    hertz: f64,
    damping: f64,
    law: ContactLaw,
    v0: f64,
}

impl MechanicalSystem for Collision {
    fn dof(&self) -> usize {
        1
    }
    fn accelerations(&self, _t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64 {
        let f = self.law.force(u[0], v[0], self.hertz, self.damping);
        a[0] = -f.total / self.m_star;
        f.dissipated_power(v[0])
    }
    fn scales(&self) -> Scales {
        let length = (self.m_star * self.v0 * self.v0 / self.hertz).powf(0.4);
        Scales {
            length,
            velocity: self.v0,
            energy: 0.5 * self.m_star * self.v0 * self.v0,
            time: length / self.v0,
        }
    }
    fn energy(&self, u: &[f64], v: &[f64]) -> f64 {
        0.5 * self.m_star * v[0] * v[0] + crate::contact::hertz_potential(u[0], self.hertz)
    }
}

/// Restitution coefficient of one collision of bodies with effective mass `m_star` (kg),
/// Hertz coefficient `hertz` (N/m^1.5), Tsuji `alpha`, impact speed `v0` (m/s).
pub fn collision_restitution(
    m_star: f64,
    hertz: f64,
    alpha: f64,
    v0: f64,
    law: ContactLaw,
) -> Result<f64, RestitutionError> {
    if !(alpha.is_finite() && alpha >= 0.0) {
        return Err(RestitutionError::BadAlpha { alpha });
    }
    let sys = Collision {
        m_star,
        hertz,
        damping: alpha * (m_star * hertz).sqrt(),
        law,
        v0,
    };
    let tc = hertz_contact_time(m_star, hertz, v0);
    // Heavily damped clipped collisions separate slowly: a long window.
    let periods = 400.0;
    let u0 = [0.0];
    let v0s = [v0];
    let problem = Problem {
        u0: &u0,
        v0: &v0s,
        t_end: periods * tc,
        interval: tc / 2000.0,
    };
    let settings = RkSettings {
        rtol: 1e-12,
        atol: 1e-12,
        ..RkSettings::default()
    };
    // Previous sample (t, x, v, a) to locate the crossing of delta = 0 downward.
    let mut prev: Option<(f64, f64, f64)> = None;
    type Sample = (f64, f64, f64);
    let mut crossing: Option<(Sample, Sample)> = None;
    let mut entered = false;
    Dop853::new(settings).integrate(
        &sys,
        &problem,
        &mut |t: f64, u: &[f64], v: &[f64], _d: f64| {
            let cur = (t, u[0], v[0]);
            if u[0] > 0.0 {
                entered = true;
            }
            if entered && u[0] <= 0.0 {
                if let Some(p) = prev {
                    crossing = Some((p, cur));
                }
                return ControlFlow::Break(());
            }
            prev = Some(cur);
            ControlFlow::Continue(())
        },
    )?;
    let ((t0, x0, v0a), (t1, x1, v1)) =
        crossing.ok_or(RestitutionError::NoSeparation { alpha, periods })?;
    // Cubic Hermite of x on [t0, t1] from x and v; its root, then v there.
    let h = t1 - t0;
    let hx = |s: f64| {
        let (s2, s3) = (s * s, s * s * s);
        (2.0 * s3 - 3.0 * s2 + 1.0) * x0
            + (s3 - 2.0 * s2 + s) * h * v0a
            + (-2.0 * s3 + 3.0 * s2) * x1
            + (s3 - s2) * h * v1
    };
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if hx(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let s = 0.5 * (lo + hi);
    // Velocity varies little over one sample near separation: linear interpolation.
    let v_sep = v0a + s * (v1 - v0a);
    Ok(-v_sep / v0)
}

/// e(alpha) for the law (scale-free: unit mass, stiffness and speed).
///
/// ```
/// use beadfit_model::contact::ContactLaw;
/// let e = beadfit_model::restitution::restitution(0.0, ContactLaw::default()).unwrap();
/// assert!((e - 1.0).abs() < 1e-8);
/// ```
pub fn restitution(alpha: f64, law: ContactLaw) -> Result<f64, RestitutionError> {
    collision_restitution(1.0, 1.0, alpha, 1.0, law)
}

struct AlphaRoot {
    law: ContactLaw,
    target: f64,
}

impl CostFunction for AlphaRoot {
    type Param = f64;
    type Output = f64;
    fn cost(&self, alpha: &f64) -> Result<f64, argmin::core::Error> {
        Ok(restitution(*alpha, self.law)? - self.target)
    }
}

/// alpha(e): the inverse of [`restitution`] by Brent's method (argmin's `BrentRoot`) on
/// alpha in [0, [`alpha_max`]], to 1e-10 in alpha.
pub fn alpha_from_restitution(e: f64, law: ContactLaw) -> Result<f64, RestitutionError> {
    let amax = alpha_max(law);
    let e_min = restitution(amax, law)?;
    if !(e.is_finite() && e >= e_min && e <= 1.0) {
        return Err(RestitutionError::BadRestitution {
            e,
            e_min,
            alpha_max: amax,
        });
    }
    if e == 1.0 {
        return Ok(0.0);
    }
    let res = Executor::new(
        AlphaRoot { law, target: e },
        BrentRoot::new(0.0, amax, 1e-10),
    )
    .configure(|s| s.max_iters(200))
    .run()
    .map_err(|err| RestitutionError::Root(err.to_string()))?;
    res.state
        .best_param
        .or(res.state.param)
        .ok_or_else(|| RestitutionError::Root("no estimate returned".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn no_damping_means_elastic_rebound() {
        let e = restitution(0.0, ContactLaw::default()).unwrap();
        assert_relative_eq!(e, 1.0, epsilon = 1e-8);
    }

    #[test]
    fn restitution_decreases_with_alpha() {
        let law = ContactLaw::default();
        let es: Vec<f64> = [0.0, 0.01, 0.05, 0.118, 0.3, 0.6, 1.0]
            .iter()
            .map(|&a| restitution(a, law).unwrap())
            .collect();
        for w in es.windows(2) {
            assert!(w[1] < w[0], "{es:?}");
        }
        let clipped = ContactLaw { clip_tensile: true };
        let ec: Vec<f64> = [0.0, 0.1, 0.3, 1.0]
            .iter()
            .map(|&a| restitution(a, clipped).unwrap())
            .collect();
        for w in ec.windows(2) {
            assert!(w[1] < w[0], "{ec:?}");
        }
    }

    #[test]
    fn restitution_does_not_depend_on_impact_speed() {
        // Steel beads of the reference chain, dimensional integration.
        let r: f64 = 9.525e-3;
        let m = 7780.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let a = crate::contact::hertz_coefficient(210e9, 0.28, r, 210e9, 0.28, r);
        for law in [ContactLaw::default(), ContactLaw { clip_tensile: true }] {
            let e_ref = restitution(0.3, law).unwrap();
            for v0 in [0.1, 1.0, 10.0] {
                let e = collision_restitution(m / 2.0, a, 0.3, v0, law).unwrap();
                assert!((e - e_ref).abs() < 1e-6, "v0 {v0}: {e} vs {e_ref}");
            }
        }
    }

    #[test]
    fn alpha_of_e_inverts_e_of_alpha() {
        let law = ContactLaw::default();
        for alpha in [0.01, 0.118, 0.3, 0.9] {
            let e = restitution(alpha, law).unwrap();
            let back = alpha_from_restitution(e, law).unwrap();
            assert_relative_eq!(back, alpha, max_relative = 1e-6);
        }
    }

    #[test]
    fn out_of_range_requests_are_errors() {
        assert!(matches!(
            restitution(-0.1, ContactLaw::default()),
            Err(RestitutionError::BadAlpha { .. })
        ));
        assert!(matches!(
            alpha_from_restitution(1.5, ContactLaw::default()),
            Err(RestitutionError::BadRestitution { .. })
        ));
    }
}
