//! The contact laws: Hertz elasticity plus a damping force (docs/model.md, "Contact law"; the
//! seed paper's eqs. 5-7).
//!
//! For a contact with overlap `delta > 0` and overlap rate `rate = d(delta)/dt`, with
//! `[contact] law` ([`ContactLawKind`]):
//!
//! ```text
//! "tsuji" (default):  F = A delta^(3/2) + alpha sqrt(m* A) delta^(1/4) rate   (eqs. 5, 7)
//! "kuwabara_kono":    F = A delta^(3/2) + gamma A delta^(1/2) rate
//! "standard_linear_solid":
//!                     F = A g + r A (g - w),   g = delta^(3/2),   w' = (g - w) / tau
//! ```
//!
//! The second is the viscoelastic law of Kuwabara & Kono (1987, *Jpn. J. Appl. Phys.*
//! 26:1230) and Brilliantov et al. (1996, *Phys. Rev. E* 53:5382), whose dissipative
//! constant (their `3/2 A`) is `gamma` here, a time (s): a material pair property like
//! Tsuji's dimensionless alpha. Its damping grows with the overlap's scale, so its
//! restitution falls with the impact speed and it breaks the speed scaling
//! ([`crate::scaling`]); Tsuji's alpha was chosen to keep it (Tsuji et al. 1992).
//! Both write the force as `F = A delta^(3/2) + c w(delta) rate` with a prefactor `c`
//! per contact ([`ContactLawKind::damping_prefactor`]) and `w = delta^(1/4)` or
//! `delta^(1/2)`.
//!
//! The third is a Hertz contact of a **standard linear solid** (Zener), the simplest
//! viscoelastic solid with a relaxing modulus, `E(t) = E (1 + r e^(-t/tau))`: relaxed
//! (long-time) modulus `E`, instantaneous modulus `(1 + r) E`, relaxation time `tau`.
//! By the elastic-viscoelastic correspondence of Lee & Radok (1960, *J. Appl. Mech.*
//! 27:438) the Hertz force of a growing contact is the hereditary integral
//! `F(t) = int_0^t A(t - s) d/ds[delta^(3/2)] ds` with `A(t)` the Hertz coefficient of
//! `E(t)`; for this `E(t)`, `F = A g + r A h` with `h = int e^(-(t-s)/tau) dg(s)`, and
//! `h = g - w` where `w` relaxes toward `g`: `w' = (g - w) / tau`. So each contact
//! carries one internal variable `w` (m^(3/2); [`crate::integrate::MechanicalSystem::internal_dof`]),
//! zero for a contact at rest (a precompressed contact starts relaxed, `w = g`). Its
//! limits are elastic: for `tau -> 0`, `w = g` and `F = A g` (relaxed); for
//! `tau -> infinity`, `w = 0` and `F = (1 + r) A g` (instantaneous); between, energy is
//! lost, most where `tau` is near the contact time, so restitution depends on the impact
//! speed through `tau / T_c(V)` (and `r`). The material pair's `ratio` `r >= 0` and
//! `tau > 0` (s) are its parameters; `youngs_modulus` is the relaxed `E`. Lee-Radok's
//! integral holds while the contact area grows; as the area shrinks it is the usual
//! approximation of discrete-element codes (Ting 1966 gives the exact, costlier
//! treatment). While the contact is open `F = 0` and `w` relaxes toward 0.
//!
//! `F = 0` while `delta <= 0` (numerically: while `delta <=` [`NEGLIGIBLE_OVERLAP`]).
//! By default the sum is used as written (Tsuji's model:
//! the damping part may make the total briefly tensile near separation); with
//! [`ContactLaw::clip_tensile`] the total is clipped at zero.
//!
//! Powers are computed with square roots only (`delta^(3/2) = delta sqrt(delta)`,
//! `delta^(1/4) = sqrt(sqrt(delta))`), never `powf`: this is the hot path.

use serde::{Deserialize, Serialize};

/// Overlaps at or below this (m) count as open contacts: 1e-100 m, 65 orders of magnitude
/// below the Planck length, where the force `A delta^(3/2)` is about 1e-140 N.
///
/// Ours (docs/model.md says "while delta > 0"): ahead of a wave the Hertz chain's precursor
/// decays doubly exponentially (each bead moves by about the 3/2 power of the one behind
/// it), so without a floor the beads ahead of the front pass through the subnormal range,
/// where x86 multiplications and square roots take microcode assists of ~100 cycles each
/// (measured: the steel RKN4 run spent more than half its force evaluations' time there).
/// With the floor the precursor stops near 1e-150 m and the beads beyond stay exactly at
/// rest. Every value a force of 1e-140 N is added to is larger by far more than 1/ulp
/// (1e16), so the motion of everything above the floor is unchanged to the last bit: the
/// observables and the PTFE posterior's log density are bit-identical with and without it
/// (checked when it was introduced); only the precursor's values below ~1e-100 m differ.
pub const NEGLIGIBLE_OVERLAP: f64 = 1e-100;

/// Hertz coefficient of two spheres (docs/model.md; paper eq. 6):
/// `A = 4/3 E* sqrt(R*)`, `1/E* = (1-nu_a^2)/E_a + (1-nu_b^2)/E_b`, `R* = R_a R_b/(R_a+R_b)`.
///
/// For identical beads this is the paper's eq. 4, `A = E sqrt(2R) / (3 (1 - nu^2))`:
/// ```
/// let (e, nu, r) = (210e9, 0.28, 9.525e-3);
/// let a = beadfit_model::contact::hertz_coefficient(e, nu, r, e, nu, r);
/// let paper = e * (2.0 * r).sqrt() / (3.0 * (1.0 - nu * nu));
/// assert!((a - paper).abs() < 1e-9 * paper);
/// ```
pub fn hertz_coefficient(e_a: f64, nu_a: f64, r_a: f64, e_b: f64, nu_b: f64, r_b: f64) -> f64 {
    let e_star = 1.0 / ((1.0 - nu_a * nu_a) / e_a + (1.0 - nu_b * nu_b) / e_b);
    let r_star = r_a * r_b / (r_a + r_b);
    4.0 / 3.0 * e_star * r_star.sqrt()
}

/// Hertz coefficient of a sphere on an elastic half-space (the wall, paper eq. 6 with
/// n = N): `R* = R`.
pub fn hertz_coefficient_wall(e: f64, nu: f64, r: f64, e_wall: f64, nu_wall: f64) -> f64 {
    let e_star = 1.0 / ((1.0 - nu * nu) / e + (1.0 - nu_wall * nu_wall) / e_wall);
    4.0 / 3.0 * e_star * r.sqrt()
}

/// Which damping force a contact has (module docs; `[contact] law` of a setup).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactLawKind {
    /// Tsuji: `alpha sqrt(m* A) delta^(1/4) rate` (docs/model.md; paper eq. 7). The default.
    #[default]
    Tsuji,
    /// Kuwabara-Kono: `gamma A delta^(1/2) rate` (module docs).
    KuwabaraKono,
    /// Standard linear solid: `F = A g + r A (g - w)`, `w' = (g - w) / tau` (module
    /// docs). Integrated by the Runge-Kutta methods only (dop853, dopri5).
    StandardLinearSolid,
}

impl ContactLawKind {
    /// The name used in setup files (`"tsuji"`, `"kuwabara_kono"`).
    pub fn name(self) -> &'static str {
        match self {
            ContactLawKind::Tsuji => "tsuji",
            ContactLawKind::KuwabaraKono => "kuwabara_kono",
            ContactLawKind::StandardLinearSolid => "standard_linear_solid",
        }
    }

    /// The name of the law's damping parameter in setup files (`alpha`, `gamma`, or the
    /// standard linear solid's relaxation time `tau`, s).
    pub fn parameter(self) -> &'static str {
        match self {
            ContactLawKind::Tsuji => "alpha",
            ContactLawKind::KuwabaraKono => "gamma",
            ContactLawKind::StandardLinearSolid => "tau",
        }
    }

    /// The law's second parameter, if it has one: the standard linear solid's modulus
    /// `ratio` `r` (instantaneous over relaxed, minus 1).
    pub fn second_parameter(self) -> Option<&'static str> {
        match self {
            ContactLawKind::StandardLinearSolid => Some("ratio"),
            _ => None,
        }
    }

    /// Whether a contact of this law has an internal variable (module docs).
    pub fn has_internal_state(self) -> bool {
        matches!(self, ContactLawKind::StandardLinearSolid)
    }

    /// The damping prefactor `c` of a contact with damping parameter `p` (Tsuji's alpha,
    /// Kuwabara-Kono's gamma in s, or the standard linear solid's `ratio`), effective
    /// mass `m_star` and Hertz coefficient `a`: `alpha sqrt(m* A)` (paper eq. 7),
    /// `gamma A` or `r A`.
    pub fn damping_prefactor(self, p: f64, m_star: f64, a: f64) -> f64 {
        match self {
            ContactLawKind::Tsuji => p * (m_star * a).sqrt(),
            ContactLawKind::KuwabaraKono | ContactLawKind::StandardLinearSolid => p * a,
        }
    }

    /// Whether the law keeps the striker-speed scaling of docs/model.md ("Scaling symmetry");
    /// the standard linear solid's `tau` is a fixed time, so it does not.
    pub fn is_scale_free(self) -> bool {
        matches!(self, ContactLawKind::Tsuji)
    }
}

impl std::fmt::Display for ContactLawKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Settings of the force law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactLaw {
    /// Clip the total contact force at zero (no tension). Default `false`: the law as
    /// written (docs/model.md).
    pub clip_tensile: bool,
    /// The damping force. Default [`ContactLawKind::Tsuji`].
    pub kind: ContactLawKind,
}

impl ContactLaw {
    /// Tsuji's law with or without clipping.
    pub fn tsuji(clip_tensile: bool) -> Self {
        ContactLaw {
            clip_tensile,
            kind: ContactLawKind::Tsuji,
        }
    }
}

/// One contact's force and the elastic part of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    /// Total force (compressive positive), N.
    pub total: f64,
    /// Elastic (Hertz) part `A delta^(3/2)`, N.
    pub elastic: f64,
}

impl ContactForce {
    /// Power dissipated by the contact, `(F - F_elastic) * rate` (W). For the unclipped law
    /// this is `gamma rate^2 >= 0` (docs/model.md, "Energy bookkeeping").
    #[inline(always)]
    pub fn dissipated_power(&self, rate: f64) -> f64 {
        (self.total - self.elastic) * rate
    }
}

impl ContactLaw {
    /// Contact force for overlap `delta`, overlap rate `rate`, Hertz coefficient `a` and
    /// damping prefactor `c` ([`ContactLawKind::damping_prefactor`]; docs/model.md; paper
    /// eqs. 5, 7; module docs).
    #[inline(always)]
    pub fn force(&self, delta: f64, rate: f64, a: f64, c: f64) -> ContactForce {
        if delta <= NEGLIGIBLE_OVERLAP {
            return ContactForce {
                total: 0.0,
                elastic: 0.0,
            };
        }
        let s = delta.sqrt();
        let elastic = a * delta * s;
        let weight = match self.kind {
            ContactLawKind::Tsuji => s.sqrt(),
            ContactLawKind::KuwabaraKono => s,
            // Without its internal variable: the contact fully relaxed (w = g).
            ContactLawKind::StandardLinearSolid => 0.0,
        };
        let mut total = elastic + c * weight * rate;
        if self.clip_tensile && total < 0.0 {
            total = 0.0;
        }
        ContactForce { total, elastic }
    }
}

impl ContactLaw {
    /// Contact force of the standard linear solid (module docs) for overlap `delta`,
    /// internal variable `w`, Hertz coefficient `a` (relaxed modulus) and prefactor
    /// `c = r A`, with the rate `w' = (g - w) / tau` for `inv_tau = 1 / tau`:
    /// `(force, w')`. Open (`delta <=` [`NEGLIGIBLE_OVERLAP`]): `F = 0`, `w' = -w / tau`.
    #[inline(always)]
    pub fn force_internal(
        &self,
        delta: f64,
        w: f64,
        a: f64,
        c: f64,
        inv_tau: f64,
    ) -> (ContactForce, f64) {
        let (g, open) = if delta > NEGLIGIBLE_OVERLAP {
            (delta * delta.sqrt(), false)
        } else {
            (0.0, true)
        };
        let elastic = a * g;
        let mut total = if open { 0.0 } else { elastic + c * (g - w) };
        if self.clip_tensile && total < 0.0 {
            total = 0.0;
        }
        (ContactForce { total, elastic }, (g - w) * inv_tau)
    }
}

/// `g = delta^(3/2)` of an overlap (zero at or below [`NEGLIGIBLE_OVERLAP`]): the Hertz
/// force per unit coefficient, and the standard linear solid's relaxed internal state.
#[inline]
pub fn hertz_power(delta: f64) -> f64 {
    if delta > NEGLIGIBLE_OVERLAP {
        delta * delta.sqrt()
    } else {
        0.0
    }
}

/// Elastic potential energy of a Hertz contact, `2/5 A delta^(5/2)` (docs/model.md); zero at
/// or below [`NEGLIGIBLE_OVERLAP`], like the force.
#[inline]
pub fn hertz_potential(delta: f64, a: f64) -> f64 {
    if delta <= NEGLIGIBLE_OVERLAP {
        0.0
    } else {
        0.4 * a * delta * delta * delta.sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn force_is_zero_without_overlap() {
        let law = ContactLaw::default();
        let f = law.force(-1e-6, -3.0, 1e10, 1e3);
        assert_eq!(f.total.to_bits(), 0.0f64.to_bits());
    }

    #[test]
    fn elastic_force_is_the_derivative_of_the_potential() {
        let (a, d, h) = (1.3e10, 2.0e-5, 1e-10);
        let dp = (hertz_potential(d + h, a) - hertz_potential(d - h, a)) / (2.0 * h);
        let f = ContactLaw::default().force(d, 0.0, a, 0.0);
        assert_relative_eq!(dp, f.elastic, max_relative = 1e-6);
    }

    #[test]
    fn damping_follows_tsuji_delta_to_the_quarter() {
        let (a, c, d, rate) = (1e10, 50.0, 1.6e-5, 0.7);
        let f = ContactLaw::default().force(d, rate, a, c);
        assert_relative_eq!(
            f.total - f.elastic,
            c * d.powf(0.25) * rate,
            max_relative = 1e-12
        );
        assert_relative_eq!(
            f.dissipated_power(rate),
            c * d.powf(0.25) * rate * rate,
            max_relative = 1e-12
        );
    }

    #[test]
    fn kuwabara_kono_damping_goes_as_the_square_root_of_the_overlap() {
        let (a, gamma, m, d, rate) = (5e7, 3.6e-5, 3.9e-3, 1.6e-5, 0.7);
        let law = ContactLaw {
            kind: ContactLawKind::KuwabaraKono,
            ..ContactLaw::default()
        };
        let c = ContactLawKind::KuwabaraKono.damping_prefactor(gamma, m, a);
        assert_relative_eq!(c, gamma * a, max_relative = 1e-15);
        let f = law.force(d, rate, a, c);
        assert_relative_eq!(f.elastic, a * d.powf(1.5), max_relative = 1e-12);
        assert_relative_eq!(
            f.total - f.elastic,
            gamma * a * d.sqrt() * rate,
            max_relative = 1e-12
        );
        assert!(!ContactLawKind::KuwabaraKono.is_scale_free());
        assert!(ContactLawKind::Tsuji.is_scale_free());
    }

    #[test]
    fn clipping_removes_tension_only() {
        let (a, c, d) = (1e10, 1e5, 1e-9);
        let free = ContactLaw::default().force(d, -5.0, a, c);
        assert!(free.total < 0.0);
        let clipped = ContactLaw::tsuji(true).force(d, -5.0, a, c);
        assert_eq!(clipped.total, 0.0);
        // Compressive forces are untouched.
        let f1 = ContactLaw::default().force(1e-5, 1.0, a, c);
        let f2 = ContactLaw::tsuji(true).force(1e-5, 1.0, a, c);
        assert_eq!(f1.total, f2.total);
    }

    #[test]
    fn steel_ptfe_coefficient_is_095_percent_of_steel_steel() {
        // docs/model.md reference: steel-PTFE Hertz coefficient is 0.95 % of steel-steel (with
        // the PTFE dynamic modulus 856.4 MPa).
        let r = 9.525e-3;
        let ss = hertz_coefficient(210e9, 0.28, r, 210e9, 0.28, r);
        let sp = hertz_coefficient(210e9, 0.28, r, 856.4e6, 0.46, r);
        let ratio = sp / ss;
        assert!((ratio - 0.0095).abs() < 0.0003, "ratio {ratio}");
    }
}
