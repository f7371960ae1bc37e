//! Both drives and both gimbals on a moving base, advanced by a fixed-step
//! integrator: the amplifiers exactly (their lag with its limit), the
//! currents and the gimbal by RK4 in sub-steps short against the
//! electrical time constant, the base attitude by RK4 on its quaternion.

use nalgebra::{Quaternion, UnitQuaternion, Vector2, Vector3};

use super::dynamics::{Bodies, bias_and_mass_fast, mass_matrix, solve2};
use super::params::GimbalParams;
use crate::params::{InvalidValue, PlantParams, ScreenParams};

/// The base's motion over one plant step: its rate at the step's start and
/// its (constant) acceleration, both in the base frame B. Within the step
/// the rate is `w_b + dw_b t`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseSample {
    /// Base angular rate `[p, q, r]` in B at the step's start, rad/s.
    pub w_b: Vector3<f64>,
    /// Base angular acceleration in B over the step, rad/s^2.
    pub dw_b: Vector3<f64>,
}

impl BaseSample {
    /// A base at rest.
    pub const STILL: Self = Self {
        w_b: Vector3::new(0.0, 0.0, 0.0),
        dw_b: Vector3::new(0.0, 0.0, 0.0),
    };

    /// The base rate `t_s` into the step, rad/s.
    #[must_use]
    pub fn rate_at(&self, t_s: f64) -> Vector3<f64> {
        self.w_b + self.dw_b * t_s
    }
}

/// Largest `h * rate` of an RK4 sub-step, for the fastest rate bound of the
/// drives: 0.25 keeps the paper's plant at one sub-step per 10 kHz step
/// (its fastest eigenvalue, the armature's, is then at `|h lambda| =
/// 0.066`, well inside RK4's stability region of 2.8).
const MAX_H_RATE: f64 = 0.25;

/// The most sub-steps of one plant step.
const MAX_SUBSTEPS: f64 = 10_000.0;

/// One drive (amplifier, armature, motor, gear) with its constants folded
/// for the right-hand side.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Drive {
    amp_gain: f64,
    amp_tau_s: f64,
    amp_limit_v: Option<f64>,
    ra_ohm: f64,
    inv_la: f64,
    /// Back-emf per gimbal rad/s, `kb n`, V s/rad.
    kb_n: f64,
    /// Torque at the gimbal per ampere, `n kt`, N m/A.
    n_kt: f64,
    /// Viscous friction at the gimbal, `n^2 b`, N m s/rad.
    n2_b: f64,
    /// Motor radians per gimbal radian.
    n: f64,
}

impl Drive {
    fn new(p: &PlantParams, n: f64) -> Self {
        Self {
            amp_gain: p.amp_gain,
            amp_tau_s: p.amp_tau_s,
            amp_limit_v: p.amp_limit_v,
            ra_ohm: p.ra_ohm,
            inv_la: 1.0 / p.la_h,
            kb_n: p.kb_v_s_per_rad * n,
            n_kt: n * p.kt_nm_per_a,
            n2_b: n * n * p.b_nm_s_per_rad,
            n,
        }
    }

    /// A bound on the drive's fastest rate for a smallest inertia `m`
    /// (kg m^2 at the gimbal), 1/s: armature, friction and the
    /// electromechanical pair.
    fn fastest_rate(&self, m: f64) -> f64 {
        self.ra_ohm * self.inv_la + self.n2_b / m + (self.n_kt * self.kb_n * self.inv_la / m).sqrt()
    }
}

/// The amplifier's output at the start, middle and end of a sub-step from
/// `v0` with command `v_c` held: the exact lag `A0 v_c + (v0 - A0 v_c)
/// e^(-t/tau)`, clipped at the limit. The lag is monotonic, so clipping it
/// is the limited amplifier's exact response (it stays at its limit while
/// the command pushes beyond, and leaves it when the command turns back).
/// `decay` is `[e^(-h/2tau), e^(-h/tau)]`.
pub(super) fn amplifier_profile(
    v0: f64,
    v_c: f64,
    gain: f64,
    limit_v: Option<f64>,
    decay: [f64; 2],
) -> [f64; 3] {
    let target = gain * v_c;
    let clip = |v: f64| limit_v.map_or(v, |l| v.clamp(-l, l));
    [
        clip(v0),
        clip(target + (v0 - target) * decay[0]),
        clip(target + (v0 - target) * decay[1]),
    ]
}

/// One classical RK4 step of `dx/dt = f(stage, x)` over `h`, where `stage`
/// 0, 1, 2 is the start, middle and end of the step (for inputs known
/// there).
pub(super) fn rk4_staged<const N: usize>(
    x: &[f64; N],
    h: f64,
    f: impl Fn(usize, &[f64; N]) -> [f64; N],
) -> [f64; N] {
    let along = |k: &[f64; N], s: f64| -> [f64; N] { std::array::from_fn(|i| x[i] + s * k[i]) };
    let k1 = f(0, x);
    let k2 = f(1, &along(&k1, h / 2.0));
    let k3 = f(1, &along(&k2, h / 2.0));
    let k4 = f(2, &along(&k3, h));
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// The base attitude `h` later, `dR/dt = R [w]x` as `dq/dt = q (0, w) / 2`
/// with the rate `w` at the start, middle and end of the step (RK4, then
/// normalised).
pub(super) fn advance_attitude(
    attitude: &UnitQuaternion<f64>,
    h: f64,
    w: &[Vector3<f64>; 3],
) -> UnitQuaternion<f64> {
    let f = |q: &Quaternion<f64>, w: &Vector3<f64>| q * Quaternion::from_imag(*w) * 0.5;
    let q0 = *attitude.quaternion();
    let k1 = f(&q0, &w[0]);
    let k2 = f(&(q0 + k1 * (h / 2.0)), &w[1]);
    let k3 = f(&(q0 + k2 * (h / 2.0)), &w[1]);
    let k4 = f(&(q0 + k3 * h), &w[2]);
    UnitQuaternion::new_normalize(q0 + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0))
}

/// Index of the yaw and pitch currents in the integrated state.
const CURRENT: usize = 0;
/// Index of the gimbal angles psi, theta.
const ANGLE: usize = 2;
/// Index of the gimbal rates.
const RATE: usize = 4;

/// The coupled two-axis plant on a moving base: both amplifiers, armatures
/// and motors, joined through their gears to the two gimbal bodies, and the
/// base's attitude. Arrays are `[yaw, pitch]`.
#[derive(Debug, Clone)]
pub struct CoupledPlant {
    bodies: Bodies,
    drives: [Drive; 2],
    /// A bound on the drives' fastest rate, 1/s.
    drive_rate: f64,
    v_pwm: [f64; 2],
    /// `[i_yaw, i_pitch, psi, theta, dpsi, dtheta]`, A, rad, rad/s.
    x: [f64; 6],
    attitude: UnitQuaternion<f64>,
    /// The base rate at the end of the last step, rad/s.
    w_b: Vector3<f64>,
    /// The sub-step the amplifier decays are for, and the decays
    /// `[e^(-h/2tau), e^(-h/tau)]` per axis.
    decays: (f64, [[f64; 2]; 2]),
}

impl CoupledPlant {
    /// A plant at rest at zero angles on a base at rest with the identity
    /// attitude. Checks the drives (keys `yaw.plant.*`, `pitch.plant.*`) and
    /// the gimbal (keys `gimbal.*`, see [`GimbalParams::bodies`]).
    pub fn new(
        yaw: &PlantParams,
        pitch: &PlantParams,
        gimbal: &GimbalParams,
    ) -> Result<Self, InvalidValue> {
        for (name, p) in [("yaw", yaw), ("pitch", pitch)] {
            p.validate().map_err(|mut e| {
                e.key = format!("{name}.plant.{}", e.key);
                e
            })?;
        }
        let bodies = gimbal.bodies(yaw, pitch).map_err(|mut e| {
            e.key = format!("gimbal.{}", e.key);
            e
        })?;
        let smallest_inertia = (0..256)
            .map(|k| {
                let theta = f64::from(k) * std::f64::consts::TAU / 256.0;
                let m = mass_matrix(&bodies, &Vector2::new(0.0, theta));
                let (mean, half) = ((m.m11 + m.m22) / 2.0, (m.m11 - m.m22) / 2.0);
                mean - half.hypot(m.m12)
            })
            .fold(f64::INFINITY, f64::min);
        // M is at least the rotors' reflected inertias (positive for
        // validated bodies); this only guards the bound against rounding.
        let smallest_inertia = smallest_inertia.max(
            (bodies.yaw_rotor.n.powi(2) * bodies.yaw_rotor.j_kg_m2)
                .min(bodies.pitch_rotor.n.powi(2) * bodies.pitch_rotor.j_kg_m2),
        );
        let drives = [
            Drive::new(yaw, bodies.yaw_rotor.n),
            Drive::new(pitch, bodies.pitch_rotor.n),
        ];
        Ok(Self {
            drive_rate: drives
                .iter()
                .map(|d| d.fastest_rate(smallest_inertia))
                .fold(0.0, f64::max),
            drives,
            bodies,
            v_pwm: [0.0; 2],
            x: [0.0; 6],
            attitude: UnitQuaternion::identity(),
            w_b: Vector3::zeros(),
            decays: (f64::NAN, [[0.0; 2]; 2]),
        })
    }

    /// RK4 sub-steps a plant step of `dt_s` takes on a base turning at
    /// `w_b`: enough that each is short against the fastest drive rate.
    #[must_use]
    pub fn substeps(&self, dt_s: f64, w_b: &Vector3<f64>) -> usize {
        let rate = self.drive_rate + 2.0 * w_b.norm();
        let n = (dt_s * rate / MAX_H_RATE * (1.0 - 1e-9)).ceil();
        if n.is_finite() {
            n.clamp(1.0, MAX_SUBSTEPS) as usize
        } else {
            MAX_SUBSTEPS as usize
        }
    }

    /// Advances by `dt_s` with the command voltages `v_cmd` (V, `[yaw,
    /// pitch]`) held and the base moving as `base` says. A step that is not
    /// positive and finite does nothing.
    pub fn step(&mut self, dt_s: f64, v_cmd: [f64; 2], base: BaseSample) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let substeps = self.substeps(dt_s, &base.w_b.abs().sup(&base.rate_at(dt_s).abs()));
        let h = dt_s / substeps as f64;
        if self.decays.0 != h {
            let decay = |d: &Drive| [(-h / (2.0 * d.amp_tau_s)).exp(), (-h / d.amp_tau_s).exp()];
            self.decays = (h, [decay(&self.drives[0]), decay(&self.drives[1])]);
        }
        let decays = self.decays.1;
        for k in 0..substeps {
            let t0 = h * k as f64;
            let v: [[f64; 3]; 2] = std::array::from_fn(|a| {
                let d = &self.drives[a];
                amplifier_profile(
                    self.v_pwm[a],
                    v_cmd[a],
                    d.amp_gain,
                    d.amp_limit_v,
                    decays[a],
                )
            });
            let w = [
                base.rate_at(t0),
                base.rate_at(t0 + h / 2.0),
                base.rate_at(t0 + h),
            ];
            self.x = rk4_staged(&self.x, h, |s, x| {
                self.rates(x, [v[0][s], v[1][s]], &w[s], &base.dw_b)
            });
            self.v_pwm = [v[0][2], v[1][2]];
            self.attitude = advance_attitude(&self.attitude, h, &w);
        }
        self.w_b = base.rate_at(dt_s);
    }

    /// The rates of `[i, q, dq]` for amplifier outputs `v` and the base's
    /// rate and acceleration.
    #[inline]
    pub(super) fn rates(
        &self,
        x: &[f64; 6],
        v: [f64; 2],
        w_b: &Vector3<f64>,
        dw_b: &Vector3<f64>,
    ) -> [f64; 6] {
        let q = Vector2::new(x[ANGLE], x[ANGLE + 1]);
        let dq = Vector2::new(x[RATE], x[RATE + 1]);
        let (n, m) = bias_and_mass_fast(&self.bodies, &q, &dq, w_b, dw_b);
        let [yaw, pitch] = &self.drives;
        let tau = Vector2::new(
            yaw.n_kt * x[CURRENT] - yaw.n2_b * dq.x,
            pitch.n_kt * x[CURRENT + 1] - pitch.n2_b * dq.y,
        );
        // M is positive definite for validated bodies.
        let ddq = solve2(&m, &(tau - n)).unwrap_or_else(|| Vector2::repeat(f64::NAN));
        [
            (v[0] - yaw.ra_ohm * x[CURRENT] - yaw.kb_n * dq.x) * yaw.inv_la,
            (v[1] - pitch.ra_ohm * x[CURRENT + 1] - pitch.kb_n * dq.y) * pitch.inv_la,
            dq.x,
            dq.y,
            ddq.x,
            ddq.y,
        ]
    }

    /// The moving parts this plant was built with (rotor inertias and gear
    /// factors included).
    #[must_use]
    pub fn bodies(&self) -> &Bodies {
        &self.bodies
    }

    /// Laser (gimbal) angles `[psi, theta]` relative to the base, rad.
    #[must_use]
    pub fn angles_rad(&self) -> [f64; 2] {
        [self.x[ANGLE], self.x[ANGLE + 1]]
    }

    /// Gimbal rates `[dpsi, dtheta]` relative to their carriers, rad/s.
    #[must_use]
    pub fn rates_rad_s(&self) -> [f64; 2] {
        [self.x[RATE], self.x[RATE + 1]]
    }

    /// Motor speeds relative to their stators, `n dq` (today's omega),
    /// rad/s.
    #[must_use]
    pub fn motor_speeds_rad_s(&self) -> [f64; 2] {
        [
            self.drives[0].n * self.x[RATE],
            self.drives[1].n * self.x[RATE + 1],
        ]
    }

    /// Armature currents, A.
    #[must_use]
    pub fn currents_a(&self) -> [f64; 2] {
        [self.x[CURRENT], self.x[CURRENT + 1]]
    }

    /// Amplifier outputs v_pwm, V.
    #[must_use]
    pub fn v_pwm(&self) -> [f64; 2] {
        self.v_pwm
    }

    /// Whether each amplifier is at its voltage limit.
    #[must_use]
    pub fn saturated(&self) -> [bool; 2] {
        std::array::from_fn(|a| {
            self.drives[a]
                .amp_limit_v
                .is_some_and(|l| self.v_pwm[a].abs() >= l)
        })
    }

    /// The base attitude `R_base` (base frame to room frame).
    #[must_use]
    pub fn base_attitude(&self) -> UnitQuaternion<f64> {
        self.attitude
    }

    /// The base rate at the end of the last step, in B, rad/s.
    #[must_use]
    pub fn base_rate_rad_s(&self) -> Vector3<f64> {
        self.w_b
    }

    /// Puts the gimbal at angles `[psi, theta]` (rad) and rates (rad/s).
    pub fn set_gimbal(&mut self, angles_rad: [f64; 2], rates_rad_s: [f64; 2]) {
        self.x[ANGLE..ANGLE + 2].copy_from_slice(&angles_rad);
        self.x[RATE..RATE + 2].copy_from_slice(&rates_rad_s);
    }

    /// Puts the base at attitude `attitude` (base frame to room frame).
    pub fn set_base_attitude(&mut self, attitude: UnitQuaternion<f64>) {
        self.attitude = attitude;
    }

    /// The laser's direction in the room frame, `R_base Rz(psi) Ry(theta)
    /// e_x` (a unit vector).
    #[must_use]
    pub fn line_of_sight(&self) -> Vector3<f64> {
        line_of_sight(
            &self.attitude,
            &Vector2::new(self.x[ANGLE], self.x[ANGLE + 1]),
        )
    }

    /// Where the laser meets the screen plane `distance_m` along the room's
    /// x axis, `d (u_y/u_x, u_z/u_x)` in room axes, m; `None` when it
    /// points away from it.
    #[must_use]
    pub fn dot_m(&self, distance_m: f64) -> Option<Vector2<f64>> {
        dot_on_plane_m(&self.line_of_sight(), distance_m)
    }

    /// The dot in today's screen coordinates `[x, y]`, cm from the lower-left
    /// corner (see [`screen_cm`]); `None` when it points away from the
    /// screen plane (the screen's edges are not checked).
    #[must_use]
    pub fn screen_cm(&self, screen: &ScreenParams) -> Option<[f64; 2]> {
        screen_cm(&self.line_of_sight(), screen)
    }
}

/// The laser's direction in the room frame for base attitude `base` and
/// gimbal angles `q`: `u = R_base Rz(psi) Ry(theta) e_x`.
#[must_use]
pub fn line_of_sight(base: &UnitQuaternion<f64>, q: &Vector2<f64>) -> Vector3<f64> {
    let (sp, cp) = q[0].sin_cos();
    let (st, ct) = q[1].sin_cos();
    base * Vector3::new(cp * ct, sp * ct, -st)
}

/// Where direction `u` meets the plane `x = distance_m`: `d (u_y/u_x,
/// u_z/u_x)`, m; `None` unless `u_x > 0`.
#[must_use]
pub fn dot_on_plane_m(u: &Vector3<f64>, distance_m: f64) -> Option<Vector2<f64>> {
    (u.x > 0.0).then(|| Vector2::new(u.y, u.z) * (distance_m / u.x))
}

/// The dot of direction `u` in today's screen coordinates `[x, y]`, cm.
///
/// The room frame has x from the laser to the screen, y to the right and z
/// down (aerospace axes), so positive yaw turns the laser right and
/// positive pitch raises it, today's signs: screen `x = centre + 100
/// dot_y`, screen `y = centre - 100 dot_z`. On a still base that is
/// today's `centre + d tan psi` and `centre + d tan theta / cos psi` (the
/// latter today's `centre + d tan theta` at psi = 0).
#[must_use]
pub fn screen_cm(u: &Vector3<f64>, screen: &ScreenParams) -> Option<[f64; 2]> {
    let dot = dot_on_plane_m(u, screen.distance_m)?;
    let c = screen.center_cm();
    Some([c + 100.0 * dot.x, c - 100.0 * dot.y])
}
