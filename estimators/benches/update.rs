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
                0.1 * (r + 2 * c) as f64 / 10.0
            }
        });
        let dm = DVector::from_fn(dim, |i, _| 20.0 + 7.0 * i as f64);
        let dp = &j * &dm * 1.01;
        let make: [(&str, Box<dyn Fn() -> Box<dyn JacobianEstimator>>); 4] = [
            ("three-probe", Box::new(|| Box::new(ThreeProbe::new()))),
            (
                "broyden",
                Box::new(|| Box::new(Broyden::new(Default::default()))),
            ),
            ("rls", Box::new(|| Box::new(Rls::new(Default::default())))),
            (
                "kalman",
                Box::new(|| Box::new(Kalman::new(Default::default()))),
            ),
        ];
        for (name, new) in &make {
            let mut est = new();
            est.initialize(j.clone());
            c.bench_function(&format!("update {name} {dim}x{dim}"), |b| {
                b.iter(|| black_box(est.observe(black_box(&dm), black_box(&dp))))
            });
        }
    }
}

criterion_group!(update, benches);
criterion_main!(update);
