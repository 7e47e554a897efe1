//! The figure module's error type.

use std::path::PathBuf;

/// Why a figure could not be written. Every variant names the figure's path.
///
/// Data problems that a figure can show are not errors: non-finite values are skipped,
/// constant data get a widened range, and a figure without any finite data is drawn as
/// an empty, labelled plot that says "no data". Errors are for inputs whose shape is
/// inconsistent (so the caller has a bug) and for failures to write the file.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Two arrays that must be parallel have different lengths.
    #[error("figure {path}: {what} has {found} values, expected {expected}", path = .path.display())]
    LengthMismatch {
        /// The figure being drawn.
        path: PathBuf,
        /// Which array is wrong, e.g. `trace "n = 2" model`.
        what: String,
        /// Length it should have.
        expected: usize,
        /// Length it has.
        found: usize,
    },
    /// A scalar argument that must be finite is not.
    #[error("figure {path}: {name} must be finite, got {value}", path = .path.display())]
    NonFinite {
        /// The figure being drawn.
        path: PathBuf,
        /// The argument's name.
        name: &'static str,
        /// The value passed.
        value: f64,
    },
    /// More parameters than a corner or trace plot can show legibly.
    #[error("figure {path}: {count} parameters are too many for one figure (at most {max})", path = .path.display())]
    TooManyPanels {
        /// The figure being drawn.
        path: PathBuf,
        /// Parameters passed.
        count: usize,
        /// Most parameters the figure accepts.
        max: usize,
    },
    /// plotters failed while drawing (for example a layout that does not fit).
    #[error("figure {path}: drawing failed: {message}", path = .path.display())]
    Draw {
        /// The figure being drawn.
        path: PathBuf,
        /// plotters' description of the failure.
        message: String,
    },
    /// Writing the SVG file (or renaming it into place) failed.
    #[error("figure {path}: cannot write file", path = .path.display())]
    Io {
        /// The figure being written.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
}
