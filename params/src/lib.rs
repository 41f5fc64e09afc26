//! One vocabulary for the parameters of every component (extractors,
//! estimators, laws, tasks, rigs), below the leaf crates so that they can
//! share it without knowing each other.
//!
//! - [`ParamError`] names the parameter by its dotted key. A component names
//!   its own keys (`gain`, `guards.outlier_px`); the table that holds it puts
//!   its own place in front ([`ParamError::within`]), so the user reads
//!   `groups.0.law.gain`, not each crate's guess of where it sits.
//! - [`ParamGuard`] and [`Checked`] follow linfa's `ParamGuard`: parameters
//!   are checked once, when they are loaded, and the constructors of the
//!   components take only [`Checked`] parameters, so no component checks
//!   them again on every step, and a sweep of 10,000 trials fails at load,
//!   not at trial 3,000.

use std::fmt::Debug;
use std::ops::Deref;

/// A parameter value that cannot be used: its dotted key, relative to the
/// table the check was made from, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("key `{key}`: {reason}")]
pub struct ParamError {
    key: String,
    reason: String,
}

impl ParamError {
    /// The value at `key` is wrong for `reason`; an empty key means the
    /// table itself (for example a parameter set that does not fit together).
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// The dotted key, e.g. `rig.render.noise_sigma`.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Why the value cannot be used.
    pub fn reason(&self) -> &str {
        &self.reason
    }

    /// The same error seen from the table that holds this one under `table`:
    /// `gain` becomes `law.gain`, and the table's own error (an empty key)
    /// becomes `law`.
    #[must_use]
    pub fn within(mut self, table: &str) -> Self {
        self.key = match (table.is_empty(), self.key.is_empty()) {
            (true, _) => self.key,
            (false, true) => table.to_string(),
            (false, false) => format!("{table}.{}", self.key),
        };
        self
    }
}

/// Parameters that can check themselves, once, into [`Checked`] parameters.
pub trait ParamGuard: Sized {
    /// What the check needs to know besides the values (for a servo law, the
    /// number of features its weights must cover); `()` if nothing.
    type Context: Copy + PartialEq + Debug;

    /// Check every value; the error names the key, relative to this table.
    fn check_ref(&self, context: Self::Context) -> Result<(), ParamError>;

    /// Check every value and wrap the parameters as checked.
    fn check(self, context: Self::Context) -> Result<Checked<Self>, ParamError> {
        self.check_ref(context)?;
        Ok(Checked {
            params: self,
            context,
        })
    }
}

/// Parameters that passed [`ParamGuard::check`] for the [`context`](Self::context)
/// they carry: the only way to make one is to check.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked<P: ParamGuard> {
    params: P,
    context: P::Context,
}

impl<P: ParamGuard> Checked<P> {
    /// The context the parameters were checked for.
    pub fn context(&self) -> P::Context {
        self.context
    }

    /// The parameters themselves (they stay valid; only checking makes a `Checked` again).
    pub fn into_inner(self) -> P {
        self.params
    }
}

impl<P: ParamGuard> Deref for Checked<P> {
    type Target = P;

    fn deref(&self) -> &P {
        &self.params
    }
}

impl<P: ParamGuard + Default> Checked<P>
where
    P::Context: Default,
{
    /// The defaults, checked. Panics if a component's defaults are invalid,
    /// which each component's tests rule out.
    pub fn defaults() -> Self {
        match P::default().check(P::Context::default()) {
            Ok(checked) => checked,
            Err(e) => panic!(
                "the defaults of {} are invalid: {e}",
                std::any::type_name::<P>()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default, PartialEq)]
    struct Gain(f64);

    impl ParamGuard for Gain {
        type Context = ();
        fn check_ref(&self, (): ()) -> Result<(), ParamError> {
            if self.0 > 0.0 {
                Ok(())
            } else {
                Err(ParamError::new(
                    "gain",
                    format!("must be positive, got {}", self.0),
                ))
            }
        }
    }

    #[test]
    fn within_puts_the_holding_tables_place_in_front() {
        let e = ParamError::new("outlier_px", "must be positive")
            .within("guards")
            .within("estimator")
            .within("groups.0");
        assert_eq!(e.key(), "groups.0.estimator.guards.outlier_px");
        assert_eq!(ParamError::new("", "no weights").within("law").key(), "law");
        assert_eq!(ParamError::new("gain", "x").within("").key(), "gain");
        assert_eq!(
            ParamError::new("gain", "must be positive").to_string(),
            "key `gain`: must be positive"
        );
    }

    #[test]
    fn only_values_that_pass_the_check_become_checked() {
        assert_eq!(Gain(0.5).check(()).map(|c| c.0), Ok(0.5));
        let e = Gain(-1.0)
            .check(())
            .expect_err("a negative gain is refused");
        assert_eq!((e.key(), e.reason()), ("gain", "must be positive, got -1"));
    }

    #[test]
    #[should_panic(expected = "are invalid")]
    fn invalid_defaults_are_a_bug_that_defaults_reports() {
        let _ = Checked::<Gain>::defaults();
    }
}
