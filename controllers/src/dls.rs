//! Damped least squares (Levenberg-Marquardt): the step that best removes a
//! fraction of the error in the weighted least-squares sense, with a penalty on
//! the step's length,
//!
//! dm = (J^T W J + lambda I)^-1 J^T W (gain e),
//!
//! then shrunk uniformly into the step bounds (status
//! [`StepStatus::Clamped`](crate::StepStatus::Clamped) when it had to be,
//! else [`StepStatus::Optimal`](crate::StepStatus::Optimal)). Unlike the
//! decoupled law it needs no square J and stays finite when J is near
//! singular: the damping shortens the step along directions J barely sees,
//! where an estimated J is least trustworthy.

use crate::{LawError, LawStep, ServoInput, ServoLaw, check_shapes};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_params::{Checked, ParamError, ParamGuard};

/// Parameters of the damped least-squares law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct DlsParams {
    /// Fraction of the error the step is asked to remove (1 = the full Gauss-Newton step);
    /// below 1 it leaves a margin for the error of the estimated J.
    pub gain: f64,
    /// Damping lambda, px^2/count^2, added to the diagonal of J^T W J (whose entries are
    /// ~0.1 for J ~ 0.3 px/count): 1e-3 barely changes well-seen directions.
    pub damping: f64,
    /// Per-feature weights W (all >= 0); empty means all 1.
    pub weights: Vec<f64>,
}

impl Default for DlsParams {
    fn default() -> Self {
        Self {
            gain: 0.8,
            damping: 1e-3,
            weights: Vec::new(),
        }
    }
}

impl ParamGuard for DlsParams {
    /// The number of features the law's per-feature parameters must cover.
    type Context = usize;

    /// Check values the law cannot run with for `features` features; the error names the key.
    fn check_ref(&self, features: usize) -> Result<(), ParamError> {
        if !(self.gain > 0.0 && self.gain <= 1.0) {
            return Err(ParamError::new(
                "gain",
                format!("must be in (0, 1], got {}", self.gain),
            ));
        }
        if !(self.damping.is_finite() && self.damping >= 0.0) {
            return Err(ParamError::new(
                "damping",
                format!("must be a finite number >= 0, got {}", self.damping),
            ));
        }
        validate_weights(&self.weights, features)
    }
}

/// Weights must be empty (all 1) or one finite non-negative value per feature.
pub(crate) fn validate_weights(weights: &[f64], features: usize) -> Result<(), ParamError> {
    if !weights.is_empty() && weights.len() != features {
        return Err(ParamError::new(
            "weights",
            format!(
                "needs one weight per feature ({features}) or none, got {}",
                weights.len()
            ),
        ));
    }
    if let Some(w) = weights.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
        return Err(ParamError::new(
            "weights",
            format!("must be finite and >= 0, got {w}"),
        ));
    }
    Ok(())
}

/// The weight of feature `i` (empty weights: 1).
pub(crate) fn weight(weights: &[f64], i: usize) -> f64 {
    weights.get(i).copied().unwrap_or(1.0)
}

/// J^T W J + lambda I and J^T W r: the normal equations of
/// min ||W^(1/2) (J dm - r)||^2 + lambda ||dm||^2.
pub(crate) fn normal_equations(
    jacobian: &DMatrix<f64>,
    weights: &[f64],
    damping: f64,
    rhs: &DVector<f64>,
) -> (DMatrix<f64>, DVector<f64>) {
    let mut wj = jacobian.clone();
    for (i, mut row) in wj.row_iter_mut().enumerate() {
        row *= weight(weights, i);
    }
    let mut m = jacobian.transpose() * &wj;
    for i in 0..m.ncols() {
        m[(i, i)] += damping;
    }
    (m, wj.transpose() * rhs)
}

/// The unbounded damped least-squares step for the wanted change `rhs`, or
/// `None` if the normal matrix is singular (lambda = 0 and J rank deficient).
pub(crate) fn dls_step(
    jacobian: &DMatrix<f64>,
    weights: &[f64],
    damping: f64,
    rhs: &DVector<f64>,
) -> Option<DVector<f64>> {
    let (m, b) = normal_equations(jacobian, weights, damping, rhs);
    m.cholesky()
        .map(|c| c.solve(&b))
        .filter(|dm| dm.iter().all(|v| v.is_finite()))
}

/// The damped least-squares law.
#[derive(Debug, Clone)]
pub struct DampedLeastSquares {
    params: Checked<DlsParams>,
}

impl DampedLeastSquares {
    /// A damped least-squares law with `params`, checked once (by [`ParamGuard::check`]).
    pub fn new(params: Checked<DlsParams>) -> Self {
        Self { params }
    }
}

impl Default for DampedLeastSquares {
    /// The law with the default parameters, for p = (x_L, x_R, y_L).
    fn default() -> Self {
        Self::new(crate::paper_defaults())
    }
}

impl ServoLaw for DampedLeastSquares {
    fn name(&self) -> &str {
        "dls"
    }

    fn step(&mut self, input: &ServoInput<'_>) -> Result<LawStep, LawError> {
        check_shapes(input)?;
        crate::check_features(self.params.context(), input)?;
        let wanted = input.error * self.params.gain;
        let dm = dls_step(
            input.jacobian,
            &self.params.weights,
            self.params.damping,
            &wanted,
        )
        .ok_or(LawError::SingularJacobian)?;
        Ok(LawStep::scaled_into(&dm, input.bounds))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PAPER_FEATURES;
    use crate::{StepBounds, StepStatus};

    fn wide(k: usize) -> StepBounds {
        StepBounds {
            lower: DVector::from_element(k, -1e6),
            upper: DVector::from_element(k, 1e6),
        }
    }

    fn j3() -> DMatrix<f64> {
        DMatrix::from_row_slice(
            3,
            3,
            &[0.3, -0.1, 0.02, 0.12, 0.28, -0.01, 0.05, 0.07, -0.33],
        )
    }

    fn step(law: &mut DampedLeastSquares, j: &DMatrix<f64>, e: &DVector<f64>) -> DVector<f64> {
        law.step(&ServoInput {
            error: e,
            features: e,
            jacobian: j,
            bounds: &wide(j.ncols()),
            limits: None,
            prediction_error: None,
            error_sigma: None,
        })
        .expect("a step")
        .step
    }

    #[test]
    fn undamped_full_gain_is_the_gauss_newton_step() {
        let j = j3();
        let e = DVector::from_vec(vec![40.0, -25.0, -180.0]);
        let mut law = DampedLeastSquares::new(
            DlsParams {
                gain: 1.0,
                damping: 0.0,
                weights: vec![],
            }
            .check(PAPER_FEATURES)
            .expect("valid parameters"),
        );
        let dm = step(&mut law, &j, &e);
        let newton = j.clone().lu().solve(&e).expect("invertible");
        assert!(
            (&dm - &newton).norm() < 1e-9 * newton.norm(),
            "{dm} vs {newton}"
        );
        // Weights do not change the step when J is square and invertible.
        let mut weighted = DampedLeastSquares::new(
            DlsParams {
                gain: 1.0,
                damping: 0.0,
                weights: vec![1.0, 5.0, 0.2],
            }
            .check(PAPER_FEATURES)
            .expect("valid parameters"),
        );
        let dw = step(&mut weighted, &j, &e);
        assert!((&dw - &newton).norm() < 1e-9 * newton.norm());
    }

    #[test]
    fn damping_shrinks_the_step() {
        let j = j3();
        let e = DVector::from_vec(vec![40.0, -25.0, -180.0]);
        let mut last = f64::INFINITY;
        for damping in [0.0, 1e-3, 1e-2, 1e-1, 1.0] {
            let mut law = DampedLeastSquares::new(
                DlsParams {
                    gain: 1.0,
                    damping,
                    weights: vec![],
                }
                .check(PAPER_FEATURES)
                .expect("valid parameters"),
            );
            let n = step(&mut law, &j, &e).norm();
            assert!(n < last, "damping {damping}: |dm| = {n} not below {last}");
            last = n;
        }
    }

    #[test]
    fn gain_scales_and_bounds_clip() {
        let j = j3();
        let e = DVector::from_vec(vec![40.0, -25.0, -180.0]);
        let full = step(
            &mut DampedLeastSquares::new(
                DlsParams {
                    gain: 1.0,
                    ..DlsParams::default()
                }
                .check(PAPER_FEATURES)
                .expect("valid parameters"),
            ),
            &j,
            &e,
        );
        let mut law = DampedLeastSquares::default();
        let dm = step(&mut law, &j, &e);
        assert!((&dm - &full * 0.8).norm() < 1e-9 * full.norm());
        let tight = StepBounds {
            lower: DVector::from_element(3, -50.0),
            upper: DVector::from_element(3, 50.0),
        };
        let clipped = law
            .step(&ServoInput {
                error: &e,
                features: &e,
                jacobian: &j,
                bounds: &tight,
                limits: None,
                prediction_error: None,
                error_sigma: None,
            })
            .expect("a step");
        assert_eq!(clipped.status, StepStatus::Clamped);
        assert!(tight.contains(&clipped.step));
        assert!((clipped.step.normalize() - dm.normalize()).norm() < 1e-12);
        let free = law
            .step(&ServoInput {
                error: &e,
                features: &e,
                jacobian: &j,
                bounds: &wide(3),
                limits: None,
                prediction_error: None,
                error_sigma: None,
            })
            .expect("a step");
        assert_eq!(free.status, StepStatus::Optimal);
    }

    #[test]
    fn a_redundant_arm_gets_a_finite_step_and_singular_undamped_j_an_error() {
        // 3 features, 4 motors: J^T J is singular, the damping keeps it solvable.
        let j = DMatrix::from_row_slice(
            3,
            4,
            &[
                0.3, -0.1, 0.02, 0.1, 0.12, 0.28, -0.01, 0.0, 0.05, 0.07, -0.33, 0.2,
            ],
        );
        let e = DVector::from_vec(vec![10.0, -5.0, -60.0]);
        let dm = step(&mut DampedLeastSquares::default(), &j, &e);
        // The damping leaves a residual of about lambda / sigma_min^2 (~1 %).
        let wanted = &e * 0.8;
        assert!((&j * &dm - &wanted).norm() < 0.01 * wanted.norm());
        let mut undamped = DampedLeastSquares::new(
            DlsParams {
                damping: 0.0,
                ..DlsParams::default()
            }
            .check(PAPER_FEATURES)
            .expect("valid parameters"),
        );
        let r = undamped.step(&ServoInput {
            error: &e,
            features: &e,
            jacobian: &DMatrix::zeros(3, 4),
            bounds: &wide(4),
            limits: None,
            prediction_error: None,
            error_sigma: None,
        });
        assert_eq!(r, Err(LawError::SingularJacobian));
    }

    #[test]
    fn bad_params_are_reported_by_key() {
        let p = DlsParams {
            weights: vec![1.0, 1.0],
            ..DlsParams::default()
        };
        assert_eq!(
            p.check_ref(3).map_err(|e| e.key().to_string()),
            Err("weights".to_string())
        );
        let p = DlsParams {
            gain: 1.5,
            ..DlsParams::default()
        };
        assert_eq!(
            p.check_ref(3).map_err(|e| e.key().to_string()),
            Err("gain".to_string())
        );
        // Checked for 1 feature, stepped with 3: refused, not indexed out of range.
        let e = DVector::from_element(3, 1.0);
        let r = DampedLeastSquares::new(
            DlsParams {
                weights: vec![1.0],
                ..DlsParams::default()
            }
            .check(1)
            .expect("one weight for one feature"),
        )
        .step(&ServoInput {
            error: &e,
            features: &e,
            jacobian: &j3(),
            bounds: &wide(3),
            limits: None,
            prediction_error: None,
            error_sigma: None,
        });
        assert_eq!(r, Err(LawError::FeatureCount { checked: 1, got: 3 }));
    }
}
