//! A camera knocked out of place mid-trial: the fixed J goes wrong, the
//! adaptive estimators correct it.

use std::path::Path;
use uvs_experiments::config;
use uvs_experiments::registry::Registry;
use uvs_experiments::{summary, sweep};

#[test]
fn adaptive_estimators_recover_from_a_bumped_camera() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/configs/bumped-camera.toml");
    let config = config::load_file(&path, &["trials=12".into()]).expect("shipped config is valid");
    let records = sweep::run(&Registry::builtin(), &config, false);
    let s = summary::summarize(&config, &records);
    eprintln!("{}", summary::table(&s));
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
    let calm = config::load_file(&path, &["trials=12".into(), "rig.bump.after_move=0".into()])
        .expect("valid");
    let calm = summary::summarize(&calm, &sweep::run(&Registry::builtin(), &calm, false));
    assert!(calm.groups[0].jacobian_error_last < 0.5 * fixed.jacobian_error_last);
}
