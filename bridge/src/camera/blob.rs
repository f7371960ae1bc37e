//! The laser dot by blob analysis. The screen is white and lit; the dot
//! adds red light to it, so much at its centre that the sensor saturates
//! to white there, with a red ring around (and JPEG halves the colour's
//! resolution, which smears the ring). So a pixel is measured by its red
//! *excess* over the local background (what the screen looks like there
//! without the dot): the core and the ring both have it, a shadow or a
//! darker wall has none.
//!
//! 1. The background: the frame's grey-level opening (the largest of the
//!    minima over every `background_px` square that holds the pixel),
//!    which takes away what is smaller than the square (the dot) and keeps
//!    what is larger (the screen, its edges against the wall, vignetting);
//!    the excess over it is the white top-hat.
//! 2. The noise: the robust spread (1.4826 x the median absolute
//!    deviation) of the red excess over a sample of the frame, about its
//!    median (the opening of a noisy screen lies a little below it).
//! 3. Candidates: the dot's ring is red (red above the larger of green
//!    and blue, over that chroma's own opening: a reddish wall is
//!    background too); an edge of the screen, a glint, JPEG's ringing and
//!    the white core are not. Connected regions (8-neighbours) of ring
//!    pixels above an edge threshold, each holding a seed (hysteresis, as
//!    Canny's), with the holes they enclose (the core) filled.
//! 4. Gates: area, elongation (from the second moments: motion blur
//!    stretches the dot, a line of glare is stretched far more), and the
//!    red share (the ring's chroma against the whole red excess).
//! 5. The centre: the centroid weighted by the red excess, core and ring,
//!    over the region and 3 px around it (its faint edge weighed the same
//!    on every side), sub-pixel.
//! 6. The verdict: the strongest candidate, unless a second is nearly as
//!    strong and as bright (`rival_ratio`): two candidates of similar
//!    strength are no dot. A reflection far dimmer than the dot is
//!    ignored.
//!
//! The cost is a fixed number of passes over the pixels, whatever the
//! frame holds.

use serde::Serialize;

use super::frame::Frame;

/// How the dot is found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobParams {
    /// Side of the background's square, px [default: 31]: larger than
    /// the dot is across (its narrowest way, when motion blurs it).
    pub background_px: usize,
    /// A seed's red excess, noise std [default: 6].
    pub seed_sigma: f64,
    /// And at least, DN [default: 12].
    pub min_seed_dn: f64,
    /// The dot's edge: the excess that still belongs to it, noise std
    /// [default: 2].
    pub edge_sigma: f64,
    /// Fewest pixels of a dot [default: 3].
    pub min_area_px: usize,
    /// Most pixels of a dot [default: 4000].
    pub max_area_px: usize,
    /// Longest over shortest axis, at most [default: 8].
    pub max_elongation: f64,
    /// Share of the excess that must be red only [default: 0.3]: the
    /// dot's ring is red, an edge, a glint or JPEG's ringing is not.
    pub min_red_share: f64,
    /// A second candidate this strong against the first, in its summed
    /// excess and in its peak, makes the frame ambiguous [default: 0.3].
    pub rival_ratio: f64,
}

impl Default for BlobParams {
    fn default() -> Self {
        Self {
            background_px: 31,
            seed_sigma: 6.0,
            min_seed_dn: 12.0,
            edge_sigma: 2.0,
            min_area_px: 3,
            max_area_px: 4000,
            max_elongation: 8.0,
            min_red_share: 0.3,
            rival_ratio: 0.3,
        }
    }
}

/// A candidate dot: the bus's own record of it.
pub use laser_bus::hw::CameraBlob as Blob;

/// Why a frame has no dot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Miss {
    /// Nothing brighter in red than the screen.
    NoDot,
    /// Candidates, each failing a gate (the counts say which).
    NoneFit {
        /// Too small.
        small: usize,
        /// Too large.
        large: usize,
        /// Too elongated.
        elongated: usize,
        /// Not red.
        not_red: usize,
    },
    /// Two candidates of similar strength.
    TwoCandidates {
        /// The strongest.
        first: Blob,
        /// The next, at least `rival_ratio` of it.
        second: Blob,
    },
    /// The frame is too dark to see the screen.
    Dark {
        /// The level of the brightest twentieth of the frame, DN.
        level_dn: f64,
    },
    /// The screen is so bright in red that the dot cannot add to it.
    Overexposed {
        /// The red level a quarter of the background reaches, DN.
        level_dn: f64,
    },
}

impl Miss {
    /// The reason's name, as `--json` gives it.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Miss::NoDot => "no_dot",
            Miss::NoneFit { .. } => "none_fit",
            Miss::TwoCandidates { .. } => "two_candidates",
            Miss::Dark { .. } => "dark",
            Miss::Overexposed { .. } => "overexposed",
        }
    }
}

impl std::fmt::Display for Miss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Miss::NoDot => write!(f, "no dot: nothing redder than the screen"),
            Miss::NoneFit {
                small,
                large,
                elongated,
                not_red,
            } => write!(
                f,
                "no dot: candidates too small {small}, too large {large}, too elongated \
                 {elongated}, not red {not_red}"
            ),
            Miss::TwoCandidates { first, second } => write!(
                f,
                "two candidates of similar strength: at ({:.1}, {:.1}) and ({:.1}, {:.1}) px, \
                 the second {:.0} % of the first",
                first.x_img,
                first.y_img,
                second.x_img,
                second.y_img,
                100.0 * second.strength / first.strength.max(f64::MIN_POSITIVE)
            ),
            Miss::Dark { level_dn } => {
                write!(
                    f,
                    "too dark: the brightest part of the frame is at {level_dn:.0} DN"
                )
            }
            Miss::Overexposed { level_dn } => write!(
                f,
                "overexposed: a quarter of the frame is at {level_dn:.0} DN of red, no room for \
                 the dot"
            ),
        }
    }
}

/// What one frame gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// The dot, or why not.
    pub dot: Result<Blob, Miss>,
    /// The background's red level at the dot (without one, the frame's
    /// median), DN.
    pub background_dn: f64,
    /// The red excess's noise std, DN.
    pub noise_dn: f64,
    /// Candidate regions found (before the gates).
    pub candidates: usize,
}

/// Below this level the screen is not seen, DN.
const DARK_DN: f64 = 15.0;
/// Above this red level the dot cannot show, DN.
const OVEREXPOSED_DN: f64 = 245.0;
/// The ring's edge, at least, DN: JPEG smooths the noise away, and a
/// threshold at its std would follow the compression's ripples.
const MIN_EDGE_DN: f64 = 4.0;
/// The 8 neighbours of a pixel.
const NEIGHBOURS: [(isize, isize); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];
/// The smallest noise std taken, DN (a frame without noise still has
/// its quantisation).
const MIN_NOISE_DN: f64 = 0.5;

/// One channel of a rectangle of the frame.
struct Plane {
    w: usize,
    h: usize,
    v: Vec<u8>,
}

impl Plane {
    /// Channel `c` of the rectangle from (x0, y0), `w x h`, of `frame`.
    fn of(frame: &Frame, c: usize, (x0, y0): (usize, usize), (w, h): (usize, usize)) -> Self {
        let (fw, rgb) = (frame.width(), frame.rgb());
        let mut v = Vec::with_capacity(w * h);
        for y in y0..y0 + h {
            v.extend(
                rgb[(y * fw + x0) * 3..(y * fw + x0 + w) * 3]
                    .iter()
                    .skip(c)
                    .step_by(3),
            );
        }
        Self { w, h, v }
    }

    /// The grey-level opening by a square of side `2 r + 1`: erosion
    /// then dilation, each by rows then by columns.
    fn opening(&self, r: usize) -> Vec<u8> {
        let mut a = self.v.clone();
        morph::<true>(&mut a, self.w, self.h, r);
        morph::<false>(&mut a, self.w, self.h, r);
        a
    }
}

/// `dst[i]` = the minimum (`MIN`) or maximum of `src[i]` and
/// `src[i + shift]`, where both are.
#[inline(always)]
fn combine<const MIN: bool>(dst: &mut [u8], src: &[u8], shift: usize) {
    let n = src.len().saturating_sub(shift);
    for ((d, &a), &b) in dst[..n].iter_mut().zip(&src[..n]).zip(&src[shift..]) {
        *d = if MIN { a.min(b) } else { a.max(b) };
    }
}

/// Each `buf[i]` becomes the minimum (`MIN`) or maximum of the `len`
/// values from `buf[i]` on with a stride of `step` (where they all are):
/// windows of 2, 4, 8, ... by doubling, then the two windows of the
/// largest power of two that cover `len`: `log2(len) + 1` passes over the
/// buffer, each a line-wide minimum the compiler's vector instructions do
/// 16 or 32 values at a time. `scratch` is of the same size.
fn windows<const MIN: bool>(buf: &mut Vec<u8>, scratch: &mut Vec<u8>, len: usize, step: usize) {
    let mut span = 1;
    while span * 2 <= len {
        combine::<MIN>(scratch, buf, span * step);
        let n = buf.len().saturating_sub(span * step);
        scratch[n..].copy_from_slice(&buf[n..]);
        std::mem::swap(buf, scratch);
        span *= 2;
    }
    if len > span {
        combine::<MIN>(scratch, buf, (len - span) * step);
        let n = buf.len().saturating_sub((len - span) * step);
        scratch[n..].copy_from_slice(&buf[n..]);
        std::mem::swap(buf, scratch);
    }
}

/// Erosion (`MIN`) or dilation of the `w x h` plane `a` by a square of
/// side `2 r + 1`, in place. Each direction pads the plane with `r`
/// neutral values (255 for a minimum, 0 for a maximum) at both ends of
/// every line, so that a window at the border takes only the pixels
/// there, and takes the window from each padded start: the cost is
/// `log2(2 r + 1)` passes a direction, whatever `r`.
fn morph<const MIN: bool>(a: &mut [u8], w: usize, h: usize, r: usize) {
    let neutral = if MIN { u8::MAX } else { 0 };
    let len = 2 * r + 1;
    // Rows: each padded to w + 2 r, the window along it.
    let pw = w + 2 * r;
    let mut buf = vec![neutral; pw * h];
    for (y, row) in a.chunks_exact(w).enumerate() {
        buf[y * pw + r..y * pw + r + w].copy_from_slice(row);
    }
    let mut scratch = vec![0u8; buf.len()];
    windows::<MIN>(&mut buf, &mut scratch, len, 1);
    for (y, row) in a.chunks_exact_mut(w).enumerate() {
        row.copy_from_slice(&buf[y * pw..y * pw + w]);
    }
    // Columns: r neutral rows above and below, the window down them.
    let mut buf = vec![neutral; w * (h + 2 * r)];
    buf[r * w..(r + h) * w].copy_from_slice(a);
    let mut scratch = vec![0u8; buf.len()];
    windows::<MIN>(&mut buf, &mut scratch, len, w);
    a.copy_from_slice(&buf[..h * w]);
}

#[cfg(test)]
/// The same by definition: each pixel the minimum or maximum over the
/// square around it that is in the plane.
fn morph_by_definition<const MIN: bool>(a: &[u8], w: usize, h: usize, r: usize) -> Vec<u8> {
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut v = if MIN { u8::MAX } else { 0 };
            for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                    let p = a[yy * w + xx];
                    v = if MIN { v.min(p) } else { v.max(p) };
                }
            }
            out[y * w + x] = v;
        }
    }
    out
}

/// The median of `values` (reordered).
fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The robust std of `values` (changed in place): 1.4826 x their median
/// absolute deviation from their median.
/// The k-th smallest (from 0, `k = index(n)` of the n values) of whole
/// numbers from `low` to `low + 1020`, by counting them.
fn nth_counted(
    values: impl Iterator<Item = i32>,
    low: i32,
    index: impl Fn(usize) -> usize,
) -> Option<i32> {
    let mut counts = [0u32; 1021];
    let mut n = 0usize;
    for v in values {
        let i = usize::try_from(v - low).unwrap_or(0).min(counts.len() - 1);
        counts[i] += 1;
        n += 1;
    }
    if n == 0 {
        return None;
    }
    nth_in(&counts, index(n).min(n - 1)).map(|i| low + i as i32)
}

/// The bin of the k-th smallest (from 0) of the values counted in
/// `counts`, if there are more than k.
fn nth_in(counts: &[u32], k: usize) -> Option<usize> {
    let mut below = 0usize;
    for (i, &c) in counts.iter().enumerate() {
        below += c as usize;
        if below > k {
            return Some(i);
        }
    }
    None
}

/// The excess of `plane` over its background `bg`, less what a plain
/// screen has (the median excess of every seventh pixel); and its noise,
/// the robust std of those pixels' excess (their median excess is 0 by
/// construction, their MAD that of the differences about their median),
/// counted in one histogram.
fn top_hat(plane: &Plane, bg: &[u8]) -> (Vec<f32>, f64) {
    let mut counts = [0u32; 511];
    for (&v, &b) in plane.v.iter().step_by(7).zip(bg.iter().step_by(7)) {
        counts[usize::from(v) + 255 - usize::from(b)] += 1;
    }
    let n: usize = counts.iter().map(|&c| c as usize).sum();
    let (offset, mad) = match nth_in(&counts, n / 2) {
        Some(m) => {
            // Deviations from the median: |d - m| = k for bins m +- k.
            let mut dev = [0u32; 511];
            for (i, &c) in counts.iter().enumerate() {
                dev[i.abs_diff(m)] += c;
            }
            (m as i32 - 255, nth_in(&dev, n / 2).unwrap_or(0))
        }
        None => (0, 0),
    };
    let offset = offset as f32;
    let e: Vec<f32> = plane
        .v
        .iter()
        .zip(bg)
        .map(|(&v, &b)| f32::from(v) - f32::from(b) - offset)
        .collect();
    (e, 1.4826 * mad as f64)
}

#[cfg(test)]
fn robust_std(values: &mut [f32]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mid = values.len() / 2;
    let median = *values.select_nth_unstable_by(mid, f32::total_cmp).1;
    for v in values.iter_mut() {
        *v = (*v - median).abs();
    }
    let mad = *values.select_nth_unstable_by(mid, f32::total_cmp).1;
    1.4826 * f64::from(mad)
}

/// A region's sums while it grows.
#[derive(Default)]
struct Sums {
    area: usize,
    w: f64,
    wx: f64,
    wy: f64,
    wxx: f64,
    wyy: f64,
    wxy: f64,
    peak: f64,
    saturated: usize,
}

impl Sums {
    fn blob(&self) -> Blob {
        let w = self.w.max(f64::MIN_POSITIVE);
        let (x, y) = (self.wx / w, self.wy / w);
        let sxx = (self.wxx / w - x * x).max(0.0);
        let syy = (self.wyy / w - y * y).max(0.0);
        let sxy = self.wxy / w - x * y;
        let mean = (sxx + syy) / 2.0;
        let d = ((sxx - syy).powi(2) / 4.0 + sxy * sxy).sqrt();
        // A region one pixel thick still has a pixel's own spread, 1/12.
        let (l1, l2) = (mean + d + 1.0 / 12.0, (mean - d).max(0.0) + 1.0 / 12.0);
        Blob {
            x_img: x,
            y_img: y,
            area_px: self.area,
            strength: self.w,
            peak_dn: self.peak,
            saturated_px: self.saturated,
            elongation: (l1 / l2).sqrt(),
            red_share: 0.0,
        }
    }
}

/// Adds to `members` (pixel indices of a frame `w` wide) the pixels they
/// enclose: those of their bounding box that its border cannot reach
/// without crossing a member (8-connected members, 4-connected outside).
fn fill_holes(members: &mut Vec<usize>, seen: &mut [bool], w: usize) {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for &i in members.iter() {
        let (x, y) = (i % w, i / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
    if bw < 3 || bh < 3 {
        return;
    }
    // 0 outside (not reached yet), 1 a member, 2 reached from the border.
    let mut grid = vec![0u8; bw * bh];
    for &i in members.iter() {
        grid[(i / w - y0) * bw + (i % w - x0)] = 1;
    }
    let mut stack: Vec<usize> = Vec::new();
    for x in 0..bw {
        stack.extend([x, (bh - 1) * bw + x]);
    }
    for y in 0..bh {
        stack.extend([y * bw, y * bw + bw - 1]);
    }
    while let Some(k) = stack.pop() {
        if grid[k] != 0 {
            continue;
        }
        grid[k] = 2;
        let (x, y) = (k % bw, k / bw);
        if x > 0 {
            stack.push(k - 1);
        }
        if x + 1 < bw {
            stack.push(k + 1);
        }
        if y > 0 {
            stack.push(k - bw);
        }
        if y + 1 < bh {
            stack.push(k + bw);
        }
    }
    for (k, &g) in grid.iter().enumerate() {
        if g == 0 {
            let i = (y0 + k / bw) * w + x0 + k % bw;
            seen[i] = true;
            members.push(i);
        }
    }
}

/// How far around a dot's strong ring its centre's weights reach, px:
/// the dot's faint edge is weighed too, the same on every side (a cut at
/// a low threshold follows the noise).
const CENTRE_MARGIN_PX: usize = 3;
/// The strong ring: at least half its strongest chroma (the contour at
/// half the peak, where the profile is steepest).
const CENTRE_LEVEL: f32 = 0.5;

/// The centroid of the red channel over `members` and every pixel within
/// `margin` of one (a disc), weighed by its excess over the median red of
/// a ring 4 px wide around that disc (the screen right next to the dot:
/// JPEG's blocks and the light change less over it than over the
/// background's square); `None` if they weigh nothing.
fn centre_around(
    members: &[usize],
    red: &[u8],
    w: usize,
    h: usize,
    margin: usize,
) -> Option<(f64, f64)> {
    const RING_PX: usize = 4;
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for &i in members {
        let (x, y) = (i % w, i / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let outer = margin + RING_PX;
    let (x0, y0) = (x0.saturating_sub(outer), y0.saturating_sub(outer));
    let (x1, y1) = ((x1 + outer).min(w - 1), (y1 + outer).min(h - 1));
    let bw = x1 - x0 + 1;
    // The squared distance to the nearest member, up to `outer`.
    let mut near = vec![usize::MAX; bw * (y1 - y0 + 1)];
    let o = outer as isize;
    for &i in members {
        let (x, y) = ((i % w) as isize, (i / w) as isize);
        for dy in -o..=o {
            for dx in -o..=o {
                let d2 = (dx * dx + dy * dy) as usize;
                let (nx, ny) = (x + dx, y + dy);
                if d2 > outer * outer
                    || nx < x0 as isize
                    || ny < y0 as isize
                    || nx > x1 as isize
                    || ny > y1 as isize
                {
                    continue;
                }
                let k = (ny as usize - y0) * bw + (nx as usize - x0);
                near[k] = near[k].min(d2);
            }
        }
    }
    let at = |k: usize| (y0 + k / bw) * w + x0 + k % bw;
    let mut ring: Vec<f32> = near
        .iter()
        .enumerate()
        .filter(|(_, d)| **d > margin * margin && **d <= outer * outer)
        .map(|(k, _)| f32::from(red[at(k)]))
        .collect();
    let background = f64::from(median(&mut ring));
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (k, _) in near
        .iter()
        .enumerate()
        .filter(|(_, d)| **d <= margin * margin)
    {
        let i = at(k);
        let e = (f64::from(red[i]) - background).max(0.0);
        sw += e;
        sx += e * (i % w) as f64;
        sy += e * (i / w) as f64;
    }
    (sw > 0.0).then(|| (sx / sw, sy / sw))
}

/// Finds the laser dot in `frame`.
#[must_use]
pub fn detect(frame: &Frame, params: &BlobParams) -> Detection {
    let (w, h) = (frame.width(), frame.height());
    let rgb = frame.rgb();
    let r = params.background_px.max(3) / 2;
    let red = Plane::of(frame, 0, (0, 0), (w, h));
    let red_bg = red.opening(r);
    // Too dark: even the brightest twentieth of the frame is black. Over-
    // exposed: a quarter of the background is saturated in red (the
    // screen, most likely), where the dot cannot add.
    // Quantiles of whole DN by counting (the frames are 8-bit): the k-th
    // smallest of n at k = (n - 1) q.
    let at = |q: f64| move |n: usize| ((n - 1) as f64 * q) as usize;
    let level = f64::from(
        nth_counted(
            rgb.chunks_exact(3)
                .step_by(7)
                .map(|p| i32::from(p[0].max(p[1]).max(p[2]))),
            0,
            at(0.95),
        )
        .unwrap_or(0),
    );
    let reds = || red_bg.iter().step_by(7).map(|&v| i32::from(v));
    let saturated = f64::from(nth_counted(reds(), 0, at(0.75)).unwrap_or(0));
    let frame_dn = f64::from(nth_counted(reds(), 0, at(0.5)).unwrap_or(0));
    let miss = |dot, noise_dn| Detection {
        dot: Err(dot),
        background_dn: frame_dn,
        noise_dn,
        candidates: 0,
    };
    if level < DARK_DN {
        return miss(Miss::Dark { level_dn: level }, 0.0);
    }
    if saturated >= OVEREXPOSED_DN {
        return miss(
            Miss::Overexposed {
                level_dn: saturated,
            },
            0.0,
        );
    }
    // The red excess over the background, less what a plain screen has
    // (its noise above the opening): the dot's weight, core and ring.
    let (excess, excess_noise) = top_hat(&red, &red_bg);
    // The chroma: red over the larger of green and blue, over its own
    // background (a reddish wall is background too). Only the ring has
    // it: not the white core, not an edge, not a glint.
    let chroma = Plane {
        w,
        h,
        v: rgb
            .chunks_exact(3)
            .map(|p| p[0].saturating_sub(p[1].max(p[2])))
            .collect(),
    };
    let chroma_bg = chroma.opening(r);
    let (ring, ring_noise) = top_hat(&chroma, &chroma_bg);
    let noise_dn = excess_noise.max(MIN_NOISE_DN);
    let ring_noise = ring_noise.max(MIN_NOISE_DN);
    let seed = (params.seed_sigma * ring_noise).max(params.min_seed_dn) as f32;
    let edge = ((params.edge_sigma * ring_noise).max(MIN_EDGE_DN) as f32).min(seed);
    // Regions of the ring grown from each seed, their holes (the white
    // core) filled.
    let mut seen = vec![false; w * h];
    let mut stack = Vec::new();
    let mut members = Vec::new();
    let mut accepted: Vec<Blob> = Vec::new();
    let (mut small, mut large, mut elongated, mut not_red) = (0, 0, 0, 0);
    let mut candidates = 0;
    for start in 0..w * h {
        if seen[start] || ring[start] < seed {
            continue;
        }
        candidates += 1;
        members.clear();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            members.push(i);
            let (x, y) = (i % w, i / w);
            for (dx, dy) in NEIGHBOURS {
                let (nx, ny) = (x as isize + dx, y as isize + dy);
                if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if !seen[j] && ring[j] >= edge {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if members.len() <= params.max_area_px {
            fill_holes(&mut members, &mut seen, w);
        }
        let mut s = Sums::default();
        let mut ring_sum = 0.0;
        for &i in &members {
            let e = f64::from(excess[i].max(0.0));
            let (fx, fy) = ((i % w) as f64, (i / w) as f64);
            s.area += 1;
            s.w += e;
            s.wx += e * fx;
            s.wy += e * fy;
            s.wxx += e * fx * fx;
            s.wyy += e * fy * fy;
            s.wxy += e * fx * fy;
            s.peak = s.peak.max(e);
            ring_sum += f64::from(ring[i].max(0.0));
            if rgb[i * 3..i * 3 + 3].iter().all(|&v| v >= 250) {
                s.saturated += 1;
            }
        }
        let mut b = s.blob();
        b.red_share = if s.w > 0.0 {
            (ring_sum / s.w).clamp(0.0, 1.0)
        } else {
            0.0
        };
        if b.area_px < params.min_area_px {
            small += 1;
        } else if b.area_px > params.max_area_px {
            large += 1;
        } else if b.elongation > params.max_elongation {
            elongated += 1;
        } else if b.red_share < params.min_red_share || s.w <= 0.0 {
            not_red += 1;
        } else {
            // The centre's region: where the ring is strong (its contour
            // steep, so the noise hardly moves it), and a disc around.
            let strong = members.iter().map(|&i| ring[i]).fold(seed, f32::max) * CENTRE_LEVEL;
            let core: Vec<usize> = members
                .iter()
                .copied()
                .filter(|&i| ring[i] >= strong.max(seed))
                .collect();
            let core = if core.is_empty() { &members } else { &core };
            if let Some((x, y)) = centre_around(core, &red.v, w, h, CENTRE_MARGIN_PX) {
                (b.x_img, b.y_img) = (x, y);
            }
            accepted.push(b);
        }
    }
    accepted.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    let dot = match accepted.as_slice() {
        [] if candidates == 0 => Err(Miss::NoDot),
        [] => Err(Miss::NoneFit {
            small,
            large,
            elongated,
            not_red,
        }),
        [first, second, ..]
            if second.strength >= params.rival_ratio * first.strength
                && second.peak_dn >= params.rival_ratio * first.peak_dn =>
        {
            Err(Miss::TwoCandidates {
                first: *first,
                second: *second,
            })
        }
        [first, ..] => Ok(*first),
    };
    // The background where the dot is, or the frame's median.
    let background_dn = match &dot {
        Ok(b) => {
            let (x, y) = (b.x_img.round() as usize, b.y_img.round() as usize);
            f64::from(red_bg[y.min(h - 1) * w + x.min(w - 1)])
        }
        Err(_) => frame_dn,
    };
    Detection {
        dot,
        background_dn,
        noise_dn,
        candidates,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grey screen with red dots drawn as Gaussians of `sigma` px and
    /// `peak` DN of red excess (saturating), a white core above 0.6.
    fn screen(dots: &[(f64, f64, f64)], sigma: f64) -> Frame {
        let (w, h) = (160, 120);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let i: f64 = dots
                    .iter()
                    .map(|&(cx, cy, a)| {
                        let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                        a * (-d2 / (2.0 * sigma * sigma)).exp()
                    })
                    .sum();
                let r = 180.0 + 300.0 * i;
                let gb = 180.0 + 200.0 * (i - 0.6).max(0.0);
                rgb.extend([r, gb, gb].map(|v: f64| v.round().clamp(0.0, 255.0) as u8));
            }
        }
        Frame::new(w, h, rgb).expect("frame")
    }

    #[test]
    fn counted_quantiles_and_spreads_are_those_of_the_sorted_values() {
        let mut rng = twin::rng::Rng::new(8);
        for n in [1usize, 2, 7, 100, 4001] {
            let v: Vec<f32> = (0..n * 7)
                .map(|_| rng.range(-300.0, 300.0).round() as f32)
                .collect();
            let sample: Vec<f32> = v.iter().step_by(7).copied().collect();
            let mut sorted = sample.clone();
            sorted.sort_by(f32::total_cmp);
            for q in [0.0, 0.5, 0.75, 0.95, 1.0] {
                let k = ((sorted.len() - 1) as f64 * q) as usize;
                let got = nth_counted(sample.iter().map(|&x| x as i32), -510, |n| {
                    ((n - 1) as f64 * q) as usize
                });
                assert_eq!(got, Some(sorted[k] as i32), "n {n} q {q}");
            }
        }
        assert_eq!(nth_counted(std::iter::empty(), 0, |n| n / 2), None);
        // The top-hat and its noise, by their definitions: the excess
        // less the median of every seventh, and the robust std of those.
        for (w, h) in [(64, 48), (7, 1), (33, 20)] {
            let v: Vec<u8> = (0..w * h).map(|_| rng.range(0.0, 255.0) as u8).collect();
            let bg: Vec<u8> = (0..w * h).map(|_| rng.range(0.0, 255.0) as u8).collect();
            let raw: Vec<f32> = v
                .iter()
                .zip(&bg)
                .map(|(&a, &b)| f32::from(a) - f32::from(b))
                .collect();
            let mut sample: Vec<f32> = raw.iter().step_by(7).copied().collect();
            let offset = median(&mut sample);
            let want: Vec<f32> = raw.iter().map(|x| x - offset).collect();
            let mut excess_sample: Vec<f32> = want.iter().step_by(7).copied().collect();
            let (e, noise) = top_hat(&Plane { w, h, v }, &bg);
            assert_eq!(e, want, "{w}x{h}");
            assert_eq!(noise, robust_std(&mut excess_sample), "{w}x{h}");
        }
    }

    #[test]
    fn erosion_and_dilation_are_the_minimum_and_maximum_over_the_square_at_every_size() {
        let mut rng = twin::rng::Rng::new(4);
        for (w, h, r) in [
            (37, 23, 15),
            (64, 48, 1),
            (5, 40, 3),
            (40, 5, 7),
            (9, 9, 0),
            (3, 2, 6),
        ] {
            let a: Vec<u8> = (0..w * h).map(|_| rng.range(0.0, 255.0) as u8).collect();
            let mut e = a.clone();
            morph::<true>(&mut e, w, h, r);
            assert_eq!(e, morph_by_definition::<true>(&a, w, h, r), "{w}x{h} r {r}");
            let mut d = a.clone();
            morph::<false>(&mut d, w, h, r);
            assert_eq!(
                d,
                morph_by_definition::<false>(&a, w, h, r),
                "{w}x{h} r {r}"
            );
        }
    }

    #[test]
    fn one_dot_is_found_at_its_centre_to_a_fraction_of_a_pixel() {
        let d = detect(&screen(&[(70.3, 50.7, 1.0)], 2.0), &BlobParams::default());
        let b = d.dot.expect("a dot");
        assert!((b.x_img - 70.3).abs() < 0.05, "{b:?}");
        assert!((b.y_img - 50.7).abs() < 0.05, "{b:?}");
        assert!(b.saturated_px > 0, "a white core: {b:?}");
        assert!(b.red_share > 0.3, "{b:?}");
        assert!(b.elongation < 1.2, "{b:?}");
        assert_eq!(d.background_dn, 180.0);
    }

    #[test]
    fn a_dimmer_reflection_is_ignored_and_an_equal_one_is_two_candidates() {
        let faint = detect(
            &screen(&[(40.0, 60.0, 1.0), (120.0, 60.0, 0.08)], 2.0),
            &BlobParams::default(),
        );
        let b = faint.dot.expect("the dot");
        assert!((b.x_img - 40.0).abs() < 0.1, "{b:?}");
        assert_eq!(faint.candidates, 2);
        let two = detect(
            &screen(&[(40.0, 60.0, 1.0), (120.0, 60.0, 0.9)], 2.0),
            &BlobParams::default(),
        );
        let miss = two.dot.expect_err("ambiguous");
        assert_eq!(miss.name(), "two_candidates");
        assert!(miss.to_string().starts_with("two candidates"), "{miss}");
    }

    #[test]
    fn a_frame_without_a_dot_dark_or_overexposed_says_so() {
        let plain = Frame::filled(64, 48, [180, 180, 180]).expect("frame");
        let d = detect(&plain, &BlobParams::default());
        assert_eq!(d.dot, Err(Miss::NoDot));
        let dark = Frame::filled(64, 48, [3, 3, 3]).expect("frame");
        assert_eq!(
            detect(&dark, &BlobParams::default())
                .dot
                .expect_err("dark")
                .name(),
            "dark"
        );
        let white = Frame::filled(64, 48, [255, 255, 255]).expect("frame");
        let miss = detect(&white, &BlobParams::default())
            .dot
            .expect_err("over");
        assert_eq!(miss.name(), "overexposed");
        assert_eq!(
            miss.to_string(),
            "overexposed: a quarter of the frame is at 255 DN of red, no room for the dot"
        );
    }

    #[test]
    fn a_white_glint_is_bright_but_no_dot() {
        let mut f = Frame::filled(64, 48, [150, 150, 150]).expect("frame");
        let w = f.width();
        for y in 20..24 {
            for x in 30..34 {
                f.rgb_mut()[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[250, 250, 250]);
            }
        }
        let d = detect(&f, &BlobParams::default());
        assert_eq!(d.dot, Err(Miss::NoDot));
        assert!(d.background_dn > 149.0, "{d:?}");
    }

    #[test]
    fn a_streak_of_glare_is_too_elongated() {
        let mut f = Frame::filled(64, 48, [150, 150, 150]).expect("frame");
        let w = f.width();
        for x in 5..60 {
            f.rgb_mut()[(24 * w + x) * 3] = 240;
        }
        let miss = detect(&f, &BlobParams::default()).dot.expect_err("streak");
        assert!(
            matches!(miss, Miss::NoneFit { elongated: 1, .. }),
            "{miss:?}"
        );
    }
}
