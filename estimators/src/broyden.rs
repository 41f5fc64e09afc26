//! Broyden's rank-one secant update (Jagersand's uncalibrated visual servoing):
//! J <- J + alpha (dp - J dm) dm^T / (dm^T dm). With alpha = 1 the new J maps
//! the last move exactly onto the observed feature change (the secant condition).

use crate::{Adaptive, Guards, RuleParams, Update, UpdateRule};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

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

impl ParamGuard for BroydenParams {
    type Context = ();

    /// Check values the estimator cannot run with; the error names the key.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        if !(self.step > 0.0 && self.step <= 1.0) {
            return Err(ParamError::new(
                "step",
                format!("must be in (0, 1], got {}", self.step),
            ));
        }
        self.guards.check_ref(()).map_err(|e| e.within("guards"))
    }
}

/// Broyden's update rule (J and the guards are held by [`Adaptive`]).
#[derive(Debug, Clone, PartialEq)]
pub struct BroydenRule {
    /// The step factor alpha, see [`BroydenParams::step`].
    pub step: f64,
}

impl UpdateRule for BroydenRule {
    fn name(&self) -> &str {
        "broyden"
    }

    fn update(
        &mut self,
        jacobian: &mut DMatrix<f64>,
        dm: &DVector<f64>,
        dp: &DVector<f64>,
    ) -> Update {
        let innovation = dp - &*jacobian * dm;
        *jacobian += innovation * dm.transpose() * (self.step / dm.norm_squared());
        Update::Updated
    }
}

/// The Broyden estimator: [`BroydenRule`] behind the shared [`Adaptive`] wrapper.
pub type Broyden = Adaptive<BroydenRule>;

impl RuleParams for BroydenRule {
    type Params = BroydenParams;

    fn from_params(params: &BroydenParams) -> Self {
        BroydenRule { step: params.step }
    }

    fn guards(params: &BroydenParams) -> &Guards {
        &params.guards
    }
}
