//! The paper's experiment over the serial RTX path: the emulated arm on a
//! pseudo-terminal, driven through the OS serial layer, cameras rendered by the
//! simulator where the emulated joints went.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use uvs_experiments::config::{self, ConfigError, RigConfig};
use uvs_experiments::registry::Registry;
use uvs_experiments::tasks::Outcome;
use uvs_experiments::{summary, sweep};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/configs")
}

fn rtx_config() -> PathBuf {
    configs().join("rtx-emulator.toml")
}

#[test]
fn ten_trials_over_the_emulated_serial_line_meet_the_sims_criteria() {
    let config = config::load_file(&rtx_config(), &["trials=10".into()]).expect("config loads");
    assert!(matches!(&config.rig, RigConfig::Rtx(r) if r.is_emulator()));
    let started = Instant::now();
    let records = sweep::run(&Registry::builtin(), &config, false);
    let took = started.elapsed();
    let s = summary::summarize(&config, &records);
    let g = &s.groups[0];
    eprintln!(
        "10 trials over the emulator in {took:.1?}: success {}, error median {:.2} max {:.2} mm, moves median {} max {}, outcomes {:?}",
        g.success_rate,
        g.final_error_mm.median,
        g.final_error_mm.max,
        g.moves.median,
        g.moves.max,
        g.outcomes
    );
    assert_eq!(records.len(), 10);
    assert_eq!(
        g.succeeded,
        10,
        "all 10 within 2 mm: {:?}",
        records
            .iter()
            .map(|r| (&r.outcome, &r.detail))
            .collect::<Vec<_>>()
    );
    assert!(g.final_error_mm.max <= 2.0, "{:?}", g.final_error_mm);
    assert!(
        (5.0..=12.0).contains(&g.moves.median),
        "median moves {}",
        g.moves.median
    );
    assert_eq!(g.probe_moves, 3.0);
    assert_eq!(g.collisions, 0);

    // The same seeds on the simulated rig: the encoders reached every target
    // exactly, so every trial went exactly as in the simulator.
    let sim = config::load_file(
        &configs().join("paper-triangles.toml"),
        &["trials=10".into()],
    )
    .expect("sim config loads");
    let sim_records = sweep::run(&Registry::builtin(), &sim, false);
    for (a, b) in records.iter().zip(&sim_records) {
        assert_eq!(
            (a.trial, &a.outcome, a.moves, a.probe_moves),
            (b.trial, &b.outcome, b.moves, b.probe_moves)
        );
        assert_eq!(a.error_mm, b.error_mm, "trial {}", a.trial);
        assert_eq!(a.final_error_mm, b.final_error_mm, "trial {}", a.trial);
    }
}

#[test]
fn trials_on_a_line_that_garbles_and_drops_replies_go_as_on_a_clean_line() {
    // 2 % of replies garbled and 2 % lost: about 20 faults a trial of ~500
    // frames. The driver sends again what it can repeat; every trial ends as
    // on the clean line, move by move.
    let run = |faults: &[&str]| {
        let mut set = vec!["trials=4".to_string()];
        set.extend(faults.iter().map(|f| f.to_string()));
        let config = config::load_file(&rtx_config(), &set).expect("config loads");
        sweep::run(&Registry::builtin(), &config, false)
    };
    let faulty = run(&[
        "rig.emulator.garble_rate=0.02",
        "rig.emulator.drop_rate=0.02",
    ]);
    let clean = run(&[]);
    for (a, b) in faulty.iter().zip(&clean) {
        assert_eq!(
            (a.trial, &a.outcome, a.moves, a.probe_moves),
            (b.trial, &b.outcome, b.moves, b.probe_moves),
            "{}",
            a.detail
        );
        assert_eq!(a.final_error_mm, b.final_error_mm, "trial {}", a.trial);
        assert_eq!(a.unsafe_moves, b.unsafe_moves, "trial {}", a.trial);
    }
}

#[test]
fn stacking_over_the_emulated_line_builds_the_sims_towers_layout_by_layout() {
    // The gripper goes over the line too: the scene decides where the
    // fingers stop, the emulated gripper goes there, the task reads it back.
    let config = config::load_file(&configs().join("rtx-stacking.toml"), &["trials=10".into()])
        .expect("config loads");
    let records = sweep::run(&Registry::builtin(), &config, false);
    let sim = config::load_file(
        &configs().join("paper-stacking.toml"),
        &[
            "trials=10".into(),
            "groups=[{estimator={kind=\"rls\"},law={kind=\"decoupled\"}}]".into(),
        ],
    )
    .expect("sim config loads");
    let sim_records = sweep::run(&Registry::builtin(), &sim, false);
    assert_eq!(records.len(), 10);
    let towers = records.iter().filter(|r| r.success).count();
    assert!(towers >= 8, "{towers} towers of 10");
    for (a, b) in records.iter().zip(&sim_records) {
        assert_eq!(
            (a.trial, &a.outcome, a.success, a.moves, a.probe_moves),
            (b.trial, &b.outcome, b.success, b.moves, b.probe_moves),
            "{} / {}",
            a.detail,
            b.detail
        );
        assert_eq!(
            a.final_error_mm.to_bits(),
            b.final_error_mm.to_bits(),
            "trial {}",
            a.trial
        );
        assert_eq!(a.moves_per_block, b.moves_per_block, "trial {}", a.trial);
    }
}

#[test]
fn sim_render_with_a_real_device_is_refused_at_load_naming_the_key() {
    let e = config::load_file(&rtx_config(), &["rig.device=/dev/ttyUSB0".into()])
        .expect_err("sim-render needs the emulator");
    let text = std::fs::read_to_string(rtx_config()).expect("config text");
    let line = text
        .lines()
        .position(|l| l.starts_with("cameras ="))
        .map(|i| i + 1)
        .expect("the config sets rig.cameras");
    let ConfigError::Invalid { key, line: at, .. } = &e else {
        panic!("not a value error: {e}");
    };
    assert_eq!(key, "rig.cameras", "{e}");
    assert_eq!(*at, Some(line), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("sim-render") && msg.contains("emulator"),
        "{msg}"
    );
}

#[test]
fn an_interrupt_stops_the_emulated_arm_and_ends_the_trial() {
    // Slow motion (500 counts/s) so the trial is still running when the stop comes.
    let config = config::load_file(
        &rtx_config(),
        &[
            "trials=1".into(),
            "rig.emulator.counts_per_sec_per_speed=5.0".into(),
        ],
    )
    .expect("config loads");
    let RigConfig::Rtx(rtx) = &config.rig else {
        panic!("an rtx rig")
    };
    let interrupt = rtx.interrupt.clone();
    let trigger = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1500));
        interrupt.trigger();
    });
    let started = Instant::now();
    let records = sweep::run(&Registry::builtin(), &config, false);
    let _ = trigger.join();
    let r = &records[0];
    assert_eq!(r.outcome, Outcome::RigFailed, "{}", r.detail);
    assert!(
        r.detail.contains("interrupted") && r.detail.contains("dead stop sent to both IPs"),
        "{}",
        r.detail
    );
    assert!(!r.success);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "the stop took {:?}",
        started.elapsed()
    );

    // Once set, later trials do not start at all.
    let records = sweep::run(&Registry::builtin(), &config, false);
    assert!(
        records[0].detail.contains("before the trial started"),
        "{}",
        records[0].detail
    );
    assert_eq!(records[0].moves + records[0].probe_moves, 0);
}

#[test]
fn without_ground_truth_the_errors_are_nan_and_success_is_the_tasks_own() {
    // Recorded images that show nothing: the emulator moves, the cameras do not
    // render its scene, so there is no truth to score against. The task
    // captures again while nothing is found (a frame may come back), so the
    // three pairs run out.
    let dir = std::env::temp_dir().join(format!("uvs-rtx-seq-{}", std::process::id()));
    for side in ["left", "right"] {
        let d = dir.join(side);
        std::fs::create_dir_all(&d).expect("temp dir");
        for i in 0..3 {
            image::GrayImage::from_pixel(64, 48, image::Luma([120]))
                .save(d.join(format!("{i:03}.png")))
                .expect("png");
        }
    }
    let config = config::load_file(
        &rtx_config(),
        &[
            "trials=1".into(),
            format!(
                "rig.cameras={{ kind = \"image-sequence\", left = {:?}, right = {:?} }}",
                dir.join("left").display().to_string(),
                dir.join("right").display().to_string()
            ),
        ],
    )
    .expect("config loads");
    let records = sweep::run(&Registry::builtin(), &config, false);
    let _ = std::fs::remove_dir_all(&dir);
    let r = &records[0];
    assert_ne!(r.outcome, Outcome::SetupFailed, "{}", r.detail);
    assert_eq!(r.outcome, Outcome::RigFailed, "{}", r.detail);
    assert!(r.detail.contains("all 3 pairs used"), "{}", r.detail);
    assert_eq!(r.recoveries.get("recaptured-missing"), Some(&3));
    assert_eq!(
        r.moves + r.probe_moves,
        0,
        "nothing moved on images without features"
    );
    assert!(r.final_error_mm.is_nan());
    assert!(r.error_mm.is_empty() && r.jacobian_error.is_empty());
    assert!(!r.success, "did not converge");
}
