//! Every adaptive estimator recovers a constant J from persistently exciting
//! moves, and tracks a slowly drifting J; their invariants hold on random data.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uvs_estimators::ParamGuard;
use uvs_estimators::*;

fn random_matrix(rng: &mut ChaCha8Rng, n: usize, k: usize) -> DMatrix<f64> {
    // A well-conditioned J of the scale seen in the images (px per count).
    DMatrix::from_fn(
        n,
        k,
        |r, c| if r == c { 0.6 } else { 0.0 } + rng.random_range(-0.25..0.25),
    )
}

fn random_move(rng: &mut ChaCha8Rng, k: usize) -> DVector<f64> {
    DVector::from_fn(k, |_, _| rng.random_range(-60.0..60.0))
}

/// Estimators tuned for exact (noise-free) data.
fn exact_estimators() -> Vec<Box<dyn JacobianEstimator>> {
    vec![
        Box::new(Broyden::new(
            BroydenParams {
                step: 1.0,
                ..Default::default()
            }
            .check(())
            .expect("valid parameters"),
        )),
        Box::new(Rls::default()),
        Box::new(Kalman::new(
            KalmanParams {
                measurement_noise: 1e-6,
                initial_variance: 1e-2,
                process_noise: 0.0,
                ..Default::default()
            }
            .check(())
            .expect("valid parameters"),
        )),
    ]
}

fn relative_error(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm()
}

#[test]
fn recover_a_constant_jacobian_3x3_and_4x4() {
    for dim in [3, 4] {
        for mut est in exact_estimators() {
            let mut rng = ChaCha8Rng::seed_from_u64(dim as u64);
            let truth = random_matrix(&mut rng, dim, dim);
            let start = &truth + DMatrix::from_fn(dim, dim, |_, _| rng.random_range(-0.1..0.1));
            est.initialize(start.clone());
            let before = relative_error(est.jacobian().expect("initialised"), &truth);
            for _ in 0..400 {
                let dm = random_move(&mut rng, dim);
                let dp = &truth * &dm;
                est.observe(&dm, &dp);
            }
            let after = relative_error(est.jacobian().expect("initialised"), &truth);
            assert!(
                before > 0.05,
                "{}: the start must be wrong ({before})",
                est.name()
            );
            assert!(
                after < 1e-6,
                "{} {dim}x{dim}: relative error {after:.2e}",
                est.name()
            );
        }
    }
}

#[test]
fn track_a_slowly_drifting_jacobian_better_than_a_fixed_one() {
    for mut est in [
        Box::new(Broyden::default()) as Box<dyn JacobianEstimator>,
        Box::new(Rls::default()),
        Box::new(Kalman::default()),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let j0 = random_matrix(&mut rng, 3, 3);
        let drift = DMatrix::from_fn(3, 3, |_, _| rng.random_range(-1.0..1.0)) * 0.004;
        est.initialize(j0.clone());
        let mut fixed = ThreeProbe::new();
        fixed.initialize(j0.clone());
        let mut truth = j0.clone();
        for _ in 0..150 {
            truth += &drift;
            let dm = random_move(&mut rng, 3);
            // Pixel noise of two detections, ~0.15 px.
            let noise = DVector::from_fn(3, |_, _| rng.random_range(-0.25..0.25));
            let dp = &truth * &dm + noise;
            est.observe(&dm, &dp);
        }
        let tracked = relative_error(est.jacobian().expect("initialised"), &truth);
        let stale = relative_error(fixed.jacobian().expect("initialised"), &truth);
        assert!(stale > 0.3, "the drift must matter ({stale})");
        assert!(
            tracked < 0.1 && tracked < stale / 3.0,
            "{}: tracked error {tracked} vs stale {stale}",
            est.name()
        );
    }
}

#[test]
fn guards_skip_tiny_moves_and_reject_gross_outliers() {
    for mut est in exact_estimators() {
        let j = DMatrix::identity(3, 3) * 0.5;
        est.initialize(j.clone());
        let tiny = DVector::from_vec(vec![0.5, 0.0, 0.0]);
        assert_eq!(
            est.observe(&tiny, &(&j * &tiny)),
            Update::SkippedSmallMove,
            "{}",
            est.name()
        );
        let dm = DVector::from_vec(vec![20.0, 0.0, 0.0]);
        let wild = DVector::from_vec(vec![10.0, 80.0, -60.0]);
        assert_eq!(
            est.observe(&dm, &wild),
            Update::RejectedOutlier,
            "{}",
            est.name()
        );
        assert_eq!(
            est.jacobian(),
            Some(&j),
            "{}: a rejected move must not change J",
            est.name()
        );
        assert!(!est.ill_conditioned());
    }
    let mut b = Broyden::default();
    b.initialize(DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1e-6]));
    assert!(b.ill_conditioned());
}

#[test]
fn rls_covariance_does_not_wind_up_without_excitation() {
    let mut rls = Rls::default();
    rls.initialize(DMatrix::identity(3, 3));
    // Only motor 0 ever moves: the other directions get no information.
    for _ in 0..500 {
        let dm = DVector::from_vec(vec![30.0, 0.0, 0.0]);
        rls.observe(&dm, &dm.clone());
    }
    let eig = rls.covariance().clone().symmetric_eigen().eigenvalues;
    assert!(
        eig.max() <= RlsParams::default().max_covariance * (1.0 + 1e-9),
        "{eig}"
    );
    assert!(eig.min() > 0.0);
}

fn vector(k: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-80.0..80.0f64, k)
}

proptest! {
    #[test]
    fn broyden_with_full_step_satisfies_the_secant_condition(
        j in prop::collection::vec(-1.0..1.0f64, 9), dm in vector(3), dp in prop::collection::vec(-30.0..30.0f64, 3)
    ) {
        let dm = DVector::from_vec(dm);
        prop_assume!(dm.norm() > 3.0);
        let mut b = Broyden::new(BroydenParams { step: 1.0, guards: Guards { outlier_px: f64::MAX, ..Default::default() } }.check(()).expect("valid parameters"));
        b.initialize(DMatrix::from_vec(3, 3, j));
        let dp = DVector::from_vec(dp);
        prop_assert_eq!(b.observe(&dm, &dp), Update::Updated);
        let residual = (b.jacobian().expect("initialised") * &dm - &dp).norm();
        prop_assert!(residual < 1e-9 * (1.0 + dp.norm()), "residual {}", residual);
    }

    #[test]
    fn rls_and_kalman_covariances_stay_symmetric_positive_definite(
        moves in prop::collection::vec((vector(3), prop::collection::vec(-30.0..30.0f64, 3)), 1..30)
    ) {
        let open = Guards { outlier_px: f64::MAX, ..Default::default() };
        let mut rls = Rls::new(RlsParams { guards: open.clone(), ..Default::default() }.check(()).expect("valid parameters"));
        let mut kf = Kalman::new(KalmanParams { guards: open, ..Default::default() }.check(()).expect("valid parameters"));
        rls.initialize(DMatrix::identity(3, 3));
        kf.initialize(DMatrix::identity(3, 3));
        for (dm, dp) in moves {
            let (dm, dp) = (DVector::from_vec(dm), DVector::from_vec(dp));
            rls.observe(&dm, &dp);
            kf.observe(&dm, &dp);
            for p in [rls.covariance(), kf.covariance()] {
                prop_assert!((p - p.transpose()).norm() <= 1e-12 * p.norm().max(1e-300));
                prop_assert!(p.clone().cholesky().is_some(), "not positive definite: {}", p);
            }
        }
    }
}
