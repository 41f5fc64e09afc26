//! Jacobian estimators: the map J = dp/dm between motor motion m (counts) and
//! image feature motion p (pixels), estimated from observed moves only.
//!
//! Every estimator starts from the probe moves ([`probe_jacobian`], the paper's
//! eq. 6) and may then refine J from each observed pair (dm, dp). Estimators are
//! dimension-generic: n features by k motors.
//!
//! The adaptive ones ([`Broyden`], [`Rls`], [`Kalman`]) are each an
//! [`UpdateRule`] inside the shared [`Adaptive`] wrapper, which owns J, the
//! [`Guards`] every move is screened by, and the ill-conditioning check; so is
//! [`Robust`], which refits J to a window of recent moves by iteratively
//! reweighted least squares.
//!
//! Adding an estimator: implement [`UpdateRule`] (an adaptive one) or
//! [`JacobianEstimator`] in one file and register its config in the
//! experiments crate's registry.

mod adaptive;
mod broyden;
mod guards;
mod kalman;
mod rls;
mod robust;
mod three_probe;

pub use adaptive::{Adaptive, RuleParams, UpdateRule};
pub use broyden::{Broyden, BroydenParams, BroydenRule};
pub use guards::Guards;
pub use kalman::{Kalman, KalmanParams, KalmanRule};
pub use rls::{Rls, RlsParams, RlsRule};
pub use robust::{Loss, Robust, RobustParams, RobustRule};
pub use three_probe::ThreeProbe;
pub use uvs_params::{Checked, ParamError, ParamGuard};

use nalgebra::{DMatrix, DVector};

/// Why an estimate could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    /// Moves and feature changes disagree in number or size.
    #[error("probe data has {moves} moves of {motors} motors and {deltas} feature changes")]
    Shape {
        /// Number of moves.
        moves: usize,
        /// Motors in each move.
        motors: usize,
        /// Number of feature changes.
        deltas: usize,
    },
    /// The moves do not span the motor space: some motor was never moved independently.
    #[error("probe moves are not independent (smallest singular value {0:.3e})")]
    Degenerate(f64),
    /// The feature changes do not determine J: it came out singular.
    #[error(
        "the probed Jacobian is singular (condition number {0:.3e}); the features barely moved"
    )]
    Singular(f64),
}

/// What an estimator did with one observed move, as a value the caller can
/// record (serialised, and in [`as_str`](Self::as_str), in kebab-case:
/// `"updated"`, `"fixed"`, `"skipped-small-move"`, `"rejected-outlier"`,
/// `"no-estimate"`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Update {
    /// J was updated.
    Updated,
    /// This estimator never updates (the paper's fixed J).
    Fixed,
    /// The move was too small to carry information, held a non-finite value,
    /// or could not be used numerically (a singular innovation covariance).
    SkippedSmallMove,
    /// The observation disagreed grossly with the prediction (an outlier).
    RejectedOutlier,
    /// There is no J to update yet: the estimator was not initialised.
    NoEstimate,
}

impl Update {
    /// Every variant, in order.
    pub const ALL: [Update; 5] = [
        Update::Updated,
        Update::Fixed,
        Update::SkippedSmallMove,
        Update::RejectedOutlier,
        Update::NoEstimate,
    ];

    /// The kebab-case name (as serialised), e.g. `"rejected-outlier"`: a key in summaries.
    pub fn as_str(&self) -> &'static str {
        match self {
            Update::Updated => "updated",
            Update::Fixed => "fixed",
            Update::SkippedSmallMove => "skipped-small-move",
            Update::RejectedOutlier => "rejected-outlier",
            Update::NoEstimate => "no-estimate",
        }
    }
}

/// An estimator of the image Jacobian.
pub trait JacobianEstimator: Send {
    /// The estimator's registry name, e.g. `"three-probe"`.
    fn name(&self) -> &str;
    /// Start from a Jacobian (usually from the probe moves).
    fn initialize(&mut self, jacobian: DMatrix<f64>);
    /// Learn from one move: the motor change `dm` (counts) produced the feature
    /// change `dp` (pixels). Returns what was done with it; before
    /// [`initialize`](Self::initialize) an adaptive estimator returns
    /// [`Update::NoEstimate`] (a fixed one [`Update::Fixed`]).
    fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update;
    /// The current estimate, `None` before [`JacobianEstimator::initialize`].
    fn jacobian(&self) -> Option<&DMatrix<f64>>;
    /// Whether the estimate has become too ill-conditioned to trust (re-probe).
    fn ill_conditioned(&self) -> bool {
        false
    }
    /// Whether [`observe`](Self::observe) may change the estimate (`false`
    /// for a fixed J). A caller that screens moves for noise screens only
    /// for estimators that adapt.
    fn adapts(&self) -> bool {
        true
    }
}

/// The paper's eq. (6), generalised: solve J * DM = DP for J from k moves `dms`
/// (counts, k motors each) and the feature changes `dps` they produced. With one
/// move per motor along its own axis, column i is dp_i / dm_i exactly as in eq. (6).
pub fn probe_jacobian(
    dms: &[DVector<f64>],
    dps: &[DVector<f64>],
) -> Result<DMatrix<f64>, EstimatorError> {
    let k = dms.first().map_or(0, |m| m.len());
    let n = dps.first().map_or(0, |p| p.len());
    if dms.len() != dps.len()
        || dms.len() < k
        || k == 0
        || dms.iter().any(|m| m.len() != k)
        || dps.iter().any(|p| p.len() != n)
    {
        return Err(EstimatorError::Shape {
            moves: dms.len(),
            motors: k,
            deltas: dps.len(),
        });
    }
    let dm = DMatrix::from_columns(dms);
    let dp = DMatrix::from_columns(dps);
    let sv = dm.singular_values();
    let smallest = sv.min();
    if smallest < 1e-9 * sv.max().max(1.0) {
        return Err(EstimatorError::Degenerate(smallest));
    }
    // Least squares J = DP DM^T (DM DM^T)^-1; exact when there are k moves.
    let gram = &dm * dm.transpose();
    let inv = gram
        .try_inverse()
        .ok_or(EstimatorError::Degenerate(smallest))?;
    let j = dp * dm.transpose() * inv;
    let cond = condition_number(&j);
    if !cond.is_finite() || cond > 1e8 {
        return Err(EstimatorError::Singular(cond));
    }
    Ok(j)
}

/// Ratio of the largest to the smallest singular value (infinite if singular).
pub fn condition_number(j: &DMatrix<f64>) -> f64 {
    let sv = j.singular_values();
    let (lo, hi) = (sv.min(), sv.max());
    if lo > 0.0 { hi / lo } else { f64::INFINITY }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_probes_give_the_columns_of_eq_6() {
        let truth = DMatrix::from_row_slice(3, 3, &[1.0, 0.5, 0.0, -0.8, 0.3, 0.1, 0.2, 0.1, 1.5]);
        let dms: Vec<DVector<f64>> = [40.0, 60.0, 30.0]
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                let mut v = DVector::zeros(3);
                v[i] = c;
                v
            })
            .collect();
        let dps: Vec<DVector<f64>> = dms.iter().map(|m| &truth * m).collect();
        let j = probe_jacobian(&dms, &dps).expect("independent probes");
        assert!((j - &truth).norm() < 1e-12);
        for (i, (m, p)) in dms.iter().zip(&dps).enumerate() {
            assert!((truth.column(i) - p / m[i]).norm() < 1e-12);
        }
    }

    #[test]
    fn update_names_are_its_serde_names() {
        use serde::Deserialize;
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error, StrDeserializer};
        let mut names: Vec<&str> = Update::ALL.iter().map(Update::as_str).collect();
        for u in Update::ALL {
            let de: StrDeserializer<'_, Error> = u.as_str().into_deserializer();
            assert_eq!(Update::deserialize(de), Ok(u));
        }
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), Update::ALL.len());
    }

    #[test]
    fn degenerate_and_singular_probes_are_errors() {
        let m = DVector::from_vec(vec![10.0, 0.0]);
        assert!(matches!(
            probe_jacobian(&[m.clone(), m.clone()], &[m.clone(), m.clone()]),
            Err(EstimatorError::Degenerate(_))
        ));
        let a = DVector::from_vec(vec![10.0, 0.0]);
        let b = DVector::from_vec(vec![0.0, 10.0]);
        let zero = DVector::zeros(2);
        assert!(matches!(
            probe_jacobian(&[a, b], &[zero.clone(), zero]),
            Err(EstimatorError::Singular(_))
        ));
    }
}
