//! The camera view's state: the newest preview of what the camera sees,
//! with its pixels read, and the camera's newest status.

use std::time::Instant;

use laser_bus::hw::{HwCameraPreview, PreviewError};

/// A camera preview with its pixels read.
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    /// What `hw/camera/preview` said, without its pixels' text.
    pub preview: HwCameraPreview,
    /// `width * height` grey levels, rows from the top.
    pub pixels: Vec<u8>,
}

impl Picture {
    /// Reads the pixels of `preview`.
    ///
    /// # Errors
    /// Its pixels are not what it says they are.
    pub fn new(mut preview: HwCameraPreview) -> Result<Self, PreviewError> {
        let pixels = preview.pixels()?;
        preview.data.clear();
        Ok(Self { preview, pixels })
    }

    /// The grey level at picture px (x, y), or `None` outside.
    #[must_use]
    pub fn at(&self, x: usize, y: usize) -> Option<u8> {
        let w = self.preview.width as usize;
        (x < w)
            .then(|| self.pixels.get(y * w + x).copied())
            .flatten()
    }
}

impl super::App {
    /// A preview came.
    pub(super) fn on_preview(&mut self, p: Picture, now: Instant) {
        self.picture = Some((p, now));
    }

    /// Whether the camera view is shown (its previews are wanted).
    #[must_use]
    pub fn watching_camera(&self) -> bool {
        self.view == super::View::Camera && self.fleet.is_none() && self.replay.is_none()
    }
}
