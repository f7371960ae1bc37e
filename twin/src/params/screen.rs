//! The `[screen]` table: the screen the laser points at and its camera.

use serde::{Deserialize, Serialize};

use super::{InvalidValue, positive};

/// The screen the laser points at and the camera that watches it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScreenParams {
    /// Side of the square screen, cm. Default 30.3.
    pub size_cm: f64,
    /// Camera resolution along each side, px. Default 480.
    pub resolution_px: f64,
    /// Distance from the laser to the screen d, m. Default 3.6.
    pub distance_m: f64,
}

impl Default for ScreenParams {
    fn default() -> Self {
        Self::PAPER
    }
}

impl ScreenParams {
    /// The paper's screen: 30.3 cm, 480 px, 3.6 m away.
    pub const PAPER: Self = Self {
        size_cm: 30.3,
        resolution_px: 480.0,
        distance_m: 3.6,
    };

    /// The centre of the screen (the default aim point), cm.
    #[must_use]
    pub fn center_cm(&self) -> f64 {
        self.size_cm / 2.0
    }

    /// Centimetres per camera pixel.
    #[must_use]
    pub fn cm_per_px(&self) -> f64 {
        self.size_cm / self.resolution_px
    }

    /// Checks that every value is finite and positive.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        positive("size_cm", self.size_cm)?;
        positive("resolution_px", self.resolution_px)?;
        positive("distance_m", self.distance_m)
    }
}
