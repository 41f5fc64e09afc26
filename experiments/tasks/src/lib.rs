//! Tasks: the paper's "task control". A task sees what the cameras found and
//! the encoder counts, and decides the next move or that the trial is over. It
//! holds the estimator and the law; it never sees the rig or ground truth:
//! this crate depends on the rig API (`uvs-rig-api`) and not on the
//! simulator, so no truth helper is in reach.
//!
//! Both tasks run on one servo loop ([`servo::ServoLoop`]: probing and
//! re-probing, learning, the law step, damping, the stopping rules); the
//! stacking task is a state machine of phases over it.

mod align_triangles;
pub mod servo;
mod stack_blocks;
pub mod stereo;

pub use align_triangles::{AlignTriangles, AlignTrianglesParams};
pub use stack_blocks::{StackBlocks, StackBlocksParams};
pub use stereo::{
    ViewAgreement, image_point, picture_jacobian, stereo_point, upright_picture_jacobian,
};
pub use uvs_params::{Checked, ParamError, ParamGuard};
pub use uvs_rig_api::RigState;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_rig_api::GripperCommand;
use uvs_vision::{Observation, VisionError};

/// What the extractors found in one stereo frame.
#[derive(Debug)]
pub struct StereoObservation {
    /// The left image's features, or why there are none.
    pub left: Result<Observation, VisionError>,
    /// The right image's features, or why there are none.
    pub right: Result<Observation, VisionError>,
    /// Image width in pixels.
    pub image_width: u32,
    /// Image height in pixels (for y-up picture coordinates).
    pub image_height: u32,
}

/// Whether a move probes the Jacobian or is guided by the images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MoveKind {
    /// A probe move (counted in `probe_moves`).
    Probe,
    /// An image-guided move (counted in `moves`).
    Servo,
}

/// How a trial ended. Recorded data, not an error.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// The image error fell below the tolerance.
    Converged,
    /// The hand hit the table or the target (from the simulator's truth).
    Collided,
    /// A feature could not be found in an image.
    LostFeatures,
    /// The image error grew far beyond where it started.
    Diverged,
    /// The move budget ran out.
    OutOfMoves,
    /// The law kept asking for moves smaller than one count.
    Stalled,
    /// The probe moves gave no usable Jacobian.
    ProbeFailed,
    /// The law could not give a step.
    LawFailed,
    /// The rig refused or failed a command.
    RigFailed,
    /// The scene could not be set up (unreachable, not visible).
    SetupFailed,
    /// The trial's code panicked; the record keeps the message and the seed.
    Panicked,
    /// The fingers closed without holding the block.
    MissedGrasp,
    /// A held block came out of the fingers before it was placed.
    Dropped,
    /// A placed block fell off the one below.
    Toppled,
    /// The trial reached its cap on decisions or wall time
    /// (`limits.max_decisions`, `limits.max_seconds`): a runaway ended.
    Capped,
}

/// A task's decision after one capture.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Open or close the gripper (not a move: counted in neither `moves` nor
    /// `probe_moves`).
    Grip(GripperCommand),
    /// Move by these counts.
    Move {
        /// Relative counts per commanded motor.
        delta: Vec<i32>,
        /// Probe or image-guided.
        kind: MoveKind,
    },
    /// Capture again without moving (a detection that failed may come
    /// back with the next frame's noise; not a move).
    Recapture,
    /// Capture again without moving, each camera's image searched whole,
    /// forgetting where the features were seen (a tracked reading the other
    /// view disagrees with; not a move).
    Reacquire,
    /// The trial is over.
    Finish {
        /// How it ended.
        outcome: Outcome,
        /// A human-readable reason.
        detail: String,
    },
}

/// What a task reports about itself after each decision, for the recorder.
#[derive(Debug, Clone, Default)]
pub struct TaskProbe {
    /// The current image error, pixels, if known.
    pub image_error_px: Option<DVector<f64>>,
    /// The current Jacobian estimate, if any.
    pub jacobian: Option<DMatrix<f64>>,
    /// Steps the law proposed outside the motor bounds (clamped before sending).
    pub limit_violations: usize,
    /// Image-guided moves spent on each block so far (stacking; empty otherwise).
    pub moves_per_block: Vec<usize>,
    /// What the task's servo loop counted: the estimator's updates by kind,
    /// the law's steps by status, re-probes.
    pub counts: servo::ServoCounts,
    /// The tilt (degrees) of the vertical each camera's picture coordinates
    /// are formed upright in, left and right ([`upright_picture_jacobian`]);
    /// `None`: the image axes as they are.
    pub upright_deg: [Option<f64>; 2],
    /// Which commanded motors (indices into the rig's motors) the columns of
    /// `jacobian` belong to, in order; `None`: all of them. The stacking task
    /// estimates J for the position motors and turns the wrist yaw on its own.
    pub jacobian_motors: Option<Vec<usize>>,
    /// The tips of the reading the last decision was made on, when the task
    /// decided on one it had confirmed (an earlier capture at this pose, or
    /// the mean of several) rather than on the latest capture as it came:
    /// what a move is to be judged by. `None`: the latest capture.
    pub decided_on: Option<TipReading>,
}

/// The hand's and the target's tips in the two images (left, right), pixels
/// as the cameras give them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipReading {
    /// The hand's tip, left and right.
    pub hand: [nalgebra::Point2<f64>; 2],
    /// The target's tip, left and right.
    pub target: [nalgebra::Point2<f64>; 2],
}

/// A task.
pub trait Task: Send {
    /// Decide the next move from this capture's features and the encoder counts.
    fn decide(&mut self, observation: &StereoObservation, rig: RigState<'_>) -> Decision;
    /// The task's current view (error, J) for the recorder.
    fn snapshot(&self) -> TaskProbe;
}
