//! The paper's motion strategy: align the hand over the target in the images,
//! and in the same move descend a fraction (half) of the remaining distance.
//!
//! The error is split into two error-reducing processes: the "align"
//! components (x_L, x_R) are asked to vanish in one step, the "descend"
//! components (y_L) to shrink by `descend_fraction`. One solve of J dm = e'
//! with the scaled error e' gives the move that does both at once.
//!
//! The move is shrunk uniformly into the step bounds; its status is
//! [`StepStatus::Clamped`](crate::StepStatus::Clamped) when it had to be,
//! else [`StepStatus::Optimal`](crate::StepStatus::Optimal).

use crate::{LawError, LawStep, ServoInput, ServoLaw, check_shapes};
use serde::{Deserialize, Serialize};
use uvs_params::{Checked, ParamError, ParamGuard};

/// Parameters of the decoupled law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct DecoupledParams {
    /// Indices of the error components that form the descent (p = (x_L, x_R, y_L): y_L is 2).
    pub descend_components: Vec<usize>,
    /// Fraction of the remaining descent taken in each move (the paper: 0.5).
    pub descend_fraction: f64,
    /// Fraction of the alignment error removed in each move (the paper: all of it).
    pub align_gain: f64,
}

impl Default for DecoupledParams {
    fn default() -> Self {
        Self {
            descend_components: vec![2],
            descend_fraction: 0.5,
            align_gain: 1.0,
        }
    }
}

impl ParamGuard for DecoupledParams {
    /// The number of features the law's per-feature parameters must cover.
    type Context = usize;

    /// Check values the law cannot run with for `features` features; the error names the key.
    fn check_ref(&self, features: usize) -> Result<(), ParamError> {
        if !(self.descend_fraction > 0.0 && self.descend_fraction <= 1.0) {
            return Err(ParamError::new(
                "descend_fraction",
                format!("must be in (0, 1], got {}", self.descend_fraction),
            ));
        }
        if !(self.align_gain > 0.0 && self.align_gain <= 1.0) {
            return Err(ParamError::new(
                "align_gain",
                format!("must be in (0, 1], got {}", self.align_gain),
            ));
        }
        if let Some(i) = self.descend_components.iter().find(|&&i| i >= features) {
            return Err(ParamError::new(
                "descend_components",
                format!("index {i} is out of range for {features} features"),
            ));
        }
        Ok(())
    }
}

/// The paper's decoupled align-then-descend-half law.
#[derive(Debug, Clone)]
pub struct Decoupled {
    params: Checked<DecoupledParams>,
}

impl Decoupled {
    /// A decoupled law with `params`, checked once (by [`ParamGuard::check`]).
    pub fn new(params: Checked<DecoupledParams>) -> Self {
        Self { params }
    }
}

impl Default for Decoupled {
    /// The paper's law with the default parameters, for p = (x_L, x_R, y_L).
    fn default() -> Self {
        Self::new(crate::paper_defaults())
    }
}

impl ServoLaw for Decoupled {
    fn name(&self) -> &str {
        "decoupled"
    }

    fn step(&mut self, input: &ServoInput<'_>) -> Result<LawStep, LawError> {
        check_shapes(input)?;
        crate::check_features(self.params.context(), input)?;
        let mut wanted = input.error * self.params.align_gain;
        for &i in &self.params.descend_components {
            wanted[i] = input.error[i] * self.params.descend_fraction;
        }
        let dm = input
            .jacobian
            .clone()
            .lu()
            .solve(&wanted)
            .filter(|dm| dm.iter().all(|v| v.is_finite()))
            .ok_or(LawError::SingularJacobian)?;
        Ok(LawStep::scaled_into(&dm, input.bounds))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{StepBounds, StepStatus};
    use nalgebra::{DMatrix, DVector};

    fn wide() -> StepBounds {
        StepBounds {
            lower: DVector::from_element(3, -1e6),
            upper: DVector::from_element(3, 1e6),
        }
    }

    #[test]
    fn aligns_fully_and_descends_half() {
        let j = DMatrix::from_row_slice(3, 3, &[0.6, -0.4, 0.05, 0.3, 0.7, -0.02, 0.1, 0.2, 1.1]);
        let e = DVector::from_vec(vec![30.0, -12.0, -200.0]);
        let mut law = Decoupled::default();
        let dm = law
            .step(&ServoInput {
                error: &e,
                features: &e,
                jacobian: &j,
                bounds: &wide(),
                limits: None,
                prediction_error: None,
                error_sigma: None,
            })
            .expect("invertible");
        assert_eq!(dm.status, StepStatus::Optimal);
        let moved = &j * dm.step;
        assert!((moved[0] - 30.0).abs() < 1e-9);
        assert!((moved[1] + 12.0).abs() < 1e-9);
        assert!((moved[2] + 100.0).abs() < 1e-9);
    }

    #[test]
    fn a_sign_error_in_j_drives_the_wrong_way() {
        // With a wrong sign on the zed column, the predicted descent becomes an ascent.
        let j = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let mut wrong = j.clone();
        wrong[(2, 2)] = -1.0;
        let e = DVector::from_vec(vec![0.0, 0.0, -100.0]);
        let mut law = Decoupled::default();
        let dm = law
            .step(&ServoInput {
                error: &e,
                features: &e,
                jacobian: &wrong,
                bounds: &wide(),
                limits: None,
                prediction_error: None,
                error_sigma: None,
            })
            .expect("invertible")
            .step;
        assert!((&j * dm)[2] > 0.0);
    }

    #[test]
    fn a_step_past_the_bounds_is_shrunk_and_reported_clamped() {
        let j = DMatrix::identity(3, 3) * 0.5;
        let e = DVector::from_vec(vec![30.0, -12.0, -200.0]);
        let tight = StepBounds {
            lower: DVector::from_element(3, -50.0),
            upper: DVector::from_element(3, 50.0),
        };
        let mut law = Decoupled::default();
        let input = ServoInput {
            error: &e,
            features: &e,
            jacobian: &j,
            bounds: &tight,
            limits: None,
            prediction_error: None,
            error_sigma: None,
        };
        let clamped = law.step(&input).expect("invertible");
        assert_eq!(clamped.status, StepStatus::Clamped);
        assert!(tight.contains(&clamped.step));
        // The unbounded step is (60, -24, -200): shrunk by 1/4 to (15, -6, -50).
        assert!((clamped.step[2] + 50.0).abs() < 1e-12 && (clamped.step[0] - 15.0).abs() < 1e-12);
        let free = law
            .step(&ServoInput {
                bounds: &wide(),
                ..input
            })
            .expect("invertible");
        assert_eq!(free.status, StepStatus::Optimal);
    }

    #[test]
    fn singular_j_is_an_error_not_a_panic() {
        let j = DMatrix::zeros(3, 3);
        let e = DVector::from_vec(vec![1.0, 1.0, 1.0]);
        let r = Decoupled::default().step(&ServoInput {
            error: &e,
            features: &e,
            jacobian: &j,
            bounds: &wide(),
            limits: None,
            prediction_error: None,
            error_sigma: None,
        });
        assert_eq!(r, Err(LawError::SingularJacobian));
    }
}
