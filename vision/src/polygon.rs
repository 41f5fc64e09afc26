//! Polygon approximation of a boundary and its dominant corners.
//!
//! The Douglas-Peucker step is `imageproc::geometry::approximate_polygon_dp`.
//! It is written for open curves (it keeps both end points), so a closed
//! boundary is first cut into two chains at two mutually far points, which
//! are true corners of a convex shape; each chain is simplified on its own.

use imageproc::geometry::approximate_polygon_dp;
use imageproc::point::Point;
use nalgebra::{Point2, Vector2};

/// Largest number of polygon vertices searched exhaustively for the dominant triangle.
pub const MAX_POLYGON_VERTICES: usize = 60;

fn farthest_from(points: &[Point2<f64>], from: Point2<f64>) -> usize {
    let mut best = (0, -1.0);
    for (i, p) in points.iter().enumerate() {
        let d = (p - from).norm_squared();
        if d > best.1 {
            best = (i, d);
        }
    }
    best.0
}

fn dp_open(chain: &[Point2<f64>], epsilon: f64) -> Vec<Point2<f64>> {
    if chain.len() < 3 {
        return chain.to_vec();
    }
    let pts: Vec<Point<f64>> = chain.iter().map(|p| Point::new(p.x, p.y)).collect();
    approximate_polygon_dp(&pts, epsilon, false)
        .into_iter()
        .map(|p| Point2::new(p.x, p.y))
        .collect()
}

/// Douglas-Peucker approximation of the closed curve `boundary` with
/// tolerance `epsilon` (> 0) px; returns the polygon's vertices in boundary order.
pub fn approximate_closed(boundary: &[Point2<f64>], epsilon: f64) -> Vec<Point2<f64>> {
    if boundary.len() < 4 || epsilon.is_nan() || epsilon <= 0.0 {
        return boundary.to_vec();
    }
    let a = farthest_from(boundary, boundary[0]);
    let b = farthest_from(boundary, boundary[a]);
    let (i, j) = (a.min(b), a.max(b));
    if i == j {
        return vec![boundary[i]];
    }
    let first = dp_open(&boundary[i..=j], epsilon);
    let mut second_chain: Vec<Point2<f64>> = boundary[j..].to_vec();
    second_chain.extend_from_slice(&boundary[..=i]);
    let second = dp_open(&second_chain, epsilon);
    let mut poly: Vec<Point2<f64>> = first[..first.len() - 1].to_vec();
    poly.extend_from_slice(&second[..second.len() - 1]);
    poly
}

/// Twice the signed area of triangle `a b c` (positive when `a -> b -> c`
/// turns clockwise on screen, i.e. counter-clockwise with v pointing up).
pub fn cross(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    let (ab, ac) = (b - a, c - a);
    ab.x * ac.y - ab.y * ac.x
}

/// Area of triangle `a b c`.
pub fn triangle_area(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    0.5 * cross(a, b, c).abs()
}

/// Area of a simple polygon (shoelace formula).
pub fn polygon_area(poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    let mut s = 0.0;
    for k in 0..n {
        let (p, q) = (poly[k], poly[(k + 1) % n]);
        s += p.x * q.y - q.x * p.y;
    }
    0.5 * s.abs()
}

/// The three vertices of `poly` spanning the largest triangle: the dominant
/// corners of a triangle-like outline. `None` for fewer than 3 or more than
/// [`MAX_POLYGON_VERTICES`] vertices.
pub fn dominant_triangle(poly: &[Point2<f64>]) -> Option<[Point2<f64>; 3]> {
    let n = poly.len();
    if !(3..=MAX_POLYGON_VERTICES).contains(&n) {
        return None;
    }
    let mut best = (-1.0, [0, 1, 2]);
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                let a = triangle_area(poly[i], poly[j], poly[k]);
                if a > best.0 {
                    best = (a, [i, j, k]);
                }
            }
        }
    }
    let [i, j, k] = best.1;
    Some([poly[i], poly[j], poly[k]])
}

/// Distance from `p` to segment `a b`.
pub fn distance_to_segment(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> f64 {
    let ab: Vector2<f64> = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// Distance from `p` to the filled triangle `t` (0 inside).
pub fn distance_to_triangle(p: Point2<f64>, t: &[Point2<f64>; 3]) -> f64 {
    let s = [
        cross(t[0], t[1], p),
        cross(t[1], t[2], p),
        cross(t[2], t[0], p),
    ];
    if s.iter().all(|&x| x >= 0.0) || s.iter().all(|&x| x <= 0.0) {
        return 0.0;
    }
    distance_to_segment(p, t[0], t[1])
        .min(distance_to_segment(p, t[1], t[2]))
        .min(distance_to_segment(p, t[2], t[0]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense closed boundary of a polygon with a little deterministic jitter.
    fn outline(corners: &[Point2<f64>], step: f64, jitter: f64) -> Vec<Point2<f64>> {
        let mut pts = Vec::new();
        let mut k = 0u32;
        for i in 0..corners.len() {
            let (a, b) = (corners[i], corners[(i + 1) % corners.len()]);
            let n = ((b - a).norm() / step).ceil() as usize;
            for s in 0..n {
                k += 1;
                let j = jitter * (f64::from(k % 7) / 3.0 - 1.0);
                pts.push(a + (b - a) * (s as f64 / n as f64) + Vector2::new(j, -j));
            }
        }
        // Start somewhere in the middle of a side, like a raster scan would.
        let shift = pts.len() / 5;
        pts.rotate_left(shift);
        pts
    }

    #[test]
    fn triangle_outline_gives_its_corners() {
        let tri = [
            Point2::new(100.0, 50.0),
            Point2::new(150.0, 55.0),
            Point2::new(130.0, 110.0),
        ];
        let b = outline(&tri, 1.0, 0.4);
        let poly = approximate_closed(&b, 2.0);
        assert!((3..=5).contains(&poly.len()), "{} vertices", poly.len());
        let dom = dominant_triangle(&poly).expect("triangle");
        for c in &tri {
            let d = dom
                .iter()
                .map(|q| (q - c).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1.5, "corner {c} missed by {d}");
        }
        assert!((polygon_area(&tri) - triangle_area(tri[0], tri[1], tri[2])).abs() < 1e-9);
    }

    #[test]
    fn hourglass_keeps_its_waist() {
        let hg = [
            Point2::new(0.0, 0.0),
            Point2::new(50.0, 0.0),
            Point2::new(27.0, 60.0),
            Point2::new(60.0, 120.0),
            Point2::new(-10.0, 120.0),
            Point2::new(23.0, 60.0),
        ];
        let poly = approximate_closed(&outline(&hg, 1.0, 0.3), 2.0);
        assert!(poly.len() >= 6, "{} vertices", poly.len());
    }

    #[test]
    fn distances() {
        let t = [
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(0.0, 10.0),
        ];
        assert_eq!(distance_to_triangle(Point2::new(2.0, 2.0), &t), 0.0);
        assert!((distance_to_triangle(Point2::new(-3.0, 5.0), &t) - 3.0).abs() < 1e-12);
        assert!((distance_to_triangle(Point2::new(13.0, -4.0), &t) - 5.0).abs() < 1e-12);
    }
}
