//! The zed check: before each blind move down (onto a block, onto the
//! tower), the column ("zed") alone moves up by `zed_check_counts` and the
//! task looks, then puts the measured image motion per count into J's zed
//! column (a one-column probe, as eq. 6 does for all). The descent is
//! nearly a pure zed move, so it is the column that must be right; the
//! servo's long sideways moves do not tell an estimator much about it.
//!
//! Each image's motion is a cleanly fitted fingertip's where one is seen at
//! both ends ([`pad_motion`]), else the hand point's: a fingertip merged
//! with the block below, or a sliver beside its finger, pulls the midpoint
//! by pixels, and the long blind descent multiplies the error of the
//! column. Over a block, only the part of the motion along the image of
//! the vertical is kept where it runs off it ([`along_vertical`]).

use super::view::{Hand, column, in_image, p_vector};
use super::{Phase, StackBlocks};
use crate::{Decision, Outcome, RigState, StereoObservation};
use nalgebra::{Point2, Vector2, Vector3};
use uvs_vision::{FINGERTIP_0, FINGERTIP_1, HAND, LONE_FINGERTIP, Observation};

/// A zed check move under way: where it started and what it measures.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct ZedCheck {
    /// The hand point before the move.
    pub(super) before: Vector3<f64>,
    /// The zed motor's column in J.
    pub(super) column: usize,
    /// The move's counts.
    pub(super) counts: i32,
    /// Each image's fingertips before the move (none while holding).
    pub(super) pads: [PadsSeen; 2],
    /// The image of the vertical beside the empty hand, in p: the vertical
    /// extent of the block below it, to grasp.
    pub(super) vertical: Option<Vector3<f64>>,
    /// Where the check move takes the hand by J, should it not be seen
    /// there.
    pub(super) predicted: Option<Hand>,
}

/// `motion`, a zed move's image motion in p; or, where it runs more than
/// `off_deg` degrees off `vertical` (the image of the vertical, in p), its
/// part along it.
pub(super) fn along_vertical(
    motion: Vector3<f64>,
    vertical: Vector3<f64>,
    off_deg: f64,
) -> Vector3<f64> {
    let along = vertical * (motion.dot(&vertical) / vertical.norm_squared().max(1e-9));
    let off = (motion - along).norm();
    if off > along.norm() * off_deg.to_radians().tan() {
        along
    } else {
        motion
    }
}

/// One image's cleanly fitted fingertips and the fitted midpoint of both,
/// where seen.
pub(super) type PadsSeen = (Vec<Point2<f64>>, Option<Point2<f64>>);

/// The fingertips seen in one image with a fit residual of at most
/// `clean_px` (none where it saw nothing), and the midpoint.
pub(super) fn clean_pads(seen: Option<&Observation>, clean_px: f64) -> PadsSeen {
    let Some(seen) = seen else {
        return (Vec::new(), None);
    };
    let pads = [FINGERTIP_0, FINGERTIP_1, LONE_FINGERTIP]
        .iter()
        .filter_map(|&name| seen.point(name))
        .filter(|p| p.residual_px <= clean_px)
        .map(|p| p.position)
        .collect();
    (pads, seen.point(HAND).map(|p| p.position))
}

/// The image motion of a fingertip seen cleanly `before` and `now`: of the
/// pairings, the one nearest `reference` (the midpoint's motion, or J's
/// prediction), if within `within_px` of it (twice the outlier gate). A zed
/// move translates the hand without turning it, so each fingertip moves as
/// the midpoint does. The bound allows for the reference's own error (a
/// merged midpoint's few pixels; J's column over the move, and in the right
/// image the left image's y for its own) while a pairing of different
/// fingertips is off by their spacing, some 40 px or more where both are
/// seen apart.
pub(super) fn pad_motion(
    before: &[Point2<f64>],
    now: &[Point2<f64>],
    reference: Vector2<f64>,
    within_px: f64,
) -> Option<Vector2<f64>> {
    before
        .iter()
        .flat_map(|b| now.iter().map(move |a| a - b))
        .min_by(|m, n| (m - reference).norm().total_cmp(&(n - reference).norm()))
        .filter(|m| (m - reference).norm() <= within_px)
}

impl StackBlocks {
    /// The zed check move, with `then` making the phase that reads it from
    /// the check; `None` when checks are off (`zed_check_counts` 0) or
    /// there is no zed motor. `approached`: the empty hand where the
    /// approach left it, should the fingertips not be made out now.
    pub(super) fn zed_check_move(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        approached: Option<Hand>,
        then: fn(ZedCheck) -> Phase,
    ) -> Result<Option<Decision>, (Outcome, String)> {
        let zed = self
            .motors
            .position
            .iter()
            .position(|&i| rig.motors[i].name == "zed");
        let counts = self.params.zed_check_counts;
        let (Some(column), true) = (zed, counts != 0) else {
            return Ok(None);
        };
        let hand = self
            .hand_over_block(observation, approached)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        let pads = if self.holding {
            Default::default()
        } else {
            [false, true].map(|right| {
                clean_pads(
                    Self::side(observation, right).ok(),
                    self.params.clean_pad_px,
                )
            })
        };
        // The block to grasp is seen whole below the empty hand. The
        // tower's top, below the held block, is partly hidden by it, and
        // its vertical is no surer than the held block's motion.
        let below = if self.holding {
            None
        } else {
            self.scene.last_seen[self.plan.order[self.plan.step]]
        };
        let mut step = vec![0; self.motors.position.len()];
        step[column] = counts;
        // Where the check move takes the hand, should it not be seen there.
        let predicted = self.servo.jacobian().map(|j| {
            let up = j.column(column) * f64::from(counts);
            (hand.0, hand.1 + Vector3::from_column_slice(up.as_slice()))
        });
        let check = ZedCheck {
            before: hand.1,
            column,
            counts,
            pads,
            vertical: below.map(|(l, r)| p_vector(l.vertical, r.vertical)),
            predicted,
        };
        let delta = self.position_delta(&step);
        self.phase = then(check);
        self.servo.forget_move();
        Ok(Some(self.servo_move(delta)))
    }

    /// Put the zed check's measured image motion per count into J's zed
    /// column (see the module's doc).
    pub(super) fn read_zed_check(&mut self, observation: &StereoObservation, check: &ZedCheck) {
        let (Ok((_, now)), Some(j)) = (self.hand(observation), self.servo.jacobian()) else {
            return;
        };
        let mut motion = now - check.before;
        if !self.holding {
            let up = j.column(check.column) * f64::from(check.counts);
            for (right, (before, mid_before)) in [false, true].into_iter().zip(&check.pads) {
                let (pads, mid) = clean_pads(
                    Self::side(observation, right).ok(),
                    self.params.clean_pad_px,
                );
                // The right image's y is not in p: J's left y stands for it.
                let predicted = Vector2::new(in_image((up[0], up[1]), right), -up[2]);
                let reference = match (mid_before, mid) {
                    (Some(b), Some(a)) => a - b,
                    _ => predicted,
                };
                // Without a fingertip seen cleanly at both ends, nor the
                // midpoint fitted at both, this image measured nothing (the
                // hand point stood in for a hidden midpoint): J's own motion.
                let m = pad_motion(before, &pads, reference, 2.0 * self.params.outlier_px)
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
            motion = along_vertical(motion, vertical, self.params.off_vertical_deg);
        }
        let mut j = j.clone();
        j.set_column(check.column, &column(&(motion / f64::from(check.counts))));
        self.servo.set_jacobian(j);
    }

    /// Before the blind descent onto the block: the zed check, read in
    /// [`Phase::Descend`], or with checks off the descent now.
    pub(super) fn check_then_descend(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        approached: Option<Hand>,
    ) -> Result<Decision, (Outcome, String)> {
        match self.zed_check_move(observation, rig, approached, Phase::Descend)? {
            Some(d) => Ok(d),
            None => self.start_descent(observation, rig, approached),
        }
    }

    /// Over the tower: the zed check (J's zed column measured on the held
    /// block, here), read in [`Phase::Lower`], then the blind lowering.
    pub(super) fn check_then_lower(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        match self.zed_check_move(observation, rig, None, Phase::Lower)? {
            Some(d) => Ok(d),
            None => self.lower(observation, rig, None),
        }
    }
}
