//! The rig API: what the control path may touch of a robot and its cameras.
//!
//! A [`Rig`] captures a stereo frame, reports its encoder counts and moves.
//! It moves only through a [`CheckedMove`], which nothing but [`check_move`]
//! makes: every target is checked against each motor's range and per-move
//! bound before any rig sees it, so no rig can forget the check.
//!
//! Ground truth (true 3-D positions, collisions, the true Jacobian) is not
//! here: it belongs to the simulator (`uvs-rigs`), which the tasks do not
//! depend on. [`DummyRig`] is a scripted rig for tests of anything that
//! drives a rig.

mod dummy;

pub use dummy::{DummyRig, RigCall};

use image::GrayImage;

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

/// The rig's state as a task may know it: encoder counts and limits.
#[derive(Debug, Clone, Copy)]
pub struct RigState<'a> {
    /// Current encoder counts of the commanded motors.
    pub positions: &'a [i32],
    /// The commanded motors and their limits.
    pub motors: &'a [MotorSpec],
    /// The gripper's encoder counts, if the rig has a gripper.
    pub gripper: Option<i32>,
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

/// A target that passed [`check_move`]: within every motor's range and
/// per-move bound from the positions it was checked at. Only `check_move`
/// makes one, and [`Rig::execute`] takes nothing else.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckedMove {
    target: Vec<i32>,
}

impl CheckedMove {
    /// The absolute target, counts, one per commanded motor.
    pub fn target(&self) -> &[i32] {
        &self.target
    }
}

/// The absolute target of a move by `delta` from `current` (saturating),
/// or the dimension mismatch.
pub fn relative_target(current: &[i32], delta: &[i32]) -> Result<Vec<i32>, RigError> {
    if delta.len() != current.len() {
        return Err(RigError::WrongDimension {
            expected: current.len(),
            got: delta.len(),
        });
    }
    Ok(current
        .iter()
        .zip(delta)
        .map(|(c, d)| c.saturating_add(*d))
        .collect())
}

/// Check a move from `current` to `target` against every motor's range and
/// step bound; the checked move is what a rig executes.
pub fn check_move(
    motors: &[MotorSpec],
    current: &[i32],
    target: &[i32],
) -> Result<CheckedMove, RigError> {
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
    Ok(CheckedMove {
        target: target.to_vec(),
    })
}

/// What the controller may use: cameras in, motor counts out.
pub trait Rig: Send {
    /// The commanded motors, in the order of every position vector.
    fn motors(&self) -> &[MotorSpec];
    /// Current encoder positions of the commanded motors, counts.
    fn positions(&self) -> Vec<i32>;
    /// Capture both cameras.
    fn capture(&mut self) -> Result<StereoFrame, RigError>;
    /// Carry out a move that [`check_move`] passed against this rig's
    /// [`Rig::motors`] and [`Rig::positions`]. Callers use [`Rig::move_to`]
    /// or [`Rig::move_by`], which make the check.
    fn execute(&mut self, checked: CheckedMove) -> Result<(), RigError>;

    /// Move to absolute positions (counts), checked first: nothing moves if
    /// the check fails.
    fn move_to(&mut self, target: &[i32]) -> Result<(), RigError> {
        let checked = check_move(self.motors(), &self.positions(), target)?;
        self.execute(checked)
    }

    /// Move by relative counts; checked like [`Rig::move_to`].
    fn move_by(&mut self, delta: &[i32]) -> Result<(), RigError> {
        let target = relative_target(&self.positions(), delta)?;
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

    /// The rig's state as a task may know it.
    fn state<'a>(&'a self, positions: &'a [i32]) -> RigState<'a> {
        RigState {
            positions,
            motors: self.motors(),
            gripper: self.gripper_counts(),
        }
    }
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
        assert_eq!(
            check_move(&specs(), &[-50], &[-45]).map(|c| c.target().to_vec()),
            Ok(vec![-45])
        );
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

    #[test]
    fn a_rig_moves_only_what_passed_the_check() {
        let mut rig = DummyRig::new(specs(), vec![-50]);
        assert!(matches!(
            rig.move_by(&[-11]),
            Err(RigError::StepTooLarge { .. })
        ));
        assert!(matches!(
            rig.move_to(&[5]),
            Err(RigError::OutOfRange { .. })
        ));
        assert_eq!(rig.positions(), vec![-50], "nothing moved");
        rig.move_by(&[-10]).expect("within the bound");
        assert_eq!(rig.positions(), vec![-60]);
        assert_eq!(rig.calls(), &[RigCall::Move(vec![-60])]);
    }
}
