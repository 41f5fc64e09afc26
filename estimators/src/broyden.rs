//! Broyden's rank-one secant update (Jagersand's uncalibrated visual servoing):
//! J <- J + alpha (dp - J dm) dm^T / (dm^T dm). With alpha = 1 the new J maps
//! the last move exactly onto the observed feature change (the secant condition).

use crate::{Adaptive, Guards, Update, UpdateRule};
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

impl Broyden {
    /// A Broyden estimator, empty until initialised.
    pub fn new(params: BroydenParams) -> Self {
        Adaptive::from_rule(BroydenRule { step: params.step }, params.guards)
    }
}
