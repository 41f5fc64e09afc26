//! Which blobs are triangles, and how a merged "hourglass" blob (hand tip
//! touching the target tip) is split in two. Which corner is the apex, and
//! which way it points, is decided afterwards for all triangles together by
//! [`crate::orientation`].
//!
//! A blob is a triangle when its boundary polygon (Douglas-Peucker) has three
//! dominant corners whose triangle explains the blob: its area matches the
//! pixel count and every boundary pixel lies close to its outline.
//!
//! A blob that is not a triangle is tried as an hourglass: it is sliced
//! across its long axis (the line through its two halves, at any angle, so a
//! rolled camera is no problem) and the slices are scanned for a narrow
//! "waist" between two much wider parts; both parts must be triangles. The
//! waist is always near both tips, which the sub-pixel stage excludes anyway,
//! so an approximate cut is enough.

use crate::blobs::{Blob, Rect, Run};
use crate::contour::outer_boundary;
use crate::params::TriangleTipParams;
use crate::shape::{ShapeTest, fit_triangle};
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// Which way a triangle's apex points in the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Pointing {
    /// Apex below its base (larger `v`): the hand's triangle.
    Down,
    /// Apex above its base (smaller `v`): the target's triangle.
    Up,
}

/// A triangle outline found in the binary image, before its apex is chosen.
/// Corners are boundary-pixel centres, so accurate to about a pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleShape {
    /// The three dominant corners of the boundary polygon.
    pub corners: [Point2<f64>; 3],
    /// Number of foreground pixels.
    pub area_px: usize,
    /// Centroid of the pixel centres.
    pub centroid: Point2<f64>,
    /// Whether it was cut out of a merged hourglass blob.
    pub merged: bool,
    /// Index of the blob it comes from.
    pub blob: usize,
    /// Whether its blob was found at a higher grey level than the detection
    /// level, cut out of a blob that was no triangle there (merged with
    /// something bright behind it).
    pub higher_level: bool,
    /// For a part of a merged blob: the corner next to the waist cut. The
    /// tips touch there, so it is the apex.
    pub waist_corner: Option<usize>,
}

/// A triangle with its apex chosen, before sub-pixel refinement.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleCandidate {
    /// The apex corner.
    pub apex: Point2<f64>,
    /// The two other corners.
    pub base: [Point2<f64>; 2],
    /// Which way the apex points.
    pub pointing: Pointing,
    /// Signed tilt of the apex axis (apex minus base midpoint) from the image
    /// vertical in the pointing direction, degrees; a camera roll adds the
    /// same angle to every triangle.
    pub tilt_deg: f64,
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

/// A straight cut across a blob: the points `p` with `(p - point) . normal`
/// within `half_width` of 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cut {
    /// A point on the cut line (middle of the waist).
    pub point: Point2<f64>,
    /// Unit normal of the cut line, from the first part to the second.
    pub normal: Vector2<f64>,
    /// Half width of the band around the line where the two tips may both
    /// show (px); 0.5 for a one-pixel waist.
    pub half_width: f64,
}

impl Cut {
    /// Signed distance of `p` from the cut line (positive on the second part's side).
    pub fn offset(&self, p: Point2<f64>) -> f64 {
        (p - self.point).dot(&self.normal)
    }
}

/// Tries to read `runs` (with `area` pixels) as one triangle. With
/// `cut = Some((c, margin))`, boundary pixels closer than `margin` px to the
/// line of `c` are not held against the shape (bits of the other tip near a
/// waist cut). Returns the three corners; the error says why the runs are no
/// triangle.
pub fn triangle_from_runs(
    runs: &[Run],
    area: usize,
    cut: Option<(&Cut, f64)>,
    params: &TriangleTipParams,
) -> Result<[Point2<f64>; 3], String> {
    let boundary = outer_boundary(runs);
    if boundary.len() < 8 {
        return Err(format!("boundary too short ({} px)", boundary.len()));
    }
    let test = ShapeTest {
        epsilon_px: params.polygon_epsilon_px,
        fill_min: params.triangle_fill_min,
        fill_max: params.triangle_fill_max,
    };
    let near_cut = |p: Point2<f64>| cut.is_some_and(|(c, margin)| c.offset(p).abs() < margin);
    fit_triangle(&boundary, area, near_cut, &test).map(|f| f.corners)
}

/// An hourglass blob cut at its waist.
#[derive(Debug, Clone, PartialEq)]
pub struct Waist {
    /// Runs on the negative side of the cut (`cut.offset < 0`).
    pub first: Vec<Run>,
    /// Runs on the positive side of the cut.
    pub second: Vec<Run>,
    /// The cut; pixels of the one-pixel slice on the line belong to neither part.
    pub cut: Cut,
}

/// Sums over the pixel centres of some runs, for centroids and second moments.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
}

impl Moments {
    fn of(runs: &[Run]) -> Moments {
        let mut m = Moments::default();
        for r in runs {
            let n = r.len() as f64;
            let a = f64::from(r.x0) + 0.5;
            let y = f64::from(r.y) + 0.5;
            // Sums of x and x^2 over x = a, a + 1, ..., a + n - 1.
            let sx = n * a + n * (n - 1.0) / 2.0;
            let sxx = n * a * a + a * n * (n - 1.0) + (n - 1.0) * n * (2.0 * n - 1.0) / 6.0;
            m.n += n;
            m.sx += sx;
            m.sy += n * y;
            m.sxx += sxx;
            m.sxy += y * sx;
            m.syy += n * y * y;
        }
        m
    }

    fn centroid(&self) -> Option<Point2<f64>> {
        (self.n > 0.0).then(|| Point2::new(self.sx / self.n, self.sy / self.n))
    }

    /// Unit direction of the largest spread (pointing down, `y >= 0`).
    fn major_axis(&self) -> Option<Vector2<f64>> {
        let c = self.centroid()?;
        let cxx = self.sxx / self.n - c.x * c.x;
        let cxy = self.sxy / self.n - c.x * c.y;
        let cyy = self.syy / self.n - c.y * c.y;
        let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
        let d = Vector2::new(theta.cos(), theta.sin());
        Some(if d.y < 0.0 { -d } else { d })
    }
}

/// Splits an hourglass blob across its narrowest slice between two wide
/// parts, or `None` if the blob has no waist at most `ratio` times as wide as
/// the widest slices on both sides. Slices are one pixel thick and
/// perpendicular to the blob's long axis, refined to the line through the
/// centroids of the two parts (the tip-to-tip direction) once the first cut
/// is known.
pub fn split_at_waist(blob: &Blob, ratio: f64) -> Option<Waist> {
    let m = Moments::of(&blob.runs);
    let origin = m.centroid()?;
    let axis = m.major_axis()?;
    let first = Slices::new(blob, origin, axis)?.waist(ratio)?;
    let (c0, c1) = first.part_centroids(blob);
    let d = c1 - c0;
    // Refine unless the parts already line up with the long axis (within ~1 deg).
    if d.norm() < 1.0 || (d / d.norm()).dot(&axis) > 0.9998 {
        return Some(first.split(blob));
    }
    let refined = Slices::new(blob, origin, d / d.norm()).and_then(|s| s.waist(ratio));
    Some(refined.unwrap_or(first).split(blob))
}

/// A blob's pixels in one-pixel slices across `axis`.
#[derive(Debug, Clone)]
struct Slices {
    origin: Point2<f64>,
    axis: Vector2<f64>,
    s_min: f64,
    /// Number of slices.
    n: usize,
    /// Pixels per slice.
    width: Vec<usize>,
}

/// The slices of a blob with a waist found: slice `mid` is cut out, the
/// narrow band spans slices `lo..=hi`.
#[derive(Debug, Clone)]
struct WaistSlices {
    slices: Slices,
    mid: usize,
    lo: usize,
    hi: usize,
}

impl Slices {
    fn new(blob: &Blob, origin: Point2<f64>, axis: Vector2<f64>) -> Option<Slices> {
        let (mut s_min, mut s_max) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in &blob.runs {
            let centre = Point2::new(f64::from(r.x0) + 0.5, f64::from(r.y) + 0.5);
            let s0 = (centre - origin).dot(&axis);
            let s1 = s0 + axis.x * (r.len() as f64 - 1.0);
            s_min = s_min.min(s0.min(s1));
            s_max = s_max.max(s0.max(s1));
        }
        let n = (s_max - s_min).floor() as usize + 1;
        if !(5..=100_000).contains(&n) {
            return None;
        }
        let mut slices = Slices {
            origin,
            axis,
            s_min,
            n,
            width: Vec::new(),
        };
        let mut w = vec![0; n];
        for r in &blob.runs {
            slices.for_each(r, |_, k| w[k] += 1);
        }
        slices.width = w;
        Some(slices)
    }

    /// Calls `f(x, slice)` for every pixel of `r`; incremental along the
    /// run, so all passes over a blob agree exactly.
    fn for_each(&self, r: &Run, mut f: impl FnMut(u32, usize)) {
        let n = self.n;
        let centre = Point2::new(f64::from(r.x0) + 0.5, f64::from(r.y) + 0.5);
        let mut s = (centre - self.origin).dot(&self.axis) - self.s_min;
        for x in r.x0..r.x1 {
            // s >= 0 up to rounding, so truncation is floor.
            f(x, (s.max(0.0) as usize).min(n - 1));
            s += self.axis.x;
        }
    }

    /// The narrowest slice between two wide parts, if narrow enough.
    fn waist(self, ratio: f64) -> Option<WaistSlices> {
        let w = &self.width;
        let n = w.len();
        let mut above = vec![0usize; n]; // max width of slices < i
        for i in 1..n {
            above[i] = above[i - 1].max(w[i - 1]);
        }
        let mut below = vec![0usize; n]; // max width of slices > i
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
        Some(WaistSlices {
            mid: (lo + hi) / 2,
            lo,
            hi,
            slices: self,
        })
    }
}

impl WaistSlices {
    /// Centroids of the pixels before and after the cut slice.
    fn part_centroids(&self, blob: &Blob) -> (Point2<f64>, Point2<f64>) {
        let mut sums = [(0.0, Vector2::zeros()); 2];
        for r in &blob.runs {
            let y = f64::from(r.y) + 0.5;
            self.slices.for_each(r, |x, k| {
                if k != self.mid {
                    let part = &mut sums[usize::from(k > self.mid)];
                    part.0 += 1.0;
                    part.1 += Vector2::new(f64::from(x) + 0.5, y);
                }
            });
        }
        let [a, b] = sums.map(|(n, s): (f64, Vector2<f64>)| Point2::from(s / n.max(1.0)));
        (a, b)
    }

    /// The runs of the two parts and the cut.
    fn split(&self, blob: &Blob) -> Waist {
        let (mut first, mut second) = (Vec::new(), Vec::new());
        for r in &blob.runs {
            // Consecutive pixels of a run on the same side form one sub-run;
            // `open` is (second side?, first column) of the sub-run being built.
            let mut open: Option<(bool, u32)> = None;
            let mut close = |open: Option<(bool, u32)>, x1: u32| {
                if let Some((side, x0)) = open {
                    let run = Run { y: r.y, x0, x1 };
                    if side {
                        second.push(run)
                    } else {
                        first.push(run)
                    }
                }
            };
            self.slices.for_each(r, |x, k| {
                let side = (k != self.mid).then_some(k > self.mid);
                if open.map(|(s, _)| s) != side {
                    close(open, x);
                    open = side.map(|s| (s, x));
                }
            });
            close(open, r.x1);
        }
        let s = &self.slices;
        let s_cut = s.s_min + self.mid as f64 + 0.5;
        Waist {
            first,
            second,
            cut: Cut {
                point: s.origin + s.axis * s_cut,
                normal: s.axis,
                half_width: ((self.hi - self.lo) / 2) as f64 + 0.5,
            },
        }
    }
}

/// Pixels on either side of a waist band where the other triangle's tip
/// may still show in a part.
const WAIST_SKIP_PX: f64 = 3.0;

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
) -> (Vec<TriangleShape>, Vec<Rejection>) {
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
            Ok(corners) => {
                let (u, v) = blob.centroid();
                found.push(TriangleShape {
                    corners,
                    area_px: blob.area,
                    centroid: Point2::new(u, v),
                    merged: false,
                    blob: index,
                    higher_level: false,
                    waist_corner: None,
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
        let skip = waist.cut.half_width - 0.5 + WAIST_SKIP_PX;
        for (runs, name) in [(&waist.first, "first"), (&waist.second, "second")] {
            let m = Moments::of(runs);
            let area = m.n as usize;
            if area < min_area {
                why.push(format!("{name} part has only {area} px"));
                continue;
            }
            match triangle_from_runs(runs, area, Some((&waist.cut, skip)), params) {
                Ok(corners) => {
                    let near_cut = (0..3)
                        .min_by(|&a, &b| {
                            let d = |k: usize| waist.cut.offset(corners[k]).abs();
                            d(a).total_cmp(&d(b))
                        })
                        .unwrap_or(0);
                    parts.push(TriangleShape {
                        corners,
                        area_px: area,
                        centroid: m.centroid().unwrap_or(corners[0]),
                        merged: true,
                        blob: index,
                        higher_level: false,
                        waist_corner: Some(near_cut),
                    });
                }
                Err(e) => why.push(format!("{name} part: {e}")),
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
    use nalgebra::Rotation2;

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

    /// `tri` rotated by `deg` about `(150, 150)`.
    fn rotated(tri: [Point2<f64>; 3], deg: f64) -> [Point2<f64>; 3] {
        let r = Rotation2::new(deg.to_radians());
        let c = p(150.0, 150.0);
        tri.map(|q| c + r * (q - c))
    }

    fn near(corners: &[Point2<f64>; 3], q: Point2<f64>) -> f64 {
        corners
            .iter()
            .map(|c| (c - q).norm())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn single_triangle_and_hourglass() {
        let params = TriangleTipParams::default();
        let hand = [p(150.3, 120.4), p(125.0, 60.0), p(172.0, 64.0)];
        let target = [p(150.0, 122.0), p(118.0, 190.0), p(186.0, 186.0)];
        let blob = raster(&[hand]);
        let c = triangle_from_runs(&blob.runs, blob.area, None, &params).expect("triangle");
        assert!(near(&c, hand[0]) < 3.0, "corners {c:?}");
        assert!(split_at_waist(&blob, params.waist_ratio).is_none());

        let pair = raster(&[hand, target]);
        assert!(triangle_from_runs(&pair.runs, pair.area, None, &params).is_err());
        let waist = split_at_waist(&pair, params.waist_ratio).expect("waist");
        assert!(
            (waist.cut.point.y - 121.0).abs() < 3.0,
            "cut at {}",
            waist.cut.point
        );
        let (found, rejected) = find_triangles(&[pair], Rect::full(300, 300), &params);
        assert!(rejected.is_empty(), "{rejected:?}");
        assert_eq!(found.len(), 2);
        for (shape, tip) in found.iter().zip([hand[0], target[0]]) {
            assert!(shape.merged);
            let k = shape.waist_corner.expect("waist corner");
            assert!(
                (shape.corners[k] - tip).norm() < 4.0,
                "{}",
                shape.corners[k]
            );
        }
    }

    #[test]
    fn rotated_hourglass_is_cut_across_its_axis() {
        let params = TriangleTipParams::default();
        let hand = [p(150.3, 120.4), p(125.0, 60.0), p(172.0, 64.0)];
        let target = [p(150.0, 122.0), p(118.0, 190.0), p(186.0, 186.0)];
        for deg in [-50.0, -35.0, 20.0, 50.0] {
            let (h, t) = (rotated(hand, deg), rotated(target, deg));
            let pair = raster(&[h, t]);
            let waist = split_at_waist(&pair, params.waist_ratio).expect("waist");
            let tip = Point2::from((h[0].coords + t[0].coords) * 0.5);
            assert!(
                (waist.cut.point - tip).norm() < 4.0,
                "{deg} deg: cut at {}, tips at {tip}",
                waist.cut.point
            );
            let (found, rejected) = find_triangles(&[pair], Rect::full(300, 300), &params);
            assert!(rejected.is_empty(), "{deg} deg: {rejected:?}");
            assert_eq!(found.len(), 2, "{deg} deg");
            for (shape, truth) in found.iter().zip([h, t]) {
                let k = shape.waist_corner.expect("waist corner");
                assert!(
                    (shape.corners[k] - truth[0]).norm() < 4.0,
                    "{deg} deg: {}",
                    shape.corners[k]
                );
                assert!(
                    near(&shape.corners, truth[1]) < 3.0 && near(&shape.corners, truth[2]) < 3.0
                );
            }
        }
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

    #[test]
    fn moments_of_runs() {
        // 4 x 2 block at columns 10..14, rows 5..7: centroid (12, 6), long axis horizontal.
        let runs: Vec<Run> = (5..7).map(|y| Run { y, x0: 10, x1: 14 }).collect();
        let m = Moments::of(&runs);
        assert_eq!(m.n, 8.0);
        let c = m.centroid().expect("centroid");
        assert!((c - p(12.0, 6.0)).norm() < 1e-12, "{c}");
        let a = m.major_axis().expect("axis");
        assert!((a.x.abs() - 1.0).abs() < 1e-12, "{a}");
    }
}
