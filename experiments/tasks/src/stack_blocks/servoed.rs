//! The image-guided phases: servo the empty hand over the block to grasp
//! ([`Phase::Approach`]), and the held block's bottom over the tower
//! ([`Phase::Carry`]), both through the shared servo loop
//! ([`StackBlocks::servo_to`]).

use super::view::{HandFeature, Track, column, in_image, p_vector, similar_height};
use super::yaw::{Align, Turn};
use super::{Phase, StackBlocks};
use crate::servo::{self, ServoGoal, ServoStep};
use crate::{Decision, Outcome, RigState, StereoObservation, stereo_point};
use nalgebra::{DVector, Vector3};

impl StackBlocks {
    /// One law step toward `goal` for the hand feature `feature` at `hand`,
    /// or `None` when within `tolerance` (or settled). Arrived on a
    /// prediction only after a move shorter than the tolerance: its error
    /// is a fraction of that move. Each block has `max_moves_per_block`
    /// moves; the steps toward one goal are damped together.
    pub(super) fn servo_to(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
        feature: HandFeature,
        hand: Vector3<f64>,
        goal: Vector3<f64>,
        tolerance: f64,
    ) -> Option<Decision> {
        let budget = self.params.max_moves_per_block;
        let spent = self
            .plan
            .moves_per_block
            .get(self.plan.step)
            .is_some_and(|&m| m >= budget);
        let step = self.servo.servo(ServoGoal {
            feature,
            features: column(&hand),
            error: DVector::from_column_slice((goal - hand).as_slice()),
            tolerance_px: tolerance,
            may_arrive: feature != HandFeature::Predicted || self.coast.last_px < tolerance,
            budget_left: !spent,
            bounds: servo::bounds(rig, &self.motors.position),
            limits: servo::feature_limits(observation, self.params.image_margin_px),
            damping: Some((self.holding, self.plan.step)),
            error_sigma: None,
        });
        match step {
            ServoStep::Arrived { .. } => None,
            ServoStep::OutOfMoves { error_px } => Some(Self::finish(
                Outcome::OutOfMoves,
                format!(
                    "{budget} moves on block {}, error {error_px:.2} px",
                    self.plan.order[self.plan.step]
                ),
            )),
            ServoStep::Stop { outcome, detail } => Some(Self::finish(outcome, detail)),
            ServoStep::Move { counts } => {
                let delta = self.position_delta(&counts);
                Some(self.servo_move(delta))
            }
        }
    }

    /// After a release (the hand lifted clear), look at the tower: it must
    /// stand one block higher than before. Shorter by half a block or more
    /// in both images, a block fell: the task's own `toppled`. Where one
    /// image cannot tell (the hand in front of the tower, no reading), the
    /// other decides nothing alone and the task goes on.
    fn check_tower(&mut self, observation: &StereoObservation) -> Result<(), (Outcome, String)> {
        let expected = self.plan.step + 1;
        if self.scene.tower_checked >= expected {
            return Ok(());
        }
        self.scene.tower_checked = expected;
        self.scene.tower_measured = self.tower_blocks(observation);
        if let [Some(l), Some(r)] = self.scene.tower_measured {
            let short = expected as f64 - 0.5;
            if l < short && r < short {
                return Err((
                    Outcome::Toppled,
                    format!(
                        "the tower stands {l:.1} block heights high in the left image and {r:.1} in the right, {expected} expected: a block fell"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Servo the fingertips over the next block of the plan, to
    /// `pregrasp_height` above its top face; there, turn to its edge (or,
    /// not turning, the zed check and the descent). With every block
    /// stacked, the trial has converged.
    pub(super) fn approach(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        self.check_tower(observation)?;
        let Some(&block) = self.plan.order.get(self.plan.step) else {
            let seen = |h: Option<f64>| {
                h.map_or("no reading".to_string(), |h| {
                    format!("{h:.1} block heights high")
                })
            };
            let [l, r] = self.scene.tower_measured;
            return Err((
                Outcome::Converged,
                format!(
                    "stacked {} blocks (the tower: {} in the left image, {} in the right)",
                    self.scene.tracks.len(),
                    seen(l),
                    seen(r)
                ),
            ));
        };
        let hand = self.seen_or_coasted(observation).map_err(lost)?;
        let (l, r) = self.find(observation, block).map_err(lost)?;
        let up = p_vector(l.vertical, r.vertical);
        // The centroid is half a block height below the top face.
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
        self.yaw.moves = 0;
        self.yaw.turned_since_grasp = 0;
        if self.params.align_yaw && self.motors.yaw.is_some() {
            self.phase = Phase::Align(Align {
                approached: Some(hand),
                checked_above: false,
                last_turn: None,
            });
            self.decide_inner(observation, rig)
        } else {
            self.check_then_descend(observation, rig, Some(hand))
        }
    }

    /// Servo the held block's bottom to `carry_height` over the tower's
    /// top; there, turn it to the tower's edges (or, not turning, the zed
    /// check and the lowering).
    pub(super) fn carry(
        &mut self,
        observation: &StereoObservation,
        rig: RigState<'_>,
    ) -> Result<Decision, (Outcome, String)> {
        let lost = |why: String| (Outcome::LostFeatures, why);
        let seen = self
            .hand(observation)
            .and_then(|h| Ok((h, self.held_views(observation)?)));
        let (hand, (hl, hr)) = match seen {
            Ok((hand, views)) => {
                self.grasp.track = Some(Track {
                    left: views.0.centroid,
                    right: views.1.centroid,
                });
                self.learn(Some(hand));
                self.coast.moves = 0;
                // Only a vertical like the block's on the table: one
                // far taller is the held block merged with another in
                // that image (measured against the last one seen, a
                // run of such could creep up).
                let scale = self.params.max_held_scale;
                let measured = |right: bool| {
                    let o = Self::side(observation, right).ok()?;
                    let v = o.line("held_vertical").map(|v| v.end - v.start)?;
                    let table = in_image(self.grasp.grasped_vertical, right);
                    similar_height(v.norm(), table.norm(), scale).then_some(v)
                };
                self.grasp.vertical_seen = (
                    measured(false).or(self.grasp.vertical_seen.0),
                    measured(true).or(self.grasp.vertical_seen.1),
                );
                self.grasp.last = Some(views);
                self.grasp.turned_in_place = false;
                // Where the extractor read the block itself, its silhouette's
                // offset from it, for the captures where it cannot.
                let read = |right: bool| {
                    let o = Self::side(observation, right).ok()?;
                    self.held_reading(o, right).map(|v| v.centroid)
                };
                self.anchor_silhouette(observation, (read(false), read(true)));
                (hand, views)
            }
            // Passing another block the held one may merge with it
            // in an image for a move or two: go on from where the
            // last move should have taken it (by J), a few moves;
            // after the turn over the tower, from where it was.
            Err(e) => match (self.grasp.last, self.coast()) {
                (Some(views), Some(hand)) => (hand, views),
                (Some(views), None) if self.grasp.turned_in_place => {
                    let hand = self.held_as_last_seen(observation);
                    self.grasp.turned_in_place = false;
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
        self.servo.limit_next_step(up.norm());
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
        if self.params.align_yaw && self.motors.yaw.is_some() {
            self.phase = Phase::Turn(Turn {
                from: self.yaw.moves,
            });
            return self.decide_inner(observation, rig);
        }
        self.check_then_lower(observation, rig)
    }
}
