//! Rigs: the robots and cameras a servo loop drives.
//!
//! A [`Rig`] (the trait of `uvs-rig-api`, re-exported here) is everything the
//! controller may touch: it captures a stereo frame, reports its encoder
//! counts and takes motor commands in counts. Every command is checked
//! against the motors' limits before anything moves ([`check_move`]).
//!
//! Ground truth (true 3-D positions, collisions) is a separate trait,
//! [`GroundTruth`], implemented by the simulator only. The trial recorder holds it;
//! the task, the estimator and the law only ever see a `Rig`, so nothing in the
//! control path can read the truth.

pub mod rtx;
pub mod sim;

use nalgebra::{DMatrix, Point3};

pub use rtx::{EmulatedRtx, RtxRig, RtxRigConfig};
pub use sim::{SimConfig, SimRig};
pub use uvs_params::{Checked, ParamError, ParamGuard};
pub use uvs_rig_api::{
    CheckedMove, DummyRig, GripperCommand, MotorSpec, Rig, RigCall, RigError, RigState,
    StereoFrame, check_move,
};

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
    /// pads with the hand empty, the held block's bottom-face centre when it
    /// holds one (the points the tasks servo, so the true J is theirs).
    fn hand_point_mm(&self) -> Point3<f64>;
    /// The true 3-D position of the target point, mm: the target triangle's
    /// tip; in a stacking scene the top-face centre of the tallest stack.
    fn target_point_mm(&self) -> Point3<f64>;
    /// The first collision since the trial started, if any.
    fn collision(&self) -> Option<Collision>;
    /// The true image Jacobian of the hand point at the current pose: rows
    /// (u_L, v_L, u_R, v_R), the point's pixel coordinates in the left and
    /// right image (v down), per count of each commanded motor, by central
    /// finite differences of the noise-free projection. A task's own feature
    /// map (e.g. p = (x_L, x_R, y_L)) turns it into the J it estimates.
    fn true_image_jacobian(&self) -> DMatrix<f64>;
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
