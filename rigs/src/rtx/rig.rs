//! [`RtxRig`]: the real arm as a [`Rig`], with cameras from a [`CameraSource`].

use super::camera::CameraSource;
use super::codec::{Command, Ctl, Ip, Mode, Param};
use super::driver::{DriverConfig, DriverError, JointTarget, RtxDriver};
use crate::sim::arm::{ArmConfig, ELBOW, JOINT_NAMES, SHOULDER, YAW, ZED};
use crate::{CheckedMove, MotorSpec, Rig, RigError, StereoFrame};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// How to set up the real rig; every field has a default.
#[derive(Debug, Clone, PartialEq)]
pub struct RtxRigConfig {
    /// The commanded motors, in order (from "zed", "shoulder", "elbow", "yaw").
    pub motors: Vec<String>,
    /// Ranges and the per-move bound, shared with the simulator.
    pub arm: ArmConfig,
    /// The driver's timing and retries.
    pub driver: DriverConfig,
    /// The speed parameter written to every commanded motor at start-up.
    pub speed: i16,
    /// Define home (every counter := 0) on IP1 at start-up: for an arm already
    /// standing at its home pose, instead of homing.
    pub define_home: bool,
}

impl Default for RtxRigConfig {
    fn default() -> Self {
        Self {
            motors: vec!["shoulder".into(), "elbow".into(), "zed".into()],
            arm: ArmConfig::default(),
            driver: DriverConfig::default(),
            speed: 100,
            define_home: false,
        }
    }
}

/// The controller of each simulator joint (all on IP1).
fn controller(joint: usize) -> Option<Ctl> {
    let n = match joint {
        ELBOW => 0,
        SHOULDER => 1,
        ZED => 2,
        YAW => 3,
        _ => return None,
    };
    Ctl::new(n)
}

fn range(arm: &ArmConfig, joint: usize) -> [i32; 2] {
    match joint {
        ZED => arm.zed_range,
        SHOULDER => arm.shoulder_range,
        ELBOW => arm.elbow_range,
        _ => arm.yaw_range,
    }
}

/// The UMI RTX over a serial line.
pub struct RtxRig {
    driver: RtxDriver,
    specs: Vec<MotorSpec>,
    ctls: Vec<Ctl>,
    positions: Vec<i32>,
    camera: Box<dyn CameraSource>,
}

fn device(e: &DriverError) -> RigError {
    RigError::Device(format!("RTX: {e}"))
}

impl RtxRig {
    /// Open the serial device at `path`, start the arm up and read its positions.
    pub fn open(
        path: &str,
        config: &RtxRigConfig,
        camera: Box<dyn CameraSource>,
    ) -> Result<Self, RigError> {
        let driver = RtxDriver::open(path, config.driver.clone()).map_err(|e| device(&e))?;
        Self::with_driver(driver, config, camera)
    }

    /// Start up an arm over an existing driver (e.g. a dry run).
    pub fn with_driver(
        driver: RtxDriver,
        config: &RtxRigConfig,
        camera: Box<dyn CameraSource>,
    ) -> Result<Self, RigError> {
        let mut specs = Vec::new();
        let mut ctls = Vec::new();
        for (i, name) in config.motors.iter().enumerate() {
            let joint = JOINT_NAMES.iter().position(|n| n == name);
            let Some((joint, ctl)) = joint.and_then(|j| controller(j).map(|c| (j, c))) else {
                return Err(RigError::Device(format!(
                    "RTX: unknown motor {name:?}; known: {JOINT_NAMES:?}"
                )));
            };
            if config.motors[..i].contains(name) {
                return Err(RigError::Device(format!(
                    "RTX: motor {name:?} listed twice"
                )));
            }
            let [min, max] = range(&config.arm, joint);
            specs.push(MotorSpec {
                name: name.clone(),
                min,
                max,
                max_step: config.arm.max_step_counts,
            });
            ctls.push(ctl);
        }
        let mut rig = Self {
            driver,
            specs,
            ctls,
            positions: Vec::new(),
            camera,
        };
        if let Err(e) = rig.set_up(config) {
            return Err(rig.fail(&e));
        }
        Ok(rig)
    }

    fn set_up(&mut self, config: &RtxRigConfig) -> Result<(), DriverError> {
        self.driver.start_up()?;
        if config.define_home {
            self.driver.define_home(Ip::Ip1)?;
        }
        for &ctl in &self.ctls {
            self.driver
                .send_ack(Ip::Ip1, Command::SetMode(Mode::Position, ctl))?;
            self.driver
                .send_ack(Ip::Ip1, Command::SetMode(Mode::Absolute, ctl))?;
            self.driver
                .write_param(Ip::Ip1, ctl, Param::Speed, config.speed)?;
        }
        self.positions = self.read_positions()?;
        Ok(())
    }

    fn read_positions(&mut self) -> Result<Vec<i32>, DriverError> {
        let mut out = Vec::with_capacity(self.ctls.len());
        for i in 0..self.ctls.len() {
            out.push(i32::from(self.driver.read_position(Ip::Ip1, self.ctls[i])?));
        }
        Ok(out)
    }

    /// Stop the arm and turn `e` into the rig error, naming the stop's outcome.
    fn fail(&mut self, e: &DriverError) -> RigError {
        let stop = match self.driver.emergency_stop() {
            Ok(()) => "arm stopped (dead stop sent to both IPs)".to_string(),
            Err(s) => format!("stopping the arm failed too: {s}"),
        };
        RigError::Device(format!("RTX: {e}; {stop}"))
    }

    /// Read the positions from the arm again (`positions()` returns the last read).
    pub fn refresh_positions(&mut self) -> Result<Vec<i32>, RigError> {
        match self.read_positions() {
            Ok(p) => {
                self.positions.clone_from(&p);
                Ok(p)
            }
            Err(e) => Err(self.fail(&e)),
        }
    }

    /// Stop the arm now: 0x24 dead stop to both IPs (e.g. after Ctrl-C between moves).
    pub fn stop(&mut self) -> Result<(), RigError> {
        self.driver
            .emergency_stop()
            .map_err(|e| RigError::Device(format!("RTX: stopping the arm failed: {e}")))
    }

    /// A flag that, once set (e.g. by a Ctrl-C handler), makes the next or the
    /// current move fail; the rig then stops the arm and says so in the error.
    pub fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.driver.set_interrupt(flag);
    }

    /// The driver, e.g. for its dry-run log.
    pub fn driver(&self) -> &RtxDriver {
        &self.driver
    }
}

impl Rig for RtxRig {
    fn motors(&self) -> &[MotorSpec] {
        &self.specs
    }

    /// The positions read after the last move (or at start-up), counts.
    fn positions(&self) -> Vec<i32> {
        self.positions.clone()
    }

    fn capture(&mut self) -> Result<StereoFrame, RigError> {
        self.camera.capture()
    }

    /// Checked (by [`Rig::move_to`]) before a single byte goes out.
    fn execute(&mut self, checked: CheckedMove) -> Result<(), RigError> {
        let target = checked.target();
        let mut targets = Vec::with_capacity(target.len());
        for ((&t, &ctl), spec) in target.iter().zip(&self.ctls).zip(&self.specs) {
            let counts = i16::try_from(t).map_err(|_| RigError::OutOfRange {
                motor: spec.name.clone(),
                target: i64::from(t),
                min: i32::from(i16::MIN),
                max: i32::from(i16::MAX),
            })?;
            targets.push(JointTarget {
                ip: Ip::Ip1,
                ctl,
                counts,
            });
        }
        match self.driver.move_to(&targets) {
            Ok(reached) => {
                self.positions = reached.into_iter().map(i32::from).collect();
                Ok(())
            }
            Err(e) => Err(self.fail(&e)),
        }
    }
}
