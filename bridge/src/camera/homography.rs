//! Plane projective maps: the screen seen by a camera off its axis. A
//! homography `H` maps `(x, y)` to `(u, v) = (h1 . p, h2 . p) / (h3 . p)`
//! with `p = (x, y, 1)`; four points and their images, no three on a
//! line, fix it. Solved as the 8x8 linear system of `h33 = 1` on points
//! normalised first (Hartley: centred, mean distance sqrt 2), so that
//! image pixels and centimetres condition it alike.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use thiserror::Error;

/// A point in a plane: image px or screen cm or px.
pub type Point = (f64, f64);

/// Why four correspondences fix no homography.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum HomographyError {
    /// A coordinate is not finite.
    #[error("a corner is not a finite point")]
    NotFinite,
    /// Three of the points are on a line, or two coincide.
    #[error("three of the four corners are on a line (or two are the same point)")]
    Degenerate,
}

/// A plane projective map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    h: Matrix3<f64>,
}

/// The similarity that centres `points` and scales their mean distance
/// from the centre to sqrt 2.
fn normaliser(points: &[Point; 4]) -> Result<Matrix3<f64>, HomographyError> {
    let cx = points.iter().map(|p| p.0).sum::<f64>() / 4.0;
    let cy = points.iter().map(|p| p.1).sum::<f64>() / 4.0;
    let mean = points
        .iter()
        .map(|p| (p.0 - cx).hypot(p.1 - cy))
        .sum::<f64>()
        / 4.0;
    if !(mean.is_finite() && mean > 0.0) {
        return Err(HomographyError::Degenerate);
    }
    let s = std::f64::consts::SQRT_2 / mean;
    Ok(Matrix3::new(
        s,
        0.0,
        -s * cx,
        0.0,
        s,
        -s * cy,
        0.0,
        0.0,
        1.0,
    ))
}

/// Twice the signed area of the triangle `a b c`, relative to the square
/// of its longest side: near 0 when the three are on a line.
fn flatness(a: Point, b: Point, c: Point) -> f64 {
    let cross = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
    let side = [(a, b), (b, c), (c, a)]
        .iter()
        .map(|(p, q)| (q.0 - p.0).powi(2) + (q.1 - p.1).powi(2))
        .fold(0.0, f64::max);
    if side > 0.0 { cross.abs() / side } else { 0.0 }
}

fn degenerate(p: &[Point; 4]) -> bool {
    const FLAT: f64 = 1e-6;
    [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
        .iter()
        .any(|&(i, j, k)| flatness(p[i], p[j], p[k]) < FLAT)
}

impl Homography {
    /// The map that takes each of `from` to the same place in `to`.
    pub fn from_points(from: &[Point; 4], to: &[Point; 4]) -> Result<Self, HomographyError> {
        if from
            .iter()
            .chain(to)
            .any(|p| !(p.0.is_finite() && p.1.is_finite()))
        {
            return Err(HomographyError::NotFinite);
        }
        if degenerate(from) || degenerate(to) {
            return Err(HomographyError::Degenerate);
        }
        let (tf, tt) = (normaliser(from)?, normaliser(to)?);
        let apply = |t: &Matrix3<f64>, p: Point| {
            let q = t * Vector3::new(p.0, p.1, 1.0);
            (q.x, q.y)
        };
        let mut a = SMatrix::<f64, 8, 8>::zeros();
        let mut b = SVector::<f64, 8>::zeros();
        for i in 0..4 {
            let (x, y) = apply(&tf, from[i]);
            let (u, v) = apply(&tt, to[i]);
            let r = 2 * i;
            a.row_mut(r)
                .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
            a.row_mut(r + 1)
                .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
            b[r] = u;
            b[r + 1] = v;
        }
        let h = a.lu().solve(&b).ok_or(HomographyError::Degenerate)?;
        let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
        let back = tt.try_inverse().ok_or(HomographyError::Degenerate)?;
        let h = back * hn * tf;
        if h.iter().any(|v| !v.is_finite()) || h[(2, 2)].abs() < f64::MIN_POSITIVE {
            return Err(HomographyError::Degenerate);
        }
        Ok(Self { h: h / h[(2, 2)] })
    }

    /// Where `p` goes, or `None` for a point the map sends to infinity
    /// (on the horizon of the plane).
    #[must_use]
    pub fn map(&self, p: Point) -> Option<Point> {
        let q = self.h * Vector3::new(p.0, p.1, 1.0);
        (q.z.abs() > 1e-12 * (q.x.abs() + q.y.abs()).max(1.0)).then(|| (q.x / q.z, q.y / q.z))
    }

    /// The map back.
    #[must_use]
    pub fn inverse(&self) -> Option<Self> {
        let inv = self.h.try_inverse()?;
        (inv[(2, 2)].abs() > f64::MIN_POSITIVE).then(|| Self {
            h: inv / inv[(2, 2)],
        })
    }

    /// The matrix, `h33 = 1`.
    #[must_use]
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        let h = &self.h;
        [
            [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
            [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
            [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    const SQUARE: [Point; 4] = [(0.0, 0.0), (30.3, 0.0), (30.3, 30.3), (0.0, 30.3)];

    #[test]
    fn four_corners_map_onto_their_images_and_back() {
        // A screen seen from below and to the left: a general quadrilateral.
        let image = [
            (102.5, 411.0),
            (540.25, 431.5),
            (575.0, 38.0),
            (131.0, 61.75),
        ];
        let h = Homography::from_points(&SQUARE, &image).expect("homography");
        for (s, i) in SQUARE.iter().zip(&image) {
            let m = h.map(*s).expect("finite");
            assert_abs_diff_eq!(m.0, i.0, epsilon = 1e-9);
            assert_abs_diff_eq!(m.1, i.1, epsilon = 1e-9);
        }
        // Lines stay lines: the screen's centre goes where the image's
        // diagonals cross.
        let inv = h.inverse().expect("invertible");
        let c = inv.map(h.map((15.15, 15.15)).expect("in")).expect("back");
        assert_abs_diff_eq!(c.0, 15.15, epsilon = 1e-9);
        assert_abs_diff_eq!(c.1, 15.15, epsilon = 1e-9);
    }

    #[test]
    fn an_affine_map_is_found_exactly() {
        // Scale 2, shift (5, -3): h31 = h32 = 0.
        let to = SQUARE.map(|(x, y)| (2.0 * x + 5.0, 2.0 * y - 3.0));
        let h = Homography::from_points(&SQUARE, &to).expect("homography");
        let m = h.matrix();
        assert_abs_diff_eq!(m[0][0], 2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(m[0][2], 5.0, epsilon = 1e-12);
        assert_abs_diff_eq!(m[1][2], -3.0, epsilon = 1e-12);
        assert_abs_diff_eq!(m[2][0], 0.0, epsilon = 1e-12);
    }

    #[test]
    fn corners_on_a_line_or_not_finite_fix_nothing() {
        let line = [(0.0, 0.0), (1.0, 1.0), (2.0, 2.0), (0.0, 5.0)];
        assert_eq!(
            Homography::from_points(&SQUARE, &line),
            Err(HomographyError::Degenerate)
        );
        let same = [(0.0, 0.0), (0.0, 0.0), (2.0, 2.0), (0.0, 5.0)];
        assert_eq!(
            Homography::from_points(&same, &SQUARE),
            Err(HomographyError::Degenerate)
        );
        let nan = [(f64::NAN, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)];
        assert_eq!(
            Homography::from_points(&nan, &SQUARE),
            Err(HomographyError::NotFinite)
        );
    }
}
