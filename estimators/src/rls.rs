//! Recursive least squares with exponential forgetting (Hosoda and Asada):
//! every row of J is fitted to the recent moves, older ones weighted down by
//! `forgetting` per move. One k x k covariance P is shared by all rows (they
//! see the same regressor dm). Its eigenvalues are kept within bounds, so P
//! cannot wind up when the moves stop exciting some direction.

use crate::{Adaptive, Guards, RuleParams, Update, UpdateRule};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_params::{ParamError, ParamGuard};

/// Parameters of the RLS estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct RlsParams {
    /// Forgetting factor lambda in (0, 1]: 1 remembers everything.
    pub forgetting: f64,
    /// Initial covariance, P0 = initial_covariance * I, in 1 / counts^2:
    /// how little the probe Jacobian is trusted.
    pub initial_covariance: f64,
    /// Eigenvalues of P are kept at or above this (keeps learning alive).
    pub min_covariance: f64,
    /// Eigenvalues of P are kept at or below this (no wind-up).
    pub max_covariance: f64,
    /// Skip, outlier and conditioning guards.
    pub guards: Guards,
}

impl Default for RlsParams {
    fn default() -> Self {
        Self {
            forgetting: 0.8,
            // ~1 / (a typical move of 100 counts)^2: the probe J is trusted about as
            // much as one move's worth of data, and P never grows past that, so an
            // innovation is not pushed into directions the moves have not excited.
            initial_covariance: 1e-4,
            min_covariance: 1e-8,
            max_covariance: 1e-4,
            guards: Guards::default(),
        }
    }
}

impl ParamGuard for RlsParams {
    type Context = ();

    /// Check values the estimator cannot run with; the error names the key.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        if !(self.forgetting > 0.0 && self.forgetting <= 1.0) {
            return Err(ParamError::new(
                "forgetting",
                format!("must be in (0, 1], got {}", self.forgetting),
            ));
        }
        if !(self.min_covariance > 0.0 && self.min_covariance <= self.max_covariance) {
            return Err(ParamError::new(
                "min_covariance",
                "must be positive and at most max_covariance",
            ));
        }
        if !(self.initial_covariance >= self.min_covariance
            && self.initial_covariance <= self.max_covariance)
        {
            return Err(ParamError::new(
                "initial_covariance",
                "must lie within [min_covariance, max_covariance]",
            ));
        }
        self.guards.check_ref(()).map_err(|e| e.within("guards"))
    }
}

/// The RLS update rule and its covariance P (J and the guards are held by
/// [`Adaptive`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RlsRule {
    forgetting: f64,
    initial_covariance: f64,
    min_covariance: f64,
    max_covariance: f64,
    covariance: DMatrix<f64>,
}

impl RlsRule {
    /// The rule with the forgetting and covariance settings of `params` (its
    /// guards belong to the [`Adaptive`] wrapper); P is empty until reset.
    pub fn new(params: &RlsParams) -> Self {
        Self {
            forgetting: params.forgetting,
            initial_covariance: params.initial_covariance,
            min_covariance: params.min_covariance,
            max_covariance: params.max_covariance,
            covariance: DMatrix::zeros(0, 0),
        }
    }

    /// The current covariance P (k x k).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.covariance
    }
}

/// The RLS estimator: [`RlsRule`] behind the shared [`Adaptive`] wrapper.
pub type Rls = Adaptive<RlsRule>;

impl RuleParams for RlsRule {
    type Params = RlsParams;

    fn from_params(params: &RlsParams) -> Self {
        RlsRule::new(params)
    }

    fn guards(params: &RlsParams) -> &Guards {
        &params.guards
    }
}

impl Rls {
    /// The current covariance P (k x k).
    pub fn covariance(&self) -> &DMatrix<f64> {
        self.rule().covariance()
    }
}

/// Symmetrise `p` and clamp its eigenvalues into [lo, hi].
pub(crate) fn clamp_spd(p: &DMatrix<f64>, lo: f64, hi: f64) -> DMatrix<f64> {
    let sym = (p + p.transpose()) * 0.5;
    let eig = sym.symmetric_eigen();
    let clamped = eig.eigenvalues.map(|v| v.clamp(lo, hi));
    let v = &eig.eigenvectors;
    let out = v * DMatrix::from_diagonal(&clamped) * v.transpose();
    (&out + out.transpose()) * 0.5
}

impl UpdateRule for RlsRule {
    fn name(&self) -> &str {
        "rls"
    }

    fn reset(&mut self, jacobian: &DMatrix<f64>) {
        let k = jacobian.ncols();
        self.covariance = DMatrix::identity(k, k) * self.initial_covariance;
    }

    fn update(
        &mut self,
        jacobian: &mut DMatrix<f64>,
        dm: &DVector<f64>,
        dp: &DVector<f64>,
    ) -> Update {
        let lambda = self.forgetting;
        let p = &self.covariance;
        let pd = p * dm;
        let gain = &pd / (lambda + dm.dot(&pd));
        let innovation = dp - &*jacobian * dm;
        *jacobian += &innovation * gain.transpose();
        let updated = (p - &gain * pd.transpose()) / lambda;
        self.covariance = clamp_spd(&updated, self.min_covariance, self.max_covariance);
        Update::Updated
    }
}
