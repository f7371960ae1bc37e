use crate::analysis::TransferFunction;
use crate::params::PlantParams;

/// State of the armature circuit and gimbal axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorState {
    /// Armature current i, A.
    pub current_a: f64,
    /// Motor speed omega, rad/s.
    pub omega_rad_s: f64,
}

/// Armature circuit and rigid gimbal axis: `La di/dt + Ra i + kb omega = v`,
/// `J domega/dt + b omega = kt i - T_load`.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorGimbal {
    /// Armature resistance Ra, ohm.
    pub ra_ohm: f64,
    /// Armature inductance La, H.
    pub la_h: f64,
    /// Moment of inertia J, kg m^2.
    pub j_kg_m2: f64,
    /// Back-emf constant kb, V/(rad/s).
    pub kb_v_s_per_rad: f64,
    /// Torque constant kt, N m/A.
    pub kt_nm_per_a: f64,
    /// Viscous damping b, N m s/rad.
    pub b_nm_s_per_rad: f64,
    /// Current and speed.
    pub state: MotorState,
}

impl MotorGimbal {
    /// A motor at rest with the plant's parameters.
    #[must_use]
    pub fn new(p: &PlantParams) -> Self {
        Self {
            ra_ohm: p.ra_ohm,
            la_h: p.la_h,
            j_kg_m2: p.j_kg_m2,
            kb_v_s_per_rad: p.kb_v_s_per_rad,
            kt_nm_per_a: p.kt_nm_per_a,
            b_nm_s_per_rad: p.b_nm_s_per_rad,
            state: MotorState::default(),
        }
    }

    /// The linear model, `omega / v`: `kt / ((J s + b)(La s + Ra) + kt kb)`.
    #[must_use]
    pub fn transfer_function(&self) -> TransferFunction {
        let (j, b, la, ra) = (self.j_kg_m2, self.b_nm_s_per_rad, self.la_h, self.ra_ohm);
        TransferFunction::from_parts(
            &[self.kt_nm_per_a],
            &[
                j * la,
                j * ra + b * la,
                b * ra + self.kt_nm_per_a * self.kb_v_s_per_rad,
            ],
        )
    }

    /// Back-emf for the present speed, V.
    #[must_use]
    pub fn back_emf_v(&self) -> f64 {
        self.kb_v_s_per_rad * self.state.omega_rad_s
    }

    /// Motor torque for the present current, N m.
    #[must_use]
    pub fn torque_nm(&self) -> f64 {
        self.kt_nm_per_a * self.state.current_a
    }

    /// The model in state space: `d[i, omega]/dt = A [i, omega] + B [v,
    /// T_load]`, as `(A, B)`.
    #[must_use]
    pub fn state_space(&self) -> ([[f64; 2]; 2], [[f64; 2]; 2]) {
        let (la, j) = (self.la_h, self.j_kg_m2);
        (
            [
                [-self.ra_ohm / la, -self.kb_v_s_per_rad / la],
                [self.kt_nm_per_a / j, -self.b_nm_s_per_rad / j],
            ],
            [[1.0 / la, 0.0], [0.0, -1.0 / j]],
        )
    }

    /// Rates of change of current and speed for voltage `v` and load
    /// torque `load_nm`.
    #[must_use]
    pub fn derivative(&self, s: MotorState, v: f64, load_nm: f64) -> MotorState {
        MotorState {
            current_a: (v - self.ra_ohm * s.current_a - self.kb_v_s_per_rad * s.omega_rad_s)
                / self.la_h,
            omega_rad_s: (self.kt_nm_per_a * s.current_a
                - self.b_nm_s_per_rad * s.omega_rad_s
                - load_nm)
                / self.j_kg_m2,
        }
    }

    /// A bound on the fastest rate of the dynamics, 1/s.
    fn fastest_rate(&self) -> f64 {
        self.ra_ohm / self.la_h
            + self.b_nm_s_per_rad / self.j_kg_m2
            + (self.kt_nm_per_a * self.kb_v_s_per_rad / (self.j_kg_m2 * self.la_h)).sqrt()
    }

    /// Advances by `dt_s` with voltage `v` and load torque `load_nm` held
    /// (RK4, sub-stepped so that each step is well inside its stability
    /// region). Returns the new speed, rad/s.
    pub fn step(&mut self, dt_s: f64, v: f64, load_nm: f64) -> f64 {
        let substeps = (dt_s * self.fastest_rate() / 0.1).ceil().clamp(1.0, 1e6) as usize;
        let h = dt_s / substeps as f64;
        for _ in 0..substeps {
            let s = self.state;
            let [current_a, omega_rad_s] = super::rk4([s.current_a, s.omega_rad_s], h, |x| {
                let d = self.derivative(
                    MotorState {
                        current_a: x[0],
                        omega_rad_s: x[1],
                    },
                    v,
                    load_nm,
                );
                [d.current_a, d.omega_rad_s]
            });
            self.state = MotorState {
                current_a,
                omega_rad_s,
            };
        }
        self.state.omega_rad_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn steady_state_balances_torque_and_back_emf() {
        // At rest: kt i = b omega and v = Ra i + kb omega.
        let mut m = MotorGimbal::new(&PlantParams::PAPER);
        for _ in 0..10_000 {
            m.step(1e-4, 1.0, 0.0);
        }
        let s = m.state;
        assert_relative_eq!(m.torque_nm(), 0.0016 * s.omega_rad_s, max_relative = 1e-9);
        assert_relative_eq!(1.3 * s.current_a + m.back_emf_v(), 1.0, max_relative = 1e-9);
        let dc = m.transfer_function().dc_gain().expect("finite");
        assert_relative_eq!(s.omega_rad_s, dc, max_relative = 1e-9);
    }

    #[test]
    fn simulation_matches_transfer_function_step() {
        use crate::analysis::{TimeGrid, step_response};
        let mut m = MotorGimbal::new(&PlantParams::PAPER);
        let grid = TimeGrid::new(0.02, 201);
        let y = step_response(&m.transfer_function(), &grid).expect("step");
        for (k, want) in y.iter().enumerate().skip(1) {
            let got = m.step(grid.dt_s(), 1.0, 0.0);
            assert_relative_eq!(got, y[k], max_relative = 1e-6, epsilon = 1e-9);
            let _ = want;
        }
    }

    #[test]
    fn exact_step_of_the_state_space_matches_transfer_function_step() {
        // The state-space model advanced by its exact discretisation passes
        // through the transfer function's step response, at a 2 ms step
        // (longer than tau_e) as at 0.1 ms.
        use crate::analysis::{TimeGrid, step_response};
        use crate::blocks::Zoh;
        let m = MotorGimbal::new(&PlantParams::PAPER);
        let (a, b) = m.state_space();
        for (dt, n) in [(1e-4, 400), (2e-3, 20)] {
            let zoh = Zoh::new(&a, &b, dt);
            let grid = TimeGrid::new(dt * f64::from(n), n as usize + 1);
            let want = step_response(&m.transfer_function(), &grid).expect("step");
            let mut x = [0.0; 2];
            for y in want.iter().skip(1) {
                x = zoh.step(&x, &[1.0, 0.0]);
                assert_relative_eq!(x[1], *y, max_relative = 1e-9, epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn load_torque_slows_the_motor() {
        let mut free = MotorGimbal::new(&PlantParams::PAPER);
        let mut loaded = free.clone();
        for _ in 0..1000 {
            free.step(1e-4, 1.0, 0.0);
            loaded.step(1e-4, 1.0, 1e-3);
        }
        assert!(loaded.state.omega_rad_s < free.state.omega_rad_s);
    }
}
