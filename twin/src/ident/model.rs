//! The plant of one axis simulated over the telemetry's segments, and the
//! equation-error least squares that starts the output-error fit.

use std::collections::BTreeMap;
use std::ops::Range;

use nalgebra::{DMatrix, DVector};

use super::Param;
use super::data::Prepared;
use crate::blocks::Zoh;
use crate::params::PlantParams;

/// The amplifier output simulated from the measured command, each segment
/// started at the measured output (at zero when it is not measured), V.
/// Samples outside segments are zero.
pub(super) fn simulate_amp(p: &PlantParams, data: &Prepared) -> Vec<f64> {
    let amp = data.amp;
    let mut v = vec![0.0; amp.t_s.len()];
    for s in &data.segments {
        v[s.start] = if data.has_v { amp.v_out[s.start] } else { 0.0 };
        let mut last = (f64::NAN, 0.0);
        for k in s.start..s.end - 1 {
            // tau dv/dt = A0 u - v with u held: exact over the interval.
            let dt = data.dt(k);
            if dt != last.0 {
                last = (dt, (-dt / p.amp_tau_s).exp());
            }
            let decay = last.1;
            let next = decay * v[k] + (1.0 - decay) * p.amp_gain * amp.v_cmd[k];
            v[k + 1] = p.amp_limit_v.map_or(next, |l| next.clamp(-l, l));
        }
    }
    v
}

/// Armature and mechanics driven by `v` moving between samples as the
/// amplifier's lag moves it, `v(t) = v_k + c (1 - exp(-t/tau))` with `c`
/// fitting `v_{k+1}`: exact for the amplifier's response to a held
/// command, and linear between the samples for a slow amplifier. State
/// `[i, omega, v, dv/dt]`.
fn motor_step(p: &PlantParams, dt_s: f64) -> Zoh<4, 1> {
    let (ra, la, j, b, kt, kb) = (
        p.ra_ohm,
        p.la_h,
        p.j_kg_m2,
        p.b_nm_s_per_rad,
        p.kt_nm_per_a,
        p.kb_v_s_per_rad,
    );
    let a = [
        [-ra / la, -kb / la, 1.0 / la, 0.0],
        [kt / j, -b / j, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, -1.0 / p.amp_tau_s],
    ];
    Zoh::new(&a, &[[0.0]; 4], dt_s)
}

/// The rows of the motor's exact step for i and omega, and 1 -
/// exp(-dt/tau), by interval length (intervals equal to 1 ns share one).
type MotorSteps = BTreeMap<i64, ([[f64; 4]; 2], f64)>;

/// Current and speed over the samples `range` from `[i, omega]` at its
/// first, driven by `v`; `v`, `i` and `w` hold the range's samples only.
fn run_motor(
    p: &PlantParams,
    data: &Prepared,
    range: Range<usize>,
    start: [f64; 2],
    v: &[f64],
    [i, w]: [&mut [f64]; 2],
    steps: &mut MotorSteps,
) {
    [i[0], w[0]] = start;
    // The last interval's length and its step.
    let mut last: Option<(i64, [[f64; 4]; 2], f64)> = None;
    for (j, k) in (range.start..range.end - 1).enumerate() {
        let dt = data.dt(k);
        let key = (dt * 1e9).round() as i64;
        if last.as_ref().is_none_or(|(k, ..)| *k != key) {
            let (rows, rise) = *steps.entry(key).or_insert_with(|| {
                let step = motor_step(p, dt);
                ([step.phi[0], step.phi[1]], -(-dt / p.amp_tau_s).exp_m1())
            });
            last = Some((key, rows, rise));
        }
        let Some((_, [pi, pw], rise)) = &last else {
            continue;
        };
        // dv/dt at the sample: c/tau with c = (v+ - v)/(1 - e^(-dt/tau)).
        let slope = (v[j + 1] - v[j]) / (rise * p.amp_tau_s);
        let x = [i[j], w[j], v[j], slope];
        i[j + 1] = pi[0] * x[0] + pi[1] * x[1] + pi[2] * x[2] + pi[3] * x[3];
        w[j + 1] = pw[0] * x[0] + pw[1] * x[1] + pw[2] * x[2] + pw[3] * x[3];
    }
}

/// Current (A) and speed (rad/s) simulated from the amplifier output `v`,
/// each segment started at the measured speed and at the measured current
/// (when it is not measured, at the current the voltage and speed drive
/// through the resistance).
pub(super) fn simulate_motor(p: &PlantParams, data: &Prepared, v: &[f64]) -> [Vec<f64>; 2] {
    let amp = data.amp;
    let n = amp.t_s.len();
    let (mut i, mut w) = (vec![0.0; n], vec![0.0; n]);
    let mut steps = MotorSteps::new();
    for s in &data.segments {
        let w0 = amp.omega_rad_s[s.start];
        let i0 = if data.has_i {
            amp.current_a[s.start]
        } else {
            (v[s.start] - p.kb_v_s_per_rad * w0) / p.ra_ohm
        };
        run_motor(
            p,
            data,
            s.clone(),
            [i0, w0],
            &v[s.clone()],
            [&mut i[s.clone()], &mut w[s.clone()]],
            &mut steps,
        );
    }
    [i, w]
}

/// A free response lasts this many of the plant's slowest time constants
/// (it is then below 1e-6 of its start).
const SETTLE: f64 = 14.0;

/// How the simulated signals of one segment move per unit of each initial
/// state, over the samples `range` (the segment's first, until they
/// settle).
#[derive(Debug, Clone)]
pub(super) struct FreeResponse {
    /// The samples covered.
    pub range: Range<usize>,
    /// `[state][signal]`: per unit of the start's amplifier output (V),
    /// current (A) and speed (rad/s), the amplifier output, current and
    /// speed over `range`.
    pub of: [[Vec<f64>; 3]; 3],
}

/// The free responses of segment `s` (the amplifier's limit left out):
/// what a start other than the measured one changes.
pub(super) fn free_response(p: &PlantParams, data: &Prepared, s: &Range<usize>) -> FreeResponse {
    let electrical = p.la_h / p.ra_ohm;
    let mechanical =
        p.j_kg_m2 * p.ra_ohm / (p.b_nm_s_per_rad * p.ra_ohm + p.kt_nm_per_a * p.kb_v_s_per_rad);
    let slowest = p.amp_tau_s.max(electrical).max(mechanical);
    let t = &data.amp.t_s;
    let end = s.start + t[s.clone()].partition_point(|x| *x - t[s.start] <= SETTLE * slowest);
    let range = s.start..end.clamp(s.start + 1, s.end);
    let len = range.len();
    let mut steps = MotorSteps::new();
    let mut of: [[Vec<f64>; 3]; 3] = Default::default();
    for (state, signals) in of.iter_mut().enumerate() {
        let mut v = vec![0.0; len];
        if state == 0 {
            v[0] = 1.0;
            for (j, k) in (range.start..range.end - 1).enumerate() {
                v[j + 1] = v[j] * (-data.dt(k) / p.amp_tau_s).exp();
            }
        }
        let (mut i, mut w) = (vec![0.0; len], vec![0.0; len]);
        let start = [
            f64::from(u8::from(state == 1)),
            f64::from(u8::from(state == 2)),
        ];
        run_motor(
            p,
            data,
            range.clone(),
            start,
            &v,
            [&mut i, &mut w],
            &mut steps,
        );
        *signals = [v, i, w];
    }
    FreeResponse { range, of }
}

/// Linear least squares `y = X theta` (SVD), `None` when it has no
/// finite solution.
fn lstsq<const N: usize>(rows: &[[f64; N]], y: &[f64]) -> Option<[f64; N]> {
    if rows.len() < N {
        return None;
    }
    let x = DMatrix::from_fn(rows.len(), N, |r, c| rows[r][c]);
    let theta = x
        .svd(true, true)
        .solve(&DVector::from_column_slice(y), 1e-12)
        .ok()?;
    theta
        .iter()
        .all(|v| v.is_finite())
        .then(|| std::array::from_fn(|c| theta[c]))
}

/// The start of the output-error fit: equation-error estimates for every
/// parameter `is_free` says is fitted, the start file's value for the
/// others and for any estimate that is not positive (with a warning).
pub(super) fn equation_error(
    data: &Prepared,
    start: &PlantParams,
    is_free: impl Fn(Param) -> bool,
    tie: bool,
    warnings: &mut Vec<String>,
) -> PlantParams {
    let amp = data.amp;
    let mut p = *start;
    let mut take = |p: &mut PlantParams, param: Param, value: f64| {
        if !is_free(param) {
            return;
        }
        if value.is_finite() && value > 0.0 {
            param.set(p, value);
        } else {
            warnings.push(format!(
                "the equation-error estimate of {} is {value:.4e}, not positive: the fit \
                 starts from the start file's value",
                param.key()
            ));
        }
    };
    let mean = |x: &[f64], k: usize| 0.5 * (x[k] + x[k + 1]);
    // Amplifier: v+ - v = dt (A0/tau u - 1/tau mean(v)).
    if data.has_v {
        let rows: Vec<[f64; 2]> = data
            .intervals()
            .map(|k| [data.dt(k) * amp.v_cmd[k], -data.dt(k) * mean(&amp.v_out, k)])
            .collect();
        let y: Vec<f64> = data
            .intervals()
            .map(|k| amp.v_out[k + 1] - amp.v_out[k])
            .collect();
        if let Some([g, r]) = lstsq(&rows, &y) {
            take(&mut p, Param::AmpTau, 1.0 / r);
            take(&mut p, Param::AmpGain, g / r);
        }
    }
    let v = if data.has_v {
        amp.v_out.clone()
    } else {
        simulate_amp(&p, data)
    };
    let (i, w) = (&amp.current_a, &amp.omega_rad_s);
    if data.has_i {
        // Armature: dt mean(v) = La (i+ - i) + Ra dt mean(i) + Kb dt mean(w).
        let rows: Vec<[f64; 3]> = data
            .intervals()
            .map(|k| {
                let dt = data.dt(k);
                [i[k + 1] - i[k], dt * mean(i, k), dt * mean(w, k)]
            })
            .collect();
        let y: Vec<f64> = data.intervals().map(|k| data.dt(k) * mean(&v, k)).collect();
        if let Some([la, ra, kb]) = lstsq(&rows, &y) {
            take(&mut p, Param::La, la);
            take(&mut p, Param::Ra, ra);
            take(&mut p, Param::Kb, kb);
        }
        // Mechanics: w+ - w = dt (Kt/J mean(i) - b/J mean(w)).
        let rows: Vec<[f64; 2]> = data
            .intervals()
            .map(|k| [data.dt(k) * mean(i, k), -data.dt(k) * mean(w, k)])
            .collect();
        let y: Vec<f64> = data.intervals().map(|k| w[k + 1] - w[k]).collect();
        if let Some([kt_j, b_j]) = lstsq(&rows, &y) {
            mechanics(&mut p, kt_j, b_j, &is_free, tie, &mut take);
        }
    } else {
        // Without current, the lumped model with La neglected:
        // w+ - w = dt (Kt/(Ra J) mean(v) - (Ra b + Kt Kb)/(Ra J) mean(w)).
        let rows: Vec<[f64; 2]> = data
            .intervals()
            .map(|k| [data.dt(k) * mean(&v, k), -data.dt(k) * mean(w, k)])
            .collect();
        let y: Vec<f64> = data.intervals().map(|k| w[k + 1] - w[k]).collect();
        if let Some([alpha, beta]) = lstsq(&rows, &y) {
            let (ra, kb) = (p.ra_ohm, p.kb_v_s_per_rad);
            let kt = if tie { kb } else { p.kt_nm_per_a };
            let jj = kt / (ra * alpha);
            take(&mut p, Param::J, jj);
            let jj = p.j_kg_m2;
            take(&mut p, Param::B, (beta * ra * jj - kt * kb) / ra);
        }
    }
    if tie {
        p.kt_nm_per_a = p.kb_v_s_per_rad;
    }
    p
}

/// J, b (and Kt untied) from the mechanics' `Kt/J` and `b/J`, anchored on
/// whichever of Kt, J and b is known.
fn mechanics(
    p: &mut PlantParams,
    kt_j: f64,
    b_j: f64,
    is_free: &impl Fn(Param) -> bool,
    tie: bool,
    take: &mut impl FnMut(&mut PlantParams, Param, f64),
) {
    if tie || !is_free(Param::Kt) {
        let kt = if tie { p.kb_v_s_per_rad } else { p.kt_nm_per_a };
        take(p, Param::J, kt / kt_j);
        let j = p.j_kg_m2;
        take(p, Param::B, b_j * j);
    } else if !is_free(Param::J) {
        let j = p.j_kg_m2;
        take(p, Param::Kt, kt_j * j);
        take(p, Param::B, b_j * j);
    } else {
        let j = p.b_nm_s_per_rad / b_j;
        take(p, Param::J, j);
        let j = p.j_kg_m2;
        take(p, Param::Kt, kt_j * j);
    }
}
