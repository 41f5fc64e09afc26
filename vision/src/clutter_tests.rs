//! Triangles among clutter: a textured table, a bright band through the
//! view, and distractor shapes (discs, bars, squares, pentagons, hexagons)
//! of other greys, apart from the triangles or behind them. The triangles
//! stand in front of everything (painted last).

use crate::accuracy_tests::{Stats, full_frame_extractor, tip_errors};
use crate::scale_tests::{bar, pair, regular};
use crate::synth::{Face, Rng, Tri, ValueNoise, render_faces_on};
use nalgebra::Point2;

const SIZE: (u32, u32) = (768, 576);
const BACKGROUND: f64 = 40.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Table {
    Plain,
    Texture,
    Band,
}

/// A random distractor about `size` px across at `c`.
fn distractor(rng: &mut Rng, c: Point2<f64>, size: f64, grey: f64) -> Face {
    let turn = rng.uniform(0.0, std::f64::consts::TAU);
    let r = 0.5 * size;
    let corners = match (rng.uniform(0.0, 5.0)) as usize {
        0 => regular(c, r, r, 40, turn),
        1 => bar(c, turn, 1.2 * r, 0.3 * r),
        2 => regular(c, r, r, 4, turn),
        3 => regular(c, r, r, 5, turn),
        _ => regular(c, r, r, 6, turn),
    };
    Face { corners, grey }
}

/// The distance from `q` to triangle `t` (0 inside).
fn distance_to(t: &Tri, q: Point2<f64>) -> f64 {
    (0..3)
        .map(|k| {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let ab = b - a;
            let s = ((q - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            (a + ab * s - q).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// One scene: the pair, `n` distractors and, with `behind`, one more
/// behind each triangle's base; and the image.
fn scene(rng: &mut Rng, table: Table, n: usize, behind: bool) -> (Tri, Tri, image::GrayImage) {
    let side = rng.uniform(40.0, 140.0);
    let roll = rng.uniform(-15.0, 15.0);
    let (hand, target) = pair(rng, side, roll);
    let white = rng.uniform(190.0, 235.0);
    let mut faces = Vec::new();
    let mut tries = 0;
    while faces.len() < n && tries < 1000 {
        tries += 1;
        let size = rng.uniform(15.0, 70.0);
        let c = Point2::new(
            rng.uniform(0.0, f64::from(SIZE.0)),
            rng.uniform(0.0, f64::from(SIZE.1)),
        );
        // Apart: the whole shape at least 4 px from either triangle.
        if [&hand, &target]
            .iter()
            .any(|t| distance_to(t, c) < 0.75 * size + 4.0)
        {
            continue;
        }
        let grey = rng.uniform(90.0, 235.0);
        faces.push(distractor(rng, c, size, grey));
    }
    if behind {
        for t in [&hand, &target] {
            // Centred on the base's midpoint, dimmer than the triangle.
            let base = Point2::from((t[1].coords + t[2].coords) / 2.0);
            let size = rng.uniform(0.3, 0.6) * side;
            let grey = rng.uniform(90.0, white - 60.0);
            faces.push(distractor(rng, base, size, grey));
        }
    }
    if table == Table::Band {
        // A band 12-30 px wide across the whole view, anywhere: behind the
        // triangles too, then dimmer than them.
        let y = rng.uniform(40.0, 536.0);
        let (a, b) = (
            Point2::new(-10.0, y),
            Point2::new(778.0, y + rng.uniform(-40.0, 40.0)),
        );
        let along = b - a;
        let corners = bar(
            Point2::from((a.coords + b.coords) / 2.0),
            along.y.atan2(along.x),
            along.norm() / 2.0,
            rng.uniform(6.0, 15.0),
        );
        let grey = rng.uniform(120.0, white - 50.0);
        faces.insert(0, Face { corners, grey });
    }
    for t in [&hand, &target] {
        faces.push(Face {
            corners: t.to_vec(),
            grey: white,
        });
    }
    let texture = ValueNoise::new(SIZE, rng.uniform(16.0, 40.0), 30.0, rng);
    let bg = move |x: f64, y: f64| match table {
        Table::Texture => BACKGROUND + 30.0 + texture.at(x, y),
        _ => BACKGROUND,
    };
    let blur = rng.uniform(0.6, 1.5);
    let noise = rng.uniform(1.5, 4.0);
    let img = render_faces_on(SIZE, &faces, &bg, blur, noise, rng);
    (hand, target, img)
}

#[test]
fn triangles_among_clutter_are_found_and_accurate() {
    let mut rng = Rng::new(4242);
    let mut ex = full_frame_extractor(None);
    let mut report = Vec::new();
    let mut all = Stats::new();
    let (mut frames, mut lost) = (0, Vec::new());
    for table in [Table::Plain, Table::Texture, Table::Band] {
        for n in [0, 3, 8] {
            for behind in [false, true] {
                let mut stats = Stats::new();
                let mut missed = 0;
                for _ in 0..6 {
                    let (hand, target, img) = scene(&mut rng, table, n, behind);
                    frames += 1;
                    match tip_errors(&mut ex, &img, &hand, &target) {
                        Ok(e) => stats.errors.extend(e),
                        Err(e) => {
                            missed += 1;
                            lost.push(format!("{table:?} {n} behind {behind}: {e}"));
                        }
                    }
                }
                report.push(format!(
                    "{table:?}, {n} distractors, behind {behind}: {missed} of 6 lost, rms {:.3} px",
                    stats.rms()
                ));
                all.errors.extend(stats.errors);
            }
        }
    }
    eprintln!("{}", report.join("\n"));
    eprintln!("{lost:#?}");
    eprintln!(
        "all: rms {:.3} px over {} tips",
        all.rms(),
        all.errors.len()
    );
    assert!(
        lost.len() * 100 <= 3 * frames,
        "{} of {frames} lost: {lost:#?}",
        lost.len()
    );
    assert!(all.rms() <= 0.15, "rms {}", all.rms());
}

#[test]
fn of_two_similar_triangles_the_one_where_the_hand_was_is_taken() {
    use crate::synth::{render, triangle};
    use crate::{FeatureExtractor, HAND_TIP};
    let mut rng = Rng::new(5);
    // Two upright hands mirrored about the target's axis: every cue of the
    // pair fits both equally.
    let target = triangle(Point2::new(384.0, 360.0), 60.0, 64.0, 0.0, 0.0, 0.0, false);
    let hand_at = |x: f64| triangle(Point2::new(x, 200.0), 48.0, 54.0, 0.0, 0.0, 0.0, true);
    let (hand, other) = (hand_at(384.0 - 120.0), hand_at(384.0 + 120.0));
    let scene =
        |tris: &[Tri], rng: &mut Rng| render(SIZE, tris, &[], (BACKGROUND, 220.0), 0.8, 2.0, rng);
    let mut ex = full_frame_extractor(None);
    let first = ex
        .extract(&scene(&[hand, target], &mut rng))
        .expect("the pair alone");
    let was = first.point(HAND_TIP).expect("hand").position;
    assert!((was - hand[0]).norm() < 0.5, "{was}");
    let both = scene(&[hand, target, other], &mut rng);
    let obs = ex.extract(&both).expect("the hand where it was");
    assert!((obs.point(HAND_TIP).expect("hand").position - was).norm() < 0.5);
    // A fresh extractor has nothing to go by: ambiguous.
    let mut fresh = full_frame_extractor(None);
    assert!(matches!(
        fresh.extract(&both),
        Err(crate::VisionError::Ambiguous { .. })
    ));
}
