//! Coefficient of restitution of the contact laws (docs/model.md, "Restitution";
//! [`crate::contact`]).
//!
//! One two-body collision is integrated in the relative coordinate `delta` (overlap):
//!
//! ```text
//! m* delta'' = -F(delta, delta'),   delta(0) = 0,   delta'(0) = v0,
//! F = A delta^(3/2) + alpha sqrt(m* A) delta^(1/4) delta'        (Tsuji; paper eqs. 5, 7)
//! F = A delta^(3/2) + gamma A delta^(1/2) delta'                 (Kuwabara-Kono)
//! ```
//!
//! until the bodies separate (`delta` returns to 0); `e = -delta'(t_sep) / v0`.
//! Substituting `delta = L x`, `t = T s` with `L = (m* v0^2 / A)^(2/5)`, `T = L / v0`
//! removes m*, A and v0: **for Tsuji's law e depends on alpha alone** (and on whether
//! tension is clipped). For Kuwabara-Kono's the damping term keeps the factor
//! `b = gamma (A / m*)^(2/5) v0^(1/5)` ([`kuwabara_kono_b`]): e depends on `b` alone, so
//! it falls with the impact speed as `v0^(1/5)` enters. Its small-`b` expansion
//! ([`kuwabara_kono_series`]) is the closed-form check of Ramirez, Poeschel, Brilliantov
//! & Schwager (1999, *Phys. Rev. E* 60:4465) and Schwager & Poeschel (2008, *Phys. Rev.
//! E* 78:051304), whose `beta v^(1/5)` is this `b`.
//!
//! For the standard linear solid (`F = A g + r A (g - w)`, `w' = (g - w) / tau`,
//! [`crate::contact`]) the same substitution leaves `r` and `tau / T`: e depends on the
//! speed through `tau / T` ([`sls_collision_restitution`]). Two closed-form checks: for
//! `tau << T`, `w = g - tau g' + O(tau^2)` and the force is Kuwabara-Kono's with
//! `gamma = 3/2 r tau`, so e follows [`kuwabara_kono_series`]; for `tau >> T`, `w` is
//! `1/tau` times the integral of `g` and `1 - e` falls as `1 / tau`; both limits are
//! elastic (e = 1).
//!
//! **Mass convention.** beadfit's alpha multiplies `sqrt(m* A)` with the *effective* mass
//! `m* = m_a m_b / (m_a + m_b)` of the pair (`m_N` for the wall), as in docs/model.md and the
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
    /// A law [`collision_restitution`] cannot take: the standard linear solid has two
    /// parameters ([`sls_collision_restitution`]).
    #[error("the `{law}` law has two parameters (ratio, tau): use sls_collision_restitution")]
    TwoParameterLaw {
        /// The law.
        law: crate::contact::ContactLawKind,
    },
    /// A standard-linear-solid parameter out of range (`ratio >= 0`, `tau > 0`, finite).
    #[error("{name} = {value} is not allowed: it must be a finite number {bound}")]
    BadParameter {
        /// `ratio` or `tau`.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must be.
        bound: &'static str,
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
    /// The standard linear solid's `1 / tau` (unused by the other laws).
    relaxation_rate: f64,
    law: ContactLaw,
    v0: f64,
}

impl Collision {
    /// `(delta'', w')` at `(delta, rate, w)`, and the power `(F - F_el) rate`.
    fn rates(&self, x: f64, v: f64, w: f64) -> (f64, f64, f64) {
        let (f, dw) = if self.law.kind.has_internal_state() {
            self.law
                .force_internal(x, w, self.hertz, self.damping, self.relaxation_rate)
        } else {
            (self.law.force(x, v, self.hertz, self.damping), 0.0)
        };
        (-f.total / self.m_star, dw, f.dissipated_power(v))
    }
}

impl MechanicalSystem for Collision {
    fn dof(&self) -> usize {
        1
    }
    /// Without the internal state (a caller that does not integrate it): relaxed,
    /// `w = g`, as [`crate::chain::Chain`]'s.
    fn accelerations(&self, _t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64 {
        let (acc, _, p) = self.rates(u[0], v[0], crate::contact::hertz_power(u[0]));
        a[0] = acc;
        p
    }
    fn internal_dof(&self) -> usize {
        usize::from(self.law.kind.has_internal_state())
    }
    fn internal_scale(&self) -> f64 {
        (self.m_star * self.v0 * self.v0 / self.hertz).powf(0.6)
    }
    fn accelerations_internal(
        &self,
        _t: f64,
        u: &[f64],
        v: &[f64],
        z: &[f64],
        a: &mut [f64],
        dz: &mut [f64],
        _active: usize,
    ) -> f64 {
        let (acc, dw, p) = self.rates(u[0], v[0], z.first().copied().unwrap_or(0.0));
        a[0] = acc;
        if let Some(d) = dz.first_mut() {
            *d = dw;
        }
        p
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

/// The first-order coefficient of Kuwabara-Kono's restitution,
/// `C1 = sqrt(pi) Gamma(3/5) / (2^(1/5) 5^(2/5) Gamma(21/10)) = 1.15344` (Ramirez et al.
/// 1999, eq. 43; the energy lost at first order, `2 b int xi^(1/2) xi'^2 dtau` over the
/// elastic collision, is `(4/5) (5/4)^(3/5) B(3/5, 3/2) = C1`, the same number).
pub fn kuwabara_kono_c1() -> f64 {
    use statrs::function::gamma::gamma;
    std::f64::consts::PI.sqrt() * gamma(0.6) / (2f64.powf(0.2) * 5f64.powf(0.4) * gamma(2.1))
}

/// Kuwabara-Kono's `e(b)` to second order, `1 - C1 b + C2 b^2` with `C2 = 3/5 C1^2`
/// (Ramirez et al. 1999, eq. 44; Schwager & Poeschel 2008 give the whole series
/// `1 + sum_k h_k b^(k/2)`, whose first terms are these: `h_2 = -C1`, `h_4 = C2`). Its
/// error is of order `b^3` for the law as written and `b^(5/2)` with clipped tension
/// (the delayed recovery of Schwager & Poeschel, whose `h_5` is the first new term).
pub fn kuwabara_kono_series(b: f64) -> f64 {
    let c1 = kuwabara_kono_c1();
    1.0 - c1 * b + 0.6 * c1 * c1 * b * b
}

/// Kuwabara-Kono's dimensionless damping of a collision, `b = gamma (A / m*)^(2/5)
/// v0^(1/5)` (module docs): `restitution(b, law)` is its e.
pub fn kuwabara_kono_b(gamma: f64, m_star: f64, hertz: f64, v0: f64) -> f64 {
    gamma * (hertz / m_star).powf(0.4) * v0.powf(0.2)
}

/// Restitution coefficient of one collision of bodies with effective mass `m_star` (kg),
/// Hertz coefficient `hertz` (N/m^1.5), the law's damping parameter `alpha` (Tsuji's
/// alpha, or Kuwabara-Kono's gamma in s), impact speed `v0` (m/s).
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
    if law.kind.has_internal_state() {
        return Err(RestitutionError::TwoParameterLaw { law: law.kind });
    }
    let sys = Collision {
        m_star,
        hertz,
        damping: law.kind.damping_prefactor(alpha, m_star, hertz),
        relaxation_rate: 0.0,
        law,
        v0,
    };
    collide(&sys, alpha)
}

/// Restitution coefficient of one collision under the standard linear solid
/// ([`crate::contact`]; module docs): effective mass `m_star` (kg), relaxed Hertz
/// coefficient `hertz` (N/m^1.5), modulus `ratio` r (>= 0), relaxation time `tau` (s,
/// > 0), impact speed `v0` (m/s), tension clipped or not.
pub fn sls_collision_restitution(
    m_star: f64,
    hertz: f64,
    ratio: f64,
    tau: f64,
    v0: f64,
    clip_tensile: bool,
) -> Result<f64, RestitutionError> {
    if !(ratio.is_finite() && ratio >= 0.0) {
        return Err(RestitutionError::BadParameter {
            name: "ratio",
            value: ratio,
            bound: ">= 0",
        });
    }
    if !(tau.is_finite() && tau > 0.0) {
        return Err(RestitutionError::BadParameter {
            name: "tau",
            value: tau,
            bound: "> 0 (s)",
        });
    }
    let law = ContactLaw {
        clip_tensile,
        kind: crate::contact::ContactLawKind::StandardLinearSolid,
    };
    let sys = Collision {
        m_star,
        hertz,
        damping: law.kind.damping_prefactor(ratio, m_star, hertz),
        relaxation_rate: 1.0 / tau,
        law,
        v0,
    };
    collide(&sys, tau)
}

/// e of the collision `sys` (module docs); `alpha` names it in errors.
fn collide(sys: &Collision, alpha: f64) -> Result<f64, RestitutionError> {
    let (m_star, hertz, v0) = (sys.m_star, sys.hertz, sys.v0);
    let tc = hertz_contact_time(m_star, hertz, v0);
    // Heavily damped clipped collisions separate slowly: a long window.
    let periods = 400.0;
    let settings = RkSettings {
        rtol: 1e-13,
        atol: 1e-14,
        ..RkSettings::default()
    };
    // The samples either side of the first downward crossing of delta = 0, sampled every
    // tc / 2000; then twice again from the sample before it, 1000 times finer each
    // time: the damping force's weight delta^(1/4) (or ^(1/2)) has an unbounded
    // derivative where the bodies part, so an interpolation across the last interval
    // errs by a power of its length below 4 (1.7e-7 in e at tc / 20000 for PTFE's
    // alpha = 0.3, against an independent integration; 1e-11 after refining).
    let ((mut t0, mut x0, mut v0a, mut w0), (mut t1, mut x1, mut v1, mut w1)) =
        crossing(sys, &settings, (0.0, v0, 0.0), periods * tc, tc / 2000.0)?
            .ok_or(RestitutionError::NoSeparation { alpha, periods })?;
    for _ in 0..2 {
        let h = t1 - t0;
        match crossing(sys, &settings, (x0, v0a, w0), 2.0 * h, h / 1000.0)? {
            Some(((ta, xa, va, wa), (tb, xb, vb, wb))) => {
                (t0, x0, v0a, w0, t1, x1, v1, w1) = (t0 + ta, xa, va, wa, t0 + tb, xb, vb, wb);
            }
            None => break,
        }
    }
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
    // The velocity there by cubic Hermite interpolation too, its slopes the
    // accelerations at the two samples.
    let accel = |x: f64, v: f64, w: f64| sys.rates(x, v, w).0;
    let (a0, a1) = (accel(x0, v0a, w0), accel(x1, v1, w1));
    let (s2, s3) = (s * s, s * s * s);
    let v_sep = (2.0 * s3 - 3.0 * s2 + 1.0) * v0a
        + (s3 - 2.0 * s2 + s) * h * a0
        + (-2.0 * s3 + 3.0 * s2) * v1
        + (s3 - s2) * h * a1;
    Ok(-v_sep / v0)
}

/// A sample `(t, delta, rate, w)` of a collision (`w` the internal state, 0 without).
type Sample = (f64, f64, f64, f64);

/// The observer of [`crossing`].
#[derive(Default)]
struct Crossing {
    prev: Option<Sample>,
    found: Option<(Sample, Sample)>,
    entered: bool,
}

impl crate::integrate::Observer for Crossing {
    fn sample(&mut self, t: f64, u: &[f64], v: &[f64], d: f64) -> ControlFlow<()> {
        self.sample_internal(t, u, v, &[], d, 1)
    }
    fn sample_internal(
        &mut self,
        t: f64,
        u: &[f64],
        v: &[f64],
        z: &[f64],
        _d: f64,
        _active: usize,
    ) -> ControlFlow<()> {
        let cur = (t, u[0], v[0], z.first().copied().unwrap_or(0.0));
        if u[0] > 0.0 {
            self.entered = true;
        }
        if self.entered && u[0] <= 0.0 {
            if let Some(p) = self.prev {
                self.found = Some((p, cur));
            }
            return ControlFlow::Break(());
        }
        self.prev = Some(cur);
        ControlFlow::Continue(())
    }
}

/// Integrates `sys` from `(delta, rate, w) = start` for `t_end`, sampled every
/// `interval`, to the first sample with `delta <= 0` after one with `delta > 0`: that
/// sample and the one before it (times since the start), if the bodies part within
/// `t_end`.
fn crossing(
    sys: &Collision,
    settings: &RkSettings,
    start: (f64, f64, f64),
    t_end: f64,
    interval: f64,
) -> Result<Option<(Sample, Sample)>, RestitutionError> {
    let (u0, v0s, w0) = ([start.0], [start.1], [start.2]);
    let problem = Problem {
        u0: &u0,
        v0: &v0s,
        z0: if sys.internal_dof() > 0 { &w0 } else { &[] },
        t_end,
        interval,
    };
    let mut obs = Crossing::default();
    Dop853::new(*settings).integrate(sys, &problem, &mut obs)?;
    Ok(obs.found)
}

/// e(alpha) for the law (scale-free: unit mass, stiffness and speed). For Kuwabara-Kono's
/// law, `alpha` is the dimensionless [`kuwabara_kono_b`].
///
/// ```
/// use beadfit_model::contact::ContactLaw;
/// let e = beadfit_model::restitution::restitution(0.0, ContactLaw::default()).unwrap();
/// assert!((e - 1.0).abs() < 1e-8);
/// ```
pub fn restitution(alpha: f64, law: ContactLaw) -> Result<f64, RestitutionError> {
    collision_restitution(1.0, 1.0, alpha, 1.0, law)
}

/// The restitution of one kind of contact of a chain at one impact speed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ContactRestitution {
    /// The contacts (1-based; contact N is the wall's) that share this pair's values.
    pub contacts: Vec<usize>,
    /// The contact law.
    pub law: crate::contact::ContactLawKind,
    /// Its damping parameter (alpha, gamma in s, or the standard linear solid's tau in
    /// s).
    pub parameter: f64,
    /// The standard linear solid's modulus ratio r (absent for the other laws).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ratio: Option<f64>,
    /// Effective mass m*, kg.
    pub effective_mass: f64,
    /// Hertz coefficient A, N/m^1.5.
    pub hertz: f64,
    /// Relative impact speed, m/s.
    pub speed: f64,
    /// e at that speed.
    pub e: f64,
}

/// e of every distinct contact of `chain` (same m*, A and damping parameter) in a
/// two-body collision at relative speed `v0`: independent of `v0` for Tsuji's law,
/// `e(b(v0))` for Kuwabara-Kono's (module docs).
///
/// # Errors
/// A failed collision.
pub fn chain_restitution(
    chain: &crate::chain::Chain,
    v0: f64,
) -> Result<Vec<ContactRestitution>, RestitutionError> {
    let mut out: Vec<ContactRestitution> = Vec::new();
    for k in 0..chain.len() {
        let (m, a, p) = (chain.effective_mass[k], chain.hertz[k], chain.alpha[k]);
        let ratio = chain.ratio.get(k).copied();
        if a == 0.0 {
            continue; // no wall
        }
        if let Some(c) = out
            .iter_mut()
            .find(|c| c.effective_mass == m && c.hertz == a && c.parameter == p && c.ratio == ratio)
        {
            c.contacts.push(k + 1);
            continue;
        }
        let e = match ratio {
            Some(r) => sls_collision_restitution(m, a, r, p, v0, chain.law.clip_tensile)?,
            None => collision_restitution(m, a, p, v0, chain.law)?,
        };
        out.push(ContactRestitution {
            contacts: vec![k + 1],
            law: chain.law.kind,
            parameter: p,
            ratio,
            effective_mass: m,
            hertz: a,
            speed: v0,
            e,
        });
    }
    Ok(out)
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

/// e(alpha) of one law on an interval of alpha, interpolated: for a posterior that stores
/// e with every draw, where [`restitution`] (two refined collision integrations at rtol
/// 1e-13, about 0.4 ms) would cost a third of the PTFE study's log density.
///
/// **Method.** Barycentric interpolation at the `N + 1` Chebyshev points of the second
/// kind mapped onto `[lo, hi]`, weights `(-1)^j`, halved at the ends (Berrut & Trefethen,
/// "Barycentric Lagrange interpolation", *SIAM Review* 46 (2004) 501-517, eq. 5.2):
/// `p(x) = sum_j w_j e_j / (x - x_j) / sum_j w_j / (x - x_j)`. `N` starts at 16 and
/// doubles, each grid containing the previous one, until the interpolant on `N + 1`
/// points matches e within [`RestitutionCurve::TOLERANCE`] at the `N` points of the
/// next grid, which lie between its nodes; that interpolant is kept. e(alpha) is smooth
/// where the bodies separate, so a
/// few tens of points suffice (on Tsuji's law over [0, 1], the study bounds of PTFE: see
/// the tests); an interval where it is not (near alpha = 2 unclipped, where the rebound
/// vanishes) gives no curve, and the caller computes e directly.
#[derive(Debug, Clone)]
pub struct RestitutionCurve {
    lo: f64,
    hi: f64,
    /// The nodes in alpha.
    nodes: Vec<f64>,
    /// e at the nodes.
    values: Vec<f64>,
    /// Barycentric weights.
    weights: Vec<f64>,
}

impl RestitutionCurve {
    /// Largest gap allowed between the interpolant and e at the check points: 1e-10, ten
    /// times the accuracy of [`restitution`] itself (module docs of `collide`).
    pub const TOLERANCE: f64 = 1e-10;

    /// Largest grid kept: 256 intervals (with its check, 513 evaluations of
    /// [`restitution`], about 0.2 s).
    pub const MAX_INTERVALS: usize = 256;

    /// The curve of `law` on `[lo, hi]` (finite, `0 <= lo < hi`), or None if the
    /// interpolant does not converge within [`RestitutionCurve::MAX_INTERVALS`] or e is
    /// not defined everywhere on the grid.
    pub fn new(law: ContactLaw, lo: f64, hi: f64) -> Option<Self> {
        if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi > lo) {
            return None;
        }
        let node = |j: usize, n: usize| {
            let x = (std::f64::consts::PI * j as f64 / n as f64).cos();
            0.5 * (hi + lo) + 0.5 * (hi - lo) * x
        };
        let e = |alpha: f64| restitution(alpha, law).ok().filter(|e| e.is_finite());
        let mut n = 16;
        let mut values: Vec<f64> = (0..=n).map(|j| e(node(j, n))).collect::<Option<_>>()?;
        while n <= Self::MAX_INTERVALS {
            let curve = Self::on_grid(lo, hi, n, values.clone(), node);
            // The finer grid: the old points at even indices, new ones at odd.
            let mut finer = Vec::with_capacity(2 * n + 1);
            let mut worst: f64 = 0.0;
            for j in 0..=2 * n {
                if j % 2 == 0 {
                    finer.push(values[j / 2]);
                } else {
                    let alpha = node(j, 2 * n);
                    let v = e(alpha)?;
                    let p = curve.eval(alpha).expect("a grid point is in the interval");
                    worst = worst.max((p - v).abs());
                    finer.push(v);
                }
            }
            if worst <= Self::TOLERANCE {
                return Some(curve);
            }
            n *= 2;
            values = finer;
        }
        None
    }

    fn on_grid(
        lo: f64,
        hi: f64,
        n: usize,
        values: Vec<f64>,
        node: impl Fn(usize, usize) -> f64,
    ) -> Self {
        let weights = (0..=n)
            .map(|j| {
                let w = if j % 2 == 0 { 1.0 } else { -1.0 };
                if j == 0 || j == n {
                    0.5 * w
                } else {
                    w
                }
            })
            .collect();
        RestitutionCurve {
            lo,
            hi,
            nodes: (0..=n).map(|j| node(j, n)).collect(),
            values,
            weights,
        }
    }

    /// e at `alpha`; None outside the curve's interval `[lo, hi]`.
    pub fn eval(&self, alpha: f64) -> Option<f64> {
        if !(alpha >= self.lo && alpha <= self.hi) {
            return None;
        }
        let (mut num, mut den) = (0.0, 0.0);
        for ((&x, &v), &w) in self.nodes.iter().zip(&self.values).zip(&self.weights) {
            let d = alpha - x;
            if d == 0.0 {
                return Some(v);
            }
            let c = w / d;
            num += c * v;
            den += c;
        }
        Some(num / den)
    }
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
        let clipped = ContactLaw::tsuji(true);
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
        for law in [ContactLaw::default(), ContactLaw::tsuji(true)] {
            let e_ref = restitution(0.3, law).unwrap();
            for v0 in [0.1, 1.0, 10.0] {
                let e = collision_restitution(m / 2.0, a, 0.3, v0, law).unwrap();
                assert!((e - e_ref).abs() < 1e-6, "v0 {v0}: {e} vs {e_ref}");
            }
        }
    }

    #[test]
    fn first_kuwabara_kono_coefficient_is_the_published_one() {
        // Ramirez et al. (1999) print C1 = 1.15344 and C2 = 0.79826.
        let c1 = kuwabara_kono_c1();
        assert!((c1 - 1.15344).abs() < 1e-5, "{c1}");
        assert!((0.6 * c1 * c1 - 0.79826).abs() < 5e-5);
    }

    fn kk(clip: bool) -> ContactLaw {
        ContactLaw {
            clip_tensile: clip,
            kind: crate::contact::ContactLawKind::KuwabaraKono,
        }
    }

    #[test]
    fn kuwabara_kono_restitution_follows_the_series_to_its_order() {
        let scaled = |clip: bool, order: f64, b: f64| {
            (restitution(b, kk(clip)).unwrap() - kuwabara_kono_series(b)) / b.powf(order)
        };
        // As written, the two-term series errs by O(b^3): the scaled error settles to a
        // constant (measured -0.51 at b = 0.02-0.08; a wrong C1 or C2 would make it grow
        // as 1/b^2 or 1/b). Below b = 0.02 the integration's own 1e-9 shows.
        let s3: Vec<f64> = [0.02, 0.04, 0.08]
            .iter()
            .map(|&b| scaled(false, 3.0, b))
            .collect();
        for x in &s3 {
            assert!((x - s3[0]).abs() < 0.05 * s3[0].abs(), "{s3:?}");
        }
        // With clipped tension (Schwager & Poeschel's delayed recovery) the first new
        // term is h_5 b^(5/2): the scaled error is h_5 + O(b^(1/2)). Through b = 0.02
        // and 0.04 that gives h_5 = 0.275 (measured), positive: the bodies part
        // before the overlap is gone and keep more of their speed.
        let (b1, b2) = (0.02f64, 0.04f64);
        let (y1, y2) = (scaled(true, 2.5, b1), scaled(true, 2.5, b2));
        let slope = (y2 - y1) / (b2.sqrt() - b1.sqrt());
        let h5 = y1 - slope * b1.sqrt();
        assert!(h5 > 0.2 && h5 < 0.35, "h5 {h5} ({y1}, {y2})");
    }

    #[test]
    fn kuwabara_kono_restitution_depends_on_speed_through_b_alone() {
        // The PTFE beads of the reference chain with gamma = 36 us (e about 0.6 at
        // 1.29 m/s): dimensional collisions at the paper's speeds against the
        // scale-free e(b); e falls with speed.
        let r: f64 = 9.525e-3;
        let m = 2151.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let a = crate::contact::hertz_coefficient(856.4e6, 0.46, r, 856.4e6, 0.46, r);
        let gamma = 3.6e-5;
        let mut last = 1.0;
        for v0 in [0.8, 1.29, 1.8] {
            let e = collision_restitution(m / 2.0, a, gamma, v0, kk(false)).unwrap();
            let b = kuwabara_kono_b(gamma, m / 2.0, a, v0);
            let e_b = restitution(b, kk(false)).unwrap();
            assert!((e - e_b).abs() < 1e-7, "v0 {v0}: {e} vs {e_b}");
            // The two-term series at these b (0.39-0.45) is off by its b^3 term.
            let off = (e - kuwabara_kono_series(b)) / b.powi(3);
            assert!(
                off < 0.0 && off > -0.6,
                "v0 {v0}: b {b}, scaled error {off}"
            );
            assert!(e < last && e > 0.4 && e < 0.8, "v0 {v0}: e {e}");
            last = e;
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

    /// The standard linear solid's collision in units of m*, A and v0 (so T = 1).
    fn sls(ratio: f64, tau: f64) -> f64 {
        sls_collision_restitution(1.0, 1.0, ratio, tau, 1.0, false).unwrap()
    }

    #[test]
    fn a_fast_relaxing_solid_is_kuwabara_kono_with_gamma_three_halves_r_tau() {
        // w = g - tau g' + ...: F = A g + (3/2) r tau A delta^(1/2) delta' + ..., so the
        // gap e(tau) - e_KK(gamma = 3/2 r tau), relative to the loss 1 - e = O(tau),
        // vanishes with tau. The expansion's next term, tau^2 g'', is singular where the
        // bodies part (g'' ~ delta^(-1/2)), so the gap's order is fractional, as in
        // Schwager & Poeschel's half-integer series: measured 1.5 (relative gaps 2.43e-3,
        // 8.35e-4 at tau/T = 0.02, 0.01). Asserted: between first and second order.
        let r = 0.5;
        let gap = |tau: f64| {
            let kk = collision_restitution(1.0, 1.0, 1.5 * r * tau, 1.0, kk(false)).unwrap();
            let e = sls(r, tau);
            println!("tau/T = {tau}: SLS e = {e:.9}, Kuwabara-Kono e = {kk:.9}");
            (e - kk).abs() / (1.0 - kk)
        };
        let (g2, g1) = (gap(0.02), gap(0.01));
        println!("relative gaps {g2:.3e}, {g1:.3e} (ratio {:.3})", g2 / g1);
        assert!(g1 < 0.05, "gap {g1}");
        assert!((2.0..4.0).contains(&(g2 / g1)), "ratio {}", g2 / g1);
        // And against the closed-form series of the Kuwabara-Kono limit.
        let b = 1.5 * r * 0.005;
        let e = sls(r, 0.005);
        let series = kuwabara_kono_series(b);
        assert!(
            (e - series).abs() < 0.05 * (1.0 - series),
            "{e} vs series {series}"
        );
    }

    #[test]
    fn a_slowly_relaxing_solid_loses_energy_as_one_over_tau() {
        // w = (1/tau) int g dt + O(tau^-2): the loss is O(1/tau), elastic in the limit.
        let r = 0.5;
        let loss = |tau: f64| 1.0 - sls(r, tau);
        let (l1, l2, l4) = (loss(100.0), loss(200.0), loss(400.0));
        println!("1 - e at tau/T = 100, 200, 400: {l1:.3e} {l2:.3e} {l4:.3e}");
        assert!(l1 > 0.0 && l1 < 0.05, "{l1}");
        for ratio in [l1 / l2, l2 / l4] {
            assert!((1.8..2.2).contains(&ratio), "{ratio}");
        }
        // Both limits are elastic; the loss peaks in between.
        let mid = loss(0.3);
        assert!(mid > 10.0 * l1 && mid > 10.0 * loss(0.001), "{mid}");
    }

    #[test]
    fn the_solid_s_restitution_depends_on_speed_through_tau_over_t_alone() {
        // m* delta'' = -A g - r A (g - w) with delta = L x, t = T s leaves r and tau / T.
        let (m, a, v0): (f64, f64, f64) = (3.9e-3, 5.0e7, 1.7);
        let length = (m * v0 * v0 / a).powf(0.4);
        let time = length / v0;
        for tau in [0.05, 0.3, 2.0] {
            let e = sls_collision_restitution(m, a, 1.0, tau * time, v0, false).unwrap();
            assert!((e - sls(1.0, tau)).abs() < 1e-9, "{e} vs {}", sls(1.0, tau));
        }
        // At a fixed tau the restitution moves with the speed (here: below the loss
        // peak, faster strikes have shorter contacts and lose more).
        let at = |v: f64| sls_collision_restitution(m, a, 1.0, 3e-5, v, false).unwrap();
        assert!(at(0.8) > at(1.29) && at(1.29) > at(1.8));
    }

    #[test]
    fn the_solid_s_parameters_are_checked() {
        for (r, tau) in [
            (-0.1, 1.0),
            (f64::NAN, 1.0),
            (0.5, 0.0),
            (0.5, f64::INFINITY),
        ] {
            assert!(sls_collision_restitution(1.0, 1.0, r, tau, 1.0, false).is_err());
        }
        let law = ContactLaw {
            clip_tensile: false,
            kind: crate::contact::ContactLawKind::StandardLinearSolid,
        };
        assert!(matches!(
            collision_restitution(1.0, 1.0, 0.5, 1.0, law),
            Err(RestitutionError::TwoParameterLaw { .. })
        ));
    }

    #[test]
    fn the_interpolated_curve_matches_e_on_tsuji_s_law() {
        for clip_tensile in [false, true] {
            let law = ContactLaw {
                clip_tensile,
                ..ContactLaw::default()
            };
            let curve = RestitutionCurve::new(law, 0.0, 1.0).expect("converges on [0, 1]");
            assert!(curve.nodes.len() <= RestitutionCurve::MAX_INTERVALS + 1);
            // Points off every grid the construction saw (an irrational step).
            let mut worst: f64 = 0.0;
            for k in 0..40 {
                let alpha = (k as f64 * 0.618_033_988_749_895).fract();
                let direct = restitution(alpha, law).unwrap();
                worst = worst.max((curve.eval(alpha).unwrap() - direct).abs());
            }
            assert!(
                worst < RestitutionCurve::TOLERANCE,
                "clip {clip_tensile}: {worst:e}"
            );
            assert_eq!(curve.eval(0.0), Some(restitution(0.0, law).unwrap()));
            assert!(curve.eval(1.5).is_none() && curve.eval(-0.1).is_none());
        }
    }

    #[test]
    fn no_curve_where_e_is_not_smooth_or_not_defined() {
        // Unclipped, the rebound vanishes near alpha = 2 and the bodies stay together
        // past it: no interpolant, the caller computes e directly.
        assert!(RestitutionCurve::new(ContactLaw::default(), 1.5, 3.0).is_none());
        assert!(RestitutionCurve::new(ContactLaw::default(), 0.0, f64::INFINITY).is_none());
        assert!(RestitutionCurve::new(ContactLaw::default(), 0.5, 0.5).is_none());
    }
}
