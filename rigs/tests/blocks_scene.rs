//! The simulated stacking scene through `SimRig`: grasps, misses, placing,
//! toppling, towers, yaw, setup, and the renderer's occlusion and shading.
//!
//! Set `UVS_BLOCKS_FRAMES=DIR` to also save a default scene's stereo frame as
//! `DIR/blocks-left.png` and `DIR/blocks-right.png`.

mod common;

use common::blocks_config;
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use uvs_rigs::sim::blocks::{BlocksConfig, Cuboid, LayoutScreen, Support, wrap_quarter};
use uvs_rigs::sim::camera::{CamerasConfig, nominal_pair};
use uvs_rigs::sim::render::{RenderConfig, render_solids};
use uvs_rigs::{
    BlockEvent, GripperCommand, GroundTruth, ParamGuard, Rig, RigError, SimConfig, SimRig,
};

const SIZE: f64 = 40.0;

fn rig(seed: u64) -> SimRig {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    SimRig::new(
        blocks_config().check(()).expect("a valid config"),
        &mut rng,
        seed,
    )
    .expect("a blocks scene sets up")
}

fn block(rig: &SimRig, i: usize) -> uvs_rigs::sim::blocks::BlockState {
    rig.blocks_state().expect("blocks scene").blocks[i]
}

/// Put the pads' midpoint at `point` with the finger line at `dir`, going there
/// at the current height first and then straight up or down (zed only).
fn go(rig: &mut SimRig, point: Point3<f64>, dir: f64) {
    let here = rig.blocks_state().expect("blocks scene").hand.point;
    let level = Point3::new(point.x, point.y, here.z);
    for p in [level, point] {
        let q = rig.counts_for_hand(&p, dir).expect("reachable");
        rig.set_joint_counts(q).expect("in range");
        assert_eq!(rig.collision(), None, "moving to {p}");
    }
}

/// The finger line square to block `i`, nearest the current finger line.
fn square_to(rig: &SimRig, i: usize) -> f64 {
    let dir = rig.blocks_state().expect("blocks scene").hand.finger_dir;
    dir + wrap_quarter(block(rig, i).yaw - dir)
}

/// Grasp block `i` with the pads at its centre's height, and lift to `z`.
fn pick(rig: &mut SimRig, i: usize, z: f64) {
    let dir = square_to(rig, i);
    let c = block(rig, i).centre;
    go(rig, Point3::new(c.x, c.y, 150.0), dir);
    go(rig, c, dir);
    rig.grip(GripperCommand::Close).expect("has a gripper");
    assert_eq!(
        rig.blocks_state().and_then(|s| s.held),
        Some(i),
        "{:?}",
        rig.blocks()
    );
    go(rig, Point3::new(c.x, c.y, z), dir);
}

/// Bring the held block's bottom `gap` mm above block `on`'s top, shifted
/// horizontally by `offset`, open, and lift the hand.
fn place(rig: &mut SimRig, on: usize, gap: f64, offset: Vector3<f64>) {
    let dir = rig.blocks_state().expect("blocks scene").hand.finger_dir;
    let c = block(rig, on).centre + offset;
    go(rig, Point3::new(c.x, c.y, 200.0), dir);
    go(rig, Point3::new(c.x, c.y, c.z + SIZE + gap), dir);
    rig.grip(GripperCommand::Open).expect("has a gripper");
    assert_eq!(rig.collision(), None);
    go(rig, Point3::new(c.x, c.y, 200.0), dir);
}

#[test]
fn a_centred_aligned_close_grasps_and_the_lift_carries_the_block() {
    let mut rig = rig(11);
    let counts = |r: &SimRig| r.gripper_counts().expect("blocks scenes have a gripper");
    assert_eq!(counts(&rig), (70.0f64 * 14.7).round() as i32, "starts open");
    pick(&mut rig, 1, 120.0);
    assert!((counts(&rig) - (SIZE * 14.7).round() as i32).abs() <= 1);
    let held = block(&rig, 1);
    assert_eq!(held.support, Support::Hand);
    assert!(
        (held.centre.z - 120.0).abs() < 0.5,
        "lifted with the hand: {}",
        held.centre
    );
    // The hand point is now the held block's bottom-face centre.
    let bottom = held.centre - Vector3::new(0.0, 0.0, SIZE / 2.0);
    assert!((rig.hand_point_mm() - bottom).norm() < 1e-9);
    assert_eq!(
        rig.blocks().expect("blocks truth").events,
        vec![BlockEvent::Grasped { block: 1 }]
    );
}

#[test]
fn a_misaligned_close_misses_and_the_gripper_reads_about_zero() {
    let mut rig = rig(12);
    let dir = square_to(&rig, 0) + 20f64.to_radians();
    let c = block(&rig, 0).centre;
    go(&mut rig, Point3::new(c.x, c.y, 150.0), dir);
    go(&mut rig, c, dir);
    rig.grip(GripperCommand::Close).expect("has a gripper");
    let truth = rig.blocks().expect("blocks truth");
    assert!(
        matches!(&truth.events[0], BlockEvent::MissedGrasp { block: Some(0), reason } if reason.contains("deg")),
        "{:?}",
        truth.events
    );
    assert_eq!(truth.events[1], BlockEvent::Pushed { block: 0 });
    assert!(rig.gripper_counts().expect("gripper").abs() <= 1);
    assert_eq!(rig.blocks_state().and_then(|s| s.held), None);
    // Lifting leaves the block behind, on the table.
    go(&mut rig, Point3::new(c.x, c.y, 150.0), dir);
    assert!((block(&rig, 0).centre.z - SIZE / 2.0).abs() < 1e-9);
}

#[test]
fn releasing_just_above_a_block_places_it_and_off_centre_topples() {
    let mut rig = rig(13);
    pick(&mut rig, 0, 150.0);
    place(&mut rig, 1, 5.0, Vector3::zeros());
    match rig.blocks().expect("truth").events.last() {
        Some(BlockEvent::Placed {
            block: 0,
            on: 1,
            offset_mm,
        }) => assert!(*offset_mm < 1.0),
        e => panic!("{e:?}"),
    }
    assert_eq!(rig.blocks().expect("truth").tallest_stack, 2);

    let mut rig = self::rig(13);
    pick(&mut rig, 0, 150.0);
    let across = Vector3::new(20.0, 0.0, 0.0);
    place(&mut rig, 1, 5.0, across);
    match rig.blocks().expect("truth").events.last() {
        Some(BlockEvent::Toppled { block: 0, reason }) => {
            assert!(reason.contains("off block 1"), "{reason}")
        }
        e => panic!("{e:?}"),
    }
    let truth = rig.blocks().expect("truth");
    assert_eq!(truth.tallest_stack, 1);
    assert!(
        (block(&rig, 0).centre.z - SIZE / 2.0).abs() < 1e-9,
        "on the table"
    );
}

#[test]
fn three_placed_blocks_make_a_tower_of_three() {
    let mut rig = rig(14);
    pick(&mut rig, 0, 200.0);
    place(&mut rig, 1, 3.0, Vector3::zeros());
    pick(&mut rig, 2, 200.0);
    place(&mut rig, 0, 3.0, Vector3::zeros());
    let truth = rig.blocks().expect("truth");
    assert_eq!(truth.tallest_stack, 3, "{:?}", truth.events);
    assert!(truth.stack_offset_mm < 1.0);
    let top = rig.target_point_mm();
    assert!(
        (top.z - 3.0 * SIZE).abs() < 1e-6,
        "target is the tower's top: {top}"
    );
}

#[test]
fn lowering_onto_a_block_ends_in_a_collision() {
    let mut rig = rig(15);
    let dir = square_to(&rig, 0);
    let c = block(&rig, 0).centre;
    // 20 mm off along the finger line: one pad comes down on the block's top.
    let off = c + Vector3::new(dir.cos(), dir.sin(), 0.0) * 20.0;
    go(&mut rig, Point3::new(off.x, off.y, 150.0), dir);
    let q = rig.counts_for_hand(&off, dir).expect("reachable");
    rig.set_joint_counts(q).expect("in range");
    let hit = rig.collision().expect("the pad hits the block");
    assert_eq!(hit.with, "block 0");
    let pad_bottom = rig.blocks_state().expect("blocks").hand.point.z - 5.0;
    assert!(
        (pad_bottom - SIZE).abs() < 4.0,
        "stopped at the block's top: {pad_bottom}"
    );
}

#[test]
fn yaw_turns_the_fingers_about_the_hand_point() {
    let mut rig = rig(16);
    let before = rig.hand_point_mm();
    let dir0 = rig.blocks_state().expect("blocks").hand.finger_dir;
    let j = rig.true_image_jacobian();
    assert_eq!(j.shape(), (4, 4));
    assert!(j.column(3).norm() < 1e-9, "yaw column {}", j.column(3));
    assert!(j.column(2).norm() > 0.1, "zed moves the hand point");
    rig.move_by(&[0, 0, 0, 200]).expect("a yaw move");
    assert!((rig.hand_point_mm() - before).norm() < 1e-9);
    let turned = rig.blocks_state().expect("blocks").hand.finger_dir - dir0;
    assert!(
        (turned.to_degrees() - 200.0 / 9.74).abs() < 1.0,
        "{}",
        turned.to_degrees()
    );
    // Holding a block, yaw still leaves the hand point (the block's centre) in place.
    pick(&mut rig, 2, 120.0);
    let held = rig.hand_point_mm();
    rig.move_by(&[0, 0, 0, -150]).expect("a yaw move");
    assert!((rig.hand_point_mm() - held).norm() < 1e-9);
    assert!(rig.true_image_jacobian().column(3).norm() < 1e-9);
}

#[test]
fn setup_is_deterministic_and_every_block_is_seen_apart() {
    let (a, b) = (rig(21), rig(21));
    assert_eq!(a.blocks_state(), b.blocks_state());
    assert_eq!(a.positions(), b.positions());
    assert_eq!(a.cameras(), b.cameras());
    assert_eq!(a.setup_redraws, b.setup_redraws);
    let (mut a, mut b) = (a, b);
    let (fa, fb) = (a.capture().expect("frame"), b.capture().expect("frame"));
    assert_eq!(fa.left, fb.left);
    assert_eq!(fa.right, fb.right);
    assert_ne!(rig(22).blocks_state(), a.blocks_state());
    // Blocks lie left to right in index order in both images.
    let px = a.true_block_points_px().expect("blocks scene");
    for cam in 0..2 {
        let xs: Vec<f64> = px
            .blocks
            .iter()
            .map(|b| b.centre[cam].expect("visible").x)
            .collect();
        assert!(xs.windows(2).all(|w| w[0] < w[1]), "camera {cam}: {xs:?}");
    }
    // The config round-trips through TOML without losing the blocks.
    let c = blocks_config();
    assert!(c.clone().check(()).is_ok());
    let mut bad = c.clone();
    if let Some(b) = &mut bad.blocks {
        b.open_mm = 30.0;
    }
    assert_eq!(
        bad.check_ref(()).map_err(|e| e.key().to_string()),
        Err("blocks.open_mm".to_string())
    );
}

#[test]
fn triangle_scenes_have_no_gripper() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rig = SimRig::new(
        SimConfig::default().check(()).expect("a valid config"),
        &mut rng,
        3,
    )
    .expect("sets up");
    assert_eq!(
        rig.grip(GripperCommand::Close),
        Err(RigError::Unsupported("gripper"))
    );
    assert_eq!(rig.gripper_counts(), None);
    assert_eq!(rig.blocks(), None);
    assert!(rig.blocks_state().is_none() && rig.true_block_points_px().is_none());
}

#[test]
fn a_rendered_frame_shows_bright_blocks_and_pads_on_a_dark_table() {
    let mut rig = rig(1);
    let frame = rig.capture().expect("frame");
    if let Ok(dir) = std::env::var("UVS_BLOCKS_FRAMES") {
        let dir = std::path::Path::new(&dir);
        frame
            .left
            .save(dir.join("blocks-left.png"))
            .expect("save left");
        frame
            .right
            .save(dir.join("blocks-right.png"))
            .expect("save right");
    }
    let px = rig.true_block_points_px().expect("blocks scene");
    for (cam, img) in [&frame.left, &frame.right].into_iter().enumerate() {
        let at = |p: nalgebra::Point2<f64>| f64::from(img.get_pixel(p.x as u32, p.y as u32).0[0]);
        for b in &px.blocks {
            // The top face's centre and the block's centre (on a side face or the top).
            assert!(at(b.top[cam].expect("visible")) > 200.0);
            assert!(at(b.centre[cam].expect("visible")) > 150.0);
        }
        for p in px.pads[cam] {
            assert!(at(p.expect("visible")) > 200.0, "pads are white");
        }
        assert!(
            at(px.pad_midpoint[cam].expect("visible")) < 60.0,
            "between the pads: table"
        );
        assert!(f64::from(img.get_pixel(2, 2).0[0]) < 40.0);
    }
}

fn quiet() -> RenderConfig {
    RenderConfig {
        noise_sigma: 0.0,
        blur_sigma_px: 0.0,
        ..RenderConfig::default()
    }
}

#[test]
fn nearer_solids_hide_farther_ones_whatever_the_order() {
    let aim = Point3::new(380.0, 0.0, 20.0);
    let cam = nominal_pair(&CamerasConfig::default(), aim)[0].clone();
    let far = Cuboid::cube(aim, SIZE, 0.3);
    // A smaller block on the line of sight from the camera to the first's centre.
    let toward = (cam.centre - aim).normalize();
    let near = Cuboid::cube(aim + toward * 60.0, 20.0, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let a = render_solids(
        &cam,
        &[far.solid(200.0), near.solid(120.0)],
        25.0,
        &quiet(),
        &mut rng,
    );
    let b = render_solids(
        &cam,
        &[near.solid(120.0), far.solid(200.0)],
        25.0,
        &quiet(),
        &mut rng,
    );
    assert_eq!(a, b, "painter's order does not depend on the list's order");
    let grey = |p: Point3<f64>| {
        let q = cam.project(&p).expect("in front");
        a.get_pixel(q.x as u32, q.y as u32).0[0]
    };
    assert_eq!(grey(aim), 120, "the near block hides the far one's centre");
    // The far block still shows around the near one: its top face's back part.
    let away = Vector3::new(-toward.x, -toward.y, 0.0).normalize();
    assert_eq!(
        grey(aim + Vector3::new(0.0, 0.0, SIZE / 2.0) + away * 12.0),
        200
    );
    let covered = a.pixels().filter(|p| p.0[0] == 120).count();
    assert!(covered > 300, "{covered} pixels of the near block");
}

#[test]
fn a_dark_finger_in_front_of_a_block_darkens_it() {
    let aim = Point3::new(380.0, 0.0, 20.0);
    let cam = nominal_pair(&CamerasConfig::default(), aim)[1].clone();
    let white = Cuboid::cube(aim, SIZE, 0.2);
    let toward = (cam.centre - aim).normalize();
    let finger = Cuboid {
        centre: aim + toward * 60.0,
        half: Vector3::new(3.0, 5.0, 30.0),
        yaw: 0.0,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let alone = render_solids(&cam, &[white.solid(230.0)], 25.0, &quiet(), &mut rng);
    let hidden = render_solids(
        &cam,
        &[finger.solid(35.0), white.solid(230.0)],
        25.0,
        &quiet(),
        &mut rng,
    );
    let q = cam.project(&aim).expect("in front");
    let (x, y) = (q.x as u32, q.y as u32);
    assert_eq!(alone.get_pixel(x, y).0[0], 230);
    assert_eq!(
        hidden.get_pixel(x, y).0[0],
        35,
        "the opaque finger covers the block"
    );
    // The finger only darkens the block (and barely brightens the table).
    let mut darkened = 0;
    for (a, h) in alone.pixels().zip(hidden.pixels()) {
        let (a, h) = (i32::from(a.0[0]), i32::from(h.0[0]));
        assert!(h <= a.max(35), "{a} -> {h}");
        darkened += usize::from(a - h > 150);
    }
    assert!(darkened > 100, "{darkened} block pixels behind the finger");
}

#[test]
fn a_face_on_top_face_is_brighter_than_the_sides() {
    let config = BlocksConfig::default();
    let aim = Point3::new(380.0, 0.0, 20.0);
    let cube = Cuboid::cube(aim, SIZE, 0.4);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for cam in nominal_pair(&CamerasConfig::default(), aim) {
        let img = render_solids(
            &cam,
            &[cube.shaded_solid(|n| config.face_grey(n, 230.0))],
            25.0,
            &quiet(),
            &mut rng,
        );
        let grey = |p: Point3<f64>| {
            let q = cam.project(&p).expect("in front");
            img.get_pixel(q.x as u32, q.y as u32).0[0]
        };
        let top = grey(aim + Vector3::new(0.0, 0.0, SIZE / 2.0));
        assert_eq!(top, 230);
        // The centres of the side faces that face the camera.
        let (u, v) = cube.axes();
        let mut sides = 0;
        for n in [u, -u, v, -v] {
            let n3 = Vector3::new(n.x, n.y, 0.0);
            if n3.dot(&(cam.centre - aim)) > 0.0 {
                let g = grey(aim + n3 * (SIZE / 2.0));
                assert!((150..top).contains(&g), "side {n}: {g}");
                sides += 1;
            }
        }
        assert_eq!(sides, 2);
    }
}

/// Convex hull (gift wrapping) of a few points, counter-clockwise in image
/// coordinates' own orientation.
fn hull(points: &[nalgebra::Point2<f64>]) -> Vec<nalgebra::Point2<f64>> {
    let start = points
        .iter()
        .copied()
        .min_by(|a, b| a.x.total_cmp(&b.x))
        .expect("points");
    let mut out = vec![start];
    loop {
        let last = out[out.len() - 1];
        let mut next = points[0];
        for p in points {
            let turn = (next - last).perp(&(p - last));
            if next == last
                || turn < 0.0
                || (turn == 0.0 && (p - last).norm() > (next - last).norm())
            {
                next = *p;
            }
        }
        if next == start {
            return out;
        }
        out.push(next);
    }
}

#[test]
fn solid_coverage_is_exact_and_inner_edges_leave_no_seams() {
    let aim = Point3::new(380.0, 0.0, 20.0);
    let config = BlocksConfig::default();
    for (k, cam) in nominal_pair(&CamerasConfig::default(), aim)
        .into_iter()
        .enumerate()
    {
        let cube = Cuboid::cube(aim + Vector3::new(3.3, -7.1, 0.0), SIZE, 0.37 + k as f64);
        let corners: Vec<_> = cube
            .corners()
            .iter()
            .map(|p| cam.project(p).expect("in front"))
            .collect();
        let outline = hull(&corners);
        let n = outline.len();
        let area: f64 = (0..n)
            .map(|i| outline[i].coords.perp(&outline[(i + 1) % n].coords))
            .sum::<f64>()
            .abs()
            / 2.0;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // One grey: the coverage sum is the silhouette's area.
        let flat = render_solids(&cam, &[cube.solid(230.0)], 25.0, &quiet(), &mut rng);
        let coverage: f64 = flat
            .pixels()
            .map(|p| (f64::from(p.0[0]) - 25.0) / 205.0)
            .sum();
        assert!(
            (coverage - area).abs() / area < 0.002,
            "coverage {coverage} vs area {area}"
        );
        // Shaded: no pixel inside the silhouette dips below the darkest face.
        let shaded = render_solids(
            &cam,
            &[cube.shaded_solid(|n| config.face_grey(n, 230.0))],
            25.0,
            &quiet(),
            &mut rng,
        );
        let darkest = config
            .face_grey(&Vector3::new(-1.0, 0.0, 0.0), 230.0)
            .floor()
            - 1.0;
        let to_outline = |q: nalgebra::Point2<f64>| {
            (0..n)
                .map(|i| {
                    let (s, e) = (outline[i], outline[(i + 1) % n]);
                    let d = e - s;
                    let t = ((q - s).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                    (q - (s + d * t)).norm()
                })
                .fold(f64::INFINITY, f64::min)
        };
        for (x, y, p) in shaded.enumerate_pixels() {
            let v = f64::from(p.0[0]);
            if v > 26.0 && v < darkest.min(150.0) {
                let q = nalgebra::Point2::new(f64::from(x) + 0.5, f64::from(y) + 0.5);
                assert!(to_outline(q) < 0.75, "a seam at ({x}, {y}): {v}");
            }
        }
    }
}

#[test]
fn a_person_screen_keeps_more_layouts_and_each_shows_every_block_at_the_start() {
    let with = |screen: LayoutScreen, seed: u64| {
        let mut config = blocks_config();
        config.blocks.as_mut().expect("blocks").layout_screen = screen;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        SimRig::new(config.check(()).expect("valid"), &mut rng, seed).expect("sets up")
    };
    let (mut person, mut strict) = (0, 0);
    for seed in 0..20 {
        let p = with(LayoutScreen::Person, seed);
        person += p.setup_redraws;
        strict += with(LayoutScreen::Strict, seed).setup_redraws;
        // The kept layout: every block's corners inside both images.
        let blocks = p.blocks_state().expect("blocks scene").blocks;
        assert_eq!(blocks.len(), 3);
        for camera in p.cameras() {
            for b in &blocks {
                let cube = Cuboid::cube(b.centre, SIZE, b.yaw);
                for corner in cube.corners() {
                    let q = camera.project(&corner).expect("in front of the camera");
                    assert!(
                        camera.sees(&q, 0.0),
                        "seed {seed}: {corner} outside the image"
                    );
                }
            }
        }
    }
    // The strict screen rejects a superset: the same draws, more redrawn.
    assert!(
        person < strict,
        "person {person} vs strict {strict} redraws"
    );
}

#[test]
fn an_emulated_rtx_grips_over_the_line_where_the_scene_stops_the_fingers() {
    use uvs_rigs::rtx::{EmulatedRtx, EmulatorConfig, RtxRigConfig};
    let sim = rig(3);
    let open = sim.gripper_counts().expect("a gripper");
    let fast = EmulatorConfig {
        counts_per_sec_per_speed: 500.0,
        ..EmulatorConfig::default()
    };
    let mut emulated =
        EmulatedRtx::new(sim, &RtxRigConfig::default(), &fast, None).expect("emulated rig");
    let wire = |r: &EmulatedRtx| i32::from(r.emulator().lock().encoder_counts()[1][4]);
    assert_eq!(emulated.gripper_counts(), Some(open));
    assert_eq!(wire(&emulated), open);
    // Closed on nothing (the hand starts above the table): the fingers meet,
    // in the scene and then over the line.
    emulated.grip(GripperCommand::Close).expect("closes");
    let closed = emulated.sim().gripper_counts().expect("a gripper");
    assert!(closed < open / 4, "closed at {closed} of {open}");
    assert_eq!(emulated.gripper_counts(), Some(closed));
    assert_eq!(wire(&emulated), closed);
    emulated.grip(GripperCommand::Open).expect("opens");
    assert_eq!(
        (emulated.gripper_counts(), wire(&emulated)),
        (Some(open), open)
    );
    // One numeric go of controller 4 (0xA0 | 1 << 4) a grip.
    let goes = emulated
        .emulator()
        .lock()
        .received()
        .iter()
        .filter(|f| f.as_slice() == [0xB0])
        .count();
    assert_eq!(goes, 2);
}
