//! One trial: set up the rig, run capture -> extract -> decide -> move until the
//! task finishes, and record what happened against ground truth.

use crate::config::{ExperimentConfig, GroupConfig, RigConfig};
use crate::registry::{self, Registry};
use crate::tasks::{Decision, MoveKind, Outcome, RigState, StereoObservation, Task};
use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use uvs_rigs::{GroundTruth, Rig, SimRig};
use uvs_vision::FeatureExtractor;

/// Everything recorded about one trial (one line of trials.jsonl).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialRecord {
    /// The group's name.
    pub group: String,
    /// Trial index, 0-based; the same index means the same scene in every group.
    pub trial: usize,
    /// The trial's seed, derived from (master seed, trial).
    pub seed: u64,
    /// How the trial ended.
    pub outcome: Outcome,
    /// Converged within `metrics.success_mm` of the target.
    pub success: bool,
    /// The task's reason for finishing.
    pub detail: String,
    /// True 3-D distance between hand point and target point at the end, mm.
    pub final_error_mm: f64,
    /// Image-guided moves after the probes.
    pub moves: usize,
    /// Probe moves.
    pub probe_moves: usize,
    /// True 3-D error after each move, from the start (index 0) on, mm.
    pub error_mm: Vec<f64>,
    /// Relative error ||J_hat - J||_F / ||J||_F of the estimate each image-guided
    /// move used, against the true local Jacobian where it was used (recorder only).
    pub jacobian_error: Vec<f64>,
    /// Camera placements redrawn at setup because something was out of view.
    pub setup_redraws: u32,
    /// Steps the law proposed beyond a motor's range or per-move bound (each
    /// was clamped before it was sent; the rig refuses any that is not).
    pub limit_violations: usize,
}

impl TrialRecord {
    /// A record of a trial that has not run (yet): set-up failed.
    pub fn empty(group: &str, trial: usize, seed: u64) -> Self {
        Self {
            group: group.to_string(),
            trial,
            seed,
            outcome: Outcome::SetupFailed,
            success: false,
            detail: String::new(),
            final_error_mm: f64::NAN,
            moves: 0,
            probe_moves: 0,
            error_mm: Vec::new(),
            jacobian_error: Vec::new(),
            setup_redraws: 0,
            limit_violations: 0,
        }
    }
}

/// Trial `trial`'s seed: a SplitMix64 mix of the master seed and the index, so
/// a trial's randomness is independent of threads, order and sharding.
pub fn trial_seed(master: u64, trial: usize) -> u64 {
    splitmix(master ^ splitmix(trial as u64 ^ 0x5555_5555_5555_5555))
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Build trial `trial`'s simulated rig.
pub fn sim_rig(
    config: &ExperimentConfig,
    trial: usize,
) -> Result<SimRig, uvs_rigs::sim::SetupError> {
    let seed = trial_seed(config.seed, trial);
    let RigConfig::Sim(sim) = &config.rig;
    let mut scene_rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(
        sim.clone(),
        &mut scene_rng,
        splitmix(seed ^ 0x0123_4567_89AB_CDEF),
    )
}

/// Run one trial of one group, its components built from `registry`.
pub fn run(
    registry: &Registry,
    config: &ExperimentConfig,
    group: &GroupConfig,
    trial: usize,
) -> TrialRecord {
    match registry::task(registry, config, group) {
        Ok(task) => run_with(config, &group.display_name(), trial, task),
        Err((key, message)) => {
            let seed = trial_seed(config.seed, trial);
            let mut record = TrialRecord::empty(&group.display_name(), trial, seed);
            record.detail = format!("cannot build the group's components: {key}: {message}");
            record
        }
    }
}

/// Run one trial with a task built by the caller (e.g. one holding an estimator
/// or law that is not in the registry), recorded under `group`.
pub fn run_with(
    config: &ExperimentConfig,
    group: &str,
    trial: usize,
    mut task: Box<dyn Task>,
) -> TrialRecord {
    let mut record = TrialRecord::empty(group, trial, trial_seed(config.seed, trial));
    let mut rig = match sim_rig(config, trial) {
        Ok(rig) => rig,
        Err(e) => {
            record.detail = e.to_string();
            return record;
        }
    };
    record.setup_redraws = rig.setup_redraws;
    let mut extractors = [
        registry::extractor(&config.vision),
        registry::extractor(&config.vision),
    ];
    run_loop(&mut rig, task.as_mut(), &mut extractors, &mut record);
    record.limit_violations = task.snapshot().limit_violations;
    record.final_error_mm = distance(&rig);
    record.success =
        record.outcome == Outcome::Converged && record.final_error_mm <= config.metrics.success_mm;
    record
}

fn distance(truth: &dyn GroundTruth) -> f64 {
    (truth.hand_point_mm() - truth.target_point_mm()).norm()
}

/// The control loop. The task only ever sees observations and encoder counts;
/// ground truth goes to the record, never back into the loop.
fn run_loop(
    rig: &mut SimRig,
    task: &mut dyn Task,
    extractors: &mut [Box<dyn FeatureExtractor>; 2],
    record: &mut TrialRecord,
) {
    record.error_mm.push(distance(rig));
    let bump = rig.config().bump.clone();
    loop {
        let frame = match rig.capture() {
            Ok(f) => f,
            Err(e) => {
                record.outcome = Outcome::RigFailed;
                record.detail = e.to_string();
                return;
            }
        };
        let observation = StereoObservation {
            left: extractors[0].extract(&frame.left),
            right: extractors[1].extract(&frame.right),
            image_width: frame.left.width(),
            image_height: frame.left.height(),
        };
        let positions = rig.positions();
        let decision = task.decide(
            &observation,
            RigState {
                positions: &positions,
                motors: rig.motors(),
            },
        );
        match decision {
            Decision::Finish { outcome, detail } => {
                record.outcome = outcome;
                record.detail = detail;
                return;
            }
            Decision::Move { delta, kind } => {
                // The estimate this move is based on, against the truth where it is used.
                if kind == MoveKind::Servo
                    && let Some(j) = task.snapshot().jacobian
                {
                    record
                        .jacobian_error
                        .push(relative_error(&j, &rig.true_jacobian()));
                }
                if let Err(e) = rig.move_by(&delta) {
                    record.outcome = Outcome::RigFailed;
                    record.detail = e.to_string();
                    return;
                }
                match kind {
                    MoveKind::Probe => record.probe_moves += 1,
                    MoveKind::Servo => {
                        record.moves += 1;
                        if record.moves == bump.after_move {
                            rig.bump_camera(&bump);
                        }
                    }
                }
                record.error_mm.push(distance(rig));
                if let Some(hit) = rig.collision() {
                    record.outcome = Outcome::Collided;
                    record.detail = format!("hit the {} ({:.2} mm deep)", hit.with, hit.depth_mm);
                    return;
                }
            }
        }
    }
}

fn relative_error(estimate: &DMatrix<f64>, truth: &DMatrix<f64>) -> f64 {
    if estimate.shape() != truth.shape() {
        return f64::NAN;
    }
    (estimate - truth).norm() / truth.norm()
}
