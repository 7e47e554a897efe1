//! Frame IO: a recording as a folder of grayscale image files, one per frame.
//!
//! - [`write_frames`] writes `frame_00000.png`, `frame_00001.png`, ... (zero-padded
//!   to at least 5 digits, more when the sequence is longer) as 8- or 16-bit
//!   grayscale PNG or TIFF. It writes into a fresh temporary folder next to the
//!   target and renames it into place at the end, so other processes see the
//!   target folder complete or not at all. (Files are not fsynced one by one:
//!   that would make 3,000 frames take seconds of disk waits, and the atomicity
//!   is about visibility, not about surviving a power cut.) It refuses a target
//!   that already exists.
//! - [`read_frames`] reads every `*.png`, `*.tif` and `*.tiff` file of a folder
//!   (case-insensitive extension; other files and names starting with `.` are
//!   ignored), sorted by file name as plain text (zero-padded names sort in frame
//!   order), through the `image` crate. Frames must be grayscale, 8- or 16-bit,
//!   all of one size and one bit depth. A colour file is accepted only when it is
//!   grey in fact: every pixel has equal red, green and blue and any alpha channel
//!   is fully opaque; its grey value is then taken as is. Anything else (true
//!   colour, translucent alpha, float samples) is refused, never converted. For a
//!   multi-page TIFF only the first page is read.
//!
//! Every failure is a [`FrameIoError`] naming the offending path; nothing panics
//! on a bad file.

use crate::frame::{BitDepth, Frame};
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// File format of written frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFileFormat {
    /// Portable Network Graphics, `.png` (lossless; the default choice).
    Png,
    /// Tagged Image File Format, `.tif` (uncompressed).
    Tiff,
}

impl FrameFileFormat {
    fn extension(self) -> &'static str {
        match self {
            FrameFileFormat::Png => "png",
            FrameFileFormat::Tiff => "tif",
        }
    }

    fn image_format(self) -> ImageFormat {
        match self {
            FrameFileFormat::Png => ImageFormat::Png,
            FrameFileFormat::Tiff => ImageFormat::Tiff,
        }
    }
}

/// Errors of frame IO; each names the path it concerns.
#[derive(Debug, Error)]
pub enum FrameIoError {
    /// The frame folder does not exist.
    #[error("frame folder {} does not exist", path.display())]
    MissingFolder {
        /// The folder.
        path: PathBuf,
    },
    /// The path exists but is not a folder.
    #[error("{} is not a folder", path.display())]
    NotAFolder {
        /// The path.
        path: PathBuf,
    },
    /// The folder holds no PNG or TIFF file.
    #[error("frame folder {} holds no .png, .tif or .tiff file", path.display())]
    EmptyFolder {
        /// The folder.
        path: PathBuf,
    },
    /// A filesystem operation failed.
    #[error("cannot access {}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A frame file could not be decoded.
    #[error("cannot read frame {}: {source}", path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// A frame is not grayscale (see the module docs for what is accepted).
    #[error("frame {} is not grayscale ({color}): {detail}", path.display())]
    NotGrayscale {
        /// The file.
        path: PathBuf,
        /// The file's colour type, e.g. `Rgb8`.
        color: String,
        /// What made it non-grey.
        detail: &'static str,
    },
    /// A frame's size differs from the first frame's.
    #[error(
        "frame {} is {}x{} px, the first frame is {}x{} px",
        path.display(), found.0, found.1, expected.0, expected.1
    )]
    MixedSizes {
        /// The file.
        path: PathBuf,
        /// The first frame's (width, height).
        expected: (usize, usize),
        /// This frame's (width, height).
        found: (usize, usize),
    },
    /// A frame's bit depth differs from the first frame's.
    #[error("frame {} is {found}-bit, the first frame is {expected}-bit", path.display())]
    MixedBitDepths {
        /// The file.
        path: PathBuf,
        /// The first frame's bits.
        expected: u8,
        /// This frame's bits.
        found: u8,
    },
    /// The target folder of [`write_frames`] already exists.
    #[error("target folder {} already exists; refusing to overwrite it", path.display())]
    TargetExists {
        /// The folder.
        path: PathBuf,
    },
    /// There are no frames to write.
    #[error("no frames to write to {}", path.display())]
    NothingToWrite {
        /// The target folder.
        path: PathBuf,
    },
    /// A frame could not be encoded.
    #[error("cannot write frame {}: {source}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

impl FrameIoError {
    /// The path the error concerns.
    pub fn path(&self) -> &Path {
        match self {
            FrameIoError::MissingFolder { path }
            | FrameIoError::NotAFolder { path }
            | FrameIoError::EmptyFolder { path }
            | FrameIoError::Io { path, .. }
            | FrameIoError::Unreadable { path, .. }
            | FrameIoError::NotGrayscale { path, .. }
            | FrameIoError::MixedSizes { path, .. }
            | FrameIoError::MixedBitDepths { path, .. }
            | FrameIoError::TargetExists { path }
            | FrameIoError::NothingToWrite { path }
            | FrameIoError::Encode { path, .. } => path,
        }
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> FrameIoError + '_ {
    move |source| FrameIoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// File name of frame `index` in a sequence of `count` frames:
/// `frame_00000.png` (at least 5 digits, more when `count` needs them).
pub fn frame_file_name(index: usize, count: usize, format: FrameFileFormat) -> String {
    let digits = count.saturating_sub(1).to_string().len().max(5);
    format!("frame_{index:0digits$}.{}", format.extension())
}

/// Writes `frames` into the new folder `dir` as grayscale images of their own bit
/// depth, named by [`frame_file_name`], atomically: everything goes into a
/// temporary folder beside `dir` that is renamed to `dir` once complete (on
/// failure it is removed). Refuses an existing `dir` and an empty sequence.
/// Returns the paths written, in frame order.
pub fn write_frames(
    dir: &Path,
    frames: &[Frame],
    format: FrameFileFormat,
) -> Result<Vec<PathBuf>, FrameIoError> {
    if frames.is_empty() {
        return Err(FrameIoError::NothingToWrite {
            path: dir.to_path_buf(),
        });
    }
    if fs::symlink_metadata(dir).is_ok() {
        return Err(FrameIoError::TargetExists {
            path: dir.to_path_buf(),
        });
    }
    let staging = create_staging_dir(dir)?;
    match write_all(&staging, frames, format) {
        Ok(names) => {
            if let Err(source) = fs::rename(&staging, dir) {
                let _ = fs::remove_dir_all(&staging);
                return Err(FrameIoError::Io {
                    path: dir.to_path_buf(),
                    source,
                });
            }
            Ok(names.into_iter().map(|n| dir.join(n)).collect())
        }
        Err(e) => {
            let _ = fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

/// Creates a fresh, uniquely named folder in the parent of `dir`.
fn create_staging_dir(dir: &Path) -> Result<PathBuf, FrameIoError> {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let base = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frames".to_owned());
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let mut last_err = None;
    for attempt in 0..100u32 {
        let candidate = parent.join(format!(
            ".{base}.partial-{}-{nanos}-{attempt}",
            std::process::id()
        ));
        match fs::create_dir(&candidate) {
            Ok(()) => return Ok(candidate),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last_err = Some(e),
            Err(source) => {
                return Err(FrameIoError::Io {
                    path: candidate,
                    source,
                })
            }
        }
    }
    Err(FrameIoError::Io {
        path: parent,
        source: last_err.unwrap_or_else(|| std::io::Error::other("no free staging name")),
    })
}

fn write_all(
    staging: &Path,
    frames: &[Frame],
    format: FrameFileFormat,
) -> Result<Vec<String>, FrameIoError> {
    let mut names = Vec::with_capacity(frames.len());
    for (index, frame) in frames.iter().enumerate() {
        let name = frame_file_name(index, frames.len(), format);
        let path = staging.join(&name);
        let image = to_dynamic(frame);
        let file = fs::File::create(&path).map_err(io_err(&path))?;
        let mut writer = BufWriter::new(file);
        image
            .write_to(&mut writer, format.image_format())
            .map_err(|source| FrameIoError::Encode {
                path: path.clone(),
                source,
            })?;
        writer.flush().map_err(io_err(&path))?;
        names.push(name);
    }
    Ok(names)
}

fn to_dynamic(frame: &Frame) -> DynamicImage {
    let (w, h) = (frame.width() as u32, frame.height() as u32);
    match frame.bit_depth() {
        BitDepth::Eight => {
            // Frame::new guarantees samples <= 255.
            let data: Vec<u8> = frame.data().iter().map(|&v| v.min(255) as u8).collect();
            match ImageBuffer::<Luma<u8>, Vec<u8>>::from_raw(w, h, data) {
                Some(img) => DynamicImage::ImageLuma8(img),
                None => DynamicImage::new_luma8(w, h),
            }
        }
        BitDepth::Sixteen => {
            match ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(w, h, frame.data().to_vec()) {
                Some(img) => DynamicImage::ImageLuma16(img),
                None => DynamicImage::new_luma16(w, h),
            }
        }
    }
}

/// The frame files of `dir` in reading order: `*.png`, `*.tif`, `*.tiff`
/// (case-insensitive), not starting with `.`, sorted by file name.
pub fn list_frame_files(dir: &Path) -> Result<Vec<PathBuf>, FrameIoError> {
    match fs::metadata(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(FrameIoError::MissingFolder {
                path: dir.to_path_buf(),
            })
        }
        Err(source) => {
            return Err(FrameIoError::Io {
                path: dir.to_path_buf(),
                source,
            })
        }
        Ok(m) if !m.is_dir() => {
            return Err(FrameIoError::NotAFolder {
                path: dir.to_path_buf(),
            })
        }
        Ok(_) => {}
    }
    let mut files = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_err(dir))? {
        let entry = entry.map_err(io_err(dir))?;
        let path = entry.path();
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') {
            continue;
        }
        let is_frame = path
            .extension()
            .map(|e| {
                let e = e.to_string_lossy().to_ascii_lowercase();
                e == "png" || e == "tif" || e == "tiff"
            })
            .unwrap_or(false);
        if is_frame && !path.is_dir() {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(FrameIoError::EmptyFolder {
            path: dir.to_path_buf(),
        });
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    Ok(files)
}

/// Reads the frames of `dir` (see the module docs): same size and bit depth for
/// all, grayscale only.
pub fn read_frames(dir: &Path) -> Result<Vec<Frame>, FrameIoError> {
    read_frames_with_paths(dir).map(|(_, frames)| frames)
}

/// [`read_frames`], also returning the file of each frame.
pub fn read_frames_with_paths(dir: &Path) -> Result<(Vec<PathBuf>, Vec<Frame>), FrameIoError> {
    let files = list_frame_files(dir)?;
    let mut frames: Vec<Frame> = Vec::with_capacity(files.len());
    for path in &files {
        let frame = read_frame(path)?;
        if let Some(first) = frames.first() {
            let expected = (first.width(), first.height());
            let found = (frame.width(), frame.height());
            if found != expected {
                return Err(FrameIoError::MixedSizes {
                    path: path.clone(),
                    expected,
                    found,
                });
            }
            if frame.bit_depth() != first.bit_depth() {
                return Err(FrameIoError::MixedBitDepths {
                    path: path.clone(),
                    expected: first.bit_depth().bits(),
                    found: frame.bit_depth().bits(),
                });
            }
        }
        frames.push(frame);
    }
    Ok((files, frames))
}

/// Reads one grayscale frame file (PNG or TIFF, 8- or 16-bit).
pub fn read_frame(path: &Path) -> Result<Frame, FrameIoError> {
    let reader = image::ImageReader::open(path)
        .map_err(io_err(path))?
        .with_guessed_format()
        .map_err(io_err(path))?;
    let image = reader.decode().map_err(|source| FrameIoError::Unreadable {
        path: path.to_path_buf(),
        source,
    })?;
    let (w, h) = (image.width() as usize, image.height() as usize);
    let color = format!("{:?}", image.color());
    let refuse = |detail: &'static str| FrameIoError::NotGrayscale {
        path: path.to_path_buf(),
        color: color.clone(),
        detail,
    };
    let (depth, data): (BitDepth, Vec<u16>) = match image {
        DynamicImage::ImageLuma8(img) => (
            BitDepth::Eight,
            img.into_raw().into_iter().map(u16::from).collect(),
        ),
        DynamicImage::ImageLuma16(img) => (BitDepth::Sixteen, img.into_raw()),
        DynamicImage::ImageLumaA8(img) => (
            BitDepth::Eight,
            grey_of(img.as_raw(), 2, 1, u8::MAX).ok_or_else(|| refuse("alpha is not opaque"))?,
        ),
        DynamicImage::ImageLumaA16(img) => (
            BitDepth::Sixteen,
            grey_of(img.as_raw(), 2, 1, u16::MAX).ok_or_else(|| refuse("alpha is not opaque"))?,
        ),
        DynamicImage::ImageRgb8(img) => (
            BitDepth::Eight,
            grey_of(img.as_raw(), 3, 3, u8::MAX)
                .ok_or_else(|| refuse("red, green and blue differ"))?,
        ),
        DynamicImage::ImageRgba8(img) => (
            BitDepth::Eight,
            grey_of(img.as_raw(), 4, 3, u8::MAX)
                .ok_or_else(|| refuse("channels differ or alpha is not opaque"))?,
        ),
        DynamicImage::ImageRgb16(img) => (
            BitDepth::Sixteen,
            grey_of(img.as_raw(), 3, 3, u16::MAX)
                .ok_or_else(|| refuse("red, green and blue differ"))?,
        ),
        DynamicImage::ImageRgba16(img) => (
            BitDepth::Sixteen,
            grey_of(img.as_raw(), 4, 3, u16::MAX)
                .ok_or_else(|| refuse("channels differ or alpha is not opaque"))?,
        ),
        _ => return Err(refuse("only 8- and 16-bit integer samples are supported")),
    };
    Frame::new(w, h, depth, data).map_err(|e| FrameIoError::Unreadable {
        path: path.to_path_buf(),
        source: image::ImageError::IoError(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            e.to_string(),
        )),
    })
}

/// Grey values of interleaved samples with `stride` channels per pixel, of which
/// the first `colours` must be equal and any further one (alpha) must be `opaque`.
/// `None` when a pixel is not grey.
fn grey_of<T: Copy + PartialEq + Into<u16>>(
    raw: &[T],
    stride: usize,
    colours: usize,
    opaque: T,
) -> Option<Vec<u16>> {
    raw.chunks_exact(stride)
        .map(|px| {
            let grey = px[0];
            let colour_ok = px[..colours].iter().all(|&c| c == grey);
            let alpha_ok = px[colours..].iter().all(|&a| a == opaque);
            (colour_ok && alpha_ok).then(|| grey.into())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    fn frame(width: usize, height: usize, depth: BitDepth, seed: u16) -> Frame {
        let max = u32::from(depth.max_value());
        let data = (0..width * height)
            .map(|i| ((i as u32 * 7919 + u32::from(seed) * 104_729) % (max + 1)) as u16)
            .collect();
        Frame::new(width, height, depth, data).expect("frame")
    }

    #[test]
    fn frame_names_should_be_zero_padded_to_five_digits_or_more() {
        assert_eq!(
            frame_file_name(0, 3000, FrameFileFormat::Png),
            "frame_00000.png"
        );
        assert_eq!(
            frame_file_name(42, 3000, FrameFileFormat::Tiff),
            "frame_00042.tif"
        );
        assert_eq!(
            frame_file_name(7, 200_000, FrameFileFormat::Png),
            "frame_000007.png"
        );
    }

    #[test]
    fn round_trip_should_preserve_8_and_16_bit_png_and_tiff_exactly() {
        let tmp = tempfile::tempdir().expect("tempdir");
        for depth in [BitDepth::Eight, BitDepth::Sixteen] {
            for format in [FrameFileFormat::Png, FrameFileFormat::Tiff] {
                let frames: Vec<Frame> = (0..3).map(|k| frame(64, 48, depth, k)).collect();
                let dir = tmp.path().join(format!("{}-{format:?}", depth.bits()));
                let written = write_frames(&dir, &frames, format).expect("write");
                assert_eq!(written.len(), 3);
                let back = read_frames(&dir).expect("read");
                assert_eq!(back, frames, "{depth:?} {format:?}");
            }
        }
        // No staging folder is left behind.
        let leftovers = fs::read_dir(tmp.path())
            .expect("list")
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .count();
        assert_eq!(leftovers, 0);
    }

    #[test]
    fn writing_should_refuse_an_existing_target_and_an_empty_sequence() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let frames = vec![frame(8, 8, BitDepth::Eight, 1)];
        let err = write_frames(tmp.path(), &frames, FrameFileFormat::Png).expect_err("exists");
        assert!(matches!(err, FrameIoError::TargetExists { .. }));
        assert!(err.to_string().contains(&tmp.path().display().to_string()));
        let err =
            write_frames(&tmp.path().join("new"), &[], FrameFileFormat::Png).expect_err("empty");
        assert!(matches!(err, FrameIoError::NothingToWrite { .. }));
    }

    #[test]
    fn a_missing_folder_should_be_named_in_the_error() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let missing = tmp.path().join("nope");
        let err = read_frames(&missing).expect_err("missing");
        assert!(matches!(err, FrameIoError::MissingFolder { .. }), "{err:?}");
        assert!(err.to_string().contains(&missing.display().to_string()));
        let file = tmp.path().join("file.png");
        fs::write(&file, b"x").expect("write");
        assert!(matches!(
            read_frames(&file),
            Err(FrameIoError::NotAFolder { .. })
        ));
    }

    #[test]
    fn a_folder_without_frames_should_be_refused_as_empty() {
        let tmp = tempfile::tempdir().expect("tempdir");
        fs::write(tmp.path().join("notes.txt"), b"hello").expect("write");
        fs::write(tmp.path().join(".hidden.png"), b"junk").expect("write");
        let err = read_frames(tmp.path()).expect_err("empty");
        assert!(matches!(err, FrameIoError::EmptyFolder { .. }), "{err:?}");
        assert!(err.to_string().contains(&tmp.path().display().to_string()));
    }

    #[test]
    fn mixed_frame_sizes_should_be_refused_naming_the_odd_file() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("a");
        write_frames(
            &dir,
            &[frame(16, 16, BitDepth::Eight, 0)],
            FrameFileFormat::Png,
        )
        .expect("write");
        let odd = dir.join("frame_00001.png");
        to_dynamic(&frame(16, 12, BitDepth::Eight, 1))
            .save(&odd)
            .expect("save");
        let err = read_frames(&dir).expect_err("mixed");
        match &err {
            FrameIoError::MixedSizes {
                path,
                expected,
                found,
            } => {
                assert_eq!(path, &odd);
                assert_eq!(*expected, (16, 16));
                assert_eq!(*found, (16, 12));
            }
            other => panic!("expected MixedSizes, got {other:?}"),
        }
        assert!(err.to_string().contains("frame_00001.png"));
    }

    #[test]
    fn mixed_bit_depths_should_be_refused() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("a");
        write_frames(
            &dir,
            &[frame(8, 8, BitDepth::Eight, 0)],
            FrameFileFormat::Png,
        )
        .expect("write");
        to_dynamic(&frame(8, 8, BitDepth::Sixteen, 1))
            .save(dir.join("frame_00001.png"))
            .expect("save");
        assert!(matches!(
            read_frames(&dir),
            Err(FrameIoError::MixedBitDepths {
                expected: 8,
                found: 16,
                ..
            })
        ));
    }

    #[test]
    fn an_rgb_frame_should_be_refused_unless_it_is_grey() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let colour = tmp.path().join("colour");
        fs::create_dir(&colour).expect("mkdir");
        let mut img = RgbImage::new(4, 4);
        img.put_pixel(1, 2, Rgb([10, 20, 30]));
        let path = colour.join("frame_00000.png");
        img.save(&path).expect("save");
        let err = read_frames(&colour).expect_err("rgb");
        assert!(matches!(err, FrameIoError::NotGrayscale { .. }), "{err:?}");
        assert!(err.to_string().contains("frame_00000.png"));
        assert!(err.to_string().contains("Rgb8"));

        let grey = tmp.path().join("grey");
        fs::create_dir(&grey).expect("mkdir");
        let mut img = RgbImage::new(4, 4);
        img.put_pixel(1, 2, Rgb([77, 77, 77]));
        img.save(grey.join("frame_00000.png")).expect("save");
        let frames = read_frames(&grey).expect("grey rgb is accepted");
        assert_eq!(frames[0].get(1, 2), Some(77));
        assert_eq!(frames[0].bit_depth(), BitDepth::Eight);
    }

    #[test]
    fn an_unreadable_frame_should_be_refused_naming_it() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("a");
        write_frames(
            &dir,
            &[frame(8, 8, BitDepth::Eight, 0)],
            FrameFileFormat::Png,
        )
        .expect("write");
        let bad = dir.join("frame_00001.png");
        fs::write(&bad, b"\x89PNG\r\n\x1a\n this is not a png").expect("write");
        let err = read_frames(&dir).expect_err("bad");
        assert!(matches!(err, FrameIoError::Unreadable { .. }), "{err:?}");
        assert_eq!(err.path(), bad.as_path());
        assert!(err.to_string().contains("frame_00001.png"));
        // A truncated real PNG, a TIFF header with garbage and an empty file too.
        let good = fs::read(dir.join("frame_00000.png")).expect("read");
        for (name, bytes) in [
            ("frame_00001.png", good[..good.len() / 2].to_vec()),
            ("frame_00001.png", b"II*\0garbage".to_vec()),
            ("frame_00001.png", Vec::new()),
        ] {
            fs::write(dir.join(name), bytes).expect("write");
            assert!(matches!(
                read_frames(&dir),
                Err(FrameIoError::Unreadable { .. })
            ));
        }
    }

    #[test]
    fn frames_should_be_read_in_name_order_and_tiff_accepted_beside_png() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("mixed");
        fs::create_dir(&dir).expect("mkdir");
        let a = frame(8, 8, BitDepth::Sixteen, 1);
        let b = frame(8, 8, BitDepth::Sixteen, 2);
        to_dynamic(&b)
            .save(dir.join("img_0002.TIFF"))
            .expect("save");
        to_dynamic(&a).save(dir.join("img_0001.png")).expect("save");
        let frames = read_frames(&dir).expect("read");
        assert_eq!(frames, vec![a, b]);
    }
}
