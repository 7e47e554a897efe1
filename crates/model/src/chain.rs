//! The checked chain: per-bead masses and per-contact coefficients, in contiguous arrays.
//!
//! Built once from a validated [`Setup`]; the integrators' inner loops read these arrays
//! and never re-check anything (STYLE.md, "Validated construction").
//!
//! Geometry (docs/model.md): beads `i = 1..N` (index `i - 1` here), bead 1 the striker; contact
//! `k` joins beads `k` and `k + 1`, contact `N` joins bead `N` and the fixed wall.
//! Overlap `delta_k = u_k - u_{k+1}`, `delta_N = u_N`.

use crate::contact::{
    hertz_coefficient, hertz_coefficient_wall, hertz_potential, hertz_power, ContactLaw,
    ContactLawKind, NEGLIGIBLE_OVERLAP,
};
use crate::integrate::{MechanicalSystem, Scales};
use crate::setup::{Setup, SetupError};

/// Beads beyond the wave front integrated anyway: information moves at most one bead per
/// force evaluation, and an explicit step of 12 stages can move it that far numerically,
/// though the values it carries there are far below any tolerance.
pub const WINDOW_MARGIN: usize = 4;

/// A granular chain ready to simulate.
#[derive(Debug, Clone)]
pub struct Chain {
    /// Bead masses m_i = rho_i 4/3 pi R_i^3, kg.
    pub mass: Vec<f64>,
    /// 1 / m_i.
    pub inv_mass: Vec<f64>,
    /// Bead radii, m.
    pub radius: Vec<f64>,
    /// Hertz coefficients A_k of the N contacts (last: the wall), N/m^(3/2).
    pub hertz: Vec<f64>,
    /// Effective masses m*_k (wall: m_N), kg.
    pub effective_mass: Vec<f64>,
    /// The contact law's damping parameter of each contact: Tsuji's alpha_k,
    /// Kuwabara-Kono's gamma_k in s, or the standard linear solid's tau_k in s
    /// ([`crate::contact`]).
    pub alpha: Vec<f64>,
    /// Damping prefactors c_k: `alpha_k sqrt(m*_k A_k)` (docs/model.md; paper eq. 7),
    /// `gamma_k A_k` or `r_k A_k` ([`crate::contact::ContactLawKind::damping_prefactor`]).
    pub damping: Vec<f64>,
    /// The standard linear solid's modulus ratio r_k of each contact; empty for the
    /// other laws.
    pub ratio: Vec<f64>,
    /// The standard linear solid's `1 / tau_k` (1/s) of each contact; empty for the
    /// other laws.
    pub relaxation_rate: Vec<f64>,
    /// Striker speed V_s, m/s.
    pub striker_velocity: f64,
    /// Static precompression F_0, N (force on bead 1 toward the wall).
    pub precompression: f64,
    /// The force law.
    pub law: ContactLaw,
    /// Initial displacements (the rest state ahead of the wave), m.
    pub rest: Vec<f64>,
    /// Contact positions along the chain at rest (touching configuration), m; contact k is
    /// at the right edge of bead k, bead 1's left edge at x = 0.
    pub contact_position: Vec<f64>,
    /// Whether the setup's properties depend on the striker speed (`[speed_dependence]`):
    /// this chain's values hold for its own striker speed only.
    pub speed_dependent: bool,
}

impl Chain {
    /// Builds the chain of a checked setup, struck at its striker speed (with its
    /// speed-dependent properties at that speed: [`Setup::at_strike_speed`]).
    pub fn from_setup(setup: &Setup) -> Result<Self, SetupError> {
        let speed_dependent = setup.is_speed_dependent();
        let adjusted = setup.at_strike_speed();
        let setup: &Setup = &adjusted;
        let spec = setup.spec();
        let beads = setup.beads()?;
        let n = beads.len();
        let mats = &spec.materials;
        let mass: Vec<f64> = beads
            .iter()
            .map(|b| mats[b.material].density * 4.0 / 3.0 * std::f64::consts::PI * b.radius.powi(3))
            .collect();
        let radius: Vec<f64> = beads.iter().map(|b| b.radius).collect();
        let (e_w, nu_w) = setup.wall_elastic();
        let mut hertz = Vec::with_capacity(n);
        let mut effective_mass = Vec::with_capacity(n);
        let mut alpha = Vec::with_capacity(n);
        for k in 0..n {
            let ma = &mats[beads[k].material];
            if k + 1 < n {
                let mb = &mats[beads[k + 1].material];
                hertz.push(hertz_coefficient(
                    ma.youngs_modulus,
                    ma.poisson_ratio,
                    radius[k],
                    mb.youngs_modulus,
                    mb.poisson_ratio,
                    radius[k + 1],
                ));
                effective_mass.push(mass[k] * mass[k + 1] / (mass[k] + mass[k + 1]));
                // validate() guarantees the pair exists.
                alpha.push(
                    setup
                        .pair_damping(beads[k].material, beads[k + 1].material)
                        .unwrap_or(f64::NAN),
                );
            } else if !spec.wall.present {
                hertz.push(0.0);
                effective_mass.push(mass[k]);
                alpha.push(0.0);
            } else {
                hertz.push(hertz_coefficient_wall(
                    ma.youngs_modulus,
                    ma.poisson_ratio,
                    radius[k],
                    e_w,
                    nu_w,
                ));
                effective_mass.push(mass[k]);
                alpha.push(setup.wall_damping(beads[k].material).unwrap_or(f64::NAN));
            }
        }
        let law = setup.contact_law();
        // The standard linear solid: alpha holds tau, the prefactor is r A.
        let (ratio, relaxation_rate) = if law.kind.has_internal_state() {
            let ratio: Vec<f64> = (0..n)
                .map(|k| {
                    if k + 1 < n {
                        setup.pair_ratio(beads[k].material, beads[k + 1].material)
                    } else if spec.wall.present {
                        setup.wall_ratio(beads[k].material)
                    } else {
                        Some(0.0)
                    }
                    .unwrap_or(f64::NAN)
                })
                .collect();
            let rate = alpha
                .iter()
                .map(|&tau| if tau > 0.0 { 1.0 / tau } else { 0.0 })
                .collect();
            (ratio, rate)
        } else {
            (Vec::new(), Vec::new())
        };
        let damping = (0..n)
            .map(|k| {
                let p = if law.kind.has_internal_state() {
                    ratio[k]
                } else {
                    alpha[k]
                };
                law.kind.damping_prefactor(p, effective_mass[k], hertz[k])
            })
            .collect();
        let mut contact_position = Vec::with_capacity(n);
        let mut x = 0.0;
        for r in &radius {
            x += 2.0 * r;
            contact_position.push(x);
        }
        let mut chain = Chain {
            rest: Vec::new(),
            inv_mass: mass.iter().map(|m| 1.0 / m).collect(),
            mass,
            radius,
            hertz,
            effective_mass,
            alpha,
            damping,
            ratio,
            relaxation_rate,
            striker_velocity: spec.striker.velocity,
            precompression: spec.chain.precompression,
            law,
            contact_position,
            speed_dependent,
        };
        chain.rest = chain.initial_displacement();
        Ok(chain)
    }

    /// Number of beads N (also the number of contacts).
    pub fn len(&self) -> usize {
        self.mass.len()
    }

    /// A chain always has at least two beads.
    pub fn is_empty(&self) -> bool {
        self.mass.is_empty()
    }

    /// Initial displacements: zero without precompression; with it, the static
    /// equilibrium under F_0 (every contact carries F_0, `delta_k = (F_0/A_k)^(2/3)`).
    /// Displacements are measured from the touching configuration.
    pub fn initial_displacement(&self) -> Vec<f64> {
        let n = self.len();
        let mut u = vec![0.0; n];
        if self.precompression > 0.0 && self.hertz[n - 1] > 0.0 {
            let mut acc = 0.0;
            for k in (0..n).rev() {
                acc += (self.precompression / self.hertz[k]).powf(2.0 / 3.0);
                u[k] = acc;
            }
        }
        u
    }

    /// Initial velocities: the striker at V_s, the rest at rest.
    pub fn initial_velocity(&self) -> Vec<f64> {
        let mut v = vec![0.0; self.len()];
        v[0] = self.striker_velocity;
        v
    }

    /// Overlap of contact k (0-based).
    #[inline]
    pub fn overlap(&self, u: &[f64], k: usize) -> f64 {
        if k + 1 < u.len() {
            u[k] - u[k + 1]
        } else {
            u[k]
        }
    }

    /// Total contact forces F_k (N) of a state, of the first `out.len()` contacts; `z` is
    /// the internal state of a law that has one ([`Chain::internal_dof`]: the standard
    /// linear solid's `w_k`), empty otherwise.
    pub fn contact_forces(&self, u: &[f64], v: &[f64], z: &[f64], out: &mut [f64]) {
        if self.law.kind.has_internal_state() {
            for (k, f) in out.iter_mut().enumerate() {
                *f = self
                    .law
                    .force_internal(
                        self.overlap(u, k),
                        z[k],
                        self.hertz[k],
                        self.damping[k],
                        self.relaxation_rate[k],
                    )
                    .0
                    .total;
            }
            return;
        }
        for (k, f) in out.iter_mut().enumerate() {
            let rate = self.overlap(v, k);
            *f = self
                .law
                .force(self.overlap(u, k), rate, self.hertz[k], self.damping[k])
                .total;
        }
    }

    /// Internal state variables: one per contact (`w_k`) for the standard linear solid,
    /// none for the other laws.
    pub fn internal_dof(&self) -> usize {
        if self.law.kind.has_internal_state() {
            self.len()
        } else {
            0
        }
    }

    /// The internal state at rest: each contact relaxed, `w_k = g_k = delta_k^(3/2)` of
    /// the rest state (zero without precompression); empty without internal state.
    pub fn initial_internal(&self) -> Vec<f64> {
        if !self.law.kind.has_internal_state() {
            return Vec::new();
        }
        (0..self.len())
            .map(|k| hertz_power(self.overlap(&self.rest, k)))
            .collect()
    }

    /// Elastic (Hertz) forces `A_k [delta_k]_+^(3/2)` (N): what a camera measures (eq. 4),
    /// of the first `out.len()` contacts (zero at or below [`NEGLIGIBLE_OVERLAP`], as in
    /// the dynamics).
    pub fn elastic_forces(&self, u: &[f64], out: &mut [f64]) {
        avx2_or_baseline!(
            self.elastic_forces_avx2(u, out),
            self.elastic_forces_kernel(u, out),
        )
    }

    /// [`Chain::elastic_forces_kernel`] compiled for AVX2: 4-lane square roots and
    /// products, each correctly rounded as in the baseline build, so the same values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn elastic_forces_avx2(&self, u: &[f64], out: &mut [f64]) {
        self.elastic_forces_kernel(u, out)
    }

    /// The body of [`Chain::elastic_forces`].
    #[inline(always)]
    fn elastic_forces_kernel(&self, u: &[f64], out: &mut [f64]) {
        // Without a branch, so the loop vectorizes: an open contact is evaluated at
        // d = 0, where `A d sqrt(d)` is exactly +0 for the validated, finite A >= 0.
        #[inline(always)]
        fn elastic(delta: f64, a: f64) -> f64 {
            let d = if delta > NEGLIGIBLE_OVERLAP {
                delta
            } else {
                0.0
            };
            a * d * d.sqrt()
        }
        let n = u.len();
        let interior = out.len().min(n - 1);
        {
            let (ul, ur) = (&u[..interior], &u[1..interior + 1]);
            let (hz, f) = (&self.hertz[..interior], &mut out[..interior]);
            for k in 0..interior {
                f[k] = elastic(ul[k] - ur[k], hz[k]);
            }
        }
        if out.len() == n {
            out[n - 1] = elastic(u[n - 1], self.hertz[n - 1]);
        }
    }

    /// Kinetic energy `sum 1/2 m v^2` (J).
    pub fn kinetic_energy(&self, v: &[f64]) -> f64 {
        0.5 * self.mass.iter().zip(v).map(|(m, v)| m * v * v).sum::<f64>()
    }

    /// Elastic potential energy `sum 2/5 A delta^(5/2)` (J).
    pub fn potential_energy(&self, u: &[f64]) -> f64 {
        (0..self.len())
            .map(|k| hertz_potential(self.overlap(u, k), self.hertz[k]))
            .sum()
    }

    /// Initial total energy E0 = 1/2 m_1 V_s^2 plus the precompression's stored energy.
    pub fn initial_energy(&self) -> f64 {
        let u0 = self.initial_displacement();
        self.kinetic_energy(&self.initial_velocity()) + self.potential_energy(&u0)
    }

    /// Characteristic overlap of the impact, from `1/2 m* V^2 = 2/5 A delta^(5/2)` with the
    /// striker's first contact: `delta* = (5 m* V^2 / (4 A))^(2/5)`.
    pub fn impact_overlap(&self) -> f64 {
        let (m, a, v) = (self.effective_mass[0], self.hertz[0], self.striker_velocity);
        (5.0 * m * v * v / (4.0 * a)).powf(0.4)
    }
}

impl Chain {
    /// [`Chain::accelerations_kernel`] compiled for AVX2 (see
    /// [`MechanicalSystem::accelerations_active`] for the chain).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn accelerations_avx2<const KK: bool>(
        &self,
        u: &[f64],
        v: &[f64],
        a: &mut [f64],
        active: usize,
    ) -> f64 {
        self.accelerations_kernel::<KK>(u, v, a, active)
    }

    /// Eq. 5, `m_i u_i'' = F_{i-1} - F_i` with `F_{-1}` the precompression, for beads
    /// `0..active` (bead `active`, if any, at rest); returns the dissipated power
    /// `sum (F_k - F_k^el) d(delta_k)/dt`.
    ///
    /// The contacts are taken in chunks of [`FORCE_CHUNK`]: the chunk's contact forces and
    /// powers into buffers on the stack (a loop without branches or carried values, which
    /// vectorizes), then the accelerations of its beads from consecutive forces, then the
    /// powers summed (the same operations, in the same order, as a force pass followed
    /// by `a_k = (F_{k-1} - F_k) / m_k`). `KK` selects the Kuwabara-Kono damping weight
    /// `delta^(1/2)` in place of Tsuji's `delta^(1/4)` ([`contact_force`]).
    #[inline(always)]
    fn accelerations_kernel<const KK: bool>(
        &self,
        u: &[f64],
        v: &[f64],
        a: &mut [f64],
        active: usize,
    ) -> f64 {
        let n = self.len();
        let m = active.clamp(1, n);
        // Contacts 0..last join beads k and k+1 (bead m, if frozen, is at rest); with the
        // whole chain active, contact n - 1 is the wall's (delta = u_N, rate = v_N).
        let last = if m < n { m } else { n - 1 };
        let contacts = if m == n { n } else { last };
        let interior = contacts.min(n - 1);
        let clip = self.law.clip_tensile;
        let (u, v, a) = (&u[..n], &v[..n], &mut a[..contacts]);
        let (hz, dp, im) = (
            &self.hertz[..contacts],
            &self.damping[..contacts],
            &self.inv_mass[..contacts],
        );
        // forces[0] is F_{k-1} of the chunk's first bead (the precompression before bead 0),
        // forces[1 + j] the force of the chunk's contact j.
        let mut forces = [0.0; FORCE_CHUNK + 1];
        let mut powers = [0.0; FORCE_CHUNK];
        forces[0] = self.precompression;
        // One partial power sum per lane of 4 consecutive contacts, the rest (the last
        // `interior % 4` contacts) summed in order (the dissipated power is summed in
        // another order than contact by contact: only D(t) changes, at the rounding
        // level). Chunks start at multiples of 4, so the lanes are the same in every chunk.
        let mut acc = [0.0; 4];
        let mut power = 0.0;
        let mut start = 0;
        while start < interior {
            let len = (interior - start).min(FORCE_CHUNK);
            let chunk = start..start + len;
            {
                let (ul, ur) = (&u[chunk.clone()], &u[start + 1..start + 1 + len]);
                let (vl, vr) = (&v[chunk.clone()], &v[start + 1..start + 1 + len]);
                let (hz, dp) = (&hz[chunk.clone()], &dp[chunk.clone()]);
                let (f, p) = (&mut forces[1..=len], &mut powers[..len]);
                for k in 0..len {
                    let (total, power) =
                        contact_force::<KK>(ul[k] - ur[k], vl[k] - vr[k], hz[k], dp[k], clip);
                    f[k] = total;
                    p[k] = power;
                }
            }
            {
                let (a, im, f) = (&mut a[chunk.clone()], &im[chunk], &forces[..=len]);
                for k in 0..len {
                    a[k] = (f[k] - f[k + 1]) * im[k];
                }
            }
            let full = len / 4 * 4;
            for p in powers[..full].chunks_exact(4) {
                for (acc, p) in acc.iter_mut().zip(p) {
                    *acc += p;
                }
            }
            for p in &powers[full..len] {
                power += p;
            }
            forces[0] = forces[len];
            start += len;
        }
        power += (acc[0] + acc[1]) + (acc[2] + acc[3]);
        if contacts == n {
            let (total, p) = contact_force::<KK>(u[n - 1], v[n - 1], hz[n - 1], dp[n - 1], clip);
            power += p;
            a[n - 1] = (forces[0] - total) * im[n - 1];
        }
        power
    }
}

impl Chain {
    /// [`Chain::momentum_parts_kernel`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn momentum_parts_avx2<const KK: bool>(
        &self,
        u: &[f64],
        f: &mut [f64],
        shift: &mut [f64],
        active: usize,
    ) {
        self.momentum_parts_kernel::<KK>(u, f, shift, active)
    }

    /// The momentum form of eq. 5 ([`MechanicalSystem::has_momentum_form`]; docs/model.md
    /// "Contact law"): Tsuji's damping force is `d/dt G` with `G = 4/5 c delta^(5/4)`,
    /// Kuwabara-Kono's with `G = 2/3 c delta^(3/2)`, so
    /// `u_i'' = f_i + d/dt H_i` with the elastic accelerations
    /// `f_i = (F^el_{i-1} - F^el_i) / m_i` (`F^el_{-1}` the precompression) and the shift
    /// `H_i = (G_{i-1} - G_i) / m_i` (`G_{-1} = 0`), for beads `0..active` (bead
    /// `active`, if any, at rest). Chunked as [`Chain::accelerations_kernel`]: the
    /// chunk's contact values into stack buffers (a loop without branches or carried
    /// values, which vectorizes), then the beads' differences.
    #[inline(always)]
    fn momentum_parts_kernel<const KK: bool>(
        &self,
        u: &[f64],
        f: &mut [f64],
        shift: &mut [f64],
        active: usize,
    ) {
        let n = self.len();
        let contacts = active.clamp(1, n);
        let interior = contacts.min(n - 1);
        let g_factor = if KK { 2.0 / 3.0 } else { 0.8 };
        let (u, f, shift) = (&u[..n], &mut f[..contacts], &mut shift[..contacts]);
        let (hz, dp, im) = (
            &self.hertz[..contacts],
            &self.damping[..contacts],
            &self.inv_mass[..contacts],
        );
        let value = |delta: f64, hz: f64, dp: f64| {
            let d = if delta > NEGLIGIBLE_OVERLAP {
                delta
            } else {
                0.0
            };
            let s = d.sqrt();
            let weight = if KK { s } else { s.sqrt() };
            (hz * d * s, g_factor * dp * d * weight)
        };
        // el[0], g[0]: the values before the chunk's first bead.
        let mut el = [0.0; FORCE_CHUNK + 1];
        let mut g = [0.0; FORCE_CHUNK + 1];
        el[0] = self.precompression;
        let mut start = 0;
        while start < interior {
            let len = (interior - start).min(FORCE_CHUNK);
            let chunk = start..start + len;
            {
                let (ul, ur) = (&u[chunk.clone()], &u[start + 1..start + 1 + len]);
                let (hz, dp) = (&hz[chunk.clone()], &dp[chunk.clone()]);
                let (e, gg) = (&mut el[1..=len], &mut g[1..=len]);
                for k in 0..len {
                    (e[k], gg[k]) = value(ul[k] - ur[k], hz[k], dp[k]);
                }
            }
            {
                let (f, shift, im) = (&mut f[chunk.clone()], &mut shift[chunk.clone()], &im[chunk]);
                for k in 0..len {
                    f[k] = (el[k] - el[k + 1]) * im[k];
                    shift[k] = (g[k] - g[k + 1]) * im[k];
                }
            }
            el[0] = el[len];
            g[0] = g[len];
            start += len;
        }
        if contacts == n {
            let (e, gg) = value(u[n - 1], hz[n - 1], dp[n - 1]);
            f[n - 1] = (el[0] - e) * im[n - 1];
            shift[n - 1] = (g[0] - gg) * im[n - 1];
        }
    }

    /// [`Chain::damping_kernel`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn damping_avx2<const KK: bool>(
        &self,
        u: &[f64],
        v: &[f64],
        d: &mut [f64],
        active: usize,
    ) -> f64 {
        self.damping_kernel::<KK>(u, v, d, active)
    }

    /// The damping accelerations `(F^d_{i-1} - F^d_i) / m_i` of beads `0..active`,
    /// `F^d = c delta^(1/4) delta'` (Tsuji) or `c delta^(1/2) delta'` (Kuwabara-Kono;
    /// the frozen bead `active` and the wall at rest); returns the dissipated power
    /// `sum F^d delta'`, summed in four lanes as in [`Chain::accelerations_kernel`].
    #[inline(always)]
    fn damping_kernel<const KK: bool>(
        &self,
        u: &[f64],
        v: &[f64],
        d: &mut [f64],
        active: usize,
    ) -> f64 {
        let n = self.len();
        let contacts = active.clamp(1, n);
        let interior = contacts.min(n - 1);
        let (u, v, d) = (&u[..n], &v[..n], &mut d[..contacts]);
        let (dp, im) = (&self.damping[..contacts], &self.inv_mass[..contacts]);
        let force = |delta: f64, rate: f64, dp: f64| {
            let x = if delta > NEGLIGIBLE_OVERLAP {
                delta
            } else {
                0.0
            };
            let s = x.sqrt();
            dp * (if KK { s } else { s.sqrt() }) * rate
        };
        let mut fd = [0.0; FORCE_CHUNK + 1];
        let mut powers = [0.0; FORCE_CHUNK];
        let mut acc = [0.0; 4];
        let mut power = 0.0;
        let mut start = 0;
        while start < interior {
            let len = (interior - start).min(FORCE_CHUNK);
            let chunk = start..start + len;
            {
                let (ul, ur) = (&u[chunk.clone()], &u[start + 1..start + 1 + len]);
                let (vl, vr) = (&v[chunk.clone()], &v[start + 1..start + 1 + len]);
                let dp = &dp[chunk.clone()];
                let (f, p) = (&mut fd[1..=len], &mut powers[..len]);
                for k in 0..len {
                    let rate = vl[k] - vr[k];
                    f[k] = force(ul[k] - ur[k], rate, dp[k]);
                    p[k] = f[k] * rate;
                }
            }
            {
                let (d, im) = (&mut d[chunk.clone()], &im[chunk]);
                for k in 0..len {
                    d[k] = (fd[k] - fd[k + 1]) * im[k];
                }
            }
            let full = len / 4 * 4;
            for p in powers[..full].chunks_exact(4) {
                for (acc, p) in acc.iter_mut().zip(p) {
                    *acc += p;
                }
            }
            for p in &powers[full..len] {
                power += p;
            }
            fd[0] = fd[len];
            start += len;
        }
        power += (acc[0] + acc[1]) + (acc[2] + acc[3]);
        if contacts == n {
            let f = force(u[n - 1], v[n - 1], dp[n - 1]);
            power += f * v[n - 1];
            d[n - 1] = (fd[0] - f) * im[n - 1];
        }
        power
    }
}

/// Contacts per chunk of [`Chain::accelerations_kernel`] (a multiple of 4; the reference
/// chains fit in one).
const FORCE_CHUNK: usize = 64;

/// Total force and dissipated power `(F - F^el) rate` of a contact with overlap `delta`
/// and overlap rate `rate` ([`ContactLaw::force`]: the same operations in the same order,
/// so the same values), without a branch: an open contact (`delta <=`
/// [`NEGLIGIBLE_OVERLAP`]) is evaluated at `d = 0`, where `hz d sqrt(d) = +0` and
/// `dp sqrt(sqrt(d)) rate = +-0` for the validated, finite `hz, dp >= 0`, so the total is
/// exactly `+0` as [`ContactLaw::force`] returns, and the power `+-0` adds nothing to a
/// sum. (A non-finite `rate` would give NaN instead of 0 there; the state is then already
/// non-finite and the integrators stop on it.) Without the second test of `delta` the
/// compiler has no reason to branch around the square roots, and the loop vectorizes.
/// The damping weight is `sqrt(sqrt(d))` (Tsuji) or, with `KK`, `sqrt(d)`
/// (Kuwabara-Kono), as in [`ContactLaw::force`].
#[inline(always)]
fn contact_force<const KK: bool>(
    delta: f64,
    rate: f64,
    hz: f64,
    dp: f64,
    clip: bool,
) -> (f64, f64) {
    let d = if delta > NEGLIGIBLE_OVERLAP {
        delta
    } else {
        0.0
    };
    let s = d.sqrt();
    let elastic = hz * d * s;
    let weight = if KK { s } else { s.sqrt() };
    let mut total = elastic + dp * weight * rate;
    if clip && total < 0.0 {
        total = 0.0;
    }
    (total, (total - elastic) * rate)
}

impl MechanicalSystem for Chain {
    fn dof(&self) -> usize {
        self.len()
    }

    /// `m_i u_i'' = F_{i-1} - F_i` with `F_0` the precompression (docs/model.md; paper eq. 5).
    /// Returns the dissipated power `sum (F_k - F_k^el) d(delta_k)/dt`.
    #[inline]
    fn accelerations(&self, t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64 {
        self.accelerations_active(t, u, v, a, self.len())
    }

    /// The wave front: beads past the last one that has left its initial state (plus a
    /// margin of [`WINDOW_MARGIN`] beads) are at rest with zero force and are skipped.
    fn active_dof(&self, u: &[f64], v: &[f64], current: usize) -> usize {
        let n = self.len();
        let mut front = current.saturating_sub(WINDOW_MARGIN);
        let mut i = front;
        while i < n && i < front + WINDOW_MARGIN + 1 {
            if v[i] != 0.0 || u[i] != self.rest[i] {
                front = i + 1;
            }
            i += 1;
        }
        (front + WINDOW_MARGIN).min(n).max(current)
    }

    /// Eq. 5 for beads `0..active`; bead `active` (if any) is at rest in its initial state.
    ///
    /// On x86-64 CPUs with AVX2 (detected at run time) the same code runs compiled for
    /// AVX2's 4-lane vectors (`Chain::accelerations_avx2`); without FMA, so every
    /// operation is the same IEEE add, multiply or square root and the results are
    /// bit-identical to the baseline (SSE2) build.
    #[inline]
    fn accelerations_active(
        &self,
        _t: f64,
        u: &[f64],
        v: &[f64],
        a: &mut [f64],
        active: usize,
    ) -> f64 {
        if self.law.kind.has_internal_state() {
            // Without its internal state (a caller that does not integrate it): every
            // contact fully relaxed, F = A g ([`ContactLaw::force`]).
            let z: Vec<f64> = (0..self.len())
                .map(|k| hertz_power(self.overlap(u, k)))
                .collect();
            let mut dz = vec![0.0; z.len()];
            return self.accelerations_internal(_t, u, v, &z, a, &mut dz, active);
        }
        let kk = self.law.kind == ContactLawKind::KuwabaraKono;
        avx2_or_baseline!(
            if kk {
                self.accelerations_avx2::<true>(u, v, a, active)
            } else {
                self.accelerations_avx2::<false>(u, v, a, active)
            },
            if kk {
                self.accelerations_kernel::<true>(u, v, a, active)
            } else {
                self.accelerations_kernel::<false>(u, v, a, active)
            },
        )
    }

    /// Tsuji's and Kuwabara-Kono's laws, unclipped (`Chain::momentum_parts_kernel`).
    fn has_momentum_form(&self) -> bool {
        !self.law.clip_tensile
            && matches!(
                self.law.kind,
                ContactLawKind::Tsuji | ContactLawKind::KuwabaraKono
            )
    }

    /// Tsuji's law with a momentum form: the largest `alpha_k` (the wall's included).
    fn tsuji_alpha_max(&self) -> Option<f64> {
        if !(self.has_momentum_form() && self.law.kind == ContactLawKind::Tsuji) {
            return None;
        }
        let max = self.alpha.iter().copied().fold(0.0f64, f64::max);
        (max.is_finite() && self.alpha.iter().all(|a| a.is_finite())).then_some(max)
    }

    fn momentum_parts(&self, u: &[f64], f: &mut [f64], shift: &mut [f64], active: usize) {
        let kk = self.law.kind == ContactLawKind::KuwabaraKono;
        avx2_or_baseline!(
            if kk {
                self.momentum_parts_avx2::<true>(u, f, shift, active)
            } else {
                self.momentum_parts_avx2::<false>(u, f, shift, active)
            },
            if kk {
                self.momentum_parts_kernel::<true>(u, f, shift, active)
            } else {
                self.momentum_parts_kernel::<false>(u, f, shift, active)
            },
        )
    }

    fn damping_accelerations(&self, u: &[f64], v: &[f64], d: &mut [f64], active: usize) -> f64 {
        let kk = self.law.kind == ContactLawKind::KuwabaraKono;
        avx2_or_baseline!(
            if kk {
                self.damping_avx2::<true>(u, v, d, active)
            } else {
                self.damping_avx2::<false>(u, v, d, active)
            },
            if kk {
                self.damping_kernel::<true>(u, v, d, active)
            } else {
                self.damping_kernel::<false>(u, v, d, active)
            },
        )
    }

    fn internal_dof(&self) -> usize {
        Chain::internal_dof(self)
    }

    /// `g = delta^(3/2)` of the impact overlap (the unit of `w`).
    fn internal_scale(&self) -> f64 {
        let d = self.impact_overlap();
        d * d.sqrt()
    }

    /// The standard linear solid (module docs of [`crate::contact`]): eq. 5 with
    /// `F_k = A_k g_k + r_k A_k (g_k - w_k)` and `w_k' = (g_k - w_k) / tau_k` for every
    /// contact (those beyond the window are open, `w_k' = -w_k / tau_k`). A plain loop:
    /// this law is not the hot path of the reference fits.
    fn accelerations_internal(
        &self,
        t: f64,
        u: &[f64],
        v: &[f64],
        z: &[f64],
        a: &mut [f64],
        dz: &mut [f64],
        active: usize,
    ) -> f64 {
        if z.is_empty() {
            return self.accelerations_active(t, u, v, a, active);
        }
        let n = self.len();
        let m = active.clamp(1, n);
        let contacts = if m == n { n } else { m };
        let mut prev = self.precompression;
        let mut power = 0.0;
        for k in 0..contacts {
            let (delta, rate) = if k + 1 < n {
                (u[k] - u[k + 1], v[k] - v[k + 1])
            } else {
                (u[k], v[k])
            };
            let (f, dw) = self.law.force_internal(
                delta,
                z[k],
                self.hertz[k],
                self.damping[k],
                self.relaxation_rate[k],
            );
            dz[k] = dw;
            power += f.dissipated_power(rate);
            a[k] = (prev - f.total) * self.inv_mass[k];
            prev = f.total;
        }
        for k in contacts..n {
            dz[k] = -z[k] * self.relaxation_rate[k];
        }
        power
    }

    fn scales(&self) -> Scales {
        let length = self.impact_overlap();
        let velocity = self.striker_velocity;
        Scales {
            length,
            velocity,
            energy: self.initial_energy(),
            time: length / velocity,
        }
    }

    fn energy(&self, u: &[f64], v: &[f64]) -> f64 {
        self.kinetic_energy(v) + self.potential_energy(u)
    }

    fn external_work(&self, u: &[f64], u0: &[f64]) -> f64 {
        self.precompression * (u[0] - u0[0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The momentum form's parts ([`MechanicalSystem::momentum_parts`],
    /// [`MechanicalSystem::damping_accelerations`]) against eq. 5 as the other
    /// integrators evaluate it: `f + d/dt H` is the acceleration, `d/dt H` the time
    /// derivative of the shift along the velocities (central differences), and the
    /// power the same, for Tsuji's and Kuwabara-Kono's laws, with the whole chain and a
    /// window active, with precompression.
    #[test]
    fn the_momentum_form_is_eq_5() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/setups/");
        for (file, precompression) in [
            ("ptfe_chain.toml", 0.0),
            ("ptfe_chain_kuwabara_kono.toml", 0.0),
            ("steel_ptfe_impurity.toml", 3.0),
        ] {
            let mut setup = Setup::from_path(format!("{dir}{file}")).unwrap();
            setup.set("chain.precompression", precompression).unwrap();
            let chain = Chain::from_setup(&setup).unwrap();
            assert!(chain.has_momentum_form(), "{file}");
            let n = chain.len();
            let rest = chain.initial_displacement();
            let scale = chain.impact_overlap();
            // A compressed, moving state: every contact but a few closed.
            let u: Vec<f64> = (0..n)
                .map(|i| {
                    rest[i]
                        + scale * (0.9 - 0.6 * (i as f64 * 0.37).sin()) * (n - i) as f64 / n as f64
                })
                .collect();
            let v: Vec<f64> = (0..n).map(|i| 0.3 * (i as f64 * 0.81).cos()).collect();
            for active in [n, n / 2] {
                let (mut a, mut f, mut h, mut d) =
                    (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                let mut v_window = v.clone();
                v_window[active..].fill(0.0);
                let mut u_window = u.clone();
                u_window[active..].copy_from_slice(&rest[active..]);
                let p_full = chain.accelerations_active(0.0, &u_window, &v_window, &mut a, active);
                chain.momentum_parts(&u_window, &mut f, &mut h, active);
                let p = chain.damping_accelerations(&u_window, &v_window, &mut d, active);
                let a_scale = a[..active].iter().fold(0.0f64, |m, x| m.max(x.abs()));
                for i in 0..active {
                    assert!(
                        (f[i] + d[i] - a[i]).abs() <= 1e-12 * a_scale,
                        "{file}, bead {i}: {} + {} vs {}",
                        f[i],
                        d[i],
                        a[i]
                    );
                }
                assert!(
                    (p - p_full).abs() <= 1e-12 * p_full.abs(),
                    "{file}: {p} vs {p_full}"
                );
                // d/dt H(u + s v) at s = 0.
                let eps = 1e-4 * scale / 0.3;
                let shifted = |sign: f64| {
                    let us: Vec<f64> = (0..n)
                        .map(|i| u_window[i] + sign * eps * v_window[i])
                        .collect();
                    let (mut f, mut h) = (vec![0.0; n], vec![0.0; n]);
                    chain.momentum_parts(&us, &mut f, &mut h, active);
                    h
                };
                let (hp, hm) = (shifted(1.0), shifted(-1.0));
                let d_scale = d[..active].iter().fold(0.0f64, |m, x| m.max(x.abs()));
                for i in 0..active {
                    let fd = (hp[i] - hm[i]) / (2.0 * eps);
                    assert!(
                        (fd - d[i]).abs() <= 1e-4 * d_scale,
                        "{file}, bead {i}: dH/dt {fd} vs {}",
                        d[i]
                    );
                }
            }
        }
    }

    /// A precompressed standard-linear-solid chain starts relaxed (`w = g`): at rest it
    /// feels no net force and its internal state does not move.
    #[test]
    fn a_precompressed_solid_starts_relaxed_and_at_rest() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../data/setups/ptfe_chain_sls.toml"
        );
        let mut setup = Setup::from_path(path).unwrap();
        setup.set("chain.precompression", 2.0).unwrap();
        let chain = Chain::from_setup(&setup).unwrap();
        let n = chain.len();
        let (u, z) = (chain.initial_displacement(), chain.initial_internal());
        assert_eq!(z.len(), n);
        assert!(z.iter().all(|&w| w > 0.0));
        let (mut a, mut dz) = (vec![1.0; n], vec![1.0; n]);
        let p = chain.accelerations_internal(0.0, &u, &vec![0.0; n], &z, &mut a, &mut dz, n);
        let scale = chain.precompression * chain.inv_mass[0];
        assert!(a.iter().all(|x| x.abs() < 1e-9 * scale), "{a:?}");
        assert!(
            dz.iter().zip(&z).all(|(d, w)| d.abs() < 1e-12 * w / 3e-5),
            "{dz:?}"
        );
        assert_eq!(p, 0.0);
        // Unrelaxed (w = 0) the same overlaps push with (1 + r) times the force.
        let mut forces = vec![0.0; n];
        chain.contact_forces(&u, &vec![0.0; n], &vec![0.0; n], &mut forces);
        for f in &forces {
            assert!((f - 2.0 * chain.precompression).abs() < 1e-9, "{f}");
        }
    }
}
