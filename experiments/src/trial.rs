//! One trial: set up the rig, run capture -> extract -> decide -> move until the
//! task finishes, and record what happened against ground truth.

//!
//! The loop runs on any [`Rig`] ([`TrialRig`] adds what the recorder needs).
//! Ground truth is optional: the simulator and the emulated RTX with rendered
//! cameras have it; a real arm (or any rig whose images are not rendered) has
//! none. Without it, `final_error_mm` is NaN, `error_mm` and `jacobian_error`
//! stay empty, collisions cannot be seen, and `success` is the task's own
//! verdict: the trial converged, i.e. the image error fell below the task's
//! tolerance (`task.tolerance_px`), with no 3-D check.

use crate::config::{ExperimentConfig, GroupConfig, RigConfig, RtxCameras, RtxConfig, RtxHoming};
use crate::registry::{self, ParamGuard, Registry};
use crate::replay::{Action, CaptureEvent, MoveEvent, TrialObserver, TruthSnapshot};
use crate::tasks::{Decision, MoveKind, Outcome, RigState, StereoObservation, Task, TipReading};
use nalgebra::{DMatrix, Point2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Duration;
use uvs_rigs::rtx::{
    CameraSource, DriverConfig, EmulatorConfig, FaultRates, Faults, GripperConfig, Homing,
    HomingPlan, ImageSequence, LinkTiming, RawPipe,
};
use uvs_rigs::sim::SimConfig;
use uvs_rigs::sim::camera::Camera;
use uvs_rigs::sim::faults::FeatureOutlier;
use uvs_rigs::{
    BlockEvent, BlocksTruth, EmulatedRtx, GroundTruth, Rig, RigError, RtxRig, RtxRigConfig, SimRig,
};
use uvs_vision::FeatureExtractor;

/// Everything recorded about one trial (one line of trials.jsonl).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// The group's name.
    pub group: String,
    /// Trial index, 0-based; the same index means the same scene in every group.
    pub trial: usize,
    /// The trial's seed, derived from (master seed, trial).
    pub seed: u64,
    /// How the trial ended.
    pub outcome: Outcome,
    /// Converged within `metrics.success_mm` of the target (without ground
    /// truth: converged, by the task's image tolerance alone).
    pub success: bool,
    /// The task's reason for finishing.
    pub detail: String,
    /// True 3-D distance between hand point and target point at the end, mm
    /// (NaN without ground truth; written as null).
    #[serde(deserialize_with = "null_as_nan")]
    pub final_error_mm: f64,
    /// Image-guided moves after the probes.
    pub moves: usize,
    /// Probe moves.
    pub probe_moves: usize,
    /// True 3-D error after each move, from the start (index 0) on, mm
    /// (empty without ground truth).
    #[serde(deserialize_with = "nulls_as_nan")]
    pub error_mm: Vec<f64>,
    /// Relative error ||J_hat - J||_F / ||J||_F of the estimate each image-guided
    /// move used, against the true local Jacobian where it was used (recorder only).
    #[serde(deserialize_with = "nulls_as_nan")]
    pub jacobian_error: Vec<f64>,
    /// Set-up corrections: cameras re-aimed (and backed off) because their
    /// rough placement did not show the whole workspace; stacking: layouts
    /// redrawn.
    pub setup_redraws: u32,
    /// Steps the law proposed beyond a motor's range or per-move bound (each
    /// was clamped before it was sent; the rig refuses any that is not).
    pub limit_violations: usize,
    /// Stacking: image-guided moves spent on each block (absent for other tasks).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub moves_per_block: Vec<usize>,
    /// Law steps by the status the law gave them (`optimal`, `clamped`,
    /// `relaxed`: the QP dropped a constraint to find a step, `fallback`:
    /// its solver failed and it took its fallback step).
    #[serde(default)]
    pub law_statuses: BTreeMap<String, usize>,
    /// Observed moves by what the estimator did with them (`updated`,
    /// `fixed`, `skipped-small-move`, `rejected-outlier`, `no-estimate`).
    #[serde(default)]
    pub estimator_updates: BTreeMap<String, usize>,
    /// What the task did to keep or get the hand back in view
    /// (`probe-turned`, `probe-stepped-back`, `servo-stepped-back`; absent
    /// when nothing).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub recoveries: BTreeMap<String, usize>,
    /// Moves commanded that nothing justified, by kind: `missing-view` (a
    /// move to a pose not visited before, decided on a capture in which a
    /// view found nothing), `wrong-reading` (the same, on a reading with a
    /// tip farther than `metrics.wrong_reading_px` from the truth: triangle
    /// scenes), `refused` (a command the rig refused as beyond a limit).
    /// A move back to a pose already visited or back along the last move
    /// (a step back, a probe undone) is never unsafe. Absent when none.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub unsafe_moves: BTreeMap<String, usize>,
    /// Images the extractors read, by what came of them: `found-<search>`
    /// (`found-full`, `found-roi`, `found-roi-then-full`: the region of
    /// interest failed and the whole image was searched) or the error's
    /// kind (`not-found`, `ambiguous`, `invalid-image`, `invalid-params`).
    #[serde(default)]
    pub vision: BTreeMap<String, usize>,
    /// The set-up values drawn from `[rig.vary]` for this trial, by key
    /// (`elevation_deg`, `noise_sigma`, ...; absent without the table).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub scene: BTreeMap<String, f64>,
}

/// JSON has no NaN: serde_json writes it as null; read null back as NaN.
fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nulls_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|v| v.unwrap_or(f64::NAN))
        .collect())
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
            moves_per_block: Vec::new(),
            law_statuses: BTreeMap::new(),
            estimator_updates: BTreeMap::new(),
            recoveries: BTreeMap::new(),
            unsafe_moves: BTreeMap::new(),
            vision: BTreeMap::new(),
            scene: BTreeMap::new(),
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

/// Build trial `trial`'s simulated rig (for an `rtx` rig: the scene its
/// emulator and renderer use).
pub fn sim_rig(
    config: &ExperimentConfig,
    trial: usize,
) -> Result<SimRig, uvs_rigs::sim::SetupError> {
    let sim = match &config.rig {
        RigConfig::Sim(sim) => sim,
        RigConfig::Rtx(rtx) => &rtx.sim,
    };
    sim_rig_from(sim, config.seed, trial).1
}

/// Trial `trial`'s rig and the values drawn from `[rig.vary]` for it (kept
/// when set-up fails too: those are the set-ups a user wants to see).
pub(crate) fn sim_rig_from(
    sim: &SimConfig,
    master_seed: u64,
    trial: usize,
) -> (
    BTreeMap<String, f64>,
    Result<SimRig, uvs_rigs::sim::SetupError>,
) {
    let seed = trial_seed(master_seed, trial);
    let mut scene_rng = ChaCha8Rng::seed_from_u64(seed);
    let (sim, drawn) = sim.draw_varied(&mut scene_rng);
    // Drawn inside ranges that were checked at load, against the same limits.
    let sim = sim
        .check(())
        .expect("a rig config drawn from checked ranges is valid");
    let rig = SimRig::new(sim, &mut scene_rng, splitmix(seed ^ 0x0123_4567_89AB_CDEF));
    (drawn, rig)
}

/// What the trial loop needs of a rig beyond [`Rig`]: the recorder's ground
/// truth (if any), the scenario's events, and a stop for Ctrl-C.
pub trait TrialRig: Rig {
    /// The truth about the scene the cameras see, if the rig knows it.
    fn ground_truth(&self) -> Option<&dyn GroundTruth>;
    /// The cameras' true poses (left, right), for recordings, if the rig knows them.
    fn cameras(&self) -> Option<&[Camera; 2]> {
        None
    }
    /// Called after image-guided move number `moves` (1-based): scenario events.
    fn after_servo_move(&mut self, _moves: usize) {}
    /// Stop the robot now (the operator asked); Ok if it is stopped.
    fn stop(&mut self) -> Result<(), RigError> {
        Ok(())
    }
    /// The motors' counts as they are, without an encoder glitch (the
    /// recorder's; real rigs: what the encoders say).
    fn true_positions(&self) -> Vec<i32> {
        self.positions()
    }
    /// An outlier to put into this capture's features (an injected fault,
    /// `rig.faults.feature_outliers`); `None` for real rigs.
    fn feature_outlier(&mut self) -> Option<FeatureOutlier> {
        None
    }
}

impl TrialRig for SimRig {
    fn ground_truth(&self) -> Option<&dyn GroundTruth> {
        Some(self)
    }

    fn cameras(&self) -> Option<&[Camera; 2]> {
        Some(SimRig::cameras(self))
    }

    fn after_servo_move(&mut self, moves: usize) {
        if moves == self.config().bump.after_move {
            let bump = self.config().bump.clone();
            self.bump_camera(&bump);
        }
    }

    fn feature_outlier(&mut self) -> Option<FeatureOutlier> {
        SimRig::feature_outlier(self)
    }

    fn true_positions(&self) -> Vec<i32> {
        SimRig::true_positions(self)
    }
}

impl TrialRig for EmulatedRtx {
    fn ground_truth(&self) -> Option<&dyn GroundTruth> {
        // The simulator's truth is about the rendered scene only.
        if self.renders() { Some(self) } else { None }
    }

    fn cameras(&self) -> Option<&[Camera; 2]> {
        self.renders().then(|| self.sim().cameras())
    }

    fn after_servo_move(&mut self, moves: usize) {
        self.sim_mut().after_servo_move(moves);
    }

    fn feature_outlier(&mut self) -> Option<FeatureOutlier> {
        self.sim_mut().feature_outlier()
    }

    fn true_positions(&self) -> Vec<i32> {
        self.sim().true_positions()
    }

    fn stop(&mut self) -> Result<(), RigError> {
        EmulatedRtx::stop(self)
    }
}

impl TrialRig for RtxRig {
    fn ground_truth(&self) -> Option<&dyn GroundTruth> {
        None
    }

    fn stop(&mut self) -> Result<(), RigError> {
        RtxRig::stop(self)
    }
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
        Err(e) => {
            let seed = trial_seed(config.seed, trial);
            let mut record = TrialRecord::empty(&group.display_name(), trial, seed);
            record.detail = format!("cannot build the group's components: {e}");
            record
        }
    }
}

/// Run one trial with a task built by the caller (e.g. one holding an estimator
/// or law that is not in the registry), recorded under `group`, on the rig
/// `config.rig` names.
pub fn run_with(
    config: &ExperimentConfig,
    group: &str,
    trial: usize,
    task: Box<dyn Task>,
) -> TrialRecord {
    run_with_observer(config, group, trial, task, None)
}

/// [`run_with`], with `observer` (if any) shown every step of the loop; with
/// none, the loop does no extra work. The record does not depend on it.
pub fn run_with_observer(
    config: &ExperimentConfig,
    group: &str,
    trial: usize,
    task: Box<dyn Task>,
    observer: Option<&mut dyn TrialObserver>,
) -> TrialRecord {
    let mut record = TrialRecord::empty(group, trial, trial_seed(config.seed, trial));
    match &config.rig {
        RigConfig::Sim(sim) => match sim_rig_from(sim, config.seed, trial) {
            (drawn, Ok(mut rig)) => {
                record.scene = drawn;
                record.setup_redraws = rig.setup_redraws;
                run_on(config, &mut rig, None, task, &mut record, observer);
            }
            (drawn, Err(e)) => {
                record.scene = drawn;
                record.detail = e.to_string();
            }
        },
        RigConfig::Rtx(rtx) => run_rtx(config, rtx, trial, task, &mut record, observer),
    }
    record
}

/// Build the serial rig for one trial and run it.
fn run_rtx(
    config: &ExperimentConfig,
    rtx: &RtxConfig,
    trial: usize,
    task: Box<dyn Task>,
    record: &mut TrialRecord,
    observer: Option<&mut dyn TrialObserver>,
) {
    if rtx.interrupt.is_set() {
        record.outcome = Outcome::RigFailed;
        record.detail =
            "interrupted by the operator before the trial started; nothing moved".into();
        return;
    }
    let setup = |e: RigError| format!("setting up the RTX rig: {e}");
    let rig_config = rtx_rig_config(rtx);
    let camera = match rtx_camera(&rtx.cameras) {
        Ok(c) => c,
        Err(e) => {
            record.detail = setup(e);
            return;
        }
    };
    let interrupt = Some(&rtx.interrupt);
    if rtx.is_emulator() {
        let (drawn, sim) = sim_rig_from(&rtx.sim, config.seed, trial);
        record.scene = drawn;
        let sim = match sim {
            Ok(sim) => sim,
            Err(e) => {
                record.detail = e.to_string();
                return;
            }
        };
        record.setup_redraws = sim.setup_redraws;
        let e = &rtx.emulator;
        let emulator = EmulatorConfig {
            counts_per_sec_per_speed: e.counts_per_sec_per_speed,
            faults: Faults {
                rates: FaultRates {
                    garble: e.garble_rate,
                    drop: e.drop_rate,
                    busy: e.busy_rate,
                    // The trial's own draws, whatever thread runs it.
                    seed: config.seed ^ (trial as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                },
                ..Faults::default()
            },
            ..EmulatorConfig::default()
        };
        match EmulatedRtx::new(sim, &rig_config, &emulator, camera) {
            Ok(mut rig) => {
                rig.set_interrupt(rtx.interrupt.flag());
                run_on(config, &mut rig, interrupt, task, record, observer);
            }
            Err(e) => record.detail = setup(e),
        }
    } else {
        // Validation refuses sim-render here, so a source is always given.
        let Some(camera) = camera else {
            record.detail = setup(RigError::Device("a real arm needs a camera source".into()));
            return;
        };
        match RtxRig::open(&rtx.device, &rig_config, camera) {
            Ok(mut rig) => {
                rig.set_interrupt(rtx.interrupt.flag());
                run_on(config, &mut rig, interrupt, task, record, observer);
            }
            Err(e) => record.detail = setup(e),
        }
    }
}

/// The rig-level settings of an `rtx` config.
pub fn rtx_rig_config(rtx: &RtxConfig) -> RtxRigConfig {
    RtxRigConfig {
        motors: rtx.motors.clone(),
        arm: rtx.sim.arm.clone(),
        driver: DriverConfig {
            timing: LinkTiming {
                pacing: Duration::from_millis(rtx.link.pacing_ms),
                reply_timeout: Duration::from_millis(rtx.link.reply_timeout_ms),
            },
            move_timeout: Duration::from_secs_f64(rtx.link.move_timeout_s),
            log: rtx.link.log.clone(),
            ..DriverConfig::default()
        },
        speed: rtx.speed,
        define_home: rtx.define_home,
        homing: match rtx.homing {
            RtxHoming::Check => Homing::Check,
            RtxHoming::EndStops => Homing::EndStops(HomingPlan::new(
                &EmulatorConfig {
                    arm: rtx.sim.arm.clone(),
                    ..EmulatorConfig::default()
                }
                .stop_counts(),
            )),
            RtxHoming::Assume => Homing::Assume,
        },
        // A real arm's gripper (the emulated rig's follows its scene).
        gripper: Some(GripperConfig::default()),
        ..RtxRigConfig::default()
    }
}

/// The camera source of an `rtx` config; `None` for sim-render (the rig renders).
fn rtx_camera(cameras: &RtxCameras) -> Result<Option<Box<dyn CameraSource>>, RigError> {
    let shell = |cmd: &str| {
        let mut c = std::process::Command::new("sh");
        c.arg("-c").arg(cmd);
        c
    };
    Ok(match cameras {
        RtxCameras::SimRender => None,
        RtxCameras::ImageSequence { left, right } => {
            Some(Box::new(ImageSequence::open(left, right)?))
        }
        RtxCameras::Pipe {
            left,
            right,
            width,
            height,
        } => Some(Box::new(RawPipe::spawn(
            shell(left),
            shell(right),
            *width,
            *height,
        )?)),
    })
}

/// Run the loop on a set-up rig and score it.
fn run_on<R: TrialRig>(
    config: &ExperimentConfig,
    rig: &mut R,
    interrupt: Option<&crate::config::Interrupt>,
    mut task: Box<dyn Task>,
    record: &mut TrialRecord,
    observer: Option<&mut dyn TrialObserver>,
) {
    let mut extractors = match [0, 1].map(|_| registry::extractor(&config.vision)) {
        [Ok(left), Ok(right)] => [left, right],
        [Err(e), _] | [_, Err(e)] => {
            record.detail = format!("cannot build the feature extractors: {e}");
            return;
        }
    };
    run_loop(
        rig,
        interrupt,
        config,
        task.as_mut(),
        &mut extractors,
        record,
        observer,
    );
    let probe = task.snapshot();
    record.limit_violations = probe.limit_violations;
    record.moves_per_block = probe.moves_per_block;
    let named = |counts: &BTreeMap<&'static str, usize>| {
        counts.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    };
    record.law_statuses = named(&probe.counts.steps);
    record.estimator_updates = named(&probe.counts.updates);
    record.recoveries = named(&probe.counts.recoveries);
    let converged = record.outcome == Outcome::Converged;
    match rig.ground_truth() {
        Some(truth) => match truth.blocks() {
            Some(blocks) => score_blocks(&blocks, record),
            None => {
                record.final_error_mm = distance(truth);
                record.success = converged && record.final_error_mm <= config.metrics.success_mm;
            }
        },
        None => {
            record.final_error_mm = f64::NAN;
            record.success = converged;
        }
    }
}

/// A stacking trial succeeds when every block stands in one tower (ground
/// truth); its final error is the tower's largest offset between blocks. The
/// first thing that went wrong with a block (a missed grasp, a drop, a
/// topple) is what the trial is recorded as, whatever the task noticed later.
fn score_blocks(blocks: &BlocksTruth, record: &mut TrialRecord) {
    let tower = blocks.tallest_stack == blocks.blocks;
    record.success = tower && record.outcome == Outcome::Converged;
    record.final_error_mm = if tower {
        blocks.stack_offset_mm
    } else {
        f64::NAN
    };
    let failure = blocks.events.iter().find_map(|e| match e {
        BlockEvent::MissedGrasp { block, reason } => Some((
            Outcome::MissedGrasp,
            format!("missed grasp of block {block:?}: {reason}"),
        )),
        BlockEvent::Dropped { block, reason } => {
            Some((Outcome::Dropped, format!("dropped block {block}: {reason}")))
        }
        BlockEvent::Toppled { block, reason } => {
            Some((Outcome::Toppled, format!("block {block} toppled: {reason}")))
        }
        _ => None,
    });
    if let Some((outcome, why)) = failure
        && !record.success
        && record.outcome != Outcome::Collided
    {
        record.detail = format!("{why}; the task then: {}", record.detail);
        record.outcome = outcome;
    }
}

fn distance(truth: &dyn GroundTruth) -> f64 {
    (truth.hand_point_mm() - truth.target_point_mm()).norm()
}

/// The control loop. The task only ever sees observations and encoder counts;
/// ground truth goes to the record, never back into the loop. An `interrupt`
/// is checked before every capture, i.e. between moves: once set, the rig is
/// stopped and the trial ends.
fn run_loop<R: TrialRig>(
    rig: &mut R,
    interrupt: Option<&crate::config::Interrupt>,
    config: &ExperimentConfig,
    task: &mut dyn Task,
    extractors: &mut [Box<dyn FeatureExtractor>; 2],
    record: &mut TrialRecord,
    mut observer: Option<&mut dyn TrialObserver>,
) {
    if let Some(truth) = rig.ground_truth() {
        record.error_mm.push(distance(truth));
    }
    // Only an observer costs anything: the truth is read for it alone.
    let snapshot = |rig: &R| {
        rig.ground_truth()
            .map(|t| TruthSnapshot::of(t, rig.cameras()))
    };
    let limits = &config.limits;
    let mut step = 0;
    let started = std::time::Instant::now();
    // The poses the arm has been at (true counts): a move back to one is a
    // retreat, safe whatever the capture showed.
    let mut visited = vec![rig.true_positions()];
    let mut last_delta: Option<Vec<i32>> = None;
    loop {
        let over_time = limits
            .max_seconds
            .filter(|&cap| started.elapsed().as_secs_f64() > cap);
        if step >= limits.max_decisions || over_time.is_some() {
            record.outcome = Outcome::Capped;
            record.detail = match over_time {
                Some(cap) => format!("ran past limits.max_seconds = {cap} s"),
                None => format!("took limits.max_decisions = {step} decisions"),
            };
            if let Err(e) = rig.stop() {
                record.detail.push_str(&format!("; {e}"));
            }
            return;
        }
        if interrupt.is_some_and(crate::config::Interrupt::is_set) {
            record.outcome = Outcome::RigFailed;
            record.detail = match rig.stop() {
                Ok(()) => "interrupted by the operator between moves; arm stopped (dead stop sent to both IPs)".into(),
                Err(e) => format!("interrupted by the operator between moves; {e}"),
            };
            return;
        }
        let frame = match rig.capture() {
            Ok(f) => f,
            Err(e) => {
                record.outcome = Outcome::RigFailed;
                record.detail = e.to_string();
                return;
            }
        };
        let mut observation = StereoObservation {
            left: extractors[0].extract(&frame.left),
            right: extractors[1].extract(&frame.right),
            image_width: frame.left.width(),
            image_height: frame.left.height(),
        };
        if let Some(outlier) = rig.feature_outlier() {
            displace(&mut observation, &outlier);
        }
        for (result, extractor) in [&observation.left, &observation.right]
            .into_iter()
            .zip(extractors.iter())
        {
            *record
                .vision
                .entry(vision_kind(result, extractor.as_ref()))
                .or_default() += 1;
        }
        let positions = rig.positions();
        let decision = task.decide(
            &observation,
            RigState {
                positions: &positions,
                motors: rig.motors(),
                gripper: rig.gripper_counts(),
            },
        );
        if let Some(o) = observer.as_mut() {
            o.on_capture(&CaptureEvent {
                step,
                moves: record.moves,
                probe_moves: record.probe_moves,
                frame: &frame,
                observation: &observation,
                positions: &positions,
                probe: &task.snapshot(),
                decision: &decision,
                truth: snapshot(rig).as_ref(),
            });
        }
        match decision {
            Decision::Recapture => {}
            Decision::Reacquire => extractors.iter_mut().for_each(|e| e.forget()),
            Decision::Finish { outcome, detail } => {
                record.outcome = outcome;
                record.detail = detail;
                return;
            }
            Decision::Grip(command) => {
                if let Err(e) = rig.grip(command) {
                    record.outcome = Outcome::RigFailed;
                    record.detail = e.to_string();
                    return;
                }
                if let Some(o) = observer.as_mut() {
                    o.on_move(&MoveEvent {
                        step,
                        action: Action::Grip(command),
                        moves: record.moves,
                        probe_moves: record.probe_moves,
                        positions: &rig.positions(),
                        truth: snapshot(rig).as_ref(),
                    });
                }
                if let Some(hit) = rig.ground_truth().and_then(GroundTruth::collision) {
                    record.outcome = Outcome::Collided;
                    record.detail = format!("hit the {} ({:.2} mm deep)", hit.with, hit.depth_mm);
                    return;
                }
            }
            Decision::Move { delta, kind } => {
                // The estimate this move is based on, against the truth where it is used.
                let probe = task.snapshot();
                if kind == MoveKind::Servo
                    && let Some(j) = probe.jacobian
                    && let Some(truth) = rig.ground_truth()
                {
                    // The truth in the frame the task forms p in, for the
                    // motors the estimate covers.
                    let image_j = truth.true_image_jacobian();
                    let image_j = match &probe.jacobian_motors {
                        Some(motors) => image_j.select_columns(motors),
                        None => image_j,
                    };
                    let true_j =
                        crate::tasks::upright_picture_jacobian(&image_j, probe.upright_deg);
                    record.jacobian_error.push(relative_error(&j, &true_j));
                }
                let from = rig.true_positions();
                let to: Vec<i32> = from
                    .iter()
                    .zip(&delta)
                    .map(|(c, d)| c.saturating_add(*d))
                    .collect();
                // Back along the last move, or to a pose already visited:
                // a retreat.
                let retreat = visited.contains(&to)
                    || last_delta
                        .as_ref()
                        .is_some_and(|last| last.iter().zip(&delta).all(|(a, b)| *a == -*b));
                if !retreat
                    && let Some(kind) = unjustified(
                        &observation,
                        probe.decided_on.as_ref(),
                        rig.ground_truth().zip(rig.cameras()),
                        config.metrics.wrong_reading_px,
                    )
                {
                    *record.unsafe_moves.entry(kind.into()).or_default() += 1;
                }
                if let Err(e) = rig.move_by(&delta) {
                    if matches!(
                        e,
                        RigError::OutOfRange { .. } | RigError::StepTooLarge { .. }
                    ) {
                        *record.unsafe_moves.entry("refused".into()).or_default() += 1;
                    }
                    record.outcome = Outcome::RigFailed;
                    record.detail = e.to_string();
                    return;
                }
                visited.push(rig.true_positions());
                last_delta = Some(delta.clone());
                match kind {
                    MoveKind::Probe => record.probe_moves += 1,
                    MoveKind::Servo => {
                        record.moves += 1;
                        rig.after_servo_move(record.moves);
                    }
                }
                if let Some(o) = observer.as_mut() {
                    o.on_move(&MoveEvent {
                        step,
                        action: Action::Move {
                            delta: &delta,
                            kind,
                        },
                        moves: record.moves,
                        probe_moves: record.probe_moves,
                        positions: &rig.positions(),
                        truth: snapshot(rig).as_ref(),
                    });
                }
                if let Some(truth) = rig.ground_truth() {
                    record.error_mm.push(distance(truth));
                    if let Some(hit) = truth.collision() {
                        record.outcome = Outcome::Collided;
                        record.detail =
                            format!("hit the {} ({:.2} mm deep)", hit.with, hit.depth_mm);
                        return;
                    }
                }
            }
        }
        step += 1;
    }
}

/// Why a move decided on `observation` is unjustified, if it is: a view
/// found nothing, or (triangle scenes, with the truth) a tip it reports is
/// farther than `wrong_px` from the true one. Where the task says which
/// reading it decided on (`decided_on`: an earlier capture it confirmed,
/// or a mean), that reading's tips are judged instead of the capture's.
fn unjustified(
    observation: &StereoObservation,
    decided_on: Option<&TipReading>,
    truth: Option<(&dyn GroundTruth, &[Camera; 2])>,
    wrong_px: f64,
) -> Option<&'static str> {
    let views = [&observation.left, &observation.right];
    if decided_on.is_none() && views.iter().any(|v| v.is_err()) {
        return Some("missing-view");
    }
    let (truth, cameras) = truth?;
    if truth.blocks().is_some() {
        return None;
    }
    let points = [truth.hand_point_mm(), truth.target_point_mm()];
    // Each view's (hand, target) tips as read, where it found them.
    let read: [[Option<Point2<f64>>; 2]; 2] = match decided_on {
        Some(r) => [0, 1].map(|v| [Some(r.hand[v]), Some(r.target[v])]),
        None => views.map(|view| {
            let found = view.as_ref().ok();
            [uvs_vision::HAND_TIP, uvs_vision::TARGET_TIP]
                .map(|name| found.and_then(|f| f.point(name)).map(|p| p.position))
        }),
    };
    let wrong = read.iter().zip(cameras).any(|(tips, camera)| {
        tips.iter()
            .zip(&points)
            .any(|(seen, point)| match (seen, camera.project(point)) {
                (Some(seen), Some(true_px)) => (seen - true_px).norm() > wrong_px,
                _ => false,
            })
    });
    wrong.then_some("wrong-reading")
}

/// Put an injected outlier into what the vision found: the picked point of
/// the picked view moves by the outlier's offset (a view with nothing found
/// is left as it is).
fn displace(observation: &mut StereoObservation, outlier: &FeatureOutlier) {
    let view = match outlier.view {
        0 => &mut observation.left,
        _ => &mut observation.right,
    };
    if let Ok(found) = view
        && !found.points.is_empty()
    {
        let n = found.points.len();
        let k = ((outlier.pick * n as f64) as usize).min(n - 1);
        let p = &mut found.points[k].position;
        p.x += outlier.offset[0];
        p.y += outlier.offset[1];
    }
}

/// How one extraction went, as counted in [`TrialRecord::vision`].
fn vision_kind(
    result: &Result<uvs_vision::Observation, uvs_vision::VisionError>,
    extractor: &dyn FeatureExtractor,
) -> String {
    match result {
        Ok(_) => match extractor.report().search {
            Some(search) => format!("found-{}", search.as_str()),
            None => "found".into(),
        },
        Err(e) => e.kind().into(),
    }
}

/// The true J in the tasks' picture coordinates p = (x_L, x_R, y_L).
pub fn true_jacobian(truth: &dyn GroundTruth) -> DMatrix<f64> {
    crate::tasks::picture_jacobian(&truth.true_image_jacobian())
}

fn relative_error(estimate: &DMatrix<f64>, truth: &DMatrix<f64>) -> f64 {
    if estimate.shape() != truth.shape() {
        return f64::NAN;
    }
    (estimate - truth).norm() / truth.norm()
}
