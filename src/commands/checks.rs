//! The checks a lab looks at before it trusts a campaign's recordings (`beadfit
//! calibrate`'s last stage): per recording, the located edges drawn on a frame at rest
//! and on the frame of peak compression, and a flag table of everything that says a
//! recording should not be trusted as it is, each with its reason.
//!
//! Flags, per recording (thresholds are the named constants):
//! - **edge fit**: more than [`FALLBACK_FRACTION`] of its rows fell back from the edge fit
//!   to the half-intensity crossing (the profile did not fit an edge: blur, a bead out of
//!   focus, glare);
//! - **saturated / dark frames**: frames with more than [`SATURATED_FRACTION`] of their
//!   pixels at the sensor's full scale (a `.cine` file's `RealBPP` bits; for frame files
//!   their bit depth, so a 12-bit camera's frames exported as 16-bit images are not
//!   checked for saturation), or whose mean brightness departs from the first
//!   frame's by more than [`BRIGHTNESS_CHANGE`] (a lamp's flicker, a shadow, a frame
//!   lost to the camera);
//! - **dropped frames**: gaps in its frame numbers; **traces end early**: an edge lost
//!   (the striker leaving the view is expected on interface 1 only);
//! - **pulses left out**: what the second reduction left out of this recording, and why;
//! - **Pareto k**: its PSIS leave-one-out shape above [`PARETO_K`] (its estimate is
//!   unreliable: the recording pulls the posterior on its own);
//! - **predictive checks**: the recording's posterior predictive check fails (its
//!   discrepancy's p-value below the level divided by the number of recordings, as
//!   posterior.json's `ppc.recordings` flags it), with its observations whose own p-value
//!   is below the level;
//! - **speed**: its fitted striker speed more than [`SPEED_SIGMAS`] robust sds (1.4826
//!   times the median absolute deviation) from the campaign's median.
//!
//! Written into the report's folder: `checks.md` (the table and the figures), `checks.csv`
//! (recording, flag, detail), `checks/<recording>_rest.png` and `_peak.png` (the frame
//! scaled 4x, bead n's located right edge red, bead n+1's left edge blue, one mark per
//! row the edges are located in).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::campaign::{Campaign, CampaignRecording, RecordingKind};
use crate::measure::frame::Frame;

/// Share of located rows that fell back from the edge fit above which a recording is
/// flagged.
pub const FALLBACK_FRACTION: f64 = 0.01;
/// Share of a frame's pixels at full scale above which the frame counts as saturated.
pub const SATURATED_FRACTION: f64 = 0.001;
/// Relative change of a frame's mean brightness from the first frame's above which the
/// frame counts as too dark or too bright.
pub const BRIGHTNESS_CHANGE: f64 = 0.2;
/// PSIS-LOO Pareto shape above which a recording is flagged (Vehtari et al. 2017).
pub const PARETO_K: f64 = 0.7;
/// Robust sds of the campaign's speeds beyond which a strike's speed is flagged.
pub const SPEED_SIGMAS: f64 = 3.5;
/// Magnification of the overlay images.
const SCALE: u32 = 4;

/// One flag of one recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Flag {
    /// The recording.
    pub recording: String,
    /// What (`edge fit`, `saturated frames`, ...).
    pub flag: String,
    /// Why, with the numbers.
    pub detail: String,
}

/// What a recording left out of the second reduction, one line each (by recording).
pub type LeftOut = Vec<(String, String)>;

/// The lines of `reduced` that concern a recording, for [`write`]'s flags.
pub fn left_out(reduced: &crate::reduce::Reduced) -> LeftOut {
    let mut out = Vec::new();
    for c in &reduced.cut {
        if let Some(r) = &c.recording {
            out.push((r.clone(), format!("contact {}: {}", c.contact, c.why)));
        }
    }
    for u in &reduced.unstable {
        if let Some(r) = &u.recording {
            out.push((
                r.clone(),
                format!(
                    "{} {}: the noise moved it in {:.0} % of the bootstrap replicas",
                    u.kind.as_str(),
                    u.index,
                    100.0 * u.fraction
                ),
            ));
        }
    }
    for (r, why) in &reduced.unmodelled {
        out.push((r.clone(), format!("the whole recording: {why}")));
    }
    for i in &reduced.incomplete {
        if let Some(r) = &i.recording {
            out.push((
                r.clone(),
                format!(
                    "rows {}..{} of {} used (samples missing)",
                    i.rows.start, i.rows.end, i.len
                ),
            ));
        }
    }
    out
}

/// A recording's frames with their indices (file-name numbers or cine image numbers), and
/// the sensor's full scale: a cine file's `RealBPP` bits where it states them (a 12-bit
/// Phantom's frames are stored in 16-bit words), else the frames' bit depth.
fn frames_of(r: &CampaignRecording) -> Result<(Vec<(i64, Frame)>, u16)> {
    let full_of = |f: &[(i64, Frame)]| {
        f.first()
            .map_or(u16::MAX, |(_, f)| f.bit_depth().max_value())
    };
    match r.kind {
        RecordingKind::Frames => {
            let (frames, _) = crate::measure::recording::read_indexed_frames(&r.path, r.timing)?;
            let frames: Vec<(i64, Frame)> = frames.into_iter().map(|(i, _, f)| (i, f)).collect();
            let full = full_of(&frames);
            Ok((frames, full))
        }
        RecordingKind::Cine => {
            let mut c = crate::measure::cine::CineFile::open(&r.path)?;
            let frames = c.read_frames()?;
            let times = crate::measure::recording::cine_frame_times(&c)?;
            let frames: Vec<(i64, Frame)> = times.index.into_iter().zip(frames).collect();
            let full = match c.header().real_bpp {
                Some(b @ 1..=15) => (1u16 << b) - 1,
                _ => full_of(&frames),
            };
            Ok((frames, full))
        }
        RecordingKind::Traces => Ok((Vec::new(), u16::MAX)),
    }
}

/// The frame drawn 4x, its grey scaled to its own brightest pixel, with `edges` (rising
/// red, falling blue) at each of `rows`.
fn overlay(
    frame: &Frame,
    rows: &[usize],
    edges: &[crate::measure::edge::RowEdges],
) -> image::RgbImage {
    let (w, h) = (frame.width() as u32, frame.height() as u32);
    let full = f64::from(frame.data().iter().copied().max().unwrap_or(1).max(1));
    let mut img = image::RgbImage::new(w * SCALE, h * SCALE);
    for y in 0..h {
        for x in 0..w {
            let v = frame.get(x as usize, y as usize).unwrap_or(0);
            let g = (f64::from(v) / full * 255.0).round().clamp(0.0, 255.0) as u8;
            for dy in 0..SCALE {
                for dx in 0..SCALE {
                    img.put_pixel(x * SCALE + dx, y * SCALE + dy, image::Rgb([g, g, g]));
                }
            }
        }
    }
    for (&row, e) in rows.iter().zip(edges) {
        for (x, colour) in [(e.rising, [230, 30, 30]), (e.falling, [40, 90, 240])] {
            let px = (x * f64::from(SCALE)).round();
            if !(px >= 0.0 && px < f64::from(w * SCALE)) {
                continue;
            }
            // Two pixels wide, so that a mark shows at the report's size.
            for x in [px as u32, (px as u32 + 1).min(w * SCALE - 1)] {
                for dy in 0..SCALE {
                    img.put_pixel(x, row as u32 * SCALE + dy, image::Rgb(colour));
                }
            }
        }
    }
    img
}

/// Writes `img` as PNG to `path` atomically.
fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .with_context(|| format!("encoding {}", path.display()))?;
    crate::output::write_file_atomic(path, &bytes)
        .with_context(|| format!("writing {}", path.display()))
}

/// The frame checks and the overlays of one filmed recording: its flags, and the
/// overlay files (relative to `report`) written.
fn frame_checks(
    c: &Campaign,
    r: &CampaignRecording,
    traces: &Path,
    report: &Path,
    flags: &mut Vec<Flag>,
) -> Result<Vec<String>> {
    let (frames, full) = frames_of(r)?;
    let Some((_, first)) = frames.first() else {
        return Ok(Vec::new());
    };
    let mean = |f: &Frame| {
        f.data().iter().map(|&v| f64::from(v)).sum::<f64>() / f.data().len().max(1) as f64
    };
    let base = mean(first);
    let (mut saturated, mut off) = (Vec::new(), Vec::new());
    for (i, f) in &frames {
        let at_full = f.data().iter().filter(|&&v| v >= full).count() as f64;
        if at_full > SATURATED_FRACTION * f.data().len() as f64 {
            saturated.push(*i);
        }
        if base > 0.0 && ((mean(f) - base) / base).abs() > BRIGHTNESS_CHANGE {
            off.push(*i);
        }
    }
    let list = |v: &[i64]| {
        let shown: Vec<String> = v.iter().take(5).map(i64::to_string).collect();
        format!(
            "{}{}",
            shown.join(", "),
            if v.len() > 5 { ", ..." } else { "" }
        )
    };
    let flag = |flags: &mut Vec<Flag>, what: &str, detail: String| {
        flags.push(Flag {
            recording: r.name.clone(),
            flag: what.into(),
            detail,
        })
    };
    if !saturated.is_empty() {
        flag(
            flags,
            "saturated frames",
            format!(
                "{} of {} frames have more than {:.1} % of their pixels at full scale (frames {})",
                saturated.len(),
                frames.len(),
                100.0 * SATURATED_FRACTION,
                list(&saturated)
            ),
        );
    }
    if !off.is_empty() {
        flag(
            flags,
            "dark or bright frames",
            format!(
                "{} of {} frames differ from the first frame's mean brightness by more than {:.0} % (frames {})",
                off.len(),
                frames.len(),
                100.0 * BRIGHTNESS_CHANGE,
                list(&off)
            ),
        );
    }
    // The overlays: the first frame (at rest) and the frame of peak compression.
    let t = crate::dataset::read_traces(traces, c.setup.n_beads())?;
    let (a, b) = (t.bead(r.interface), t.bead(r.interface + 1));
    let peak_row = match (a, b) {
        (Some(a), Some(b)) => a
            .iter()
            .zip(b)
            .enumerate()
            .filter_map(|(k, (x, y))| Some((k, (*x)? - (*y)?)))
            .max_by(|p, q| p.1.total_cmp(&q.1))
            .map(|(k, _)| k),
        _ => None,
    };
    let first_index = frames[0].0;
    let peak = peak_row.and_then(|k| frames.iter().find(|(i, _)| *i == first_index + k as i64));
    let mut written = Vec::new();
    let settings = crate::measure::ExtractionSettings {
        method: c.spec.measure.method,
        pixel_size_m: c.spec.measure.pixel_size,
        ..Default::default()
    };
    let shown: Vec<(&str, &(i64, Frame))> = std::iter::once(("rest", &frames[0]))
        .chain(peak.map(|p| ("peak", p)))
        .collect();
    let sequence: Vec<Frame> = shown.iter().map(|(_, (_, f))| f.clone()).collect();
    match crate::measure::edge::track_edges(&sequence, &settings) {
        Ok(tracks) => {
            for ((what, (index, f)), edges) in shown.iter().zip(&tracks.edges) {
                let rel = format!("checks/{}_{what}.png", r.name);
                write_png(&report.join(&rel), &overlay(f, &tracks.rows, edges))?;
                written.push(format!("{rel} (frame {index})"));
            }
        }
        Err(e) => flag(flags, "edges", format!("not located for the overlay: {e}")),
    }
    Ok(written)
}

/// Writes the checks of the campaign `c` run in `dir` into `report` (module docs);
/// returns the flags.
///
/// # Errors
/// A file of an earlier stage that does not read, or a failed write.
pub fn write(c: &Campaign, dir: &Path, report: &Path, study_name: &str) -> Result<Vec<Flag>> {
    let mut flags = Vec::new();
    let mut overlays: Vec<(String, Vec<String>)> = Vec::new();
    std::fs::create_dir_all(report.join("checks"))?;
    let read_json = |p: &Path| -> Result<serde_json::Value> {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("reading {}", p.display()))
    };
    for r in &c.recordings {
        let traces = dir
            .join("measure")
            .join(&r.name)
            .join(format!("{}.csv", r.name));
        let side = crate::measure::recording::metadata_path(&traces);
        if side.is_file() {
            let m = read_json(&side)?;
            let located = m["edge_fit"]["rows_located"].as_f64().unwrap_or(0.0);
            let fallbacks = m["edge_fit"]["fit_fallbacks"].as_f64().unwrap_or(0.0);
            if located > 0.0 && fallbacks > FALLBACK_FRACTION * located {
                flags.push(Flag {
                    recording: r.name.clone(),
                    flag: "edge fit".into(),
                    detail: format!(
                        "{:.1} % of the rows fell back to the half-intensity crossing ({fallbacks} of {located})",
                        100.0 * fallbacks / located
                    ),
                });
            }
            if let Some(g) = m["gaps"].as_array().filter(|g| !g.is_empty()) {
                flags.push(Flag {
                    recording: r.name.clone(),
                    flag: "dropped frames".into(),
                    detail: format!(
                        "{} frames missing (first: frame {})",
                        g.len(),
                        g[0]["index"]
                    ),
                });
            }
            if !m["edges_lost"].is_null() && r.interface != 1 {
                flags.push(Flag {
                    recording: r.name.clone(),
                    flag: "traces end early".into(),
                    detail: format!("an edge is lost from frame {} on", m["edges_lost"]["index"]),
                });
            }
        }
        if r.kind != RecordingKind::Traces {
            let written = frame_checks(c, r, &traces, report, &mut flags)?;
            overlays.push((r.name.clone(), written));
        }
    }
    let left: LeftOut = {
        let p = dir.join("observe2").join("left_out.json");
        if p.is_file() {
            serde_json::from_value(read_json(&p)?)?
        } else {
            Vec::new()
        }
    };
    for (rec, line) in left {
        flags.push(Flag {
            recording: rec,
            flag: "left out".into(),
            detail: line,
        });
    }
    let posterior = dir.join("runs").join(study_name).join("posterior");
    let csv_rows = |p: &Path| -> Result<Vec<std::collections::BTreeMap<String, String>>> {
        if !p.is_file() {
            return Ok(Vec::new());
        }
        let mut rd =
            csv::Reader::from_path(p).with_context(|| format!("reading {}", p.display()))?;
        let mut out = Vec::new();
        for row in rd.deserialize() {
            out.push(row.with_context(|| format!("reading {}", p.display()))?);
        }
        Ok(out)
    };
    for row in csv_rows(&posterior.join("loo.csv"))? {
        let k: f64 = row
            .get("pareto_k")
            .and_then(|k| k.parse().ok())
            .unwrap_or(f64::NAN);
        // An exact refit replaced the recording's PSIS estimate: it is reliable.
        let refitted = row.get("refit").is_some_and(|r| r == "1");
        if k > PARETO_K && !refitted {
            flags.push(Flag {
                recording: row.get("recording").cloned().unwrap_or_default(),
                flag: "Pareto k".into(),
                detail: format!("{k:.3} > {PARETO_K}: its leave-one-out estimate is unreliable (it pulls the posterior on its own)"),
            });
        }
    }
    // The recording's own predictive check (posterior.json), with its observations
    // whose p-value is below the level (ppc.csv's `flagged`).
    let post_json = posterior.join("posterior.json");
    let ppc = if post_json.is_file() {
        read_json(&post_json)?["ppc"].clone()
    } else {
        serde_json::Value::Null
    };
    let rows = csv_rows(&posterior.join("ppc.csv"))?;
    for rec in ppc["recordings"].as_array().into_iter().flatten() {
        if rec["flagged"].as_bool() != Some(true) {
            continue;
        }
        let name = rec["name"].as_str().unwrap_or_default().to_string();
        let low: Vec<String> = rows
            .iter()
            .filter(|r| {
                r.get("recording") == Some(&name) && r.get("flagged").is_some_and(|f| f == "true")
            })
            .map(|r| {
                format!(
                    "{} {}",
                    r.get("kind").cloned().unwrap_or_default(),
                    r.get("index").cloned().unwrap_or_default()
                )
            })
            .collect();
        flags.push(Flag {
            recording: name,
            flag: "predictive checks".into(),
            detail: format!(
                "the recording's check fails (p = {:.2e}){}",
                rec["p_value"].as_f64().unwrap_or(f64::NAN),
                if low.is_empty() {
                    String::new()
                } else {
                    format!("; observations with p below the level: {}", low.join(", "))
                }
            ),
        });
    }
    let fit = read_json(
        &dir.join("runs")
            .join(study_name)
            .join("fit")
            .join("fit.json"),
    )?;
    flags.extend(speed_flags(&fit));
    write_files(c, report, &flags, &overlays)?;
    Ok(flags)
}

fn write_files(
    c: &Campaign,
    report: &Path,
    flags: &[Flag],
    overlays: &[(String, Vec<String>)],
) -> Result<()> {
    let mut md = String::from("# Recordings to check\n\n");
    if flags.is_empty() {
        md.push_str("No recording is flagged.\n\n");
    } else {
        md.push_str("| recording | interface | flag | detail |\n|---|---|---|---|\n");
        for f in flags {
            let interface = c
                .recordings
                .iter()
                .find(|r| r.name == f.recording)
                .map_or(String::new(), |r| r.interface.to_string());
            let _ = writeln!(
                md,
                "| {} | {interface} | {} | {} |",
                f.recording, f.flag, f.detail
            );
        }
        md.push_str(
            "\nA recording that should not be trusted is left out of inference by naming it \
             in the campaign file's `exclude = [...]`; the next `calibrate` re-runs only what \
             depends on it.\n\n",
        );
    }
    let notes: Vec<&CampaignRecording> = c
        .recordings
        .iter()
        .filter(|r| r.note.is_some() || r.excluded)
        .collect();
    if !notes.is_empty() {
        md.push_str("## Notes\n\n");
        for r in notes {
            let _ = writeln!(
                md,
                "- {}{}{}",
                r.name,
                if r.excluded { " (excluded)" } else { "" },
                r.note.as_ref().map_or(String::new(), |n| format!(": {n}"))
            );
        }
        md.push('\n');
    }
    if !overlays.is_empty() {
        md.push_str(
            "## Located edges\n\nEach filmed recording at rest (its first frame) and at peak \
             compression, 4x: bead n's located right edge red, bead n+1's left edge blue, \
             one mark per row.\n\n",
        );
        for (name, files) in overlays {
            let _ = write!(md, "- {name}:");
            for f in files {
                let path = f.split(' ').next().unwrap_or(f);
                let _ = write!(md, " ![{f}]({path})");
            }
            md.push('\n');
        }
    }
    let mut csv = String::from("recording,flag,detail\n");
    for f in flags {
        let _ = writeln!(
            csv,
            "{},{},\"{}\"",
            f.recording,
            f.flag,
            f.detail.replace('"', "'")
        );
    }
    for (name, text) in [("checks.md", md), ("checks.csv", csv)] {
        let p: PathBuf = report.join(name);
        crate::output::write_file_atomic(&p, text.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// The strikes whose fitted speed (fit.json's `recordings`) lies more than
/// [`SPEED_SIGMAS`] robust sds from the campaign's median (at least 4 strikes).
fn speed_flags(fit: &serde_json::Value) -> Vec<Flag> {
    let speeds: Vec<(String, f64)> = fit["recordings"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|r| {
            Some((
                r["name"].as_str()?.to_string(),
                r["striker_velocity"].as_f64()?,
            ))
        })
        .collect();
    if speeds.len() < 4 {
        return Vec::new();
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let m = median(speeds.iter().map(|s| s.1).collect());
    let mad = 1.4826 * median(speeds.iter().map(|s| (s.1 - m).abs()).collect());
    speeds
        .iter()
        .filter(|(_, v)| mad > 0.0 && (v - m).abs() > SPEED_SIGMAS * mad)
        .map(|(rec, v)| Flag {
            recording: rec.clone(),
            flag: "speed".into(),
            detail: format!(
                "striker speed {v:.4} m/s, {:.1} robust sds from the campaign's median {m:.4} m/s",
                (v - m).abs() / mad
            ),
        })
        .collect()
}
