//! A Kalman filter on the entries of J (Qian and Su): the state x = vec(J)
//! (column-major, n*k entries) drifts as a random walk with covariance
//! `process_noise * I` per move; each move observes dp = (dm^T kron I_n) x + v,
//! v ~ N(0, measurement_noise * I_n). Innovations are gated by their
//! Mahalanobis distance as well as by the common guards.

use crate::rls::clamp_spd;
use crate::{Adaptive, Guards, RuleParams, Update, UpdateRule};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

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

impl ParamGuard for KalmanParams {
    type Context = ();

    /// Check values the estimator cannot run with; the error names the key.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        for (key, v) in [
            ("process_noise", self.process_noise),
            ("gate_chi2", self.gate_chi2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(
                    key,
                    format!("must be zero or positive, got {v}"),
                ));
            }
        }
        for (key, v) in [
            ("measurement_noise", self.measurement_noise),
            ("initial_variance", self.initial_variance),
            ("max_variance", self.max_variance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ParamError::new(key, format!("must be positive, got {v}")));
            }
        }
        self.guards.check_ref(()).map_err(|e| e.within("guards"))
    }
}

/// The Kalman update rule and its state covariance (J and the guards are held
/// by [`Adaptive`]).
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanRule {
    process_noise: f64,
    measurement_noise: f64,
    initial_variance: f64,
    gate_chi2: f64,
    max_variance: f64,
    covariance: DMatrix<f64>,
}

impl KalmanRule {
    /// The rule with the noise, gate and variance settings of `params` (its
    /// guards belong to the [`Adaptive`] wrapper); P is empty until reset.
    pub fn new(params: &KalmanParams) -> Self {
        Self {
            process_noise: params.process_noise,
            measurement_noise: params.measurement_noise,
            initial_variance: params.initial_variance,
            gate_chi2: params.gate_chi2,
            max_variance: params.max_variance,
            covariance: DMatrix::zeros(0, 0),
        }
    }

    /// The state covariance (nk x nk, over vec(J) in column-major order).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.covariance
    }
}

/// The Kalman estimator: [`KalmanRule`] behind the shared [`Adaptive`] wrapper.
pub type Kalman = Adaptive<KalmanRule>;

impl RuleParams for KalmanRule {
    type Params = KalmanParams;

    fn from_params(params: &KalmanParams) -> Self {
        KalmanRule::new(params)
    }

    fn guards(params: &KalmanParams) -> &Guards {
        &params.guards
    }
}

impl Kalman {
    /// The state covariance (nk x nk, over vec(J) in column-major order).
    pub fn covariance(&self) -> &DMatrix<f64> {
        self.rule().covariance()
    }
}

impl UpdateRule for KalmanRule {
    fn name(&self) -> &str {
        "kalman"
    }

    fn reset(&mut self, jacobian: &DMatrix<f64>) {
        let nk = jacobian.len();
        self.covariance = DMatrix::identity(nk, nk) * self.initial_variance;
    }

    /// Besides [`Update::Updated`]: [`Update::RejectedOutlier`] when the
    /// Mahalanobis gate rejects the move (the prediction step's covariance is
    /// kept, J is not changed), [`Update::SkippedSmallMove`] when the
    /// innovation covariance cannot be factored.
    fn update(
        &mut self,
        jacobian: &mut DMatrix<f64>,
        dm: &DVector<f64>,
        dp: &DVector<f64>,
    ) -> Update {
        let j = jacobian;
        let (n, k) = j.shape();
        // Predict: J drifts as a random walk.
        let nk = n * k;
        let p = &self.covariance + DMatrix::identity(nk, nk) * self.process_noise;
        // H = dm^T kron I_n, so H x = J dm for x = vec(J).
        let mut h = DMatrix::zeros(n, nk);
        for c in 0..k {
            for r in 0..n {
                h[(r, c * n + r)] = dm[c];
            }
        }
        let innovation = dp - &*j * dm;
        let s = &h * &p * h.transpose() + DMatrix::identity(n, n) * self.measurement_noise;
        let Some(s_inv) = s.clone().cholesky().map(|c| c.inverse()) else {
            return Update::SkippedSmallMove;
        };
        if self.gate_chi2 > 0.0 && innovation.dot(&(&s_inv * &innovation)) > self.gate_chi2 {
            self.covariance = p;
            return Update::RejectedOutlier;
        }
        let gain = &p * h.transpose() * s_inv;
        let x = DVector::from_column_slice(j.as_slice()) + &gain * innovation;
        *j = DMatrix::from_column_slice(n, k, x.as_slice());
        // Joseph form keeps P symmetric positive definite under rounding.
        let i_kh = DMatrix::identity(nk, nk) - &gain * &h;
        let updated =
            &i_kh * p * i_kh.transpose() + &gain * gain.transpose() * self.measurement_noise;
        self.covariance = clamp_spd(&updated, 1e-15, self.max_variance);
        Update::Updated
    }
}
