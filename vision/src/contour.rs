//! The outer boundary of a blob.
//!
//! Suzuki-Abe border following, as `imageproc::contours::find_contours`
//! does it (the same start pixel, directions and stopping rule, so the
//! same points in the same order; a unit test compares the two), but only
//! the outer borders and straight from the runs: find_contours labels every
//! pixel of the mask in an `i32` copy and traces the holes too, 0.011 ms
//! on a 65 x 70 crop of one triangle against this trace's 0.002 ms
//! (release, `examples/timing.rs`).

use crate::blobs::{Run, find, runs_mask, union};
use nalgebra::Point2;

/// The eight neighbours, clockwise on the screen (y down) from the west.
const DIRECTIONS: [(i32, i32); 8] = [
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
];

/// The ordered outer boundary pixels of the largest 8-connected part of
/// `runs`, as pixel centres in continuous image coordinates.
pub fn outer_boundary(runs: &[Run]) -> Vec<Point2<f64>> {
    let Some((mask, (ox, oy))) = runs_mask(runs) else {
        return Vec::new();
    };
    let width = mask.width() as usize;
    let raw = mask.as_raw();
    // Each part's border starts at its first pixel in raster order; the
    // longest border wins, the later start on a tie (as max_by_key over
    // find_contours' list, which is in that order).
    let Some(outer) = part_starts(runs)
        .into_iter()
        .map(|(x, y)| {
            let at = (x - ox + 1) as usize + (y - oy + 1) as usize * width;
            trace(raw, width, at)
        })
        .max_by_key(Vec::len)
    else {
        return Vec::new();
    };
    // Mask pixel (1, 1) is image pixel (ox, oy); centres are at +0.5.
    let (dx, dy) = (f64::from(ox) - 0.5, f64::from(oy) - 0.5);
    outer
        .iter()
        .map(|&i| Point2::new((i % width) as f64 + dx, (i / width) as f64 + dy))
        .collect()
}

/// The first pixel, in raster order, of each 8-connected part of `runs`,
/// in raster order.
fn part_starts(runs: &[Run]) -> Vec<(u32, u32)> {
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by_key(|&i| (runs[i].y, runs[i].x0));
    let mut parent: Vec<u32> = (0..runs.len() as u32).collect();
    // Runs touch (8-connectivity) when their column ranges, each widened
    // by one, overlap and their rows are the same or neighbours; the
    // previous row's runs are a window of `order` moving with the rows.
    let (mut prev_lo, mut prev_hi, mut row_lo) = (0, 0, 0);
    for k in 0..order.len() {
        let r = runs[order[k]];
        if k > 0 && runs[order[k - 1]].y != r.y {
            (prev_lo, prev_hi) = if runs[order[k - 1]].y + 1 == r.y {
                (row_lo, k)
            } else {
                (k, k)
            };
            row_lo = k;
        }
        // The row above, and the runs before it in its own row (which touch
        // it the same way: any `runs` are accepted, not only maximal ones).
        let row_before = if k > 0 && runs[order[k - 1]].y == r.y {
            row_lo..k
        } else {
            k..k
        };
        for &j in order[prev_lo..prev_hi].iter().chain(&order[row_before]) {
            let q = runs[j];
            if q.x0 <= r.x1 && r.x0 <= q.x1 {
                union(&mut parent, j as u32, order[k] as u32);
            }
        }
    }
    // A part's first run in raster order is the first of `order` with its root.
    let mut seen = vec![false; runs.len()];
    order
        .iter()
        .filter_map(|&i| {
            let r = find(&mut parent, i as u32) as usize;
            (!std::mem::replace(&mut seen[r], true)).then_some((runs[i].x0, runs[i].y))
        })
        .collect()
}

/// The outer border from pixel index `start` of a `width`-wide mask whose
/// border rows and columns are empty: Suzuki-Abe's following, each next
/// pixel the first set one counter-clockwise from the one before.
fn trace(mask: &[u8], width: usize, start: usize) -> Vec<usize> {
    let step = |at: usize, k: usize| {
        let (dx, dy) = DIRECTIONS[k];
        (at as isize + dx as isize + dy as isize * width as isize) as usize
    };
    let direction = |from: usize, to: usize| {
        let d = to as isize - from as isize;
        (0..8)
            .find(|&k| {
                let (dx, dy) = DIRECTIONS[k];
                dx as isize + dy as isize * width as isize == d
            })
            .expect("neighbours")
    };
    // The first set neighbour clockwise from the west, which is empty (the
    // start is its part's first pixel); none: a part of one pixel.
    let Some(first) = (0..8).map(|k| step(start, k)).find(|&n| mask[n] != 0) else {
        return vec![start];
    };
    let mut points = Vec::new();
    let (mut before, mut at) = (first, start);
    loop {
        points.push(at);
        let d = direction(at, before);
        let next = (1..=8)
            .map(|j| step(at, (d + 8 - j) % 8))
            .find(|&n| mask[n] != 0)
            .expect("the pixel before is set");
        if next == start && at == first {
            return points;
        }
        (before, at) = (at, next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boundary_of_a_rectangle() {
        // 5 x 3 block at columns 10..15, rows 20..23.
        let runs: Vec<Run> = (20..23).map(|y| Run { y, x0: 10, x1: 15 }).collect();
        let b = outer_boundary(&runs);
        // Border pixels of a 5 x 3 block: 2 * 5 + 2 * 1 = 12.
        assert_eq!(b.len(), 12);
        for p in &b {
            assert!(
                p.x >= 10.5 && p.x <= 14.5 && p.y >= 20.5 && p.y <= 22.5,
                "{p}"
            );
            let on_border = p.x == 10.5 || p.x == 14.5 || p.y == 20.5 || p.y == 22.5;
            assert!(on_border, "{p} is interior");
        }
        // Consecutive points are 8-neighbours.
        for w in b.windows(2) {
            let d = w[1] - w[0];
            assert!(d.x.abs() <= 1.0 && d.y.abs() <= 1.0 && d.norm() > 0.0);
        }
    }

    #[test]
    fn empty_runs_give_empty_boundary() {
        assert!(outer_boundary(&[]).is_empty());
    }

    #[test]
    fn the_borders_are_imageprocs_point_for_point() {
        use imageproc::contours::{BorderType, find_contours};
        // Speckled blobs of every shape (holes, one-pixel parts, parts
        // touching only at corners), against find_contours on the same mask.
        let mut state = 5u32;
        for case in 0..200 {
            let (w, h) = (3 + case % 17, 2 + case % 13);
            let runs: Vec<Run> = (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .filter(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 24) < 150
                })
                .map(|(x, y)| Run {
                    y: y + 7,
                    x0: x + 3,
                    x1: x + 4,
                })
                .collect();
            let Some((mask, (ox, oy))) = runs_mask(&runs) else {
                continue;
            };
            let want: Vec<Point2<f64>> = find_contours::<i32>(&mask)
                .iter()
                .filter(|c| c.border_type == BorderType::Outer)
                .max_by_key(|c| c.points.len())
                .map(|c| {
                    c.points
                        .iter()
                        .map(|p| {
                            Point2::new(
                                f64::from(p.x) + f64::from(ox) - 0.5,
                                f64::from(p.y) + f64::from(oy) - 0.5,
                            )
                        })
                        .collect()
                })
                .unwrap_or_default();
            assert_eq!(outer_boundary(&runs), want, "case {case}: {w} x {h}");
        }
    }
}
