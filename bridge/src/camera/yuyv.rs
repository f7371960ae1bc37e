//! YUYV (YUV 4:2:2, the uncompressed format every UVC webcam offers) to
//! RGB: BT.601 with the limited range a webcam sends (Y 16-235, U and V
//! 16-240), two pixels sharing each U and V.

use super::frame::{Frame, FrameError};

/// Why YUYV bytes are no frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum YuyvError {
    /// Not two bytes a pixel, or an odd width.
    #[error("{got} bytes of YUYV for a {width}x{height} frame (2 a pixel, an even width)")]
    Size {
        /// Bytes given.
        got: usize,
        /// The width said.
        width: usize,
        /// The height said.
        height: usize,
    },
    /// The frame itself.
    #[error(transparent)]
    Frame(#[from] FrameError),
}

fn clamp(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// The RGB frame of `width x height` YUYV bytes (rows from the top; a
/// driver's padding after `width * height * 2` bytes is ignored).
///
/// # Errors
/// Too few bytes, an odd width, or a size out of a frame's range.
pub fn to_frame(width: usize, height: usize, bytes: &[u8]) -> Result<Frame, YuyvError> {
    let need = width.checked_mul(height).and_then(|n| n.checked_mul(2));
    let Some(need) = need.filter(|&n| n <= bytes.len() && width.is_multiple_of(2)) else {
        return Err(YuyvError::Size {
            got: bytes.len(),
            width,
            height,
        });
    };
    let mut rgb = Vec::with_capacity(width * height * 3);
    for q in bytes[..need].chunks_exact(4) {
        let (u, v) = (i32::from(q[1]) - 128, i32::from(q[3]) - 128);
        for y in [q[0], q[2]] {
            // Fixed point, 1/256ths: 1.164 (Y - 16), 1.596 V, 0.391 U +
            // 0.813 V, 2.018 U.
            let c = 298 * (i32::from(y) - 16) + 128;
            rgb.push(clamp((c + 409 * v) >> 8));
            rgb.push(clamp((c - 100 * u - 208 * v) >> 8));
            rgb.push(clamp((c + 516 * u) >> 8));
        }
    }
    Ok(Frame::new(width, height, rgb)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_black_and_red_come_out_as_such_and_short_or_odd_frames_are_refused() {
        // Two pixels a quad: white and black, then a red pair (BT.601's
        // red is Y 81, U 90, V 240).
        let bytes = [235, 128, 16, 128, 81, 90, 81, 240];
        let f = to_frame(4, 1, &bytes).expect("frame");
        assert_eq!(f.pixel(0, 0), [255, 255, 255]);
        assert_eq!(f.pixel(1, 0), [0, 0, 0]);
        let red = f.pixel(2, 0);
        assert!(red[0] >= 250 && red[1] <= 5 && red[2] <= 5, "{red:?}");
        assert_eq!(f.pixel(3, 0), red);
        // A driver's padding is ignored.
        let mut padded = bytes.to_vec();
        padded.extend([0; 16]);
        assert_eq!(to_frame(4, 1, &padded).expect("padded"), f);
        assert!(matches!(
            to_frame(4, 2, &bytes),
            Err(YuyvError::Size { got: 8, .. })
        ));
        assert!(to_frame(3, 1, &bytes[..6]).is_err());
        assert!(to_frame(usize::MAX, 2, &bytes).is_err());
    }
}
