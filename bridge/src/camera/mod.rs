//! The camera, the paper's sensor: frames in, the laser dot out. Blob
//! analysis finds the dot ([`blob`]), the calibration maps it onto the
//! paper's screen pixels ([`calib`], through a [`homography`]), and a
//! virtual webcam renders frames with a known truth ([`render`]) for the
//! emulated gimbal and the tests. No I/O here: callers bring the frames
//! (decoded by [`decode`]) and their times.

pub mod avi;
pub mod blob;
pub mod calib;
pub mod calibrate;
pub mod decode;
pub mod frame;
pub mod homography;
pub mod preview;
pub mod render;
pub mod source;
pub mod track;
pub mod yuyv;

pub use blob::{Blob, BlobParams, Detection, Miss, detect};
pub use calib::{Calibration, CalibrationError, CalibrationFile};
pub use frame::{Frame, FrameError};
pub use homography::{Homography, HomographyError, Point};
pub use render::{Look, Truth, render};
pub use source::SourceSpec;
pub use track::{Tracked, track};

#[cfg(test)]
mod tests;
