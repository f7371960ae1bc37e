//! The camera's latency and scale by variable projection: for each trial
//! latency on a grid, linear least squares of the frames' positions on the
//! laser angle integrated from the telemetry's speed.

use super::data::{MIN_FRAMES, Prepared, std_dev};
use super::{CameraFrames, CameraSeries, IdentError};

/// Spacing of the latency grid, s.
const GRID_S: f64 = 1e-3;

/// What the frames say about the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct CameraFit {
    /// Latency from the laser angle to the frame's stamp, s (without the
    /// delivery delay).
    pub latency_s: f64,
    /// Its standard deviation, s; `None` when the cost has no curvature.
    pub std_s: Option<f64>,
    /// Position per laser angle, px/rad (negative for a mirrored camera).
    pub scale_px_per_rad: f64,
    /// Normalised RMS error of the positions at the optimum, %.
    pub fit_pct: f64,
    /// RMS of the positions' errors at the optimum, px.
    pub residual_px: f64,
    /// Frames used.
    pub frames: usize,
    /// The optimum lies within [`EDGE_S`] of an edge of the search: the
    /// cost may go on falling beyond it.
    pub at_edge: bool,
}

/// A minimum closer than this to an edge of the search is taken as on
/// it, s.
pub(super) const EDGE_S: f64 = 5e-3;

/// Laser angle on the telemetry's samples: the integral of the speed over
/// each segment from zero at its start, times the gear ratio. Inside a
/// segment each interval integrates the cubic through the four nearest
/// speeds (`h/24 (-w0 + 13 w1 + 13 w2 - w3)`), the trapezoid at its ends.
fn laser_angle(data: &Prepared, gear_ratio: f64) -> Vec<f64> {
    let (t, w) = (&data.amp.t_s, &data.amp.omega_rad_s);
    let mut theta = vec![0.0; t.len()];
    for s in &data.segments {
        for k in s.start..s.end - 1 {
            let h = t[k + 1] - t[k];
            let cubic = k > s.start && k + 2 < s.end;
            let area = if cubic {
                h / 24.0 * (-w[k - 1] + 13.0 * w[k] + 13.0 * w[k + 1] - w[k + 2])
            } else {
                0.5 * h * (w[k] + w[k + 1])
            };
            theta[k + 1] = theta[k] + area * gear_ratio;
        }
    }
    theta
}

/// The angle at `t_s` in segment `s`: the cubic Hermite interpolant of
/// the angles with the measured speeds (times the gear ratio) as slopes.
fn angle_at(data: &Prepared, theta: &[f64], gear_ratio: f64, s: usize, t_s: f64) -> f64 {
    let seg = &data.segments[s];
    let t = &data.amp.t_s[seg.clone()];
    let j = t.partition_point(|&x| x <= t_s).clamp(1, t.len() - 1);
    let (k0, k1) = (seg.start + j - 1, seg.start + j);
    let h = t[j] - t[j - 1];
    let u = (t_s - t[j - 1]) / h;
    let w = &data.amp.omega_rad_s;
    let (u2, u3) = (u * u, u * u * u);
    (2.0 * u3 - 3.0 * u2 + 1.0) * theta[k0]
        + (u3 - 2.0 * u2 + u) * h * gear_ratio * w[k0]
        + (-2.0 * u3 + 3.0 * u2) * theta[k1]
        + (u3 - u2) * h * gear_ratio * w[k1]
}

/// Least squares `px = p0(segment) + scale theta` over the frames: the
/// scale and the sum of squared errors.
fn project(groups: &[Vec<(f64, f64)>]) -> (f64, f64) {
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for g in groups.iter().filter(|g| !g.is_empty()) {
        let n = g.len() as f64;
        let mx = g.iter().map(|(x, _)| x).sum::<f64>() / n;
        let my = g.iter().map(|(_, y)| y).sum::<f64>() / n;
        for (x, y) in g {
            sxy += (x - mx) * (y - my);
            sxx += (x - mx) * (x - mx);
            syy += (y - my) * (y - my);
        }
    }
    let scale = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    (scale, (syy - scale * sxy).max(0.0))
}

/// The earliest shift tried, s: a camera on a clock of its own may stamp
/// its frames a little ahead of the amplifiers' clock, and a shift of 0
/// (stamps at capture) must lie inside the search, not on its edge.
pub(super) const EARLIEST_S: f64 = -0.05;

/// The frames' rate and quantisation (`used` 0 and no residual until the
/// latency is fitted); `None` for fewer than two frames.
pub(super) fn frames(camera: &CameraSeries) -> Option<CameraFrames> {
    let steps: Vec<f64> = camera.t_s.windows(2).map(|w| w[1] - w[0]).collect();
    let period = crate::stats::median(&steps)?;
    Some(CameraFrames {
        frames: camera.t_s.len(),
        used: 0,
        rate_hz: 1.0 / period,
        whole_px: camera.px.iter().all(|p| p.fract() == 0.0),
        residual_px: None,
    })
}

/// Fits latency (`EARLIEST_S` to `max_latency_s`), scale and offsets to
/// the frames.
pub(super) fn fit(
    data: &Prepared,
    gear_ratio: f64,
    camera: &CameraSeries,
    max_latency_s: f64,
) -> Result<CameraFit, IdentError> {
    let theta = laser_angle(data, gear_ratio);
    // Frames whose angle is known at every trial latency.
    let frames: Vec<(usize, f64, f64)> = camera
        .t_s
        .iter()
        .zip(&camera.px)
        .filter_map(|(&tf, &px)| {
            let s = data.segment_at(tf)?;
            (data.segment_at(tf - max_latency_s) == Some(s)
                && data.segment_at(tf - EARLIEST_S) == Some(s))
            .then_some((s, tf, px))
        })
        .collect();
    if frames.len() < MIN_FRAMES {
        return Err(IdentError::TooFewFrames {
            got: frames.len(),
            need: MIN_FRAMES,
            max_latency_ms: max_latency_s * 1e3,
        });
    }
    if !super::data::varies(&frames.iter().map(|f| f.2).collect::<Vec<_>>()) {
        return Err(IdentError::NoExcitation {
            field: "camera.px",
            value: frames[0].2,
        });
    }
    let evaluate = |tau: f64| {
        let mut groups = vec![Vec::new(); data.segments.len()];
        for &(s, tf, px) in &frames {
            groups[s].push((angle_at(data, &theta, gear_ratio, s, tf - tau), px));
        }
        project(&groups)
    };
    let first = (EARLIEST_S / GRID_S).round();
    let n_grid = ((max_latency_s - EARLIEST_S) / GRID_S).round() as usize;
    let shift = |k: usize| (first + k as f64) * GRID_S;
    let sse: Vec<f64> = (0..=n_grid).map(|k| evaluate(shift(k)).1).collect();
    let best = (0..sse.len())
        .min_by(|&a, &b| sse[a].total_cmp(&sse[b]))
        .unwrap_or(0);
    let margin = (EDGE_S / GRID_S).round() as usize;
    let at_edge = best <= margin || best + margin >= n_grid;
    let mut latency_s = shift(best);
    let mut curvature = None;
    if best > 0 && best < n_grid {
        // Parabolas through three points at 1 ms, then 0.1 ms and 0.01 ms
        // about the last vertex: the cost is not quite a parabola over
        // milliseconds (its cubic term shifts a coarse vertex by about
        // 0.1 ms). The curvature is the 0.1 ms parabola's.
        let (mut a, mut b, mut c) = (sse[best - 1], sse[best], sse[best + 1]);
        for (stage, h) in [GRID_S, 0.1 * GRID_S, 0.01 * GRID_S]
            .into_iter()
            .enumerate()
        {
            if stage > 0 {
                (a, b, c) = (
                    evaluate(latency_s - h).1,
                    evaluate(latency_s).1,
                    evaluate(latency_s + h).1,
                );
            }
            let second = a - 2.0 * b + c;
            if second <= 0.0 {
                break;
            }
            latency_s += h * (0.5 * (a - c) / second).clamp(-1.0, 1.0);
            // The 1 ms parabola's curvature stands when the 0.1 ms one
            // is lost in a kink of the interpolated angle.
            if stage < 2 {
                curvature = Some(second / (h * h));
            }
        }
        latency_s = latency_s.clamp(EARLIEST_S, max_latency_s);
    }
    let (scale, sse_min) = evaluate(latency_s);
    let groups = data
        .segments
        .iter()
        .enumerate()
        .filter(|(s, _)| frames.iter().any(|f| f.0 == *s))
        .count();
    let n = frames.len();
    let dof = n.saturating_sub(groups + 2).max(1) as f64;
    // SSE(tau) ~ SSE_min + J^T J (tau - tau*)^2: var = sigma^2 / (SSE''/2).
    let std_s = curvature.map(|c| (2.0 * sse_min / dof / c).sqrt());
    let spread = std_dev(&frames.iter().map(|f| f.2).collect::<Vec<_>>());
    Ok(CameraFit {
        latency_s,
        std_s,
        scale_px_per_rad: scale,
        fit_pct: 100.0 * (sse_min / n as f64).sqrt() / spread,
        residual_px: (sse_min / dof).sqrt(),
        frames: n,
        at_edge,
    })
}
