//! A unit in 3D for Foxglove's 3D panel: the frames world -> base ->
//! yaw gimbal -> pitch gimbal -> laser (so that the base's motion shows),
//! and the screen, the beam, the dot and the aim point.
//!
//! The world frame has x towards the screen, y to the left, z up. The
//! twin's angles turn the dot right (yaw) and up (pitch) on the screen,
//! `dot = centre + 100 d tan(theta)` cm: yaw is a turn of `-theta` about
//! z, pitch one of `-theta` about y.

use foxglove::messages::{
    Color, CubePrimitive, FrameTransform, FrameTransforms, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use laser_bus::StateMsg;
use twin::ScreenParams;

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
pub(super) fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        u32::try_from(ns % 1_000_000_000).unwrap_or(0),
    )
}

/// The frames of `unit` in `state`.
pub(super) fn frames(unit: &str, state: &StateMsg, t: Timestamp) -> FrameTransforms {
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
pub(super) fn scene(
    unit: &str,
    state: &StateMsg,
    screen: &ScreenParams,
    t: Timestamp,
) -> SceneUpdate {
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

#[cfg(test)]
mod tests {
    use super::*;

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
