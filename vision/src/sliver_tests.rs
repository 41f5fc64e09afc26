//! Slivers and triangles blurred wide against their size: the hand's plate
//! seen nearly edge-on by a short lens is a triangle of 15-30 degrees at
//! its apex, 25-50 px on a side, under blur up to sigma 1.8 px. The line fit
//! reads its sides from profiles clear of the other side; there the clean
//! profiles start far from the apex and the other side's blur still pulls
//! them outwards, so the intersection ran out 2-14 px beyond the true tip,
//! or no side had enough clean points. The tip comes from the blurred-wedge
//! model ([`crate::wedge`]) instead.

use crate::accuracy_tests::{Stats, full_frame_extractor, tip_errors};
use crate::scale_tests::isosceles;
use crate::synth::{Rng, render, rotate_about};
use crate::{FeatureExtractor, HAND_TIP};
use nalgebra::{Point2, Vector2};

const SIZE: (u32, u32) = (768, 576);

#[test]
fn sliver_tips_to_tenths_of_a_pixel_with_honest_sigmas() {
    let mut rng = Rng::new(77);
    let mut ex = full_frame_extractor(None);
    let mut stats = Stats::new();
    let mut failures = Vec::new();
    let mut modelled = 0;
    // Squared error over the reported sigma, x and y summed: 2 on average
    // when the sigmas are honest.
    let mut normalised = Vec::new();
    for apex in [15.0, 20.0, 25.0, 30.0] {
        for side in [25.0, 35.0, 50.0] {
            for blur in [0.7, 1.2, 1.8] {
                for noise in [1.0, 3.0, 6.0] {
                    let c = Point2::new(
                        384.0 + rng.uniform(-20.0, 20.0),
                        250.0 + rng.uniform(-20.0, 20.0),
                    );
                    let hand =
                        rotate_about(&isosceles(c, side, apex, true), c, rng.uniform(-15.0, 15.0));
                    let target = isosceles(
                        c + Vector2::new(rng.uniform(-10.0, 10.0), rng.uniform(40.0, 70.0)),
                        rng.uniform(30.0, 50.0),
                        53.0,
                        false,
                    );
                    let contrast = rng.uniform(80.0, 180.0);
                    let img = render(
                        SIZE,
                        &[hand, target],
                        &[],
                        (40.0, 40.0 + contrast),
                        blur,
                        noise,
                        &mut rng,
                    );
                    match ex.extract(&img) {
                        Ok(obs) => {
                            let hand_tip = obs.point(HAND_TIP).expect("hand tip");
                            let d = hand_tip.position - hand[0];
                            stats.errors.push(d.norm());
                            let [sx, sy] = hand_tip.sigma_px.expect("a sigma");
                            normalised.push((d.x / sx).powi(2) + (d.y / sy).powi(2));
                            let report = ex.last_report().and_then(|r| r.hand.as_ref());
                            modelled += usize::from(report.is_some_and(|h| h.model.is_some()));
                        }
                        Err(e) => failures.push(format!(
                            "apex {apex}, side {side}, blur {blur}, noise {noise}: {e}"
                        )),
                    }
                }
            }
        }
    }
    eprintln!(
        "slivers: rms {:.3} px, max {:.3} px over {} tips, {modelled} from the wedge model",
        stats.rms(),
        stats.max(),
        stats.errors.len()
    );
    let mean_normalised = normalised.iter().sum::<f64>() / normalised.len() as f64;
    eprintln!("mean squared error over the reported sigma: {mean_normalised:.2} (2 if honest)");
    // The thinnest, smallest, blurriest sliver (15 degrees, 25 px, sigma
    // 1.8: under 7 px across at its base) may fail the shape test at the
    // highest noise; every other one is found.
    let hard = |f: &String| f.starts_with("apex 15, side 25, blur 1.8");
    assert!(
        failures.iter().filter(|f| !hard(f)).count() == 0,
        "{failures:#?}"
    );
    assert!(failures.len() <= 1, "{failures:#?}");
    // Noise up to 6 grey levels on 80-180 of contrast: a few tenths at worst
    // (the line fit gave 2-14 px here, or nothing).
    assert!(stats.rms() < 0.2, "rms {}", stats.rms());
    assert!(stats.max() < 1.0, "max {}", stats.max());
    assert!(
        (1.0..4.0).contains(&mean_normalised),
        "reported sigmas off: mean squared normalised error {mean_normalised}"
    );
}

#[test]
fn model_fit_agrees_with_the_line_fit_on_a_broad_sharp_triangle() {
    // Where the line fit is sound (53 degrees, 60 px, blur 0.7) the tip is
    // the lines' and the model is not run.
    let mut rng = Rng::new(3);
    let mut ex = full_frame_extractor(None);
    let c = Point2::new(380.3, 200.6);
    let hand = isosceles(c, 60.0, 53.0, true);
    let target = isosceles(c + Vector2::new(4.0, 60.0), 60.0, 53.0, false);
    let img = render(
        SIZE,
        &[hand, target],
        &[],
        (40.0, 200.0),
        0.7,
        2.0,
        &mut rng,
    );
    let [e_hand, e_target] = tip_errors(&mut ex, &img, &hand, &target).expect("both tips found");
    assert!(e_hand < 0.1 && e_target < 0.1, "{e_hand} {e_target}");
    let report = ex.last_report().expect("a report");
    assert!(report.hand.as_ref().expect("hand").model.is_none());
    assert!(report.target.as_ref().expect("target").model.is_none());
}

#[test]
fn a_sliver_tip_over_a_dimmer_disc_is_not_read_from_the_wedge_model() {
    // The hand's sliver comes down with its tip over a grey disc lying on
    // a textured table: around the tip are three grey levels, which the
    // two-level wedge cannot fit, and the texture hides its misfit among
    // the noise; its apex wanders off sideways. The tip is then the line
    // fit's, whose edge points are each found at their own profile's mid
    // level.
    use crate::synth::{Face, ValueNoise, render_faces_on};
    let mut rng = Rng::new(46);
    let mut ex = full_frame_extractor(None);
    let mut worst: f64 = 0.0;
    for (dx, dy) in [(-9.0, 0.0), (9.0, 0.0), (-6.0, -6.0), (6.0, -6.0)] {
        let c = Point2::new(380.4, 250.3);
        let hand = isosceles(c, 45.0, 30.0, true);
        let target = isosceles(c + Vector2::new(2.0, 45.0), 50.0, 53.0, false);
        let disc = Face {
            corners: (0..48)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / 48.0;
                    c + Vector2::new(dx + 18.0 * a.cos(), dy + 7.0 * a.sin())
                })
                .collect(),
            grey: 150.0,
        };
        let plate = |t: [Point2<f64>; 3]| Face {
            corners: t.to_vec(),
            grey: 230.0,
        };
        let faces = [disc, plate(hand), plate(target)];
        let texture = ValueNoise::new(SIZE, 24.0, 30.0, &mut rng);
        let table = |x: f64, y: f64| 45.0 + texture.at(x, y);
        let img = render_faces_on(SIZE, &faces, &table, 1.5, 2.0, &mut rng);
        let obs = ex.extract(&img).expect("both tips");
        let d = (obs.point(HAND_TIP).expect("hand").position - hand[0]).norm();
        worst = worst.max(d);
        let h = ex.last_report().and_then(|r| r.hand.clone()).expect("hand");
        eprintln!(
            "disc at ({dx}, {dy}): error {d:.2}, model {:?} rejected {:?}",
            h.model.map(|m| (m.line_tip, m.rms_grey)),
            h.model_rejected
        );
    }
    assert!(worst < 2.0, "worst hand tip error {worst} px");
}
