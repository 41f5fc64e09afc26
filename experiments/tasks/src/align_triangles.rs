//! The paper's first experiment: align the hand triangle's tip (tip down) with
//! the target triangle's tip (tip up), in three stages: probe moves give J
//! (eq. 6), then the servo law moves the hand until the image error in
//! p = (x_L, x_R, y_L) is below a tolerance, while the estimator updates J from
//! each observed move.

use super::servo;
use super::{
    Decision, MoveKind, Outcome, RigState, StatusCounts, StereoObservation, Task, TaskProbe,
};
use crate::stereo_point;
use nalgebra::{DVector, Vector3};
use serde::{Deserialize, Serialize};
use uvs_controllers::ServoLaw;
use uvs_estimators::{JacobianEstimator, probe_jacobian};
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

impl AlignTrianglesParams {
    /// Check values the task cannot run with, for a rig with `motors` motors.
    pub fn validate(&self, motors: usize) -> Result<(), (String, String)> {
        if self.probe_counts.len() != motors {
            return Err((
                "probe_counts".into(),
                format!(
                    "needs one probe size per motor: {motors} motors, {} sizes",
                    self.probe_counts.len()
                ),
            ));
        }
        if self.probe_counts.contains(&0) {
            return Err((
                "probe_counts".into(),
                "a probe of 0 counts measures nothing".into(),
            ));
        }
        if !(self.tolerance_px.is_finite() && self.tolerance_px > 0.0) {
            return Err(("tolerance_px".into(), "must be a positive number".into()));
        }
        if self.max_moves == 0 {
            return Err(("max_moves".into(), "must be at least 1".into()));
        }
        if self.divergence_factor.is_nan() || self.divergence_factor <= 1.0 {
            return Err(("divergence_factor".into(), "must be greater than 1".into()));
        }
        Ok(())
    }
}

/// The feature vectors of one capture.
struct Measured {
    hand: Vector3<f64>,
    target: Vector3<f64>,
}

/// The triangle-alignment task, holding its estimator and law.
pub struct AlignTriangles {
    params: AlignTrianglesParams,
    estimator: Box<dyn JacobianEstimator>,
    law: Box<dyn ServoLaw>,
    /// Whether the task is probing J (at the start, or again after J went bad).
    probing: bool,
    /// Probe moves made so far and the feature change each produced.
    probes: (Vec<DVector<f64>>, Vec<DVector<f64>>),
    reprobes: usize,
    /// The hand's features before the last move, and that move.
    last: Option<(Vector3<f64>, DVector<f64>)>,
    moves: usize,
    stalled: usize,
    first_error: Option<f64>,
    error: Option<DVector<f64>>,
    limit_violations: usize,
    statuses: StatusCounts,
}

impl AlignTriangles {
    /// A task with its estimator and law.
    pub fn new(
        params: AlignTrianglesParams,
        estimator: Box<dyn JacobianEstimator>,
        law: Box<dyn ServoLaw>,
    ) -> Self {
        Self {
            params,
            estimator,
            law,
            probing: true,
            probes: (Vec::new(), Vec::new()),
            reprobes: 0,
            last: None,
            moves: 0,
            stalled: 0,
            first_error: None,
            error: None,
            limit_violations: 0,
            statuses: StatusCounts::default(),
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
        // Learn from the move that brought us here.
        if let Some((before, dm)) = self.last.take() {
            let dp = DVector::from_column_slice((m.hand - before).as_slice());
            if self.probing {
                self.probes.0.push(dm);
                self.probes.1.push(dp);
            } else {
                self.statuses.update(self.estimator.observe(&dm, &dp));
                if self.estimator.ill_conditioned() && self.reprobes < self.params.max_reprobes {
                    self.reprobes += 1;
                    self.probing = true;
                    self.probes = (Vec::new(), Vec::new());
                }
            }
        }
        let k = rig.motors.len();
        // Probe stage: one motor at a time (eq. 6).
        if self.probing {
            let i = self.probes.0.len();
            if i < k {
                let mut delta = vec![0i32; k];
                delta[i] = self.params.probe_counts[i];
                let dm = DVector::from_iterator(k, delta.iter().map(|&d| f64::from(d)));
                self.last = Some((m.hand, dm));
                return Decision::Move {
                    delta,
                    kind: MoveKind::Probe,
                };
            }
            match probe_jacobian(&self.probes.0, &self.probes.1) {
                Ok(j) => {
                    self.estimator.initialize(j);
                    self.probing = false;
                }
                Err(e) => return Self::finish(Outcome::ProbeFailed, e.to_string()),
            }
        }
        let error = DVector::from_column_slice((m.target - m.hand).as_slice());
        let size = error.amax();
        self.error = Some(error.clone());
        let first = *self.first_error.get_or_insert(error.norm());
        if size < self.params.tolerance_px {
            return Self::finish(Outcome::Converged, format!("image error {size:.2} px"));
        }
        if error.norm() > self.params.divergence_factor * first.max(self.params.tolerance_px) {
            return Self::finish(
                Outcome::Diverged,
                format!("image error {:.1} px grew from {first:.1} px", error.norm()),
            );
        }
        if self.moves >= self.params.max_moves {
            return Self::finish(
                Outcome::OutOfMoves,
                format!("{} moves, error {size:.2} px", self.moves),
            );
        }
        let Some(jacobian) = self.estimator.jacobian() else {
            return Self::finish(Outcome::ProbeFailed, "no Jacobian after probing");
        };
        let all: Vec<usize> = (0..k).collect();
        let bounds = servo::bounds(rig, &all);
        let features = DVector::from_column_slice(m.hand.as_slice());
        let limits = servo::feature_limits(observation, self.params.image_margin_px);
        let jacobian = jacobian.clone();
        let step = match servo::law_step(
            self.law.as_mut(),
            &error,
            &features,
            &jacobian,
            &bounds,
            &limits,
        ) {
            Ok(step) => step,
            Err(e) => return Self::finish(Outcome::LawFailed, e.to_string()),
        };
        self.limit_violations += usize::from(step.violated);
        self.statuses.law_step(step.status);
        let delta = step.counts;
        if delta.iter().all(|&d| d == 0) {
            self.stalled += 1;
            if self.stalled >= self.params.max_stalled_moves {
                return Self::finish(
                    Outcome::Stalled,
                    format!("steps below one count; error {size:.2} px"),
                );
            }
        } else {
            self.stalled = 0;
        }
        self.moves += 1;
        let dm = DVector::from_iterator(k, delta.iter().map(|&d| f64::from(d)));
        self.last = Some((m.hand, dm));
        Decision::Move {
            delta,
            kind: MoveKind::Servo,
        }
    }

    fn snapshot(&self) -> TaskProbe {
        TaskProbe {
            image_error_px: self.error.clone(),
            jacobian: self.estimator.jacobian().cloned(),
            limit_violations: self.limit_violations,
            moves_per_block: Vec::new(),
            statuses: self.statuses.clone(),
        }
    }
}
