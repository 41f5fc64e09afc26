//! Constrained-step QP law: the largest safe step, in one move.
//!
//! minimise ||W^(1/2) (J dm - g e)||^2 + lambda ||dm||^2 over dm subject to
//!
//! - the step bounds, `bounds.lower <= dm <= bounds.upper`;
//! - the image limits (when given), `limits.lower <= p + J dm <= limits.upper`;
//! - no collision: until the hand is aligned over the target
//!   (`|e_i| <= align_tolerance_px` for every align component) its predicted
//!   height `h` above the target stays `clearance_px` above it; once aligned
//!   it may descend to `-overshoot_px` but no lower. The motion J predicts
//!   is only as good as J: with `eps` the relative error of its last
//!   prediction (measured by the servo loop, [`ServoInput::prediction_error`];
//!   `prior_prediction_error` before one is measured), a descent from `h0`
//!   to `h` that also crosses the align error `a` may end `eps (h0 - h + a)`
//!   lower than predicted, so the law asks `h - eps (h0 - h + a) >= margin`,
//!   i.e. `h >= (margin + eps (h0 + a)) / (1 + eps)`; plus `noise_sigmas`
//!   standard deviations of the measured height when the vision gives one
//!   ([`ServoInput::error_sigma`]).
//!   An accurate J lands on the target in one move; a wrong one (a knocked
//!   camera) comes down in steps that shrink with it, from above, like the
//!   paper's descend-half law (which is `eps = 1`).
//!
//! With g = 1 the law takes the whole step the constraints allow: align and come
//! down to the clearance height in one move, descend onto the target in the
//! next.
//!
//! The QP (k = 3 or 4 variables) is first solved by a primal active-set
//! method from dm = 0 (feasible unless the hand already breaks an image or
//! collision constraint): a few exact KKT solves, kept only when they end at
//! a proven optimum, which is unique (P is positive definite), so it is the
//! step Clarabel would give. Measured side by side (`step` bench, 2 cores):
//! 5.8 us a 4-motor step with the collision constraint active, against 62 us
//! with Clarabel on every step ([`QpParams::active_set_first`] off).
//! Otherwise the QP is solved with Clarabel, then "polished": a
//! few primal active-set iterations started from Clarabel's answer and the
//! constraints it found active, each an exact KKT solve, kept only if they end
//! at a point that is feasible with multipliers >= 0 (provably the optimum).
//! That makes the step exact to rounding, including along directions only
//! lambda decides (a 4-motor arm seen through 3 features): there Clarabel alone
//! was off by up to 3.6 counts in the oracle test, the polished step by < 1e-8.
//!
//! If the constraints cannot all be met, or Clarabel gives no answer, the step
//! falls back (see [`QpFallback`]): the law returns a step, not an error, so
//! the servo loop can go on. The step's [`StepStatus`] says which:
//! [`StepStatus::Optimal`] for the QP's optimum (whatever constraints, step
//! bounds included, are active in it), [`StepStatus::Relaxed`] for the relaxed
//! QP's optimum, [`StepStatus::Fallback`] for the shrunk DLS step;
//! [`QpLaw::last_status`] gives the details ([`QpStatus`]).

use crate::dls::{dls_step, normal_equations, validate_weights};
use crate::{LawError, LawStep, ServoInput, ServoLaw, StepStatus, check_shapes};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use uvs_params::{Checked, ParamError, ParamGuard};

/// Parameters of the constrained-step QP law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct QpParams {
    /// Fraction of the error the step aims to remove (1: the whole step the constraints allow).
    pub gain: f64,
    /// Regularisation lambda on ||dm||^2, px^2/count^2 (J^T J's entries are ~0.1): tiny, it only
    /// makes the step unique (the shortest one) where J does not decide it.
    pub regularization: f64,
    /// Per-feature weights W (all >= 0); empty means all 1.
    pub weights: Vec<f64>,
    /// Keep the hand above the target until it is aligned over it (the collision constraint).
    pub avoid_collision: bool,
    /// Index of the vertical feature, pointing up (p = (x_L, x_R, y_L): 2).
    pub vertical_component: usize,
    /// Indices of the features that agree when the hand is over the target (x_L, x_R: 0, 1).
    pub align_components: Vec<usize>,
    /// The hand is aligned when every align component's |error| is at most this, pixels.
    pub align_tolerance_px: f64,
    /// Until aligned, the predicted hand stays this far above the target, pixels; it absorbs
    /// the error of the estimated J in the descent.
    pub clearance_px: f64,
    /// Once aligned, the predicted hand may go at most this far below the target, pixels.
    pub overshoot_px: f64,
    /// The relative error of J's predicted image motion assumed until the
    /// servo loop has measured one (after the first servo move): it sets how
    /// far short of the target height the first descent stays.
    pub prior_prediction_error: f64,
    /// The predicted hand also stays this many standard deviations of the
    /// measured vertical error ([`ServoInput::error_sigma`], when the vision
    /// gives one) above the floor, so that noise does not land it below.
    pub noise_sigmas: f64,
    /// Damping of the fallback damped least-squares step, px^2/count^2 (see [`QpFallback`]).
    pub fallback_damping: f64,
    /// Refine Clarabel's answer to the exact optimum with active-set iterations (kept only
    /// if the result checks out); costs ~5 us a step.
    pub polish: bool,
    /// First solve the QP by the active-set method from dm = 0 (a few exact
    /// KKT solves, as the polish does), and call Clarabel only when dm = 0
    /// is infeasible or that method does not end at a proven optimum: the
    /// same step (the optimum is unique), in a fraction of the time (`step`
    /// bench). Off: Clarabel solves every step.
    pub active_set_first: bool,
    /// Keep one Clarabel solver and update its data in place between steps, rather than
    /// building one per step: same answers, ~11 us (a sixth) less per Clarabel step (`step` bench).
    pub reuse_solver: bool,
}

impl Default for QpParams {
    fn default() -> Self {
        Self {
            gain: 1.0,
            regularization: 1e-6,
            weights: Vec::new(),
            avoid_collision: true,
            vertical_component: 2,
            align_components: vec![0, 1],
            align_tolerance_px: 2.0,
            clearance_px: 10.0,
            overshoot_px: 0.0,
            prior_prediction_error: 0.25,
            noise_sigmas: 2.0,
            fallback_damping: 1e-3,
            polish: true,
            active_set_first: true,
            reuse_solver: true,
        }
    }
}

impl ParamGuard for QpParams {
    /// The number of features the law's per-feature parameters must cover.
    type Context = usize;

    /// Check values the law cannot run with for `features` features; the error names the key.
    fn check_ref(&self, features: usize) -> Result<(), ParamError> {
        let nonneg = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(ParamError::new(
                    key,
                    format!("must be a finite number >= 0, got {v}"),
                ))
            }
        };
        if !(self.gain > 0.0 && self.gain <= 1.0) {
            return Err(ParamError::new(
                "gain",
                format!("must be in (0, 1], got {}", self.gain),
            ));
        }
        nonneg("regularization", self.regularization)?;
        nonneg("align_tolerance_px", self.align_tolerance_px)?;
        nonneg("clearance_px", self.clearance_px)?;
        nonneg("overshoot_px", self.overshoot_px)?;
        nonneg("prior_prediction_error", self.prior_prediction_error)?;
        nonneg("noise_sigmas", self.noise_sigmas)?;
        if !(self.fallback_damping.is_finite() && self.fallback_damping > 0.0) {
            return Err(ParamError::new(
                "fallback_damping",
                format!("must be a finite number > 0, got {}", self.fallback_damping),
            ));
        }
        validate_weights(&self.weights, features)?;
        if self.avoid_collision && self.vertical_component >= features {
            return Err(ParamError::new(
                "vertical_component",
                format!(
                    "index {} is out of range for {features} features",
                    self.vertical_component
                ),
            ));
        }
        if let Some(i) = self.align_components.iter().find(|&&i| i >= features) {
            return Err(ParamError::new(
                "align_components",
                format!("index {i} is out of range for {features} features"),
            ));
        }
        Ok(())
    }
}

/// The step returned when the QP has no answer.
#[derive(Debug, Clone, PartialEq)]
pub enum QpFallback {
    /// The optimum of the relaxed QP, in which each image or collision constraint that the
    /// hand already breaks (at dm = 0) need only not get worse. Always feasible (dm = 0 is),
    /// as the law requires bounds that contain 0.
    Relaxed,
    /// The damped least-squares step (damping `fallback_damping`) scaled into the bounds and
    /// shrunk by `scale` (0: no move) until it keeps to the relaxed constraints.
    ShrunkDls {
        /// The factor the bounded step was shrunk by, in [0, 1].
        scale: f64,
    },
}

/// How the last step of a [`QpLaw`] was found.
#[derive(Debug, Clone, PartialEq)]
pub enum QpStatus {
    /// No step yet, or the last call returned an error.
    NoStep,
    /// The step is the QP's optimum.
    Solved {
        /// Clarabel reached only its reduced accuracy (`AlmostSolved`).
        almost: bool,
        /// Polishing replaced Clarabel's answer with the exact optimum.
        polished: bool,
    },
    /// The step is the QP's optimum, found by the active-set method from
    /// dm = 0 and proven by its optimality conditions; Clarabel was not
    /// needed ([`QpParams::active_set_first`]).
    ActiveSet,
    /// The constraints contradict each other for this step (e.g. the hand is below the
    /// clearance height and the bounds do not let it climb back in one move).
    Infeasible {
        /// The step taken instead.
        fallback: QpFallback,
    },
    /// Clarabel stopped without an answer.
    SolverFailed {
        /// Clarabel's status or error.
        reason: String,
        /// The step taken instead.
        fallback: QpFallback,
    },
}

impl QpStatus {
    /// Whether the last step is the QP's optimum.
    pub fn is_optimal(&self) -> bool {
        matches!(self, Self::Solved { .. } | Self::ActiveSet)
    }

    /// The shared status of the step this describes: [`StepStatus::Optimal`]
    /// when solved (also `almost`), [`StepStatus::Relaxed`] for the
    /// [`QpFallback::Relaxed`] step, [`StepStatus::Fallback`] for the
    /// [`QpFallback::ShrunkDls`] step (infeasible or solver failed); `None` for
    /// [`QpStatus::NoStep`].
    pub fn step_status(&self) -> Option<StepStatus> {
        match self {
            Self::NoStep => None,
            Self::Solved { .. } | Self::ActiveSet => Some(StepStatus::Optimal),
            Self::Infeasible { fallback } | Self::SolverFailed { fallback, .. } => {
                Some(match fallback {
                    QpFallback::Relaxed => StepStatus::Relaxed,
                    QpFallback::ShrunkDls { .. } => StepStatus::Fallback,
                })
            }
        }
    }
}

/// One step's QP: min 1/2 x'Px + q'x s.t. Ax <= b. Rows of A: `k` upper and `k`
/// lower step bounds, then (with limits) `n` upper and `n` lower image limits,
/// then (with collision avoidance) the vertical constraint.
#[derive(Debug, Clone)]
struct Problem {
    p: DMatrix<f64>,
    q: DVector<f64>,
    a: DMatrix<f64>,
    b: DVector<f64>,
    /// Rows 0..`boxed` are the step bounds.
    boxed: usize,
}

/// The lowest predicted height above the target (pixels, along the
/// vertical feature) a step may aim for: the margin (clearance before the
/// hand is aligned, minus the overshoot after) plus what J's relative
/// prediction error `eps` could take off a step that comes down from `h0`
/// and crosses the align error `a`: `(margin + eps (h0 + a)) / (1 + eps)`.
fn height_floor(params: &QpParams, input: &ServoInput<'_>, aligned: bool) -> f64 {
    let margin = if aligned {
        -params.overshoot_px
    } else {
        params.clearance_px
    };
    let eps = input
        .prediction_error
        .filter(|e| e.is_finite())
        .unwrap_or(params.prior_prediction_error)
        .clamp(0.0, MAX_PREDICTION_ERROR);
    let h0 = (-input.error[params.vertical_component]).max(0.0);
    // The step also crosses the align error, and a J turned by a knock
    // turns some of that sideways motion into height.
    let across = params
        .align_components
        .iter()
        .map(|&i| input.error[i] * input.error[i])
        .sum::<f64>()
        .sqrt();
    // The measured height itself is only as good as the vision: keep
    // `noise_sigmas` of its standard deviation more. Not capped by the
    // task's tolerance: where that is tight for the noise, the hand waits
    // above it and the task averages captures, whose smaller sigma lets it
    // come down the rest of the way.
    let noise = params.noise_sigmas
        * input
            .error_sigma
            .map_or(0.0, |s| s[params.vertical_component])
            .max(0.0);
    (margin + eps * (h0 + across)) / (1.0 + eps) + noise
}

/// Beyond this relative prediction error J says nothing about the motion;
/// at 1 the floor is the paper's descend-half.
const MAX_PREDICTION_ERROR: f64 = 1.0;

impl Problem {
    fn new(params: &QpParams, input: &ServoInput<'_>, aligned: bool) -> Self {
        let (j, e, f) = (input.jacobian, input.error, input.features);
        let (n, k) = j.shape();
        let (p, q) = normal_equations(
            j,
            &params.weights,
            params.regularization,
            &(e * params.gain),
        );
        let rows = 2 * k
            + if input.limits.is_some() { 2 * n } else { 0 }
            + usize::from(params.avoid_collision);
        let mut a = DMatrix::zeros(rows, k);
        let mut b = DVector::zeros(rows);
        for i in 0..k {
            a[(i, i)] = 1.0;
            b[i] = input.bounds.upper[i];
            a[(k + i, i)] = -1.0;
            b[k + i] = -input.bounds.lower[i];
        }
        let mut r = 2 * k;
        if let Some(lim) = input.limits {
            a.view_mut((r, 0), (n, k)).copy_from(j);
            b.rows_mut(r, n).copy_from(&(&lim.upper - f));
            a.view_mut((r + n, 0), (n, k)).copy_from(&(-j));
            b.rows_mut(r + n, n).copy_from(&(f - &lim.lower));
            r += 2 * n;
        }
        if params.avoid_collision {
            // h = (p + J dm - target)[v] = J[v] dm - e[v] >= floor
            //   <=>  -J[v] dm <= -(e[v] + floor).
            let v = params.vertical_component;
            a.row_mut(r).copy_from(&(-j.row(v)));
            b[r] = -(e[v] + height_floor(params, input, aligned));
        }
        Self {
            p,
            q: -q,
            a,
            b,
            boxed: 2 * k,
        }
    }

    /// The same problem with every image or collision constraint broken at dm = 0
    /// loosened to "no worse than now".
    fn relaxed(&self) -> Self {
        let mut out = self.clone();
        for bi in out.b.iter_mut().skip(self.boxed) {
            *bi = bi.max(0.0);
        }
        out
    }

    /// Largest violation of A x <= b, scaled per row by the size of its terms.
    fn violation(&self, x: &DVector<f64>) -> f64 {
        let ax = &self.a * x;
        (0..self.b.len())
            .map(|i| {
                let scale = 1.0 + self.b[i].abs() + self.a.row(i).abs().dot(&x.abs().transpose());
                (ax[i] - self.b[i]) / scale
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// Clarabel's answer.
struct Answer {
    status: SolverStatus,
    x: DVector<f64>,
    z: DVector<f64>,
    s: DVector<f64>,
}

/// The upper triangle of a dense square matrix, column by column (CSC order).
fn upper_triangle(p: &DMatrix<f64>) -> Vec<f64> {
    let k = p.ncols();
    (0..k)
        .flat_map(|c| (0..=c).map(move |r| p[(r, c)]))
        .collect()
}

/// Dense CSC patterns: every entry is stored, so data updates keep the pattern
/// whatever zeros J holds (`CscMatrix::from` would drop them).
fn dense_csc(rows: usize, cols: usize, nzval: Vec<f64>) -> CscMatrix<f64> {
    let colptr = (0..=cols).map(|c| c * rows).collect();
    let rowval = (0..cols).flat_map(|_| 0..rows).collect();
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

fn upper_csc(k: usize, nzval: Vec<f64>) -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(k + 1);
    let mut rowval = Vec::with_capacity(k * (k + 1) / 2);
    colptr.push(0);
    for c in 0..k {
        rowval.extend(0..=c);
        colptr.push(rowval.len());
    }
    CscMatrix::new(k, k, colptr, rowval, nzval)
}

fn settings() -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        // Off so that the data can be updated in place with a fixed pattern.
        presolve_enable: false,
        input_sparse_dropzeros: false,
        ..DefaultSettings::default()
    }
}

/// A solver kept between steps, for problems of one shape.
struct Cached {
    shape: (usize, usize),
    solver: DefaultSolver<f64>,
}

/// Solve `problem`, updating `cache`'s solver in place when it has the same
/// shape (and `reuse`), else building a new one (kept in `cache` if `reuse`).
/// Measured (`step` bench, 2 cores, Clarabel on every step): a step with an
/// updated solver takes 43 us (3 motors) / 62 us (4), with a new one 54 / 73
/// us, so reusing is the default.
fn solve(cache: &mut Option<Cached>, reuse: bool, problem: &Problem) -> Result<Answer, String> {
    let (m, k) = problem.a.shape();
    let p_nz = upper_triangle(&problem.p);
    let a_nz = problem.a.as_slice().to_vec(); // nalgebra is column-major: CSC order
    let q = problem.q.as_slice().to_vec();
    let b = problem.b.as_slice().to_vec();
    let mut updated = false;
    if reuse && let Some(c) = cache.as_mut().filter(|c| c.shape == (m, k)) {
        let s = &mut c.solver;
        updated = s.update_P(&p_nz).is_ok()
            && s.update_q(&q).is_ok()
            && s.update_A(&a_nz).is_ok()
            && s.update_b(&b).is_ok();
    }
    if !updated {
        let solver = DefaultSolver::new(
            &upper_csc(k, p_nz),
            &q,
            &dense_csc(m, k, a_nz),
            &b,
            &[NonnegativeConeT(m)],
            settings(),
        )
        .map_err(|e| e.to_string())?;
        *cache = Some(Cached {
            shape: (m, k),
            solver,
        });
    }
    let c = cache
        .as_mut()
        .ok_or_else(|| "no solver was built".to_string())?;
    c.solver.solve();
    let sol = &c.solver.solution;
    let answer = Answer {
        status: sol.status,
        x: DVector::from_column_slice(&sol.x),
        z: DVector::from_column_slice(&sol.z),
        s: DVector::from_column_slice(&sol.s),
    };
    if !reuse {
        *cache = None;
    }
    Ok(answer)
}

/// The equality-constrained step from `x` on the working set: p and the
/// multipliers of min 1/2 (x+p)'P(x+p) + q'(x+p) s.t. a_i (x+p) = b_i, i in `working`.
fn eqp_step(
    problem: &Problem,
    x: &DVector<f64>,
    working: &[usize],
) -> Option<(DVector<f64>, DVector<f64>)> {
    let k = x.len();
    let size = k + working.len();
    let mut kkt = DMatrix::zeros(size, size);
    let mut rhs = DVector::zeros(size);
    kkt.view_mut((0, 0), (k, k)).copy_from(&problem.p);
    rhs.rows_mut(0, k)
        .copy_from(&(-(&problem.p * x + &problem.q)));
    for (r, &i) in working.iter().enumerate() {
        for c in 0..k {
            kkt[(k + r, c)] = problem.a[(i, c)];
            kkt[(c, k + r)] = problem.a[(i, c)];
        }
        // Land exactly on the working constraints: Clarabel's x is only near them.
        rhs[k + r] = problem.b[i] - problem.a.row(i).dot(&x.transpose());
    }
    let lu = kkt.full_piv_lu();
    if !lu.is_invertible() {
        return None;
    }
    let sol = lu.solve(&rhs).filter(|s| s.iter().all(|v| v.is_finite()))?;
    Some((
        sol.rows(0, k).into_owned(),
        sol.rows(k, working.len()).into_owned(),
    ))
}

/// Polish Clarabel's answer to the exact optimum: [`active_set`] started at
/// Clarabel's x with the constraints it found active (multiplier above
/// slack). Usually one or two KKT solves.
fn polish(problem: &Problem, answer: &Answer) -> Option<DVector<f64>> {
    let m = problem.a.nrows();
    let working: Vec<usize> = (0..m).filter(|&i| answer.z[i] > answer.s[i]).collect();
    active_set(problem, answer.x.clone(), working)
}

/// The QP solved by [`active_set`] from dm = 0, when that is feasible (the
/// step bounds contain 0, so it is unless the hand already breaks an image
/// or collision constraint).
fn from_rest(problem: &Problem) -> Option<DVector<f64>> {
    if !problem.b.iter().all(|&b| b >= 0.0) {
        return None;
    }
    active_set(problem, DVector::zeros(problem.a.ncols()), Vec::new())
}

/// A primal active-set method from the feasible `x` with the constraints
/// `working` taken as active. `None` unless it ends at a point that is
/// feasible with multipliers >= 0, i.e. provably the optimum (P is positive
/// definite, so the optimum is unique and this is it).
fn active_set(
    problem: &Problem,
    mut x: DVector<f64>,
    mut working: Vec<usize>,
) -> Option<DVector<f64>> {
    let (m, k) = problem.a.shape();
    if working.len() > k || eqp_step(problem, &x, &working).is_none() {
        working.clear();
    }
    for _ in 0..4 * m + 8 {
        let (p, mu) = eqp_step(problem, &x, &working)?;
        // Ratio test: the first constraint outside the working set that p would break.
        let ap = &problem.a * &p;
        let ax = &problem.a * &x;
        let mut alpha = 1.0;
        let mut blocking = None;
        for i in (0..m).filter(|i| !working.contains(i)) {
            if ap[i] > 1e-14 * (1.0 + problem.a.row(i).abs().dot(&p.abs().transpose())) {
                let room = ((problem.b[i] - ax[i]) / ap[i]).max(0.0);
                if room < alpha {
                    alpha = room;
                    blocking = Some(i);
                }
            }
        }
        x += &p * alpha;
        if let Some(i) = blocking {
            working.push(i);
            continue;
        }
        // Full step: x minimises over the working set; mu are its multipliers.
        let tol = 1e-9 * (1.0 + problem.q.amax() + problem.p.amax() * x.amax());
        match mu.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)) {
            Some((r, &most)) if most < -tol => {
                working.remove(r);
            }
            _ => return (problem.violation(&x) <= 1e-9).then_some(x),
        }
    }
    None
}

/// The fallback of last resort: the DLS step scaled into the bounds, then shrunk
/// until it keeps to `relaxed` (whose non-box rows all hold at dm = 0).
fn shrunk_dls(params: &QpParams, input: &ServoInput<'_>, relaxed: &Problem) -> (DVector<f64>, f64) {
    let k = input.jacobian.ncols();
    let Some(dm) = dls_step(
        input.jacobian,
        &params.weights,
        params.fallback_damping,
        &(input.error * params.gain),
    ) else {
        return (DVector::zeros(k), 0.0);
    };
    let dm = input.bounds.scale_into(&dm);
    let ad = &relaxed.a * &dm;
    let mut scale: f64 = 1.0;
    for i in relaxed.boxed..relaxed.b.len() {
        if ad[i] > relaxed.b[i] {
            scale = scale.min(relaxed.b[i].max(0.0) / ad[i]);
        }
    }
    let scale = scale.clamp(0.0, 1.0);
    (dm * scale, scale)
}

/// The constrained-step QP law.
pub struct QpLaw {
    params: Checked<QpParams>,
    cache: Option<Cached>,
    status: QpStatus,
    aligned: Option<bool>,
}

impl std::fmt::Debug for QpLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QpLaw")
            .field("params", &self.params)
            .field("status", &self.status)
            .field("aligned", &self.aligned)
            .finish_non_exhaustive()
    }
}

impl Default for QpLaw {
    fn default() -> Self {
        Self::new(crate::paper_defaults())
    }
}

impl QpLaw {
    /// A QP law with `params`, checked once (by [`ParamGuard::check`]).
    pub fn new(params: Checked<QpParams>) -> Self {
        Self {
            params,
            cache: None,
            status: QpStatus::NoStep,
            aligned: None,
        }
    }

    /// The law's parameters.
    pub fn params(&self) -> &QpParams {
        &self.params
    }

    /// How the last step was found (or why it fell back).
    pub fn last_status(&self) -> &QpStatus {
        &self.status
    }

    /// Whether the hand counted as aligned over the target in the last step (so the
    /// vertical constraint let it descend to the target); `None` before any step.
    pub fn last_aligned(&self) -> Option<bool> {
        self.aligned
    }

    /// Reject inputs the QP cannot be built from.
    fn check(&self, input: &ServoInput<'_>) -> Result<(), LawError> {
        check_shapes(input)?;
        let n = input.error.len();
        crate::check_features(self.params.context(), input)?;
        if input.features.len() != n {
            return Err(LawError::InvalidInput(format!(
                "{} features for {n} error components",
                input.features.len()
            )));
        }
        if let Some(lim) = input.limits
            && (lim.lower.len() != n || lim.upper.len() != n)
        {
            return Err(LawError::InvalidInput(format!(
                "image limits have {} and {} components for {n} features",
                lim.lower.len(),
                lim.upper.len()
            )));
        }
        let finite = |v: &DVector<f64>| v.iter().all(|x| x.is_finite());
        if !(finite(input.error)
            && finite(input.features)
            && input.jacobian.iter().all(|x| x.is_finite())
            && finite(&input.bounds.lower)
            && finite(&input.bounds.upper)
            && input
                .limits
                .is_none_or(|l| finite(&l.lower) && finite(&l.upper)))
        {
            return Err(LawError::InvalidInput(
                "error, features, J, bounds and limits must be finite".into(),
            ));
        }
        let b = input.bounds;
        if let Some(i) = (0..b.lower.len()).find(|&i| !(b.lower[i] <= 0.0 && 0.0 <= b.upper[i])) {
            return Err(LawError::InvalidInput(format!(
                "bounds of motor {i} are [{}, {}]: they must contain 0",
                b.lower[i], b.upper[i]
            )));
        }
        Ok(())
    }

    /// The optimum of `problem`, or why there is none.
    fn optimum(&mut self, problem: &Problem) -> Result<(DVector<f64>, QpStatus), NoOptimum> {
        if self.params.active_set_first
            && let Some(x) = from_rest(problem)
        {
            return Ok((x, QpStatus::ActiveSet));
        }
        let answer =
            solve(&mut self.cache, self.params.reuse_solver, problem).map_err(NoOptimum::Failed)?;
        let almost = match answer.status {
            SolverStatus::Solved => false,
            SolverStatus::AlmostSolved => true,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                return Err(NoOptimum::Infeasible);
            }
            other => return Err(NoOptimum::Failed(format!("{other:?}"))),
        };
        if answer.x.iter().any(|v| !v.is_finite()) {
            return Err(NoOptimum::Failed("non-finite solution".into()));
        }
        let polished = if self.params.polish {
            polish(problem, &answer)
        } else {
            None
        };
        let status = QpStatus::Solved {
            almost,
            polished: polished.is_some(),
        };
        Ok((polished.unwrap_or(answer.x), status))
    }

    fn step_checked(&mut self, input: &ServoInput<'_>) -> (DVector<f64>, QpStatus) {
        let e = input.error;
        let aligned = self
            .params
            .align_components
            .iter()
            .all(|&i| e[i].abs() <= self.params.align_tolerance_px);
        self.aligned = Some(aligned);
        let problem = Problem::new(&self.params, input, aligned);
        let why = match self.optimum(&problem) {
            Ok(found) => return found,
            Err(why) => why,
        };
        let relaxed = problem.relaxed();
        // A numerical failure would likely recur on the relaxed problem: skip it.
        if why == NoOptimum::Infeasible
            && let Ok((dm, _)) = self.optimum(&relaxed)
        {
            let fallback = QpFallback::Relaxed;
            return (dm, QpStatus::Infeasible { fallback });
        }
        let (dm, scale) = shrunk_dls(&self.params, input, &relaxed);
        let fallback = QpFallback::ShrunkDls { scale };
        let status = match why {
            NoOptimum::Failed(reason) => QpStatus::SolverFailed { reason, fallback },
            NoOptimum::Infeasible => QpStatus::Infeasible { fallback },
        };
        (dm, status)
    }
}

/// Why a solve gave no optimum.
#[derive(Debug, PartialEq)]
enum NoOptimum {
    Infeasible,
    Failed(String),
}

impl ServoLaw for QpLaw {
    fn name(&self) -> &str {
        "qp"
    }

    /// The status is [`QpStatus::step_status`] of [`QpLaw::last_status`]; the
    /// final clip into the bounds only removes rounding and is not reported
    /// as [`StepStatus::Clamped`].
    fn step(&mut self, input: &ServoInput<'_>) -> Result<LawStep, LawError> {
        self.status = QpStatus::NoStep;
        self.aligned = None;
        self.check(input)?;
        let (dm, status) = self.step_checked(input);
        // `step_checked` always finds some step: never `NoStep` here.
        let step_status = status.step_status().unwrap_or(StepStatus::Fallback);
        self.status = status;
        // An interior-point answer may overshoot a bound by rounding.
        Ok(LawStep {
            step: dm.zip_zip_map(&input.bounds.lower, &input.bounds.upper, |d, lo, hi| {
                d.clamp(lo, hi)
            }),
            status: step_status,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PAPER_FEATURES;
    use crate::{Decoupled, FeatureLimits, StepBounds};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// One constraint row a . dm <= b.
    type Row = (DVector<f64>, f64);

    /// The QP written out again, independently of `Problem`: objective
    /// 1/2 x'Px + q'x and groups of mutually exclusive rows (a motor's upper and
    /// lower bound cannot both be active, nor a feature's two limits).
    struct Independent {
        p: DMatrix<f64>,
        q: DVector<f64>,
        groups: Vec<Vec<Row>>,
    }

    fn independent(params: &QpParams, input: &ServoInput<'_>) -> Independent {
        let (j, e, f) = (input.jacobian, input.error, input.features);
        let (n, k) = j.shape();
        let w = DMatrix::from_diagonal(&DVector::from_fn(n, |i, _| {
            params.weights.get(i).copied().unwrap_or(1.0)
        }));
        let p = j.transpose() * &w * j + DMatrix::identity(k, k) * params.regularization;
        let q = -(j.transpose() * &w * (e * params.gain));
        let unit = |i: usize, s: f64| DVector::from_fn(k, |r, _| if r == i { s } else { 0.0 });
        let mut groups: Vec<Vec<Row>> = (0..k)
            .map(|i| {
                vec![
                    (unit(i, 1.0), input.bounds.upper[i]),
                    (unit(i, -1.0), -input.bounds.lower[i]),
                ]
            })
            .collect();
        if let Some(lim) = input.limits {
            for r in 0..n {
                let jr = j.row(r).transpose();
                groups.push(vec![
                    (jr.clone(), lim.upper[r] - f[r]),
                    (-jr, f[r] - lim.lower[r]),
                ]);
            }
        }
        if params.avoid_collision {
            let v = params.vertical_component;
            let target = f + e;
            let aligned = params
                .align_components
                .iter()
                .all(|&i| (target[i] - f[i]).abs() <= params.align_tolerance_px);
            let floor = target[v] + height_floor(params, input, aligned);
            // f[v] + J[v] dm >= floor.
            groups.push(vec![(-j.row(v).transpose(), f[v] - floor)]);
        }
        Independent { p, q, groups }
    }

    fn feasible(rows: &[&Row], x: &DVector<f64>) -> bool {
        rows.iter()
            .all(|(a, b)| a.dot(x) <= b + 1e-9 * (1.0 + b.abs() + a.abs().dot(&x.abs())))
    }

    /// Brute force over active sets: for each choice of at most one row per group
    /// (at most k rows), solve the KKT system with those rows as equalities; keep
    /// the feasible points with multipliers >= 0, lowest objective first.
    /// `None`: no such point, i.e. infeasible. Also returns how many rows are active.
    fn brute_force(qp: &Independent) -> Option<(DVector<f64>, usize)> {
        let all: Vec<&Row> = qp.groups.iter().flatten().collect();
        let mut best: Option<(f64, DVector<f64>, usize)> = None;
        let mut chosen: Vec<&Row> = Vec::new();
        fn recurse<'a>(
            qp: &'a Independent,
            all: &[&Row],
            g: usize,
            chosen: &mut Vec<&'a Row>,
            best: &mut Option<(f64, DVector<f64>, usize)>,
        ) {
            let k = qp.p.ncols();
            if g == qp.groups.len() {
                let s = chosen.len();
                let mut kkt = DMatrix::zeros(k + s, k + s);
                let mut rhs = DVector::zeros(k + s);
                kkt.view_mut((0, 0), (k, k)).copy_from(&qp.p);
                rhs.rows_mut(0, k).copy_from(&(-&qp.q));
                for (r, (a, b)) in chosen.iter().enumerate() {
                    kkt.view_mut((k + r, 0), (1, k)).copy_from(&a.transpose());
                    kkt.view_mut((0, k + r), (k, 1)).copy_from(a);
                    rhs[k + r] = *b;
                }
                let lu = kkt.full_piv_lu();
                if !lu.is_invertible() {
                    return;
                }
                let Some(sol) = lu.solve(&rhs) else { return };
                let x = sol.rows(0, k).into_owned();
                let scale = 1.0 + qp.q.amax() + qp.p.amax() * x.amax();
                if sol.rows(k, s).iter().all(|&mu| mu >= -1e-9 * scale) && feasible(all, &x) {
                    let obj = 0.5 * x.dot(&(&qp.p * &x)) + qp.q.dot(&x);
                    if best.as_ref().is_none_or(|(o, _, _)| obj < *o) {
                        *best = Some((obj, x, s));
                    }
                }
                return;
            }
            recurse(qp, all, g + 1, chosen, best);
            if chosen.len() < k {
                for row in &qp.groups[g] {
                    chosen.push(row);
                    recurse(qp, all, g + 1, chosen, best);
                    chosen.pop();
                }
            }
        }
        recurse(qp, &all, 0, &mut chosen, &mut best);
        best.map(|(_, x, s)| (x, s))
    }

    fn random_j(rng: &mut ChaCha8Rng, n: usize, k: usize) -> DMatrix<f64> {
        loop {
            let j = DMatrix::from_fn(n, k, |_, _| rng.random_range(-0.5..0.5));
            let sv = j.clone().svd(false, false).singular_values;
            let (lo, hi) = (sv.min(), sv.max());
            if lo > 0.05 && lo / hi > 0.25 {
                return j;
            }
        }
    }

    struct Case {
        j: DMatrix<f64>,
        e: DVector<f64>,
        f: DVector<f64>,
        bounds: StepBounds,
        limits: Option<FeatureLimits>,
        prediction_error: Option<f64>,
    }

    impl Case {
        fn input(&self) -> ServoInput<'_> {
            ServoInput {
                error: &self.e,
                features: &self.f,
                jacobian: &self.j,
                bounds: &self.bounds,
                limits: self.limits.as_ref(),
                prediction_error: self.prediction_error,
                error_sigma: None,
            }
        }
    }

    fn random_case(
        rng: &mut ChaCha8Rng,
        params: &QpParams,
        n: usize,
        k: usize,
        with_limits: bool,
    ) -> Case {
        let j = random_j(rng, n, k);
        let e = DVector::from_fn(n, |i, _| {
            if params.align_components.contains(&i) && rng.random_bool(0.3) {
                let t = params.align_tolerance_px;
                rng.random_range(-t..=t)
            } else if i == params.vertical_component {
                rng.random_range(-300.0..40.0)
            } else {
                rng.random_range(-150.0..150.0)
            }
        });
        let f = DVector::from_fn(n, |_, _| rng.random_range(100.0..540.0));
        let bounds = StepBounds {
            lower: DVector::from_fn(k, |_, _| rng.random_range(-400.0..-5.0)),
            upper: DVector::from_fn(k, |_, _| rng.random_range(5.0..400.0)),
        };
        let limits = with_limits.then(|| FeatureLimits {
            lower: DVector::from_element(n, 20.0),
            upper: DVector::from_element(n, 620.0),
        });
        // None (the prior), an exact J, or one that was off.
        let prediction_error = match rng.random_range(0..3) {
            0 => None,
            1 => Some(0.0),
            _ => Some(rng.random_range(0.0..0.6)),
        };
        Case {
            j,
            e,
            f,
            bounds,
            limits,
            prediction_error,
        }
    }

    /// Rows broken at dm = 0 must be no more broken after the step.
    fn no_worse(qp: &Independent, dm: &DVector<f64>) -> bool {
        qp.groups.iter().skip(dm.len()).flatten().all(|(a, b)| {
            let after = a.dot(dm) - b;
            after <= (-b).max(0.0) + 1e-9 * (1.0 + b.abs() + a.abs().dot(&dm.abs()))
        })
    }

    #[test]
    fn oracle_matches_closed_form_and_active_set_enumeration() {
        let mut rng = ChaCha8Rng::seed_from_u64(20_261_213);
        let (mut unconstrained, mut constrained, mut infeasible, mut polished) = (0, 0, 0, 0);
        let mut by_active_set = 0;
        let mut max_dev: f64 = 0.0;
        // Unpolished Clarabel answers, per (k, n): for the record, not asserted.
        let mut raw_max = std::collections::BTreeMap::new();
        for &(k, n) in &[(3, 3), (3, 4), (4, 3), (4, 4)] {
            for variant in 0..2 {
                let params = if variant == 0 {
                    QpParams::default()
                } else {
                    QpParams {
                        gain: 0.8,
                        regularization: 1e-4,
                        weights: (0..n).map(|i| 0.5 + 0.5 * i as f64).collect(),
                        align_tolerance_px: 5.0,
                        clearance_px: 25.0,
                        overshoot_px: 2.0,
                        ..QpParams::default()
                    }
                };
                let mut reused = QpLaw::new(params.clone().check(n).expect("valid parameters"));
                // Clarabel on every step, with a new and with a kept solver.
                let mut rebuilt = QpLaw::new(
                    QpParams {
                        reuse_solver: false,
                        active_set_first: false,
                        ..params.clone()
                    }
                    .check(n)
                    .expect("valid parameters"),
                );
                let mut clarabel = QpLaw::new(
                    QpParams {
                        active_set_first: false,
                        ..params.clone()
                    }
                    .check(n)
                    .expect("valid parameters"),
                );
                let mut raw = QpLaw::new(
                    QpParams {
                        polish: false,
                        active_set_first: false,
                        ..params.clone()
                    }
                    .check(n)
                    .expect("valid parameters"),
                );
                for _ in 0..150 {
                    let case = random_case(&mut rng, &params, n, k, variant == 0);
                    let input = case.input();
                    let qp = independent(&params, &input);
                    let oracle = brute_force(&qp);
                    for law in [&mut reused, &mut rebuilt, &mut clarabel, &mut raw] {
                        let LawStep { step: dm, status } = law.step(&input).expect("valid input");
                        assert_eq!(law.last_status().step_status(), Some(status));
                        assert!(case.bounds.contains(&dm));
                        match &oracle {
                            Some((x, _)) => {
                                assert!(
                                    law.last_status().is_optimal(),
                                    "feasible problem, status {:?}",
                                    law.last_status()
                                );
                                assert_eq!(status, StepStatus::Optimal);
                                let dev = (&dm - x).amax();
                                if law.params().polish {
                                    max_dev = max_dev.max(dev);
                                    if matches!(
                                        law.last_status(),
                                        QpStatus::Solved { polished: true, .. }
                                            | QpStatus::ActiveSet
                                    ) {
                                        polished += 1;
                                    }
                                    if matches!(law.last_status(), QpStatus::ActiveSet) {
                                        by_active_set += 1;
                                    }
                                } else {
                                    let shape = raw_max.entry((k, n)).or_insert(0.0_f64);
                                    *shape = shape.max((dev * 1e3).round() / 1e3);
                                }
                            }
                            None => {
                                assert!(
                                    matches!(law.last_status(), QpStatus::Infeasible { .. }),
                                    "infeasible problem, status {:?}",
                                    law.last_status()
                                );
                                assert_ne!(status, StepStatus::Optimal);
                                assert!(no_worse(&qp, &dm));
                            }
                        }
                    }
                    match &oracle {
                        Some((x, 0)) => {
                            unconstrained += 1;
                            // No active constraint: the closed form.
                            let w = DMatrix::from_diagonal(&DVector::from_fn(n, |i, _| {
                                params.weights.get(i).copied().unwrap_or(1.0)
                            }));
                            let m = case.j.transpose() * &w * &case.j
                                + DMatrix::identity(k, k) * params.regularization;
                            let rhs = case.j.transpose() * &w * (&case.e * params.gain);
                            let closed = m.cholesky().expect("positive definite").solve(&rhs);
                            assert!((&closed - x).amax() < 1e-9 * (1.0 + closed.amax()));
                        }
                        Some(_) => constrained += 1,
                        None => infeasible += 1,
                    }
                }
            }
        }
        eprintln!(
            "oracle: {unconstrained} unconstrained, {constrained} constrained, {infeasible} \
             infeasible; polished {polished} of {}, {by_active_set} by the active set from rest; \
             max |dm - oracle| = {max_dev:.3e} counts; unpolished Clarabel, max per (k, n): \
             {raw_max:?}",
            3 * (unconstrained + constrained)
        );
        assert!(
            // A descent onto the target always meets the height floor, so
            // unconstrained steps are the climbs (and the 1 in 3 exact Js).
            unconstrained >= 30 && constrained >= 300,
            "both kinds must be exercised"
        );
        assert_eq!(
            polished,
            3 * (unconstrained + constrained),
            "every optimum polished"
        );
        // dm = 0 is feasible wherever the hand is not already below the
        // floor or outside the image limits: most of the random cases.
        assert!(
            2 * by_active_set >= unconstrained + constrained,
            "the active set from rest solved only {by_active_set}"
        );
        assert!(max_dev < 1e-6, "max deviation {max_dev:e}");
    }

    fn j3() -> DMatrix<f64> {
        DMatrix::from_row_slice(
            3,
            3,
            &[0.3, -0.05, 0.02, 0.28, 0.06, -0.01, 0.01, 0.02, -0.31],
        )
    }

    fn wide(k: usize) -> StepBounds {
        StepBounds {
            lower: DVector::from_element(k, -1e4),
            upper: DVector::from_element(k, 1e4),
        }
    }

    fn image() -> FeatureLimits {
        FeatureLimits {
            lower: DVector::from_element(3, 20.0),
            upper: DVector::from_element(3, 620.0),
        }
    }

    fn closed_form(j: &DMatrix<f64>, e: &DVector<f64>) -> DVector<f64> {
        let m = j.transpose() * j + DMatrix::identity(j.ncols(), j.ncols()) * 1e-6;
        m.cholesky()
            .expect("positive definite")
            .solve(&(j.transpose() * e))
    }

    #[test]
    fn the_hand_stays_above_the_target_until_aligned() {
        let j = j3();
        let f = DVector::from_vec(vec![300.0, 280.0, 400.0]);
        let e = DVector::from_vec(vec![60.0, 50.0, -200.0]); // target y = 200, not aligned
        let target = &f + &e;
        // The unconstrained step comes down to the target's height while still beside it.
        let free = &f + &j * closed_form(&j, &e);
        assert!(free[2] < target[2] + 1.0 && (free[0] - f[0]).abs() > 50.0);
        let mut law = QpLaw::default();
        // J's last prediction was exact.
        let input = ServoInput {
            error: &e,
            features: &f,
            jacobian: &j,
            bounds: &wide(3),
            limits: Some(&image()),
            prediction_error: Some(0.0),
            error_sigma: None,
        };
        let LawStep { step: dm, status } = law.step(&input).expect("a step");
        assert_eq!(law.last_aligned(), Some(false));
        assert!(law.last_status().is_optimal(), "{:?}", law.last_status());
        assert_eq!(status, StepStatus::Optimal);
        let predicted = &f + &j * &dm;
        // Held at the clearance height, and aligned in the same move.
        assert!(
            (predicted[2] - (target[2] + 10.0)).abs() < 1e-6,
            "{predicted}"
        );
        assert!((predicted[0] - target[0]).abs() < 0.01 && (predicted[1] - target[1]).abs() < 0.01);
        // Once aligned, the next step descends onto the target, and no further.
        let f2 = predicted.map(|v| v.round());
        let e2 = &target - &f2;
        let dm2 = law
            .step(&ServoInput {
                error: &e2,
                features: &f2,
                ..input
            })
            .expect("a step")
            .step;
        assert_eq!(law.last_aligned(), Some(true));
        let p2 = &f2 + &j * dm2;
        assert!((&p2 - &target).amax() < 0.01, "{p2} vs {target}");
        // A J whose last prediction was 50 % off stays higher: of the 200 px
        // descent and the 78 px across it may get half wrong,
        // (10 + 0.5 x (200 + 78.1)) / 1.5 px above.
        let unsure = ServoInput {
            prediction_error: Some(0.5),
            error_sigma: None,
            ..input
        };
        let dm = law.step(&unsure).expect("a step").step;
        let h = (&f + &j * &dm)[2] - target[2];
        let across = 60f64.hypot(50.0);
        assert!(
            (h - (10.0 + 0.5 * (200.0 + across)) / 1.5).abs() < 1e-6,
            "{h}"
        );
        // Before any measured prediction the prior (0.25) stands in.
        let dm = law
            .step(&ServoInput {
                prediction_error: None,
                error_sigma: None,
                ..input
            })
            .expect("a step")
            .step;
        let h = (&f + &j * &dm)[2] - target[2];
        assert!(
            (h - (10.0 + 0.25 * (200.0 + across)) / 1.25).abs() < 1e-6,
            "{h}"
        );
    }

    #[test]
    fn the_predicted_features_stay_inside_the_image_limits() {
        let j = j3();
        let f = DVector::from_vec(vec![590.0, 570.0, 300.0]);
        let e = DVector::from_vec(vec![45.0, 25.0, -100.0]); // target x_L = 635, past the limit
        let limits = image();
        let free = &f + &j * closed_form(&j, &e);
        assert!(free[0] > limits.upper[0] + 10.0);
        let mut law = QpLaw::default();
        let dm = law
            .step(&ServoInput {
                error: &e,
                features: &f,
                jacobian: &j,
                bounds: &wide(3),
                limits: Some(&limits),
                prediction_error: None,
                error_sigma: None,
            })
            .expect("a step")
            .step;
        assert!(law.last_status().is_optimal());
        let predicted = &f + &j * &dm;
        for i in 0..3 {
            assert!(
                predicted[i] >= limits.lower[i] - 1e-6 && predicted[i] <= limits.upper[i] + 1e-6
            );
        }
        assert!(
            (predicted[0] - limits.upper[0]).abs() < 1e-6,
            "x_L held at the limit: {predicted}"
        );
        assert!(
            predicted[2] >= f[2] + e[2] + 10.0 - 1e-6,
            "and above the target"
        );
    }

    #[test]
    fn an_infeasible_step_is_reported_and_falls_back_within_bounds() {
        let j = j3();
        // 5 px above the target (clearance 10) and beside it: the hand must climb 5 px,
        // but +-5 counts give at most ~1.7 px.
        let f = DVector::from_vec(vec![300.0, 280.0, 205.0]);
        let e = DVector::from_vec(vec![60.0, 50.0, -5.0]);
        let bounds = StepBounds {
            lower: DVector::from_element(3, -5.0),
            upper: DVector::from_element(3, 5.0),
        };
        // And image limits that contradict the clearance whatever the bounds.
        let low_ceiling = FeatureLimits {
            lower: DVector::from_element(3, 20.0),
            upper: DVector::from_vec(vec![620.0, 620.0, 208.0]),
        };
        for (bounds, limits) in [(&bounds, image()), (&wide(3), low_ceiling)] {
            let mut law = QpLaw::default();
            let LawStep { step: dm, status } = law
                .step(&ServoInput {
                    error: &e,
                    features: &f,
                    jacobian: &j,
                    bounds,
                    limits: Some(&limits),
                    prediction_error: None,
                    error_sigma: None,
                })
                .expect("a fallback, not an error");
            assert_eq!(
                law.last_status(),
                &QpStatus::Infeasible {
                    fallback: QpFallback::Relaxed
                }
            );
            assert_eq!(status, StepStatus::Relaxed);
            assert!(bounds.contains(&dm));
            let predicted = &f + &j * &dm;
            assert!(
                predicted[2] >= f[2] - 1e-6,
                "no lower than now: {predicted}"
            );
            assert!(predicted[2] <= limits.upper[2] + 1e-6);
            assert!((&f + &e - &predicted).rows(0, 2).norm() < e.rows(0, 2).norm() - 1.0);
        }
    }

    #[test]
    fn every_qp_status_maps_onto_the_shared_step_status() {
        let shrunk = QpFallback::ShrunkDls { scale: 0.5 };
        for (qp, step) in [
            (QpStatus::NoStep, None),
            (
                QpStatus::Solved {
                    almost: false,
                    polished: true,
                },
                Some(StepStatus::Optimal),
            ),
            (
                QpStatus::Solved {
                    almost: true,
                    polished: false,
                },
                Some(StepStatus::Optimal),
            ),
            (
                QpStatus::Infeasible {
                    fallback: QpFallback::Relaxed,
                },
                Some(StepStatus::Relaxed),
            ),
            (
                QpStatus::Infeasible {
                    fallback: shrunk.clone(),
                },
                Some(StepStatus::Fallback),
            ),
            (
                QpStatus::SolverFailed {
                    reason: "MaxIterations".into(),
                    fallback: shrunk,
                },
                Some(StepStatus::Fallback),
            ),
        ] {
            assert_eq!(qp.step_status(), step, "{qp:?}");
        }
    }

    #[test]
    fn the_last_resort_shrinks_the_dls_step_onto_the_constraints() {
        let j = j3();
        // 5 px above the clearance height: the DLS step would descend 15 px.
        let f = DVector::from_vec(vec![300.0, 280.0, 215.0]);
        let e = DVector::from_vec(vec![60.0, 50.0, -15.0]);
        let params = QpParams::default();
        let input = ServoInput {
            error: &e,
            features: &f,
            jacobian: &j,
            bounds: &wide(3),
            limits: Some(&image()),
            prediction_error: Some(0.0),
            error_sigma: None,
        };
        let problem = Problem::new(&params, &input, false).relaxed();
        let (dm, scale) = shrunk_dls(&params, &input, &problem);
        // The damped step descends a little less than 15 px: scale just above 1/3.
        assert!(scale > 1.0 / 3.0 && scale < 0.34, "scale {scale}");
        assert!(problem.violation(&dm) <= 1e-12);
        assert!(((&f + &j * &dm)[2] - 210.0).abs() < 1e-9);
        // Already below the clearance height: the relaxed constraint forbids any
        // descent, and the DLS step descends, so it shrinks to nothing.
        let stuck = ServoInput {
            error: &DVector::from_vec(vec![60.0, 50.0, -5.0]),
            features: &DVector::from_vec(vec![300.0, 280.0, 205.0]),
            ..input
        };
        let problem = Problem::new(&params, &stuck, false).relaxed();
        let (dm, scale) = shrunk_dls(&params, &stuck, &problem);
        assert_eq!((dm.norm(), scale), (0.0, 0.0));
    }

    #[test]
    fn unusable_input_is_an_error_not_a_panic() {
        let j = j3();
        let e = DVector::from_vec(vec![60.0, 50.0, -100.0]);
        let f = DVector::from_vec(vec![300.0, 280.0, 300.0]);
        let contradictory = StepBounds {
            lower: DVector::from_vec(vec![-5.0, 10.0, -5.0]),
            upper: DVector::from_vec(vec![5.0, -10.0, 5.0]),
        };
        let mut bad_j = j.clone();
        bad_j[(1, 1)] = f64::NAN;
        let short = DVector::from_vec(vec![1.0, 2.0]);
        let mut law = QpLaw::default();
        for (jac, bounds, feats) in [
            (&j, &contradictory, &f),
            (&bad_j, &wide(3), &f),
            (&j, &wide(3), &short),
        ] {
            let r = law.step(&ServoInput {
                error: &e,
                features: feats,
                jacobian: jac,
                bounds,
                limits: None,
                prediction_error: None,
                error_sigma: None,
            });
            assert!(matches!(r, Err(LawError::InvalidInput(_))), "{r:?}");
            assert_eq!(law.last_status(), &QpStatus::NoStep);
        }
        let bad = QpParams {
            vertical_component: 3,
            ..QpParams::default()
        };
        assert_eq!(
            bad.check(PAPER_FEATURES)
                .map(|_| ())
                .map_err(|e| e.key().to_string()),
            Err("vertical_component".into())
        );
        let mut wide_law = QpLaw::new(QpParams::default().check(4).expect("valid for 4"));
        let r = wide_law.step(&ServoInput {
            error: &e,
            features: &f,
            jacobian: &j,
            bounds: &wide(3),
            limits: None,
            prediction_error: None,
            error_sigma: None,
        });
        assert_eq!(r, Err(LawError::FeatureCount { checked: 4, got: 3 }));
    }

    #[test]
    fn a_reused_solver_follows_changes_of_shape() {
        // Alternating with and without limits (and 3 or 4 motors) changes the
        // problem's shape; the kept solver must be rebuilt, not misused.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let params = QpParams {
            active_set_first: false,
            ..QpParams::default()
        };
        let mut kept = QpLaw::new(
            params
                .clone()
                .check(PAPER_FEATURES)
                .expect("valid parameters"),
        );
        for i in 0..24 {
            let k = 3 + i % 2;
            let case = random_case(&mut rng, &params, 3, k, i % 3 == 0);
            let dm = kept.step(&case.input()).expect("a step").step;
            let fresh = QpLaw::new(
                QpParams {
                    reuse_solver: false,
                    ..params.clone()
                }
                .check(PAPER_FEATURES)
                .expect("valid parameters"),
            )
            .step(&case.input())
            .expect("a step")
            .step;
            assert!((&dm - &fresh).amax() < 1e-7, "{dm} vs {fresh}");
        }
    }

    /// Moves to bring the hand within 1 px of the target on a linear rig whose
    /// true Jacobian is `truth`, with the law seeing `estimate`; also whether the
    /// hand ever went below the target's height while not over it.
    fn approach(
        law: &mut dyn ServoLaw,
        truth: &DMatrix<f64>,
        estimate: &DMatrix<f64>,
    ) -> (usize, bool) {
        let target = DVector::from_vec(vec![330.0, 300.0, 150.0]);
        let mut f = DVector::from_vec(vec![250.0, 230.0, 400.0]);
        let mut collided = false;
        let mut prediction_error = None;
        for moves in 0..30 {
            let e = &target - &f;
            if e.norm() < 1.0 {
                return (moves, collided);
            }
            let dm = law
                .step(&ServoInput {
                    error: &e,
                    features: &f,
                    jacobian: estimate,
                    bounds: &wide(3),
                    limits: Some(&image()),
                    prediction_error,
                    error_sigma: None,
                })
                .expect("a step")
                .step
                .map(f64::round);
            let (moved, predicted) = (truth * &dm, estimate * &dm);
            if predicted.norm() > 0.0 {
                prediction_error = Some((&moved - &predicted).norm() / predicted.norm());
            }
            f += moved;
            let beside = (f[0] - target[0]).abs().max((f[1] - target[1]).abs()) > 2.0;
            collided |= beside && f[2] < target[2];
        }
        (30, collided)
    }

    #[test]
    fn the_qp_law_arrives_in_far_fewer_moves_than_the_halving_law() {
        let truth = j3();
        let (qp, qp_collided) = approach(&mut QpLaw::default(), &truth, &truth);
        let (halving, _) = approach(&mut Decoupled::default(), &truth, &truth);
        assert!(
            qp <= 3 && !qp_collided,
            "qp: {qp} moves, collided {qp_collided}"
        );
        assert!(halving >= 7, "decoupled: {halving} moves");
        // With a 3 % error in the estimate the clearance still keeps the hand above.
        let estimate = truth.map_with_location(|r, c, v| {
            v * (1.0 + 0.03 * if (r + c) % 2 == 0 { 1.0 } else { -1.0 })
        });
        let (moves, collided) = approach(&mut QpLaw::default(), &truth, &estimate);
        eprintln!("moves to 1 px: qp {qp}, decoupled {halving}, qp with 3 % J error {moves}");
        assert!(
            moves <= 5 && !collided,
            "estimated J: {moves} moves, collided {collided}"
        );
    }

    #[test]
    fn a_j_gone_wrong_comes_down_from_above_in_shrinking_steps() {
        // The camera was knocked: the true motion is the estimate's turned by
        // 25 degrees in the image and 40 % larger vertically. The measured
        // prediction error keeps every descent short of the target.
        let estimate = j3();
        let (c, s) = (25f64.to_radians().cos(), 25f64.to_radians().sin());
        let knock = DMatrix::from_row_slice(3, 3, &[c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, 1.4 * c]);
        let truth = &knock * &estimate;
        let (moves, collided) = approach(&mut QpLaw::default(), &truth, &estimate);
        assert!(!collided, "went below the target beside it ({moves} moves)");
        // Assuming J exact instead (no error measured, none assumed), the same
        // descent goes below the target.
        let blind = QpParams {
            prior_prediction_error: 0.0,
            ..QpParams::default()
        };
        let mut unaware = QpLaw::new(blind.check(PAPER_FEATURES).expect("valid"));
        let first = unaware
            .step(&ServoInput {
                error: &DVector::from_vec(vec![80.0, 70.0, -250.0]),
                features: &DVector::from_vec(vec![250.0, 230.0, 400.0]),
                jacobian: &estimate,
                bounds: &wide(3),
                limits: Some(&image()),
                prediction_error: None,
                error_sigma: None,
            })
            .expect("a step")
            .step;
        let landed = DVector::from_vec(vec![250.0, 230.0, 400.0]) + &truth * &first;
        assert!(landed[2] < 150.0 + 10.0 - 1.0, "{landed}");
    }

    #[test]
    fn a_noisy_height_lands_its_sigmas_above() {
        // Aligned, 6 px above the target, J exact: where the step leaves the
        // predicted vertical error for a vertical measurement sigma.
        let j = j3();
        let error = DVector::from_vec(vec![0.3, -0.2, -6.0]);
        let features = DVector::from_vec(vec![250.0, 230.0, 400.0]);
        let land = |sigma: Option<f64>| {
            let s = sigma.map(|s| DVector::from_vec(vec![0.1, 0.1, s]));
            let dm = QpLaw::default()
                .step(&ServoInput {
                    error: &error,
                    features: &features,
                    jacobian: &j,
                    bounds: &wide(3),
                    limits: Some(&image()),
                    prediction_error: Some(0.0),
                    error_sigma: s.as_ref(),
                })
                .expect("a step")
                .step;
            // Height above the target left after the step.
            -(&error - &j * dm)[2]
        };
        let h = land(None);
        assert!(h.abs() < 1e-3, "no sigma: onto the target, not {h}");
        // Two sigmas above (the default noise_sigmas), however loose the
        // vision: the task averages captures to come closer.
        assert!((land(Some(0.1)) - 0.2).abs() < 1e-3);
        assert!((land(Some(1.0)) - 2.0).abs() < 1e-3);
    }

    #[test]
    fn params_are_checked_by_key() {
        let key = |p: QpParams| p.check_ref(3).err().map(|e| e.key().to_string());
        assert_eq!(key(QpParams::default()), None);
        assert_eq!(
            key(QpParams {
                gain: 0.0,
                ..QpParams::default()
            })
            .as_deref(),
            Some("gain")
        );
        assert_eq!(
            key(QpParams {
                align_components: vec![0, 5],
                ..QpParams::default()
            })
            .as_deref(),
            Some("align_components")
        );
        assert_eq!(
            key(QpParams {
                clearance_px: -1.0,
                ..QpParams::default()
            })
            .as_deref(),
            Some("clearance_px")
        );
        assert_eq!(
            key(QpParams {
                fallback_damping: 0.0,
                ..QpParams::default()
            })
            .as_deref(),
            Some("fallback_damping")
        );
        let p: QpParams = toml::from_str("clearance_px = 4.0").expect("valid");
        assert_eq!(
            p,
            QpParams {
                clearance_px: 4.0,
                ..QpParams::default()
            }
        );
        assert!(toml::from_str::<QpParams>("clearence_px = 4.0").is_err());
    }
}
