//! Rendering one 768 x 576 stereo frame (both cameras) of the default
//! triangle scene and of the default blocks scene, through `SimRig::capture`
//! as the trial loop calls it.

use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use uvs_rigs::sim::blocks::BlocksConfig;
use uvs_rigs::{Rig, SimConfig, SimRig};

fn rig(config: SimConfig, seed: u64) -> SimRig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(config, &mut rng, seed).expect("the scene sets up")
}

fn benches(c: &mut Criterion) {
    let mut triangles = rig(SimConfig::default(), 0);
    c.bench_function("stereo frame/triangles", |b| {
        b.iter(|| black_box(triangles.capture().expect("sim capture")))
    });
    let blocks_config = SimConfig {
        motors: ["shoulder", "elbow", "zed", "yaw"]
            .map(String::from)
            .to_vec(),
        blocks: Some(BlocksConfig::default()),
        ..SimConfig::default()
    };
    let mut blocks = rig(blocks_config, 0);
    c.bench_function("stereo frame/blocks", |b| {
        b.iter(|| black_box(blocks.capture().expect("sim capture")))
    });
}

criterion_group!(render, benches);
criterion_main!(render);
