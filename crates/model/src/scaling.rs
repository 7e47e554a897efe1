//! One simulation serves every strike: the striker-speed scaling symmetry of Hertz +
//! Tsuji chains (docs/model.md, "Scaling symmetry"), and the camera trigger it makes cheap to
//! locate (docs/model.md, "The experiment's protocol").
//!
//! # The symmetry
//!
//! With `s = V / V0`, every bead of a chain struck at speed `V` moves as
//!
//! ```text
//! u_i(t; V) = s^(4/5) u_i(s^(1/5) t; V0),
//! ```
//!
//! so lengths scale as `s^(4/5)`, times as `s^(-1/5)`, velocities as `s` and forces as
//! `s^(6/5)`.
//!
//! **Derivation.** Try `u_i(t; V) = lambda U_i(t / tau)` with `U` the motion at `V0`.
//! The overlaps are `delta_k = lambda D_k(t / tau)` and their rates
//! `delta_k' = (lambda / tau) D_k'`. Each term of the equation of motion
//! `m_i u_i'' = F_{i-1} - F_i` (docs/model.md, "Contact law"; paper eqs. 5-7) then picks up a
//! power of `lambda` and `tau`:
//!
//! * inertia `m_i u_i''`: `lambda / tau^2`;
//! * Hertz `A_k delta_k^(3/2)`: `lambda^(3/2)`;
//! * Tsuji `alpha_k sqrt(m*_k A_k) delta_k^(1/4) delta_k'`: `lambda^(1/4) lambda / tau =
//!   lambda^(5/4) / tau`.
//!
//! Inertia and Hertz balance for every `lambda` if `lambda / tau^2 = lambda^(3/2)`,
//! i.e. `tau = lambda^(-1/4)`. Then the Tsuji term scales as
//! `lambda^(5/4) lambda^(1/4) = lambda^(3/2)`: exactly like the other two, so the whole
//! equation is multiplied by `lambda^(3/2)` and `U` solves it unchanged. The initial
//! state has to map as well: every bead at rest at zero overlap maps to itself, and the
//! striker's speed `u_1'(0) = (lambda / tau) U_1'(0) = lambda^(5/4) V0` must be `V`, so
//! `lambda^(5/4) = s`: `lambda = s^(4/5)`, `tau = s^(-1/5)`. Forces scale as
//! `lambda^(3/2) = s^(6/5)`, velocities as `lambda / tau = s`, energies as `s^2`.
//! This is also why the coefficient of restitution does not depend on the impact speed
//! (docs/model.md, "Restitution"): it is a ratio of velocities, and all velocities of the
//! collision scale by the same `s`.
//!
//! The masses, radii, moduli and alphas never enter the exponents, so the symmetry holds
//! per contact with mixed materials and radii, per-pair alpha, the fixed wall (its
//! overlap is `u_N`, a length like the others), without a wall, and with the total
//! force clipped at zero (`max(F, 0)` commutes with a positive factor).
//!
//! **Where it fails** ([`scaling_obstacles`]): anything carrying its own force, length,
//! velocity or time scale. Static precompression `F_0` (a force that would have to scale
//! as `s^(6/5)`), initial gaps or static overlaps (lengths), beads other than the striker
//! moving at `t = 0` (velocities), rail friction or gravity (not modelled), and a
//! rate-dependent damping law other than Tsuji's (Kuwabara-Kono's `delta^(1/2) delta'`
//! scales as `lambda^(3/2) / tau`, off by `lambda^(1/4)`: about 0.8 % at `s = 2`; the
//! Kuwabara-Kono and standard-linear-solid laws beadfit offers are such laws and are
//! solved at each speed, and [`scaling_obstacles`] destructures the [`ContactLaw`] so
//! that adding a law option forces a decision here). The contact threshold
//! [`NEGLIGIBLE_OVERLAP`](crate::contact::NEGLIGIBLE_OVERLAP) (1e-100 m) is a length
//! scale too, 90 orders of magnitude below any overlap that carries force: no observable
//! sees it. Where the symmetry fails, predictions need one solve per distinct strike.
//!
//! # Using it
//!
//! [`ReferenceMotion::simulate`] integrates the chain once at its own striker speed
//! `V0`, stored finely (positions, velocities and accelerations at a fine output
//! interval); [`ReferenceMotion::at_speed`] gives the motion at any other speed as a
//! [`StrikeMotion`], read at arbitrary times by quintic Hermite interpolation in the
//! reference (error of order `(h / T)^6` for an output interval `h` and a pulse time
//! scale `T`). Forces are evaluated from the interpolated state with the chain's own
//! contact law, so they are exactly the model's forces of that state.
//! [`StrikeMotion::first_reaching`] locates the camera trigger (the first time a
//! contact's force reaches a threshold) and [`StrikeMotion::traces`] samples the
//! recorded displacements at a recording's frame times. [`StrikeSet`] gives the motions
//! of many strikes: one rescaled solve where the symmetry holds, one solve per distinct
//! speed where it does not ([`StrikeSet::describe`] says which, for outputs).

use crate::chain::Chain;
use crate::contact::ContactLaw;
use crate::setup::Sensor;
use crate::simulate::{SimulationError, SimulationSettings, Trajectory};
use beadfit_core::dataset::{Traces, TracesError};
use std::ops::ControlFlow;

/// Why the speed scaling does not hold for a chain (see the [module docs](self)).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScalingObstacle {
    /// A contact law whose damping has a time scale of its own (Kuwabara-Kono's gamma):
    /// its restitution depends on the impact speed.
    #[error("the `{law}` contact law (its damping constant is a time scale of its own)")]
    RateDependentLaw {
        /// The law.
        law: crate::contact::ContactLawKind,
    },
    /// Properties that are functions of the striker speed (`[speed_dependence]`).
    #[error("properties that depend on the striker speed ([speed_dependence])")]
    SpeedDependentProperties,
    /// Static precompression: a force scale.
    #[error("static precompression {force_n} N (a force scale of its own)")]
    Precompression {
        /// The precompression, N.
        force_n: f64,
    },
    /// A bead that does not start at zero displacement (an initial gap or a static
    /// overlap): a length scale.
    #[error("bead {bead} starts displaced by {displacement_m} m (a length scale of its own)")]
    InitialOffset {
        /// 1-based bead number.
        bead: usize,
        /// Its initial displacement, m.
        displacement_m: f64,
    },
    /// A bead other than the striker moving at `t = 0`: a velocity scale.
    #[error("bead {bead} starts moving at {velocity_m_s} m/s (a velocity scale of its own)")]
    InitialVelocity {
        /// 1-based bead number.
        bead: usize,
        /// Its initial velocity, m/s.
        velocity_m_s: f64,
    },
    /// A striker speed that is not finite and > 0: nothing to scale from.
    #[error("striker speed {velocity_m_s} m/s is not finite and > 0")]
    StrikerSpeed {
        /// The striker speed, m/s.
        velocity_m_s: f64,
    },
}

/// Everything that breaks the speed scaling of `chain` (empty: it holds exactly).
pub fn scaling_obstacles(chain: &Chain) -> Vec<ScalingObstacle> {
    // Every option of the contact law must be scale-free. Clipping the total force at
    // zero is (max(F, 0) commutes with a positive factor). A new field added to the law
    // fails to compile here until someone decides whether it keeps the symmetry.
    let ContactLaw {
        clip_tensile: _,
        kind,
    } = chain.law;
    let mut out = Vec::new();
    if !kind.is_scale_free() {
        out.push(ScalingObstacle::RateDependentLaw { law: kind });
    }
    if chain.speed_dependent {
        out.push(ScalingObstacle::SpeedDependentProperties);
    }
    let v = chain.striker_velocity;
    if !(v.is_finite() && v > 0.0) {
        out.push(ScalingObstacle::StrikerSpeed { velocity_m_s: v });
    }
    if chain.precompression != 0.0 {
        out.push(ScalingObstacle::Precompression {
            force_n: chain.precompression,
        });
    }
    for (i, &u) in chain.initial_displacement().iter().enumerate() {
        if u != 0.0 {
            out.push(ScalingObstacle::InitialOffset {
                bead: i + 1,
                displacement_m: u,
            });
            break;
        }
    }
    for (i, &w) in chain.initial_velocity().iter().enumerate().skip(1) {
        if w != 0.0 {
            out.push(ScalingObstacle::InitialVelocity {
                bead: i + 1,
                velocity_m_s: w,
            });
            break;
        }
    }
    out
}

/// Whether one solve of `chain` gives its motion at every striker speed by rescaling
/// ([`scaling_obstacles`] is empty).
pub fn speed_scaling_applies(chain: &Chain) -> bool {
    scaling_obstacles(chain).is_empty()
}

/// The factors that map the motion at `V0` to the motion at `V` (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedScaling {
    /// `s = V / V0`.
    pub ratio: f64,
    /// Lengths (displacements, overlaps): `s^(4/5)`.
    pub length: f64,
    /// Times: `s^(-1/5)` (a time `t` at `V` is the time `t / time` at `V0`).
    pub time: f64,
    /// Velocities: `s`.
    pub velocity: f64,
    /// Forces: `s^(6/5)`.
    pub force: f64,
}

impl SpeedScaling {
    /// The scaling from `v0` to `v`; None unless both are finite and > 0.
    pub fn new(v: f64, v0: f64) -> Option<SpeedScaling> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !(ok(v) && ok(v0)) {
            return None;
        }
        let s = v / v0;
        let fifth = s.powf(0.2);
        Some(SpeedScaling {
            ratio: s,
            length: fifth.powi(4),
            time: 1.0 / fifth,
            velocity: s,
            force: fifth.powi(6),
        })
    }
}

/// A failed rescaled prediction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScalingError {
    /// The chain breaks the symmetry: one solve per strike is needed.
    #[error("the striker-speed scaling does not hold: {}", list(.0))]
    NotApplicable(Vec<ScalingObstacle>),
    /// The reference simulation failed.
    #[error(transparent)]
    Simulation(#[from] SimulationError),
    /// A trajectory that cannot serve as a reference.
    #[error("the reference trajectory {0}")]
    Reference(String),
    /// A target speed that is not finite and > 0.
    #[error("striker speed {0} m/s must be finite and > 0")]
    Speed(f64),
    /// A time beyond the span the reference covers at this speed.
    #[error("time {time_s} s is beyond the {covered_s} s the reference solve covers at {velocity_m_s} m/s")]
    OutOfRange {
        /// The time asked for, s.
        time_s: f64,
        /// The span covered at this speed, s.
        covered_s: f64,
        /// The striker speed, m/s.
        velocity_m_s: f64,
    },
    /// A bead or contact number outside the chain.
    #[error("{what} {index} is out of range 1..={n}")]
    Index {
        /// "bead" or "contact".
        what: &'static str,
        /// The 1-based number given.
        index: usize,
        /// Beads (= contacts) in the chain.
        n: usize,
    },
    /// A requested observable the motion does not produce.
    #[error("{0}")]
    Prediction(String),
    /// A threshold that is not finite and >= 0.
    #[error("threshold force {0} N must be finite and >= 0")]
    Threshold(f64),
    /// The sampled traces do not validate.
    #[error(transparent)]
    Traces(#[from] TracesError),
}

fn list(v: &[ScalingObstacle]) -> String {
    v.iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// One finely stored solve of a chain at its own striker speed `V0`: positions,
/// velocities and accelerations of every bead on a uniform grid `t_j = j h`.
#[derive(Debug, Clone)]
pub struct ReferenceMotion {
    chain: Chain,
    /// Whether the symmetry holds ([`scaling_obstacles`] is empty); if not, the motion
    /// serves its own striker speed only.
    obstacles: Vec<ScalingObstacle>,
    /// Initial (rest) displacements: the stored displacements are relative to them.
    rest: Vec<f64>,
    n: usize,
    interval: f64,
    samples: usize,
    /// Bead-major displacement, velocity and acceleration: `[u, v, a]` of bead `i` at
    /// `t_j` is `uva[i * samples + j]`. A recording films two beads, so its predictions
    /// read two contiguous runs (a few hundred kB) instead of striding through every
    /// bead's row at every frame; this layout made them several times faster.
    uva: Vec<[f64; 3]>,
    /// Per bead, the first sample whose `[u, v, a]` is not exactly zero (`samples` if
    /// none): before it the bead is at rest, and its interpolated displacement is exactly
    /// zero without being computed ([`StrikeMotion::frame_displacements`]).
    first_moving: Vec<usize>,
    /// Contact-major internal state of the contact law (the standard linear solid's
    /// `w_k` at `t_j` is `internal[k * samples + j]`); empty for a law without one.
    internal: Vec<f64>,
}

/// The observer of [`ReferenceMotion::simulate`]: each sample's `[u - u0, v, a]` of
/// every bead straight into the bead-major store, `a` from the total contact forces as
/// in [`ReferenceMotion::from_trajectory`] (the same operations, so the same values).
struct Recorder<'a> {
    chain: &'a Chain,
    u0: &'a [f64],
    samples: usize,
    uva: Vec<[f64; 3]>,
    forces: Vec<f64>,
    first_moving: Vec<usize>,
    /// Contact-major internal state (as [`ReferenceMotion`]'s).
    internal: Vec<f64>,
    /// The next sample's index.
    next: usize,
    /// Whether beads past the integrator's active window may be skipped (without
    /// precompression their forces, and so their accelerations, are exactly zero).
    window: bool,
}

impl crate::integrate::Observer for Recorder<'_> {
    fn sample(&mut self, t: f64, u: &[f64], v: &[f64], dissipated: f64) -> ControlFlow<()> {
        self.sample_active(t, u, v, dissipated, u.len())
    }

    /// Records the motion only.
    fn needs_dissipation(&self) -> bool {
        false
    }

    fn sample_active(
        &mut self,
        t: f64,
        u: &[f64],
        v: &[f64],
        dissipated: f64,
        active: usize,
    ) -> ControlFlow<()> {
        self.sample_internal(t, u, v, &[], dissipated, active)
    }

    fn sample_internal(
        &mut self,
        _t: f64,
        u: &[f64],
        v: &[f64],
        z: &[f64],
        _dissipated: f64,
        active: usize,
    ) -> ControlFlow<()> {
        let j = self.next;
        if j >= self.samples {
            return ControlFlow::Break(());
        }
        self.next += 1;
        let c = self.chain;
        let n = u.len();
        let m = if self.window { active.clamp(1, n) } else { n };
        // Contacts 0..m: contact m - 1 joins bead m - 1 to bead m (at rest), the wall's
        // when m = n.
        c.contact_forces(u, v, z, &mut self.forces[..m]);
        for i in 0..m {
            let left = if i == 0 {
                c.precompression
            } else {
                self.forces[i - 1]
            };
            let x = [
                u[i] - self.u0[i],
                v[i],
                (left - self.forces[i]) * c.inv_mass[i],
            ];
            self.uva[i * self.samples + j] = x;
            if self.first_moving[i] == self.samples && x != [0.0; 3] {
                self.first_moving[i] = j;
            }
        }
        if !self.internal.is_empty() {
            for (k, w) in z.iter().enumerate() {
                self.internal[k * self.samples + j] = *w;
            }
        }
        ControlFlow::Continue(())
    }
}

impl ReferenceMotion {
    /// Integrates `chain` at its striker speed with `settings` (duration and output
    /// interval: the span and the storage step `h` of the reference; choose `h` a small
    /// fraction of the pulse width, e.g. a sixteenth of a frame).
    ///
    /// Where the symmetry does not hold ([`scaling_obstacles`]), the reference serves
    /// its own striker speed only ([`ReferenceMotion::at_speed`] refuses others).
    ///
    /// # Errors
    /// The simulation's error, or as [`ReferenceMotion::from_trajectory`].
    ///
    /// The same motion, bit for bit, as [`ReferenceMotion::from_trajectory`] of
    /// [`crate::simulate::simulate`]'s trajectory, recorded straight into the bead-major store: no
    /// energies or elastic forces, and without precompression only the integrator's
    /// active window of beads (the others are exactly at rest, stored as zeros).
    pub fn simulate(
        chain: &Chain,
        settings: &SimulationSettings,
    ) -> Result<ReferenceMotion, ScalingError> {
        let n = chain.len();
        let u0 = chain.initial_displacement();
        let v0 = chain.initial_velocity();
        let z0 = chain.initial_internal();
        let problem = crate::integrate::Problem {
            u0: &u0,
            v0: &v0,
            z0: &z0,
            t_end: settings.duration,
            interval: settings.output_interval,
        };
        let samples = problem.n_samples();
        let values = samples.saturating_mul(n);
        if values > crate::settings::MAX_STORED_VALUES {
            return Err(SimulationError::TooLarge {
                values,
                limit: crate::settings::MAX_STORED_VALUES,
            }
            .into());
        }
        if samples < 2 || !(settings.output_interval.is_finite() && settings.output_interval > 0.0)
        {
            return Err(ScalingError::Reference(format!(
                "has {samples} samples at output interval {} s; at least 2 are needed",
                settings.output_interval
            )));
        }
        let mut rec = Recorder {
            chain,
            u0: &u0,
            samples,
            uva: vec![[0.0; 3]; values],
            forces: vec![0.0; n],
            first_moving: vec![samples; n],
            internal: vec![0.0; if z0.is_empty() { 0 } else { values }],
            next: 0,
            window: chain.precompression == 0.0,
        };
        crate::simulate::run_integrator(chain, settings, &problem, &mut rec)
            .map_err(SimulationError::from)?;
        if rec.next != samples {
            return Err(ScalingError::Reference(format!(
                "the integration delivered {} of {samples} samples",
                rec.next
            )));
        }
        Ok(ReferenceMotion {
            chain: chain.clone(),
            obstacles: scaling_obstacles(chain),
            rest: u0.clone(),
            n,
            interval: settings.output_interval,
            samples,
            uva: rec.uva,
            first_moving: rec.first_moving,
            internal: rec.internal,
        })
    }

    /// A reference from a trajectory of `chain` (as [`crate::simulate::simulate`] returns it).
    ///
    /// # Errors
    /// [`ScalingError::Reference`] for a trajectory of another chain size, with fewer
    /// than two samples, or with an output interval that is not finite and > 0.
    pub fn from_trajectory(
        chain: &Chain,
        traj: &Trajectory,
    ) -> Result<ReferenceMotion, ScalingError> {
        let obstacles = scaling_obstacles(chain);
        let n = chain.len();
        let samples = traj.len();
        if traj.n != n || samples < 2 || traj.displacement.len() != samples * n {
            return Err(ScalingError::Reference(format!(
                "has {} samples of {} beads; a chain of {n} beads needs at least 2",
                samples, traj.n
            )));
        }
        if !(traj.interval.is_finite() && traj.interval > 0.0) {
            return Err(ScalingError::Reference(format!(
                "has output interval {} s",
                traj.interval
            )));
        }
        // Accelerations from the recorded total forces: m_i a_i = F_{i-1} - F_i, with
        // F_0 the precompression (paper eq. 5).
        let mut uva = vec![[0.0; 3]; samples * n];
        for (j, f) in traj.force.chunks_exact(n).enumerate() {
            for i in 0..n {
                let left = if i == 0 {
                    chain.precompression
                } else {
                    f[i - 1]
                };
                uva[i * samples + j] = [
                    traj.displacement[j * n + i],
                    traj.velocity[j * n + i],
                    (left - f[i]) * chain.inv_mass[i],
                ];
            }
        }
        let first_moving = uva
            .chunks_exact(samples)
            .map(|b| b.iter().position(|x| *x != [0.0; 3]).unwrap_or(samples))
            .collect();
        let nz = chain.internal_dof();
        if traj.internal.len() != samples * nz {
            return Err(ScalingError::Reference(format!(
                "has {} values of internal state; the `{}` law needs {}",
                traj.internal.len(),
                chain.law.kind,
                samples * nz
            )));
        }
        let mut internal = vec![0.0; samples * nz];
        for (j, z) in traj.internal.chunks_exact(n.max(1)).enumerate() {
            for (k, w) in z.iter().enumerate() {
                internal[k * samples + j] = *w;
            }
        }
        Ok(ReferenceMotion {
            chain: chain.clone(),
            obstacles,
            rest: chain.initial_displacement(),
            n,
            interval: traj.interval,
            samples,
            uva,
            first_moving,
            internal,
        })
    }

    /// The beads' rest displacements (the stored displacements are relative to them).
    pub fn rest(&self) -> &[f64] {
        &self.rest
    }

    /// The chain it is a solve of.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The reference striker speed `V0`, m/s.
    pub fn reference_velocity(&self) -> f64 {
        self.chain.striker_velocity
    }

    /// The span of the reference solve at `V0`, s.
    pub fn duration(&self) -> f64 {
        (self.samples - 1) as f64 * self.interval
    }

    /// The storage step `h` of the reference, s.
    pub fn interval(&self) -> f64 {
        self.interval
    }

    /// Whether this reference serves every striker speed (the symmetry holds).
    pub fn is_scalable(&self) -> bool {
        self.obstacles.is_empty()
    }

    /// What breaks the symmetry for this chain (empty: it holds).
    pub fn obstacles(&self) -> &[ScalingObstacle] {
        &self.obstacles
    }

    /// The motion at striker speed `velocity` (m/s), by rescaling.
    ///
    /// # Errors
    /// [`ScalingError::Speed`] unless `velocity` is finite and > 0;
    /// [`ScalingError::NotApplicable`] for a speed other than the reference's where the
    /// symmetry does not hold.
    pub fn at_speed(&self, velocity: f64) -> Result<StrikeMotion<'_>, ScalingError> {
        let scale = SpeedScaling::new(velocity, self.reference_velocity())
            .ok_or(ScalingError::Speed(velocity))?;
        if !self.is_scalable() && velocity != self.reference_velocity() {
            return Err(ScalingError::NotApplicable(self.obstacles.clone()));
        }
        Ok(StrikeMotion {
            reference: self,
            scale,
        })
    }

    /// The motion at striker speed `velocity` by rescaling, whether or not the symmetry
    /// holds: exact where it does, else an approximation whose error grows with
    /// `|ln(V / V0)|` (the per-recording model interpolates such reads between solves
    /// at nearby speeds: [`crate::protocol`]).
    ///
    /// # Errors
    /// [`ScalingError::Speed`] unless `velocity` is finite and > 0.
    pub fn rescaled_to(&self, velocity: f64) -> Result<StrikeMotion<'_>, ScalingError> {
        let scale = SpeedScaling::new(velocity, self.reference_velocity())
            .ok_or(ScalingError::Speed(velocity))?;
        Ok(StrikeMotion {
            reference: self,
            scale,
        })
    }

    /// State of every bead at reference time `t` (0 <= t <= duration) by quintic
    /// Hermite interpolation; for `t < 0` the free flight before impact (the striker at
    /// `V0 t`, the others at rest).
    fn state_into(&self, t: f64, u: &mut [f64], v: &mut [f64]) {
        let n = self.n;
        if t < 0.0 {
            u.fill(0.0);
            v.fill(0.0);
            u[0] = self.reference_velocity() * t;
            v[0] = self.reference_velocity();
            return;
        }
        let (j, f) = self.locate(t);
        let h = self.interval;
        let w = QuinticWeights::new(f, h);
        for i in 0..n {
            let ([u0, v0, a0], [u1, v1, a1]) = self.pair(i, j);
            u[i] = w.value(u0, v0, a0, u1, v1, a1);
            v[i] = w.slope(u0, v0, a0, u1, v1, a1);
        }
    }
}

impl ReferenceMotion {
    /// The stored interval `[t_j, t_j+1]` holding reference time `t >= 0` (the last one
    /// beyond the span) and the fraction of it at `t`.
    #[inline]
    fn locate(&self, t: f64) -> (usize, f64) {
        let x = t / self.interval;
        let j = (x.floor() as usize).min(self.samples - 2);
        (j, (x - j as f64).clamp(0.0, 1.0))
    }

    /// Bead `i`'s stored `[u, v, a]` at `t_j` and `t_(j+1)` (0-based, `j + 1 < samples`).
    #[inline]
    fn pair(&self, i: usize, j: usize) -> ([f64; 3], [f64; 3]) {
        let p = i * self.samples + j;
        (self.uva[p], self.uva[p + 1])
    }

    /// Free flight before impact (`t < 0`): bead `i` (0-based) is at `(u, v)`; only the
    /// striker moves.
    #[inline]
    fn before_impact(&self, t: f64, i: usize) -> (f64, f64) {
        if i == 0 {
            (self.reference_velocity() * t, self.reference_velocity())
        } else {
            (0.0, 0.0)
        }
    }

    /// Displacement of the beads `beads` (0-based) at reference time `t` into `u`: the
    /// value half of [`ReferenceMotion::beads_into`], the hot path of per-recording
    /// predictions.
    #[inline]
    fn displacements_into(&self, t: f64, beads: &[usize], u: &mut [f64]) {
        if t < 0.0 {
            for (m, &i) in beads.iter().enumerate() {
                u[m] = self.before_impact(t, i).0;
            }
            return;
        }
        let (j, f) = self.locate(t);
        self.displacements_located(j, f, beads, u);
    }

    /// [`ReferenceMotion::displacements_into`] at a located time `t >= 0`: interval `j`,
    /// fraction `f` ([`ReferenceMotion::locate`]).
    #[inline]
    fn displacements_located(&self, j: usize, f: f64, beads: &[usize], u: &mut [f64]) {
        let h = self.interval;
        let w = QuinticWeights::values(f, h);
        for (m, &i) in beads.iter().enumerate() {
            let ([u0, v0, a0], [u1, v1, a1]) = self.pair(i, j);
            u[m] = w[0] * u0 + w[3] * u1 + w[1] * v0 + w[4] * v1 + w[2] * a0 + w[5] * a1;
        }
    }

    /// Displacement and velocity of the beads `beads` (0-based) at reference time `t`
    /// into `u` and `v` (one entry per bead asked for): [`ReferenceMotion::state_into`]
    /// restricted to a few beads, the hot path of per-recording predictions.
    #[inline]
    fn beads_into(&self, t: f64, beads: &[usize], u: &mut [f64], v: &mut [f64]) {
        if t < 0.0 {
            for (m, &i) in beads.iter().enumerate() {
                (u[m], v[m]) = self.before_impact(t, i);
            }
            return;
        }
        let (j, f) = self.locate(t);
        let h = self.interval;
        let w = QuinticWeights::new(f, h);
        for (m, &i) in beads.iter().enumerate() {
            let ([u0, v0, a0], [u1, v1, a1]) = self.pair(i, j);
            u[m] = w.value(u0, v0, a0, u1, v1, a1);
            v[m] = w.slope(u0, v0, a0, u1, v1, a1);
        }
    }
}

impl ReferenceMotion {
    /// Force of contact `k` (0-based) in the state `(u, v)` at reference time `t`, `u`
    /// relative to the rest state (as stored).
    #[inline]
    fn contact_force(
        &self,
        k: usize,
        t: f64,
        u: &[f64],
        v: &[f64],
    ) -> crate::contact::ContactForce {
        let overlap = if k + 1 < self.n {
            (u[k] + self.rest[k]) - (u[k + 1] + self.rest[k + 1])
        } else {
            u[k] + self.rest[k]
        };
        self.force_of(k, overlap, self.chain.overlap(v, k), || {
            self.internal_at(k, t)
        })
    }

    /// Force of contact `k` at `overlap` and `rate`, with `w` the internal state's value
    /// (asked for only by a law that has one).
    #[inline]
    fn force_of(
        &self,
        k: usize,
        overlap: f64,
        rate: f64,
        w: impl FnOnce() -> f64,
    ) -> crate::contact::ContactForce {
        let c = &self.chain;
        if self.internal.is_empty() {
            c.law.force(overlap, rate, c.hertz[k], c.damping[k])
        } else {
            c.law
                .force_internal(overlap, w(), c.hertz[k], c.damping[k], c.relaxation_rate[k])
                .0
        }
    }

    /// The internal state of contact `k` (0-based) at reference time `t` (the standard
    /// linear solid's `w_k`): cubic Hermite between the stored samples, its slopes the
    /// law's rates `w' = (g - w) / tau` there (error O(h^4) like the velocities'); the
    /// rest value before impact. Zero for a law without internal state.
    fn internal_at(&self, k: usize, t: f64) -> f64 {
        if self.internal.is_empty() {
            return 0.0;
        }
        let w = &self.internal[k * self.samples..(k + 1) * self.samples];
        if t < 0.0 {
            return w[0];
        }
        let (j, f) = self.locate(t);
        let overlap = |j: usize| {
            let u = |i: usize| self.uva[i * self.samples + j][0] + self.rest[i];
            if k + 1 < self.n {
                u(k) - u(k + 1)
            } else {
                u(k)
            }
        };
        let c = &self.chain;
        let slope = |j: usize| {
            c.law
                .force_internal(
                    overlap(j),
                    w[j],
                    c.hertz[k],
                    c.damping[k],
                    c.relaxation_rate[k],
                )
                .1
        };
        let h = self.interval;
        let (f2, f3) = (f * f, f * f * f);
        (2.0 * f3 - 3.0 * f2 + 1.0) * w[j]
            + (f3 - 2.0 * f2 + f) * h * slope(j)
            + (-2.0 * f3 + 3.0 * f2) * w[j + 1]
            + (f3 - f2) * h * slope(j + 1)
    }
}

/// Quintic Hermite weights on one interval of length `h` at fraction `f`: matches value,
/// slope and curvature at both ends (exact for polynomials of degree 5).
struct QuinticWeights {
    h: f64,
    /// Value weights of u0, v0 h, a0 h^2, u1, v1 h, a1 h^2.
    w: [f64; 6],
    /// Slope weights (times h) of the same.
    d: [f64; 6],
}

impl QuinticWeights {
    /// The value weights of u0, v0, a0, u1, v1, a1 (the powers of `h` included).
    #[inline]
    fn values(f: f64, h: f64) -> [f64; 6] {
        let (f2, f3) = (f * f, f * f * f);
        let (f4, f5) = (f3 * f, f3 * f2);
        let h2 = h * h;
        [
            1.0 - 10.0 * f3 + 15.0 * f4 - 6.0 * f5,
            h * (f - 6.0 * f3 + 8.0 * f4 - 3.0 * f5),
            h2 * 0.5 * (f2 - 3.0 * f3 + 3.0 * f4 - f5),
            10.0 * f3 - 15.0 * f4 + 6.0 * f5,
            h * (-4.0 * f3 + 7.0 * f4 - 3.0 * f5),
            h2 * 0.5 * (f3 - 2.0 * f4 + f5),
        ]
    }

    fn new(f: f64, h: f64) -> Self {
        let (f2, f3) = (f * f, f * f * f);
        let (f4, f5) = (f3 * f, f3 * f2);
        let w = [
            1.0 - 10.0 * f3 + 15.0 * f4 - 6.0 * f5,
            f - 6.0 * f3 + 8.0 * f4 - 3.0 * f5,
            0.5 * (f2 - 3.0 * f3 + 3.0 * f4 - f5),
            10.0 * f3 - 15.0 * f4 + 6.0 * f5,
            -4.0 * f3 + 7.0 * f4 - 3.0 * f5,
            0.5 * (f3 - 2.0 * f4 + f5),
        ];
        let d = [
            -30.0 * f2 + 60.0 * f3 - 30.0 * f4,
            1.0 - 18.0 * f2 + 32.0 * f3 - 15.0 * f4,
            0.5 * (2.0 * f - 9.0 * f2 + 12.0 * f3 - 5.0 * f4),
            30.0 * f2 - 60.0 * f3 + 30.0 * f4,
            -12.0 * f2 + 28.0 * f3 - 15.0 * f4,
            0.5 * (3.0 * f2 - 8.0 * f3 + 5.0 * f4),
        ];
        QuinticWeights { h, w, d }
    }

    #[inline]
    fn value(&self, u0: f64, v0: f64, a0: f64, u1: f64, v1: f64, a1: f64) -> f64 {
        let (h, w) = (self.h, &self.w);
        w[0] * u0 + w[3] * u1 + h * (w[1] * v0 + w[4] * v1) + h * h * (w[2] * a0 + w[5] * a1)
    }

    #[inline]
    fn slope(&self, u0: f64, v0: f64, a0: f64, u1: f64, v1: f64, a1: f64) -> f64 {
        let (h, d) = (self.h, &self.d);
        (d[0] * u0 + d[3] * u1) / h + d[1] * v0 + d[4] * v1 + h * (d[2] * a0 + d[5] * a1)
    }
}

/// Each series minus its first sample: a camera measures every bead's displacement
/// from where it is in the first frame (the reference image), so a bead already moving
/// when the recording starts (the striker, in a recording triggered after contact) is
/// measured from there, and so is a contact's overlap.
fn relative_to_first_frame(series: &mut [Vec<f64>]) {
    for s in series {
        if let Some(&u0) = s.first() {
            s.iter_mut().for_each(|x| *x -= u0);
        }
    }
}

/// The operator of [`StrikeMotion::frame_observables`] on frame series of the filmed
/// `beads`' displacements (1-based, increasing; each series one bead's, from its rest
/// position `rest`): the incident pulse of the measured elastic force
/// `hertz[k - 1] delta_k^(3/2)` of every contact whose beads are both filmed, the
/// displacement peak of every filmed bead, the wave speed from those pulses, with
/// displacements measured from the first frame. `chain` gives the contact positions.
pub fn observables_of_frames(
    mut series: Vec<Vec<f64>>,
    beads: &[usize],
    dt: f64,
    settings: &beadfit_core::observe::ObservableSettings,
    hertz: &[f64],
    chain: &Chain,
    rest: &[f64],
) -> crate::forward::SimulatedObservables {
    use beadfit_core::observe::{
        incident_pulse, peak_parabolic, wave_speed_observable, ContactObservation, Series,
    };
    let n = chain.len();
    let frames = series.first().map_or(0, Vec::len);
    relative_to_first_frame(&mut series);
    let of = |b: usize| beads.iter().position(|&x| x == b).map(|m| &series[m]);
    let mut contacts = vec![None; n];
    let mut peaks = vec![None; n];
    let mut force = vec![0.0; frames];
    for k in 1..=n {
        let (left, right) = match (of(k), if k < n { of(k + 1) } else { None }) {
            (Some(l), Some(rt)) => (l, Some(rt)),
            (Some(l), None) if k == n => (l, None),
            _ => continue,
        };
        let a = hertz[k - 1];
        let (rest_l, rest_r) = (rest[k - 1], if k < n { rest[k] } else { 0.0 });
        for (j, f) in force.iter_mut().enumerate() {
            let delta = match right {
                Some(rt) => (left[j] + rest_l) - (rt[j] + rest_r),
                None => left[j] + rest_l,
            };
            *f = chain.law.force(delta, 0.0, a, 0.0).elastic;
        }
        contacts[k - 1] = incident_pulse(
            Series {
                t0: 0.0,
                dt,
                values: &force,
            },
            settings,
        )
        .map(|p| ContactObservation {
            contact: k,
            arrival_time: p.arrival_time,
            peak_force: p.peak,
            merged: p.merged,
        });
    }
    for (&b, u) in beads.iter().zip(&series) {
        peaks[b - 1] = peak_parabolic(Series {
            t0: 0.0,
            dt,
            values: u,
        });
    }
    let speed = wave_speed_observable(
        &contacts,
        &chain.contact_position,
        settings.wave_speed_range(n),
    )
    .map(|w| w.speed);
    crate::forward::SimulatedObservables {
        contacts,
        peaks,
        wave_speed: speed,
    }
}

/// The motion of the chain struck at another speed: a view of a [`ReferenceMotion`]
/// through a [`SpeedScaling`]. Times are since impact (contact of beads 1 and 2), s;
/// beads and contacts are numbered from 1 as in the data files (contact `k` joins beads
/// `k` and `k + 1`, contact `N` is the wall).
#[derive(Debug, Clone, Copy)]
pub struct StrikeMotion<'a> {
    reference: &'a ReferenceMotion,
    scale: SpeedScaling,
}

impl StrikeMotion<'_> {
    /// The striker speed of this strike, m/s.
    pub fn velocity(&self) -> f64 {
        self.scale.ratio * self.reference.reference_velocity()
    }

    /// The factors from the reference speed to this one.
    pub fn scaling(&self) -> SpeedScaling {
        self.scale
    }

    /// The span after impact this strike's motion is known for, s (the reference span
    /// times `s^(-1/5)`).
    pub fn duration(&self) -> f64 {
        self.reference.duration() * self.scale.time
    }

    fn reference_time(&self, t: f64) -> Result<f64, ScalingError> {
        let covered = self.duration();
        // A relative tolerance keeps the last sample despite rounding.
        if !t.is_finite() || t > covered * (1.0 + 1e-12) {
            return Err(ScalingError::OutOfRange {
                time_s: t,
                covered_s: covered,
                velocity_m_s: self.velocity(),
            });
        }
        Ok((t / self.scale.time).min(self.reference.duration()))
    }

    /// Displacements (m) and velocities (m/s) of every bead at time `t` into `u` and `v`
    /// (each of the chain's length). Before impact (`t < 0`): free flight.
    ///
    /// # Errors
    /// [`ScalingError::OutOfRange`] beyond [`StrikeMotion::duration`] or for a
    /// non-finite `t`.
    ///
    /// # Panics
    /// If `u` or `v` is not as long as the chain (a programming error).
    pub fn state(&self, t: f64, u: &mut [f64], v: &mut [f64]) -> Result<(), ScalingError> {
        assert_eq!(u.len(), self.reference.n, "state buffer length");
        assert_eq!(v.len(), self.reference.n, "state buffer length");
        let tr = self.reference_time(t)?;
        self.reference.state_into(tr, u, v);
        u.iter_mut().for_each(|x| *x *= self.scale.length);
        v.iter_mut().for_each(|x| *x *= self.scale.velocity);
        Ok(())
    }

    fn check(&self, what: &'static str, index: usize) -> Result<usize, ScalingError> {
        let n = self.reference.n;
        if (1..=n).contains(&index) {
            Ok(index - 1)
        } else {
            Err(ScalingError::Index { what, index, n })
        }
    }

    /// Samples of one quantity at `times`, computed from the reference state.
    fn series(
        &self,
        times: &[f64],
        mut of_state: impl FnMut(f64, &[f64], &[f64]) -> f64,
    ) -> Result<Vec<f64>, ScalingError> {
        let n = self.reference.n;
        let (mut u, mut v) = (vec![0.0; n], vec![0.0; n]);
        times
            .iter()
            .map(|&t| {
                let tr = self.reference_time(t)?;
                self.reference.state_into(tr, &mut u, &mut v);
                Ok(of_state(tr, &u, &v))
            })
            .collect()
    }

    /// Displacement of bead `bead` (1-based) at each of `times`, m.
    ///
    /// # Errors
    /// [`ScalingError::Index`] for a bead outside the chain, else as
    /// [`StrikeMotion::state`].
    pub fn displacement_series(
        &self,
        bead: usize,
        times: &[f64],
    ) -> Result<Vec<f64>, ScalingError> {
        let i = self.check("bead", bead)?;
        let k = self.scale.length;
        self.series(times, |_, u, _| k * u[i])
    }

    /// Total contact force (Hertz + Tsuji, N) of contact `contact` (1-based) at each of
    /// `times`.
    ///
    /// # Errors
    /// As [`StrikeMotion::displacement_series`].
    pub fn force_series(&self, contact: usize, times: &[f64]) -> Result<Vec<f64>, ScalingError> {
        let k = self.check("contact", contact)?;
        let (r, scale) = (self.reference, self.scale.force);
        self.series(times, |t, u, v| scale * r.contact_force(k, t, u, v).total)
    }

    /// Elastic (Hertz) force `A delta^(3/2)` (N) of contact `contact` (1-based) at each of
    /// `times`: the force a camera measures (paper eq. 4) when `A` is the true one.
    ///
    /// # Errors
    /// As [`StrikeMotion::displacement_series`].
    pub fn elastic_force_series(
        &self,
        contact: usize,
        times: &[f64],
    ) -> Result<Vec<f64>, ScalingError> {
        let k = self.check("contact", contact)?;
        let (r, scale) = (self.reference, self.scale.force);
        self.series(times, |t, u, v| scale * r.contact_force(k, t, u, v).elastic)
    }

    /// The recorded displacements of `beads` (1-based) at `times` (s since impact) as
    /// [`Traces`] whose time column is `times - time_origin` (a recording's clock starts
    /// at its trigger plus frame phase: docs/model.md, "The experiment's protocol"), each
    /// the mean over an exposure of `exposure` s centred on its time ([`exposure_nodes`];
    /// 0: the displacement at that instant).
    ///
    /// # Errors
    /// As [`StrikeMotion::displacement_series`]; [`ScalingError::Traces`] if the times
    /// are not strictly increasing or `beads` is empty or repeats a bead.
    pub fn traces(
        &self,
        beads: &[usize],
        times: &[f64],
        time_origin: f64,
        exposure: f64,
    ) -> Result<Traces, ScalingError> {
        let series = beads
            .iter()
            .map(|&b| {
                let mut mean = vec![0.0; times.len()];
                for (offset, w) in exposure_nodes(exposure) {
                    let shifted: Vec<f64> = times.iter().map(|t| t + offset).collect();
                    for (m, x) in mean.iter_mut().zip(self.displacement_series(b, &shifted)?) {
                        *m += w * x;
                    }
                }
                Ok((b, mean.into_iter().map(Some).collect()))
            })
            .collect::<Result<Vec<_>, ScalingError>>()?;
        let clock = times.iter().map(|t| t - time_origin).collect();
        Ok(Traces::new(clock, series, self.reference.n)?)
    }

    /// The observables a recording of `beads` (1-based) gives, sampled at `times` (s
    /// since impact: the recording's frame times) on the recording's clock
    /// `times - time_origin`: exactly as [`crate::forward::ForwardModel`] computes them
    /// for a recording that starts at impact (docs/model.md, "Observables"). The incident
    /// pulse of every contact whose beads are both in `beads` (contact `N` needs bead
    /// `N` only), from the elastic force times `hertz_ratio[k - 1]` (the nominal over the
    /// true Hertz coefficient with which measured approaches become forces; 1 where
    /// they agree); the displacement peak of every bead in `beads`; the wave speed over
    /// `settings`' contact range from those pulses. Everything else is None.
    /// Displacements and overlaps are measured from the first sample, as a camera
    /// measures them from its first frame; this matters only for a bead already moving
    /// then (the striker, when the camera triggers after contact).
    ///
    /// `times` must be uniform (frame interval `times[1] - times[0]`) and hold at least
    /// two samples: this is [`StrikeMotion::frame_observables`] on the recording's clock.
    ///
    /// # Errors
    /// As [`StrikeMotion::displacement_series`]; [`ScalingError::Reference`] for fewer
    /// than two times or a `hertz_ratio` of another length than the chain.
    pub fn observables(
        &self,
        beads: &[usize],
        times: &[f64],
        time_origin: f64,
        settings: &beadfit_core::observe::ObservableSettings,
        hertz_ratio: &[f64],
    ) -> Result<crate::forward::SimulatedObservables, ScalingError> {
        if times.len() < 2 {
            return Err(ScalingError::Reference(format!(
                "cannot be sampled at {} times",
                times.len()
            )));
        }
        let (first, dt) = (times[0], times[1] - times[0]);
        let grid = FrameGrid {
            origin: first,
            dt,
            frames: times.len(),
            exposure: 0.0,
        };
        let mut sim = self.frame_observables(beads, grid, settings, hertz_ratio)?;
        // frame_observables' clock starts at the first frame; this one at `time_origin`.
        sim.shift_times(first - time_origin);
        Ok(sim)
    }

    /// Displacements (m) of `beads` (1-based) in the frames exposed at `origin + k dt`
    /// (s since impact), `k = 0..frames`, one series per bead: each frame the mean
    /// displacement over an exposure of `exposure` s centred on its time
    /// ([`exposure_nodes`]), and with `exposure` 0 exactly what
    /// [`StrikeMotion::displacement_series`] gives at those instants, interpolating only
    /// the beads asked for (the hot path of per-recording predictions).
    ///
    /// # Errors
    /// [`ScalingError::Index`] for a bead outside the chain; [`ScalingError::OutOfRange`]
    /// for a frame beyond [`StrikeMotion::duration`] or non-finite times.
    pub fn frame_displacements(
        &self,
        beads: &[usize],
        origin: f64,
        dt: f64,
        frames: usize,
        exposure: f64,
    ) -> Result<Vec<Vec<f64>>, ScalingError> {
        if exposure == 0.0 {
            return self.instant_displacements(beads, origin, dt, frames);
        }
        let mut mean: Vec<Vec<f64>> = Vec::new();
        for (offset, w) in exposure_nodes(exposure) {
            let series = self.instant_displacements(beads, origin + offset, dt, frames)?;
            if mean.is_empty() {
                mean = vec![vec![0.0; frames]; series.len()];
            }
            for (m, x) in mean.iter_mut().zip(&series) {
                for (mi, xi) in m.iter_mut().zip(x) {
                    *mi += w * xi;
                }
            }
        }
        Ok(mean)
    }

    /// [`StrikeMotion::frame_displacements`] of an instantaneous exposure: the
    /// displacements at the instants `origin + k dt`.
    fn instant_displacements(
        &self,
        beads: &[usize],
        origin: f64,
        dt: f64,
        frames: usize,
    ) -> Result<Vec<Vec<f64>>, ScalingError> {
        let idx: Vec<usize> = beads
            .iter()
            .map(|&b| self.check("bead", b))
            .collect::<Result<_, _>>()?;
        if frames > 0 {
            self.reference_time(origin + (frames - 1) as f64 * dt)?;
            self.reference_time(origin)?;
        }
        let m = idx.len();
        let mut out = vec![Vec::with_capacity(frames); m];
        let mut u = vec![0.0; m];
        let (to_ref, length) = (1.0 / self.scale.time, self.scale.length);
        let end = self.reference.duration();
        // Frames whose stored neighbours are all at rest for these beads are exactly
        // zero (the interpolant of zeros): not computed.
        let r = self.reference;
        let rest_until = idx
            .iter()
            .map(|&i| r.first_moving[i])
            .min()
            .unwrap_or(0)
            .saturating_sub(1);
        for j in 0..frames {
            let t = ((origin + j as f64 * dt) * to_ref).min(end);
            if t >= 0.0 {
                let (jj, f) = r.locate(t);
                if jj < rest_until {
                    for series in out.iter_mut() {
                        series.push(0.0);
                    }
                    continue;
                }
                r.displacements_located(jj, f, &idx, &mut u);
            } else {
                r.displacements_into(t, &idx, &mut u);
            }
            for (series, &x) in out.iter_mut().zip(&u) {
                series.push(length * x);
            }
        }
        Ok(out)
    }

    /// The observables of a recording of `beads` (1-based, increasing) filmed on `grid`
    /// (frames exposed at `origin + k dt` s since impact, `k = 0..frames`, for `exposure`
    /// s each: [`StrikeMotion::frame_displacements`]), on the recording's
    /// clock `k dt`: the same operator as [`StrikeMotion::observables`] (the incident pulse
    /// of the elastic force `hertz_ratio[k - 1] A_k delta_k^(3/2)` of every contact whose
    /// beads are both filmed, the displacement peak of every filmed bead, the wave speed
    /// from those pulses, with displacements measured from the first frame), computed
    /// from the filmed beads' displacements alone. Requires
    /// the symmetry's rest state (every bead starting at zero displacement), which every
    /// rescalable reference has.
    ///
    /// # Errors
    /// As [`StrikeMotion::frame_displacements`]; [`ScalingError::Reference`] for fewer
    /// than two frames or a `hertz_ratio` of another length than the chain.
    pub fn frame_observables(
        &self,
        beads: &[usize],
        grid: FrameGrid,
        settings: &beadfit_core::observe::ObservableSettings,
        hertz_ratio: &[f64],
    ) -> Result<crate::forward::SimulatedObservables, ScalingError> {
        let FrameGrid {
            origin,
            dt,
            frames,
            exposure,
        } = grid;
        let r = self.reference;
        let n = r.n;
        if frames < 2 || hertz_ratio.len() != n {
            return Err(ScalingError::Reference(format!(
                "cannot be sampled at {frames} frames with {} Hertz ratios for {n} contacts",
                hertz_ratio.len()
            )));
        }
        let series = self.frame_displacements(beads, origin, dt, frames, exposure)?;
        let hertz: Vec<f64> = hertz_ratio
            .iter()
            .zip(&r.chain.hertz)
            .map(|(q, a)| q * a)
            .collect();
        Ok(observables_of_frames(
            series, beads, dt, settings, &hertz, &r.chain, &r.rest,
        ))
    }

    /// The predicted values of one recording's observations, in its rows' order: the
    /// motion sampled at the recording's frame times ([`FrameClock`]) on its clock, the
    /// beads those observations need (contact `k`: beads `k` and `k + 1`; bead `i`:
    /// itself), then [`StrikeMotion::observables`] and
    /// [`crate::forward::pick_measured`]. This is what a per-recording likelihood compares with
    /// the recording's data.
    ///
    /// # Errors
    /// [`ScalingError::Prediction`] for an observable the motion does not produce (no
    /// pulse at a contact, say); as [`StrikeMotion::observables`] otherwise.
    pub fn predict(
        &self,
        recording: &beadfit_core::dataset::RecordingObservations<'_>,
        clock: &FrameClock,
        settings: &beadfit_core::observe::ObservableSettings,
        hertz_ratio: &[f64],
    ) -> Result<Vec<f64>, ScalingError> {
        let n = self.reference.n;
        let beads = crate::forward::beads_read(
            recording.iter().map(|(_, o)| (o.kind, o.index)),
            n,
            settings.wave_speed_range(n),
        );
        let times = clock.times();
        let sim = self.observables(&beads, &times, clock.origin_s, settings, hertz_ratio)?;
        recording
            .iter()
            .map(|(_, o)| {
                crate::forward::pick_measured(&sim, o.kind, o.index, settings.displacement_scale)
                    .map_err(|e| ScalingError::Prediction(e.to_string()))
            })
            .collect()
    }

    /// The first time (s since impact) the reading of `sensor` reaches `threshold` N: the
    /// instant a threshold trigger on that reading fires (docs/model.md, "The experiment's
    /// protocol"; [`Sensor`] says what it reads). A threshold of 0 is the contact
    /// instant, `t = 0`. None if the reading never reaches it within
    /// [`StrikeMotion::duration`].
    ///
    /// Located on the reference grid, then refined by bisection on the interpolated
    /// reading to the time resolution of `f64`. By the symmetry, the trigger at speed `V`
    /// is `s^(-1/5)` times the reference's trigger at threshold `threshold s^(-6/5)`:
    /// a faster strike triggers sooner for the same threshold.
    ///
    /// # Errors
    /// [`ScalingError::Threshold`] for a negative or non-finite threshold,
    /// [`ScalingError::Index`] for a sensor bead outside the chain.
    pub fn first_reaching(
        &self,
        sensor: Sensor,
        threshold: f64,
    ) -> Result<Option<f64>, ScalingError> {
        if !(threshold.is_finite() && threshold >= 0.0) {
            return Err(ScalingError::Threshold(threshold));
        }
        let b = self.check("sensor bead", sensor.bead)?;
        if threshold == 0.0 {
            return Ok(Some(0.0));
        }
        let r = self.reference;
        let target = threshold / self.scale.force;
        let n = r.n;
        // The contacts on the bead's two sides (0-based): b - 1 toward the striker (none
        // for the striker itself), b toward the wall (contact N the wall), with the
        // weights of the force through the disc.
        let mu = sensor.disc_fraction;
        let contacts: Vec<(usize, f64)> = [(b.checked_sub(1), 1.0 - mu), (Some(b), mu)]
            .into_iter()
            .filter_map(|(k, w)| k.map(|k| (k, w)))
            .filter(|&(_, w)| w != 0.0)
            .collect();
        // Beads b - 1, b, b + 1 as far as the chain has them.
        let lo = b.saturating_sub(1);
        let hi = (b + 1).min(n - 1);
        let beads: Vec<usize> = (lo..=hi).collect();
        let (mut u, mut v) = (vec![0.0; beads.len()], vec![0.0; beads.len()]);
        let contact_force = |k: usize, uv: &dyn Fn(usize) -> (f64, f64), w: &dyn Fn() -> f64| {
            let (u0, v0) = uv(k);
            let (overlap, rate) = if k + 1 < n {
                let (u1, v1) = uv(k + 1);
                ((u0 + r.rest[k]) - (u1 + r.rest[k + 1]), v0 - v1)
            } else {
                (u0 + r.rest[k], v0)
            };
            r.force_of(k, overlap, rate, w).total
        };
        let mut reading_at = |t: f64| {
            r.beads_into(t, &beads, &mut u, &mut v);
            let uv = |i: usize| (u[i - lo], v[i - lo]);
            contacts
                .iter()
                .map(|&(k, wk)| wk * contact_force(k, &uv, &|| r.internal_at(k, t)))
                .sum::<f64>()
        };
        // The stored samples' readings (the same law, read without interpolation).
        let at_sample = |j: usize| {
            let uv = |i: usize| {
                let [ui, vi, _] = r.uva[i * r.samples + j];
                (ui, vi)
            };
            contacts
                .iter()
                .map(|&(k, wk)| wk * contact_force(k, &uv, &|| r.internal[k * r.samples + j]))
                .sum::<f64>()
        };
        let Some(j) = (0..r.samples).find(|&j| at_sample(j) >= target) else {
            return Ok(None);
        };
        if j == 0 {
            return Ok(Some(0.0));
        }
        let (mut lo_t, mut hi_t) = ((j - 1) as f64 * r.interval, j as f64 * r.interval);
        for _ in 0..200 {
            let mid = 0.5 * (lo_t + hi_t);
            if mid <= lo_t || mid >= hi_t {
                break;
            }
            if reading_at(mid) >= target {
                hi_t = mid;
            } else {
                lo_t = mid;
            }
        }
        Ok(Some(hi_t * self.scale.time))
    }
}

/// The frames of a record: exposed at `origin + k dt` (s since impact), `k =
/// 0..frames`, each for `exposure` s centred on its time ([`exposure_nodes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameGrid {
    /// The first frame's time since impact, s.
    pub origin: f64,
    /// The frame interval, s.
    pub dt: f64,
    /// The number of frames.
    pub frames: usize,
    /// Each frame's exposure, s (0: instantaneous).
    pub exposure: f64,
}

/// The instants and weights whose weighted sum is a frame's mean over an exposure of
/// `exposure` s centred on the frame's time: 3-point Gauss-Legendre on
/// `[-exposure/2, exposure/2]` (offsets `0, ±sqrt(3/5) exposure/2`, weights `4/9, 5/18,
/// 5/18`), exact for a motion polynomial of degree 5 within the exposure; the error of the
/// mean is `exposure^6 u^(6) / 2,016,000` (the Gauss-Legendre remainder, Abramowitz and
/// Stegun section 25.4, on a window of half-width `exposure/2`), below 1e-6 of the displacement for an exposure a tenth of
/// the pulse's width. With `exposure` 0: the frame's instant alone, weight 1, so that an
/// instantaneous exposure is computed exactly as before exposures existed. A frame records
/// the mean position of an edge over its exposure to first order in the motion blur
/// (docs/model.md, "What a recording is").
pub fn exposure_nodes(exposure: f64) -> Vec<(f64, f64)> {
    if exposure == 0.0 {
        return vec![(0.0, 1.0)];
    }
    let h = 0.6_f64.sqrt() * 0.5 * exposure;
    vec![(-h, 5.0 / 18.0), (0.0, 4.0 / 9.0), (h, 5.0 / 18.0)]
}

/// A recording's frame clock (docs/model.md, "The experiment's protocol"): frame `k` is
/// exposed at `origin_s + k / frame_rate_hz` after impact and recorded at time
/// `k / frame_rate_hz`. The origin is the trigger delay plus the frame phase.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameClock {
    /// Time from impact to the first frame, s.
    pub origin_s: f64,
    /// Frames per second, Hz.
    pub frame_rate_hz: f64,
    /// Number of frames.
    pub frames: usize,
}

impl FrameClock {
    /// The exposure times since impact, s.
    pub fn times(&self) -> Vec<f64> {
        (0..self.frames)
            .map(|k| self.origin_s + k as f64 / self.frame_rate_hz)
            .collect()
    }
}

/// The motions of a set of strikes of one chain: one solve rescaled to every speed
/// where the symmetry holds, else one solve per distinct speed (docs/model.md, "Scaling
/// symmetry").
#[derive(Debug, Clone)]
pub struct StrikeSet {
    solves: Vec<ReferenceMotion>,
}

impl StrikeSet {
    /// The motions of `chain` struck at each of `speeds` (m/s; the chain's own striker
    /// speed is not used), each known over at least `settings.duration` after impact,
    /// stored every `settings.output_interval` or finer.
    ///
    /// Where the symmetry holds, one solve at the fastest speed serves all: a slower
    /// strike reads the reference up to `s^(1/5) < 1` times its own time, so the span
    /// covers every strike, and the storage step in a strike's own time grows by at most
    /// `(V_max / V_min)^(1/5)`. Otherwise one solve per distinct speed.
    ///
    /// # Errors
    /// [`ScalingError::Speed`] for a speed that is not finite and > 0 (or no speeds),
    /// else the simulation's error.
    pub fn new(
        chain: &Chain,
        settings: &SimulationSettings,
        speeds: &[f64],
    ) -> Result<StrikeSet, ScalingError> {
        if let Some(&bad) = speeds.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(ScalingError::Speed(bad));
        }
        if chain.speed_dependent {
            // Its values hold at its own speed only: the strikes need their setups.
            return Err(ScalingError::NotApplicable(vec![
                ScalingObstacle::SpeedDependentProperties,
            ]));
        }
        let fastest = speeds
            .iter()
            .copied()
            .reduce(f64::max)
            .ok_or(ScalingError::Speed(f64::NAN))?;
        let at = |v: f64| {
            let mut c = chain.clone();
            c.striker_velocity = v;
            ReferenceMotion::simulate(&c, settings)
        };
        let first = at(fastest)?;
        if first.is_scalable() {
            return Ok(StrikeSet {
                solves: vec![first],
            });
        }
        let mut distinct: Vec<f64> = speeds.to_vec();
        distinct.sort_by(f64::total_cmp);
        distinct.dedup();
        let mut solves = vec![first];
        for v in distinct.into_iter().filter(|&v| v != fastest) {
            solves.push(at(v)?);
        }
        Ok(StrikeSet { solves })
    }

    /// Whether one solve serves every strike by rescaling.
    pub fn is_rescaled(&self) -> bool {
        self.solves.len() == 1 && self.solves[0].is_scalable()
    }

    /// Number of solves made.
    pub fn solves(&self) -> usize {
        self.solves.len()
    }

    /// What breaks the symmetry (empty where one solve serves all).
    pub fn obstacles(&self) -> &[ScalingObstacle] {
        self.solves[0].obstacles()
    }

    /// One sentence for outputs: how the strikes' motions were obtained.
    pub fn describe(&self) -> String {
        if self.solves[0].is_scalable() {
            format!(
                "one solve at {} m/s rescaled to every strike (striker-speed scaling symmetry)",
                self.solves[0].reference_velocity()
            )
        } else {
            format!(
                "one solve per distinct strike speed ({} solves): the striker-speed scaling does not hold ({})",
                self.solves.len(),
                list(self.obstacles())
            )
        }
    }

    /// The motion of the strike at `velocity` (m/s): rescaled, or that speed's own
    /// solve.
    ///
    /// # Errors
    /// [`ScalingError::Speed`] for a speed that is not finite and > 0;
    /// [`ScalingError::NotApplicable`] for a speed that was not in the set where the
    /// symmetry does not hold.
    pub fn motion(&self, velocity: f64) -> Result<StrikeMotion<'_>, ScalingError> {
        if self.solves[0].is_scalable() {
            return self.solves[0].at_speed(velocity);
        }
        match self
            .solves
            .iter()
            .find(|r| r.reference_velocity() == velocity)
        {
            Some(r) => r.at_speed(velocity),
            None => Err(ScalingError::NotApplicable(self.obstacles().to_vec())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`ReferenceMotion::simulate`] records straight into the store what
    /// [`ReferenceMotion::from_trajectory`] builds from the full trajectory, bit for bit,
    /// with and without precompression, for every law, and knows where each bead starts
    /// to move.
    #[test]
    fn the_direct_recording_equals_the_trajectory_s_bit_for_bit() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/setups/");
        for (file, precompression) in [
            ("ptfe_chain.toml", 0.0),
            ("steel_ptfe_impurity.toml", 0.0),
            ("ptfe_chain_kuwabara_kono.toml", 0.0),
            ("ptfe_chain_sls.toml", 0.0),
            ("ptfe_chain_sls.toml", 0.5),
            ("steel_chain.toml", 0.5),
        ] {
            let mut setup = crate::setup::Setup::from_path(format!("{root}{file}")).unwrap();
            if precompression > 0.0 {
                setup.set("chain.precompression", precompression).unwrap();
            }
            let chain = Chain::from_setup(&setup).unwrap();
            let mut settings = setup.spec().simulation;
            settings.duration *= 0.5;
            let direct = ReferenceMotion::simulate(&chain, &settings).unwrap();
            let traj = crate::simulate::simulate(&chain, &settings).unwrap();
            let via = ReferenceMotion::from_trajectory(&chain, &traj).unwrap();
            assert_eq!(direct.samples, via.samples, "{file}");
            assert_eq!(direct.rest, via.rest, "{file}");
            let same = direct
                .uva
                .iter()
                .zip(&via.uva)
                .all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits));
            assert!(same, "{file}: stores differ");
            assert_eq!(direct.internal.len(), chain.internal_dof() * direct.samples);
            let same = direct
                .internal
                .iter()
                .zip(&via.internal)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(
                same && direct.internal.len() == via.internal.len(),
                "{file}: w differs"
            );
            assert_eq!(direct.first_moving, via.first_moving, "{file}");
            // The wave reaches the far beads later; the striker moves at once.
            assert_eq!(direct.first_moving[0], 0, "{file}");
            if precompression == 0.0 {
                let last = direct.first_moving[chain.len() - 1];
                assert!(last > direct.first_moving[1], "{file}");
            }
        }
    }

    #[test]
    fn quintic_hermite_is_exact_for_quintics() {
        let p = |t: f64| {
            0.3 - 1.1 * t + 0.7 * t * t + 2.0 * t.powi(3) - 0.4 * t.powi(4) + 0.9 * t.powi(5)
        };
        let dp = |t: f64| -1.1 + 1.4 * t + 6.0 * t * t - 1.6 * t.powi(3) + 4.5 * t.powi(4);
        let ddp = |t: f64| 1.4 + 12.0 * t - 4.8 * t * t + 18.0 * t.powi(3);
        let (t0, h) = (0.4, 0.7);
        for f in [0.0, 0.13, 0.5, 0.77, 1.0] {
            let w = QuinticWeights::new(f, h);
            let args = (p(t0), dp(t0), ddp(t0), p(t0 + h), dp(t0 + h), ddp(t0 + h));
            let t = t0 + f * h;
            let val = w.value(args.0, args.1, args.2, args.3, args.4, args.5);
            let slope = w.slope(args.0, args.1, args.2, args.3, args.4, args.5);
            assert!((val - p(t)).abs() < 1e-12, "value at f = {f}");
            assert!((slope - dp(t)).abs() < 1e-11, "slope at f = {f}");
        }
    }

    #[test]
    fn exponents_compose() {
        let s = SpeedScaling::new(2.6, 1.3).unwrap();
        assert!((s.ratio - 2.0).abs() < 1e-15);
        assert!((s.length - 2f64.powf(0.8)).abs() < 1e-14);
        assert!((s.time - 2f64.powf(-0.2)).abs() < 1e-14);
        assert!((s.force - 2f64.powf(1.2)).abs() < 1e-14);
        // Velocity = length / time; force balance: length / time^2 = length^(3/2).
        assert!((s.length / s.time - s.velocity).abs() < 1e-14);
        assert!((s.length / (s.time * s.time) - s.length.powf(1.5)).abs() < 1e-13);
        assert!(SpeedScaling::new(0.0, 1.0).is_none());
        assert!(SpeedScaling::new(1.0, f64::NAN).is_none());
    }
}
