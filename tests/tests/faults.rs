//! The paper's triangle task under the simulated rig's injected faults
//! (`[rig.faults]`): what the task does with a reading that is missing or
//! unlike what it expects, and what the recorder counts as unsafe.

use uvs_experiments::config::{self, DEFAULT_CONFIG};
use uvs_experiments::registry::Registry;
use uvs_experiments::sweep;
use uvs_experiments::trial::TrialRecord;

fn run(overrides: &[&str]) -> Vec<TrialRecord> {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let config = config::load(DEFAULT_CONFIG, "default.toml", &overrides).expect("valid");
    sweep::run(&Registry::builtin(), &config, false)
}

/// Every trial within 2 mm, with no unsafe move.
fn succeeded_safely(records: &[TrialRecord]) {
    for r in records {
        assert!(r.success, "trial {}: {:?} {}", r.trial, r.outcome, r.detail);
        assert!(
            r.unsafe_moves.is_empty(),
            "trial {}: {:?}",
            r.trial,
            r.unsafe_moves
        );
    }
}

fn recovered(records: &[TrialRecord], kind: &str) -> usize {
    records.iter().filter_map(|r| r.recoveries.get(kind)).sum()
}

#[test]
fn faults_all_off_leave_every_trial_as_it_was() {
    let plain = run(&["trials=4"]);
    let off = run(&[
        "trials=4",
        "rig.faults.dropped_frames=0.0",
        "rig.faults.feature_outliers.probability=0.0",
        "rig.faults.motor_noise_counts=0.0",
    ]);
    let json = |r: &[TrialRecord]| serde_json::to_string(r).expect("records");
    assert_eq!(json(&plain), json(&off));
}

#[test]
fn dropped_frames_are_captured_again_and_never_moved_on() {
    // A third of the images arrive black.
    let records = run(&["trials=8", "rig.faults.dropped_frames=0.3"]);
    succeeded_safely(&records);
    for r in &records {
        assert_eq!(
            r.recoveries.get("servo-stepped-back"),
            None,
            "trial {}",
            r.trial
        );
    }
    assert!(recovered(&records, "recaptured-missing") > 0);
}

#[test]
fn outlier_readings_are_confirmed_before_they_are_moved_on_or_learnt_from() {
    // Two readings in five have a tip thrown off by about 10 px in one view.
    let faulty = run(&["trials=10", "rig.faults.feature_outliers.probability=0.4"]);
    let succeeded = faulty.iter().filter(|r| r.success).count();
    assert!(succeeded >= 9, "{succeeded} of 10 within 2 mm");
    assert!(recovered(&faulty, "recaptured-unconfirmed") > 0);
    // Outliers large enough to be told from the noise are caught: few of
    // the moves are decided on a reading more than 2 px off.
    let moves: usize = faulty.iter().map(|r| r.moves + r.probe_moves).sum();
    let wrong: usize = faulty
        .iter()
        .filter_map(|r| r.unsafe_moves.get("wrong-reading"))
        .sum();
    assert!(
        wrong * 10 < moves,
        "{wrong} of {moves} moves on a wrong reading"
    );
}

#[test]
fn encoder_glitches_do_not_move_the_arm_off_its_relative_moves() {
    // Three readings in ten have one motor's count 300 off.
    let records = run(&["trials=6", "rig.faults.encoder_glitches=0.3"]);
    succeeded_safely(&records);
}

#[test]
fn a_bad_fault_rate_is_refused_with_its_key() {
    for (set, key) in [
        ("rig.faults.dropped_frames=1.5", "rig.faults.dropped_frames"),
        (
            "rig.faults.lighting_change=1.0",
            "rig.faults.lighting_change",
        ),
        (
            "rig.faults.feature_outliers.alpha=3.0",
            "rig.faults.feature_outliers.alpha",
        ),
        (
            "rig.faults.feature_outliers.model=\"cauchy\"",
            "rig.faults.feature_outliers.model",
        ),
    ] {
        let err = config::load(DEFAULT_CONFIG, "default.toml", &[set.into()])
            .expect_err(set)
            .to_string();
        assert!(err.contains(key) || err.contains("model"), "{set}: {err}");
    }
}

#[test]
fn faulty_trials_of_many_groups_are_the_same_for_any_thread_count() {
    // Several groups and cells share the workers, in whatever order the
    // threads take them; the faults draw from their own generator.
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../experiments/configs/robustness.toml"
    );
    let config = config::load_file(
        std::path::Path::new(path),
        &[
            "trials=4".into(),
            "sweep={ \"rig.faults\" = [{}, { feature_outliers = { probability = 0.4 } }, \
             { motor_noise_counts = 1.0, backlash_counts = 4, dropped_frames = 0.2 }] }"
                .into(),
        ],
    )
    .expect("config loads");
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut records = pool.install(|| sweep::run(&Registry::builtin(), &config, false));
        records.sort_by(|a, b| (&a.group, a.trial).cmp(&(&b.group, b.trial)));
        serde_json::to_string(&records).expect("records")
    };
    let one = run(1);
    assert_eq!(one, run(2));
}
