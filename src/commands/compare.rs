//! `beadfit compare MODEL...`: the PSIS-LOO comparison of posterior runs.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::loo::ComparisonRow;

/// The comparison, and the CSV written if asked.
#[derive(Debug)]
pub struct Compared {
    /// One row per model, best first.
    pub rows: Vec<ComparisonRow>,
    /// The CSV file written.
    pub csv: Option<PathBuf>,
}

/// Compares the models (`name=DIR` or `DIR` each) and writes the CSV to `out` if given.
pub fn run(models: &[String], out: Option<&Path>) -> Result<Compared> {
    let loaded = models
        .iter()
        .map(|m| crate::loo::load_model(m))
        .collect::<Result<Vec<_>, _>>()
        .map_err(anyhow::Error::msg)?;
    let rows = crate::loo::compare(&loaded)?;
    if let Some(path) = out {
        crate::output::write_file_atomic(path, crate::loo::comparison_csv(&rows).as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(Compared {
        rows,
        csv: out.map(Path::to_path_buf),
    })
}

impl super::Outcome for Compared {}

impl fmt::Display for Compared {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", crate::loo::comparison_table(&self.rows))
    }
}
