//! Sweeps over conditions: the cross product of the `[sweep]` lists, every
//! cell running every group on the same trials, one summary group per arm.

use uvs_experiments::config::{self, DEFAULT_CONFIG, ExperimentConfig, RigConfig};
use uvs_experiments::registry::Registry;
use uvs_experiments::trial::TrialRecord;
use uvs_experiments::{summary, sweep};

/// The built-in paper experiment with a Broyden group added and `sweep` as its
/// `[sweep]` table.
fn swept(sweep: &str, overrides: &[&str]) -> ExperimentConfig {
    let text = format!(
        "{DEFAULT_CONFIG}\n[[groups]]\nestimator = {{ kind = \"broyden\" }}\nlaw = {{ kind = \"decoupled\" }}\n\n[sweep]\n{sweep}\n"
    );
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    config::load(&text, "sweep-test.toml", &overrides).expect("a valid sweep")
}

fn sim(config: &ExperimentConfig) -> &uvs_rigs::SimConfig {
    match &config.rig {
        RigConfig::Sim(sim) => sim,
        RigConfig::Rtx(_) => panic!("the test configs use the sim rig"),
    }
}

#[test]
fn a_sweep_expands_to_every_cell_times_every_group() {
    let c = swept(
        "\"rig.render.noise_sigma\" = [0.5, 1, 2]\n\"rig.cameras.jitter_position_mm\" = [20, 50]",
        &[],
    );
    let arms = sweep::arms(&c);
    assert_eq!(arms.len(), 3 * 2 * 2, "6 cells x 2 groups");
    assert_eq!(
        arms[0].name,
        "three-probe+decoupled [rig.cameras.jitter_position_mm=20, rig.render.noise_sigma=0.5]"
    );
    assert_eq!(
        arms[1].name,
        "broyden+decoupled [rig.cameras.jitter_position_mm=20, rig.render.noise_sigma=0.5]"
    );
    assert_eq!(
        arms[11].name,
        "broyden+decoupled [rig.cameras.jitter_position_mm=50, rig.render.noise_sigma=2]"
    );
    let names: std::collections::BTreeSet<&str> = arms.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names.len(), arms.len(), "arm names are unique");
    for (i, arm) in arms.iter().enumerate() {
        assert_eq!((arm.cell, arm.group), (i / 2, i % 2));
        // The cell's values are in its config, and nothing else changed.
        let s = sim(&arm.config);
        assert_eq!(
            toml::Value::Float(s.render.noise_sigma),
            float(&arm.conditions["rig.render.noise_sigma"])
        );
        assert_eq!(
            toml::Value::Float(s.cameras.jitter_position_mm),
            float(&arm.conditions["rig.cameras.jitter_position_mm"])
        );
        assert_eq!(s.render.blur_sigma_px, sim(&c).render.blur_sigma_px);
        assert_eq!(arm.config.groups, c.groups);
        assert_eq!((arm.config.seed, arm.config.trials), (c.seed, c.trials));
        assert!(arm.config.sweep.is_empty());
    }
    // Without a sweep: one arm per group, named as the group, the config itself.
    let plain = config::load(DEFAULT_CONFIG, "d", &[]).expect("valid");
    let arms = sweep::arms(&plain);
    assert_eq!(arms.len(), 1);
    assert_eq!(arms[0].name, "three-probe+decoupled");
    assert!(arms[0].conditions.is_empty());
    assert_eq!(*arms[0].config, plain);
}

fn float(v: &toml::Value) -> toml::Value {
    match v {
        toml::Value::Integer(i) => toml::Value::Float(*i as f64),
        other => other.clone(),
    }
}

fn of<'a>(records: &'a [TrialRecord], name: &str) -> Vec<&'a TrialRecord> {
    records.iter().filter(|r| r.group == name).collect()
}

#[test]
fn cells_run_the_same_trials_and_their_values_reach_the_rig() {
    let c = swept(
        "\"rig.render.noise_sigma\" = [0, 8]",
        &[
            "trials=3",
            "groups=[{ estimator = { kind = \"three-probe\" }, law = { kind = \"decoupled\" } }]",
        ],
    );
    let records = sweep::run(&Registry::builtin(), &c, false);
    assert_eq!(records.len(), 2 * 3);
    let quiet = of(&records, "three-probe+decoupled [rig.render.noise_sigma=0]");
    let noisy = of(&records, "three-probe+decoupled [rig.render.noise_sigma=8]");
    assert_eq!((quiet.len(), noisy.len()), (3, 3));
    for (q, n) in quiet.iter().zip(&noisy) {
        // Paired: the same trial, the same seed, the same start.
        assert_eq!((q.trial, q.seed), (n.trial, n.seed));
        assert_eq!(q.error_mm[0], n.error_mm[0], "same scene at the start");
        // The noise got to the cameras: the trials went differently.
        assert_ne!(q.error_mm, n.error_mm, "trial {}", q.trial);
    }
    // A cell is exactly the experiment `--set` gives, under another name.
    let set = config::load(
        DEFAULT_CONFIG,
        "d",
        &["trials=3".into(), "rig.render.noise_sigma=8".into()],
    )
    .expect("valid");
    let alone = sweep::run(&Registry::builtin(), &set, false);
    for (a, n) in alone.iter().zip(&noisy) {
        let mut renamed = (*n).clone();
        renamed.group = a.group.clone();
        assert_eq!(*a, renamed);
    }
}

#[test]
fn the_summary_has_one_group_per_arm_with_its_conditions() {
    let c = swept("\"rig.render.noise_sigma\" = [1, 3]", &["trials=2"]);
    let records = sweep::run(&Registry::builtin(), &c, false);
    let s = summary::summarize(&c, &records);
    let names: Vec<&str> = s.groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "three-probe+decoupled [rig.render.noise_sigma=1]",
            "broyden+decoupled [rig.render.noise_sigma=1]",
            "three-probe+decoupled [rig.render.noise_sigma=3]",
            "broyden+decoupled [rig.render.noise_sigma=3]",
        ]
    );
    for (i, g) in s.groups.iter().enumerate() {
        assert_eq!(g.trials, 2);
        let noise = if i < 2 { 1 } else { 3 };
        assert_eq!(
            g.conditions["rig.render.noise_sigma"],
            serde_json::json!(noise)
        );
        let own = if i % 2 == 0 {
            "three-probe+decoupled"
        } else {
            "broyden+decoupled"
        };
        assert_eq!(g.group.as_deref(), Some(own));
        // Paired with the first group of the same cell.
        match (&g.paired, i % 2) {
            (None, 0) => {}
            (Some(p), 1) => assert_eq!(p.baseline, names[i - 1]),
            other => panic!("group {i}: {other:?}"),
        }
    }
    let json = serde_json::to_value(&s).expect("json");
    assert_eq!(
        json["sweep"],
        serde_json::json!({ "rig.render.noise_sigma": [1, 3] })
    );
    // Without a sweep the summary has neither `sweep` nor `conditions`.
    let plain = config::load(DEFAULT_CONFIG, "d", &["trials=1".into()]).expect("valid");
    let s = summary::summarize(&plain, &sweep::run(&Registry::builtin(), &plain, false));
    let text = serde_json::to_string(&s).expect("json");
    assert!(
        !text.contains("\"sweep\"") && !text.contains("conditions") && !text.contains("\"group\""),
        "{text}"
    );
}

#[test]
fn shards_and_resumes_split_a_sweep_by_trial() {
    let c = swept("\"rig.render.noise_sigma\" = [1, 3]", &["trials=4"]);
    let all = sweep::jobs(&c, None, &[]);
    assert_eq!(all.len(), 4 * 4, "4 arms x 4 trials");
    let shard: sweep::Shard = "1/2".parse().expect("shard");
    let share = sweep::jobs(&c, Some(shard), &[]);
    assert_eq!(share.len(), 8);
    assert!(
        share.iter().all(|&(_, t)| t % 2 == 1),
        "every arm of a trial together"
    );
    // Records of one arm's trial are skipped when resuming, the rest run.
    let name = &sweep::arms(&c)[3].name;
    let done = TrialRecord::empty(name, 2, 0);
    let rest = sweep::jobs(&c, None, &[done]);
    assert_eq!(rest.len(), 15);
    assert!(!rest.contains(&(3, 2)));
}

#[test]
fn the_summary_sums_the_recoveries_and_averages_the_set_up_redraws() {
    let c = config::load(DEFAULT_CONFIG, "default.toml", &["trials=2".into()]).expect("valid");
    let mut records = sweep::run(&Registry::builtin(), &c, false);
    // Two trials of the one group: as if the first had drawn its layout
    // three times over and recaptured twice, the second once and once.
    for (r, (redraws, recaptured)) in records.iter_mut().zip([(3, 2), (1, 1)]) {
        r.setup_redraws = redraws;
        r.recoveries.insert("recaptured".into(), recaptured);
    }
    let g = &summary::summarize(&c, &records).groups[0];
    assert_eq!(g.trials, 2);
    assert_eq!(g.setup_redraws, 2.0);
    assert_eq!(g.recoveries["recaptured"], 3);
    let table = summary::table(&summary::summarize(&c, &records));
    assert!(table.contains("set-up redraws 2.00 per trial"), "{table}");
}
