//! Whether a blob's boundary is a triangle, and its corners, by tests that
//! scale with what is measured rather than with the default scene.
//!
//! The three dominant corners of the boundary polygon are only a start: on a
//! blurred triangle they sit where the rounded corners begin, so the
//! triangle they span is too small by an amount that does not shrink with
//! the triangle (it is about the blur width), and a small triangle fails any
//! fixed area ratio against it. Instead a straight line is fitted to the
//! middle half of each boundary arc between two corners, where no corner
//! rounding reaches, and the lines' intersections are the corners. The
//! triangle is accepted when
//! * each arc is straight: a parabola through its points bends by no more
//!   than its own noise explains (a disc's or an ellipse's arcs bend);
//! * no boundary pixel lies outside the three lines by more than the
//!   pixel grid, that noise and a few percent of the size allow (another
//!   corner there: a square, a pentagon, a bar);
//! * the blob fills the triangle of the lines, up to the corner rounding
//!   (between `fill_min` and `fill_max` of its area).

use crate::edges::{Line2, fit_line_robust};
use crate::polygon::{approximate_closed, dominant_triangle, triangle_area};
use nalgebra::Point2;

/// Fraction of an arc cut off at each end before its line is fitted.
const ARC_END_FRACTION: f64 = 0.25;
/// Lines of two sides closer to parallel than this (sine) meet nowhere useful.
const MIN_SIN_CORNER: f64 = 0.1;
/// A bend counts when it exceeds this many of its standard errors...
const BEND_SIGNIFICANCE: f64 = 4.0;
/// ...and this fraction of the arc's length plus `BEND_GRID_PX`.
const BEND_RELATIVE: f64 = 0.02;
/// The pixel centres of a digitised straight edge stray up to half a pixel
/// diagonal (0.71 px) from it, in patterns a parabola can partly follow.
const BEND_GRID_PX: f64 = 0.75;
/// Pixel centres on a digitised straight edge lie up to half a pixel off it.
const GRID_PX: f64 = 0.5;
/// Boundary pixels may also stray this fraction of the longest side outside
/// the lines (a speck of noise on the edge; what is left of the other tip
/// beside a waist cut); another corner sticks out by far more.
const OUTSIDE_RELATIVE: f64 = 0.04;
/// Robust outlier cut of the side-line fits, in standard deviations.
const LINE_OUTLIER_SIGMA: f64 = 3.0;

/// What the shape test needs to know.
#[derive(Debug, Clone, Copy)]
pub struct ShapeTest {
    /// Douglas-Peucker tolerance of the boundary polygon (px).
    pub epsilon_px: f64,
    /// Smallest accepted blob area / area of the side lines' triangle.
    pub fill_min: f64,
    /// Largest accepted blob area / area of the side lines' triangle.
    pub fill_max: f64,
}

/// A boundary read as a triangle.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleFit {
    /// Intersections of the side lines (pixel-centre boundary), in boundary order.
    pub corners: [Point2<f64>; 3],
    /// RMS distance of the arcs' points from their lines (px).
    pub rms_px: f64,
}

/// Reads `boundary` (ordered pixel centres of a blob with `area` pixels) as
/// a triangle. Points for which `ignore` is true (near a cut through the
/// blob) count neither for the lines nor against the shape.
pub fn fit_triangle(
    boundary: &[Point2<f64>],
    area: usize,
    ignore: impl Fn(Point2<f64>) -> bool,
    test: &ShapeTest,
) -> Result<TriangleFit, String> {
    let poly = approximate_closed(boundary, test.epsilon_px);
    let start = dominant_triangle(&poly)
        .ok_or_else(|| format!("boundary polygon has {} vertices", poly.len()))?;
    let mut idx = start.map(|c| boundary.iter().position(|p| *p == c).unwrap_or(0));
    idx.sort_unstable();
    let n = boundary.len();
    let mut lines = Vec::with_capacity(3);
    let mut ss = 0.0;
    let mut count = 0usize;
    for k in 0..3 {
        let (a, b) = (idx[k], if k == 2 { idx[0] + n } else { idx[k + 1] });
        let len = b - a;
        let skip = (len as f64 * ARC_END_FRACTION).round() as usize;
        let arc: Vec<Point2<f64>> = (a + skip..=b - skip.min(b - a))
            .map(|i| boundary[i % n])
            .filter(|p| !ignore(*p))
            .collect();
        if arc.len() < 3 {
            return Err(format!(
                "side {k}: only {} boundary pixels to fit",
                arc.len()
            ));
        }
        let fit = fit_line_robust(&arc, LINE_OUTLIER_SIGMA)
            .ok_or_else(|| format!("side {k}: its pixels define no line"))?;
        bend_check(&fit.line, &fit.inliers).map_err(|e| format!("side {k} {e}"))?;
        ss += fit.rms * fit.rms * fit.inliers.len() as f64;
        count += fit.inliers.len();
        lines.push(fit.line);
    }
    let rms_px = (ss / count.max(1) as f64).sqrt();
    let corner = |k: usize| {
        lines[(k + 2) % 3]
            .intersect(&lines[k], MIN_SIN_CORNER)
            .ok_or_else(|| format!("sides {} and {k} are nearly parallel", (k + 2) % 3))
    };
    let corners = [corner(0)?, corner(1)?, corner(2)?];
    let centroid = Point2::from((corners[0].coords + corners[1].coords + corners[2].coords) / 3.0);
    // Outward normals: the centroid is on the negative side of each.
    let outward = |k: usize, p: Point2<f64>| {
        let d = lines[k].signed_distance(p);
        if lines[k].signed_distance(centroid) > 0.0 {
            -d
        } else {
            d
        }
    };
    let longest = (0..3)
        .map(|k| (corners[k] - corners[(k + 1) % 3]).norm())
        .fold(0.0, f64::max);
    let allowed = GRID_PX + 3.0 * rms_px + OUTSIDE_RELATIVE * longest;
    let (worst, at) = boundary
        .iter()
        .filter(|p| !ignore(**p))
        .map(|&p| {
            (
                (0..3)
                    .map(|k| outward(k, p))
                    .fold(f64::NEG_INFINITY, f64::max),
                p,
            )
        })
        .fold((f64::NEG_INFINITY, Point2::origin()), |a, b| {
            if b.0 > a.0 { b } else { a }
        });
    if worst > allowed {
        return Err(format!(
            "boundary pixel at ({:.0}, {:.0}) is {worst:.1} px outside the side lines (allowed {allowed:.1})",
            at.x, at.y
        ));
    }
    // The pixels cover the lines' triangle grown by half a pixel (the lines
    // run through boundary pixel centres).
    let tri = triangle_area(corners[0], corners[1], corners[2]);
    let perimeter: f64 = (0..3)
        .map(|k| (corners[k] - corners[(k + 1) % 3]).norm())
        .sum();
    let covered = tri + GRID_PX * perimeter + std::f64::consts::PI * GRID_PX * GRID_PX;
    let fill = area as f64 / covered.max(1.0);
    if !(test.fill_min..=test.fill_max).contains(&fill) {
        return Err(format!(
            "area {area} px is {fill:.2} x that of the triangle of its side lines"
        ));
    }
    Ok(TriangleFit { corners, rms_px })
}

/// Err when `points` bend away from `line` more than their scatter explains:
/// a parabola `d = c0 + c1 t + c2 t^2` across the line, its bend `c2 (L/2)^2`
/// over the arc's length `L` against its standard error.
fn bend_check(line: &Line2, points: &[Point2<f64>]) -> Result<(), String> {
    let n = points.len() as f64;
    if points.len() < 5 {
        return Ok(());
    }
    let td: Vec<(f64, f64)> = points
        .iter()
        .map(|p| ((p - line.point).dot(&line.dir), line.signed_distance(*p)))
        .collect();
    let mean_t = td.iter().map(|x| x.0).sum::<f64>() / n;
    let (t_min, t_max) = td
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x.0), hi.max(x.0))
        });
    // q = t^2 made orthogonal to 1 and t, so its coefficient is the bend alone.
    let t: Vec<f64> = td.iter().map(|x| x.0 - mean_t).collect();
    let stt: f64 = t.iter().map(|x| x * x).sum();
    let mean_q = stt / n;
    let stq: f64 = t.iter().map(|x| x * (x * x - mean_q)).sum();
    let q: Vec<f64> = t
        .iter()
        .map(|x| x * x - mean_q - x * stq / stt.max(1e-12))
        .collect();
    let sqq: f64 = q.iter().map(|x| x * x).sum();
    if sqq <= 1e-12 {
        return Ok(());
    }
    let c2 = q.iter().zip(&td).map(|(q, x)| q * x.1).sum::<f64>() / sqq;
    // Residual of the full parabola (the line's own fit removed 1 and t already).
    let mean_d = td.iter().map(|x| x.1).sum::<f64>() / n;
    let std: f64 = t
        .iter()
        .zip(&td)
        .map(|(t, x)| t * (x.1 - mean_d))
        .sum::<f64>()
        / stt.max(1e-12);
    let rss: f64 = td
        .iter()
        .zip(&t)
        .zip(&q)
        .map(|((x, t), q)| (x.1 - mean_d - std * t - c2 * q).powi(2))
        .sum();
    let sigma = (rss / (n - 3.0)).sqrt();
    let half = 0.5 * (t_max - t_min);
    let bend = (c2 * half * half).abs();
    let se = sigma / sqq.sqrt() * half * half;
    let limit = (BEND_SIGNIFICANCE * se).max(BEND_GRID_PX + BEND_RELATIVE * 2.0 * half);
    if bend > limit {
        return Err(format!(
            "bends by {bend:.2} px over {:.0} px (straight allows {limit:.2})",
            2.0 * half
        ));
    }
    Ok(())
}
