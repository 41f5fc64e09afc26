//! [`ServoLoop`]: the part of every image-guided task that is the same from
//! task to task. It holds the estimator and the law and does, in this order
//! at each capture:
//!
//! 1. **learn** ([`ServoLoop::learn`]) from the move that brought the hand
//!    here, measured on the same hand feature as before it: while probing,
//!    the move is kept as a probe; afterwards it goes to
//!    [`JacobianEstimator::observe`], whose [`Update`] is counted per kind
//!    ([`ServoCounts`]). Whether a measured motion unlike J's prediction is
//!    learnt from is the estimator's own outlier gate (its `Guards`, set in
//!    the config), not the loop's. When the estimator reports ill-conditioning the
//!    loop probes again, at most [`LoopRules::max_reprobes`] times;
//! 2. **probe** ([`ServoLoop::next_probe`]): one motor at a time (eq. 6), then
//!    J from the probes ([`probe_jacobian`]), made from the moves actually
//!    made (their signs and sizes). With the image's limits
//!    ([`ServoLoop::next_probe_in_view`]) a probe whose motion J already
//!    predicts (a re-probe) goes the way that keeps the hand farther from the
//!    borders; a probe after which the hand is lost is undone
//!    ([`ServoLoop::probe_lost`]) and tried again the other way, then at half
//!    the counts, a bounded number of times;
//! 3. **recover** ([`ServoLoop::step_back`]): a servo move after which the
//!    hand is lost is undone and the next step cut to half its predicted
//!    image motion, a bounded number of times a trial;
//! 4. **step** ([`ServoLoop::servo`]) toward a goal: the stopping rules
//!    (arrived within the tolerance, or settled within
//!    [`Settle::within_px`] for [`Settle::moves`] moves; diverged; out of
//!    moves), then one law step through [`super::law_step`] (the only place
//!    a law is called; its [`StepStatus`] is counted per kind), cut to a
//!    pending step limit and damped ([`super::Damping`]) where the goal
//!    asks, then the stall rule.
//!
//! The task keeps what is its own: which feature is the hand, where the
//! goal is, the move budget, the phases.

use super::{Damping, Step, law_step};
use crate::Outcome;
use nalgebra::{DMatrix, DVector};
use std::collections::BTreeMap;
use uvs_controllers::{FeatureLimits, ServoInput, ServoLaw, StepBounds, StepStatus};
use uvs_estimators::{EstimatorError, JacobianEstimator, Update, probe_jacobian};

/// A law that will not move (its step rounds to zero counts) has arrived
/// when every component of the error is within the tolerance plus this many
/// of its measured standard deviations.
pub(crate) const ARRIVAL_SIGMAS: f64 = 2.0;

/// Whether every component of `error` is within `tolerance_px` plus
/// [`ARRIVAL_SIGMAS`] of its measured standard deviation `sigma`: what the
/// noise alone could leave of an arrival.
pub(crate) fn within_noise<'a>(
    error: impl IntoIterator<Item = &'a f64>,
    sigma: impl IntoIterator<Item = &'a f64>,
    tolerance_px: f64,
) -> bool {
    error
        .into_iter()
        .zip(sigma)
        .all(|(e, s)| e.abs() < tolerance_px + ARRIVAL_SIGMAS * s)
}

/// The rules a [`ServoLoop`] stops, re-probes and gates by.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopRules {
    /// Stalled after this many steps in a row that round to zero counts.
    pub max_stalled_moves: usize,
    /// Probe again at most this many times when the estimator reports its J
    /// ill-conditioned (0: never).
    pub max_reprobes: usize,
    /// Diverged when the image error grows beyond this factor of the first
    /// error (or of the tolerance, if larger); `None`: no divergence rule.
    pub divergence_factor: Option<f64>,
    /// Done also after staying near the goal for a while; `None`: only
    /// within the tolerance.
    pub settle: Option<Settle>,
    /// A hand feature seen farther than this (plus the predicted motion's
    /// length) from where J predicts the last move took it is implausible
    /// ([`ServoLoop::unlike_prediction`]), for a task choosing between
    /// measurements of it, pixels; `None`: every one is plausible. Learning
    /// does not use it: the estimator's own guard decides that.
    pub implausible_px: Option<f64>,
    /// Probe again (within `max_reprobes`) when J's prediction of the last
    /// move was off by more than this fraction of the predicted motion and
    /// by more than the features' noise explains (a knocked camera: J is
    /// wrong, not stale), while the hand is farther from the goal than the
    /// probes moved it in the image (nearer, a probe could sweep it into the
    /// goal); `None`: never for that.
    pub reprobe_prediction_error: Option<f64>,
}

/// The settle rule: a servo that has stayed within `within_px` for more than
/// `moves` moves in a row is done.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settle {
    /// The error bound, pixels (largest component).
    pub within_px: f64,
    /// Moves in a row within it after which the servo is done.
    pub moves: usize,
}

/// What a [`ServoLoop`] counted over a trial, for the trial record.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServoCounts {
    /// The estimator's answers to the observed moves, by kind
    /// ([`Update::as_str`]: `"updated"`, `"fixed"`, `"skipped-small-move"`,
    /// `"rejected-outlier"`, `"no-estimate"`).
    pub updates: BTreeMap<&'static str, usize>,
    /// The law's steps, by status ([`StepStatus::as_str`]: `"optimal"`,
    /// `"clamped"`, `"relaxed"`, `"fallback"`).
    pub steps: BTreeMap<&'static str, usize>,
    /// Times the loop probed again after the estimator reported
    /// ill-conditioning.
    pub reprobes: usize,
    /// Steps the law proposed outside the motor bounds (clamped before
    /// sending).
    pub limit_violations: usize,
    /// What the loop did to keep or get the hand back in view, by kind:
    /// `probe-turned` (a probe sent the other way than configured because
    /// J predicted it would take the hand past the image's limits),
    /// `probe-stepped-back` (a probe undone after the hand was lost; the
    /// retry goes the other way, then at half the counts),
    /// `servo-stepped-back` (a servo move undone after the hand was lost).
    pub recoveries: BTreeMap<&'static str, usize>,
}

impl ServoCounts {
    fn count_update(&mut self, update: Update) {
        *self.updates.entry(update.as_str()).or_insert(0) += 1;
    }

    fn count_step(&mut self, status: StepStatus) {
        *self.steps.entry(status.as_str()).or_insert(0) += 1;
    }

    fn count_recovery(&mut self, kind: &'static str) {
        *self.recoveries.entry(kind).or_insert(0) += 1;
    }
}

/// Why the hand could not be kept in view or got back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LostHand {
    /// Every try of one motor's probe lost the hand.
    #[error(
        "motor {motor}'s probe lost the hand {tries} times (last {counts} counts), \
         stepping back each time"
    )]
    ProbeRetries {
        /// The motor's index.
        motor: usize,
        /// Probes of it made.
        tries: usize,
        /// The last probe's counts.
        counts: i32,
    },
    /// The hand stayed lost after the move that lost it was undone.
    #[error("still lost after stepping back")]
    NotReacquired,
    /// The servo moves lost the hand more often than allowed.
    #[error("lost the hand after {0} servo moves, stepping back each time")]
    StepBacks(usize),
}

/// How the probe of the motor being probed is to be made: the other way
/// than configured, at the configured counts halved this many times; and
/// what was tried.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct ProbeTry {
    flipped: bool,
    halvings: u32,
    /// Probes of this motor that lost the hand.
    lost: usize,
    /// The last probe was undone and the hand not yet seen again.
    stepped_back: bool,
}

/// One step asked of [`ServoLoop::servo`]: where the hand is, the error to
/// its goal, and what the task allows.
#[derive(Debug, Clone)]
pub struct ServoGoal<F, K> {
    /// The hand feature the error is measured on (the loop learns from the
    /// step only if the next capture measures the same one).
    pub feature: F,
    /// The hand feature's value, in p.
    pub features: DVector<f64>,
    /// The image error, goal less hand, in p.
    pub error: DVector<f64>,
    /// Arrived when every component of the error is below this, pixels.
    pub tolerance_px: f64,
    /// Whether arriving may end the servo now (a task that coasted on a
    /// prediction may want a measurement first).
    pub may_arrive: bool,
    /// Whether the task's move budget allows another move.
    pub budget_left: bool,
    /// Bounds of the step, counts per motor.
    pub bounds: StepBounds,
    /// The image, less the margin, for laws that keep features in view.
    pub limits: FeatureLimits,
    /// Damp the step ([`Damping`]) as one of a run of steps toward the goal
    /// named so; `None`: undamped.
    pub damping: Option<K>,
    /// Standard deviation of each error component's measurement, pixels,
    /// when the vision estimates it (see [`ServoInput::error_sigma`]).
    pub error_sigma: Option<DVector<f64>>,
}

/// What [`ServoLoop::servo`] decided.
#[derive(Debug, Clone, PartialEq)]
pub enum ServoStep {
    /// The goal is reached (within the tolerance, or settled).
    Arrived {
        /// The error's largest component, pixels.
        error_px: f64,
    },
    /// Move by these counts (one per motor of the bounds).
    Move {
        /// Whole counts, within the bounds.
        counts: Vec<i32>,
    },
    /// The task's move budget is spent.
    OutOfMoves {
        /// The error's largest component, pixels.
        error_px: f64,
    },
    /// The trial is over.
    Stop {
        /// How it ended.
        outcome: Outcome,
        /// A human-readable reason.
        detail: String,
    },
}

/// A move made, to learn from at the next capture: the hand feature it was
/// measured on, its value before the move, and the move.
type LastMove<F> = (F, DVector<f64>, DVector<f64>);

/// The shared servo loop: estimator, law, probes, learning, the step and
/// the stopping rules. `F` names the hand feature a move is measured on
/// (`()` for a task with one); `K` names a damped goal.
pub struct ServoLoop<F = (), K = ()> {
    estimator: Box<dyn JacobianEstimator>,
    law: Box<dyn ServoLaw>,
    rules: LoopRules,
    probing: bool,
    /// Probe moves made so far and the feature change each produced.
    probes: (Vec<DVector<f64>>, Vec<DVector<f64>>),
    last: Option<LastMove<F>>,
    stalled: usize,
    /// Moves in a row within the settle bound.
    settled: usize,
    first_error: Option<f64>,
    error: Option<DVector<f64>>,
    /// The size (norm) of the last error's measurement sigma, pixels: about
    /// the noise of a measured image motion (0 when unknown).
    noise_px: f64,
    /// The longest image motion of the last probes, pixels: nearer the goal
    /// than this, probing again could sweep the hand into it.
    probe_reach_px: f64,
    damping: Damping<K>,
    /// The next step's image error is cut to this length, pixels.
    step_limit_px: Option<f64>,
    /// How far off J's prediction of the last measured move was, relative
    /// to the predicted motion; for the law.
    prediction_error: Option<f64>,
    /// The relative prediction errors of every move learnt from since J
    /// was probed.
    prediction_errors: Vec<f64>,
    counts: ServoCounts,
    /// The probe of the motor being probed.
    probe_try: ProbeTry,
    /// A servo move was undone and the hand not yet seen again.
    stepped_back: bool,
}

/// Predicted motions shorter than this (pixels) count as this long when the
/// prediction error is taken relative to them.
const MIN_PREDICTED_PX: f64 = 2.0;
/// A prediction residual beyond this many noise sizes is not the noise.
pub const NOISE_SIGMAS: f64 = 3.0;
/// The estimator learns from a move only if the measurement noise of its
/// image motion is at most this fraction of the motion J predicts: an
/// update (Broyden's replaces J along the move by dp / |dm|) carries that
/// noise into J at this relative size. Near the goal, where the moves are
/// tenths of a pixel, J is left as the larger moves made it.
const MAX_LEARN_NOISE: f64 = 0.1;

impl<F: Copy + PartialEq, K: PartialEq> ServoLoop<F, K> {
    /// A loop with its estimator and law, probing first.
    pub fn new(
        estimator: Box<dyn JacobianEstimator>,
        law: Box<dyn ServoLaw>,
        rules: LoopRules,
    ) -> Self {
        Self {
            estimator,
            law,
            rules,
            probing: true,
            probes: (Vec::new(), Vec::new()),
            last: None,
            stalled: 0,
            settled: 0,
            first_error: None,
            error: None,
            damping: Damping::default(),
            step_limit_px: None,
            prediction_error: None,
            prediction_errors: Vec::new(),
            noise_px: 0.0,
            probe_reach_px: 0.0,
            counts: ServoCounts::default(),
            probe_try: ProbeTry::default(),
            stepped_back: false,
        }
    }

    /// The current Jacobian estimate, `None` before the probes.
    pub fn jacobian(&self) -> Option<&DMatrix<f64>> {
        self.estimator.jacobian()
    }

    /// Replace the estimate (a task's own one-column probe, e.g.).
    pub fn set_jacobian(&mut self, jacobian: DMatrix<f64>) {
        self.estimator.initialize(jacobian);
    }

    /// Whether the loop is probing (at the start, or again after J went bad).
    pub fn probing(&self) -> bool {
        self.probing
    }

    /// Probes of the current probe sequence measured so far.
    pub fn probes_taken(&self) -> usize {
        self.probes.0.len()
    }

    /// The last servo step's image error, if any.
    pub fn error(&self) -> Option<&DVector<f64>> {
        self.error.as_ref()
    }

    /// Count a recovery the task made itself (e.g. `recaptured`).
    pub fn count_recovery(&mut self, kind: &'static str) {
        self.counts.count_recovery(kind);
    }

    /// What the loop counted so far.
    pub fn counts(&self) -> &ServoCounts {
        &self.counts
    }

    /// The next probe move while probing, one motor alone by its entry of
    /// `probe_counts` (eq. 6), measured on `feature` at `at`; `None` once
    /// every motor is probed and J is made from the probes (or when not
    /// probing); an error when the probes give no J. A probe retried after
    /// [`ServoLoop::probe_lost`] goes the other way, then at half the counts.
    pub fn next_probe(
        &mut self,
        feature: F,
        at: DVector<f64>,
        probe_counts: &[i32],
        bounds: &StepBounds,
    ) -> Result<Option<Vec<i32>>, EstimatorError> {
        self.next_probe_in_view(feature, at, probe_counts, None, bounds)
    }

    /// [`ServoLoop::next_probe`], keeping the hand inside `limits` (the
    /// image less its margin, in the features' space) where J predicts the
    /// probe's motion (when re-probing): a probe predicted to take the hand
    /// past the limits, or nearer them than the other way would, goes the
    /// other way (counted as `probe-turned`). A probe never leaves the
    /// motor's `bounds` (its range and per-move bound from where it is): one
    /// that would goes the other way, or, with no room that way either, as
    /// far as the roomier side allows (counted as `probe-kept-in-range`).
    pub fn next_probe_in_view(
        &mut self,
        feature: F,
        at: DVector<f64>,
        probe_counts: &[i32],
        limits: Option<&FeatureLimits>,
        bounds: &StepBounds,
    ) -> Result<Option<Vec<i32>>, EstimatorError> {
        if !self.probing {
            return Ok(None);
        }
        let k = probe_counts.len();
        let i = self.probes.0.len();
        if i < k {
            self.probe_try.stepped_back = false;
            let size = |t: &ProbeTry| {
                let c = probe_counts[i];
                let size = (c.abs() >> t.halvings.min(30)).max(1) * c.signum();
                if t.flipped { -size } else { size }
            };
            if let (Some(limits), Some(j), 0) =
                (limits, self.estimator.jacobian(), self.probe_try.lost)
            {
                // The room left to the nearest limit after the predicted motion.
                let room = |d: i32| {
                    let q = &at + j.column(i) * f64::from(d);
                    (0..q.len())
                        .map(|r| (q[r] - limits.lower[r]).min(limits.upper[r] - q[r]))
                        .fold(f64::INFINITY, f64::min)
                };
                let d = size(&self.probe_try);
                if room(d) < 0.0 && room(-d) > room(d) {
                    self.probe_try.flipped = !self.probe_try.flipped;
                    self.counts.count_recovery("probe-turned");
                }
            }
            let mut delta = vec![0i32; k];
            delta[i] = self.within_range(size(&self.probe_try), bounds, i);
            let dm = DVector::from_iterator(k, delta.iter().map(|&d| f64::from(d)));
            self.last = Some((feature, at, dm));
            return Ok(Some(delta));
        }
        let j = probe_jacobian(&self.probes.0, &self.probes.1)?;
        self.estimator.initialize(j);
        self.probing = false;
        self.probe_reach_px = self.probes.1.iter().map(|dp| dp.norm()).fold(0.0, f64::max);
        Ok(None)
    }

    /// Probe `d` of motor `i` kept within its `bounds`: turned the other
    /// way if only that fits, else cut to the roomier side's room.
    fn within_range(&mut self, d: i32, bounds: &StepBounds, i: usize) -> i32 {
        let (lo, hi) = (bounds.lower[i], bounds.upper[i]);
        let fits = |d: i32| (lo..=hi).contains(&f64::from(d));
        if fits(d) {
            return d;
        }
        self.counts.count_recovery("probe-kept-in-range");
        if fits(-d) {
            self.probe_try.flipped = !self.probe_try.flipped;
            return -d;
        }
        // Whole counts within the bounds, the roomier way (0 if none).
        let room = if hi >= -lo { hi.floor() } else { lo.ceil() };
        room as i32
    }

    /// The hand is not seen after the last move, while probing: the move
    /// that undoes the probe (a probe move too; nothing is learnt from
    /// either), after which the probe is tried again the other way, then
    /// at half the counts, each way; an error after `max_retries` retries
    /// of one motor, or when the hand is still lost after stepping back.
    /// `Ok(None)` when not probing or there is no probe to undo.
    pub fn probe_lost(&mut self, max_retries: usize) -> Result<Option<Vec<i32>>, LostHand> {
        if !self.probing {
            return Ok(None);
        }
        if self.probe_try.stepped_back {
            return Err(LostHand::NotReacquired);
        }
        let Some((_, _, dm)) = self.last.take() else {
            return Ok(None);
        };
        let motor = self.probes.0.len();
        self.probe_try.lost += 1;
        if self.probe_try.lost > max_retries {
            return Err(LostHand::ProbeRetries {
                motor,
                tries: self.probe_try.lost,
                counts: dm[motor] as i32,
            });
        }
        let t = &mut self.probe_try;
        if t.flipped {
            t.flipped = false;
            t.halvings += 1;
        } else {
            t.flipped = true;
        }
        t.stepped_back = true;
        self.counts.count_recovery("probe-stepped-back");
        Ok(Some(dm.iter().map(|&d| -(d as i32)).collect()))
    }

    /// The hand is not seen after the last servo move: the move that undoes
    /// it (nothing is learnt from either), after which the next step's image
    /// motion is cut to half what J predicted for the lost one; an error
    /// after `max_step_backs` step-backs in a trial, or when the hand is
    /// still lost after stepping back. `Ok(None)` while probing or when there
    /// is no servo move to undo.
    pub fn step_back(&mut self, max_step_backs: usize) -> Result<Option<Vec<i32>>, LostHand> {
        if self.probing {
            return Ok(None);
        }
        if self.stepped_back {
            return Err(LostHand::NotReacquired);
        }
        let Some((_, _, dm)) = self.last.take() else {
            return Ok(None);
        };
        let done = self.counts.recoveries.get("servo-stepped-back").copied();
        if done.unwrap_or(0) >= max_step_backs {
            return Err(LostHand::StepBacks(done.unwrap_or(0) + 1));
        }
        if let Some(j) = self.estimator.jacobian() {
            self.step_limit_px = Some((j * &dm).norm() / 2.0);
        }
        self.stepped_back = true;
        self.counts.count_recovery("servo-stepped-back");
        Ok(Some(dm.iter().map(|&d| -(d as i32)).collect()))
    }

    /// Learn from the last move, now that the hand feature `feature` is seen
    /// at `now`, if the move was measured on the same feature: a probe while
    /// probing, else an observation for the estimator, whose answer
    /// (`rejected-outlier` for a motion its guard finds unlike J's
    /// prediction) is counted and returned. Either way the move is spent.
    pub fn learn(&mut self, feature: F, now: &DVector<f64>) -> Option<Update> {
        // The hand is seen: a step back (if any) re-acquired it.
        self.stepped_back = false;
        self.probe_try.stepped_back = false;
        let (f, before, dm) = self.last.take()?;
        if f != feature {
            return None;
        }
        let dp = now - before;
        if self.probing {
            self.probes.0.push(dm);
            self.probes.1.push(dp);
            self.probe_try = ProbeTry::default();
            return None;
        }
        let predicted = self.estimator.jacobian()? * &dm;
        // Below MIN_PREDICTED_PX of motion the features' own noise (tenths
        // of a pixel) would dominate the ratio.
        let residual = (&dp - &predicted).norm();
        let relative = residual / predicted.norm().max(MIN_PREDICTED_PX);
        self.prediction_error = Some(relative);
        self.prediction_errors.push(relative);
        // The motion is the difference of two measurements, each with the
        // error's noise.
        let motion_noise = std::f64::consts::SQRT_2 * self.noise_px;
        let update = if self.estimator.adapts() && motion_noise > MAX_LEARN_NOISE * predicted.norm()
        {
            Update::SkippedSmallMove
        } else {
            self.estimator.observe(&dm, &dp)
        };
        self.counts.count_update(update);
        let wrong = self
            .rules
            .reprobe_prediction_error
            .is_some_and(|limit| relative > limit && residual > NOISE_SIGMAS * self.noise_px)
            && self
                .error
                .as_ref()
                .is_some_and(|e| e.norm() > self.probe_reach_px);
        if wrong {
            self.reprobe(Some("reprobed-wrong-j"));
        } else if self.estimator.ill_conditioned() {
            self.reprobe(None);
        }
        Some(update)
    }

    /// Probe again, if [`LoopRules::max_reprobes`] allows, counting it as
    /// the recovery `kind` (if any); whether it will.
    pub fn reprobe(&mut self, kind: Option<&'static str>) -> bool {
        if self.counts.reprobes >= self.rules.max_reprobes {
            return false;
        }
        if let Some(kind) = kind {
            self.counts.count_recovery(kind);
        }
        self.counts.reprobes += 1;
        self.prediction_error = None;
        self.prediction_errors.clear();
        self.probing = true;
        self.probes = (Vec::new(), Vec::new());
        self.probe_try = ProbeTry::default();
        true
    }

    /// A move made outside [`ServoLoop::servo`] (blind), measured on
    /// `feature` at `at`, to learn from at the next capture.
    pub fn moved(&mut self, feature: F, at: DVector<f64>, dm: DVector<f64>) {
        self.last = Some((feature, at, dm));
    }

    /// Nothing is to be learnt from the last move.
    pub fn forget_move(&mut self) {
        self.last = None;
    }

    /// How far off J's predictions of the moves learnt from since it was
    /// probed have been, relative to the predicted motions: their median,
    /// once there are three.
    pub fn typical_prediction_error(&self) -> Option<f64> {
        let mut e = self.prediction_errors.clone();
        if e.len() < 3 {
            return None;
        }
        e.sort_by(f64::total_cmp);
        Some(e[e.len() / 2])
    }

    /// Where J predicts the last move took the hand feature, and that
    /// motion.
    pub fn predicted(&self) -> Option<(DVector<f64>, DVector<f64>)> {
        let (_, before, dm) = self.last.as_ref()?;
        let motion = self.estimator.jacobian()? * dm;
        Some((before + &motion, motion))
    }

    /// Whether `p`, the hand feature now, is farther from where J predicts
    /// the last move took it than that move's predicted length plus
    /// [`LoopRules::implausible_px`] (never, without it).
    pub fn unlike_prediction(&self, p: &DVector<f64>) -> bool {
        let Some(gate) = self.rules.implausible_px else {
            return false;
        };
        self.predicted()
            .is_some_and(|(predicted, motion)| (p - predicted).norm() > motion.norm() + gate)
    }

    /// Cut the image error of the next step the loop takes to `px` (it
    /// stays pending until a step is taken).
    pub fn limit_next_step(&mut self, px: f64) {
        self.step_limit_px = Some(px);
    }

    /// One servo step toward a goal, or why there is none.
    pub fn servo(&mut self, goal: ServoGoal<F, K>) -> ServoStep {
        let ServoGoal {
            feature,
            features,
            error,
            tolerance_px,
            may_arrive,
            budget_left,
            bounds,
            limits,
            damping,
            error_sigma,
        } = goal;
        self.noise_px = error_sigma.as_ref().map_or(0.0, |s| s.norm());
        let size = error.amax();
        self.error = Some(error.clone());
        if let Some(settle) = self.rules.settle {
            self.settled = if size < settle.within_px {
                self.settled + 1
            } else {
                0
            };
        }
        let first = *self.first_error.get_or_insert(error.norm());
        let settled = self.rules.settle.is_some_and(|s| self.settled > s.moves);
        if (size < tolerance_px || settled) && may_arrive {
            self.settled = 0;
            self.damping = Damping::default();
            return ServoStep::Arrived { error_px: size };
        }
        if let Some(factor) = self.rules.divergence_factor
            && error.norm() > factor * first.max(tolerance_px)
        {
            return ServoStep::Stop {
                outcome: Outcome::Diverged,
                detail: format!("image error {:.1} px grew from {first:.1} px", error.norm()),
            };
        }
        if !budget_left {
            return ServoStep::OutOfMoves { error_px: size };
        }
        let Some(jacobian) = self.estimator.jacobian() else {
            return ServoStep::Stop {
                outcome: Outcome::ProbeFailed,
                detail: "no Jacobian after probing".into(),
            };
        };
        let jacobian = jacobian.clone();
        // A step toward a far goal goes at most `step_limit_px` of the way.
        let limited = match self.step_limit_px.take() {
            Some(limit) if error.norm() > limit => &error * (limit / error.norm()),
            _ => error.clone(),
        };
        let step_error = match damping {
            Some(goal) => limited * self.damping.gain(goal, &error),
            None => limited,
        };
        let Step {
            counts,
            violated,
            status,
        } = match law_step(
            self.law.as_mut(),
            &ServoInput {
                error: &step_error,
                features: &features,
                jacobian: &jacobian,
                bounds: &bounds,
                limits: Some(&limits),
                prediction_error: self.prediction_error,
                error_sigma: error_sigma.as_ref(),
            },
        ) {
            Ok(s) => s,
            Err(e) => {
                return ServoStep::Stop {
                    outcome: Outcome::LawFailed,
                    detail: e.to_string(),
                };
            }
        };
        self.counts.limit_violations += usize::from(violated);
        self.counts.count_step(status);
        if counts.iter().all(|&c| c == 0) {
            // The whole correction J^+ e under half a count on every motor:
            // the hand is as near as the motors' resolution lets it get. Or
            // the law will not move, and the error is within the tolerance
            // plus what the tips' noise explains.
            let at_resolution = jacobian
                .clone()
                .pseudo_inverse(1e-12)
                .is_ok_and(|pinv| (pinv * &error).amax() < 0.5);
            let within_noise = error_sigma
                .as_ref()
                .is_some_and(|s| within_noise(error.iter(), s.iter(), tolerance_px));
            if (at_resolution || within_noise) && may_arrive {
                self.stalled = 0;
                self.damping = Damping::default();
                return ServoStep::Arrived { error_px: size };
            }
            self.stalled += 1;
            if self.stalled >= self.rules.max_stalled_moves {
                return ServoStep::Stop {
                    outcome: Outcome::Stalled,
                    detail: format!("steps below one count; error {size:.2} px"),
                };
            }
        } else {
            self.stalled = 0;
        }
        let dm = DVector::from_iterator(counts.len(), counts.iter().map(|&c| f64::from(c)));
        self.last = Some((feature, features, dm));
        ServoStep::Move { counts }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uvs_controllers::{DampedLeastSquares, DlsParams, ParamGuard};
    use uvs_estimators::{Broyden, ThreeProbe};

    fn rules() -> LoopRules {
        LoopRules {
            max_stalled_moves: 2,
            max_reprobes: 0,
            divergence_factor: Some(3.0),
            settle: None,
            implausible_px: None,
            reprobe_prediction_error: None,
        }
    }

    fn looped(rules: LoopRules) -> ServoLoop {
        looped_with(Box::new(ThreeProbe::new()), rules)
    }

    fn looped_with(estimator: Box<dyn JacobianEstimator>, rules: LoopRules) -> ServoLoop {
        looped_law(estimator, 1.0, rules)
    }

    /// Steps of `gain` times e / J.
    fn looped_with_gain(gain: f64, rules: LoopRules) -> ServoLoop {
        looped_law(Box::new(ThreeProbe::new()), gain, rules)
    }

    fn looped_law(estimator: Box<dyn JacobianEstimator>, gain: f64, rules: LoopRules) -> ServoLoop {
        ServoLoop::new(
            estimator,
            // The Gauss-Newton step, all but undamped: steps are gain e / J.
            Box::new(DampedLeastSquares::new(
                DlsParams {
                    gain,
                    damping: 1e-12,
                    weights: Vec::new(),
                }
                .check(3)
                .expect("valid parameters"),
            )),
            rules,
        )
    }

    fn v(x: &[f64]) -> DVector<f64> {
        DVector::from_column_slice(x)
    }

    /// Every motor free to move 100 counts either way.
    fn roomy() -> StepBounds {
        StepBounds {
            lower: DVector::from_element(3, -100.0),
            upper: DVector::from_element(3, 100.0),
        }
    }

    fn goal(error: &[f64]) -> ServoGoal<(), ()> {
        ServoGoal {
            feature: (),
            features: v(&[100.0, 100.0, 100.0]),
            error: v(error),
            tolerance_px: 1.0,
            may_arrive: true,
            budget_left: true,
            bounds: roomy(),
            limits: FeatureLimits {
                lower: DVector::from_element(3, 0.0),
                upper: DVector::from_element(3, 1000.0),
            },
            damping: None,
            error_sigma: None,
        }
    }

    /// Probe a J of 0.5 px per count on the diagonal.
    fn probed(l: &mut ServoLoop) {
        let mut at = v(&[100.0, 100.0, 100.0]);
        while let Some(delta) = l
            .next_probe((), at.clone(), &[60, 80, 40], &roomy())
            .expect("probes")
        {
            let dp = DVector::from_iterator(3, delta.iter().map(|&d| 0.5 * f64::from(d)));
            at += dp;
            assert_eq!(l.learn((), &at), None, "probes are not observations");
        }
    }

    #[test]
    fn an_adaptive_j_learns_only_from_moves_that_stand_out_of_the_noise() {
        // Broyden from J = 0.5 I; every move is seen 20 % longer than J
        // predicts, with the tips' noise sigma 0.1 px.
        let learnt = |error: f64| {
            let mut l = looped_with(Box::new(Broyden::default()), rules());
            probed(&mut l);
            let goal = ServoGoal {
                error_sigma: Some(DVector::from_element(3, 0.1)),
                ..goal(&[error, 0.0, 0.0])
            };
            let at = goal.features.clone();
            let ServoStep::Move { counts } = l.servo(goal) else {
                panic!("a step");
            };
            let seen = DVector::from_iterator(3, counts.iter().map(|&c| 0.6 * f64::from(c)));
            l.learn((), &(at + seen))
        };
        // A 10 px move, 70 times the motion's noise (0.14 px): learnt.
        assert_eq!(learnt(10.0), Some(Update::Updated));
        // A 1 px move, 7 times: J is left as it is.
        assert_eq!(learnt(1.0), Some(Update::SkippedSmallMove));
    }

    #[test]
    fn a_motion_unlike_j_far_from_the_goal_probes_again_but_not_near_it_or_in_noise() {
        let rules = || LoopRules {
            max_reprobes: 1,
            reprobe_prediction_error: Some(0.3),
            ..rules()
        };
        // J = 0.5 I from probes that moved the hand 30, 40 and 20 px. After
        // one servo move the image moves at right angles to the prediction
        // (a camera rolled by 90 degrees).
        let turned = |error: &[f64], sigma: Option<f64>| {
            let mut l = looped(rules());
            probed(&mut l);
            let goal = ServoGoal {
                error_sigma: sigma.map(|s| DVector::from_element(3, s)),
                ..goal(error)
            };
            let at = goal.features.clone();
            let ServoStep::Move { counts } = l.servo(goal) else {
                panic!("a step");
            };
            let predicted = DVector::from_iterator(3, counts.iter().map(|&c| 0.5 * f64::from(c)));
            let seen = v(&[-predicted[1], predicted[0], predicted[2]]);
            l.learn((), &(at + seen));
            (
                l.probing(),
                l.counts().recoveries.get("reprobed-wrong-j").copied(),
            )
        };
        // 100 px from the goal (farther than any probe moved the hand): probe again.
        assert_eq!(turned(&[100.0, 0.0, 0.0], None), (true, Some(1)));
        // 20 px from it a probe could sweep the hand into the goal: keep J.
        assert_eq!(turned(&[20.0, 0.0, 0.0], None), (false, None));
        // Features as noisy as the motion: the disagreement is no evidence.
        assert_eq!(turned(&[100.0, 0.0, 0.0], Some(30.0)), (false, None));
    }

    #[test]
    fn probes_move_one_motor_at_a_time_and_give_j() {
        let mut l = looped(rules());
        assert!(l.probing());
        let first = l.next_probe((), v(&[0.0; 3]), &[60, 80, 40], &roomy());
        assert_eq!(first, Ok(Some(vec![60, 0, 0])));
        let mut l = looped(rules());
        probed(&mut l);
        assert!(!l.probing());
        let j = l.jacobian().expect("J after the probes");
        assert!((j - DMatrix::identity(3, 3) * 0.5).norm() < 1e-12, "{j}");
    }

    #[test]
    fn learning_counts_the_estimators_update_by_kind() {
        let mut l = looped(rules());
        probed(&mut l);
        let ServoStep::Move { counts } = l.servo(goal(&[10.0, 0.0, 0.0])) else {
            panic!("a step");
        };
        assert_eq!(counts[0], 20, "10 px at 0.5 px a count");
        assert_eq!(l.counts().steps.get("optimal"), Some(&1), "within bounds");
        // The three-probe J never changes: counted as "fixed".
        assert_eq!(l.learn((), &v(&[110.0, 100.0, 100.0])), Some(Update::Fixed));
        assert_eq!(l.counts().updates.get("fixed"), Some(&1));
        // The move is spent: nothing more to learn.
        assert_eq!(l.learn((), &v(&[110.0, 100.0, 100.0])), None);
    }

    #[test]
    fn a_motion_unlike_the_prediction_is_the_estimators_guard_to_reject() {
        let rules = LoopRules {
            implausible_px: Some(10.0),
            ..rules()
        };
        let mut l = looped_with(Box::new(Broyden::default()), rules);
        probed(&mut l);
        let ServoStep::Move { .. } = l.servo(goal(&[10.0, 0.0, 0.0])) else {
            panic!("a step");
        };
        // Predicted 10 px along x; measured 25 px off in y.
        let seen = v(&[110.0, 100.0, 125.0]);
        assert!(l.unlike_prediction(&seen));
        let before = l.jacobian().cloned();
        // The estimator's guard (8 px plus the predicted length) rejects it;
        // the loop counts the estimator's answer and J stays as it was.
        assert_eq!(l.learn((), &seen), Some(Update::RejectedOutlier));
        assert_eq!(l.counts().updates.get("rejected-outlier"), Some(&1));
        assert_eq!(l.jacobian().cloned(), before);
    }

    #[test]
    fn the_stopping_rules_arrive_diverge_run_out_and_stall() {
        let mut l = looped(rules());
        probed(&mut l);
        assert_eq!(
            l.servo(goal(&[0.5, -0.2, 0.9])),
            ServoStep::Arrived { error_px: 0.9 }
        );
        assert!(matches!(
            l.servo(goal(&[4.0, 0.0, 0.0])),
            ServoStep::Stop {
                outcome: Outcome::Diverged,
                ..
            }
        ));
        let mut l = looped(rules());
        probed(&mut l);
        let out = ServoGoal {
            budget_left: false,
            ..goal(&[5.0, 0.0, 0.0])
        };
        assert_eq!(l.servo(out), ServoStep::OutOfMoves { error_px: 5.0 });
        // An error above the tolerance whose whole correction is under half
        // a count on every motor (0.2 px at 0.5 px a count): as near as the
        // motors allow, so arrived.
        let tiny = || ServoGoal {
            tolerance_px: 0.1,
            ..goal(&[0.2, 0.0, 0.0])
        };
        assert_eq!(l.servo(tiny()), ServoStep::Arrived { error_px: 0.2 });
        // A law whose steps round to zero counts though the correction is
        // 4 counts: stalled after max_stalled_moves.
        let mut l = looped_with_gain(0.1, rules());
        probed(&mut l);
        let short = || goal(&[2.0, 0.0, 0.0]);
        assert!(matches!(l.servo(short()), ServoStep::Move { .. }));
        assert!(matches!(
            l.servo(short()),
            ServoStep::Stop {
                outcome: Outcome::Stalled,
                ..
            }
        ));
        // The same, but the tips' noise (sigma 0.6 px) explains the 1 px
        // beyond the tolerance: arrived.
        let mut l = looped_with_gain(0.1, rules());
        probed(&mut l);
        let noisy = ServoGoal {
            error_sigma: Some(DVector::from_element(3, 0.6)),
            ..short()
        };
        assert_eq!(l.servo(noisy), ServoStep::Arrived { error_px: 2.0 });
    }

    #[test]
    fn a_settled_servo_is_done_and_a_pending_limit_cuts_the_next_step() {
        let mut l = looped(LoopRules {
            settle: Some(Settle {
                within_px: 3.0,
                moves: 1,
            }),
            divergence_factor: None,
            ..rules()
        });
        probed(&mut l);
        l.limit_next_step(2.0);
        // 20 px cut to 2 px: 4 counts at 0.5 px a count.
        assert_eq!(
            l.servo(goal(&[20.0, 0.0, 0.0])),
            ServoStep::Move {
                counts: vec![4, 0, 0]
            }
        );
        assert_eq!(
            l.servo(goal(&[20.0, 0.0, 0.0])),
            ServoStep::Move {
                counts: vec![40, 0, 0]
            },
            "the limit is spent"
        );
        assert!(matches!(
            l.servo(goal(&[2.0, 0.0, 0.0])),
            ServoStep::Move { .. }
        ));
        assert_eq!(
            l.servo(goal(&[2.0, 0.0, 0.0])),
            ServoStep::Arrived { error_px: 2.0 },
            "two moves within 3 px"
        );
    }

    #[test]
    fn a_probe_that_j_predicts_would_leave_the_image_goes_the_other_way() {
        let mut l = looped(rules());
        // A J already known (re-probing): 0.5 px a count on the diagonal.
        l.set_jacobian(DMatrix::identity(3, 3) * 0.5);
        let limits = FeatureLimits {
            lower: DVector::from_element(3, 20.0),
            upper: DVector::from_element(3, 748.0),
        };
        // 60 counts of the first motor are 30 px: past the limit from 730.
        let near = v(&[730.0, 300.0, 300.0]);
        let first = l.next_probe_in_view((), near.clone(), &[60, 80, 40], Some(&limits), &roomy());
        assert_eq!(first, Ok(Some(vec![-60, 0, 0])));
        assert_eq!(l.counts().recoveries.get("probe-turned"), Some(&1));
        // The probe solve uses the move made: J's first column stays 0.5.
        let mut at = near - v(&[30.0, 0.0, 0.0]);
        l.learn((), &at);
        while let Some(delta) = l
            .next_probe_in_view((), at.clone(), &[60, 80, 40], Some(&limits), &roomy())
            .expect("probes")
        {
            at += DVector::from_iterator(3, delta.iter().map(|&d| 0.5 * f64::from(d)));
            l.learn((), &at);
        }
        let j = l.jacobian().expect("J");
        assert!((j - DMatrix::identity(3, 3) * 0.5).norm() < 1e-12, "{j}");
        // With room both ways the configured sign stays.
        let mut l = looped(rules());
        l.set_jacobian(DMatrix::identity(3, 3) * 0.5);
        let mid = v(&[300.0, 300.0, 300.0]);
        let first = l.next_probe_in_view((), mid, &[60, 80, 40], Some(&limits), &roomy());
        assert_eq!(first, Ok(Some(vec![60, 0, 0])));
    }

    #[test]
    fn a_probe_never_leaves_the_motors_range() {
        // The first motor 30 counts below its upper end: its 60-count probe
        // goes the other way.
        let mut bounds = roomy();
        bounds.upper[0] = 30.0;
        let mut l = looped(rules());
        let first = l.next_probe((), v(&[300.0; 3]), &[60, 80, 40], &bounds);
        assert_eq!(first, Ok(Some(vec![-60, 0, 0])));
        assert_eq!(l.counts().recoveries.get("probe-kept-in-range"), Some(&1));
        // Near both ends (a short range): as far as the roomier side allows.
        bounds.lower[0] = -20.0;
        let mut l = looped(rules());
        let first = l.next_probe((), v(&[300.0; 3]), &[60, 80, 40], &bounds);
        assert_eq!(first, Ok(Some(vec![30, 0, 0])));
    }
}
