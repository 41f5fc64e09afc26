//! Rigs: the robots and cameras a servo loop drives.
//!
//! A [`Rig`] is everything the controller may touch: it captures a stereo frame,
//! reports its encoder counts and takes motor commands in counts. Every command is
//! checked against the motors' limits before anything moves ([`check_move`]).
//!
//! Ground truth (true 3-D positions, collisions) is a separate trait,
//! [`GroundTruth`], implemented by the simulator only. The trial recorder holds it;
//! the task, the estimator and the law only ever see a `Rig`, so nothing in the
//! control path can read the truth.

pub mod rtx;
pub mod sim;

use image::GrayImage;
use nalgebra::{DMatrix, Point3};

pub use rtx::{EmulatedRtx, RtxRig, RtxRigConfig};
pub use sim::{SimConfig, SimRig};

/// One capture of both cameras, taken at the same instant.
#[derive(Debug, Clone)]
pub struct StereoFrame {
    /// The left camera's image.
    pub left: GrayImage,
    /// The right camera's image.
    pub right: GrayImage,
}

/// One motor the controller may command, with its limits in encoder counts.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct MotorSpec {
    /// The motor's name (`"shoulder"`, `"elbow"`, `"zed"`, `"yaw"`).
    pub name: String,
    /// Lowest allowed position, counts.
    pub min: i32,
    /// Highest allowed position, counts.
    pub max: i32,
    /// Largest allowed change of this motor in one move, counts.
    pub max_step: i32,
}

/// Why a rig refused or failed a request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    /// The command had the wrong number of motors.
    #[error("move has {got} motor values, the rig has {expected} motors")]
    WrongDimension {
        /// Motors the rig has.
        expected: usize,
        /// Values in the command.
        got: usize,
    },
    /// A target position lies outside the motor's range. Nothing moved.
    #[error(
        "motor {motor}: target {target} counts is outside its range {min}..={max}; nothing moved"
    )]
    OutOfRange {
        /// The motor's name.
        motor: String,
        /// The requested position.
        target: i64,
        /// The range's lower end.
        min: i32,
        /// The range's upper end.
        max: i32,
    },
    /// A move is larger than the per-move bound. Nothing moved.
    #[error(
        "motor {motor}: step of {step} counts exceeds the per-move bound {max_step}; nothing moved"
    )]
    StepTooLarge {
        /// The motor's name.
        motor: String,
        /// The requested change.
        step: i64,
        /// The bound.
        max_step: i32,
    },
    /// The camera or the robot did not answer.
    #[error("device: {0}")]
    Device(String),
    /// The rig has no such device (e.g. no gripper). Nothing moved.
    #[error("this rig has no {0}; nothing moved")]
    Unsupported(&'static str),
}

/// What the gripper is told to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GripperCommand {
    /// Open the fingers fully.
    Open,
    /// Close the fingers until they meet something (or each other).
    Close,
}

/// What the controller may use: cameras in, motor counts out.
pub trait Rig: Send {
    /// The commanded motors, in the order of every position vector.
    fn motors(&self) -> &[MotorSpec];
    /// Current encoder positions of the commanded motors, counts.
    fn positions(&self) -> Vec<i32>;
    /// Capture both cameras.
    fn capture(&mut self) -> Result<StereoFrame, RigError>;
    /// Move to absolute positions (counts). Implementations must call
    /// [`check_move`] first and leave the robot untouched if it fails.
    fn move_to(&mut self, target: &[i32]) -> Result<(), RigError>;

    /// Move by relative counts; checked like [`Rig::move_to`].
    fn move_by(&mut self, delta: &[i32]) -> Result<(), RigError> {
        let current = self.positions();
        if delta.len() != current.len() {
            return Err(RigError::WrongDimension {
                expected: current.len(),
                got: delta.len(),
            });
        }
        let target: Vec<i32> = current
            .iter()
            .zip(delta)
            .map(|(c, d)| c.saturating_add(*d))
            .collect();
        self.move_to(&target)
    }

    /// Open or close the gripper and wait until it stops. Rigs without one
    /// answer [`RigError::Unsupported`].
    fn grip(&mut self, _command: GripperCommand) -> Result<(), RigError> {
        Err(RigError::Unsupported("gripper"))
    }

    /// The gripper's encoder counts (its opening; about 0 when closed on
    /// nothing), if the rig has one: how a task knows a grasp missed.
    fn gripper_counts(&self) -> Option<i32> {
        None
    }
}

/// Check a move from `current` to `target` against every motor's range and step bound.
pub fn check_move(motors: &[MotorSpec], current: &[i32], target: &[i32]) -> Result<(), RigError> {
    if target.len() != motors.len() || current.len() != motors.len() {
        return Err(RigError::WrongDimension {
            expected: motors.len(),
            got: target.len(),
        });
    }
    for ((spec, &c), &t) in motors.iter().zip(current).zip(target) {
        if t < spec.min || t > spec.max {
            return Err(RigError::OutOfRange {
                motor: spec.name.clone(),
                target: i64::from(t),
                min: spec.min,
                max: spec.max,
            });
        }
        let step = i64::from(t) - i64::from(c);
        if step.abs() > i64::from(spec.max_step) {
            return Err(RigError::StepTooLarge {
                motor: spec.name.clone(),
                step,
                max_step: spec.max_step,
            });
        }
    }
    Ok(())
}

/// A collision the simulator detected.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Collision {
    /// What the hand hit: `"table"`, `"target"` (triangle scenes) or
    /// `"block {i}"` (stacking scenes, `i` the block's index as in [`BlockEvent`]).
    pub with: String,
    /// How deep the deepest point went, mm.
    pub depth_mm: f64,
}

/// The simulator's truth, for the trial recorder only. Never handed to a task,
/// estimator or law.
pub trait GroundTruth {
    /// The true 3-D position of the hand's control point, mm: the hand
    /// triangle's tip; in a stacking scene the midpoint between the fingertip
    /// pads with the hand empty, the held block's centre when it holds one.
    fn hand_point_mm(&self) -> Point3<f64>;
    /// The true 3-D position of the target point, mm: the target triangle's
    /// tip; in a stacking scene the top-face centre of the tallest stack.
    fn target_point_mm(&self) -> Point3<f64>;
    /// The first collision since the trial started, if any.
    fn collision(&self) -> Option<Collision>;
    /// The true image Jacobian d p / d m at the current pose (p = (x_L, x_R, y_L)
    /// of the hand point, pixels per count), by central finite differences of the
    /// noise-free projection.
    fn true_jacobian(&self) -> DMatrix<f64>;
    /// The blocks of a stacking scene and what happened to them; `None` for
    /// scenes without blocks.
    fn blocks(&self) -> Option<BlocksTruth> {
        None
    }
    /// The scene's objects as they are now, for drawing in 3-D (triangles,
    /// blocks, the gripper's parts); empty for rigs that do not know them.
    fn outlines(&self) -> Vec<Outline> {
        Vec::new()
    }
}

/// One scene object's edges, for drawing it in 3-D.
#[derive(Debug, Clone, PartialEq)]
pub struct Outline {
    /// The object, one word: `"target"`, `"hand"`, `"block_0"`, `"pad_1"`, `"palm"`.
    pub name: String,
    /// Polylines along its edges, world frame, mm; a closed one ends where it starts.
    pub strips: Vec<Vec<Point3<f64>>>,
}

/// The truth about a stacking scene, for the recorder.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BlocksTruth {
    /// Blocks in the tallest chain resting on each other from the table up,
    /// held blocks excluded (1 = nothing stacked; 0 only if every block is held).
    pub tallest_stack: usize,
    /// Blocks in the scene.
    pub blocks: usize,
    /// Largest horizontal offset between the centres of two blocks resting
    /// on each other in the tallest stack, mm (0 for a single block).
    pub stack_offset_mm: f64,
    /// What happened to the blocks, in order (grasps, misses, drops, topples).
    pub events: Vec<BlockEvent>,
}

/// Something that happened to a block, as the simulator's contact rules decided.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum BlockEvent {
    /// The fingers closed around a block and hold it.
    Grasped {
        /// The block's index.
        block: usize,
    },
    /// The fingers closed but did not hold a block (misaligned, off centre, too high).
    MissedGrasp {
        /// The block nearest the fingers, if any.
        block: Option<usize>,
        /// Why the grasp failed.
        reason: String,
    },
    /// A block was pushed by the fingers without being grasped.
    Pushed {
        /// The block's index.
        block: usize,
    },
    /// A held block came out of the fingers other than by setting it down:
    /// released over the table (no block under it) from higher than the
    /// simulator's `max_drop_mm`. It lands straight below.
    Dropped {
        /// The block's index.
        block: usize,
        /// Why.
        reason: String,
    },
    /// A released block came to rest on another block.
    Placed {
        /// The block released.
        block: usize,
        /// The block it rests on.
        on: usize,
        /// Horizontal offset between their centres, mm.
        offset_mm: f64,
    },
    /// A released block landed on the table.
    OnTable {
        /// The block released.
        block: usize,
    },
    /// A block fell off the block under it (released off centre or from too
    /// high, or pushed off by the fingers) and lies on the table beside the tower.
    Toppled {
        /// The block released.
        block: usize,
        /// Why.
        reason: String,
    },
}

/// The paper's feature vector p = (x_L, x_R, y_L) from one point's pixel
/// positions in the left and right image, with y pointing up as in the paper.
pub fn stereo_point(
    left: &nalgebra::Point2<f64>,
    right: &nalgebra::Point2<f64>,
    image_height: u32,
) -> nalgebra::Vector3<f64> {
    nalgebra::Vector3::new(left.x, right.x, f64::from(image_height) - left.y)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn specs() -> Vec<MotorSpec> {
        vec![MotorSpec {
            name: "zed".into(),
            min: -100,
            max: 0,
            max_step: 10,
        }]
    }

    #[test]
    fn check_move_rejects_out_of_range_and_large_steps() {
        assert!(check_move(&specs(), &[-50], &[-45]).is_ok());
        assert!(matches!(
            check_move(&specs(), &[-5], &[1]),
            Err(RigError::OutOfRange { target: 1, .. })
        ));
        assert!(matches!(
            check_move(&specs(), &[-50], &[-61]),
            Err(RigError::StepTooLarge { step: -11, .. })
        ));
        assert!(matches!(
            check_move(&specs(), &[-50], &[-50, 0]),
            Err(RigError::WrongDimension { .. })
        ));
    }
}
