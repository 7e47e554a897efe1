//! Running the forward model: a [`Chain`] integrated in time, sampled on a uniform grid.
//!
//! [`simulate`] returns a [`Trajectory`]: displacements (from each bead's start position,
//! positive toward the wall), velocities, total contact forces, elastic (Hertz) forces and
//! the energy bookkeeping of docs/model.md at every output time.

use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::time::Instant;

use crate::chain::Chain;
use crate::integrate::rk::{Dop853, Dopri5};
use crate::integrate::rkn::Rkn4;
use crate::integrate::rkn43::Rkn43;
use crate::integrate::rkn64::Rkn64;
use crate::integrate::verlet::VelocityVerlet;
use crate::integrate::{
    IntegrateError, Integrator, IntegratorKind, IntegratorStats, MechanicalSystem, Observer,
    Problem,
};
use beadfit_core::observe::{incident_pulse_is_final, ObservableSettings, Series};

pub use crate::settings::{
    estimated_bytes, SimulationSettings, BYTES_PER_BEAD, BYTES_PER_SAMPLE, BYTES_PER_VALUE,
    MAX_BEADS, MAX_STORED_VALUES,
};

/// Energies at one output time (J).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnergySample {
    /// Kinetic energy K.
    pub kinetic: f64,
    /// Elastic potential energy P.
    pub potential: f64,
    /// Dissipated energy D.
    pub dissipated: f64,
    /// K + P + D - W_ext - E0 (zero up to the integrator's error).
    pub balance_error: f64,
}

/// A sampled simulation.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// Number of beads N.
    pub n: usize,
    /// Output interval, s.
    pub interval: f64,
    /// Output times, s.
    pub time: Vec<f64>,
    /// Displacements from the start position, sample-major (`[j * n + i]`), m.
    pub displacement: Vec<f64>,
    /// Velocities, sample-major, m/s.
    pub velocity: Vec<f64>,
    /// Total contact forces (Hertz + Tsuji), sample-major, N.
    pub force: Vec<f64>,
    /// Elastic (Hertz) contact forces `A [delta]_+^(3/2)`, sample-major, N.
    pub elastic_force: Vec<f64>,
    /// The contact law's internal state, sample-major (`[j * n + k]`, the standard
    /// linear solid's `w_k`, m^(3/2)); empty for a law without one.
    pub internal: Vec<f64>,
    /// Energies per sample.
    pub energy: Vec<EnergySample>,
    /// Initial energy E0, J.
    pub initial_energy: f64,
    /// Integrator used.
    pub integrator: &'static str,
    /// Integrator counters.
    pub stats: IntegratorStats,
    /// Wall-clock time of the integration, s.
    pub wall_time_s: f64,
}

impl Trajectory {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.time.is_empty()
    }

    /// The time series of one column (bead or contact, 0-based) of a sample-major array.
    pub fn column(&self, data: &[f64], i: usize) -> Vec<f64> {
        data.iter().skip(i).step_by(self.n).copied().collect()
    }

    /// Largest |balance error| / E0 over the run.
    pub fn max_relative_balance_error(&self) -> f64 {
        self.energy
            .iter()
            .map(|e| e.balance_error.abs())
            .fold(0.0, f64::max)
            / self.initial_energy
    }
}

/// A failed simulation: the integrator could not complete.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimulationError {
    /// The integrator failed.
    #[error("integration failed: {0}")]
    Integrate(#[from] IntegrateError),
    /// The requested output would be too large.
    #[error("the requested output has {values} values, more than the limit {limit}")]
    TooLarge {
        /// Values requested.
        values: usize,
        /// The limit.
        limit: usize,
    },
}

/// Integrates `chain` with `settings` and records the full trajectory.
pub fn simulate(
    chain: &Chain,
    settings: &SimulationSettings,
) -> Result<Trajectory, SimulationError> {
    let n = chain.len();
    let u0 = chain.initial_displacement();
    let v0 = chain.initial_velocity();
    let z0 = chain.initial_internal();
    let problem = Problem {
        u0: &u0,
        v0: &v0,
        z0: &z0,
        t_end: settings.duration,
        interval: settings.output_interval,
    };
    let n_samples = problem.n_samples();
    let values = n_samples.saturating_mul(n);
    if values > MAX_STORED_VALUES {
        return Err(SimulationError::TooLarge {
            values,
            limit: MAX_STORED_VALUES,
        });
    }
    let e0 = chain.initial_energy();
    let mut tr = Trajectory {
        n,
        interval: settings.output_interval,
        time: Vec::with_capacity(n_samples),
        displacement: Vec::with_capacity(values),
        velocity: Vec::with_capacity(values),
        force: Vec::with_capacity(values),
        elastic_force: Vec::with_capacity(values),
        internal: Vec::with_capacity(if chain.internal_dof() > 0 { values } else { 0 }),
        energy: Vec::with_capacity(n_samples),
        initial_energy: e0,
        integrator: "",
        stats: IntegratorStats::default(),
        wall_time_s: 0.0,
    };
    let start = Instant::now();
    let mut record = TrajectoryRecorder {
        chain,
        u0: &u0,
        e0,
        fbuf: vec![0.0; n],
        tr: &mut tr,
    };
    let (name, stats) = run_integrator(chain, settings, &problem, &mut record)?;
    tr.wall_time_s = start.elapsed().as_secs_f64();
    tr.integrator = name;
    tr.stats = stats;
    Ok(tr)
}

/// The observer of [`simulate`]: every sample of the full trajectory.
struct TrajectoryRecorder<'a> {
    chain: &'a Chain,
    u0: &'a [f64],
    e0: f64,
    fbuf: Vec<f64>,
    tr: &'a mut Trajectory,
}

impl Observer for TrajectoryRecorder<'_> {
    fn sample(&mut self, t: f64, u: &[f64], v: &[f64], d: f64) -> ControlFlow<()> {
        self.sample_internal(t, u, v, &[], d, u.len())
    }

    fn sample_internal(
        &mut self,
        t: f64,
        u: &[f64],
        v: &[f64],
        z: &[f64],
        d: f64,
        _active: usize,
    ) -> ControlFlow<()> {
        let (chain, tr) = (self.chain, &mut *self.tr);
        tr.time.push(t);
        tr.displacement
            .extend(u.iter().zip(self.u0).map(|(a, b)| a - b));
        tr.velocity.extend_from_slice(v);
        chain.contact_forces(u, v, z, &mut self.fbuf);
        tr.force.extend_from_slice(&self.fbuf);
        chain.elastic_forces(u, &mut self.fbuf);
        tr.elastic_force.extend_from_slice(&self.fbuf);
        tr.internal.extend_from_slice(z);
        let kinetic = chain.kinetic_energy(v);
        let potential = chain.potential_energy(u);
        let w = chain.external_work(u, self.u0);
        tr.energy.push(EnergySample {
            kinetic,
            potential,
            dissipated: d,
            balance_error: kinetic + potential + d - w - self.e0,
        });
        ControlFlow::Continue(())
    }
}

pub use crate::settings::{AUTO_RKN64_MAX_ALPHA, AUTO_RKN64_TOLERANCE_FACTOR};

/// The settings `run_integrator` uses for `system`: `settings` itself unless its
/// integrator is `auto`, which becomes
/// - `rkn64` at [`AUTO_RKN64_TOLERANCE_FACTOR`] times `rtol` and `atol` where the system
///   has a momentum form under Tsuji's law and every contact's alpha is at most
///   [`AUTO_RKN64_MAX_ALPHA`] ([`MechanicalSystem::tsuji_alpha_max`]): the lightly damped
///   chains, where it needs about half of DOP853's force evaluations;
/// - `dop853` at `rtol` and `atol` otherwise (strongly damped chains such as PTFE and
///   the PTFE impurity, other laws, clipped forces, the standard linear solid).
///
/// A setup makes the choice once, from its file's own alphas
/// ([`SimulationSettings::forward_auto_choice`]), and keeps it through parameter changes
/// ([`crate::setup::Setup::set`]): a fit or a posterior never changes method halfway,
/// which would put a step of the integrators' difference (about 1 ns) into its
/// objective. Settings without that choice decide from `system`.
pub fn resolve_integrator<S: MechanicalSystem>(
    system: &S,
    settings: &SimulationSettings,
) -> SimulationSettings {
    if settings.integrator != IntegratorKind::Auto {
        return *settings;
    }
    let choice = settings
        .forward_auto_choice
        .unwrap_or_else(|| match system.tsuji_alpha_max() {
            Some(alpha) if alpha <= AUTO_RKN64_MAX_ALPHA => IntegratorKind::Rkn64,
            _ => IntegratorKind::Dop853,
        });
    match choice {
        IntegratorKind::Rkn64 if system.has_momentum_form() => SimulationSettings {
            integrator: IntegratorKind::Rkn64,
            rtol: settings.rtol * AUTO_RKN64_TOLERANCE_FACTOR,
            atol: settings.atol * AUTO_RKN64_TOLERANCE_FACTOR,
            ..*settings
        },
        _ => SimulationSettings {
            integrator: IntegratorKind::Dop853,
            ..*settings
        },
    }
}

/// Runs the configured integrator on any system with any observer (`auto` resolved by
/// [`resolve_integrator`]).
pub fn run_integrator<S: MechanicalSystem, O: crate::integrate::Observer>(
    system: &S,
    settings: &SimulationSettings,
    problem: &Problem,
    observer: &mut O,
) -> Result<(&'static str, IntegratorStats), IntegrateError> {
    let settings = &resolve_integrator(system, settings);
    match settings.integrator {
        IntegratorKind::Dop853 => {
            let i = Dop853::new(settings.rk());
            Ok((i.name(), i.integrate(system, problem, observer)?))
        }
        IntegratorKind::Dopri5 => {
            let i = Dopri5::new(settings.rk());
            Ok((i.name(), i.integrate(system, problem, observer)?))
        }
        IntegratorKind::Verlet => {
            let mut i = VelocityVerlet::new(settings.verlet_step);
            i.max_steps = settings.max_steps.max(1) * 10;
            Ok((i.name(), i.integrate(system, problem, observer)?))
        }
        IntegratorKind::Rkn4 => {
            let mut i = Rkn4::new(settings.rkn_step);
            i.max_steps = settings.max_steps.max(1) * 10;
            Ok((i.name(), i.integrate(system, problem, observer)?))
        }
        IntegratorKind::Rkn43 => {
            let i = Rkn43::new(settings.rk());
            Ok((i.name(), i.integrate(system, problem, observer)?))
        }
        IntegratorKind::Rkn64 => {
            let i = Rkn64::new(settings.rk());
            Ok((i.name(), i.integrate(system, problem, observer)?))
        }
        IntegratorKind::Auto => unreachable!("resolve_integrator resolves auto"),
    }
}

/// Elastic (Hertz) contact forces and displacements sampled on the output grid: the lean
/// path used by calibration and benchmarks, which need only the observables.
///
/// Only the moving part of the chain is stored: row `j` holds contacts and beads
/// `0..row_len(j)` (the integrator's active window); beyond it the chain is exactly in its
/// initial state (displacement 0, the initial elastic force), so storage and recording
/// cost grow with the part of the chain the wave has reached, not with N.
#[derive(Debug, Clone)]
pub struct ForceRecord {
    /// Number of contacts (= beads).
    pub n: usize,
    /// Sampling interval, s.
    pub interval: f64,
    /// Integrator counters.
    pub stats: IntegratorStats,
    /// Elastic forces of the stored rows, concatenated, N.
    elastic_force: Vec<f64>,
    /// Displacements from the start position of the stored rows, concatenated, m (empty
    /// when the run did not record them, [`RecordOptions::displacements`]).
    displacement: Vec<f64>,
    /// Start of each row in the concatenated arrays.
    row_start: Vec<usize>,
    /// Elastic force of each contact in the initial state, N.
    rest_force: Vec<f64>,
}

impl ForceRecord {
    /// The elastic force of contact `k` (0-based) at rest, before the motion reaches it,
    /// N (0 without precompression).
    pub fn rest_force(&self, k: usize) -> f64 {
        self.rest_force.get(k).copied().unwrap_or(0.0)
    }

    /// Number of samples.
    pub fn samples(&self) -> usize {
        self.row_start.len()
    }

    /// Number of contacts and beads stored in row `j` (the others are at rest).
    #[inline]
    fn row_len(&self, j: usize) -> usize {
        let end = self
            .row_start
            .get(j + 1)
            .copied()
            .unwrap_or(self.elastic_force.len());
        end - self.row_start[j]
    }

    /// Contacts and beads that left their initial state at some sample: from this index
    /// on, every series is constant.
    pub fn reached(&self) -> usize {
        (0..self.samples())
            .map(|j| self.row_len(j))
            .max()
            .unwrap_or(0)
    }

    fn series(&self, data: &[f64], k: usize, rest: f64) -> Vec<f64> {
        (0..self.samples())
            .map(|j| {
                if k < self.row_len(j) {
                    data[self.row_start[j] + k]
                } else {
                    rest
                }
            })
            .collect()
    }

    /// The force series of contact k (0-based).
    pub fn force_series(&self, k: usize) -> Vec<f64> {
        self.series(&self.elastic_force, k, self.rest_force[k])
    }

    /// The force series of contacts `0..m` in one pass over the record: the same values as
    /// [`ForceRecord::force_series`] of each contact, read row by row instead of one
    /// strided column at a time (one pass over the record instead of `m`), in blocks of 8
    /// samples so that each column is written a cache line at a time. In one buffer, which
    /// this thread's next columns reuse (`spare_buffer`): 47 vectors of 8 kB each
    /// made the allocator grow and trim its heap on every PTFE log density.
    pub fn force_series_all(&self, m: usize) -> ForceColumns {
        const BLOCK: usize = 8;
        let m = m.min(self.n);
        let samples = self.samples();
        let mut data = spare_buffer(m * samples);
        data.resize(m * samples, 0.0);
        let rest = &self.rest_force[..m];
        let mut j0 = 0;
        while j0 < samples {
            let j1 = (j0 + BLOCK).min(samples);
            // The block's rows, each cut to the columns wanted.
            let rows: [&[f64]; BLOCK] = std::array::from_fn(|b| {
                let j = j0 + b;
                if j < j1 {
                    let start = self.row_start[j];
                    &self.elastic_force[start..start + self.row_len(j).min(m)]
                } else {
                    &[]
                }
            });
            for (k, &r) in rest.iter().enumerate() {
                let column = &mut data[k * samples + j0..k * samples + j1];
                for (x, row) in column.iter_mut().zip(&rows) {
                    *x = row.get(k).copied().unwrap_or(r);
                }
            }
            j0 = j1;
        }
        ForceColumns { samples, data }
    }

    /// Whether the run recorded displacements ([`RecordOptions::displacements`]).
    pub fn has_displacements(&self) -> bool {
        self.displacement.len() == self.elastic_force.len()
    }

    /// The displacement series of bead i (0-based); None for a record made without
    /// displacements ([`RecordOptions::displacements`]).
    pub fn displacement_series(&self, i: usize) -> Option<Vec<f64>> {
        self.has_displacements()
            .then(|| self.series(&self.displacement, i, 0.0))
    }
}

impl Drop for ForceRecord {
    /// Hands the record's two large buffers to the next record made on this thread
    /// (`spare_buffer`).
    fn drop(&mut self) {
        for buffer in [
            std::mem::take(&mut self.elastic_force),
            std::mem::take(&mut self.displacement),
        ] {
            keep_spare_buffer(buffer);
        }
    }
}

/// Force series of contacts `0..m`, one column per contact ([`ForceRecord::force_series_all`]).
#[derive(Debug)]
pub struct ForceColumns {
    samples: usize,
    /// Column-major: contact k's series at `k * samples..(k + 1) * samples`.
    data: Vec<f64>,
}

impl ForceColumns {
    /// Number of contacts.
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.samples).unwrap_or(0)
    }

    /// Whether there are no columns.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Contact k's force series (0-based).
    pub fn column(&self, k: usize) -> &[f64] {
        &self.data[k * self.samples..(k + 1) * self.samples]
    }

    /// Contact k's force series, to rescale in place.
    pub fn column_mut(&mut self, k: usize) -> &mut [f64] {
        &mut self.data[k * self.samples..(k + 1) * self.samples]
    }
}

impl Drop for ForceColumns {
    /// Hands the buffer to the next columns or record made on this thread.
    fn drop(&mut self) {
        keep_spare_buffer(std::mem::take(&mut self.data));
    }
}

/// Largest number of buffers a thread keeps for the next records ([`spare_buffer`]): the
/// two of one record and its force columns ([`ForceRecord::force_series_all`]).
const SPARE_BUFFERS: usize = 3;

/// Largest buffer kept for reuse, values (8 MB; a thread keeps at most 24 MB). A larger
/// record's integration costs far more than the page faults of a new buffer.
const SPARE_BUFFER_MAX_VALUES: usize = 1_000_000;

thread_local! {
    /// Emptied buffers of this thread's dropped records.
    static SPARE: std::cell::RefCell<Vec<Vec<f64>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// An empty buffer for up to `values` values (at most [`SPARE_BUFFER_MAX_VALUES`] reserved
/// ahead; it grows beyond): the largest spare one of this thread's dropped records, else a
/// new one. A record's buffers are hundreds of kB, which the allocator maps from the
/// kernel and gives back on every run: a loop of the PTFE study's forward solves took
/// about 200 page faults per solve and spent a fifth of its time in the kernel, where a
/// reused buffer has none. Only memory is reused: no value of one run reaches another
/// (test `a_force_record_on_reused_buffers_is_the_one_made_on_new_ones`).
fn spare_buffer(values: usize) -> Vec<f64> {
    let want = values.min(SPARE_BUFFER_MAX_VALUES);
    let reused = SPARE.with(|spare| {
        let mut spare = spare.borrow_mut();
        let best = (0..spare.len()).max_by_key(|&i| spare[i].capacity())?;
        Some(spare.swap_remove(best))
    });
    match reused {
        Some(mut buffer) => {
            buffer.reserve(want);
            buffer
        }
        None => Vec::with_capacity(want),
    }
}

/// Keeps `buffer`, emptied, for [`spare_buffer`] (if it is not too large and the thread
/// does not hold [`SPARE_BUFFERS`] already).
fn keep_spare_buffer(mut buffer: Vec<f64>) {
    if buffer.capacity() == 0 || buffer.capacity() > SPARE_BUFFER_MAX_VALUES {
        return;
    }
    buffer.clear();
    // `try_with`: a record dropped while the thread's storage is torn down frees its buffer.
    let _ = SPARE.try_with(|spare| {
        let mut spare = spare.borrow_mut();
        if spare.len() < SPARE_BUFFERS {
            spare.push(buffer);
        }
    });
}

/// The incident pulses a run must deliver; once they are all final the run may stop
/// (see [`simulate_forces_for`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PulseNeeds {
    /// Contacts (0-based) whose incident pulses are needed.
    pub contacts: Vec<usize>,
    /// The pulse rule.
    pub observables: ObservableSettings,
}

/// Stops a [`ForceRecorder`] once every needed pulse is final.
struct EarlyStop {
    /// Needed contacts whose pulse is not yet final.
    pending: Vec<Pending>,
    observables: ObservableSettings,
}

/// Margin on the mechanical energy bound E0, relative to E0: the integrators' energy
/// error is far smaller (docs/model.md, "Energy bookkeeping"). With `2/5 A delta^(5/2) <= E`,
/// a contact's elastic force never exceeds `A^(2/5) (5 E / 2)^(3/5)`.
const ENERGY_BOUND_MARGIN: f64 = 0.05;

impl EarlyStop {
    /// None when the chain is precompressed (the external work has no a-priori bound, and
    /// the contacts do not open).
    fn new(chain: &Chain, needs: &PulseNeeds) -> Option<Self> {
        if chain.precompression != 0.0 {
            return None;
        }
        let mut pending: Vec<usize> = needs
            .contacts
            .iter()
            .copied()
            .filter(|&k| k < chain.len())
            .collect();
        pending.sort_unstable();
        pending.dedup();
        if pending.is_empty() {
            return None;
        }
        // Mechanical energy never exceeds E0 without external work (D >= 0, docs/model.md).
        let energy = (1.0 + ENERGY_BOUND_MARGIN) * chain.initial_energy();
        let frac = needs.observables.min_peak_fraction;
        Some(EarlyStop {
            pending: pending
                .into_iter()
                .map(|contact| {
                    let bound = chain.hertz[contact].powf(0.4) * (2.5 * energy).powf(0.6);
                    Pending {
                        contact,
                        bound,
                        arm: frac * bound,
                        done: false,
                        max: 0.0,
                        max_at: 0,
                        fell: false,
                        check_at: None,
                    }
                })
                .collect(),
            observables: needs.observables,
        })
    }

    /// After the newest row of `rec`: whether every needed pulse is final. A pulse is
    /// checked first when a sample may settle it (see [`incident_pulse_is_final`]): the
    /// force just fell to exactly 0, or it exceeds the contact's largest force so far
    /// after having fallen below half of it, `crossing_fit_half_width` samples after that
    /// sample; a pulse not yet final there (its window reaches further) is checked again
    /// each time the record has doubled its distance past the peak, so a few times a
    /// pulse.
    fn done(&mut self, rec: &ForceRecord) -> bool {
        let j = rec.samples() - 1;
        // The newest row and the one before (rows hold the active window only).
        let cur = &rec.elastic_force[rec.row_start[j]..];
        let before: &[f64] = if j > 0 {
            &rec.elastic_force[rec.row_start[j - 1]..rec.row_start[j]]
        } else {
            &[]
        };
        let rest = &rec.rest_force;
        let mut finished = false;
        for c in &mut self.pending {
            let k = c.contact;
            let x = cur.get(k).copied().unwrap_or(rest[k]);
            // Only a peak of at least min_peak_fraction of the bound can be final, so
            // smaller forces (the precursor ahead of the wave, which flickers between 0
            // and tiny values) never trigger a check.
            if c.max < c.arm {
                c.max = c.max.max(x);
                continue;
            }
            let prev = before.get(k).copied().unwrap_or(rest[k]);
            let settles = (x == 0.0 && prev > 0.0) || (c.fell && x > c.max);
            if x > c.max {
                c.max_at = j;
            }
            c.max = c.max.max(x);
            c.fell |= x < 0.5 * c.max;
            if settles && c.check_at.is_none() {
                // Checked once the lines refining the crossings have their samples.
                c.check_at = Some(j + self.observables.crossing_fit_half_width.ceil() as usize);
            } else if c.check_at.is_none() && x < c.max {
                // Past the peak without a settling sample (a contact that stays compressed):
                // checked when the record is twice as far past the peak.
                c.check_at = Some(j + (j - c.max_at).max(8));
            }
            if c.check_at.is_some_and(|at| j >= at) {
                c.check_at = None;
                let f = rec.force_series(k);
                let series = Series {
                    t0: 0.0,
                    dt: rec.interval,
                    values: &f,
                };
                c.done = incident_pulse_is_final(series, &self.observables, c.bound);
                finished |= c.done;
                if !c.done {
                    // The pulse's window may reach past this sample (a contact that stays
                    // compressed, or opens before its window ends): checked again once the
                    // record is twice as far past the peak, so a few times per pulse.
                    c.check_at = Some(j + (j - c.max_at).max(8));
                }
            }
        }
        if finished {
            self.pending.retain(|c| !c.done);
        }
        self.pending.is_empty()
    }
}

/// A needed contact whose pulse is not yet final.
struct Pending {
    contact: usize,
    /// Bound on its elastic force over the whole run, N.
    bound: f64,
    /// `min_peak_fraction * bound`: smaller peaks are never final.
    arm: f64,
    /// Its pulse is final.
    done: bool,
    /// Largest force so far.
    max: f64,
    /// The sample of `max`.
    max_at: usize,
    /// The force has fallen below half of `max` since `max` could be a final peak.
    fell: bool,
    /// Sample at which to check a pulse a sample may have settled: the settling sample
    /// plus `crossing_fit_half_width`.
    check_at: Option<usize>,
}

/// The observer of [`simulate_forces`].
struct ForceRecorder<'a> {
    chain: &'a Chain,
    u0: &'a [f64],
    rec: ForceRecord,
    /// Record displacements ([`RecordOptions::displacements`]).
    displacements: bool,
    stop: Option<EarlyStop>,
}

impl Observer for ForceRecorder<'_> {
    fn sample(&mut self, t: f64, u: &[f64], v: &[f64], d: f64) -> ControlFlow<()> {
        self.sample_active(t, u, v, d, u.len())
    }

    /// Records displacements and elastic forces only.
    fn needs_dissipation(&self) -> bool {
        false
    }

    /// Records displacements and elastic forces only.
    fn needs_velocities(&self) -> bool {
        false
    }

    fn sample_active(
        &mut self,
        _t: f64,
        u: &[f64],
        _v: &[f64],
        _d: f64,
        active: usize,
    ) -> ControlFlow<()> {
        let m = active.min(u.len());
        let rec = &mut self.rec;
        rec.row_start.push(rec.elastic_force.len());
        let start = rec.elastic_force.len();
        rec.elastic_force.resize(start + m, 0.0);
        // Contacts 0..m: contact m - 1 joins the last active bead and a bead at rest (or
        // the wall); contacts m.. join beads at rest.
        self.chain
            .elastic_forces(u, &mut rec.elastic_force[start..]);
        if self.displacements {
            rec.displacement
                .extend(u[..m].iter().zip(&self.u0[..m]).map(|(a, b)| a - b));
        }
        let done = self.stop.as_mut().is_some_and(|stop| stop.done(rec));
        if done {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }
}

/// What a [`ForceRecord`] stores besides the elastic forces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordOptions {
    /// Record the beads' displacements (default true). Without them a record takes half
    /// the memory and time to store: the forward model skips them when no observation is a
    /// displacement peak.
    pub displacements: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            displacements: true,
        }
    }
}

/// Integrates `chain` and records only elastic forces and displacements.
pub fn simulate_forces(
    chain: &Chain,
    settings: &SimulationSettings,
) -> Result<ForceRecord, SimulationError> {
    simulate_forces_for(chain, settings, None, RecordOptions::default())
}

/// [`simulate_forces`], stopped as soon as every incident pulse in `needs` is final
/// ([`beadfit_core::observe::incident_pulse_is_final`], with the future forces bounded by the
/// initial energy E0 plus `ENERGY_BOUND_MARGIN`): the record
/// then ends early, and those pulses are exactly the full run's. No early stop for a
/// precompressed chain or with `needs` = None. Other series of a stopped record are
/// truncated. `options` says what the record stores besides the forces.
pub fn simulate_forces_for(
    chain: &Chain,
    settings: &SimulationSettings,
    needs: Option<&PulseNeeds>,
    options: RecordOptions,
) -> Result<ForceRecord, SimulationError> {
    let n = chain.len();
    let u0 = chain.initial_displacement();
    let v0 = chain.initial_velocity();
    let z0 = chain.initial_internal();
    let problem = Problem {
        u0: &u0,
        v0: &v0,
        z0: &z0,
        t_end: settings.duration,
        interval: settings.output_interval,
    };
    let values = problem.n_samples().saturating_mul(n);
    if values > MAX_STORED_VALUES {
        return Err(SimulationError::TooLarge {
            values,
            limit: MAX_STORED_VALUES,
        });
    }
    let mut rest_force = vec![0.0; n];
    chain.elastic_forces(&u0, &mut rest_force);
    let mut recorder = ForceRecorder {
        chain,
        u0: &u0,
        rec: ForceRecord {
            n,
            interval: settings.output_interval,
            stats: IntegratorStats::default(),
            elastic_force: spare_buffer(values),
            displacement: if options.displacements {
                spare_buffer(values)
            } else {
                Vec::new()
            },
            row_start: Vec::with_capacity(problem.n_samples()),
            rest_force,
        },
        displacements: options.displacements,
        stop: needs.and_then(|n| EarlyStop::new(chain, n)),
    };
    let (_, stats) = run_integrator(chain, settings, &problem, &mut recorder)?;
    let mut rec = recorder.rec;
    rec.stats = stats;
    Ok(rec)
}
