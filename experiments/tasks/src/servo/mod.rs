//! What every image-guided task does the same way: the shared servo loop
//! ([`ServoLoop`]: probing, learning, the law step, damping and the stopping
//! rules), and its pieces: reading a named point from both images, the step
//! bounds from the encoder counts, the image limits, one law step turned
//! into whole, checked counts (`law_step`, the one place a law is called),
//! and the step damping that a servo on an estimated J can use against
//! swinging about its goal.

mod servo_loop;

pub(crate) use servo_loop::within_noise;
pub use servo_loop::{
    LoopRules, LostHand, NOISE_SIGMAS, ServoCounts, ServoGoal, ServoLoop, ServoStep, Settle,
};

use super::{RigState, StereoObservation};
use nalgebra::{DVector, Point2};
use uvs_controllers::{FeatureLimits, LawStep, ServoInput, ServoLaw, StepBounds, StepStatus};
use uvs_vision::{Observation, VisionError};

/// The point `name` in one camera's observation, or why it is missing.
pub fn point(
    side: &Result<Observation, VisionError>,
    camera: &str,
    name: &str,
) -> Result<Point2<f64>, String> {
    match side {
        Ok(o) => o
            .point(name)
            .map(|p| p.position)
            .ok_or_else(|| format!("{camera} camera: no {name}")),
        Err(e) => Err(format!("{camera} camera: {e}")),
    }
}

/// The image, less `margin` pixels, in p = (x_L, x_R, y_L).
pub fn feature_limits(observation: &StereoObservation, margin: f64) -> FeatureLimits {
    let (w, h) = (
        f64::from(observation.image_width),
        f64::from(observation.image_height),
    );
    FeatureLimits {
        lower: DVector::from_element(3, margin),
        upper: DVector::from_vec(vec![w - margin, w - margin, h - margin]),
    }
}

/// Bounds for the next step of the motors `motors` (indices into the rig's
/// motors) from the per-move bound and the joint ranges.
pub fn bounds(rig: RigState<'_>, motors: &[usize]) -> StepBounds {
    let (lower, upper): (Vec<f64>, Vec<f64>) = motors
        .iter()
        .map(|&i| {
            let (m, p) = (&rig.motors[i], rig.positions[i]);
            // Never past the range ends or the per-move bound; zero always allowed.
            (
                f64::from((m.min - p).max(-m.max_step).min(0)),
                f64::from((m.max - p).min(m.max_step).max(0)),
            )
        })
        .unzip();
    StepBounds {
        lower: DVector::from_vec(lower),
        upper: DVector::from_vec(upper),
    }
}

/// A law's step in whole counts, clamped to `bounds`, whether the law
/// asked for more than the bounds allow, and how the law found it.
pub struct Step {
    /// Whole counts per motor of the step, within the bounds.
    pub counts: Vec<i32>,
    /// The law's step was outside the bounds (and was clamped).
    pub violated: bool,
    /// The law's own status of the step.
    pub status: StepStatus,
}

/// One law step from `error` at `features`, rounded and clamped into
/// `bounds`. Tasks call it through [`ServoLoop::servo`] only.
pub(crate) fn law_step(
    law: &mut dyn ServoLaw,
    input: &ServoInput<'_>,
) -> Result<Step, uvs_controllers::LawError> {
    let LawStep { step, status } = law.step(input)?;
    Ok(Step {
        violated: !input.bounds.contains(&step),
        counts: clamp_counts(&step, input.bounds),
        status,
    })
}

/// Whole counts, never past the bounds.
pub fn clamp_counts(step: &DVector<f64>, bounds: &StepBounds) -> Vec<i32> {
    step.iter()
        .zip(bounds.lower.iter().zip(bounds.upper.iter()))
        .map(|(s, (lo, hi))| s.round().clamp(*lo, *hi) as i32)
        .collect()
}

/// Step damping for a servo on an estimated J: a step that overshoots the
/// goal and lands at least half as far past it as it started (J too small
/// along that motion, or a feature's measurement that flips between two
/// states) halves the gain of the next step, down to `MIN_GAIN`; a step that
/// does not doubles it again, up to 1. On a J that is half the true one the
/// servo would otherwise swing about the goal at the same distance, move
/// after move.
#[derive(Debug, Clone)]
pub struct Damping<K> {
    gain: f64,
    last: Option<(K, DVector<f64>)>,
}

/// The smallest gain [`Damping`] comes down to.
pub const MIN_GAIN: f64 = 0.25;

impl<K: PartialEq> Default for Damping<K> {
    fn default() -> Self {
        Self {
            gain: 1.0,
            last: None,
        }
    }
}

impl<K: PartialEq> Damping<K> {
    /// The gain for the step from `error` toward the goal named `goal`, given
    /// the error the last step toward it started from.
    pub fn gain(&mut self, goal: K, error: &DVector<f64>) -> f64 {
        match &self.last {
            Some((g, last)) if *g == goal => {
                self.gain = if error.dot(last) < 0.0 && error.norm() > 0.5 * last.norm() {
                    (self.gain / 2.0).max(MIN_GAIN)
                } else {
                    (self.gain * 2.0).min(1.0)
                };
            }
            _ => self.gain = 1.0,
        }
        self.last = Some((goal, error.clone()));
        self.gain
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damping_halves_the_gain_after_an_overshoot_and_restores_it_after() {
        let mut d = Damping::default();
        let e = |x: f64| DVector::from_vec(vec![x, 0.1, 0.0]);
        assert_eq!(d.gain(1, &e(4.0)), 1.0);
        // Past the goal but contracting (less than half as far): no damping.
        assert_eq!(d.gain(1, &e(-1.5)), 1.0);
        // Swinging about the goal at the same distance: halved, then again.
        assert_eq!(d.gain(1, &e(1.6)), 0.5);
        assert_eq!(d.gain(1, &e(-1.6)), 0.25);
        assert_eq!(d.gain(1, &e(1.6)), MIN_GAIN, "never below MIN_GAIN");
        // Approaching from one side doubles it back.
        assert_eq!(d.gain(1, &e(1.0)), 0.5);
        assert_eq!(d.gain(1, &e(0.5)), 1.0);
        assert_eq!(d.gain(1, &e(0.2)), 1.0, "never above 1");
        assert_eq!(d.gain(1, &e(-0.2)), 0.5, "overshot again");
        // A new goal starts at full gain.
        assert_eq!(d.gain(2, &e(-1.0)), 1.0);
    }
}
