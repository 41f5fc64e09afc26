//! [`RtxRig`]: the real arm as a [`Rig`], with cameras from a [`CameraSource`].

use super::camera::CameraSource;
use super::codec::Drive;
use super::codec::{Command, Ctl, Ip, Mode, Param};
use super::driver::{DriverConfig, DriverError, JointTarget, RtxDriver};
use super::homing::{HomingPlan, StopSeek};
use crate::sim::arm::{ArmConfig, ELBOW, JOINT_NAMES, SHOULDER, YAW, ZED};
use crate::{CheckedMove, GripperCommand, MotorSpec, Rig, RigError, StereoFrame};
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
    /// standing at its home pose, instead of homing (the arm then counts as homed).
    pub define_home: bool,
    /// How the rig makes sure the counters are true before it moves.
    pub homing: Homing,
    /// How far the yaw's stops move per elbow count (RTX.md: elbow/3).
    pub yaw_stops_per_elbow_count: f64,
    /// The gripper (IP1, controller 4), if the task uses it.
    pub gripper: Option<GripperConfig>,
}

/// The gripper's counts.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperConfig {
    /// Its range, counts (RTX.md: -30..1200, 0 to 90 mm).
    pub range: [i32; 2],
    /// The count an open command moves it to.
    pub open_counts: i32,
}

impl Default for GripperConfig {
    fn default() -> Self {
        Self {
            range: [-30, 1200],
            open_counts: 1100,
        }
    }
}

/// How the rig knows its counters are true (the count ranges it checks every
/// move against mean nothing on an arm that was not homed).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Homing {
    /// Read homing's marker ([`super::homing::HOMED_MARK`]) at start-up and
    /// refuse every move if it is not there.
    #[default]
    Check,
    /// Home against the end stops at start-up.
    EndStops(HomingPlan),
    /// Trust the counters as they read (an arm homed by other means).
    Assume,
}

impl Default for RtxRigConfig {
    fn default() -> Self {
        Self {
            motors: vec!["shoulder".into(), "elbow".into(), "zed".into()],
            arm: ArmConfig::default(),
            driver: DriverConfig::default(),
            speed: 100,
            define_home: false,
            homing: Homing::Check,
            yaw_stops_per_elbow_count: 1.0 / 3.0,
            gripper: None,
        }
    }
}

/// The gripper's controller (IP1).
const GRIPPER: Ctl = Ctl::ALL[4];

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
    /// Whether the counters are true (homed, or assumed so).
    homed: bool,
    /// How far the yaw's stops move per elbow count.
    yaw_stops_per_elbow_count: f64,
    /// The elbow's counter, read at start-up, when the yaw is commanded and
    /// the elbow is not (it then stays where it is).
    elbow_counts: Option<i32>,
    /// The gripper's settings and its counter as last read.
    gripper: Option<(GripperConfig, i32)>,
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
            homed: false,
            yaw_stops_per_elbow_count: config.yaw_stops_per_elbow_count,
            elbow_counts: None,
            gripper: config.gripper.clone().map(|g| (g, 0)),
        };
        if let Err(e) = rig.set_up(config) {
            return Err(rig.fail(&e));
        }
        Ok(rig)
    }

    fn set_up(&mut self, config: &RtxRigConfig) -> Result<(), DriverError> {
        self.driver.start_up()?;
        match &config.homing {
            Homing::EndStops(plan) => {
                self.driver.home_by_end_stops(plan)?;
                self.homed = true;
            }
            Homing::Assume => self.homed = true,
            Homing::Check => self.homed = self.driver.is_homed()?,
        }
        if config.define_home {
            self.driver.define_home(Ip::Ip1)?;
            self.homed = true;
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
        if let Some((_, counts)) = &mut self.gripper {
            *counts = i32::from(self.driver.read_position(Ip::Ip1, GRIPPER)?);
        }
        let names = |n: &str| self.specs.iter().any(|s| s.name == n);
        if names("yaw") && !names("elbow") {
            let elbow = Ctl::new(0).expect("controller 0");
            self.elbow_counts = Some(i32::from(self.driver.read_position(Ip::Ip1, elbow)?));
        }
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

    /// Move the gripper to `counts`, checked against its range first (and
    /// refused on an unhomed arm, like every move).
    pub fn move_gripper(&mut self, counts: i32) -> Result<(), RigError> {
        let Some((g, _)) = &self.gripper else {
            return Err(RigError::Unsupported("gripper"));
        };
        let [min, max] = g.range;
        if counts < min || counts > max {
            return Err(RigError::OutOfRange {
                motor: "gripper".into(),
                target: i64::from(counts),
                min,
                max,
            });
        }
        if let Some(refused) = self.refuse_unhomed() {
            return Err(refused);
        }
        let target = JointTarget {
            ip: Ip::Ip1,
            ctl: GRIPPER,
            // Within the range checked above, which fits 16 bits.
            counts: counts as i16,
        };
        match self.driver.move_to(&[target]) {
            Ok(reached) => {
                self.set_gripper(reached[0]);
                Ok(())
            }
            Err(e) => Err(self.fail(&e)),
        }
    }

    fn set_gripper(&mut self, counts: i16) {
        if let Some((_, c)) = &mut self.gripper {
            *c = i32::from(counts);
        }
    }

    /// Whether the counters are known to be true (see [`Homing`]).
    pub fn is_homed(&self) -> bool {
        self.homed
    }

    /// The yaw's range with the elbow at `elbow` counts: its stops ride on the
    /// elbow (RTX.md), within the configured range.
    fn yaw_range_at(&self, elbow: i32, yaw: &MotorSpec) -> [i32; 2] {
        let shift = f64::from(elbow) * self.yaw_stops_per_elbow_count;
        let lo = (f64::from(yaw.min) + shift).ceil() as i32;
        let hi = (f64::from(yaw.max) + shift).floor() as i32;
        [lo.max(yaw.min), hi.min(yaw.max)]
    }

    /// A move the arm would refuse or hit a stop on: not homed, or the yaw
    /// beyond the stop the elbow's target puts it at.
    fn refuse(&self, target: &[i32]) -> Option<RigError> {
        if let Some(refused) = self.refuse_unhomed() {
            return Some(refused);
        }
        let yaw = self.specs.iter().position(|s| s.name == "yaw")?;
        let elbow = match self.specs.iter().position(|s| s.name == "elbow") {
            Some(e) => target[e],
            None => self.elbow_counts?,
        };
        let [min, max] = self.yaw_range_at(elbow, &self.specs[yaw]);
        let t = target[yaw];
        (t < min || t > max).then(|| RigError::OutOfRange {
            motor: format!("yaw (its stops moved by the elbow at {elbow} counts)"),
            target: i64::from(t),
            min,
            max,
        })
    }

    fn refuse_unhomed(&self) -> Option<RigError> {
        if !self.homed {
            return Some(RigError::Device(
                "RTX: the arm is not homed (no homing marker in IP1's user RAM): home it \
                 (`uvs rtx home --device D`, or rig.homing = \"end-stops\"), or pass \
                 --assume-homed (rig.homing = \"assume\") for an arm homed by other means; \
                 nothing moved"
                    .into(),
            ));
        }
        None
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
        if let Some(refused) = self.refuse(target) {
            return Err(refused);
        }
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

    /// Open: to the configured count. Close: driven closed until it stalls
    /// (on a block, or on its stop), as homing finds a stop.
    fn grip(&mut self, command: GripperCommand) -> Result<(), RigError> {
        let Some((g, _)) = &self.gripper else {
            return Err(RigError::Unsupported("gripper"));
        };
        match command {
            GripperCommand::Open => self.move_gripper(g.open_counts),
            GripperCommand::Close => {
                if let Some(refused) = self.refuse_unhomed() {
                    return Err(refused);
                }
                let seek = StopSeek {
                    ip: Ip::Ip1,
                    ctl: GRIPPER,
                    drive: Drive::Backward,
                    counts_at_stop: None,
                };
                let plan = HomingPlan::default();
                match self
                    .driver
                    .seek_stops(&[seek], plan.stall_time, plan.stage_timeout)
                {
                    Ok(r) => {
                        self.set_gripper(r[0].counter_at_stop);
                        Ok(())
                    }
                    Err(e) => Err(self.fail(&e)),
                }
            }
        }
    }

    fn gripper_counts(&self) -> Option<i32> {
        self.gripper.as_ref().map(|(_, c)| *c)
    }
}
