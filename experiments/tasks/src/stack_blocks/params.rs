//! [`StackBlocksParams`]: the stacking task's tunables, their defaults
//! and their validation (at load, before any trial runs).

use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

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
    /// A block seen further than this from where it was last seen is a
    /// different block, in the block's own image heights (blocks set apart
    /// on the table stand about a block apart; a height scales with the
    /// view, where pixels do not).
    pub track_radius: f64,
    /// The held block's image height may differ from what it was on the
    /// table by at most this factor (it is nearer the cameras when lifted);
    /// a block on the table's, from what it was, too (it is then not alone
    /// in the view). Larger: a held block merged with the tower in an image
    /// passes for the held block alone.
    pub max_held_scale: f64,
    /// A hand point made from a lone fingertip farther than this (plus the
    /// predicted motion's length) from where J predicts the last move took
    /// the hand is a mismeasured feature and is not taken, pixels; a zed
    /// check pairs fingertips within twice this of the reference motion.
    /// (Whether a move is learnt from is the estimator's own outlier gate,
    /// `guards.outlier_px` of the group's estimator.)
    pub outlier_px: f64,
    /// A fingertip whose fit residual is above this is not cleanly fitted
    /// (merged with a block, or a sliver beside its finger), pixels. A clean
    /// fit is a twentieth of a pixel; a merged pad, several.
    pub clean_pad_px: f64,
    /// The empty hand's zed check keeps only its motion along the image of
    /// the vertical (the block below shows it) where it runs more than this
    /// off it, degrees. The column is vertical (the RTX's, and the sim's), so
    /// a zed move's image motion runs along the image of the vertical.
    /// Measured on the empty hand's 395 checks over the second 200 layouts,
    /// it runs within 1.5 degrees of the block's vertical in 95 % of them
    /// (perspective: the hand is above the block; and the fits). A few run
    /// 4-9 degrees off: a fingertip mismeasured at one end. Two descents
    /// planned on such a column hit the block.
    pub off_vertical_deg: f64,
    /// A yaw turn of at most this many `yaw_tolerance_deg` is small: the
    /// image angle is near linear in the counts over it, and a secant gain
    /// plans it to within the tolerance, so a small last turn counts as
    /// aligned even where no camera sees the result.
    pub small_turn_tolerances: f64,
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
            track_radius: 1.0,
            max_held_scale: 1.4,
            outlier_px: 10.0,
            clean_pad_px: 1.0,
            off_vertical_deg: 3.0,
            small_turn_tolerances: 3.0,
        }
    }
}

impl ParamGuard for StackBlocksParams {
    /// The number of motors the task's probes and J cover.
    type Context = usize;

    /// Check values the task cannot run with, for `motors` position motors.
    fn check_ref(&self, motors: usize) -> Result<(), ParamError> {
        let bad = |k: &str, m: String| Err(ParamError::new(k, m));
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
            ("track_radius", self.track_radius),
            ("settle_px", self.settle_px),
            ("outlier_px", self.outlier_px),
            ("clean_pad_px", self.clean_pad_px),
            ("small_turn_tolerances", self.small_turn_tolerances),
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
        if !(self.max_held_scale.is_finite() && self.max_held_scale > 1.0) {
            return bad(
                "max_held_scale",
                format!("must be a number above 1, got {}", self.max_held_scale),
            );
        }
        if !(self.off_vertical_deg > 0.0 && self.off_vertical_deg < 90.0) {
            return bad(
                "off_vertical_deg",
                format!(
                    "must be between 0 and 90 degrees, got {}",
                    self.off_vertical_deg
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_params_name_the_key() {
        let p = StackBlocksParams {
            release_gap: 2.0,
            ..StackBlocksParams::default()
        };
        let key =
            |p: &StackBlocksParams, motors| p.check_ref(motors).map_err(|e| e.key().to_string());
        assert_eq!(key(&p, 3), Err("release_gap".into()));
        assert_eq!(
            key(&StackBlocksParams::default(), 4),
            Err("probe_counts".into())
        );
        let p = StackBlocksParams {
            max_held_scale: 0.9,
            ..StackBlocksParams::default()
        };
        assert_eq!(key(&p, 3), Err("max_held_scale".into()));
        assert!(StackBlocksParams::default().check(3).is_ok());
    }
}
