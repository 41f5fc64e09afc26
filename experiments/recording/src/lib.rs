//! Rerun recordings of trials (the `uvs` binary's cargo feature `rerun`):
//! `uvs replay --rerun` and `uvs run --rerun` write `.rrd` files to open with the rerun viewer
//! (`rerun FILE.rrd`, viewer 0.36).
//!
//! A [`TrialRecorder`] is a [`TrialObserver`]. Each trial lives under its own
//! entity path `/<group>/trial_<N>` (so one file can hold several trials and
//! groups), on two timelines: `step` (the capture number, one per decision)
//! and `move` (moves made so far, probes included). Below that root:
//!
//! | entity | what |
//! |---|---|
//! | `world` | the 3-D scene from ground truth, metres, z up |
//! | `world/hand`, `world/target` | the true hand and target points |
//! | `world/hand_path` | the hand point's path so far |
//! | `world/scene/<name>` | each scene object's edges: `target` and `hand` triangles, or `block_<i>`, `pad_<0\|1>`, `finger_<0\|1>`, `palm` |
//! | `world/cameras/{left,right}` | each camera's true pose (it moves when bumped) |
//! | `world/cameras/{side}/image` | its pinhole and the captured image |
//! | `world/cameras/{side}/image/features` | the features the extractor found, labelled |
//! | `world/cameras/{side}/image/truth` | where the true hand and target points project |
//! | `jacobian/estimate` | the task's J estimate as a tensor |
//! | `jacobian/estimate/J<r><c>`, `jacobian/true/J<r><c>` | each entry, estimate and truth |
//! | `jacobian/relative_error` | ‖Ĵ − J‖_F / ‖J‖_F |
//! | `error/image_px/e<i>`, `error/image_px/norm` | the task's image error components |
//! | `error/true_mm` | the true 3-D hand-to-target distance |
//! | `decision`, `outcome` | what the task decided each step; how the trial ended |
//! | `blocks` | block events of a stacking scene |

use nalgebra::{DMatrix, Point3, UnitQuaternion};
use rerun::{EntityPath, EntityPathPart, RecordingStream};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use uvs_experiments::replay::{Action, CaptureEvent, MoveEvent, TrialObserver, TruthSnapshot};
use uvs_experiments::trial::TrialRecord;
use uvs_tasks::{Decision, MoveKind};

/// The rerun application id of every uvs recording.
pub const APPLICATION_ID: &str = "uvs";

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The rerun SDK refused to create or log to the recording.
    #[error("{path}: {message}")]
    Write {
        /// The .rrd file.
        path: String,
        /// What the SDK said.
        message: String,
    },
    /// The file could not be read back as a recording.
    #[error("{path}: not a readable rerun recording: {message}")]
    Read {
        /// The .rrd file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// A recording stream saving to `path` (created or truncated).
pub fn create(path: &Path) -> Result<RecordingStream, RecordingError> {
    rerun::RecordingStreamBuilder::new(APPLICATION_ID)
        .save(path)
        .map_err(|e| RecordingError::Write {
            path: path.display().to_string(),
            message: e.to_string(),
        })
}

/// Flush everything logged to `stream` to its file.
pub fn finish(stream: &RecordingStream, path: &Path) -> Result<(), RecordingError> {
    stream.flush_blocking().map_err(|e| RecordingError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// The entity path under which trial `trial` of `group` is recorded.
pub fn trial_root(group: &str, trial: usize) -> EntityPath {
    EntityPath::new(vec![
        EntityPathPart::new(group),
        EntityPathPart::new(format!("trial_{trial}")),
    ])
}

const SIDES: [&str; 2] = ["left", "right"];
const HAND: [u8; 4] = [255, 140, 0, 255];
const TARGET: [u8; 4] = [0, 190, 255, 255];
const TRUTH: [u8; 4] = [80, 255, 80, 255];
const SCENE: [u8; 4] = [220, 220, 220, 255];

/// Records one trial into a rerun stream, as a [`TrialObserver`].
pub struct TrialRecorder {
    stream: RecordingStream,
    root: EntityPath,
    hand_path: Vec<[f32; 3]>,
    pinholes: bool,
    error: Option<String>,
}

impl TrialRecorder {
    /// Record trial `trial` of `group` into `stream`, under [`trial_root`].
    pub fn new(stream: &RecordingStream, group: &str, trial: usize) -> Self {
        Self {
            stream: stream.clone(),
            root: trial_root(group, trial),
            hand_path: Vec::new(),
            pinholes: false,
            error: None,
        }
    }

    /// The first logging error, if any (logging goes on past errors: an
    /// observer cannot stop the trial).
    pub fn finish(self) -> Result<(), String> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn path(&self, sub: &[&str]) -> EntityPath {
        let mut parts = self.root.to_vec();
        parts.extend(sub.iter().map(|s| EntityPathPart::new(*s)));
        EntityPath::new(parts)
    }

    fn log(&mut self, sub: &[&str], what: &impl rerun::AsComponents) {
        let path = self.path(sub);
        self.check(self.stream.log(path, what));
    }

    fn log_static(&mut self, sub: &[&str], what: &impl rerun::AsComponents) {
        let path = self.path(sub);
        self.check(self.stream.log_static(path, what));
    }

    fn check<E: std::fmt::Display>(&mut self, result: Result<(), E>) {
        if let Err(e) = result
            && self.error.is_none()
        {
            self.error = Some(e.to_string());
        }
    }

    fn at(&self, step: usize, moves: usize) {
        self.stream.set_time_sequence("step", step as i64);
        self.stream.set_time_sequence("move", moves as i64);
    }

    fn scalar(&mut self, sub: &[&str], value: f64) {
        if value.is_finite() {
            self.log(sub, &rerun::Scalars::single(value));
        }
    }

    /// The 3-D scene and the true error at the current time.
    fn log_truth(&mut self, truth: &TruthSnapshot) {
        let hand = metres(&truth.hand_mm);
        self.hand_path.push(hand);
        self.log(
            &["world", "hand"],
            &rerun::Points3D::new([hand])
                .with_colors([rgba(HAND)])
                .with_radii([0.004])
                .with_labels(["hand"]),
        );
        self.log(
            &["world", "target"],
            &rerun::Points3D::new([metres(&truth.target_mm)])
                .with_colors([rgba(TARGET)])
                .with_radii([0.004])
                .with_labels(["target"]),
        );
        self.log(
            &["world", "hand_path"],
            &rerun::LineStrips3D::new([self.hand_path.clone()])
                .with_colors([rgba(HAND)])
                .with_radii([0.001]),
        );
        for outline in &truth.outlines {
            let colour = match outline.name.as_str() {
                "target" => TARGET,
                name if name.starts_with("block") => SCENE,
                _ => HAND,
            };
            let strips = outline
                .strips
                .iter()
                .map(|s| s.iter().map(metres).collect::<Vec<_>>());
            self.log(
                &["world", "scene", &outline.name],
                &rerun::LineStrips3D::new(strips)
                    .with_colors([rgba(colour)])
                    .with_radii([0.0008]),
            );
        }
        self.scalar(&["error", "true_mm"], truth.error_mm());
        if let Some(cameras) = &truth.cameras {
            for (side, camera) in SIDES.iter().zip(cameras) {
                // Camera-to-world: the centre, and the inverse of world-to-camera.
                let q = UnitQuaternion::from_rotation_matrix(&camera.rotation.inverse());
                let c = metres(&camera.centre);
                self.log(
                    &["world", "cameras", side],
                    &rerun::Transform3D::from_translation_rotation(
                        c,
                        rerun::Quaternion::from_xyzw([
                            q.i as f32, q.j as f32, q.k as f32, q.w as f32,
                        ]),
                    ),
                );
                if self.pinholes {
                    continue;
                }
                // Intrinsics never change (a bump moves the pose only): static.
                self.log_static(
                    &["world", "cameras", side, "image"],
                    &rerun::Pinhole::from_focal_length_and_resolution(
                        [camera.focal_px as f32, camera.focal_px as f32],
                        [camera.width as f32, camera.height as f32],
                    )
                    .with_principal_point([camera.principal.x as f32, camera.principal.y as f32])
                    .with_image_plane_distance(0.08),
                );
            }
            self.pinholes = true;
        }
        if let Some(hit) = &truth.collision {
            self.log_static(
                &["collision"],
                &rerun::TextLog::new(format!(
                    "hit the {} ({:.2} mm deep)",
                    hit.with, hit.depth_mm
                ))
                .with_level(rerun::TextLogLevel::WARN),
            );
        }
        if let Some(blocks) = &truth.blocks {
            let events = serde_json::to_string(&blocks.events).unwrap_or_default();
            self.log(
                &["blocks"],
                &rerun::TextLog::new(format!(
                    "tallest stack {} of {} blocks, offset {:.2} mm; events {events}",
                    blocks.tallest_stack, blocks.blocks, blocks.stack_offset_mm
                )),
            );
        }
    }

    fn log_jacobian(&mut self, kind: &str, j: &DMatrix<f64>) {
        for r in 0..j.nrows() {
            for c in 0..j.ncols() {
                self.scalar(&["jacobian", kind, &format!("J{r}{c}")], j[(r, c)]);
            }
        }
    }
}

impl TrialObserver for TrialRecorder {
    fn on_capture(&mut self, event: &CaptureEvent<'_>) {
        self.at(event.step, event.moves + event.probe_moves);
        if event.step == 0 {
            self.log_static(&["world"], &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
            if let Some(truth) = event.truth {
                self.log_truth(truth);
            }
        }
        let observations = [&event.observation.left, &event.observation.right];
        let images = [&event.frame.left, &event.frame.right];
        for (i, side) in SIDES.iter().enumerate() {
            let image = images[i];
            self.log(
                &["world", "cameras", side, "image"],
                &rerun::Image::from_l8(image.as_raw().clone(), [image.width(), image.height()]),
            );
            match observations[i] {
                Ok(found) => {
                    let points = found
                        .points
                        .iter()
                        .map(|p| [p.position.x as f32, p.position.y as f32]);
                    let labels = found.points.iter().map(|p| p.name.clone());
                    let colours = found.points.iter().map(|p| {
                        rgba(if p.name.contains("target") {
                            TARGET
                        } else {
                            HAND
                        })
                    });
                    self.log(
                        &["world", "cameras", side, "image", "features"],
                        &rerun::Points2D::new(points.collect::<Vec<_>>())
                            .with_labels(labels.collect::<Vec<_>>())
                            .with_colors(colours.collect::<Vec<_>>())
                            .with_radii([4.0]),
                    );
                }
                Err(e) => {
                    self.log(
                        &["world", "cameras", side, "image", "features"],
                        &rerun::Points2D::clear_fields(),
                    );
                    self.log(
                        &["decision"],
                        &rerun::TextLog::new(format!("{side} image: {e}"))
                            .with_level(rerun::TextLogLevel::WARN),
                    );
                }
            }
            if let Some(truth) = event.truth {
                let projected: Vec<[f32; 2]> = [truth.hand_mm, truth.target_mm]
                    .iter()
                    .filter_map(|p| truth.project(i, p))
                    .map(|q| [q.x as f32, q.y as f32])
                    .collect();
                self.log(
                    &["world", "cameras", side, "image", "truth"],
                    &rerun::Points2D::new(projected)
                        .with_colors([rgba(TRUTH)])
                        .with_radii([2.0]),
                );
            }
        }
        if let Some(e) = &event.probe.image_error_px {
            for (i, v) in e.iter().enumerate() {
                self.scalar(&["error", "image_px", &format!("e{i}")], *v);
            }
            self.scalar(&["error", "image_px", "norm"], e.norm());
        }
        if let Some(j) = &event.probe.jacobian {
            let data = rerun::TensorData::new(
                vec![j.nrows() as u64, j.ncols() as u64],
                rerun::TensorBuffer::F64(j.transpose().as_slice().to_vec().into()),
            );
            self.log(&["jacobian", "estimate"], &rerun::Tensor::new(data));
            self.log_jacobian("estimate", j);
            if let Some(truth) = event.truth
                && truth.true_jacobian.shape() == j.shape()
            {
                self.log_jacobian("true", &truth.true_jacobian);
                let norm = truth.true_jacobian.norm();
                if norm > 0.0 {
                    self.scalar(
                        &["jacobian", "relative_error"],
                        (j - &truth.true_jacobian).norm() / norm,
                    );
                }
            }
        }
        let text = match event.decision {
            Decision::Move { delta, kind } => format!(
                "{} move by {delta:?} counts (at {:?})",
                match kind {
                    MoveKind::Probe => "probe",
                    MoveKind::Servo => "servo",
                },
                event.positions
            ),
            Decision::Grip(command) => format!("grip: {command:?}"),
            Decision::Recapture => "recapture".to_string(),
            Decision::Reacquire => "reacquire: both images searched whole".to_string(),
            Decision::Finish { outcome, detail } => format!("finish: {outcome:?}: {detail}"),
        };
        self.log(&["decision"], &rerun::TextLog::new(text));
    }

    fn on_move(&mut self, event: &MoveEvent<'_>) {
        // The state after step k's action is what step k + 1 sees.
        self.at(event.step + 1, event.moves + event.probe_moves);
        if let Some(truth) = event.truth {
            self.log_truth(truth);
        }
        if let Action::Grip(command) = event.action {
            self.log(
                &["decision"],
                &rerun::TextLog::new(format!("gripper {command:?} done")),
            );
        }
    }

    fn on_end(&mut self, record: &TrialRecord) {
        let text = format!(
            "{:?} (success: {}), {} moves + {} probes, final error {:.3} mm: {}",
            record.outcome,
            record.success,
            record.moves,
            record.probe_moves,
            record.final_error_mm,
            record.detail
        );
        let level = if record.success {
            rerun::TextLogLevel::INFO
        } else {
            rerun::TextLogLevel::WARN
        };
        self.log_static(&["outcome"], &rerun::TextLog::new(text).with_level(level));
    }
}

fn metres(p: &Point3<f64>) -> [f32; 3] {
    [
        (p.x / 1000.0) as f32,
        (p.y / 1000.0) as f32,
        (p.z / 1000.0) as f32,
    ]
}

fn rgba([r, g, b, a]: [u8; 4]) -> rerun::Color {
    rerun::Color::from_unmultiplied_rgba(r, g, b, a)
}

/// What a recording holds: rows per entity path (as the viewer names them,
/// e.g. `/three-probe+decoupled/trial_2/error/true_mm`) and its timelines.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Contents {
    /// Rows logged per entity path.
    pub rows: BTreeMap<String, usize>,
    /// The timelines' names.
    pub timelines: BTreeSet<String>,
}

/// Read a `.rrd` file back: which entities it holds, with how many rows, on
/// which timelines (for tests and quick checks without a viewer).
pub fn contents(path: &Path) -> Result<Contents, RecordingError> {
    let read_err = |message: String| RecordingError::Read {
        path: path.display().to_string(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| read_err(e.to_string()))?;
    let decoder =
        rerun::external::re_log_encoding::DecoderApp::decode_eager(std::io::BufReader::new(file))
            .map_err(|e| read_err(e.to_string()))?;
    let mut out = Contents::default();
    for msg in decoder {
        let msg = msg.map_err(|e| read_err(e.to_string()))?;
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = msg {
            let chunk =
                rerun::log::Chunk::from_arrow_msg(&arrow).map_err(|e| read_err(e.to_string()))?;
            *out.rows.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
            out.timelines
                .extend(chunk.timelines().keys().map(|t| t.as_str().to_string()));
        }
    }
    Ok(out)
}
