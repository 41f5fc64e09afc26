//! End-to-end tests of [`TriangleTipExtractor`] on synthetic images.

use crate::synth::{Rng, Tri, render, triangle};
use crate::{
    FeatureExtractor, HAND_TIP, Observation, TARGET_TIP, TriangleTipExtractor, TriangleTipParams,
    VisionError,
};
use image::GrayImage;
use nalgebra::Point2;

const SIZE: (u32, u32) = (768, 576);
const LEVELS: (f64, f64) = (25.0, 230.0);
const BLUR: f64 = 0.7;

fn random_hand(rng: &mut Rng, tip: Point2<f64>) -> Tri {
    let (w, h) = (rng.uniform(35.0, 60.0), rng.uniform(40.0, 65.0));
    let (tilt, skew, slope) = (
        rng.uniform(-25.0, 25.0),
        rng.uniform(-0.12, 0.12),
        rng.uniform(-4.0, 4.0),
    );
    triangle(tip, w, h, tilt, skew, slope, true)
}

fn random_target(rng: &mut Rng, tip: Point2<f64>) -> Tri {
    let (w, h) = (rng.uniform(45.0, 80.0), rng.uniform(50.0, 80.0));
    let (tilt, skew, slope) = (
        rng.uniform(-25.0, 25.0),
        rng.uniform(-0.12, 0.12),
        rng.uniform(-4.0, 4.0),
    );
    triangle(tip, w, h, tilt, skew, slope, false)
}

/// Tip errors (px) of one extraction, or the error.
fn tip_errors(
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

struct Stats {
    errors: Vec<f64>,
}

impl Stats {
    fn new() -> Self {
        Stats { errors: Vec::new() }
    }
    fn rms(&self) -> f64 {
        (self.errors.iter().map(|e| e * e).sum::<f64>() / self.errors.len() as f64).sqrt()
    }
    fn max(&self) -> f64 {
        self.errors.iter().copied().fold(0.0, f64::max)
    }
}

/// `n` random scenes with hand tip at `offset(rng)` from the target tip.
fn run_scenes(
    seed: u64,
    n: usize,
    noise: f64,
    mut offset: impl FnMut(&mut Rng) -> (f64, f64),
) -> Stats {
    let mut rng = Rng::new(seed);
    let mut stats = Stats::new();
    let mut ex = TriangleTipExtractor::new(TriangleTipParams {
        roi_margin_px: 0.0,
        ..Default::default()
    });
    for i in 0..n {
        let t_tip = Point2::new(rng.uniform(250.0, 520.0), rng.uniform(380.0, 440.0));
        let (du, dv) = offset(&mut rng);
        let h_tip = Point2::new(t_tip.x + du, t_tip.y + dv);
        let (hand, target) = (random_hand(&mut rng, h_tip), random_target(&mut rng, t_tip));
        let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, noise, &mut rng);
        match tip_errors(&mut ex, &img, &hand, &target) {
            Ok(e) => stats.errors.extend(e),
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
    assert!(s.rms() < 0.15, "rms {}", s.rms());
    assert!(s.max() < 0.4, "max {}", s.max());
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
    assert!(s.rms() < 0.25, "rms {}", s.rms());
    assert!(s.max() < 0.6, "max {}", s.max());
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
    assert!(s.rms() < 0.15, "rms {}", s.rms());
}

#[test]
fn merged_hourglass_gaps_0_to_2_px() {
    let mut all = Stats::new();
    for gap in [0.0, 1.0, 2.0] {
        let s = run_scenes(10 + gap as u64, 15, 2.0, |r| (r.uniform(-1.0, 1.0), -gap));
        eprintln!("gap {gap} px: rms {:.3} px, max {:.3} px", s.rms(), s.max());
        assert!(s.rms() < 0.25, "gap {gap}: rms {}", s.rms());
        all.errors.extend(s.errors);
    }
    eprintln!(
        "merged gaps 0-2: rms {:.3} px, max {:.3} px over {} tips",
        all.rms(),
        all.max(),
        all.errors.len()
    );
    assert!(all.max() < 0.6, "max {}", all.max());
}

#[test]
fn tips_passing_each_other() {
    // Hand tip 1-3 px below the target tip's level, 0-3 px to the side.
    let mut all = Stats::new();
    for overlap in [1.0, 2.0, 3.0] {
        let s = run_scenes(20 + overlap as u64, 15, 2.0, |r| {
            let side = if r.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            (side * r.uniform(0.0, 3.0), overlap)
        });
        eprintln!(
            "overlap {overlap} px: rms {:.3} px, max {:.3} px",
            s.rms(),
            s.max()
        );
        assert!(s.rms() < 0.25, "overlap {overlap}: rms {}", s.rms());
        all.errors.extend(s.errors);
    }
    eprintln!(
        "passing: rms {:.3} px, max {:.3} px over {} tips",
        all.rms(),
        all.max(),
        all.errors.len()
    );
    assert!(all.max() < 0.6, "max {}", all.max());
}

#[test]
#[ignore]
fn debug_scene() {
    let hand: Tri = [
        Point2::new(187.99662873002217, 413.1639369473389),
        Point2::new(194.71228029106558, 351.5716263191087),
        Point2::new(223.7285920073215, 372.6228364423005),
    ];
    let target: Tri = [
        Point2::new(330.8771144678881, 414.8203343483203),
        Point2::new(279.86618962504014, 466.91342991697405),
        Point2::new(330.61053544232635, 494.1060118159707),
    ];
    let mut rng = Rng::new(5);
    let img = render(SIZE, &[hand, target], &[], LEVELS, BLUR, 2.0, &mut rng);
    let mut ex = TriangleTipExtractor::new(TriangleTipParams::default());
    let r = ex.extract(&img);
    eprintln!("{r:?}\n{:#?}", ex.last_report());
}
