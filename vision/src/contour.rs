//! The outer boundary of a blob.
//!
//! Uses `imageproc::contours::find_contours` (Suzuki-Abe border following)
//! on a small mask cropped around the blob: 0.025 ms on a 65 x 70 crop of
//! one triangle, against 0.7 ms on a full 768 x 576 binary frame (it copies
//! the frame into an `i32` buffer); release, `examples/timing.rs`.

use crate::blobs::{Run, runs_mask};
use imageproc::contours::{BorderType, find_contours};
use nalgebra::Point2;

/// The ordered outer boundary pixels of the largest 8-connected part of
/// `runs`, as pixel centres in continuous image coordinates.
pub fn outer_boundary(runs: &[Run]) -> Vec<Point2<f64>> {
    let Some((mask, (ox, oy))) = runs_mask(runs) else {
        return Vec::new();
    };
    let contours = find_contours::<i32>(&mask);
    let Some(outer) = contours
        .iter()
        .filter(|c| c.border_type == BorderType::Outer)
        .max_by_key(|c| c.points.len())
    else {
        return Vec::new();
    };
    // Mask pixel (1, 1) is image pixel (ox, oy); centres are at +0.5.
    let (dx, dy) = (f64::from(ox) - 0.5, f64::from(oy) - 0.5);
    outer
        .points
        .iter()
        .map(|p| Point2::new(f64::from(p.x) + dx, f64::from(p.y) + dy))
        .collect()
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
}
