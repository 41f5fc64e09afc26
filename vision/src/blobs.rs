//! Connected foreground regions ("blobs") as lists of horizontal runs.
//!
//! `imageproc::region_labelling::connected_components` labels every pixel
//! into a full-frame `u32` image and needs a binarised copy first; the
//! triangles cover about 1 % of the frame, so we label runs of foreground
//! pixels instead (union-find over runs, 8-connectivity) and skip dark
//! stretches 32 bytes at a time. On a 768 x 576 frame with two triangles
//! (release, `examples/timing.rs`): 0.03-0.04 ms, against 3.7-4.8 ms for
//! imageproc's `threshold` + `connected_components` + one pass collecting
//! the labels.

use image::GrayImage;

/// A horizontal run of foreground pixels `x0..x1` (end exclusive) in row `y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    /// Row index.
    pub y: u32,
    /// First column of the run.
    pub x0: u32,
    /// One past the last column of the run.
    pub x1: u32,
}

impl Run {
    /// Number of pixels in the run.
    pub fn len(&self) -> usize {
        (self.x1 - self.x0) as usize
    }

    /// Whether the run is empty (never true for runs made by [`find_blobs`]).
    pub fn is_empty(&self) -> bool {
        self.x1 <= self.x0
    }
}

/// An 8-connected set of foreground pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Blob {
    /// Runs sorted by row, then column.
    pub runs: Vec<Run>,
    /// Number of pixels.
    pub area: usize,
    /// Smallest column.
    pub x_min: u32,
    /// Largest column (inclusive).
    pub x_max: u32,
    /// Smallest row.
    pub y_min: u32,
    /// Largest row (inclusive).
    pub y_max: u32,
}

impl Blob {
    /// Builds a blob from runs (sorted here), computing area and bounding box.
    /// Returns `None` for an empty run list.
    pub fn from_runs(mut runs: Vec<Run>) -> Option<Blob> {
        runs.retain(|r| !r.is_empty());
        runs.sort_by_key(|r| (r.y, r.x0));
        let first = runs.first()?;
        let mut b = Blob {
            area: 0,
            x_min: first.x0,
            x_max: first.x1 - 1,
            y_min: first.y,
            y_max: first.y,
            runs: Vec::new(),
        };
        for r in &runs {
            b.area += r.len();
            b.x_min = b.x_min.min(r.x0);
            b.x_max = b.x_max.max(r.x1 - 1);
            b.y_max = b.y_max.max(r.y);
        }
        b.runs = runs;
        Some(b)
    }

    /// Whether the blob touches the border of `rect` (e.g. the image).
    pub fn touches(&self, rect: Rect) -> bool {
        self.x_min <= rect.x0
            || self.y_min <= rect.y0
            || self.x_max + 1 >= rect.x1
            || self.y_max + 1 >= rect.y1
    }

    /// Number of pixels in each row `y_min..=y_max`.
    pub fn row_widths(&self) -> Vec<usize> {
        let mut w = vec![0usize; (self.y_max - self.y_min + 1) as usize];
        for r in &self.runs {
            w[(r.y - self.y_min) as usize] += r.len();
        }
        w
    }

    /// Centroid of the pixel centres, in continuous image coordinates.
    pub fn centroid(&self) -> (f64, f64) {
        let (mut su, mut sv) = (0.0, 0.0);
        for r in &self.runs {
            let n = r.len() as f64;
            su += n * (f64::from(r.x0) + f64::from(r.x1)) / 2.0;
            sv += n * (f64::from(r.y) + 0.5);
        }
        let a = self.area.max(1) as f64;
        (su / a, sv / a)
    }
}

/// The root of `i` in the union-find forest `parent` (halving the path).
pub(crate) fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

/// Joins the trees of `a` and `b`, the smaller index the root.
pub(crate) fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Whether any of 32 pixels is `> threshold`, eight at a time in a `u64`
/// (SIMD within a register: the crate forbids `unsafe`, so no intrinsics,
/// and a vector max fold over the block compiles to a slow horizontal
/// reduction). Per byte `b`: for `threshold < 128`, `b > threshold` exactly
/// when the low seven bits plus `127 - threshold` carry into bit 7 or bit 7
/// is already set; for `threshold >= 128`, when bit 7 is set and the low
/// seven bits plus `255 - threshold` carry into it. No sum exceeds 254, so
/// no carry crosses into the next byte.
fn any_above(block: &[u8; 32], threshold: u8) -> bool {
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    const HIGH: u64 = 0x8080_8080_8080_8080;
    const ONES: u64 = 0x0101_0101_0101_0101;
    let words = block
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")));
    let acc = if threshold < 128 {
        let add = ONES * u64::from(127 - threshold);
        words.fold(0, |acc, w| acc | ((w & LOW7) + add) | w)
    } else {
        let add = ONES * u64::from(255 - threshold);
        words.fold(0, |acc, w| acc | (((w & LOW7) + add) & w))
    };
    acc & HIGH != 0
}

/// Appends the runs of pixels `> threshold` in `row` (columns `x_off..`) to `runs`.
fn row_runs(row: &[u8], y: u32, x_off: u32, threshold: u8, runs: &mut Vec<Run>) {
    const SKIP: usize = 32;
    let n = row.len();
    let mut x = 0;
    while x < n {
        // Skip dark stretches a block at a time.
        if let Some(block) = row
            .get(x..x + SKIP)
            .and_then(|b| <&[u8; SKIP]>::try_from(b).ok())
            && !any_above(block, threshold)
        {
            x += SKIP;
            continue;
        }
        // A block with something bright is read pixel by pixel to its end
        // (a run may go on past it), not tested again one pixel further.
        let end = (x + SKIP).min(n);
        while x < end {
            if row[x] > threshold {
                let start = x;
                while x < n && row[x] > threshold {
                    x += 1;
                }
                runs.push(Run {
                    y,
                    x0: x_off + start as u32,
                    x1: x_off + x as u32,
                });
            } else {
                x += 1;
            }
        }
    }
}

/// Rectangle `[x0, x1) x [y0, y1)` of pixel indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl Rect {
    /// The whole `width` x `height` image.
    pub fn full(width: u32, height: u32) -> Rect {
        Rect {
            x0: 0,
            y0: 0,
            x1: width,
            y1: height,
        }
    }
}

/// The 8-connected blobs of pixels `> threshold` inside `rect` (clipped to the
/// image), keeping those with `min_area <= area <= max_area`, largest first.
pub fn find_blobs(
    image: &GrayImage,
    threshold: u8,
    rect: Rect,
    min_area: usize,
    max_area: usize,
) -> Vec<Blob> {
    let (w, h) = image.dimensions();
    let (x0, x1) = (rect.x0.min(w), rect.x1.min(w));
    let (y0, y1) = (rect.y0.min(h), rect.y1.min(h));
    if x0 >= x1 || y0 >= y1 {
        return Vec::new();
    }
    let raw = image.as_raw();
    let stride = w as usize;
    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    let mut prev_row: (usize, usize) = (0, 0); // index range of the previous row's runs
    for y in y0..y1 {
        let start = runs.len();
        let base = y as usize * stride;
        row_runs(
            &raw[base + x0 as usize..base + x1 as usize],
            y,
            x0,
            threshold,
            &mut runs,
        );
        let end = runs.len();
        for i in start..end {
            parent.push(i as u32);
        }
        // Link with overlapping runs of the previous row (8-connectivity:
        // runs touching diagonally are connected too).
        let (mut j, j_end) = prev_row;
        if y > y0 {
            for i in start..end {
                let r = runs[i];
                while j < j_end && runs[j].x1 < r.x0 {
                    j += 1;
                }
                let mut k = j;
                while k < j_end && runs[k].x0 <= r.x1 {
                    union(&mut parent, i as u32, k as u32);
                    k += 1;
                }
            }
        }
        prev_row = (start, end);
    }
    // Group runs by root.
    let mut root_to_blob: Vec<u32> = vec![u32::MAX; runs.len()];
    let mut groups: Vec<Vec<Run>> = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        let root = find(&mut parent, i as u32) as usize;
        if root_to_blob[root] == u32::MAX {
            root_to_blob[root] = groups.len() as u32;
            groups.push(Vec::new());
        }
        groups[root_to_blob[root] as usize].push(*run);
    }
    let mut blobs: Vec<Blob> = groups
        .into_iter()
        .filter(|g| {
            let a: usize = g.iter().map(Run::len).sum();
            a >= min_area && a <= max_area
        })
        .filter_map(Blob::from_runs)
        .collect();
    blobs.sort_by_key(|b| std::cmp::Reverse(b.area));
    blobs
}

/// A binary mask (255 = in the set) of `runs`, cropped to their bounding box
/// plus a one-pixel margin, and the image position `(x, y)` of mask pixel
/// (1, 1): image pixel = mask pixel + (x - 1, y - 1).
pub fn runs_mask(runs: &[Run]) -> Option<(GrayImage, (u32, u32))> {
    let x_min = runs.iter().map(|r| r.x0).min()?;
    let x_max = runs.iter().map(|r| r.x1).max()?;
    let y_min = runs.iter().map(|r| r.y).min()?;
    let y_max = runs.iter().map(|r| r.y).max()?;
    let (mw, mh) = (x_max - x_min + 2, y_max - y_min + 3);
    let mut raw = vec![0u8; mw as usize * mh as usize];
    for r in runs {
        let row = (r.y - y_min + 1) as usize * mw as usize;
        raw[row + (r.x0 - x_min + 1) as usize..row + (r.x1 - x_min + 1) as usize].fill(255);
    }
    let mask = GrayImage::from_raw(mw, mh, raw).expect("a buffer of the mask's size");
    Some((mask, (x_min, y_min)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;
    use imageproc::region_labelling::{Connectivity, connected_components};

    fn speckle(seed: u32, w: u32, h: u32) -> GrayImage {
        let mut s = seed;
        GrayImage::from_fn(w, h, |_, _| {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            Luma([if (s >> 24) < 90 { 200 } else { 10 }])
        })
    }

    #[test]
    fn blob_count_and_areas_match_imageproc() {
        for seed in 0..10 {
            let img = speckle(seed, 97, 41);
            let ours = find_blobs(&img, 100, Rect::full(97, 41), 1, usize::MAX);
            let labels = connected_components(&img, Connectivity::Eight, Luma([10u8]));
            let n_labels = labels.pixels().map(|p| p.0[0]).max().unwrap_or(0) as usize;
            assert_eq!(ours.len(), n_labels, "seed {seed}");
            let mut areas_ip = vec![0usize; n_labels + 1];
            for p in labels.pixels() {
                areas_ip[p.0[0] as usize] += 1;
            }
            let mut a: Vec<usize> = areas_ip[1..].to_vec();
            a.sort_unstable_by(|x, y| y.cmp(x));
            let b: Vec<usize> = ours.iter().map(|b| b.area).collect();
            assert_eq!(a, b, "seed {seed}");
        }
    }

    #[test]
    fn diagonal_pixels_connect_and_area_filter_works() {
        let mut img = GrayImage::new(40, 20);
        img.put_pixel(3, 3, Luma([255]));
        img.put_pixel(4, 4, Luma([255]));
        for x in 10..30 {
            for y in 5..15 {
                img.put_pixel(x, y, Luma([255]));
            }
        }
        let all = find_blobs(&img, 128, Rect::full(40, 20), 1, usize::MAX);
        assert_eq!(all.len(), 2);
        assert_eq!(all[0].area, 200);
        assert_eq!(all[1].area, 2);
        assert_eq!(
            (all[0].x_min, all[0].x_max, all[0].y_min, all[0].y_max),
            (10, 29, 5, 14)
        );
        let big = find_blobs(&img, 128, Rect::full(40, 20), 10, usize::MAX);
        assert_eq!(big.len(), 1);
        let roi = find_blobs(
            &img,
            128,
            Rect {
                x0: 0,
                y0: 0,
                x1: 8,
                y1: 8,
            },
            1,
            usize::MAX,
        );
        assert_eq!(roi.len(), 1);
        assert_eq!(roi[0].area, 2);
        assert_eq!(all[0].row_widths(), vec![20; 10]);
        let (cu, cv) = all[0].centroid();
        assert!((cu - 20.0).abs() < 1e-12 && (cv - 10.0).abs() < 1e-12);
    }

    #[test]
    fn mask_reproduces_runs() {
        let runs = vec![Run { y: 5, x0: 2, x1: 6 }, Run { y: 6, x0: 4, x1: 9 }];
        let (mask, (ox, oy)) = runs_mask(&runs).expect("non-empty");
        assert_eq!((ox, oy), (2, 5));
        assert_eq!(mask.dimensions(), (9, 4));
        let on: usize = mask.pixels().filter(|p| p.0[0] == 255).count();
        assert_eq!(on, 9);
        assert_eq!(mask.get_pixel(1, 1).0[0], 255); // image (2, 5)
        assert_eq!(mask.get_pixel(0, 1).0[0], 0);
    }

    #[test]
    fn a_block_is_bright_exactly_when_one_of_its_pixels_is_above_the_level() {
        // Every level against blocks dark but for one pixel at each place,
        // of each grey: the word arithmetic must agree with `>` byte by byte.
        for threshold in [0u8, 1, 40, 126, 127, 128, 129, 200, 254, 255] {
            for place in [0, 7, 8, 17, 31] {
                for grey in [0u8, 1, 39, 40, 41, 127, 128, 129, 200, 254, 255] {
                    let mut block = [0u8; 32];
                    block[place] = grey;
                    assert_eq!(
                        any_above(&block, threshold),
                        grey > threshold,
                        "level {threshold}, grey {grey} at {place}"
                    );
                    // Neighbours at the level itself never count.
                    let mut full = [threshold; 32];
                    full[place] = grey;
                    assert_eq!(
                        any_above(&full, threshold),
                        grey > threshold,
                        "level {threshold}, grey {grey} at {place} among pixels at the level"
                    );
                }
            }
        }
    }
}
