//! Frames from image files: PNG and JPEG, by their content (not their
//! name), with a bound on their size before any pixel is decoded.

use thiserror::Error;

use super::frame::{Frame, FrameError, MAX_SIDE_PX};

/// Why bytes gave no frame.
#[derive(Debug, Error)]
pub enum DecodeError {
    /// Neither PNG nor JPEG.
    #[error("not a PNG or JPEG image")]
    Format,
    /// The header says a size no frame may have.
    #[error("an image of {0}x{1} px: each side must be 1 to {MAX_SIDE_PX} px")]
    Size(u32, u32),
    /// The image is damaged or cut short.
    #[error("a damaged image: {0}")]
    Damaged(String),
    /// The pixels make no frame.
    #[error(transparent)]
    Frame(#[from] FrameError),
}

/// The frame in `bytes` (PNG or JPEG), in RGB.
pub fn decode(bytes: &[u8]) -> Result<Frame, DecodeError> {
    let format = image::guess_format(bytes).map_err(|_| DecodeError::Format)?;
    if !matches!(format, image::ImageFormat::Png | image::ImageFormat::Jpeg) {
        return Err(DecodeError::Format);
    }
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE_PX as u32);
    limits.max_image_height = Some(MAX_SIDE_PX as u32);
    limits.max_alloc = Some((MAX_SIDE_PX * MAX_SIDE_PX * 4) as u64);
    reader.limits(limits);
    let image = reader.decode().map_err(|e| match e {
        image::ImageError::Limits(_) => {
            let (w, h) = image::ImageReader::with_format(std::io::Cursor::new(bytes), format)
                .into_dimensions()
                .unwrap_or((0, 0));
            DecodeError::Size(w, h)
        }
        other => DecodeError::Damaged(other.to_string()),
    })?;
    let rgb = image.into_rgb8();
    let (w, h) = rgb.dimensions();
    Ok(Frame::new(w as usize, h as usize, rgb.into_raw())?)
}
