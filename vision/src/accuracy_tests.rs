//! End-to-end tests of [`TriangleTipExtractor`] on synthetic images.

use crate::synth::{Rng, Tri, render, triangle};
use crate::{
    FeatureExtractor, HAND_TIP, Observation, TARGET_TIP, TriangleTipExtractor, TriangleTipParams,
    VisionError,
};
use image::GrayImage;
use nalgebra::Point2;
use uvs_params::ParamGuard;

pub(crate) const SIZE: (u32, u32) = (768, 576);
pub(crate) const LEVELS: (f64, f64) = (25.0, 230.0);
pub(crate) const BLUR: f64 = 0.7;

pub(crate) fn random_hand(rng: &mut Rng, tip: Point2<f64>) -> Tri {
    let (w, h) = (rng.uniform(35.0, 60.0), rng.uniform(40.0, 65.0));
    let (tilt, skew, slope) = (
        rng.uniform(-22.0, 22.0),
        rng.uniform(-0.12, 0.12),
        rng.uniform(-4.0, 4.0),
    );
    triangle(tip, w, h, tilt, skew, slope, true)
}

pub(crate) fn random_target(rng: &mut Rng, tip: Point2<f64>) -> Tri {
    let (w, h) = (rng.uniform(45.0, 80.0), rng.uniform(50.0, 80.0));
    let (tilt, skew, slope) = (
        rng.uniform(-22.0, 22.0),
        rng.uniform(-0.12, 0.12),
        rng.uniform(-4.0, 4.0),
    );
    triangle(tip, w, h, tilt, skew, slope, false)
}

/// Tip errors (px) of one extraction, or the error.
pub(crate) fn tip_errors(
    ex: &mut TriangleTipExtractor,
    img: &GrayImage,
    hand: &Tri,
    target: &Tri,
) -> Result<[f64; 2], VisionError> {
    let obs: Observation = ex.extract(img)?;
    let err = |name: &str, truth: Point2<f64>| {
        obs.point(name)
            .map_or(f64::INFINITY, |p| (p.position - truth).norm())
    };
    Ok([err(HAND_TIP, hand[0]), err(TARGET_TIP, target[0])])
}

pub(crate) struct Stats {
    pub(crate) errors: Vec<f64>,
    /// Scenes in which the two triangles were one merged blob.
    pub(crate) merged: usize,
}

impl Stats {
    pub(crate) fn new() -> Self {
        Stats {
            errors: Vec::new(),
            merged: 0,
        }
    }
    pub(crate) fn rms(&self) -> f64 {
        (self.errors.iter().map(|e| e * e).sum::<f64>() / self.errors.len() as f64).sqrt()
    }
    pub(crate) fn max(&self) -> f64 {
        self.errors.iter().copied().fold(0.0, f64::max)
    }
}

/// `n` random scenes with hand tip at `offset(rng)` from the target tip.
fn run_scenes(
    seed: u64,
    n: usize,
    noise: f64,
    offset: impl FnMut(&mut Rng) -> (f64, f64),
) -> Stats {
    run_scenes_with(seed, n, noise, None, offset)
}

/// [`run_scenes`] with a fixed binarisation threshold.
fn run_scenes_with(
    seed: u64,
    n: usize,
    noise: f64,
    fixed_threshold: Option<u8>,
    mut offset: impl FnMut(&mut Rng) -> (f64, f64),
) -> Stats {
    let mut rng = Rng::new(seed);
    let mut stats = Stats::new();
    let mut ex = full_frame_extractor(fixed_threshold);
    for i in 0..n {
        let t_tip = Point2::new(rng.uniform(250.0, 520.0), rng.uniform(380.0, 440.0));
        let (du, dv) = offset(&mut rng);
        let h_tip = Point2::new(t_tip.x + du, t_tip.y + dv);
        let (hand, target) = (random_hand(&mut rng, h_tip), random_target(&mut rng, t_tip));
        let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, noise, &mut rng);
        match tip_errors(&mut ex, &img, &hand, &target) {
            Ok(e) => {
                stats.errors.extend(e);
                let report = ex.last_report().and_then(|r| r.hand.as_ref());
                stats.merged += usize::from(report.is_some_and(|h| h.merged));
            }
            Err(e) => panic!(
                "scene {i} (seed {seed}, offset {du:.1}, {dv:.1}): {e}; hand {hand:?} target {target:?}"
            ),
        }
    }
    stats
}

#[test]
fn separate_triangles_sub_pixel_at_noise_2() {
    let s = run_scenes(1, 60, 2.0, |r| {
        (r.uniform(-150.0, 150.0), -r.uniform(20.0, 350.0))
    });
    eprintln!(
        "separate, noise 2: rms {:.3} px, max {:.3} px over {} tips",
        s.rms(),
        s.max(),
        s.errors.len()
    );
    assert!(s.rms() < 0.1, "rms {}", s.rms());
    assert!(s.max() < 0.3, "max {}", s.max());
}

#[test]
fn separate_triangles_at_noise_5() {
    let s = run_scenes(2, 30, 5.0, |r| {
        (r.uniform(-150.0, 150.0), -r.uniform(20.0, 350.0))
    });
    eprintln!(
        "separate, noise 5: rms {:.3} px, max {:.3} px over {} tips",
        s.rms(),
        s.max(),
        s.errors.len()
    );
    assert!(s.rms() < 0.15, "rms {}", s.rms());
    assert!(s.max() < 0.4, "max {}", s.max());
}

#[test]
fn hand_beside_target() {
    let s = run_scenes(3, 20, 2.0, |r| {
        let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        (side * r.uniform(100.0, 150.0), r.uniform(-10.0, 5.0))
    });
    eprintln!(
        "beside, noise 2: rms {:.3} px, max {:.3} px",
        s.rms(),
        s.max()
    );
    assert!(s.rms() < 0.1, "rms {}", s.rms());
    assert!(s.max() < 0.3, "max {}", s.max());
}

#[test]
fn close_tips_gaps_0_to_5_px() {
    // With exact coverage and sigma 0.7 blur, tips 0-5 px apart stay two blobs
    // at the Otsu level; the profiles near the tips see the other triangle.
    let mut all = Stats::new();
    for gap in [0.0, 1.0, 2.0, 3.5, 5.0] {
        let s = run_scenes(10 + (2.0 * gap) as u64, 15, 2.0, |r| {
            (r.uniform(-1.0, 1.0), -gap)
        });
        eprintln!(
            "close, gap {gap} px: rms {:.3} px, max {:.3} px",
            s.rms(),
            s.max()
        );
        all.errors.extend(s.errors);
    }
    eprintln!(
        "close tips: rms {:.3} px, max {:.3} px over {} tips",
        all.rms(),
        all.max(),
        all.errors.len()
    );
    assert!(all.rms() < 0.1, "rms {}", all.rms());
    assert!(all.max() < 0.3, "max {}", all.max());
}

#[test]
fn hand_diagonally_near_target() {
    // Between "beside" and "above": 5-100 px to the side, 0-30 px higher.
    let s = run_scenes(50, 30, 2.0, |r| {
        let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        (side * r.uniform(5.0, 100.0), -r.uniform(0.0, 30.0))
    });
    eprintln!(
        "diagonal, noise 2: rms {:.3} px, max {:.3} px",
        s.rms(),
        s.max()
    );
    assert!(s.rms() < 0.1, "rms {}", s.rms());
    assert!(s.max() < 0.3, "max {}", s.max());
}

#[test]
fn merged_hourglass_gaps_0_to_2_px() {
    // A lower binarisation level joins the blurred tips into one hourglass
    // blob, as a renderer with wider blur would.
    let mut all = Stats::new();
    for (gap, level) in [(0.0, 60), (1.0, 38), (2.0, 31)] {
        let s = run_scenes_with(40 + gap as u64, 15, 2.0, Some(level), |r| {
            (r.uniform(-0.5, 0.5), -gap)
        });
        eprintln!(
            "merged, gap {gap} px: rms {:.3} px, max {:.3} px, {} of 15 merged",
            s.rms(),
            s.max(),
            s.merged
        );
        assert!(s.merged >= 8, "gap {gap}: only {} of 15 merged", s.merged);
        all.merged += s.merged;
        all.errors.extend(s.errors);
    }
    eprintln!(
        "merged gaps 0-2: rms {:.3} px, max {:.3} px over {} tips",
        all.rms(),
        all.max(),
        all.errors.len()
    );
    assert!(all.rms() < 0.15, "rms {}", all.rms());
    assert!(all.max() < 0.4, "max {}", all.max());
    assert!(all.merged >= 35, "only {} of 45 merged", all.merged);
}

#[test]
fn tips_passing_each_other() {
    // Hand tip 1-5 px below the target tip's level, 0-3 (0-5) px to the side: one blob.
    let mut all = Stats::new();
    for overlap in [1.0, 2.0, 3.0, 5.0] {
        let lateral = if overlap > 3.0 { 5.0 } else { 3.0 };
        let s = run_scenes(20 + overlap as u64, 15, 2.0, |r| {
            let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            (side * r.uniform(0.0, lateral), overlap)
        });
        eprintln!(
            "overlap {overlap} px: rms {:.3} px, max {:.3} px, {} of 15 merged",
            s.rms(),
            s.max(),
            s.merged
        );
        all.merged += s.merged;
        all.errors.extend(s.errors);
    }
    eprintln!(
        "passing: rms {:.3} px, max {:.3} px over {} tips, {} of 60 merged",
        all.rms(),
        all.max(),
        all.errors.len(),
        all.merged
    );
    assert!(all.rms() < 0.15, "rms {}", all.rms());
    assert!(all.max() < 0.4, "max {}", all.max());
    // Cut at their mid level, tips that pass with a lateral gap stay two
    // blobs; the test still needs the split path taken often.
    assert!(all.merged >= 30, "only {} merged scenes", all.merged);
}

#[test]
fn merged_hourglass_at_noise_5() {
    let s = run_scenes(30, 15, 5.0, |r| (r.uniform(-1.0, 1.0), r.uniform(1.0, 2.0)));
    eprintln!(
        "merged, noise 5: rms {:.3} px, max {:.3} px, {} of 15 merged",
        s.rms(),
        s.max(),
        s.merged
    );
    assert!(s.rms() < 0.25, "rms {}", s.rms());
    // Tips 1-2 px apart only merge where noise bridges them at mid level.
    assert!(s.merged >= 5, "only {} merged", s.merged);
}

/// A fixed scene: hand tip 80 px above and 30 px left of the target tip.
fn fixed_scene() -> (Tri, Tri) {
    let hand = triangle(Point2::new(350.3, 300.6), 48.0, 55.0, 8.0, 0.05, 2.0, true);
    let target = triangle(
        Point2::new(380.7, 380.2),
        62.0,
        66.0,
        -12.0,
        -0.04,
        -1.0,
        false,
    );
    (hand, target)
}

#[test]
fn noise_specks_are_ignored() {
    let (hand, target) = fixed_scene();
    let mut rng = Rng::new(7);
    // Specks of 1-12 px area, away from the triangles.
    let specks: Vec<(u32, u32, u32)> = (0..30)
        .map(|i| (40 + 23 * i, if i % 2 == 0 { 60 } else { 520 }, 1 + i % 3))
        .chain([(200, 300, 3), (500, 380, 2), (600, 200, 1)])
        .collect();
    let img = render(SIZE, &[hand, target], &specks, LEVELS, BLUR, 2.0, &mut rng);
    let mut ex = TriangleTipExtractor::default();
    let e = tip_errors(&mut ex, &img, &hand, &target).expect("specks must not disturb");
    assert!(e[0] < 0.2 && e[1] < 0.2, "{e:?}");
}

#[test]
fn missing_triangle_is_not_found() {
    let (hand, target) = fixed_scene();
    let mut rng = Rng::new(8);
    let mut ex = TriangleTipExtractor::default();
    let only_target = render(SIZE, &[target], &[], LEVELS, BLUR, 2.0, &mut rng);
    match ex.extract(&only_target) {
        Err(VisionError::NotFound { feature, reason }) => {
            assert_eq!(feature, HAND_TIP);
            assert!(reason.contains("pointing down"), "{reason}");
        }
        other => panic!("expected NotFound(hand_tip), got {other:?}"),
    }
    // The report still has the target.
    let report = ex.last_report().expect("report");
    assert!(report.hand.is_none());
    let t = report.target.as_ref().expect("target in report");
    assert!((t.tip - target[0]).norm() < 0.2);
    let only_hand = render(SIZE, &[hand], &[], LEVELS, BLUR, 2.0, &mut rng);
    assert!(matches!(
        ex.extract(&only_hand),
        Err(VisionError::NotFound {
            feature: TARGET_TIP,
            ..
        })
    ));
    let empty = render(SIZE, &[], &[(100, 100, 3)], LEVELS, BLUR, 2.0, &mut rng);
    let err = ex.extract(&empty);
    assert!(
        matches!(
            err,
            Err(VisionError::NotFound {
                feature: HAND_TIP,
                ..
            })
        ),
        "{err:?}"
    );
}

#[test]
fn triangle_cut_by_the_border_is_rejected() {
    let (_, target) = fixed_scene();
    let hand = triangle(Point2::new(350.0, 40.0), 48.0, 55.0, 0.0, 0.0, 0.0, true);
    let mut rng = Rng::new(9);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    let mut ex = TriangleTipExtractor::default();
    match ex.extract(&img) {
        Err(VisionError::NotFound { feature, reason }) => {
            assert_eq!(feature, HAND_TIP);
            assert!(reason.contains("border"), "{reason}");
        }
        other => panic!("expected NotFound(hand_tip), got {other:?}"),
    }
}

#[test]
fn two_similar_hands_are_ambiguous() {
    // A second triangle like the hand (same size and tilt), also above the
    // target: every cue of the pair fits both.
    let (hand, target) = fixed_scene();
    let shift = nalgebra::Vector2::new(150.0, -30.0);
    let hand2 = hand.map(|c| c + shift);
    let mut rng = Rng::new(10);
    let img = render(
        SIZE,
        &[hand, hand2, target],
        &[],
        LEVELS,
        BLUR,
        2.0,
        &mut rng,
    );
    let mut ex = TriangleTipExtractor::default();
    match ex.extract(&img) {
        Err(VisionError::Ambiguous {
            feature,
            candidates,
            ..
        }) => {
            assert_eq!(feature, HAND_TIP);
            assert_eq!(candidates, 2);
        }
        other => panic!("expected Ambiguous, got {other:?}"),
    }
}

#[test]
fn quality_is_reported() {
    let (hand, target) = fixed_scene();
    let mut rng = Rng::new(11);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    let mut ex = TriangleTipExtractor::default();
    let obs = ex.extract(&img).expect("scene");
    let h = obs.point(HAND_TIP).expect("hand");
    assert!(
        h.residual_px > 0.0 && h.residual_px < 0.2,
        "{}",
        h.residual_px
    );
    let report = ex.last_report().expect("report");
    let rh = report.hand.as_ref().expect("hand report");
    assert!(!rh.merged);
    assert_eq!(rh.tip, h.position);
    assert!(rh.edge_points >= 40, "{}", rh.edge_points);
    assert_eq!(
        rh.edge_points,
        rh.sides[0].edge_points + rh.sides[1].edge_points
    );
    // Detected above the noise (background 25, sigma 2), well below the
    // triangles' mid level.
    assert!(
        (report.background - 25.0).abs() <= 1.0,
        "{}",
        report.background
    );
    assert!(
        (35..=60).contains(&report.threshold),
        "{}",
        report.threshold
    );
    // Apex corner of the polygon within 3 px of the tip.
    assert!((rh.corners[0] - hand[0]).norm() < 3.0);
}

#[test]
fn region_of_interest_tracks_and_recovers() {
    let (hand, target) = fixed_scene();
    let mut rng = Rng::new(12);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    let mut ex = TriangleTipExtractor::default();
    let first = ex.extract(&img).expect("first frame");
    assert_eq!(
        ex.last_report().map(|r| r.search_rect),
        Some([0, 0, 768, 576])
    );
    // Same scene again: searched inside the region of interest only.
    let second = ex.extract(&img).expect("second frame");
    let rect = ex.last_report().map(|r| r.search_rect).expect("report");
    assert!(
        rect[2] - rect[0] < 300 && rect[3] - rect[1] < 300,
        "{rect:?}"
    );
    for name in [HAND_TIP, TARGET_TIP] {
        let (a, b) = (
            first.point(name).expect("a"),
            second.point(name).expect("b"),
        );
        assert!((a.position - b.position).norm() < 0.05, "{name}");
    }
    // The triangles jump away: the region of interest fails, the full frame is searched.
    let moved_hand = triangle(Point2::new(600.0, 150.0), 48.0, 55.0, 0.0, 0.0, 0.0, true);
    let moved_target = triangle(Point2::new(120.0, 450.0), 62.0, 66.0, 0.0, 0.0, 0.0, false);
    let img2 = render(
        SIZE,
        &[moved_hand, moved_target],
        &[],
        LEVELS,
        BLUR,
        2.0,
        &mut rng,
    );
    let e = tip_errors(&mut ex, &img2, &moved_hand, &moved_target).expect("recovered");
    assert!(e[0] < 0.2 && e[1] < 0.2, "{e:?}");
}

#[test]
fn unusable_inputs_give_errors() {
    let mut ex = TriangleTipExtractor::default();
    let flat = GrayImage::from_pixel(64, 48, image::Luma([25]));
    assert!(matches!(
        ex.extract(&flat),
        Err(VisionError::NotFound {
            feature: HAND_TIP,
            ..
        })
    ));
    let tiny = GrayImage::new(8, 8);
    assert!(matches!(
        ex.extract(&tiny),
        Err(VisionError::InvalidImage { .. })
    ));
    // Low contrast: two grey levels 10 apart.
    let dull = GrayImage::from_fn(64, 48, |x, _| image::Luma([if x < 30 { 25 } else { 35 }]));
    let err = ex.extract(&dull);
    assert!(
        matches!(&err, Err(VisionError::NotFound { reason, .. }) if reason.contains("contrast")),
        "{err:?}"
    );
    let bad = TriangleTipParams {
        min_area_px: 0.0,
        ..Default::default()
    };
    // Bad parameters never reach an extractor: only checked ones make one.
    let err = bad.check(()).expect_err("min_area_px = 0 is refused");
    assert_eq!(err.key(), "min_area_px");
}

/// An extractor that searches every frame in full (no region of interest),
/// with the given fixed threshold (`None`: Otsu's).
pub(crate) fn full_frame_extractor(fixed_threshold: Option<u8>) -> TriangleTipExtractor {
    TriangleTipExtractor::new(
        TriangleTipParams {
            roi_margin_px: 0.0,
            fixed_threshold,
            ..Default::default()
        }
        .check(())
        .expect("valid parameters"),
    )
}

#[test]
fn a_tip_placed_no_better_than_max_tip_sigma_is_not_found() {
    use crate::{FeatureExtractor, ParamGuard, TriangleTipParams, VisionError};
    let mut rng = Rng::new(3);
    let t_tip = Point2::new(384.0, 400.0);
    let (hand, target) = (
        random_hand(&mut rng, Point2::new(390.0, 330.0)),
        random_target(&mut rng, t_tip),
    );
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    let strict = |max_tip_sigma_px| {
        TriangleTipExtractor::new(
            TriangleTipParams {
                max_tip_sigma_px,
                ..Default::default()
            }
            .check(())
            .expect("valid"),
        )
    };
    let obs = strict(1.0)
        .extract(&img)
        .expect("found with the default bound");
    let sigma = obs
        .point(HAND_TIP)
        .and_then(|p| p.sigma_px)
        .expect("hand sigma");
    let spread = sigma[0].hypot(sigma[1]);
    match strict(0.5 * spread).extract(&img) {
        Err(VisionError::NotFound { feature, reason }) => {
            assert_eq!(feature, HAND_TIP);
            assert!(reason.contains("not localised"), "{reason}");
        }
        other => panic!("a bound under the tip's own sigma refuses it: {other:?}"),
    }
}
