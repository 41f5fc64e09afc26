//! `uvs frames`: the exported PNGs are the frames a trial sees, and the
//! truth beside them is in the same pixel convention as uvs's vision.

use uvs_experiments::config::{self, DEFAULT_CONFIG, DEFAULT_CONFIG_NAME};
use uvs_experiments::frames::{Tips, export, export_trial};
use uvs_experiments::registry::Registry;
use uvs_vision::{FeatureExtractor, HAND_TIP, TARGET_TIP, TriangleTipExtractor};

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-frames-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Distance from a found tip to the true one.
fn miss(found: [f64; 2], truth: Option<[f64; 2]>) -> f64 {
    let t = truth.expect("the point is in front of the camera");
    (found[0] - t[0]).hypot(found[1] - t[1])
}

#[test]
fn exported_set_ups_carry_their_truth_in_the_vision_convention() {
    let cfg = config::load(DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, &[]).expect("default config");
    let out = temp("setups");
    let done = export(&cfg, 3, &out).expect("export");
    assert_eq!(done.records.len() + done.skipped.len(), 3);
    assert!(!done.records.is_empty());
    let listed: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("frames.json")).expect("json"))
            .expect("valid json");
    assert_eq!(listed.len(), done.records.len());
    for r in &done.records {
        for (name, truth) in r.images.iter().zip([&r.left, &r.right]) {
            let image = image::open(out.join(name)).expect("png").to_luma8();
            assert_eq!(image.dimensions(), (768, 576));
            let obs = TriangleTipExtractor::default()
                .extract(&image)
                .expect("the default scene's tips are found");
            let tip = |n| {
                obs.point(n)
                    .map(|p| [p.position.x, p.position.y])
                    .expect("tip")
            };
            let Tips { hand, target } = truth;
            assert!(miss(tip(HAND_TIP), *hand) < 0.5, "{name}: hand");
            assert!(miss(tip(TARGET_TIP), *target) < 0.5, "{name}: target");
        }
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_trial_exports_every_capture_with_what_was_found() {
    let cfg = config::load(DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, &["trials=1".into()])
        .expect("default config");
    let out = temp("trial");
    let (steps, outcome) = export_trial(&Registry::builtin(), &cfg, 0, 0, &out).expect("export");
    assert!(outcome.starts_with("Converged"), "{outcome}");
    // The probes and the servo moves, each captured: more than 3 probes.
    assert!(steps.len() > 4, "{} captures", steps.len());
    for s in &steps {
        for name in &s.images {
            assert!(out.join(name).is_file(), "{name}");
        }
        let found = s.found_left.as_ref().expect("found in the default scene");
        assert!(miss(found.hand.expect("hand"), s.left.hand) < 0.5);
    }
    assert!(out.join("steps.json").is_file());
    let err = export_trial(&Registry::builtin(), &cfg, 5, 0, &out).expect_err("no group 5");
    assert!(err.to_string().contains("group 5 does not exist"), "{err}");
    std::fs::remove_dir_all(&out).ok();
}

/// Issue 19's clutter criterion on the clutter config's hardest cells, a
/// bright band through the view among 8 distractors, on the plain and the
/// textured table: uvs's vision on the first frames of 100 set-ups each
/// (`uvs frames`, then `uvs vision`) finds both tips in at least 97 % of
/// the images, and the tips it finds are 0.15 px RMS from the truth. A
/// tip the band runs along, or a distractor touches, is refitted to its
/// clean stretch or refused; before that, such tips were read 1-12 px off.
#[test]
fn clutter_frames_are_read_to_a_tenth_of_a_pixel() {
    let text = include_str!("../../experiments/configs/clutter.toml");
    for table in ["plain", "texture"] {
        let sets = [
            "sweep={}".to_string(),
            format!("rig.render.background.kind=\"{table}\""),
            "rig.render.background.distractors=8".to_string(),
            "rig.render.background.bright_edge=true".to_string(),
        ];
        let cfg = config::load(text, "clutter.toml", &sets).expect("clutter config");
        let out = temp(&format!("clutter-{table}"));
        export(&cfg, 100, &out).expect("export");
        let scored = uvs_experiments::score::score(&cfg, &out, 1).expect("score");
        let s = &scored.summary;
        let found = s.both_found as f64 / s.images as f64;
        assert!(
            found >= 0.97,
            "{table}: both tips in {found:.3} of {} images",
            s.images
        );
        assert!(
            s.tip_rms_px <= 0.15,
            "{table}: tip RMS {:.3} px",
            s.tip_rms_px
        );
        std::fs::remove_dir_all(&out).ok();
    }
}
