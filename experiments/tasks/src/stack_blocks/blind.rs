//! Blind moves: where the images cannot guide the hand, it moves by the
//! estimated J alone ([`StackBlocks::blind_moves`]), in pieces the
//! per-move bound allows, queued in [`Blind`]: the descent onto a block
//! (the fingertips and the block are one blob once they touch), the lift
//! after the grasp, the lowering onto the tower (the held block and the
//! tower are one blob when close) and the lift after the release.

use super::view::{BlockView, Descent, Hand, Track, column, p_vector};
use super::zed_check::ZedCheck;
use super::{Phase, StackBlocks};
use crate::{Decision, Outcome, RigState, StereoObservation};
use nalgebra::{DVector, Point2, Vector3};
use uvs_rig_api::GripperCommand;
use uvs_vision::{FINGERTIP_0, FINGERTIP_1, Observation};

/// The largest fraction of a blind descent the look before the grip adds
/// (or takes back): a column off by more than half is not what it sees.
const MAX_DESCENT_CORRECTION: f64 = 0.5;

/// The fingertips' midpoint in one image where both are seen with a fit
/// residual of at most `clean_px`.
fn clean_midpoint(seen: Option<&Observation>, clean_px: f64) -> Option<Point2<f64>> {
    let seen = seen?;
    let tip = |name| seen.point(name).filter(|p| p.residual_px <= clean_px);
    let (a, b) = (tip(FINGERTIP_0)?, tip(FINGERTIP_1)?);
    Some(Point2::from((a.position.coords + b.position.coords) / 2.0))
}

/// Blind moves still to send (nothing is servoed), then the phase `then`.
#[derive(Debug, Clone)]
pub(super) struct Blind {
    /// Full commands (every motor), in order.
    pub(super) queue: Vec<Vec<i32>>,
    /// The phase after the last of them.
    pub(super) then: Box<Phase>,
}

/// The image of a vertical move shrinks as the block goes down (away from
/// the camera, lower in its view): the image length of a vertical segment
/// scales with the magnification where it is, and so does a block's own
/// image height. Between the held block (`held`, seen at the top of the
/// zed check) and the tower's top block below it (`tower`, a box for the
/// whole tower or for its top block: its height in held blocks rounds to
/// the number of blocks in it), the block's image height is taken as linear
/// in the image row. The ratio of that height halfway down a lowering of
/// `lower_px` to the height halfway up the check's `check_up_px` (the span
/// J's zed column was measured over) is the share of its planned image
/// motion the lowering makes. `None` where the two are not a block or more
/// apart in the image, or a length is not positive.
pub(super) fn perspective_ratio(
    held: BlockView,
    tower: BlockView,
    check_up_px: f64,
    lower_px: f64,
) -> Option<f64> {
    let s_held = held.vertical.norm();
    let blocks = (tower.vertical.norm() / s_held).round().max(1.0);
    let s_tower = tower.vertical.norm() / blocks;
    let (y_held, y_tower) = (held.centroid.y, tower.centroid.y);
    if !(s_held > 0.0 && check_up_px > 0.0 && lower_px > 0.0 && y_tower - y_held >= s_held) {
        return None;
    }
    let height_at = |y: f64| s_held + (s_tower - s_held) * (y - y_held) / (y_tower - y_held);
    let ratio = height_at(y_held + lower_px / 2.0) / height_at(y_held + check_up_px / 2.0);
    (ratio > 0.0).then_some(ratio)
}

impl StackBlocks {
    /// Counts that move the hand point by `dp` by the estimated J, split
    /// into moves the per-move bound allows; an error, before anything is
    /// queued, where the end point lies outside a joint's range (the path
    /// between is straight in counts, so it is inside where both ends are).
    /// Blind: nothing looks while they run.
    pub(super) fn blind_moves(
        &self,
        dp: &Vector3<f64>,
        rig: RigState<'_>,
    ) -> Result<Vec<Vec<i32>>, String> {
        let j = self
            .servo
            .jacobian()
            .ok_or("no Jacobian for a blind move")?;
        let dm = j
            .clone()
            .svd(true, true)
            .solve(&column(dp), 1e-9)
            .map_err(|e| format!("blind move: {e}"))?;
        self.blind_pieces(&dm, rig)
    }

    /// The position motors' counts `dm`, split into moves the per-move
    /// bound allows; an error, before anything is queued, where the end
    /// point lies outside a joint's range.
    fn blind_pieces(&self, dm: &DVector<f64>, rig: RigState<'_>) -> Result<Vec<Vec<i32>>, String> {
        let largest_step = self
            .motors
            .position
            .iter()
            .map(|&i| rig.motors[i].max_step)
            .min()
            .unwrap_or(1)
            .max(1);
        let pieces = (dm.amax() / f64::from(largest_step)).ceil().max(1.0) as usize;
        // The counts of the first `piece` pieces together, per motor.
        let upto = |d: f64, piece: usize| (d * piece as f64 / pieces as f64).round() as i32;
        // Check the whole path against the joint ranges before anything is
        // queued (in f64: a near-singular J may ask for more counts than an
        // i32 holds).
        for (n, &i) in self.motors.position.iter().enumerate() {
            let (m, p) = (&rig.motors[i], rig.positions[i]);
            let end = (f64::from(p) + dm[n]).round();
            if !(f64::from(m.min)..=f64::from(m.max)).contains(&end) {
                return Err(format!(
                    "a blind move would take {} to {end} counts, outside {}..={}",
                    m.name, m.min, m.max
                ));
            }
        }
        let mut sent = vec![0i32; dm.len()];
        let mut moves = Vec::with_capacity(pieces);
        for piece in 1..=pieces {
            let counts: Vec<i32> = dm
                .iter()
                .zip(&mut sent)
                .map(|(&d, s)| {
                    let c = upto(d, piece) - *s;
                    *s += c;
                    c
                })
                .collect();
            moves.push(self.position_delta(&counts));
        }
        Ok(moves)
    }

    /// Send the next of a queue of blind moves, or move on to `then` when the
    /// queue is empty. `hand` is the hand feature now, if it can be seen: the
    /// move's image change is then learnt from at the next capture.
    pub(super) fn next_blind(
        &mut self,
        mut queue: Vec<Vec<i32>>,
        then: Phase,
        hand: Option<Hand>,
    ) -> Option<Decision> {
        if queue.is_empty() {
            self.phase = then;
            return None;
        }
        let delta = queue.remove(0);
        let dm = DVector::from_iterator(
            self.motors.position.len(),
            self.motors.position.iter().map(|&i| f64::from(delta[i])),
        );
        match hand {
            Some((f, p)) => self.servo.moved(f, column(&p), dm),
            None => self.servo.forget_move(),
        }
        self.phase = Phase::Blind(Blind {
            queue,
            then: Box::new(then),
        });
        Some(self.servo_move(delta))
    }

    /// A blind move under way: learn from the last (where the hand is
    /// seen), then the next, or the phase after them.
    pub(super) fn blind(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        blind: Blind,
    ) -> Result<Decision, (Outcome, String)> {
        let hand = self.hand(observation).ok();
        self.learn(hand);
        match self.next_blind(blind.queue, *blind.then, hand) {
            Some(d) => Ok(d),
            None => self.decide_inner(observation, rig),
        }
    }

    /// Plan the blind descent from the hand's place over the block to its
    /// centre (the fingertips' midpoint at the block's mid height), and
    /// start it. `approached`: the empty hand where the approach (or the
    /// zed check) left it, should the fingertips not be made out now.
    pub(super) fn start_descent(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        approached: Option<Hand>,
    ) -> Result<Decision, (Outcome, String)> {
        let block = self.plan.order[self.plan.step];
        let hand = self
            .hand_over_block(observation, approached)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        let (l, r) = self
            .find(observation, block)
            .map_err(|e| (Outcome::LostFeatures, e))?;
        let centre = crate::stereo_point(&l.centroid, &r.centroid, observation.image_height);
        let moves = self
            .blind_moves(&(centre - hand.1), rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        let clean = self.params.clean_pad_px;
        self.grasp.descent = Some(Descent {
            counts: self
                .motors
                .position
                .iter()
                .map(|&i| moves.iter().map(|m| f64::from(m[i])).sum())
                .collect(),
            start: [false, true]
                .map(|right| clean_midpoint(Self::side(observation, right).ok(), clean)),
        });
        // Once touched, the block and the fingertips are one blob: it is no
        // longer tracked on the table.
        self.scene.tracks[block] = None;
        self.scene.last_seen[block] = None;
        self.grasp.block_height = p_vector(l.vertical, r.vertical);
        self.grasp.grasped_vertical = (l.vertical, r.vertical);
        self.grasp.vertical_seen = (None, None);
        self.grasp.track = Some(Track {
            left: l.centroid,
            right: r.centroid,
        });
        Ok(self
            .next_blind(moves, Phase::Close, None)
            .unwrap_or(Decision::Grip(GripperCommand::Close)))
    }

    /// Before the grip, look: the blind descent ends short of the block's
    /// centre (or past it) where J's zed column was off, or where the image
    /// motion per count changes on the way down. In each image that shows
    /// both fingertips cleanly at the start and now, the part of the
    /// remaining offset to the block's centre (as seen before the descent)
    /// along the descent's own image motion gives the fraction of the
    /// descent still to go: that much again, blind, once, where an image
    /// has it off by more than a quarter of the block's height. Nothing
    /// where the fingertips are merged with the block in both images, or
    /// where the fraction is beyond [`MAX_DESCENT_CORRECTION`] (then
    /// something other than the column is wrong).
    pub(super) fn finish_descent(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Option<Decision>, (Outcome, String)> {
        let (Some(descent), Some(track)) = (self.grasp.descent.take(), self.grasp.track) else {
            return Ok(None);
        };
        let clean = self.params.clean_pad_px;
        let (vl, vr) = self.grasp.grasped_vertical;
        let (mut along, mut moved, mut off) = (0.0, 0.0, false);
        for (right, target, vertical) in [(false, track.left, vl), (true, track.right, vr)] {
            let now = clean_midpoint(Self::side(observation, right).ok(), clean);
            let (Some(start), Some(now)) = (descent.start[usize::from(right)], now) else {
                continue;
            };
            let motion = now - start;
            if motion.norm() <= clean {
                continue;
            }
            let rest = (target - now).dot(&motion);
            along += rest;
            moved += motion.norm_squared();
            // Off by more than a quarter of the block's height: half way
            // from its centre to its top face, where the fingertips miss.
            off |= (rest / motion.norm()).abs() > vertical.norm() / 4.0;
        }
        if !off {
            return Ok(None);
        }
        let fraction = along / moved;
        if fraction.abs() > MAX_DESCENT_CORRECTION {
            return Ok(None);
        }
        let dm = DVector::from_iterator(
            descent.counts.len(),
            descent.counts.iter().map(|c| c * fraction),
        );
        let moves = self
            .blind_pieces(&dm, rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        self.servo.count_recovery("descent-finished");
        // Nothing is learnt from it: the fingertips beside the block are
        // about to merge with it.
        Ok(self.next_blind(moves, Phase::Close, None))
    }

    /// The gripper closed: check it holds something, then lift the held
    /// block blind clear of the tower and carry it.
    pub(super) fn closed(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let block = self.plan.order[self.plan.step];
        let held = rig.gripper.unwrap_or(0);
        if held < self.params.empty_gripper_counts {
            return Err((
                Outcome::MissedGrasp,
                format!("the gripper closed on nothing over block {block} ({held} counts)"),
            ));
        }
        self.holding = true;
        self.grasp.turned_in_place = false;
        // The block's centre as seen on the table before the descent.
        self.grasp.silhouette_offset = [None, None];
        if let Some(t) = self.grasp.track {
            self.anchor_silhouette(observation, (Some(t.left), Some(t.right)));
        }
        self.yaw.moves = 0;
        // Clear the tower (step + 1 blocks) by lift_height: the
        // carry moves sideways, and a held block lower than its
        // carry height over the tower overlaps it in the images.
        let lift = self.params.lift_height + (self.plan.step + 1) as f64;
        let moves = self
            .blind_moves(&(self.grasp.block_height * lift), rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        let hand = self.hand(observation).ok();
        self.next_blind(moves, Phase::Carry, hand)
            .map_or_else(|| self.decide_inner(observation, rig), Ok)
    }

    /// Lower the held block blind to `release_gap` above the tower's top,
    /// then release: near the tower the held block and the tower touch in
    /// the images and are one blob, so there is nothing left to servo on.
    /// Nothing is learnt from these moves either. `check`: the zed check
    /// just read (none with checks off); its `predicted` is where the check
    /// move took the held block by J, for when it is not made out at the
    /// top of the check (a pad merged flat with one of its faces makes the
    /// block and the pad one box that is not the block).
    pub(super) fn lower(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        check: Option<&ZedCheck>,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        let predicted = check.and_then(|c| c.predicted);
        let seen = self
            .hand(observation)
            .and_then(|hand| Ok((hand, self.held_views(observation)?)));
        let (hand, (hl, hr)) = match (seen, predicted, self.grasp.last) {
            (Ok(seen), _, _) => seen,
            (Err(_), Some(hand), Some(views)) => (hand, views),
            (Err(e), _, _) => return Err(lost(e)),
        };
        let (tl, tr) = self.tower(observation).map_err(lost)?;
        let up = Self::block_up((hl, hr), (tl, tr));
        let top = crate::stereo_point(&tl.top(), &tr.top(), observation.image_height);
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
        let base = self.scene.base;
        self.scene.tracks[base] = Some(Track {
            left: l.centroid,
            right: r.centroid,
        });
        self.scene.last_seen[base] = Some((l, r));
        self.scene.tower_placed = Some((l, r));
        self.scene.tower_seen = None;
        // J's zed column was measured by the check, over the span above
        // where the lowering starts; lower down, a vertical move's image is
        // shorter (see `perspective_ratio`), and a lowering planned on the
        // column alone stops short.
        let mut lowering = goal - hand.1;
        // The check's image motion up, as read into J's zed column.
        let check_up_px = check
            .zip(self.servo.jacobian())
            .map_or(0.0, |(c, j)| j[(2, c.column)] * f64::from(c.counts));
        if let Some(ratio) = perspective_ratio(hl, tl, check_up_px, -lowering.z) {
            lowering /= ratio;
        }
        let moves = self
            .blind_moves(&lowering, rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        Ok(self
            .next_blind(moves, Phase::Release, None)
            .unwrap_or_else(|| self.release()))
    }

    /// Open the gripper over the tower.
    pub(super) fn release(&mut self) -> Decision {
        self.holding = false;
        self.grasp.track = None;
        self.phase = Phase::Released;
        Decision::Grip(GripperCommand::Open)
    }

    /// The gripper was opened: lift the empty hand clear of the tower,
    /// blind (the open fingertips still touch the tower in the images),
    /// turn the wrist back to where it was at the start, and on to the
    /// next block.
    pub(super) fn released(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let mut moves = self
            .blind_moves(&(self.grasp.block_height * self.params.lift_height), rig)
            .map_err(|e| (Outcome::LawFailed, e))?;
        // Turned back to where both cameras saw both fingertips: turned to
        // the tower's edges, one camera may look along the fingers.
        if let (Some(y), Some(start)) = (self.motors.yaw, self.yaw.start) {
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
        self.plan.step += 1;
        self.next_blind(moves, Phase::Approach, None)
            .map_or_else(|| self.decide_inner(observation, rig), Ok)
    }
}
