//! The block vision against the simulator's truth: the stacking scene
//! rendered through `SimRig::capture()`, features compared with
//! `SimRig::true_block_points_px()` (block centres, top- and bottom-face
//! centres, the pads' midpoint), for free blocks, the open hand, a held
//! block and a tower. RMS and max errors are printed (`--nocapture`).

use nalgebra::{Point2, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use uvs_rigs::sim::BlocksPixels;
use uvs_rigs::sim::blocks::{BlocksConfig, LayoutScreen, wrap_quarter};
use uvs_rigs::sim::vary::VaryConfig;
use uvs_rigs::{GripperCommand, ParamGuard, Rig, SimConfig, SimRig};
use uvs_vision::{
    BlockExtractor, FeatureExtractor, HAND, HELD_BOTTOM, HELD_CENTROID, HELD_SILHOUETTE, HELD_TOP,
    Observation, block_count, block_point,
};

/// The strict layout screen: every block's silhouette apart from the others
/// in both images, and the pads in view over each block. Blocks overlapping
/// in an image are the subject of the block extractor's own tests.
fn config() -> SimConfig {
    SimConfig {
        motors: ["shoulder", "elbow", "zed", "yaw"]
            .map(String::from)
            .to_vec(),
        blocks: Some(BlocksConfig {
            layout_screen: LayoutScreen::Strict,
            ..BlocksConfig::default()
        }),
        ..SimConfig::default()
    }
}

fn rig(seed: u64) -> SimRig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(
        config().check(()).expect("a valid config"),
        &mut rng,
        seed + 1000,
    )
    .expect("a blocks scene sets up")
}

/// Both cameras' observations of the rig's current state. With
/// `UVS_BLOCK_VISION_FRAMES=DIR` set, the frames are saved there too.
fn observe(rig: &mut SimRig, what: &str) -> [Observation; 2] {
    let frame = rig.capture().expect("sim capture");
    if let Ok(dir) = std::env::var("UVS_BLOCK_VISION_FRAMES") {
        let name = what.replace(' ', "-");
        for (img, side) in [(&frame.left, "L"), (&frame.right, "R")] {
            img.save(format!("{dir}/{name}-{side}.png"))
                .expect("save frame");
        }
    }
    [&frame.left, &frame.right].map(|img| {
        BlockExtractor::default()
            .extract(img)
            .unwrap_or_else(|e| panic!("{what}: {e}"))
    })
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

fn report(label: &str, v: &[f64]) -> (f64, f64) {
    let (r, m) = (rms(v), max(v));
    eprintln!(
        "{label}: RMS {r:.3} px, max {m:.3} px over {} points",
        v.len()
    );
    (r, m)
}

/// A box's true image points: centre, top-face centre, bottom-face centre.
type Truth = (Point2<f64>, Point2<f64>, Point2<f64>);

/// The true boxes every block makes in camera `cam`'s image.
fn true_boxes(truth: &BlocksPixels, cam: usize) -> Vec<Truth> {
    truth
        .blocks
        .iter()
        .map(|b| {
            (
                b.centre[cam].expect("visible"),
                b.top[cam].expect("visible"),
                b.bottom[cam].expect("visible"),
            )
        })
        .collect()
}

/// Errors of the block list against the true boxes (matched by nearest centroid).
fn block_errors(obs: &Observation, truths: &[Truth], errs: &mut [Vec<f64>; 3], what: &str) {
    assert_eq!(block_count(obs), truths.len(), "{what}: block count");
    for i in 0..block_count(obs) {
        let at = |part: &str| {
            obs.point(&block_point(i, part))
                .unwrap_or_else(|| panic!("{what}: no block_{i}_{part}"))
                .position
        };
        let c = at("centroid");
        let t = truths
            .iter()
            .min_by(|a, b| (a.0 - c).norm().total_cmp(&(b.0 - c).norm()))
            .expect("a true block");
        errs[0].push((c - t.0).norm());
        errs[1].push((at("top") - t.1).norm());
        errs[2].push((at("bottom") - t.2).norm());
        if std::env::var("UVS_BLOCK_VISION_DEBUG").is_ok()
            && errs[1].last().is_some_and(|e| *e > 0.8)
        {
            eprintln!(
                "{what} block {i}: centre {:?} top {:?} bottom {:?}",
                c - t.0,
                at("top") - t.1,
                at("bottom") - t.2
            );
        }
    }
}

/// A rig with `blocks`, its cameras, blur and noise drawn from `vary`; none
/// where no layout of the blocks suits its cameras.
fn varied_rig(seed: u64, blocks: BlocksConfig, vary: VaryConfig) -> Option<SimRig> {
    let config = SimConfig {
        blocks: Some(blocks),
        vary: Some(vary),
        ..config()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(
        config.check(()).expect("a valid config"),
        &mut rng,
        seed + 1000,
    )
    .ok()
}

#[test]
fn small_blocks_seen_steeply_through_strong_blur_are_all_read() {
    // 30 and 40 mm blocks, the cameras further round and looking down 34-40
    // degrees, 1-1.5 px blur and noise 3-4, the light from either side:
    // small cubes whose blurred obtuse corners can bevel the outline beside
    // a vertical side. The strict screen keeps the silhouettes apart.
    let mut errs: [Vec<f64>; 3] = Default::default();
    let (mut read, mut images) = (0, 0);
    for seed in 0..300 {
        let blocks = BlocksConfig {
            size_mm: [30.0, 40.0][seed as usize % 2],
            light_azimuth_deg: [20.0, 200.0][seed as usize / 2 % 2],
            layout_screen: LayoutScreen::Strict,
            ..BlocksConfig::default()
        };
        let vary = VaryConfig {
            azimuth_deg: Some([30.0, 50.0]),
            elevation_deg: Some([34.0, 40.0]),
            blur_sigma_px: Some([1.0, 1.5]),
            noise_sigma: Some([3.0, 4.0]),
            ..VaryConfig::default()
        };
        let mut rig = varied_rig(seed, blocks, vary).expect("a blocks scene sets up");
        let frame = rig.capture().expect("sim capture");
        let truth = rig.true_block_points_px().expect("blocks scene");
        for (cam, img) in [&frame.left, &frame.right].into_iter().enumerate() {
            images += 1;
            let Ok(obs) = BlockExtractor::default().extract(img) else {
                continue;
            };
            if block_count(&obs) != truth.blocks.len() {
                continue;
            }
            read += 1;
            let truths = true_boxes(&truth, cam);
            block_errors(
                &obs,
                &truths,
                &mut errs,
                &format!("seed {seed} camera {cam}"),
            );
        }
    }
    eprintln!("{read} of {images} images with every block read");
    let (c, cm) = report("block centres", &errs[0]);
    report("block top-face centres", &errs[1]);
    report("block bottom-face centres", &errs[2]);
    // 98 %: 591 of 600 (583 while a side was read from a bevel).
    assert!(read * 50 >= images * 49, "{read} of {images} images read");
    assert!(c < 0.5 && cm < 3.0, "centres RMS {c:.3} max {cm:.3}");
}

#[test]
fn blocks_overlapping_in_an_image_are_never_read_as_one_box() {
    // Blocks laid out as a person would (nothing keeps their silhouettes
    // apart), 30-50 mm, from cameras further round and looking down more
    // steeply: in some images two cubes' silhouettes cross or touch. Every
    // box read is one block: its centre within half that block's image
    // height of the block's true centre (a box read for two lies between
    // them).
    let (mut boxes, mut images) = (0, 0);
    for seed in 0..200 {
        let blocks = BlocksConfig {
            size_mm: [30.0, 40.0, 50.0][seed as usize % 3],
            light_azimuth_deg: [20.0, 200.0][seed as usize / 3 % 2],
            ..BlocksConfig::default()
        };
        let vary = VaryConfig {
            azimuth_deg: Some([30.0, 50.0]),
            elevation_deg: Some([25.0, 40.0]),
            distance_mm: Some([1000.0, 1400.0]),
            blur_sigma_px: Some([0.5, 1.5]),
            noise_sigma: Some([1.0, 4.0]),
            ..VaryConfig::default()
        };
        let Some(mut rig) = varied_rig(seed, blocks, vary) else {
            continue; // no layout these cameras see whole
        };
        let frame = rig.capture().expect("sim capture");
        let truth = rig.true_block_points_px().expect("blocks scene");
        for (cam, img) in [&frame.left, &frame.right].into_iter().enumerate() {
            images += 1;
            let Ok(obs) = BlockExtractor::default().extract(img) else {
                continue;
            };
            for i in 0..block_count(&obs) {
                boxes += 1;
                let c = obs
                    .point(&block_point(i, "centroid"))
                    .expect("a centroid")
                    .position;
                let near = truth.blocks.iter().any(|b| {
                    let (centre, top, bottom) = (b.centre[cam], b.top[cam], b.bottom[cam]);
                    let (Some(centre), Some(top), Some(bottom)) = (centre, top, bottom) else {
                        return false;
                    };
                    (c - centre).norm() < (top - bottom).norm() / 2.0
                });
                assert!(near, "seed {seed} camera {cam}: box {i} at {c} is no block");
            }
        }
    }
    eprintln!("{boxes} boxes read in {images} images");
    assert!(boxes >= 2 * images, "{boxes} boxes read in {images} images");
}

#[test]
fn free_blocks_and_the_open_hand_match_the_simulator() {
    let mut errs: [Vec<f64>; 3] = Default::default();
    let mut hand = Vec::new();
    for seed in 0..40 {
        let mut rig = rig(seed);
        let obs = observe(&mut rig, &format!("free {seed}"));
        let truth = rig.true_block_points_px().expect("blocks scene");
        for (cam, o) in obs.iter().enumerate() {
            let truths = true_boxes(&truth, cam);
            block_errors(o, &truths, &mut errs, &format!("seed {seed} camera {cam}"));
            let mid = truth.pad_midpoint[cam].expect("visible");
            let found = o
                .point(HAND)
                .unwrap_or_else(|| panic!("seed {seed} camera {cam}: no hand point"));
            hand.push((found.position - mid).norm());
            if std::env::var("UVS_BLOCK_VISION_DEBUG").is_ok() {
                eprintln!(
                    "seed {seed} camera {cam}: hand error {:?} (residual {:.3}), pads {:?} vs truth {:?}",
                    found.position - mid,
                    found.residual_px,
                    [
                        o.point("fingertip_0").map(|p| p.position),
                        o.point("fingertip_1").map(|p| p.position)
                    ],
                    truth.pads[cam]
                );
            }
        }
    }
    let (c, cm) = report("block centres", &errs[0]);
    let (t, tm) = report("block top-face centres", &errs[1]);
    let (b, bm) = report("block bottom-face centres", &errs[2]);
    let (h, hm) = report("pad midpoint (empty hand)", &hand);
    assert!(c < 0.3 && cm < 1.0, "centres RMS {c:.3} max {cm:.3}");
    assert!(t < 0.4 && tm < 1.5, "tops RMS {t:.3} max {tm:.3}");
    assert!(b < 0.4 && bm < 1.5, "bottoms RMS {b:.3} max {bm:.3}");
    assert!(h < 0.4 && hm < 1.5, "hand RMS {h:.3} max {hm:.3}");
}

/// Put the pads' midpoint at `point` with the finger line at `dir`, moving
/// level first and then straight up or down.
fn go(rig: &mut SimRig, point: Point3<f64>, dir: f64) {
    let here = rig.blocks_state().expect("blocks scene").hand.point;
    for p in [Point3::new(point.x, point.y, here.z), point] {
        let q = rig.counts_for_hand(&p, dir).expect("reachable");
        rig.set_joint_counts(q).expect("in range");
    }
}

/// Grasp block `i` square to it and lift it to height `z` (mm).
fn pick(rig: &mut SimRig, i: usize, z: f64) {
    let state = rig.blocks_state().expect("blocks scene");
    let b = state.blocks[i];
    let dir = state.hand.finger_dir + wrap_quarter(b.yaw - state.hand.finger_dir);
    go(rig, Point3::new(b.centre.x, b.centre.y, 150.0), dir);
    go(rig, b.centre, dir);
    rig.grip(GripperCommand::Close).expect("gripper");
    assert_eq!(rig.blocks_state().and_then(|s| s.held), Some(i), "grasped");
    go(rig, Point3::new(b.centre.x, b.centre.y, z), dir);
}

#[test]
fn a_held_block_matches_the_simulator() {
    let (mut centre, mut top, mut bottom) = (Vec::new(), Vec::new(), Vec::new());
    let (mut frames, mut found, mut listed) = (0, 0, 0);
    for seed in 0..12 {
        let mut rig = rig(seed);
        let block = (seed % 3) as usize;
        pick(&mut rig, block, 110.0 + 10.0 * (seed % 4) as f64);
        let obs = observe(&mut rig, &format!("held {seed}"));
        let truth = rig.true_block_points_px().expect("blocks scene");
        let b = &truth.blocks[block];
        for (cam, o) in obs.iter().enumerate() {
            frames += 1;
            // The other blocks are listed, the held one is not.
            listed += usize::from(block_count(o) == 2);
            let (Some(c), Some(t), Some(bt)) = (
                o.point(HELD_CENTROID),
                o.point(HELD_TOP),
                o.point(HELD_BOTTOM),
            ) else {
                continue;
            };
            found += 1;
            centre.push((c.position - b.centre[cam].expect("visible")).norm());
            top.push((t.position - b.top[cam].expect("visible")).norm());
            bottom.push((bt.position - b.bottom[cam].expect("visible")).norm());
        }
    }
    eprintln!("held block found in {found} of {frames} views; the other two listed in {listed}");
    let (c, cm) = report("held block centre", &centre);
    let (t, _) = report("held block top-face centre", &top);
    let (b, bm) = report("held block bottom-face centre", &bottom);
    assert!(
        found * 4 >= frames * 3,
        "held block found in {found} of {frames} views"
    );
    assert!(
        listed * 4 >= frames * 3,
        "other blocks listed in {listed} of {frames} views"
    );
    assert!(c < 1.0 && cm < 3.0, "held centre RMS {c:.3} max {cm:.3}");
    assert!(
        t < 1.5 && b < 1.5 && bm < 4.0,
        "held top RMS {t:.3}, bottom RMS {b:.3} max {bm:.3}"
    );
}

/// The centroid of the held block's whole silhouette (pads included) keeps
/// its offset from the block's centre as the hand carries the block, the
/// wrist unturned: the task carries the block on it where the fingers hide
/// too much of the outline for a reading.
#[test]
fn the_held_blocks_silhouette_keeps_its_offset_from_the_block_as_it_is_carried() {
    let mut drift = Vec::new();
    for seed in 0..8 {
        let mut rig = rig(seed);
        let block = (seed % 3) as usize;
        pick(&mut rig, block, 120.0);
        let offsets = |rig: &mut SimRig, what: &str| -> Vec<Option<nalgebra::Vector2<f64>>> {
            let obs = observe(rig, what);
            let truth = rig.true_block_points_px().expect("blocks scene");
            let b = &truth.blocks[block];
            (0..2)
                .map(|cam| {
                    let s = obs[cam].point(HELD_SILHOUETTE)?.position;
                    Some(b.centre[cam]? - s)
                })
                .collect()
        };
        let before = offsets(&mut rig, &format!("held {seed}"));
        let state = rig.blocks_state().expect("blocks scene");
        let (p, dir) = (state.hand.point, state.hand.finger_dir);
        go(
            &mut rig,
            Point3::new(p.x + 60.0, p.y - 40.0, p.z + 30.0),
            dir,
        );
        let after = offsets(&mut rig, &format!("carried {seed}"));
        for (a, b) in before.iter().zip(&after) {
            if let (Some(a), Some(b)) = (a, b) {
                drift.push((a - b).norm());
            }
        }
    }
    let (rms_px, max_px) = report("held silhouette offset drift", &drift);
    assert!(
        drift.len() >= 12,
        "silhouette in {} of 16 view pairs",
        drift.len()
    );
    assert!(
        rms_px < 1.0 && max_px < 2.0,
        "drift RMS {rms_px:.3} max {max_px:.3}"
    );
}

#[test]
fn a_tower_of_two_matches_the_simulator() {
    let mut errs: [Vec<f64>; 3] = Default::default();
    for seed in 0..8 {
        let mut rig = rig(seed);
        // Block 0 onto block 1, turned square to it (the tower is one box),
        // released just above it; then the hand away.
        pick(&mut rig, 0, 150.0);
        let state = rig.blocks_state().expect("blocks scene");
        let (on, lower_yaw) = (state.blocks[1].centre, state.blocks[1].yaw);
        let dir = state.hand.finger_dir + wrap_quarter(lower_yaw - state.hand.finger_dir);
        let size = BlocksConfig::default().size_mm;
        go(&mut rig, Point3::new(on.x, on.y, 150.0), dir);
        go(&mut rig, Point3::new(on.x, on.y, on.z + size + 3.0), dir);
        rig.grip(GripperCommand::Open).expect("gripper");
        go(&mut rig, Point3::new(on.x, on.y + 120.0, 200.0), dir);
        let state = rig.blocks_state().expect("blocks scene");
        assert_eq!(state.held, None);
        let obs = observe(&mut rig, &format!("tower {seed}"));
        let truth = rig.true_block_points_px().expect("blocks scene");
        for (cam, o) in obs.iter().enumerate() {
            let p = |i: usize| &truth.blocks[i];
            let v = |x: Option<Point2<f64>>| x.expect("visible");
            // The tower (0 on 1): centre between the two centres, its top
            // the top of block 0, its bottom the bottom of block 1.
            let tower: Truth = (
                Point2::from((v(p(0).centre[cam]).coords + v(p(1).centre[cam]).coords) / 2.0),
                v(p(0).top[cam]),
                v(p(1).bottom[cam]),
            );
            let single: Truth = (v(p(2).centre[cam]), v(p(2).top[cam]), v(p(2).bottom[cam]));
            block_errors(
                o,
                &[tower, single],
                &mut errs,
                &format!("seed {seed} camera {cam}"),
            );
        }
    }
    let (c, cm) = report("tower and block centres", &errs[0]);
    let (t, tm) = report("tower and block tops", &errs[1]);
    let (b, bm) = report("tower and block bottoms", &errs[2]);
    assert!(c < 0.5 && cm < 1.5, "centres RMS {c:.3} max {cm:.3}");
    assert!(t < 0.6 && tm < 2.0, "tops RMS {t:.3} max {tm:.3}");
    assert!(b < 0.6 && bm < 2.0, "bottoms RMS {b:.3} max {bm:.3}");
}
