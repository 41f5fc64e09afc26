//! The paper's first experiment: J from three probe moves, then held fixed.

use crate::{JacobianEstimator, Update};
use nalgebra::{DMatrix, DVector};

/// J measured once from the probes (eq. 6) and never updated.
#[derive(Debug, Clone, Default)]
pub struct ThreeProbe {
    jacobian: Option<DMatrix<f64>>,
}

impl ThreeProbe {
    /// A fixed-J estimator, empty until initialised.
    pub fn new() -> Self {
        Self::default()
    }
}

impl JacobianEstimator for ThreeProbe {
    fn name(&self) -> &str {
        "three-probe"
    }

    fn initialize(&mut self, jacobian: DMatrix<f64>) {
        self.jacobian = Some(jacobian);
    }

    fn observe(&mut self, _dm: &DVector<f64>, _dp: &DVector<f64>) -> Update {
        Update::Fixed
    }

    fn jacobian(&self) -> Option<&DMatrix<f64>> {
        self.jacobian.as_ref()
    }

    fn adapts(&self) -> bool {
        false
    }
}
