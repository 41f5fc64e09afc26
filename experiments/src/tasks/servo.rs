//! What every image-guided task does the same way: reading a named point from
//! both images, the step bounds from the encoder counts, the image limits, and
//! one law step turned into whole, checked counts.

use super::{RigState, StereoObservation};
use nalgebra::{DMatrix, DVector, Point2};
use uvs_controllers::{FeatureLimits, ServoInput, ServoLaw, StepBounds};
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

/// A law's step in whole counts, clamped to `bounds`, and whether the law
/// asked for more than the bounds allow.
pub struct Step {
    /// Whole counts per motor of the step, within the bounds.
    pub counts: Vec<i32>,
    /// The law's step was outside the bounds (and was clamped).
    pub violated: bool,
}

/// One law step from `error` at `features`, rounded and clamped into `bounds`.
pub fn law_step(
    law: &mut dyn ServoLaw,
    error: &DVector<f64>,
    features: &DVector<f64>,
    jacobian: &DMatrix<f64>,
    bounds: &StepBounds,
    limits: &FeatureLimits,
) -> Result<Step, uvs_controllers::LawError> {
    let step = law.step(&ServoInput {
        error,
        features,
        jacobian,
        bounds,
        limits: Some(limits),
    })?;
    Ok(Step {
        violated: !bounds.contains(&step),
        counts: clamp_counts(&step, bounds),
    })
}

/// Whole counts, never past the bounds.
pub fn clamp_counts(step: &DVector<f64>, bounds: &StepBounds) -> Vec<i32> {
    step.iter()
        .zip(bounds.lower.iter().zip(bounds.upper.iter()))
        .map(|(s, (lo, hi))| s.round().clamp(*lo, *hi) as i32)
        .collect()
}
