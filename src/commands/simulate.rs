//! `beadfit simulate SETUP --out DIR`: one forward run written as a folder.

use std::fmt;
use std::path::Path;

use anyhow::{Context, Result};

use crate::chain::Chain;
use crate::export::SimulationSummary;

/// What `simulate` wrote.
#[derive(Debug)]
pub struct Simulated {
    /// The output folder.
    pub out: std::path::PathBuf,
    /// The run's summary (also in the folder).
    pub summary: SimulationSummary,
}

/// Simulates the setup at `setup` and writes the folder `out`.
pub fn run(setup: &Path, out: &Path) -> Result<Simulated> {
    let setup = crate::setup::Setup::from_path(setup)?;
    let chain = Chain::from_setup(&setup)?;
    let tr = crate::simulate::simulate(&chain, &setup.spec().simulation)
        .with_context(|| format!("simulating {}", setup.path().display()))?;
    let summary = crate::export::write_simulation_dir(out, &setup, &chain, &tr)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(Simulated {
        out: out.to_path_buf(),
        summary,
    })
}

impl fmt::Display for Simulated {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.summary;
        writeln!(f, "wrote {}", self.out.display())?;
        if let Some(ws) = &s.wave_speed {
            writeln!(
                f,
                "wave speed {:.1} m/s over contacts {}-{} (Nesterenko long-wave formula: {:.1} m/s)",
                ws.speed, ws.contacts[0], ws.contacts[1], s.nesterenko_speed_m_s
            )?;
        }
        writeln!(
            f,
            "{}: {} steps ({} rejected), {} force evaluations, {:.1} ms; max energy balance error {:.2e} of E0",
            s.integrator.method,
            s.integrator.steps,
            s.integrator.rejected_steps,
            s.integrator.rhs_evaluations,
            s.integrator.wall_time_s * 1e3,
            s.max_relative_energy_error
        )
    }
}

impl super::Outcome for Simulated {}
