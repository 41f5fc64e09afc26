//! The same default parameters across the scales a roughly placed camera
//! gives: triangles from 20 to 250 px on a side, contrast down to 40 grey
//! levels, blur up to sigma 2 px, noise up to sigma 6, rolled up to 20
//! degrees; and the shapes that are not triangles (discs, squares, bars,
//! pentagons, hexagons) at those scales, rejected.

use crate::accuracy_tests::{Stats, full_frame_extractor, tip_errors};
use crate::synth::{Rng, Tri, render, rotate_about};
use crate::{FeatureExtractor, VisionError};
use nalgebra::{Point2, Vector2};

const SIZE: (u32, u32) = (768, 576);
const BACKGROUND: f64 = 40.0;

/// An isosceles triangle `side` px on its equal sides with an apex angle of
/// `apex_deg`, apex at `tip`, pointing down (`down`) or up.
pub(crate) fn isosceles(tip: Point2<f64>, side: f64, apex_deg: f64, down: bool) -> Tri {
    let half = (apex_deg / 2.0).to_radians();
    let (dx, dy) = (
        side * half.sin(),
        side * half.cos() * if down { -1.0 } else { 1.0 },
    );
    [tip, tip + Vector2::new(-dx, dy), tip + Vector2::new(dx, dy)]
}

/// A hand triangle above a target triangle (as the hand comes down onto
/// it), `side` px on their equal sides with apex angles of 45-60 degrees
/// (the rig's plates: 53), tips 10-30 px apart, rolled by `roll` degrees
/// about the image centre.
pub(crate) fn pair(rng: &mut Rng, side: f64, roll: f64) -> (Tri, Tri) {
    let c = Point2::new(f64::from(SIZE.0) / 2.0, f64::from(SIZE.1) / 2.0);
    let gap = rng.uniform(10.0, 30.0);
    let hand_tip = c + Vector2::new(rng.uniform(-30.0, 30.0), -0.5 * gap);
    let target_tip = c + Vector2::new(rng.uniform(-30.0, 30.0), 0.5 * gap);
    let hand = isosceles(
        hand_tip,
        side * rng.uniform(0.95, 1.05),
        rng.uniform(45.0, 60.0),
        true,
    );
    let target = isosceles(
        target_tip,
        side * rng.uniform(0.95, 1.05),
        rng.uniform(45.0, 60.0),
        false,
    );
    (rotate_about(&hand, c, roll), rotate_about(&target, c, roll))
}

#[test]
fn triangles_from_20_to_250_px_at_any_blur_noise_and_contrast() {
    let mut rng = Rng::new(901);
    let mut ex = full_frame_extractor(None);
    let mut all = Stats::new();
    let mut rms_by_size = Vec::new();
    let mut failures = Vec::new();
    for side in [20.0, 35.0, 60.0, 120.0, 250.0] {
        let mut stats = Stats::new();
        for blur in [0.5, 1.2, 2.0] {
            for noise in [1.0, 3.5, 6.0] {
                for contrast in [40.0, 110.0, 200.0] {
                    let roll = rng.uniform(-20.0, 20.0);
                    let (hand, target) = pair(&mut rng, side, roll);
                    let levels = (BACKGROUND, BACKGROUND + contrast);
                    let img = render(SIZE, &[hand, target], &[], levels, blur, noise, &mut rng);
                    match tip_errors(&mut ex, &img, &hand, &target) {
                        Ok(e) => stats.errors.extend(e),
                        Err(e) => failures.push(format!(
                            "side {side}, blur {blur}, noise {noise}, contrast {contrast}, roll {roll:.0}: {e}"
                        )),
                    }
                }
            }
        }
        eprintln!(
            "side {side} px: rms {:.3} px, max {:.3} px over {} tips",
            stats.rms(),
            stats.max(),
            stats.errors.len()
        );
        rms_by_size.push((side, stats.rms()));
        all.errors.extend(stats.errors);
    }
    eprintln!(
        "all: rms {:.3} px, max {:.3} px over {} tips; {} of 135 scenes failed",
        all.rms(),
        all.max(),
        all.errors.len(),
        failures.len()
    );
    // Every triangle of 35 px and more is found. At 20 px with a blur of
    // sigma 2 the corner rounding leaves a side only 3-4 px of clean edge
    // between its corners: a few of those are lost.
    let lost_large: Vec<&String> = failures
        .iter()
        .filter(|f| !f.starts_with("side 20,"))
        .collect();
    assert!(lost_large.is_empty(), "{lost_large:#?}");
    assert!(failures.len() <= 3, "{failures:#?}");
    // Accuracy falls with size: the short clean stretch of each side is
    // extrapolated to the apex.
    for (side, rms) in rms_by_size {
        let bound = if side >= 60.0 {
            0.15
        } else if side >= 35.0 {
            0.4
        } else {
            0.6
        };
        assert!(rms < bound, "side {side}: rms {rms} >= {bound}");
    }
    assert!(all.max() < 2.0, "max {}", all.max());
}

/// A convex polygon as a fan of triangles (the test renderer draws unions of triangles).
fn fan(corners: &[Point2<f64>]) -> Vec<Tri> {
    (1..corners.len() - 1)
        .map(|k| [corners[0], corners[k], corners[k + 1]])
        .collect()
}

/// A bar about `c` along the direction `turn` (radians), `half_length` by
/// `half_width` px.
pub(crate) fn bar(
    c: Point2<f64>,
    turn: f64,
    half_length: f64,
    half_width: f64,
) -> Vec<Point2<f64>> {
    let t = Vector2::new(turn.cos(), turn.sin()) * half_length;
    let n = Vector2::new(-turn.sin(), turn.cos()) * half_width;
    vec![c - t - n, c + t - n, c + t + n, c - t + n]
}

/// `n` corners on an ellipse with half axes `a`, `b` about `c`, turned by `turn` radians.
pub(crate) fn regular(c: Point2<f64>, a: f64, b: f64, n: usize, turn: f64) -> Vec<Point2<f64>> {
    (0..n)
        .map(|k| {
            let t = turn + std::f64::consts::TAU * k as f64 / n as f64;
            c + Vector2::new(a * t.cos(), b * t.sin())
        })
        .collect()
}

#[test]
fn discs_squares_bars_and_polygons_are_not_triangles() {
    let mut rng = Rng::new(77);
    let mut ex = full_frame_extractor(None);
    let c = Point2::new(384.0, 288.0);
    let mut accepted = Vec::new();
    for size in [12.0, 20.0, 40.0, 80.0] {
        let turn = rng.uniform(0.0, 1.0);
        let shapes = [
            ("disc", regular(c, size, size, 48, turn)),
            ("ellipse", regular(c, size, 0.6 * size, 48, turn)),
            ("square", regular(c, size, size, 4, turn)),
            ("bar", bar(c, turn, 1.5 * size, 0.25 * size)),
            ("pentagon", regular(c, size, size, 5, turn)),
            ("hexagon", regular(c, size, size, 6, turn)),
        ];
        for (name, corners) in shapes {
            for blur in [0.7, 2.0] {
                let img = render(
                    SIZE,
                    &fan(&corners),
                    &[],
                    (40.0, 200.0),
                    blur,
                    3.0,
                    &mut rng,
                );
                let result = ex.extract(&img);
                assert!(
                    matches!(result, Err(VisionError::NotFound { .. })),
                    "{name}"
                );
                let report = ex.last_report().expect("searched");
                // The shape was seen as a blob and turned down as no triangle.
                if report.blobs != 1 || report.rejected.len() != 1 {
                    accepted.push(format!(
                        "{name} {size} px, blur {blur}: {} blob(s), {} rejected",
                        report.blobs,
                        report.rejected.len()
                    ));
                }
            }
        }
    }
    assert!(accepted.is_empty(), "read as triangles: {accepted:#?}");
}

#[test]
fn the_tip_sigma_matches_the_tip_errors_it_explains() {
    use crate::{HAND_TIP, TARGET_TIP};
    let mut rng = Rng::new(313);
    let mut ex = full_frame_extractor(None);
    let mut z = Vec::new();
    for side in [25.0, 40.0, 80.0, 160.0] {
        for blur in [0.7, 2.0] {
            for noise in [2.0, 6.0] {
                for _ in 0..4 {
                    let roll = rng.uniform(-15.0, 15.0);
                    let (hand, target) = pair(&mut rng, side, roll);
                    let levels = (BACKGROUND, BACKGROUND + rng.uniform(60.0, 180.0));
                    let img = render(SIZE, &[hand, target], &[], levels, blur, noise, &mut rng);
                    let Ok(obs) = ex.extract(&img) else { continue };
                    for (name, truth) in [(HAND_TIP, hand[0]), (TARGET_TIP, target[0])] {
                        let p = obs.point(name).expect("found");
                        let sigma = p.sigma_px.expect("the triangle extractor estimates it");
                        let d = p.position - truth;
                        z.push(d.x / sigma[0]);
                        z.push(d.y / sigma[1]);
                    }
                }
            }
        }
    }
    let rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
    let beyond3 = z.iter().filter(|v| v.abs() > 3.0).count();
    eprintln!(
        "tip errors over their sigma: rms {rms:.2} over {}, {beyond3} beyond 3",
        z.len()
    );
    assert!(z.len() >= 200, "{} components", z.len());
    // The sigma is the scale of the error: neither far too small (a law
    // would trust the tip too much) nor far too large.
    assert!((0.6..=1.8).contains(&rms), "rms of error/sigma {rms}");
    assert!(beyond3 * 100 <= 3 * z.len(), "{beyond3} beyond 3 sigma");
}

/// A hand tip `gap` px above a target tip, `lateral` px to the side: the
/// last moves of an alignment, where the two tips' blurred images overlap.
pub(crate) fn touching(rng: &mut Rng, side: f64, gap: f64, lateral: f64) -> (Tri, Tri) {
    let c = Point2::new(f64::from(SIZE.0) / 2.0, f64::from(SIZE.1) / 2.0);
    let hand = isosceles(
        c + Vector2::new(lateral, -gap),
        side * rng.uniform(0.8, 1.0),
        rng.uniform(45.0, 60.0),
        true,
    );
    let target = isosceles(
        c,
        side * rng.uniform(1.0, 1.6),
        rng.uniform(45.0, 60.0),
        false,
    );
    (hand, target)
}

#[test]
fn tips_nearly_touching_at_any_scale_and_blur() {
    // The hand's blurred tip reaches into the target's: cut out, the
    // pixels left to a 20 px hand at blur 2 were read 2.9 px off (0.66 px
    // RMS); with the target in the wedge model they are evidence.
    let mut rng = Rng::new(907);
    let mut ex = full_frame_extractor(None);
    let mut failures = Vec::new();
    let mut all = Stats::new();
    for side in [20.0, 35.0, 60.0] {
        for blur in [0.7, 1.4, 2.0] {
            let mut stats = Stats::new();
            for noise in [1.5, 4.5] {
                for gap in [0.3, 0.8, 1.5, 3.0] {
                    for _ in 0..3 {
                        let lateral = rng.uniform(-1.0, 1.0);
                        let (hand, target) = touching(&mut rng, side, gap, lateral);
                        let levels = (BACKGROUND + 25.0, BACKGROUND + 125.0);
                        let img = render(SIZE, &[hand, target], &[], levels, blur, noise, &mut rng);
                        match tip_errors(&mut ex, &img, &hand, &target) {
                            Ok(e) => stats.errors.extend(e),
                            Err(e) => failures.push(format!(
                                "side {side}, blur {blur}, noise {noise}, gap {gap}: {e}"
                            )),
                        }
                    }
                }
            }
            eprintln!(
                "side {side} px, blur {blur}: rms {:.3} px, max {:.3} px over {} tips",
                stats.rms(),
                stats.max(),
                stats.errors.len()
            );
            // As separate triangles of these sizes (see above), no worse.
            let bound = if side >= 35.0 { 0.1 } else { 0.3 };
            assert!(
                stats.rms() < bound,
                "side {side}, blur {blur}: rms {}",
                stats.rms()
            );
            all.errors.extend(stats.errors);
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(all.max() < 1.0, "max {}", all.max());
}
