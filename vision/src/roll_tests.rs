//! End-to-end tests on scenes rolled as by a camera turned about its optical
//! axis: both triangles rotated by the same uniform angle in [-50, 50]
//! degrees about the image centre, each with up to 3 degrees of its own
//! (perspective differences).

use crate::accuracy_tests::{
    BLUR, LEVELS, SIZE, Stats, full_frame_extractor, random_hand, random_target,
};
use crate::synth::{Rng, Tri, render, rotate_about, with_axis_tilt};
use crate::{
    FeatureExtractor, HAND_TIP, TARGET_TIP, TriangleTipExtractor, TriangleTipParams, VisionError,
};
use nalgebra::{Point2, Vector2};
use uvs_params::ParamGuard;

/// Largest roll of the random scenes, degrees.
const MAX_ROLL_DEG: f64 = 50.0;
/// Largest tilt of each triangle on top of the roll, degrees.
const MAX_OWN_TILT_DEG: f64 = 3.0;
/// Clearance of every corner from the image border, px.
const BORDER_PX: f64 = 12.0;
/// A tip this far from the truth comes from a wrong corner or triangle, px.
const MISREAD_PX: f64 = 3.0;

/// How the triangles' shapes are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Shapes {
    /// The generator of the upright tests: hand 35-60 x 40-65 px, target
    /// 45-80 x 50-80 px (apex angles 30-77 degrees), skewed sloping bases.
    Generator,
    /// Isosceles plates with base = height (53 degree apex, as in the rig)
    /// seen obliquely: both sheared alike, the base sloping by up to
    /// 23 degrees (a camera 40 degrees to the side, 30 degrees down).
    Oblique,
}

fn image_centre() -> Point2<f64> {
    Point2::new(f64::from(SIZE.0) / 2.0, f64::from(SIZE.1) / 2.0)
}

fn inside_image(t: &Tri) -> bool {
    let (w, h) = (f64::from(SIZE.0), f64::from(SIZE.1));
    t.iter()
        .all(|p| p.x > BORDER_PX && p.y > BORDER_PX && p.x < w - BORDER_PX && p.y < h - BORDER_PX)
}

/// An oblique plate: isosceles, `width` wide, about as high, pointing down
/// (`down`) or up, sheared by `shear` (vertical offset per px sideways).
fn oblique_plate(rng: &mut Rng, tip: Point2<f64>, width: f64, shear: f64, down: bool) -> Tri {
    let h = width * rng.uniform(0.9, 1.1) * if down { -1.0 } else { 1.0 };
    let corner = |x: f64, y: f64| tip + Vector2::new(x, y + shear * x);
    [tip, corner(-width / 2.0, h), corner(width / 2.0, h)]
}

/// A rolled scene: hand and target (apex first) and the roll (degrees). The
/// upright scene has the target tip below the image centre and the hand tip
/// at `offset` from it; scenes that do not fit in the image are redrawn.
fn rolled_scene(
    rng: &mut Rng,
    shapes: Shapes,
    offset: &mut impl FnMut(&mut Rng) -> (f64, f64),
) -> (Tri, Tri, f64) {
    let c = image_centre();
    loop {
        let roll = rng.uniform(-MAX_ROLL_DEG, MAX_ROLL_DEG);
        let t_tip = c + Vector2::new(rng.uniform(-120.0, 120.0), rng.uniform(50.0, 120.0));
        let (du, dv) = offset(rng);
        let h_tip = t_tip + Vector2::new(du, dv);
        let (hand, target) = match shapes {
            Shapes::Generator => (random_hand(rng, h_tip), random_target(rng, t_tip)),
            Shapes::Oblique => {
                let shear = rng.uniform(-0.42, 0.42);
                let (wh, wt) = (rng.uniform(35.0, 60.0), rng.uniform(45.0, 80.0));
                (
                    oblique_plate(rng, h_tip, wh, shear, true),
                    oblique_plate(rng, t_tip, wt, shear, false),
                )
            }
        };
        let mut own = || rng.uniform(-MAX_OWN_TILT_DEG, MAX_OWN_TILT_DEG);
        let hand = rotate_about(&with_axis_tilt(&hand, own()), c, roll);
        let target = rotate_about(&with_axis_tilt(&target, own()), c, roll);
        if inside_image(&hand) && inside_image(&target) {
            return (hand, target, roll);
        }
    }
}

/// Results of a batch of rolled scenes.
struct Outcome {
    stats: Stats,
    /// Scenes with a misread tip (wrong corner or triangle).
    wrong: Vec<String>,
    /// Scenes that gave an error (e.g. an ambiguous reading).
    failed: Vec<String>,
    n: usize,
}

impl Outcome {
    fn summary(&self, label: &str) -> String {
        format!(
            "{label}: rms {:.3} px, max {:.3} px over {} tips, {} of {} merged, {} misread, {} errors",
            self.stats.rms(),
            self.stats.max(),
            self.stats.errors.len(),
            self.stats.merged,
            self.n,
            self.wrong.len(),
            self.failed.len()
        )
    }
}

/// `n` rolled scenes with the hand tip at `offset(rng)` from the target tip
/// (before the roll), rendered with `noise`.
fn run_rolled(
    seed: u64,
    n: usize,
    noise: f64,
    shapes: Shapes,
    fixed_threshold: Option<u8>,
    mut offset: impl FnMut(&mut Rng) -> (f64, f64),
) -> Outcome {
    let mut rng = Rng::new(seed);
    let mut out = Outcome {
        stats: Stats::new(),
        wrong: Vec::new(),
        failed: Vec::new(),
        n,
    };
    let mut ex = full_frame_extractor(fixed_threshold);
    for i in 0..n {
        let (hand, target, roll) = rolled_scene(&mut rng, shapes, &mut offset);
        let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, noise, &mut rng);
        let what = format!("scene {i} (seed {seed}, roll {roll:.1} deg)");
        // Each scene is another camera at another roll: nothing carries over.
        ex.reset();
        match ex.extract(&img) {
            Ok(obs) => {
                let err = |name: &str, truth: Point2<f64>| {
                    obs.point(name)
                        .map_or(f64::INFINITY, |p| (p.position - truth).norm())
                };
                let e = [err(HAND_TIP, hand[0]), err(TARGET_TIP, target[0])];
                if e.iter().any(|&x| x > MISREAD_PX) {
                    out.wrong.push(format!(
                        "{what}: tip errors {e:?}; hand {hand:?} target {target:?}"
                    ));
                } else {
                    out.stats.errors.extend(e);
                    let merged = ex
                        .last_report()
                        .and_then(|r| r.hand.as_ref())
                        .is_some_and(|h| h.merged);
                    out.stats.merged += usize::from(merged);
                }
            }
            Err(e) => out.failed.push(format!("{what}: {e}")),
        }
    }
    out
}

fn assert_good(o: &Outcome, label: &str, rms: f64, max: f64) {
    eprintln!("{}", o.summary(label));
    assert!(o.wrong.is_empty(), "{label}: {:#?}", o.wrong);
    assert!(o.failed.is_empty(), "{label}: {:#?}", o.failed);
    assert!(o.stats.rms() < rms, "{label}: rms {}", o.stats.rms());
    assert!(o.stats.max() < max, "{label}: max {}", o.stats.max());
}

fn separate(r: &mut Rng) -> (f64, f64) {
    (r.uniform(-150.0, 150.0), -r.uniform(20.0, 250.0))
}

#[test]
fn rolled_separate_at_noise_2() {
    let o = run_rolled(101, 60, 2.0, Shapes::Generator, None, separate);
    assert_good(&o, "rolled separate, noise 2", 0.1, 0.3);
}

#[test]
fn rolled_separate_at_noise_5() {
    let o = run_rolled(102, 30, 5.0, Shapes::Generator, None, separate);
    assert_good(&o, "rolled separate, noise 5", 0.15, 0.5);
}

#[test]
fn rolled_oblique_plates() {
    // Sheared plates: "base shorter than the legs" is unreliable here, the
    // pair cues must carry the reading.
    let mut k = 0;
    let o = run_rolled(103, 40, 2.0, Shapes::Oblique, None, |r| {
        k += 1;
        if k % 2 == 0 {
            separate(r)
        } else {
            (r.uniform(-1.0, 1.0), -r.uniform(0.0, 5.0))
        }
    });
    assert_good(&o, "rolled oblique plates, noise 2", 0.1, 0.3);
}

#[test]
fn rolled_close_tips() {
    let o = run_rolled(104, 40, 2.0, Shapes::Generator, None, |r| {
        (r.uniform(-1.0, 1.0), -r.uniform(0.0, 5.0))
    });
    assert_good(&o, "rolled close tips (gap 0-5 px), noise 2", 0.1, 0.3);
}

#[test]
fn rolled_close_tips_at_noise_5() {
    let o = run_rolled(106, 20, 5.0, Shapes::Generator, None, |r| {
        (r.uniform(-1.0, 1.0), -r.uniform(0.0, 5.0))
    });
    assert_good(&o, "rolled close tips (gap 0-5 px), noise 5", 0.15, 0.5);
}

#[test]
fn rolled_hand_diagonally_near_target() {
    let o = run_rolled(105, 30, 2.0, Shapes::Generator, None, |r| {
        let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        (side * r.uniform(5.0, 100.0), -r.uniform(0.0, 30.0))
    });
    assert_good(&o, "rolled diagonal, noise 2", 0.1, 0.3);
}

#[test]
fn rolled_merged_hourglass() {
    // Lower binarisation levels join the blurred tips into one blob.
    let mut all = Outcome {
        stats: Stats::new(),
        wrong: Vec::new(),
        failed: Vec::new(),
        n: 0,
    };
    for (gap, level) in [(0.0, 60), (1.0, 38), (2.0, 31)] {
        let o = run_rolled(
            110 + gap as u64,
            15,
            2.0,
            Shapes::Generator,
            Some(level),
            |r| (r.uniform(-0.5, 0.5), -gap),
        );
        eprintln!("{}", o.summary(&format!("rolled merged, gap {gap} px")));
        assert!(
            o.stats.merged >= 8,
            "gap {gap}: only {} merged",
            o.stats.merged
        );
        all.stats.errors.extend(o.stats.errors);
        all.stats.merged += o.stats.merged;
        all.wrong.extend(o.wrong);
        all.failed.extend(o.failed);
        all.n += o.n;
    }
    assert_good(&all, "rolled merged, gaps 0-2 px, noise 2", 0.15, 0.4);
    assert!(all.stats.merged >= 35, "only {} merged", all.stats.merged);
}

#[test]
fn rolled_tips_passing_each_other() {
    let o = run_rolled(120, 30, 2.0, Shapes::Generator, None, |r| {
        let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        (side * r.uniform(0.0, 3.0), r.uniform(1.0, 5.0))
    });
    assert_good(&o, "rolled passing (overlap 1-5 px), noise 2", 0.15, 0.4);
    assert!(o.stats.merged >= 15, "only {} merged", o.stats.merged);
}

#[test]
fn rolled_merged_at_noise_5() {
    let o = run_rolled(121, 20, 5.0, Shapes::Generator, None, |r| {
        (r.uniform(-1.0, 1.0), r.uniform(1.0, 2.0))
    });
    assert_good(&o, "rolled merged, noise 5", 0.25, 0.8);
    // Tips 1-2 px apart only merge where noise bridges them at mid level.
    assert!(o.stats.merged >= 5, "only {} merged", o.stats.merged);
}

#[test]
fn hand_level_beside_target_with_a_bumped_camera() {
    // Hand level with the target, 100-150 px to the side, camera rolled by
    // up to 25 deg (a bump). Beyond that, level-beside scenes can look like
    // the pair read the other way round (see `orientation`).
    let mut rng_roll = Rng::new(131);
    let mut ex = full_frame_extractor(None);
    let mut stats = Stats::new();
    let mut wrong = Vec::new();
    let mut rng = Rng::new(130);
    let c = image_centre();
    for i in 0..30 {
        let roll = rng_roll.uniform(-25.0, 25.0);
        let side = if rng.uniform(0.0, 1.0) < 0.5 {
            -1.0
        } else {
            1.0
        };
        let t_tip = c + Vector2::new(-side * rng.uniform(40.0, 80.0), rng.uniform(40.0, 100.0));
        let h_tip = t_tip + Vector2::new(side * rng.uniform(100.0, 150.0), rng.uniform(-10.0, 5.0));
        let own = |r: &mut Rng| r.uniform(-MAX_OWN_TILT_DEG, MAX_OWN_TILT_DEG);
        let hand = random_hand(&mut rng, h_tip);
        let hand = rotate_about(&with_axis_tilt(&hand, own(&mut rng)), c, roll);
        let target = random_target(&mut rng, t_tip);
        let target = rotate_about(&with_axis_tilt(&target, own(&mut rng)), c, roll);
        assert!(inside_image(&hand) && inside_image(&target), "scene {i}");
        let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
        // Each scene is another camera at another roll: nothing carries over.
        ex.reset();
        match crate::accuracy_tests::tip_errors(&mut ex, &img, &hand, &target) {
            Ok(e) if e.iter().all(|&x| x < MISREAD_PX) => stats.errors.extend(e),
            other => wrong.push(format!("scene {i}, roll {roll:.1}: {other:?}")),
        }
    }
    eprintln!(
        "beside, roll up to 25 deg, noise 2: rms {:.3} px, max {:.3} px, {} misread",
        stats.rms(),
        stats.max(),
        wrong.len()
    );
    assert!(wrong.is_empty(), "{wrong:#?}");
    assert!(stats.rms() < 0.1 && stats.max() < 0.3, "{}", stats.rms());
}

/// Narrow triangles (apex about 35 degrees, unmistakable shape), hand above
/// the target, rolled by `roll` degrees.
fn narrow_pair(roll: f64) -> (Tri, Tri) {
    let c = image_centre();
    let hand = [
        Point2::new(380.3, 270.6),
        Point2::new(363.0, 215.0),
        Point2::new(397.0, 216.0),
    ];
    let target = [
        Point2::new(384.7, 300.2),
        Point2::new(364.0, 366.0),
        Point2::new(405.0, 365.0),
    ];
    (rotate_about(&hand, c, roll), rotate_about(&target, c, roll))
}

#[test]
fn too_tilted_triangles_are_not_found_rather_than_misread() {
    let mut rng = Rng::new(140);
    let mut ex = TriangleTipExtractor::default();
    // Read right at 50 deg...
    let (hand, target) = narrow_pair(50.0);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    let e = crate::accuracy_tests::tip_errors(&mut ex, &img, &hand, &target)
        .expect("50 deg is allowed");
    assert!(e[0] < 0.3 && e[1] < 0.3, "{e:?}");
    // ...rejected at 70 deg, where a base corner read as the apex would give
    // a plausible pair pointing the other ways, tilted about 25 deg.
    for roll in [70.0, -70.0] {
        let (hand, target) = narrow_pair(roll);
        let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
        match ex.extract(&img) {
            Err(VisionError::NotFound { feature, reason }) => {
                assert_eq!(feature, HAND_TIP);
                assert!(reason.contains("tilted"), "{reason}");
                assert!(reason.contains("max_axis_tilt_deg"), "{reason}");
            }
            other => panic!("roll {roll}: expected NotFound, got {other:?}"),
        }
        let report = ex.last_report().expect("report");
        assert!(report.hand.is_none() && report.target.is_none());
    }
    // The limit is a parameter: 40 deg rejects the 50 deg scene.
    let mut strict = TriangleTipExtractor::new(
        TriangleTipParams {
            max_axis_tilt_deg: 40.0,
            ..Default::default()
        }
        .check(())
        .expect("valid parameters"),
    );
    let (hand, target) = narrow_pair(-50.0);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    assert!(
        matches!(
            strict.extract(&img),
            Err(VisionError::NotFound {
                feature: HAND_TIP,
                ..
            })
        ),
        "{:?}",
        strict.last_report()
    );
}

#[test]
fn roll_is_reported() {
    let mut rng = Rng::new(150);
    let mut ex = TriangleTipExtractor::default();
    let (hand, target) = narrow_pair(-33.0);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    ex.extract(&img).expect("scene");
    let report = ex.last_report().expect("report");
    // The narrow pair's own axes are within 1 deg of vertical before the roll.
    let roll = report.roll_deg.expect("pair");
    assert!((roll + 33.0).abs() < 2.5, "{roll}");
    let h = report.hand.as_ref().expect("hand");
    assert!((h.tilt_deg + 33.0).abs() < 3.0, "{}", h.tilt_deg);
    assert!(report.orientation_margin.is_some_and(|m| m > 0.5));
}

#[test]
fn doubtful_readings_are_ambiguous() {
    let mut rng = Rng::new(151);
    let (hand, target) = narrow_pair(20.0);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    // Demanding an impossible margin turns the reading into an error...
    let mut ex = TriangleTipExtractor::new(
        TriangleTipParams {
            min_orientation_margin: 1e3,
            ..Default::default()
        }
        .check(())
        .expect("valid parameters"),
    );
    match ex.extract(&img) {
        Err(VisionError::Ambiguous {
            feature, reason, ..
        }) => {
            assert_eq!(feature, HAND_TIP);
            assert!(reason.contains("orientation margin"), "{reason}");
        }
        other => panic!("expected Ambiguous, got {other:?}"),
    }
    // ...with the tips still in the report.
    let report = ex.last_report().expect("report");
    let h = report.hand.as_ref().expect("hand in report");
    assert!((h.tip - hand[0]).norm() < 0.3, "{}", h.tip);
}

/// Survey of the known weak case: hand level beside the target with rolls up
/// to 50 deg, where the two readings of the pair can look alike, for both
/// kinds of shapes. At most 5 % may be misread (measured: 0-2.6 % over 500
/// scenes; `--nocapture` prints the cases).
#[test]
fn survey_level_beside_at_large_roll() {
    for (seed, shapes) in [(160, Shapes::Generator), (161, Shapes::Oblique)] {
        let o = run_rolled(seed, 150, 2.0, shapes, None, |r| {
            let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            (side * r.uniform(100.0, 150.0), r.uniform(-10.0, 5.0))
        });
        eprintln!(
            "{}",
            o.summary(&format!(
                "survey: level beside, roll up to 50 deg, {shapes:?}"
            ))
        );
        for w in o.wrong.iter().chain(&o.failed) {
            eprintln!("  {w}");
        }
        assert!(o.wrong.len() * 20 <= o.n, "more than 5 % misread");
    }
}
