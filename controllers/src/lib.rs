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
//! Every step comes with its [`StepStatus`] (in a [`LawStep`]), so that the
//! caller can record how often a law was limited or fell back.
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
pub use uvs_params::{Checked, ParamError, ParamGuard};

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
        dm * self.scale_factor(dm)
    }

    /// The factor [`scale_into`](Self::scale_into) shrinks `dm` by: 1 when it
    /// keeps to the bounds, else in [0, 1).
    pub fn scale_factor(&self, dm: &DVector<f64>) -> f64 {
        let mut scale: f64 = 1.0;
        for (d, (lo, hi)) in dm.iter().zip(self.lower.iter().zip(self.upper.iter())) {
            if *d > *hi {
                scale = scale.min(hi.max(0.0) / d);
            } else if *d < *lo {
                scale = scale.min(lo.min(0.0) / d);
            }
        }
        scale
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
    /// How far off J's prediction of the last move's image motion was,
    /// relative to that motion: |dp - J dm| / |J dm|, as the servo loop
    /// measured it; `None` before a move was measured. A knocked camera or a
    /// J gone stale shows here first.
    pub prediction_error: Option<f64>,
    /// Standard deviation of each component of `error` as measured, pixels
    /// (the vision's own estimate); `None` when unknown. A law that must not
    /// overshoot a component keeps that far more on the safe side.
    pub error_sigma: Option<&'a DVector<f64>>,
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
    /// The law's parameters were checked for another number of features
    /// than the error has (its weights or indices would not fit).
    #[error("the law's parameters were checked for {checked} features, the error has {got}")]
    FeatureCount {
        /// Features the parameters were checked for.
        checked: usize,
        /// Features in the error.
        got: usize,
    },
    /// The input cannot be used (features or limits of the wrong size,
    /// non-finite values, bounds that exclude every step).
    #[error("unusable input: {0}")]
    InvalidInput(String),
}

/// How a law found its step: one vocabulary for every law, recorded per move
/// and counted per kind (serialised, and in [`as_str`](Self::as_str), in
/// kebab-case: `"optimal"`, `"clamped"`, `"relaxed"`, `"fallback"`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum StepStatus {
    /// The law's own step: nothing outside its design limited it (for the QP
    /// law, the optimum of its QP, whatever constraints are active in it).
    Optimal,
    /// The law's step had to be scaled or clipped into the step bounds.
    Clamped,
    /// The law's constraints could not all be met, and it found its step with
    /// some of them relaxed (the QP law's [`QpFallback::Relaxed`]).
    Relaxed,
    /// The law's solver gave no usable answer and it took its fallback step
    /// instead (the QP law's [`QpFallback::ShrunkDls`]).
    Fallback,
}

impl StepStatus {
    /// Every variant, in order.
    pub const ALL: [StepStatus; 4] = [
        StepStatus::Optimal,
        StepStatus::Clamped,
        StepStatus::Relaxed,
        StepStatus::Fallback,
    ];

    /// The kebab-case name (as serialised), e.g. `"fallback"`: a key in summaries.
    pub fn as_str(&self) -> &'static str {
        match self {
            StepStatus::Optimal => "optimal",
            StepStatus::Clamped => "clamped",
            StepStatus::Relaxed => "relaxed",
            StepStatus::Fallback => "fallback",
        }
    }
}

/// One step of a law and how it was found.
#[derive(Debug, Clone, PartialEq)]
pub struct LawStep {
    /// The motor step, counts (real-valued; the caller rounds and checks limits).
    pub step: DVector<f64>,
    /// How the law found it.
    pub status: StepStatus,
}

impl LawStep {
    /// `dm` shrunk uniformly into `bounds` ([`StepBounds::scale_into`]):
    /// [`StepStatus::Clamped`] if it had to be, else [`StepStatus::Optimal`].
    pub fn scaled_into(dm: &DVector<f64>, bounds: &StepBounds) -> Self {
        let scale = bounds.scale_factor(dm);
        Self {
            step: dm * scale,
            status: if scale < 1.0 {
                StepStatus::Clamped
            } else {
                StepStatus::Optimal
            },
        }
    }
}

/// A servo law.
pub trait ServoLaw: Send {
    /// The law's registry name, e.g. `"decoupled"`.
    fn name(&self) -> &str;
    /// One motor step and its status. The step (counts, real-valued; the
    /// caller rounds and checks limits) must keep to `input.bounds`.
    fn step(&mut self, input: &ServoInput<'_>) -> Result<LawStep, LawError>;
}

/// Features in the paper's p = (x_L, x_R, y_L): what the laws' defaults are checked for.
pub const PAPER_FEATURES: usize = 3;

/// Parameters' defaults checked for the paper's three features; panics only
/// if a law's defaults are invalid, which its tests rule out.
pub(crate) fn paper_defaults<P: ParamGuard<Context = usize> + Default>() -> Checked<P> {
    match P::default().check(PAPER_FEATURES) {
        Ok(checked) => checked,
        Err(e) => panic!(
            "the defaults of {} are invalid: {e}",
            std::any::type_name::<P>()
        ),
    }
}

/// Check that the error has as many features as the law's parameters were checked for.
pub fn check_features(checked: usize, input: &ServoInput<'_>) -> Result<(), LawError> {
    let got = input.error.len();
    if got == checked {
        Ok(())
    } else {
        Err(LawError::FeatureCount { checked, got })
    }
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
        assert_eq!(
            LawStep::scaled_into(&dm, &b),
            LawStep {
                step: s,
                status: StepStatus::Clamped
            }
        );
        assert_eq!(
            LawStep::scaled_into(&inside, &b),
            LawStep {
                step: inside,
                status: StepStatus::Optimal
            }
        );
    }

    #[test]
    fn step_status_names_are_its_serde_names() {
        let mut names: Vec<&str> = StepStatus::ALL.iter().map(StepStatus::as_str).collect();
        for s in StepStatus::ALL {
            let as_toml = toml::Value::try_from(s).expect("a unit variant serialises");
            assert_eq!(as_toml.as_str(), Some(s.as_str()));
            assert_eq!(as_toml.try_into::<StepStatus>().ok(), Some(s));
        }
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), StepStatus::ALL.len());
    }
}
