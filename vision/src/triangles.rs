//! Which blobs are triangles, which way they point, and how a merged
//! "hourglass" blob (hand tip touching the target tip) is split in two.
//!
//! A blob is a triangle when its boundary polygon (Douglas-Peucker) has three
//! dominant corners whose triangle explains the blob: its area matches the
//! pixel count and every boundary pixel lies close to its outline. The apex is
//! the lowest corner (triangle pointing down: the hand) or the highest one
//! (pointing up: the target), whichever makes the more upright, isosceles
//! triangle (see [`choose_apex`]).
//!
//! A blob that is not a triangle is tried as an hourglass: its rows are
//! scanned for a narrow "waist" between two much wider parts; the rows above
//! the waist must form a triangle pointing down and the rows below one
//! pointing up. The waist rows are always near both tips, which the
//! sub-pixel stage excludes anyway, so an approximate cut is enough.

use crate::blobs::{Blob, Rect, Run};
use crate::contour::outer_boundary;
use crate::params::TriangleTipParams;
use crate::polygon::{approximate_closed, distance_to_segment, dominant_triangle, triangle_area};
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// Which way a triangle's apex points in the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Pointing {
    /// Apex has the largest `v` (the hand's triangle).
    Down,
    /// Apex has the smallest `v` (the target's triangle).
    Up,
}

/// A triangle found in the binary image, before sub-pixel refinement.
/// Corners are boundary-pixel centres, so accurate to about a pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleCandidate {
    /// The apex corner.
    pub apex: Point2<f64>,
    /// The two other corners.
    pub base: [Point2<f64>; 2],
    /// Which way the apex points.
    pub pointing: Pointing,
    /// Number of foreground pixels.
    pub area_px: usize,
    /// Whether it was cut out of a merged hourglass blob.
    pub merged: bool,
    /// Index of the blob it comes from.
    pub blob: usize,
}

impl TriangleCandidate {
    /// The corners, apex first.
    pub fn corners(&self) -> [Point2<f64>; 3] {
        [self.apex, self.base[0], self.base[1]]
    }
}

/// Tilt of `apex`'s axis (from the middle of side `b c`) from the image
/// vertical, in degrees.
fn axis_tilt(apex: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    let axis: Vector2<f64> = apex - Point2::from((b.coords + c.coords) * 0.5);
    axis.x.abs().atan2(axis.y.abs()).to_degrees()
}

/// Weight (degrees per unit of relative leg-length difference) of the
/// isosceles cue in [`choose_apex`].
const LEG_ASYMMETRY_WEIGHT_DEG: f64 = 60.0;

/// Picks the apex among `corners` and the way it points. Following the
/// definition (the hand's apex has the largest `v`, the target's the
/// smallest), there are two hypotheses: the lowest corner pointing down, or
/// the highest pointing up. Each is scored by how far it is from an upright
/// isosceles triangle: axis tilt from vertical + slope of the base from
/// horizontal (both in degrees) + `LEG_ASYMMETRY_WEIGHT_DEG` x relative
/// leg-length difference; the smaller score wins. Checked by simulation over
/// the specified shapes (widths 35-80 px, heights 40-80 px, tilts up to
/// 25 deg, skewed bases): no wrong choice while the axis tilt stays below
/// about 28 deg. Returns the apex index, its direction and its axis tilt
/// (degrees).
pub fn choose_apex(corners: &[Point2<f64>; 3], want: Option<Pointing>) -> (usize, Pointing, f64) {
    let by_v = |a: &usize, b: &usize| corners[*a].y.total_cmp(&corners[*b].y);
    let lowest = (0..3).max_by(by_v).unwrap_or(0);
    let highest = (0..3).min_by(by_v).unwrap_or(0);
    let mut best: Option<(f64, usize, Pointing, f64)> = None;
    for (k, pointing) in [(lowest, Pointing::Down), (highest, Pointing::Up)] {
        if want.is_some_and(|w| w != pointing) {
            continue;
        }
        let (a, b, c) = (corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]);
        let tilt = axis_tilt(a, b, c);
        let base = b - c;
        let base_slope = base.y.abs().atan2(base.x.abs()).to_degrees();
        let (l1, l2) = ((b - a).norm(), (c - a).norm());
        let asym = (l1 - l2).abs() / l1.max(l2).max(1e-9);
        let score = tilt + base_slope + LEG_ASYMMETRY_WEIGHT_DEG * asym;
        if best.is_none_or(|(s, ..)| score < s) {
            best = Some((score, k, pointing, tilt));
        }
    }
    match best {
        Some((_, k, p, t)) => (k, p, t),
        // Not reached: one of the two hypotheses matches any `want`.
        None => (lowest, Pointing::Down, 90.0),
    }
}

/// Tries to read `runs` (with `area` pixels) as one triangle; `want` restricts
/// the apex direction. Boundary pixels within `skip.1` px of row `v = skip.0`
/// are not held against the shape (bits of the other tip near a waist cut).
/// Returns the corners, apex first; the error says why the runs are no triangle.
pub fn triangle_from_runs(
    runs: &[Run],
    area: usize,
    want: Option<Pointing>,
    skip: Option<(f64, f64)>,
    params: &TriangleTipParams,
) -> Result<([Point2<f64>; 3], Pointing), String> {
    let boundary = outer_boundary(runs);
    if boundary.len() < 8 {
        return Err(format!("boundary too short ({} px)", boundary.len()));
    }
    let poly = approximate_closed(&boundary, params.polygon_epsilon_px);
    let corners = dominant_triangle(&poly)
        .ok_or_else(|| format!("boundary polygon has {} vertices", poly.len()))?;
    let tri_area = triangle_area(corners[0], corners[1], corners[2]);
    let fill = area as f64 / tri_area.max(1.0);
    if !(params.triangle_fill_min..=params.triangle_fill_max).contains(&fill) {
        return Err(format!(
            "area {area} px is {fill:.2} x that of its 3-corner polygon"
        ));
    }
    let longest = (0..3)
        .map(|k| (corners[k] - corners[(k + 1) % 3]).norm())
        .fold(0.0, f64::max);
    let tolerance = 1.5 * params.polygon_epsilon_px + 0.05 * longest;
    let deviation = boundary
        .iter()
        .filter(|p| skip.is_none_or(|(v, margin)| (p.y - v).abs() >= margin))
        .map(|&p| {
            distance_to_segment(p, corners[0], corners[1])
                .min(distance_to_segment(p, corners[1], corners[2]))
                .min(distance_to_segment(p, corners[2], corners[0]))
        })
        .fold(0.0, f64::max);
    if deviation > tolerance {
        return Err(format!(
            "boundary strays {deviation:.1} px from its 3-corner polygon (tolerance {tolerance:.1})"
        ));
    }
    let (k, pointing, tilt) = choose_apex(&corners, want);
    if tilt > params.max_axis_tilt_deg {
        return Err(format!(
            "apex axis tilted {tilt:.0} deg from vertical (max {})",
            params.max_axis_tilt_deg
        ));
    }
    Ok((
        [corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]],
        pointing,
    ))
}

/// An hourglass blob cut at its waist.
#[derive(Debug, Clone, PartialEq)]
pub struct Waist {
    /// Runs above the waist row.
    pub upper: Vec<Run>,
    /// Runs below the waist row.
    pub lower: Vec<Run>,
    /// The waist row (its pixels belong to neither part).
    pub row: u32,
    /// Half height of the narrow band around the waist row (rows), > 0 when
    /// the tips pass each other.
    pub half_band: u32,
}

/// Splits an hourglass blob at its narrowest row between two wide parts, or
/// `None` if the blob has no waist at most `ratio` times as wide as the widest
/// rows on both sides.
pub fn split_at_waist(blob: &Blob, ratio: f64) -> Option<Waist> {
    let w = blob.row_widths();
    let n = w.len();
    if n < 5 {
        return None;
    }
    let mut above = vec![0usize; n]; // max width of rows < i
    for i in 1..n {
        above[i] = above[i - 1].max(w[i - 1]);
    }
    let mut below = vec![0usize; n]; // max width of rows > i
    for i in (0..n - 1).rev() {
        below[i] = below[i + 1].max(w[i + 1]);
    }
    let score = |i: usize| above[i].min(below[i]) as f64 / w[i].max(1) as f64;
    let best = (1..n - 1).max_by(|&a, &b| score(a).total_cmp(&score(b)))?;
    if (w[best] as f64) > ratio * above[best].min(below[best]) as f64 {
        return None;
    }
    // Where the narrow part is a plateau (tips passing each other), cut in its middle.
    let (mut lo, mut hi) = (best, best);
    while lo > 1 && w[lo - 1] <= w[best] + 1 {
        lo -= 1;
    }
    while hi < n - 2 && w[hi + 1] <= w[best] + 1 {
        hi += 1;
    }
    let row = blob.y_min + ((lo + hi) / 2) as u32;
    Some(Waist {
        upper: blob.runs.iter().copied().filter(|r| r.y < row).collect(),
        lower: blob.runs.iter().copied().filter(|r| r.y > row).collect(),
        row,
        half_band: ((hi - lo) / 2) as u32,
    })
}

/// Rows on either side of a waist cut, beyond the narrow band, where the
/// other triangle's tip may still show in a part.
const WAIST_SKIP_ROWS: f64 = 3.0;

/// A blob that was not used, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rejection {
    /// Blob centroid (continuous image coordinates).
    pub centroid: (f64, f64),
    /// Blob area, px.
    pub area_px: usize,
    /// Why it is not a triangle (or a pair).
    pub reason: String,
}

/// Reads every blob as a triangle or an hourglass pair of triangles. Blobs
/// touching the border of `rect` (the searched part of the image) are cut
/// off and rejected.
pub fn find_triangles(
    blobs: &[Blob],
    rect: Rect,
    params: &TriangleTipParams,
) -> (Vec<TriangleCandidate>, Vec<Rejection>) {
    let mut found = Vec::new();
    let mut rejected = Vec::new();
    for (index, blob) in blobs.iter().enumerate() {
        let reject = |reason: String| Rejection {
            centroid: blob.centroid(),
            area_px: blob.area,
            reason,
        };
        if blob.touches(rect) {
            rejected.push(reject("touches the border of the searched area".into()));
            continue;
        }
        let single = match triangle_from_runs(&blob.runs, blob.area, None, None, params) {
            Ok((c, pointing)) => {
                found.push(TriangleCandidate {
                    apex: c[0],
                    base: [c[1], c[2]],
                    pointing,
                    area_px: blob.area,
                    merged: false,
                    blob: index,
                });
                continue;
            }
            Err(e) => e,
        };
        let Some(waist) = split_at_waist(blob, params.waist_ratio) else {
            rejected.push(reject(format!("not a triangle ({single}) and no waist")));
            continue;
        };
        let min_area = params.min_area_px.ceil() as usize;
        let mut parts = Vec::new();
        let mut why = Vec::new();
        let skip = (
            f64::from(waist.row) + 0.5,
            f64::from(waist.half_band) + WAIST_SKIP_ROWS,
        );
        for (runs, want) in [(waist.upper, Pointing::Down), (waist.lower, Pointing::Up)] {
            let area: usize = runs.iter().map(Run::len).sum();
            if area < min_area {
                why.push(format!("{want:?} part has only {area} px"));
                continue;
            }
            match triangle_from_runs(&runs, area, Some(want), Some(skip), params) {
                Ok((c, pointing)) => parts.push(TriangleCandidate {
                    apex: c[0],
                    base: [c[1], c[2]],
                    pointing,
                    area_px: area,
                    merged: true,
                    blob: index,
                }),
                Err(e) => why.push(format!("{want:?} part: {e}")),
            }
        }
        if parts.len() == 2 {
            found.extend(parts);
        } else {
            rejected.push(reject(format!(
                "not a triangle ({single}); split at waist failed ({})",
                why.join("; ")
            )));
        }
    }
    (found, rejected)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64) -> Point2<f64> {
        Point2::new(x, y)
    }

    /// Runs of the pixels whose centres lie inside any of `tris`.
    fn raster(tris: &[[Point2<f64>; 3]]) -> Blob {
        let inside = |t: &[Point2<f64>; 3], q: Point2<f64>| {
            let s: Vec<f64> = (0..3)
                .map(|k| crate::polygon::cross(t[k], t[(k + 1) % 3], q))
                .collect();
            s.iter().all(|&v| v >= 0.0) || s.iter().all(|&v| v <= 0.0)
        };
        let mut runs = Vec::new();
        for y in 0..300u32 {
            let mut start = None;
            for x in 0..=300u32 {
                let q = p(f64::from(x) + 0.5, f64::from(y) + 0.5);
                let on = x < 300 && tris.iter().any(|t| inside(t, q));
                match (on, start) {
                    (true, None) => start = Some(x),
                    (false, Some(s)) => {
                        runs.push(Run { y, x0: s, x1: x });
                        start = None;
                    }
                    _ => {}
                }
            }
        }
        Blob::from_runs(runs).expect("non-empty")
    }

    #[test]
    fn apex_of_hard_shapes() {
        // Narrow hand, tilted: its highest corner makes a less tilted "up" axis.
        let hand = [p(188.0, 413.2), p(194.7, 351.6), p(223.7, 372.6)];
        let (k, pointing, _) = choose_apex(&hand, None);
        assert_eq!((k, pointing), (0, Pointing::Down));
        // Wide, short target tilted 25 deg: its lowest corner has an isolated v.
        let target = [p(0.0, 0.0), p(-57.4, 28.4), p(15.1, 62.2)];
        let (k, pointing, tilt) = choose_apex(&target, None);
        assert_eq!((k, pointing), (0, Pointing::Up));
        assert!((tilt - 25.0).abs() < 1.0, "{tilt}");
        // Restricted direction.
        let (k, pointing, _) = choose_apex(&target, Some(Pointing::Down));
        assert_eq!((k, pointing), (2, Pointing::Down));
    }

    #[test]
    fn single_triangle_and_hourglass() {
        let params = TriangleTipParams::default();
        let hand = [p(150.3, 120.4), p(125.0, 60.0), p(172.0, 64.0)];
        let target = [p(150.0, 122.0), p(118.0, 190.0), p(186.0, 186.0)];
        let blob = raster(&[hand]);
        let (c, pointing) =
            triangle_from_runs(&blob.runs, blob.area, None, None, &params).expect("triangle");
        assert_eq!(pointing, Pointing::Down);
        assert!((c[0] - hand[0]).norm() < 3.0, "apex {}", c[0]);
        assert!(split_at_waist(&blob, params.waist_ratio).is_none());

        let pair = raster(&[hand, target]);
        assert!(triangle_from_runs(&pair.runs, pair.area, None, None, &params).is_err());
        let waist = split_at_waist(&pair, params.waist_ratio).expect("waist");
        assert!((118..=124).contains(&waist.row), "waist row {}", waist.row);
        let (found, rejected) = find_triangles(&[pair], Rect::full(300, 300), &params);
        assert!(rejected.is_empty(), "{rejected:?}");
        assert_eq!(found.len(), 2);
        assert!(found.iter().all(|c| c.merged));
        let down = found
            .iter()
            .find(|c| c.pointing == Pointing::Down)
            .expect("hand");
        let up = found
            .iter()
            .find(|c| c.pointing == Pointing::Up)
            .expect("target");
        assert!((down.apex - hand[0]).norm() < 4.0, "{}", down.apex);
        assert!((up.apex - target[0]).norm() < 4.0, "{}", up.apex);
    }

    #[test]
    fn a_square_is_rejected() {
        let params = TriangleTipParams::default();
        let sq = raster(&[
            [p(50.0, 50.0), p(100.0, 50.0), p(100.0, 100.0)],
            [p(50.0, 50.0), p(100.0, 100.0), p(50.0, 100.0)],
        ]);
        let (found, rejected) = find_triangles(&[sq], Rect::full(300, 300), &params);
        assert!(found.is_empty());
        assert_eq!(rejected.len(), 1);
    }
}
