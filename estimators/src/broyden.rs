//! Broyden's rank-one secant update (Jagersand's uncalibrated visual servoing):
//! J <- J + alpha (dp - J dm) dm^T / (dm^T dm). With alpha = 1 the new J maps
//! the last move exactly onto the observed feature change (the secant condition).

use crate::{Guards, JacobianEstimator, Update};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Parameters of the Broyden estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct BroydenParams {
    /// Step factor alpha in (0, 1]: 1 satisfies the secant condition exactly,
    /// smaller values average out pixel noise.
    pub step: f64,
    /// Skip, outlier and conditioning guards.
    pub guards: Guards,
}

impl Default for BroydenParams {
    fn default() -> Self {
        Self {
            step: 0.8,
            guards: Guards::default(),
        }
    }
}

impl BroydenParams {
    /// Check values the estimator cannot run with; the message names the key.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(self.step > 0.0 && self.step <= 1.0) {
            return Err((
                "step".into(),
                format!("must be in (0, 1], got {}", self.step),
            ));
        }
        self.guards.validate()
    }
}

/// The Broyden estimator.
#[derive(Debug, Clone)]
pub struct Broyden {
    params: BroydenParams,
    jacobian: Option<DMatrix<f64>>,
}

impl Broyden {
    /// A Broyden estimator, empty until initialised.
    pub fn new(params: BroydenParams) -> Self {
        Self {
            params,
            jacobian: None,
        }
    }
}

impl JacobianEstimator for Broyden {
    fn name(&self) -> &str {
        "broyden"
    }

    fn initialize(&mut self, jacobian: DMatrix<f64>) {
        self.jacobian = Some(jacobian);
    }

    fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
        let Some(j) = self.jacobian.as_mut() else {
            return Update::SkippedSmallMove;
        };
        if let Some(skip) = self.params.guards.screen(j, dm, dp) {
            return skip;
        }
        let innovation = dp - &*j * dm;
        *j += innovation * dm.transpose() * (self.params.step / dm.norm_squared());
        Update::Updated
    }

    fn jacobian(&self) -> Option<&DMatrix<f64>> {
        self.jacobian.as_ref()
    }

    fn ill_conditioned(&self) -> bool {
        self.jacobian
            .as_ref()
            .is_some_and(|j| self.params.guards.ill_conditioned(j))
    }
}
