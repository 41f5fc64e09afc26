//! Benchmarks of the loop's parts on the default scene: render one 768 x 576
//! frame, find the tips in it, run one whole trial.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use uvs_experiments::config::{self, DEFAULT_CONFIG};
use uvs_experiments::trial;
use uvs_rigs::Rig;
use uvs_vision::{FeatureExtractor, TriangleTipExtractor};

fn benches(c: &mut Criterion) {
    let config = config::load(DEFAULT_CONFIG, "default", &[]).expect("built-in config");
    let registry = uvs_experiments::registry::Registry::builtin();
    let mut rig = trial::sim_rig(&config, 0).expect("scene sets up");
    let frame = rig.capture().expect("sim capture");

    // A one-count move before each capture: the scene changed, so it is
    // drawn, not only exposed again (see `uvs-rigs`' render bench).
    let mut step = vec![0; rig.motors().len()];
    c.bench_function("render stereo frame 768x576", |b| {
        b.iter(|| {
            step[0] = if step[0] == 1 { -1 } else { 1 };
            rig.move_by(&step).expect("a one-count move");
            black_box(rig.capture().expect("sim capture"))
        })
    });
    c.bench_function("vision triangle tips 768x576", |b| {
        let mut extractor = TriangleTipExtractor::default();
        b.iter(|| {
            black_box(
                extractor
                    .extract(black_box(&frame.left))
                    .expect("tips found"),
            )
        })
    });
    let mut group = c.benchmark_group("trial");
    group.sample_size(20);
    group.bench_function("paper-triangles trial", |b| {
        b.iter(|| black_box(trial::run(&registry, &config, &config.groups[0], 0)))
    });
    group.finish();
}

criterion_group!(pipeline, benches);
criterion_main!(pipeline);
