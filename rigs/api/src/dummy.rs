//! A scripted rig: frames and gripper readings from a script, moves taken as
//! given. For unit tests of anything that drives a rig (the trial loop, a
//! task's phases) without the simulator.

use crate::{CheckedMove, GripperCommand, MotorSpec, Rig, RigError, StereoFrame};
use std::collections::VecDeque;

/// What a [`DummyRig`] was asked to do, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RigCall {
    /// A checked move to these absolute counts.
    Move(Vec<i32>),
    /// A gripper command.
    Grip(GripperCommand),
}

/// A rig that replays scripted frames and records every call.
#[derive(Debug, Clone)]
pub struct DummyRig {
    motors: Vec<MotorSpec>,
    positions: Vec<i32>,
    frames: VecDeque<StereoFrame>,
    gripper: Option<i32>,
    gripper_after: VecDeque<i32>,
    calls: Vec<RigCall>,
}

impl DummyRig {
    /// A rig with these motors standing at `positions`, no frames, no gripper.
    pub fn new(motors: Vec<MotorSpec>, positions: Vec<i32>) -> Self {
        Self {
            motors,
            positions,
            frames: VecDeque::new(),
            gripper: None,
            gripper_after: VecDeque::new(),
            calls: Vec::new(),
        }
    }

    /// Frames [`Rig::capture`] returns, one per call, in order; after the
    /// last, capture fails.
    pub fn with_frames(mut self, frames: impl IntoIterator<Item = StereoFrame>) -> Self {
        self.frames.extend(frames);
        self
    }

    /// A gripper reading `counts` now and, after each grip command in turn,
    /// the next of `after` (the last one stays).
    pub fn with_gripper(mut self, counts: i32, after: impl IntoIterator<Item = i32>) -> Self {
        self.gripper = Some(counts);
        self.gripper_after.extend(after);
        self
    }

    /// Every call so far, in order.
    pub fn calls(&self) -> &[RigCall] {
        &self.calls
    }
}

impl Rig for DummyRig {
    fn motors(&self) -> &[MotorSpec] {
        &self.motors
    }

    fn positions(&self) -> Vec<i32> {
        self.positions.clone()
    }

    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        self.frames
            .pop_front()
            .ok_or_else(|| RigError::Device("the script has no more frames".into()))
    }

    fn execute(&mut self, checked: CheckedMove) -> Result<(), RigError> {
        self.positions = checked.target().to_vec();
        self.calls.push(RigCall::Move(self.positions.clone()));
        Ok(())
    }

    fn grip(&mut self, command: GripperCommand) -> Result<(), RigError> {
        if self.gripper.is_none() {
            return Err(RigError::Unsupported("gripper"));
        }
        if let Some(next) = self.gripper_after.pop_front() {
            self.gripper = Some(next);
        }
        self.calls.push(RigCall::Grip(command));
        Ok(())
    }

    fn gripper_counts(&self) -> Option<i32> {
        self.gripper
    }
}
