//! The `[simulation]` table of a setup file: how long to integrate, how finely to sample,
//! with which integrator and tolerances. The settings live here, below the setup that reads
//! them and the simulation that follows them, so that neither imports the other.

use serde::{Deserialize, Serialize};

use crate::integrate::rk::{DenseOutput, RkSettings};
use crate::integrate::IntegratorKind;

/// Largest Tsuji alpha at which `auto` chooses the RKN 6(4) pair ([`crate::simulate::resolve_integrator`]).
///
/// The pair integrates the damping's share to low order (crate::integrate::rkn64,
/// studies/integrator/README.md), so its error grows with the damping: on the steel
/// reference chain at tolerance 5e-5 arrivals are within 0.29 ns (alpha = 0.01), 1.1 ns
/// (0.02), 1.8 ns (0.04) and 6.7 ns with peak forces 1.5e-4 off (0.1) of the converged
/// solution. By the chain's scaling symmetry (docs/model.md) a uniform chain's error in units
/// of its own time and force scales depends on alpha alone, not on the material or the
/// striker's speed; 0.02 leaves a factor of about 9 on the required 10 ns at steel's
/// scales, room for a chain five times slower.
pub const AUTO_RKN64_MAX_ALPHA: f64 = 0.02;

/// `auto`'s RKN 6(4) runs at this multiple of the setting's `rtol` and `atol` (the forward
/// model's `forward_tolerance`, 1e-6 by default, gives 5e-5): its error estimate is of
/// fourth order where DOP853's is of seventh, and at 50x the tolerance it reaches
/// DOP853's accuracy at 1e-6 on the steel chain (0.29 ns and 8.9e-6 against 0.57 ns and
/// 1.3e-5, `beadfit bench`).
pub const AUTO_RKN64_TOLERANCE_FACTOR: f64 = 50.0;

/// Largest number of stored values (samples x beads) a simulation may produce.
pub const MAX_STORED_VALUES: usize = 200_000_000;

/// Largest chain a setup may ask for: 1,000,000 beads, about 0.5 GB of per-bead arrays
/// ([`BYTES_PER_BEAD`]).
pub const MAX_BEADS: usize = 1_000_000;

/// Memory per bead of a run, bytes, an upper bound over the integrators: the chain's 12
/// per-bead arrays and the resolved bead list (13 values), DOP853's 16 stage slots, state,
/// trial state, output and error buffers over `[u, v, D]` (21 x 2 values), 8 bytes each.
pub const BYTES_PER_BEAD: usize = 8 * (13 + 2 * 21);

/// Bytes `beadfit simulate` stores per bead and sample (displacement, velocity, total and
/// elastic force) and per sample (time and the four energies).
pub const BYTES_PER_VALUE: usize = 4 * 8;
/// See [`BYTES_PER_VALUE`].
pub const BYTES_PER_SAMPLE: usize = 5 * 8;

/// Estimated memory of a run of `beads` beads with `samples` output samples, bytes: the
/// per-bead arrays plus the stored trajectory of `beadfit simulate` (the forward model
/// stores less). A float, so that no product overflows.
pub fn estimated_bytes(beads: usize, samples: usize) -> f64 {
    let (n, j) = (beads as f64, samples as f64);
    n * BYTES_PER_BEAD as f64 + j * (n * BYTES_PER_VALUE as f64 + BYTES_PER_SAMPLE as f64)
}

/// `[simulation]` settings of a setup file. Every field has a default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulationSettings {
    /// Simulated time, s. Default 2.0e-3.
    pub duration: f64,
    /// Output sampling interval, s. Default 1.0e-6.
    pub output_interval: f64,
    /// Integrator: `"dop853"` (default), `"dopri5"`, `"verlet"`, `"rkn4"`, `"rkn43"`
    /// (adaptive Runge-Kutta 4(3) in Nyström form, [`crate::integrate::rkn43::Rkn43`]) or
    /// `"rkn64"` (adaptive Runge-Kutta-Nyström 6(4) of the momentum form,
    /// [`crate::integrate::rkn64::Rkn64`]; unclipped Tsuji and Kuwabara-Kono laws);
    /// `rtol`, `atol` and `forward_tolerance` apply to the adaptive methods.
    pub integrator: IntegratorKind,
    /// Relative tolerance of the adaptive integrators. Default 1e-10.
    pub rtol: f64,
    /// Absolute tolerance of the adaptive integrators, relative to the chain's scales
    /// (impact overlap, striker speed, initial energy). Default 1e-10.
    pub atol: f64,
    /// Largest adaptive step, s; default unlimited.
    pub max_step: Option<f64>,
    /// Maximum number of integrator steps. Default 10,000,000.
    pub max_steps: u64,
    /// Velocity-Verlet step, s. Default 1.0e-8 (arrival times within 10 ns and peak forces
    /// within 1e-4 of the adaptive solution on the steel reference chain).
    pub verlet_step: f64,
    /// Largest step of the fixed-step Runge-Kutta-Nyström integrator (`"rkn4"`), s; the
    /// step used is the largest that divides the output interval. Default 3.1e-6: 3 steps
    /// per frame at the camera's 111,111 frames/s (the forward model), one step per
    /// output at the default 1 us output interval. On the steel reference chain it keeps
    /// arrival times within 10 ns and peak forces within 1e-4 of the converged solution
    /// at 2.5x less CPU time than DOP853; on the PTFE and impurity reference setups it
    /// does not (the Tsuji force `~ delta^(1/4) d(delta)/dt` is singular where a contact
    /// closes or opens, which a fixed step does not resolve: `beadfit bench`).
    pub rkn_step: f64,
    /// Clip the total contact force at zero (no tension). Default false (docs/model.md).
    pub clip_tensile: bool,
    /// Tolerance (used as both rtol and atol) of the adaptive integrators in the forward
    /// model's predictions (fits, posteriors, `beadfit bench`), in place of `rtol` and
    /// `atol`, which stay the tolerances of `beadfit simulate` and `beadfit synth`.
    /// Default 1e-6: tuned to what the observables need, not a blanket tolerance; on the
    /// three reference setups sampled at the camera rate it keeps arrival times within
    /// 3.5 ns and peak forces within 2e-5 of a converged solution (DOP853 at 1e-13),
    /// against the required 10 ns and 1e-4 (3e-6 already gives 24 ns on PTFE;
    /// `beadfit bench` prints the accuracy reached). Set it to `rtol` to predict with the
    /// setup's own tolerance.
    pub forward_tolerance: f64,
    /// Integrator of the forward model's predictions (fits, posteriors, `beadfit
    /// bench`), in place of `integrator`, which stays that of `beadfit simulate` and
    /// `beadfit synth`. Default `"auto"`: the RKN 6(4) pair of the momentum form on
    /// lightly damped Tsuji chains (every alpha <= 0.02, e.g. the steel chain), DOP853
    /// otherwise ([`crate::simulate::resolve_integrator`]); any integrator name forces it.
    pub forward_integrator: IntegratorKind,
    /// What `auto` resolves to for this setup, decided once from the setup file's own
    /// alphas when the setup is read ([`crate::setup::Setup::from_spec`]) and kept
    /// through parameter changes ([`crate::simulate::resolve_integrator`]). Not a file
    /// key; `None` until a setup sets it.
    #[serde(skip)]
    pub forward_auto_choice: Option<IntegratorKind>,
    /// Dense output of the adaptive integrators (samples between steps):
    /// `"method"` (default; DOP853's 7th-order extension) or `"hermite"` (no extra force
    /// evaluations; see [`DenseOutput`]).
    pub dense_output: DenseOutput,
    /// Dense output in the forward model's predictions, in place of `dense_output`.
    /// Default `"method"`. `"hermite"` saves about 15 % of the force evaluations at
    /// `forward_tolerance = 1e-6` but misses the required accuracy on the PTFE and
    /// impurity reference setups (arrival 18 ns, peak force 1.1e-4: `beadfit bench`).
    pub forward_dense_output: DenseOutput,
    /// Stop the forward model's simulations as soon as every requested observable is
    /// final (each requested incident pulse has fallen below half its peak and been
    /// settled by an opening of its contact or a larger pulse, see
    /// [`beadfit_core::observe::incident_pulse_is_final`]); the predictions are identical to
    /// those of the full run. Only predictions of arrival times, peak forces and wave
    /// speeds stop early. Default false: on the reference chains the contacts behind
    /// the wave stay slightly compressed and the reflection is weaker than the incident
    /// pulse, so a pulse's base (the lowest force after it) depends on the whole record,
    /// no run stops early, and watching costs about 5 % (PTFE study's log density,
    /// `beadfit bench`). Worth it for requested contacts that open after their pulse
    /// (near the striker) in a run much longer than the pulses.
    pub forward_early_stop: bool,
}

impl Default for SimulationSettings {
    fn default() -> Self {
        SimulationSettings {
            duration: 2.0e-3,
            output_interval: 1.0e-6,
            integrator: IntegratorKind::Dop853,
            rtol: 1e-10,
            atol: 1e-10,
            max_step: None,
            max_steps: 10_000_000,
            verlet_step: 1.0e-8,
            rkn_step: 3.1e-6,
            clip_tensile: false,
            forward_tolerance: 1e-6,
            forward_integrator: IntegratorKind::Auto,
            forward_auto_choice: None,
            dense_output: DenseOutput::Method,
            forward_dense_output: DenseOutput::Method,
            forward_early_stop: false,
        }
    }
}

impl SimulationSettings {
    /// Number of output samples (`t = 0, interval, ..., <= duration`), as the integrators
    /// count them ([`crate::integrate::Problem::n_samples`]); `None` unless duration and interval are
    /// finite and positive.
    pub fn n_samples(&self) -> Option<usize> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !(ok(self.duration) && ok(self.output_interval)) {
            return None;
        }
        let samples = (self.duration / self.output_interval * (1.0 + 1e-12)).floor() + 1.0;
        // Saturates for absurd ratios (the cast clamps); validate() refuses those.
        Some(samples as usize)
    }

    /// The adaptive integrators' settings.
    pub fn rk(&self) -> RkSettings {
        RkSettings {
            rtol: self.rtol,
            atol: self.atol,
            initial_step: None,
            max_step: self.max_step,
            max_steps: self.max_steps,
            dense_output: self.dense_output,
        }
    }

    /// Checks the settings; on error returns (key, value, reason).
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
        pos("duration", self.duration)?;
        pos("output_interval", self.output_interval)?;
        if self.output_interval > self.duration {
            return Err((
                "output_interval".into(),
                format!("{:e}", self.output_interval),
                format!("must not exceed the duration {:e} s", self.duration),
            ));
        }
        if self.duration / self.output_interval > 1e7 {
            return Err((
                "output_interval".into(),
                format!("{:e}", self.output_interval),
                "more than 10^7 output samples; use a larger interval".into(),
            ));
        }
        pos("verlet_step", self.verlet_step)?;
        pos("rkn_step", self.rkn_step)?;
        pos("forward_tolerance", self.forward_tolerance)?;
        self.rk().validate()
    }
}
