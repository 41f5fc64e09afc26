//! The stacking scene on a [`SimRig`]: setting it up as a person laying
//! blocks for two cameras would, rendering it, and its truth for tests and
//! the vision's accuracy checks.

use super::arm::{Arm, ArmErrors, JOINT_NAMES, YAW};
use super::blocks::{BlockWorld, BlocksConfig, HandFrame, LayoutScreen, wrap_quarter};
use super::camera::{Camera, jittered_pair};
use super::faults::{self, MotorState};
use super::render::{Shown, Solid};
use super::{BlockPixels, BlocksPixels, BlocksState, Objects, SetupError, SimConfig, SimRig};
use crate::{MotorSpec, StereoFrame};
use nalgebra::{Point2, Point3, Vector2};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// A uniform draw in [-a, a] (no draw at all for a = 0, as the triangle scene does).
fn sym<R: Rng>(rng: &mut R, a: f64) -> f64 {
    if a > 0.0 {
        rng.random_range(-a..=a)
    } else {
        0.0
    }
}

/// The commanded joints' indices and their specs.
pub(super) fn motor_specs(config: &SimConfig, arm: &Arm) -> (Vec<usize>, Vec<MotorSpec>) {
    let commanded: Vec<usize> = config
        .motors
        .iter()
        .filter_map(|m| JOINT_NAMES.iter().position(|n| n == m))
        .collect();
    let specs = commanded
        .iter()
        .map(|&j| {
            let [min, max] = arm.range(j);
            MotorSpec {
                name: JOINT_NAMES[j].to_string(),
                min,
                max,
                max_step: config.arm.max_step_counts,
            }
        })
        .collect();
    (commanded, specs)
}

/// Real-valued counts rounded to whole counts, if every joint is in range.
fn whole_counts(arm: &Arm, q: &[f64; 4]) -> Option<[i32; 4]> {
    let mut out = [0i32; 4];
    for (j, v) in q.iter().enumerate() {
        if !v.is_finite() {
            return None;
        }
        out[j] = v.round() as i32;
        let [lo, hi] = arm.range(j);
        if out[j] < lo || out[j] > hi {
            return None;
        }
    }
    Some(out)
}

impl SimRig {
    /// Set up a stacking trial (`config.blocks` is set). Each attempt draws,
    /// in this order: the line's centre (uniform in the square
    /// `scene.region_size_mm` around `scene.region_centre_mm`), the line's
    /// turn off world y (up to `line_jitter_deg`), every block's yaw (uniform
    /// in [0, 90) deg), the free gaps between neighbours (uniform in
    /// `gap_mm`, measured along the line between the turned blocks'
    /// extents), the finger line's heading at the start (world y, turned by
    /// up to `scene.face_jitter_deg`), the arm's errors, the start point
    /// (`start_height_mm` above the table over the region centre, jittered by
    /// `scene.start_jitter_mm`) and the camera placement. An attempt is
    /// redrawn (counted in `setup_redraws`) unless the start pose is
    /// reachable, every block and both pads lie inside both images by the
    /// visibility margin at the start and with the hand over each block at
    /// `pregrasp_height_mm` (fingers as they are and turned square to the
    /// block), the blocks' silhouettes are `min_separation_px` apart in both
    /// images, and the hand can reach every block at grasp height, square to
    /// it, and `lift_mm` above a tower of all the blocks.
    pub(super) fn new_blocks<R: Rng>(
        config: SimConfig,
        scene_rng: &mut R,
        noise_seed: u64,
    ) -> Result<Self, SetupError> {
        let mut redraws = 0;
        loop {
            if let Some(mut rig) = Self::draw_blocks(&config, scene_rng, noise_seed)
                && rig.blocks_setup_ok()
            {
                rig.setup_redraws = redraws;
                return Ok(rig);
            }
            redraws += 1;
            if redraws >= config.max_setup_attempts {
                return Err(SetupError::NoBlocksLayout(redraws));
            }
        }
    }

    /// One draw of a stacking scene; `None` if the start pose is out of reach.
    fn draw_blocks<R: Rng>(config: &SimConfig, rng: &mut R, noise_seed: u64) -> Option<Self> {
        let b = config.blocks.clone()?;
        let s = &config.scene;
        let half = s.region_size_mm / 2.0;
        let centre = Vector2::new(
            s.region_centre_mm[0] + sym(rng, half),
            s.region_centre_mm[1] + sym(rng, half),
        );
        let line = FRAC_PI_2 + sym(rng, b.line_jitter_deg).to_radians();
        let yaws: Vec<f64> = (0..b.count)
            .map(|_| rng.random_range(0.0..FRAC_PI_2))
            .collect();
        let [g0, g1] = b.gap_mm;
        let gaps: Vec<f64> = (1..b.count).map(|_| rng.random_range(g0..=g1)).collect();
        let finger_facing = FRAC_PI_2 + sym(rng, s.face_jitter_deg).to_radians();
        let e = &config.arm_errors;
        let errors = ArmErrors {
            upper_arm_mm: sym(rng, e.link_mm),
            lower_arm_mm: sym(rng, e.link_mm),
            scale: std::array::from_fn(|_| sym(rng, e.scale)),
            zero_offset_deg: std::array::from_fn(|_| sym(rng, e.zero_offset_deg)),
        };
        let start = Point3::new(
            s.region_centre_mm[0] + sym(rng, s.start_jitter_mm),
            s.region_centre_mm[1] + sym(rng, s.start_jitter_mm),
            b.start_height_mm,
        );
        let aim = Point3::new(
            s.region_centre_mm[0],
            s.region_centre_mm[1],
            config.cameras.aim_height_mm,
        );
        let cameras = jittered_pair(&config.cameras, aim, rng);
        // Lay the blocks along the line, centred on its centre.
        let dir = Vector2::new(line.cos(), line.sin());
        let extent = |yaw: f64| b.size_mm * ((yaw - line).cos().abs() + (yaw - line).sin().abs());
        let mut along = vec![0.0];
        for i in 1..b.count {
            let prev = along[i - 1];
            along.push(prev + extent(yaws[i - 1]) / 2.0 + gaps[i - 1] + extent(yaws[i]) / 2.0);
        }
        let mid = along.last().copied().unwrap_or(0.0) / 2.0;
        let poses: Vec<(Point3<f64>, f64)> = along
            .iter()
            .zip(&yaws)
            .map(|(t, &yaw)| {
                let p = centre + dir * (t - mid);
                (Point3::new(p.x, p.y, b.size_mm / 2.0), yaw)
            })
            .collect();
        let arm = Arm::new(config.arm.clone(), errors);
        let q = whole_counts(&arm, &arm.inverse(&start, 0.0)?)?;
        let (commanded, specs) = motor_specs(config, &arm);
        let heading = arm.hand_pose(&q.map(f64::from)).heading;
        Some(Self {
            objects: Objects::Blocks(Box::new(BlockWorld::new(b, &poses))),
            cameras,
            config: config.clone(),
            arm,
            q,
            commanded,
            specs,
            hand_facing: (finger_facing, heading),
            collision: None,
            noise: ChaCha8Rng::seed_from_u64(noise_seed),
            fault_rng: faults::rng(noise_seed),
            motor: MotorState::default(),
            backdrop: None,
            optics: Default::default(),
            setup_redraws: 0,
        })
    }

    /// The checks of [`SimRig::new_blocks`].
    fn blocks_setup_ok(&self) -> bool {
        let Objects::Blocks(world) = &self.objects else {
            return true;
        };
        let b = world.config();
        let margin = self.config.visibility_margin_px;
        let visible = |pts: &[Point3<f64>]| {
            self.cameras.iter().all(|cam| {
                pts.iter()
                    .all(|p| cam.project(p).is_some_and(|q| cam.sees(&q, margin)))
            })
        };
        let pads = |frame: &HandFrame| -> Vec<Point3<f64>> {
            world
                .hand_parts(frame)
                .pads
                .iter()
                .flat_map(|p| p.corners())
                .collect()
        };
        let mut start: Vec<Point3<f64>> = pads(&self.hand_frame(&self.q_real()));
        for i in 0..world.blocks().len() {
            start.extend(world.cuboid(i).corners());
        }
        if !visible(&start) {
            return false;
        }
        let tower = b.count as f64 * b.size_mm + b.lift_mm;
        let strict = b.layout_screen == LayoutScreen::Strict;
        for (i, block) in world.blocks().iter().enumerate() {
            let c = block.centre;
            let Some(dir0) = self.finger_dir_unturned(&c) else {
                return false;
            };
            let square = dir0 + wrap_quarter(block.yaw - dir0);
            if self.counts_for_hand(&c, square).is_none() {
                return false;
            }
            if !strict {
                continue;
            }
            if self
                .counts_for_hand(&Point3::new(c.x, c.y, tower), square)
                .is_none()
            {
                return false;
            }
            let over = Point3::new(
                c.x,
                c.y,
                world.cuboid(i).top() + b.pregrasp_height_mm + b.pad_mm / 2.0,
            );
            let Some(dir0) = self.finger_dir_unturned(&over) else {
                return false;
            };
            for finger_dir in [dir0, dir0 + wrap_quarter(block.yaw - dir0)] {
                if !visible(&pads(&HandFrame {
                    point: over,
                    finger_dir,
                })) {
                    return false;
                }
            }
        }
        !strict
            || self.cameras.iter().all(|cam| {
                let hulls: Option<Vec<Vec<Point2<f64>>>> = (0..world.blocks().len())
                    .map(|i| {
                        let pts = world
                            .cuboid(i)
                            .corners()
                            .iter()
                            .map(|p| cam.project(p))
                            .collect::<Option<Vec<_>>>()?;
                        Some(convex_hull(&pts))
                    })
                    .collect();
                let Some(hulls) = hulls else {
                    return false;
                };
                (0..hulls.len()).all(|i| {
                    (i + 1..hulls.len())
                        .all(|j| polygon_distance(&hulls[i], &hulls[j]) >= b.min_separation_px)
                })
            })
    }

    /// The gripper's pose at real-valued counts `q`: the hand point (wrist axis,
    /// the pads' midpoint) and the finger line, which turns with the hand's
    /// heading from where it was drawn at the start.
    pub(super) fn hand_frame(&self, q: &[f64; 4]) -> HandFrame {
        let pose = self.arm.hand_pose(q);
        HandFrame {
            point: pose.point,
            finger_dir: self.hand_facing.0 + pose.heading - self.hand_facing.1,
        }
    }

    /// The finger line's heading with the hand point at `point` and the yaw
    /// motor at 0 counts; `None` out of reach.
    fn finger_dir_unturned(&self, point: &Point3<f64>) -> Option<f64> {
        let q = self.arm.inverse(point, 0.0)?;
        Some(self.hand_frame(&q).finger_dir)
    }

    /// The joint counts (zed, shoulder, elbow, yaw) that put the hand point at
    /// `point` with the finger line along `finger_dir` (radians from +x; the
    /// line is the same every half turn), in this trial's true kinematics,
    /// rounded to whole counts; `None` if out of reach or out of range.
    ///
    /// Truth, like [`crate::GroundTruth`]: for tests, scripted demonstrations
    /// and recordings, never for a controller. Feed the result to
    /// [`SimRig::set_joint_counts`] (no per-move bound) or split it into moves.
    pub fn counts_for_hand(&self, point: &Point3<f64>, finger_dir: f64) -> Option<[i32; 4]> {
        let mut q = self.arm.inverse(point, 0.0)?;
        let dir0 = self.hand_frame(&q).finger_dir;
        let mut turned = q;
        turned[YAW] += 1.0;
        let per_count = self.hand_frame(&turned).finger_dir - dir0;
        if per_count.abs() < 1e-12 {
            return None;
        }
        let delta = finger_dir - dir0;
        let delta = delta - PI * (delta / PI).round();
        q[YAW] = delta / per_count;
        whole_counts(&self.arm, &q)
    }

    /// Render both cameras' views of `solids` (painter's algorithm).
    pub(super) fn capture_solids(&mut self, solids: &[Solid]) -> StereoFrame {
        let bg = self.config.scene.background;
        let [left, right] = [0, 1].map(|i| {
            let camera = &self.cameras[i];
            self.optics[i].render(
                camera,
                Shown::Solids(solids),
                Self::under(&mut self.backdrop, i, camera, bg),
                &self.config.render,
                &mut self.noise,
            )
        });
        StereoFrame { left, right }
    }

    /// The stacking scene's blocks and the gripper; `None` for triangle scenes.
    pub fn block_world(&self) -> Option<&BlockWorld> {
        match &self.objects {
            Objects::Blocks(world) => Some(world),
            Objects::Triangles { .. } => None,
        }
    }

    /// The stacking scene's block poses, the held block, the opening and the
    /// gripper's pose; `None` for triangle scenes.
    pub fn blocks_state(&self) -> Option<BlocksState> {
        let world = self.block_world()?;
        Some(BlocksState {
            blocks: world.blocks().to_vec(),
            held: world.held(),
            opening_mm: world.opening_mm(),
            hand: self.hand_frame(&self.q_real()),
        })
    }

    /// Where the stacking scene's features truly appear in both images (noise
    /// free, with distortion): each block's centre, top-face centre and
    /// bottom-face centre, each pad's centre and the pads' midpoint; `None`
    /// for triangle scenes.
    pub fn true_block_points_px(&self) -> Option<BlocksPixels> {
        let world = self.block_world()?;
        let half = world.config().size_mm / 2.0;
        let both = |p: Point3<f64>| self.cameras.each_ref().map(|c: &Camera| c.project(&p));
        let blocks = world
            .blocks()
            .iter()
            .map(|b| BlockPixels {
                centre: both(b.centre),
                top: both(b.centre + nalgebra::Vector3::new(0.0, 0.0, half)),
                bottom: both(b.centre - nalgebra::Vector3::new(0.0, 0.0, half)),
            })
            .collect();
        let frame = self.hand_frame(&self.q_real());
        let pads = world.hand_parts(&frame).pads;
        Some(BlocksPixels {
            blocks,
            pads: self
                .cameras
                .each_ref()
                .map(|c| pads.map(|p| c.project(&p.centre))),
            pad_midpoint: both(frame.point),
        })
    }
}

/// The solids of a stacking scene: shaded blocks, white pads, dark fingers and palm.
pub(super) fn blocks_solids(world: &BlockWorld, hand: &HandFrame, white: f64) -> Vec<Solid> {
    let b: &BlocksConfig = world.config();
    let mut solids: Vec<Solid> = (0..world.blocks().len())
        .map(|i| world.cuboid(i).shaded_solid(|n| b.face_grey(n, white)))
        .collect();
    let parts = world.hand_parts(hand);
    solids.extend(parts.pads.iter().map(|p| p.solid(white)));
    solids.extend(
        parts
            .fingers
            .iter()
            .chain([&parts.palm])
            .map(|p| p.solid(b.dark)),
    );
    solids
}

/// Convex hull of points (Andrew's monotone chain), counter-clockwise in a
/// y-up frame. Eight corners a block: not worth a dependency.
fn convex_hull(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| (a - o).perp(&(b - o));
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(pts.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for p in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

/// Distance between two convex polygons, 0 if they overlap.
fn polygon_distance(a: &[Point2<f64>], b: &[Point2<f64>]) -> f64 {
    if super::blocks::footprint_overlap(a, b) > 0.0 {
        return 0.0;
    }
    let seg = |p: &Point2<f64>, s: &Point2<f64>, e: &Point2<f64>| {
        let d = e - s;
        let t = if d.norm_squared() > 0.0 {
            ((p - s).dot(&d) / d.norm_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p - (s + d * t)).norm()
    };
    let one_way = |x: &[Point2<f64>], y: &[Point2<f64>]| {
        x.iter()
            .flat_map(|p| (0..y.len()).map(move |i| (p, i)))
            .map(|(p, i)| seg(p, &y[i], &y[(i + 1) % y.len()]))
            .fold(f64::INFINITY, f64::min)
    };
    one_way(a, b).min(one_way(b, a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_and_distance() {
        let sq = |x: f64, y: f64| {
            vec![
                Point2::new(x, y),
                Point2::new(x + 1.0, y),
                Point2::new(x + 1.0, y + 1.0),
                Point2::new(x, y + 1.0),
                Point2::new(x + 0.5, y + 0.5),
            ]
        };
        let a = convex_hull(&sq(0.0, 0.0));
        assert_eq!(a.len(), 4, "{a:?}");
        let b = convex_hull(&sq(3.0, 0.0));
        assert!((polygon_distance(&a, &b) - 2.0).abs() < 1e-12);
        let c = convex_hull(&sq(0.5, 0.5));
        assert_eq!(polygon_distance(&a, &c), 0.0);
        let d = convex_hull(&sq(4.0, 5.0));
        assert!((polygon_distance(&a, &d) - 5.0).abs() < 1e-12);
    }
}
