//! `beadfit sweep SETUP --out DIR`: the impurity-size sweep (the paper's Fig. 11).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::sweep::{LifetimeStatus, SweepResult, SweepSettings};

/// A sweep and where it was written.
#[derive(Debug)]
pub struct Swept {
    /// The output folder.
    pub out: PathBuf,
    /// The sweep.
    pub result: SweepResult,
}

/// Sweeps the setup's impurity over `points` radii (default: the settings') and writes
/// the folder `out`.
pub fn run(
    setup: &Path,
    out: &Path,
    points: Option<usize>,
    settings: Option<&Path>,
) -> Result<Swept> {
    let setup = crate::setup::Setup::from_path(setup)?;
    let mut settings = match settings {
        Some(path) => SweepSettings::from_path(path)?,
        None => SweepSettings::default(),
    };
    if let Some(n) = points {
        settings = settings.with_points(n);
    }
    let result = crate::sweep::run_sweep(&setup, &settings)
        .with_context(|| format!("sweeping {}", setup.path().display()))?;
    crate::sweep::write_sweep_dir(out, &result)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(Swept {
        out: out.to_path_buf(),
        result,
    })
}

impl super::Outcome for Swept {}

impl fmt::Display for Swept {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "wrote {}", self.out.display())?;
        writeln!(
            f,
            "{:<14} {:>11} {:>9} {:>14} {:>12} {:>14} {:>13}",
            "material",
            "radius mm",
            "r/R",
            "peak u um",
            "t_peak ms",
            "peak E_loc mJ",
            "lifetime ms"
        )?;
        for r in self.result.rows() {
            writeln!(
                f,
                "{:<14} {:>11.4} {:>9.4} {:>14.2} {:>12.4} {:>14.3} {:>13.4}{}",
                r.material,
                r.radius_m * 1e3,
                r.radius_fraction,
                r.peak_displacement_m * 1e6,
                r.time_of_peak_s * 1e3,
                r.peak_localized_energy_j * 1e3,
                r.lifetime_s * 1e3,
                match r.lifetime_status {
                    LifetimeStatus::Complete => "",
                    LifetimeStatus::Censored => "  (censored: simulate longer)",
                    LifetimeStatus::NoEnergy => "  (no energy reached the impurity)",
                }
            )?;
        }
        writeln!(
            f,
            "{} points in {:.1} s",
            self.result.points.len(),
            self.result.wall_time_s
        )
    }
}
