//! Decoding telemetry: JSON lines, packed little-endian f64 frames with a
//! field layout from the configuration, and CSV rows with a header. Every
//! value is checked; nothing invalid is passed on.

use std::str::FromStr;

use laser_bus::hw::{HwAmp, HwCamera};
use serde::Deserialize;
use thiserror::Error;
use twin::Axis;

/// One decoded piece of telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sample {
    /// An amplifier sample of one axis.
    Amp(Axis, HwAmp),
    /// A camera frame.
    Camera(HwCamera),
}

impl Sample {
    /// Hardware time, s.
    #[must_use]
    pub fn t_s(&self) -> f64 {
        match self {
            Sample::Amp(_, a) => a.t_s,
            Sample::Camera(c) => c.t_s,
        }
    }

    /// Which stream it belongs to (for ordering checks).
    #[must_use]
    pub fn stream(&self) -> usize {
        match self {
            Sample::Amp(Axis::Yaw, _) => 0,
            Sample::Amp(Axis::Pitch, _) => 1,
            Sample::Camera(_) => 2,
        }
    }

    /// Checks every number is finite, and that a camera frame has a
    /// position exactly when it found the dot.
    pub fn check(&self) -> Result<(), DecodeError> {
        let fields: Vec<(&'static str, f64)> = match self {
            Sample::Amp(_, a) => vec![
                ("t_s", a.t_s),
                ("v_cmd", a.v_cmd),
                ("v_out", a.v_out),
                ("current_a", a.current_a),
                ("omega_rad_s", a.omega_rad_s),
            ],
            Sample::Camera(c) => {
                let mut v = vec![("t_s", c.t_s)];
                if let Some(x) = c.x_px {
                    v.push(("x_px", x));
                }
                if let Some(y) = c.y_px {
                    v.push(("y_px", y));
                }
                v
            }
        };
        if let Some((name, v)) = fields.into_iter().find(|(_, v)| !v.is_finite()) {
            return Err(DecodeError::NonFinite {
                field: name,
                value: v,
            });
        }
        if let Sample::Camera(c) = self {
            for (name, v) in [("x_px", c.x_px), ("y_px", c.y_px)] {
                match (c.found, v) {
                    (false, Some(v)) => {
                        return Err(DecodeError::Malformed(format!(
                            "found = false with {name} = {v}: a dot not found has no \
                             position (x_px and y_px null)"
                        )));
                    }
                    (true, None) => {
                        return Err(DecodeError::Malformed(format!(
                            "found = true with {name} = null: a dot found has a position"
                        )));
                    }
                    _ => {}
                }
            }
        }
        Ok(())
    }
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DecodeError {
    /// Not a message of the expected form.
    #[error("malformed: {0}")]
    Malformed(String),
    /// A frame of the wrong size for the layout.
    #[error("wrong size: {got} bytes, the layout needs {want} ({fields} f64 fields)")]
    WrongSize {
        /// Bytes received.
        got: usize,
        /// Bytes expected.
        want: usize,
        /// Fields in the layout.
        fields: usize,
    },
    /// A NaN or infinite value.
    #[error("{field} = {value}: not a finite number")]
    NonFinite {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// A JSON line: `{"type": "amp", "axis": "yaw", "t_s": .., "v_cmd": ..,
/// "v_out": .., "current_a": .., "omega_rad_s": ..}` or `{"type":
/// "camera", "t_s": .., "frame": .., "x_px": .., "y_px": .., "found": ..}`.
#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
enum JsonLine {
    Amp {
        axis: Axis,
        t_s: f64,
        v_cmd: f64,
        v_out: f64,
        current_a: f64,
        omega_rad_s: f64,
    },
    Camera {
        t_s: f64,
        frame: u64,
        x_px: Option<f64>,
        y_px: Option<f64>,
        found: bool,
    },
}

/// Decodes one JSON line (a UDP datagram).
pub fn json_line(bytes: &[u8]) -> Result<Sample, DecodeError> {
    let line: JsonLine =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    let s = match line {
        JsonLine::Amp {
            axis,
            t_s,
            v_cmd,
            v_out,
            current_a,
            omega_rad_s,
        } => Sample::Amp(
            axis,
            HwAmp {
                t_s,
                v_cmd,
                v_out,
                current_a,
                omega_rad_s,
            },
        ),
        JsonLine::Camera {
            t_s,
            frame,
            x_px,
            y_px,
            found,
        } => Sample::Camera(HwCamera {
            t_s,
            frame,
            x_px,
            y_px,
            found,
        }),
    };
    s.check()?;
    Ok(s)
}

/// Decodes a `hw/amp/<axis>` payload from the bus (`laser.HwAmp`).
pub fn bus_amp(axis: Axis, bytes: &[u8]) -> Result<Sample, DecodeError> {
    let a: HwAmp =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    let s = Sample::Amp(axis, a);
    s.check()?;
    Ok(s)
}

/// Decodes a `hw/camera` payload from the bus (`laser.HwCamera`).
pub fn bus_camera(bytes: &[u8]) -> Result<Sample, DecodeError> {
    let c: HwCamera =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    let s = Sample::Camera(c);
    s.check()?;
    Ok(s)
}

/// One field of a frame layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// Hardware time, s.
    Time,
    /// `<axis>.v_cmd`.
    VCmd(Axis),
    /// `<axis>.v_out`.
    VOut(Axis),
    /// `<axis>.current_a`.
    Current(Axis),
    /// `<axis>.omega_rad_s`.
    Omega(Axis),
    /// `camera.frame`.
    Frame,
    /// `camera.x_px`.
    XPx,
    /// `camera.y_px`.
    YPx,
    /// `camera.found` (non-zero: found).
    Found,
    /// A value to skip.
    Ignore,
}

impl FromStr for Field {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let axis = |a: &str| a.parse::<Axis>().map_err(|e| e.to_string());
        Ok(match s.split_once('.') {
            None if s == "t_s" => Field::Time,
            None if s == "ignore" || s == "_" => Field::Ignore,
            Some(("camera", "frame")) => Field::Frame,
            Some(("camera", "x_px")) => Field::XPx,
            Some(("camera", "y_px")) => Field::YPx,
            Some(("camera", "found")) => Field::Found,
            Some((a, "v_cmd")) => Field::VCmd(axis(a)?),
            Some((a, "v_out")) => Field::VOut(axis(a)?),
            Some((a, "current_a")) => Field::Current(axis(a)?),
            Some((a, "omega_rad_s")) => Field::Omega(axis(a)?),
            _ => {
                return Err(format!(
                    "unknown field `{s}` (expected t_s, <axis>.v_cmd, <axis>.v_out, <axis>.current_a, \
                     <axis>.omega_rad_s, camera.frame, camera.x_px, camera.y_px, camera.found or ignore)"
                ));
            }
        })
    }
}

/// The fields of a frame, in order: what a real-time target's "UDP send"
/// block packs, or the columns of a CSV trace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    fields: Vec<Field>,
}

impl Layout {
    /// A layout from field names; it needs `t_s`, and all four amplifier
    /// fields of an axis if it has one, and frame, x, y and found for the
    /// camera if it has one.
    pub fn new(names: &[&str]) -> Result<Self, String> {
        let fields = names
            .iter()
            .map(|n| n.trim().parse())
            .collect::<Result<Vec<Field>, _>>()?;
        let has = |f: Field| fields.contains(&f);
        if !has(Field::Time) {
            return Err("the layout needs a t_s field".into());
        }
        for axis in Axis::ALL {
            let amp = [
                Field::VCmd(axis),
                Field::VOut(axis),
                Field::Current(axis),
                Field::Omega(axis),
            ];
            let n = amp.iter().filter(|f| has(**f)).count();
            if n != 0 && n != 4 {
                return Err(format!(
                    "the layout has some but not all of {axis}'s amplifier fields"
                ));
            }
        }
        let cam = [Field::Frame, Field::XPx, Field::YPx, Field::Found];
        let n = cam.iter().filter(|f| has(**f)).count();
        if n != 0 && n != 4 {
            return Err("the layout has some but not all of the camera fields".into());
        }
        Ok(Self { fields })
    }

    /// Number of fields.
    #[must_use]
    pub fn len(&self) -> usize {
        self.fields.len()
    }

    /// Whether it has no fields.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.fields.is_empty()
    }

    /// Decodes one packed little-endian f64 frame.
    pub fn binary(&self, bytes: &[u8]) -> Result<Vec<Sample>, DecodeError> {
        let want = 8 * self.fields.len();
        if bytes.len() != want {
            return Err(DecodeError::WrongSize {
                got: bytes.len(),
                want,
                fields: self.fields.len(),
            });
        }
        let values: Vec<f64> = bytes
            .chunks_exact(8)
            .map(|c| {
                let mut b = [0u8; 8];
                b.copy_from_slice(c);
                f64::from_le_bytes(b)
            })
            .collect();
        self.values(&values)
    }

    /// Decodes one row of text values (a CSV line split on commas).
    pub fn text(&self, cells: &[&str]) -> Result<Vec<Sample>, DecodeError> {
        if cells.len() != self.fields.len() {
            return Err(DecodeError::Malformed(format!(
                "{} values where the header has {}",
                cells.len(),
                self.fields.len()
            )));
        }
        let values = cells
            .iter()
            .map(|c| {
                let c = c.trim();
                match c {
                    "true" => Ok(1.0),
                    "false" => Ok(0.0),
                    _ => c
                        .parse::<f64>()
                        .map_err(|_| DecodeError::Malformed(format!("`{c}` is not a number"))),
                }
            })
            .collect::<Result<Vec<f64>, _>>()?;
        self.values(&values)
    }

    /// The samples a frame of values holds.
    pub fn values(&self, values: &[f64]) -> Result<Vec<Sample>, DecodeError> {
        let get = |f: Field| self.fields.iter().position(|x| *x == f).map(|i| values[i]);
        let t_s = get(Field::Time).unwrap_or(f64::NAN);
        let mut out = Vec::new();
        for axis in Axis::ALL {
            if let (Some(v_cmd), Some(v_out), Some(current_a), Some(omega_rad_s)) = (
                get(Field::VCmd(axis)),
                get(Field::VOut(axis)),
                get(Field::Current(axis)),
                get(Field::Omega(axis)),
            ) {
                out.push(Sample::Amp(
                    axis,
                    HwAmp {
                        t_s,
                        v_cmd,
                        v_out,
                        current_a,
                        omega_rad_s,
                    },
                ));
            }
        }
        // Frame number 0 means "no camera frame in this packet" (frames
        // count from 1).
        if let (Some(frame), Some(x), Some(y), Some(found)) = (
            get(Field::Frame),
            get(Field::XPx),
            get(Field::YPx),
            get(Field::Found),
        ) && frame != 0.0
        {
            if !(frame.is_finite() && frame >= 0.0 && frame.fract() == 0.0) {
                return Err(DecodeError::NonFinite {
                    field: "frame",
                    value: frame,
                });
            }
            let found = found != 0.0;
            out.push(Sample::Camera(HwCamera {
                t_s,
                frame: frame as u64,
                x_px: found.then_some(x),
                y_px: found.then_some(y),
                found,
            }));
        }
        for s in &out {
            s.check()?;
        }
        Ok(out)
    }

    /// Packs samples' values into a frame of this layout (for the
    /// emulator); fields without a value are 0.
    #[must_use]
    pub fn pack(&self, t_s: f64, amps: [Option<HwAmp>; 2], camera: Option<HwCamera>) -> Vec<f64> {
        self.fields
            .iter()
            .map(|f| match *f {
                Field::Time => t_s,
                Field::VCmd(a) => amps[a as usize].map_or(0.0, |x| x.v_cmd),
                Field::VOut(a) => amps[a as usize].map_or(0.0, |x| x.v_out),
                Field::Current(a) => amps[a as usize].map_or(0.0, |x| x.current_a),
                Field::Omega(a) => amps[a as usize].map_or(0.0, |x| x.omega_rad_s),
                Field::Frame => camera.map_or(0.0, |c| c.frame as f64),
                Field::XPx => camera.and_then(|c| c.x_px).unwrap_or(0.0),
                Field::YPx => camera.and_then(|c| c.y_px).unwrap_or(0.0),
                Field::Found => camera.map_or(0.0, |c| f64::from(u8::from(c.found))),
                Field::Ignore => 0.0,
            })
            .collect()
    }
}

/// The layout with every field once: time, yaw and pitch amplifiers, the
/// camera.
pub const FULL_LAYOUT: [&str; 13] = [
    "t_s",
    "yaw.v_cmd",
    "yaw.v_out",
    "yaw.current_a",
    "yaw.omega_rad_s",
    "pitch.v_cmd",
    "pitch.v_out",
    "pitch.current_a",
    "pitch.omega_rad_s",
    "camera.frame",
    "camera.x_px",
    "camera.y_px",
    "camera.found",
];

/// Little-endian bytes of a frame of values.
#[must_use]
pub fn to_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}
