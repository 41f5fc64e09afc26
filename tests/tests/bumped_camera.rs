//! A camera knocked out of place mid-trial: the fixed J goes wrong, the
//! adaptive estimators correct it.

mod common;

#[test]
fn adaptive_estimators_recover_from_a_bumped_camera() {
    let s = common::run_shipped("bumped-camera.toml", &["trials=12"]);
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
        &["trials=12", "rig.bump.after_move=0"],
    );
    assert!(calm.groups[0].jacobian_error_last < 0.5 * fixed.jacobian_error_last);
}
