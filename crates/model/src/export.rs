//! The outputs of `beadfit simulate`: displacement, velocity, force and energy CSV
//! files, the observables and a JSON summary, written atomically into one folder
//! ([`beadfit_core::output`]).

use serde::Serialize;
use std::path::Path;

use beadfit_core::observe::{ContactObservation, WaveSpeedFit};
use beadfit_core::output::{
    csv_err, csv_writer, fmt_f64, io_err, write_file_atomic, write_json_atomic, AtomicDir,
    OutputError,
};

use crate::simulate::Trajectory;

/// Writes a sample-major array as `time_s,<prefix>_1,...,<prefix>_N`.
pub fn write_columns_csv(
    path: &Path,
    prefix: &str,
    tr: &Trajectory,
    data: &[f64],
) -> Result<(), OutputError> {
    let mut w = csv_writer(path)?;
    let mut header = vec!["time_s".to_string()];
    header.extend((1..=tr.n).map(|i| format!("{prefix}_{i}")));
    w.write_record(&header).map_err(csv_err(path))?;
    let mut row = Vec::with_capacity(tr.n + 1);
    for (j, t) in tr.time.iter().enumerate() {
        row.clear();
        row.push(fmt_f64(*t));
        row.extend(data[j * tr.n..(j + 1) * tr.n].iter().map(|x| fmt_f64(*x)));
        w.write_record(&row).map_err(csv_err(path))?;
    }
    w.flush().map_err(io_err(path))
}

/// Writes `time_s,kinetic_j,potential_j,dissipated_j,balance_error_j`.
pub fn write_energy_csv(path: &Path, tr: &Trajectory) -> Result<(), OutputError> {
    let mut w = csv_writer(path)?;
    w.write_record([
        "time_s",
        "kinetic_j",
        "potential_j",
        "dissipated_j",
        "balance_error_j",
    ])
    .map_err(csv_err(path))?;
    for (t, e) in tr.time.iter().zip(&tr.energy) {
        w.write_record([
            fmt_f64(*t),
            fmt_f64(e.kinetic),
            fmt_f64(e.potential),
            fmt_f64(e.dissipated),
            fmt_f64(e.balance_error),
        ])
        .map_err(csv_err(path))?;
    }
    w.flush().map_err(io_err(path))
}

/// Writes `contact,arrival_time_s,peak_force_n` (contacts without a pulse are left out).
pub fn write_observables_csv(path: &Path, obs: &[ContactObservation]) -> Result<(), OutputError> {
    let mut w = csv_writer(path)?;
    w.write_record(["contact", "arrival_time_s", "peak_force_n"])
        .map_err(csv_err(path))?;
    for o in obs {
        w.write_record([
            o.contact.to_string(),
            fmt_f64(o.arrival_time),
            fmt_f64(o.peak_force),
        ])
        .map_err(csv_err(path))?;
    }
    w.flush().map_err(io_err(path))
}

/// summary.json of `beadfit simulate`.
#[derive(Debug, Clone, Serialize)]
pub struct SimulationSummary {
    /// beadfit version.
    pub beadfit_version: &'static str,
    /// Setup name.
    pub setup: String,
    /// Number of beads.
    pub beads: usize,
    /// Wave-speed fit (None when fewer than two arrivals fall in the range).
    pub wave_speed: Option<WaveSpeedFit>,
    /// Nesterenko's long-wave speed for the chain's first contact, with v = 0.682 V_s
    /// (meaningful for a uniform chain), m/s.
    pub nesterenko_speed_m_s: f64,
    /// Largest displacement of each bead, m.
    pub max_displacement_m: Vec<f64>,
    /// Largest velocity of each bead, m/s.
    pub max_velocity_m_s: Vec<f64>,
    /// Contacts whose incident pulse merged with the next one.
    pub merged_pulses: Vec<usize>,
    /// Largest |K + P + D - W - E0| / E0.
    pub max_relative_energy_error: f64,
    /// Initial energy, J.
    pub initial_energy_j: f64,
    /// Integrator statistics.
    pub integrator: IntegratorSummary,
    /// The effective simulation settings.
    pub settings: crate::simulate::SimulationSettings,
}

/// Integrator statistics in summary.json.
#[derive(Debug, Clone, Serialize)]
pub struct IntegratorSummary {
    /// Method name.
    pub method: &'static str,
    /// Accepted steps.
    pub steps: u64,
    /// Rejected steps.
    pub rejected_steps: u64,
    /// Right-hand-side evaluations.
    pub rhs_evaluations: u64,
    /// Wall time of the integration, s.
    pub wall_time_s: f64,
}

/// Observables and summary of a simulated trajectory, as `beadfit simulate` reports them.
///
/// Observables are computed from the elastic (Hertz) force sampled at the output
/// interval, the quantity a camera measures (paper eq. 4).
pub fn summarize_simulation(
    setup: &crate::setup::Setup,
    chain: &crate::chain::Chain,
    tr: &Trajectory,
) -> (Vec<ContactObservation>, SimulationSummary) {
    let n = tr.n;
    let forces: Vec<Vec<f64>> = (0..n).map(|k| tr.column(&tr.elastic_force, k)).collect();
    let settings = &setup.spec().observables;
    let obs = beadfit_core::observe::contact_observations(0.0, tr.interval, &forces, settings);
    let wave_speed = beadfit_core::observe::wave_speed(
        &obs,
        &chain.contact_position,
        settings.wave_speed_range(n),
    );
    let col_max = |data: &[f64], i: usize| {
        data.iter()
            .skip(i)
            .step_by(n)
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let summary = SimulationSummary {
        beadfit_version: beadfit_core::VERSION,
        setup: setup.name().to_string(),
        beads: n,
        wave_speed,
        nesterenko_speed_m_s: beadfit_core::observe::nesterenko_speed(
            chain.radius[0],
            chain.hertz[0],
            chain.mass[0],
            0.682 * chain.striker_velocity,
        ),
        max_displacement_m: (0..n).map(|i| col_max(&tr.displacement, i)).collect(),
        max_velocity_m_s: (0..n).map(|i| col_max(&tr.velocity, i)).collect(),
        merged_pulses: obs.iter().filter(|o| o.merged).map(|o| o.contact).collect(),
        max_relative_energy_error: tr.max_relative_balance_error(),
        initial_energy_j: tr.initial_energy,
        integrator: IntegratorSummary {
            method: tr.integrator,
            steps: tr.stats.steps,
            rejected_steps: tr.stats.rejected_steps,
            rhs_evaluations: tr.stats.rhs_evaluations,
            wall_time_s: tr.wall_time_s,
        },
        settings: setup.spec().simulation,
    };
    (obs, summary)
}

/// Writes the whole output folder of `beadfit simulate` atomically.
pub fn write_simulation_dir(
    dir: &Path,
    setup: &crate::setup::Setup,
    chain: &crate::chain::Chain,
    tr: &Trajectory,
) -> Result<SimulationSummary, OutputError> {
    let (obs, summary) = summarize_simulation(setup, chain, tr);
    let out = AtomicDir::new(dir)?;
    write_columns_csv(&out.path("displacement.csv"), "bead", tr, &tr.displacement)?;
    write_columns_csv(&out.path("velocity.csv"), "bead", tr, &tr.velocity)?;
    write_columns_csv(&out.path("force.csv"), "contact", tr, &tr.force)?;
    write_energy_csv(&out.path("energy.csv"), tr)?;
    write_observables_csv(&out.path("observables.csv"), &obs)?;
    write_json_atomic(&out.path("summary.json"), &summary)?;
    write_file_atomic(&out.path("setup.toml"), setup.to_toml_string().as_bytes())?;
    out.commit()?;
    Ok(summary)
}
