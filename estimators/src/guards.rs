//! Guards every adaptive estimator applies before it learns from a move.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

use crate::{Update, condition_number};

/// When to skip a move, when to reject it as an outlier, when to call J
/// ill-conditioned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct Guards {
    /// Moves shorter than this (Euclidean norm of dm, counts) carry too little
    /// information against pixel noise and are skipped.
    pub min_move_counts: f64,
    /// An observation is an outlier when the innovation ||dp - J dm|| exceeds
    /// `outlier_px + outlier_ratio * ||J dm||` (pixels).
    pub outlier_px: f64,
    /// See `outlier_px`.
    pub outlier_ratio: f64,
    /// J is ill-conditioned (re-probe) when its condition number exceeds this.
    pub max_condition: f64,
}

impl Default for Guards {
    fn default() -> Self {
        Self {
            min_move_counts: 2.0,
            outlier_px: 8.0,
            outlier_ratio: 1.0,
            max_condition: 1e4,
        }
    }
}

impl ParamGuard for Guards {
    type Context = ();

    /// Check values the guards cannot work with; the error names the key.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        for (key, v) in [
            ("min_move_counts", self.min_move_counts),
            ("outlier_px", self.outlier_px),
            ("outlier_ratio", self.outlier_ratio),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(
                    key,
                    format!("must be zero or positive, got {v}"),
                ));
            }
        }
        if self.max_condition.is_nan() || self.max_condition <= 1.0 {
            return Err(ParamError::new("max_condition", "must be greater than 1"));
        }
        Ok(())
    }
}

impl Guards {
    /// `Some(reason)` if the move must not be learnt from, `None` if it may.
    pub fn screen(
        &self,
        jacobian: &DMatrix<f64>,
        dm: &DVector<f64>,
        dp: &DVector<f64>,
    ) -> Option<Update> {
        if dm.norm() < self.min_move_counts || dp.iter().chain(dm.iter()).any(|v| !v.is_finite()) {
            return Some(Update::SkippedSmallMove);
        }
        let predicted = jacobian * dm;
        let innovation = (dp - &predicted).norm();
        (innovation > self.outlier_px + self.outlier_ratio * predicted.norm())
            .then_some(Update::RejectedOutlier)
    }

    /// Whether `jacobian` is too ill-conditioned to trust.
    pub fn ill_conditioned(&self, jacobian: &DMatrix<f64>) -> bool {
        let cond = condition_number(jacobian);
        cond.is_nan() || cond > self.max_condition
    }
}
