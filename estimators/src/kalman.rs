//! A Kalman filter on the entries of J (Qian and Su): the state x = vec(J)
//! (column-major, n*k entries) drifts as a random walk with covariance
//! `process_noise * I` per move; each move observes dp = (dm^T kron I_n) x + v,
//! v ~ N(0, measurement_noise * I_n). Innovations are gated by their
//! Mahalanobis distance as well as by the common guards.

use crate::rls::clamp_spd;
use crate::{Guards, JacobianEstimator, Update};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Parameters of the Kalman estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct KalmanParams {
    /// Variance added to each entry of J per move, (px / count)^2: how fast J may drift.
    pub process_noise: f64,
    /// Variance of each observed feature change, px^2 (two detections' noise).
    pub measurement_noise: f64,
    /// Initial variance of each entry of J, (px / count)^2: how little the probe J is trusted.
    pub initial_variance: f64,
    /// Reject a move whose squared Mahalanobis innovation exceeds this
    /// (chi-square with n degrees of freedom; 0 turns the gate off).
    pub gate_chi2: f64,
    /// Eigenvalues of the state covariance are kept at or below this (no wind-up).
    pub max_variance: f64,
    /// Skip, outlier and conditioning guards.
    pub guards: Guards,
}

impl Default for KalmanParams {
    fn default() -> Self {
        Self {
            // J entries (~0.3 px/count) drift by a few hundredths per 100 mm of
            // hand motion: sigma ~0.02 per move.
            process_noise: 5e-4,
            measurement_noise: 0.05,
            initial_variance: 1e-3,
            gate_chi2: 0.0,
            max_variance: 1.0,
            guards: Guards::default(),
        }
    }
}

impl KalmanParams {
    /// Check values the estimator cannot run with; the message names the key.
    pub fn validate(&self) -> Result<(), (String, String)> {
        for (key, v) in [
            ("process_noise", self.process_noise),
            ("gate_chi2", self.gate_chi2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((key.into(), format!("must be zero or positive, got {v}")));
            }
        }
        for (key, v) in [
            ("measurement_noise", self.measurement_noise),
            ("initial_variance", self.initial_variance),
            ("max_variance", self.max_variance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err((key.into(), format!("must be positive, got {v}")));
            }
        }
        self.guards.validate()
    }
}

/// The Kalman estimator.
#[derive(Debug, Clone)]
pub struct Kalman {
    params: KalmanParams,
    jacobian: Option<DMatrix<f64>>,
    covariance: DMatrix<f64>,
}

impl Kalman {
    /// A Kalman estimator, empty until initialised.
    pub fn new(params: KalmanParams) -> Self {
        Self {
            params,
            jacobian: None,
            covariance: DMatrix::zeros(0, 0),
        }
    }

    /// The state covariance (nk x nk, over vec(J) in column-major order).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.covariance
    }
}

impl JacobianEstimator for Kalman {
    fn name(&self) -> &str {
        "kalman"
    }

    fn initialize(&mut self, jacobian: DMatrix<f64>) {
        let nk = jacobian.len();
        self.covariance = DMatrix::identity(nk, nk) * self.params.initial_variance;
        self.jacobian = Some(jacobian);
    }

    fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
        let Some(j) = self.jacobian.as_mut() else {
            return Update::SkippedSmallMove;
        };
        if let Some(skip) = self.params.guards.screen(j, dm, dp) {
            return skip;
        }
        let (n, k) = j.shape();
        // Predict: J drifts as a random walk.
        let nk = n * k;
        let p = &self.covariance + DMatrix::identity(nk, nk) * self.params.process_noise;
        // H = dm^T kron I_n, so H x = J dm for x = vec(J).
        let mut h = DMatrix::zeros(n, nk);
        for c in 0..k {
            for r in 0..n {
                h[(r, c * n + r)] = dm[c];
            }
        }
        let innovation = dp - &*j * dm;
        let s = &h * &p * h.transpose() + DMatrix::identity(n, n) * self.params.measurement_noise;
        let Some(s_inv) = s.clone().cholesky().map(|c| c.inverse()) else {
            return Update::SkippedSmallMove;
        };
        if self.params.gate_chi2 > 0.0
            && innovation.dot(&(&s_inv * &innovation)) > self.params.gate_chi2
        {
            self.covariance = p;
            return Update::RejectedOutlier;
        }
        let gain = &p * h.transpose() * s_inv;
        let x = DVector::from_column_slice(j.as_slice()) + &gain * innovation;
        *j = DMatrix::from_column_slice(n, k, x.as_slice());
        // Joseph form keeps P symmetric positive definite under rounding.
        let i_kh = DMatrix::identity(nk, nk) - &gain * &h;
        let updated =
            &i_kh * p * i_kh.transpose() + &gain * gain.transpose() * self.params.measurement_noise;
        self.covariance = clamp_spd(&updated, 1e-15, self.params.max_variance);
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
