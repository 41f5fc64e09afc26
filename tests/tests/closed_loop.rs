//! The whole loop, pixels in and motor counts out, on the simulated rig.

use nalgebra::{DMatrix, DVector};
use uvs_controllers::Decoupled;
use uvs_estimators::{JacobianEstimator, ThreeProbe, Update};
use uvs_experiments::config::{self, DEFAULT_CONFIG, TaskConfig};
use uvs_experiments::registry::Registry;
use uvs_experiments::tasks::{AlignTriangles, Outcome, ParamGuard};
use uvs_experiments::{summary, sweep, trial};

fn small_config(trials: usize) -> config::ExperimentConfig {
    config::load(DEFAULT_CONFIG, "default", &[format!("trials={trials}")]).expect("built-in config")
}

#[test]
fn the_paper_experiment_converges_within_two_millimetres() {
    let config = small_config(24);
    let records = sweep::run(&Registry::builtin(), &config, false);
    let s = summary::summarize(&config, &records);
    let g = &s.groups[0];
    eprintln!("{}", summary::table(&s));
    assert_eq!(g.trials, 24);
    assert!(g.success_rate >= 0.95, "success rate {}", g.success_rate);
    assert!(
        g.final_error_mm.median < 1.5,
        "median final error {}",
        g.final_error_mm.median
    );
    assert!(
        (5.0..=12.0).contains(&g.moves.median),
        "median moves {}",
        g.moves.median
    );
    assert_eq!(g.probe_moves, 3.0);
    assert_eq!(g.collisions, 0);
    // The recorder saw the hand start ~200 mm away and end near the target.
    for r in &records {
        assert!(
            r.error_mm[0] > 150.0,
            "trial {} started {} mm away",
            r.trial,
            r.error_mm[0]
        );
    }
}

#[test]
fn same_seed_same_summary_for_any_thread_count() {
    let config = small_config(6);
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let records = pool.install(|| sweep::run(&Registry::builtin(), &config, false));
        serde_json::to_string(&summary::summarize(&config, &records)).expect("json")
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
    // A different seed gives different trials.
    let other = config::load(
        DEFAULT_CONFIG,
        "default",
        &["trials=6".into(), "seed=2".into()],
    )
    .expect("config");
    let records = sweep::run(&Registry::builtin(), &other, false);
    assert_ne!(
        one,
        serde_json::to_string(&summary::summarize(&other, &records)).expect("json")
    );
}

/// Three-probe J with one column's sign flipped: the loop must not succeed.
struct FlippedColumn {
    inner: ThreeProbe,
    column: usize,
}

impl JacobianEstimator for FlippedColumn {
    fn name(&self) -> &str {
        "flipped"
    }
    fn initialize(&mut self, mut jacobian: DMatrix<f64>) {
        jacobian.column_mut(self.column).neg_mut();
        self.inner.initialize(jacobian);
    }
    fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
        self.inner.observe(dm, dp)
    }
    fn jacobian(&self) -> Option<&DMatrix<f64>> {
        self.inner.jacobian()
    }
}

#[test]
fn a_wrong_sign_in_the_jacobian_makes_the_trial_fail() {
    let config = small_config(4);
    let TaskConfig::AlignTriangles(params) = &config.task else {
        panic!("paper-triangles is an align-triangles experiment");
    };
    for column in 0..3 {
        for t in 0..4 {
            let task = AlignTriangles::new(
                params.clone().check(3).expect("valid parameters"),
                Box::new(FlippedColumn {
                    inner: ThreeProbe::new(),
                    column,
                }),
                Box::new(Decoupled::default()),
            );
            let r = trial::run_with(&config, "flipped", t, Box::new(task));
            assert!(!r.success, "column {column} flipped, trial {t}: {r:?}");
            assert_ne!(r.outcome, Outcome::Converged, "column {column}, trial {t}");
        }
        // The honest estimator on the same trials succeeds.
        let task = AlignTriangles::new(
            params.clone().check(3).expect("valid parameters"),
            Box::new(ThreeProbe::new()),
            Box::new(Decoupled::default()),
        );
        let r = trial::run_with(&config, "honest", 0, Box::new(task));
        assert!(r.success, "{r:?}");
    }
}
