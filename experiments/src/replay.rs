//! Watching and replaying trials.
//!
//! A [`TrialObserver`] is handed every step of a trial's loop as it runs: the
//! stereo frame, the features found in it, the task's view (image error, the
//! Jacobian estimate), its decision, and after each move or grip the rig's new
//! state; with a rig that knows its ground truth, also the truth (3-D hand and
//! target points, true Jacobian, camera poses, blocks, the scene objects'
//! outlines). The normal sweep runs with no observer and does no extra work.
//! Nothing an observer sees goes back into the loop, so an observed trial
//! gives the same record as an unobserved one.
//!
//! [`ReplayPlan`] re-runs trial N of a finished run folder from its seed, each
//! group with the config it ran with, and [`differences`] compares the new
//! record with the stored one field by field (`uvs replay DIR --trial N`).

use crate::config::{self, ExperimentConfig, GroupConfig, RigConfig};
use crate::output::{RunDir, RunDirError};
use crate::registry::{self, Registry};
use crate::sweep;
use crate::tasks::{Decision, MoveKind, Outcome, StereoObservation, TaskProbe};
use crate::trial::{self, TrialRecord};
use nalgebra::{DMatrix, Point2, Point3};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use uvs_rigs::sim::camera::Camera;
use uvs_rigs::{BlocksTruth, Collision, GripperCommand, GroundTruth, Outline, StereoFrame};

/// Sees a trial as it runs. Every method does nothing by default: implement
/// the ones you need. Called from the trial's own thread, in loop order.
pub trait TrialObserver {
    /// After the task decided on this capture, before the decision is carried out.
    fn on_capture(&mut self, _event: &CaptureEvent<'_>) {}
    /// After a move or grip was carried out (and, for an image-guided move,
    /// after the scenario's events, e.g. a camera bump), before the trial
    /// checks for collisions.
    fn on_move(&mut self, _event: &MoveEvent<'_>) {}
    /// The trial is over and scored; `record` is what trials.jsonl gets.
    fn on_end(&mut self, _record: &TrialRecord) {}
}

/// One capture of the loop and what the task made of it.
#[derive(Debug)]
pub struct CaptureEvent<'a> {
    /// Capture number in this trial, 0-based.
    pub step: usize,
    /// Image-guided moves done before this capture.
    pub moves: usize,
    /// Probe moves done before this capture.
    pub probe_moves: usize,
    /// Both cameras' images.
    pub frame: &'a StereoFrame,
    /// The features the extractors found in them.
    pub observation: &'a StereoObservation,
    /// Encoder counts of the commanded motors at the capture.
    pub positions: &'a [i32],
    /// The task's view after deciding: image error, Jacobian estimate.
    pub probe: &'a TaskProbe,
    /// What the task decided.
    pub decision: &'a Decision,
    /// The truth at the capture (rigs with ground truth only).
    pub truth: Option<&'a TruthSnapshot>,
}

/// What was carried out after a capture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action<'a> {
    /// A move by these counts.
    Move {
        /// Relative counts per commanded motor.
        delta: &'a [i32],
        /// Probe or image-guided.
        kind: MoveKind,
    },
    /// The gripper was opened or closed.
    Grip(GripperCommand),
}

/// A move or grip that was carried out.
#[derive(Debug)]
pub struct MoveEvent<'a> {
    /// The capture it followed (its [`CaptureEvent::step`]).
    pub step: usize,
    /// What was done.
    pub action: Action<'a>,
    /// Image-guided moves done, this one included.
    pub moves: usize,
    /// Probe moves done, this one included.
    pub probe_moves: usize,
    /// Encoder counts of the commanded motors afterwards.
    pub positions: &'a [i32],
    /// The truth afterwards (rigs with ground truth only).
    pub truth: Option<&'a TruthSnapshot>,
}

/// The ground truth at one instant, for an observer: never seen by the task.
#[derive(Debug, Clone)]
pub struct TruthSnapshot {
    /// The hand's control point, mm.
    pub hand_mm: Point3<f64>,
    /// The target point, mm.
    pub target_mm: Point3<f64>,
    /// The true J of the hand point in picture coordinates p = (x_L, x_R, y_L)
    /// at the current pose (pixels per count).
    pub true_jacobian: DMatrix<f64>,
    /// The cameras' true poses and intrinsics (left, right), if the rig has them.
    pub cameras: Option<[Camera; 2]>,
    /// The first collision so far, if any.
    pub collision: Option<Collision>,
    /// The blocks of a stacking scene, if it has any.
    pub blocks: Option<BlocksTruth>,
    /// The scene's objects, for drawing (empty if the rig does not know them).
    pub outlines: Vec<Outline>,
}

impl TruthSnapshot {
    /// Read the truth now.
    pub fn of(truth: &dyn GroundTruth, cameras: Option<&[Camera; 2]>) -> Self {
        Self {
            hand_mm: truth.hand_point_mm(),
            target_mm: truth.target_point_mm(),
            true_jacobian: crate::trial::true_jacobian(truth),
            cameras: cameras.cloned(),
            collision: truth.collision(),
            blocks: truth.blocks(),
            outlines: truth.outlines(),
        }
    }

    /// The true 3-D hand-to-target distance, mm.
    pub fn error_mm(&self) -> f64 {
        (self.hand_mm - self.target_mm).norm()
    }

    /// Where camera `side` (0 left, 1 right) sees a world point, noise free,
    /// if the cameras are known and the point is in front of it.
    pub fn project(&self, side: usize, point: &Point3<f64>) -> Option<Point2<f64>> {
        self.cameras.as_ref()?.get(side)?.project(point)
    }
}

/// Run trial `trial` of `group` (recorded under `name`) with `observer`
/// watching, and hand it the finished record. A panic becomes a `panicked`
/// record, as in a sweep.
pub fn run_trial(
    registry: &Registry,
    config: &ExperimentConfig,
    group: &GroupConfig,
    name: &str,
    trial: usize,
    mut observer: Option<&mut dyn TrialObserver>,
) -> TrialRecord {
    let seed = trial::trial_seed(config.seed, trial);
    let record = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        match registry::task(registry, config, group) {
            Ok(task) => {
                let watching = observer.as_deref_mut().map(|o| o as &mut dyn TrialObserver);
                trial::run_with_observer(config, name, trial, task, watching)
            }
            Err(e) => {
                let mut record = TrialRecord::empty(name, trial, seed);
                record.detail = format!("cannot build the group's components: {e}");
                record
            }
        }
    }))
    .unwrap_or_else(|payload| {
        // The same record the sweep writes for a panicking trial.
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic with no message".into());
        let mut record = TrialRecord::empty(name, trial, seed);
        record.outcome = Outcome::Panicked;
        record.detail = format!("panicked: {message}");
        record
    });
    if let Some(o) = observer {
        o.on_end(&record);
    }
    record
}

/// Why a trial could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The run folder's config could not be loaded.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// trials.jsonl could not be read.
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    /// The folder has no record of the trial.
    #[error("{file}: no record of trial {trial}{}{}", group.as_ref().map(|g| format!(" of group {g:?}")).unwrap_or_default(), hint)]
    NoRecord {
        /// trials.jsonl.
        file: String,
        /// The trial asked for.
        trial: usize,
        /// The group asked for, if one was.
        group: Option<String>,
        /// What the folder does have.
        hint: String,
    },
    /// A group asked for (or recorded) is not in the config.
    #[error("{file}: no group {group:?} in the config (groups: {known})")]
    NoGroup {
        /// config.toml.
        file: String,
        /// The group.
        group: String,
        /// The config's groups.
        known: String,
    },
    /// The trial ran on a real arm, which cannot be put back where it was.
    #[error(
        "{file}: the run used a real arm (rig.device = {device:?}); only simulated and emulated rigs can be replayed"
    )]
    RealArm {
        /// config.toml.
        file: String,
        /// The device.
        device: String,
    },
}

/// One trial of one group to replay: the stored record and what it ran with.
#[derive(Debug, Clone)]
pub struct ReplayJob {
    /// The record in trials.jsonl.
    pub stored: TrialRecord,
    /// The config the group ran with (its sweep cell's).
    pub config: Arc<ExperimentConfig>,
    /// The group's estimator and law.
    pub group: GroupConfig,
}

impl ReplayJob {
    /// Re-run the trial from its seed, `observer` watching.
    pub fn run(&self, registry: &Registry, observer: Option<&mut dyn TrialObserver>) -> Replayed {
        let replayed = run_trial(
            registry,
            &self.config,
            &self.group,
            &self.stored.group,
            self.stored.trial,
            observer,
        );
        Replayed {
            differences: differences(&self.stored, &replayed),
            stored: self.stored.clone(),
            replayed,
        }
    }
}

/// A replayed trial next to its stored record.
#[derive(Debug, Clone)]
pub struct Replayed {
    /// The record in trials.jsonl.
    pub stored: TrialRecord,
    /// The record the replay gave.
    pub replayed: TrialRecord,
    /// Where they differ (empty: identical).
    pub differences: Vec<Difference>,
}

/// The trials of a run folder to replay.
#[derive(Debug, Clone)]
pub struct ReplayPlan {
    /// The run folder.
    pub dir: PathBuf,
    /// One job per group that has a record of the trial, in trials.jsonl order.
    pub jobs: Vec<ReplayJob>,
}

impl ReplayPlan {
    /// Find trial `trial` in `dir`'s trials.jsonl, of every group or only of
    /// `group`, with the config each group ran with (`dir`/config.toml).
    pub fn load(
        registry: &Registry,
        dir: &Path,
        trial: usize,
        group: Option<&str>,
    ) -> Result<Self, ReplayError> {
        let run = RunDir::open(dir);
        let config_file = run.config_path();
        let file = config_file.display().to_string();
        let config = config::load_file_with(registry, &config_file, &[])?;
        if let RigConfig::Rtx(rtx) = &config.rig
            && !rtx.is_emulator()
        {
            return Err(ReplayError::RealArm {
                file,
                device: rtx.device.clone(),
            });
        }
        let groups = groups(&config);
        let known = || {
            groups
                .iter()
                .map(|(name, _, _)| format!("{name:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        if let Some(name) = group
            && !groups.iter().any(|(n, _, _)| n == name)
        {
            return Err(ReplayError::NoGroup {
                file,
                group: name.to_string(),
                known: known(),
            });
        }
        let records = run.records()?;
        let trials_file = dir.join("trials.jsonl").display().to_string();
        let stored: Vec<TrialRecord> = records
            .iter()
            .filter(|r| r.trial == trial && group.is_none_or(|g| r.group == g))
            .cloned()
            .collect();
        if stored.is_empty() {
            let hint = match records.iter().map(|r| r.trial).max() {
                None => " (it holds no trials)".to_string(),
                Some(last) => format!(" (it holds {} records of trials 0..={last})", records.len()),
            };
            return Err(ReplayError::NoRecord {
                file: trials_file,
                trial,
                group: group.map(str::to_string),
                hint,
            });
        }
        let jobs = stored
            .into_iter()
            .map(|record| {
                let found = groups.iter().find(|(n, _, _)| *n == record.group);
                match found {
                    Some((_, config, g)) => Ok(ReplayJob {
                        config: Arc::clone(config),
                        group: g.clone(),
                        stored: record,
                    }),
                    None => Err(ReplayError::NoGroup {
                        file: file.clone(),
                        group: record.group.clone(),
                        known: known(),
                    }),
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            dir: dir.to_path_buf(),
            jobs,
        })
    }
}

/// The config's arms (a group in a sweep cell) by the name their records
/// carry, each with the config it runs (the cell's) and its group.
fn groups(config: &ExperimentConfig) -> Vec<(String, Arc<ExperimentConfig>, GroupConfig)> {
    sweep::arms(config)
        .into_iter()
        .map(|arm| {
            let group = arm.group_config().clone();
            (arm.name, arm.config, group)
        })
        .collect()
}

/// The first arm's name, its config and its group (what `uvs run --rerun` records).
pub fn first_group(
    config: &ExperimentConfig,
) -> Option<(String, Arc<ExperimentConfig>, GroupConfig)> {
    groups(config).into_iter().next()
}

/// One field where two records differ: a dotted path (array elements as
/// `[i]`), and both values as JSON (`null` for a side that lacks it).
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// The field, e.g. `moves` or `error_mm[3]`.
    pub field: String,
    /// The stored value.
    pub stored: Value,
    /// The replayed value.
    pub replayed: Value,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: stored {}, replayed {}",
            self.field, self.stored, self.replayed
        )
    }
}

/// Where two records differ, field by field, comparing their JSON (as
/// trials.jsonl holds them; NaN is null on both sides). Arrays of different
/// length give a `field.len` difference and the differing common elements.
pub fn differences(stored: &TrialRecord, replayed: &TrialRecord) -> Vec<Difference> {
    let as_json = |r: &TrialRecord| serde_json::to_value(r).unwrap_or(Value::Null);
    let mut out = Vec::new();
    diff_values("", &as_json(stored), &as_json(replayed), &mut out);
    out
}

fn diff_values(path: &str, a: &Value, b: &Value, out: &mut Vec<Difference>) {
    if a == b {
        return;
    }
    let push = |out: &mut Vec<Difference>, field: String, a: &Value, b: &Value| {
        out.push(Difference {
            field,
            stored: a.clone(),
            replayed: b.clone(),
        });
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for k in keys {
                let field = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                diff_values(
                    &field,
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                    out,
                );
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                push(
                    out,
                    format!("{path}.len"),
                    &Value::from(x.len()),
                    &Value::from(y.len()),
                );
            }
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                diff_values(&format!("{path}[{i}]"), u, v, out);
            }
        }
        _ => push(out, path.to_string(), a, b),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_name_fields_and_elements() {
        let a = TrialRecord::empty("g", 2, 7);
        assert!(differences(&a, &a.clone()).is_empty());
        let mut b = a.clone();
        b.moves = 5;
        b.error_mm = vec![1.0, 2.0];
        let mut a2 = a.clone();
        a2.error_mm = vec![1.0, 3.0, 4.0];
        let d = differences(&a2, &b);
        let fields: Vec<&str> = d.iter().map(|d| d.field.as_str()).collect();
        assert_eq!(fields, ["error_mm.len", "error_mm[1]", "moves"]);
        assert_eq!(d[2].to_string(), "moves: stored 0, replayed 5");
    }

    #[test]
    fn nan_equals_nan_as_in_trials_jsonl() {
        let a = TrialRecord::empty("g", 0, 1);
        assert!(a.final_error_mm.is_nan());
        assert!(differences(&a, &a.clone()).is_empty());
    }
}
