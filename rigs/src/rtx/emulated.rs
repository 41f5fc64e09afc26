//! [`EmulatedRtx`]: the simulator's scene driven through the real serial path.
//!
//! Every move goes host driver -> OS serial layer -> pty -> emulated IPs, exactly
//! as it would go to the arm; the simulator then follows the emulated joints, so
//! the cameras (rendered) and the ground truth (the simulator's) see where the
//! emulated arm really went. With the same seeds the scene, the cameras, the
//! start pose and the sensor noise are the simulator's own.

use super::camera::CameraSource;
use super::emulator::{EmulatorConfig, PowerOn};
use super::pty::EmulatorHandle;
use super::rig::{GripperConfig, Homing, RtxRig, RtxRigConfig};
use crate::sim::SimRig;
use crate::sim::arm::{ELBOW, SHOULDER, YAW, ZED};
use crate::{
    BlocksTruth, CheckedMove, Collision, GripperCommand, GroundTruth, MotorSpec, Outline, Rig,
    RigError, StereoFrame,
};
use nalgebra::{DMatrix, Point3};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// The camera source handed to the [`RtxRig`] when the simulator renders: never used.
struct Rendered;

impl CameraSource for Rendered {
    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        Err(RigError::Device(
            "the emulated rig renders its frames itself".into(),
        ))
    }
}

/// A simulated scene on an emulated RTX served on a pseudo-terminal.
pub struct EmulatedRtx {
    // Declaration order is drop order: the driver's port closes before the pty.
    rtx: RtxRig,
    sim: SimRig,
    emulator: EmulatorHandle,
    camera: Option<Box<dyn CameraSource>>,
}

impl EmulatedRtx {
    /// Spawn an emulator whose joints stand at `sim`'s start counts and open an
    /// [`RtxRig`] on its pty through the OS serial layer.
    ///
    /// The motors, ranges and per-move bound come from `sim`'s config (so the
    /// RTX's encoder counts are the simulator's), overriding `rig.motors` and
    /// `rig.arm`; `rig.define_home` is ignored (the counters already read the
    /// simulator's counts). `camera` `None` renders the simulator's scene; a
    /// source replaces the renderer (the scene is then only the arm's model, and
    /// its ground truth says nothing about what the cameras see).
    pub fn new(
        sim: SimRig,
        rig: &RtxRigConfig,
        emulator: &EmulatorConfig,
        camera: Option<Box<dyn CameraSource>>,
    ) -> Result<Self, RigError> {
        let q = sim.joint_counts();
        let mut start = emulator.start_counts;
        // IP1: elbow, shoulder, zed, yaw, gripper (the sim's, if it has one).
        start[1][0] = q[ELBOW];
        start[1][1] = q[SHOULDER];
        start[1][2] = q[ZED];
        start[1][3] = q[YAW];
        let gripper = sim.gripper_counts();
        if let Some(g) = gripper {
            start[1][4] = g;
        }
        // An emulator switched on homed reads true counts; one switched on
        // unhomed is homed as the rig's config says.
        let homing = match emulator.power_on {
            PowerOn::Homed => Homing::Assume,
            PowerOn::Unhomed => rig.homing.clone(),
        };
        // The emulated arm is the simulator's, whose yaw range stands still.
        let yaw_stops_per_elbow_count = 0.0;
        let gripper_range = emulator.gripper_range;
        let emulator = EmulatorHandle::spawn(EmulatorConfig {
            arm: sim.config().arm.clone(),
            start_counts: start,
            yaw_stops_per_elbow_count,
            ..emulator.clone()
        })
        .map_err(|e| RigError::Device(format!("RTX emulator: {e}")))?;
        let config = RtxRigConfig {
            motors: sim.config().motors.clone(),
            arm: sim.config().arm.clone(),
            define_home: false,
            homing,
            yaw_stops_per_elbow_count,
            // Opened, the fingers go back to where the sim opens them.
            gripper: gripper.map(|open_counts| GripperConfig {
                range: gripper_range,
                open_counts,
            }),
            ..rig.clone()
        };
        let source: Box<dyn CameraSource> = Box::new(Rendered);
        let rtx = RtxRig::open(emulator.path(), &config, source)?;
        if rtx.motors() != sim.motors() || rtx.positions() != sim.positions() {
            return Err(RigError::Device(format!(
                "RTX emulator: encoders read {:?} for {:?}, the simulator stands at {:?}",
                rtx.positions(),
                rtx.motors(),
                sim.positions()
            )));
        }
        Ok(Self {
            rtx,
            sim,
            emulator,
            camera,
        })
    }

    /// The simulator following the emulated arm.
    pub fn sim(&self) -> &SimRig {
        &self.sim
    }

    /// The simulator, e.g. to bump a camera.
    pub fn sim_mut(&mut self) -> &mut SimRig {
        &mut self.sim
    }

    /// The running emulator (its pty, its received frames, its joints).
    pub fn emulator(&self) -> &EmulatorHandle {
        &self.emulator
    }

    /// Whether frames are rendered from the simulator (no camera source given).
    pub fn renders(&self) -> bool {
        self.camera.is_none()
    }

    /// Stop the emulated arm now (dead stop to both IPs).
    pub fn stop(&mut self) -> Result<(), RigError> {
        self.rtx.stop()
    }

    /// See [`RtxRig::set_interrupt`].
    pub fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.rtx.set_interrupt(flag);
    }
}

impl Rig for EmulatedRtx {
    fn motors(&self) -> &[MotorSpec] {
        self.rtx.motors()
    }

    /// The RTX encoders as the driver read them back after the last move.
    fn positions(&self) -> Vec<i32> {
        self.rtx.positions()
    }

    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        match &mut self.camera {
            None => self.sim.capture(),
            Some(c) => c.capture(),
        }
    }

    /// Checked and sent over the serial line (the [`RtxRig`] stops the arm on any
    /// error); then the simulator's joints follow where the emulated joints went,
    /// through the simulator's own path and collision check.
    fn execute(&mut self, checked: CheckedMove) -> Result<(), RigError> {
        self.rtx.execute(checked)?;
        self.sim.set_joint_counts(self.emulator.arm_counts())
    }

    /// The scene decides where the fingers stop (on a block, or on each
    /// other); the emulated gripper then goes there over the line, and the
    /// task reads its counter back from the line.
    fn grip(&mut self, command: GripperCommand) -> Result<(), RigError> {
        self.sim.grip(command)?;
        let counts = self
            .sim
            .gripper_counts()
            .ok_or(RigError::Unsupported("gripper"))?;
        self.rtx.move_gripper(counts)
    }

    fn gripper_counts(&self) -> Option<i32> {
        self.rtx.gripper_counts()
    }
}

impl GroundTruth for EmulatedRtx {
    fn hand_point_mm(&self) -> Point3<f64> {
        self.sim.hand_point_mm()
    }

    fn target_point_mm(&self) -> Point3<f64> {
        self.sim.target_point_mm()
    }

    fn collision(&self) -> Option<Collision> {
        self.sim.collision()
    }

    fn true_image_jacobian(&self) -> DMatrix<f64> {
        self.sim.true_image_jacobian()
    }

    fn blocks(&self) -> Option<BlocksTruth> {
        self.sim.blocks()
    }

    fn outlines(&self) -> Vec<Outline> {
        self.sim.outlines()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rtx::DriverConfig;
    use crate::{ParamGuard, SimConfig};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn sim(seed: u64) -> SimRig {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        SimRig::new(
            SimConfig::default().check(()).expect("a valid config"),
            &mut rng,
            seed,
        )
        .expect("scene sets up")
    }

    fn fast() -> EmulatorConfig {
        EmulatorConfig {
            counts_per_sec_per_speed: 500.0,
            ..EmulatorConfig::default()
        }
    }

    #[test]
    fn encoders_start_at_the_sims_counts_and_moves_match_the_sim() {
        let mut alone = sim(4);
        let mut rig = EmulatedRtx::new(sim(4), &RtxRigConfig::default(), &fast(), None)
            .expect("emulated rig");
        assert_eq!(rig.positions(), alone.positions());
        assert_eq!(rig.emulator().arm_counts(), alone.joint_counts());
        let p = rig.positions();
        let target = [p[0] + 120, p[1] - 75, p[2] - 300];
        rig.move_to(&target).expect("move");
        alone.move_to(&target).expect("sim move");
        assert_eq!(rig.positions(), target);
        assert_eq!(rig.sim().joint_counts(), alone.joint_counts());
        assert_eq!(rig.hand_point_mm(), alone.hand_point_mm());
        // Same noise seed, same pose: the same pixels.
        let (a, b) = (
            rig.capture().expect("render"),
            alone.capture().expect("render"),
        );
        assert_eq!(a.left, b.left);
        assert_eq!(a.right, b.right);
        // The move went over the line: one write of new_position per motor.
        let writes = rig
            .emulator()
            .lock()
            .received()
            .iter()
            .filter(|f| f[0] >= 0x78 && f[0] <= 0x7C)
            .count();
        assert!(writes >= 3, "{writes} parameter writes");
    }

    #[test]
    fn a_refused_move_sends_nothing_and_moves_nothing() {
        let mut rig = EmulatedRtx::new(sim(6), &RtxRigConfig::default(), &fast(), None)
            .expect("emulated rig");
        let before = rig.emulator().lock().frames();
        let p = rig.positions();
        let start = rig.sim().joint_counts();
        assert!(matches!(
            rig.move_to(&[p[0] + 900, p[1], p[2]]),
            Err(RigError::StepTooLarge { .. })
        ));
        assert_eq!(rig.emulator().lock().frames(), before);
        assert_eq!(rig.sim().joint_counts(), start);
    }

    #[test]
    fn driving_down_collides_in_the_sim_after_the_emulated_move() {
        let mut rig = EmulatedRtx::new(sim(5), &RtxRigConfig::default(), &fast(), None)
            .expect("emulated rig");
        for _ in 0..20 {
            let p = rig.positions();
            rig.move_to(&[p[0], p[1], (p[2] - 700).max(-3478)])
                .expect("within limits");
            if rig.collision().is_some() {
                break;
            }
        }
        assert!(
            rig.collision().is_some(),
            "going down 900 mm hits something"
        );
    }

    #[test]
    fn an_interrupt_stops_the_arm_instead_of_moving() {
        let config = RtxRigConfig {
            driver: DriverConfig::default(),
            ..RtxRigConfig::default()
        };
        let mut rig = EmulatedRtx::new(sim(7), &config, &fast(), None).expect("emulated rig");
        let flag = Arc::new(AtomicBool::new(false));
        rig.set_interrupt(Arc::clone(&flag));
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
        let p = rig.positions();
        let before = rig.emulator().arm_counts();
        let e = rig
            .move_to(&[p[0] + 50, p[1], p[2]])
            .expect_err("interrupted");
        let msg = e.to_string();
        assert!(
            msg.contains("interrupted") && msg.contains("dead stop"),
            "{msg}"
        );
        assert_eq!(rig.emulator().arm_counts(), before);
        let stops = rig
            .emulator()
            .lock()
            .received()
            .iter()
            .filter(|f| f.as_slice() == [0x24])
            .count();
        assert_eq!(stops, 2, "a dead stop to each IP");
    }

    #[test]
    fn an_interrupt_during_a_long_move_stops_the_arm_part_way() {
        // Speed 100 x 1 count/s/speed: 500 counts take 5 s.
        let slow = EmulatorConfig {
            counts_per_sec_per_speed: 1.0,
            ..EmulatorConfig::default()
        };
        let mut rig =
            EmulatedRtx::new(sim(8), &RtxRigConfig::default(), &slow, None).expect("emulated rig");
        let flag = Arc::new(AtomicBool::new(false));
        rig.set_interrupt(Arc::clone(&flag));
        let p = rig.positions();
        let setter = {
            let flag = Arc::clone(&flag);
            std::thread::spawn(move || {
                std::thread::sleep(std::time::Duration::from_millis(300));
                flag.store(true, std::sync::atomic::Ordering::SeqCst);
            })
        };
        let started = std::time::Instant::now();
        let e = rig
            .move_to(&[p[0] + 500, p[1], p[2]])
            .expect_err("interrupted");
        let _ = setter.join();
        assert!(e.to_string().contains("dead stop"), "{e}");
        assert!(
            started.elapsed() < std::time::Duration::from_secs(3),
            "waited for the whole move: {:?}",
            started.elapsed()
        );
        let shoulder = rig.emulator().arm_counts()[SHOULDER];
        assert!(
            shoulder > p[0] && shoulder < p[0] + 450,
            "stopped at {shoulder}, from {}",
            p[0]
        );
        assert!(!rig.emulator().lock().moving(), "the arm still moves");
    }
}
