//! The paper's first experiment: align the hand triangle's tip (tip down) with
//! the target triangle's tip (tip up), in three stages: probe moves give J
//! (eq. 6), then the servo law moves the hand until the image error in
//! p = (x_L, x_R, y_L) is below a tolerance, while the estimator updates J from
//! each observed move. All of it is the shared [`ServoLoop`]; the task only
//! names the hand and target points and the stopping tolerances.

use super::servo::{self, LoopRules, ServoGoal, ServoLoop, ServoStep};
use super::{Decision, MoveKind, Outcome, RigState, StereoObservation, Task, TaskProbe};
use crate::stereo_point;
use nalgebra::{DVector, Vector3};
use serde::{Deserialize, Serialize};
use uvs_controllers::ServoLaw;
use uvs_estimators::JacobianEstimator;
use uvs_params::{Checked, ParamError, ParamGuard};
use uvs_vision::{HAND_TIP, TARGET_TIP};

/// Parameters of the triangle-alignment task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct AlignTrianglesParams {
    /// Size of each probe move, counts, one per commanded motor (each motor is
    /// moved alone, in turn, as in eq. 6).
    pub probe_counts: Vec<i32>,
    /// Converged when every component of the image error is below this, pixels.
    pub tolerance_px: f64,
    /// Most image-guided moves before the trial is declared out of moves.
    pub max_moves: usize,
    /// Diverged when the image error grows beyond this factor of the first error.
    pub divergence_factor: f64,
    /// Stalled after this many moves in a row that round to zero counts.
    pub max_stalled_moves: usize,
    /// Laws that can keep the hand's features inside the images keep them this
    /// far from the border, pixels.
    pub image_margin_px: f64,
    /// Probe again (at most this many times a trial) when the estimator reports
    /// its J has become ill-conditioned.
    pub max_reprobes: usize,
}

impl Default for AlignTrianglesParams {
    fn default() -> Self {
        Self {
            probe_counts: vec![60, 80, 40],
            tolerance_px: 1.0,
            max_moves: 40,
            divergence_factor: 3.0,
            max_stalled_moves: 3,
            max_reprobes: 2,
            image_margin_px: 20.0,
        }
    }
}

impl ParamGuard for AlignTrianglesParams {
    /// The number of motors the task's probes and J cover.
    type Context = usize;

    /// Check values the task cannot run with, for a rig with `motors` motors.
    fn check_ref(&self, motors: usize) -> Result<(), ParamError> {
        if self.probe_counts.len() != motors {
            return Err(ParamError::new(
                "probe_counts",
                format!(
                    "needs one probe size per motor: {motors} motors, {} sizes",
                    self.probe_counts.len()
                ),
            ));
        }
        if self.probe_counts.contains(&0) {
            return Err(ParamError::new(
                "probe_counts",
                "a probe of 0 counts measures nothing",
            ));
        }
        if !(self.tolerance_px.is_finite() && self.tolerance_px > 0.0) {
            return Err(ParamError::new("tolerance_px", "must be a positive number"));
        }
        if self.max_moves == 0 {
            return Err(ParamError::new("max_moves", "must be at least 1"));
        }
        if self.divergence_factor.is_nan() || self.divergence_factor <= 1.0 {
            return Err(ParamError::new(
                "divergence_factor",
                "must be greater than 1",
            ));
        }
        Ok(())
    }
}

/// The feature vectors of one capture.
struct Measured {
    hand: Vector3<f64>,
    target: Vector3<f64>,
}

/// The triangle-alignment task, holding its servo loop (estimator and law).
pub struct AlignTriangles {
    params: Checked<AlignTrianglesParams>,
    servo: ServoLoop,
    moves: usize,
}

impl AlignTriangles {
    /// A task with its estimator and law (`params` checked once, by [`ParamGuard::check`]).
    pub fn new(
        params: Checked<AlignTrianglesParams>,
        estimator: Box<dyn JacobianEstimator>,
        law: Box<dyn ServoLaw>,
    ) -> Self {
        let rules = LoopRules {
            max_stalled_moves: params.max_stalled_moves,
            max_reprobes: params.max_reprobes,
            divergence_factor: Some(params.divergence_factor),
            settle: None,
            implausible_px: None,
        };
        Self {
            servo: ServoLoop::new(estimator, law, rules),
            params,
            moves: 0,
        }
    }

    fn measure(observation: &StereoObservation) -> Result<Measured, String> {
        let point = servo::point;
        let h = observation.image_height;
        Ok(Measured {
            hand: stereo_point(
                &point(&observation.left, "left", HAND_TIP)?,
                &point(&observation.right, "right", HAND_TIP)?,
                h,
            ),
            target: stereo_point(
                &point(&observation.left, "left", TARGET_TIP)?,
                &point(&observation.right, "right", TARGET_TIP)?,
                h,
            ),
        })
    }

    fn finish(outcome: Outcome, detail: impl Into<String>) -> Decision {
        Decision::Finish {
            outcome,
            detail: detail.into(),
        }
    }
}

impl Task for AlignTriangles {
    fn decide(&mut self, observation: &StereoObservation, rig: RigState<'_>) -> Decision {
        let m = match Self::measure(observation) {
            Ok(m) => m,
            Err(why) => return Self::finish(Outcome::LostFeatures, why),
        };
        let hand = DVector::from_column_slice(m.hand.as_slice());
        // Learn from the move that brought us here.
        self.servo.learn((), &hand);
        // Probe stage: one motor at a time (eq. 6).
        match self
            .servo
            .next_probe((), hand.clone(), &self.params.probe_counts)
        {
            Ok(Some(delta)) => {
                return Decision::Move {
                    delta,
                    kind: MoveKind::Probe,
                };
            }
            Ok(None) => {}
            Err(e) => return Self::finish(Outcome::ProbeFailed, e.to_string()),
        }
        let all: Vec<usize> = (0..rig.motors.len()).collect();
        let goal = ServoGoal {
            feature: (),
            error: DVector::from_column_slice((m.target - m.hand).as_slice()),
            features: hand,
            tolerance_px: self.params.tolerance_px,
            may_arrive: true,
            budget_left: self.moves < self.params.max_moves,
            bounds: servo::bounds(rig, &all),
            limits: servo::feature_limits(observation, self.params.image_margin_px),
            damping: None,
        };
        match self.servo.servo(goal) {
            ServoStep::Arrived { error_px } => {
                Self::finish(Outcome::Converged, format!("image error {error_px:.2} px"))
            }
            ServoStep::OutOfMoves { error_px } => Self::finish(
                Outcome::OutOfMoves,
                format!("{} moves, error {error_px:.2} px", self.moves),
            ),
            ServoStep::Stop { outcome, detail } => Self::finish(outcome, detail),
            ServoStep::Move { counts } => {
                self.moves += 1;
                Decision::Move {
                    delta: counts,
                    kind: MoveKind::Servo,
                }
            }
        }
    }

    fn snapshot(&self) -> TaskProbe {
        TaskProbe {
            image_error_px: self.servo.error().cloned(),
            jacobian: self.servo.jacobian().cloned(),
            limit_violations: self.servo.counts().limit_violations,
            moves_per_block: Vec::new(),
            counts: self.servo.counts().clone(),
        }
    }
}
