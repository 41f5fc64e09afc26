//! Scene distributions (`[rig.vary]`): each trial's set-up drawn from the
//! config's ranges, the same for a seed, recorded in the trial record; and
//! configs without the table see exactly the scenes they saw before.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use uvs_experiments::config::{self, DEFAULT_CONFIG, ExperimentConfig, RigConfig};
use uvs_experiments::registry::Registry;
use uvs_experiments::trial::{self, sim_rig, trial_seed};
use uvs_rigs::{ParamGuard, SimRig};

fn scene_variety() -> ExperimentConfig {
    let text = include_str!("../../experiments/configs/scene-variety.toml");
    config::load(text, "scene-variety.toml", &[]).expect("shipped config loads")
}

#[test]
fn trials_record_their_draws_and_a_seed_fixes_them() {
    let c = scene_variety();
    let registry = Registry::builtin();
    let group = &c.groups[0];
    let a = trial::run(&registry, &c, group, 3);
    let b = trial::run(&registry, &c, group, 3);
    assert_eq!(a.scene.len(), 13, "{:?}", a.scene);
    assert_eq!(a.scene, b.scene);
    assert_eq!(a.outcome, b.outcome);
    assert_eq!(a.final_error_mm.to_bits(), b.final_error_mm.to_bits());
    let other = trial::run(&registry, &c, group, 4);
    assert_ne!(a.scene, other.scene, "each trial draws its own set-up");
    let e = a.scene["elevation_deg"];
    assert!((20.0..=50.0).contains(&e), "{e}");
}

#[test]
fn the_rig_draws_the_same_set_up_as_the_trial_records() {
    let c = scene_variety();
    let RigConfig::Sim(sim) = &c.rig else {
        panic!("a sim rig")
    };
    let mut compared = 0;
    for t in 0..10 {
        let seed = trial_seed(c.seed, t);
        let (drawn_config, drawn) = sim.draw_varied(&mut ChaCha8Rng::seed_from_u64(seed));
        let direct = SimRig::new(
            sim.clone().check(()).expect("a valid config"),
            &mut ChaCha8Rng::seed_from_u64(seed),
            0,
        );
        if let (Ok(direct), Ok(via_trial)) = (direct, sim_rig(&c, t)) {
            assert_eq!(direct.cameras(), via_trial.cameras());
            assert_eq!(direct.config(), &drawn_config);
            assert_eq!(direct.config().cameras.roll_deg, drawn["roll_deg"]);
            compared += 1;
        }
    }
    assert!(compared > 0, "no trial of ten could be set up");
}

#[test]
fn without_the_table_the_scene_is_the_one_before() {
    let c = config::load(DEFAULT_CONFIG, "default", &[]).expect("loads");
    let RigConfig::Sim(sim) = &c.rig else {
        panic!("a sim rig")
    };
    assert!(sim.vary.is_none());
    let registry = Registry::builtin();
    let record = trial::run(&registry, &c, &c.groups[0], 0);
    assert!(record.scene.is_empty());
    let json = serde_json::to_string(&record).expect("JSON");
    assert!(!json.contains("\"scene\""), "no new field in old records");
    // The rig's own path (no draw at all) gives the trial's cameras.
    let seed = trial_seed(c.seed, 0);
    let direct = SimRig::new(
        sim.clone().check(()).expect("a valid config"),
        &mut ChaCha8Rng::seed_from_u64(seed),
        0,
    )
    .expect("set-up");
    let via_trial = sim_rig(&c, 0).expect("set-up");
    assert_eq!(direct.cameras(), via_trial.cameras());
}
