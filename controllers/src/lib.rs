//! Servo laws: from the image error e = p_target - p_hand (pixels) and the
//! estimated Jacobian J to a motor step dm (counts).
//!
//! A law sees only the error, its estimate of J and the bounds a step must keep
//! to. This crate depends on no rig: a law cannot see ground truth.
//!
//! Laws here: [`Decoupled`] (the paper's align-then-descend-half, `"decoupled"`),
//! [`DampedLeastSquares`] (`"dls"`) and [`QpLaw`] (the largest safe step under
//! step, image and collision constraints, `"qp"`).
//!
//! Adding a law: implement [`ServoLaw`] in one file (or one crate) and register
//! its config in the experiments crate's registry.

mod decoupled;
mod dls;
mod qp;

pub use decoupled::{Decoupled, DecoupledParams};
pub use dls::{DampedLeastSquares, DlsParams};
pub use qp::{QpFallback, QpLaw, QpParams, QpStatus};

use nalgebra::{DMatrix, DVector};

/// Per-motor bounds on one step, counts: `lower[i] <= dm[i] <= upper[i]`. They
/// combine the per-move bound and the distance to each joint's range ends.
#[derive(Debug, Clone, PartialEq)]
pub struct StepBounds {
    /// Smallest allowed change of each motor (zero or negative).
    pub lower: DVector<f64>,
    /// Largest allowed change of each motor (zero or positive).
    pub upper: DVector<f64>,
}

impl StepBounds {
    /// Whether `dm` keeps to the bounds.
    pub fn contains(&self, dm: &DVector<f64>) -> bool {
        dm.iter()
            .zip(self.lower.iter().zip(self.upper.iter()))
            .all(|(d, (lo, hi))| *d >= *lo - 1e-9 && *d <= *hi + 1e-9)
    }

    /// Shrink `dm` uniformly (keeping its direction) until it keeps to the bounds.
    pub fn scale_into(&self, dm: &DVector<f64>) -> DVector<f64> {
        let mut scale: f64 = 1.0;
        for (d, (lo, hi)) in dm.iter().zip(self.lower.iter().zip(self.upper.iter())) {
            if *d > *hi {
                scale = scale.min(hi.max(0.0) / d);
            } else if *d < *lo {
                scale = scale.min(lo.min(0.0) / d);
            }
        }
        dm * scale
    }
}

/// The range each image feature must stay in (the image, less a margin), pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureLimits {
    /// Smallest allowed value of each feature.
    pub lower: DVector<f64>,
    /// Largest allowed value of each feature.
    pub upper: DVector<f64>,
}

/// Everything a law may use for one step.
#[derive(Debug, Clone, Copy)]
pub struct ServoInput<'a> {
    /// Image error e = p_target - p_hand, pixels (n features).
    pub error: &'a DVector<f64>,
    /// The hand's current features p_hand, pixels (n features); p_target = p_hand + e.
    pub features: &'a DVector<f64>,
    /// Estimated Jacobian dp/dm, pixels per count (n x k).
    pub jacobian: &'a DMatrix<f64>,
    /// Bounds on the step (k motors).
    pub bounds: &'a StepBounds,
    /// Where the hand's features must stay (inside the images), if known.
    pub limits: Option<&'a FeatureLimits>,
}

/// Why a law could not give a step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LawError {
    /// Error, Jacobian and bounds disagree in size.
    #[error("error has {error} features, J is {rows}x{cols}, bounds have {bounds} motors")]
    Shape {
        /// Features in the error.
        error: usize,
        /// Rows of J.
        rows: usize,
        /// Columns of J.
        cols: usize,
        /// Motors in the bounds.
        bounds: usize,
    },
    /// J cannot be inverted for this step.
    #[error("the Jacobian estimate is singular; no step can be computed")]
    SingularJacobian,
    /// The law's parameters do not fit this input (as its `validate` reports).
    #[error("parameter `{key}`: {message}")]
    InvalidParams {
        /// The offending key.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// The input cannot be used (features or limits of the wrong size,
    /// non-finite values, bounds that exclude every step).
    #[error("unusable input: {0}")]
    InvalidInput(String),
}

/// A servo law.
pub trait ServoLaw: Send {
    /// The law's registry name, e.g. `"decoupled"`.
    fn name(&self) -> &str;
    /// One motor step (counts, real-valued; the caller rounds and checks limits).
    /// The returned step must keep to `input.bounds`.
    fn step(&mut self, input: &ServoInput<'_>) -> Result<DVector<f64>, LawError>;
}

/// Check that error, J and bounds agree in size.
pub fn check_shapes(input: &ServoInput<'_>) -> Result<(), LawError> {
    let (rows, cols) = input.jacobian.shape();
    if input.error.len() != rows
        || input.bounds.lower.len() != cols
        || input.bounds.upper.len() != cols
    {
        return Err(LawError::Shape {
            error: input.error.len(),
            rows,
            cols,
            bounds: input.bounds.lower.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_into_keeps_direction_and_bounds() {
        let b = StepBounds {
            lower: DVector::from_vec(vec![-10.0, -10.0]),
            upper: DVector::from_vec(vec![10.0, 5.0]),
        };
        let dm = DVector::from_vec(vec![20.0, 20.0]);
        let s = b.scale_into(&dm);
        assert!(b.contains(&s));
        assert!((s[0] - 5.0).abs() < 1e-12 && (s[1] - 5.0).abs() < 1e-12);
        let inside = DVector::from_vec(vec![1.0, -2.0]);
        assert_eq!(b.scale_into(&inside), inside);
    }
}
