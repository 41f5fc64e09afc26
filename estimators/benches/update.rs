//! One update of each estimator, 3x3 and 4x4.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;
use uvs_estimators::*;

fn benches(c: &mut Criterion) {
    for dim in [3usize, 4] {
        let j = DMatrix::from_fn(dim, dim, |r, c| {
            if r == c {
                0.6
            } else {
                0.01 * (r + 2 * c) as f64
            }
        });
        let dm = DVector::from_fn(dim, |i, _| 20.0 + 7.0 * i as f64);
        let dp = &j * &dm * 1.01;
        let estimators: [Box<dyn JacobianEstimator>; 4] = [
            Box::new(ThreeProbe::new()),
            Box::new(Broyden::default()),
            Box::new(Rls::default()),
            Box::new(Kalman::default()),
        ];
        for mut est in estimators {
            est.initialize(j.clone());
            let name = format!("update {} {dim}x{dim}", est.name());
            c.bench_function(&name, |b| {
                b.iter(|| black_box(est.observe(black_box(&dm), black_box(&dp))))
            });
        }
    }
}

criterion_group!(update, benches);
criterion_main!(update);
