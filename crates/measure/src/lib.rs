//! # beadfit-measure: frames to traces to observations
//!
//! The measurement layer, in the order data flow through it:
//! - [`frame`], [`displacement`], [`pixel`]: the types every part shares (a frame, the two
//!   beads' displacement traces) and the pixel response;
//! - [`frames`]: reads a folder of PNG/TIFF frames (8/16-bit grey);
//! - [`cine`]: reads Phantom .cine recordings (8/16-bit and packed 10/12-bit grey);
//! - [`recording`]: frame times from a recording's own frame numbers, trigger and stamps,
//!   with dropped frames as gaps;
//! - [`edge`]: the bead edges in each frame, hence the two beads' displacement traces
//!   (paper eqs. 1-2);
//! - [`camera`]: the virtual Phantom v7.1 that renders such frames from a simulated motion;
//! - [`smooth`]: Savitzky-Golay smoothing and derivatives of traces;
//! - [`reduce`]: traces to observations with sigmas, through the shared observation
//!   operator ([`beadfit_core::observe`]);
//! - [`synth`]: a virtual experiment (simulate, film, extract, reduce).
//!
//! It builds on `beadfit-core` (data files, the observation operator) and `beadfit-model`
//! (the setup and the forward model); nothing here imports inference or reports.
//!
//! Measurement: from high-speed-camera frames of one bead-bead contact to bead
//! displacement traces (seed paper, "Digital Image Processing", eqs. 1-2), and the
//! virtual camera that produces such frames from simulated traces.
//!
//! The module is built so that simulated and measured data go through the same
//! extraction code (docs/model.md, "Observables"): [`camera`] renders the frames a
//! Phantom v7.1 would have recorded of a simulated motion, [`edge`] turns frames
//! (rendered or read from disk by [`frames`]) back into displacement traces.
//! [`cine`] reads Phantom `.cine` files; [`recording`] times a recording's frames
//! from its own numbering (file-name numbers, or the cine file's stamps) and keeps
//! its missing frames as gaps.
//!
//! # Frame geometry (shared by all submodules)
//! - A frame is `width x height` pixels, row-major, row 0 at the top, column 0 at
//!   the left. Image `+x` (to the right) is the chain direction toward the wall,
//!   so displacements are positive to the right.
//! - Positions inside a frame are measured in pixels from the frame's left edge:
//!   pixel column `i` covers `[i, i + 1)` and its centre is at `i + 0.5`.
//! - Bead n (left) shows its right edge, bead n+1 (right) its left edge; between
//!   them is the bright gap. The gap's left boundary is the *rising* edge
//!   (`x_r`, bead n), its right boundary the *falling* edge (`x_f`, bead n+1).
//! - Intensities in camera settings are grey levels of the 8-bit scale (0..255)
//!   whatever the bit depth: a 16-bit frame stores the same signal times 257.
//!
//! # Pixel response (used by the renderer and by the edge-model fit)
//! The recorded value of a pixel is the scene blurred by a Gaussian point-spread
//! function (standard deviation `sigma`) and integrated over the pixel's square
//! area. For a straight edge this reduces to [`edge_fraction`] ([`pixel`]), the share of
//! a pixel's blurred aperture beyond the edge, in closed form with `erf`.

#![warn(missing_docs)]

pub mod camera;
pub mod cine;
pub mod displacement;
pub mod edge;
pub mod fit_point;
pub mod frame;
pub mod frames;
pub mod pixel;
pub mod recording;
pub mod reduce;
pub mod smooth;
pub mod synth;

pub use camera::{
    render_frame, render_sequence, Camera, CameraError, CameraSettings, InterfaceGeometry,
    Recording,
};
pub use edge::{
    extract_displacements, extract_displacements_counted, track_edges, EdgeError, EdgeFitCount,
    EdgeKind, EdgeTracks, ExtractionMethod, ExtractionSettings, FitFailure, IntensityLevels,
    Interpolant, RowEdges, RowSelection,
};
pub use frames::{
    read_frames, read_frames_with_paths, write_frames, FrameFileFormat, FrameIoError,
};

pub use displacement::{DisplacementTraces, TraceError};
pub use frame::{BitDepth, Frame, FrameError};
pub use pixel::{
    edge_fraction, edge_fraction_derivatives, edge_fraction_with_derivatives, norm_cdf, norm_pdf,
};

use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of [`extract_displacements_from_folder`]: reading the frames, or
/// extracting edges from them (then naming the frame file concerned).
#[derive(Debug, Error)]
pub enum MeasureError {
    /// The frames could not be read.
    #[error(transparent)]
    Frames(#[from] FrameIoError),
    /// Edge extraction failed; `path` is the frame file concerned (or the folder
    /// when the error concerns no single frame).
    #[error("{}: {source}", path.display())]
    Edge {
        /// The frame file, or the folder.
        path: PathBuf,
        /// The extraction error.
        #[source]
        source: EdgeError,
    },
}

/// Reads a folder of frames ([`frames::read_frames`]) and extracts the two beads'
/// displacement traces from them ([`edge::extract_displacements`], eqs. 1-2).
pub fn extract_displacements_from_folder(
    dir: &Path,
    settings: &ExtractionSettings,
) -> Result<DisplacementTraces, MeasureError> {
    let (paths, frames) = read_frames_with_paths(dir)?;
    extract_displacements(&frames, settings).map_err(|source| {
        let path = source
            .frame()
            .and_then(|k| paths.get(k))
            .cloned()
            .unwrap_or_else(|| dir.to_path_buf());
        MeasureError::Edge { path, source }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_with_a_frame_without_edges_should_name_that_frame_file() {
        use rand::SeedableRng;
        let camera =
            Camera::new(CameraSettings::default(), InterfaceGeometry::default()).expect("camera");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let lit = camera.render_frame(0.0, 0.0, &mut rng).expect("frame");
        // The lamp went out: a uniformly dark frame has no edges at all.
        let dark = Frame::new(64, 64, BitDepth::Eight, vec![10; 64 * 64]).expect("frame");
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("run");
        write_frames(&dir, &[lit.clone(), lit, dark], FrameFileFormat::Png).expect("write");
        let err = extract_displacements_from_folder(&dir, &ExtractionSettings::default())
            .expect_err("no edges");
        match &err {
            MeasureError::Edge {
                path,
                source:
                    EdgeError::EdgeNotFound {
                        frame: 2, row: 0, ..
                    },
            } => assert_eq!(path, &dir.join("frame_00002.png")),
            other => panic!("expected EdgeNotFound in frame 2, got {other:?}"),
        }
        assert!(err.to_string().contains("frame_00002.png"), "{err}");
        let missing = extract_displacements_from_folder(
            &tmp.path().join("none"),
            &ExtractionSettings::default(),
        );
        assert!(matches!(
            missing,
            Err(MeasureError::Frames(FrameIoError::MissingFolder { .. }))
        ));
    }
}
