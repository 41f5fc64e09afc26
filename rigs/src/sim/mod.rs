//! The simulated RTX rig: true (slightly wrong) kinematics in encoder counts,
//! the scene, two roughly placed cameras, a renderer with noise.

pub mod arm;
pub mod background;
pub mod blocks;
pub mod camera;
pub mod faults;
pub mod render;
pub mod scene;
mod stacking;
pub mod vary;

use crate::{
    CheckedMove, Collision, GripperCommand, GroundTruth, MotorSpec, Rig, RigError, StereoFrame,
};
use arm::{Arm, ArmConfig, ArmErrorConfig, ArmErrors, JOINT_NAMES};
use background::{Backdrop, BackgroundError};
use blocks::{BlockState, BlockWorld, BlocksConfig, HandFrame};
use camera::{Camera, CamerasConfig, jittered_pair};
use faults::{FaultConfig, MotorState};
use nalgebra::{DMatrix, Point2, Point3};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::{KeptOptical, RenderConfig, Shown, Under};
use scene::{Plate, SceneConfig, plate_contact};
use serde::{Deserialize, Serialize};
use uvs_params::{Checked, ParamError, ParamGuard};
use vary::{Limit, VaryConfig};

/// Everything the simulated rig needs; every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The commanded motors, in order (names from "zed", "shoulder", "elbow", "yaw").
    pub motors: Vec<String>,
    /// The nominal arm.
    pub arm: ArmConfig,
    /// Bounds of the per-trial kinematic errors.
    pub arm_errors: ArmErrorConfig,
    /// The cameras and how roughly they are placed.
    pub cameras: CamerasConfig,
    /// The objects and where they start.
    pub scene: SceneConfig,
    /// Blur and noise.
    pub render: RenderConfig,
    /// Setup only: every object must be inside both images by this many pixels,
    /// at the start and at the goal, as a person setting up cameras would check.
    pub visibility_margin_px: f64,
    /// Setup only: layouts (stacking scenes) to draw before giving up on a
    /// trial.
    pub max_setup_attempts: u32,
    /// A plate penetrating another (or the table) deeper than this is a collision, mm
    /// (stacking scenes: a pad, finger, the palm or a held block penetrating the
    /// table or a free block).
    pub collision_tolerance_mm: f64,
    /// A camera knocked out of place in the middle of a trial, unannounced.
    pub bump: BumpConfig,
    /// Faults to inject (TOML `[rig.faults]`); none by default.
    pub faults: FaultConfig,
    /// The stacking scene (TOML `[rig.blocks]`): when present, the trial's
    /// scene is blocks and a gripper instead of the two triangles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blocks: Option<BlocksConfig>,
    /// Ranges each trial's set-up is drawn from (TOML `[rig.vary]`); absent,
    /// every trial uses the fixed values and no extra draw is made.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vary: Option<VaryConfig>,
}

/// Which camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "kebab-case")]
pub enum CameraSide {
    /// The left camera (16 mm lens).
    Left,
    /// The right camera (zoom lens).
    Right,
}

/// A camera bumped during a trial: it moves and turns, and nobody tells the controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(default, deny_unknown_fields)]
pub struct BumpConfig {
    /// The bump happens right after this image-guided move (0 = never).
    pub after_move: usize,
    /// The camera that is bumped.
    pub camera: CameraSide,
    /// The camera centre moves by this, world frame (x forward, y left, z up), mm.
    pub offset_mm: [f64; 3],
    /// The camera turns by these angles about its own axes: x (tilt), y (pan),
    /// z (roll, about the optical axis), degrees.
    pub turn_deg: [f64; 3],
}

impl Default for BumpConfig {
    fn default() -> Self {
        Self {
            after_move: 0,
            camera: CameraSide::Left,
            offset_mm: [0.0; 3],
            turn_deg: [0.0; 3],
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            motors: vec!["shoulder".into(), "elbow".into(), "zed".into()],
            arm: ArmConfig::default(),
            arm_errors: ArmErrorConfig::default(),
            cameras: CamerasConfig::default(),
            scene: SceneConfig::default(),
            render: RenderConfig::default(),
            visibility_margin_px: 15.0,
            max_setup_attempts: 200,
            collision_tolerance_mm: 0.2,
            bump: BumpConfig::default(),
            faults: FaultConfig::default(),
            blocks: None,
            vary: None,
        }
    }
}

impl ParamGuard for SimConfig {
    type Context = ();

    /// Check values a trial cannot run with; the error names the key,
    /// relative to the rig's table (`cameras.width`).
    fn check_ref(&self, (): ()) -> Result<(), ParamError> {
        let bad = |key: &str, why: String| Err(ParamError::new(key, why));
        if self.motors.is_empty() {
            return bad("motors", "needs at least one motor".into());
        }
        for (i, m) in self.motors.iter().enumerate() {
            if !JOINT_NAMES.contains(&m.as_str()) {
                return bad(
                    "motors",
                    format!("unknown motor {m:?}; known: {JOINT_NAMES:?}"),
                );
            }
            if self.motors[..i].contains(m) {
                return bad("motors", format!("motor {m:?} is listed twice"));
            }
        }
        let c = &self.cameras;
        if c.width < 16 || c.height < 16 {
            return bad(
                "cameras.width",
                format!("image {}x{} is too small", c.width, c.height),
            );
        }
        for (key, v) in [
            ("cameras.left_focal_mm", c.left_focal_mm),
            ("cameras.right_focal_mm", c.right_focal_mm),
            ("cameras.pixel_um", c.pixel_um),
            ("cameras.distance_mm", c.distance_mm),
            ("cameras.max_distance_mm", c.max_distance_mm),
            ("scene.target_base_mm", self.scene.target_base_mm),
            ("scene.target_height_mm", self.scene.target_height_mm),
            ("scene.hand_base_mm", self.scene.hand_base_mm),
            ("scene.hand_height_mm", self.scene.hand_height_mm),
            ("arm.upper_arm_mm", self.arm.upper_arm_mm),
            ("arm.lower_arm_mm", self.arm.lower_arm_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("must be a positive number, got {v}"));
            }
        }
        for (key, v) in [
            ("render.noise_sigma", self.render.noise_sigma),
            ("render.blur_sigma_px", self.render.blur_sigma_px),
            ("cameras.jitter_position_mm", c.jitter_position_mm),
            ("cameras.jitter_angle_deg", c.jitter_angle_deg),
            ("scene.region_size_mm", self.scene.region_size_mm),
            ("scene.start_jitter_mm", self.scene.start_jitter_mm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, format!("must be zero or positive, got {v}"));
            }
        }
        if !(c.elevation_deg > 0.0 && c.elevation_deg < 90.0) {
            return bad(
                "cameras.elevation_deg",
                format!("must be in (0, 90), got {}", c.elevation_deg),
            );
        }
        if !(c.azimuth_deg > 0.0 && c.azimuth_deg < 90.0) {
            return bad(
                "cameras.azimuth_deg",
                format!(
                    "must be in (0, 90) so the optical axes are not collinear, got {}",
                    c.azimuth_deg
                ),
            );
        }
        for (key, v, limit) in [
            ("cameras.roll_deg", c.roll_deg, Limit::Turn),
            ("scene.background", self.scene.background, Limit::Grey),
            ("scene.white", self.scene.white, Limit::Grey),
        ] {
            if let Some(why) = limit.check(v) {
                return bad(key, why);
            }
        }
        if let Some(v) = &self.vary {
            v.check_ref(()).map_err(|e| e.within("vary"))?;
        }
        self.render
            .background
            .check_ref(())
            .map_err(|e| e.within("render.background"))?;
        if self.render.supersample == 0 {
            return bad("render.supersample", "must be at least 1".into());
        }
        if self.arm.max_step_counts <= 0 {
            return bad("arm.max_step_counts", "must be positive".into());
        }
        if self.max_setup_attempts == 0 {
            return bad("max_setup_attempts", "must be at least 1".into());
        }
        if let Some(b) = &self.blocks {
            b.check_ref(()).map_err(|e| e.within("blocks"))?;
        }
        self.faults.check_ref(()).map_err(|e| e.within("faults"))?;
        Ok(())
    }
}

/// Why a trial's scene could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// The hand's start point is out of the arm's reach or joint ranges.
    #[error("the hand's start point {0:?} mm is out of the arm's reach or joint ranges")]
    Unreachable([f64; 3]),
    /// No camera placement showed the whole scene (the image has no room
    /// inside the visibility margin, or lens distortion pushes the
    /// workspace out of a camera placed to see it).
    #[error("no camera placement in {0} attempts showed the hand and the target in both images")]
    NotVisible(u32),
    /// A camera cannot show the whole workspace from within
    /// `cameras.max_distance_mm`: what a person would have to move.
    #[error("{0}")]
    WorkspaceOutOfView(Box<OutOfView>),
    /// No draw of a stacking scene was reachable, visible and separated.
    #[error(
        "no blocks layout in {0} attempts had every block reachable, inside both images \
         and apart from the others"
    )]
    NoBlocksLayout(u32),
    /// The background (`render.background`) could not be made.
    #[error(transparent)]
    Background(#[from] BackgroundError),
}

/// Why a camera cannot show the workspace, in the terms a person setting
/// up the cameras would act on.
#[derive(Debug, Clone, PartialEq)]
pub struct OutOfView {
    /// Which camera ("left" or "right").
    pub camera: &'static str,
    /// The workspace's bounding box (the hand from its start to the goal,
    /// and the target), x, y, z, mm.
    pub workspace_mm: [f64; 3],
    /// The camera's distance to the workspace's centre, mm.
    pub distance_mm: f64,
    /// Its focal length, mm.
    pub focal_mm: f64,
    /// What it sees at the workspace's distance inside the visibility
    /// margin, width and height, mm.
    pub sees_mm: [f64; 2],
    /// The distance from the workspace's centre it would need, mm.
    pub needs_distance_mm: f64,
    /// The farthest the set-up may back it off to, mm.
    pub max_distance_mm: f64,
    /// The longest lens that would show the workspace from where it stands,
    /// mm (`None` if the workspace is partly behind it).
    pub longest_lens_mm: Option<f64>,
}

impl std::fmt::Display for OutOfView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [x, y, z] = self.workspace_mm;
        let [w, h] = self.sees_mm;
        write!(
            f,
            "the workspace spans {x:.0} x {y:.0} x {z:.0} mm (x, y, z) but the {} camera at \
             {:.0} mm with a {:.1} mm lens sees {w:.0} mm wide and {h:.0} mm high there: move it back to at least \
             {:.0} mm (the set-up backs a camera off to at most {:.0} mm, \
             rig.cameras.max_distance_mm)",
            self.camera,
            self.distance_mm,
            self.focal_mm,
            self.needs_distance_mm,
            self.max_distance_mm
        )?;
        if let Some(lens) = self.longest_lens_mm {
            write!(f, " or use a lens of at most {lens:.1} mm")?;
        }
        Ok(())
    }
}

/// What stands on the table.
enum Objects {
    /// The paper's first experiment: the target triangle (the hand's is on the arm).
    Triangles {
        /// The target triangle.
        target: Plate,
    },
    /// The second experiment: blocks and a gripper.
    Blocks(Box<BlockWorld>),
}

/// A stacking scene's state, for tests, recordings and the vision's accuracy checks.
#[derive(Debug, Clone, PartialEq)]
pub struct BlocksState {
    /// Every block (pose and support), by index.
    pub blocks: Vec<BlockState>,
    /// The block between the fingers, if any.
    pub held: Option<usize>,
    /// The gap between the pads' inner faces, mm.
    pub opening_mm: f64,
    /// The gripper's pose: the pads' midpoint and the finger line.
    pub hand: HandFrame,
}

/// Where one block's points appear, noise free, in the left (0) and right (1) image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockPixels {
    /// The cube's centre.
    pub centre: [Option<Point2<f64>>; 2],
    /// The top face's centre.
    pub top: [Option<Point2<f64>>; 2],
    /// The bottom face's centre.
    pub bottom: [Option<Point2<f64>>; 2],
}

/// True image positions of a stacking scene's features, noise free, with
/// distortion; each array is (left, right).
#[derive(Debug, Clone, PartialEq)]
pub struct BlocksPixels {
    /// Each block's points, by index.
    pub blocks: Vec<BlockPixels>,
    /// Each pad's centre: `pads[camera][pad]` (pad 0 lies toward -finger line).
    pub pads: [[Option<Point2<f64>>; 2]; 2],
    /// The midpoint between the pads (the empty hand's hand point).
    pub pad_midpoint: [Option<Point2<f64>>; 2],
}

/// The simulated RTX with its scene and cameras, for one trial.
pub struct SimRig {
    config: SimConfig,
    arm: Arm,
    /// Joint counts (zed, shoulder, elbow, yaw), whole counts as the encoders report.
    q: [i32; 4],
    /// Indices into `q` of the commanded motors.
    commanded: Vec<usize>,
    specs: Vec<MotorSpec>,
    cameras: [Camera; 2],
    objects: Objects,
    /// Hand plate facing (blocks: finger line heading) at the start, and the
    /// hand heading it was measured at.
    hand_facing: (f64, f64),
    collision: Option<Collision>,
    noise: ChaCha8Rng,
    /// The injected faults' own draws (see [`faults`]).
    fault_rng: ChaCha8Rng,
    /// Backlash slack and the current encoder glitch.
    motor: MotorState,
    /// The background and distractors; `None` when plain (the flat fast path).
    backdrop: Option<Backdrop>,
    /// Each camera's last optical image, exposed again while the scene
    /// stands still.
    optics: [KeptOptical; 2],
    /// Setup corrections: cameras re-aimed (and backed off) because their
    /// rough placement did not show the whole workspace; stacking: layouts
    /// redrawn.
    pub setup_redraws: u32,
}

impl SimRig {
    /// Set up one trial: draw the target, the arm's errors, the start pose and the
    /// camera placement from `scene_rng`; sensor noise comes from `noise_seed`.
    /// With `config.blocks` the scene is the stacking scene: the blocks' layout
    /// (a rough line across the robot's front, arbitrary yaws, not touching),
    /// the arm's errors, the start pose (gripper open, hand over the region)
    /// and the cameras are redrawn together until every block is reachable
    /// (at grasp height, square to it, and above a tower of all blocks), every
    /// block and both pads are inside both images (at the start and with the
    /// hand over each block) and the blocks' silhouettes are apart in both
    /// images; each redraw is counted in `setup_redraws`. A `[rig.vary]`
    /// table is drawn first (see [`SimConfig::draw_varied`]).
    pub fn new<R: Rng>(
        config: Checked<SimConfig>,
        scene_rng: &mut R,
        noise_seed: u64,
    ) -> Result<Self, SetupError> {
        let config = config.into_inner();
        let config = if config.vary.is_some() {
            config.draw_varied(scene_rng).0
        } else {
            config
        };
        let mut rig = if config.blocks.is_some() {
            Self::new_blocks(config, scene_rng, noise_seed)?
        } else {
            Self::new_triangles(config, scene_rng, noise_seed)?
        };
        rig.add_backdrop(scene_rng)?;
        Ok(rig)
    }

    /// Set up a triangle trial (see [`SimRig::new`]).
    fn new_triangles<R: Rng>(
        config: SimConfig,
        scene_rng: &mut R,
        noise_seed: u64,
    ) -> Result<Self, SetupError> {
        let s = &config.scene;
        let mut sym = |a: f64| {
            if a > 0.0 {
                scene_rng.random_range(-a..=a)
            } else {
                0.0
            }
        };
        let half = s.region_size_mm / 2.0;
        let target_tip = Point3::new(
            s.region_centre_mm[0] + sym(half),
            s.region_centre_mm[1] + sym(half),
            s.target_height_mm,
        );
        let target_facing = sym(s.face_jitter_deg).to_radians();
        let hand_facing = sym(s.face_jitter_deg).to_radians();
        let e = &config.arm_errors;
        let errors = ArmErrors {
            upper_arm_mm: sym(e.link_mm),
            lower_arm_mm: sym(e.link_mm),
            scale: [sym(e.scale), sym(e.scale), sym(e.scale), sym(e.scale)],
            zero_offset_deg: [
                sym(e.zero_offset_deg),
                sym(e.zero_offset_deg),
                sym(e.zero_offset_deg),
            ],
        };
        let start = Point3::new(
            s.region_centre_mm[0] + sym(s.start_jitter_mm),
            s.region_centre_mm[1] + sym(s.start_jitter_mm),
            target_tip.z + s.start_height_mm,
        );
        let target = Plate::vertical(
            target_tip,
            s.target_base_mm,
            -s.target_height_mm,
            target_facing,
            s.plate_mm,
            s.white,
        );
        let arm = Arm::new(config.arm.clone(), errors);
        let unreachable = || SetupError::Unreachable([start.x, start.y, start.z]);
        let q_real = arm.inverse(&start, 0.0).ok_or_else(unreachable)?;
        let mut q = [0i32; 4];
        for (j, v) in q_real.iter().enumerate() {
            q[j] = v.round() as i32;
            let [lo, hi] = arm.range(j);
            if q[j] < lo || q[j] > hi {
                return Err(unreachable());
            }
        }
        let (commanded, specs) = stacking::motor_specs(&config, &arm);
        let heading = arm.hand_pose(&q.map(f64::from)).heading;
        let aim = Point3::new(
            s.region_centre_mm[0],
            s.region_centre_mm[1],
            config.cameras.aim_height_mm,
        );
        let mut rig = Self {
            cameras: jittered_pair(&config.cameras, aim, scene_rng),
            config,
            arm,
            q,
            commanded,
            specs,
            objects: Objects::Triangles { target },
            hand_facing: (hand_facing, heading),
            collision: None,
            noise: ChaCha8Rng::seed_from_u64(noise_seed),
            fault_rng: faults::rng(noise_seed),
            motor: MotorState::default(),
            backdrop: None,
            optics: Default::default(),
            setup_redraws: 0,
        };
        rig.place_cameras(aim)?;
        Ok(rig)
    }

    /// The trial's background, drawn from `scene_rng` after everything else
    /// (see [`Backdrop::new`]): the table is kept clear around the target
    /// region and a stacking scene's blocks.
    fn add_backdrop<R: Rng>(&mut self, scene_rng: &mut R) -> Result<(), SetupError> {
        let keep_clear: Vec<([f64; 2], f64)> = match &self.objects {
            Objects::Triangles { .. } => Vec::new(),
            Objects::Blocks(world) => {
                let size = world.config().size_mm;
                world
                    .blocks()
                    .iter()
                    .map(|b| ([b.centre.x, b.centre.y], size))
                    .collect()
            }
        };
        self.optics.iter_mut().for_each(KeptOptical::forget);
        self.backdrop = Backdrop::new(
            &self.config.render,
            &self.config.scene,
            &self.cameras,
            &keep_clear,
            scene_rng,
        )?;
        Ok(())
    }

    /// The trial's background and distractors; `None` when plain.
    pub fn backdrop(&self) -> Option<&Backdrop> {
        self.backdrop.as_ref()
    }

    /// What camera `i` renders over now: the flat background, or its layer
    /// (rebuilt if the camera moved).
    fn under<'a>(
        backdrop: &'a mut Option<Backdrop>,
        i: usize,
        camera: &Camera,
        grey: f64,
    ) -> Under<'a> {
        match backdrop {
            Some(b) => b.under(i, camera),
            None => Under::Flat(grey),
        }
    }

    /// What must be inside both images: the hand plate at the start and at
    /// the goal (its tip on the target's), and the target plate.
    fn workspace_points(&self) -> Vec<Point3<f64>> {
        let Objects::Triangles { target } = &self.objects else {
            return Vec::new();
        };
        let start = self.hand_plate(&self.q_real());
        let offset = target.tip() - start.tip();
        let mut goal = start;
        for c in &mut goal.corners {
            *c += offset;
        }
        [&start, &goal, target]
            .iter()
            .flat_map(|p| p.corners.iter().copied())
            .collect()
    }

    /// Set the roughly placed cameras (aimed at `aim`) up as a person would:
    /// a camera that shows the whole workspace ([`Self::workspace_points`])
    /// stays as it is; one that does not is turned to the centre of the
    /// workspace's bounding box (keeping its rough aim and roll) and, if
    /// the workspace does not fit at that distance, backed off along its
    /// view ray by what the workspace's projected size requires
    /// ([`Camera::back_off_to_see`]), but not farther than
    /// `cameras.max_distance_mm` from that centre. Each camera so moved is
    /// counted in `setup_redraws`. When no placement works the error says
    /// what a person would have to move.
    fn place_cameras(&mut self, aim: Point3<f64>) -> Result<(), SetupError> {
        let points = self.workspace_points();
        if points.is_empty() {
            return Ok(());
        }
        let margin = self.config.visibility_margin_px;
        let sees = |cam: &Camera| {
            points
                .iter()
                .all(|c| cam.project(c).is_some_and(|q| cam.sees(&q, margin)))
        };
        let (mut lo, mut hi) = (points[0], points[0]);
        for p in &points {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let centre = nalgebra::center(&lo, &hi);
        let c = &self.config.cameras;
        for (i, name) in ["left", "right"].into_iter().enumerate() {
            if sees(&self.cameras[i]) {
                continue;
            }
            self.setup_redraws += 1;
            let turned = self.cameras[i].reaimed(aim, centre);
            let distance = (turned.centre - centre).norm();
            // A hundredth of a pixel inside the margin, so the point that
            // limits the back-off is not lost to rounding on the margin.
            let back = turned
                .back_off_to_see(&points, margin + 0.01)
                .ok_or(SetupError::NotVisible(self.setup_redraws))?;
            let placed = turned.backed_off(back);
            if distance + back <= c.max_distance_mm && sees(&placed) {
                self.cameras[i] = placed;
                continue;
            }
            let mm = |px: f64| px * c.pixel_um / 1000.0;
            let (w, h) = (f64::from(c.width), f64::from(c.height));
            let view = |px: f64| (px - 2.0 * margin) * distance / turned.focal_px;
            return Err(SetupError::WorkspaceOutOfView(Box::new(OutOfView {
                camera: name,
                workspace_mm: (hi - lo).into(),
                distance_mm: distance,
                focal_mm: mm(turned.focal_px),
                sees_mm: [view(w), view(h)],
                needs_distance_mm: distance + back,
                max_distance_mm: c.max_distance_mm,
                longest_lens_mm: turned.longest_focal_to_see(&points, margin).map(mm),
            })));
        }
        Ok(())
    }

    /// The hand plate at real-valued joint counts `q`.
    fn hand_plate(&self, q: &[f64; 4]) -> Plate {
        let pose = self.arm.hand_pose(q);
        let facing = self.hand_facing.0 + pose.heading - self.hand_facing.1;
        let s = &self.config.scene;
        Plate::vertical(
            pose.point,
            s.hand_base_mm,
            s.hand_height_mm,
            facing,
            s.plate_mm,
            s.white,
        )
    }

    /// The joints' counts, real-valued: the motors' less the backlash slack.
    fn q_real(&self) -> [f64; 4] {
        std::array::from_fn(|j| f64::from(self.q[j]) - self.motor.slack[j])
    }

    /// This capture's feature outlier, if `faults.feature_outliers` draws
    /// one: for the trial loop, which holds the extractors, to apply.
    pub fn feature_outlier(&mut self) -> Option<faults::FeatureOutlier> {
        self.config
            .faults
            .feature_outliers
            .draw_outlier(&mut self.fault_rng)
    }

    /// The rig's config.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The cameras of this trial (for tests, benchmarks and recordings).
    pub fn cameras(&self) -> &[Camera; 2] {
        &self.cameras
    }

    /// Knock a camera out of place as `bump` says, without telling anyone.
    pub fn bump_camera(&mut self, bump: &BumpConfig) {
        let i = match bump.camera {
            CameraSide::Left => 0,
            CameraSide::Right => 1,
        };
        let [a, b, c] = bump.turn_deg.map(f64::to_radians);
        self.cameras[i] = self.cameras[i].perturbed(
            nalgebra::Vector3::from(bump.offset_mm),
            nalgebra::Vector3::new(a, b, c),
        );
    }

    /// The noise-free pixel coordinates (u_L, v_L, u_R, v_R) of a world point.
    pub fn true_image_point(&self, p: &Point3<f64>) -> Option<nalgebra::Vector4<f64>> {
        let l = self.cameras[0].project(p)?;
        let r = self.cameras[1].project(p)?;
        Some(nalgebra::Vector4::new(l.x, l.y, r.x, r.y))
    }

    /// The true tips in each image, (left, right) of (hand, target), noise
    /// free: the points of [`GroundTruth::hand_point_mm`] and
    /// [`GroundTruth::target_point_mm`].
    pub fn true_tips_px(&self) -> [[Option<Point2<f64>>; 2]; 2] {
        let hand = self.hand_point_mm();
        let target = self.target_point_mm();
        self.cameras
            .each_ref()
            .map(|c| [c.project(&hand), c.project(&target)])
    }

    /// What the hand at real-valued counts `q` hits, beyond the tolerance.
    fn contact_at(&self, q: &[f64; 4]) -> Option<Collision> {
        match &self.objects {
            Objects::Triangles { target } => self.contact(&self.hand_plate(q), target),
            Objects::Blocks(world) => {
                world.contact(&self.hand_frame(q), self.config.collision_tolerance_mm)
            }
        }
    }

    /// The hand's control point at real-valued counts `q`.
    fn hand_point_at(&self, q: &[f64; 4]) -> Point3<f64> {
        match &self.objects {
            Objects::Triangles { .. } => self.hand_plate(q).tip(),
            Objects::Blocks(world) => world.hand_point(&self.hand_frame(q)),
        }
    }

    fn contact(&self, hand: &Plate, target: &Plate) -> Option<Collision> {
        let tol = self.config.collision_tolerance_mm;
        let lowest = hand
            .corners
            .iter()
            .map(|c| c.z)
            .fold(f64::INFINITY, f64::min);
        if -lowest > tol {
            return Some(Collision {
                with: "table".into(),
                depth_mm: -lowest,
            });
        }
        plate_contact(hand, target)
            .filter(|d| *d > tol)
            .map(|depth_mm| Collision {
                with: "target".into(),
                depth_mm,
            })
    }
}

impl Rig for SimRig {
    fn motors(&self) -> &[MotorSpec] {
        &self.specs
    }

    /// The encoder counts as read: with `faults.encoder_glitches`, one
    /// motor's count may be off in this reading (the arm is where it was).
    fn positions(&self) -> Vec<i32> {
        let mut counts = self.true_positions();
        if let Some((joint, off)) = self.motor.glitch
            && let Some(k) = self.commanded.iter().position(|&j| j == joint)
        {
            counts[k] += off;
        }
        counts
    }

    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        let mut frame = self.render_frame();
        let faults = &self.config.faults;
        let (hand, target) = (self.hand_point_mm(), self.target_point_mm());
        let table = self.config.scene.background;
        for (image, camera) in [&mut frame.left, &mut frame.right]
            .into_iter()
            .zip(&self.cameras)
        {
            let tips = [camera.project(&hand), camera.project(&target)];
            faults.apply(image, tips, table, &mut self.fault_rng);
        }
        self.motor.glitch = faults.glitch(&self.commanded, &mut self.fault_rng);
        Ok(frame)
    }

    /// Moves are relative to where the motors are, not to a glitched
    /// reading: the motor controller knows its own counts.
    fn move_to(&mut self, target: &[i32]) -> Result<(), RigError> {
        let checked = uvs_rig_api::check_move(&self.specs, &self.true_positions(), target)?;
        self.execute(checked)
    }

    fn move_by(&mut self, delta: &[i32]) -> Result<(), RigError> {
        let target = uvs_rig_api::relative_target(&self.true_positions(), delta)?;
        self.move_to(&target)
    }

    fn execute(&mut self, checked: CheckedMove) -> Result<(), RigError> {
        let mut to = self.q;
        for (&j, &t) in self.commanded.iter().zip(checked.target()) {
            to[j] = t;
        }
        // Motor noise may land a move a little off its checked target:
        // kept inside the joint ranges.
        let mut landed = self
            .config
            .faults
            .landing(to, &self.commanded, &mut self.fault_rng);
        for (j, v) in landed.iter_mut().enumerate() {
            let [lo, hi] = self.arm.range(j);
            *v = (*v).clamp(lo, hi);
        }
        self.follow_path(landed);
        Ok(())
    }

    /// A stacking scene's gripper: see [`BlockWorld::close`] and
    /// [`BlockWorld::open`] for what happens to the blocks. A collision of the
    /// opening fingers is recorded like one of a move. Triangle scenes have no
    /// gripper ([`RigError::Unsupported`]).
    fn grip(&mut self, command: GripperCommand) -> Result<(), RigError> {
        let frame = self.hand_frame(&self.q_real());
        let tol = self.config.collision_tolerance_mm;
        let Objects::Blocks(world) = &mut self.objects else {
            return Err(RigError::Unsupported("gripper"));
        };
        let hit = match command {
            GripperCommand::Close => {
                world.close(&frame);
                None
            }
            GripperCommand::Open => world.open(&frame, tol),
        };
        if self.collision.is_none() {
            self.collision = hit;
        }
        Ok(())
    }

    /// The opening times `counts_per_mm` (0 closed on nothing, about
    /// `size_mm * counts_per_mm` holding a block); `None` for triangle scenes.
    fn gripper_counts(&self) -> Option<i32> {
        match &self.objects {
            Objects::Blocks(world) => Some(world.gripper_counts()),
            Objects::Triangles { .. } => None,
        }
    }
}

impl SimRig {
    /// The commanded motors' counts, without any encoder glitch.
    pub fn true_positions(&self) -> Vec<i32> {
        self.commanded.iter().map(|&j| self.q[j]).collect()
    }

    /// Both cameras' images of the scene as it is, before any fault.
    fn render_frame(&mut self) -> StereoFrame {
        let target = match &self.objects {
            Objects::Triangles { target } => *target,
            Objects::Blocks(world) => {
                let hand = self.hand_frame(&self.q_real());
                let solids = stacking::blocks_solids(world, &hand, self.config.scene.white);
                return self.capture_solids(&solids);
            }
        };
        let plates = [target, self.hand_plate(&self.q_real())];
        let bg = self.config.scene.background;
        let [left, right] = [0, 1].map(|i| {
            let camera = &self.cameras[i];
            self.optics[i].render(
                camera,
                Shown::Plates(&plates),
                Self::under(&mut self.backdrop, i, camera, bg),
                &self.config.render,
                &mut self.noise,
            )
        });
        StereoFrame { left, right }
    }

    /// All four joint counts (zed, shoulder, elbow, yaw: `arm::JOINT_NAMES` order).
    pub fn joint_counts(&self) -> [i32; 4] {
        self.q
    }

    /// Put the joints at `q` (zed, shoulder, elbow, yaw) as if the arm had moved
    /// there itself, e.g. where an emulated RTX's encoders say it went: the hand
    /// follows the same joint-space path with the same collision check as
    /// [`Rig::move_to`], but no per-move bound applies (the arm already moved).
    /// A joint outside its range is refused and nothing moves.
    pub fn set_joint_counts(&mut self, q: [i32; 4]) -> Result<(), RigError> {
        for (j, &v) in q.iter().enumerate() {
            let [min, max] = self.arm.range(j);
            if v < min || v > max {
                return Err(RigError::OutOfRange {
                    motor: JOINT_NAMES[j].to_string(),
                    target: i64::from(v),
                    min,
                    max,
                });
            }
        }
        self.follow_path(q);
        Ok(())
    }

    /// Move the joints to `to` along a straight joint-space path, stopping where
    /// the hand first hits something (recorded as the collision).
    fn follow_path(&mut self, to: [i32; 4]) {
        let from = self.q_real();
        let motor_from = self.q;
        self.config.faults.take_up(&mut self.motor, motor_from, to);
        // The joints end short of the motors by the slack (backlash).
        let slack = self.motor.slack;
        let joint_to: [f64; 4] = std::array::from_fn(|j| f64::from(to[j]) - slack[j]);
        // Follow the path in joint space and stop where the hand first hits something.
        let largest = from
            .iter()
            .zip(&joint_to)
            .map(|(a, b)| (b - a).abs())
            .fold(0.0, f64::max);
        let steps = (largest / 10.0).ceil().max(1.0) as usize;
        for k in 1..=steps {
            let t = k as f64 / steps as f64;
            let q: [f64; 4] = std::array::from_fn(|j| from[j] + (joint_to[j] - from[j]) * t);
            if self.collision.is_none()
                && let Some(hit) = self.contact_at(&q)
            {
                self.collision = Some(hit);
                self.q = std::array::from_fn(|j| (q[j] + slack[j]).round() as i32);
                self.carry_blocks();
                return;
            }
        }
        self.q = to;
        self.carry_blocks();
    }

    /// Move the held blocks to where the hand now is.
    fn carry_blocks(&mut self) {
        let frame = self.hand_frame(&self.q_real());
        if let Objects::Blocks(world) = &mut self.objects {
            world.carry(&frame);
        }
    }
}

impl GroundTruth for SimRig {
    /// Triangles: the hand triangle's tip. Blocks: the pads' midpoint with the
    /// hand empty, the held block's centre when it holds one.
    fn hand_point_mm(&self) -> Point3<f64> {
        self.hand_point_at(&self.q_real())
    }

    /// Triangles: the target triangle's tip. Blocks: the top-face centre of the
    /// tallest stack (see [`BlockWorld::target_point`]).
    fn target_point_mm(&self) -> Point3<f64> {
        match &self.objects {
            Objects::Triangles { target } => target.tip(),
            Objects::Blocks(world) => world.target_point(),
        }
    }

    fn collision(&self) -> Option<Collision> {
        self.collision.clone()
    }

    fn true_image_jacobian(&self) -> DMatrix<f64> {
        let q = self.q_real();
        let mut jac = DMatrix::zeros(4, self.commanded.len());
        for (col, &j) in self.commanded.iter().enumerate() {
            let at = |delta: f64| {
                let mut qq = q;
                qq[j] += delta;
                let tip = self.hand_point_at(&qq);
                self.true_image_point(&tip)
            };
            if let (Some(plus), Some(minus)) = (at(1.0), at(-1.0)) {
                jac.set_column(col, &((plus - minus) / 2.0));
            }
        }
        jac
    }

    fn blocks(&self) -> Option<crate::BlocksTruth> {
        match &self.objects {
            Objects::Blocks(world) => Some(world.truth()),
            Objects::Triangles { .. } => None,
        }
    }

    /// Triangles: `target` and `hand`, each one closed triangle. Blocks:
    /// `block_<i>`, `pad_<0|1>`, `finger_<0|1>` and `palm`, each a box's
    /// twelve edges (bottom and top loops, four uprights).
    fn outlines(&self) -> Vec<crate::Outline> {
        let q = self.q_real();
        let outline = |name: String, strips| crate::Outline { name, strips };
        match &self.objects {
            Objects::Triangles { target } => [("target", *target), ("hand", self.hand_plate(&q))]
                .into_iter()
                .map(|(name, plate)| {
                    let [a, b, c] = plate.corners;
                    outline(name.into(), vec![vec![a, b, c, a]])
                })
                .collect(),
            Objects::Blocks(world) => {
                let box_edges = |b: blocks::Cuboid| {
                    let c = b.corners();
                    let mut strips = vec![
                        vec![c[0], c[1], c[2], c[3], c[0]],
                        vec![c[4], c[5], c[6], c[7], c[4]],
                    ];
                    strips.extend((0..4).map(|i| vec![c[i], c[i + 4]]));
                    strips
                };
                let p = world.hand_parts(&self.hand_frame(&q));
                let hand = [
                    ("pad_0", p.pads[0]),
                    ("pad_1", p.pads[1]),
                    ("finger_0", p.fingers[0]),
                    ("finger_1", p.fingers[1]),
                    ("palm", p.palm),
                ];
                (0..world.blocks().len())
                    .map(|i| (format!("block_{i}"), world.cuboid(i)))
                    .chain(hand.map(|(name, part)| (name.to_string(), part)))
                    .map(|(name, b)| outline(name, box_edges(b)))
                    .collect()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setup_is_deterministic_and_visible() {
        let make = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            SimRig::new(
                SimConfig::default().check(()).expect("a valid config"),
                &mut rng,
                seed,
            )
            .expect("default scene sets up")
        };
        let (a, b) = (make(3), make(3));
        assert_eq!(a.positions(), b.positions());
        assert_eq!(a.hand_point_mm(), b.hand_point_mm());
        let h = a.hand_point_mm();
        let t = a.target_point_mm();
        assert!(
            (h.z - t.z - 200.0).abs() < 1.0,
            "hand starts 200 mm above the target tip"
        );
    }

    #[test]
    fn moves_are_checked_and_collisions_recorded() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut rig = SimRig::new(
            SimConfig::default().check(()).expect("a valid config"),
            &mut rng,
            5,
        )
        .expect("sets up");
        let start = rig.positions();
        let too_far = vec![start[0] + 5000, start[1], start[2]];
        assert!(rig.move_to(&too_far).is_err());
        assert_eq!(rig.positions(), start, "a refused move moves nothing");
        // Drive the zed straight down in allowed steps until something is hit.
        for _ in 0..20 {
            let p = rig.positions();
            rig.move_to(&[p[0], p[1], (p[2] - 700).max(-3478)])
                .expect("within limits");
            if rig.collision().is_some() {
                break;
            }
        }
        let hit = rig
            .collision()
            .expect("going down 900 mm hits the table or the target");
        assert!(hit.depth_mm > 0.0);
    }

    #[test]
    fn true_jacobian_is_invertible_at_the_start() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let rig = SimRig::new(
            SimConfig::default().check(()).expect("a valid config"),
            &mut rng,
            9,
        )
        .expect("sets up");
        let image = rig.true_image_jacobian();
        // p = (u_L, u_R, v_L): three of the four image rows span the motors.
        let j = image.select_rows(&[0, 2, 1]);
        let det = j.determinant();
        assert!(det.abs() > 1e-3, "J = {j}");
        // zed moves the hand up: v_L (down the image) falls with zed counts.
        assert!(image[(1, 2)] < 0.0);
    }

    /// Cameras placed close with a long lens while the hand starts high and
    /// the target region is large: the rough placement cannot show it all.
    fn crowded() -> SimConfig {
        let mut c = SimConfig::default();
        c.cameras.distance_mm = 800.0;
        c.cameras.left_focal_mm = 16.0;
        c.cameras.right_focal_mm = 16.0;
        c.scene.start_height_mm = 300.0;
        c.scene.region_size_mm = 200.0;
        c
    }

    #[test]
    fn cameras_that_do_not_show_the_workspace_are_aimed_at_it_and_backed_off() {
        let mut corrected = 0;
        for seed in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let rig = SimRig::new(crowded().check(()).expect("valid"), &mut rng, seed)
                .expect("a person can place the cameras to see this scene");
            let points = rig.workspace_points();
            for cam in rig.cameras() {
                assert!(
                    points.iter().all(|p| cam
                        .project(p)
                        .is_some_and(|q| cam.sees(&q, rig.config.visibility_margin_px))),
                    "seed {seed}: the whole workspace is inside both images"
                );
                let aim = Point3::new(380.0, 0.0, 155.0);
                assert!(
                    (cam.centre - aim).norm() <= rig.config.cameras.max_distance_mm + 50.0,
                    "seed {seed}: within the stated bound (plus the jitter)"
                );
            }
            corrected += rig.setup_redraws;
        }
        assert!(corrected > 0, "the crowded scene needs corrections");
    }

    #[test]
    fn a_workspace_that_cannot_be_shown_says_what_to_move() {
        let mut config = crowded();
        config.cameras.max_distance_mm = 850.0;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let Err(SetupError::WorkspaceOutOfView(why)) =
            SimRig::new(config.check(()).expect("valid"), &mut rng, 1).map(|_| ())
        else {
            panic!("no placement within 850 mm shows a 300 mm high workspace at 16 mm");
        };
        assert!(why.needs_distance_mm > 850.0, "{why}");
        let lens = why.longest_lens_mm.expect("the workspace is in front");
        assert!(lens < why.focal_mm, "{why}");
        let text = why.to_string();
        assert!(
            text.contains("move it back to at least") && text.contains("lens of at most"),
            "{text}"
        );
        // What it says is enough: allowed the distance it names, that camera
        // sees the workspace (and the other one names its own, if any).
        let mut fixed = crowded();
        fixed.cameras.max_distance_mm = why.needs_distance_mm + 1.0;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        match SimRig::new(fixed.check(()).expect("valid"), &mut rng, 1) {
            Ok(_) => {}
            Err(SetupError::WorkspaceOutOfView(next)) => {
                assert_ne!(next.camera, why.camera, "{next}");
            }
            Err(e) => panic!("{e}"),
        }
    }
}
