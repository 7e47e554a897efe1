//! Phantom `.cine` files: the native recording of Vision Research's Phantom
//! high-speed cameras (the seed paper films with a Phantom v7.1).
//!
//! # Layout (read here)
//! After Vision Research, *The Cine File Format* (Phantom documentation, "cine file
//! format" with the structures `CINEFILEHEADER`, `BITMAPINFOHEADER`, `SETUP` and the
//! tagged information blocks), and the field offsets of PIMS's reader
//! (`pims/cine.py`, soft-matter/pims, BSD licence), which reads files written by
//! Phantom Camera Control. All integers are little-endian.
//!
//! - `CINEFILEHEADER` (44 bytes at offset 0): `Type` = `"CI"` (2 bytes), `Headersize`
//!   u16 (44), `Compression` u16 (0 = grey or interpolated colour, 1 = JPEG, 2 =
//!   uninterpolated raw), `Version` u16 (1: 64-bit image offsets), `FirstMovieImage`
//!   i32, `TotalImageCount` u32, `FirstImageNo` i32 (the first *saved* image's number,
//!   counted from the trigger image 0; negative before the trigger), `ImageCount` u32
//!   (saved images), `OffImageHeader` u32, `OffSetup` u32, `OffImageOffsets` u32,
//!   `TriggerTime` TIME64 (36).
//! - `BITMAPINFOHEADER` (40 bytes at `OffImageHeader`): `biSize` u32 (40), `biWidth`
//!   i32, `biHeight` i32, `biPlanes` u16, `biBitCount` u16 (8 or 16 grey, 24 or 48
//!   colour), `biCompression` u32, `biSizeImage` u32, ...
//! - `SETUP` (at `OffSetup`), of the fields used: `FrameRate16` u16 (0), `Length` u16
//!   (142, the SETUP's size: the tagged blocks follow it), `FrameRate` u32 (768),
//!   `SoftwareVersion` u32 (800), `CFA` u32 (808, colour filter array: 0 = grey
//!   sensor), `RealBPP` u32 (896, bits the sensor delivers), `Decimation` u32 (1556),
//!   and the exposure: `Shutter16` u16 (2, us), `Shutter` u32 (772, us), `ShutterNs`
//!   u32 (1568, ns).
//!   A field is read only when `Length` covers it (older software writes shorter
//!   SETUPs).
//! - Tagged blocks (from `OffSetup + Length` to `OffImageOffsets`): `BlockSize` u32,
//!   `Type` u16, `Reserved` u16 (PIMS: "more blocks follow" when non-zero), data.
//!   Type 1002: one TIME64 per saved image (time only); 1001: one TIME64 per recorded
//!   image (`TotalImageCount`, the saved images from `FirstImageNo -
//!   FirstMovieImage`); 1003: one u32 per saved image, its exposure in 2^-32 s;
//!   1004 (range data) ends the walk, as in PIMS.
//! - At `OffImageOffsets`: `ImageCount` u64 offsets, one per saved image; at each, a
//!   u32 annotation size `a`, the annotation, whose last 4 bytes are the image's size
//!   in bytes, then the pixels. The stored bits per pixel are `8 size / (w h)`: 8 or
//!   16 (one u8 or u16 per pixel), or 10 / 12 bits packed big-endian-first (PIMS's
//!   `_ten2sixteen`, `_twelve2sixteen`).
//! - Rows are stored bottom-up (a Windows DIB) for 8- and 16-bit images: the file's
//!   first row is the picture's bottom row. PIMS keeps packed 10/12-bit images in the
//!   file's row order ("Don't know why it works this way, but it does"); so does this
//!   reader (no packed file from a camera was at hand to check it).
//! - TIME64: u64 whose upper 32 bits are seconds since 1970 and lower 32 bits the
//!   fraction of a second in units of 2^-32 s.
//!
//! # Times
//! The per-frame stamps are the authority for frame times: [`CineFile::stamp_times_s`]
//! gives each saved image's stamp minus the trigger time. The header's `FrameRate`
//! is the *recording* rate; a film saved with only every k-th image kept (a
//! "decimated" save) has stamps k periods apart while the header still says the
//! recording rate (PIMS's `cine_781.cine`: 90,000 fps in the header, stamps 111.1 us
//! apart). The SETUP field `Decimation` does not tell this (it reads 1 in that file
//! and 3 in a file whose stamps agree with its header rate), so it is reported, not
//! used; the saved period comes from the stamps ([`CineFile::saved_every`]).
//! Without stamps, image `i` is at `i / FrameRate` from the trigger.
//!
//! # Exposure
//! [`CineHeader::exposure_s`]: the median of block 1003's per-image exposures where
//! the file has that block (PIMS's `cine_781.cine`: 41,646 units, 9.70 us, with a
//! shutter set to 10 us: the camera's own exposure, not the setting), else `ShutterNs`,
//! else `Shutter`, else `Shutter16`, the first that is non-zero; none when all are 0.
//! Each frame is taken as exposed over that time centred on its stamp.
//!
//! Every failure is a [`CineError`] naming the file and the field concerned; nothing
//! panics on a bad file. Frames are read one at a time, so a file larger than memory
//! can be measured.

use crate::frame::{BitDepth, Frame};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Size of `CINEFILEHEADER`, bytes.
pub const CINE_HEADER_SIZE: usize = 44;
/// Size of `BITMAPINFOHEADER`, bytes.
pub const BITMAP_INFO_SIZE: usize = 40;
/// Size of the SETUP this reader's writer writes (PIMS's full field list), bytes.
pub const SETUP_SIZE: usize = 7240;
/// Tagged block type: time stamps of the saved images (TIME64 each).
pub const TAG_IMAGE_TIME_ONLY: u16 = 1002;
/// Tagged block type: time stamps of every recorded image (TIME64 each).
pub const TAG_IMAGE_TIME_TOTAL: u16 = 1001;
/// Tagged block type: range data (ends the walk, as in PIMS).
pub const TAG_RANGE_DATA: u16 = 1004;

const OFF_SETUP_FRAME_RATE_16: usize = 0;
const OFF_SETUP_LENGTH: usize = 142;
const OFF_SETUP_FRAME_RATE: usize = 768;
const OFF_SETUP_SOFTWARE_VERSION: usize = 800;
const OFF_SETUP_CFA: usize = 808;
const OFF_SETUP_REAL_BPP: usize = 896;
const OFF_SETUP_DECIMATION: usize = 1556;
const OFF_SETUP_SHUTTER_16: usize = 2;
const OFF_SETUP_SHUTTER: usize = 772;
const OFF_SETUP_SHUTTER_NS: usize = 1568;
/// Tagged block type: each saved image's exposure (u32, 2^-32 s units).
pub const TAG_EXPOSURE_ONLY: u16 = 1003;

/// Why a `.cine` file could not be read. Every variant names the file and the field.
#[derive(Debug, Error)]
pub enum CineError {
    /// The file could not be opened or read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file ends before a structure it announces.
    #[error(
        "{}: truncated: {field} needs bytes {start}..{end}, the file has {len}",
        path.display()
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// The structure or field cut off.
        field: String,
        /// First byte needed.
        start: u64,
        /// One past the last byte needed.
        end: u64,
        /// File length.
        len: u64,
    },
    /// A field holds a value this reader does not accept.
    #[error("{}: {field} = {value}: {reason}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// The field, e.g. `CINEFILEHEADER.Version`.
        field: &'static str,
        /// Its value as read.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
}

impl CineError {
    /// The file the error concerns.
    pub fn path(&self) -> &Path {
        match self {
            CineError::Io { path, .. }
            | CineError::Truncated { path, .. }
            | CineError::Unsupported { path, .. } => path,
        }
    }
}

/// The header fields of a `.cine` file that this reader uses (see the module docs).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CineHeader {
    /// `CINEFILEHEADER.Version` (1).
    pub version: u16,
    /// `FirstMovieImage`: number of the first recorded image.
    pub first_movie_image: i32,
    /// `TotalImageCount`: recorded images.
    pub total_image_count: u32,
    /// `FirstImageNo`: number of the first saved image, from the trigger image 0.
    pub first_image_no: i32,
    /// `ImageCount`: saved images (the frames of this file).
    pub image_count: u32,
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// `biBitCount`: bits per pixel of the bitmap header (8 or 16 for grey).
    pub bit_count: u16,
    /// `SETUP.FrameRate` (or `FrameRate16` in short SETUPs): recording rate, frames/s.
    pub frame_rate_hz: f64,
    /// `SETUP.SoftwareVersion`, when the SETUP holds it.
    pub software_version: Option<u32>,
    /// `SETUP.RealBPP`: bits the sensor delivers, when the SETUP holds it.
    pub real_bpp: Option<u32>,
    /// `SETUP.Decimation`, when the SETUP holds it (reported, not used: module docs).
    pub decimation: Option<u32>,
    /// `TriggerTime` as Unix seconds (integer part) and 2^-32 s fraction.
    pub trigger_time: (u32, u32),
    /// Each frame's exposure, s, and the field it was read from (module docs,
    /// "Exposure"); `None` when the file states none.
    pub exposure: Option<(f64, &'static str)>,
}

/// An open `.cine` file: its header, its per-frame stamps and the image offsets;
/// frames are read on demand ([`CineFile::read_frame`]).
#[derive(Debug)]
pub struct CineFile {
    path: PathBuf,
    file: File,
    len: u64,
    header: CineHeader,
    /// TIME64 of each saved image, when the file has stamps.
    stamps: Option<Vec<u64>>,
    image_offsets: Vec<u64>,
}

/// Little-endian reads at fixed offsets of a byte block, naming the structure on
/// failure.
struct Block<'a> {
    bytes: &'a [u8],
}

impl Block<'_> {
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.bytes[at], self.bytes[at + 1]])
    }
    fn u32(&self, at: usize) -> u32 {
        let b = &self.bytes[at..at + 4];
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    fn i32(&self, at: usize) -> i32 {
        self.u32(at) as i32
    }
    fn u64(&self, at: usize) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.bytes[at..at + 8]);
        u64::from_le_bytes(b)
    }
}

impl CineFile {
    /// Opens `path` and reads its header, SETUP, stamps and image offsets (not the
    /// pixels). Refuses (naming the field): a file that is not a cine file, another
    /// header size or version, compressed (JPEG or raw) images, colour images, a
    /// zero image count or size, and any structure cut off by the end of the file.
    pub fn open(path: &Path) -> Result<Self, CineError> {
        let io = |source| CineError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let mut reader = Reader {
            path,
            file: &mut file,
            len,
        };
        let unsupported = |field, value, reason| unsupported(path, field, value, reason);

        let h = reader.read(0, CINE_HEADER_SIZE, "CINEFILEHEADER")?;
        let h = Block { bytes: &h };
        if &h.bytes[0..2] != b"CI" {
            return Err(unsupported(
                "CINEFILEHEADER.Type",
                format!("{:?}", String::from_utf8_lossy(&h.bytes[0..2])),
                "not a Phantom cine file (expected \"CI\")",
            ));
        }
        let header_size = h.u16(2);
        if usize::from(header_size) != CINE_HEADER_SIZE {
            return Err(unsupported(
                "CINEFILEHEADER.Headersize",
                header_size.to_string(),
                "expected 44",
            ));
        }
        let compression = h.u16(4);
        let version = h.u16(6);
        if version != 1 {
            return Err(unsupported(
                "CINEFILEHEADER.Version",
                version.to_string(),
                "unknown version (this reader knows version 1)",
            ));
        }
        if compression != 0 {
            return Err(unsupported(
                "CINEFILEHEADER.Compression",
                compression.to_string(),
                "only uncompressed images (0) are read; 1 is JPEG, 2 uninterpolated colour",
            ));
        }
        let first_movie_image = h.i32(8);
        let total_image_count = h.u32(12);
        let first_image_no = h.i32(16);
        let image_count = h.u32(20);
        let off_image_header = u64::from(h.u32(24));
        let off_setup = u64::from(h.u32(28));
        let off_image_offsets = u64::from(h.u32(32));
        let trigger = h.u64(36);
        if image_count == 0 {
            return Err(unsupported(
                "CINEFILEHEADER.ImageCount",
                "0".into(),
                "the file holds no image",
            ));
        }

        let (width, height, bit_count) = read_bitmap_header(&mut reader, off_image_header)?;
        let SetupFields {
            len: setup_len,
            frame_rate,
            software_version,
            real_bpp,
            decimation,
            shutter,
        } = read_setup(&mut reader, off_setup)?;

        let image_offsets = {
            let n = image_count as usize;
            let bytes = reader.read(
                off_image_offsets,
                n.saturating_mul(8),
                "image offsets (pImage)",
            )?;
            bytes
                .chunks_exact(8)
                .map(|c| Block { bytes: c }.u64(0))
                .collect::<Vec<_>>()
        };

        let tags_start = off_setup + setup_len as u64;
        let (stamps, exposures) = if tags_start < off_image_offsets {
            let tags = reader.read(
                tags_start,
                (off_image_offsets - tags_start) as usize,
                "tagged blocks",
            )?;
            (
                read_stamps(
                    path,
                    &tags,
                    image_count,
                    i64::from(first_image_no) - i64::from(first_movie_image),
                    total_image_count,
                )?,
                read_exposures(path, &tags, image_count)?,
            )
        } else {
            (None, None)
        };
        let exposure = exposures
            .map(|e| (e, "tagged block 1003 (image exposures)"))
            .or(shutter);
        if stamps.as_ref().is_none_or(|s| s.len() < 2) && frame_rate == 0 {
            return Err(unsupported(
                "SETUP.FrameRate",
                "0".into(),
                "no frame rate and fewer than 2 time stamps: frame times unknown",
            ));
        }

        Ok(Self {
            path: path.to_path_buf(),
            file,
            len,
            header: CineHeader {
                version,
                first_movie_image,
                total_image_count,
                first_image_no,
                image_count,
                width,
                height,
                bit_count,
                frame_rate_hz: f64::from(frame_rate),
                software_version,
                real_bpp,
                decimation,
                trigger_time: ((trigger >> 32) as u32, trigger as u32),
                exposure,
            },
            stamps,
            image_offsets,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The header fields read.
    pub fn header(&self) -> &CineHeader {
        &self.header
    }

    /// Number of saved images (frames).
    pub fn len(&self) -> usize {
        self.image_offsets.len()
    }

    /// Always false: a cine file without images is refused by [`CineFile::open`].
    pub fn is_empty(&self) -> bool {
        self.image_offsets.is_empty()
    }

    /// Image number of frame `k`, counted from the trigger image 0.
    pub fn image_number(&self, k: usize) -> i64 {
        i64::from(self.header.first_image_no) + k as i64
    }

    /// Whether the file carries per-frame time stamps (tagged block 1002 or 1001).
    pub fn has_stamps(&self) -> bool {
        self.stamps.is_some()
    }

    /// Each frame's stamp minus the trigger time, seconds (`None` without stamps).
    /// Computed from the integer seconds and fractions apart, so no precision is
    /// lost to the epoch offset.
    pub fn stamp_times_s(&self) -> Option<Vec<f64>> {
        let (ts, tf) = self.header.trigger_time;
        self.stamps.as_ref().map(|stamps| {
            stamps
                .iter()
                .map(|&s| {
                    let (ss, sf) = ((s >> 32) as i64, (s & 0xffff_ffff) as i64);
                    (ss - i64::from(ts)) as f64 + (sf - i64::from(tf)) as f64 / 4_294_967_296.0
                })
                .collect()
        })
    }

    /// Median spacing of the stamps, seconds (`None` without stamps or with one frame).
    pub fn median_stamp_interval_s(&self) -> Option<f64> {
        let t = self.stamp_times_s()?;
        if t.len() < 2 {
            return None;
        }
        let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        d.sort_by(f64::total_cmp);
        let m = d.len() / 2;
        Some(if d.len() % 2 == 1 {
            d[m]
        } else {
            0.5 * (d[m - 1] + d[m])
        })
    }

    /// How many recorded frames one saved frame stands for: the median stamp
    /// interval times the header's recording rate, rounded (10 for PIMS's
    /// `cine_781.cine`, 1 for a film saved whole). `None` without stamps, or when
    /// the ratio is not within 2 % of a whole number.
    pub fn saved_every(&self) -> Option<u32> {
        let m = self.median_stamp_interval_s()?;
        let ratio = m * self.header.frame_rate_hz;
        let k = ratio.round();
        (k >= 1.0 && (ratio - k).abs() <= 0.02 * k && k < f64::from(u32::MAX)).then_some(k as u32)
    }

    /// Frame period of the saved frames, seconds: the median stamp interval, else
    /// `1 / FrameRate`.
    pub fn saved_period_s(&self) -> f64 {
        self.median_stamp_interval_s()
            .filter(|m| m.is_finite() && *m > 0.0)
            .unwrap_or(1.0 / self.header.frame_rate_hz)
    }

    /// Reads frame `k` (0-based among the saved images) as a grey [`Frame`], row 0
    /// at the top: 8-bit images as [`BitDepth::Eight`], 16-bit and unpacked 10/12-bit
    /// images as [`BitDepth::Sixteen`] holding the camera's values (e.g. 0..4095 for
    /// a 12-bit sensor), unscaled.
    pub fn read_frame(&mut self, k: usize) -> Result<Frame, CineError> {
        let path = self.path.clone();
        let Some(&start) = self.image_offsets.get(k) else {
            return Err(CineError::Unsupported {
                path,
                field: "frame index",
                value: k.to_string(),
                reason: "beyond ImageCount",
            });
        };
        let (w, h) = (self.header.width, self.header.height);
        let mut reader = Reader {
            path: &path,
            file: &mut self.file,
            len: self.len,
        };
        let what = |s: &str| format!("image {k} {s} (at byte {start})");
        let a = reader.read(start, 4, &what("annotation size"))?;
        let annotation = Block { bytes: &a }.u32(0) as u64;
        if annotation < 8 {
            return Err(CineError::Unsupported {
                path: path.clone(),
                field: "image annotation size",
                value: format!("{annotation} (image {k})"),
                reason: "must be at least 8 bytes",
            });
        }
        let s = reader.read(start + annotation - 4, 4, &what("image size"))?;
        let size = Block { bytes: &s }.u32(0) as usize;
        let pixels = w * h;
        let bits = (size * 8) / pixels;
        if size * 8 != bits * pixels || !matches!(bits, 8 | 10 | 12 | 16) {
            return Err(CineError::Unsupported {
                path: path.clone(),
                field: "image size",
                value: format!("{size} bytes for {w} x {h} px (image {k})"),
                reason: "not 8 or 16 bits per pixel, nor 10 or 12 bits packed",
            });
        }
        let raw = reader.read(start + annotation, size, &what("pixels"))?;
        let (depth, mut data): (BitDepth, Vec<u16>) = match bits {
            8 => (BitDepth::Eight, raw.iter().map(|&v| u16::from(v)).collect()),
            16 => (
                BitDepth::Sixteen,
                raw.chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect(),
            ),
            10 => (BitDepth::Sixteen, unpack_10(&raw)),
            _ => (BitDepth::Sixteen, unpack_12(&raw)),
        };
        data.truncate(pixels);
        if bits == 8 || bits == 16 {
            // Bottom-up rows (a DIB): the file's first row is the bottom one.
            let flipped: Vec<u16> = data.chunks_exact(w).rev().flatten().copied().collect();
            data = flipped;
        }
        Frame::new(w, h, depth, data).map_err(|e| CineError::Unsupported {
            path: path.clone(),
            field: "image data",
            value: format!("image {k}"),
            reason: if matches!(e, crate::frame::FrameError::SampleOutOfRange { .. }) {
                "a sample exceeds the bit depth"
            } else {
                "wrong number of samples"
            },
        })
    }

    /// Reads every frame, in order.
    pub fn read_frames(&mut self) -> Result<Vec<Frame>, CineError> {
        (0..self.len()).map(|k| self.read_frame(k)).collect()
    }
}

/// `BITMAPINFOHEADER` at `at` (module docs): the image width and height, px, and
/// `biBitCount`, checked (grey 8 or 16 bits, 1..=65536 px).
fn read_bitmap_header(reader: &mut Reader<'_>, at: u64) -> Result<(usize, usize, u16), CineError> {
    let path = reader.path;
    let unsupported = |field, value, reason| unsupported(path, field, value, reason);
    let b = reader.read(at, BITMAP_INFO_SIZE, "BITMAPINFOHEADER")?;
    let b = Block { bytes: &b };
    let bi_size = b.u32(0);
    if bi_size as usize != BITMAP_INFO_SIZE {
        return Err(unsupported(
            "BITMAPINFOHEADER.biSize",
            bi_size.to_string(),
            "expected 40",
        ));
    }
    let (width, height) = (b.i32(4), b.i32(8));
    if width <= 0 || width > 1 << 16 {
        return Err(unsupported(
            "BITMAPINFOHEADER.biWidth",
            width.to_string(),
            "must be 1..=65536 px",
        ));
    }
    if height <= 0 || height > 1 << 16 {
        return Err(unsupported(
            "BITMAPINFOHEADER.biHeight",
            height.to_string(),
            "must be 1..=65536 px (bottom-up images)",
        ));
    }
    let bit_count = b.u16(14);
    match bit_count {
        8 | 16 => {}
        24 | 48 => {
            return Err(unsupported(
                "BITMAPINFOHEADER.biBitCount",
                bit_count.to_string(),
                "colour images are not read (grey 8 or 16 bits only)",
            ))
        }
        _ => {
            return Err(unsupported(
                "BITMAPINFOHEADER.biBitCount",
                bit_count.to_string(),
                "expected 8 or 16 (grey)",
            ))
        }
    }
    Ok((width as usize, height as usize, bit_count))
}

/// The SETUP fields read (module docs).
struct SetupFields {
    /// `Length`: the SETUP's size, bytes.
    len: usize,
    /// `FrameRate`, else `FrameRate16`.
    frame_rate: u32,
    software_version: Option<u32>,
    real_bpp: Option<u32>,
    decimation: Option<u32>,
    /// The shutter setting, s, and its field ([`shutter_setting`]).
    shutter: Option<(f64, &'static str)>,
}

/// The SETUP at `at`: its `Length` first, then every field it covers; a colour sensor
/// (CFA not 0) is refused.
fn read_setup(reader: &mut Reader<'_>, at: u64) -> Result<SetupFields, CineError> {
    let path = reader.path;
    let unsupported = |field, value, reason| unsupported(path, field, value, reason);
    // SETUP: its Length first, then every field it covers.
    let length_bytes = reader.read(at, OFF_SETUP_LENGTH + 2, "SETUP")?;
    let setup_len = usize::from(
        Block {
            bytes: &length_bytes,
        }
        .u16(OFF_SETUP_LENGTH),
    );
    if setup_len < OFF_SETUP_LENGTH + 2 {
        return Err(unsupported(
            "SETUP.Length",
            setup_len.to_string(),
            "shorter than the SETUP's own Length field",
        ));
    }
    let s = reader.read(at, setup_len, "SETUP")?;
    let s = Block { bytes: &s };
    let has = |at: usize| at + 4 <= setup_len;
    let frame_rate = if has(OFF_SETUP_FRAME_RATE) {
        s.u32(OFF_SETUP_FRAME_RATE)
    } else {
        u32::from(s.u16(OFF_SETUP_FRAME_RATE_16))
    };
    let field = |at: usize| has(at).then(|| s.u32(at));
    let software_version = field(OFF_SETUP_SOFTWARE_VERSION);
    let real_bpp = field(OFF_SETUP_REAL_BPP);
    let decimation = field(OFF_SETUP_DECIMATION);
    let shutter = shutter_setting(&field, s.u16(OFF_SETUP_SHUTTER_16));
    if let Some(cfa) = field(OFF_SETUP_CFA) {
        if cfa != 0 {
            return Err(unsupported(
                "SETUP.CFA",
                cfa.to_string(),
                "a colour sensor (colour filter array); only grey images (CFA 0) are read",
            ));
        }
    }
    Ok(SetupFields {
        len: setup_len,
        frame_rate,
        software_version,
        real_bpp,
        decimation,
        shutter,
    })
}

/// A field holding a value this reader does not accept.
fn unsupported(path: &Path, field: &'static str, value: String, reason: &'static str) -> CineError {
    CineError::Unsupported {
        path: path.to_path_buf(),
        field,
        value,
        reason,
    }
}

/// Bounded reads of a file, naming the structure when the file is too short.
struct Reader<'a> {
    path: &'a Path,
    file: &'a mut File,
    len: u64,
}

impl Reader<'_> {
    fn read(&mut self, start: u64, n: usize, field: &str) -> Result<Vec<u8>, CineError> {
        let end = start.saturating_add(n as u64);
        if end > self.len {
            return Err(CineError::Truncated {
                path: self.path.to_path_buf(),
                field: field.to_string(),
                start,
                end,
                len: self.len,
            });
        }
        let io = |source| CineError::Io {
            path: self.path.to_path_buf(),
            source,
        };
        self.file.seek(SeekFrom::Start(start)).map_err(io)?;
        let mut buf = vec![0u8; n];
        self.file.read_exact(&mut buf).map_err(io)?;
        Ok(buf)
    }
}

/// Walks the tagged blocks for the saved images' stamps: block 1002 (one per saved
/// image) first, else block 1001 (one per recorded image, the saved ones from
/// `first_saved`). A block of the right type with the wrong count is refused.
fn read_stamps(
    path: &Path,
    tags: &[u8],
    image_count: u32,
    first_saved: i64,
    total_image_count: u32,
) -> Result<Option<Vec<u64>>, CineError> {
    let mut at = 0usize;
    let mut total: Option<Vec<u64>> = None;
    while at + 8 <= tags.len() {
        let b = Block { bytes: &tags[at..] };
        let size = b.u32(0) as usize;
        let kind = b.u16(4);
        let more = b.u16(6);
        if size < 8 || at + size > tags.len() || kind == TAG_RANGE_DATA {
            break;
        }
        let data = &tags[at + 8..at + size];
        let stamps = || -> Vec<u64> {
            data.chunks_exact(8)
                .map(|c| Block { bytes: c }.u64(0))
                .collect()
        };
        if kind == TAG_IMAGE_TIME_ONLY {
            let s = stamps();
            if s.len() != image_count as usize {
                return Err(CineError::Unsupported {
                    path: path.to_path_buf(),
                    field: "tagged block 1002 (image time stamps)",
                    value: format!("{} stamps", s.len()),
                    reason: "expected one per saved image (ImageCount)",
                });
            }
            return Ok(Some(s));
        }
        if kind == TAG_IMAGE_TIME_TOTAL {
            total = Some(stamps());
        }
        if more == 0 {
            break;
        }
        at += size;
    }
    match total {
        None => Ok(None),
        Some(all) => {
            let n = image_count as usize;
            let ok = all.len() == total_image_count as usize
                && first_saved >= 0
                && first_saved as usize + n <= all.len();
            if !ok {
                return Err(CineError::Unsupported {
                    path: path.to_path_buf(),
                    field: "tagged block 1001 (recorded images' time stamps)",
                    value: format!("{} stamps", all.len()),
                    reason: "does not cover the saved images (TotalImageCount, FirstImageNo)",
                });
            }
            let from = first_saved as usize;
            Ok(Some(all[from..from + n].to_vec()))
        }
    }
}

/// The SETUP's shutter setting, s, and its field (module docs, "Exposure"): `ShutterNs`,
/// else `Shutter`, else `Shutter16` (`shutter_16`), the first that the SETUP holds and is
/// non-zero; `field` reads a u32 field where the SETUP covers it.
fn shutter_setting(
    field: &dyn Fn(usize) -> Option<u32>,
    shutter_16: u16,
) -> Option<(f64, &'static str)> {
    [
        (field(OFF_SETUP_SHUTTER_NS), 1e-9, "SETUP.ShutterNs"),
        (field(OFF_SETUP_SHUTTER), 1e-6, "SETUP.Shutter"),
        (Some(u32::from(shutter_16)), 1e-6, "SETUP.Shutter16"),
    ]
    .into_iter()
    .find_map(|(v, unit, name)| v.filter(|&v| v > 0).map(|v| (f64::from(v) * unit, name)))
}

/// The data of the first tagged block of type `kind` (the walk of [`read_stamps`]).
fn tagged_block(tags: &[u8], kind: u16) -> Option<&[u8]> {
    let mut at = 0usize;
    while at + 8 <= tags.len() {
        let b = Block { bytes: &tags[at..] };
        let size = b.u32(0) as usize;
        let this = b.u16(4);
        if size < 8 || at + size > tags.len() || this == TAG_RANGE_DATA {
            return None;
        }
        if this == kind {
            return Some(&tags[at + 8..at + size]);
        }
        if b.u16(6) == 0 {
            return None;
        }
        at += size;
    }
    None
}

/// The median of block 1003's per-image exposures, s (module docs, "Exposure"); a
/// block with another count than `ImageCount` is refused, and all-zero exposures read
/// as none.
fn read_exposures(path: &Path, tags: &[u8], image_count: u32) -> Result<Option<f64>, CineError> {
    let Some(data) = tagged_block(tags, TAG_EXPOSURE_ONLY) else {
        return Ok(None);
    };
    let mut units: Vec<u32> = data
        .chunks_exact(4)
        .map(|c| Block { bytes: c }.u32(0))
        .collect();
    if units.len() != image_count as usize {
        return Err(CineError::Unsupported {
            path: path.to_path_buf(),
            field: "tagged block 1003 (image exposures)",
            value: format!("{} exposures", units.len()),
            reason: "expected one per saved image (ImageCount)",
        });
    }
    units.sort_unstable();
    Ok(units
        .get(units.len() / 2)
        .filter(|&&u| u > 0)
        .map(|&u| f64::from(u) / 4_294_967_296.0))
}

/// 10-bit packed samples (4 in 5 bytes, most significant bits first) to u16,
/// after PIMS's `_ten2sixteen`.
fn unpack_10(raw: &[u8]) -> Vec<u16> {
    let mut out = Vec::with_capacity(raw.len() / 5 * 4);
    for c in raw.chunks_exact(5) {
        let a: [u16; 5] = [c[0], c[1], c[2], c[3], c[4]].map(u16::from);
        out.push(((a[0] & 0xff) << 2) | ((a[1] & 0xc0) >> 6));
        out.push(((a[1] & 0x3f) << 4) | ((a[2] & 0xf0) >> 4));
        out.push(((a[2] & 0x0f) << 6) | ((a[3] & 0xfc) >> 2));
        out.push(((a[3] & 0x03) << 8) | a[4]);
    }
    out
}

/// 12-bit packed samples (2 in 3 bytes, most significant bits first) to u16,
/// after PIMS's `_twelve2sixteen`.
fn unpack_12(raw: &[u8]) -> Vec<u16> {
    let mut out = Vec::with_capacity(raw.len() / 3 * 2);
    for c in raw.chunks_exact(3) {
        let a: [u16; 3] = [c[0], c[1], c[2]].map(u16::from);
        out.push(((a[0] & 0xff) << 4) | ((a[1] & 0xf0) >> 4));
        out.push(((a[1] & 0x0f) << 8) | a[2]);
    }
    out
}

/// What [`write_cine`] writes besides the frames.
#[derive(Debug, Clone, PartialEq)]
pub struct CineWriteSpec {
    /// Header frame rate (recording rate), frames/s.
    pub frame_rate_hz: u32,
    /// Number of the first saved image, from the trigger image 0.
    pub first_image_no: i32,
    /// Trigger time, TIME64 (Unix seconds in the upper 32 bits).
    pub trigger_time: u64,
    /// One TIME64 stamp per frame (tagged block 1002), or none.
    pub stamps: Option<Vec<u64>>,
    /// Pack 16-bit frames as 10 or 12 bits (`None`: one u8 or u16 per pixel).
    pub packed_bits: Option<u8>,
}

/// TIME64 of `seconds` after the Unix epoch (non-negative, below 2^32 s).
pub fn time64(seconds: f64) -> u64 {
    let s = seconds.floor();
    let f = ((seconds - s) * 4_294_967_296.0)
        .round()
        .min(4_294_967_295.0);
    ((s as u64) << 32) | f as u64
}

/// The TIME64 `seconds` after (before, when negative) the TIME64 `base`, computed
/// in 2^-32 s units so that no precision is lost to the epoch offset (a double holds
/// a 2020 Unix time only to 2^-22 s).
pub fn time64_offset(base: u64, seconds: f64) -> u64 {
    let ticks = (seconds * 4_294_967_296.0).round() as i64;
    base.wrapping_add_signed(ticks)
}

/// Writes `frames` (all of one size and bit depth) as a minimal version-1 grey
/// `.cine` file of the layout [`CineFile::open`] reads (the full SETUP size of
/// PIMS's field list, zero where not set), atomically. For tests and for exporting
/// synthetic films; a camera's files carry many more SETUP fields.
pub fn write_cine(
    path: &Path,
    frames: &[Frame],
    spec: &CineWriteSpec,
) -> Result<(), beadfit_core::output::OutputError> {
    beadfit_core::output::write_file_atomic(path, &cine_bytes(frames, spec))
}

/// The bytes [`write_cine`] writes. Frames of other sizes than the first are
/// written with their own size, which the reader then refuses.
pub fn cine_bytes(frames: &[Frame], spec: &CineWriteSpec) -> Vec<u8> {
    let (w, h, bits) = frames
        .first()
        .map(|f| (f.width(), f.height(), f.bit_depth().bits()))
        .unwrap_or((1, 1, 8));
    let n = frames.len();
    let stamps_len = spec.stamps.as_ref().map_or(0, |s| 8 + 8 * s.len());
    let off_image_header = CINE_HEADER_SIZE;
    let off_setup = off_image_header + BITMAP_INFO_SIZE;
    let off_image_offsets = off_setup + SETUP_SIZE + stamps_len;
    let first_image = off_image_offsets + 8 * n;
    let stored_bits = spec.packed_bits.map_or(usize::from(bits), usize::from);
    let image_size = w * h * stored_bits / 8;
    let annotation = 8usize;

    let mut out = Vec::with_capacity(first_image + n * (annotation + image_size));
    let put16 = |o: &mut Vec<u8>, v: u16| o.extend_from_slice(&v.to_le_bytes());
    let put32 = |o: &mut Vec<u8>, v: u32| o.extend_from_slice(&v.to_le_bytes());
    out.extend_from_slice(b"CI");
    put16(&mut out, CINE_HEADER_SIZE as u16);
    put16(&mut out, 0); // Compression
    put16(&mut out, 1); // Version
    out.extend_from_slice(&spec.first_image_no.to_le_bytes()); // FirstMovieImage
    put32(&mut out, n as u32); // TotalImageCount
    out.extend_from_slice(&spec.first_image_no.to_le_bytes());
    put32(&mut out, n as u32);
    put32(&mut out, off_image_header as u32);
    put32(&mut out, off_setup as u32);
    put32(&mut out, off_image_offsets as u32);
    out.extend_from_slice(&spec.trigger_time.to_le_bytes());

    put32(&mut out, BITMAP_INFO_SIZE as u32);
    out.extend_from_slice(&(w as i32).to_le_bytes());
    out.extend_from_slice(&(h as i32).to_le_bytes());
    put16(&mut out, 1); // biPlanes
    put16(&mut out, u16::from(bits));
    put32(&mut out, if spec.packed_bits.is_some() { 256 } else { 0 });
    put32(&mut out, image_size as u32);
    out.extend_from_slice(&[0u8; 16]);

    let mut setup = vec![0u8; SETUP_SIZE];
    let set16 =
        |s: &mut Vec<u8>, at: usize, v: u16| s[at..at + 2].copy_from_slice(&v.to_le_bytes());
    let set32 =
        |s: &mut Vec<u8>, at: usize, v: u32| s[at..at + 4].copy_from_slice(&v.to_le_bytes());
    set16(
        &mut setup,
        OFF_SETUP_FRAME_RATE_16,
        spec.frame_rate_hz.min(65535) as u16,
    );
    set16(&mut setup, OFF_SETUP_LENGTH, SETUP_SIZE as u16);
    set32(&mut setup, OFF_SETUP_FRAME_RATE, spec.frame_rate_hz);
    set32(&mut setup, OFF_SETUP_SOFTWARE_VERSION, 702);
    set32(&mut setup, OFF_SETUP_REAL_BPP, stored_bits as u32);
    set32(&mut setup, OFF_SETUP_DECIMATION, 1);
    out.extend_from_slice(&setup);

    if let Some(stamps) = &spec.stamps {
        put32(&mut out, stamps_len as u32);
        put16(&mut out, TAG_IMAGE_TIME_ONLY);
        put16(&mut out, 0);
        for s in stamps {
            out.extend_from_slice(&s.to_le_bytes());
        }
    }
    for k in 0..n {
        let at = first_image + k * (annotation + image_size);
        out.extend_from_slice(&(at as u64).to_le_bytes());
    }
    for f in frames {
        put32(&mut out, annotation as u32);
        put32(&mut out, (f.width() * f.height() * stored_bits / 8) as u32);
        match spec.packed_bits {
            None => {
                let rows: Vec<&[u16]> = f.data().chunks_exact(f.width()).rev().collect();
                for row in rows {
                    for &v in row {
                        if bits == 8 {
                            out.push(v as u8);
                        } else {
                            out.extend_from_slice(&v.to_le_bytes());
                        }
                    }
                }
            }
            Some(10) => {
                for c in f.data().chunks(4) {
                    let mut v = [0u16; 4];
                    v[..c.len()].copy_from_slice(c);
                    out.push((v[0] >> 2) as u8);
                    out.push((((v[0] & 0x3) << 6) | (v[1] >> 4)) as u8);
                    out.push((((v[1] & 0xf) << 4) | (v[2] >> 6)) as u8);
                    out.push((((v[2] & 0x3f) << 2) | (v[3] >> 8)) as u8);
                    out.push((v[3] & 0xff) as u8);
                }
            }
            Some(_) => {
                for c in f.data().chunks(2) {
                    let mut v = [0u16; 2];
                    v[..c.len()].copy_from_slice(c);
                    out.push((v[0] >> 4) as u8);
                    out.push((((v[0] & 0xf) << 4) | (v[1] >> 8)) as u8);
                    out.push((v[1] & 0xff) as u8);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: usize, h: usize, depth: BitDepth, max: u16) -> Frame {
        let data = (0..w * h)
            .map(|i| ((i as u32 * 7919 + 13) % (u32::from(max) + 1)) as u16)
            .collect();
        Frame::new(w, h, depth, data).expect("frame")
    }

    fn spec(packed_bits: Option<u8>) -> CineWriteSpec {
        CineWriteSpec {
            frame_rate_hz: 1000,
            first_image_no: -3,
            trigger_time: time64(1_500_000_000.5),
            stamps: None,
            packed_bits,
        }
    }

    #[test]
    fn written_files_should_read_back_exactly_8_16_and_packed_10_12_bit() {
        let tmp = tempfile::tempdir().expect("tempdir");
        for (depth, max, packed) in [
            (BitDepth::Eight, 255, None),
            (BitDepth::Sixteen, 65535, None),
            (BitDepth::Sixteen, 1023, Some(10)),
            (BitDepth::Sixteen, 4095, Some(12)),
        ] {
            let frames = vec![frame(8, 5, depth, max), frame(8, 5, depth, max / 3)];
            let path = tmp.path().join(format!("{}-{packed:?}.cine", depth.bits()));
            write_cine(&path, &frames, &spec(packed)).expect("write");
            let mut c = CineFile::open(&path).expect("open");
            assert_eq!(c.read_frames().expect("frames"), frames, "{packed:?}");
            assert!(!c.has_stamps());
            assert_eq!(c.image_number(1), -2);
            assert_eq!(c.saved_period_s(), 1e-3);
        }
    }

    #[test]
    fn rows_should_be_stored_bottom_up_for_8_and_16_bit_images() {
        let f = frame(3, 2, BitDepth::Eight, 255);
        let bytes = cine_bytes(std::slice::from_ref(&f), &spec(None));
        // One image of 6 bytes at the end; its first stored row is the frame's last.
        let stored = &bytes[bytes.len() - 6..];
        let top: Vec<u8> = f.row(0).expect("row").iter().map(|&v| v as u8).collect();
        let bottom: Vec<u8> = f.row(1).expect("row").iter().map(|&v| v as u8).collect();
        assert_eq!(&stored[..3], bottom.as_slice());
        assert_eq!(&stored[3..], top.as_slice());
    }

    #[test]
    fn ten_and_twelve_bit_unpacking_should_follow_pims_bit_order() {
        // PIMS _ten2sixteen: b0 = (a0 << 2) | (a1 >> 6), ...
        assert_eq!(
            unpack_10(&[0xff, 0xc0, 0x00, 0x00, 0x01]),
            vec![1023, 0, 0, 1]
        );
        assert_eq!(unpack_12(&[0xab, 0xcd, 0xef]), vec![0xabc, 0xdef]);
    }

    #[test]
    fn a_missing_file_should_be_named() {
        let err = CineFile::open(Path::new("/nonexistent/x.cine")).expect_err("missing");
        assert!(matches!(err, CineError::Io { .. }));
        assert!(err.to_string().contains("/nonexistent/x.cine"));
    }
}
