//! [`Adaptive`]: the one place that owns an adaptive estimator's J, its
//! [`Guards`] and its ill-conditioning verdict, so that each adaptive
//! estimator is only its [`UpdateRule`].
//!
//! Every observed move goes through the same opening:
//!
//! 1. no J yet (before [`JacobianEstimator::initialize`]): [`Update::NoEstimate`];
//! 2. the guards screen the move: [`Update::SkippedSmallMove`] (too short, or
//!    a non-finite value) or [`Update::RejectedOutlier`] (gross innovation);
//! 3. otherwise the rule updates J and says what it did (usually
//!    [`Update::Updated`]).

use crate::{Guards, JacobianEstimator, Update};
use nalgebra::{DMatrix, DVector};
use uvs_params::{Checked, ParamGuard};

/// How one adaptive estimator learns J from a move that passed the guards.
///
/// One required per-step method ([`update`](Self::update)); rules with state
/// of their own (a covariance) restart it in [`reset`](Self::reset).
pub trait UpdateRule: Send {
    /// The estimator's registry name, e.g. `"broyden"`.
    fn name(&self) -> &str;

    /// Restart the rule's own state for a new starting `jacobian` (called by
    /// [`JacobianEstimator::initialize`] with the J it sets). The default, for
    /// rules without state, does nothing.
    fn reset(&mut self, jacobian: &DMatrix<f64>) {
        let _ = jacobian;
    }

    /// Learn from the move `dm` (counts) that produced `dp` (pixels), which
    /// the guards let through: update `jacobian` in place and return
    /// [`Update::Updated`], or leave it unchanged and return why
    /// ([`Update::RejectedOutlier`] for a rule's own gate,
    /// [`Update::SkippedSmallMove`] when the move cannot be used numerically).
    fn update(
        &mut self,
        jacobian: &mut DMatrix<f64>,
        dm: &DVector<f64>,
        dp: &DVector<f64>,
    ) -> Update;
}

/// An adaptive Jacobian estimator: J, the guards every move must pass, and the
/// rule that learns from the moves that do. See the `adaptive` module documentation.
#[derive(Debug, Clone)]
pub struct Adaptive<R> {
    jacobian: Option<DMatrix<f64>>,
    guards: Guards,
    rule: R,
}

/// An update rule made from a parameter set that also holds the guards (its
/// config table): what [`Adaptive::new`] and `Default` build an estimator from.
pub trait RuleParams: UpdateRule + Sized {
    /// The rule's parameters, the guards among them.
    type Params: ParamGuard;

    /// The rule with the settings of `params` (the guards go to [`Adaptive`]).
    fn from_params(params: &Self::Params) -> Self;

    /// The guards in `params`.
    fn guards(params: &Self::Params) -> &Guards;
}

impl<R: RuleParams> Adaptive<R> {
    /// An estimator from `params` (checked once, by [`ParamGuard::check`]),
    /// empty until initialised.
    pub fn new(params: Checked<R::Params>) -> Self {
        Self::from_rule(R::from_params(&params), R::guards(&params).clone())
    }
}

impl<R: RuleParams> Default for Adaptive<R>
where
    R::Params: ParamGuard<Context = ()> + Default,
{
    /// The estimator with the default parameters (which its tests show are valid).
    fn default() -> Self {
        Self::new(Checked::defaults())
    }
}

impl<R: UpdateRule> Adaptive<R> {
    /// An estimator learning with `rule` behind `guards`, empty until initialised.
    pub fn from_rule(rule: R, guards: Guards) -> Self {
        Self {
            jacobian: None,
            guards,
            rule,
        }
    }

    /// The update rule (e.g. to read its covariance).
    pub fn rule(&self) -> &R {
        &self.rule
    }

    /// The guards every observed move is screened by.
    pub fn guards(&self) -> &Guards {
        &self.guards
    }
}

impl<R: UpdateRule> JacobianEstimator for Adaptive<R> {
    fn name(&self) -> &str {
        self.rule.name()
    }

    fn initialize(&mut self, jacobian: DMatrix<f64>) {
        self.rule.reset(&jacobian);
        self.jacobian = Some(jacobian);
    }

    fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
        let Some(j) = self.jacobian.as_mut() else {
            return Update::NoEstimate;
        };
        if let Some(skip) = self.guards.screen(j, dm, dp) {
            return skip;
        }
        self.rule.update(j, dm, dp)
    }

    fn jacobian(&self) -> Option<&DMatrix<f64>> {
        self.jacobian.as_ref()
    }

    fn ill_conditioned(&self) -> bool {
        self.jacobian
            .as_ref()
            .is_some_and(|j| self.guards.ill_conditioned(j))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rule that counts its calls and adds dp - J dm to J's first column.
    #[derive(Default)]
    struct Counting {
        updates: usize,
        resets: usize,
    }

    impl UpdateRule for Counting {
        fn name(&self) -> &str {
            "counting"
        }

        fn reset(&mut self, _jacobian: &DMatrix<f64>) {
            self.resets += 1;
        }

        fn update(
            &mut self,
            jacobian: &mut DMatrix<f64>,
            dm: &DVector<f64>,
            dp: &DVector<f64>,
        ) -> Update {
            self.updates += 1;
            let innovation = dp - &*jacobian * dm;
            let mut col = jacobian.column_mut(0);
            col += innovation;
            Update::Updated
        }
    }

    fn v(x: &[f64]) -> DVector<f64> {
        DVector::from_column_slice(x)
    }

    #[test]
    fn nothing_is_learnt_before_initialize() {
        let mut est = Adaptive::from_rule(Counting::default(), Guards::default());
        assert_eq!(est.name(), "counting");
        let dm = v(&[30.0, 0.0]);
        assert_eq!(est.observe(&dm, &dm), Update::NoEstimate);
        assert_eq!(est.jacobian(), None);
        assert!(!est.ill_conditioned());
        assert_eq!((est.rule().updates, est.rule().resets), (0, 0));
    }

    #[test]
    fn the_guards_screen_before_the_rule_sees_a_move() {
        let mut est = Adaptive::from_rule(Counting::default(), Guards::default());
        let j = DMatrix::identity(2, 2) * 0.5;
        est.initialize(j.clone());
        assert_eq!(est.rule().resets, 1);
        // Shorter than min_move_counts (2), or not finite: skipped.
        let tiny = v(&[1.0, 0.5]);
        assert_eq!(est.observe(&tiny, &(&j * &tiny)), Update::SkippedSmallMove);
        let dm = v(&[20.0, 0.0]);
        assert_eq!(
            est.observe(&dm, &v(&[f64::NAN, 0.0])),
            Update::SkippedSmallMove
        );
        // Innovation 50 px against 8 + 1 * 10 px: an outlier.
        assert_eq!(est.observe(&dm, &v(&[10.0, 50.0])), Update::RejectedOutlier);
        assert_eq!(est.rule().updates, 0);
        assert_eq!(est.jacobian(), Some(&j));
        // A good move reaches the rule.
        assert_eq!(est.observe(&dm, &v(&[11.0, 1.0])), Update::Updated);
        assert_eq!(est.rule().updates, 1);
        assert_ne!(est.jacobian(), Some(&j));
    }

    #[test]
    fn ill_conditioning_is_judged_by_the_guards() {
        let mut est = Adaptive::from_rule(
            Counting::default(),
            Guards {
                max_condition: 100.0,
                ..Guards::default()
            },
        );
        est.initialize(DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.02]));
        assert!(!est.ill_conditioned());
        est.initialize(DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.005]));
        assert!(est.ill_conditioned());
        assert_eq!(est.rule().resets, 2);
        assert_eq!(est.guards().max_condition, 100.0);
    }
}
