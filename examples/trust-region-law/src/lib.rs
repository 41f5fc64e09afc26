//! A servo law as its own crate: a Gauss-Newton step inside a trust region in
//! image space, which grows when the last move did what J predicted and shrinks
//! when it did not. It shows everything a new law needs: a parameter type
//! (serde, defaults, validation) and an implementation of [`ServoLaw`], whose
//! step comes with its [`StepStatus`](uvs_controllers::StepStatus):
//! [`Clamped`](uvs_controllers::StepStatus::Clamped) when the step had to be
//! shrunk into the step bounds, else
//! [`Optimal`](uvs_controllers::StepStatus::Optimal) (a step shortened to the
//! trust region's radius is the law's own step).
//!
//! The crate depends on the library it plugs into (`uvs-experiments`, for
//! the [`Registry`]) and exports [`register`]; the `uvs` binary calls it
//! after `Registry::builtin()` (one line in `experiments/cli/src/plugins.rs`),
//! and a config chooses the law with `law = { kind = "trust-region" }`:
//!
//! ```
//! use uvs_experiments::registry::{Context, Registry};
//! use uvs_experiments::config::Component;
//!
//! let mut registry = Registry::builtin();
//! uvs_law_trust_region::register(&mut registry);
//! assert!(registry.law_kinds().contains(&"trust-region"));
//! // Its parameters are checked when a config names it: defaults filled in...
//! let law = Component { kind: "trust-region".into(), params: toml::Table::new() };
//! let context = Context { features: 3, motors: 3 };
//! let (_, resolved) = registry.law(&law, context).expect("defaults are valid");
//! assert_eq!(resolved["initial_radius_px"].as_float(), Some(80.0));
//! // ...and a value it cannot run with refused, naming the key.
//! let bad: toml::Table = toml::from_str("shrink = 2.0").unwrap();
//! let law = Component { kind: "trust-region".into(), params: bad };
//! let Err(e) = registry.law(&law, context) else { panic!("accepted") };
//! assert_eq!(e.key(), "shrink");
//! ```

use nalgebra::DVector;
use serde::{Deserialize, Serialize};
use uvs_controllers::{LawError, LawStep, ServoInput, ServoLaw, check_shapes};
use uvs_experiments::registry::Registry;
use uvs_params::{Checked, ParamError, ParamGuard};

/// Add the `trust-region` law to `registry`.
pub fn register(registry: &mut Registry) {
    registry.add_law("trust-region", |p: TrustRegionParams, _| {
        Ok(Box::new(TrustRegion::new(p.check(())?)))
    });
}

/// Parameters of the trust-region law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrustRegionParams {
    /// Largest predicted image motion of the first move, pixels.
    pub initial_radius_px: f64,
    /// The radius never shrinks below this, pixels.
    pub min_radius_px: f64,
    /// The radius never grows beyond this, pixels.
    pub max_radius_px: f64,
    /// Grow the radius by this factor after a move that did what J predicted.
    pub expand: f64,
    /// Shrink the radius by this factor after a move that did not.
    pub shrink: f64,
    /// A move "did what J predicted" when the actual error reduction is at
    /// least this fraction of the predicted one; below a quarter of it, it did not.
    pub good_ratio: f64,
}

impl Default for TrustRegionParams {
    fn default() -> Self {
        Self {
            initial_radius_px: 80.0,
            min_radius_px: 2.0,
            max_radius_px: 600.0,
            expand: 2.5,
            shrink: 0.4,
            good_ratio: 0.7,
        }
    }
}

impl ParamGuard for TrustRegionParams {
    type Context = ();

    /// Check values the law cannot run with; the error names the key.
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        if !(self.min_radius_px > 0.0
            && self.min_radius_px <= self.initial_radius_px
            && self.initial_radius_px <= self.max_radius_px)
        {
            return Err(ParamError::new(
                "initial_radius_px",
                "needs 0 < min_radius_px <= initial_radius_px <= max_radius_px",
            ));
        }
        if self.expand.is_nan() || self.expand < 1.0 {
            return Err(ParamError::new(
                "expand",
                format!("must be at least 1, got {}", self.expand),
            ));
        }
        if !(self.shrink > 0.0 && self.shrink < 1.0) {
            return Err(ParamError::new(
                "shrink",
                format!("must be in (0, 1), got {}", self.shrink),
            ));
        }
        if !(self.good_ratio > 0.25 && self.good_ratio <= 1.0) {
            return Err(ParamError::new(
                "good_ratio",
                format!("must be in (0.25, 1], got {}", self.good_ratio),
            ));
        }
        Ok(())
    }
}

/// The trust-region law.
#[derive(Debug, Clone)]
pub struct TrustRegion {
    params: Checked<TrustRegionParams>,
    radius: f64,
    /// The error before the last move and the error J predicted after it.
    last: Option<(DVector<f64>, DVector<f64>)>,
}

impl TrustRegion {
    /// A trust-region law (`params` checked once, by [`ParamGuard::check`]).
    pub fn new(params: Checked<TrustRegionParams>) -> Self {
        Self {
            radius: params.initial_radius_px,
            params,
            last: None,
        }
    }

    /// The current radius, pixels.
    pub fn radius(&self) -> f64 {
        self.radius
    }
}

impl ServoLaw for TrustRegion {
    fn name(&self) -> &str {
        "trust-region"
    }

    fn step(&mut self, input: &ServoInput<'_>) -> Result<LawStep, LawError> {
        check_shapes(input)?;
        let e = input.error;
        // Judge the last move: did the error fall as much as J said it would?
        if let Some((before, predicted)) = self.last.take() {
            let promised = before.norm() - predicted.norm();
            let achieved = before.norm() - e.norm();
            let ratio = if promised > 1e-9 {
                achieved / promised
            } else {
                1.0
            };
            let p = &self.params;
            self.radius = if ratio >= p.good_ratio {
                (self.radius * p.expand).min(p.max_radius_px)
            } else if ratio < 0.25 {
                (self.radius * p.shrink).max(p.min_radius_px)
            } else {
                self.radius
            };
        }
        // Gauss-Newton: the move that removes the whole error, if J is right.
        let full = input
            .jacobian
            .clone()
            .svd(true, true)
            .solve(e, 1e-12)
            .map_err(|_| LawError::SingularJacobian)?;
        let dm = if e.norm() > self.radius {
            full * (self.radius / e.norm())
        } else {
            full
        };
        let step = LawStep::scaled_into(&dm, input.bounds);
        if step.step.iter().any(|v| !v.is_finite()) {
            return Err(LawError::SingularJacobian);
        }
        self.last = Some((e.clone(), e - input.jacobian * &step.step));
        Ok(step)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use uvs_controllers::StepBounds;
    use uvs_controllers::StepStatus;

    #[test]
    fn radius_limits_the_first_step_and_grows_when_j_is_right() {
        let j = DMatrix::from_row_slice(3, 3, &[0.5, 0.1, 0.0, 0.2, 0.4, 0.0, -0.1, 0.0, 0.4]);
        let bounds = StepBounds {
            lower: DVector::from_element(3, -1e4),
            upper: DVector::from_element(3, 1e4),
        };
        let mut law = TrustRegion::new(Checked::defaults());
        let mut e = DVector::from_vec(vec![40.0, -30.0, -280.0]);
        let mut radii = Vec::new();
        for _ in 0..6 {
            let input = ServoInput {
                error: &e,
                features: &e,
                jacobian: &j,
                bounds: &bounds,
                limits: None,
                prediction_error: None,
                error_sigma: None,
            };
            let dm = law.step(&input).expect("invertible J");
            assert_eq!(dm.status, StepStatus::Optimal, "wide bounds never clamp");
            let moved = &j * dm.step;
            assert!(
                moved.norm() <= law.radius() + 1e-9,
                "step larger than the radius"
            );
            e -= moved; // the world is exactly J
            radii.push(law.radius());
        }
        assert!(
            radii.windows(2).all(|w| w[1] >= w[0]),
            "a right J only grows the radius: {radii:?}"
        );
        assert!(e.norm() < 1e-6, "converged: {e}");
    }

    #[test]
    fn radius_shrinks_when_j_is_wrong_and_bad_params_are_refused() {
        let j = DMatrix::identity(3, 3);
        let bounds = StepBounds {
            lower: DVector::from_element(3, -1e4),
            upper: DVector::from_element(3, 1e4),
        };
        let mut law = TrustRegion::new(Checked::defaults());
        let e = DVector::from_vec(vec![100.0, 0.0, 0.0]);
        fn input<'a>(
            e: &'a DVector<f64>,
            j: &'a DMatrix<f64>,
            bounds: &'a StepBounds,
        ) -> ServoInput<'a> {
            ServoInput {
                error: e,
                features: e,
                jacobian: j,
                bounds,
                limits: None,
                prediction_error: None,
                error_sigma: None,
            }
        }
        let first = law.step(&input(&e, &j, &bounds)).expect("step");
        assert_eq!(first.status, StepStatus::Optimal);
        // The world moved the other way: the error grew.
        let worse = DVector::from_vec(vec![150.0, 0.0, 0.0]);
        law.step(&input(&worse, &j, &bounds)).expect("step");
        assert!(law.radius() < TrustRegionParams::default().initial_radius_px);
        // Bounds tighter than the radius's step: shrunk into them, and reported.
        let tight = StepBounds {
            lower: DVector::from_element(3, -5.0),
            upper: DVector::from_element(3, 5.0),
        };
        let clamped = law.step(&input(&worse, &j, &tight)).expect("step");
        assert_eq!(clamped.status, StepStatus::Clamped);
        assert!(tight.contains(&clamped.step));
        let bad = TrustRegionParams {
            shrink: 1.5,
            ..Default::default()
        };
        assert_eq!(
            bad.check(()).map(|_| ()).map_err(|e| e.key().to_string()),
            Err("shrink".to_string())
        );
    }
}
