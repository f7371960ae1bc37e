use approx::assert_relative_eq;
use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};

use super::plant::{advance_attitude, amplifier_profile, rk4_staged};
use super::*;
use crate::blocks::{MotorGimbal, MotorState, Sensor, ServoAmplifier, Zoh};
use crate::params::{PlantParams, ScreenParams};
use crate::rng::Rng;

/// Random states and bodies from a seed, the same on every run.
struct Draw(Rng);

impl Draw {
    fn new(seed: u64) -> Self {
        Self(Rng::new(seed))
    }

    /// Uniform in `[0, 1)`.
    fn next(&mut self) -> f64 {
        self.0.unit()
    }

    /// Uniform in `[lo, hi)`.
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        self.0.range(lo, hi)
    }

    fn vec2(&mut self, a: f64) -> Vector2<f64> {
        Vector2::new(self.range(-a, a), self.range(-a, a))
    }

    fn vec3(&mut self, a: f64) -> Vector3<f64> {
        Vector3::new(self.range(-a, a), self.range(-a, a), self.range(-a, a))
    }

    /// A physical inertia with products: point masses about the pivot,
    /// `sum m (|r|^2 I - r r^T)`.
    fn inertia(&mut self) -> Matrix3<f64> {
        (0..4).fold(Matrix3::zeros(), |j, _| {
            let r = self.vec3(1.0);
            let m = self.range(0.2, 1.0);
            j + (Matrix3::identity() * r.norm_squared() - r * r.transpose()) * m
        })
    }

    /// Both bodies with full inertias and both rotors, of order 1.
    fn bodies(&mut self) -> Bodies {
        Bodies {
            outer: self.inertia(),
            inner: self.inertia(),
            yaw_rotor: Rotor {
                j_kg_m2: self.range(0.1, 1.0),
                n: self.range(0.3, 3.0),
                on_carrier: true,
            },
            pitch_rotor: Rotor {
                j_kg_m2: self.range(0.1, 1.0),
                n: self.range(0.3, 3.0),
                on_carrier: true,
            },
        }
    }
}

/// The kinetic energy of both bodies and both rotors for base rate `w_b`,
/// written out independently of the module: `1/2 w^T J w` per body with
/// `w_A = Rz^T w_B + dpsi e_z`, `w_E = Ry^T w_A + dtheta e_y`, and `1/2 J_m
/// (carrier rate + n dq)^2` per rotor.
fn kinetic_energy(b: &Bodies, q: &Vector2<f64>, dq: &Vector2<f64>, w_b: &Vector3<f64>) -> f64 {
    let (sp, cp) = q.x.sin_cos();
    let (st, ct) = q.y.sin_cos();
    let rz = Matrix3::new(cp, -sp, 0.0, sp, cp, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(ct, 0.0, st, 0.0, 1.0, 0.0, -st, 0.0, ct);
    let w_a = rz.transpose() * w_b + Vector3::z() * dq.x;
    let w_e = ry.transpose() * w_a + Vector3::y() * dq.y;
    let (ry_, rp) = (b.yaw_rotor, b.pitch_rotor);
    0.5 * w_a.dot(&(b.outer * w_a))
        + 0.5 * w_e.dot(&(b.inner * w_e))
        + 0.5 * ry_.j_kg_m2 * (w_b.z + ry_.n * dq.x).powi(2)
        + 0.5 * rp.j_kg_m2 * (w_a.y + rp.n * dq.y).powi(2)
}

/// Fourth-order central difference of `f` at 0 with step `h`.
fn derivative(h: f64, f: impl Fn(f64) -> f64) -> f64 {
    (f(-2.0 * h) - 8.0 * f(-h) + 8.0 * f(h) - f(2.0 * h)) / (12.0 * h)
}

/// Integrates the gimbal alone (no drives, net axis torques zero) with
/// RK4 at step `h` on a base moving as `base(t) -> (w_b, dw_b)`; calls
/// `each(t, q, dq)` after every step.
fn free_motion(
    bodies: &Bodies,
    q0: Vector2<f64>,
    dq0: Vector2<f64>,
    h: f64,
    steps: usize,
    base: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>),
    mut each: impl FnMut(f64, &Vector2<f64>, &Vector2<f64>),
) {
    let mut x = [q0.x, q0.y, dq0.x, dq0.y];
    for k in 0..steps {
        let t0 = k as f64 * h;
        let times = [t0, t0 + h / 2.0, t0 + h];
        x = rk4_staged(&x, h, |s, x| {
            let (w, dw) = base(times[s]);
            let (q, dq) = (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
            let ddq = accelerations(bodies, &q, &dq, &Vector2::zeros(), &w, &dw)
                .expect("M is positive definite");
            [x[2], x[3], ddq.x, ddq.y]
        });
        each(t0 + h, &Vector2::new(x[0], x[1]), &Vector2::new(x[2], x[3]));
    }
}

#[test]
fn closed_form_mass_matrix_matches_inverse_dynamics() {
    // docs/gimbal.md's closed form (J_A's products do not enter), plus the
    // rotors' reflected inertias n^2 J_m on the diagonal.
    let mut rng = Draw::new(1);
    for _ in 0..200 {
        let mut b = rng.bodies();
        let with_rotors = rng.next() < 0.5;
        if !with_rotors {
            b.yaw_rotor.j_kg_m2 = 0.0;
            b.pitch_rotor.j_kg_m2 = 0.0;
        }
        let (q, dq) = (rng.vec2(3.0), rng.vec2(2.0));
        let (w, dw) = (rng.vec3(1.0), rng.vec3(1.0));
        let (_, m) = bias_and_mass(&b, &q, &dq, &w, &dw);
        let (s, c) = q.y.sin_cos();
        let je = &b.inner;
        let (dxy, dxz, dyz) = (je[(0, 1)], je[(0, 2)], je[(1, 2)]);
        let (ry, rp) = (b.yaw_rotor, b.pitch_rotor);
        let m11 = b.outer[(2, 2)] + je[(0, 0)] * s * s + je[(2, 2)] * c * c
            - dxz * (2.0 * q.y).sin()
            + ry.n * ry.n * ry.j_kg_m2;
        let m12 = dyz * c - dxy * s;
        let m22 = je[(1, 1)] + rp.n * rp.n * rp.j_kg_m2;
        let scale = b.outer.trace() + je.trace();
        for (got, want) in [
            (m[(0, 0)], m11),
            (m[(0, 1)], m12),
            (m[(1, 0)], m12),
            (m[(1, 1)], m22),
        ] {
            assert!((got - want).abs() < 1e-12 * scale, "{got} vs {want}");
        }
        assert_relative_eq!(mass_matrix(&b, &q), m, epsilon = 1e-12 * scale);
    }
}

#[test]
fn one_pass_bias_and_mass_match_the_literal_vector_form() {
    // The plant's right-hand side against docs/gimbal.md's recipe (three calls
    // of the inverse dynamics), on random states with full inertias.
    let mut rng = Draw::new(2);
    for _ in 0..200 {
        let b = rng.bodies();
        let (q, dq) = (rng.vec2(3.0), rng.vec2(3.0));
        let (w, dw) = (rng.vec3(2.0), rng.vec3(5.0));
        let (n, m) = bias_and_mass(&b, &q, &dq, &w, &dw);
        let (n_fast, m_fast) = dynamics::bias_and_mass_fast(&b, &q, &dq, &w, &dw);
        assert_relative_eq!(n_fast, n, epsilon = 1e-12 * (1.0 + n.norm()));
        assert_relative_eq!(m_fast, m, epsilon = 1e-12 * (1.0 + m.norm()));
    }
}

#[test]
fn newton_euler_matches_lagrange_on_random_states() {
    // tau = d/dt dT/d(dq) - dT/dq with T the kinetic energy of both bodies
    // and both rotors on a base turning at w(t) = w + dw t, along the
    // trajectory q + dq t + ddq t^2/2. dT/d(dq) by a central difference
    // (exact for a quadratic), the rest by fourth-order differences with
    // steps of 2e-3: truncation ~1e-13 and rounding ~1e-12 for quantities
    // of order 1, so the torques (of order 1-10) must agree to 1e-8.
    let mut rng = Draw::new(3);
    for _ in 0..100 {
        let b = rng.bodies();
        let (q, dq, ddq) = (rng.vec2(3.0), rng.vec2(2.0), rng.vec2(2.0));
        let (w, dw) = (rng.vec3(1.5), rng.vec3(1.5));
        let tau = inverse_dynamics(&b, &q, &dq, &ddq, &w, &dw);
        let at = |t: f64| (q + dq * t + ddq * (t * t / 2.0), dq + ddq * t, w + dw * t);
        for j in 0..2 {
            let e = Vector2::ith(j, 1.0);
            let momentum = |t: f64| {
                let (q, dq, w) = at(t);
                (kinetic_energy(&b, &q, &(dq + e), &w) - kinetic_energy(&b, &q, &(dq - e), &w))
                    / 2.0
            };
            let dp_dt = derivative(2e-3, momentum);
            let dt_dq = derivative(2e-3, |s| kinetic_energy(&b, &(q + e * s), &dq, &w));
            let lagrange = dp_dt - dt_dq;
            assert!(
                (tau[j] - lagrange).abs() < 1e-8 * (1.0 + tau[j].abs()),
                "axis {j}: Newton-Euler {} vs Lagrange {lagrange}",
                tau[j]
            );
        }
    }
}

#[test]
fn kinetic_energy_is_constant_on_a_still_base() {
    // No torque, no friction, full inertias and rotors: 1/2 dq^T M dq over
    // 20 s (2e4 RK4 steps of 1 ms, motion of order 1 rad/s) must stay to
    // 1e-11 of itself (measured 1.6e-14).
    let mut rng = Draw::new(4);
    let b = rng.bodies();
    let energy = |q: &Vector2<f64>, dq: &Vector2<f64>| 0.5 * dq.dot(&(mass_matrix(&b, q) * dq));
    let (q0, dq0) = (Vector2::new(0.3, -0.4), Vector2::new(1.3, -0.9));
    let e0 = energy(&q0, &dq0);
    let still = |_| (Vector3::zeros(), Vector3::zeros());
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut worst: f64 = 0.0;
    free_motion(&b, q0, dq0, 1e-3, 20_000, still, |_, q, dq| {
        worst = worst.max((energy(q, dq) - e0).abs() / e0);
        lo = lo.min(dq.x);
        hi = hi.max(dq.x);
    });
    assert!(worst < 1e-11, "energy drifted by {worst:e} of itself");
    // The axes exchange energy (the motion is coupled), so the test sees it.
    assert!(hi - lo > 0.05 * dq0.x.abs(), "yaw rate {lo}..{hi}");
    // A wrong sign of the transport term would not keep it.
    assert_relative_eq!(
        kinetic_energy(&b, &q0, &dq0, &Vector3::zeros()),
        e0,
        max_relative = 1e-12
    );
}

#[test]
fn direct_drive_inner_gimbal_holds_its_inertial_pitch_rate() {
    // n = 1, no current, no back-emf torque, no friction, base pitching at
    // 0.5 rad/s amplitude and 2 Hz with yaw at zero: the inner body's
    // inertial pitch rate w_Ey stays 0 (the rotor is then part of E). With
    // a 90:1 reduction its rotor, dragged at n times the relative rate,
    // does not let it. Tolerance 1e-10 rad/s (2e-10 of the base rate): RK4
    // integrates theta's rate as Simpson's rule on the base's acceleration,
    // of error ~1e-13 per 1 ms step at 2 Hz.
    let base = |t: f64| {
        let w = std::f64::consts::TAU * 2.0;
        (
            Vector3::new(0.0, 0.5 * (w * t).sin(), 0.0),
            Vector3::new(0.0, 0.5 * w * (w * t).cos(), 0.0),
        )
    };
    let mut b = Bodies {
        outer: Matrix3::from_diagonal(&Vector3::new(1.0, 1.2, 0.9)),
        inner: Matrix3::from_diagonal(&Vector3::new(0.5, 0.7, 0.4)),
        yaw_rotor: Rotor {
            j_kg_m2: 0.3,
            n: 1.0,
            on_carrier: true,
        },
        pitch_rotor: Rotor {
            j_kg_m2: 0.2,
            n: 1.0,
            on_carrier: true,
        },
    };
    let run = |b: &Bodies| {
        let mut worst: f64 = 0.0;
        free_motion(
            b,
            Vector2::new(0.0, 0.3),
            Vector2::zeros(),
            1e-3,
            2000,
            base,
            |t, q, dq| {
                let (w, _) = base(t);
                worst = worst.max(body_rates(q, dq, &w)[1].y.abs());
            },
        );
        worst
    };
    let held = run(&b);
    assert!(held < 1e-10, "w_Ey reached {held:e} rad/s");
    b.pitch_rotor.n = 90.0;
    let dragged = run(&b);
    assert!(dragged > 0.1, "w_Ey only reached {dragged:e} rad/s");
}

#[test]
fn base_rate_feed_forward_keeps_the_line_of_sight_still() {
    // On random states the fed-forward rates cancel both line-of-sight
    // rates; and a gimbal moved at those rates on a base turning about all
    // three axes keeps the laser's room direction (and so the dot) fixed:
    // to 1e-12 rad over 5 s of 1 ms RK4 steps (measured 3e-15), while without them it turns
    // by more than 0.1 rad.
    let mut rng = Draw::new(5);
    for _ in 0..200 {
        let q = Vector2::new(rng.range(-3.0, 3.0), rng.range(-1.4, 1.4));
        let w = rng.vec3(2.0);
        let ff = feed_forward_rates(&q, &w).expect("away from theta = 90 deg");
        let los = line_of_sight_rates(&q, &ff, &w);
        assert!(los.norm() < 1e-12 * (1.0 + w.norm()), "{los}");
    }
    assert!(
        feed_forward_rates(
            &Vector2::new(0.0, std::f64::consts::FRAC_PI_2),
            &Vector3::x()
        )
        .is_none()
    );

    let rate = |t: f64| {
        let tau = std::f64::consts::TAU;
        Vector3::new(
            0.3 * (tau * 1.1 * t).sin(),
            0.2 * (tau * 0.7 * t).cos(),
            0.25 * (tau * 0.5 * t + 1.0).sin(),
        )
    };
    let drift = |feed_forward: bool| {
        let (h, mut q, mut attitude) = (1e-3, Vector2::new(0.2, -0.3), UnitQuaternion::identity());
        let u0 = line_of_sight(&attitude, &q);
        let mut worst: f64 = 0.0;
        for k in 0..5000 {
            let t0 = k as f64 * h;
            let w = [rate(t0), rate(t0 + h / 2.0), rate(t0 + h)];
            let x = rk4_staged(&[q.x, q.y], h, |s, x| {
                let ff = feed_forward_rates(&Vector2::new(x[0], x[1]), &w[s]).expect("ff");
                if feed_forward { [ff.x, ff.y] } else { [0.0; 2] }
            });
            q = Vector2::new(x[0], x[1]);
            attitude = advance_attitude(&attitude, h, &w);
            // The chord, not `angle` (whose acos loses half the digits).
            worst = worst.max((line_of_sight(&attitude, &q) - u0).norm());
        }
        worst
    };
    let held = drift(true);
    assert!(held < 1e-12, "line of sight turned by {held:e} rad");
    assert!(drift(false) > 0.1);
}

/// The pitch drive of the reduction tests: other numbers than yaw's, so
/// that swapped axes show.
fn other_plant() -> PlantParams {
    PlantParams {
        j_kg_m2: 1.2e-5,
        kt_nm_per_a: 0.07,
        kb_v_s_per_rad: 0.07,
        b_nm_s_per_rad: 0.002,
        ..PlantParams::PAPER
    }
}

/// Today's axis `[v_pwm, i, omega, shaft]` (the blocks' own equations),
/// advanced by the coupled plant's integrator: the exact amplifier and
/// RK4 on the rest, in `substeps` sub-steps.
fn todays_axis_step(p: &PlantParams, x: &mut [f64; 4], dt_s: f64, substeps: usize, v_c: f64) {
    let motor = MotorGimbal::new(p);
    let h = dt_s / substeps as f64;
    let decay = [(-h / (2.0 * p.amp_tau_s)).exp(), (-h / p.amp_tau_s).exp()];
    for _ in 0..substeps {
        let v = amplifier_profile(x[0], v_c, p.amp_gain, p.amp_limit_v, decay);
        let [i, w, s] = rk4_staged(&[x[1], x[2], x[3]], h, |k, y| {
            let d = motor.derivative(
                MotorState {
                    current_a: y[0],
                    omega_rad_s: y[1],
                },
                v[k],
                0.0,
            );
            [d.current_a, d.omega_rad_s, y[1]]
        });
        *x = [v[2], i, w, s];
    }
}

#[test]
fn still_round_gimbal_reduces_to_todays_axes_under_the_same_integrator() {
    // Still base, diagonal inertias, J_Ex = J_Ez (the default gimbal): a
    // step of each axis, of both, and of both against a limited amplifier
    // give today's axes, angle = kg shaft and rate = kg omega, to 1e-9 of
    // each signal's peak over 0.3 s at 10 kHz.
    let limited = |p: PlantParams| PlantParams {
        amp_limit_v: Some(1.5),
        ..p
    };
    let cases = [
        (PlantParams::PAPER, other_plant(), [1.0, 0.0]),
        (PlantParams::PAPER, other_plant(), [0.0, 1.0]),
        (PlantParams::PAPER, other_plant(), [1.0, -0.5]),
        (
            limited(PlantParams::PAPER),
            limited(other_plant()),
            [2.0, -2.0],
        ),
    ];
    let dt = 1e-4;
    for (yaw, pitch, v) in cases {
        let mut plant = CoupledPlant::new(&yaw, &pitch, &GimbalParams::default()).expect("valid");
        let substeps = plant.substeps(dt, &Vector3::zeros());
        assert_eq!(substeps, 1, "one sub-step at 10 kHz for Table I");
        let params = [yaw, pitch];
        let mut today = [[0.0; 4]; 2];
        let mut got = Vec::new();
        let mut want = Vec::new();
        for _ in 0..3000 {
            plant.step(dt, v, BaseSample::STILL);
            for a in 0..2 {
                todays_axis_step(&params[a], &mut today[a], dt, substeps, v[a]);
                let kg = params[a].gear_ratio;
                got.push([
                    plant.angles_rad()[a],
                    plant.rates_rad_s()[a],
                    plant.currents_a()[a],
                    plant.v_pwm()[a],
                ]);
                want.push([kg * today[a][3], kg * today[a][2], today[a][1], today[a][0]]);
            }
        }
        for signal in 0..4 {
            let peak = want.iter().map(|w| w[signal].abs()).fold(0.0, f64::max);
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (g[signal] - w[signal]).abs())
                .fold(0.0, f64::max);
            assert!(
                worst <= 1e-9 * peak.max(1e-300),
                "case {v:?}, signal {signal}: {worst:e} of peak {peak:e}"
            );
        }
    }
}

#[test]
fn still_round_gimbal_follows_the_exact_zoh_axis() {
    // The same steps against twin's exact discretisation of today's axis
    // (sim::plant_model and blocks::Zoh): RK4 at one 0.1 ms sub-step,
    // |h lambda| = 0.066 for the armature, is within 1e-8 of the peak
    // angle and rate over 0.3 s (measured: 4e-9 for the rate, 2e-11 for
    // the angle).
    let dt = 1e-4;
    let params = [PlantParams::PAPER, other_plant()];
    let zoh = params.map(|p| {
        let (a, b) = crate::model::plant_model(&p);
        Zoh::new(&a, &b, dt)
    });
    for v in [[1.0, 0.0], [0.0, 1.0], [1.0, -0.5]] {
        let mut plant =
            CoupledPlant::new(&params[0], &params[1], &GimbalParams::default()).expect("valid");
        let mut x = [[0.0; 4]; 2];
        let mut worst = [[0.0f64; 2]; 2];
        let mut peak = [[0.0f64; 2]; 2];
        for _ in 0..3000 {
            plant.step(dt, v, BaseSample::STILL);
            for a in 0..2 {
                x[a] = zoh[a].step(&x[a], &[v[a]]);
                let kg = params[a].gear_ratio;
                let want = [kg * x[a][3], kg * x[a][2]];
                let got = [plant.angles_rad()[a], plant.rates_rad_s()[a]];
                for s in 0..2 {
                    worst[a][s] = worst[a][s].max((got[s] - want[s]).abs());
                    peak[a][s] = peak[a][s].max(want[s].abs());
                }
            }
        }
        for a in 0..2 {
            for s in 0..2 {
                assert!(
                    worst[a][s] <= 1e-8 * peak[a][s] + 1e-300,
                    "case {v:?}, axis {a}, signal {s}: {:e} of peak {:e}",
                    worst[a][s],
                    peak[a][s]
                );
            }
        }
    }
}

#[test]
fn amplifier_output_saturates_like_todays_amplifier() {
    // A 2 V limit pushed at 10 V, then -10 V: the output is today's
    // ServoAmplifier's at every step, pinned at the limit.
    let p = PlantParams {
        amp_limit_v: Some(2.0),
        ..PlantParams::PAPER
    };
    let mut plant = CoupledPlant::new(&p, &p, &GimbalParams::default()).expect("valid");
    let mut amp = ServoAmplifier::new(p.amp_gain, p.amp_tau_s, p.amp_limit_v);
    let mut pinned = 0;
    for k in 0..4000 {
        let v_c = if k < 2000 { 10.0 } else { -10.0 };
        plant.step(1e-4, [v_c, -v_c], BaseSample::STILL);
        let want = amp.step(1e-4, v_c);
        assert_relative_eq!(plant.v_pwm()[0], want, epsilon = 1e-12);
        assert_relative_eq!(plant.v_pwm()[1], -want, epsilon = 1e-12);
        assert_eq!(plant.saturated(), [amp.saturated(); 2]);
        pinned += usize::from(amp.saturated());
    }
    assert!(pinned > 3000, "pinned for {pinned} steps");
    assert!(plant.currents_a().iter().all(|i| i.is_finite()));
}

#[test]
fn still_base_dot_matches_the_sensor() {
    // Yaw to screen x, pitch to screen y, with today's signs: x = centre +
    // d tan psi (the yaw sensor's own formula), y = centre + d tan theta /
    // cos psi, today's pitch sensor at psi = 0.
    let screen = ScreenParams::PAPER;
    let sensor = Sensor::new(screen);
    let p = PlantParams::PAPER;
    let mut plant = CoupledPlant::new(&p, &p, &GimbalParams::default()).expect("valid");
    let mut rng = Draw::new(6);
    for k in 0..100 {
        let psi = if k == 0 { 0.0 } else { rng.range(-0.04, 0.04) };
        let theta = rng.range(-0.04, 0.04);
        plant.set_gimbal([psi, theta], [0.0; 2]);
        let [x, y] = plant.screen_cm(&screen).expect("towards the screen");
        let want_x = sensor.dot_position_cm(psi).expect("on the plane");
        assert_relative_eq!(x, want_x, epsilon = 1e-12);
        let want_y = screen.center_cm() + 360.0 * theta.tan() / psi.cos();
        assert_relative_eq!(y, want_y, epsilon = 1e-12);
        if psi == 0.0 {
            assert_relative_eq!(
                y,
                sensor.dot_position_cm(theta).expect("on"),
                epsilon = 1e-12
            );
        }
        let dot = plant.dot_m(screen.distance_m).expect("towards the screen");
        assert_relative_eq!(dot.x, 3.6 * psi.tan(), epsilon = 1e-14);
        assert_relative_eq!(dot.y, -3.6 * theta.tan() / psi.cos(), epsilon = 1e-14);
    }
    // Driving either axis with a positive voltage moves the dot the way it
    // moves today: right and up.
    plant.set_gimbal([0.0; 2], [0.0; 2]);
    for _ in 0..200 {
        plant.step(1e-4, [0.1, 0.1], BaseSample::STILL);
    }
    let [x, y] = plant.screen_cm(&screen).expect("on");
    assert!(x > screen.center_cm() && y > screen.center_cm(), "{x} {y}");
    plant.set_gimbal([0.0, 2.0], [0.0; 2]);
    assert!(plant.dot_m(3.6).is_none(), "pointing away");
}

#[test]
fn base_attitude_integrates_the_base_rate() {
    // A base turning about a fixed axis at a ramped rate w(t) = axis (a +
    // b t): R = exp([axis]x (a t + b t^2/2)), to 1e-11 rad after 1 s at
    // 10 kHz. With the gimbal at zero and the base yawing, the dot moves by
    // d tan(yaw) (a still gimbal on a diagonal, round body feels no torque
    // from a constant rate).
    let p = PlantParams::PAPER;
    let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
    let (a, b) = (0.4, 0.3);
    let mut plant = CoupledPlant::new(&p, &p, &GimbalParams::default()).expect("valid");
    for k in 0..10_000 {
        let t = k as f64 * 1e-4;
        let base = BaseSample {
            w_b: axis * (a + b * t),
            dw_b: axis * b,
        };
        plant.step(1e-4, [0.0; 2], base);
    }
    let want = UnitQuaternion::from_scaled_axis(axis * (a + b / 2.0));
    assert!(plant.base_attitude().angle_to(&want) < 1e-11);
    assert_relative_eq!(plant.base_rate_rad_s(), axis * (a + b), epsilon = 1e-12);

    let mut plant = CoupledPlant::new(&p, &p, &GimbalParams::default()).expect("valid");
    let yaw = BaseSample {
        w_b: Vector3::new(0.0, 0.0, 0.2),
        dw_b: Vector3::zeros(),
    };
    for _ in 0..1000 {
        plant.step(1e-4, [0.0; 2], yaw);
    }
    assert!(plant.angles_rad().iter().all(|q| q.abs() < 1e-15));
    let dot = plant.dot_m(3.6).expect("towards the screen");
    assert_relative_eq!(dot.x, 3.6 * 0.02f64.tan(), max_relative = 1e-12);
    assert!(dot.y.abs() < 1e-15);
}

#[test]
fn each_drive_follows_the_gear_and_motor_equation() {
    // docs/gimbal.md: (J_L + n^2 J_m) ddq + n^2 b dq = n kt i - (J_L + n J_m)
    // dw_c, with the stator's carrier turning at w_c along the axis (the
    // base's r for yaw, A's y rate for pitch), and La di/dt = v - Ra i - kb
    // n dq; in both gear conventions.
    let mut rng = Draw::new(7);
    let p = PlantParams::PAPER;
    let conventions = [
        GimbalParams::PAPER,
        GimbalParams {
            gear: GearConvention::Reduction,
            outer: InertiaParams::diagonal(2e-3, 2e-3, 3e-3),
            inner: InertiaParams::diagonal(1e-3, 2e-3, 1e-3),
        },
    ];
    for gimbal in conventions {
        let plant = CoupledPlant::new(&p, &p, &gimbal).expect("valid");
        let b = *plant.bodies();
        for _ in 0..50 {
            let (i, rate, dw_c, v) = (
                rng.range(-1.0, 1.0),
                rng.range(-2.0, 2.0),
                rng.range(-5.0, 5.0),
                rng.range(-3.0, 3.0),
            );
            let w_c = rng.range(-1.0, 1.0);
            // Yaw, any pitch angle, the base turning about its z only.
            let theta = rng.range(-1.0, 1.0);
            let x = [i, 0.0, rng.range(-3.0, 3.0), theta, rate, 0.0];
            let d = plant.rates(
                &x,
                [v, 0.0],
                &Vector3::new(0.0, 0.0, w_c),
                &Vector3::new(0.0, 0.0, dw_c),
            );
            let r = b.yaw_rotor;
            let (n, jm, jl) = (r.n, r.j_kg_m2, b.outer[(2, 2)] + b.inner[(2, 2)]);
            let want = (n * p.kt_nm_per_a * i
                - n * n * p.b_nm_s_per_rad * rate
                - (jl + n * jm * r.carrier()) * dw_c)
                / (jl + n * n * jm);
            assert_relative_eq!(d[4], want, max_relative = 1e-10);
            assert!(d[5].abs() < 1e-12 * want.abs().max(1.0));
            let di = (v - p.ra_ohm * i - p.kb_v_s_per_rad * n * rate) / p.la_h;
            assert_relative_eq!(d[0], di, max_relative = 1e-12);
            // Pitch, yaw at zero, the base turning about its y only.
            let x = [0.0, i, 0.0, theta, 0.0, rate];
            let d = plant.rates(
                &x,
                [0.0, v],
                &Vector3::new(0.0, w_c, 0.0),
                &Vector3::new(0.0, dw_c, 0.0),
            );
            let r = b.pitch_rotor;
            let (n, jm, jl) = (r.n, r.j_kg_m2, b.inner[(1, 1)]);
            let want = (n * p.kt_nm_per_a * i
                - n * n * p.b_nm_s_per_rad * rate
                - (jl + n * jm * r.carrier()) * dw_c)
                / (jl + n * n * jm);
            assert_relative_eq!(d[5], want, max_relative = 1e-10);
            assert!(d[4].abs() < 1e-12 * want.abs().max(1.0));
            let di = (v - p.ra_ohm * i - p.kb_v_s_per_rad * n * rate) / p.la_h;
            assert_relative_eq!(d[1], di, max_relative = 1e-12);
        }
    }
}

#[test]
fn paper_gimbal_shares_the_lumped_inertia_with_its_rotors() {
    // J = J_m + J_body / n^2 with n = 1/kg: the rotors keep what the
    // default bodies do not take of Table I's 1.1e-5 kg m^2.
    let p = PlantParams::PAPER;
    // The paper has no bodies: the rotors hold it all, in the gimbal's
    // coordinates (the drive carried with the base).
    let plain = CoupledPlant::new(&p, &p, &GimbalParams::default()).expect("valid");
    assert_eq!(plain.bodies().yaw_rotor.j_kg_m2, 1.1e-5);
    assert!(!plain.bodies().yaw_rotor.on_carrier && !plain.bodies().pitch_rotor.on_carrier);
    let given = GimbalParams {
        outer: InertiaParams::diagonal(2e-10, 2e-10, 3e-10),
        inner: InertiaParams::diagonal(2e-10, 3e-10, 2e-10),
        ..GimbalParams::PAPER
    };
    let plant = CoupledPlant::new(&p, &p, &given).expect("valid");
    let b = plant.bodies();
    assert_relative_eq!(b.yaw_rotor.n, 1.0 / 90.0, max_relative = 1e-15);
    assert_relative_eq!(
        b.yaw_rotor.j_kg_m2,
        1.1e-5 - 5e-10 * 8100.0,
        max_relative = 1e-12
    );
    assert_relative_eq!(
        b.pitch_rotor.j_kg_m2,
        1.1e-5 - 3e-10 * 8100.0,
        max_relative = 1e-12
    );
    let m = mass_matrix(b, &Vector2::new(0.7, -0.4));
    assert_relative_eq!(
        m,
        nalgebra::Matrix2::from_diagonal_element(1.1e-5 / 8100.0),
        max_relative = 1e-12
    );
}

#[test]
fn bad_parameters_are_refused_with_their_key() {
    let p = PlantParams::PAPER;
    let d = GimbalParams::default();
    let with_inner = |inner| GimbalParams { inner, ..d };
    let with_outer = |outer| GimbalParams { outer, ..d };
    let cases = [
        // 2.5e-9 at the gimbal is 2.0e-5 at the motor: more than 1.1e-5.
        (
            with_inner(InertiaParams::diagonal(2e-9, 2.5e-9, 1e-9)),
            "gimbal.inner.jyy_kg_m2",
        ),
        // 1.4e-9 at the gimbal is 1.13e-5 at the yaw motor.
        (
            with_outer(InertiaParams::diagonal(1e-9, 1e-9, 1.4e-9)),
            "gimbal.outer.jzz_kg_m2",
        ),
        // Exactly all of it leaves the rotor nothing.
        (
            with_inner(InertiaParams::diagonal(1e-9, 1.1e-5 / 8100.0, 1e-9)),
            "gimbal.inner.jyy_kg_m2",
        ),
        (
            with_inner(InertiaParams::diagonal(1e-10, 1e-10, 3e-10)),
            "gimbal.inner",
        ),
        (
            with_outer(InertiaParams {
                jxy_kg_m2: 5e-10,
                ..InertiaParams::diagonal(2e-10, 2e-10, 3e-10)
            }),
            "gimbal.outer",
        ),
        (
            with_inner(InertiaParams {
                jxz_kg_m2: f64::NAN,
                ..d.inner
            }),
            "gimbal.inner.jxz_kg_m2",
        ),
        (
            with_outer(InertiaParams::diagonal(-1e-10, 2e-10, 2e-10)),
            "gimbal.outer.jxx_kg_m2",
        ),
    ];
    for (gimbal, key) in cases {
        let e = CoupledPlant::new(&p, &p, &gimbal).expect_err("refused");
        assert_eq!(e.key, key, "{e}");
    }
    let bad_pitch = PlantParams { la_h: 0.0, ..p };
    let e = CoupledPlant::new(&p, &bad_pitch, &d).expect_err("refused");
    assert_eq!(e.key, "pitch.plant.la_h");
    let bad_yaw = PlantParams {
        gear_ratio: f64::NAN,
        ..p
    };
    let e = CoupledPlant::new(&bad_yaw, &p, &d).expect_err("refused");
    assert_eq!(e.key, "yaw.plant.gear_ratio");
    // The TOML form: unknown keys refused, left-out ones the defaults.
    assert!(toml::from_str::<GimbalParams>("gear = \"paper\"\nspin = 1.0\n").is_err());
    assert!(toml::from_str::<GimbalParams>("gear = \"step-up\"\n").is_err());
    let g: GimbalParams = toml::from_str("gear = \"reduction\"\n[inner]\njxx_kg_m2 = 1e-3\njyy_kg_m2 = 2e-3\njzz_kg_m2 = 1e-3\njxz_kg_m2 = 1e-4\n")
        .expect("parses");
    assert_eq!(g.gear, GearConvention::Reduction);
    assert_eq!(g.outer, d.outer);
    assert_eq!(g.inner.jxz_kg_m2, 1e-4);
    assert_eq!(toml::from_str::<GimbalParams>("").expect("empty"), d);
}
