//! Which blobs are triangles, which way they point, and how a merged
//! "hourglass" blob (hand tip touching the target tip) is split in two.
//!
//! A blob is a triangle when its boundary polygon (Douglas-Peucker) has three
//! dominant corners whose triangle explains the blob: its area matches the
//! pixel count and every boundary pixel lies close to its outline. The apex is
//! the corner whose axis (from the middle of the opposite side) is closest to
//! the image vertical; the triangle points down (hand) or up (target).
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

/// Tilt of `apex`'s axis from the image vertical, in degrees, and where it points.
fn axis_tilt(apex: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> (f64, Pointing) {
    let axis: Vector2<f64> = apex - Point2::from((b.coords + c.coords) * 0.5);
    let pointing = if axis.y > 0.0 {
        Pointing::Down
    } else {
        Pointing::Up
    };
    (axis.x.abs().atan2(axis.y.abs()).to_degrees(), pointing)
}

/// Tries to read `runs` (with `area` pixels) as one triangle; `want` restricts
/// the apex direction. The error says why not.
pub fn triangle_from_runs(
    runs: &[Run],
    area: usize,
    want: Option<Pointing>,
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
    // Apex: the corner whose axis is closest to vertical (in the wanted direction).
    let mut best: Option<(f64, usize, Pointing)> = None;
    for k in 0..3 {
        let (tilt, pointing) = axis_tilt(corners[k], corners[(k + 1) % 3], corners[(k + 2) % 3]);
        if want.is_some_and(|w| w != pointing) {
            continue;
        }
        if best.is_none_or(|(t, _, _)| tilt < t) {
            best = Some((tilt, k, pointing));
        }
    }
    let (tilt, k, pointing) = best.ok_or_else(|| "no corner points the wanted way".to_string())?;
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

/// Splits an hourglass blob at its narrowest row between two wide parts.
/// Returns the runs above and below the waist row, or `None` if the blob has no
/// waist at most `ratio` times as wide as the widest rows on both sides.
pub fn split_at_waist(blob: &Blob, ratio: f64) -> Option<(Vec<Run>, Vec<Run>)> {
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
    let cut = blob.y_min + ((lo + hi) / 2) as u32;
    let upper: Vec<Run> = blob.runs.iter().copied().filter(|r| r.y < cut).collect();
    let lower: Vec<Run> = blob.runs.iter().copied().filter(|r| r.y > cut).collect();
    Some((upper, lower))
}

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
        let single = match triangle_from_runs(&blob.runs, blob.area, None, params) {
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
        let Some((upper, lower)) = split_at_waist(blob, params.waist_ratio) else {
            rejected.push(reject(format!("not a triangle ({single}) and no waist")));
            continue;
        };
        let min_area = params.min_area_px.ceil() as usize;
        let mut parts = Vec::new();
        let mut why = Vec::new();
        for (runs, want) in [(upper, Pointing::Down), (lower, Pointing::Up)] {
            let area: usize = runs.iter().map(Run::len).sum();
            if area < min_area {
                why.push(format!("{want:?} part has only {area} px"));
                continue;
            }
            match triangle_from_runs(&runs, area, Some(want), params) {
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
