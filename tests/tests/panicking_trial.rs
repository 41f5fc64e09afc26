//! A trial that panics is recorded as failed with its seed; the sweep goes on.

use nalgebra::DVector;
use uvs_controllers::{LawError, LawStep, ServoInput, ServoLaw, StepStatus};
use uvs_experiments::config::{self, DEFAULT_CONFIG};
use uvs_experiments::registry::{NoParams, Registry};
use uvs_experiments::sweep;
use uvs_experiments::tasks::Outcome;

/// A law with a bug: it panics on its third step.
struct Buggy(usize);

impl ServoLaw for Buggy {
    fn name(&self) -> &str {
        "buggy"
    }
    fn step(&mut self, input: &ServoInput<'_>) -> Result<LawStep, LawError> {
        self.0 += 1;
        assert!(self.0 < 3, "buggy law: step {}", self.0);
        Ok(LawStep {
            step: DVector::zeros(input.jacobian.ncols()),
            status: StepStatus::Optimal,
        })
    }
}

#[test]
fn a_panicking_trial_is_recorded_and_the_sweep_goes_on() {
    let mut registry = Registry::builtin();
    registry.add_law("buggy", |_: NoParams, _| Ok(Box::new(Buggy(0))));
    let text = DEFAULT_CONFIG.replace(
        "law = { kind = \"decoupled\", descend_fraction = 0.5 }",
        "law = { kind = \"decoupled\" }\n\n[[groups]]\nestimator = { kind = \"three-probe\" }\nlaw = { kind = \"buggy\" }",
    );
    let config = config::load_with(&registry, &text, "test", &["trials=3".into()]).expect("config");
    let records = sweep::run(&registry, &config, false);
    assert_eq!(records.len(), 6, "every trial of both groups has a record");
    for r in &records {
        if r.group == "three-probe+buggy" {
            assert_eq!(r.outcome, Outcome::Panicked);
            assert!(r.detail.contains("buggy law: step 3"), "{}", r.detail);
            assert_eq!(
                r.seed,
                uvs_experiments::trial::trial_seed(config.seed, r.trial)
            );
            assert!(!r.success);
        } else {
            assert_eq!(
                r.outcome,
                Outcome::Converged,
                "the other group is unaffected"
            );
        }
    }
}
