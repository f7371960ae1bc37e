//! The rigid-body dynamics of the two gimbals and their motor rotors on a
//! rotating base, in the vector (Newton-Euler) form of docs/gimbal.md.
//!
//! Angles `q = [psi, theta]` (yaw of the outer body A relative to the base
//! B, `R_BA = Rz(psi)`; pitch of the inner body E relative to A, `R_AE =
//! Ry(theta)`), rates `dq`, accelerations `ddq`; the base rate `w_b` and its
//! derivative `dw_b` are in B's frame, rad/s and rad/s^2.

use nalgebra::{Matrix2, Matrix3, Rotation3, Vector2, Vector3};

/// A motor rotor spinning about its gimbal axis, joined to that axis through
/// its gear.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotor {
    /// Rotor inertia about its spin axis, kg m^2 (its transverse inertia,
    /// if any, belongs to the body that carries the stator).
    pub j_kg_m2: f64,
    /// Motor radians per gimbal radian, `n` of docs/gimbal.md: `1 / gear_ratio`
    /// in the paper's convention, `gear_ratio` for a physical reduction.
    pub n: f64,
    /// Whether the rotor turns with its carrier in inertial space (its
    /// rate `w_c + n dq`): true for a physical drive. False for the paper's
    /// lumped drive, which lives in the gimbal's coordinates relative to
    /// its carrier (its rate `n dq`): the carrier's motion reaches it only
    /// through the bodies.
    pub on_carrier: bool,
}

impl Rotor {
    /// 1 when the rotor sees its carrier's rate, 0 when it does not.
    pub(crate) fn carrier(&self) -> f64 {
        if self.on_carrier { 1.0 } else { 0.0 }
    }
}

/// The moving parts: both gimbal bodies and both rotors.
///
/// Inertia matrices are about the pivot (centres of mass on it), each in
/// its own body's frame. Products of inertia are the off-diagonal entries
/// of the matrix as they stand: `J[(0, 1)] = D_xy = -integral(x y dm)` (the
/// tensor's sign; texts that call `integral(x y dm)` the product of inertia
/// have the opposite sign). This is the convention of docs/gimbal.md's closed
/// form for `M`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bodies {
    /// Outer (yaw) body A, in A's frame, kg m^2.
    pub outer: Matrix3<f64>,
    /// Inner (pitch) body E, which carries the laser along its x axis, in
    /// E's frame, kg m^2.
    pub inner: Matrix3<f64>,
    /// The yaw motor's rotor: its stator is on the base, it spins about
    /// the base's z axis at `r + n dpsi`.
    pub yaw_rotor: Rotor,
    /// The pitch motor's rotor: its stator is on the outer body, it spins
    /// about A's y axis at `w_Ay + n dtheta`.
    pub pitch_rotor: Rotor,
}

/// The torques the two axes must apply for the motion `(q, dq, ddq)` on a
/// base turning at `w_b` with `dw_b`: `[tau_psi, tau_theta]`, N m, at the
/// gimbal side of the gears (`n` times the rotor-side torque).
///
/// docs/gimbal.md's vector form: `w_A`, `w_E` and their derivatives from the
/// base rate, `h = J dw + w x (J w)` per body, `tau_theta = e_y . h_E`,
/// `tau_psi = e_z . (h_A + Ry(theta) h_E)`; plus the rotors' axial
/// equations through their gears (`n J_m (dw_c + n ddq)` with `dw_c` the
/// carrier's inertial acceleration along the axis) and, on the yaw axis,
/// the pitch rotor's spin carried by A (`e_z . (w_A x h_r e_y)`). With both
/// rotors of zero inertia it is docs/gimbal.md's form exactly.
#[must_use]
pub fn inverse_dynamics(
    bodies: &Bodies,
    q: &Vector2<f64>,
    dq: &Vector2<f64>,
    ddq: &Vector2<f64>,
    w_b: &Vector3<f64>,
    dw_b: &Vector3<f64>,
) -> Vector2<f64> {
    let r_ba = Rotation3::from_axis_angle(&Vector3::z_axis(), q[0]);
    let r_ae = Rotation3::from_axis_angle(&Vector3::y_axis(), q[1]);
    let w_a = r_ba.inverse() * w_b + Vector3::new(0.0, 0.0, dq[0]);
    let dw_a = r_ba.inverse() * dw_b
        + Vector3::new(0.0, 0.0, ddq[0])
        + dq[0] * Vector3::new(w_a.y, -w_a.x, 0.0);
    let w_e = r_ae.inverse() * w_a + Vector3::new(0.0, dq[1], 0.0);
    let dw_e = r_ae.inverse() * dw_a
        + Vector3::new(0.0, ddq[1], 0.0)
        + dq[1] * Vector3::new(-w_e.z, 0.0, w_e.x);
    let h_a = bodies.outer * dw_a + w_a.cross(&(bodies.outer * w_a));
    let h_e = bodies.inner * dw_e + w_e.cross(&(bodies.inner * w_e));
    let tau_psi = (h_a + r_ae * h_e).z;
    let tau_theta = h_e.y;

    let (ry, rp) = (bodies.yaw_rotor, bodies.pitch_rotor);
    // The yaw rotor turns at r + n dpsi about B's z: its axial torque, seen
    // through the gear.
    let yaw_rotor = ry.n * ry.j_kg_m2 * (ry.carrier() * dw_b.z + ry.n * ddq[0]);
    // The pitch rotor turns at w_Ay + n dtheta about A's y: its axial
    // torque through its gear, and its angular momentum h_r e_y turned by
    // A's rate, which the yaw axis must supply.
    let h_r = rp.j_kg_m2 * (rp.carrier() * w_a.y + rp.n * dq[1]);
    let pitch_rotor = rp.n * rp.j_kg_m2 * (rp.carrier() * dw_a.y + rp.n * ddq[1]);
    let carried = rp.carrier() * w_a.cross(&Vector3::new(0.0, h_r, 0.0)).z;
    Vector2::new(tau_psi + yaw_rotor + carried, tau_theta + pitch_rotor)
}

/// The bias `n = ID(q, dq, 0, w_b, dw_b)` (Coriolis, centrifugal and the
/// base's feed-through) and the mass matrix by unit accelerations, `M[:, j]
/// = ID(q, dq, e_j, w_b, dw_b) - n`, as docs/gimbal.md computes them.
#[must_use]
pub fn bias_and_mass(
    bodies: &Bodies,
    q: &Vector2<f64>,
    dq: &Vector2<f64>,
    w_b: &Vector3<f64>,
    dw_b: &Vector3<f64>,
) -> (Vector2<f64>, Matrix2<f64>) {
    let id = |ddq: Vector2<f64>| inverse_dynamics(bodies, q, dq, &ddq, w_b, dw_b);
    let n = id(Vector2::zeros());
    let m = Matrix2::from_columns(&[id(Vector2::x()) - n, id(Vector2::y()) - n]);
    (n, m)
}

/// The mass matrix at angles `q`, kg m^2 (it depends on theta only).
#[must_use]
pub fn mass_matrix(bodies: &Bodies, q: &Vector2<f64>) -> Matrix2<f64> {
    let z = Vector3::zeros();
    bias_and_mass(bodies, q, &Vector2::zeros(), &z, &z).1
}

/// The accelerations `ddq = M^-1 (tau - n)` for net axis torques `tau`, N m
/// (motor torque through the gear minus friction); `None` when `M` is
/// singular (bodies that are not physical).
#[must_use]
pub fn accelerations(
    bodies: &Bodies,
    q: &Vector2<f64>,
    dq: &Vector2<f64>,
    tau: &Vector2<f64>,
    w_b: &Vector3<f64>,
    dw_b: &Vector3<f64>,
) -> Option<Vector2<f64>> {
    let (n, m) = bias_and_mass(bodies, q, dq, w_b, dw_b);
    solve2(&m, &(tau - n))
}

/// `M x = r` for a 2x2 `M`; `None` unless its determinant is positive and
/// finite (a mass matrix is positive definite).
pub(super) fn solve2(m: &Matrix2<f64>, r: &Vector2<f64>) -> Option<Vector2<f64>> {
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    (det.is_finite() && det > 0.0).then(|| {
        Vector2::new(
            (m[(1, 1)] * r.x - m[(0, 1)] * r.y) / det,
            (m[(0, 0)] * r.y - m[(1, 0)] * r.x) / det,
        )
    })
}

/// The same `n` and `M` as [`bias_and_mass`], from one pass over the
/// kinematics: the rotations written out and the unit accelerations' parts
/// (`dw_A += e_z`, `dw_E += Ry^T e_z` for `ddpsi`; `dw_E += e_y` for
/// `ddtheta`) applied to `J dw` alone, since the gyroscopic terms do not
/// depend on `ddq`. The plant's right-hand side; the tests hold it to the
/// literal form.
#[inline]
pub(super) fn bias_and_mass_fast(
    bodies: &Bodies,
    q: &Vector2<f64>,
    dq: &Vector2<f64>,
    w_b: &Vector3<f64>,
    dw_b: &Vector3<f64>,
) -> (Vector2<f64>, Matrix2<f64>) {
    let (sp, cp) = q.x.sin_cos();
    let (st, ct) = q.y.sin_cos();
    let rz_t = |v: &Vector3<f64>| Vector3::new(cp * v.x + sp * v.y, cp * v.y - sp * v.x, v.z);
    let ry_t = |v: &Vector3<f64>| Vector3::new(ct * v.x - st * v.z, v.y, st * v.x + ct * v.z);
    let w_a = rz_t(w_b) + Vector3::new(0.0, 0.0, dq.x);
    let dw_a = rz_t(dw_b) + dq.x * Vector3::new(w_a.y, -w_a.x, 0.0);
    let w_e = ry_t(&w_a) + Vector3::new(0.0, dq.y, 0.0);
    let dw_e = ry_t(&dw_a) + dq.y * Vector3::new(-w_e.z, 0.0, w_e.x);
    let (ja, je) = (&bodies.outer, &bodies.inner);
    let h_a = ja * dw_a + w_a.cross(&(ja * w_a));
    let h_e = je * dw_e + w_e.cross(&(je * w_e));
    // e_z . Ry v = a . v, with a = Ry^T e_z: what ddpsi adds to dw_E.
    let a = Vector3::new(-st, 0.0, ct);
    let (ry, rp) = (bodies.yaw_rotor, bodies.pitch_rotor);
    let h_r = rp.j_kg_m2 * (rp.carrier() * w_a.y + rp.n * dq.y);
    let n = Vector2::new(
        h_a.z
            + a.dot(&h_e)
            + ry.n * ry.j_kg_m2 * ry.carrier() * dw_b.z
            + rp.carrier() * w_a.x * h_r,
        h_e.y + rp.n * rp.j_kg_m2 * rp.carrier() * dw_a.y,
    );
    let je_a = je * a;
    let m = Matrix2::new(
        ja[(2, 2)] + a.dot(&je_a) + ry.n * ry.n * ry.j_kg_m2,
        a.dot(&je.column(1)),
        je_a.y,
        je[(1, 1)] + rp.n * rp.n * rp.j_kg_m2,
    );
    (n, m)
}

/// The inertial angular velocities of the outer and inner bodies, each in
/// its own frame, rad/s: `[w_A, w_E]`.
#[must_use]
pub fn body_rates(q: &Vector2<f64>, dq: &Vector2<f64>, w_b: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let r_ba = Rotation3::from_axis_angle(&Vector3::z_axis(), q[0]);
    let r_ae = Rotation3::from_axis_angle(&Vector3::y_axis(), q[1]);
    let w_a = r_ba.inverse() * w_b + Vector3::new(0.0, 0.0, dq[0]);
    let w_e = r_ae.inverse() * w_a + Vector3::new(0.0, dq[1], 0.0);
    [w_a, w_e]
}

/// The line of sight's inertial rates, rad/s: `[w_Ey, w_Ez]`, elevation
/// and cross-elevation (the roll about the line of sight, `w_Ex`, does not
/// move the dot).
#[must_use]
pub fn line_of_sight_rates(
    q: &Vector2<f64>,
    dq: &Vector2<f64>,
    w_b: &Vector3<f64>,
) -> Vector2<f64> {
    let [_, w_e] = body_rates(q, dq, w_b);
    Vector2::new(w_e.y, w_e.z)
}

/// The gimbal rates that cancel both line-of-sight rates for the base rate
/// `w_b = [p, q, r]` (indirect stabilisation), rad/s: `[dpsi_ff,
/// dtheta_ff]` with `dtheta_ff = p sin psi - q cos psi` and `dpsi_ff = -r -
/// tan theta (p cos psi + q sin psi)`. `None` at theta = +-90 deg, where
/// yaw has no authority on the cross-elevation.
#[must_use]
pub fn feed_forward_rates(q: &Vector2<f64>, w_b: &Vector3<f64>) -> Option<Vector2<f64>> {
    let (sp, cp) = q[0].sin_cos();
    let (st, ct) = q[1].sin_cos();
    if ct.abs() < 1e-12 {
        return None;
    }
    let rates = Vector2::new(
        -w_b.z - st / ct * (w_b.x * cp + w_b.y * sp),
        w_b.x * sp - w_b.y * cp,
    );
    (rates.x.is_finite() && rates.y.is_finite()).then_some(rates)
}
