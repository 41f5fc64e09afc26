//! One update of each estimator, 3x3 and 4x4; the robust windowed one (and
//! RLS beside it) on a full window of 12 varied moves, 3x3 and 3x4.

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

/// A full window, then each update cycles through varied moves (a window of
/// one move repeated would be rank one and not what the fit usually sees).
fn windowed(c: &mut Criterion) {
    for (n, k) in [(3usize, 3usize), (3, 4)] {
        let j = DMatrix::from_fn(n, k, |r, c| {
            if r == c {
                0.6
            } else {
                0.05 * (r + 2 * c) as f64
            }
        });
        let pairs: Vec<(DVector<f64>, DVector<f64>)> = (0..24)
            .map(|t| {
                let dm = DVector::from_fn(k, |i, _| 40.0 * ((3 * t + 5 * i) as f64).sin() + 5.0);
                let noise = DVector::from_fn(n, |i, _| 0.2 * ((7 * t + i) as f64).cos());
                let dp = &j * &dm + noise;
                (dm, dp)
            })
            .collect();
        let estimators: [Box<dyn JacobianEstimator>; 2] = [
            Box::new(Robust::new(
                RobustParams {
                    window: 12,
                    ..Default::default()
                }
                .check(4)
                .expect("valid parameters"),
            )),
            Box::new(Rls::default()),
        ];
        for mut est in estimators {
            est.initialize(j.clone());
            for (dm, dp) in &pairs[..12] {
                est.observe(dm, dp);
            }
            let mut next = pairs.iter().cycle();
            let name = format!("update {} window 12 {n}x{k}", est.name());
            c.bench_function(&name, |b| {
                b.iter(|| {
                    let (dm, dp) = next.next().expect("cycle never ends");
                    black_box(est.observe(black_box(dm), black_box(dp)))
                })
            });
        }
    }
}

criterion_group!(update, benches, windowed);
criterion_main!(update);
