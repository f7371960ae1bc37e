//! Payloads of the hardware side: what amplifiers and the camera report,
//! what the bridge makes of them, and the gains and aim points it sends to
//! the real controller.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use twin::params::{Axis, Gains};

/// `hw/amp/<axis>`: one sample of a servo amplifier's telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwAmp {
    /// Hardware time, s (any origin, increasing).
    pub t_s: f64,
    /// Command voltage into the amplifier, V.
    pub v_cmd: f64,
    /// Amplifier output voltage, V.
    pub v_out: f64,
    /// Armature current, A.
    pub current_a: f64,
    /// Motor speed, rad/s.
    pub omega_rad_s: f64,
}

/// `hw/imu`: one sample of an IMU on the platform: the base's angular
/// rate in the base's frame (x along the line of sight at rest, y to the
/// right, z down).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwImu {
    /// Hardware time, s (any origin, increasing).
    pub t_s: f64,
    /// Roll rate p (about x), rad/s.
    pub p_rad_s: f64,
    /// Pitch rate q (about y), rad/s.
    pub q_rad_s: f64,
    /// Yaw rate r (about z), rad/s.
    pub r_rad_s: f64,
}

impl HwImu {
    /// Whether every number is finite.
    #[must_use]
    pub fn is_finite(&self) -> bool {
        [self.t_s, self.p_rad_s, self.q_rad_s, self.r_rad_s]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// `hw/camera`: one frame of the camera's blob tracker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwCamera {
    /// Capture time, s (the amplifiers' clock).
    pub t_s: f64,
    /// Frame number, increasing.
    pub frame: u64,
    /// Dot position, px from the left (`null` when not found).
    pub x_px: Option<f64>,
    /// Dot position, px from the bottom (`null` when not found).
    pub y_px: Option<f64>,
    /// Whether the tracker found the dot.
    pub found: bool,
}

/// A candidate dot of the camera's blob analysis: where it is in the
/// image and the figures its gates judged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraBlob {
    /// Its centre in the image, px from the left (pixel centres at whole
    /// numbers).
    pub x_img: f64,
    /// Its centre in the image, px from the top.
    pub y_img: f64,
    /// Pixels in it.
    pub area_px: usize,
    /// Its summed red excess, DN.
    pub strength: f64,
    /// Its largest red excess, DN.
    pub peak_dn: f64,
    /// Its pixels saturated in every channel (a white core).
    pub saturated_px: usize,
    /// Longest over shortest axis.
    pub elongation: f64,
    /// Part of its excess that is red only.
    pub red_share: f64,
}

/// `hw/camera/preview`: a small grey picture of what the camera sees and
/// what its tracker made of it, for a person to look at (the dashboard's
/// camera view). `laser camera --preview` sends a few a second, and only
/// while something subscribes to the key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwCameraPreview {
    /// The frame's capture time, s (the clock of `hw/camera`).
    pub t_s: f64,
    /// The frame's number (that of its `hw/camera` sample).
    pub frame: u64,
    /// The picture's width, px.
    pub width: u32,
    /// The picture's height, px.
    pub height: u32,
    /// Image pixels per picture pixel, both ways (the frame was
    /// `width * scale` px wide).
    pub scale: f64,
    /// How `data` holds the pixels: `mono8`, one byte (0 black, 255
    /// white) a pixel, rows from the top.
    pub encoding: String,
    /// The pixels, base64 (RFC 4648 with padding).
    pub data: String,
    /// The calibrated screen's outline in picture px (x from the left, y
    /// from the top), a closed path through its four corners and the
    /// lens's curve between them; empty without a calibration.
    pub screen: Vec<[f64; 2]>,
    /// The blob taken, in picture px (also when it is off the screen).
    pub dot: Option<[f64; 2]>,
    /// Whether the dot was found on the screen.
    pub found: bool,
    /// The dot, the paper's screen px from the left (when found).
    pub x_px: Option<f64>,
    /// The dot, px from the bottom (when found).
    pub y_px: Option<f64>,
    /// Why not, in one word (`no_dot`, `off_screen`, ... as
    /// `hw/camera/status` counts them).
    pub reason: Option<String>,
    /// The blob's figures.
    pub blob: Option<CameraBlob>,
}

/// Why a preview's pixels cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PreviewError {
    /// Not base64.
    #[error("the pixels are not base64: {0}")]
    Base64(String),
    /// An encoding other than `mono8`.
    #[error("encoding {0:?}: only mono8 is read")]
    Encoding(String),
    /// Not width x height bytes, or a picture too big to be a preview.
    #[error("{got} bytes for a {width}x{height} picture")]
    Size {
        /// Bytes in `data`.
        got: usize,
        /// The width said.
        width: u32,
        /// The height said.
        height: u32,
    },
}

/// The largest picture a preview may hold, px (1280x720 downscaled by 2
/// at least).
pub const PREVIEW_MAX_PX: usize = 640 * 360;

impl HwCameraPreview {
    /// Makes a `mono8` preview of `pixels` (rows from the top).
    #[must_use]
    pub fn mono8(width: u32, height: u32, pixels: &[u8]) -> Self {
        use base64::Engine as _;
        Self {
            t_s: 0.0,
            frame: 0,
            width,
            height,
            scale: 1.0,
            encoding: "mono8".into(),
            data: base64::engine::general_purpose::STANDARD.encode(pixels),
            screen: Vec::new(),
            dot: None,
            found: false,
            x_px: None,
            y_px: None,
            reason: None,
            blob: None,
        }
    }

    /// The pixels, checked against the size said.
    ///
    /// # Errors
    /// Not base64, not `mono8`, or not `width * height` bytes (at most
    /// [`PREVIEW_MAX_PX`]).
    pub fn pixels(&self) -> Result<Vec<u8>, PreviewError> {
        use base64::Engine as _;
        if self.encoding != "mono8" {
            return Err(PreviewError::Encoding(self.encoding.clone()));
        }
        let size = |got: usize| PreviewError::Size {
            got,
            width: self.width,
            height: self.height,
        };
        let px = (self.width as usize).saturating_mul(self.height as usize);
        if px > PREVIEW_MAX_PX || self.data.len() > PREVIEW_MAX_PX / 3 * 4 + 4 {
            return Err(size(self.data.len() / 4 * 3));
        }
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(&self.data)
            .map_err(|e| PreviewError::Base64(e.to_string()))?;
        if bytes.len() != px {
            return Err(size(bytes.len()));
        }
        Ok(bytes)
    }
}

/// `hw/camera/truth`: where the virtual webcam (`laser camera --source
/// render`) drew the dot in a frame, beside that frame's `hw/camera`
/// sample; what a test or a person compares the tracker with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwCameraTruth {
    /// The frame's capture time, s (that of its `hw/camera` sample).
    pub t_s: f64,
    /// The frame's number.
    pub frame: u64,
    /// The dot's centre over the exposure, the paper's screen px from
    /// the left.
    pub x_px: f64,
    /// And from the bottom.
    pub y_px: f64,
    /// Its centre in the image, px from the left.
    pub x_img: f64,
    /// And from the top.
    pub y_img: f64,
    /// Whether the centre is on the screen.
    pub on_screen: bool,
}

/// What `laser camera` says of its frames every second on
/// `hw/camera/status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HwCameraStatus {
    /// Where the frames come from (`file:...`, `render`).
    pub source: String,
    /// Frames read so far.
    pub frames: u64,
    /// Frames with the dot on the screen so far.
    pub found: u64,
    /// Previews sent on `hw/camera/preview` so far (none while nobody
    /// subscribes).
    #[serde(default)]
    pub previews: u64,
    /// Frames without it so far, by reason (`no_dot`, `none_fit`,
    /// `two_candidates`, `dark`, `overexposed`, `off_screen`, `size`,
    /// `decode`); reasons with none are left out.
    pub missed: std::collections::BTreeMap<String, u64>,
    /// The newest frame's capture time, s (the frames' own clock).
    pub last_t_s: Option<f64>,
    /// Over the last second: from each frame's capture to its sample on
    /// `hw/camera`, ms (`null` when the capture times are not on this
    /// host's clock: the virtual webcam's sim time).
    pub latency_ms: Option<Spread>,
    /// Over the last second: decoding and finding the dot in one frame,
    /// ms.
    pub processing_ms: Option<Spread>,
    /// Times the source failed and was opened again (a webcam unplugged,
    /// a driver error).
    #[serde(default)]
    pub reopened: u64,
    /// Why it last failed.
    #[serde(default)]
    pub last_error: Option<String>,
}

/// A spread of times, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Spread {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// Whether a source of telemetry is there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Presence {
    /// Never heard from.
    Absent,
    /// Heard from within its timeout.
    Live,
    /// Heard from, but not within its timeout.
    Stale,
}

/// What was refused from a source, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Rejected {
    /// Not a valid message at all (garbage, bad JSON, wrong size).
    pub malformed: u64,
    /// A field that is NaN or infinite.
    pub non_finite: u64,
    /// A timestamp not after the previous one of the same stream.
    pub out_of_order: u64,
    /// Over the source's rate limit.
    pub flood: u64,
    /// Dropped before the bridge's core looked at it: its queue was full
    /// (the core behind, or more queued bytes than the bridge holds).
    #[serde(default)]
    pub queue_full: u64,
}

impl Rejected {
    /// All refused messages.
    #[must_use]
    pub fn total(&self) -> u64 {
        self.malformed + self.non_finite + self.out_of_order + self.flood + self.queue_full
    }
}

/// One input of the bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SourceStatus {
    /// Its name (`zenoh`, `udp:0.0.0.0:9870`, `csv:trace.csv`).
    pub name: String,
    /// Live, stale or absent.
    pub presence: Presence,
    /// Messages accepted and passed on.
    pub accepted: u64,
    /// Messages refused, by reason.
    pub rejected: Rejected,
    /// The last reason a message was refused.
    pub last_error: Option<String>,
    /// Seconds since the last accepted message (`null`: never).
    pub age_s: Option<f64>,
    /// Times its clock restarted (jumped back far, or went on behind the
    /// last accepted time): its streams and the model started again.
    #[serde(default)]
    pub restarts: u64,
}

/// How the bridge compares the hardware with the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum BridgeMode {
    /// The model's plant is driven by the measured amplifier command; the
    /// residual is measured minus predicted (the paper's model check).
    #[default]
    Follow,
    /// The twin runs its own controller on the same aim point; the residual
    /// is between the two closed-loop pixel responses.
    Shadow,
}

/// `bridge/status`: the bridge and its sources, once a second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BridgeStatus {
    /// Mode of comparison.
    pub mode: BridgeMode,
    /// Seconds since the bridge started.
    pub uptime_s: f64,
    /// Every input.
    pub sources: Vec<SourceStatus>,
}

/// The comparison for one axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct AxisResidual {
    /// Measured motor speed, rad/s.
    pub omega_measured: Option<f64>,
    /// The model's motor speed, rad/s.
    pub omega_predicted: Option<f64>,
    /// Measured minus predicted, rad/s.
    pub omega_residual: Option<f64>,
    /// Measured dot position, px.
    pub px_measured: Option<f64>,
    /// The model's dot position, px.
    pub px_predicted: Option<f64>,
    /// Measured minus predicted, px.
    pub px_residual: Option<f64>,
}

/// `bridge/residual`: hardware against model, at each amplifier sample or
/// camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Residual {
    /// Hardware time, s.
    pub t_s: f64,
    /// Mode of comparison.
    pub mode: BridgeMode,
    /// Horizontal axis.
    pub yaw: AxisResidual,
    /// Vertical axis.
    pub pitch: AxisResidual,
}

/// The gains of both axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AxisGains {
    /// Horizontal axis.
    pub yaw: Gains,
    /// Vertical axis.
    pub pitch: Gains,
}

impl AxisGains {
    /// The gains of one axis.
    #[must_use]
    pub fn axis(&self, axis: Axis) -> &Gains {
        match axis {
            Axis::Yaw => &self.yaw,
            Axis::Pitch => &self.pitch,
        }
    }

    /// The gains of one axis, mutably.
    pub fn axis_mut(&mut self, axis: Axis) -> &mut Gains {
        match axis {
            Axis::Yaw => &mut self.yaw,
            Axis::Pitch => &mut self.pitch,
        }
    }
}

/// `hw/controller/gains`, and a `{"type": "gains", ..}` UDP datagram: new
/// gains of one axis for the real controller, sent by the bridge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwControllerGains {
    /// Number of the command, increasing; the controller's echo names it.
    pub seq: u64,
    /// The axis whose gains change.
    pub axis: Axis,
    /// Every gain of that axis.
    pub gains: Gains,
}

/// `hw/controller/aim`, and a `{"type": "aim", ..}` UDP datagram: a new aim
/// point for the real controller; a coordinate left out stays.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwControllerAim {
    /// Number of the command, increasing.
    pub seq: u64,
    /// Horizontal position (yaw), cm from the screen's left edge.
    pub x_cm: Option<f64>,
    /// Vertical position (pitch), cm from the screen's bottom edge.
    pub y_cm: Option<f64>,
}

/// A datagram from the bridge to a controller over UDP: one JSON object
/// with `"type": "gains"` or `"type": "aim"` and the fields of
/// [`HwControllerGains`] or [`HwControllerAim`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ControllerDatagram {
    /// New gains of one axis.
    Gains(HwControllerGains),
    /// A new aim point.
    Aim(HwControllerAim),
}

/// `hw/gains`, and the UDP reply to a gains datagram: the gains in force at
/// the real controller, as it echoes them after each change (and whenever
/// it likes, say at start).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HwGains {
    /// The `seq` of the last gains command applied (`null`: none, or a
    /// controller that does not number them).
    #[serde(default)]
    pub seq: Option<u64>,
    /// Hardware time at which these gains took effect, s (the amplifiers'
    /// clock; `null` when not known).
    #[serde(default)]
    pub t_s: Option<f64>,
    /// Horizontal axis.
    pub yaw: Gains,
    /// Vertical axis.
    pub pitch: Gains,
}

impl HwGains {
    /// The gains of both axes.
    #[must_use]
    pub fn gains(&self) -> AxisGains {
        AxisGains {
            yaw: self.yaw,
            pitch: self.pitch,
        }
    }
}

/// `hw/cmd/gains` reply: the controller echoed the new gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HwGainsReply {
    /// Always true.
    pub ok: bool,
    /// The axis that changed.
    pub axis: Axis,
    /// The gains in force at the controller, as it echoed them.
    pub applied: AxisGains,
    /// From forwarding the request to the controller's echo, ms (the
    /// bridge's clock).
    pub acked_in_ms: f64,
    /// The loop delay the guard assumed, ms.
    pub delay_ms: f64,
    /// Seconds of hardware time the bridge now watches the response for
    /// before these gains count as good.
    pub watch_s: f64,
}

/// `hw/cmd/aim` reply: the aim point was sent to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HwAimReply {
    /// Always true.
    pub ok: bool,
    /// What was sent (a coordinate left out stays).
    pub sent: HwControllerAim,
}

/// What the watch of a hardware gain change decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum HwEventKind {
    /// The response stayed healthy for the window: the gains are the new
    /// last good set.
    Kept,
    /// A rule tripped: the last good gains were sent back.
    RolledBack,
    /// The aim moved so often that nothing could be judged (every camera
    /// frame in a step's transient) for four windows: the gains stay in
    /// force, but do not become the last good set.
    NotJudged,
}

/// What tripped the watch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HwTrip {
    /// `rms_growth`, `limit_cycle`, `amp_limit` or `dot_lost`.
    pub rule: String,
    /// The axis it saw it on (`null` for the camera's dot as a whole).
    pub axis: Option<Axis>,
    /// The measured value (see `message` for its unit).
    pub value: f64,
    /// The limit it passed.
    pub limit: f64,
    /// The rule and the numbers, in words.
    pub message: String,
}

/// `hw/events`: the end of the watch of a hardware gain change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct HwEvent {
    /// Kept, rolled back or not judged.
    pub kind: HwEventKind,
    /// Hardware time of the decision, s (the telemetry's clock).
    pub t_s: f64,
    /// Hardware time the watch began, s.
    pub watched_from_t_s: f64,
    /// Wall-clock time of the decision at the bridge, s since 1970.
    pub unix_time_s: f64,
    /// What tripped (`null` when kept).
    pub trip: Option<HwTrip>,
    /// The gains watched.
    pub before: AxisGains,
    /// The gains in force after the decision: the same when kept, the last
    /// good set sent back when rolled back.
    pub after: AxisGains,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_datagrams_carry_their_type_and_refuse_unknown_fields() {
        let g = ControllerDatagram::Gains(HwControllerGains {
            seq: 3,
            axis: Axis::Pitch,
            gains: Gains::PAPER_TUNED,
        });
        let text = serde_json::to_string(&g).expect("JSON");
        assert!(
            text.starts_with(r#"{"type":"gains","seq":3,"axis":"pitch""#),
            "{text}"
        );
        assert_eq!(
            serde_json::from_str::<ControllerDatagram>(&text).ok(),
            Some(g)
        );
        let aim: ControllerDatagram =
            serde_json::from_str(r#"{"type": "aim", "seq": 1, "x_cm": 16.0, "y_cm": null}"#)
                .expect("aim");
        assert!(matches!(aim, ControllerDatagram::Aim(a) if a.x_cm == Some(16.0)));
        for bad in [
            r#"{"type": "gains", "seq": 1, "axis": "yaw", "gains": {"kp": 1, "ki": 0, "kd": 0, "n": 1}, "x": 1}"#,
            r#"{"type": "reset", "seq": 1}"#,
        ] {
            assert!(
                serde_json::from_str::<ControllerDatagram>(bad).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn an_echo_without_seq_or_time_reads() {
        let g = serde_json::to_string(&Gains::PAPER_TUNED).expect("JSON");
        let echo: HwGains =
            serde_json::from_str(&format!(r#"{{"yaw": {g}, "pitch": {g}}}"#)).expect("echo");
        assert_eq!((echo.seq, echo.t_s), (None, None));
        assert_eq!(echo.gains().axis(Axis::Pitch), &Gains::PAPER_TUNED);
    }
}
