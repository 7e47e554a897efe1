//! Time integrators for mechanical systems `M u'' = F(u, u')`.
//!
//! One trait, [`Integrator`], and four methods behind it:
//! - [`rk::Dop853`]: Dormand-Prince 8(5,3) with 7th-order dense output (Hairer, Nørsett &
//!   Wanner, *Solving ODEs I*, 2nd ed., section II.10; coefficients of `dop853.f`),
//!   the default;
//! - [`rk::Dopri5`]: Dormand-Prince 5(4) with Shampine's 4th-order dense output
//!   (Dormand & Prince 1980; Hairer et al. II.5-II.6);
//! - [`verlet::VelocityVerlet`]: fixed-step velocity Verlet (Swope et al. 1982), the
//!   usual discrete-element scheme;
//! - [`rkn::Rkn4`]: fixed-step fourth-order Runge-Kutta-Nyström for `u'' = a(t, u, u')`
//!   (Abramowitz & Stegun 25.5.20), its step dividing the output interval;
//! - [`rkn43::Rkn43`]: adaptive Runge-Kutta 4(3) in Nyström form with an FSAL error
//!   estimate and quintic Hermite dense output (Hairer et al. II.1, II.4, II.6);
//! - [`rkn64::Rkn64`]: adaptive Runge-Kutta-Nyström 6(4) (Dormand & Prince 1987) of a
//!   system's momentum form, in which no force depends on a velocity (Tsuji's and
//!   Kuwabara-Kono's damping are time derivatives), with quintic Hermite dense output.
//!
//! All report the state at a uniform grid of output times (`t = j * interval`, including
//! `t = 0`) to an [`Observer`], which may stop the run early. The adaptive methods
//! integrate the dissipated energy `D(t)` as an extra state, so the energy balance
//! `K + P + D = E0` (docs/model.md) is a check of the integrator's accuracy.
//!
//! Every method is checked by the same harness against problems with known answers
//! (see the tests in this module).

pub mod rk;
pub mod rkn;
pub mod rkn43;
pub mod rkn64;
pub mod verlet;

use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;

/// A second-order mechanical system with `dof()` degrees of freedom.
pub trait MechanicalSystem {
    /// Number of degrees of freedom (beads).
    fn dof(&self) -> usize;
    /// Writes accelerations `a = M^-1 F(t, u, v)` and returns the dissipated power (W).
    /// Must not allocate: this is the hot path.
    fn accelerations(&self, t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64;
    /// The number `m` of leading degrees of freedom that must be integrated now: DOFs
    /// `m..dof()` are exactly at rest in their initial state and feel no force, so they
    /// can be skipped until the motion reaches them (the active window of a wave in a
    /// chain). Never smaller than `current`. Default: all.
    fn active_dof(&self, _u: &[f64], _v: &[f64], _current: usize) -> usize {
        self.dof()
    }
    /// Accelerations of DOFs `0..active` only, the rest being at rest (see
    /// [`MechanicalSystem::active_dof`]); returns the dissipated power. Default: all.
    fn accelerations_active(
        &self,
        t: f64,
        u: &[f64],
        v: &[f64],
        a: &mut [f64],
        _active: usize,
    ) -> f64 {
        self.accelerations(t, u, v, a)
    }
    /// Number of internal state variables `z` integrated with the motion, `z' = g(u, v,
    /// z)`: the relaxing part of each contact of a viscoelastic law
    /// ([`crate::contact::ContactLawKind::StandardLinearSolid`]). Default 0. Only the
    /// Runge-Kutta methods ([`rk`]) integrate them; the Nyström and Verlet methods refuse
    /// a system that has any.
    fn internal_dof(&self) -> usize {
        0
    }
    /// Scale of the internal variables for error control (their unit); default 1.
    fn internal_scale(&self) -> f64 {
        1.0
    }
    /// [`MechanicalSystem::accelerations_active`] with the internal state `z` and its
    /// rates `dz` (both of length [`MechanicalSystem::internal_dof`]; every `dz` is
    /// written, also for contacts outside the active window). Default (no internal
    /// state): the accelerations alone.
    // The arguments are the slices of the first-order state and its rates, as in
    // `accelerations_active`; a struct for them would only rename them.
    #[allow(clippy::too_many_arguments)]
    fn accelerations_internal(
        &self,
        t: f64,
        u: &[f64],
        v: &[f64],
        _z: &[f64],
        a: &mut [f64],
        _dz: &mut [f64],
        active: usize,
    ) -> f64 {
        self.accelerations_active(t, u, v, a, active)
    }
    /// Whether the system has a **momentum form** ([`rkn64`]): every velocity-dependent
    /// force is the time derivative of a function of the displacements,
    /// `F^d(u, u') = d/dt G(u)`, so that `u'' = f(u) + d/dt H(u)` with `f = M^-1 F^el`
    /// and `H = M^-1 G`. Default false.
    fn has_momentum_form(&self) -> bool {
        false
    }
    /// The momentum form's elastic accelerations `f(u)` and shift `H(u)` of DOFs
    /// `0..active` ([`MechanicalSystem::has_momentum_form`]). Must not allocate. Default
    /// (no velocity-dependent force): `H = 0` and `f` the accelerations at rest.
    fn momentum_parts(&self, u: &[f64], f: &mut [f64], shift: &mut [f64], active: usize) {
        shift[..active].fill(0.0);
        self.accelerations_active(0.0, u, shift, f, active);
        shift[..active].fill(0.0);
    }
    /// The velocity-dependent accelerations `d/dt H(u) = M^-1 F^d(u, v)` of DOFs
    /// `0..active` at velocities `v`, into `d`; returns the dissipated power. Must not
    /// allocate. Default: none (zero).
    fn damping_accelerations(&self, _u: &[f64], _v: &[f64], d: &mut [f64], active: usize) -> f64 {
        d[..active].fill(0.0);
        0.0
    }
    /// The largest Tsuji damping parameter alpha of the contacts (docs/model.md, "Contact
    /// law"), where the system has a momentum form under Tsuji's law; `None` otherwise
    /// (another law, a clipped one, or no contacts). The `auto` integrator's criterion
    /// ([`crate::simulate::resolve_integrator`]). Default `None`.
    fn tsuji_alpha_max(&self) -> Option<f64> {
        None
    }
    /// Characteristic scales for error control.
    fn scales(&self) -> Scales;
    /// Mechanical energy `K + P` of a state (J).
    fn energy(&self, u: &[f64], v: &[f64]) -> f64;
    /// Work done on the system by external forces since `u0` (J); zero by default.
    fn external_work(&self, _u: &[f64], _u0: &[f64]) -> f64 {
        0.0
    }
}

/// Characteristic scales of a problem: absolute tolerances are relative to these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scales {
    /// Length (m): for a chain, the striker's impact overlap.
    pub length: f64,
    /// Velocity (m/s): for a chain, the striker speed.
    pub velocity: f64,
    /// Energy (J): for a chain, the initial energy.
    pub energy: f64,
    /// Time (s): `length / velocity`.
    pub time: f64,
}

/// Counters of one integration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct IntegratorStats {
    /// Accepted steps.
    pub steps: u64,
    /// Rejected steps (adaptive methods only).
    pub rejected_steps: u64,
    /// Right-hand-side (force) evaluations.
    pub rhs_evaluations: u64,
    /// Output samples delivered.
    pub samples: u64,
    /// Whether the observer stopped the run before `t_end`.
    pub stopped_early: bool,
}

/// A numerical failure of an integration (an outcome the caller may treat as a rejected
/// parameter point, not a programming error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntegrateError {
    /// The step size fell below the smallest allowed at time `time`.
    #[error("step size {step:e} s fell below the minimum at t = {time:e} s")]
    StepSizeTooSmall {
        /// Time of failure, s.
        time: f64,
        /// Step size, s.
        step: f64,
    },
    /// The state became NaN or infinite at time `time`.
    #[error("the state became non-finite at t = {time:e} s")]
    NonFinite {
        /// Time of failure, s.
        time: f64,
    },
    /// More steps than allowed were needed.
    #[error("more than {max_steps} steps needed (reached t = {time:e} s)")]
    TooManySteps {
        /// The limit.
        max_steps: u64,
        /// Time reached, s.
        time: f64,
    },
    /// Bad arguments (non-positive interval or end time, mismatched lengths).
    #[error("invalid integration request: {0}")]
    InvalidRequest(String),
}

/// Receives the state at each output time.
pub trait Observer {
    /// Called with time, displacements, velocities and the dissipated energy so far.
    /// Return `ControlFlow::Break(())` to stop the integration.
    fn sample(&mut self, t: f64, u: &[f64], v: &[f64], dissipated: f64) -> ControlFlow<()>;
    /// Whether the observer reads the dissipated energy. An integrator that computes it
    /// apart from the motion (`rkn64`, by Simpson's rule on the dissipated power, one
    /// more damping evaluation per step) may skip it for an observer that does not, and
    /// then passes NaN. Default true.
    fn needs_dissipation(&self) -> bool {
        true
    }
    /// Whether the observer reads the velocities. The dense outputs of the adaptive
    /// methods (DOP853, Dopri5, RKN 6(4), the Hermite interpolant) then compute the
    /// displacements only, and pass NaN velocities at the samples between steps. Default
    /// true.
    fn needs_velocities(&self) -> bool {
        true
    }
    /// [`Observer::sample`] with the integrator's active window: DOFs `active..` are
    /// exactly at rest in their initial state (see [`MechanicalSystem::active_dof`]), so
    /// an observer may skip them. Default: ignores `active`.
    fn sample_active(
        &mut self,
        t: f64,
        u: &[f64],
        v: &[f64],
        dissipated: f64,
        _active: usize,
    ) -> ControlFlow<()> {
        self.sample(t, u, v, dissipated)
    }
    /// [`Observer::sample_active`] with the internal state `z`
    /// ([`MechanicalSystem::internal_dof`]), for an observer that needs it (one that
    /// computes a viscoelastic law's contact forces). The Runge-Kutta methods call this;
    /// default: [`Observer::sample_active`], ignoring `z`.
    fn sample_internal(
        &mut self,
        t: f64,
        u: &[f64],
        v: &[f64],
        _z: &[f64],
        dissipated: f64,
        active: usize,
    ) -> ControlFlow<()> {
        self.sample_active(t, u, v, dissipated, active)
    }
}

impl<F: FnMut(f64, &[f64], &[f64], f64) -> ControlFlow<()>> Observer for F {
    fn sample(&mut self, t: f64, u: &[f64], v: &[f64], dissipated: f64) -> ControlFlow<()> {
        self(t, u, v, dissipated)
    }
}

/// What to integrate: initial state, end time and output interval.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// Initial displacements.
    pub u0: &'a [f64],
    /// Initial velocities.
    pub v0: &'a [f64],
    /// Initial internal state ([`MechanicalSystem::internal_dof`]); empty: all zero
    /// (a viscoelastic contact at rest, fully relaxed).
    pub z0: &'a [f64],
    /// End time, s (> 0).
    pub t_end: f64,
    /// Output interval, s (> 0).
    pub interval: f64,
}

impl Problem<'_> {
    /// Number of output samples (`t = 0, interval, ..., <= t_end`).
    pub fn n_samples(&self) -> usize {
        (self.t_end / self.interval * (1.0 + 1e-12)).floor() as usize + 1
    }

    /// The j-th output time.
    #[inline]
    pub fn sample_time(&self, j: usize) -> f64 {
        j as f64 * self.interval
    }

    /// Refuses a system with internal state: for the methods that integrate only
    /// `u'' = a(t, u, u')` (Nyström, Verlet), named `method`.
    fn refuse_internal<S: MechanicalSystem>(sys: &S, method: &str) -> Result<(), IntegrateError> {
        if sys.internal_dof() > 0 {
            return Err(IntegrateError::InvalidRequest(format!(
                "{method} integrates u'' = a(u, u') only; a contact law with internal state \
                 (standard_linear_solid) needs dop853 or dopri5"
            )));
        }
        Ok(())
    }

    fn check(&self, dof: usize) -> Result<(), IntegrateError> {
        if !(self.t_end.is_finite() && self.t_end > 0.0) {
            return Err(IntegrateError::InvalidRequest(format!(
                "end time {} must be > 0",
                self.t_end
            )));
        }
        if !(self.interval.is_finite() && self.interval > 0.0) {
            return Err(IntegrateError::InvalidRequest(format!(
                "output interval {} must be > 0",
                self.interval
            )));
        }
        if self.u0.len() != dof || self.v0.len() != dof {
            return Err(IntegrateError::InvalidRequest(format!(
                "state lengths {} and {} do not match {dof} degrees of freedom",
                self.u0.len(),
                self.v0.len()
            )));
        }
        Ok(())
    }
}

/// A time integrator for a [`MechanicalSystem`].
pub trait Integrator {
    /// Short name for reports.
    fn name(&self) -> &'static str;
    /// Integrates `problem`, reporting every output sample to `observer`.
    fn integrate<S: MechanicalSystem, O: Observer>(
        &self,
        system: &S,
        problem: &Problem,
        observer: &mut O,
    ) -> Result<IntegratorStats, IntegrateError>;
}

/// Which integrator to use, with its settings (part of `[simulation]` in a setup file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntegratorKind {
    /// Dormand-Prince 8(5,3), adaptive (default).
    #[default]
    Dop853,
    /// Dormand-Prince 5(4), adaptive.
    Dopri5,
    /// Velocity Verlet, fixed step.
    Verlet,
    /// Fourth-order Runge-Kutta-Nyström, fixed step dividing the output interval.
    Rkn4,
    /// Runge-Kutta 4(3) in Nyström form, adaptive, Hermite dense output.
    Rkn43,
    /// Runge-Kutta-Nyström 6(4) of the momentum form, adaptive, with its own dense
    /// output (Tsuji's and Kuwabara-Kono's laws, unclipped).
    Rkn64,
    /// The forward model's default: `rkn64` where the chain's damping is light enough for
    /// its accuracy, `dop853` otherwise (the rule: [`crate::simulate::resolve_integrator`]).
    Auto,
}

impl IntegratorKind {
    /// The name used in setup files.
    pub fn name(self) -> &'static str {
        match self {
            IntegratorKind::Dop853 => "dop853",
            IntegratorKind::Dopri5 => "dopri5",
            IntegratorKind::Verlet => "verlet",
            IntegratorKind::Rkn4 => "rkn4",
            IntegratorKind::Rkn43 => "rkn43",
            IntegratorKind::Rkn64 => "rkn64",
            IntegratorKind::Auto => "auto",
        }
    }
}

#[cfg(test)]
pub(crate) mod harness {
    //! Reference problems with analytic solutions and one harness for every integrator.
    use super::*;

    /// A damped linear oscillator `m x'' = -k x - c x'` (c may be 0), x(0) = 0, v(0) = v0.
    pub struct Oscillator {
        pub k: f64,
        pub c: f64,
        pub m: f64,
        pub v0: f64,
    }

    impl Oscillator {
        /// Exact displacement and velocity at time t (underdamped).
        pub fn exact(&self, t: f64) -> (f64, f64) {
            let w0 = (self.k / self.m).sqrt();
            let z = self.c / (2.0 * (self.k * self.m).sqrt());
            let wd = w0 * (1.0 - z * z).sqrt();
            let e = (-z * w0 * t).exp();
            let x = self.v0 / wd * e * (wd * t).sin();
            let v = self.v0 * e * ((wd * t).cos() - z * w0 / wd * (wd * t).sin());
            (x, v)
        }
    }

    impl MechanicalSystem for Oscillator {
        fn dof(&self) -> usize {
            1
        }
        fn accelerations(&self, _t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64 {
            a[0] = (-self.k * u[0] - self.c * v[0]) / self.m;
            self.c * v[0] * v[0]
        }
        fn has_momentum_form(&self) -> bool {
            true
        }
        fn momentum_parts(&self, u: &[f64], f: &mut [f64], shift: &mut [f64], _active: usize) {
            f[0] = -self.k * u[0] / self.m;
            shift[0] = -self.c * u[0] / self.m;
        }
        fn damping_accelerations(&self, _u: &[f64], v: &[f64], d: &mut [f64], _a: usize) -> f64 {
            d[0] = -self.c * v[0] / self.m;
            self.c * v[0] * v[0]
        }
        fn scales(&self) -> Scales {
            let w0 = (self.k / self.m).sqrt();
            Scales {
                length: self.v0 / w0,
                velocity: self.v0,
                energy: 0.5 * self.m * self.v0 * self.v0,
                time: 1.0 / w0,
            }
        }
        fn energy(&self, u: &[f64], v: &[f64]) -> f64 {
            0.5 * self.m * v[0] * v[0] + 0.5 * self.k * u[0] * u[0]
        }
    }

    /// Max error of displacement (relative to the amplitude scale) and of the energy
    /// balance over the output grid.
    pub fn oscillator_errors<I: Integrator>(
        integ: &I,
        osc: &Oscillator,
        t_end: f64,
    ) -> (f64, f64, IntegratorStats) {
        let u0 = [0.0];
        let v0 = [osc.v0];
        let p = Problem {
            u0: &u0,
            v0: &v0,
            z0: &[],
            t_end,
            interval: t_end / 97.0,
        };
        let sc = osc.scales();
        let e0 = osc.energy(&u0, &v0);
        let (mut ex, mut ee) = (0.0f64, 0.0f64);
        let stats = integ
            .integrate(osc, &p, &mut |t: f64, u: &[f64], v: &[f64], d: f64| {
                let (x, _) = osc.exact(t);
                ex = ex.max((u[0] - x).abs() / sc.length);
                ee = ee.max((osc.energy(u, v) + d - e0).abs() / e0);
                ControlFlow::Continue(())
            })
            .expect("integration succeeds");
        (ex, ee, stats)
    }
}

#[cfg(test)]
mod tests {
    use super::harness::*;
    use super::rk::{Dop853, Dopri5, RkSettings};
    use super::rkn::Rkn4;
    use super::rkn43::Rkn43;
    use super::rkn64::Rkn64;
    use super::verlet::VelocityVerlet;
    use super::*;

    fn osc(c: f64) -> Oscillator {
        Oscillator {
            k: 4.0e6,
            c,
            m: 0.028,
            v0: 1.5,
        }
    }

    #[test]
    fn every_integrator_tracks_the_undamped_oscillator() {
        let o = osc(0.0);
        let t_end = 20.0 * o.scales().time;
        let tight = RkSettings {
            rtol: 1e-11,
            atol: 1e-11,
            ..RkSettings::default()
        };
        let (e1, en1, _) = oscillator_errors(&Dop853::new(tight), &o, t_end);
        let (e2, en2, _) = oscillator_errors(&Dopri5::new(tight), &o, t_end);
        let (e3, en3, _) =
            oscillator_errors(&VelocityVerlet::new(o.scales().time * 1e-3), &o, t_end);
        let (e4, en4, _) = oscillator_errors(&Rkn4::new(o.scales().time * 1e-2), &o, t_end);
        assert!(e1 < 1e-9 && en1 < 1e-9, "dop853 {e1} {en1}");
        assert!(e2 < 1e-8 && en2 < 1e-8, "dopri5 {e2} {en2}");
        assert!(e3 < 1e-4 && en3 < 1e-6, "verlet {e3} {en3}");
        assert!(e4 < 1e-8 && en4 < 1e-8, "rkn4 {e4} {en4}");
    }

    #[test]
    fn every_integrator_tracks_the_damped_oscillator_and_its_dissipation() {
        let o = osc(2.0 * 0.05 * (4.0e6f64 * 0.028).sqrt()); // 5 % of critical damping
        let t_end = 10.0 * o.scales().time;
        let s = RkSettings {
            rtol: 1e-10,
            atol: 1e-10,
            ..RkSettings::default()
        };
        let (e1, en1, _) = oscillator_errors(&Dop853::new(s), &o, t_end);
        let (e2, en2, _) = oscillator_errors(&Dopri5::new(s), &o, t_end);
        let (e3, en3, _) =
            oscillator_errors(&VelocityVerlet::new(o.scales().time * 1e-3), &o, t_end);
        let (e4, en4, _) = oscillator_errors(&Rkn4::new(o.scales().time * 1e-2), &o, t_end);
        assert!(e1 < 1e-8 && en1 < 1e-8, "dop853 {e1} {en1}");
        assert!(e2 < 1e-7 && en2 < 1e-7, "dopri5 {e2} {en2}");
        assert!(e3 < 1e-4 && en3 < 1e-5, "verlet {e3} {en3}");
        assert!(e4 < 1e-8 && en4 < 1e-8, "rkn4 {e4} {en4}");
    }

    #[test]
    fn hermite_dense_output_tracks_the_oscillator_without_extra_evaluations() {
        let o = osc(0.0);
        let t_end = 20.0 * o.scales().time;
        let method = RkSettings {
            rtol: 1e-11,
            atol: 1e-11,
            ..RkSettings::default()
        };
        let hermite = RkSettings {
            dense_output: super::rk::DenseOutput::Hermite,
            ..method
        };
        let (em, _, sm) = oscillator_errors(&Dop853::new(method), &o, t_end);
        let (eh, enh, sh) = oscillator_errors(&Dop853::new(hermite), &o, t_end);
        // Quintic in u (measured 7e-9 of the amplitude with DOP853's long steps here),
        // only cubic in v, so the sampled energy is the coarser (measured 2.5e-5).
        assert!(eh < 2e-8 && enh < 1e-4, "hermite {eh} {enh} (method {em})");
        // Same steps; no extra stages for the output.
        assert_eq!(sh.steps, sm.steps);
        assert!(sh.rhs_evaluations < sm.rhs_evaluations);
        let (e5, en5, _) = oscillator_errors(&Dopri5::new(hermite), &o, t_end);
        assert!(e5 < 2e-8 && en5 < 1e-4, "dopri5 hermite {e5} {en5}");
    }

    #[test]
    fn verlet_is_second_order() {
        let o = osc(0.0);
        let t_end = 5.0 * o.scales().time;
        let h = o.scales().time * 1e-2;
        let (e1, _, _) = oscillator_errors(&VelocityVerlet::new(h), &o, t_end);
        let (e2, _, _) = oscillator_errors(&VelocityVerlet::new(h / 2.0), &o, t_end);
        let order = (e1 / e2).log2();
        assert!((order - 2.0).abs() < 0.15, "observed order {order}");
    }

    #[test]
    fn rkn4_is_fourth_order_in_the_motion_and_the_dissipation() {
        // Damped (5 % of critical), so the velocity-dependent force is exercised. The
        // harness samples every t_end / 97; steps of 1/8 and 1/16 of that halve exactly.
        let o = osc(2.0 * 0.05 * (4.0e6f64 * 0.028).sqrt());
        let t_end = 10.0 * o.scales().time;
        let interval = t_end / 97.0;
        let (e1, en1, s1) = oscillator_errors(&Rkn4::new(interval / 8.0), &o, t_end);
        let (e2, en2, s2) = oscillator_errors(&Rkn4::new(interval / 16.0), &o, t_end);
        assert_eq!(s2.steps, 2 * s1.steps);
        assert_eq!(s1.rhs_evaluations, 4 * s1.steps);
        let order = (e1 / e2).log2();
        assert!(
            (order - 4.0).abs() < 0.2,
            "observed order {order} ({e1} -> {e2})"
        );
        let order_d = (en1 / en2).log2();
        assert!(
            order_d > 3.8,
            "observed order of the energy balance {order_d}"
        );
    }

    #[test]
    fn rkn4_steps_divide_the_output_interval() {
        let r = Rkn4::new(1.5e-6);
        let (k, h) = r.steps_per_interval(9.0e-6);
        assert_eq!(k, 6);
        assert!((h - 1.5e-6).abs() < 1e-18);
        let (k, h) = r.steps_per_interval(1.0e-6);
        assert_eq!(k, 1);
        assert!((h - 1.0e-6).abs() < 1e-18);
        let (k, _) = r.steps_per_interval(1.0 / 111_111.0);
        assert_eq!(k, 7);
    }

    #[test]
    fn adaptive_error_falls_with_tolerance_at_the_methods_order() {
        // Fixed tolerance ratio of 1e3: the global error should follow (roughly) the
        // tolerance. A wrong coefficient would stall the error at a low order.
        let o = osc(0.0);
        let t_end = 20.0 * o.scales().time;
        let mk = |tol: f64| RkSettings {
            rtol: tol,
            atol: tol,
            ..RkSettings::default()
        };
        let (el, _, sl) = oscillator_errors(&Dop853::new(mk(1e-6)), &o, t_end);
        let (et, _, st) = oscillator_errors(&Dop853::new(mk(1e-9)), &o, t_end);
        assert!(et < el / 100.0, "dop853: {el} -> {et}");
        // 8th order: 1000x tighter tolerance costs about 1000^(1/8) = 2.4x steps.
        let ratio = st.steps as f64 / sl.steps as f64;
        assert!(ratio < 3.5, "dop853: step ratio {ratio}");
        let (el, _, sl) = oscillator_errors(&Dopri5::new(mk(1e-6)), &o, t_end);
        let (et, _, st) = oscillator_errors(&Dopri5::new(mk(1e-9)), &o, t_end);
        assert!(et < el / 100.0, "dopri5: {el} -> {et}");
        // 5th order: about 1000^(1/5) = 4x steps.
        let ratio = st.steps as f64 / sl.steps as f64;
        assert!(ratio > 2.5 && ratio < 6.0, "dopri5 step ratio {ratio}");
    }

    #[test]
    fn rkn43_tracks_the_oscillators_and_the_dissipation() {
        let tol = |t: f64| RkSettings {
            rtol: t,
            atol: t,
            ..RkSettings::default()
        };
        let o = osc(0.0);
        let (e, en, _) = oscillator_errors(&Rkn43::new(tol(1e-10)), &o, 20.0 * o.scales().time);
        assert!(e < 1e-8 && en < 1e-8, "undamped {e} {en}");
        let o = osc(2.0 * 0.05 * (4.0e6f64 * 0.028).sqrt()); // 5 % of critical damping
        let (e, en, _) = oscillator_errors(&Rkn43::new(tol(1e-10)), &o, 10.0 * o.scales().time);
        assert!(e < 1e-8 && en < 1e-8, "damped {e} {en}");
    }

    #[test]
    fn rkn43_error_and_cost_follow_its_order() {
        // The global error follows the tolerance; a step-size law of a 4(3) pair,
        // h ~ tol^(1/4), costs about 1000^(1/4) = 5.6x the steps for 1000x tighter
        // tolerance. A wrong stage coefficient would stall the error at a lower order,
        // a wrong error estimate would give another step ratio.
        let o = osc(2.0 * 0.05 * (4.0e6f64 * 0.028).sqrt());
        let t_end = 10.0 * o.scales().time;
        let mk = |t: f64| {
            Rkn43::new(RkSettings {
                rtol: t,
                atol: t,
                ..RkSettings::default()
            })
        };
        let (el, enl, sl) = oscillator_errors(&mk(1e-6), &o, t_end);
        let (et, ent, st) = oscillator_errors(&mk(1e-9), &o, t_end);
        assert!(et < el / 100.0, "error {el} -> {et}");
        assert!(ent < enl / 100.0, "energy balance {enl} -> {ent}");
        let ratio = st.steps as f64 / sl.steps as f64;
        assert!(ratio > 4.0 && ratio < 7.5, "step ratio {ratio}");
        // Four evaluations per attempted step plus the first one (FSAL).
        assert_eq!(sl.rhs_evaluations, 4 * (sl.steps + sl.rejected_steps) + 1);
    }

    #[test]
    fn rkn64_is_of_sixth_order_undamped_and_third_in_the_damping() {
        // Undamped, the method is Dormand & Prince's 6(4) pair: from rtol = atol = 1e-6 to
        // 1e-9 the steps grow about 1000^(1/5) = 4x (measured 3.7x) and the error falls
        // by about 4^6 (measured 750x). Linear damping c x' = d/dt (c x) is a momentum
        // form with H = -c x / m; the H integrals are weighted by h where the Nyström
        // part has h^2, so the stages' errors enter one order lower: measured 67x for
        // the same steps, an order of about 3 (module docs).
        let mk = |t: f64| {
            Rkn64::new(RkSettings {
                rtol: t,
                atol: t,
                ..RkSettings::default()
            })
        };
        let undamped = osc(0.0);
        let t_end = 10.0 * undamped.scales().time;
        let (el, enl, sl) = oscillator_errors(&mk(1e-6), &undamped, t_end);
        let (et, ent, st) = oscillator_errors(&mk(1e-9), &undamped, t_end);
        let ratio = st.steps as f64 / sl.steps as f64;
        assert!(ratio > 2.5 && ratio < 6.0, "undamped step ratio {ratio}");
        assert!(el / et > 300.0, "undamped error {el} -> {et}");
        assert!(ent < enl / 100.0 && ent < 1e-8, "energy {enl} -> {ent}");
        let damped = osc(2.0 * 0.05 * (4.0e6f64 * 0.028).sqrt());
        let (el, enl, sl) = oscillator_errors(&mk(1e-6), &damped, t_end);
        let (et, ent, st) = oscillator_errors(&mk(1e-9), &damped, t_end);
        let ratio = st.steps as f64 / sl.steps as f64;
        assert!(ratio > 2.5 && ratio < 6.0, "damped step ratio {ratio}");
        let order = (el / et).ln() / ratio.ln();
        assert!(
            order > 2.5 && et < 1e-7,
            "damped: error {el} -> {et}, order {order}"
        );
        assert!(
            ent < enl / 30.0 && ent < 1e-7,
            "energy balance {enl} -> {ent}"
        );
        // Five evaluations per attempted step, one more (the damping at the end and at
        // the middle) per accepted step, one at the start.
        assert_eq!(
            sl.rhs_evaluations,
            5 * (sl.steps + sl.rejected_steps) + sl.steps + 1
        );
    }

    #[test]
    fn rkn64_refuses_a_system_without_a_momentum_form() {
        /// The damped oscillator without its momentum form.
        struct Plain(Oscillator);
        impl MechanicalSystem for Plain {
            fn dof(&self) -> usize {
                1
            }
            fn accelerations(&self, t: f64, u: &[f64], v: &[f64], a: &mut [f64]) -> f64 {
                self.0.accelerations(t, u, v, a)
            }
            fn scales(&self) -> Scales {
                self.0.scales()
            }
            fn energy(&self, u: &[f64], v: &[f64]) -> f64 {
                self.0.energy(u, v)
            }
        }
        let (u0, v0) = ([0.0], [1.5]);
        let p = Problem {
            u0: &u0,
            v0: &v0,
            z0: &[],
            t_end: 1e-2,
            interval: 1e-4,
        };
        let never = &mut |_: f64, _: &[f64], _: &[f64], _: f64| ControlFlow::Continue(());
        let r = Rkn64::default().integrate(&Plain(osc(1.0)), &p, never);
        assert!(
            matches!(&r, Err(IntegrateError::InvalidRequest(m)) if m.contains("momentum form")),
            "{r:?}"
        );
    }

    #[test]
    fn rkn43_refuses_invalid_requests_and_stops_on_request() {
        let o = osc(0.0);
        let (u0, v0) = ([0.0], [1.5]);
        let bad = Problem {
            u0: &u0,
            v0: &v0,
            z0: &[],
            t_end: f64::NAN,
            interval: 1e-4,
        };
        let never = &mut |_: f64, _: &[f64], _: &[f64], _: f64| ControlFlow::Continue(());
        let r = Rkn43::default().integrate(&o, &bad, never);
        assert!(matches!(r, Err(IntegrateError::InvalidRequest(_))));
        let bad_tol = Rkn43::new(RkSettings {
            rtol: -1.0,
            ..RkSettings::default()
        });
        let ok = Problem { t_end: 1e-2, ..bad };
        let r = bad_tol.integrate(&o, &ok, never);
        assert!(matches!(r, Err(IntegrateError::InvalidRequest(_))));
        let mut n = 0;
        let stats = Rkn43::default()
            .integrate(&o, &ok, &mut |_: f64, _: &[f64], _: &[f64], _: f64| {
                n += 1;
                if n == 7 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .unwrap();
        assert!(stats.stopped_early);
        assert_eq!(stats.samples, 7);
    }

    #[test]
    fn observer_can_stop_the_run() {
        let o = osc(0.0);
        let u0 = [0.0];
        let v0 = [1.5];
        let p = Problem {
            u0: &u0,
            v0: &v0,
            z0: &[],
            t_end: 1.0,
            interval: 1e-4,
        };
        let mut n = 0;
        let stats = Dop853::new(RkSettings::default())
            .integrate(&o, &p, &mut |_t: f64, _u: &[f64], _v: &[f64], _d: f64| {
                n += 1;
                if n == 10 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .unwrap();
        assert!(stats.stopped_early);
        assert_eq!(n, 10);
        assert_eq!(stats.samples, 10);
    }

    /// Records `(t, u, v)`; reads velocities and dissipation only when `full`.
    struct Tracer {
        full: bool,
        rows: Vec<(f64, f64, f64)>,
    }

    impl Observer for Tracer {
        fn sample(&mut self, t: f64, u: &[f64], v: &[f64], _d: f64) -> ControlFlow<()> {
            self.rows.push((t, u[0], v[0]));
            ControlFlow::Continue(())
        }
        fn needs_dissipation(&self) -> bool {
            self.full
        }
        fn needs_velocities(&self) -> bool {
            self.full
        }
    }

    #[test]
    fn an_observer_without_velocities_gets_the_same_displacements_and_nan_velocities() {
        let o = osc(0.3);
        let (u0, v0) = ([0.0], [1.5]);
        let p = Problem {
            u0: &u0,
            v0: &v0,
            z0: &[],
            t_end: 20.0,
            interval: 0.07,
        };
        let s = RkSettings {
            rtol: 1e-8,
            atol: 1e-8,
            ..RkSettings::default()
        };
        let hermite = RkSettings {
            dense_output: rk::DenseOutput::Hermite,
            ..s
        };
        let run = |full: bool, which: usize| {
            let mut obs = Tracer {
                full,
                rows: Vec::new(),
            };
            match which {
                0 => Dop853::new(s).integrate(&o, &p, &mut obs),
                1 => Dop853::new(hermite).integrate(&o, &p, &mut obs),
                2 => Dopri5::new(s).integrate(&o, &p, &mut obs),
                _ => Rkn64::new(s).integrate(&o, &p, &mut obs),
            }
            .unwrap();
            obs.rows
        };
        for which in 0..4 {
            let (full, lean) = (run(true, which), run(false, which));
            assert_eq!(full.len(), lean.len());
            assert!(full.len() > 200);
            for (j, (a, b)) in full.iter().zip(&lean).enumerate() {
                assert_eq!(
                    (a.0, a.1.to_bits()),
                    (b.0, b.1.to_bits()),
                    "method {which}, sample {j}"
                );
                assert!(a.2.is_finite(), "method {which}, sample {j}");
                // Sample 0 is the initial state, given; the others are interpolated.
                assert!(
                    j == 0 || b.2.is_nan(),
                    "method {which}, sample {j}: {}",
                    b.2
                );
            }
        }
    }

    #[test]
    fn invalid_requests_are_errors_not_panics() {
        let o = osc(0.0);
        let u0 = [0.0];
        let v0 = [1.5];
        let bad = Problem {
            u0: &u0,
            v0: &v0,
            z0: &[],
            t_end: -1.0,
            interval: 1e-4,
        };
        let r = Dop853::new(RkSettings::default()).integrate(
            &o,
            &bad,
            &mut |_: f64, _: &[f64], _: &[f64], _: f64| ControlFlow::Continue(()),
        );
        assert!(matches!(r, Err(IntegrateError::InvalidRequest(_))));
    }
}
