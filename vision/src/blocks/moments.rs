//! Grey-weighted area centroids of silhouettes.
//!
//! Each pixel near a silhouette is weighted by the fraction of it the object
//! covers, estimated from its grey level between the local background and
//! the grey of the face it belongs to (blurred, anti-aliased edges carry
//! their partial coverage), so the centroid is that of the continuous
//! silhouette, not of its thresholded pixels. A binarised silhouette would
//! move the boundary of a bright face outward and that of a dark face
//! inward (the threshold sits at one level for all faces), which shifts the
//! centroid of a shaded block by 0.1-0.2 px.

use crate::blobs::Run;
use image::GrayImage;
use nalgebra::Point2;

/// Pixels around the silhouette that may carry part of its area (blur tail).
const BAND: i64 = 2;
/// Background estimated from pixels at least this far from the silhouette.
const BACKGROUND_GAP: i64 = 3;
/// Margin of the window around the silhouette's bounding box.
const MARGIN: i64 = BACKGROUND_GAP + 2;

/// A silhouette's grey-weighted area and centroid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedArea {
    /// Centroid in continuous image coordinates.
    pub centroid: Point2<f64>,
    /// Area (sum of the pixel coverages), px².
    pub area: f64,
    /// Local background grey level used.
    pub background: f64,
}

/// Grey-weighted centroid of the silhouette made of `runs` (its thresholded
/// pixels, grey > `threshold`) in `image`.
///
/// Pixels whose 8 neighbours are all in the silhouette count fully (this
/// covers the edges between faces of different grey). Pixels of the
/// silhouette's rim, and pixels within 2 px outside it that are not part
/// of another bright object, count by `(g - B) / (F - B)` clamped to
/// `[0, 1]`, with `B` the mean grey of the window's pixels at least 3 px
/// from the silhouette that are not brighter than `threshold`
/// (`fallback_background` if there are none) and `F` the brightest interior
/// pixel within 2 px (the local face grey). Returns `None` for empty runs.
pub fn weighted_area(
    image: &GrayImage,
    runs: &[Run],
    threshold: u8,
    fallback_background: f64,
) -> Option<WeightedArea> {
    let (iw, ih) = (i64::from(image.width()), i64::from(image.height()));
    let x_min = i64::from(runs.iter().map(|r| r.x0).min()?);
    let x_max = i64::from(runs.iter().map(|r| r.x1).max()?);
    let y_min = i64::from(runs.iter().map(|r| r.y).min()?);
    let y_max = i64::from(runs.iter().map(|r| r.y).max()?) + 1;
    let (wx0, wy0) = ((x_min - MARGIN).max(0), (y_min - MARGIN).max(0));
    let (wx1, wy1) = ((x_max + MARGIN).min(iw), (y_max + MARGIN).min(ih));
    let (ww, wh) = ((wx1 - wx0) as usize, (wy1 - wy0) as usize);
    if ww == 0 || wh == 0 {
        return None;
    }
    let idx = |x: i64, y: i64| (y - wy0) as usize * ww + (x - wx0) as usize;
    let mut member = vec![false; ww * wh];
    for r in runs {
        let y = i64::from(r.y);
        for x in i64::from(r.x0)..i64::from(r.x1) {
            member[idx(x, y)] = true;
        }
    }
    let raw = image.as_raw();
    let grey = |x: i64, y: i64| f64::from(raw[y as usize * iw as usize + x as usize]);
    // Chebyshev distance to the silhouette, up to BACKGROUND_GAP (two passes
    // of a separable max filter over the membership).
    let cap = BACKGROUND_GAP as u8;
    let mut dist = vec![cap; ww * wh];
    for y in wy0..wy1 {
        for x in wx0..wx1 {
            if member[idx(x, y)] {
                dist[idx(x, y)] = 0;
            }
        }
    }
    for _ in 0..BACKGROUND_GAP {
        let prev = dist.clone();
        for y in wy0..wy1 {
            for x in wx0..wx1 {
                let mut d = prev[idx(x, y)];
                for (dx, dy) in [
                    (-1, 0),
                    (1, 0),
                    (0, -1),
                    (0, 1),
                    (-1, -1),
                    (1, 1),
                    (-1, 1),
                    (1, -1),
                ] {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx >= wx0 && xx < wx1 && yy >= wy0 && yy < wy1 {
                        d = d.min(prev[idx(xx, yy)].saturating_add(1));
                    }
                }
                dist[idx(x, y)] = d;
            }
        }
    }
    let is_interior = |x: i64, y: i64| -> bool {
        if !member[idx(x, y)] {
            return false;
        }
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (xx, yy) = (x + dx, y + dy);
                if xx < wx0 || xx >= wx1 || yy < wy0 || yy >= wy1 || !member[idx(xx, yy)] {
                    return false;
                }
            }
        }
        true
    };
    let thr = f64::from(threshold);
    let (mut bsum, mut bn) = (0.0, 0usize);
    for y in wy0..wy1 {
        for x in wx0..wx1 {
            if dist[idx(x, y)] >= cap {
                let g = grey(x, y);
                if g <= thr {
                    bsum += g;
                    bn += 1;
                }
            }
        }
    }
    let background = if bn > 0 {
        bsum / bn as f64
    } else {
        fallback_background
    };
    let mut interior = vec![false; ww * wh];
    let mut face_sum = 0.0;
    let mut face_n = 0usize;
    for y in wy0..wy1 {
        for x in wx0..wx1 {
            if is_interior(x, y) {
                interior[idx(x, y)] = true;
                face_sum += grey(x, y);
                face_n += 1;
            }
        }
    }
    let mean_face = if face_n > 0 {
        face_sum / face_n as f64
    } else {
        runs.iter()
            .flat_map(|r| (r.x0..r.x1).map(move |x| (i64::from(x), i64::from(r.y))))
            .map(|(x, y)| grey(x, y))
            .fold(0.0, f64::max)
    };
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in wy0..wy1 {
        for x in wx0..wx1 {
            let k = idx(x, y);
            let w = if interior[k] {
                1.0
            } else if i64::from(dist[k]) <= BAND {
                let g = grey(x, y);
                if !member[k] && g > thr {
                    0.0 // part of another bright object
                } else {
                    let mut face = f64::NEG_INFINITY;
                    for yy in (y - BAND).max(wy0)..(y + BAND + 1).min(wy1) {
                        for xx in (x - BAND).max(wx0)..(x + BAND + 1).min(wx1) {
                            if interior[idx(xx, yy)] {
                                face = face.max(grey(xx, yy));
                            }
                        }
                    }
                    if face == f64::NEG_INFINITY {
                        face = mean_face;
                    }
                    let span = face - background;
                    if span > 1.0 {
                        ((g - background) / span).clamp(0.0, 1.0)
                    } else {
                        0.0
                    }
                }
            } else {
                0.0
            };
            if w > 0.0 {
                sw += w;
                sx += w * (x as f64 + 0.5);
                sy += w * (y as f64 + 0.5);
            }
        }
    }
    (sw > 0.0).then(|| WeightedArea {
        centroid: Point2::new(sx / sw, sy / sw),
        area: sw,
        background,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blobs::{Rect, find_blobs};
    use image::Luma;

    /// A disc of radius `r` at `(cx, cy)`, exact coverage by 16 x 16 supersampling, two shades.
    fn disc(cx: f64, cy: f64, r: f64) -> GrayImage {
        GrayImage::from_fn(80, 60, |x, y| {
            let mut acc = 0.0f64;
            for sy in 0..16 {
                for sx in 0..16 {
                    let px = f64::from(x) + (f64::from(sx) + 0.5) / 16.0;
                    let py = f64::from(y) + (f64::from(sy) + 0.5) / 16.0;
                    if (px - cx).powi(2) + (py - cy).powi(2) <= r * r {
                        // Upper half bright, lower half darker (two faces).
                        acc += if py < cy { 230.0 } else { 150.0 };
                    } else {
                        acc += 25.0;
                    }
                }
            }
            Luma([(acc / 256.0).round() as u8])
        })
    }

    #[test]
    fn centroid_of_a_two_shade_disc_is_its_centre() {
        let (cx, cy, r) = (40.3, 29.7, 12.0);
        let img = disc(cx, cy, r);
        let blobs = find_blobs(&img, 90, Rect::full(80, 60), 10, 10_000);
        let runs = &blobs[0].runs;
        let w = weighted_area(&img, runs, 90, 25.0).expect("area");
        let e = (w.centroid - Point2::new(cx, cy)).norm();
        assert!(e < 0.05, "weighted centroid off by {e}");
        let area = std::f64::consts::PI * r * r;
        assert!(
            (w.area - area).abs() < 0.01 * area,
            "area {} vs {area}",
            w.area
        );
        assert!((w.background - 25.0).abs() < 1.0);
        // The thresholded pixels are off by more (the bright half grows).
        let (bu, bv) = blobs[0].centroid();
        let eb = (Point2::new(bu, bv) - Point2::new(cx, cy)).norm();
        assert!(eb > 2.0 * e, "binary {eb} vs weighted {e}");
        assert!(weighted_area(&img, &[], 90, 25.0).is_none());
    }
}
