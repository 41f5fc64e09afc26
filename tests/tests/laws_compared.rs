//! Servo laws on the same trials: the QP law takes the full safe step.

mod common;

#[test]
fn the_qp_law_needs_far_fewer_moves_without_collisions_or_limit_violations() {
    let s = common::run_shipped("compare-laws.toml", &["trials=10"]);
    let group = |name: &str| {
        s.groups
            .iter()
            .find(|g| g.name == name)
            .unwrap_or_else(|| panic!("no group {name}"))
    };
    let decoupled = group("three-probe+decoupled");
    assert!(
        decoupled.moves.median >= 8.0,
        "the paper's law halves the descent: {}",
        decoupled.moves.median
    );
    for name in ["broyden+qp", "kalman+qp"] {
        let qp = group(name);
        assert!(
            qp.success_rate >= 0.9,
            "{name}: within 1 mm in {}",
            qp.success_rate
        );
        assert!(
            qp.moves.median <= 4.0,
            "{name}: median moves {}",
            qp.moves.median
        );
        assert_eq!(qp.collisions, 0, "{name}");
        assert_eq!(qp.limit_violations, 0, "{name}");
    }
    // The law from its own crate ran, chosen by `law.kind = "trust-region"`.
    let plugin = group("broyden+trust-region");
    assert_eq!(plugin.law, "trust-region");
    assert!(
        plugin.moves.median >= 1.0 && plugin.success_rate >= 0.5,
        "{plugin:?}"
    );
}
