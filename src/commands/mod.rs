//! One function per `beadfit` command. The binary (src/main.rs) parses the arguments,
//! calls the function, prints the outcome's `Display` on standard output and its
//! warnings on standard error, and maps an error to the exit code; every rule and message
//! lives here, so that the Python bindings, which call the same functions, cannot
//! disagree with the command line.

pub mod bench;
pub mod calibrate;
pub mod checks;
pub mod compare;
pub mod design;
pub mod fit;
pub mod init;
pub mod measure;
pub mod observe;
pub mod restitution;
pub mod sample;
pub mod sbc;
pub mod simulate;
pub mod study;
pub mod sweep;
pub mod synth;

/// What a command reports: a summary for standard output (its `Display`) and warnings
/// for standard error (each printed as `warning: {line}`).
pub trait Outcome: std::fmt::Display {
    /// The warnings, one line each, without the `warning: ` prefix.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
}

/// A list of contacts for a message: `1-46` for a long run, `[47]` for a few.
pub fn contact_list(c: &[usize]) -> String {
    if c.len() > 3 {
        format!("{}-{}", c[0], c[c.len() - 1])
    } else {
        format!("{c:?}")
    }
}

/// The `[camera]`, `[extraction]` and `[reduce]` tables of a `--settings` file (for
/// `synth` and `observe`); every table optional.
#[derive(serde::Deserialize, Default, Debug, Clone)]
#[serde(default, deny_unknown_fields)]
pub struct SettingsFile {
    /// The virtual camera (`synth` only).
    pub camera: crate::measure::CameraSettings,
    /// How edges are located (`synth` only).
    pub extraction: crate::measure::ExtractionSettings,
    /// The data reduction.
    pub reduce: crate::reduce::ReduceSettings,
}

impl SettingsFile {
    /// Reads a settings file; `None` gives every default.
    pub fn read(path: Option<&std::path::Path>) -> anyhow::Result<SettingsFile> {
        use anyhow::Context;
        match path {
            None => Ok(SettingsFile::default()),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("{}", p.display()))
            }
        }
    }
}
