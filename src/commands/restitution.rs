//! `beadfit restitution`: e(alpha) and alpha(e) for the Tsuji law, or e(V) of every
//! distinct contact of a setup.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::chain::Chain;
use crate::contact::{ContactLaw, ContactLawKind};
use crate::restitution::ContactRestitution;

/// e(V) of every distinct contact of a setup at each speed.
#[derive(Debug)]
pub struct SetupRestitution {
    /// The setup file.
    pub setup: PathBuf,
    /// Its contact law.
    pub law: ContactLawKind,
    /// Whether tensile forces are clipped.
    pub clip_tensile: bool,
    /// One row per speed and distinct contact.
    pub rows: Vec<ContactRestitution>,
    /// JSON instead of the table.
    pub json: bool,
}

/// e(V) of every distinct contact of the setup at `speeds` (default: the striker's).
pub fn of_setup(path: &Path, speeds: &[f64], json: bool) -> Result<SetupRestitution> {
    let setup = crate::setup::Setup::from_path(path)?;
    let chain = Chain::from_setup(&setup)?;
    let speeds = if speeds.is_empty() {
        vec![chain.striker_velocity]
    } else {
        speeds.to_vec()
    };
    if let Some(bad) = speeds.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        anyhow::bail!("--speeds: {bad} is not a speed > 0 m/s");
    }
    let mut rows = Vec::new();
    for &v in &speeds {
        rows.extend(
            crate::restitution::chain_restitution(&chain, v)
                .with_context(|| format!("{}: collision at {v} m/s", path.display()))?,
        );
    }
    Ok(SetupRestitution {
        setup: path.to_path_buf(),
        law: chain.law.kind,
        clip_tensile: chain.law.clip_tensile,
        rows,
        json,
    })
}

impl super::Outcome for SetupRestitution {}

impl fmt::Display for SetupRestitution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.json {
            let doc = serde_json::json!({
                "setup": self.setup.display().to_string(),
                "law": self.law.name(),
                "clip_tensile": self.clip_tensile,
                "mass_convention": "effective mass m* = m_a m_b/(m_a+m_b); m_N for the wall",
                "contacts": self.rows,
            });
            let text = serde_json::to_string_pretty(&doc).map_err(|_| fmt::Error)?;
            return writeln!(f, "{text}");
        }
        writeln!(
            f,
            "{}: contact law {}, clip_tensile = {} (effective mass m*; m_N for the wall)",
            self.setup.display(),
            self.law,
            self.clip_tensile
        )?;
        let second = self.law.second_parameter();
        writeln!(
            f,
            "speed_m_s  e         {:<11} {}contacts",
            self.law.parameter(),
            second.map_or(String::new(), |s| format!("{s:<11} "))
        )?;
        for r in &self.rows {
            let c = &r.contacts;
            let list = if c.len() > 3 {
                format!("{}-{} ({} contacts)", c[0], c[c.len() - 1], c.len())
            } else {
                format!("{c:?}")
            };
            let ratio = r.ratio.map_or(String::new(), |x| format!("{x:<11.5} "));
            writeln!(
                f,
                "{:<10} {:.6}  {:<11.5e} {ratio}{list}",
                r.speed, r.e, r.parameter
            )?;
        }
        Ok(())
    }
}

/// The Tsuji law's alpha and e, one from the other.
#[derive(Debug, Clone, Copy)]
pub struct TsujiRestitution {
    /// The damping coefficient alpha.
    pub alpha: f64,
    /// The coefficient of restitution.
    pub e: f64,
    /// Whether tensile forces are clipped.
    pub clip_tensile: bool,
    /// JSON instead of the line.
    pub json: bool,
}

/// e from alpha, or alpha from e (one of them given).
pub fn tsuji(
    alpha: Option<f64>,
    e: Option<f64>,
    clip_tensile: bool,
    json: bool,
) -> Result<TsujiRestitution> {
    let law = ContactLaw::tsuji(clip_tensile);
    let (alpha, e) = match (alpha, e) {
        (Some(a), _) => (a, crate::restitution::restitution(a, law)?),
        (None, Some(e)) => (crate::restitution::alpha_from_restitution(e, law)?, e),
        (None, None) => anyhow::bail!("give --alpha or --e"),
    };
    Ok(TsujiRestitution {
        alpha,
        e,
        clip_tensile,
        json,
    })
}

impl super::Outcome for TsujiRestitution {}

impl fmt::Display for TsujiRestitution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (alpha, e, clip) = (self.alpha, self.e, self.clip_tensile);
        if self.json {
            return writeln!(
                f,
                "{}",
                serde_json::json!({ "alpha": alpha, "e": e, "clip_tensile": clip, "mass_convention": "effective mass m* = m_a m_b/(m_a+m_b)" })
            );
        }
        writeln!(
            f,
            "alpha = {alpha:.6}  e = {e:.6}  (Tsuji damping with the effective mass m*; clip_tensile = {clip})"
        )
    }
}
