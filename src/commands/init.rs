//! `beadfit init FOLDER --setup SETUP.toml --out CAMPAIGN.toml`: a campaign file written
//! from a folder of recordings, to be read and completed before `beadfit calibrate`.
//!
//! Each entry of `FOLDER` that is a recording becomes a `[[recording]]`: a `.cine` file,
//! a folder holding frame files (PNG/TIFF), or a traces file (`.csv`). Its interface is
//! read from its name where the name carries it (`interface_07`, `interface-7`,
//! `Interface07`, `if_07`: the digits after the word), else written as 0 with a note (the
//! campaign is refused until it is set). A `.cine` file's header gives its rate, first
//! image and exposure, written as a comment (the file itself is the authority when it is
//! measured); a folder's `recording.toml` likewise. The parameters are the chain's bead
//! material's modulus (a lognormal prior about the setup's value, sigma 1) and its Tsuji
//! alpha (uniform), and the protocol's priors a normal speed about the setup's striker
//! speed (sd 10 %) and the trigger threshold as a placeholder (a string, which `calibrate`
//! refuses) the lab replaces by its own number. Every path is written relative to the
//! campaign file, as a TOML string.

use std::fmt;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::setup::Setup;

/// What `init` wrote.
#[derive(Debug)]
pub struct Initialized {
    /// The campaign file.
    pub out: PathBuf,
    /// Recordings found.
    pub recordings: usize,
    /// Recordings whose interface the name did not give.
    pub unnamed: Vec<String>,
}

impl super::Outcome for Initialized {
    fn warnings(&self) -> Vec<String> {
        self.unnamed
            .iter()
            .map(|n| format!("{n}: no interface in its name; set `interface` in the campaign file"))
            .collect()
    }
}

impl fmt::Display for Initialized {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "wrote {}: {} recordings; read it, set the trigger threshold and the priors, then `beadfit calibrate {} --out DIR`",
            self.out.display(),
            self.recordings,
            self.out.display()
        )
    }
}

/// The interface a recording's name gives (module docs), if any.
pub fn interface_of(name: &str) -> Option<usize> {
    let lower = name.to_ascii_lowercase();
    for word in ["interface", "if"] {
        let mut from = 0;
        while let Some(at) = lower[from..].find(word) {
            let start = from + at;
            let before_ok = start == 0 || !lower.as_bytes()[start - 1].is_ascii_alphabetic();
            let rest = lower[start + word.len()..].trim_start_matches(['_', '-', ' ']);
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            if before_ok && !digits.is_empty() {
                return digits.parse().ok();
            }
            from = start + word.len();
        }
    }
    None
}

/// A recording entry found in the folder: its path and what it is.
enum Found {
    Cine(PathBuf),
    Frames(PathBuf),
    Traces(PathBuf),
}

fn found_in(folder: &Path) -> Result<Vec<Found>> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(folder)
        .with_context(|| format!("listing {}", folder.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()
        .with_context(|| format!("listing {}", folder.display()))?;
    entries.sort();
    let mut out = Vec::new();
    for p in entries {
        if crate::measure::recording::is_cine(&p) {
            out.push(Found::Cine(p));
        } else if p.is_dir() {
            let frames = crate::measure::frames::list_frame_files(&p).unwrap_or_default();
            if !frames.is_empty() {
                out.push(Found::Frames(p));
            }
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv"))
            && std::fs::read_to_string(&p)
                .map(|t| {
                    t.lines()
                        .find(|l| !l.trim().is_empty() && !l.starts_with('#'))
                        .is_some_and(|h| h.starts_with("time_s,"))
                })
                .unwrap_or(false)
        {
            out.push(Found::Traces(p));
        }
    }
    Ok(out)
}

/// `text` as a TOML string (quotes and backslashes escaped).
fn quoted(text: &str) -> String {
    toml::Value::String(text.to_string()).to_string()
}

/// `path` relative to `base` where it lies under it (else as given).
fn relative(path: &Path, base: &Path) -> String {
    let abs = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
    let (p, b) = (abs(path), abs(base));
    match p.strip_prefix(&b) {
        Ok(r) => r.display().to_string(),
        Err(_) => {
            // Up from `base` to a common ancestor.
            let mut up = PathBuf::new();
            let mut anc = b.as_path();
            loop {
                if let Ok(r) = p.strip_prefix(anc) {
                    return up.join(r).display().to_string();
                }
                match anc.parent() {
                    Some(a) => {
                        up.push("..");
                        anc = a;
                    }
                    None => return p.display().to_string(),
                }
            }
        }
    }
}

/// Writes the campaign template for the recordings in `folder` and the setup at `setup`
/// to `out` (module docs); refuses to replace an existing file.
///
/// # Errors
/// A folder that cannot be listed or holds no recording, a setup that does not read, an
/// existing `out`, or a failed write.
pub fn run(folder: &Path, setup: &Path, out: &Path) -> Result<Initialized> {
    if out.exists() {
        bail!(
            "{} exists: init does not replace a campaign file",
            out.display()
        );
    }
    let s = Setup::from_path(setup)?;
    let found = found_in(folder)?;
    if found.is_empty() {
        bail!(
            "{}: no recording in it (a .cine file, a folder of PNG/TIFF frames, or a traces .csv)",
            folder.display()
        );
    }
    let base = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let spec = s.spec();
    let material = &spec.chain.material;
    let modulus = spec
        .materials
        .iter()
        .find(|m| &m.name == material)
        .map_or(1e9, |m| m.youngs_modulus);
    let name = folder
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .filter(|n| !n.is_empty())
        .unwrap_or_else(|| "campaign".into());
    let name: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# Written by `beadfit init {}`: read every line before calibrating.",
        folder.display()
    );
    let _ = writeln!(t, "name = {}", quoted(&name));
    let _ = writeln!(t, "setup = {}", quoted(&relative(setup, base)));
    let _ = writeln!(
        t,
        "# exclude = [\"a recording's name\"]   # left out of inference\n"
    );
    let mut unnamed = Vec::new();
    for f in &found {
        let (path, kind) = match f {
            Found::Cine(p) => (p, "cine"),
            Found::Frames(p) => (p, "frames"),
            Found::Traces(p) => (p, "traces"),
        };
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = writeln!(t, "[[recording]]");
        let _ = writeln!(t, "path = {}", quoted(&relative(path, base)));
        match interface_of(&stem) {
            Some(i) => {
                let _ = writeln!(t, "interface = {i}");
            }
            None => {
                unnamed.push(stem.clone());
                let _ = writeln!(
                    t,
                    "interface = 0   # not in the name: set it (beads n and n + 1 filmed)"
                );
            }
        }
        match f {
            Found::Cine(p) => {
                match crate::measure::cine::CineFile::open(p) {
                    Ok(c) => {
                        let h = c.header();
                        let _ = writeln!(
                        t,
                        "# {kind}: header rate {} frames/s, first image {}, {} images, exposure {}",
                        h.frame_rate_hz,
                        h.first_image_no,
                        h.image_count,
                        h.exposure.map_or("not stated".to_string(), |(e, from)| format!("{e:e} s ({from})"))
                    );
                    }
                    Err(e) => {
                        let _ = writeln!(t, "# {kind}: the header does not read: {e}");
                    }
                }
            }
            Found::Frames(p) => {
                let toml = p.join(crate::measure::recording::RECORDING_TOML);
                if toml.is_file() {
                    let _ = writeln!(t, "# {kind}: timing from {}", relative(&toml, base));
                } else {
                    let _ = writeln!(
                        t,
                        "# {kind}, no recording.toml: the default 111,111 frames/s, trigger frame 0, instantaneous exposure"
                    );
                    let _ = writeln!(
                        t,
                        "# frame_rate = 111111.0\n# trigger_frame = 0\n# exposure_s = 4.5e-6"
                    );
                }
            }
            Found::Traces(_) => {
                let _ = writeln!(t, "# {kind}: measured already");
            }
        }
        let _ = writeln!(t, "# speed = 1.3      # the strike's measured speed, m/s, with ...\n# speed_sd = 0.01  # ... its sd\n");
    }
    let v = spec.striker.velocity;
    let _ = writeln!(
        t,
        "[[parameter]]\ntarget = \"material.{material}.youngs_modulus\"\nbounds = [{:e}, {:e}]\nprior = {{ distribution = \"lognormal\", median = {modulus:e}, sigma = 1.0 }}\n",
        modulus / 50.0,
        modulus * 50.0
    );
    let _ = writeln!(
        t,
        "[[parameter]]\ntarget = \"damping.{material}.{material}.alpha\"\nbounds = [0.0, 1.0]\nprior = {{ distribution = \"uniform\" }}\n"
    );
    let _ = writeln!(
        t,
        "[recordings]\n# Each strike's speed, m/s: the spread of your strikes.\nvelocity = {{ distribution = \"normal\", mean = {v:?}, sd = {:?} }}\n# The rig's trigger threshold on the sensor's reading, N, as the lab knows it\n# (docs/model.md, \"The experiment's protocol\"), with its sd: calibrate refuses the\n# placeholder until it is replaced, e.g. by\n# trigger_force = {{ distribution = \"truncated_normal\", mean = 5.0, sd = 0.5, lower = 0.0 }}\ntrigger_force = \"SET: the lab's threshold, N\"",
        0.1 * v
    );
    crate::output::write_file_atomic(out, t.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(Initialized {
        out: out.to_path_buf(),
        recordings: found.len(),
        unnamed,
    })
}

#[cfg(test)]
mod tests {
    use super::interface_of;

    #[test]
    fn an_interface_is_read_from_the_digits_after_the_word() {
        assert_eq!(interface_of("interface_07"), Some(7));
        assert_eq!(interface_of("rec_03_Interface-12"), Some(12));
        assert_eq!(interface_of("shot4_if_09"), Some(9));
        assert_eq!(interface_of("interface07b"), Some(7));
        // No word, or a word inside another ("gif"), or no digits after it.
        assert_eq!(interface_of("rec_03"), None);
        assert_eq!(interface_of("gif_07"), None);
        assert_eq!(interface_of("interface_x"), None);
    }
}
