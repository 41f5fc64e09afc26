//! Telling a held block from its fingertip pads and fingers.
//!
//! * Pads pressed on a block's sides merge with its silhouette. A
//!   morphological opening (`imageproc::morphology::open`, Euclidean disc of
//!   radius `opening_radius_px`: larger than half a pad, smaller than half a
//!   block) removes them; the removed parts that are compact (elongation at
//!   most 2.5) and thick enough to hold a disc of radius 3 are the pads (the
//!   block's corners that the disc cannot reach are thin slivers, and the
//!   strip a finger in front of the block leaves beside its notch is long;
//!   neither counts). The block is the silhouette without the pads.
//! * A dark finger in front of a block cuts a notch into its silhouette: the
//!   largest connected part of the convex hull that the silhouette misses.

use crate::blobs::{Rect, Run, find_blobs, runs_mask};
use crate::contour::outer_boundary;
use image::{GrayImage, Luma};
use imageproc::distance_transform::Norm;
use imageproc::geometry::convex_hull;
use imageproc::morphology::{dilate, open};
use imageproc::point::Point;
use nalgebra::Point2;

/// Radius of the opening that tells pads (thick) from corner slivers (thin), px.
const PAD_CORE_RADIUS: u8 = 3;

/// A silhouette with the pads taken off.
#[derive(Debug, Clone)]
pub struct PadSplit {
    /// The block's silhouette after the opening (its largest part).
    pub block: Vec<Run>,
    /// The removed parts that are fingertip pads, largest first.
    pub pads: Vec<Vec<Run>>,
    /// Pixels near the pads (within `keep_off` px), cropped: see [`PadSplit::near_pad`].
    near: Option<(GrayImage, (i64, i64))>,
}

impl PadSplit {
    /// Whether the image point `p` is near a removed pad.
    pub fn near_pad(&self, p: Point2<f64>) -> bool {
        let Some((mask, (ox, oy))) = &self.near else {
            return false;
        };
        let (x, y) = (p.x.floor() as i64 - ox, p.y.floor() as i64 - oy);
        x >= 0
            && y >= 0
            && x < i64::from(mask.width())
            && y < i64::from(mask.height())
            && mask.get_pixel(x as u32, y as u32).0[0] > 0
    }
}

/// Runs of the mask pixels `> 127`, shifted by `(dx, dy)`, as blobs largest first.
fn mask_blobs(mask: &GrayImage, dx: i64, dy: i64, min_area: usize) -> Vec<Vec<Run>> {
    let (w, h) = mask.dimensions();
    find_blobs(mask, 127, Rect::full(w, h), min_area, usize::MAX)
        .into_iter()
        .map(|b| {
            b.runs
                .into_iter()
                .map(|r| Run {
                    y: (i64::from(r.y) + dy) as u32,
                    x0: (i64::from(r.x0) + dx) as u32,
                    x1: (i64::from(r.x1) + dx) as u32,
                })
                .collect()
        })
        .collect()
}

/// Opens the silhouette `runs` with a disc of `radius` px and sorts out the
/// removed parts; `keep_off` is the distance (px) within which image points
/// count as near a pad. `None` when the opening leaves nothing.
pub fn split_pads(runs: &[Run], radius: u8, min_pad_area: f64, keep_off: u8) -> Option<PadSplit> {
    // Pad the mask by the radius so the opening is not clipped.
    let (mask0, (ox, oy)) = runs_mask(runs)?;
    let m = u32::from(radius) + u32::from(keep_off) + 1;
    let (w, h) = (mask0.width() + 2 * m, mask0.height() + 2 * m);
    let mut mask = GrayImage::new(w, h);
    image::imageops::replace(&mut mask, &mask0, i64::from(m), i64::from(m));
    // Mask pixel (i, j) is image pixel (i + dx, j + dy).
    let (dx, dy) = (
        i64::from(ox) - 1 - i64::from(m),
        i64::from(oy) - 1 - i64::from(m),
    );
    let opened = open(&mask, Norm::L2, radius);
    let residue = GrayImage::from_fn(w, h, |x, y| {
        let inside = mask.get_pixel(x, y).0[0] > 127 && opened.get_pixel(x, y).0[0] <= 127;
        Luma([if inside { 255 } else { 0 }])
    });
    let cores = open(&residue, Norm::L2, PAD_CORE_RADIUS);
    let parts = find_blobs(&residue, 127, Rect::full(w, h), 1, usize::MAX);
    let mut pad_mask = GrayImage::new(w, h);
    let mut pads = Vec::new();
    for part in parts {
        let has_core = part
            .runs
            .iter()
            .any(|r| (r.x0..r.x1).any(|x| cores.get_pixel(x, r.y).0[0] > 127));
        if !has_core
            || (part.area as f64) < min_pad_area
            || elongation(&part.runs) > MAX_PAD_ELONGATION
        {
            continue;
        }
        for r in &part.runs {
            for x in r.x0..r.x1 {
                pad_mask.put_pixel(x, r.y, Luma([255]));
            }
        }
        pads.push(
            part.runs
                .iter()
                .map(|r| Run {
                    y: (i64::from(r.y) + dy) as u32,
                    x0: (i64::from(r.x0) + dx) as u32,
                    x1: (i64::from(r.x1) + dx) as u32,
                })
                .collect(),
        );
    }
    // The block: the silhouette without the pads (not the opened
    // silhouette, which also loses thin parts, such as a strip left beside
    // a finger in front of the block).
    let rest = GrayImage::from_fn(w, h, |x, y| {
        let keep = mask.get_pixel(x, y).0[0] > 127 && pad_mask.get_pixel(x, y).0[0] == 0;
        Luma([if keep { 255 } else { 0 }])
    });
    let block = mask_blobs(&rest, dx, dy, 1).into_iter().next()?;
    let near = (!pads.is_empty()).then(|| (dilate(&pad_mask, Norm::LInf, keep_off), (dx, dy)));
    Some(PadSplit { block, pads, near })
}

impl PadSplit {
    /// A silhouette too thin for the opening's disc anywhere (a small
    /// block that a finger in front cuts into narrow strips): no pad can be
    /// told from the block, so the block is the whole silhouette.
    pub fn whole(runs: &[Run]) -> PadSplit {
        PadSplit {
            block: runs.to_vec(),
            pads: Vec::new(),
            near: None,
        }
    }

    /// A held block whose pads do not merge with it (they touch its sides
    /// edge on, with a blurred gap between): the block is `block`, the pads
    /// stay blobs of their own and image points within `keep_off` px of them
    /// are near a pad.
    pub fn beside(block: &[Run], pads: &[&[Run]], keep_off: u8) -> Option<PadSplit> {
        let all: Vec<Run> = pads.iter().flat_map(|r| r.iter().copied()).collect();
        let (mask0, (ox, oy)) = runs_mask(&all)?;
        let m = u32::from(keep_off) + 1;
        let (w, h) = (mask0.width() + 2 * m, mask0.height() + 2 * m);
        let mut mask = GrayImage::new(w, h);
        image::imageops::replace(&mut mask, &mask0, i64::from(m), i64::from(m));
        let (dx, dy) = (
            i64::from(ox) - 1 - i64::from(m),
            i64::from(oy) - 1 - i64::from(m),
        );
        Some(PadSplit {
            block: block.to_vec(),
            pads: Vec::new(),
            near: Some((dilate(&mask, Norm::LInf, keep_off), (dx, dy))),
        })
    }
}

/// Smallest distance (px) between the outer boundaries of two silhouettes.
pub fn gap(a: &[Run], b: &[Run]) -> f64 {
    let (pa, pb) = (outer_boundary(a), outer_boundary(b));
    let mut best = f64::INFINITY;
    for p in &pa {
        for q in &pb {
            best = best.min((p - q).norm_squared());
        }
    }
    best.sqrt()
}

/// Largest elongation (square root of the ratio of the principal second
/// moments) of a part that counts as a pad: a pad sticks out as a compact
/// lump; a thin strip (beside a finger's notch) is long.
const MAX_PAD_ELONGATION: f64 = 2.5;

/// Square root of the ratio of the principal second moments of `runs`.
fn elongation(runs: &[Run]) -> f64 {
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for r in runs {
        for x in r.x0..r.x1 {
            n += 1.0;
            sx += f64::from(x);
            sy += f64::from(r.y);
        }
    }
    if n < 2.0 {
        return 1.0;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
    for r in runs {
        for x in r.x0..r.x1 {
            let (dx, dy) = (f64::from(x) - mx, f64::from(r.y) - my);
            xx += dx * dx;
            xy += dx * dy;
            yy += dy * dy;
        }
    }
    let (t, d) = ((xx + yy) / 2.0, ((xx - yy).powi(2) / 4.0 + xy * xy).sqrt());
    let (l1, l2) = (t + d, (t - d).max(1e-9));
    (l1 / l2).sqrt()
}

/// The convex hull of the silhouette's outer boundary (pixel corners).
pub fn hull(runs: &[Run]) -> Vec<Point2<f64>> {
    let pts: Vec<Point<f64>> = outer_boundary(runs)
        .iter()
        .map(|q| Point::new(q.x, q.y))
        .collect();
    convex_hull(pts)
        .into_iter()
        .map(|q| Point2::new(q.x, q.y))
        .collect()
}

/// The silhouette's dark notches: (area of the largest connected part of
/// its convex hull that it misses, total missed area), px².
pub fn notch_area(runs: &[Run]) -> (usize, usize) {
    let Some((parts, _)) = notches(runs) else {
        return (0, 0);
    };
    let total = parts.iter().map(|b| b.area).sum();
    (parts.first().map_or(0, |b| b.area), total)
}

/// The median grey of `image` over the silhouette's largest notch, if it
/// has one. A finger in front of a box fills its notch with the finger's
/// grey; two boxes' silhouettes crossing leave the table between them.
pub fn notch_grey(image: &GrayImage, runs: &[Run]) -> Option<f64> {
    let (parts, (ox, oy)) = notches(runs)?;
    let largest = parts.first()?;
    let mut greys: Vec<u8> = Vec::with_capacity(largest.area);
    for r in &largest.runs {
        // Mask pixel (i, j) is image pixel (i + ox - 1, j + oy - 1).
        let y = (r.y + oy).checked_sub(1)?;
        for x in r.x0..r.x1 {
            let x = (x + ox).checked_sub(1)?;
            greys.push(image.get_pixel_checked(x, y)?.0[0]);
        }
    }
    greys.sort_unstable();
    greys.get(greys.len() / 2).map(|&g| f64::from(g))
}

/// The connected parts of the silhouette's convex hull that it misses,
/// largest first, as runs in the mask of [`runs_mask`], with its origin.
fn notches(runs: &[Run]) -> Option<(Vec<crate::blobs::Blob>, (u32, u32))> {
    let boundary = outer_boundary(runs);
    let pts: Vec<Point<f64>> = boundary.iter().map(|q| Point::new(q.x, q.y)).collect();
    let hull = convex_hull(pts);
    let (mask, (ox, oy)) = runs_mask(runs)?;
    let n = hull.len();
    if n < 3 {
        return None;
    }
    // Orientation-independent point-in-convex-polygon test.
    let mut area2 = 0.0;
    for k in 0..n {
        let (p, q) = (hull[k], hull[(k + 1) % n]);
        area2 += p.x * q.y - q.x * p.y;
    }
    let sign = area2.signum();
    let inside = |x: f64, y: f64| {
        (0..n).all(|k| {
            let (p, q) = (hull[k], hull[(k + 1) % n]);
            sign * ((q.x - p.x) * (y - p.y) - (q.y - p.y) * (x - p.x)) >= -1e-9
        })
    };
    // Mask pixel (i, j) is image pixel (i + ox - 1, j + oy - 1), centre +0.5.
    let (fx, fy) = (f64::from(ox) - 0.5, f64::from(oy) - 0.5);
    let missed = GrayImage::from_fn(mask.width(), mask.height(), |i, j| {
        let hole = mask.get_pixel(i, j).0[0] == 0 && inside(f64::from(i) + fx, f64::from(j) + fy);
        Luma([if hole { 255 } else { 0 }])
    });
    let (w, h) = missed.dimensions();
    Some((
        find_blobs(&missed, 127, Rect::full(w, h), 1, usize::MAX),
        (ox, oy),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect_runs(x0: u32, x1: u32, y0: u32, y1: u32) -> Vec<Run> {
        (y0..y1).map(|y| Run { y, x0, x1 }).collect()
    }

    #[test]
    fn pads_come_off_and_corners_do_not_count() {
        // A 60 x 60 block with 14 x 14 pads on both sides at mid height.
        let mut runs = Vec::new();
        for y in 100..160u32 {
            let (mut x0, mut x1) = (200, 260);
            if (123..137).contains(&y) {
                x0 = 186;
                x1 = 274;
            }
            runs.push(Run { y, x0, x1 });
        }
        let split = split_pads(&runs, 10, 30.0, 6).expect("split");
        assert_eq!(split.pads.len(), 2, "two pads");
        let area: usize = split.block.iter().map(Run::len).sum();
        assert!((3600..=3700).contains(&area), "block area {area}");
        assert!(split.near_pad(Point2::new(190.0, 130.0)));
        assert!(split.near_pad(Point2::new(203.0, 130.0)));
        assert!(!split.near_pad(Point2::new(230.0, 105.0)));
        let plain = split_pads(&rect_runs(200, 260, 100, 160), 10, 30.0, 6).expect("split");
        assert!(plain.pads.is_empty(), "a square's corners are not pads");
    }

    #[test]
    fn a_notch_is_measured() {
        let mut runs = Vec::new();
        for y in 100..160u32 {
            if y < 130 {
                runs.push(Run {
                    y,
                    x0: 200,
                    x1: 225,
                });
                runs.push(Run {
                    y,
                    x0: 235,
                    x1: 260,
                });
            } else {
                runs.push(Run {
                    y,
                    x0: 200,
                    x1: 260,
                });
            }
        }
        let (largest, total) = notch_area(&runs);
        assert_eq!(largest, 300, "10 x 30 notch");
        assert!(total >= 300);
        assert_eq!(notch_area(&rect_runs(200, 260, 100, 160)), (0, 0));
    }
}
