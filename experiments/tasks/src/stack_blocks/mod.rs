//! The paper's second experiment: pick up and stack three blocks.
//!
//! As the paper does it. The hand point is the midpoint of the fingertips when
//! the hand is empty and the held block when it holds one. For each block:
//! servo the hand over it; turn the hand until the fingertips' line matches one
//! of the block's top edges in the left image (the rotation is servoed on its
//! own, from one camera); move down onto the block without visual feedback (the
//! fingertips and the block cannot be told apart once they touch), using the
//! estimated J; close; lift. Then servo the held block's bottom over the top of
//! the tower (a block height above it), lower it blind to just above it (once
//! close, the held block and the tower are one blob in both images), open, and
//! lift the hand clear, blind.
//!
//! Why the rotation is servoed separately rather than through a 4-DOF J: the
//! wrist yaw turns the fingers about the hand point, so it does not move the
//! point the 3x3 J maps, and the fingertips' image angle barely depends on the
//! position motors over the short distance of the final approach. A 4x4 J would
//! couple a unitless angle to pixel errors (a weighting to choose) and spend a
//! fourth probe and estimator capacity on entries that are about zero. The
//! angle loop is a secant (1-D Broyden) update of the measured degrees per
//! count, started by one probe.
//!
//! Everything is in picture coordinates p = (x_L, x_R, y_L). Heights are in
//! units of a block's own image height (its vertical edge vector in both
//! images), so nothing needs the cameras' scale.
//!
//! ## Layout
//!
//! The task is a small state machine: [`Phase`] is where it is, and each
//! phase that has data of its own carries it. The phases live beside the
//! data they work on: [`servoed`] (approach, carry: the shared
//! [`ServoLoop`] does the probing, learning, steps and stopping rules),
//! [`yaw`] (the yaw probe and the turns), [`zed_check`], [`blind`] (descent,
//! lift, lowering, release); [`view`] is what the task sees and tracks;
//! [`params`] its tunables.
//!
//! ## The scene, the vision and the rules (moved here from ARCHITECTURE.md)
//!
//! - `rig.blocks` turns the simulated scene into cubes and a gripper
//!   (`rigs/src/sim/blocks.rs`: pure contact rules for grasps, pushes, drops,
//!   placing and toppling; `rigs/src/sim/stacking.rs`: setup, hand, rendering of
//!   opaque shaded solids with painter's-order occlusion). `Rig::grip` and
//!   `Rig::gripper_counts` are the gripper; `GroundTruth::blocks` gives the
//!   recorder the towers and the events, which decide success and the failure
//!   kind (`trial.rs`, `score_blocks`).
//! - `vision/src/blocks/`: the block extractor: fingertips, block and tower
//!   silhouettes with centroids, vertical vectors and top edges, a held block
//!   (its side fits; else centred between the pads across and between its
//!   silhouette's ends along the vertical through them; else only its convex hull's
//!   centroid, when a finger breaks its outline), and the centroid of the
//!   held block's whole silhouette, pads included. The block, its pads and
//!   the finger in front move as one, so that centroid keeps its offset from
//!   the block's centre between wrist turns: the task records the offset at
//!   the grasp (from the block as seen on the table before the descent),
//!   whenever the extractor reads the held block, and at each turn over the
//!   tower (which leaves the centre in place), and carries the block on it
//!   in an image where the pads and fingers hide too much for a reading. A
//!   silhouette that would put the block on a standing block's track is
//!   that block's. A side's outline may bend
//!   into a second straight part (a shallow neighbour near a face-on view)
//!   only past an end of the first: a part among the first's points is the
//!   small step where a tower's cubes do not line up. A silhouette is a
//!   hexagon of two vertical sides with two sides over the top and two under;
//!   where that fits no box and nothing hides part of it, one chain may have
//!   three sides when the other has one: a cube seen face-on low in the view,
//!   where perspective sets the top face's depth edges beside its far edge,
//!   nearly in line with the front face's vertical edges.
//! - This task, a phase machine (probe,
//!   yaw probe, approach, align, zed check, blind descent, close, lift, carry,
//!   turn, blind lowering, release, lift). Close to the tower the held block and
//!   the tower are one blob in the images, so the last move down is blind, like
//!   the descent onto a block; the tower is tracked by its top block. After
//!   each release and lift the task looks at the tower: the highest top
//!   standing on the base's footprint, in block heights, must have grown by
//!   one; half a block short in both images, it ends the trial `toppled`
//!   itself (and a finished tower's height is in the converged detail). Before
//!   each blind move the zed motor alone moves up and J's zed column is measured
//!   again (`zed_check_counts`). A zed move translates the hand without turning
//!   it, so each image's motion is measured on a fingertip fitted cleanly at
//!   both ends where there is one: a pad merged with the block below, or a
//!   sliver beside its finger, would put pixels of error into the column, and
//!   the long blind descent multiplies them. After the descent the task
//!   looks before it grips: where an image shows both fingertips cleanly
//!   at both ends of it and they stopped more than a quarter of the block's
//!   height short of its centre (or past it) along the descent's own image
//!   motion, that fraction of the descent is made again, once, at most half
//!   of it (`descent-finished` among the recoveries). The column is vertical, so the
//!   empty hand's check runs along the image of the vertical, which the block
//!   below shows: a motion more than 3 degrees off it (a fingertip
//!   mismeasured at one end) keeps only its part along it. Where both
//!   fingertips merge with the block in both images, so that neither camera
//!   shows the fingertip line to turn by, the zed check is made first and the
//!   hand turns up there. Where the held block is not made
//!   out at the top of the check (a pad merged flat with one of its faces),
//!   the lowering starts from where J says the check took it; after the lift,
//!   from where J says the lift took it; after the turn over the tower, from
//!   where it was last seen (a turn does not move it). The lowering is
//!   planned on the column the check measured above it, and lower down a
//!   vertical move's image is shorter (perspective: the held block is seen
//!   a few percent taller than the tower's top block below it): its image
//!   motion is scaled by the ratio of the block's image height halfway down
//!   the lowering to that halfway up the check, linear in the image row
//!   between the held block and the tower's top block
//!   (`blind::perspective_ratio`). The goal over
//!   the tower is a block and a half up the tower's vertical (its direction
//!   from the tower, which stands still; its length from the held block, whose
//!   own direction the fingers make swing by degrees). A servo step that
//!   overshoots its goal and lands at least half as far past it halves the
//!   next step's gain (`servo::Damping`); one that does not doubles it back:
//!   on a J half the true one the servo would swing about the goal for its
//!   whole move budget. Where a feature is briefly hidden or merged with
//!   another block in an image, the task coasts on J's prediction for at most
//!   `max_coast_moves` moves, learns nothing from them, and rejects a feature
//!   far from that prediction. A block on the table merged in an image with
//!   another tracked block, or hidden behind it, is where it was last seen
//!   alone; a view within `track_radius` of a block's own image heights
//!   of its track is that block (a height scales with the view, where a
//!   pixel radius would not). Where an image shows one fingertip only, the hand is that
//!   fingertip less its offset from the midpoint as last seen with both (the
//!   offsets hold until the wrist turns or the gripper moves). The wrist yaw
//!   is servoed on its own loop from one camera (the left, else the right
//!   where the left loses the fingertip line; a secant gain per camera), not
//!   through a 4x4 J: yaw turns the fingers about the hand point, so J's yaw
//!   column is zero. A cube's faces are alike, so a turn goes to the nearest
//!   alignment the wrist can reach within its limits (near a limit, a quarter
//!   turn the other way). Shared servo plumbing (bounds, image
//!   limits, one clamped law step, step damping) is in `servo`.

mod blind;
mod params;
mod servoed;
mod view;
mod yaw;
mod zed_check;

#[cfg(test)]
mod tests;

pub use params::StackBlocksParams;

use crate::servo::{LoopRules, ServoLoop, Settle};
use crate::{Decision, MoveKind, Outcome, RigState, StereoObservation, Task, TaskProbe};
use blind::Blind;
use nalgebra::Point2;
use uvs_controllers::ServoLaw;
use uvs_estimators::JacobianEstimator;
use uvs_params::Checked;
use uvs_rig_api::GripperCommand;
use view::{Coast, Grasp, HandFeature, Scene, column};
use yaw::{Align, Turn, Yaw, YawProbe};
use zed_check::ZedCheck;

/// Where the task is, with the data of the phase.
#[derive(Debug, Clone)]
enum Phase {
    /// Probing the position motors (eq. 6); then the yaw probe.
    Probe,
    /// The yaw probe was sent; measure its turn.
    YawProbe(YawProbe),
    /// Servo the fingertips over block `plan[step]`.
    Approach,
    /// Turn the hand to the block's edge.
    Align(Align),
    /// The zed check was sent from the turn, where neither camera saw the
    /// fingertip line over the block: read it, and turn up there.
    AlignAbove(ZedCheck),
    /// Blind moves still to send (nothing is servoed), then the next phase.
    Blind(Blind),
    /// The zed check over the block was sent: read it, then plan the blind
    /// descent onto the block from here.
    Descend(ZedCheck),
    /// Close the gripper.
    Close,
    /// The gripper was closed: check it holds something, then lift.
    Closed,
    /// Servo the held block over the tower.
    Carry,
    /// Over the tower, turn the held block to the tower's top edges (left
    /// image) so that the tower stays one box; then lower it blind.
    Turn(Turn),
    /// The zed check over the tower was sent: read it, then lower blind.
    Lower(ZedCheck),
    /// The held block is over the tower's top: open the gripper.
    Release,
    /// The gripper was opened: lift the empty hand.
    Released,
}

/// Which of the rig's motors the task commands how.
#[derive(Debug, Clone, Default)]
struct Motors {
    /// Indices (into the rig's motors) of the position motors, which the
    /// servo loop's J maps.
    position: Vec<usize>,
    /// Index of the wrist yaw, turned on its own.
    yaw: Option<usize>,
}

/// The blocks to pick up, in order, how far along the plan is, and the
/// image-guided moves spent on each.
#[derive(Debug, Clone, Default)]
struct Plan {
    order: Vec<usize>,
    step: usize,
    moves_per_block: Vec<usize>,
}

/// The stacking task, holding its servo loop (the 3x3 position J's
/// estimator, and the law).
pub struct StackBlocks {
    params: Checked<StackBlocksParams>,
    /// Damped goals are named by (holding, the plan's step).
    servo: ServoLoop<HandFeature, (bool, usize)>,
    phase: Phase,
    motors: Motors,
    scene: Scene,
    plan: Plan,
    /// The hand holds a block.
    holding: bool,
    grasp: Grasp,
    yaw: Yaw,
    coast: Coast,
    /// Each image's (left, right) fingertips and their midpoint as last seen
    /// together since the last turn or grip: a lone fingertip stands for the
    /// midpoint by its offset from it then.
    pads_seen: [Option<[Point2<f64>; 3]>; 2],
}

impl StackBlocks {
    /// A task with its estimator and law (both for the position motors).
    /// (`params` checked once, by [`ParamGuard::check`](uvs_params::ParamGuard::check).)
    pub fn new(
        params: Checked<StackBlocksParams>,
        estimator: Box<dyn JacobianEstimator>,
        law: Box<dyn ServoLaw>,
    ) -> Self {
        let rules = LoopRules {
            max_stalled_moves: params.max_stalled_moves,
            max_reprobes: 0,
            divergence_factor: None,
            settle: Some(Settle {
                within_px: params.settle_px,
                moves: params.settle_moves,
            }),
            implausible_px: Some(params.outlier_px),
            reprobe_prediction_error: None,
        };
        Self {
            servo: ServoLoop::new(estimator, law, rules),
            params,
            phase: Phase::Probe,
            motors: Motors::default(),
            scene: Scene::default(),
            plan: Plan::default(),
            holding: false,
            grasp: Grasp::default(),
            yaw: Yaw::default(),
            coast: Coast::default(),
            pads_seen: [None; 2],
        }
    }

    fn finish(outcome: Outcome, detail: impl Into<String>) -> Decision {
        Decision::Finish {
            outcome,
            detail: detail.into(),
        }
    }

    /// The number of commanded motors.
    fn k(&self) -> usize {
        self.motors.position.len() + usize::from(self.motors.yaw.is_some())
    }

    /// A full command from counts of the position motors.
    fn position_delta(&self, counts: &[i32]) -> Vec<i32> {
        let mut delta = vec![0; self.k()];
        for (&i, &c) in self.motors.position.iter().zip(counts) {
            delta[i] = c;
        }
        delta
    }

    /// Count an image-guided move against the current block.
    fn servo_move(&mut self, delta: Vec<i32>) -> Decision {
        if let Some(m) = self.plan.moves_per_block.get_mut(self.plan.step) {
            *m += 1;
        }
        Decision::Move {
            delta,
            kind: MoveKind::Servo,
        }
    }

    /// The first capture: which motor is which, the blocks and the plan.
    fn start(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<(), (Outcome, String)> {
        self.motors.yaw = rig.motors.iter().position(|m| m.name == "yaw");
        self.yaw.start = self.motors.yaw.map(|y| rig.positions[y]);
        self.motors.position = (0..rig.motors.len())
            .filter(|&i| Some(i) != self.motors.yaw)
            .collect();
        self.plan_blocks(observation)
            .map_err(|e| (Outcome::LostFeatures, e))
    }

    /// Probe the position motors one at a time (eq. 6); then the yaw probe,
    /// or straight to the approach where the hand is not turned.
    fn probe(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let hand = self
            .hand(observation)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        self.learn(Some(hand));
        let bounds = crate::servo::bounds(rig, &self.motors.position);
        match self
            .servo
            .next_probe(hand.0, column(&hand.1), &self.params.probe_counts, &bounds)
        {
            Ok(Some(counts)) => {
                return Ok(Decision::Move {
                    delta: self.position_delta(&counts),
                    kind: MoveKind::Probe,
                });
            }
            Ok(None) => {}
            Err(e) => return Err((Outcome::ProbeFailed, e.to_string())),
        }
        if self.motors.yaw.is_none() || !self.params.align_yaw {
            self.phase = Phase::Approach;
            return self.decide_inner(observation, rig);
        }
        self.start_yaw_probe(observation)
    }

    /// The decision in the current phase (each phase's handler sets the
    /// next phase; one that moves on at once decides again from there).
    fn decide_inner(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        if self.scene.tracks.is_empty() {
            self.start(observation, rig)?;
        }
        match self.phase.clone() {
            Phase::Probe => self.probe(observation, rig),
            Phase::YawProbe(probe) => self.yaw_probe(observation, rig, probe),
            Phase::Approach => self.approach(observation, rig),
            Phase::Align(align) => self.align(observation, rig, align),
            Phase::AlignAbove(check) => {
                self.read_zed_check(observation, &check);
                self.phase = Phase::Align(Align {
                    approached: check.predicted,
                    checked_above: true,
                    last_turn: None,
                });
                self.decide_inner(observation, rig)
            }
            Phase::Blind(blind) => self.blind(observation, rig, blind),
            Phase::Descend(check) => {
                self.read_zed_check(observation, &check);
                self.start_descent(observation, rig, check.predicted)
            }
            Phase::Close => match self.finish_descent(observation, rig)? {
                Some(finishing) => Ok(finishing),
                None => {
                    self.phase = Phase::Closed;
                    Ok(Decision::Grip(GripperCommand::Close))
                }
            },
            Phase::Closed => self.closed(observation, rig),
            Phase::Carry => self.carry(observation, rig),
            Phase::Turn(turn) => self.turn(observation, rig, turn),
            Phase::Lower(check) => {
                self.read_zed_check(observation, &check);
                self.lower(observation, rig, Some(&check))
            }
            Phase::Release => Ok(self.release()),
            Phase::Released => self.released(observation, rig),
        }
    }
}

impl Task for StackBlocks {
    fn decide(&mut self, observation: &StereoObservation, rig: RigState<'_>) -> Decision {
        if !self.holding {
            self.remember_pads(observation);
        }
        let decision = match self.decide_inner(observation, rig) {
            Ok(d) => d,
            Err((outcome, detail)) => Self::finish(outcome, detail),
        };
        // A turn or a grip moves the fingertips about the midpoint.
        let regrips = match &decision {
            Decision::Move { delta, .. } => self
                .motors
                .yaw
                .is_some_and(|y| delta.get(y).is_some_and(|&c| c != 0)),
            Decision::Grip(_) => true,
            _ => false,
        };
        if regrips {
            self.pads_seen = [None; 2];
        }
        decision
    }

    fn snapshot(&self) -> TaskProbe {
        TaskProbe {
            image_error_px: self.servo.error().cloned(),
            jacobian: self.servo.jacobian().cloned(),
            limit_violations: self.servo.counts().limit_violations,
            moves_per_block: self.plan.moves_per_block.clone(),
            counts: self.servo.counts().clone(),
            upright_deg: [None; 2],
            jacobian_motors: Some(self.motors.position.clone()),
            decided_on: None,
        }
    }
}
