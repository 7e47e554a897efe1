//! The refusal of a file a user gives (a setup, a study, a design): it could not be read,
//! it is not valid TOML of the expected shape, or a key's value is not allowed. Each
//! message names the file, and the key and value where there is one. The errors of the
//! files' own types wrap this one (`SetupError::File`, `StudyError::File`,
//! `DesignError::File`), so the three read and report alike.

use std::path::{Path, PathBuf};

/// A user's file refused: which file, which key, which value, and why.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("{path}: cannot read {kind} file: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the file is (`setup`, `study`, `design`).
        kind: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key, a missing key or a value of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the key and the line).
        message: String,
    },
    /// A key whose value is not allowed.
    #[error("{path}: key `{key}` = {value}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted key, e.g. `material[2].youngs_modulus`.
        key: String,
        /// The bad value as written.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl FileError {
    /// A key of `path` whose value is not allowed.
    pub fn invalid(
        path: &Path,
        key: impl Into<String>,
        value: impl Into<String>,
        reason: impl Into<String>,
    ) -> FileError {
        FileError::Invalid {
            path: path.to_path_buf(),
            key: key.into(),
            value: value.into(),
            reason: reason.into(),
        }
    }
}

/// Reads the text of the `kind` file at `path`.
pub fn read_text(path: &Path, kind: &'static str) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|source| FileError::Io {
        path: path.to_path_buf(),
        kind,
        source,
    })
}

/// Parses TOML `text` (of the file at `path`) into `T`; the parser's message names the
/// key and the line.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| FileError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Spec {
        #[allow(dead_code)]
        a: f64,
    }

    #[test]
    fn every_refusal_names_the_file_and_the_key_or_line() {
        let p = Path::new("dir/s.toml");
        let e = read_text(Path::new("/nonexistent/s.toml"), "study").unwrap_err();
        assert!(e
            .to_string()
            .starts_with("/nonexistent/s.toml: cannot read study file: "));
        let e = parse_toml::<Spec>("a = 1.0\nb = 2\n", p).unwrap_err();
        let text = e.to_string();
        assert!(
            text.starts_with("dir/s.toml: ") && text.contains('b') && text.contains("line 2"),
            "{text}"
        );
        let e = FileError::invalid(p, "chain.beads", "0", "must be at least 2");
        assert_eq!(
            e.to_string(),
            "dir/s.toml: key `chain.beads` = 0: must be at least 2"
        );
    }
}
