//! The scene of the paper's second experiment (Fig. 3): white cubes on the
//! table, a two-finger gripper with white fingertip pads, and the contact rules
//! that decide what happens when the fingers close and open.
//!
//! Everything here is pure geometry (no arm, no cameras, no rendering), so the
//! rules can be tested on their own; [`super::SimRig`] feeds it the hand's pose
//! along every path it follows.
//!
//! Every solid is a *vertical prism*: a box turned about the vertical axis only
//! ([`Cuboid`]). Two such boxes overlap exactly when their vertical ranges and
//! their footprints overlap, so their penetration depth is the smaller of the
//! vertical overlap and the footprints' separating-axis overlap (both exact for
//! convex shapes).
//!
//! The gripper ([`BlockWorld::hand_parts_at`]): the hand point is the midpoint
//! between the two white fingertip pads (cubes of `pad_mm`), on the wrist yaw
//! axis; the pads' inner faces are the opening apart along the finger line, so
//! their centres lie at ±(opening + pad) / 2. Dark fingers stand on the pads
//! and a dark palm joins their tops. Yaw turns all of it about the hand point.
//!
//! The rules, in short (see [`BlockWorld::close`] and [`BlockWorld::open`]):
//! - Closing on a block grasps it only when the fingertip pads lie wholly on
//!   its side faces, the finger line is within `yaw_tolerance_deg` of a face
//!   normal and the hand is within `centring_tolerance_mm` of the block's centre
//!   across the finger line. The block then snaps square and centred between
//!   the pads and moves rigidly with the hand (blocks resting on it ride along).
//! - A failed close that touched the block pushes it: it turns half-way toward
//!   the fingers and squirts out sideways (across the finger line) until it
//!   clears the closed fingertips. The gripper closes to 0.
//! - Opening releases a held block: it falls straight down onto the highest
//!   support under its footprint. On a block it stays only if its centre is
//!   within `place_tolerance_mm` of the lower block's top-face centre and it
//!   fell at most `max_drop_mm`; otherwise it topples and comes to rest on the
//!   table beside the tower. Released over the table from higher than
//!   `max_drop_mm` it is recorded as dropped (it lands straight below).

use super::render::{Face, Solid};
use crate::{BlockEvent, BlocksTruth, Collision};
use nalgebra::{Point2, Point3, Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;
use uvs_params::{ParamError, ParamGuard};

/// The stacking scene: blocks, gripper and contact rules (TOML `[rig.blocks]`).
///
/// The blocks are laid in a rough line across the robot's front (along world
/// y, turned by up to `line_jitter_deg`), so their left-to-right order is the
/// same in both cameras (each camera stands at ±azimuth around +x and sees
/// world y run left to right); block 0 is the leftmost in both images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct BlocksConfig {
    /// Side of each cube, mm.
    pub size_mm: f64,
    /// Number of blocks.
    pub count: usize,
    /// Free gap between neighbouring blocks, uniformly drawn in this range:
    /// measured along the line between the turned blocks' extents on it, mm.
    pub gap_mm: [f64; 2],
    /// The line of blocks runs along world y turned by a uniform angle of up
    /// to this much either way, degrees (keeps the left-to-right order the
    /// same in both images).
    pub line_jitter_deg: f64,
    /// Gripper opening after Open: the gap between the pads' inner faces, mm.
    pub open_mm: f64,
    /// The gripper's largest opening (its mechanical stop), mm.
    pub max_opening_mm: f64,
    /// Gripper encoder counts per mm of opening (RTX.md: about 14.7).
    pub counts_per_mm: f64,
    /// Side of the white fingertip pads (cubes), mm.
    pub pad_mm: f64,
    /// Thickness of the dark fingers along the finger line, mm.
    pub finger_width_mm: f64,
    /// Length of the dark fingers above the pads, mm.
    pub finger_length_mm: f64,
    /// Height of the dark palm that joins the fingers at the top, mm.
    pub palm_height_mm: f64,
    /// Grey level of the fingers and the palm (they are opaque).
    pub dark: f64,
    /// Shading: fraction of a face's brightness that does not depend on the
    /// light (1 = every face as bright as the top).
    pub ambient: f64,
    /// Shading: the light comes from this azimuth (from +x toward +y), degrees.
    pub light_azimuth_deg: f64,
    /// Shading: the light is tilted this far from straight above, degrees
    /// (below 45 so the top face is the brightest).
    pub light_tilt_deg: f64,
    /// A grasp needs the finger line within this of a face normal, degrees.
    pub yaw_tolerance_deg: f64,
    /// A grasp needs the hand point within this of the block's centre across
    /// the finger line, mm.
    pub centring_tolerance_mm: f64,
    /// A released block stays on the one below only if its centre is within
    /// this of the lower block's top-face centre (horizontally), mm.
    pub place_tolerance_mm: f64,
    /// A released block falling further than this topples (onto a block) or
    /// is dropped (onto the table), mm.
    pub max_drop_mm: f64,
    /// The hand point starts this high above the table, over the region, mm.
    pub start_height_mm: f64,
    /// Setup only, the strict screen: with the hand over each block, its pads
    /// this high above the block's top, every pad must be inside both images, mm.
    pub pregrasp_height_mm: f64,
    /// Setup only, the strict screen: every block must be reachable with the
    /// hand point this far above the top of a tower of all the blocks, mm.
    pub lift_mm: f64,
    /// Setup only, the strict screen: blocks' silhouettes must be at least
    /// this far apart in both images at the start, pixels.
    pub min_separation_px: f64,
    /// Which drawn layouts a trial keeps (the rest are drawn again, counted
    /// in `setup_redraws`).
    pub layout_screen: LayoutScreen,
}

/// How drawn stacking layouts are screened before a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "kebab-case")]
pub enum LayoutScreen {
    /// As a person arranges the blocks: the start pose reachable, every
    /// block and both pads inside both images at the start, and every block
    /// within reach at grasp height, square to it (the gaps keep blocks
    /// from touching). The default: nothing else is screened with the
    /// simulator's truth.
    #[default]
    Person,
    /// Also what the task was first measured with: the pads inside both
    /// images with the hand over each block (`pregrasp_height_mm`), the
    /// silhouettes `min_separation_px` apart in both images, and every
    /// block reachable `lift_mm` above a tower of all of them.
    Strict,
}

impl Default for BlocksConfig {
    fn default() -> Self {
        Self {
            size_mm: 40.0,
            count: 3,
            gap_mm: [40.0, 70.0],
            line_jitter_deg: 20.0,
            open_mm: 70.0,
            max_opening_mm: 90.0,
            counts_per_mm: 14.7,
            pad_mm: 10.0,
            finger_width_mm: 6.0,
            finger_length_mm: 60.0,
            palm_height_mm: 20.0,
            dark: 35.0,
            ambient: 0.7,
            light_azimuth_deg: 20.0,
            light_tilt_deg: 35.0,
            yaw_tolerance_deg: 10.0,
            centring_tolerance_mm: 8.0,
            place_tolerance_mm: 12.0,
            max_drop_mm: 15.0,
            start_height_mm: 180.0,
            pregrasp_height_mm: 60.0,
            lift_mm: 80.0,
            min_separation_px: 8.0,
            layout_screen: LayoutScreen::Person,
        }
    }
}

impl ParamGuard for BlocksConfig {
    type Context = ();

    /// Check values a trial cannot run with; the error names the key,
    /// relative to the blocks' table (`size_mm`).
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        let bad = |key: &str, why: String| Err(ParamError::new(key, why));
        for (key, v) in [
            ("size_mm", self.size_mm),
            ("open_mm", self.open_mm),
            ("max_opening_mm", self.max_opening_mm),
            ("counts_per_mm", self.counts_per_mm),
            ("pad_mm", self.pad_mm),
            ("finger_width_mm", self.finger_width_mm),
            ("finger_length_mm", self.finger_length_mm),
            ("palm_height_mm", self.palm_height_mm),
            ("start_height_mm", self.start_height_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("must be a positive number, got {v}"));
            }
        }
        for (key, v) in [
            ("line_jitter_deg", self.line_jitter_deg),
            ("yaw_tolerance_deg", self.yaw_tolerance_deg),
            ("centring_tolerance_mm", self.centring_tolerance_mm),
            ("place_tolerance_mm", self.place_tolerance_mm),
            ("max_drop_mm", self.max_drop_mm),
            ("pregrasp_height_mm", self.pregrasp_height_mm),
            ("lift_mm", self.lift_mm),
            ("min_separation_px", self.min_separation_px),
            ("light_tilt_deg", self.light_tilt_deg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, format!("must be zero or positive, got {v}"));
            }
        }
        if self.count == 0 {
            return bad("count", "needs at least one block".into());
        }
        let [g0, g1] = self.gap_mm;
        if !(g0.is_finite() && g1.is_finite() && g0 > 0.0 && g0 <= g1) {
            return bad(
                "gap_mm",
                format!(
                    "must be [low, high] with 0 < low <= high (blocks must not touch), got [{g0}, {g1}]"
                ),
            );
        }
        if self.line_jitter_deg >= 45.0 {
            return bad(
                "line_jitter_deg",
                format!(
                    "must be below 45 so the blocks' left-to-right order is the same in both images, got {}",
                    self.line_jitter_deg
                ),
            );
        }
        if !(self.size_mm < self.open_mm && self.open_mm <= self.max_opening_mm) {
            return bad(
                "open_mm",
                format!(
                    "needs size_mm < open_mm <= max_opening_mm, got {} < {} <= {}",
                    self.size_mm, self.open_mm, self.max_opening_mm
                ),
            );
        }
        if self.pad_mm >= self.size_mm {
            return bad(
                "pad_mm",
                format!(
                    "a pad must be smaller than a block's side face ({} mm), got {}",
                    self.size_mm, self.pad_mm
                ),
            );
        }
        if self.yaw_tolerance_deg > 45.0 {
            return bad(
                "yaw_tolerance_deg",
                format!(
                    "must be at most 45 (a cube's faces repeat every 90), got {}",
                    self.yaw_tolerance_deg
                ),
            );
        }
        if self.light_tilt_deg >= 45.0 {
            return bad(
                "light_tilt_deg",
                format!(
                    "must be below 45 so the top face is the brightest, got {}",
                    self.light_tilt_deg
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.ambient) {
            return bad(
                "ambient",
                format!("must be in [0, 1], got {}", self.ambient),
            );
        }
        for (key, v) in [
            ("dark", self.dark),
            ("light_azimuth_deg", self.light_azimuth_deg),
        ] {
            if !v.is_finite() {
                return bad(key, format!("must be a number, got {v}"));
            }
        }
        if !(0.0..=255.0).contains(&self.dark) {
            return bad(
                "dark",
                format!("must be a grey level in [0, 255], got {}", self.dark),
            );
        }
        Ok(())
    }
}

impl BlocksConfig {
    /// The grey level of a block face with outward normal `normal`, for blocks
    /// whose top face renders as `white`: Lambert shading with the light from
    /// above, scaled so the top face is exactly `white`.
    pub fn face_grey(&self, normal: &Vector3<f64>, white: f64) -> f64 {
        let (az, tilt) = (
            self.light_azimuth_deg.to_radians(),
            self.light_tilt_deg.to_radians(),
        );
        let light = Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos());
        let lambert =
            |n: &Vector3<f64>| self.ambient + (1.0 - self.ambient) * n.dot(&light).max(0.0);
        white * lambert(&normal.normalize()) / lambert(&Vector3::z())
    }
}

/// A box turned about the vertical axis only (every solid of the scene).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cuboid {
    /// The box's centre, mm.
    pub centre: Point3<f64>,
    /// Half extents along its own x axis (at `yaw`), its own y axis, and z, mm.
    pub half: Vector3<f64>,
    /// Heading of its own x axis, radians from world +x toward +y.
    pub yaw: f64,
}

impl Cuboid {
    /// A cube of side `size` with its centre at `centre`.
    pub fn cube(centre: Point3<f64>, size: f64, yaw: f64) -> Self {
        Self {
            centre,
            half: Vector3::repeat(size / 2.0),
            yaw,
        }
    }

    /// Its own horizontal axes (x, y) in the world.
    pub fn axes(&self) -> (Vector2<f64>, Vector2<f64>) {
        let (s, c) = self.yaw.sin_cos();
        (Vector2::new(c, s), Vector2::new(-s, c))
    }

    /// Height of the bottom face, mm.
    pub fn bottom(&self) -> f64 {
        self.centre.z - self.half.z
    }

    /// Height of the top face, mm.
    pub fn top(&self) -> f64 {
        self.centre.z + self.half.z
    }

    /// The footprint's corners, counter-clockwise seen from above.
    pub fn footprint(&self) -> [Point2<f64>; 4] {
        let (u, v) = self.axes();
        let c = Point2::new(self.centre.x, self.centre.y);
        let (a, b) = (u * self.half.x, v * self.half.y);
        [c - a - b, c + a - b, c + a + b, c - a + b]
    }

    /// The eight corners: the bottom four (as [`Cuboid::footprint`]), then the top four.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let f = self.footprint();
        let (lo, hi) = (self.bottom(), self.top());
        std::array::from_fn(|i| {
            let p = f[i % 4];
            Point3::new(p.x, p.y, if i < 4 { lo } else { hi })
        })
    }

    /// How deep the two boxes overlap, mm (positive), or `None` if they are
    /// apart or only touch.
    pub fn penetration(&self, other: &Cuboid) -> Option<f64> {
        let vertical = self.top().min(other.top()) - self.bottom().max(other.bottom());
        let across = footprint_overlap(&self.footprint(), &other.footprint());
        let depth = vertical.min(across);
        (depth > 0.0).then_some(depth)
    }

    /// The box as a renderable solid, every face of one grey level.
    pub fn solid(&self, grey: f64) -> Solid {
        self.shaded_solid(|_| grey)
    }

    /// The box as a renderable solid, each face's grey level given by its outward normal.
    pub fn shaded_solid(&self, grey: impl Fn(&Vector3<f64>) -> f64) -> Solid {
        let c = self.corners();
        // Counter-clockwise seen from outside.
        let faces: [([usize; 4], Vector3<f64>); 6] = {
            let (u, v) = self.axes();
            let (u, v) = (Vector3::new(u.x, u.y, 0.0), Vector3::new(v.x, v.y, 0.0));
            [
                ([4, 5, 6, 7], Vector3::z()),
                ([0, 3, 2, 1], -Vector3::z()),
                ([0, 1, 5, 4], -v),
                ([1, 2, 6, 5], u),
                ([2, 3, 7, 6], v),
                ([3, 0, 4, 7], -u),
            ]
        };
        Solid {
            faces: faces
                .iter()
                .map(|(idx, n)| Face {
                    corners: idx.iter().map(|&i| c[i]).collect(),
                    grey: grey(n),
                })
                .collect(),
        }
    }
}

/// Separating-axis overlap of two convex footprints (corners in order): the
/// smallest overlap over every edge normal of both, mm. Positive: they overlap
/// by that much (the exact penetration depth); zero or negative: apart.
pub fn footprint_overlap(a: &[Point2<f64>], b: &[Point2<f64>]) -> f64 {
    let mut least = f64::INFINITY;
    for poly in [a, b] {
        for i in 0..poly.len() {
            let e = poly[(i + 1) % poly.len()] - poly[i];
            let n = Vector2::new(-e.y, e.x);
            let len = n.norm();
            if len < 1e-12 {
                continue;
            }
            let n = n / len;
            let range = |p: &[Point2<f64>]| {
                p.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
                        let d = q.coords.dot(&n);
                        (lo.min(d), hi.max(d))
                    })
            };
            let (a0, a1) = range(a);
            let (b0, b1) = range(b);
            least = least.min(a1.min(b1) - a0.max(b0));
        }
    }
    least
}

/// Wrap an angle to (-π/4, π/4]: a cube's faces repeat every quarter turn.
pub fn wrap_quarter(a: f64) -> f64 {
    let q = FRAC_PI_2;
    a - q * (a / q).round()
}

/// What a block rests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Support {
    /// The table.
    Table,
    /// Another block (its index).
    Block(usize),
    /// Nothing: the gripper holds it (or it rides on the held block).
    Hand,
}

/// One block's pose and support.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BlockState {
    /// The cube's centre, mm.
    pub centre: Point3<f64>,
    /// Heading of one of its faces' normals, radians from +x (a cube looks the
    /// same every quarter turn).
    pub yaw: f64,
    /// What it rests on.
    pub support: Support,
}

/// Where the gripper is at one instant: its hand point and finger line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandFrame {
    /// The hand point: the midpoint between the fingertip pads, on the wrist
    /// yaw axis, mm.
    pub point: Point3<f64>,
    /// Heading of the finger line (pad to pad), radians from +x.
    pub finger_dir: f64,
}

impl HandFrame {
    /// The finger line's direction and the horizontal direction across it.
    fn axes(&self) -> (Vector3<f64>, Vector3<f64>) {
        let (s, c) = self.finger_dir.sin_cos();
        (Vector3::new(c, s, 0.0), Vector3::new(-s, c, 0.0))
    }

    /// A hand-frame offset (along the finger line, across it, up) in the world.
    fn world_of(&self, local: &Vector3<f64>) -> Point3<f64> {
        let (u, v) = self.axes();
        self.point + u * local.x + v * local.y + Vector3::z() * local.z
    }

    /// A world point in the hand frame (along, across, up).
    fn local_of(&self, p: &Point3<f64>) -> Vector3<f64> {
        let (u, v) = self.axes();
        let d = p - self.point;
        Vector3::new(d.dot(&u), d.dot(&v), d.z)
    }
}

/// The gripper's solids at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandParts {
    /// The white fingertip pads, at -/+ along the finger line.
    pub pads: [Cuboid; 2],
    /// The dark fingers standing on the pads.
    pub fingers: [Cuboid; 2],
    /// The dark palm joining the fingers' tops.
    pub palm: Cuboid,
}

impl HandParts {
    /// Every part, pads first.
    pub fn all(&self) -> [Cuboid; 5] {
        [
            self.pads[0],
            self.pads[1],
            self.fingers[0],
            self.fingers[1],
            self.palm,
        ]
    }
}

/// A block held in the fingers and the blocks riding on it.
#[derive(Debug, Clone, PartialEq)]
struct Held {
    /// The block between the fingers.
    block: usize,
    /// Every carried block (the held one first) with its centre in the hand
    /// frame and its yaw relative to the finger line.
    carried: Vec<(usize, Vector3<f64>, f64)>,
}

/// The blocks, the gripper's opening and what happened: the contact rules.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockWorld {
    config: BlocksConfig,
    blocks: Vec<BlockState>,
    opening_mm: f64,
    held: Option<Held>,
    events: Vec<BlockEvent>,
}

/// Steps of the fingertips' sweep when the gripper opens, mm.
const OPEN_STEP_MM: f64 = 1.0;
/// Slack in height comparisons (a block resting on another touches it), mm.
const EPS_MM: f64 = 1e-6;
/// A block squirted out by the fingers ends this far clear of them, mm.
const PUSH_CLEARANCE_MM: f64 = 0.5;
/// A falling block lands on a block whose top is up to this much above its
/// bottom (it sank in less than a collision), mm.
const SUPPORT_SLACK_MM: f64 = 1.0;

impl BlockWorld {
    /// Blocks at `poses` (centre, yaw), all resting on the table, with the
    /// gripper open to `open_mm`. Poses are taken as given (setup draws them
    /// apart).
    pub fn new(config: BlocksConfig, poses: &[(Point3<f64>, f64)]) -> Self {
        let blocks = poses
            .iter()
            .map(|&(centre, yaw)| BlockState {
                centre,
                yaw,
                support: Support::Table,
            })
            .collect();
        Self {
            opening_mm: config.open_mm,
            config,
            blocks,
            held: None,
            events: Vec::new(),
        }
    }

    /// The config.
    pub fn config(&self) -> &BlocksConfig {
        &self.config
    }

    /// Every block, by index.
    pub fn blocks(&self) -> &[BlockState] {
        &self.blocks
    }

    /// The gap between the pads' inner faces, mm.
    pub fn opening_mm(&self) -> f64 {
        self.opening_mm
    }

    /// The block between the fingers, if any.
    pub fn held(&self) -> Option<usize> {
        self.held.as_ref().map(|h| h.block)
    }

    /// What happened to the blocks so far, in order.
    pub fn events(&self) -> &[BlockEvent] {
        &self.events
    }

    /// The gripper's encoder counts: its opening times counts per mm.
    pub fn gripper_counts(&self) -> i32 {
        (self.opening_mm * self.config.counts_per_mm).round() as i32
    }

    /// Block `i`'s solid.
    pub fn cuboid(&self, i: usize) -> Cuboid {
        let b = &self.blocks[i];
        Cuboid::cube(b.centre, self.config.size_mm, b.yaw)
    }

    /// Whether block `i` moves with the hand (held, or riding on the held block).
    pub fn is_carried(&self, i: usize) -> bool {
        self.held
            .as_ref()
            .is_some_and(|h| h.carried.iter().any(|c| c.0 == i))
    }

    /// The gripper's solids at `hand` with the current opening.
    pub fn hand_parts(&self, hand: &HandFrame) -> HandParts {
        self.hand_parts_at(hand, self.opening_mm)
    }

    /// The gripper's solids at `hand` opened to `opening` mm. The pads' inner
    /// faces are `opening` apart, centred on the hand point; the fingers stand
    /// on the pads' centres, the palm on the fingers.
    pub fn hand_parts_at(&self, hand: &HandFrame, opening: f64) -> HandParts {
        let c = &self.config;
        let yaw = hand.finger_dir;
        let reach = opening / 2.0 + c.pad_mm / 2.0;
        let at = |along: f64, up: f64| hand.world_of(&Vector3::new(along, 0.0, up));
        let pad = |s: f64| Cuboid {
            centre: at(s * reach, 0.0),
            half: Vector3::repeat(c.pad_mm / 2.0),
            yaw,
        };
        let finger = |s: f64| Cuboid {
            centre: at(s * reach, c.pad_mm / 2.0 + c.finger_length_mm / 2.0),
            half: Vector3::new(
                c.finger_width_mm / 2.0,
                c.pad_mm / 2.0,
                c.finger_length_mm / 2.0,
            ),
            yaw,
        };
        HandParts {
            pads: [pad(-1.0), pad(1.0)],
            fingers: [finger(-1.0), finger(1.0)],
            palm: Cuboid {
                centre: at(
                    0.0,
                    c.pad_mm / 2.0 + c.finger_length_mm + c.palm_height_mm / 2.0,
                ),
                half: Vector3::new(
                    c.max_opening_mm / 2.0 + c.pad_mm,
                    c.pad_mm / 2.0,
                    c.palm_height_mm / 2.0,
                ),
                yaw,
            },
        }
    }

    /// Where the carried blocks are with the hand at `hand`: (index, centre, yaw).
    pub fn carried_at(&self, hand: &HandFrame) -> Vec<(usize, Point3<f64>, f64)> {
        self.held.as_ref().map_or_else(Vec::new, |h| {
            h.carried
                .iter()
                .map(|(i, local, rel)| (*i, hand.world_of(local), hand.finger_dir + rel))
                .collect()
        })
    }

    /// The hand point the task servoes: the pads' midpoint with the hand
    /// empty, the held block's bottom-face centre when holding one (it goes
    /// to the top-face centre of the tower, [`BlockWorld::target_point`]).
    pub fn hand_point(&self, hand: &HandFrame) -> Point3<f64> {
        match &self.held {
            Some(h) => {
                hand.world_of(&h.carried[0].1) - Vector3::new(0.0, 0.0, self.config.size_mm / 2.0)
            }
            None => hand.point,
        }
    }

    /// Move the carried blocks with the hand to `hand`.
    pub fn carry(&mut self, hand: &HandFrame) {
        for (i, centre, yaw) in self.carried_at(hand) {
            self.blocks[i].centre = centre;
            self.blocks[i].yaw = yaw;
        }
    }

    /// The deepest penetration, beyond `tolerance_mm`, of the gripper (at the
    /// current opening) or a carried block into the table or a free block.
    pub fn contact(&self, hand: &HandFrame, tolerance_mm: f64) -> Option<Collision> {
        self.contact_with(&self.hand_parts(hand), hand, tolerance_mm)
    }

    fn contact_with(
        &self,
        parts: &HandParts,
        hand: &HandFrame,
        tolerance_mm: f64,
    ) -> Option<Collision> {
        let size = self.config.size_mm;
        let moving: Vec<Cuboid> = parts
            .all()
            .into_iter()
            .chain(
                self.carried_at(hand)
                    .into_iter()
                    .map(|(_, c, yaw)| Cuboid::cube(c, size, yaw)),
            )
            .collect();
        let mut worst: Option<Collision> = None;
        let mut consider = |with: String, depth: f64| {
            if depth > tolerance_mm && worst.as_ref().is_none_or(|w| depth > w.depth_mm) {
                worst = Some(Collision {
                    with,
                    depth_mm: depth,
                });
            }
        };
        for m in &moving {
            consider("table".into(), -m.bottom());
            for j in self.free_blocks() {
                if let Some(d) = m.penetration(&self.cuboid(j)) {
                    consider(format!("block {j}"), d);
                }
            }
        }
        worst
    }

    fn free_blocks(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.blocks.len()).filter(|&i| !self.is_carried(i))
    }

    /// Blocks resting, directly or through others, on block `i` (not `i` itself).
    fn riders(&self, i: usize) -> Vec<usize> {
        let mut out: Vec<usize> = Vec::new();
        let mut frontier = vec![i];
        while let Some(j) = frontier.pop() {
            for (k, b) in self.blocks.iter().enumerate() {
                if b.support == Support::Block(j) && k != i && !out.contains(&k) {
                    out.push(k);
                    frontier.push(k);
                }
            }
        }
        out
    }

    /// Turn the blocks `group` by `turn` radians about `pivot`'s vertical and
    /// then shift them by `shift`.
    fn move_group(
        &mut self,
        group: &[usize],
        pivot: &Point3<f64>,
        turn: f64,
        shift: &Vector3<f64>,
    ) {
        let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), turn);
        for &k in group {
            let b = &mut self.blocks[k];
            b.centre = pivot + rot * (b.centre - pivot) + shift;
            b.yaw += turn;
        }
    }

    /// Close the fingers at `hand`.
    ///
    /// Nothing happens if the gripper holds a block or is already closed. The
    /// block between the pads is the free block whose footprint meets the
    /// strip the pads sweep (the one the pads overlap most in height, else the
    /// highest). It is grasped only if
    /// 1. the pads lie wholly within its side faces in height,
    /// 2. the finger line is within `yaw_tolerance_deg` of one of its face
    ///    normals (misalignment wrapped to ±45°), and
    /// 3. the hand point is within `centring_tolerance_mm` of its centre across
    ///    the finger line (along it the pads cleared the block on the way down,
    ///    or that was a collision).
    ///
    /// A grasped block snaps square and centred between the pads (blocks on it
    /// ride along), `Grasped` is recorded and the gripper reads the block's
    /// size. Otherwise `MissedGrasp` is recorded and the gripper closes to 0;
    /// if the pads touched the block (they overlap it in height) it is pushed
    /// (`Pushed`): turned half-way toward the fingers and squirted out across
    /// the finger line, away from the hand point, until it clears the closed
    /// fingertips (the other side, or further, if a block is in the way; where
    /// nothing is clear it stays). A block pushed off a tower falls
    /// (see [`BlockWorld::open`] for the falling rules; it is recorded `Toppled`).
    pub fn close(&mut self, hand: &HandFrame) {
        if self.held.is_some() || self.opening_mm <= EPS_MM {
            return;
        }
        let c = self.config.clone();
        let (pad_lo, pad_hi) = (hand.point.z - c.pad_mm / 2.0, hand.point.z + c.pad_mm / 2.0);
        let strip = Cuboid {
            centre: hand.point,
            half: Vector3::new(
                self.opening_mm / 2.0 + c.pad_mm,
                c.pad_mm / 2.0,
                c.pad_mm / 2.0,
            ),
            yaw: hand.finger_dir,
        };
        let strip_fp = strip.footprint();
        let vertical = |b: &Cuboid| pad_hi.min(b.top()) - pad_lo.max(b.bottom());
        let candidate = self
            .free_blocks()
            .filter(|&i| footprint_overlap(&strip_fp, &self.cuboid(i).footprint()) > 0.0)
            .filter(|&i| self.cuboid(i).bottom() < pad_hi)
            .max_by(|&a, &b| {
                let (ca, cb) = (self.cuboid(a), self.cuboid(b));
                let key = |x: &Cuboid| (vertical(x).max(0.0), x.top());
                let (ka, kb) = (key(&ca), key(&cb));
                ka.0.total_cmp(&kb.0)
                    .then(ka.1.total_cmp(&kb.1))
                    .then(b.cmp(&a))
            });
        let Some(i) = candidate else {
            self.opening_mm = 0.0;
            self.events.push(BlockEvent::MissedGrasp {
                block: None,
                reason: "nothing between the fingers".into(),
            });
            return;
        };
        let block = self.cuboid(i);
        let local = hand.local_of(&block.centre);
        let misalignment = wrap_quarter(block.yaw - hand.finger_dir);
        let reason = if pad_hi > block.top() + EPS_MM {
            Some(format!(
                "the fingertips reach {:.1} mm above the block's top face",
                pad_hi - block.top()
            ))
        } else if pad_lo < block.bottom() - EPS_MM {
            Some(format!(
                "the fingertips reach {:.1} mm below the block's bottom face",
                block.bottom() - pad_lo
            ))
        } else if misalignment.abs().to_degrees() > c.yaw_tolerance_deg {
            Some(format!(
                "the fingers are {:.1} deg off the block's faces (tolerance {} deg)",
                misalignment.to_degrees(),
                c.yaw_tolerance_deg
            ))
        } else if local.y.abs() > c.centring_tolerance_mm {
            Some(format!(
                "the hand is {:.1} mm off the block's centre across the fingers (tolerance {} mm)",
                local.y, c.centring_tolerance_mm
            ))
        } else {
            None
        };
        let mut group = vec![i];
        group.extend(self.riders(i));
        match reason {
            None => {
                // Squared up and centred by the pads.
                let target = Point3::new(hand.point.x, hand.point.y, block.centre.z);
                self.move_group(
                    &group,
                    &block.centre,
                    -misalignment,
                    &(target - block.centre),
                );
                let carried = group
                    .iter()
                    .map(|&k| {
                        let b = &self.blocks[k];
                        (k, hand.local_of(&b.centre), b.yaw - hand.finger_dir)
                    })
                    .collect();
                for &k in &group {
                    self.blocks[k].support = Support::Hand;
                }
                self.held = Some(Held { block: i, carried });
                self.opening_mm = c.size_mm;
                self.events.push(BlockEvent::Grasped { block: i });
            }
            Some(reason) => {
                self.events.push(BlockEvent::MissedGrasp {
                    block: Some(i),
                    reason,
                });
                self.opening_mm = 0.0;
                if vertical(&block) > 0.0 && self.push(&group, hand, misalignment, local.y) {
                    self.events.push(BlockEvent::Pushed { block: i });
                    self.settle_pushed(&group);
                }
            }
        }
    }

    /// Squirt `group` (a block and its riders) out of the closing fingers;
    /// `false` if nothing was clear and it stayed.
    fn push(&mut self, group: &[usize], hand: &HandFrame, misalignment: f64, across: f64) -> bool {
        let c = &self.config;
        let i = group[0];
        let old = self.blocks[i].centre;
        let turn = -misalignment / 2.0;
        let rel = self.blocks[i].yaw + turn - hand.finger_dir;
        // Half extent of the turned cube across the finger line, plus half a pad.
        let need = c.size_mm / 2.0 * (rel.sin().abs() + rel.cos().abs())
            + c.pad_mm / 2.0
            + PUSH_CLEARANCE_MM;
        let side = if across.abs() > 1e-9 {
            across.signum()
        } else if misalignment.abs() > 1e-12 {
            misalignment.signum()
        } else {
            1.0
        };
        let local = hand.local_of(&old);
        let size = c.size_mm;
        for extra in [0.0, size, 2.0 * size] {
            for s in [side, -side] {
                let to = hand.world_of(&Vector3::new(local.x, s * (need + extra), local.z));
                let shift = to - old;
                let clear = group.iter().all(|&k| {
                    let b = &self.blocks[k];
                    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), turn);
                    let moved =
                        Cuboid::cube(old + rot * (b.centre - old) + shift, size, b.yaw + turn);
                    (0..self.blocks.len())
                        .filter(|j| !group.contains(j))
                        .all(|j| moved.penetration(&self.cuboid(j)).is_none())
                });
                if clear {
                    self.move_group(group, &old, turn, &shift);
                    return true;
                }
            }
        }
        false
    }

    /// A pushed block may have left its support: let it fall.
    fn settle_pushed(&mut self, group: &[usize]) {
        let i = group[0];
        let before = self.blocks[i].support;
        let (support, top) = self.support_under(i, group);
        let drop = self.cuboid(i).bottom() - top;
        if support == before && drop <= EPS_MM {
            return;
        }
        let why = match before {
            Support::Block(j) => format!("pushed off block {j} by the closing fingers"),
            _ => "pushed by the closing fingers".to_string(),
        };
        self.fall(group, &why, false);
    }

    /// The highest support under block `i`'s footprint, ignoring `group`.
    fn support_under(&self, i: usize, group: &[usize]) -> (Support, f64) {
        let me = self.cuboid(i);
        let fp = me.footprint();
        let mut best = (Support::Table, 0.0);
        for j in (0..self.blocks.len()).filter(|j| !group.contains(j) && !self.is_carried(*j)) {
            let other = self.cuboid(j);
            if footprint_overlap(&fp, &other.footprint()) > EPS_MM
                && other.top() <= me.bottom() + SUPPORT_SLACK_MM
                && other.top() > best.1
            {
                best = (Support::Block(j), other.top());
            }
        }
        best
    }

    /// Open the fingers at `hand` to `open_mm`.
    ///
    /// The pads sweep outward in 1 mm steps; a pad or finger penetrating a free
    /// block deeper than `tolerance_mm` stops them there and is returned as a
    /// collision (a held block stays held). Otherwise a held block is released
    /// and falls straight down, with any blocks riding on it, onto the highest
    /// support under its footprint:
    /// - onto a block: it stays (`Placed`) if its centre is within
    ///   `place_tolerance_mm` of that block's top-face centre and it fell at
    ///   most `max_drop_mm`; otherwise it `Toppled` and lies on the table
    ///   beside the tower (`1.5 size + 1` mm from the tower's bottom block, in
    ///   the direction it was off centre, or along its own face normal if
    ///   centred, turned in 45° steps, then further out, until it is clear of
    ///   every block);
    /// - onto the table: `OnTable` if it fell at most `max_drop_mm`, else
    ///   `Dropped` (released from too high while over no block); it lands
    ///   straight below.
    pub fn open(&mut self, hand: &HandFrame, tolerance_mm: f64) -> Option<Collision> {
        let target = self.config.open_mm;
        if (self.opening_mm - target).abs() <= EPS_MM && self.held.is_none() {
            return None;
        }
        let from = self.opening_mm;
        let steps = ((target - from).abs() / OPEN_STEP_MM).ceil().max(1.0) as usize;
        for k in 1..=steps {
            let opening = from + (target - from) * k as f64 / steps as f64;
            let parts = self.hand_parts_at(hand, opening);
            if let Some(hit) = self.contact_with(&parts, hand, tolerance_mm) {
                self.opening_mm = opening;
                return Some(hit);
            }
        }
        self.opening_mm = target;
        if let Some(held) = self.held.take() {
            let group: Vec<usize> = held.carried.iter().map(|c| c.0).collect();
            let i = held.block;
            self.blocks[i].support = Support::Table;
            for w in &group[1..] {
                // Riders keep resting on what they rested on before the grasp
                // (recomputed: each on the block right under it).
                let (s, _) = self.support_under(*w, &[*w]);
                self.blocks[*w].support = s;
            }
            self.fall(&group, "", true);
        }
        None
    }

    /// Let `group` (a block and the blocks riding on it) fall straight down
    /// and apply the landing rules; `released` says whether the fingers let go
    /// of it (recorded as `Placed`/`OnTable`/`Dropped`/`Toppled`) or it was
    /// pushed (recorded only if it toppled). `why` prefixes a topple's reason.
    fn fall(&mut self, group: &[usize], why: &str, released: bool) {
        let c = self.config.clone();
        let i = group[0];
        let (support, top) = self.support_under(i, group);
        let drop = self.cuboid(i).bottom() - top;
        for &k in group {
            self.blocks[k].centre.z -= drop;
        }
        match support {
            Support::Block(j) => {
                let d = self.blocks[i].centre - self.blocks[j].centre;
                let offset = Vector2::new(d.x, d.y).norm();
                let reason = if offset > c.place_tolerance_mm {
                    Some(format!(
                        "{:.1} mm off block {j}'s centre (tolerance {} mm)",
                        offset, c.place_tolerance_mm
                    ))
                } else if drop > c.max_drop_mm {
                    Some(format!(
                        "fell {:.1} mm onto block {j} (at most {} mm)",
                        drop, c.max_drop_mm
                    ))
                } else {
                    None
                };
                match reason {
                    None => {
                        self.blocks[i].support = Support::Block(j);
                        if released {
                            self.events.push(BlockEvent::Placed {
                                block: i,
                                on: j,
                                offset_mm: offset,
                            });
                        }
                    }
                    Some(reason) => {
                        let reason = if why.is_empty() {
                            reason
                        } else {
                            format!("{why}: {reason}")
                        };
                        self.topple_beside(group, j, &reason);
                    }
                }
            }
            _ => {
                self.blocks[i].support = Support::Table;
                if released {
                    self.events.push(if drop > c.max_drop_mm {
                        BlockEvent::Dropped {
                            block: i,
                            reason: format!(
                                "released {:.1} mm above the table, over no block (at most {} mm)",
                                drop, c.max_drop_mm
                            ),
                        }
                    } else {
                        BlockEvent::OnTable { block: i }
                    });
                } else if drop > EPS_MM {
                    self.events.push(BlockEvent::Toppled {
                        block: i,
                        reason: format!("{why}: fell {drop:.1} mm to the table"),
                    });
                }
            }
        }
    }

    /// `group` fell off block `on`: each lies on the table beside the tower.
    fn topple_beside(&mut self, group: &[usize], on: usize, reason: &str) {
        let size = self.config.size_mm;
        // The tower's bottom block.
        let mut base = on;
        let mut guard = 0;
        while let Support::Block(k) = self.blocks[base].support {
            base = k;
            guard += 1;
            if guard > self.blocks.len() {
                break;
            }
        }
        let centre = self.blocks[base].centre;
        let mut landed: Vec<usize> = Vec::new();
        for (n, &k) in group.iter().enumerate() {
            let b = self.blocks[k];
            let d = b.centre - self.blocks[on].centre;
            let d = Vector2::new(d.x, d.y);
            let dir0 = if d.norm() > 1e-6 {
                d.normalize()
            } else {
                Vector2::new(b.yaw.cos(), b.yaw.sin())
            };
            let angle0 = dir0.y.atan2(dir0.x);
            let obstacles: Vec<usize> = (0..self.blocks.len())
                .filter(|j| (!group.contains(j) || landed.contains(j)) && !self.is_carried(*j))
                .collect();
            let mut spot = None;
            'search: for ring in 0..4 {
                let r = 1.5 * size + 1.0 + ring as f64 * size;
                for step in 0..8 {
                    let a = angle0 + step as f64 * std::f64::consts::FRAC_PI_4;
                    let p = Point3::new(centre.x + r * a.cos(), centre.y + r * a.sin(), size / 2.0);
                    let cube = Cuboid::cube(p, size, b.yaw);
                    if obstacles
                        .iter()
                        .all(|&j| cube.penetration(&self.cuboid(j)).is_none())
                    {
                        spot = Some(p);
                        break 'search;
                    }
                }
            }
            let p = spot.unwrap_or(Point3::new(
                centre.x + (1.5 * size + 1.0) * dir0.x,
                centre.y + (1.5 * size + 1.0) * dir0.y,
                size / 2.0,
            ));
            self.blocks[k].centre = p;
            self.blocks[k].support = Support::Table;
            landed.push(k);
            self.events.push(BlockEvent::Toppled {
                block: k,
                reason: if n == 0 {
                    reason.to_string()
                } else {
                    format!("fell with block {}", group[0])
                },
            });
        }
    }

    /// The tallest chain of blocks resting on each other from the table up
    /// (carried blocks excluded), bottom first; ties: the lowest bottom index,
    /// then the lowest top index. Empty if every block is carried.
    pub fn tallest_stack(&self) -> Vec<usize> {
        let mut best: Vec<usize> = Vec::new();
        for top in self.free_blocks() {
            let mut chain = vec![top];
            let mut k = top;
            let mut on_table = false;
            while chain.len() <= self.blocks.len() {
                match self.blocks[k].support {
                    Support::Table => {
                        on_table = true;
                        break;
                    }
                    Support::Block(j) => {
                        chain.push(j);
                        k = j;
                    }
                    Support::Hand => break,
                }
            }
            if !on_table {
                continue;
            }
            chain.reverse();
            let better = chain.len() > best.len()
                || (chain.len() == best.len()
                    && (chain[0], chain[chain.len() - 1]) < (best[0], best[best.len() - 1]));
            if better {
                best = chain;
            }
        }
        best
    }

    /// The target the recorder measures against: the top-face centre of the
    /// tallest stack (the held block's top if every block is carried).
    pub fn target_point(&self) -> Point3<f64> {
        let stack = self.tallest_stack();
        let top = stack.last().copied().unwrap_or(0);
        self.blocks[top].centre + Vector3::new(0.0, 0.0, self.config.size_mm / 2.0)
    }

    /// The truth for the recorder.
    pub fn truth(&self) -> BlocksTruth {
        let stack = self.tallest_stack();
        let stack_offset_mm = stack
            .windows(2)
            .map(|w| {
                let d = self.blocks[w[1]].centre - self.blocks[w[0]].centre;
                Vector2::new(d.x, d.y).norm()
            })
            .fold(0.0, f64::max);
        BlocksTruth {
            tallest_stack: stack.len(),
            blocks: self.blocks.len(),
            stack_offset_mm,
            events: self.events.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZE: f64 = 40.0;

    fn world(poses: &[(Point3<f64>, f64)]) -> BlockWorld {
        BlockWorld::new(BlocksConfig::default(), poses)
    }

    fn on_table(x: f64, y: f64, yaw_deg: f64) -> (Point3<f64>, f64) {
        (Point3::new(x, y, SIZE / 2.0), yaw_deg.to_radians())
    }

    fn hand(x: f64, y: f64, z: f64, dir_deg: f64) -> HandFrame {
        HandFrame {
            point: Point3::new(x, y, z),
            finger_dir: dir_deg.to_radians(),
        }
    }

    /// Grasp block `i` (centred, aligned) and lift it to height `z`.
    fn grasp_and_lift(w: &mut BlockWorld, i: usize, z: f64) -> HandFrame {
        let b = w.blocks()[i];
        let at = hand(b.centre.x, b.centre.y, SIZE / 2.0, b.yaw.to_degrees());
        assert!(
            w.contact(&at, 0.2).is_none(),
            "open fingers straddle the block"
        );
        w.close(&at);
        assert_eq!(w.held(), Some(i), "{:?}", w.events());
        let up = HandFrame {
            point: Point3::new(at.point.x, at.point.y, z),
            ..at
        };
        w.carry(&up);
        up
    }

    #[test]
    fn cuboid_penetration_is_exact_for_turned_boxes() {
        let a = Cuboid::cube(Point3::new(0.0, 0.0, 20.0), 40.0, 0.0);
        // Touching face to face: no penetration.
        let b = Cuboid::cube(Point3::new(40.0, 0.0, 20.0), 40.0, 0.0);
        assert_eq!(a.penetration(&b), None);
        let c = Cuboid::cube(Point3::new(37.0, 0.0, 20.0), 40.0, 0.0);
        assert!((a.penetration(&c).expect("3 mm overlap") - 3.0).abs() < 1e-9);
        // A cube turned 45 deg reaches 20 * sqrt 2 along x.
        let d = Cuboid::cube(
            Point3::new(20.0 + 28.0, 0.0, 20.0),
            40.0,
            45f64.to_radians(),
        );
        let depth = a.penetration(&d).expect("corner pokes in");
        assert!(
            (depth - (20.0 * 2f64.sqrt() - 28.0)).abs() < 1e-9,
            "{depth}"
        );
        // Stacked, touching: none; vertical overlap of 1 mm.
        let up = Cuboid::cube(Point3::new(5.0, 0.0, 60.0), 40.0, 0.3);
        assert_eq!(a.penetration(&up), None);
        let sunk = Cuboid::cube(Point3::new(5.0, 0.0, 59.0), 40.0, 0.3);
        assert!((a.penetration(&sunk).expect("1 mm") - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_centred_aligned_close_grasps_and_lifting_carries_the_block() {
        let mut w = world(&[on_table(400.0, 0.0, 30.0)]);
        let at = hand(403.0, -2.0, 20.0, 32.0);
        w.close(&at);
        assert_eq!(w.events(), &[BlockEvent::Grasped { block: 0 }]);
        assert_eq!(w.gripper_counts(), (40.0f64 * 14.7).round() as i32);
        // Snapped square and centred.
        let b = w.blocks()[0];
        assert!((b.centre.x - 403.0).abs() < 1e-9 && (b.centre.y + 2.0).abs() < 1e-9);
        assert!(wrap_quarter(b.yaw - 32f64.to_radians()).abs() < 1e-12);
        // Lift and turn: the block follows rigidly; its bottom-face centre,
        // the point the task servoes over the tower, is the hand point.
        let up = hand(380.0, 10.0, 120.0, 50.0);
        w.carry(&up);
        let b = w.blocks()[0];
        assert!((b.centre - Point3::new(380.0, 10.0, 120.0)).norm() < 1e-9);
        let bottom = b.centre - Vector3::new(0.0, 0.0, w.config.size_mm / 2.0);
        assert!((w.hand_point(&up) - bottom).norm() < 1e-12);
        assert!(wrap_quarter(b.yaw - 50f64.to_radians()).abs() < 1e-12);
        assert_eq!(
            w.truth().tallest_stack,
            0,
            "a held block stands in no stack"
        );
    }

    #[test]
    fn a_misaligned_close_misses_pushes_and_closes_to_zero() {
        let mut w = world(&[on_table(400.0, 0.0, 0.0), on_table(400.0, 110.0, 0.0)]);
        let at = hand(400.0, 0.0, 20.0, 20.0);
        assert!(w.contact(&at, 0.2).is_none());
        w.close(&at);
        assert!(
            matches!(&w.events()[0], BlockEvent::MissedGrasp { block: Some(0), reason } if reason.contains("deg")),
            "{:?}",
            w.events()
        );
        assert_eq!(w.events()[1], BlockEvent::Pushed { block: 0 });
        assert_eq!(w.gripper_counts(), 0);
        assert_eq!(w.held(), None);
        // Pushed clear of the closed fingertips and turned half-way toward them.
        assert!(w.contact(&at, 0.0).is_none(), "the block left the fingers");
        let b = w.blocks()[0];
        assert!(
            (b.yaw.to_degrees() - 10.0).abs() < 1e-9,
            "{}",
            b.yaw.to_degrees()
        );
        assert_eq!(b.support, Support::Table);
        assert!((b.centre.z - 20.0).abs() < 1e-9);
    }

    #[test]
    fn off_centre_and_too_high_closes_miss() {
        let mut w = world(&[on_table(400.0, 0.0, 0.0)]);
        // 9 mm across the finger line (the finger line runs along x).
        w.close(&hand(400.0, 9.0, 20.0, 0.0));
        assert!(
            matches!(&w.events()[0], BlockEvent::MissedGrasp { reason, .. } if reason.contains("across"))
        );
        let mut w = world(&[on_table(400.0, 0.0, 0.0)]);
        // Pads 10 mm tall centred 2 mm below the top: they stick out above it.
        w.close(&hand(400.0, 0.0, 38.0, 0.0));
        assert!(
            matches!(&w.events()[0], BlockEvent::MissedGrasp { reason, .. } if reason.contains("above"))
        );
        assert_eq!(w.events()[1], BlockEvent::Pushed { block: 0 });
        let mut w = world(&[on_table(400.0, 0.0, 0.0)]);
        // Far above: nothing touched, nothing pushed.
        w.close(&hand(400.0, 0.0, 80.0, 0.0));
        assert_eq!(w.events().len(), 1);
        assert_eq!(w.blocks()[0].centre, Point3::new(400.0, 0.0, 20.0));
        let mut w = world(&[on_table(400.0, 0.0, 0.0)]);
        w.close(&hand(300.0, 0.0, 20.0, 0.0));
        assert_eq!(
            w.events(),
            &[BlockEvent::MissedGrasp {
                block: None,
                reason: "nothing between the fingers".into()
            }]
        );
    }

    #[test]
    fn lowering_open_fingers_onto_a_block_collides() {
        let w = world(&[on_table(400.0, 0.0, 0.0)]);
        // Open fingers straddle a block turned 45 deg (it spans 56.6 mm < 70).
        assert_eq!(w.contact(&hand(400.0, 0.0, 20.0, 45.0), 0.2), None);
        // 20 mm off along the finger line: one pad sits 5 mm inside the block.
        let hit = w
            .contact(&hand(380.0, 0.0, 20.0, 0.0), 0.2)
            .expect("a pad inside the block");
        assert_eq!(hit.with, "block 0");
        assert!((hit.depth_mm - 5.0).abs() < 1e-9, "{hit:?}");
    }

    #[test]
    fn releasing_centred_just_above_a_block_places_it() {
        let mut w = world(&[on_table(400.0, 0.0, 10.0), on_table(400.0, 100.0, 0.0)]);
        grasp_and_lift(&mut w, 1, 150.0);
        // 5 mm above block 0's top, 3 mm off its centre.
        let over = hand(403.0, 0.0, 40.0 + 5.0 + 20.0, 10.0);
        assert!(w.contact(&over, 0.2).is_none());
        w.carry(&over);
        assert_eq!(w.open(&over, 0.2), None);
        match w.events().last() {
            Some(BlockEvent::Placed {
                block: 1,
                on: 0,
                offset_mm,
            }) => {
                assert!((offset_mm - 3.0).abs() < 1e-9)
            }
            e => panic!("{e:?}"),
        }
        let b = w.blocks()[1];
        assert!((b.centre.z - 60.0).abs() < 1e-9, "rests on the lower block");
        assert_eq!(b.support, Support::Block(0));
        let t = w.truth();
        assert_eq!(t.tallest_stack, 2);
        assert!((t.stack_offset_mm - 3.0).abs() < 1e-9);
        assert!((w.target_point() - Point3::new(403.0, 0.0, 80.0)).norm() < 1e-9);
        assert_eq!(w.opening_mm(), 70.0);
    }

    #[test]
    fn a_block_released_slightly_sunk_into_another_rests_on_it() {
        let mut w = world(&[on_table(400.0, 0.0, 0.0), on_table(400.0, 100.0, 0.0)]);
        grasp_and_lift(&mut w, 1, 150.0);
        // 0.15 mm into block 0's top: within the collision tolerance.
        let over = hand(400.0, 0.0, 40.0 + 20.0 - 0.15, 0.0);
        assert!(w.contact(&over, 0.2).is_none());
        w.carry(&over);
        assert_eq!(w.open(&over, 0.2), None);
        assert!(matches!(
            w.events().last(),
            Some(BlockEvent::Placed {
                block: 1,
                on: 0,
                ..
            })
        ));
        assert!((w.blocks()[1].centre.z - 60.0).abs() < 1e-9);
    }

    #[test]
    fn releasing_off_centre_or_from_high_topples_beside_the_tower() {
        for (dx, height, why) in [(20.0, 5.0, "off block 0"), (0.0, 30.0, "fell")] {
            let mut w = world(&[on_table(400.0, 0.0, 0.0), on_table(400.0, 100.0, 0.0)]);
            grasp_and_lift(&mut w, 1, 150.0);
            let over = hand(400.0 + dx, 0.0, 40.0 + height + 20.0, 0.0);
            w.carry(&over);
            assert_eq!(w.open(&over, 0.2), None);
            match w.events().last() {
                Some(BlockEvent::Toppled { block: 1, reason }) => {
                    assert!(reason.contains(why), "{reason}")
                }
                e => panic!("{e:?}"),
            }
            let b = w.blocks()[1];
            assert_eq!(b.support, Support::Table);
            assert!((b.centre.z - 20.0).abs() < 1e-9);
            assert!(w.cuboid(1).penetration(&w.cuboid(0)).is_none());
            let d = b.centre - w.blocks()[0].centre;
            assert!((Vector2::new(d.x, d.y).norm() - 61.0).abs() < 1e-9);
            assert_eq!(w.truth().tallest_stack, 1);
        }
    }

    #[test]
    fn releasing_over_the_table_lands_or_drops() {
        let mut w = world(&[on_table(400.0, 0.0, 0.0)]);
        grasp_and_lift(&mut w, 0, 30.0);
        let up = hand(420.0, 50.0, 30.0, 0.0);
        w.carry(&up);
        w.open(&up, 0.2);
        assert_eq!(w.events().last(), Some(&BlockEvent::OnTable { block: 0 }));
        assert!((w.blocks()[0].centre - Point3::new(420.0, 50.0, 20.0)).norm() < 1e-9);
        grasp_and_lift(&mut w, 0, 100.0);
        let up = hand(420.0, 50.0, 100.0, 0.0);
        w.open(&up, 0.2);
        assert!(matches!(
            w.events().last(),
            Some(BlockEvent::Dropped { block: 0, .. })
        ));
    }

    #[test]
    fn three_placed_blocks_make_a_tower_of_three() {
        let mut w = world(&[
            on_table(400.0, -100.0, 5.0),
            on_table(400.0, 0.0, 30.0),
            on_table(400.0, 100.0, 60.0),
        ]);
        for (i, level) in [(0usize, 1.0), (2, 2.0)] {
            grasp_and_lift(&mut w, i, 200.0);
            let over = hand(401.0, 1.0, level * SIZE + 2.0 + SIZE / 2.0, 30.0);
            assert!(
                w.contact(&over, 0.2).is_none(),
                "{:?}",
                w.contact(&over, 0.2)
            );
            w.carry(&over);
            assert_eq!(w.open(&over, 0.2), None);
            let up = hand(401.0, 1.0, 200.0, 30.0);
            assert!(w.contact(&up, 0.2).is_none());
        }
        let t = w.truth();
        assert_eq!(t.tallest_stack, 3, "{:?}", t.events);
        assert_eq!(w.tallest_stack(), vec![1, 0, 2]);
        assert!((t.stack_offset_mm - 2f64.sqrt()).abs() < 1e-9);
        assert!((w.target_point().z - 120.0).abs() < 1e-9);
    }

    #[test]
    fn carried_blocks_collide_with_free_blocks() {
        let mut w = world(&[on_table(400.0, 0.0, 0.0), on_table(400.0, 100.0, 0.0)]);
        grasp_and_lift(&mut w, 1, 150.0);
        // Lower the held block 3 mm into block 0's top.
        let low = hand(400.0, 0.0, 40.0 + 20.0 - 3.0, 0.0);
        let hit = w.contact(&low, 0.2).expect("held block sinks into block 0");
        assert_eq!(hit.with, "block 0");
        assert!((hit.depth_mm - 3.0).abs() < 1e-9);
        // Pads below the table.
        let w = world(&[on_table(400.0, 0.0, 0.0)]);
        let hit = w
            .contact(&hand(300.0, 0.0, 3.0, 0.0), 0.2)
            .expect("pads in the table");
        assert_eq!(hit.with, "table");
        assert!((hit.depth_mm - 2.0).abs() < 1e-9);
    }

    #[test]
    fn shading_makes_the_top_brightest_and_every_face_light() {
        let c = BlocksConfig::default();
        let top = c.face_grey(&Vector3::z(), 230.0);
        assert!((top - 230.0).abs() < 1e-9);
        for k in 0..16 {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            let g = c.face_grey(&Vector3::new(a.cos(), a.sin(), 0.0), 230.0);
            assert!((150.0..top).contains(&g), "side at {a}: {g}");
        }
    }

    #[test]
    fn validation_names_the_key() {
        let key = |c: BlocksConfig| c.check_ref(()).map_err(|e| e.key().to_string());
        assert_eq!(key(BlocksConfig::default()), Ok(()));
        for (c, k) in [
            (
                BlocksConfig {
                    open_mm: 35.0,
                    ..BlocksConfig::default()
                },
                "open_mm",
            ),
            (
                BlocksConfig {
                    gap_mm: [50.0, 10.0],
                    ..BlocksConfig::default()
                },
                "gap_mm",
            ),
            (
                BlocksConfig {
                    size_mm: -1.0,
                    ..BlocksConfig::default()
                },
                "size_mm",
            ),
            (
                BlocksConfig {
                    pad_mm: 40.0,
                    ..BlocksConfig::default()
                },
                "pad_mm",
            ),
        ] {
            assert_eq!(key(c), Err(k.to_string()));
        }
    }
}
