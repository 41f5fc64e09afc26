//! Rendering one 768 x 576 stereo frame (both cameras) of the default
//! triangle scene and of the default blocks scene, through `SimRig::capture`
//! as the trial loop calls it.
//!
//! Measured back to back on the project's 2-core machine (shared, load ~3.5),
//! the renderer before issue 22's rewrite (commit 4b71410) against the
//! rewrite: triangles 16.2 -> 2.5 ms, blocks 25.1 -> 4.2 ms (criterion
//! medians, wall time). CPU time of the rewrite (perf task-clock, 300
//! frames): triangles ~1.75 ms, blocks ~4.0 ms a stereo frame. To compare
//! again: `cargo bench -p uvs-rigs --bench render -- --save-baseline old` on
//! the old code, then `-- --baseline old` on the new. The cluttered case
//! (texture and 6 distractors, issue 19) renders over each camera's layer:
//! 2.25 ms against 2.02 ms plain (criterion medians, same machine, load as
//! above); the layers themselves are made once per trial, at the rig's build.
//! Each scene is timed after a move (everything drawn) and again at one pose
//! (a confirming capture: the kept optical image, fresh noise).

use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use uvs_rigs::sim::background::{BackgroundConfig, BackgroundKind};
use uvs_rigs::sim::blocks::BlocksConfig;
use uvs_rigs::{ParamGuard, Rig, SimConfig, SimRig};

fn rig(config: SimConfig, seed: u64) -> SimRig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(config.check(()).expect("a valid config"), &mut rng, seed)
        .expect("the scene sets up")
}

/// Bench `rig`'s stereo capture under `name`: after a one-count move of
/// the first motor (the scene changed: drawn, blurred and exposed) and again
/// at one pose (the kept optical image exposed with fresh noise, as a
/// confirming capture is).
fn captures(c: &mut Criterion, name: &str, rig: &mut SimRig) {
    let motors = rig.motors().len();
    let mut step = vec![0; motors];
    c.bench_function(&format!("stereo frame/{name}, after a move"), |b| {
        b.iter(|| {
            step[0] = if step[0] == 1 { -1 } else { 1 };
            rig.move_by(&step).expect("a one-count move");
            black_box(rig.capture().expect("sim capture"))
        })
    });
    c.bench_function(&format!("stereo frame/{name}, again at one pose"), |b| {
        b.iter(|| black_box(rig.capture().expect("sim capture")))
    });
}

fn benches(c: &mut Criterion) {
    captures(c, "triangles", &mut rig(SimConfig::default(), 0));
    // Clutter (issue 19): a texture and 6 distractors behind the same scene;
    // the layers are made once, at the rig's build, so this is the per-frame cost.
    let mut cluttered_config = SimConfig::default();
    cluttered_config.render.background = BackgroundConfig {
        kind: BackgroundKind::Texture,
        distractors: 6,
        ..BackgroundConfig::default()
    };
    captures(
        c,
        "triangles, texture + 6 distractors",
        &mut rig(cluttered_config, 0),
    );
    let blocks_config = SimConfig {
        motors: ["shoulder", "elbow", "zed", "yaw"]
            .map(String::from)
            .to_vec(),
        blocks: Some(BlocksConfig::default()),
        ..SimConfig::default()
    };
    captures(c, "blocks", &mut rig(blocks_config, 0));
}

criterion_group!(render, benches);
criterion_main!(render);
