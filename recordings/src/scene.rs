//! A unit in 3D for Foxglove's 3D panel: the frames world -> base ->
//! yaw gimbal -> pitch gimbal -> laser (so that the base's motion shows),
//! and the screen, the beam, the dot and the aim point. `laser foxglove`
//! serves them live and `laser record --scene` writes them beside the bus
//! (`/laser/<unit>/scene/tf`, `/laser/<unit>/scene`).
//!
//! The world frame has x towards the screen, y to the left, z up. The
//! twin's angles turn the dot right (yaw) and up (pitch) on the screen,
//! `dot = centre + 100 d tan(theta)` cm: yaw is a turn of `-theta` about
//! z, pitch one of `-theta` about y.

use foxglove::messages::{
    Color, CubePrimitive, FrameTransform, FrameTransforms, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use laser_bus::hw::HwCameraPreview;
use laser_bus::{StateMsg, TwinInfo};
use twin::ScreenParams;

/// The topic of `unit`'s frames.
#[must_use]
pub fn frames_topic(unit: &str) -> String {
    format!("/laser/{unit}/scene/tf")
}

/// The topic of `unit`'s scene.
#[must_use]
pub fn scene_topic(unit: &str) -> String {
    format!("/laser/{unit}/scene")
}

/// Whether `topic` is one of the views this crate draws of a unit, not
/// a key of the bus: its scene and frames, its camera's image and the
/// annotations over it.
#[must_use]
pub fn is_topic(topic: &str) -> bool {
    let Some(rest) = topic
        .strip_prefix('/')
        .and_then(|t| t.strip_prefix(laser_bus::keys::ROOT))
        .and_then(|t| t.strip_prefix('/'))
    else {
        return false;
    };
    let Some((unit, view)) = rest.split_once('/') else {
        return false;
    };
    !unit.is_empty()
        && matches!(
            view,
            "scene" | "scene/tf" | "camera/image" | "camera/annotations"
        )
}

/// The frame names of `unit`.
fn frame(unit: &str, name: &str) -> String {
    format!("{unit}/{name}")
}

fn about_z(a: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (a / 2.0).sin(),
        w: (a / 2.0).cos(),
    }
}

fn about_y(a: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: (a / 2.0).sin(),
        z: 0.0,
        w: (a / 2.0).cos(),
    }
}

/// Roll, pitch, yaw (deg, applied yaw first) as a quaternion.
fn attitude(deg: [f64; 3]) -> Quaternion {
    let [r, p, y] = deg.map(|d| d.to_radians() / 2.0);
    let (cr, sr, cp, sp, cy, sy) = (r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin());
    Quaternion {
        w: cr * cp * cy + sr * sp * sy,
        x: sr * cp * cy - cr * sp * sy,
        y: cr * sp * cy + sr * cp * sy,
        z: cr * cp * sy - sr * sp * cy,
    }
}

fn transform(t: Timestamp, parent: String, child: String, q: Quaternion) -> FrameTransform {
    FrameTransform {
        timestamp: Some(t),
        parent_frame_id: parent,
        child_frame_id: child,
        translation: Some(Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }),
        rotation: Some(q),
    }
}

/// The time of a state for Foxglove, from nanoseconds since 1970.
#[must_use]
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        u32::try_from(ns % 1_000_000_000).unwrap_or(0),
    )
}

/// The frames of `unit` in `state`.
#[must_use]
pub fn frames(unit: &str, state: &StateMsg, t: Timestamp) -> FrameTransforms {
    let base = state.base.map_or(
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
        |b| attitude(b.attitude_deg),
    );
    FrameTransforms {
        transforms: vec![
            transform(t, "world".into(), frame(unit, "base"), base),
            transform(
                t,
                frame(unit, "base"),
                frame(unit, "yaw_gimbal"),
                about_z(-state.yaw.theta_rad),
            ),
            transform(
                t,
                frame(unit, "yaw_gimbal"),
                frame(unit, "pitch_gimbal"),
                about_y(-state.pitch.theta_rad),
            ),
            transform(
                t,
                frame(unit, "pitch_gimbal"),
                frame(unit, "laser"),
                about_z(0.0),
            ),
        ],
    }
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// Where a point of the screen (cm from its lower-left corner) is in the
/// world, m.
fn on_screen(screen: &ScreenParams, x_cm: f64, y_cm: f64) -> Point3 {
    let c = screen.center_cm();
    Point3 {
        x: screen.distance_m,
        y: -(x_cm - c) / 100.0,
        z: (y_cm - c) / 100.0,
    }
}

fn at(p: &Point3) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 {
            x: p.x,
            y: p.y,
            z: p.z,
        }),
        orientation: Some(about_z(0.0)),
    })
}

fn ball(p: &Point3, size_m: f64, color: Option<Color>) -> SpherePrimitive {
    SpherePrimitive {
        pose: at(p),
        size: Some(Vector3 {
            x: size_m,
            y: size_m,
            z: size_m,
        }),
        color,
    }
}

/// The screen, the beam from the laser to the dot, the dot and the aim
/// point, in the world frame.
#[must_use]
pub fn scene(unit: &str, state: &StateMsg, screen: &ScreenParams, t: Timestamp) -> SceneUpdate {
    let side = screen.size_cm / 100.0;
    let c = screen.center_cm();
    let mut entity = SceneEntity {
        timestamp: Some(t),
        frame_id: "world".into(),
        id: format!("{unit}/screen"),
        cubes: vec![CubePrimitive {
            pose: at(&on_screen(screen, c, c)),
            size: Some(Vector3 {
                x: 0.01,
                y: side,
                z: side,
            }),
            color: rgba(0.85, 0.85, 0.85, 0.6),
        }],
        ..SceneEntity::default()
    };
    let aim = on_screen(screen, state.yaw.aim_cm, state.pitch.aim_cm);
    entity
        .spheres
        .push(ball(&aim, 0.012, rgba(0.17, 0.63, 0.17, 0.9)));
    if let (Some(x), Some(y)) = (state.yaw.dot_cm, state.pitch.dot_cm) {
        let dot = on_screen(screen, x, y);
        entity
            .spheres
            .push(ball(&dot, 0.01, rgba(0.84, 0.15, 0.16, 1.0)));
        entity.lines.push(LinePrimitive {
            r#type: 0,
            pose: at(&Point3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            thickness: 2.0,
            scale_invariant: true,
            points: vec![
                Point3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                },
                dot,
            ],
            color: rgba(0.84, 0.15, 0.16, 0.8),
            ..LinePrimitive::default()
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![entity],
    }
}

/// How often a recording draws the scene, s of the states' own clock
/// (50 a second).
pub const RECORD_EVERY_S: f64 = 0.02;

/// One message of the scene, encoded, with its schema.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// Its topic (`/laser/<unit>/scene`, not a key of the bus).
    pub topic: String,
    /// Its schema (Foxglove's own, protobuf).
    pub schema: foxglove::Schema,
    /// Its message encoding (`protobuf`).
    pub message_encoding: String,
    /// The message.
    pub payload: Vec<u8>,
}

fn encoded<T: foxglove::Encode>(topic: String, m: &T) -> Option<Encoded> {
    let mut payload = Vec::with_capacity(m.encoded_len().unwrap_or(256));
    m.encode(&mut payload).ok()?;
    Some(Encoded {
        topic,
        schema: T::get_schema()?,
        message_encoding: T::get_message_encoding(),
        payload,
    })
}

/// The views of the units a recording holds: their scenes, drawn from
/// their states every [`RECORD_EVERY_S`] of the twin's clock (and after a
/// reset) with the screen of their last `twin/info`, and their cameras'
/// images with the annotations, one for each preview.
#[derive(Debug, Default)]
pub struct Recorded {
    units: std::collections::HashMap<String, (ScreenParams, Option<f64>)>,
}

impl Recorded {
    /// What the sample `payload` on `key`, received at `time_ns`, adds:
    /// nothing, the unit's frames and its scene, or its camera's image and
    /// the annotations. A payload that is not
    /// what its key carries adds nothing (the recording keeps it as it
    /// came).
    pub fn take(&mut self, key: &str, payload: &[u8], time_ns: u64) -> Vec<Encoded> {
        let parts: Vec<&str> = key.split('/').collect();
        let [root, unit, leaf @ ..] = parts.as_slice() else {
            return Vec::new();
        };
        if *root != laser_bus::keys::ROOT {
            return Vec::new();
        }
        let entry = self
            .units
            .entry((*unit).to_owned())
            .or_insert((ScreenParams::PAPER, None));
        let t = timestamp(time_ns);
        match leaf {
            ["twin", "info"] => {
                if let Ok(info) = serde_json::from_slice::<TwinInfo>(payload) {
                    entry.0 = info.config.screen;
                }
                Vec::new()
            }
            ["twin", "state"] => {
                let Ok(state) = serde_json::from_slice::<StateMsg>(payload) else {
                    return Vec::new();
                };
                let due = entry.1.is_none_or(|last| {
                    state.t_s < last || state.t_s - last >= RECORD_EVERY_S - 1e-9
                });
                if !due {
                    return Vec::new();
                }
                entry.1 = Some(state.t_s);
                [
                    encoded(frames_topic(unit), &frames(unit, &state, t)),
                    encoded(scene_topic(unit), &scene(unit, &state, &entry.0, t)),
                ]
                .into_iter()
                .flatten()
                .collect()
            }
            ["hw", "camera", "preview"] => {
                use crate::camera_image as camera;
                let Ok(p) = serde_json::from_slice::<HwCameraPreview>(payload) else {
                    return Vec::new();
                };
                let Ok(image) = camera::image(unit, &p, t) else {
                    return Vec::new();
                };
                [
                    encoded(camera::image_topic(unit), &image),
                    encoded(camera::annotations_topic(unit), &camera::annotations(&p, t)),
                ]
                .into_iter()
                .flatten()
                .collect()
            }
            _ => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_draws_the_scene_fifty_times_a_second_of_the_twins_clock() {
        use foxglove::Decode as _;
        let sim = twin::sim::Sim::new(&twin::Config::default()).expect("the paper's twin");
        let mut state = StateMsg::new(0, laser_bus::Mode::Running, &sim.state());
        let mut rec = Recorded::default();
        let mut drawn = Vec::new();
        for i in 0..100_u32 {
            state.t_s = f64::from(i) * 0.005;
            let payload = serde_json::to_vec(&state).expect("JSON");
            drawn.extend(rec.take("laser/gm6/twin/state", &payload, 1_000 + u64::from(i)));
        }
        // 0.5 s at 200 Hz: 25 frames and 25 scenes.
        assert_eq!(drawn.len(), 50);
        assert_eq!(drawn[0].topic, "/laser/gm6/scene/tf");
        assert_eq!(drawn[1].topic, "/laser/gm6/scene");
        assert_eq!(drawn[1].schema.name, "foxglove.SceneUpdate");
        assert_eq!(drawn[1].message_encoding, "protobuf");
        let s = SceneUpdate::decode(drawn[1].payload.as_slice()).expect("a scene");
        assert_eq!(s.entities[0].id, "gm6/screen");
        assert!(drawn.iter().all(|d| is_topic(&d.topic)));
        assert!(!is_topic("laser/gm6/scene") && !is_topic("/laser/gm6/scene/x"));
        assert!(is_topic("/laser/gm6/camera/image") && !is_topic("/laser//scene"));
        // A preview: its image and what the tracker saw.
        let mut p = HwCameraPreview::mono8(2, 2, &[0, 50, 100, 150]);
        p.dot = Some([1.0, 1.0]);
        let payload = serde_json::to_vec(&p).expect("JSON");
        let drawn = rec.take("laser/gm6/hw/camera/preview", &payload, 5);
        let topics: Vec<&str> = drawn.iter().map(|d| d.topic.as_str()).collect();
        assert_eq!(
            topics,
            ["/laser/gm6/camera/image", "/laser/gm6/camera/annotations"]
        );
        assert_eq!(drawn[0].schema.name, "foxglove.RawImage");
        p.width = 3;
        let payload = serde_json::to_vec(&p).expect("JSON");
        assert!(
            rec.take("laser/gm6/hw/camera/preview", &payload, 5)
                .is_empty()
        );
        // Other keys and unreadable states add nothing.
        assert!(rec.take("laser/gm6/hw/camera", b"{}", 0).is_empty());
        assert!(rec.take("laser/gm6/twin/state", b"not json", 0).is_empty());
    }

    #[test]
    fn the_frames_turn_the_beam_onto_the_dot() {
        let screen = ScreenParams::PAPER;
        // A yaw angle that puts the dot 5 cm right of the centre.
        let theta = (0.05 / screen.distance_m).atan();
        let q = about_z(-theta);
        // The laser's x axis, turned: towards -y (the screen's right).
        let (x, y) = (1.0 - 2.0 * q.z * q.z, 2.0 * q.z * q.w);
        let p = on_screen(&screen, screen.center_cm() + 5.0, screen.center_cm());
        assert!(
            (y / x - p.y / p.x).abs() < 1e-12,
            "{} against {}",
            y / x,
            p.y / p.x
        );
        let level = attitude([0.0, 0.0, 0.0]);
        assert!((level.w - 1.0).abs() < 1e-15);
        let turned = attitude([0.0, 0.0, 90.0]);
        assert!((turned.z - (0.5f64).sqrt()).abs() < 1e-12, "{turned:?}");
    }
}
