//! The shared [`Adaptive`] wrapper changed how Broyden, RLS and Kalman are
//! put together, not what they compute: a verbatim copy of the estimators as
//! they were before it (each with its own "no J yet / screen" opening) runs
//! beside the new ones on random move sequences, with tiny moves, non-finite
//! values, gross outliers and the Kalman gate, and every J, covariance, update
//! and conditioning verdict must agree to the bit.

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uvs_estimators::ParamGuard;
use uvs_estimators::*;

/// The estimators as they were before the wrapper, copied operation for operation.
mod legacy {
    use nalgebra::{DMatrix, DVector};
    use uvs_estimators::{BroydenParams, KalmanParams, RlsParams, Update};

    pub struct Broyden {
        pub params: BroydenParams,
        pub jacobian: Option<DMatrix<f64>>,
    }

    impl Broyden {
        pub fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
            let Some(j) = self.jacobian.as_mut() else {
                return Update::SkippedSmallMove;
            };
            if let Some(skip) = self.params.guards.screen(j, dm, dp) {
                return skip;
            }
            let innovation = dp - &*j * dm;
            *j += innovation * dm.transpose() * (self.params.step / dm.norm_squared());
            Update::Updated
        }
    }

    fn clamp_spd(p: &DMatrix<f64>, lo: f64, hi: f64) -> DMatrix<f64> {
        let sym = (p + p.transpose()) * 0.5;
        let eig = sym.symmetric_eigen();
        let clamped = eig.eigenvalues.map(|v| v.clamp(lo, hi));
        let v = &eig.eigenvectors;
        let out = v * DMatrix::from_diagonal(&clamped) * v.transpose();
        (&out + out.transpose()) * 0.5
    }

    pub struct Rls {
        pub params: RlsParams,
        pub jacobian: Option<DMatrix<f64>>,
        pub covariance: DMatrix<f64>,
    }

    impl Rls {
        pub fn initialize(&mut self, jacobian: DMatrix<f64>) {
            let k = jacobian.ncols();
            self.covariance = DMatrix::identity(k, k) * self.params.initial_covariance;
            self.jacobian = Some(jacobian);
        }

        pub fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
            let Some(j) = self.jacobian.as_mut() else {
                return Update::SkippedSmallMove;
            };
            if let Some(skip) = self.params.guards.screen(j, dm, dp) {
                return skip;
            }
            let lambda = self.params.forgetting;
            let p = &self.covariance;
            let pd = p * dm;
            let gain = &pd / (lambda + dm.dot(&pd));
            let innovation = dp - &*j * dm;
            *j += &innovation * gain.transpose();
            let updated = (p - &gain * pd.transpose()) / lambda;
            self.covariance = clamp_spd(
                &updated,
                self.params.min_covariance,
                self.params.max_covariance,
            );
            Update::Updated
        }
    }

    pub struct Kalman {
        pub params: KalmanParams,
        pub jacobian: Option<DMatrix<f64>>,
        pub covariance: DMatrix<f64>,
    }

    impl Kalman {
        pub fn initialize(&mut self, jacobian: DMatrix<f64>) {
            let nk = jacobian.len();
            self.covariance = DMatrix::identity(nk, nk) * self.params.initial_variance;
            self.jacobian = Some(jacobian);
        }

        pub fn observe(&mut self, dm: &DVector<f64>, dp: &DVector<f64>) -> Update {
            let Some(j) = self.jacobian.as_mut() else {
                return Update::SkippedSmallMove;
            };
            if let Some(skip) = self.params.guards.screen(j, dm, dp) {
                return skip;
            }
            let (n, k) = j.shape();
            let nk = n * k;
            let p = &self.covariance + DMatrix::identity(nk, nk) * self.params.process_noise;
            let mut h = DMatrix::zeros(n, nk);
            for c in 0..k {
                for r in 0..n {
                    h[(r, c * n + r)] = dm[c];
                }
            }
            let innovation = dp - &*j * dm;
            let s =
                &h * &p * h.transpose() + DMatrix::identity(n, n) * self.params.measurement_noise;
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
            let i_kh = DMatrix::identity(nk, nk) - &gain * &h;
            let updated = &i_kh * p * i_kh.transpose()
                + &gain * gain.transpose() * self.params.measurement_noise;
            self.covariance = clamp_spd(&updated, 1e-15, self.params.max_variance);
            Update::Updated
        }
    }
}

fn bits(m: &DMatrix<f64>) -> Vec<u64> {
    m.iter().map(|v| v.to_bits()).collect()
}

/// A move sequence that visits every branch: ordinary moves, tiny ones,
/// non-finite values, gross outliers, and a drifting J behind them.
fn moves(seed: u64, n: usize, k: usize, count: usize) -> Vec<(DVector<f64>, DVector<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truth = DMatrix::from_fn(n, k, |r, c| {
        (if r == c { 0.6 } else { 0.0 }) + rng.random_range(-0.25..0.25)
    });
    (0..count)
        .map(|_| {
            truth += DMatrix::from_fn(n, k, |_, _| rng.random_range(-0.004..0.004));
            let roll: f64 = rng.random_range(0.0..1.0);
            let scale = if roll < 0.1 { 0.02 } else { 1.0 };
            let dm = DVector::from_fn(k, |_, _| rng.random_range(-60.0..60.0) * scale);
            let mut dp = &truth * &dm + DVector::from_fn(n, |_, _| rng.random_range(-0.3..0.3));
            if (0.1..0.2).contains(&roll) {
                dp += DVector::from_fn(n, |_, _| rng.random_range(-90.0..90.0));
            } else if (0.2..0.23).contains(&roll) {
                dp[0] = f64::NAN;
            } else if (0.23..0.35).contains(&roll) {
                // Moderately off: past the Kalman gate, inside the guards.
                dp += DVector::from_fn(n, |_, _| rng.random_range(-4.0..4.0));
            }
            (dm, dp)
        })
        .collect()
}

fn start(seed: u64, n: usize, k: usize) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    DMatrix::from_fn(n, k, |r, c| {
        (if r == c { 0.5 } else { 0.0 }) + rng.random_range(-0.3..0.3)
    })
}

/// Seeds and shapes: square 3x3 and 4x4, a redundant 3x4.
fn cases() -> impl Iterator<Item = (u64, usize, usize)> {
    (0..6u64).flat_map(|s| [(s, 3, 3), (s, 4, 4), (s, 3, 4)])
}

#[test]
fn broyden_is_bit_identical_to_the_old_implementation() {
    for (seed, n, k) in cases() {
        for step in [1.0, 0.8, 0.3] {
            let params = BroydenParams {
                step,
                ..Default::default()
            };
            let mut new = Broyden::new(params.clone().check(()).expect("valid parameters"));
            let mut old = legacy::Broyden {
                params,
                jacobian: None,
            };
            new.initialize(start(seed, n, k));
            old.jacobian = Some(start(seed, n, k));
            let mut updated = 0;
            for (dm, dp) in moves(seed, n, k, 300) {
                let u = new.observe(&dm, &dp);
                assert_eq!(u, old.observe(&dm, &dp));
                updated += usize::from(u == Update::Updated);
                let (a, b) = (
                    new.jacobian().expect("set"),
                    old.jacobian.as_ref().expect("set"),
                );
                assert_eq!(bits(a), bits(b), "seed {seed} {n}x{k} step {step}");
                assert_eq!(new.ill_conditioned(), old.params.guards.ill_conditioned(b));
            }
            assert!(updated > 100 && updated < 300, "{updated} updates");
        }
    }
}

#[test]
fn rls_is_bit_identical_to_the_old_implementation() {
    for (seed, n, k) in cases() {
        for forgetting in [1.0, 0.8, 0.95] {
            let params = RlsParams {
                forgetting,
                ..Default::default()
            };
            let mut new = Rls::new(params.clone().check(()).expect("valid parameters"));
            let mut old = legacy::Rls {
                params,
                jacobian: None,
                covariance: DMatrix::zeros(0, 0),
            };
            new.initialize(start(seed, n, k));
            old.initialize(start(seed, n, k));
            assert_eq!(bits(new.covariance()), bits(&old.covariance));
            for (dm, dp) in moves(seed, n, k, 300) {
                assert_eq!(new.observe(&dm, &dp), old.observe(&dm, &dp));
                let (a, b) = (
                    new.jacobian().expect("set"),
                    old.jacobian.as_ref().expect("set"),
                );
                assert_eq!(bits(a), bits(b), "seed {seed} {n}x{k}");
                assert_eq!(bits(new.covariance()), bits(&old.covariance));
                assert_eq!(new.ill_conditioned(), old.params.guards.ill_conditioned(b));
            }
        }
    }
}

#[test]
fn kalman_is_bit_identical_to_the_old_implementation() {
    let mut gated = 0;
    for (seed, n, k) in cases() {
        for gate_chi2 in [0.0, 7.8, 30.0] {
            let params = KalmanParams {
                gate_chi2,
                ..Default::default()
            };
            let mut new = Kalman::new(params.clone().check(()).expect("valid parameters"));
            let mut old = legacy::Kalman {
                params,
                jacobian: None,
                covariance: DMatrix::zeros(0, 0),
            };
            new.initialize(start(seed, n, k));
            old.initialize(start(seed, n, k));
            assert_eq!(bits(new.covariance()), bits(&old.covariance));
            for (dm, dp) in moves(seed, n, k, 200) {
                let innovation_outlier = gate_chi2 > 0.0
                    && old
                        .params
                        .guards
                        .screen(old.jacobian.as_ref().expect("set"), &dm, &dp)
                        .is_none();
                let u = old.observe(&dm, &dp);
                gated += usize::from(innovation_outlier && u == Update::RejectedOutlier);
                assert_eq!(new.observe(&dm, &dp), u);
                let (a, b) = (
                    new.jacobian().expect("set"),
                    old.jacobian.as_ref().expect("set"),
                );
                assert_eq!(bits(a), bits(b), "seed {seed} {n}x{k} gate {gate_chi2}");
                assert_eq!(bits(new.covariance()), bits(&old.covariance));
                assert_eq!(new.ill_conditioned(), old.params.guards.ill_conditioned(b));
            }
        }
    }
    assert!(
        gated > 20,
        "the chi-square gate must be exercised ({gated})"
    );
}

#[test]
fn re_initializing_resets_the_rule_state_as_before() {
    let mut new = Rls::default();
    let mut old = legacy::Rls {
        params: RlsParams::default(),
        jacobian: None,
        covariance: DMatrix::zeros(0, 0),
    };
    for round in 0..3u64 {
        new.initialize(start(round, 3, 3));
        old.initialize(start(round, 3, 3));
        for (dm, dp) in moves(round, 3, 3, 50) {
            assert_eq!(new.observe(&dm, &dp), old.observe(&dm, &dp));
        }
        assert_eq!(bits(new.covariance()), bits(&old.covariance));
        assert_eq!(
            bits(new.jacobian().expect("set")),
            bits(old.jacobian.as_ref().expect("set"))
        );
    }
}
