//! The vision pipeline against the renderer's truth: sub-pixel tips on noisy
//! rendered frames of random trial scenes.

use nalgebra::Point2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use uvs_rigs::{ParamGuard, Rig, SimConfig, SimRig};
use uvs_vision::{FeatureExtractor, HAND_TIP, TARGET_TIP, TriangleTipExtractor};

/// Tip errors (px) over `n` random scenes at the start pose, both cameras, both tips.
fn tip_errors(config: &SimConfig, n: u64) -> Vec<f64> {
    let mut errors = Vec::new();
    for seed in 0..n {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rig = SimRig::new(
            config.clone().check(()).expect("a valid config"),
            &mut rng,
            seed + 1000,
        )
        .expect("scene sets up");
        let frame = rig.capture().expect("sim capture");
        let truth = rig.true_tips_px();
        for (cam, image) in [&frame.left, &frame.right].into_iter().enumerate() {
            let mut extractor = TriangleTipExtractor::default();
            let obs = extractor
                .extract(image)
                .unwrap_or_else(|e| panic!("seed {seed} camera {cam}: {e}"));
            for (k, name) in [HAND_TIP, TARGET_TIP].into_iter().enumerate() {
                let found = obs
                    .point(name)
                    .unwrap_or_else(|| panic!("no {name}"))
                    .position;
                let want: Point2<f64> = truth[cam][k].expect("visible");
                errors.push((found - want).norm());
            }
        }
    }
    errors
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn tips_are_sub_pixel_at_the_default_noise() {
    let errors = tip_errors(&SimConfig::default(), 40);
    let (rms, max) = (rms(&errors), errors.iter().copied().fold(0.0, f64::max));
    eprintln!(
        "default noise: RMS {rms:.3} px, max {max:.3} px over {} tips",
        errors.len()
    );
    assert!(rms < 0.25, "RMS tip error {rms:.3} px");
    assert!(max < 1.0, "worst tip error {max:.3} px");
}

#[test]
fn tips_stay_accurate_with_more_noise_and_distortion() {
    let mut config = SimConfig::default();
    config.render.noise_sigma = 5.0;
    config.cameras.radial_k1 = -0.15;
    let errors = tip_errors(&config, 20);
    let rms = rms(&errors);
    eprintln!(
        "noise 5, k1 -0.15: RMS {rms:.3} px over {} tips",
        errors.len()
    );
    assert!(rms < 0.5, "RMS tip error {rms:.3} px");
}

#[test]
fn touching_tips_are_still_found() {
    // Put the hand's tip onto the target's tip (the end of a converged trial) by
    // rendering scenes with the hand driven down with the true geometry.
    let mut config = SimConfig::default();
    config.scene.start_height_mm = 0.8;
    config.scene.start_jitter_mm = 0.0;
    config.scene.region_size_mm = 0.0;
    let errors = tip_errors(&config, 10);
    let rms = rms(&errors);
    eprintln!("touching tips: RMS {rms:.3} px over {} tips", errors.len());
    assert!(rms < 0.35, "RMS tip error {rms:.3} px");
}
