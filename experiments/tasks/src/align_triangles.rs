//! The paper's first experiment: align the hand triangle's tip (tip down) with
//! the target triangle's tip (tip up), in three stages: probe moves give J
//! (eq. 6), then the servo law moves the hand until the image error in
//! p = (x_L, x_R, y_L) is below a tolerance, while the estimator updates J from
//! each observed move. All of it is the shared [`ServoLoop`]; the task only
//! names the hand and target points and the stopping tolerances.

use super::servo::{self, LoopRules, LostHand, ServoGoal, ServoLoop, ServoStep};
use super::{
    Decision, MoveKind, Outcome, RigState, StereoObservation, Task, TaskProbe, TipReading,
};
use crate::{ViewAgreement, image_point, stereo_point};
use nalgebra::{DVector, Point2, Rotation2, SVector, Vector3, Vector4};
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
    /// A probe after which the hand is lost is undone and retried, the other
    /// way and then at half the counts, at most this many times per motor.
    pub probe_retries: usize,
    /// A servo move after which the hand is lost is undone (and the next
    /// step cut to half its predicted image motion) at most this many times
    /// a trial.
    pub max_step_backs: usize,
    /// Probe again (within `max_reprobes`) when J's prediction of a move's
    /// image motion was off by more than this fraction of it, and by more
    /// than the tips' noise explains: a knocked camera.
    pub reprobe_prediction_error: f64,
    /// The hand still not found right after stepping back to where it was
    /// seen: capture again, at most this many times a trial (a marginal
    /// detection comes and goes with the image noise).
    pub max_recaptures: usize,
    /// Near the goal the tips' noise can be as large as the tolerance: when
    /// every component of the image error is within `tolerance_px` plus two
    /// of its measured standard deviations, but not all within
    /// `tolerance_px`, capture again without moving and average, up to this
    /// many captures at one pose (1: never), instead of moving the hand
    /// about the goal on noise.
    pub max_averaged_captures: usize,
    /// The two views disagree ([`ViewAgreement`]) when the hand's motion
    /// since its last agreed reading, or the hand-to-target offset, leaves
    /// the subspace the probes spanned by more than `tolerance_px`, plus
    /// this fraction of its length, plus what the tips' noise explains.
    /// The capture is then searched again whole (within
    /// `max_recaptures`), and when the disagreement stays, J and the
    /// subspace are probed again (within `max_reprobes`; with none left the
    /// trial goes on unchecked until a probe sequence).
    pub view_disagreement: f64,
    /// A capture in which a view found nothing is taken again without
    /// moving, up to this many times in a row at one pose, before the
    /// hand is taken as lost (and the move that lost it undone): a dropped
    /// frame, a passing occlusion or reflection are gone in the next one.
    pub missing_recaptures: usize,
    /// A reading is used only once confirmed: the hand where J predicts
    /// the last move took it and the target where it was last confirmed,
    /// or another capture at this pose agreeing with it, within what the
    /// tips' noise explains. Unconfirmed, the frame is taken again, up to
    /// this many captures at one pose; then their componentwise median is
    /// what the next captures must agree with, and a third round without
    /// one ends the trial (an outlier reading is never moved on, nor learnt
    /// from).
    pub confirm_captures: usize,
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
            // Both ways at the configured counts, then both at half.
            probe_retries: 3,
            max_step_backs: 3,
            // A 30-degree camera roll turns J's motions by 2 sin 15 = 0.52 of
            // their length; a J right to 10 % is off by 0.1.
            reprobe_prediction_error: 0.3,
            max_recaptures: 3,
            max_averaged_captures: 4,
            // Perspective turns the subspace by about the span of the
            // points over their distance from the cameras: a tenth for the
            // workspace at about ten times its size from them.
            view_disagreement: 0.2,
            // A frame dropped one time in three is missed eight times in a
            // row one pose in 6,500.
            missing_recaptures: 8,
            // With half the readings outliers, six captures hold an
            // agreeing pair 98 % of the time, and their median is robust.
            confirm_captures: 6,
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
            return Err(ParamError::new(
                "tolerance_px",
                format!("must be a positive number, got {}", self.tolerance_px),
            ));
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
        if !(self.view_disagreement.is_finite() && self.view_disagreement >= 0.0) {
            return Err(ParamError::new(
                "view_disagreement",
                "must be a fraction of the offset, 0 or more",
            ));
        }
        if self.confirm_captures < 2 {
            return Err(ParamError::new(
                "confirm_captures",
                "must be at least 2: a reading is confirmed by another",
            ));
        }
        if !(self.reprobe_prediction_error.is_finite() && self.reprobe_prediction_error > 0.0) {
            return Err(ParamError::new(
                "reprobe_prediction_error",
                "must be a positive fraction of the predicted motion",
            ));
        }
        Ok(())
    }
}

/// The feature vectors of one capture.
#[derive(Debug, Clone)]
struct Measured {
    hand: Vector3<f64>,
    target: Vector3<f64>,
    /// Both tips as the images give them, all four coordinates each:
    /// (hand, target) of [`image_point`], y_R included, which p leaves out.
    tips: SVector<f64, 8>,
    /// Standard deviation of each component of `target - hand`, when the
    /// vision estimates its tips' (both cameras' tips, hand and target).
    error_sigma: Option<Vector3<f64>>,
}

/// The standard deviation of `target - hand` in p = (x_L, x_R, y_L) from
/// the tips' own (independent errors add in quadrature).
fn error_sigma(observation: &StereoObservation) -> Option<Vector3<f64>> {
    let sigma = |side: &Result<uvs_vision::Observation, uvs_vision::VisionError>| {
        let o = side.as_ref().ok()?;
        let (h, t) = (o.point(HAND_TIP)?.sigma_px?, o.point(TARGET_TIP)?.sigma_px?);
        Some([0, 1].map(|k| h[k].hypot(t[k])))
    };
    let (l, r) = (sigma(&observation.left)?, sigma(&observation.right)?);
    Some(Vector3::new(l[0], r[0], l[1]))
}

/// The hand's and the target's tips in both images, as the cameras give
/// them ([`image_point`]), each with its standard deviations if known.
struct SeenInBoth {
    hand: Vector4<f64>,
    target: Vector4<f64>,
    hand_sigma: Option<Vector4<f64>>,
    target_sigma: Option<Vector4<f64>>,
}

impl SeenInBoth {
    fn of(observation: &StereoObservation) -> Option<Self> {
        let (l, r) = (
            observation.left.as_ref().ok()?,
            observation.right.as_ref().ok()?,
        );
        let tip = |name| {
            let (a, b) = (l.point(name)?, r.point(name)?);
            let sigma = a.sigma_px.zip(b.sigma_px);
            Some((
                image_point(&a.position, &b.position),
                sigma.map(|(a, b)| Vector4::new(a[0], a[1], b[0], b[1])),
            ))
        };
        let ((hand, hand_sigma), (target, target_sigma)) = (tip(HAND_TIP)?, tip(TARGET_TIP)?);
        Some(Self {
            hand,
            target,
            hand_sigma,
            target_sigma,
        })
    }
}

/// The median of `v` (the mean of the middle two for an even count).
fn median_value(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// The componentwise median of readings (of their sigmas too): robust to
/// any minority of outliers among them.
fn median(all: &[Measured]) -> Measured {
    fn mid<const N: usize>(
        all: &[Measured],
        f: impl Fn(&Measured) -> SVector<f64, N>,
    ) -> SVector<f64, N> {
        SVector::from_fn(|r, _| median_value(all.iter().map(|m| f(m)[r]).collect()))
    }
    Measured {
        hand: mid(all, |m| m.hand),
        target: mid(all, |m| m.target),
        tips: mid(all, |m| m.tips),
        error_sigma: all
            .iter()
            .all(|m| m.error_sigma.is_some())
            .then(|| mid(all, |m| m.error_sigma.unwrap_or_default())),
    }
}

impl Measured {
    /// Its tips, as [`TipReading`].
    fn reading(&self) -> TipReading {
        let t = &self.tips;
        let at = |k: usize| Point2::new(t[k], t[k + 1]);
        TipReading {
            hand: [at(0), at(2)],
            target: [at(4), at(6)],
        }
    }

    /// The mean of captures at one pose: its sigma shrinks with their number.
    fn mean(all: &[Measured]) -> Measured {
        let n = all.len().max(1) as f64;
        let sum =
            |f: &dyn Fn(&Measured) -> Vector3<f64>| all.iter().map(f).sum::<Vector3<f64>>() / n;
        Measured {
            hand: sum(&|m| m.hand),
            target: sum(&|m| m.target),
            tips: all.iter().map(|m| m.tips).sum::<SVector<f64, 8>>() / n,
            error_sigma: all
                .iter()
                .map(|m| m.error_sigma)
                .collect::<Option<Vec<_>>>()
                .map(|s| {
                    s.iter()
                        .map(|v| v.component_mul(v))
                        .sum::<Vector3<f64>>()
                        .map(f64::sqrt)
                        / n
                }),
        }
    }
}

/// The triangle-alignment task, holding its servo loop (estimator and law).
pub struct AlignTriangles {
    params: Checked<AlignTrianglesParams>,
    servo: ServoLoop,
    moves: usize,
    /// Frames captured again after the hand stayed lost (`max_recaptures`).
    recaptures: usize,
    /// The captures at the current pose being averaged (empty after a move).
    at_pose: Vec<Measured>,
    /// Each camera's image of the vertical (tilt, degrees) that p is formed
    /// upright in: measured when a probe sequence starts, fixed until the
    /// next one, so J and the features share one frame.
    upright_deg: [Option<f64>; 2],
    /// Whether the two views see the same hand and target.
    views: ViewAgreement,
    /// The hand's last reading the views agreed on.
    last_agreed: Option<Vector4<f64>>,
    /// Captures searched again whole because the views disagreed.
    reacquires: usize,
    /// The last capture was searched again whole for that.
    reacquired: bool,
    /// Captures in a row at this pose in which a view found nothing.
    misses: usize,
    /// Readings at this pose not (yet) confirmed.
    unconfirmed: Vec<Measured>,
    /// The reading confirmed at this pose, which later ones are checked by.
    confirmed_here: Option<Measured>,
    /// The target as last confirmed, in both images.
    confirmed_target: Option<Vector4<f64>>,
    /// The hand as last confirmed, in both images.
    confirmed_hand: Option<Vector4<f64>>,
    /// Times the median of unconfirmed readings was taken at this pose.
    medians_here: usize,
    /// The last move was undone because the captures after it agreed on a
    /// moved target: a moved target agreed on now is taken (the camera moved).
    retreated_from_moved_target: bool,
    /// The reading the last decision was made on ([`TaskProbe::decided_on`]).
    decided_on: Option<TipReading>,
}

/// What [`AlignTriangles::confirm`] made of a reading.
enum Confirmation {
    /// Confirmed: the reading to use.
    Use(Measured),
    /// Not (yet): capture again.
    Again,
    /// Nothing at this pose can be confirmed: the trial ends, saying why.
    Stop(String),
    /// The captures here agree on a target that has moved: undo the last
    /// move with these counts and read again there.
    StepBack(Vec<i32>),
}

/// Medians of unconfirmed readings taken at one pose, each checked by the
/// captures after it, before the trial ends: a third round without one
/// agreeing capture means the readings here do not settle.
const MAX_MEDIANS: usize = 2;

/// `hand` turned about `target` by `-tilt_deg`: in the frame where the
/// image of the vertical is the y axis (the paper's p takes y_L as height).
fn upright(hand: Point2<f64>, target: Point2<f64>, tilt_deg: Option<f64>) -> Point2<f64> {
    match tilt_deg {
        Some(t) => target + Rotation2::new(-t.to_radians()) * (hand - target),
        None => hand,
    }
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
            reprobe_prediction_error: Some(params.reprobe_prediction_error),
        };
        Self {
            servo: ServoLoop::new(estimator, law, rules),
            params,
            moves: 0,
            recaptures: 0,
            at_pose: Vec::new(),
            decided_on: None,
            upright_deg: [None; 2],
            views: ViewAgreement::default(),
            last_agreed: None,
            reacquires: 0,
            reacquired: false,
            misses: 0,
            unconfirmed: Vec::new(),
            confirmed_here: None,
            confirmed_target: None,
            confirmed_hand: None,
            medians_here: 0,
            retreated_from_moved_target: false,
        }
    }

    /// Whether reading `m` is confirmed (see
    /// [`AlignTrianglesParams::confirm_captures`]): the reading to use,
    /// `Again` to capture again, or why the trial stops.
    fn confirm(&mut self, m: Measured) -> Confirmation {
        // Two readings of one point differ by sqrt 2 times its noise.
        let noise = m.error_sigma.map_or(self.params.tolerance_px, |s| s.norm());
        let gate = servo::NOISE_SIGMAS * std::f64::consts::SQRT_2 * noise;
        // Each tip's four coordinates, y_R too (the noise norm is over p's
        // three).
        let tip_gate = gate * (4.0_f64 / 3.0).sqrt();
        let agree = |a: &Measured, b: &Measured| {
            let d = a.tips - b.tips;
            d.fixed_rows::<4>(0).norm() <= tip_gate && d.fixed_rows::<4>(4).norm() <= tip_gate
        };
        // J's own record of its accuracy, once it has one; never looser
        // than the error that has J probed again.
        let rule = self.params.reprobe_prediction_error;
        let fraction = self
            .servo
            .typical_prediction_error()
            .map_or(rule, |t| (servo::NOISE_SIGMAS * t).min(rule));
        // J confirms the hand only where its prediction is as sharp as a
        // second capture would be: after a longer move an outlier could
        // hide in J's own error.
        let predicted = self.servo.predicted().is_some_and(|(p, motion)| {
            let slack = fraction * motion.norm();
            slack <= gate
                && (m.hand - Vector3::from_column_slice(p.as_slice())).norm() <= slack + gate
        }) && self
            .confirmed_target
            .is_some_and(|t| (m.tips.fixed_rows::<4>(4) - t).norm() <= tip_gate)
            // y_R, which p leaves out: the hand's motion since its last
            // confirmed reading stays in the views' subspace.
            && self.confirmed_hand.is_none_or(|before| {
                let motion = m.tips.fixed_rows::<4>(0) - before;
                self.views.off_subspace(&motion).is_none_or(|off| {
                    off.abs() <= tip_gate + self.params.view_disagreement * motion.norm()
                })
            });
        if predicted {
            return Confirmation::Use(self.confirmed(m));
        }
        // Two readings at this pose that agree: the sharper one is used (a
        // reflection on a tip widens its reading's noise, and so the gate,
        // without making it the better one).
        let here = self.confirmed_here.as_ref().filter(|c| agree(c, &m));
        if let Some(other) = here.or_else(|| self.unconfirmed.iter().find(|u| agree(u, &m))) {
            let sharper = match (other.error_sigma, m.error_sigma) {
                (Some(o), Some(n)) if o.norm() < n.norm() => other.clone(),
                _ => m,
            };
            if let Some(delta) = self.step_back_from_moved_target(&sharper, tip_gate) {
                return Confirmation::StepBack(delta);
            }
            return Confirmation::Use(self.confirmed(sharper));
        }
        self.unconfirmed.push(m);
        if self.unconfirmed.len() < self.params.confirm_captures {
            self.servo.count_recovery("recaptured-unconfirmed");
            return Confirmation::Again;
        }
        // No two agree: their median (robust to a minority of outliers)
        // becomes what the next capture is checked by, so the move is
        // decided on a capture that agrees with it.
        self.medians_here += 1;
        if self.medians_here > MAX_MEDIANS {
            return Confirmation::Stop(format!(
                "no reading confirmed at this pose in {} captures",
                self.medians_here * self.params.confirm_captures
            ));
        }
        self.servo.count_recovery("median-of-unconfirmed");
        self.confirmed_here = Some(median(&self.unconfirmed));
        self.unconfirmed.clear();
        Confirmation::Again
    }

    /// The target stands still. Captures at one pose that agree on a target
    /// moved from where it was last confirmed (by more than `tip_gate`, the
    /// agreement gate, and the tolerance) agree on what this pose shows: the
    /// hand merged with the target and the pair read the other way round,
    /// which a second capture cannot refute, or a knocked camera. So undo
    /// the last servo move, once, and read again there: a target where it
    /// was shows the misread; one still moved, that the camera moved, and it
    /// is taken. `None`: use the reading (the target is where it was, this
    /// pose was reached by stepping back already, or there is no servo move
    /// to undo).
    fn step_back_from_moved_target(&mut self, m: &Measured, tip_gate: f64) -> Option<Vec<i32>> {
        let gate = tip_gate.max(self.params.tolerance_px);
        let moved = self
            .confirmed_target
            .is_some_and(|t| (m.tips.fixed_rows::<4>(4) - t).norm() > gate);
        let retreated = std::mem::take(&mut self.retreated_from_moved_target);
        if !moved || retreated {
            return None;
        }
        let delta = self.servo.step_back(self.params.max_step_backs).ok()??;
        self.retreated_from_moved_target = true;
        self.servo.count_recovery("target-moved-stepped-back");
        Some(delta)
    }

    /// `m` is confirmed: what later readings are checked by.
    fn confirmed(&mut self, m: Measured) -> Measured {
        self.unconfirmed.clear();
        self.confirmed_target = Some(m.tips.fixed_rows::<4>(4).into_owned());
        self.confirmed_hand = Some(m.tips.fixed_rows::<4>(0).into_owned());
        self.confirmed_here = Some(m.clone());
        m
    }

    /// Whether the two views disagree on this capture (see
    /// [`AlignTrianglesParams::view_disagreement`]).
    fn disagreement(&self, seen: &SeenInBoth) -> bool {
        let (tol, fraction) = (self.params.tolerance_px, self.params.view_disagreement);
        let motion = self.last_agreed.map(|before| seen.hand - before);
        let motion_sigma = seen.hand_sigma.map(|s| s * std::f64::consts::SQRT_2);
        let offset = seen.target - seen.hand;
        let offset_sigma = seen
            .hand_sigma
            .zip(seen.target_sigma)
            .map(|(h, t)| h.zip_map(&t, f64::hypot));
        motion.is_some_and(|m| {
            self.views
                .disagree(&m, motion_sigma.as_ref(), tol, fraction)
        }) || self
            .views
            .disagree(&offset, offset_sigma.as_ref(), tol, fraction)
    }

    /// The views disagree: search the images again whole; if they still
    /// do, probe J and the subspace again; with no re-probe left, go on
    /// unchecked until the next probe sequence (a fresh search found what
    /// it found, and the relation of the views cannot be learnt again
    /// without probing). `None`: go on with this capture.
    fn views_disagree(&mut self) -> Option<Decision> {
        if !self.reacquired && self.reacquires < self.params.max_recaptures {
            self.reacquires += 1;
            self.reacquired = true;
            self.servo.count_recovery("views-reacquired");
            return Some(Decision::Reacquire);
        }
        self.reacquired = false;
        // Nothing is learnt from the move the disagreement followed.
        self.servo.forget_move();
        if !self.servo.reprobe(Some("reprobed-views-disagree")) {
            self.views.forget();
            self.servo.count_recovery("views-unchecked");
        }
        None
    }

    /// Whether to capture again and average: the error `e` (sigma `s`) is
    /// not within the tolerance but may be, within the noise.
    fn worth_averaging(&self, e: &Vector3<f64>, s: Option<&Vector3<f64>>) -> bool {
        let tol = self.params.tolerance_px;
        let Some(s) = s else {
            return false;
        };
        self.at_pose.len() < self.params.max_averaged_captures
            && e.amax() >= tol
            && servo::within_noise(e.iter(), s.iter(), tol)
    }

    fn measure(&self, observation: &StereoObservation) -> Result<Measured, String> {
        let point = servo::point;
        for name in [TARGET_TIP, HAND_TIP] {
            point(&observation.left, "left", name)?;
            point(&observation.right, "right", name)?;
        }
        let seen = SeenInBoth::of(observation).ok_or("a tip is not seen in both views")?;
        let mut tips = SVector::<f64, 8>::zeros();
        tips.fixed_rows_mut::<4>(0).copy_from(&seen.hand);
        tips.fixed_rows_mut::<4>(4).copy_from(&seen.target);
        Ok(self.formed(tips, error_sigma(observation), observation.image_height))
    }

    /// The reading of `tips` ([`Measured::tips`]) with p formed upright in
    /// the cameras' verticals as now measured (`upright_deg`).
    fn formed(
        &self,
        tips: SVector<f64, 8>,
        error_sigma: Option<Vector3<f64>>,
        image_height: u32,
    ) -> Measured {
        let at = |k: usize| Point2::new(tips[k], tips[k + 1]);
        let (lt, rt) = (at(4), at(6));
        let (lh, rh) = (
            upright(at(0), lt, self.upright_deg[0]),
            upright(at(2), rt, self.upright_deg[1]),
        );
        Measured {
            hand: stereo_point(&lh, &rh, image_height),
            target: stereo_point(&lt, &rt, image_height),
            tips,
            error_sigma,
        }
    }

    /// The hand or the target is not seen (`why`): undo the probe or the
    /// servo move that lost it, or end the trial.
    fn lost(&mut self, why: String) -> Decision {
        let undo = match self.servo.probe_lost(self.params.probe_retries) {
            Ok(Some(delta)) => Ok(Some((delta, MoveKind::Probe))),
            Ok(None) => self
                .servo
                .step_back(self.params.max_step_backs)
                .map(|d| d.map(|delta| (delta, MoveKind::Servo))),
            Err(e) => Err(e),
        };
        match undo {
            Ok(Some((delta, kind))) => {
                if kind == MoveKind::Servo {
                    self.moves += 1;
                }
                Decision::Move { delta, kind }
            }
            Ok(None) => Self::finish(Outcome::LostFeatures, why),
            Err(LostHand::NotReacquired) if self.recaptures < self.params.max_recaptures => {
                self.recaptures += 1;
                self.servo.count_recovery("recaptured");
                Decision::Recapture
            }
            Err(e) => Self::finish(Outcome::LostFeatures, format!("{why} ({e})")),
        }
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
        self.decided_on = None;
        let decision = self.decide_here(observation, rig);
        if matches!(decision, Decision::Move { .. }) {
            // A new pose: what was seen here says nothing there.
            self.misses = 0;
            self.unconfirmed.clear();
            self.confirmed_here = None;
            self.medians_here = 0;
        }
        decision
    }

    fn snapshot(&self) -> TaskProbe {
        self.probe()
    }
}

impl AlignTriangles {
    /// [`Task::decide`] at the current pose.
    fn decide_here(&mut self, observation: &StereoObservation, rig: RigState<'_>) -> Decision {
        let m = match self.measure(observation) {
            Ok(m) => m,
            Err(_) if self.misses < self.params.missing_recaptures => {
                self.misses += 1;
                self.servo.count_recovery("recaptured-missing");
                return Decision::Recapture;
            }
            Err(why) => {
                self.at_pose.clear();
                return self.lost(why);
            }
        };
        self.misses = 0;
        let m = match self.confirm(m) {
            Confirmation::Use(m) => m,
            Confirmation::Again => return Decision::Recapture,
            Confirmation::Stop(why) => return Self::finish(Outcome::LostFeatures, why),
            Confirmation::StepBack(delta) => {
                self.at_pose.clear();
                self.moves += 1;
                return Decision::Move {
                    delta,
                    kind: MoveKind::Servo,
                };
            }
        };
        let hand = DVector::from_column_slice(m.hand.as_slice());
        // Both tips were measured, so both are seen in both views.
        let seen = SeenInBoth::of(observation).expect("measured in both views");
        if !self.servo.probing()
            && self.disagreement(&seen)
            && let Some(decision) = self.views_disagree()
        {
            self.at_pose.clear();
            return decision;
        }
        self.reacquired = false;
        self.last_agreed = Some(seen.hand);
        // Learn from the move that brought us here.
        self.servo.learn((), &hand);
        // A probe sequence (the first, or again after J went bad) starts:
        // form p upright in each camera's vertical as measured now, and
        // learn the views' subspace from its motions.
        if self.servo.probing() {
            if self.servo.probes_taken() == 0 {
                self.views.restart(seen.hand);
            } else {
                self.views.probed(seen.hand);
            }
        }
        let (m, hand) = if self.servo.probing() && self.servo.probes_taken() == 0 {
            self.upright_deg = [&observation.left, &observation.right]
                .map(|o| o.as_ref().ok().and_then(|o| o.vertical_tilt_deg));
            // The confirmed reading (not necessarily this capture's) in
            // the new frame.
            let m = self.formed(m.tips, m.error_sigma, observation.image_height);
            let hand = DVector::from_column_slice(m.hand.as_slice());
            (m, hand)
        } else {
            (m, hand)
        };
        self.decided_on = Some(m.reading());
        // Probe stage: one motor at a time (eq. 6).
        let limits = servo::feature_limits(observation, self.params.image_margin_px);
        let all: Vec<usize> = (0..rig.motors.len()).collect();
        let bounds = servo::bounds(rig, &all);
        match self.servo.next_probe_in_view(
            (),
            hand.clone(),
            &self.params.probe_counts,
            Some(&limits),
            &bounds,
        ) {
            Ok(Some(delta)) => {
                return Decision::Move {
                    delta,
                    kind: MoveKind::Probe,
                };
            }
            Ok(None) => {
                if self.views.pending() {
                    self.views.learn(seen.hand_sigma.map_or(0.0, |s| s.norm()));
                }
            }
            Err(e) => return Self::finish(Outcome::ProbeFailed, e.to_string()),
        }
        // Servo stage: the mean of the captures at this pose.
        self.at_pose.push(m);
        let m = Measured::mean(&self.at_pose);
        self.decided_on = Some(m.reading());
        let hand = DVector::from_column_slice(m.hand.as_slice());
        if self.worth_averaging(&(m.target - m.hand), m.error_sigma.as_ref()) {
            return Decision::Recapture;
        }
        self.at_pose.clear();
        let goal = ServoGoal {
            feature: (),
            error: DVector::from_column_slice((m.target - m.hand).as_slice()),
            features: hand,
            tolerance_px: self.params.tolerance_px,
            may_arrive: true,
            budget_left: self.moves < self.params.max_moves,
            bounds,
            limits,
            damping: None,
            error_sigma: m
                .error_sigma
                .map(|s| DVector::from_column_slice(s.as_slice())),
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

    /// What [`Task::snapshot`] reports.
    fn probe(&self) -> TaskProbe {
        TaskProbe {
            image_error_px: self.servo.error().cloned(),
            jacobian: self.servo.jacobian().cloned(),
            limit_violations: self.servo.counts().limit_violations,
            moves_per_block: Vec::new(),
            counts: self.servo.counts().clone(),
            upright_deg: self.upright_deg,
            jacobian_motors: None,
            decided_on: self.decided_on,
        }
    }
}

#[cfg(test)]
mod tests {
    //! The task in a scripted world: the hand tip moves linearly with the
    //! counts, the target stands still, and a tip is found unless its blob
    //! would touch the image border (or a glint hides it).

    use super::*;
    use nalgebra::{DMatrix, Matrix3, Point2};
    use uvs_controllers::{DampedLeastSquares, DlsParams};
    use uvs_estimators::ThreeProbe;
    use uvs_rig_api::MotorSpec;
    use uvs_vision::{Observation, PointFeature, VisionError};

    const WIDTH: u32 = 768;
    const HEIGHT: u32 = 576;
    /// A tip closer than this to the border has its blob cut off, pixels.
    const BLOB_PX: f64 = 20.0;

    struct World {
        motors: Vec<MotorSpec>,
        positions: Vec<i32>,
        /// Image motion of the hand tip per count, in p = (x_L, x_R, y_L).
        j: Matrix3<f64>,
        hand0: Vector3<f64>,
        target: Vector3<f64>,
        /// The hand is not found within `.1` pixels of `.0` (in p).
        glint: Option<(Vector3<f64>, f64)>,
        /// The hand is not found in these captures (0 the first), wherever
        /// it is: a detection that comes and goes with the noise.
        flicker: std::ops::Range<usize>,
        /// Within 3 px of the goal, the hand's x_L is read this far off, to
        /// the right in even captures and to the left in odd ones (noise
        /// whose mean is 0).
        jitter_px: f64,
        /// The standard deviation the vision reports for the hand's tips.
        hand_sigma_px: Option<[f64; 2]>,
        /// In these captures the left view reads the hand's tip this many
        /// pixels below it (something else there, in that view only).
        misread: (std::ops::Range<usize>, f64),
        /// The misread grows by its size from capture to capture: no two
        /// readings alike.
        flutter: bool,
        /// The standard deviation the vision reports for a misread tip,
        /// where not `hand_sigma_px` (a reflection widens its fit).
        misread_sigma_px: Option<[f64; 2]>,
        /// In these captures the left view reads the target's tip this many
        /// pixels to the right of where it stands (the hand merged with it,
        /// or, to the end of the trial, a knocked camera).
        target_misread: (std::ops::Range<usize>, f64),
        captures: usize,
        /// Every move the task made.
        moves: Vec<(Vec<i32>, MoveKind)>,
        /// Captures the task asked for again without moving.
        recaptures: usize,
        /// The capture after which each move in `moves` was made.
        moved_at: Vec<usize>,
        /// The captures after which the task asked to search both images whole.
        reacquires: Vec<usize>,
    }

    impl World {
        fn new(j: Matrix3<f64>, hand0: Vector3<f64>, target: Vector3<f64>) -> Self {
            let motor = |name: &str| MotorSpec {
                name: name.into(),
                min: -2000,
                max: 2000,
                max_step: 200,
            };
            Self {
                motors: vec![motor("shoulder"), motor("elbow"), motor("zed")],
                positions: vec![0; 3],
                j,
                hand0,
                target,
                glint: None,
                flicker: 0..0,
                jitter_px: 0.0,
                hand_sigma_px: None,
                misread: (0..0, 0.0),
                flutter: false,
                misread_sigma_px: None,
                target_misread: (0..0, 0.0),
                captures: 0,
                moves: Vec::new(),
                recaptures: 0,
                moved_at: Vec::new(),
                reacquires: Vec::new(),
            }
        }

        /// The counts of every probe move of `motor`, in order.
        fn probes_of(&self, motor: usize) -> Vec<i32> {
            self.moves
                .iter()
                .filter(|(d, k)| *k == MoveKind::Probe && d[motor] != 0)
                .map(|(d, _)| d[motor])
                .collect()
        }

        fn hand(&self) -> Vector3<f64> {
            let m = Vector3::from_iterator(self.positions.iter().map(|&c| f64::from(c)));
            self.hand0 + self.j * m
        }

        fn observe(&self) -> StereoObservation {
            let hand = self.hand();
            let hidden = self.glint.is_some_and(|(at, r)| (hand - at).norm() < r)
                || self.flicker.contains(&self.captures);
            let misreading = self.misread.0.contains(&self.captures);
            let side = |x: f64, hand: &Vector3<f64>, hand_x: f64, hand_dv: f64| {
                let v = |p: &Vector3<f64>| f64::from(HEIGHT) - p.z;
                let inside = |u: f64, v: f64| {
                    u > BLOB_PX
                        && v > BLOB_PX
                        && u < f64::from(WIDTH) - BLOB_PX
                        && v < f64::from(HEIGHT) - BLOB_PX
                };
                if hidden || !inside(hand_x, v(hand)) {
                    return Err(VisionError::NotFound {
                        feature: HAND_TIP,
                        reason: "blob touches the border of the searched area".into(),
                    });
                }
                let point = |name: &str, u: f64, v: f64, sigma_px| PointFeature {
                    name: name.into(),
                    position: Point2::new(u, v),
                    residual_px: 0.05,
                    sigma_px,
                };
                let target_sigma = self.hand_sigma_px.map(|_| [0.0; 2]);
                let hand_sigma = match self.misread_sigma_px {
                    Some(wide) if hand_dv != 0.0 => Some(wide),
                    _ => self.hand_sigma_px,
                };
                Ok(Observation {
                    points: vec![
                        point(HAND_TIP, hand_x, v(hand) + hand_dv, hand_sigma),
                        point(TARGET_TIP, x, v(&self.target), target_sigma),
                    ],
                    lines: Vec::new(),
                    vertical_tilt_deg: None,
                })
            };
            let near = (hand - self.target).norm() < 3.0;
            let jitter = if !near {
                0.0
            } else if self.captures.is_multiple_of(2) {
                self.jitter_px
            } else {
                -self.jitter_px
            };
            StereoObservation {
                left: side(
                    self.target.x
                        + if self.target_misread.0.contains(&self.captures) {
                            self.target_misread.1
                        } else {
                            0.0
                        },
                    &hand,
                    hand.x + jitter,
                    if misreading {
                        // With `flutter`, it grows by its size each capture.
                        if self.flutter {
                            self.misread.1 * (1 + self.captures) as f64
                        } else {
                            self.misread.1
                        }
                    } else {
                        0.0
                    },
                ),
                right: side(self.target.y, &hand, hand.y, 0.0),
                image_width: WIDTH,
                image_height: HEIGHT,
            }
        }

        /// Run the task to its end (at most 60 decisions).
        fn run(&mut self, task: &mut AlignTriangles) -> (Outcome, String) {
            for _ in 0..60 {
                let observation = self.observe();
                self.captures += 1;
                let positions = self.positions.clone();
                let decision = task.decide(
                    &observation,
                    RigState {
                        positions: &positions,
                        motors: &self.motors,
                        gripper: None,
                    },
                );
                match decision {
                    Decision::Move { delta, kind } => {
                        for (p, d) in self.positions.iter_mut().zip(&delta) {
                            *p += d;
                        }
                        self.moves.push((delta, kind));
                        self.moved_at.push(self.captures - 1);
                    }
                    Decision::Finish { outcome, detail } => return (outcome, detail),
                    Decision::Recapture => self.recaptures += 1,
                    Decision::Reacquire => self.reacquires.push(self.captures - 1),
                    Decision::Grip(_) => panic!("no gripper"),
                }
            }
            panic!("no end in 60 decisions");
        }
    }

    fn task(gain: f64) -> AlignTriangles {
        task_within(gain, 1.0)
    }

    fn task_within(gain: f64, tolerance_px: f64) -> AlignTriangles {
        let params = AlignTrianglesParams {
            tolerance_px,
            ..AlignTrianglesParams::default()
        };
        task_with(params, gain)
    }

    /// The task with `params`, the three-probe J and the full
    /// Gauss-Newton step times `gain`.
    fn task_with(params: AlignTrianglesParams, gain: f64) -> AlignTriangles {
        let params = params.check(3).expect("valid");
        let law = DampedLeastSquares::new(
            DlsParams {
                gain,
                damping: 1e-12,
                weights: Vec::new(),
            }
            .check(3)
            .expect("valid"),
        );
        AlignTriangles::new(params, Box::new(ThreeProbe::new()), Box::new(law))
    }

    /// Shoulder moves the hand across both images, elbow up them, zed
    /// mostly across (px per count, p = (x_L, x_R, y_L)).
    fn jacobian() -> Matrix3<f64> {
        Matrix3::new(0.5, 0.1, 0.2, 0.4, 0.1, -0.2, 0.05, 1.0, 0.1)
    }

    #[test]
    fn of_two_captures_that_agree_within_a_widened_noise_the_move_is_decided_on_the_sharper() {
        // The second capture at the start reads the hand's tip 1.5 px low
        // in the left view, as a reflection on it would, and reports the
        // wider noise its fit has: within that noise it agrees with the
        // first, sharp, capture. The first probe is decided on the sharp one.
        let hand0 = Vector3::new(300.0, 420.0, 200.0);
        let mut world = World::new(jacobian(), hand0, hand0 + Vector3::new(40.0, -30.0, 60.0));
        world.hand_sigma_px = Some([0.02; 2]);
        world.misread = (1..2, 1.5);
        world.misread_sigma_px = Some([0.8; 2]);
        let mut task = task(1.0);
        let mut decide = |world: &mut World| {
            let observation = world.observe();
            world.captures += 1;
            let positions = world.positions.clone();
            task.decide(
                &observation,
                RigState {
                    positions: &positions,
                    motors: &world.motors,
                    gripper: None,
                },
            )
        };
        assert!(matches!(decide(&mut world), Decision::Recapture));
        assert!(matches!(
            decide(&mut world),
            Decision::Move {
                kind: MoveKind::Probe,
                ..
            }
        ));
        let used = task.snapshot().decided_on.expect("decided on a reading");
        let true_v = f64::from(HEIGHT) - hand0.z;
        assert!((used.hand[0].y - true_v).abs() < 1e-9, "{used:?}");
    }

    #[test]
    fn a_probe_that_takes_the_hand_out_of_view_is_undone_and_retried_the_other_way() {
        // The hand starts 60 px below the top of both images; the elbow's
        // probe (80 counts, 80 px up) would take it out of the top.
        let hand0 = Vector3::new(300.0, 420.0, f64::from(HEIGHT) - 60.0);
        let target = hand0 + Vector3::new(40.0, -30.0, -150.0);
        let mut world = World::new(jacobian(), hand0, target);
        let mut task = task(1.0);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        let probes: Vec<&Vec<i32>> = world
            .moves
            .iter()
            .filter(|(_, k)| *k == MoveKind::Probe)
            .map(|(d, _)| d)
            .collect();
        assert_eq!(
            probes,
            [
                &vec![60, 0, 0],
                &vec![0, 80, 0],
                &vec![0, -80, 0], // undone
                &vec![0, -80, 0], // and tried the other way
                &vec![0, 0, 40],
            ]
        );
        assert_eq!(
            task.snapshot().counts.recoveries.get("probe-stepped-back"),
            Some(&1)
        );
        // J from the moves made, with their signs: the world's J.
        let j = task.snapshot().jacobian.expect("probed");
        let truth = DMatrix::from_column_slice(3, 3, jacobian().as_slice());
        assert!((j - &truth).norm() < 1e-9, "{truth}");
    }

    #[test]
    fn a_probe_lost_both_ways_is_retried_at_half_the_counts() {
        // The elbow moves the hand 5 px a count up the images: its 80-count
        // probe (400 px) loses the hand 200 px below the top either way, 40
        // counts down (200 px) keep it in view.
        let mut j = jacobian();
        j[(2, 1)] = 5.0;
        let hand0 = Vector3::new(300.0, 420.0, f64::from(HEIGHT) - 200.0);
        let target = Vector3::new(340.0, 390.0, 276.0);
        let mut world = World::new(j, hand0, target);
        // One elbow count is 5 px: within 3 px is as near as counts get.
        let mut task = task_within(1.0, 3.0);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        let elbow = world.probes_of(1);
        // Each lost try undone: up, down, half up, then half down holds.
        assert_eq!(elbow, [80, -80, -80, 80, 40, -40, -40]);
        assert_eq!(
            task.snapshot().counts.recoveries.get("probe-stepped-back"),
            Some(&3)
        );
        let got = task.snapshot().jacobian.expect("probed");
        let truth = DMatrix::from_column_slice(3, 3, j.as_slice());
        assert!(
            (got - &truth).norm() < 1e-9,
            "J from the half probe: {truth}"
        );
    }

    #[test]
    fn a_probe_that_keeps_losing_the_hand_ends_the_trial_saying_so() {
        // Any elbow probe, even halved, takes the hand out of the images.
        let hand0 = Vector3::new(300.0, 420.0, 300.0);
        let mut j = jacobian();
        j[(2, 1)] = 100.0;
        let mut world = World::new(j, hand0, hand0 + Vector3::new(10.0, 10.0, 10.0));
        let mut task = task(1.0);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::LostFeatures);
        assert!(detail.contains("probe lost the hand 4 times"), "{detail}");
        let elbow = world.probes_of(1);
        // Each try undone, the other way, then half each way; the fourth
        // loss ends it.
        assert_eq!(elbow, [80, -80, -80, 80, 40, -40, -40]);
    }

    #[test]
    fn a_servo_move_that_loses_the_hand_is_undone_and_the_next_step_is_shorter() {
        // A glint hides the hand 80 % of the way to the target, exactly
        // where the first step (gain 0.8) would put it.
        let hand0 = Vector3::new(300.0, 420.0, 300.0);
        let target = hand0 + Vector3::new(60.0, 40.0, -70.0);
        let mut world = World::new(jacobian(), hand0, target);
        // The servo starts where the probes left the hand.
        let probed = jacobian() * Vector3::new(60.0, 80.0, 40.0);
        let start = hand0 + probed;
        world.glint = Some((start + (target - start) * 0.8, 4.0));
        let mut task = task(0.8);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        assert_eq!(
            task.snapshot().counts.recoveries.get("servo-stepped-back"),
            Some(&1)
        );
        let servo: Vec<&Vec<i32>> = world
            .moves
            .iter()
            .filter(|(_, k)| *k == MoveKind::Servo)
            .map(|(d, _)| d)
            .collect();
        let back: Vec<i32> = servo[0].iter().map(|c| -c).collect();
        assert_eq!(servo[1], &back, "the lost move undone");
        let length = |d: &Vec<i32>| {
            (jacobian() * Vector3::from_iterator(d.iter().map(|&c| f64::from(c)))).norm()
        };
        assert!(
            length(servo[2]) <= length(servo[0]) / 2.0 + 1.0,
            "the next step is cut to half the lost one's image motion"
        );
    }

    /// Captures before the first servo move's: the start and each probe
    /// read twice (a reading is confirmed by a second one until J can
    /// predict it).
    const PROBED: usize = 8;

    #[test]
    fn a_frame_the_hand_is_missing_from_is_taken_again_before_anything_is_undone() {
        let hand0 = Vector3::new(300.0, 420.0, 300.0);
        let mut world = World::new(jacobian(), hand0, hand0 + Vector3::new(60.0, 40.0, -70.0));
        world.flicker = PROBED..PROBED + 3;
        let mut task = task(0.8);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        let recoveries = task.snapshot().counts.recoveries;
        assert_eq!(recoveries.get("recaptured-missing"), Some(&3));
        assert_eq!(recoveries.get("servo-stepped-back"), None);
    }

    #[test]
    fn a_hand_still_lost_after_stepping_back_is_captured_again_before_the_trial_ends() {
        // With no recapture of a missing view first: the hand is not found
        // after the first servo move, after stepping back and once more; it
        // is seen again at the capture after.
        let hand0 = Vector3::new(300.0, 420.0, 300.0);
        let target = hand0 + Vector3::new(60.0, 40.0, -70.0);
        let run = |max_recaptures: usize| {
            let mut world = World::new(jacobian(), hand0, target);
            world.flicker = PROBED..PROBED + 3;
            let params = AlignTrianglesParams {
                max_recaptures,
                missing_recaptures: 0,
                ..AlignTrianglesParams::default()
            };
            let mut task = task_with(params, 0.8);
            let end = world.run(&mut task);
            let recaptured = task.snapshot().counts.recoveries.get("recaptured").copied();
            (end, recaptured)
        };
        let ((outcome, detail), recaptured) = run(3);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        assert_eq!(recaptured, Some(2));
        // Allowed one recapture only, the trial ends saying why.
        let ((outcome, detail), recaptured) = run(1);
        assert_eq!(outcome, Outcome::LostFeatures);
        assert!(
            detail.contains("still lost after stepping back"),
            "{detail}"
        );
        assert_eq!(recaptured, Some(1));
    }

    #[test]
    fn a_reading_off_by_noise_near_the_goal_is_averaged_not_chased() {
        // An exact J lands the hand on the goal in one move; each capture
        // then reads x_L 0.5 px off, alternately either way, with a reported
        // sigma of 0.35 px, against a tolerance of 0.4 px.
        let run = |max_averaged_captures: usize| {
            let mut world = World::new(
                Matrix3::from_diagonal(&Vector3::new(0.5, 0.4, -0.3)),
                Vector3::new(300.0, 320.0, 400.0),
                Vector3::new(340.0, 300.0, 380.0),
            );
            world.jitter_px = 0.5;
            world.hand_sigma_px = Some([0.35, 0.35]);
            let params = AlignTrianglesParams {
                tolerance_px: 0.4,
                max_averaged_captures,
                ..AlignTrianglesParams::default()
            };
            let mut task = task_with(params, 1.0);
            let end = world.run(&mut task);
            let servo_moves = world
                .moves
                .iter()
                .filter(|(_, k)| *k == MoveKind::Servo)
                .count();
            let confirming = task.snapshot().counts.recoveries["recaptured-unconfirmed"];
            (end.0, servo_moves, world.recaptures - confirming)
        };
        // Averaged: two captures at the goal read it exactly; no move more.
        assert_eq!(run(4), (Outcome::Converged, 1, 1));
        // One capture a pose: the hand is moved about the goal on the noise.
        let (_, moves, recaptures) = run(1);
        assert!(moves > 1, "{moves} servo moves");
        assert_eq!(recaptures, 0);
    }

    /// The world's hand far from its target, for a servo of several moves.
    fn far_world() -> World {
        let hand0 = Vector3::new(300.0, 420.0, 300.0);
        World::new(jacobian(), hand0, hand0 + Vector3::new(60.0, -40.0, -120.0))
    }

    #[test]
    fn a_reading_unlike_js_prediction_is_taken_again_and_not_moved_on() {
        // After the probes and two servo moves, one capture's left view
        // reads the hand 30 px below where it is.
        let misread = after_second_servo_move();
        let mut world = far_world();
        world.misread = (misread..misread + 1, 30.0);
        let mut task = task(0.5);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        assert!(!world.moved_at.contains(&misread), "{:?}", world.moved_at);
        assert!(world.reacquires.is_empty());
        assert!(world.recaptures > 0);
    }

    /// The first capture after the second servo move in [`far_world`]
    /// (the first is long: the views' check allows a share of it).
    fn after_second_servo_move() -> usize {
        let mut world = far_world();
        world.run(&mut task(0.5));
        let (second, _) = world
            .moves
            .iter()
            .enumerate()
            .filter(|(_, (_, k))| *k == MoveKind::Servo)
            .nth(1)
            .expect("two servo moves");
        world.moved_at[second] + 1
    }

    #[test]
    fn readings_that_never_agree_at_a_pose_end_the_trial_without_a_move() {
        // From the first capture on, the left view reads the hand off by
        // 10 px more each time: no two readings agree, nor any with their
        // median.
        let mut world = far_world();
        world.misread = (0..1000, 10.0);
        world.flutter = true;
        let mut task = task(0.5);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::LostFeatures, "{detail}");
        assert!(detail.contains("no reading confirmed"), "{detail}");
        assert!(world.moves.is_empty(), "{:?}", world.moves);
        let recoveries = task.snapshot().counts.recoveries;
        assert_eq!(recoveries.get("median-of-unconfirmed"), Some(&MAX_MEDIANS));
    }

    #[test]
    fn a_hand_one_view_misreads_twice_alike_is_searched_again_and_not_moved_on() {
        // After two servo moves, two captures in a row read the left view's
        // hand 30 px below where it is: they confirm each other, and the views' check finds the
        // reading leaves the probes' subspace.
        let misread = after_second_servo_move();
        let mut world = far_world();
        world.misread = (misread..misread + 2, 30.0);
        let mut task = task(0.5);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        assert_eq!(
            world.reacquires,
            [misread + 1],
            "moved at {:?}",
            world.moved_at
        );
        for c in [misread, misread + 1] {
            assert!(!world.moved_at.contains(&c), "{c}: {:?}", world.moved_at);
        }
        let recoveries = task.snapshot().counts.recoveries;
        assert_eq!(recoveries.get("views-reacquired"), Some(&1));
        assert_eq!(recoveries.get("reprobed-views-disagree"), None);
    }

    /// Whether the move made after capture `c` undid the move before it.
    fn stepped_back_at(world: &World, c: usize) -> bool {
        let i = world.moved_at.iter().position(|&m| m == c);
        i.is_some_and(|i| {
            i > 0
                && world.moves[i]
                    .0
                    .iter()
                    .zip(&world.moves[i - 1].0)
                    .all(|(a, b)| *a == -*b)
        })
    }

    #[test]
    fn a_target_two_captures_agree_has_moved_is_stepped_back_from_not_moved_on() {
        // After two servo moves, the hand lands where two captures read the
        // target 15 px to the right in the left view (merged with the hand):
        // they agree with each other, but the target stands still.
        let misread = after_second_servo_move();
        let mut world = far_world();
        world.target_misread = (misread..misread + 2, 15.0);
        let mut task = task(0.5);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        assert!(!world.moved_at.contains(&misread), "{:?}", world.moved_at);
        assert!(stepped_back_at(&world, misread + 1), "{:?}", world.moves);
        let recoveries = task.snapshot().counts.recoveries;
        assert_eq!(recoveries.get("target-moved-stepped-back"), Some(&1));
        // Converged on the target where it stands.
        assert!((world.hand() - world.target).norm() < 1.5);
    }

    #[test]
    fn a_target_still_moved_after_stepping_back_is_taken_as_a_moved_camera() {
        // From after the second servo move to the end, the left view sees
        // the target 15 px to the right (the camera turned): one step back,
        // then the task servoes to the target where the views now see it.
        let moved = after_second_servo_move();
        let mut world = far_world();
        world.target_misread = (moved..usize::MAX, 15.0);
        let mut task = task(0.5);
        let (outcome, detail) = world.run(&mut task);
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        assert!(stepped_back_at(&world, moved + 1), "{:?}", world.moves);
        let recoveries = task.snapshot().counts.recoveries;
        assert_eq!(recoveries.get("target-moved-stepped-back"), Some(&1));
        let seen = world.target + Vector3::new(15.0, 0.0, 0.0);
        assert!((world.hand() - seen).norm() < 1.5);
    }

    #[test]
    fn views_that_keep_disagreeing_are_probed_again_then_go_unchecked() {
        // From capture 5 on, the left view reads the hand 30 px low, near
        // enough the target for that to stand out of the perspective's share.
        let hand0 = Vector3::new(300.0, 420.0, 300.0);
        let mut world = World::new(jacobian(), hand0, hand0 + Vector3::new(20.0, -15.0, -25.0));
        world.misread = (5..usize::MAX, 30.0);
        let mut task = task(0.5);
        let (outcome, detail) = world.run(&mut task);
        // The servo then goes where the misread says (the world cannot
        // tell it apart from the target): what a check-free loop would do.
        assert_eq!(outcome, Outcome::Converged, "{detail}");
        let recoveries = task.snapshot().counts.recoveries;
        let max_reprobes = AlignTrianglesParams::default().max_reprobes;
        assert_eq!(
            recoveries.get("reprobed-views-disagree"),
            Some(&max_reprobes)
        );
        // Each disagreement was searched again whole first.
        assert_eq!(world.reacquires.len(), max_reprobes + 1);
        assert_eq!(recoveries.get("views-unchecked"), Some(&1));
    }

    #[test]
    fn p_is_formed_upright_in_the_measured_vertical() {
        // A view rolled by 30 degrees: the hand 50 px above the target along
        // the image of the vertical is, upright, straight above it (the
        // paper's y_L is the height, x_L carries none of it).
        let target = Point2::new(400.0, 300.0);
        let rolled =
            target + Rotation2::new(30f64.to_radians()) * nalgebra::Vector2::new(0.0, -50.0);
        let up = upright(rolled, target, Some(30.0));
        assert!((up - Point2::new(400.0, 250.0)).norm() < 1e-9, "{up}");
        // No measured vertical: the image as it is.
        assert_eq!(upright(rolled, target, None), rolled);
    }
}
