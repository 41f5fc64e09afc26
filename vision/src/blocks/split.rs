//! Silhouettes of several boxes. Blocks set apart on the table can still
//! overlap in an image, one partly behind another or touching at a corner,
//! and then their union is one blob. A box's silhouette is convex: where two
//! cross, the union's outline turns inward, a concave point deep inside its
//! convex hull. Cutting along the line between two such points gives each
//! box's part, and each part is then measured as a partly hidden box. The
//! measurement decides, not the cut: a blob is taken as several boxes only
//! where every part measures as one.

use crate::blobs::Run;
use crate::contour::outer_boundary;
use crate::polygon::distance_to_segment;
use imageproc::geometry::convex_hull;
use imageproc::point::Point;
use nalgebra::Point2;

/// The outline's concave points, deepest first: for each stretch of the
/// outer boundary lying more than `min_depth` inside the convex hull, its
/// deepest point. A lone box has none, but for a dark finger's notch.
pub fn concave_points(runs: &[Run], min_depth: f64) -> Vec<(Point2<f64>, f64)> {
    let boundary = outer_boundary(runs);
    let hull: Vec<Point2<f64>> = convex_hull(
        boundary
            .iter()
            .map(|q| Point::new(q.x, q.y))
            .collect::<Vec<_>>(),
    )
    .into_iter()
    .map(|q| Point2::new(q.x, q.y))
    .collect();
    let n = hull.len();
    if n < 3 || boundary.is_empty() {
        return Vec::new();
    }
    let depth = |q: Point2<f64>| {
        (0..n)
            .map(|k| distance_to_segment(q, hull[k], hull[(k + 1) % n]))
            .fold(f64::INFINITY, f64::min)
    };
    let depths: Vec<f64> = boundary.iter().map(|&q| depth(q)).collect();
    // Walk the closed boundary from a point on the hull, so that no deep
    // stretch wraps round the start.
    let start = (0..depths.len())
        .min_by(|&a, &b| depths[a].total_cmp(&depths[b]))
        .unwrap_or(0);
    let mut points = Vec::new();
    let mut deepest: Option<(Point2<f64>, f64)> = None;
    for k in 0..=depths.len() {
        let i = (start + k) % depths.len();
        if depths[i] > min_depth {
            if deepest.is_none_or(|(_, d)| depths[i] > d) {
                deepest = Some((boundary[i], depths[i]));
            }
        } else if let Some(d) = deepest.take() {
            points.push(d);
        }
    }
    points.sort_by(|a, b| b.1.total_cmp(&a.1));
    points
}

/// The pixels of `runs` on either side of the line through `a` and `b`
/// (by pixel centre; a centre on the line goes to the first part).
pub fn cut(runs: &[Run], a: Point2<f64>, b: Point2<f64>) -> [Vec<Run>; 2] {
    let d = b - a;
    // Which side of the line the centre of pixel (x, y) lies on.
    let first = |x: u32, y: u32| {
        let (px, py) = (f64::from(x) + 0.5 - a.x, f64::from(y) + 0.5 - a.y);
        d.x * py - d.y * px >= 0.0
    };
    let mut parts: [Vec<Run>; 2] = [Vec::new(), Vec::new()];
    for r in runs {
        // Along a row the side changes at most once: find where by bisection.
        let side0 = first(r.x0, r.y);
        if first(r.x1 - 1, r.y) == side0 {
            parts[usize::from(!side0)].push(*r);
            continue;
        }
        let (mut lo, mut hi) = (r.x0, r.x1 - 1);
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if first(mid, r.y) == side0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        parts[usize::from(!side0)].push(Run {
            y: r.y,
            x0: r.x0,
            x1: hi,
        });
        parts[usize::from(side0)].push(Run {
            y: r.y,
            x0: hi,
            x1: r.x1,
        });
    }
    parts
}

/// Number of pixels of `runs`.
pub fn area(runs: &[Run]) -> usize {
    runs.iter().map(|r| r.len()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs of the pixels whose centres satisfy `inside`, in a 100 x 100 frame.
    fn runs_where(inside: impl Fn(f64, f64) -> bool) -> Vec<Run> {
        let mut runs = Vec::new();
        for y in 0..100u32 {
            let mut x = 0u32;
            while x < 100 {
                if inside(f64::from(x) + 0.5, f64::from(y) + 0.5) {
                    let x0 = x;
                    while x < 100 && inside(f64::from(x) + 0.5, f64::from(y) + 0.5) {
                        x += 1;
                    }
                    runs.push(Run { y, x0, x1: x });
                } else {
                    x += 1;
                }
            }
        }
        runs
    }

    #[test]
    fn a_convex_silhouette_has_no_concave_point() {
        let square = runs_where(|x, y| (20.0..60.0).contains(&x) && (30.0..70.0).contains(&y));
        assert!(concave_points(&square, 1.5).is_empty());
        let disc = runs_where(|x, y| (x - 50.0).hypot(y - 50.0) < 30.0);
        assert!(concave_points(&disc, 1.5).is_empty());
    }

    #[test]
    fn two_overlapping_squares_meet_at_two_concave_points_and_cut_apart_between_them() {
        // Squares [10, 50)^2 and [35, 80)^2 overlap in [35, 50)^2: the
        // outlines cross at (50, 35) and (35, 50).
        let inside_a = |x: f64, y: f64| (10.0..50.0).contains(&x) && (10.0..50.0).contains(&y);
        let inside_b = |x: f64, y: f64| (35.0..80.0).contains(&x) && (35.0..80.0).contains(&y);
        let union = runs_where(|x, y| inside_a(x, y) || inside_b(x, y));
        let points = concave_points(&union, 1.5);
        assert_eq!(points.len(), 2, "{points:?}");
        for corner in [Point2::new(50.0, 35.0), Point2::new(35.0, 50.0)] {
            let nearest = points
                .iter()
                .map(|(p, _)| (p - corner).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(nearest <= 1.5, "no concave point at {corner}: {points:?}");
        }
        let [p, q] = cut(&union, points[0].0, points[1].0);
        assert_eq!(area(&p) + area(&q), area(&union));
        // Each part is one square less (or plus) the overlap's half beyond the cut.
        let (small, large) = if area(&p) < area(&q) { (p, q) } else { (q, p) };
        let a_only = runs_where(|x, y| inside_a(x, y) && x + y < 85.0);
        assert!(
            area(&small).abs_diff(area(&a_only)) <= 60,
            "{} {}",
            area(&small),
            area(&a_only)
        );
        assert!(area(&large) > area(&small));
    }
}
