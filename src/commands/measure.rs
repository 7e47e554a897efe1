//! `beadfit measure FRAMES --interface N --out TRACES.csv`: one recording's frames (a
//! folder of images or a .cine file) to the two filmed beads' displacement traces.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::measure::recording::{Measured, Reference, TimingOptions};
use crate::measure::ExtractionMethod;

/// What `measure` is asked for.
#[derive(Debug, Clone)]
pub struct MeasureRequest {
    /// A folder of frames or a .cine file.
    pub frames: PathBuf,
    /// The filmed interface: beads `interface` and `interface + 1`, numbered from 1.
    pub interface: usize,
    /// The traces file to write (its metadata beside it).
    pub out: PathBuf,
    /// How edges are located.
    pub method: ExtractionMethod,
    /// Frame rate and trigger frame where the recording does not carry them.
    pub timing: TimingOptions,
    /// The size of a pixel in the bead plane, m.
    pub pixel_size: f64,
    /// Which frames make the reference of the displacements.
    pub reference: Reference,
}

/// What `measure` wrote.
#[derive(Debug)]
pub struct MeasuredFiles {
    /// The request.
    pub request: MeasureRequest,
    /// The metadata file written beside the traces.
    pub metadata_path: PathBuf,
    /// The measured recording.
    pub measured: Measured,
}

/// Measures the recording and writes its traces and metadata.
pub fn run(r: &MeasureRequest) -> Result<MeasuredFiles> {
    anyhow::ensure!(
        r.interface >= 1,
        "--interface {}: interfaces are numbered from 1",
        r.interface
    );
    let settings = crate::measure::ExtractionSettings {
        method: r.method,
        pixel_size_m: r.pixel_size,
        ..Default::default()
    };
    let m = crate::measure::recording::measure_recording_with(
        &r.frames,
        r.timing,
        &settings,
        r.reference,
    )?;
    let traces = m.to_traces(r.interface, usize::MAX)?;
    let side = crate::measure::recording::metadata_path(&r.out);
    crate::output::write_json_atomic(&side, &m.metadata)?;
    crate::dataset::write_traces(&r.out, &traces)?;
    Ok(MeasuredFiles {
        request: r.clone(),
        metadata_path: side,
        measured: m,
    })
}

fn frames_of(p: &Path) -> String {
    p.display().to_string()
}

impl super::Outcome for MeasuredFiles {
    fn warnings(&self) -> Vec<String> {
        let md = &self.measured.metadata;
        let frames = frames_of(&self.request.frames);
        let mut w = Vec::new();
        if !md.gaps.is_empty() {
            let list: Vec<String> = md
                .gaps
                .iter()
                .map(|g| format!("{} (t = {:e} s)", g.index, g.time_s))
                .collect();
            w.push(format!(
                "{} frame(s) missing from {frames}: {}; traces.csv has empty cells there",
                list.len(),
                list.join(", ")
            ));
        }
        if let Some(g) = md.edges_lost {
            w.push(format!(
                "an edge is lost from frame {} (t = {:e} s) of {frames} on (a bead left the view?): the traces end at the frame before",
                g.index, g.time_s
            ));
        }
        let count = md.edge_fit;
        if count.fit_fallbacks > 0 {
            w.push(format!(
                "the edge fit failed in {} of {} rows of {frames} ({:.2} %), which kept their half-intensity crossings (pixel-phase error up to about 0.04 px); check the frames there or use --method half-intensity throughout",
                count.fit_fallbacks,
                count.rows_located,
                100.0 * count.fit_fallbacks as f64 / count.rows_located.max(1) as f64
            ));
        }
        w
    }
}

impl fmt::Display for MeasuredFiles {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let m = &self.measured;
        let n = self.request.interface;
        writeln!(
            f,
            "wrote {} and {} ({} frames, {:.6} frames/s, first frame at {:e} s from the trigger, reference the mean of the first {} frame(s), beads {} and {})",
            self.request.out.display(),
            self.metadata_path.display(),
            m.index.len(),
            m.metadata.frame_rate_hz,
            m.metadata.first_frame_time_s,
            m.metadata.reference_frames,
            n,
            n + 1
        )
    }
}
