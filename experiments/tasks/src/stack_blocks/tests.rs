//! Phase tests without the simulator: a scripted world maps the encoder
//! counts to the features the block extractor emits (the hand point moves
//! by a fixed J, the fingertip line turns with the yaw by a known curve,
//! the blocks stand still), and each test checks the task's decisions in
//! one situation.

use super::blind::perspective_ratio;
use super::view::{BlockView, HandFeature, angle_diff, line_angle};
use super::zed_check::{ZedCheck, along_vertical, clean_pads, pad_motion};
use super::*;
use crate::StereoObservation;
use nalgebra::{DMatrix, DVector, Matrix3, Point2, Vector2, Vector3};
use uvs_controllers::{DampedLeastSquares, ParamGuard};
use uvs_estimators::ThreeProbe;
use uvs_rig_api::MotorSpec;
use uvs_vision::{
    FINGERS, FINGERTIP_0, FINGERTIP_1, HAND, HELD_SILHOUETTE, LONE_FINGERTIP, LineFeature,
    Observation, PointFeature,
};

const WIDTH: u32 = 768;
const HEIGHT: u32 = 576;
/// A block's image height, both images, pixels.
const BLOCK_PX: f64 = 40.0;
/// The fingertips' distance from their midpoint in the images, pixels.
const PAD_PX: f64 = 20.0;
const SHOULDER: usize = 0;
const ZED: usize = 2;
const YAW: usize = 3;

fn motor(name: &str, min: i32, max: i32) -> MotorSpec {
    MotorSpec {
        name: name.into(),
        min,
        max,
        max_step: 200,
    }
}

fn point(name: &str, at: Point2<f64>) -> PointFeature {
    PointFeature {
        name: name.into(),
        position: at,
        residual_px: 0.05,
        sigma_px: None,
    }
}

fn line(name: &str, start: Point2<f64>, end: Point2<f64>) -> LineFeature {
    LineFeature {
        name: name.into(),
        start,
        end,
        residual_px: 0.05,
    }
}

/// A segment through `at` at `deg` (image angle, v down).
fn segment(name: &str, at: Point2<f64>, deg: f64, half: f64) -> LineFeature {
    let d = Vector2::new(deg.to_radians().cos(), deg.to_radians().sin()) * half;
    line(name, at - d, at + d)
}

/// A p = (x_L, x_R, y_L) point's pixel in the left and the right image (the
/// right image's v is not in p: the left's stands for it).
fn pixels(p: Vector3<f64>) -> [Point2<f64>; 2] {
    let v = f64::from(HEIGHT) - p.z;
    [Point2::new(p.x, v), Point2::new(p.y, v)]
}

/// The scripted world.
struct World {
    motors: Vec<MotorSpec>,
    positions: Vec<i32>,
    /// Image motion of the hand point per count of shoulder, elbow, zed.
    j: Matrix3<f64>,
    /// The hand point at zero counts, in p.
    hand0: Vector3<f64>,
    /// The blocks' centres, in p (sorted by x_L).
    blocks: Vec<Vector3<f64>>,
    /// Each block's top edge's image angle on the table, degrees (both images).
    edges: Vec<f64>,
    /// The block held, its centre less the hand point, and the fingertip
    /// line's angle at the grasp (the block turns with it).
    held: Option<(usize, Vector3<f64>, f64)>,
    /// Both fingertips merge with block `.0` in both images while the zed
    /// is below `.1` counts: the extractor then sees no fingertips and
    /// reports that block as held.
    merged: Option<(usize, i32)>,
    /// The extractor lists the held block among the table blocks (no pad
    /// seen on it: its silhouette was cut from a block behind it).
    held_among_table_blocks: bool,
    /// The held block's whole silhouette's centroid less its centre, both
    /// images: reported as `held_silhouette` where set.
    held_silhouette: Option<Vector2<f64>>,
    /// Once grasped, the left image has no reading of the held block's
    /// shape (the pads and a finger in front hide its sides).
    held_shape_hidden_left: bool,
    /// Added to the left image's hand features (a mismeasurement).
    left_bias: Vector2<f64>,
    /// The wrist does not turn for yaw moves (its motor slips): the encoder
    /// counts them, the fingertip line stays.
    yaw_slips: bool,
    /// Yaw counts the wrist slipped through so far.
    slipped: i32,
    /// A block the open hand's fingertip touches in the left image, which
    /// the vision there reports as held.
    touched_left: Option<usize>,
    gripper: Option<i32>,
    /// The gripper's reading after a close.
    closes_on: i32,
    /// Below `.0` zed counts each zed count moves the hand `.1` times as
    /// far as above (the image motion per count changes on the way down).
    zed_gain_below: Option<(i32, f64)>,
}

/// The fingertip line's image angle at `yaw` counts: a turn not quite
/// linear in the counts (0.1 degrees a count at the start, more later), as
/// a perspective view of a turning line is.
fn finger_deg(yaw: i32) -> f64 {
    let m = f64::from(yaw);
    5.0 + 0.1 * m + 0.0002 * m * m
}

impl World {
    fn new() -> Self {
        let j = Matrix3::new(0.30, 0.05, 0.0, 0.10, -0.25, 0.01, 0.02, 0.05, 0.35);
        let blocks = vec![
            Vector3::new(300.0, 280.0, 150.0),
            Vector3::new(400.0, 380.0, 150.0),
            Vector3::new(500.0, 480.0, 150.0),
        ];
        let mut world = Self {
            motors: vec![
                motor("shoulder", -3000, 3000),
                motor("elbow", -3000, 3000),
                motor("zed", 0, 3000),
                motor("yaw", -1000, 1000),
            ],
            positions: vec![0, 0, 1000, 0],
            j,
            hand0: Vector3::zeros(),
            blocks,
            edges: vec![40.0, 25.0, 60.0],
            held: None,
            merged: None,
            held_among_table_blocks: false,
            held_silhouette: None,
            held_shape_hidden_left: false,
            left_bias: Vector2::zeros(),
            yaw_slips: false,
            slipped: 0,
            touched_left: None,
            gripper: Some(90),
            closes_on: 45,
            zed_gain_below: None,
        };
        // After the probes the hand is a little off the approach goal over
        // block 0 (two block heights above its centre).
        let probes = Vector3::new(60.0, 80.0, 1040.0);
        let goal = world.blocks[0] + Vector3::new(0.0, 0.0, 2.0 * BLOCK_PX);
        world.hand0 = goal - j * probes + Vector3::new(20.0, -15.0, 10.0);
        world
    }

    fn hand(&self) -> Vector3<f64> {
        let mut zed = f64::from(self.positions[ZED]);
        if let Some((below, gain)) = self.zed_gain_below {
            let below = f64::from(below);
            if zed < below {
                zed = below + (zed - below) * gain;
            }
        }
        let m = Vector3::new(
            f64::from(self.positions[0]),
            f64::from(self.positions[1]),
            zed,
        );
        self.hand0 + self.j * m
    }

    fn rig(&self) -> RigState<'_> {
        RigState {
            positions: &self.positions,
            motors: &self.motors,
            gripper: self.gripper,
        }
    }

    fn merged_with(&self) -> Option<usize> {
        self.merged
            .filter(|&(_, below)| self.positions[ZED] < below)
            .map(|(block, _)| block)
    }

    /// The fingertip line's image angle at the wrist's real turn.
    fn wrist_deg(&self) -> f64 {
        finger_deg(self.positions[YAW] - self.slipped)
    }

    /// Block `b`'s centre, in p.
    fn centre(&self, b: usize) -> Vector3<f64> {
        match self.held {
            Some((h, offset, _)) if h == b => self.hand() + offset,
            _ => self.blocks[b],
        }
    }

    /// Block `b`'s top edge's image angle, degrees.
    fn edge(&self, b: usize) -> f64 {
        match self.held {
            Some((h, _, at)) if h == b => self.edges[b] + self.wrist_deg() - at,
            _ => self.edges[b],
        }
    }

    fn side(&self, right: bool) -> Observation {
        let c = usize::from(right);
        let mut o = Observation::default();
        let mut index = 0;
        let held = self.held.map(|(b, ..)| b).or(self.merged_with());
        let touched = self.touched_left.filter(|_| !right && held.is_none());
        for b in 0..self.blocks.len() {
            let at = pixels(self.centre(b))[c];
            let vertical = Vector2::new(0.0, -BLOCK_PX);
            let top = at + vertical / 2.0;
            if (held == Some(b) || touched == Some(b)) && !self.held_among_table_blocks {
                if let Some(off) = self.held_silhouette {
                    o.points.push(point(HELD_SILHOUETTE, at + off));
                }
                if self.held_shape_hidden_left && !right && self.held.is_some() {
                    continue;
                }
                o.points.push(point("held_centroid", at));
                o.lines
                    .push(line("held_vertical", at - vertical / 2.0, top));
                o.lines
                    .push(segment("held_edge_0", top, self.edge(b), 15.0));
                continue;
            }
            let name = |part: &str| format!("block_{index}_{part}");
            o.points.push(point(&name("centroid"), at));
            o.lines
                .push(line(&name("vertical"), at - vertical / 2.0, top));
            o.lines
                .push(segment(&name("edge_0"), top, self.edge(b), 15.0));
            index += 1;
        }
        // Holding, the pads press on the block's sides: one blob with it.
        if held.is_none() {
            let bias = if right {
                Vector2::zeros()
            } else {
                self.left_bias
            };
            let mid = pixels(self.hand())[c] + bias;
            let a = self.wrist_deg().to_radians();
            let d = Vector2::new(a.cos(), a.sin()) * PAD_PX;
            o.points.push(point(FINGERTIP_0, mid - d));
            o.points.push(point(FINGERTIP_1, mid + d));
            o.points.push(point(HAND, mid));
            o.lines.push(line(FINGERS, mid - d, mid + d));
        }
        o
    }

    fn observe(&self) -> StereoObservation {
        StereoObservation {
            left: Ok(self.side(false)),
            right: Ok(self.side(true)),
            image_width: WIDTH,
            image_height: HEIGHT,
        }
    }

    fn apply(&mut self, decision: &Decision) {
        match decision {
            Decision::Move { delta, .. } => {
                for ((p, d), m) in self.positions.iter_mut().zip(delta).zip(&self.motors) {
                    assert!(d.abs() <= m.max_step, "{delta:?}");
                    *p += d;
                    assert!((m.min..=m.max).contains(p), "{delta:?} took {} out", m.name);
                }
                if self.yaw_slips {
                    self.slipped += delta[YAW];
                }
            }
            Decision::Grip(GripperCommand::Close) => {
                let hand = self.hand();
                self.held = (0..self.blocks.len())
                    .find(|&b| (self.blocks[b] - hand).amax() < 2.0)
                    .map(|b| (b, self.blocks[b] - hand, self.wrist_deg()));
                self.gripper = Some(self.closes_on);
            }
            Decision::Grip(GripperCommand::Open) => {
                if let Some((b, ..)) = self.held {
                    self.blocks[b] = self.centre(b);
                    self.edges[b] = self.edge(b);
                }
                self.held = None;
                self.gripper = Some(90);
            }
            Decision::Finish { .. } | Decision::Recapture | Decision::Reacquire => {}
        }
    }
}

fn task(params: StackBlocksParams) -> StackBlocks {
    StackBlocks::new(
        params.check(3).expect("valid parameters"),
        Box::new(ThreeProbe::new()),
        Box::new(DampedLeastSquares::default()),
    )
}

/// One capture and decision, carried out in the world.
fn step(task: &mut StackBlocks, world: &mut World) -> Decision {
    let observation = world.observe();
    let decision = task.decide(&observation, world.rig());
    world.apply(&decision);
    decision
}

/// Decide until `done` holds of the task's phase (at most `most` decisions),
/// returning the decisions.
fn run_until(
    task: &mut StackBlocks,
    world: &mut World,
    most: usize,
    done: impl Fn(&Phase) -> bool,
) -> Vec<Decision> {
    let mut decisions = Vec::new();
    while !done(&task.phase) {
        assert!(
            decisions.len() < most,
            "{decisions:?}; now {:?}",
            task.phase
        );
        let d = step(task, world);
        if let Decision::Finish { .. } = d {
            panic!("finished: {d:?} after {decisions:?}");
        }
        decisions.push(d);
    }
    decisions
}

fn yaw_turn(d: &Decision) -> Option<i32> {
    match d {
        Decision::Move { delta, .. } if delta[YAW] != 0 && delta[..YAW].iter().all(|&c| c == 0) => {
            Some(delta[YAW])
        }
        _ => None,
    }
}

fn zed_check(d: &Decision, counts: i32) -> bool {
    matches!(d, Decision::Move { delta, kind: MoveKind::Servo } if *delta == vec![0, 0, counts, 0])
}

/// The fingertip line's error to the nearest edge, left image, degrees.
fn yaw_error(world: &World) -> f64 {
    angle_diff(world.edges[0], finger_deg(world.positions[YAW]))
}

#[test]
fn the_probes_move_one_position_motor_at_a_time_then_the_yaw() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    let d = run_until(&mut t, &mut world, 5, |p| matches!(p, Phase::Approach));
    let (first_approach, probes) = d.split_last().expect("decisions");
    assert!(
        matches!(
            first_approach,
            Decision::Move {
                kind: MoveKind::Servo,
                ..
            }
        ),
        "{first_approach:?}"
    );
    let probes: Vec<Vec<i32>> = probes
        .iter()
        .map(|d| match d {
            Decision::Move {
                delta,
                kind: MoveKind::Probe,
            } => delta.clone(),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        probes,
        [
            vec![60, 0, 0, 0],
            vec![0, 80, 0, 0],
            vec![0, 0, 40, 0],
            vec![0, 0, 0, 80]
        ]
    );
    let j = t.servo.jacobian().expect("J from the probes");
    assert!((j - DMatrix::from_column_slice(3, 3, world.j.as_slice())).norm() < 1e-9);
    // The yaw probe measured the line's turn per count over its 80 counts.
    let probed = (finger_deg(80) - finger_deg(0)) / 80.0;
    assert!((t.yaw.gain[0] - probed).abs() < 1e-9, "{:?}", t.yaw.gain);
    assert_eq!(t.plan.order, [0, 2], "the middle block is the tower's base");
}

#[test]
fn a_block_the_open_fingertips_touch_in_one_image_is_planned_as_a_block_on_the_table() {
    let mut world = World::new();
    world.touched_left = Some(0);
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 5, |p| matches!(p, Phase::Approach));
    assert_eq!(t.scene.tracks.len(), 3, "three blocks in both images");
    assert_eq!(t.plan.order, [0, 2], "the middle block is the tower's base");
    let left = t.scene.tracks[0].expect("block 0 tracked").left;
    assert!((left - pixels(world.blocks[0])[0]).norm() < 1e-9, "{left}");
}

#[test]
fn the_approach_servos_the_fingertips_over_the_block_and_stops_within_tolerance() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 4, |p| matches!(p, Phase::YawProbe(_)));
    let moves = run_until(&mut t, &mut world, 10, |p| {
        !matches!(p, Phase::Approach | Phase::YawProbe(_))
    });
    let goal = world.blocks[0] + Vector3::new(0.0, 0.0, 2.0 * BLOCK_PX);
    let error = (goal - world.hand()).amax();
    assert!(error < 2.0, "{error} px off after {moves:?}");
    assert_eq!(t.plan.moves_per_block[0], moves.len());
    // The step that arrived also made the first turn.
    assert!(
        yaw_turn(moves.last().expect("moves")).is_some(),
        "{moves:?}"
    );
}

#[test]
fn the_yaw_loop_turns_toward_the_edge_and_stops_within_tolerance() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 15, |p| matches!(p, Phase::Align(_)));
    let mut errors = vec![yaw_error(&world)];
    let mut decisions = Vec::new();
    while matches!(t.phase, Phase::Align(_)) {
        let d = step(&mut t, &mut world);
        errors.push(yaw_error(&world));
        decisions.push(d);
        assert!(decisions.len() <= 8, "{decisions:?}");
    }
    let (last, turns) = decisions.split_last().expect("decisions");
    assert!(turns.iter().all(|d| yaw_turn(d).is_some()), "{turns:?}");
    // Each turn brings the line nearer the edge (the secant gain follows
    // the curve), and the last ends within the tolerance.
    let turned = &errors[..errors.len() - 1];
    assert!(
        turned.windows(2).all(|w| w[1].abs() < w[0].abs()),
        "{errors:?}"
    );
    assert!(turned.last().is_some_and(|e| e.abs() < 1.5), "{errors:?}");
    // Aligned: the zed check before the descent.
    assert!(zed_check(last, 160), "{last:?}");
    assert!(matches!(t.phase, Phase::Descend(_)));
}

#[test]
fn a_turn_that_does_not_show_keeps_the_measured_gain() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 15, |p| matches!(p, Phase::Align(_)));
    // The wrist slips: the next turn is counted but the line stays. A
    // measured turn of 0 degrees is no gain (dividing the error by it gave
    // a full-range swing), so the gain stays and the next turn is planned
    // by it as before.
    world.yaw_slips = true;
    // The edge 20 degrees on, the turns positive: a zero turn over
    // positive counts measured a gain of +0, the sign the secant accepts.
    world.edges[0] = world.wrist_deg() + 20.0;
    let first = yaw_turn(&step(&mut t, &mut world)).expect("a turn");
    let gain = t.yaw.gain;
    let second = yaw_turn(&step(&mut t, &mut world)).expect("another turn");
    assert_eq!(t.yaw.gain, gain);
    assert_eq!(second, first, "{first} then {second}");
}

#[test]
fn a_hand_whose_fingertips_merge_with_the_block_in_both_images_turns_from_above() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 15, |p| matches!(p, Phase::Align(_)));
    // One turn made; it has left the line off the edge, and now both
    // fingertips merge with the block in both images: no image shows the
    // line to turn by.
    assert!(yaw_error(&world).abs() > 1.5);
    world.merged = Some((0, world.positions[ZED] + 100));
    let check = step(&mut t, &mut world);
    assert!(zed_check(&check, 160), "the zed check first: {check:?}");
    assert!(matches!(t.phase, Phase::AlignAbove(_)));
    // Up there the fingertips stand clear of the block: the hand turns.
    let mut rest = Vec::new();
    while !matches!(t.phase, Phase::Blind(_)) {
        let d = step(&mut t, &mut world);
        assert!(!matches!(d, Decision::Finish { .. }), "{d:?}");
        rest.push(d);
        assert!(rest.len() <= 8, "{rest:?}");
    }
    let (descent, turns) = rest.split_last().expect("decisions");
    assert!(!turns.is_empty() && turns.iter().all(|d| yaw_turn(d).is_some()));
    assert!(yaw_error(&world).abs() < 1.5);
    // Then down, blind: no second zed check.
    let Decision::Move { delta, .. } = descent else {
        panic!("{descent:?}");
    };
    assert!(delta[ZED] < 0 && delta[YAW] == 0, "{delta:?}");
}

#[test]
fn the_zed_check_measures_the_zed_column() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 15, |p| matches!(p, Phase::Align(_)));
    // J is the probed one; put a wrong zed column in to see it measured.
    let mut wrong = t.servo.jacobian().expect("J").clone();
    wrong.set_column(ZED, &DVector::from_column_slice(&[0.1, 0.1, 0.2]));
    t.servo.set_jacobian(wrong);
    while matches!(t.phase, Phase::Align(_)) {
        step(&mut t, &mut world);
    }
    assert!(matches!(t.phase, Phase::Descend(_)));
    // The descent follows the measured column.
    step(&mut t, &mut world);
    let j = t.servo.jacobian().expect("J");
    let column = Vector3::new(j[(0, ZED)], j[(1, ZED)], j[(2, ZED)]);
    assert!(
        (column - world.j.column(ZED)).norm() < 1e-9,
        "{column} vs {}",
        world.j.column(ZED)
    );
}

#[test]
fn the_zed_check_keeps_only_the_motion_along_the_vertical_where_it_runs_off_it() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 5, |p| matches!(p, Phase::Approach));
    let observation = world.observe();
    let check = ZedCheck {
        before: world.hand(),
        column: ZED,
        counts: 160,
        pads: [false, true].map(|right| {
            clean_pads(
                StackBlocks::side(&observation, right).ok(),
                t.params.clean_pad_px,
            )
        }),
        vertical: Some(Vector3::new(0.0, 0.0, BLOCK_PX)),
        predicted: None,
    };
    world.positions[ZED] += 160;
    // Up there the left image mismeasures the fingertips by 8 px sideways:
    // the motion runs some 8 degrees off the vertical.
    world.left_bias = Vector2::new(8.0, 0.0);
    t.read_zed_check(&world.observe(), &check);
    let j = t.servo.jacobian().expect("J");
    let true_column = world.j.column(ZED);
    assert!(j[(0, ZED)].abs() < 1e-9, "x_L kept: {}", j.column(ZED));
    assert!((j[(2, ZED)] - true_column[2]).abs() < 1e-9);
    // Within the tolerance (here the true motion, 1.6 px in x_R over 56 px
    // up: 1.6 degrees off), the motion is kept as measured.
    world.left_bias = Vector2::zeros();
    t.read_zed_check(&world.observe(), &check);
    let j = t.servo.jacobian().expect("J");
    assert!(
        (j.column(ZED) - true_column).norm() < 1e-9,
        "{}",
        j.column(ZED)
    );
}

#[test]
fn a_descent_below_the_columns_range_is_refused_before_any_blind_move() {
    let mut world = World::new();
    // The column stands 40 counts above its lowest: the probe lifts it 40,
    // the check 160, and the descent needs some 390 down.
    world.motors[ZED].min = 960;
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 20, |p| matches!(p, Phase::Descend(_)));
    let d = step(&mut t, &mut world);
    let Decision::Finish { outcome, detail } = d else {
        panic!("{d:?}");
    };
    assert_eq!(outcome, Outcome::LawFailed);
    assert!(detail.contains("zed"), "{detail}");
    assert!(!matches!(t.phase, Phase::Blind(_)), "{:?}", t.phase);
    // Nothing of the plan was touched either: the block is still tracked.
    assert!(t.scene.tracks[0].is_some());
}

#[test]
fn blind_moves_come_in_pieces_the_per_move_bound_allows_and_end_where_j_says() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 5, |p| matches!(p, Phase::Approach));
    let dp = Vector3::new(0.0, 0.0, -150.0);
    let moves = t.blind_moves(&dp, world.rig()).expect("within range");
    assert!(moves.len() >= 3, "{moves:?}");
    assert!(
        moves
            .iter()
            .all(|m| m.iter().all(|c| c.abs() <= 200) && m[YAW] == 0)
    );
    let total: Vec<i32> = (0..3).map(|i| moves.iter().map(|m| m[i]).sum()).collect();
    let dm = Vector3::new(
        f64::from(total[0]),
        f64::from(total[1]),
        f64::from(total[2]),
    );
    assert!((world.j * dm - dp).amax() < 0.5, "{total:?}");
}

#[test]
fn the_descent_goes_down_blind_to_the_blocks_centre_then_closes_and_a_grip_on_nothing_is_a_missed_grasp()
 {
    let mut world = World::new();
    world.closes_on = 3;
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 20, |p| matches!(p, Phase::Descend(_)));
    let blind = run_until(&mut t, &mut world, 6, |p| matches!(p, Phase::Closed));
    assert_eq!(blind.last(), Some(&Decision::Grip(GripperCommand::Close)));
    let centre = world.blocks[0];
    assert!(
        (world.hand() - centre).amax() < 0.5,
        "{} vs {centre}",
        world.hand()
    );
    let d = step(&mut t, &mut world);
    assert!(
        matches!(
            d,
            Decision::Finish {
                outcome: Outcome::MissedGrasp,
                ..
            }
        ),
        "{d:?}"
    );
}

#[test]
fn a_descent_that_ends_short_of_the_blocks_centre_is_finished_before_the_grip() {
    // Each zed count moves the hand 0.7 times as far on the way down as in
    // the zed check above: the blind descent stops 30 % short, the
    // fingertips still seen apart from the block.
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 20, |p| matches!(p, Phase::Descend(_)));
    world.zed_gain_below = Some((world.positions[ZED], 0.7));
    let blind = run_until(&mut t, &mut world, 12, |p| matches!(p, Phase::Closed));
    assert_eq!(blind.last(), Some(&Decision::Grip(GripperCommand::Close)));
    // Down to the centre (not 30 % of the descent short); across, within the
    // pixel the shoulder and elbow's part of the descent leaves.
    let (hand, centre) = (world.hand(), world.blocks[0]);
    assert!((hand.z - centre.z).abs() < 0.5, "{hand} vs {centre}");
    assert!((hand - centre).amax() < 1.5, "{hand} vs {centre}");
    assert_eq!(
        t.snapshot().counts.recoveries.get("descent-finished"),
        Some(&1)
    );
}

#[test]
fn a_grasp_lifts_the_block_blind_clear_of_the_tower() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 30, |p| matches!(p, Phase::Closed));
    let before = world.hand();
    let lift = run_until(
        &mut t,
        &mut world,
        6,
        |p| matches!(p, Phase::Blind(b) if b.queue.is_empty()),
    );
    assert!(t.holding);
    // Lifted by lift_height (2) and the tower (one block), in block
    // heights, along the block's vertical, blind.
    let up = world.hand() - before;
    assert!((up.z - 3.0 * BLOCK_PX).abs() < 0.5, "{up} in {lift:?}");
    assert!(up.x.abs() < 0.5 && up.y.abs() < 0.5, "{up}");
}

#[test]
fn a_block_hidden_behind_another_is_where_it_was_last_seen() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    t.start(&world.observe(), world.rig()).expect("blocks");
    // Block 2 hidden in the right image (behind block 1).
    let mut observation = world.observe();
    if let Ok(right) = observation.right.as_mut() {
        right.points.retain(|p| !p.name.starts_with("block_2"));
        right.lines.retain(|l| !l.name.starts_with("block_2"));
    }
    let (l, r) = t.find(&observation, 2).expect("as last seen");
    assert_eq!(l.centroid, pixels(world.blocks[2])[0]);
    assert_eq!(r.centroid, pixels(world.blocks[2])[1]);
    // Moved out of the track radius, it is a different block.
    world.blocks[2].x += 100.0;
    world.blocks[2].y += 100.0;
    let (l, _) = t.find(&world.observe(), 2).expect("as last seen");
    assert_eq!(
        l.centroid,
        pixels(world.blocks[2] - Vector3::new(100.0, 100.0, 0.0))[0]
    );
}

#[test]
fn a_lone_fingertip_stands_for_the_midpoint_by_its_offset_as_last_seen() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    let first = world.observe();
    t.start(&first, world.rig()).expect("blocks");
    t.remember_pads(&first);
    // The hand moves; the left image now sees one fingertip only.
    world.positions[SHOULDER] += 50;
    let mut observation = world.observe();
    if let Ok(left) = observation.left.as_mut() {
        let pad = left.point(FINGERTIP_1).expect("pad").clone();
        left.points
            .retain(|p| ![FINGERTIP_0, FINGERTIP_1, HAND].contains(&p.name.as_str()));
        left.lines.clear();
        left.points.push(PointFeature {
            name: LONE_FINGERTIP.into(),
            ..pad
        });
    }
    let (feature, p) = t.hand(&observation).expect("hand");
    assert_eq!(feature, HandFeature::LoneFingertip);
    assert!((p - world.hand()).norm() < 1e-9, "{p} vs {}", world.hand());
}

#[test]
fn a_zed_move_is_measured_on_the_fingertip_seen_at_both_ends() {
    // Seen alone before (the other hidden), both after; the reference
    // (J's prediction) is 8 px off the true motion of (1, -47).
    let before = [Point2::new(532.0, 295.0)];
    let now = [Point2::new(533.0, 248.0), Point2::new(543.0, 203.0)];
    let m = pad_motion(&before, &now, Vector2::new(8.0, -57.0), 20.0);
    assert!(
        m.is_some_and(|m| (m - Vector2::new(1.0, -47.0)).norm() < 1e-9),
        "{m:?}"
    );
    // A pairing of different fingertips, off the reference by their
    // spacing, is no measurement.
    let far = pad_motion(&before, &now[1..], Vector2::new(1.0, -47.0), 20.0);
    assert!(far.is_none(), "{far:?}");
    assert!(pad_motion(&[], &now, Vector2::zeros(), 20.0).is_none());
}

#[test]
fn a_zed_motion_off_the_vertical_keeps_only_its_part_along_it() {
    let vertical = Vector3::new(2.0, -1.0, 50.0);
    // 1 px off over 57: within the tolerance, kept as measured.
    let near = Vector3::new(3.28, -1.14, 57.0);
    assert_eq!(along_vertical(near, vertical, 3.0), near);
    // 8 px sideways in the left image (x), as a mismeasured fingertip
    // gives: only the part along the vertical is kept.
    let off = Vector3::new(10.28, -1.14, 57.0);
    let kept = along_vertical(off, vertical, 3.0);
    assert!(kept.cross(&vertical).norm() < 1e-9, "{kept:?}");
    assert!((kept.dot(&vertical) - off.dot(&vertical)).abs() < 1e-9);
}

#[test]
fn line_angles_wrap_at_180_degrees() {
    assert!((angle_diff(179.0, 1.0) + 2.0).abs() < 1e-9);
    assert!((angle_diff(1.0, 179.0) - 2.0).abs() < 1e-9);
    assert!((angle_diff(100.0, 10.0) + 90.0).abs() < 1e-9);
    let a = line_angle(Point2::new(0.0, 0.0), Point2::new(-1.0, -1.0));
    assert!((a - 45.0).abs() < 1e-9, "{a}");
}

#[test]
fn the_held_block_is_carried_over_the_tower_turned_to_its_edge_lowered_blind_and_released() {
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 30, |p| matches!(p, Phase::Carry));
    let d = run_until(&mut t, &mut world, 60, |p| !matches!(p, Phase::Carry));
    // Carried over the tower: the turn to the tower's edge begins (the
    // block was grasped at its edge of 40 degrees, the tower's is 25).
    assert!(matches!(t.phase, Phase::Turn(_)), "{:?}", t.phase);
    assert!(yaw_turn(d.last().expect("moves")).is_some(), "{d:?}");
    let rest = run_until(&mut t, &mut world, 40, |p| matches!(p, Phase::Approach));
    assert_eq!(t.plan.step, 1, "on to the next block");
    let open = rest
        .iter()
        .position(|d| *d == Decision::Grip(GripperCommand::Open))
        .expect("released");
    // Before the release: the zed check, then the blind lowering, down.
    let check = rest[..open]
        .iter()
        .rposition(|d| zed_check(d, 160))
        .expect("a zed check over the tower");
    assert!(rest[check + 1..open].iter().all(|d| matches!(
        d,
        Decision::Move { delta, .. } if delta[ZED] < 0 && delta[YAW] == 0
    )));
    // Set down a release gap (0.15 block heights) above the tower's top,
    // centred within the carry's tolerance, turned to the tower's edge.
    let tower_top = world.blocks[1] + Vector3::new(0.0, 0.0, BLOCK_PX / 2.0);
    let bottom = world.blocks[0] - Vector3::new(0.0, 0.0, BLOCK_PX / 2.0);
    let gap = bottom - tower_top;
    assert!((gap.z - 0.15 * BLOCK_PX).abs() < 0.5, "{gap}");
    assert!(gap.x.abs() < 1.0 && gap.y.abs() < 1.0, "{gap}");
    assert!(angle_diff(world.edges[0], world.edges[1]).abs() < 1.5);
    // Then the hand is lifted blind and the wrist turned back.
    assert_eq!(world.positions[YAW], 0);
    assert!(!t.holding);
}

#[test]
fn a_held_block_listed_among_the_table_blocks_is_carried_up_to_the_tower() {
    // No pad seen on it: the block that moves is the held one, also within
    // a block and a half of the tower, where it ends up to be turned.
    let mut world = World::new();
    world.held_among_table_blocks = true;
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 30, |p| matches!(p, Phase::Carry));
    run_until(&mut t, &mut world, 60, |p| !matches!(p, Phase::Carry));
    assert!(matches!(t.phase, Phase::Turn(_)), "{:?}", t.phase);
    let over = world.centre(0) - world.centre(1);
    assert!(over.x.abs() < 2.0 && over.y.abs() < 2.0, "{over}");
}

#[test]
fn a_held_block_whose_outline_the_fingers_hide_in_one_image_is_carried_on_its_silhouette() {
    // Once grasped, the left image shows no reading of the held block's
    // shape, only the centroid of its whole silhouette (pads included),
    // off its centre: the offset taken at the grasp, from the block as seen
    // on the table, carries it up to the tower.
    let carried = |silhouette: Option<Vector2<f64>>| {
        let mut world = World::new();
        world.held_silhouette = silhouette;
        world.held_shape_hidden_left = true;
        let mut t = task(StackBlocksParams::default());
        for _ in 0..100 {
            if matches!(t.phase, Phase::Turn(_)) {
                break;
            }
            if let Decision::Finish { outcome, .. } = step(&mut t, &mut world) {
                return Err(outcome);
            }
        }
        let over = world.centre(0) - world.centre(1);
        Ok((t.phase.clone(), over))
    };
    let (phase, over) = carried(Some(Vector2::new(4.0, -6.0))).expect("carried");
    assert!(matches!(phase, Phase::Turn(_)), "{phase:?}");
    assert!(over.x.abs() < 2.0 && over.y.abs() < 2.0, "{over}");
    // Without the silhouette, the left image has no held block.
    assert_eq!(carried(None).map(|_| ()), Err(Outcome::LostFeatures));
}

#[test]
fn a_silhouette_that_puts_the_held_block_on_a_standing_block_is_not_the_held_one() {
    // The extractor takes a block on the table for the held one in the
    // left image: its silhouette, plus the offset, lands on that block's
    // track, and is not the held block.
    let mut world = World::new();
    world.held_silhouette = Some(Vector2::zeros());
    world.held_shape_hidden_left = true;
    let mut t = task(StackBlocksParams::default());
    run_until(&mut t, &mut world, 30, |p| matches!(p, Phase::Carry));
    // After a move J makes no prediction of (the zed check).
    t.servo.forget_move();
    let on_block_2 = pixels(world.blocks[2])[0];
    let mut observation = world.observe();
    let left = observation.left.as_mut().expect("left");
    for p in left.points.iter_mut().filter(|p| p.name == HELD_SILHOUETTE) {
        p.position = on_block_2;
    }
    assert!(t.held_views(&observation).is_err());
    assert!(t.held_views(&world.observe()).is_ok());
}

#[test]
fn a_block_is_tracked_within_its_own_image_height_small_or_large() {
    // Two blocks 30 px apart in the left image: as far as a block 20 px tall
    // is from its neighbour, but well inside one 80 px tall.
    let mut world = World::new();
    let mut t = task(StackBlocksParams::default());
    step(&mut t, &mut world);
    for (tall, apart) in [(20.0, true), (80.0, false)] {
        let view = BlockView {
            centroid: Point2::new(300.0, 300.0),
            vertical: Vector2::new(0.0, -tall),
            edges: [None, None],
        };
        t.scene.last_seen[0] = Some((view, view));
        let radius = t.track_radius(0, false);
        assert!((radius - tall).abs() < 1e-9, "{radius}");
        assert_eq!(30.0 > radius, apart, "{tall} px tall: radius {radius}");
    }
}

#[test]
fn a_block_that_fell_off_the_tower_is_seen_and_ends_the_trial_toppled() {
    let run = |fell: bool| {
        let mut world = World::new();
        let mut t = task(StackBlocksParams::default());
        run_until(&mut t, &mut world, 30, |p| matches!(p, Phase::Carry));
        run_until(&mut t, &mut world, 100, |p| matches!(p, Phase::Released));
        if fell {
            // Block 0, set down on the base (block 1), slid off onto the
            // table beside it.
            world.blocks[0] = world.blocks[1] + Vector3::new(2.5 * BLOCK_PX, 2.5 * BLOCK_PX, 0.0);
        }
        // The lift, the wrist turned back, then a look at the tower.
        for _ in 0..30 {
            let d = step(&mut t, &mut world);
            if matches!(d, Decision::Finish { .. }) || matches!(t.phase, Phase::Align(_)) {
                return Some(d);
            }
        }
        None
    };
    match run(true) {
        Some(Decision::Finish {
            outcome: Outcome::Toppled,
            detail,
        }) => assert!(detail.contains("2 expected"), "{detail}"),
        other => panic!("expected toppled, got {other:?}"),
    }
    // Standing, the tower is two blocks high: the task goes on to block 2.
    let standing = run(false);
    assert!(
        matches!(&standing, Some(d) if !matches!(d, Decision::Finish { .. })),
        "{standing:?}"
    );
}

#[test]
fn a_blind_move_on_a_nearly_singular_j_is_refused_before_anything_is_queued() {
    // J has all but lost its zed column: a 100 px descent asks for some
    // 1e10 counts, more than an i32 holds.
    let world = World::new();
    let mut t = task(StackBlocksParams::default());
    t.motors.position = vec![0, 1, 2];
    t.motors.yaw = Some(YAW);
    t.servo.set_jacobian(DMatrix::from_row_slice(
        3,
        3,
        &[0.3, 0.05, 0.0, 0.1, -0.25, 0.0, 0.02, 0.05, 1e-8],
    ));
    let err = t
        .blind_moves(&Vector3::new(0.0, 0.0, -100.0), world.rig())
        .expect_err("far outside the zed range");
    assert!(err.contains("zed") && err.contains("outside"), "{err}");
}

/// A block of image height `height_px` with its centre at image row `y`.
fn block_at(y: f64, height_px: f64) -> BlockView {
    BlockView {
        centroid: Point2::new(300.0, y),
        vertical: Vector2::new(0.0, -height_px),
        edges: [None, None],
    }
}

#[test]
fn a_lowering_toward_a_tower_seen_smaller_below_makes_less_than_its_plan() {
    // The held block 66 px high at row 200, the tower's top block 60 px at
    // row 416: the image height falls 6 px over 216 rows. The check's span
    // (56 px up from the start) is centred 28 rows below the held block, a
    // 140 px lowering 70 rows below it: 64.0/65.2 of the planned motion.
    let ratio = perspective_ratio(block_at(200.0, 66.0), block_at(416.0, 60.0), 56.0, 140.0)
        .expect("a ratio");
    let height = |rows: f64| 66.0 - 6.0 * rows / 216.0;
    assert!(
        (ratio - height(70.0) / height(28.0)).abs() < 1e-12,
        "{ratio}"
    );
    assert!(ratio < 1.0);
    // A box for a tower of two: its height per block is what counts.
    let two = perspective_ratio(block_at(200.0, 66.0), block_at(386.0, 120.0), 56.0, 140.0)
        .expect("a ratio");
    let height = |rows: f64| 66.0 - 6.0 * rows / 186.0;
    assert!((two - height(70.0) / height(28.0)).abs() < 1e-12, "{two}");
    // Seen alike, nothing changes.
    let same = perspective_ratio(block_at(200.0, 60.0), block_at(416.0, 60.0), 56.0, 140.0);
    assert_eq!(same, Some(1.0));
    // Less than a block apart in the image, or no check: no correction.
    assert_eq!(
        perspective_ratio(block_at(380.0, 66.0), block_at(416.0, 60.0), 56.0, 140.0),
        None
    );
    assert_eq!(
        perspective_ratio(block_at(200.0, 66.0), block_at(416.0, 60.0), 0.0, 140.0),
        None
    );
}
