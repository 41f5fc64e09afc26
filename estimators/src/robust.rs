//! A robust windowed estimator (after Shademan, Farahmand and Jagersand,
//! "Robust Jacobian estimation for uncalibrated visual servoing", ICRA 2010):
//! J is refitted at every move to the last `window` pairs (dm, dp) by
//! iteratively reweighted least squares, an M-estimator with Tukey's bisquare
//! or Huber's weights, so a few grossly wrong pairs (a mismeasured feature, a
//! slipped motor) are weighted down instead of averaged in.
//!
//! Each pair i of age a_i (0 for the newest) is one row dm_i^T J^T = dp_i^T of
//! the fit; the update minimises
//!
//! ```text
//! sum_i  w_i lambda^a_i ||dp_i - J dm_i||^2  +  prior_weight ||J - J0||_F^2
//! ```
//!
//! where J0 is the probed J (the one
//! [`initialize`](crate::JacobianEstimator::initialize) was
//! given), so the fit is defined with fewer than k pairs and a motor the
//! window never moved keeps its probed column. The ridge term is the same as
//! k virtual probe moves of sqrt(prior_weight) counts, one along each motor,
//! that never age out of the window.
//!
//! **Weights are per pair, not per feature.** A bad pair here is a bad move
//! or a bad detection: a misdetected blob shifts x_L and y_L together, a
//! slipped motor corrupts every feature of that move. One weight per pair
//! keeps or drops the whole row together, all n rows of J share one k-column
//! weighted system (one factorisation per iteration with n right-hand sides
//! instead of n), and the pair's residual norm pools its n features against
//! noise. The scale is 1.4826 * the median absolute residual over all n * W
//! features (MAD about zero, as the residuals of a fit centre there), floored
//! at `min_scale_px`; pair i's standardised residual is its RMS residual per
//! feature over that scale, u_i = ||r_i|| / (scale * sqrt(n)).
//!
//! Robust weights need redundancy: until the window holds 2k pairs the fit is
//! least squares (with forgetting and the prior), since with k or fewer pairs
//! J fits them exactly and there is no residual to judge a pair by.
//!
//! It is an [`UpdateRule`] inside [`Adaptive`], which owns J, applies the
//! [`Guards`] (small and non-finite moves are skipped, gross innovations
//! rejected, before the window sees them) and judges ill-conditioning.
//!
//! Solved with faer: a Householder QR of the weighted (window + k) x k system,
//! or, when its R is numerically singular (only possible with
//! `prior_weight = 0`), the SVD's minimum-norm correction to J0.

use crate::{Adaptive, Guards, RuleParams, Update, UpdateRule};
use faer::Mat;
use faer::linalg::solvers::SolveLstsq;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use uvs_params::{ParamError, ParamGuard};

/// The M-estimator's weight function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "lowercase")]
pub enum Loss {
    /// Tukey's bisquare: w(u) = (1 - (u / c)^2)^2 below `tukey_c`, 0 above
    /// (a pair that far out is ignored, and the newest one is reported as an
    /// outlier).
    Tukey,
    /// Huber: w(u) = 1 below `huber_k`, `huber_k / u` above (down-weighted,
    /// never ignored).
    Huber,
}

/// Parameters of the robust windowed estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct RobustParams {
    /// Pairs (dm, dp) in the sliding window, newest last; at least twice the
    /// number of motors, so robust weights have redundancy to work with.
    pub window: usize,
    /// Weight function: "tukey" (bisquare; rejects gross outliers) or "huber".
    pub loss: Loss,
    /// Tukey's tuning constant c, in robust standard deviations (4.685: 95 %
    /// efficiency on Gaussian noise).
    pub tukey_c: f64,
    /// Huber's tuning constant k, in robust standard deviations (1.345: 95 %
    /// efficiency on Gaussian noise).
    pub huber_k: f64,
    /// Forgetting factor lambda in (0, 1]: a pair of age a (moves since) is
    /// weighted lambda^a, so J can drift.
    pub forgetting: f64,
    /// Reweighting iterations per move, at most.
    pub max_iterations: usize,
    /// The iterations stop when J changes by less than this, relative to its
    /// Frobenius norm.
    pub tolerance: f64,
    /// Floor on the robust scale, pixels: exact data (all residuals zero) are
    /// not divided by zero, and sub-pixel disagreements are never outliers.
    pub min_scale_px: f64,
    /// Ridge weight pulling J to the probed J, counts^2: like one virtual
    /// probe move of sqrt(prior_weight) counts along each motor, never
    /// forgotten. Small, so it only decides what the window does not see; 0
    /// leaves such directions to the SVD's minimum-norm correction (also the
    /// probed J).
    pub prior_weight: f64,
    /// Skip, outlier and conditioning guards, applied before a pair enters
    /// the window.
    pub guards: Guards,
}

impl Default for RobustParams {
    fn default() -> Self {
        Self {
            window: 12,
            loss: Loss::Tukey,
            tukey_c: 4.685,
            huber_k: 1.345,
            forgetting: 0.95,
            max_iterations: 10,
            tolerance: 1e-6,
            // Feature noise of two detections is a few tenths of a pixel.
            min_scale_px: 0.1,
            // A 3-count virtual probe against the window's ~50-count moves: it
            // biases a well-excited fit by ~1e-3 of the probe's error.
            prior_weight: 10.0,
            guards: Guards::default(),
        }
    }
}

impl ParamGuard for RobustParams {
    /// The number of motors: robust weights start at 2 * motors pairs, so
    /// the window must hold at least that many.
    type Context = usize;

    /// Check values the estimator cannot run with; the error names the key.
    fn check_ref(&self, motors: usize) -> Result<(), ParamError> {
        if self.window == 0 {
            return Err(ParamError::new("window", "must be at least 1"));
        }
        if self.max_iterations == 0 {
            return Err(ParamError::new("max_iterations", "must be at least 1"));
        }
        if !(self.forgetting > 0.0 && self.forgetting <= 1.0) {
            return Err(ParamError::new(
                "forgetting",
                format!("must be in (0, 1], got {}", self.forgetting),
            ));
        }
        for (key, v) in [
            ("tukey_c", self.tukey_c),
            ("huber_k", self.huber_k),
            ("tolerance", self.tolerance),
            ("min_scale_px", self.min_scale_px),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ParamError::new(key, format!("must be positive, got {v}")));
            }
        }
        if !(self.prior_weight.is_finite() && self.prior_weight >= 0.0) {
            return Err(ParamError::new(
                "prior_weight",
                format!("must be zero or positive, got {}", self.prior_weight),
            ));
        }
        self.guards.check_ref(()).map_err(|e| e.within("guards"))?;
        if self.window < 2 * motors {
            return Err(ParamError::new(
                "window",
                format!(
                    "must be at least twice the {motors} motors (robust weights need \
                     redundancy), got {}",
                    self.window
                ),
            ));
        }
        Ok(())
    }
}

/// The robust windowed update rule: the window, the prior J0 and the fit (J
/// and the guards are held by [`Adaptive`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RobustRule {
    params: RobustParams,
    prior: DMatrix<f64>,
    /// (dm, dp), oldest first.
    window: VecDeque<(DVector<f64>, DVector<f64>)>,
    weights: Vec<f64>,
}

/// The robust windowed estimator: [`RobustRule`] behind the shared [`Adaptive`] wrapper.
pub type Robust = Adaptive<RobustRule>;

impl RuleParams for RobustRule {
    type Params = RobustParams;

    fn from_params(params: &RobustParams) -> Self {
        RobustRule::new(params.clone())
    }

    fn guards(params: &RobustParams) -> &Guards {
        &params.guards
    }
}

impl Robust {
    /// The robust weight of each pair in the window at the last fit, oldest first.
    pub fn weights(&self) -> &[f64] {
        self.rule().weights()
    }
}

impl RobustRule {
    /// The rule with the settings of `params` (its guards belong to the
    /// [`Adaptive`] wrapper); empty until reset.
    pub fn new(params: RobustParams) -> Self {
        Self {
            params,
            prior: DMatrix::zeros(0, 0),
            window: VecDeque::new(),
            weights: Vec::new(),
        }
    }

    /// The robust weight of each pair in the window at the last fit, oldest
    /// first (1 for every pair while the window is too short to judge).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Robust weights of the window's pairs for the estimate `j`.
    fn robust_weights(&self, j: &DMatrix<f64>) -> Vec<f64> {
        let n = j.nrows();
        if self.window.len() < 2 * j.ncols() {
            return vec![1.0; self.window.len()];
        }
        let residuals: Vec<DVector<f64>> = self.window.iter().map(|(m, p)| p - j * m).collect();
        let mut abs: Vec<f64> = residuals
            .iter()
            .flat_map(|r| r.iter().map(|v| v.abs()))
            .collect();
        abs.sort_unstable_by(f64::total_cmp);
        let mid = abs.len() / 2;
        let median = if abs.len() % 2 == 1 {
            abs[mid]
        } else {
            0.5 * (abs[mid - 1] + abs[mid])
        };
        let scale = (1.4826 * median).max(self.params.min_scale_px) * (n as f64).sqrt();
        residuals
            .iter()
            .map(|r| {
                let u = r.norm() / scale;
                match self.params.loss {
                    Loss::Tukey => {
                        let t = u / self.params.tukey_c;
                        if t < 1.0 { (1.0 - t * t).powi(2) } else { 0.0 }
                    }
                    Loss::Huber => {
                        if u <= self.params.huber_k {
                            1.0
                        } else {
                            self.params.huber_k / u
                        }
                    }
                }
            })
            .collect()
    }

    /// The weighted ridge least-squares J for robust weights `weights`, `None`
    /// if the SVD fails. Solves for the correction D = J - J0, so a direction
    /// no row constrains stays at the prior on either path.
    fn solve(&self, weights: &[f64]) -> Option<DMatrix<f64>> {
        let (n, k) = self.prior.shape();
        let m = self.window.len();
        let ridge = if self.params.prior_weight > 0.0 { k } else { 0 };
        let root_prior = self.params.prior_weight.sqrt();
        let roots: Vec<f64> = weights
            .iter()
            .enumerate()
            .map(|(i, w)| (w * self.params.forgetting.powi((m - 1 - i) as i32)).sqrt())
            .collect();
        let innovations: Vec<DVector<f64>> = self
            .window
            .iter()
            .map(|(dm, dp)| dp - &self.prior * dm)
            .collect();
        let a = Mat::from_fn(m + ridge, k, |r, c| {
            if r < m {
                roots[r] * self.window[r].0[c]
            } else if r - m == c {
                root_prior
            } else {
                0.0
            }
        });
        let b = Mat::from_fn(m + ridge, n, |r, f| {
            if r < m {
                roots[r] * innovations[r][f]
            } else {
                0.0
            }
        });
        // Relative threshold below which a direction counts as unobserved.
        const RANK_TOL: f64 = 1e-10;
        let mut correction = None;
        if m + ridge >= k {
            let qr = a.qr();
            let diag: Vec<f64> = (0..k).map(|i| qr.thin_R()[(i, i)].abs()).collect();
            let max = diag.iter().copied().fold(0.0, f64::max);
            if max > 0.0 && diag.iter().all(|&d| d > RANK_TOL * max) {
                correction = Some(qr.solve_lstsq(&b));
            }
        }
        let x = match correction {
            Some(x) => x,
            None => {
                // Minimum-norm solution: V S^+ U^T b, dropping tiny singular values.
                let svd = a.thin_svd().ok()?;
                let s = svd.S().column_vector();
                let max = (0..s.nrows()).map(|i| s[i]).fold(0.0, f64::max);
                let mut utb = svd.U().transpose() * &b;
                for i in 0..s.nrows() {
                    let inv = if s[i] > RANK_TOL * max {
                        1.0 / s[i]
                    } else {
                        0.0
                    };
                    for f in 0..n {
                        utb[(i, f)] *= inv;
                    }
                }
                svd.V() * utb
            }
        };
        let j = DMatrix::from_fn(n, k, |r, c| self.prior[(r, c)] + x[(c, r)]);
        j.iter().all(|v| v.is_finite()).then_some(j)
    }

    /// IRLS from `start`: the fitted J and the pairs' weights at it.
    fn fit(&self, start: &DMatrix<f64>) -> Option<(DMatrix<f64>, Vec<f64>)> {
        let mut j = start.clone();
        for _ in 0..self.params.max_iterations {
            let next = self.solve(&self.robust_weights(&j))?;
            let change = (&next - &j).norm();
            j = next;
            if change <= self.params.tolerance * j.norm() {
                break;
            }
        }
        let weights = self.robust_weights(&j);
        Some((j, weights))
    }
}

impl UpdateRule for RobustRule {
    fn name(&self) -> &str {
        "robust"
    }

    fn reset(&mut self, jacobian: &DMatrix<f64>) {
        self.prior = jacobian.clone();
        self.window.clear();
        self.weights.clear();
    }

    /// Besides [`Update::Updated`]: [`Update::RejectedOutlier`] when the
    /// newest pair's Tukey weight is 0 (J is left unchanged, but the pair
    /// stays in the window: if J really changed, the pairs after it agree
    /// with it and outvote the old ones), [`Update::SkippedSmallMove`] when
    /// the fit fails numerically.
    fn update(
        &mut self,
        jacobian: &mut DMatrix<f64>,
        dm: &DVector<f64>,
        dp: &DVector<f64>,
    ) -> Update {
        if self.window.len() == self.params.window {
            self.window.pop_front();
        }
        self.window.push_back((dm.clone(), dp.clone()));
        let Some((j, weights)) = self.fit(jacobian) else {
            return Update::SkippedSmallMove;
        };
        let newest = weights.last().copied().unwrap_or(1.0);
        self.weights = weights;
        if newest <= 0.0 {
            return Update::RejectedOutlier;
        }
        *jacobian = j;
        Update::Updated
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{JacobianEstimator, Rls, RlsParams};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_jacobian(rng: &mut ChaCha8Rng, n: usize, k: usize) -> DMatrix<f64> {
        DMatrix::from_fn(
            n,
            k,
            |r, c| if r == c { 0.6 } else { 0.0 } + rng.random_range(-0.25..0.25),
        )
    }

    fn random_move(rng: &mut ChaCha8Rng, k: usize) -> DVector<f64> {
        DVector::from_fn(k, |_, _| rng.random_range(-60.0..60.0))
    }

    /// Standard normal by Box-Muller.
    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        let u: f64 = rng.random_range(f64::EPSILON..1.0);
        let v: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn relative_error(a: &DMatrix<f64>, truth: &DMatrix<f64>) -> f64 {
        (a - truth).norm() / truth.norm()
    }

    /// Guards that let every finite, long enough move through to the rule.
    fn open_guards() -> Guards {
        Guards {
            outlier_px: f64::MAX,
            ..Guards::default()
        }
    }

    /// A random generator seeded `seed`, a true n x k J and the probed J
    /// (the truth off by ~10 %).
    fn problem(seed: u64, n: usize, k: usize) -> (ChaCha8Rng, DMatrix<f64>, DMatrix<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = random_jacobian(&mut rng, n, k);
        let start = &truth + DMatrix::from_fn(n, k, |_, _| rng.random_range(-0.1..0.1));
        (rng, truth, start)
    }

    /// A robust estimator with `params`, checked for up to 4 motors.
    fn robust(params: RobustParams) -> Robust {
        Robust::new(params.check(4).expect("valid parameters"))
    }

    #[test]
    fn recovers_a_known_jacobian_exactly_from_noise_free_moves() {
        let (mut rng, truth, start) = problem(1, 3, 3);
        for (prior_weight, tol) in [(0.0, 1e-9), (RobustParams::default().prior_weight, 1e-3)] {
            let mut est = robust(RobustParams {
                prior_weight,
                ..Default::default()
            });
            est.initialize(start.clone());
            assert!(relative_error(&start, &truth) > 0.05);
            for _ in 0..40 {
                let dm = random_move(&mut rng, 3);
                assert_eq!(est.observe(&dm, &(&truth * &dm)), Update::Updated);
            }
            let err = relative_error(est.jacobian().expect("initialised"), &truth);
            assert!(
                err < tol,
                "prior_weight {prior_weight}: relative error {err:.2e}"
            );
        }
    }

    #[test]
    fn gaussian_noise_leaves_j_close_to_the_truth() {
        for loss in [Loss::Tukey, Loss::Huber] {
            let (mut rng, truth, start) = problem(2, 3, 4);
            let mut est = robust(RobustParams {
                loss,
                ..Default::default()
            });
            est.initialize(start);
            let mut worst: f64 = 0.0;
            for step in 0..200 {
                let dm = random_move(&mut rng, 4);
                let noise = DVector::from_fn(3, |_, _| 0.3 * gaussian(&mut rng));
                est.observe(&dm, &(&truth * &dm + noise));
                if step >= 20 {
                    let err = relative_error(est.jacobian().expect("initialised"), &truth);
                    worst = worst.max(err);
                }
            }
            assert!(worst < 0.03, "{loss:?}: worst relative error {worst:.3}");
        }
    }

    /// A window of 20 noisy pairs of which `outliers` have a gross dp in
    /// place of the true one: (rule ready to fit, the probed start, truth,
    /// which pairs are outliers).
    fn contaminated(
        seed: u64,
        outliers: usize,
    ) -> (RobustRule, DMatrix<f64>, DMatrix<f64>, Vec<bool>) {
        let (mut rng, truth, start) = problem(seed, 3, 3);
        let mut rule = RobustRule::new(RobustParams {
            window: 20,
            ..Default::default()
        });
        rule.reset(&start);
        let mut bad = vec![false; 20];
        while bad.iter().filter(|&&b| b).count() < outliers {
            bad[rng.random_range(0..20)] = true;
        }
        for &is_bad in &bad {
            let dm = random_move(&mut rng, 3);
            let dp = if is_bad {
                // A feature found 40-120 px from where the move put it.
                let dir = DVector::from_fn(3, |_, _| gaussian(&mut rng)).normalize();
                &truth * &dm + dir * rng.random_range(40.0..120.0)
            } else {
                &truth * &dm + DVector::from_fn(3, |_, _| 0.3 * gaussian(&mut rng))
            };
            rule.window.push_back((dm, dp));
        }
        (rule, start, truth, bad)
    }

    #[test]
    fn tukey_withstands_30_and_40_percent_gross_outliers_where_least_squares_does_not() {
        for (outliers, tol) in [(6, 0.02), (8, 0.03)] {
            for seed in 0..20 {
                let (rule, start, truth, bad) = contaminated(seed, outliers);
                let (robust, weights) = rule.fit(&start).expect("fit");
                let plain = rule.solve(&[1.0; 20]).expect("least squares");
                let (r, p) = (
                    relative_error(&robust, &truth),
                    relative_error(&plain, &truth),
                );
                assert!(r < tol, "{outliers}/20, seed {seed}: robust error {r:.4}");
                assert!(
                    p > 0.1,
                    "{outliers}/20, seed {seed}: least squares error {p:.4}"
                );
                for (w, is_bad) in weights.iter().zip(&bad) {
                    assert_eq!(
                        *w == 0.0,
                        *is_bad,
                        "{outliers}/20, seed {seed}: {weights:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_stream_with_every_third_pair_wrong_reports_them_and_keeps_j() {
        let (mut rng, truth, start) = problem(4, 3, 3);
        let mut est = robust(RobustParams {
            guards: open_guards(),
            ..Default::default()
        });
        let mut rls = Rls::new(
            RlsParams {
                guards: open_guards(),
                ..Default::default()
            }
            .check(())
            .expect("valid parameters"),
        );
        est.initialize(start.clone());
        rls.initialize(start);
        for step in 0..120 {
            let dm = random_move(&mut rng, 3);
            let mut dp = &truth * &dm + DVector::from_fn(3, |_, _| 0.3 * gaussian(&mut rng));
            // The first window is clean: robust weights start at 2k pairs.
            let bad = step >= 12 && step % 3 == 0;
            if bad {
                dp += DVector::from_fn(3, |_, _| gaussian(&mut rng)).normalize() * 80.0;
            }
            let before = est.jacobian().expect("initialised").clone();
            let update = est.observe(&dm, &dp);
            rls.observe(&dm, &dp);
            if bad {
                assert_eq!(update, Update::RejectedOutlier, "step {step}");
                assert_eq!(
                    est.jacobian(),
                    Some(&before),
                    "a rejected pair must not move J"
                );
            } else {
                assert_eq!(update, Update::Updated, "step {step}");
            }
        }
        let robust = relative_error(est.jacobian().expect("initialised"), &truth);
        let plain = relative_error(rls.jacobian().expect("initialised"), &truth);
        assert!(robust < 0.02, "robust error {robust:.4}");
        assert!(plain > 0.1, "rls error {plain:.4}");
    }

    #[test]
    fn tracks_a_slowly_drifting_jacobian_with_forgetting() {
        // A long window: without forgetting it averages J over 40 moves of drift.
        let run = |forgetting: f64| {
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let j0 = random_jacobian(&mut rng, 3, 3);
            let drift = DMatrix::from_fn(3, 3, |_, _| rng.random_range(-1.0..1.0)) * 0.004;
            let mut est = robust(RobustParams {
                window: 40,
                forgetting,
                ..Default::default()
            });
            est.initialize(j0.clone());
            let mut truth = j0.clone();
            for _ in 0..150 {
                truth += &drift;
                let dm = random_move(&mut rng, 3);
                let noise = DVector::from_fn(3, |_, _| 0.1 * gaussian(&mut rng));
                est.observe(&dm, &(&truth * &dm + noise));
            }
            let tracked = relative_error(est.jacobian().expect("initialised"), &truth);
            (tracked, relative_error(&j0, &truth))
        };
        let (tracked, stale) = run(0.8);
        let (remembered, _) = run(1.0);
        assert!(stale > 0.3, "the drift must matter ({stale:.3})");
        assert!(
            tracked < 0.03 && tracked < remembered / 2.0,
            "tracked error {tracked:.4} (without forgetting {remembered:.4}, stale {stale:.3})"
        );
    }

    #[test]
    fn a_window_along_one_motor_leaves_the_other_columns_at_the_prior() {
        let (mut rng, truth, start) = problem(6, 3, 3);
        // Ridge (QR) and no ridge (SVD), from one pair to a full window.
        for prior_weight in [RobustParams::default().prior_weight, 0.0] {
            let mut est = robust(RobustParams {
                prior_weight,
                ..Default::default()
            });
            est.initialize(start.clone());
            for step in 0..30 {
                let dm = DVector::from_vec(vec![rng.random_range(20.0..60.0), 0.0, 0.0]);
                let noise = DVector::from_fn(3, |_, _| 0.1 * gaussian(&mut rng));
                assert_eq!(est.observe(&dm, &(&truth * &dm + noise)), Update::Updated);
                let j = est.jacobian().expect("initialised");
                assert!(j.iter().all(|v| v.is_finite()), "step {step}: {j}");
                let unobserved = (j.columns(1, 2) - start.columns(1, 2)).norm();
                assert!(
                    unobserved < 1e-12,
                    "prior_weight {prior_weight}: moved {unobserved:.2e}"
                );
                let seen = (j.column(0) - truth.column(0)).norm() / truth.column(0).norm();
                assert!(
                    seen < 0.02,
                    "prior_weight {prior_weight}, step {step}: {seen:.4}"
                );
            }
        }
    }

    #[test]
    fn guards_apply_before_the_window() {
        let mut est = robust(RobustParams::default());
        let dm = DVector::from_vec(vec![30.0, 0.0, 0.0]);
        assert_eq!(est.observe(&dm, &dm), Update::NoEstimate);
        let j = DMatrix::identity(3, 3) * 0.5;
        est.initialize(j.clone());
        let tiny = DVector::from_vec(vec![0.5, 0.0, 0.0]);
        assert_eq!(est.observe(&tiny, &tiny), Update::SkippedSmallMove);
        let wild = DVector::from_vec(vec![10.0, 80.0, -60.0]);
        assert_eq!(est.observe(&dm, &wild), Update::RejectedOutlier);
        assert!(
            est.weights().is_empty(),
            "screened pairs never enter the window"
        );
        assert_eq!(est.jacobian(), Some(&j));
    }

    #[test]
    fn validation_names_the_bad_key() {
        assert!(RobustParams::default().check(4).is_ok());
        type Spoil = fn(&mut RobustParams);
        let cases: [(Spoil, &str); 8] = [
            (|p| p.window = 5, "window"),
            (|p| p.forgetting = 0.0, "forgetting"),
            (|p| p.tukey_c = -1.0, "tukey_c"),
            (|p| p.huber_k = f64::NAN, "huber_k"),
            (|p| p.min_scale_px = 0.0, "min_scale_px"),
            (|p| p.prior_weight = -1.0, "prior_weight"),
            (|p| p.max_iterations = 0, "max_iterations"),
            (|p| p.guards.outlier_px = -1.0, "guards.outlier_px"),
        ];
        for (spoil, expected) in cases {
            let mut params = RobustParams::default();
            spoil(&mut params);
            let key = params.check_ref(3).err().map(|e| e.key().to_string());
            assert_eq!(key.as_deref(), Some(expected));
        }
    }
}
