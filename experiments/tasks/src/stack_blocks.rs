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

use super::servo::{self, Step};
use super::{
    Decision, MoveKind, Outcome, RigState, StatusCounts, StereoObservation, Task, TaskProbe,
};
use crate::stereo_point;
use nalgebra::{DVector, Point2, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use uvs_controllers::ServoLaw;
use uvs_estimators::{JacobianEstimator, probe_jacobian};
use uvs_rig_api::GripperCommand;
use uvs_vision::{FINGERTIP_0, FINGERTIP_1, HAND, LONE_FINGERTIP, Observation};

/// Parameters of the stacking task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct StackBlocksParams {
    /// Probe move sizes of the position motors (every commanded motor but
    /// "yaw", in the rig's order), counts, one motor at a time (eq. 6).
    pub probe_counts: Vec<i32>,
    /// The wrist yaw probe, counts: measures the fingertip line's image turn per count.
    pub yaw_probe_counts: i32,
    /// Turn the hand to match the block's edge before grasping (false: never
    /// turn, to show what misaligned grasps do).
    pub align_yaw: bool,
    /// The rotation is done when the fingertip line is this close to the
    /// block's edge in the left image, degrees.
    pub yaw_tolerance_deg: f64,
    /// Most rotation moves per grasp.
    pub max_yaw_moves: usize,
    /// Servoing over a block or the tower is done within this error, pixels.
    pub approach_tolerance_px: f64,
    /// Servoing the held block over the tower (before it is lowered blind)
    /// is done within this error, pixels.
    pub tolerance_px: f64,
    /// Before grasping, the fingertips stop this many block heights above the
    /// block's top face (then go down blind to its centre).
    pub pregrasp_height: f64,
    /// The held block is servoed to this many block heights above the
    /// tower's top, then lowered blind by J (closer, it and the tower are one
    /// blob in the images).
    pub carry_height: f64,
    /// The gap left under the held block when it is released, block heights.
    pub release_gap: f64,
    /// After releasing, the hand rises this many block heights; after
    /// grasping, the held block rises to this many above the tower's top.
    pub lift_height: f64,
    /// Before each blind move down (onto a block, onto the tower), the "zed"
    /// motor alone moves by this many counts (up: positive) and J's zed
    /// column is measured again from the hand feature's image motion (0:
    /// move on the J the servo left). The motion must be long against the
    /// held block's few pixels of measurement error, which the blind move
    /// scales up: at 80 counts (about 30 px) a 5 px error made a lowering 12 %
    /// short; much higher, the check lifts the features out of sight.
    pub zed_check_counts: i32,
    /// The placement goal is shifted sideways (along x in both images) by this
    /// many block heights: 0 for stacking; large values make blocks topple.
    pub place_offset: f64,
    /// A closed gripper reading fewer counts than this holds nothing: the grasp missed.
    pub empty_gripper_counts: i32,
    /// Most image-guided moves spent on one block before giving up.
    pub max_moves_per_block: usize,
    /// Laws that can keep features inside the images keep them this far from the border, pixels.
    pub image_margin_px: f64,
    /// Stalled after this many steps in a row that round to zero counts.
    pub max_stalled_moves: usize,
    /// A servo that has stayed within this error for `settle_moves` moves in
    /// a row is done too, pixels: a held block's centroid is measured less
    /// well than `tolerance_px` (a finger hides part of it), and the servo
    /// would otherwise chase the measurement's noise.
    pub settle_px: f64,
    /// See `settle_px`.
    pub settle_moves: usize,
    /// While carried, the held block may go unseen for this many moves in a
    /// row (it passes another block in an image); the servo goes on from
    /// where J says the moves took it.
    pub max_coast_moves: usize,
    /// A block seen further than this from where it was last seen is a different block, pixels.
    pub track_radius_px: f64,
}

impl Default for StackBlocksParams {
    fn default() -> Self {
        Self {
            probe_counts: vec![60, 80, 40],
            yaw_probe_counts: 80,
            align_yaw: true,
            yaw_tolerance_deg: 1.5,
            max_yaw_moves: 8,
            approach_tolerance_px: 2.0,
            tolerance_px: 1.0,
            pregrasp_height: 1.5,
            carry_height: 1.5,
            release_gap: 0.15,
            lift_height: 2.0,
            zed_check_counts: 160,
            place_offset: 0.0,
            empty_gripper_counts: 30,
            max_moves_per_block: 60,
            image_margin_px: 20.0,
            max_stalled_moves: 3,
            settle_px: 3.0,
            settle_moves: 3,
            max_coast_moves: 2,
            track_radius_px: 60.0,
        }
    }
}

impl StackBlocksParams {
    /// Check values the task cannot run with, for `motors` position motors.
    pub fn validate(&self, motors: usize) -> Result<(), (String, String)> {
        let bad = |k: &str, m: String| Err((k.to_string(), m));
        if self.probe_counts.len() != motors {
            return bad(
                "probe_counts",
                format!(
                    "needs one probe size per position motor (every motor but yaw): \
                     {motors} motors, {} sizes",
                    self.probe_counts.len()
                ),
            );
        }
        if self.probe_counts.contains(&0) {
            return bad(
                "probe_counts",
                "a probe of 0 counts measures nothing".into(),
            );
        }
        if self.yaw_probe_counts == 0 {
            return bad(
                "yaw_probe_counts",
                "a probe of 0 counts measures nothing".into(),
            );
        }
        for (k, v) in [
            ("yaw_tolerance_deg", self.yaw_tolerance_deg),
            ("approach_tolerance_px", self.approach_tolerance_px),
            ("tolerance_px", self.tolerance_px),
            ("pregrasp_height", self.pregrasp_height),
            ("carry_height", self.carry_height),
            ("release_gap", self.release_gap),
            ("lift_height", self.lift_height),
            ("track_radius_px", self.track_radius_px),
            ("settle_px", self.settle_px),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(k, format!("must be a positive number, got {v}"));
            }
        }
        if self.zed_check_counts < 0 {
            return bad(
                "zed_check_counts",
                format!(
                    "must be zero or positive (up, away from the block), got {}",
                    self.zed_check_counts
                ),
            );
        }
        if !self.place_offset.is_finite() {
            return bad("place_offset", "must be a number".into());
        }
        if self.release_gap >= self.carry_height {
            return bad(
                "release_gap",
                format!(
                    "must be below carry_height ({}): the block is lowered to it",
                    self.carry_height
                ),
            );
        }
        if self.max_moves_per_block == 0 || self.max_yaw_moves == 0 {
            return bad(
                "max_moves_per_block",
                "move budgets must be at least 1".into(),
            );
        }
        Ok(())
    }
}

/// One block (or the tower) as one camera sees it.
#[derive(Debug, Clone, Copy)]
struct BlockView {
    centroid: Point2<f64>,
    /// Image of the block's vertical extent, bottom to top, pixels (v down).
    vertical: Vector2<f64>,
    /// Image angles of its top edges, degrees in [0, 180).
    edges: [Option<f64>; 2],
}

impl BlockView {
    fn top(&self) -> Point2<f64> {
        self.centroid + self.vertical / 2.0
    }

    fn bottom(&self) -> Point2<f64> {
        self.centroid - self.vertical / 2.0
    }
}

/// The blocks one camera sees, sorted by image x.
fn blocks_in(o: &Observation) -> Vec<BlockView> {
    (0..)
        .map_while(|i| {
            let c = o.point(&format!("block_{i}_centroid"))?;
            let v = o.line(&format!("block_{i}_vertical"))?;
            let edge = |k: usize| {
                o.line(&format!("block_{i}_edge_{k}"))
                    .map(|l| line_angle(l.start, l.end))
            };
            Some(BlockView {
                centroid: c.position,
                vertical: v.end - v.start,
                edges: [edge(0), edge(1)],
            })
        })
        .collect()
}

/// The blocks one camera sees standing on the table while the hand is empty:
/// with the fingertips merged into its outline, the vision reports a block
/// on the table as held.
fn table_blocks_in(o: &Observation) -> Vec<BlockView> {
    let mut views = blocks_in(o);
    if let (Some(c), Some(v)) = (o.point("held_centroid"), o.line("held_vertical")) {
        let edge = |name: &str| o.line(name).map(|l| line_angle(l.start, l.end));
        views.push(BlockView {
            centroid: c.position,
            vertical: v.end - v.start,
            edges: [edge("held_edge_0"), edge("held_edge_1")],
        });
    }
    views
}

/// Angle of the line through a and b, degrees in [0, 180).
fn line_angle(a: Point2<f64>, b: Point2<f64>) -> f64 {
    let d = b - a;
    d.y.atan2(d.x).to_degrees().rem_euclid(180.0)
}

/// `a - b` for line angles (mod 180), in [-90, 90).
fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + 90.0).rem_euclid(180.0) - 90.0
}

/// A block the task keeps track of: where it was last seen in each image.
#[derive(Debug, Clone, Copy)]
struct Track {
    left: Point2<f64>,
    right: Point2<f64>,
}

/// The held block's image height may differ from what it was on the table
/// by at most this factor (it is nearer the cameras when lifted); a block on
/// the table's, from what it was, too (it is then not alone in the view).
const MAX_HELD_SCALE: f64 = 1.4;

/// Of a (left, right) pair, the one for the right image or the left.
fn in_image<T>((left, right): (T, T), of_right: bool) -> T {
    if of_right { right } else { left }
}

/// Whether image heights `a` and `b` are within `MAX_HELD_SCALE` of each other.
fn similar_height(a: f64, b: f64) -> bool {
    (1.0 / MAX_HELD_SCALE..=MAX_HELD_SCALE).contains(&(a / b.max(1e-9)))
}

/// A measured image motion farther than this (plus the predicted motion's
/// length) from J's prediction is not learnt from, pixels.
const OUTLIER_PX: f64 = 10.0;

/// A fingertip whose fit residual is above this is not cleanly fitted
/// (merged with a block, or a sliver beside its finger), pixels. A clean fit
/// is a twentieth of a pixel; a merged pad, several.
const CLEAN_PAD_PX: f64 = 1.0;

/// A zed check move under way: where it started and what it measures.
#[derive(Clone, Debug)]
struct ZedCheck {
    /// The hand point before the move.
    before: Vector3<f64>,
    /// The zed motor's column in J.
    column: usize,
    /// The move's counts.
    counts: i32,
    /// Each image's fingertips before the move (none while holding).
    pads: [PadsSeen; 2],
    /// The image of the vertical beside the empty hand, in p: the vertical
    /// extent of the block below it, to grasp.
    vertical: Option<Vector3<f64>>,
}

/// The column is vertical (the RTX's, and the sim's), so a zed move's image
/// motion runs along the image of the vertical, which the block below the
/// hand shows. Measured on the empty hand's 395 checks over the second 200
/// layouts, its motion runs within 1.5 degrees of the block's vertical in
/// 95 % of them (perspective: the hand is above the block; and the fits).
/// A few run 4-9 degrees off: a fingertip mismeasured at one end. Two
/// descents planned on such a column hit the block.
const OFF_VERTICAL_DEG: f64 = 3.0;

/// `motion`, a zed move's image motion in p; or, where it runs more than
/// `OFF_VERTICAL_DEG` off `vertical` (the image of the vertical, in p),
/// its part along it.
fn along_vertical(motion: Vector3<f64>, vertical: Vector3<f64>) -> Vector3<f64> {
    let along = vertical * (motion.dot(&vertical) / vertical.norm_squared().max(1e-9));
    let off = (motion - along).norm();
    if off > along.norm() * OFF_VERTICAL_DEG.to_radians().tan() {
        along
    } else {
        motion
    }
}

/// One image's cleanly fitted fingertips (see `CLEAN_PAD_PX`) and the
/// fitted midpoint of both, where seen.
type PadsSeen = (Vec<Point2<f64>>, Option<Point2<f64>>);

/// The fingertips seen in one image (none where it saw nothing).
fn clean_pads(seen: Option<&Observation>) -> PadsSeen {
    let Some(seen) = seen else {
        return (Vec::new(), None);
    };
    let pads = [FINGERTIP_0, FINGERTIP_1, LONE_FINGERTIP]
        .iter()
        .filter_map(|&name| seen.point(name))
        .filter(|p| p.residual_px <= CLEAN_PAD_PX)
        .map(|p| p.position)
        .collect();
    (pads, seen.point(HAND).map(|p| p.position))
}

/// The image motion of a fingertip seen cleanly `before` and `now`: of the
/// pairings, the one nearest `reference` (the midpoint's motion, or J's
/// prediction), if within `2 * OUTLIER_PX` of it. A zed move translates the
/// hand without turning it, so each fingertip moves as the midpoint does.
/// The bound allows for the reference's own error (a merged midpoint's few
/// pixels; J's column over the move, and in the right image the left
/// image's y for its own) while a pairing of different fingertips is off
/// by their spacing, some 40 px or more where both are seen apart.
fn pad_motion(
    before: &[Point2<f64>],
    now: &[Point2<f64>],
    reference: Vector2<f64>,
) -> Option<Vector2<f64>> {
    before
        .iter()
        .flat_map(|b| now.iter().map(move |a| a - b))
        .min_by(|m, n| (m - reference).norm().total_cmp(&(n - reference).norm()))
        .filter(|m| (m - reference).norm() <= 2.0 * OUTLIER_PX)
}

/// A yaw turn of at most this many `yaw_tolerance_deg` is small: the image
/// angle is near linear in the counts over it, and a secant gain plans it
/// to within the tolerance.
const SMALL_TURN_TOLERANCES: f64 = 3.0;

/// The hand feature and its value in p.
type Hand = (HandFeature, Vector3<f64>);
/// A block in the left and the right image.
type Views = (BlockView, BlockView);

/// Which hand feature a move's image change was measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HandFeature {
    /// The fingertips' midpoint (empty hand).
    Fingertips,
    /// The held block's bottom-face centre.
    HeldBottom,
    /// Not seen: predicted from the last move (never learnt from).
    Predicted,
    /// The fingertips' midpoint, from the one fingertip seen in an image
    /// (see [`StackBlocks::partly_seen_hand`]).
    LoneFingertip,
}

/// Where the task is.
#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Probing the position motors (eq. 6); then the yaw probe.
    Probe,
    /// The yaw probe was sent; measure its turn.
    YawProbe,
    /// Servo the fingertips over block `plan[step]`.
    Approach,
    /// Turn the hand to the block's edge.
    Align,
    /// The zed check was sent from the turn, where neither camera saw the
    /// fingertip line over the block: read it, and turn up there.
    AlignAbove,
    /// Blind moves still to send (nothing is servoed), then `next`.
    Blind(Vec<Vec<i32>>, Box<Phase>),
    /// Plan the blind descent onto the block from here.
    Descend,
    /// Close the gripper.
    Close,
    /// The gripper was closed: check it holds something, then lift.
    Closed,
    /// Servo the held block over the tower.
    Carry,
    /// Over the tower, turn the held block to the tower's top edges (left
    /// image) so that the tower stays one box; then lower it blind.
    Turn,
    /// The zed check over the tower was sent: read it, then lower blind.
    Lower,
    /// The held block is over the tower's top: open the gripper.
    Release,
    /// The gripper was opened: lift the empty hand.
    Released,
}

/// The stacking task, holding its estimator (the 3x3 position J) and law.
pub struct StackBlocks {
    params: StackBlocksParams,
    estimator: Box<dyn JacobianEstimator>,
    law: Box<dyn ServoLaw>,
    phase: Phase,
    /// Indices (into the rig's motors) of the position motors and of the yaw.
    position_motors: Vec<usize>,
    yaw_motor: Option<usize>,
    /// The yaw's counts at the start.
    start_yaw: Option<i32>,
    probes: (Vec<DVector<f64>>, Vec<DVector<f64>>),
    /// Blocks by their index at the start (sorted by image x); `None` once held or stacked.
    tracks: Vec<Option<Track>>,
    /// The tower: the track of the block at its bottom, which follows the
    /// tower's top block once blocks are placed on it.
    base: usize,
    /// The blocks to pick up, in order, and how far along the plan is.
    plan: Vec<usize>,
    step: usize,
    /// The hand feature and its value before the last position move, and that move.
    last: Option<(HandFeature, Vector3<f64>, DVector<f64>)>,
    /// The hand holds a block.
    holding: bool,
    /// The zed check under way, if any.
    zed_check: Option<ZedCheck>,
    /// The zed check before this block's descent is done: the hand turned
    /// above it, where the fingertips stand clear of the block.
    checked_above: bool,
    /// The grasped block's vertical extent in p, seen before the descent
    /// (the lift does not need to see it in the fingers).
    block_height: Vector3<f64>,
    /// The same, in each image (left, right).
    grasped_vertical: (Vector2<f64>, Vector2<f64>),
    /// The held block's vertical as last measured in the hand (left, right).
    held_vertical_seen: (Option<Vector2<f64>>, Option<Vector2<f64>>),
    /// The tower as last seen while the held block is carried (left, right).
    tower_seen: Option<Views>,
    /// The tower's top block where the last block was set down (left, right).
    tower_placed: Option<Views>,
    /// The tracked blocks as last seen alone (left, right).
    last_seen: Vec<Option<Views>>,
    /// Where the held block was last seen (left, right image), to tell it
    /// from the blocks standing still.
    held: Option<Track>,
    /// Yaw: degrees of fingertip-line turn per count in each image (left,
    /// right), the angles before the last yaw move and that move.
    yaw_gain: [f64; 2],
    last_yaw: Option<([Option<f64>; 2], f64)>,
    yaw_moves: usize,
    /// The held block's edge angle in the left image when last seen (at
    /// first the fingertip line's as last seen before the grasp), and
    /// `turned_since_grasp` then: where the edge is when nothing shows it.
    held_angle: (f64, i32),
    /// Yaw counts turned since the approach to the block held ended.
    turned_since_grasp: i32,
    /// Yaw moves made before the current turn over the tower (the turns
    /// while carrying one block share `max_yaw_moves`).
    turn_from: usize,
    moves_per_block: Vec<usize>,
    stalled: usize,
    /// Moves in a row within `settle_px`.
    settled: usize,
    /// Moves in a row made on a predicted held block, and the held block
    /// as last seen.
    coasted: usize,
    /// The length of the last coasted move as J predicts it, pixels.
    coasted_px: f64,
    held_last: Option<Views>,
    /// Only the wrist has turned since the held block was last seen (the
    /// turn over the tower): it is still about where `held_last` has it.
    turned_in_place: bool,
    /// The empty hand where the approach ended: the turn to the block's
    /// edge is about the hand point, so it is still there when the turned
    /// fingertips merge with a block in an image.
    approached: Option<Hand>,
    /// Each image's (left, right) fingertips and their midpoint as last seen
    /// together since the last turn or grip: a lone fingertip stands for the
    /// midpoint by its offset from it then.
    pads_seen: [Option<[Point2<f64>; 3]>; 2],
    /// The next servo step's image error is cut to this length, pixels.
    step_limit_px: Option<f64>,
    /// Step damping per servo goal: (holding, the plan's step).
    damping: servo::Damping<(bool, usize)>,
    error: Option<DVector<f64>>,
    limit_violations: usize,
    statuses: StatusCounts,
}

impl StackBlocks {
    /// A task with its estimator and law (both for the position motors).
    pub fn new(
        params: StackBlocksParams,
        estimator: Box<dyn JacobianEstimator>,
        law: Box<dyn ServoLaw>,
    ) -> Self {
        Self {
            params,
            estimator,
            law,
            phase: Phase::Probe,
            position_motors: Vec::new(),
            yaw_motor: None,
            start_yaw: None,
            probes: (Vec::new(), Vec::new()),
            tracks: Vec::new(),
            base: 0,
            plan: Vec::new(),
            step: 0,
            last: None,
            holding: false,
            zed_check: None,
            checked_above: false,
            block_height: Vector3::zeros(),
            grasped_vertical: (Vector2::zeros(), Vector2::zeros()),
            held_vertical_seen: (None, None),
            tower_seen: None,
            tower_placed: None,
            last_seen: Vec::new(),
            held: None,
            yaw_gain: [0.0; 2],
            last_yaw: None,
            yaw_moves: 0,
            held_angle: (0.0, 0),
            turned_since_grasp: 0,
            turn_from: 0,
            moves_per_block: Vec::new(),
            stalled: 0,
            settled: 0,
            coasted: 0,
            coasted_px: 0.0,
            held_last: None,
            turned_in_place: false,
            approached: None,
            pads_seen: [None; 2],
            step_limit_px: None,
            damping: servo::Damping::default(),
            error: None,
            limit_violations: 0,
            statuses: StatusCounts::default(),
        }
    }

    fn finish(outcome: Outcome, detail: impl Into<String>) -> Decision {
        Decision::Finish {
            outcome,
            detail: detail.into(),
        }
    }

    fn side(observation: &StereoObservation, right: bool) -> Result<&Observation, String> {
        let (side, name) = if right {
            (&observation.right, "right")
        } else {
            (&observation.left, "left")
        };
        side.as_ref().map_err(|e| format!("{name} camera: {e}"))
    }

    /// p of a named point seen in both images.
    fn stereo(observation: &StereoObservation, name: &str) -> Result<Vector3<f64>, String> {
        Ok(stereo_point(
            &servo::point(&observation.left, "left", name)?,
            &servo::point(&observation.right, "right", name)?,
            observation.image_height,
        ))
    }

    /// The hand feature the current phase servos, in p.
    fn hand(&self, observation: &StereoObservation) -> Result<(HandFeature, Vector3<f64>), String> {
        if self.holding {
            let (l, r) = self.held_views(observation)?;
            Ok((
                HandFeature::HeldBottom,
                stereo_point(&l.bottom(), &r.bottom(), observation.image_height),
            ))
        } else {
            Self::stereo(observation, HAND)
                .map(|p| (HandFeature::Fingertips, p))
                .or_else(|e| {
                    self.partly_seen_hand(observation)
                        .filter(|&(_, p)| !self.unlike_prediction(p))
                        .ok_or(e)
                })
        }
    }

    /// Whether `p`, the hand feature now, is farther from where J predicts
    /// the last move took it than that move's predicted length (plus
    /// `OUTLIER_PX`): a mismeasured feature (merged with another block in
    /// an image), not a motion.
    fn unlike_prediction(&self, p: Vector3<f64>) -> bool {
        self.predicted()
            .is_some_and(|(predicted, motion)| (p - predicted).norm() > motion.norm() + OUTLIER_PX)
    }

    /// Where J predicts the last position move took the hand feature, and
    /// that motion.
    fn predicted(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let (_, before, dm) = self.last.as_ref()?;
        let motion = self.estimator.jacobian()? * dm;
        let motion = Vector3::from_column_slice(motion.as_slice());
        Some((before + motion, motion))
    }

    /// The hand feature now, or the empty hand where the approach left it
    /// (only turned since then) when the turn has hidden a fingertip, or the
    /// held block where it was last seen when the turn over the tower has
    /// merged a pad flat with one of its faces.
    fn hand_over_block(&self, observation: &StereoObservation) -> Result<Hand, String> {
        self.hand(observation).or_else(|e| match self.approached {
            Some(hand) if !self.holding => Ok(hand),
            _ => self.held_as_last_seen(observation).ok_or(e),
        })
    }

    /// The held block as last seen, while only the wrist has turned since.
    fn held_as_last_seen(&self, observation: &StereoObservation) -> Option<Hand> {
        let (l, r) = self
            .held_last
            .filter(|_| self.holding && self.turned_in_place)?;
        let bottom = stereo_point(&l.bottom(), &r.bottom(), observation.image_height);
        Some((HandFeature::HeldBottom, bottom))
    }

    /// The empty hand's point when an image sees one fingertip only (the
    /// other merged with a block, or hidden behind its finger). Since the
    /// last turn or grip the fingertips keep their offsets from the midpoint
    /// in each image (but for perspective, a pixel or two), so the midpoint is
    /// the lone fingertip less its offset as last seen; of the two
    /// fingertips it is the one that puts the midpoint nearer J's prediction
    /// (or, with none, that was nearer where this one is). With no offsets on
    /// record, the right image's lone fingertip stands for the midpoint: the
    /// other is hidden straight behind the near finger, which hangs along
    /// the image of the vertical, so both have about the same image x, and
    /// p takes only x from the right image.
    fn partly_seen_hand(&self, observation: &StereoObservation) -> Option<Hand> {
        let height = observation.image_height;
        let predicted = self.predicted().map(|(p, _)| p);
        let view = |right: bool| -> Option<Point2<f64>> {
            let seen = Self::side(observation, right).ok()?;
            if let Some(hand) = seen.point(HAND) {
                return Some(hand.position);
            }
            let lone = seen.point(LONE_FINGERTIP)?.position;
            let Some([a, b, mid]) = self.pads_seen[usize::from(right)] else {
                return right.then_some(lone);
            };
            let miss = |pad: Point2<f64>| {
                let hand = lone + (mid - pad);
                let p = stereo_point(&hand, &hand, height);
                match predicted {
                    Some(q) if right => (p.y - q.y).abs(),
                    Some(q) => (p.x - q.x).hypot(p.z - q.z),
                    None => (lone - pad).norm(),
                }
            };
            let pad = if miss(a) <= miss(b) { a } else { b };
            Some(lone + (mid - pad))
        };
        Some((
            HandFeature::LoneFingertip,
            stereo_point(&view(false)?, &view(true)?, height),
        ))
    }

    /// Record each image's fingertips and midpoint where both are seen.
    fn remember_pads(&mut self, observation: &StereoObservation) {
        for right in [false, true] {
            let Ok(seen) = Self::side(observation, right) else {
                continue;
            };
            if let (Some(a), Some(b), Some(mid)) = (
                seen.point(FINGERTIP_0),
                seen.point(FINGERTIP_1),
                seen.point(HAND),
            ) {
                self.pads_seen[usize::from(right)] = Some([a.position, b.position, mid.position]);
            }
        }
    }

    /// A p-space vector from an image vector in each camera (v down -> y_L up).
    fn p_vector(left: Vector2<f64>, right: Vector2<f64>) -> Vector3<f64> {
        Vector3::new(left.x, right.x, -left.y)
    }

    /// One held block's height straight up over the tower, in p: the
    /// direction of the tower's vertical (a block standing still, its sides
    /// fitted along their whole length) with the length of the held block's.
    /// The held block's own direction comes from sides the fingers cut short
    /// and swings by degrees from frame to frame; the goal above the tower,
    /// a block and a half up it, would swing by pixels with it.
    fn block_up(held: Views, tower: Views) -> Vector3<f64> {
        let along = |h: BlockView, t: BlockView| match t.vertical.try_normalize(1e-9) {
            Some(dir) => dir * h.vertical.norm(),
            None => h.vertical,
        };
        Self::p_vector(along(held.0, tower.0), along(held.1, tower.1))
    }

    /// The held block's vertical in one image as last measured in the hand,
    /// else as seen on the table before the grasp (farther from the
    /// cameras, so a little shorter).
    fn held_vertical(&self, right: bool) -> Vector2<f64> {
        in_image(self.held_vertical_seen, right).unwrap_or(in_image(self.grasped_vertical, right))
    }

    /// The held block in both images: the extractor's `held_*` features when
    /// it saw the fingertips on a block, else the one block that is not
    /// standing where a block on the table was seen (the fingertips pressed
    /// flat against the faces can hide in the block's outline).
    fn held_views(&self, observation: &StereoObservation) -> Result<Views, String> {
        let one = |right: bool| -> Result<BlockView, String> {
            let o = Self::side(observation, right)?;
            let camera = if right { "right" } else { "left" };
            let grasped = self.held_vertical(right);
            if let Some(c) = o.point("held_centroid") {
                // Without a vertical of its own (a finger hides too much of it), that.
                let vertical = o.line("held_vertical").map_or(grasped, |v| v.end - v.start);
                // Far taller or shorter than the block was on the table, it
                // is not the held block alone (it touches the tower in this
                // image): not seen.
                if similar_height(vertical.norm(), grasped.norm()) {
                    return Ok(BlockView {
                        centroid: c.position,
                        vertical,
                        edges: [None, None],
                    });
                }
            }
            let radius = self.params.track_radius_px;
            let standing: Vec<Point2<f64>> = self
                .tracks
                .iter()
                .flatten()
                .map(|t| if right { t.right } else { t.left })
                .collect();
            let moving: Vec<BlockView> = blocks_in(o)
                .into_iter()
                .filter(|b| standing.iter().all(|s| (b.centroid - s).norm() > radius))
                .collect();
            match moving.as_slice() {
                [b] => Ok(*b),
                [] => Err(format!("{camera} camera: no held block")),
                _ => {
                    // Several candidates: the one nearest where the held block was.
                    let last = self
                        .held
                        .map(|t| if right { t.right } else { t.left })
                        .ok_or_else(|| {
                            format!(
                                "{camera} camera: {} candidates for the held block",
                                moving.len()
                            )
                        })?;
                    moving
                        .into_iter()
                        .min_by(|a, b| {
                            (a.centroid - last)
                                .norm()
                                .total_cmp(&(b.centroid - last).norm())
                        })
                        .ok_or_else(|| format!("{camera} camera: no held block"))
                }
            }
        };
        Ok((one(false)?, one(true)?))
    }

    /// Find tracked block `index` in both images (nearest to where it was last
    /// seen), update the track, and return the two views. A block on the
    /// table stands still: where an image shows it merged with another
    /// tracked block (the view found is nearer that one's track, or, but for
    /// the tower, which grows, far taller or shorter than it was), or not at
    /// all (hidden behind it), it is as it was last seen alone.
    fn find(&mut self, observation: &StereoObservation, index: usize) -> Result<Views, String> {
        let track =
            self.tracks[index].ok_or_else(|| format!("block {index} is not on the table"))?;
        let radius = self.params.track_radius_px;
        let others: Vec<Track> = (self.tracks.iter().enumerate())
            .filter(|&(i, _)| i != index)
            .filter_map(|(_, t)| *t)
            .collect();
        let at = |t: &Track, right: bool| if right { t.right } else { t.left };
        let last = self.last_seen[index];
        let size = |right: bool| {
            let v = last.filter(|_| index != self.base)?;
            Some(if right { v.1 } else { v.0 }.vertical.norm())
        };
        let alone = |right: bool| -> Result<Option<BlockView>, String> {
            let o = Self::side(observation, right)?;
            let views = if self.holding {
                blocks_in(o)
            } else {
                table_blocks_in(o)
            };
            let here = at(&track, right);
            Ok(views
                .into_iter()
                .map(|v| ((v.centroid - here).norm(), v))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .filter(|(d, v)| {
                    *d <= radius
                        && others
                            .iter()
                            .all(|t| (v.centroid - at(t, right)).norm() >= *d)
                        && size(right).is_none_or(|h| similar_height(v.vertical.norm(), h))
                })
                .map(|(_, v)| v))
        };
        let (left, right) = (alone(false)?, alone(true)?);
        let pick = |seen: Option<BlockView>, stored: Option<BlockView>, camera: &str| {
            seen.or(stored)
                .ok_or_else(|| format!("{camera} camera: block {index} is no longer where it was"))
        };
        let views = (
            pick(left, last.map(|v| v.0), "left")?,
            pick(right, last.map(|v| v.1), "right")?,
        );
        self.tracks[index] = Some(Track {
            left: views.0.centroid,
            right: views.1.centroid,
        });
        self.last_seen[index] = Some(views);
        Ok(views)
    }

    /// The tower's top block in both images. The tower stands still, so
    /// where the held block hides it or merges with it in an image, it is
    /// where it was last seen while this block is carried, or else where the
    /// last block was set down.
    fn tower(&mut self, observation: &StereoObservation) -> Result<Views, String> {
        match self.find(observation, self.base) {
            Ok(views) => {
                self.tower_seen = Some(views);
                Ok(views)
            }
            Err(e) => self.tower_seen.or(self.tower_placed).ok_or(e),
        }
    }

    /// The first capture: the blocks, the tower's base (the middle one) and the order.
    fn plan_blocks(&mut self, observation: &StereoObservation) -> Result<(), String> {
        let left = blocks_in(Self::side(observation, false)?);
        let right = blocks_in(Self::side(observation, true)?);
        if left.len() != right.len() || left.len() < 2 {
            return Err(format!(
                "need the same number (at least 2) of blocks in both images, saw {} left and {} right",
                left.len(),
                right.len()
            ));
        }
        // The blocks lie in a line across both views: the same left-to-right order.
        self.tracks = left
            .iter()
            .zip(&right)
            .map(|(l, r)| {
                Some(Track {
                    left: l.centroid,
                    right: r.centroid,
                })
            })
            .collect();
        self.last_seen = left
            .iter()
            .zip(&right)
            .map(|(l, r)| Some((*l, *r)))
            .collect();
        let n = self.tracks.len();
        self.base = n / 2;
        let mut plan: Vec<usize> = (0..n).filter(|&i| i != self.base).collect();
        plan.sort_by_key(|&i| i.abs_diff(self.base));
        self.plan = plan;
        self.moves_per_block = vec![0; self.plan.len()];
        Ok(())
    }

    fn k(&self) -> usize {
        self.position_motors.len() + usize::from(self.yaw_motor.is_some())
    }

    /// A full command from counts of the position motors.
    fn position_delta(&self, counts: &[i32]) -> Vec<i32> {
        let mut delta = vec![0; self.k()];
        for (&i, &c) in self.position_motors.iter().zip(counts) {
            delta[i] = c;
        }
        delta
    }

    /// Count an image-guided move against the current block.
    fn servo_move(&mut self, delta: Vec<i32>) -> Decision {
        if let Some(m) = self.moves_per_block.get_mut(self.step) {
            *m += 1;
        }
        Decision::Move {
            delta,
            kind: MoveKind::Servo,
        }
    }

    /// Counts that move the hand point by `dp` by the estimated J, split into
    /// moves the per-move bound allows. Blind: nothing looks while they run.
    fn blind_moves(&self, dp: &Vector3<f64>, rig: RigState<'_>) -> Result<Vec<Vec<i32>>, String> {
        let j = self
            .estimator
            .jacobian()
            .ok_or("no Jacobian for a blind move")?;
        let dm = j
            .clone()
            .svd(true, true)
            .solve(&DVector::from_column_slice(dp.as_slice()), 1e-9)
            .map_err(|e| format!("blind move: {e}"))?;
        let largest_step = self
            .position_motors
            .iter()
            .map(|&i| rig.motors[i].max_step)
            .min()
            .unwrap_or(1)
            .max(1);
        let pieces = (dm.amax() / f64::from(largest_step)).ceil().max(1.0) as usize;
        let mut sent = vec![0i32; dm.len()];
        let mut moves = Vec::with_capacity(pieces);
        for piece in 1..=pieces {
            let counts: Vec<i32> = dm
                .iter()
                .zip(&mut sent)
                .map(|(d, s)| {
                    let upto = (d * piece as f64 / pieces as f64).round() as i32;
                    let c = upto - *s;
                    *s = upto;
                    c
                })
                .collect();
            moves.push(self.position_delta(&counts));
        }
        // Check the whole path against the joint ranges before anything moves.
        for (n, &i) in self.position_motors.iter().enumerate() {
            let (m, p) = (&rig.motors[i], rig.positions[i]);
            let end = p + sent[n];
            if end < m.min || end > m.max {
                return Err(format!(
                    "a blind move would take {} to {end} counts, outside {}..={}",
                    m.name, m.min, m.max
                ));
            }
        }
        Ok(moves)
    }

    /// Send the next of a queue of blind moves, or move on to `then` when the
    /// queue is empty. `hand` is the hand feature now, if it can be seen: the
    /// move's image change is then learnt from at the next capture.
    fn next_blind(
        &mut self,
        mut queue: Vec<Vec<i32>>,
        then: Phase,
        hand: Option<(HandFeature, Vector3<f64>)>,
    ) -> Option<Decision> {
        if queue.is_empty() {
            self.phase = then;
            return None;
        }
        let delta = queue.remove(0);
        let dm = DVector::from_iterator(
            self.position_motors.len(),
            self.position_motors.iter().map(|&i| f64::from(delta[i])),
        );
        self.last = hand.map(|(f, p)| (f, p, dm));
        self.phase = Phase::Blind(queue, Box::new(then));
        Some(self.servo_move(delta))
    }

    /// Plan the blind descent from the hand's place over `block` to its centre
    /// (the fingertips' midpoint at the block's mid height), and start it.
    fn start_descent(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let block = self.plan[self.step];
        let hand = self
            .hand_over_block(observation)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        let (l, r) = self
            .find(observation, block)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        let centre = stereo_point(&l.centroid, &r.centroid, observation.image_height);
        let moves = self
            .blind_moves(&(centre - hand.1), rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        // Once touched, the block and the fingertips are one blob: it is no
        // longer tracked on the table.
        self.tracks[block] = None;
        self.last_seen[block] = None;
        self.block_height = Self::p_vector(l.vertical, r.vertical);
        self.grasped_vertical = (l.vertical, r.vertical);
        self.held_vertical_seen = (None, None);
        self.held = Some(Track {
            left: l.centroid,
            right: r.centroid,
        });
        Ok(self
            .next_blind(moves, Phase::Close, None)
            .unwrap_or(Decision::Grip(GripperCommand::Close)))
    }

    /// Before the blind descent: move the column ("zed") up alone by
    /// `zed_check_counts` and look, then put the measured image motion per count
    /// into J's zed column (a one-column probe, as eq. 6 does for all). The
    /// descent is nearly a pure zed move, so it is the column that must be
    /// right; the servo's long sideways moves do not tell an estimator much
    /// about it. The fingertips are well clear of the block while it is measured.
    fn check_then_descend(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        match self.zed_check_move(observation, rig, Phase::Descend)? {
            Some(d) => Ok(d),
            None => self.start_descent(observation, rig),
        }
    }

    /// The zed check move, with `then` as the phase that reads it; `None`
    /// when checks are off (`zed_check_counts` 0) or there is no zed motor.
    fn zed_check_move(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        then: Phase,
    ) -> Result<Option<Decision>, (Outcome, String)> {
        let zed = self
            .position_motors
            .iter()
            .position(|&i| rig.motors[i].name == "zed");
        let counts = self.params.zed_check_counts;
        let (Some(column), true) = (zed, counts != 0) else {
            return Ok(None);
        };
        let hand = self
            .hand_over_block(observation)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        let pads = if self.holding {
            Default::default()
        } else {
            [false, true].map(|right| clean_pads(Self::side(observation, right).ok()))
        };
        // The block to grasp is seen whole below the empty hand. The
        // tower's top, below the held block, is partly hidden by it, and
        // its vertical is no surer than the held block's motion.
        let below = if self.holding {
            None
        } else {
            self.last_seen[self.plan[self.step]]
        };
        let mut step = vec![0; self.position_motors.len()];
        step[column] = counts;
        self.zed_check = Some(ZedCheck {
            before: hand.1,
            column,
            counts,
            pads,
            vertical: below.map(|(l, r)| Self::p_vector(l.vertical, r.vertical)),
        });
        // Where the check move takes the empty hand, should it not be seen there.
        self.approached = self.estimator.jacobian().map(|j| {
            let up = j.column(column) * f64::from(counts);
            (hand.0, hand.1 + Vector3::from_column_slice(up.as_slice()))
        });
        let delta = self.position_delta(&step);
        self.phase = then;
        self.last = None;
        Ok(Some(self.servo_move(delta)))
    }

    /// Put the zed check's measured image motion per count into J's zed
    /// column. Each image's motion is a cleanly fitted fingertip's where
    /// one is seen at both ends, else the hand point's: a fingertip merged
    /// with the block below, or a sliver beside its finger, pulls the
    /// midpoint by pixels, and the long blind descent multiplies the error
    /// of the column.
    fn read_zed_check(&mut self, observation: &StereoObservation) {
        let Some(check) = self.zed_check.take() else {
            return;
        };
        let (Ok((_, now)), Some(j)) = (self.hand(observation), self.estimator.jacobian()) else {
            return;
        };
        let mut motion = now - check.before;
        if !self.holding {
            let up = j.column(check.column) * f64::from(check.counts);
            for (right, (before, mid_before)) in [false, true].into_iter().zip(&check.pads) {
                let (pads, mid) = clean_pads(Self::side(observation, right).ok());
                // The right image's y is not in p: J's left y stands for it.
                let predicted = Vector2::new(in_image((up[0], up[1]), right), -up[2]);
                let reference = match (mid_before, mid) {
                    (Some(b), Some(a)) => a - b,
                    _ => predicted,
                };
                // Without a fingertip seen cleanly at both ends, nor the
                // midpoint fitted at both, this image measured nothing (the
                // hand point stood in for a hidden midpoint): J's own motion.
                let m = pad_motion(before, &pads, reference)
                    .or((mid_before.is_none() || mid.is_none()).then_some(predicted));
                if let Some(m) = m {
                    if right {
                        motion.y = m.x;
                    } else {
                        motion.x = m.x;
                        motion.z = -m.y;
                    }
                }
            }
        }
        if let Some(vertical) = check.vertical {
            motion = along_vertical(motion, vertical);
        }
        let mut j = j.clone();
        j.set_column(
            check.column,
            &DVector::from_column_slice((motion / f64::from(check.counts)).as_slice()),
        );
        self.estimator.initialize(j);
    }

    /// One law step toward `goal` for `hand`, or `None` when within `tolerance`.
    fn servo_to(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        feature: HandFeature,
        hand: Vector3<f64>,
        goal: Vector3<f64>,
        tolerance: f64,
    ) -> Option<Decision> {
        let error = DVector::from_column_slice((goal - hand).as_slice());
        let size = error.amax();
        self.error = Some(error.clone());
        self.settled = if size < self.params.settle_px {
            self.settled + 1
        } else {
            0
        };
        // Arrived on a prediction only after a move shorter than the
        // tolerance: its error is a fraction of that move.
        let arrived = size < tolerance || self.settled > self.params.settle_moves;
        if arrived && (feature != HandFeature::Predicted || self.coasted_px < tolerance) {
            self.settled = 0;
            self.damping = servo::Damping::default();
            return None;
        }
        let budget = self.params.max_moves_per_block;
        if self
            .moves_per_block
            .get(self.step)
            .is_some_and(|&m| m >= budget)
        {
            return Some(Self::finish(
                Outcome::OutOfMoves,
                format!(
                    "{budget} moves on block {}, error {size:.2} px",
                    self.plan[self.step]
                ),
            ));
        }
        let Some(jacobian) = self.estimator.jacobian() else {
            return Some(Self::finish(
                Outcome::ProbeFailed,
                "no Jacobian after probing",
            ));
        };
        let bounds = servo::bounds(rig, &self.position_motors);
        let limits = servo::feature_limits(observation, self.params.image_margin_px);
        let features = DVector::from_column_slice(hand.as_slice());
        let jacobian = jacobian.clone();
        // A step toward a far goal goes at most `step_limit_px` of the way.
        let step_error = match self.step_limit_px.take() {
            Some(limit) if error.norm() > limit => &error * (limit / error.norm()),
            _ => error.clone(),
        } * self.damping.gain((self.holding, self.step), &error);
        let Step {
            counts,
            violated,
            status,
        } = match servo::law_step(
            self.law.as_mut(),
            &step_error,
            &features,
            &jacobian,
            &bounds,
            &limits,
        ) {
            Ok(s) => s,
            Err(e) => return Some(Self::finish(Outcome::LawFailed, e.to_string())),
        };
        self.limit_violations += usize::from(violated);
        self.statuses.law_step(status);
        if counts.iter().all(|&c| c == 0) {
            self.stalled += 1;
            if self.stalled >= self.params.max_stalled_moves {
                return Some(Self::finish(
                    Outcome::Stalled,
                    format!("steps below one count; error {size:.2} px"),
                ));
            }
        } else {
            self.stalled = 0;
        }
        let dm = DVector::from_iterator(counts.len(), counts.iter().map(|&c| f64::from(c)));
        self.last = Some((feature, hand, dm));
        let delta = self.position_delta(&counts);
        Some(self.servo_move(delta))
    }

    /// Learn J from the last position move, if its effect was measured on the
    /// same hand feature. With the hand unseen (`None`) the move is kept: the
    /// next phase may coast on J's prediction of where it went (the first
    /// carry move after the blind lift, when a pad merged flat with a face
    /// hides the held block in an image).
    fn learn(&mut self, now: Option<(HandFeature, Vector3<f64>)>) {
        let Some((f, after)) = now else {
            return;
        };
        // A motion unlike J's prediction is a mismeasured feature (the held
        // block merged with another in an image), not news about J: an
        // update from it can leave J near singular.
        let outlier = self.unlike_prediction(after);
        if let Some((feature, before, dm)) = self.last.take()
            && feature == f
        {
            let dp = DVector::from_column_slice((after - before).as_slice());
            if self.phase == Phase::Probe {
                self.probes.0.push(dm);
                self.probes.1.push(dp);
            } else if !outlier && self.estimator.jacobian().is_some() {
                self.statuses.update(self.estimator.observe(&dm, &dp));
            }
        }
    }

    /// The fingertip line's angle in the left image, degrees in [0, 180).
    fn finger_angle(observation: &StereoObservation) -> Result<f64, String> {
        Self::finger_angles(observation)[0].ok_or_else(|| "left camera: no fingertip line".into())
    }

    /// The fingertip line's angle in each image (left, right), where seen.
    fn finger_angles(observation: &StereoObservation) -> [Option<f64>; 2] {
        [false, true].map(|right| {
            let line = Self::side(observation, right).ok()?.line("fingers")?;
            Some(line_angle(line.start, line.end))
        })
    }

    /// Over the tower: the zed check (J's zed column measured on the held
    /// block, here), then the blind lowering.
    fn check_then_lower(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        match self.zed_check_move(observation, rig, Phase::Lower)? {
            Some(d) => Ok(d),
            None => self.lower(observation, rig, None),
        }
    }

    /// The hand feature where the last move should have taken it (by J),
    /// while it is not seen, at most `max_coast_moves` moves in a row: passing
    /// a block, the hand (or the held block) can merge with it in an image
    /// for a move or two. Nothing is learnt from these moves.
    fn coast(&mut self) -> Option<Hand> {
        if self.coasted >= self.params.max_coast_moves {
            return None;
        }
        let (predicted, motion) = self.predicted()?;
        self.last = None;
        self.coasted += 1;
        self.coasted_px = motion.norm();
        Some((HandFeature::Predicted, predicted))
    }

    /// The hand feature seen now (J learns from the last move), else coasted.
    fn seen_or_coasted(&mut self, observation: &StereoObservation) -> Result<Hand, String> {
        match self.hand(observation) {
            Ok(hand) => {
                self.learn(Some(hand));
                self.coasted = 0;
                Ok(hand)
            }
            Err(e) => self.coast().ok_or(e),
        }
    }

    /// Lower the held block blind to `release_gap` above the tower's top,
    /// then release: near the tower the held block and the tower touch in
    /// the images and are one blob, so there is nothing left to servo on.
    /// Nothing is learnt from these moves either. `predicted`: where the
    /// zed check move took the held block by J, for when it is not made out
    /// at the top of the check (a pad merged flat with one of its faces
    /// makes the block and the pad one box that is not the block).
    fn lower(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        predicted: Option<Hand>,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        let seen = self
            .hand(observation)
            .and_then(|hand| Ok((hand, self.held_views(observation)?)));
        let (hand, (hl, hr)) = match (seen, predicted, self.held_last) {
            (Ok(seen), _, _) => seen,
            (Err(_), Some(hand), Some(views)) => (hand, views),
            (Err(e), _, _) => return Err(lost(e)),
        };
        let (tl, tr) = self.tower(observation).map_err(lost)?;
        let up = Self::block_up((hl, hr), (tl, tr));
        let top = stereo_point(&tl.top(), &tr.top(), observation.image_height);
        let sideways = Vector3::new(up.norm(), up.norm(), 0.0) * self.params.place_offset;
        let goal = top + up * self.params.release_gap + sideways;
        // From now on the tower is tracked by its new top block: the held
        // block resting on the tower's top, with the tower's edges (it was
        // turned to them). Where the vision cannot make out the new tower (a
        // block set down slightly off or turned is no longer one box), the
        // task goes on from there.
        let rest = |held: BlockView, tower: BlockView| BlockView {
            centroid: tower.top() + held.vertical / 2.0,
            vertical: held.vertical,
            edges: tower.edges,
        };
        let (l, r) = (rest(hl, tl), rest(hr, tr));
        self.tracks[self.base] = Some(Track {
            left: l.centroid,
            right: r.centroid,
        });
        self.last_seen[self.base] = Some((l, r));
        self.tower_placed = Some((l, r));
        self.tower_seen = None;
        let moves = self
            .blind_moves(&(goal - hand.1), rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        Ok(self
            .next_blind(moves, Phase::Release, None)
            .unwrap_or_else(|| self.release()))
    }

    /// Open the gripper over the tower.
    fn release(&mut self) -> Decision {
        self.holding = false;
        self.held = None;
        self.phase = Phase::Released;
        Decision::Grip(GripperCommand::Open)
    }

    /// One yaw move turning toward the nearest of `errors` (image degrees,
    /// one per pair of lines that may be made parallel: a cube's faces are
    /// alike) that the wrist can reach within its limits, or `None` when the
    /// turn is done: within tolerance, out of moves, or below one count.
    /// Near a limit the nearest alignment can be out of reach, and another
    /// edge, a quarter turn away, is not.
    fn yaw_step(
        &mut self,
        errors: &[f64],
        gain: f64,
        angles: [Option<f64>; 2],
        rig: RigState<'_>,
    ) -> Option<Decision> {
        let y = self.yaw_motor?;
        let (m, p) = (&rig.motors[y], rig.positions[y]);
        let smallest = |e: &&f64, f: &&f64| e.abs().total_cmp(&f.abs());
        let nearest = *errors.iter().min_by(smallest)?;
        let reachable = |e: &&f64| {
            (f64::from(m.min)..=f64::from(m.max)).contains(&(f64::from(p) + **e / gain).round())
        };
        let error = errors
            .iter()
            .filter(reachable)
            .min_by(smallest)
            .copied()
            .unwrap_or(nearest);
        if nearest.abs() < self.params.yaw_tolerance_deg
            || self.yaw_moves >= self.params.max_yaw_moves
        {
            return None;
        }
        let counts = (error / gain).round().clamp(
            f64::from((m.min - p).max(-m.max_step)),
            f64::from((m.max - p).min(m.max_step)),
        ) as i32;
        if counts == 0 {
            return None;
        }
        self.yaw_moves += 1;
        self.turned_since_grasp += counts;
        self.last_yaw = Some((angles, f64::from(counts)));
        Some(self.yaw_move(counts))
    }

    fn yaw_move(&mut self, counts: i32) -> Decision {
        let mut delta = vec![0; self.k()];
        if let Some(y) = self.yaw_motor {
            delta[y] = counts;
        }
        self.servo_move(delta)
    }

    fn decide_inner(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        if self.tracks.is_empty() {
            self.yaw_motor = rig.motors.iter().position(|m| m.name == "yaw");
            self.start_yaw = self.yaw_motor.map(|y| rig.positions[y]);
            self.position_motors = (0..rig.motors.len())
                .filter(|&i| Some(i) != self.yaw_motor)
                .collect();
            self.plan_blocks(observation).map_err(lost)?;
        }
        let phase = self.phase.clone();
        match phase {
            Phase::Probe => {
                let hand = self.hand(observation).map_err(lost)?;
                self.learn(Some(hand));
                let i = self.probes.0.len();
                if i < self.position_motors.len() {
                    let mut counts = vec![0; self.position_motors.len()];
                    counts[i] = self.params.probe_counts[i];
                    let dm =
                        DVector::from_iterator(counts.len(), counts.iter().map(|&c| f64::from(c)));
                    self.last = Some((hand.0, hand.1, dm));
                    return Ok(Decision::Move {
                        delta: self.position_delta(&counts),
                        kind: MoveKind::Probe,
                    });
                }
                let j = probe_jacobian(&self.probes.0, &self.probes.1)
                    .map_err(|e| (Outcome::ProbeFailed, e.to_string()))?;
                self.estimator.initialize(j);
                if self.yaw_motor.is_none() || !self.params.align_yaw {
                    self.phase = Phase::Approach;
                    return self.decide_inner(observation, rig);
                }
                Self::finger_angle(observation).map_err(lost)?;
                self.last_yaw = Some((
                    Self::finger_angles(observation),
                    f64::from(self.params.yaw_probe_counts),
                ));
                self.phase = Phase::YawProbe;
                let mut delta = vec![0; self.k()];
                if let Some(y) = self.yaw_motor {
                    delta[y] = self.params.yaw_probe_counts;
                }
                Ok(Decision::Move {
                    delta,
                    kind: MoveKind::Probe,
                })
            }
            Phase::YawProbe => {
                let angle = Self::finger_angle(observation).map_err(lost)?;
                let now = Self::finger_angles(observation);
                let (before, counts) = self.last_yaw.take().unwrap_or((now, 1.0));
                let turned = angle_diff(angle, before[0].unwrap_or(angle));
                if (turned / counts).abs() < 1e-4 {
                    return Err((
                        Outcome::ProbeFailed,
                        format!(
                            "the yaw probe of {counts} counts turned the fingertip line by {turned:.3} degrees"
                        ),
                    ));
                }
                // The right image's gain, where it saw the line both times,
                // else the left's (the same sense: both look down on the
                // table); the turns in the right image update it anyway.
                let right = now[1]
                    .zip(before[1])
                    .map(|(a, b)| angle_diff(a, b) / counts);
                self.yaw_gain = [
                    turned / counts,
                    right
                        .filter(|g| g.signum() == turned.signum() && g.abs() >= 1e-4)
                        .unwrap_or(turned / counts),
                ];
                self.phase = Phase::Approach;
                self.decide_inner(observation, rig)
            }
            Phase::Approach => {
                let Some(&block) = self.plan.get(self.step) else {
                    return Err((
                        Outcome::Converged,
                        format!("stacked {} blocks", self.tracks.len()),
                    ));
                };
                let hand = self.seen_or_coasted(observation).map_err(lost)?;
                let (l, r) = self.find(observation, block).map_err(lost)?;
                let up = Self::p_vector(l.vertical, r.vertical);
                let goal = stereo_point(&l.centroid, &r.centroid, observation.image_height)
                    + up * (0.5 + self.params.pregrasp_height);
                if let Some(d) = self.servo_to(
                    observation,
                    rig,
                    hand.0,
                    hand.1,
                    goal,
                    self.params.approach_tolerance_px,
                ) {
                    return Ok(d);
                }
                self.yaw_moves = 0;
                self.turned_since_grasp = 0;
                self.checked_above = false;
                self.approached = Some(hand);
                if self.params.align_yaw && self.yaw_motor.is_some() {
                    self.phase = Phase::Align;
                    self.decide_inner(observation, rig)
                } else {
                    self.check_then_descend(observation, rig)
                }
            }
            Phase::Align => {
                let block = self.plan[self.step];
                let now = Self::finger_angles(observation);
                let last = self.last_yaw.take();
                if let Some((before, counts)) = last {
                    for (c, gain) in self.yaw_gain.iter_mut().enumerate() {
                        let Some((a, b)) = now[c].zip(before[c]) else {
                            continue;
                        };
                        let turned = angle_diff(a, b);
                        // Secant update, only from a move big enough to measure.
                        if counts.abs() >= 5.0 && (turned / counts).signum() == gain.signum() {
                            *gain = turned / counts;
                        }
                    }
                }
                if let Some(a) = now[0] {
                    self.held_angle = (a, self.turned_since_grasp);
                }
                // One camera measures the turn: the left, else the right where
                // the turn has hidden a left fingertip (behind its finger, or
                // on a block) or the block's edges.
                let (l, r) = self.find(observation, block).map_err(lost)?;
                let seen = [l, r]
                    .iter()
                    .zip(now)
                    .enumerate()
                    .find_map(|(c, (view, angle))| {
                        let angle = angle?;
                        let errors: Vec<f64> = view
                            .edges
                            .iter()
                            .flatten()
                            .map(|&e| angle_diff(e, angle))
                            .collect();
                        (!errors.is_empty()).then_some((c, errors))
                    });
                // A last turn of a few tolerances, planned by a measured gain,
                // ends within the tolerance: even unseen, the hand is aligned.
                let small = |(_, counts): ([Option<f64>; 2], f64)| {
                    (counts * self.yaw_gain[0]).abs()
                        <= SMALL_TURN_TOLERANCES * self.params.yaw_tolerance_deg
                };
                let aligned = match seen {
                    Some((camera, errors)) => {
                        match self.yaw_step(&errors, self.yaw_gain[camera], now, rig) {
                            Some(d) => return Ok(d),
                            None => true,
                        }
                    }
                    None => last.is_some_and(small),
                };
                if aligned && self.checked_above {
                    self.start_descent(observation, rig)
                } else if aligned {
                    self.check_then_descend(observation, rig)
                } else {
                    // Both fingertips merge with the block in both images:
                    // make the zed check now, and turn from up there.
                    let above = if self.checked_above {
                        None
                    } else {
                        self.zed_check_move(observation, rig, Phase::AlignAbove)?
                    };
                    above.ok_or_else(|| {
                        lost(format!(
                            "neither camera sees the fingertip line and an edge of block {block}"
                        ))
                    })
                }
            }
            Phase::AlignAbove => {
                self.read_zed_check(observation);
                self.checked_above = true;
                self.phase = Phase::Align;
                self.decide_inner(observation, rig)
            }
            Phase::Turn => {
                // The held block's edge: its own top edges when they are
                // seen, else the fingertip line (the grasp squared the block
                // to the fingers), else where the turns since either was
                // last seen have taken it. The gain is the one the grasp's
                // turn measured: these sources differ by a degree or two.
                let left = Self::side(observation, false).map_err(lost)?;
                let held_edges: Vec<f64> = ["held_edge_0", "held_edge_1"]
                    .iter()
                    .filter_map(|n| left.line(n).map(|l| line_angle(l.start, l.end)))
                    .collect();
                let (anchor, at) = self.held_angle;
                let predicted = anchor + self.yaw_gain[0] * f64::from(self.turned_since_grasp - at);
                let nearest = held_edges.iter().copied().min_by(|a, b| {
                    angle_diff(*a, predicted)
                        .abs()
                        .total_cmp(&angle_diff(*b, predicted).abs())
                });
                let measured = nearest.or_else(|| Self::finger_angle(observation).ok());
                if let Some(m) = measured {
                    self.held_angle = (m, self.turned_since_grasp);
                }
                let angle = measured.unwrap_or(predicted);
                self.last_yaw = None;
                let candidates = if held_edges.is_empty() {
                    vec![angle]
                } else {
                    held_edges
                };
                let (l, _) = self.tower(observation).map_err(lost)?;
                let errors: Vec<f64> = l
                    .edges
                    .iter()
                    .flatten()
                    .flat_map(|&e| candidates.iter().map(move |&h| angle_diff(e, h)))
                    .collect();
                let gain = self.yaw_gain[0];
                match self.yaw_step(&errors, gain, [Some(angle), None], rig) {
                    Some(d) => Ok(d),
                    // Turning moves the block a little if it was not
                    // grasped at its centre: servo over the tower again.
                    None if self.yaw_moves > self.turn_from => {
                        self.turned_in_place = true;
                        self.phase = Phase::Carry;
                        self.decide_inner(observation, rig)
                    }
                    None => {
                        self.turned_in_place = true;
                        self.check_then_lower(observation, rig)
                    }
                }
            }
            Phase::Blind(queue, next) => {
                let hand = self.hand(observation).ok();
                self.learn(hand);
                match self.next_blind(queue, *next, hand) {
                    Some(d) => Ok(d),
                    None => self.decide_inner(observation, rig),
                }
            }
            Phase::Descend => {
                self.read_zed_check(observation);
                self.start_descent(observation, rig)
            }
            Phase::Lower => {
                self.read_zed_check(observation);
                let predicted = self.approached.take();
                self.lower(observation, rig, predicted)
            }
            Phase::Close => {
                self.phase = Phase::Closed;
                Ok(Decision::Grip(GripperCommand::Close))
            }
            Phase::Closed => {
                let block = self.plan[self.step];
                let held = rig.gripper.unwrap_or(0);
                if held < self.params.empty_gripper_counts {
                    return Err((
                        Outcome::MissedGrasp,
                        format!("the gripper closed on nothing over block {block} ({held} counts)"),
                    ));
                }
                self.holding = true;
                self.turned_in_place = false;
                self.yaw_moves = 0;
                // Clear the tower (step + 1 blocks) by lift_height: the
                // carry moves sideways, and a held block lower than its
                // carry height over the tower overlaps it in the images.
                let lift = self.params.lift_height + (self.step + 1) as f64;
                let moves = self
                    .blind_moves(&(self.block_height * lift), rig)
                    .map_err(|e| (Outcome::LawFailed, e))?;
                let hand = self.hand(observation).ok();
                self.next_blind(moves, Phase::Carry, hand)
                    .map_or_else(|| self.decide_inner(observation, rig), Ok)
            }
            Phase::Carry => {
                let seen = self
                    .hand(observation)
                    .and_then(|h| Ok((h, self.held_views(observation)?)));
                let (hand, (hl, hr)) = match seen {
                    Ok((hand, views)) => {
                        self.held = Some(Track {
                            left: views.0.centroid,
                            right: views.1.centroid,
                        });
                        self.learn(Some(hand));
                        self.coasted = 0;
                        // Only a vertical like the block's on the table: one
                        // far taller is the held block merged with another in
                        // that image (measured against the last one seen, a
                        // run of such could creep up).
                        let measured = |right: bool| {
                            let o = Self::side(observation, right).ok()?;
                            let v = o.line("held_vertical").map(|v| v.end - v.start)?;
                            let table = in_image(self.grasped_vertical, right);
                            similar_height(v.norm(), table.norm()).then_some(v)
                        };
                        self.held_vertical_seen = (
                            measured(false).or(self.held_vertical_seen.0),
                            measured(true).or(self.held_vertical_seen.1),
                        );
                        self.held_last = Some(views);
                        self.turned_in_place = false;
                        (hand, views)
                    }
                    // Passing another block the held one may merge with it
                    // in an image for a move or two: go on from where the
                    // last move should have taken it (by J), a few moves;
                    // after the turn over the tower, from where it was.
                    Err(e) => match (self.held_last, self.coast()) {
                        (Some(views), Some(hand)) => (hand, views),
                        (Some(views), None) if self.turned_in_place => {
                            let hand = self.held_as_last_seen(observation);
                            self.turned_in_place = false;
                            (hand.ok_or_else(|| lost(e))?, views)
                        }
                        _ => return Err(lost(e)),
                    },
                };
                let (l, r) = self.tower(observation).map_err(lost)?;
                let up = Self::block_up((hl, hr), (l, r));
                let top = stereo_point(&l.top(), &r.top(), observation.image_height);
                let sideways = Vector3::new(up.norm(), up.norm(), 0.0) * self.params.place_offset;
                let over = top + up * self.params.carry_height + sideways;
                // Steps of at most a block height in the images: a long
                // step on an estimated J can dip the held block onto the
                // tower's image (or the tower) on the way.
                self.step_limit_px = Some(up.norm());
                if let Some(d) = self.servo_to(
                    observation,
                    rig,
                    hand.0,
                    hand.1,
                    over,
                    self.params.tolerance_px,
                ) {
                    return Ok(d);
                }
                if self.params.align_yaw && self.yaw_motor.is_some() {
                    self.turn_from = self.yaw_moves;
                    self.last_yaw = None;
                    self.phase = Phase::Turn;
                    return self.decide_inner(observation, rig);
                }
                self.check_then_lower(observation, rig)
            }
            Phase::Release => Ok(self.release()),
            Phase::Released => {
                // Lift the empty hand clear of the tower, blind: the open
                // fingertips still touch the tower in the images.
                let mut moves = self
                    .blind_moves(&(self.block_height * self.params.lift_height), rig)
                    .map_err(|e| (Outcome::LawFailed, e))?;
                // And turn the wrist back to where it was at the start, where
                // both cameras saw both fingertips: turned to the tower's
                // edges, one camera may look along the fingers.
                if let (Some(y), Some(start)) = (self.yaw_motor, self.start_yaw) {
                    let m = &rig.motors[y];
                    let mut left = start.clamp(m.min, m.max) - rig.positions[y];
                    while left != 0 {
                        let c = left.clamp(-m.max_step, m.max_step);
                        let mut delta = vec![0; self.k()];
                        delta[y] = c;
                        moves.push(delta);
                        left -= c;
                    }
                }
                self.step += 1;
                self.next_blind(moves, Phase::Approach, None)
                    .map_or_else(|| self.decide_inner(observation, rig), Ok)
            }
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
                .yaw_motor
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
            image_error_px: self.error.clone(),
            jacobian: self.estimator.jacobian().cloned(),
            limit_violations: self.limit_violations,
            moves_per_block: self.moves_per_block.clone(),
            statuses: self.statuses.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zed_move_is_measured_on_the_fingertip_seen_at_both_ends() {
        // Seen alone before (the other hidden), both after; the reference
        // (J's prediction) is 8 px off the true motion of (1, -47).
        let before = [Point2::new(532.0, 295.0)];
        let now = [Point2::new(533.0, 248.0), Point2::new(543.0, 203.0)];
        let m = pad_motion(&before, &now, Vector2::new(8.0, -57.0));
        assert!(
            m.is_some_and(|m| (m - Vector2::new(1.0, -47.0)).norm() < 1e-9),
            "{m:?}"
        );
        // A pairing of different fingertips, off the reference by their
        // spacing, is no measurement.
        let far = pad_motion(&before, &now[1..], Vector2::new(1.0, -47.0));
        assert!(far.is_none(), "{far:?}");
        assert!(pad_motion(&[], &now, Vector2::zeros()).is_none());
    }

    #[test]
    fn a_zed_motion_off_the_vertical_keeps_only_its_part_along_it() {
        let vertical = Vector3::new(2.0, -1.0, 50.0);
        // 1 px off over 57: within the tolerance, kept as measured.
        let near = Vector3::new(3.28, -1.14, 57.0);
        assert_eq!(along_vertical(near, vertical), near);
        // 8 px sideways in the left image (x), as a mismeasured fingertip
        // gives: only the part along the vertical is kept.
        let off = Vector3::new(10.28, -1.14, 57.0);
        let kept = along_vertical(off, vertical);
        assert!(kept.cross(&vertical).norm() < 1e-9, "{kept:?}");
        assert!((kept.dot(&vertical) - off.dot(&vertical)).abs() < 1e-9);
    }

    #[test]
    fn line_angles_wrap_at_180_degrees() {
        assert!((angle_diff(179.0, 1.0) + 2.0).abs() < 1e-9);
        assert!((angle_diff(1.0, 179.0) - 2.0).abs() < 1e-9);
        assert!((angle_diff(100.0, 10.0) + 90.0).abs() < 1e-9);
        let a = line_angle(Point2::new(0.0, 0.0), Point2::new(-1.0, -1.0));
        assert!((a - 45.0).abs() < 1e-9, "{a}");
    }

    #[test]
    fn bad_params_name_the_key() {
        let p = StackBlocksParams {
            release_gap: 2.0,
            ..StackBlocksParams::default()
        };
        assert_eq!(p.validate(3).map_err(|e| e.0), Err("release_gap".into()));
        assert_eq!(
            StackBlocksParams::default().validate(4).map_err(|e| e.0),
            Err("probe_counts".into())
        );
        assert!(StackBlocksParams::default().validate(3).is_ok());
    }
}
