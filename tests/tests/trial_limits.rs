//! A trial that reaches its cap on decisions or wall time ends as `capped`,
//! keeping what it measured until then.

use uvs_experiments::config::{self, DEFAULT_CONFIG};
use uvs_experiments::registry::Registry;
use uvs_experiments::sweep;
use uvs_experiments::tasks::Outcome;

fn run(overrides: &[&str]) -> Vec<uvs_experiments::trial::TrialRecord> {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let config = config::load(DEFAULT_CONFIG, "default.toml", &overrides).expect("valid");
    sweep::run(&Registry::builtin(), &config, false)
}

#[test]
fn a_trial_that_reaches_its_decision_cap_ends_capped_with_its_moves_kept() {
    // Five captures: the start and a probe or two (each read twice); the
    // paper's task needs more.
    for r in run(&["trials=2", "limits.max_decisions=5"]) {
        assert_eq!(r.outcome, Outcome::Capped, "{}", r.detail);
        assert!(
            r.detail.contains("limits.max_decisions = 5"),
            "{}",
            r.detail
        );
        let made = r.probe_moves + r.moves;
        assert!((1..5).contains(&made), "{made} moves");
        assert_eq!(
            r.error_mm.len(),
            1 + made,
            "the error after every move made"
        );
        assert!(!r.success);
    }
    // Uncapped, the same trials converge.
    for r in run(&["trials=2"]) {
        assert_eq!(r.outcome, Outcome::Converged, "{}", r.detail);
    }
}

#[test]
fn a_trial_past_its_wall_time_ends_capped() {
    for r in run(&["trials=1", "limits.max_seconds=1e-9"]) {
        assert_eq!(r.outcome, Outcome::Capped, "{}", r.detail);
        assert!(r.detail.contains("limits.max_seconds"), "{}", r.detail);
    }
}

#[test]
fn a_cap_that_allows_nothing_is_refused_with_its_key() {
    for (set, key) in [
        ("limits.max_decisions=0", "limits.max_decisions"),
        ("limits.max_seconds=-1", "limits.max_seconds"),
        ("limits.max_seconds=nan", "limits.max_seconds"),
    ] {
        let err = config::load(DEFAULT_CONFIG, "default.toml", &[set.into()])
            .expect_err(set)
            .to_string();
        assert!(err.contains(key), "{set}: {err}");
    }
}
