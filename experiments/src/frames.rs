//! `uvs frames`: the first stereo frame of each of N trials' set-ups as PNG
//! files, with the true tip positions beside them in `frames.json`, so any
//! other vision tool can be run on exactly the frames uvs sees; or every
//! frame of one trial, with what uvs's own vision found in each
//! (`steps.json`).

use crate::config::{ExperimentConfig, RigConfig, RtxCameras};
use crate::registry::Registry;
use crate::replay::{CaptureEvent, TrialObserver};
use crate::trial::{sim_rig_from, trial_seed};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;
use uvs_rigs::Rig;

/// One exported stereo frame and the truth about it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameRecord {
    /// Trial index (its set-up is the one `uvs run` gives that trial).
    pub trial: usize,
    /// The trial's seed.
    pub seed: u64,
    /// File names of the left and right image, relative to `frames.json`.
    pub images: [String; 2],
    /// Noise-free pixel positions (u, v) of the hand's and the target's
    /// point in the left image (`null` when behind the camera); continuous
    /// coordinates, pixel (i, j) centred at (i + 0.5, j + 0.5).
    pub left: Tips,
    /// The same in the right image.
    pub right: Tips,
    /// Values drawn from `[rig.vary]` for this trial.
    pub scene: BTreeMap<String, f64>,
}

/// The two true points in one image.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Tips {
    /// The hand's point (the hand triangle's tip).
    pub hand: Option<[f64; 2]>,
    /// The target's point (the target triangle's tip).
    pub target: Option<[f64; 2]>,
}

/// What an export wrote, and the trials it skipped (their set-up failed) with why.
#[derive(Debug, Clone)]
pub struct Exported {
    /// One record per exported stereo frame.
    pub records: Vec<FrameRecord>,
    /// `(trial, reason)` for each trial without a frame.
    pub skipped: Vec<(usize, String)>,
}

/// What can stop an export.
#[derive(Debug, Error)]
pub enum FramesError {
    /// Frames come from the simulator's renderer only.
    #[error(
        "uvs frames needs a rendered scene: rig.kind = \"sim\", or \"rtx\" with rendered cameras (sim-render)"
    )]
    NotRendered,
    /// The group index is out of range.
    #[error("group {group} does not exist: the config has {groups} group(s), numbered from 0")]
    NoGroup {
        /// The asked-for index.
        group: usize,
        /// How many groups there are.
        groups: usize,
    },
    /// The group's components could not be built.
    #[error("building the group's task: {0}")]
    Task(String),
    /// A file could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// An image could not be encoded.
    #[error("encoding {path}: {source}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// Why.
        source: image::ImageError,
    },
}

/// The error for a failed write of `path`.
fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> FramesError {
    let path = path.to_path_buf();
    move |source| FramesError::Write { path, source }
}

/// Writes the first frame of trials `0..trials` of `config` into `out` and
/// returns their records (also written to `out/frames.json`). A trial whose
/// set-up fails is skipped, with its reason in the returned list.
pub fn export(
    config: &ExperimentConfig,
    trials: usize,
    out: &Path,
) -> Result<Exported, FramesError> {
    let sim = match &config.rig {
        RigConfig::Sim(sim) => sim,
        RigConfig::Rtx(rtx) if rtx.cameras == RtxCameras::SimRender => &rtx.sim,
        RigConfig::Rtx(_) => return Err(FramesError::NotRendered),
    };
    std::fs::create_dir_all(out).map_err(write_err(out))?;
    let mut records = Vec::new();
    let mut skipped = Vec::new();
    for trial in 0..trials {
        let (scene, rig) = sim_rig_from(sim, config.seed, trial);
        let mut rig = match rig {
            Ok(rig) => rig,
            Err(e) => {
                skipped.push((trial, e.to_string()));
                continue;
            }
        };
        let frame = match rig.capture() {
            Ok(f) => f,
            Err(e) => {
                skipped.push((trial, e.to_string()));
                continue;
            }
        };
        let tips = rig.true_tips_px();
        let images = ["left", "right"].map(|side| format!("trial-{trial:04}-{side}.png"));
        for (name, image) in images.iter().zip([&frame.left, &frame.right]) {
            let path = out.join(name);
            image.save(&path).map_err(|source| FramesError::Encode {
                path: path.clone(),
                source,
            })?;
        }
        let xy = |p: Option<nalgebra::Point2<f64>>| p.map(|p| [p.x, p.y]);
        let [l, r] = tips.map(|[h, t]| Tips {
            hand: xy(h),
            target: xy(t),
        });
        records.push(FrameRecord {
            trial,
            seed: trial_seed(config.seed, trial),
            images,
            left: l,
            right: r,
            scene,
        });
    }
    let path = out.join("frames.json");
    let text = serde_json::to_string_pretty(&records).expect("records serialise");
    std::fs::write(&path, text).map_err(write_err(&path))?;
    Ok(Exported { records, skipped })
}

/// One capture of a trial exported by [`export_trial`].
#[derive(Debug, Clone, Serialize)]
pub struct StepRecord {
    /// Capture number in the trial, 0-based.
    pub step: usize,
    /// Image-guided moves before this capture.
    pub moves: usize,
    /// Probe moves before this capture.
    pub probe_moves: usize,
    /// File names of the left and right image.
    pub images: [String; 2],
    /// Noise-free positions of the hand's and the target's point, left image.
    pub left: Tips,
    /// The same, right image.
    pub right: Tips,
    /// What the extractor found in the left image, or why it found nothing.
    pub found_left: Result<Tips, String>,
    /// The same, right image.
    pub found_right: Result<Tips, String>,
}

/// Writes every capture of trial `trial` of group `group` (an index into
/// `config.groups`) into `out`, with `steps.json`: the truth and what the
/// extractor found at each capture. Returns the records and the trial's outcome.
pub fn export_trial(
    registry: &Registry,
    config: &ExperimentConfig,
    group: usize,
    trial: usize,
    out: &Path,
) -> Result<(Vec<StepRecord>, String), FramesError> {
    if !matches!(config.rig, RigConfig::Sim(_)) {
        return Err(FramesError::NotRendered);
    }
    std::fs::create_dir_all(out).map_err(write_err(out))?;
    let group_config = config.groups.get(group).ok_or(FramesError::NoGroup {
        group,
        groups: config.groups.len(),
    })?;
    let task = crate::registry::task(registry, config, group_config)
        .map_err(|e| FramesError::Task(e.to_string()))?;
    let mut writer = StepWriter {
        out: out.to_path_buf(),
        trial,
        steps: Vec::new(),
        error: None,
    };
    let record = crate::trial::run_with_observer(
        config,
        &group_config.display_name(),
        trial,
        task,
        Some(&mut writer),
    );
    if let Some(e) = writer.error {
        return Err(e);
    }
    let path = out.join("steps.json");
    let text = serde_json::to_string_pretty(&writer.steps).expect("records serialise");
    std::fs::write(&path, text).map_err(write_err(&path))?;
    Ok((
        writer.steps,
        format!("{:?}: {}", record.outcome, record.detail),
    ))
}

struct StepWriter {
    out: PathBuf,
    trial: usize,
    steps: Vec<StepRecord>,
    error: Option<FramesError>,
}

fn found(obs: &Result<uvs_vision::Observation, uvs_vision::VisionError>) -> Result<Tips, String> {
    let xy =
        |o: &uvs_vision::Observation, name| o.point(name).map(|p| [p.position.x, p.position.y]);
    match obs {
        Ok(o) => Ok(Tips {
            hand: xy(o, uvs_vision::HAND_TIP),
            target: xy(o, uvs_vision::TARGET_TIP),
        }),
        Err(e) => Err(e.to_string()),
    }
}

impl TrialObserver for StepWriter {
    fn on_capture(&mut self, event: &CaptureEvent<'_>) {
        if self.error.is_some() {
            return;
        }
        let images = ["left", "right"]
            .map(|side| format!("trial-{:04}-step-{:03}-{side}.png", self.trial, event.step));
        for (name, image) in images.iter().zip([&event.frame.left, &event.frame.right]) {
            let path = self.out.join(name);
            if let Err(source) = image.save(&path) {
                self.error = Some(FramesError::Encode { path, source });
                return;
            }
        }
        let truth = |k: usize| {
            let t = event.truth?;
            let cam = &t.cameras.as_ref()?[k];
            let xy = |p| cam.project(p).map(|q: nalgebra::Point2<f64>| [q.x, q.y]);
            Some(Tips {
                hand: xy(&t.hand_mm),
                target: xy(&t.target_mm),
            })
        };
        let none = || Tips {
            hand: None,
            target: None,
        };
        self.steps.push(StepRecord {
            step: event.step,
            moves: event.moves,
            probe_moves: event.probe_moves,
            images,
            left: truth(0).unwrap_or_else(none),
            right: truth(1).unwrap_or_else(none),
            found_left: found(&event.observation.left),
            found_right: found(&event.observation.right),
        });
    }
}
