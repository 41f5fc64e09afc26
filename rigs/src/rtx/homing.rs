//! Host-driven end-stop homing (RTX.md, "Homing (host-driven variant)"): each
//! joint is driven by manual go to a mechanical stop, the stall is detected from
//! its position (and status), the stop's known count is written into its
//! counter, and the arm is moved to its zero pose. Afterwards a marker in IP1's
//! user RAM says the counters are true, so a later run can tell a homed arm
//! from one switched on since (a reset or restart clears the user RAM).
//!
//! The order follows the public drivers: zed up, the gripper closed at half
//! force, the wrists to their coupled corner, the shoulder forward, then yaw
//! and elbow backward. The yaw's stops ride on the elbow (RTX.md: shifted by
//! elbow/3), so the yaw is driven back once before the elbow (a yaw near its
//! upper stop would otherwise block the elbow) and once after it, when its stop
//! stands where the known count says.

use super::codec::{Command, Ctl, Drive, Ip, MotorFlags, Param, Stop};
use super::driver::{DriverError, JointTarget, RtxDriver};
use crate::sim::arm::ArmConfig;
use std::time::{Duration, Instant};

/// The value homing leaves in IP1's user RAM (controller 0): "HM".
pub const HOMED_MARK: i16 = 0x4D48;

/// One joint driven to one of its stops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StopSeek {
    /// The joint's IP.
    pub ip: Ip,
    /// The joint's controller.
    pub ctl: Ctl,
    /// Towards which stop.
    pub drive: Drive,
    /// The count to write at the stop; `None` for a stop that only brings the
    /// joint where the next stage needs it.
    pub counts_at_stop: Option<i16>,
}

/// The whole homing sequence; [`HomingPlan::default`] is RTX.md's arm.
#[derive(Debug, Clone, PartialEq)]
pub struct HomingPlan {
    /// Joints driven together, stage by stage.
    pub stages: Vec<Vec<StopSeek>>,
    /// Then these moves, one after another, the joints of each together (the
    /// zero pose by default).
    pub then: Vec<Vec<JointTarget>>,
    /// Joints whose max_force is halved while they seek their stop (the
    /// gripper closes on its stop at half force).
    pub half_force: Vec<(Ip, Ctl)>,
    /// Speed parameter of every joint while homing.
    pub speed: i16,
    /// A joint whose position has not changed by more than a count for this
    /// long is at its stop.
    pub stall_time: Duration,
    /// Give up on a stage after this long.
    pub stage_timeout: Duration,
}

/// Where each stop stands, counts (the emulator's and the simulator's ranges).
#[derive(Debug, Clone, PartialEq)]
pub struct StopCounts {
    /// Zed, shoulder, elbow and yaw ranges.
    pub arm: ArmConfig,
    /// Gripper range.
    pub gripper: [i32; 2],
    /// Range of wrist1 + wrist2.
    pub wrist_sum: [i32; 2],
    /// Range of wrist1 - wrist2.
    pub wrist_diff: [i32; 2],
    /// How far the yaw's stops move per elbow count.
    pub yaw_stops_per_elbow_count: f64,
}

impl Default for StopCounts {
    fn default() -> Self {
        Self {
            arm: ArmConfig::default(),
            gripper: [-30, 1200],
            wrist_sum: [-2642, 108],
            wrist_diff: [-3560, 4882],
            yaw_stops_per_elbow_count: 1.0 / 3.0,
        }
    }
}

impl StopCounts {
    /// Each wrist's own range (wrist1, wrist2), counts: the extremes of the
    /// sum and difference ranges' corners.
    pub fn wrist_ranges(&self) -> ([i32; 2], [i32; 2]) {
        let (s, d) = (self.wrist_sum, self.wrist_diff);
        (
            [(s[0] + d[0]) / 2, (s[1] + d[1]) / 2],
            [(s[0] - d[1]) / 2, (s[1] - d[0]) / 2],
        )
    }
}

fn ctl(n: u8) -> Ctl {
    Ctl::new(n).expect("controllers 0-4")
}

fn count(v: f64) -> i16 {
    v.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

impl HomingPlan {
    /// The sequence for an arm whose stops stand at `stops`.
    pub fn new(stops: &StopCounts) -> Self {
        use Drive::{Backward, Forward};
        let seek = |ip, c, drive, at: Option<f64>| StopSeek {
            ip,
            ctl: ctl(c),
            drive,
            counts_at_stop: at.map(count),
        };
        let a = &stops.arm;
        let (s0, d0) = (
            f64::from(stops.wrist_sum[0]),
            f64::from(stops.wrist_diff[0]),
        );
        let elbow_stop = f64::from(a.elbow_range[0]);
        let yaw_stop = f64::from(a.yaw_range[0]) + elbow_stop * stops.yaw_stops_per_elbow_count;
        let (ip0, ip1) = (Ip::Ip0, Ip::Ip1);
        let stages = vec![
            vec![seek(ip1, 2, Forward, Some(f64::from(a.zed_range[1])))],
            vec![seek(ip1, 4, Backward, Some(f64::from(stops.gripper[0])))],
            // The wrists' sum to its lower stop, then along it to the corner
            // where the difference stops too.
            vec![seek(ip0, 2, Backward, None), seek(ip0, 3, Backward, None)],
            vec![
                seek(ip0, 2, Backward, Some((s0 + d0) / 2.0)),
                seek(ip0, 3, Forward, Some((s0 - d0) / 2.0)),
            ],
            vec![seek(ip1, 1, Forward, Some(f64::from(a.shoulder_range[1])))],
            vec![seek(ip1, 3, Backward, None)],
            vec![seek(ip1, 0, Backward, Some(elbow_stop))],
            vec![seek(ip1, 3, Backward, Some(yaw_stop))],
        ];
        let zero = |ip, c| JointTarget {
            ip,
            ctl: ctl(c),
            counts: 0,
        };
        Self {
            stages,
            // The yaw first: at the elbow's stop its range still holds 0. The
            // wrists together: either alone would leave their coupled range.
            then: vec![
                vec![zero(ip1, 3)],
                vec![zero(ip1, 0)],
                vec![zero(ip1, 1)],
                vec![zero(ip0, 2), zero(ip0, 3)],
                vec![zero(ip1, 4)],
            ],
            half_force: vec![(ip1, ctl(4))],
            speed: 100,
            stall_time: Duration::from_millis(300),
            stage_timeout: Duration::from_secs(120),
        }
    }
}

impl Default for HomingPlan {
    fn default() -> Self {
        Self::new(&StopCounts::default())
    }
}

/// What one joint did while homing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeekReport {
    /// The joint.
    pub seek: StopSeek,
    /// Its counter when it stalled, before the known count was written.
    pub counter_at_stop: i16,
    /// Its last motor status.
    pub status: MotorFlags,
    /// How long it took to stall, ms.
    pub elapsed_ms: u64,
}

impl RtxDriver {
    /// Manual go on `ip`: each controller driven, stopped or left unpowered.
    pub fn manual_go(&mut self, ip: Ip, drives: [Drive; 5]) -> Result<(), DriverError> {
        self.send_ack(ip, Command::ManualGo(drives))
    }

    /// Whether homing's marker stands in IP1's user RAM.
    pub fn is_homed(&mut self) -> Result<bool, DriverError> {
        Ok(self.read_param(Ip::Ip1, ctl(0), Param::UserRam)? == HOMED_MARK)
    }

    /// Home every joint against its end stops as `plan` says, after a start-up
    /// ([`RtxDriver::start_up`]): reset both IPs, drive each stage's joints to
    /// their stops, write the known counts, move to the plan's pose, leave the
    /// marker. Any error stops the arm (manual stop, then the dead stop).
    pub fn home_by_end_stops(&mut self, plan: &HomingPlan) -> Result<Vec<SeekReport>, DriverError> {
        let outcome = self.run_homing(plan);
        if outcome.is_err() {
            let _ = self.emergency_stop();
        }
        outcome
    }

    fn run_homing(&mut self, plan: &HomingPlan) -> Result<Vec<SeekReport>, DriverError> {
        for ip in [Ip::Ip0, Ip::Ip1] {
            self.send_ack(ip, Command::Reset)?;
            self.send_ack(ip, Command::Stop(Stop::FreeOff))?;
        }
        let mut joints: Vec<(Ip, Ctl)> = plan
            .stages
            .iter()
            .flatten()
            .map(|s| (s.ip, s.ctl))
            .chain(plan.then.iter().flatten().map(|t| (t.ip, t.ctl)))
            .collect();
        joints.sort_by_key(|&(ip, c)| (ip.index(), c.get()));
        joints.dedup();
        for &(ip, c) in &joints {
            self.write_param(ip, c, Param::Speed, plan.speed)?;
        }
        let mut forces = Vec::new();
        for &(ip, c) in &plan.half_force {
            let force = self.read_param(ip, c, Param::MaxForce)?;
            self.write_param(ip, c, Param::MaxForce, force / 2)?;
            forces.push((ip, c, force));
        }
        let mut reports = Vec::new();
        for stage in &plan.stages {
            reports.extend(self.seek_stops(stage, plan.stall_time, plan.stage_timeout)?);
        }
        for (ip, c, force) in forces {
            self.write_param(ip, c, Param::MaxForce, force)?;
        }
        for targets in &plan.then {
            self.move_to(targets)?;
        }
        self.write_param(Ip::Ip1, ctl(0), Param::UserRam, HOMED_MARK)?;
        Ok(reports)
    }

    /// Drive the stage's joints until each stalls (its position still for
    /// `stall_time`, or stopped by its controller at a limit), stop it, write
    /// its count. Also how the gripper closes on a block.
    pub fn seek_stops(
        &mut self,
        stage: &[StopSeek],
        stall_time: Duration,
        timeout: Duration,
    ) -> Result<Vec<SeekReport>, DriverError> {
        let start = Instant::now();
        let mut done: Vec<Option<SeekReport>> = vec![None; stage.len()];
        let mut still: Vec<(i16, Instant)> = Vec::with_capacity(stage.len());
        for s in stage {
            still.push((self.read_position(s.ip, s.ctl)?, Instant::now()));
        }
        self.drive_stage(stage, &done)?;
        while done.iter().any(Option::is_none) {
            self.check_interrupt("while homing")?;
            if start.elapsed() > timeout {
                let s = stage[done.iter().position(Option::is_none).unwrap_or(0)];
                return Err(DriverError::HomingTimeout {
                    ip: s.ip.to_string(),
                    ctl: s.ctl.to_string(),
                    waited_ms: start.elapsed().as_millis() as u64,
                });
            }
            let mut newly = false;
            for (i, s) in stage.iter().enumerate() {
                if done[i].is_some() {
                    continue;
                }
                let status = self.motor_status(s.ip, s.ctl)?;
                let position = self.read_position(s.ip, s.ctl)?;
                let (last, since) = still[i];
                if (i32::from(position) - i32::from(last)).abs() > 1 {
                    still[i] = (position, Instant::now());
                    continue;
                }
                // A blocked joint: still for the stall time, or stopped by the
                // controller with its error-limit or end-stop bit.
                let stopped = !status.has(MotorFlags::TASK_IN_PROGRESS)
                    && (status.has(MotorFlags::ERROR_LIMIT) || status.has(MotorFlags::AXIS_RESET));
                if stopped || since.elapsed() >= stall_time {
                    done[i] = Some(SeekReport {
                        seek: *s,
                        counter_at_stop: position,
                        status,
                        elapsed_ms: start.elapsed().as_millis() as u64,
                    });
                    newly = true;
                }
            }
            if newly {
                self.drive_stage(stage, &done)?;
            }
            std::thread::sleep(self.config().poll_interval);
        }
        for s in stage {
            if let Some(counts) = s.counts_at_stop {
                self.write_position(s.ip, s.ctl, counts)?;
            }
        }
        Ok(done.into_iter().flatten().collect())
    }

    /// One manual go per IP of the stage: the joints not yet at their stop
    /// driven, the others stopped (powered).
    fn drive_stage(
        &mut self,
        stage: &[StopSeek],
        done: &[Option<SeekReport>],
    ) -> Result<(), DriverError> {
        for ip in [Ip::Ip0, Ip::Ip1] {
            let mut drives = [Drive::Stop; 5];
            let mut any = false;
            for (s, d) in stage.iter().zip(done) {
                if s.ip == ip {
                    any = true;
                    if d.is_none() {
                        drives[usize::from(s.ctl.get())] = s.drive;
                    }
                }
            }
            if any {
                self.manual_go(ip, drives)?;
            }
        }
        Ok(())
    }
}
