//! One step of each law on a typical first move: the hand 250 px above the
//! target and beside it, so the QP's collision constraint is active.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;
use uvs_controllers::{
    DampedLeastSquares, Decoupled, FeatureLimits, QpLaw, QpParams, ServoInput, ServoLaw, StepBounds,
};
use uvs_controllers::{PAPER_FEATURES, ParamGuard};

struct Case {
    j: DMatrix<f64>,
    e: DVector<f64>,
    f: DVector<f64>,
    bounds: StepBounds,
    limits: FeatureLimits,
}

impl Case {
    fn new(motors: usize) -> Self {
        let j3 = [0.3, -0.05, 0.02, 0.28, 0.06, -0.01, 0.01, 0.02, -0.31];
        let j = if motors == 3 {
            DMatrix::from_row_slice(3, 3, &j3)
        } else {
            // A fourth motor (a wrist) that mostly moves the hand up and down.
            DMatrix::from_row_slice(
                3,
                4,
                &[
                    0.3, -0.05, 0.02, 0.01, 0.28, 0.06, -0.01, 0.02, 0.01, 0.02, -0.31, 0.12,
                ],
            )
        };
        Self {
            j,
            e: DVector::from_vec(vec![80.0, 70.0, -250.0]),
            f: DVector::from_vec(vec![250.0, 230.0, 400.0]),
            bounds: StepBounds {
                lower: DVector::from_element(motors, -2000.0),
                upper: DVector::from_element(motors, 2000.0),
            },
            limits: FeatureLimits {
                lower: DVector::from_element(3, 20.0),
                upper: DVector::from_vec(vec![620.0, 620.0, 460.0]),
            },
        }
    }

    fn input(&self) -> ServoInput<'_> {
        ServoInput {
            error: &self.e,
            features: &self.f,
            jacobian: &self.j,
            bounds: &self.bounds,
            limits: Some(&self.limits),
            prediction_error: None,
            error_sigma: None,
        }
    }
}

fn bench(c: &mut Criterion, name: &str, law: &mut dyn ServoLaw, case: &Case) {
    let input = case.input();
    c.bench_function(name, |b| {
        b.iter(|| black_box(law.step(black_box(&input))).ok())
    });
}

fn steps(c: &mut Criterion) {
    for motors in [3, 4] {
        let case = Case::new(motors);
        bench(
            c,
            &format!("qp/{motors} motors (default: active set from rest)"),
            &mut QpLaw::default(),
            &case,
        );
        let clarabel = |params: QpParams| {
            QpLaw::new(
                QpParams {
                    active_set_first: false,
                    ..params
                }
                .check(PAPER_FEATURES)
                .expect("valid parameters"),
            )
        };
        bench(
            c,
            &format!("qp/{motors} motors, Clarabel every step, reused solver"),
            &mut clarabel(QpParams::default()),
            &case,
        );
        bench(
            c,
            &format!("qp/{motors} motors, Clarabel every step, new solver per step"),
            &mut clarabel(QpParams {
                reuse_solver: false,
                ..QpParams::default()
            }),
            &case,
        );
        bench(
            c,
            &format!("qp/{motors} motors, Clarabel every step, unpolished"),
            &mut clarabel(QpParams {
                polish: false,
                ..QpParams::default()
            }),
            &case,
        );
    }
    let case = Case::new(3);
    bench(c, "dls/3 motors", &mut DampedLeastSquares::default(), &case);
    bench(c, "decoupled/3 motors", &mut Decoupled::default(), &case);
}

criterion_group!(benches, steps);
criterion_main!(benches);
