//! Each detected blob segmented again at its own mid level.
//!
//! Blobs are first detected at a level safely above the background noise
//! (see [`crate::threshold::background`]). That level is not where the
//! blob's edge is: for a low-contrast blob it lies near its top and the blob
//! comes out thin, for a bright blob near its foot and the blob comes out
//! fat, by up to the blur width on every side. A small triangle loses or
//! gains most of its area that way. So each blob's neighbourhood is cut
//! again half-way between the blob's own foreground level and the
//! background around it, on a 3 x 3 box-smoothed copy (a third of the noise,
//! and straight edges stay where they are: the filter is symmetric).

use crate::blobs::{Blob, Rect, Run, find_blobs};
use image::GrayImage;

/// Fraction of a blob's (smoothed) pixels darker than its foreground level:
/// high enough to ignore the blurred rim, low enough to ignore highlights.
const FOREGROUND_QUANTILE: f64 = 0.75;
/// The cut stays this many (raw) noise sigmas above the local background:
/// three sigmas of the smoothed copy.
const MIN_LEVEL_SIGMAS: f64 = 1.0;

/// The blob `seed` (found inside `search`) cut again at its mid level; the
/// parts that overlap the seed, with `min_area..=max_area` pixels. Returns
/// the seed itself when its neighbourhood has no contrast to cut at.
pub fn at_mid_level(
    image: &GrayImage,
    seed: &Blob,
    search: Rect,
    noise_sigma: f64,
    min_area: usize,
    max_area: usize,
) -> Vec<Blob> {
    let size = (seed.x_max - seed.x_min).max(seed.y_max - seed.y_min) + 1;
    // The cut can move an edge outwards by about the blur width; a blob that
    // then reaches the crop's border gets a second, wider try.
    let mut margin = 3 + size / 6;
    for _ in 0..2 {
        let crop = Rect {
            x0: seed.x_min.saturating_sub(margin).max(search.x0),
            y0: seed.y_min.saturating_sub(margin).max(search.y0),
            x1: (seed.x_max + 1 + margin).min(search.x1),
            y1: (seed.y_max + 1 + margin).min(search.y1),
        };
        let smooth = box3(image, crop);
        let Some(level) = mid_level(&smooth, seed, crop, noise_sigma) else {
            return vec![seed.clone()];
        };
        let local = Rect::full(smooth.width(), smooth.height());
        let parts: Vec<Blob> = find_blobs(&smooth, level, local, min_area, max_area)
            .into_iter()
            .filter_map(|b| shifted(&b, crop.x0, crop.y0))
            .filter(|b| overlaps(&b.runs, &seed.runs))
            .collect();
        // Touching the crop where it is not the searched area's border: too tight.
        let cut_short = parts.iter().any(|b| {
            (b.x_min <= crop.x0 && crop.x0 > search.x0)
                || (b.y_min <= crop.y0 && crop.y0 > search.y0)
                || (b.x_max + 1 >= crop.x1 && crop.x1 < search.x1)
                || (b.y_max + 1 >= crop.y1 && crop.y1 < search.y1)
        });
        if !cut_short {
            return parts;
        }
        margin *= 3;
    }
    vec![seed.clone()]
}

/// `seed` (found inside `search` at `level`) cut at a ladder of higher
/// levels, lowest first: at each, the parts of the (3 x 3 box-smoothed)
/// seed with `min_area..=max_area` pixels. Why: a triangle that touches
/// something else bright (a disc behind it, a bright band) is one blob with
/// it at the detection level, and comes apart at a level between the two
/// greys. The rungs are as far apart as the noise allows (two of its
/// sigmas), at most [`MAX_RUNGS`] from the detection level to the seed's
/// own top (its brightest smoothed pixel). Each rung comes with its level.
pub fn by_levels(
    image: &GrayImage,
    seed: &Blob,
    search: Rect,
    level: u8,
    noise_sigma: f64,
    min_area: usize,
    max_area: usize,
) -> Vec<(u8, Vec<Blob>)> {
    let crop = Rect {
        x0: seed.x_min.saturating_sub(2).max(search.x0),
        y0: seed.y_min.saturating_sub(2).max(search.y0),
        x1: (seed.x_max + 3).min(search.x1),
        y1: (seed.y_max + 3).min(search.y1),
    };
    let smooth = box3(image, crop);
    // The brightest smoothed pixel: a triangle may be a small part of what
    // it merged with (a band through the view), so no quantile of the seed.
    let Some(top) = seed
        .runs
        .iter()
        .flat_map(|r| (r.x0..r.x1).map(|x| smooth.get_pixel(x - crop.x0, r.y - crop.y0).0[0]))
        .max()
        .map(f64::from)
    else {
        return Vec::new();
    };
    let lo = f64::from(level);
    let step = (2.0 * noise_sigma)
        .max((top - lo) / MAX_RUNGS as f64)
        .max(1.0);
    let local = Rect::full(smooth.width(), smooth.height());
    (1..=MAX_RUNGS)
        .map(|k| lo + step * k as f64)
        .take_while(|&t| t < top)
        .map(|t| {
            let t = t.floor() as u8;
            let parts = find_blobs(&smooth, t, local, min_area, max_area)
                .into_iter()
                .filter_map(|b| shifted(&b, crop.x0, crop.y0))
                .filter(|b| overlaps(&b.runs, &seed.runs))
                .collect();
            (t, parts)
        })
        .collect()
}

/// Most rungs [`by_levels`] tries.
pub const MAX_RUNGS: usize = 12;

/// The level half-way between the seed's foreground and the median of the
/// crop's border (the background around it), as a binarisation level.
fn mid_level(smooth: &GrayImage, seed: &Blob, crop: Rect, noise_sigma: f64) -> Option<u8> {
    // Grey levels counted, not collected and selected: the same order
    // statistics, a fraction of the time (this ran on every blob).
    let (w, h) = (smooth.width() as usize, smooth.height() as usize);
    let raw = smooth.as_raw();
    let mut border = [0u32; 256];
    if w > 0 && h > 0 {
        for &v in raw[..w].iter().chain(&raw[(h - 1) * w..h * w]) {
            border[usize::from(v)] += 1;
        }
        for y in 1..h.saturating_sub(1) {
            border[usize::from(raw[y * w])] += 1;
            border[usize::from(raw[y * w + w - 1])] += 1;
        }
    }
    let mut inside = [0u32; 256];
    for r in &seed.runs {
        let row = (r.y - crop.y0) as usize * w;
        let (x0, x1) = ((r.x0 - crop.x0) as usize, (r.x1 - crop.x0) as usize);
        for &v in &raw[row + x0..row + x1] {
            inside[usize::from(v)] += 1;
        }
    }
    let border_n: usize = border.iter().map(|&c| c as usize).sum();
    let background = f64::from(nth_smallest(
        &border,
        border_n.checked_sub(1).map(|_| border_n / 2)?,
    )?);
    let last = inside
        .iter()
        .map(|&c| c as usize)
        .sum::<usize>()
        .checked_sub(1)?;
    let k = ((last as f64 * FOREGROUND_QUANTILE).round() as usize).min(last);
    let fg = nth_smallest(&inside, k)?;
    let floor = background + MIN_LEVEL_SIGMAS * noise_sigma;
    let mid = 0.5 * (background + f64::from(fg));
    (f64::from(fg) > floor + 1.0).then(|| mid.max(floor).floor().clamp(0.0, 254.0) as u8)
}

/// The `k`-th smallest (from 0) of the grey levels counted in `counts`.
fn nth_smallest(counts: &[u32; 256], k: usize) -> Option<u8> {
    let mut below = 0usize;
    for (g, &c) in counts.iter().enumerate() {
        below += c as usize;
        if below > k {
            return u8::try_from(g).ok();
        }
    }
    None
}

/// The 3 x 3 box mean of `image` over `rect` (neighbours outside the image
/// clamped to its border), as an image of the rect's size.
fn box3(image: &GrayImage, rect: Rect) -> GrayImage {
    // Separable: the row sums of 3 first, then those of 3 rows; the same
    // sums as the 9-term one, a third of the reads.
    let (w, h) = image.dimensions();
    let raw = image.as_raw();
    let stride = w as usize;
    let (cw, ch) = ((rect.x1 - rect.x0) as usize, (rect.y1 - rect.y0) as usize);
    if cw == 0 || ch == 0 {
        return GrayImage::new(cw as u32, ch as u32);
    }
    // The crop's columns with one more each side (clamped to the image), so
    // each row sum is three offset slices added: no per-column indexing.
    let (x0, x1) = (rect.x0 as usize, rect.x1 as usize);
    let (left, right) = (x0.saturating_sub(1), (x1 + 1).min(stride));
    // Row sums of the source rows y0 - 1 ..= y1 (clamped), one row of the crop each.
    let mut sums = vec![0u16; (ch + 2) * cw];
    let mut padded = vec![0u8; cw + 2];
    for (k, row) in sums.chunks_exact_mut(cw.max(1)).enumerate().take(ch + 2) {
        let y = (rect.y0 + k as u32).saturating_sub(1).min(h - 1) as usize;
        let src = &raw[y * stride..(y + 1) * stride];
        // padded[i] is column x0 - 1 + i; outside the image, the border's.
        let lead = usize::from(left == x0);
        padded[lead..lead + right - left].copy_from_slice(&src[left..right]);
        if lead == 1 {
            padded[0] = src[x0];
        }
        if right == x1 {
            padded[cw + 1] = src[x1 - 1];
        }
        let (a, b, c) = (&padded[..cw], &padded[1..cw + 1], &padded[2..cw + 2]);
        for (((out, &a), &b), &c) in row.iter_mut().zip(a).zip(b).zip(c) {
            *out = u16::from(a) + u16::from(b) + u16::from(c);
        }
    }
    let mut out = vec![0u8; ch * cw];
    for (j, row) in out.chunks_exact_mut(cw.max(1)).enumerate().take(ch) {
        let (a, b, c) = (
            &sums[j * cw..(j + 1) * cw],
            &sums[(j + 1) * cw..(j + 2) * cw],
            &sums[(j + 2) * cw..(j + 3) * cw],
        );
        for (((v, &a), &b), &c) in row.iter_mut().zip(a).zip(b).zip(c) {
            let sum = u32::from(a) + u32::from(b) + u32::from(c);
            *v = ((sum + 4) / 9) as u8;
        }
    }
    GrayImage::from_raw(cw as u32, ch as u32, out).expect("a buffer of the crop's size")
}

/// `blob` moved by `(dx, dy)`.
fn shifted(blob: &Blob, dx: u32, dy: u32) -> Option<Blob> {
    Blob::from_runs(
        blob.runs
            .iter()
            .map(|r| Run {
                y: r.y + dy,
                x0: r.x0 + dx,
                x1: r.x1 + dx,
            })
            .collect(),
    )
}

/// Whether two run lists (sorted by row, then column) share a pixel.
pub(crate) fn overlaps(a: &[Run], b: &[Run]) -> bool {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        let (p, q) = (a[i], b[j]);
        if (p.y, p.x0) < (q.y, q.x0) {
            if p.y == q.y && p.x1 > q.x0 {
                return true;
            }
            i += 1;
        } else {
            if p.y == q.y && q.x1 > p.x0 {
                return true;
            }
            j += 1;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    /// A dark frame with a bright square whose edge ramps over `ramp` px.
    fn ramp_square(ramp: f64, peak: f64) -> GrayImage {
        GrayImage::from_fn(80, 80, |x, y| {
            let d = |c: u32| (f64::from(c) + 0.5 - 40.0).abs();
            let inside = 15.0 - d(x).max(d(y)); // > 0 inside the 30 px square
            let t = (0.5 + inside / ramp).clamp(0.0, 1.0);
            Luma([(20.0 + t * (peak - 20.0)).round() as u8])
        })
    }

    #[test]
    fn the_cut_is_at_the_edge_whatever_the_detection_level() {
        let img = ramp_square(8.0, 220.0);
        let full = Rect::full(80, 80);
        // Detected near its foot (fat) and near its top (thin), the square
        // is cut back to its 30 x 30 px at mid level.
        for level in [30u8, 200] {
            let seed = &find_blobs(&img, level, full, 1, 10_000)[0];
            let parts = at_mid_level(&img, seed, full, 1.0, 1, 10_000);
            assert_eq!(parts.len(), 1, "level {level}");
            let b = &parts[0];
            assert_eq!(
                (b.x_min, b.x_max, b.y_min, b.y_max),
                (25, 54, 25, 54),
                "level {level}"
            );
        }
    }

    #[test]
    fn the_box_mean_is_the_nine_pixel_mean_with_the_border_clamped() {
        let mut state = 7u32;
        let img = GrayImage::from_fn(23, 17, |_, _| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            Luma([(state >> 24) as u8])
        });
        for rect in [
            Rect::full(23, 17),
            Rect {
                x0: 5,
                y0: 3,
                x1: 12,
                y1: 9,
            },
            Rect {
                x0: 20,
                y0: 14,
                x1: 23,
                y1: 17,
            },
        ] {
            let smooth = box3(&img, rect);
            assert_eq!(smooth.dimensions(), (rect.x1 - rect.x0, rect.y1 - rect.y0));
            for (i, j, v) in smooth.enumerate_pixels() {
                let (x, y) = (i64::from(rect.x0 + i), i64::from(rect.y0 + j));
                let mut sum = 0u32;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let cx = (x + dx).clamp(0, 22) as u32;
                        let cy = (y + dy).clamp(0, 16) as u32;
                        sum += u32::from(img.get_pixel(cx, cy).0[0]);
                    }
                }
                assert_eq!(v.0[0], ((sum + 4) / 9) as u8, "at ({x}, {y})");
            }
        }
    }

    #[test]
    fn counted_order_statistics_are_those_of_the_sorted_values() {
        let mut state = 3u32;
        let values: Vec<u8> = (0..301)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 26) as u8 + 40
            })
            .collect();
        let mut counts = [0u32; 256];
        for &v in &values {
            counts[usize::from(v)] += 1;
        }
        let mut sorted = values.clone();
        sorted.sort_unstable();
        for k in [0, 1, 150, 225, 300] {
            assert_eq!(nth_smallest(&counts, k), Some(sorted[k]), "k = {k}");
        }
        assert_eq!(nth_smallest(&counts, 301), None);
    }

    #[test]
    fn overlap_of_runs() {
        let r = |y, x0, x1| Run { y, x0, x1 };
        assert!(overlaps(&[r(1, 0, 3)], &[r(1, 2, 5)]));
        assert!(!overlaps(&[r(1, 0, 3)], &[r(1, 3, 5)]));
        assert!(!overlaps(&[r(1, 0, 3)], &[r(2, 0, 3)]));
        assert!(overlaps(
            &[r(0, 9, 10), r(2, 4, 6)],
            &[r(1, 0, 9), r(2, 5, 6)]
        ));
    }
}
