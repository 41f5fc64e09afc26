//! The adaptive estimators against the fixed three-probe J on the same trials.

mod common;

#[test]
fn adaptive_estimators_end_with_a_better_jacobian_than_the_fixed_one() {
    let s = common::run_shipped("compare-estimators.toml", &["trials=12"]);
    let fixed = &s.groups[0];
    assert_eq!(fixed.estimator, "three-probe");
    assert!(
        fixed.jacobian_error_last > fixed.jacobian_error_first,
        "the fixed J must go stale as the hand leaves the probe point"
    );
    for g in &s.groups[1..] {
        assert!(
            g.success_rate >= 0.9,
            "{}: success {}",
            g.name,
            g.success_rate
        );
        assert!(
            g.jacobian_error_last < fixed.jacobian_error_last,
            "{}: last J error {} vs fixed {}",
            g.name,
            g.jacobian_error_last,
            fixed.jacobian_error_last
        );
        let paired = g.paired.as_ref().expect("paired with the baseline");
        assert_eq!(paired.trials, 12);
        assert!(paired.jacobian_error_last.median < 0.0, "{}", g.name);
    }
}
