//! A camera frame: 8-bit RGB, rows from the top, pixel centres at whole
//! coordinates (the pixel in column `i` and row `j` covers `i - 0.5` to
//! `i + 0.5` and `j - 0.5` to `j + 0.5`, as OpenCV's moments count).

use thiserror::Error;

/// The largest side a frame may have, px: what a webcam gives with room
/// to spare, and a bound on what a bad file can make us allocate.
pub const MAX_SIDE_PX: usize = 8192;

/// Why bytes are no frame.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// A side is zero or above [`MAX_SIDE_PX`].
    #[error("a frame of {width}x{height} px: each side must be 1 to {MAX_SIDE_PX} px")]
    Size {
        /// Width, px.
        width: usize,
        /// Height, px.
        height: usize,
    },
    /// The pixels are not `width x height x 3` bytes.
    #[error("{got} bytes for a {width}x{height} RGB frame, which needs {needed}")]
    Length {
        /// Width, px.
        width: usize,
        /// Height, px.
        height: usize,
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        needed: usize,
    },
}

/// An RGB frame, 8 bits a channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Frame {
    /// The frame of `rgb` (row by row from the top, `r g b` per pixel).
    pub fn new(width: usize, height: usize, rgb: Vec<u8>) -> Result<Self, FrameError> {
        if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
            return Err(FrameError::Size { width, height });
        }
        let needed = width * height * 3;
        if rgb.len() != needed {
            return Err(FrameError::Length {
                width,
                height,
                got: rgb.len(),
                needed,
            });
        }
        Ok(Self { width, height, rgb })
    }

    /// A frame of one colour.
    pub fn filled(width: usize, height: usize, colour: [u8; 3]) -> Result<Self, FrameError> {
        let rgb = colour.repeat(width.saturating_mul(height).min(MAX_SIDE_PX * MAX_SIDE_PX));
        Self::new(width, height, rgb)
    }

    /// Width, px.
    #[must_use]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, px.
    #[must_use]
    pub fn height(&self) -> usize {
        self.height
    }

    /// The pixels, row by row from the top, `r g b` each.
    #[must_use]
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// The pixels to change.
    pub fn rgb_mut(&mut self) -> &mut [u8] {
        &mut self.rgb
    }

    /// The pixel in column `x`, row `y` (both inside the frame).
    #[must_use]
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Takes the pixels back.
    #[must_use]
    pub fn into_rgb(self) -> Vec<u8> {
        self.rgb
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_needs_three_bytes_a_pixel_and_sides_in_range() {
        assert!(Frame::new(2, 2, vec![0; 12]).is_ok());
        assert_eq!(
            Frame::new(2, 2, vec![0; 11])
                .expect_err("short")
                .to_string(),
            "11 bytes for a 2x2 RGB frame, which needs 12"
        );
        assert!(matches!(
            Frame::new(0, 2, vec![]),
            Err(FrameError::Size { .. })
        ));
        assert!(matches!(
            Frame::filled(MAX_SIDE_PX + 1, 1, [0; 3]),
            Err(FrameError::Size { .. })
        ));
        let f = Frame::filled(3, 2, [1, 2, 3]).expect("frame");
        assert_eq!(f.pixel(2, 1), [1, 2, 3]);
    }
}
