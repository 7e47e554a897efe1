//! One grayscale camera frame and its bit depth (the crate docs, "Frame geometry", give
//! the coordinate convention).

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Bit depth of a frame's samples.
///
/// The paper's camera records 8-bit frames (`I = 2^8 - 1 = 255` at full light);
/// 16-bit is offered for cameras and file formats that keep more levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub enum BitDepth {
    /// 8 bits per sample, values `0..=255`.
    Eight,
    /// 16 bits per sample, values `0..=65535`.
    Sixteen,
}

impl BitDepth {
    /// Largest sample value: 255 or 65535.
    pub fn max_value(self) -> u16 {
        match self {
            BitDepth::Eight => u8::MAX as u16,
            BitDepth::Sixteen => u16::MAX,
        }
    }

    /// Number of bits, 8 or 16.
    pub fn bits(self) -> u8 {
        match self {
            BitDepth::Eight => 8,
            BitDepth::Sixteen => 16,
        }
    }

    /// Factor from grey levels of the 8-bit scale to this depth's sample values
    /// (1 for 8-bit, 257 for 16-bit, so that 255 maps to 65535).
    pub fn scale_from_8bit(self) -> f64 {
        f64::from(self.max_value()) / 255.0
    }
}

impl TryFrom<u8> for BitDepth {
    type Error = String;
    fn try_from(bits: u8) -> Result<Self, Self::Error> {
        match bits {
            8 => Ok(BitDepth::Eight),
            16 => Ok(BitDepth::Sixteen),
            other => Err(format!("bit depth must be 8 or 16, got {other}")),
        }
    }
}

impl From<BitDepth> for u8 {
    fn from(depth: BitDepth) -> u8 {
        depth.bits()
    }
}

/// Why a [`Frame`] could not be built.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// Width or height is zero.
    #[error("frame size must be at least 1 x 1 pixels, got {width} x {height}")]
    EmptyFrame {
        /// Requested width in pixels.
        width: usize,
        /// Requested height in pixels.
        height: usize,
    },
    /// The sample buffer does not hold `width * height` samples.
    #[error("frame of {width} x {height} pixels needs {expected} samples, got {found}")]
    WrongLength {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Length of the buffer given.
        found: usize,
    },
    /// A sample exceeds the bit depth's maximum (only possible for 8-bit frames).
    #[error("sample {value} at index {index} exceeds the {bits}-bit maximum")]
    SampleOutOfRange {
        /// Index of the sample in row-major order.
        index: usize,
        /// The offending value.
        value: u16,
        /// Bit depth of the frame.
        bits: u8,
    },
}

/// One grayscale camera frame: `width x height` samples in row-major order, row 0
/// at the top (see the module docs for the coordinate convention).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    width: usize,
    height: usize,
    bit_depth: BitDepth,
    data: Vec<u16>,
}

impl Frame {
    /// A frame from samples known to fit (the virtual camera's, clamped to the bit
    /// depth's range): no check beyond a debug assertion of the buffer's length.
    pub(crate) fn from_valid_samples(
        width: usize,
        height: usize,
        bit_depth: BitDepth,
        data: Vec<u16>,
    ) -> Frame {
        debug_assert_eq!(data.len(), width * height);
        Frame {
            width,
            height,
            bit_depth,
            data,
        }
    }

    /// Builds a frame, checking the buffer length and that every sample fits the
    /// bit depth.
    pub fn new(
        width: usize,
        height: usize,
        bit_depth: BitDepth,
        data: Vec<u16>,
    ) -> Result<Self, FrameError> {
        if width == 0 || height == 0 {
            return Err(FrameError::EmptyFrame { width, height });
        }
        let expected = width.saturating_mul(height);
        if data.len() != expected {
            return Err(FrameError::WrongLength {
                width,
                height,
                expected,
                found: data.len(),
            });
        }
        let max = bit_depth.max_value();
        if let Some((index, &value)) = data.iter().enumerate().find(|(_, &v)| v > max) {
            return Err(FrameError::SampleOutOfRange {
                index,
                value,
                bits: bit_depth.bits(),
            });
        }
        Ok(Self {
            width,
            height,
            bit_depth,
            data,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Bit depth of the samples.
    pub fn bit_depth(&self) -> BitDepth {
        self.bit_depth
    }

    /// All samples, row-major, row 0 at the top.
    pub fn data(&self) -> &[u16] {
        &self.data
    }

    /// The samples of pixel row `row` (0 = top); `None` past the last row.
    pub fn row(&self, row: usize) -> Option<&[u16]> {
        if row >= self.height {
            return None;
        }
        let start = row * self.width;
        self.data.get(start..start + self.width)
    }

    /// The sample at column `x`, row `y`; `None` outside the frame.
    pub fn get(&self, x: usize, y: usize) -> Option<u16> {
        if x >= self.width {
            return None;
        }
        self.row(y).map(|r| r[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn frame_new_should_refuse_wrong_length_and_out_of_range_samples() {
        assert!(matches!(
            Frame::new(2, 2, BitDepth::Eight, vec![0; 3]),
            Err(FrameError::WrongLength { .. })
        ));
        assert!(matches!(
            Frame::new(2, 1, BitDepth::Eight, vec![0, 256]),
            Err(FrameError::SampleOutOfRange {
                index: 1,
                value: 256,
                ..
            })
        ));
        assert!(matches!(
            Frame::new(0, 1, BitDepth::Eight, vec![]),
            Err(FrameError::EmptyFrame { .. })
        ));
        assert!(Frame::new(2, 1, BitDepth::Sixteen, vec![0, 65535]).is_ok());
    }

    #[test]
    fn bit_depth_should_deserialize_only_from_8_or_16() {
        assert_eq!(BitDepth::try_from(8u8), Ok(BitDepth::Eight));
        assert_eq!(BitDepth::try_from(16u8), Ok(BitDepth::Sixteen));
        assert!(BitDepth::try_from(12u8).is_err());
        assert_abs_diff_eq!(BitDepth::Sixteen.scale_from_8bit(), 257.0, epsilon = 1e-12);
    }
}
