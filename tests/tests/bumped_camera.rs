//! A camera knocked out of place mid-trial: a J that is never probed again
//! goes wrong and the adaptive estimators correct it; by default the servo
//! loop notices the motion unlike J's prediction and probes again.

mod common;

#[test]
fn adaptive_estimators_recover_from_a_bumped_camera() {
    // Re-probing off: the fixed J stays as the knock left it.
    let s = common::run_shipped("bumped-camera.toml", &["trials=12", "task.max_reprobes=0"]);
    let fixed = &s.groups[0];
    assert_eq!(fixed.estimator, "three-probe");
    for g in &s.groups[1..] {
        assert!(
            g.success_rate >= 0.9,
            "{}: success {}",
            g.name,
            g.success_rate
        );
        assert!(g.success_rate >= fixed.success_rate, "{}", g.name);
        // After the bump the fixed J is far off; the adaptive ones correct it.
        assert!(
            g.jacobian_error_last < 0.8 * fixed.jacobian_error_last,
            "{}: {} vs fixed {}",
            g.name,
            g.jacobian_error_last,
            fixed.jacobian_error_last
        );
    }
    // Without the bump the same trials have a far better fixed J: the bump is what hurts.
    let calm = common::run_shipped(
        "bumped-camera.toml",
        &["trials=12", "rig.bump.after_move=0", "task.max_reprobes=0"],
    );
    assert!(calm.groups[0].jacobian_error_last < 0.5 * fixed.jacobian_error_last);
    // By default the knock is noticed and J probed again: the fixed J ends
    // as good as the adaptive ones, and every group succeeds.
    let noticed = common::run_shipped("bumped-camera.toml", &["trials=12"]);
    let reprobed = &noticed.groups[0];
    assert!(
        reprobed.jacobian_error_last < 0.5 * fixed.jacobian_error_last,
        "probed again: {} vs {}",
        reprobed.jacobian_error_last,
        fixed.jacobian_error_last
    );
    for g in &noticed.groups {
        assert!(
            g.success_rate >= 0.9,
            "{}: success {}",
            g.name,
            g.success_rate
        );
    }
}
