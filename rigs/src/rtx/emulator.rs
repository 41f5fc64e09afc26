//! An emulator of the RTX's two intelligent peripherals (IPs): a pure state
//! machine fed command bytes with a timestamp, answering reply bytes. No I/O:
//! [`super::pty`] serves it on a pseudo-terminal, the driver's dry run feeds it
//! directly.
//!
//! Positions are kept in the simulator's counts ([`ArmConfig`]): `actual` is
//! where the joint physically is, and end stops are the config's ranges. The
//! counter the host reads is `actual - offset`; define home and position writes
//! move the offset, not the joint.
//!
//! Choices where RTX.md says nothing (documented so tests can rely on them):
//! - After power-on (and after an injected restart) an IP answers every command
//!   but GO with 0x0F (0x0E after a restart) and does not execute it, until GO.
//!   Both start-up variants of RTX.md then work.
//! - Every first-step parameter form, both interpolation prefixes, and toggle mode
//!   are accepted; the status replies' third byte is 0.
//! - Numeric go on an axis whose task is still in progress, and a position write
//!   while it moves, answer 0x03 "axis busy".
//! - Selecting a read-only parameter (error, current_force, actual_position) for
//!   writing answers 0x06; a parameter number above 15 or a bad value answers 0x05.
//! - Motion is at constant speed `speed * counts_per_sec_per_speed` (no ramps);
//!   nothing moves until 0x27 "free off". A joint blocked by its end stop builds
//!   up error; past error_limit the task ends with the error-limit bit.
//! - 0x20 reset keeps positions and counters, stops and unpowers the IP and
//!   reloads default parameters.

use super::codec::{
    Command, Ctl, Drive, GeneralFlags, Ip, Mode, MotorFlags, Param, Reply, ReplyCode, SelectForm,
    Stop, checksum_of, command_len, decode_command,
};
use crate::sim::arm::ArmConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

/// Faults to inject, counted in frames: frame n is the n-th complete (or timed
/// out) command frame since power-on, see [`Emulator::frames`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Garble the last byte of the reply to this frame (XOR 0x5A).
    pub garble_reply_at: Option<u64>,
    /// Send no reply to this frame (the command is still executed).
    pub drop_reply_at: Option<u64>,
    /// Restart this IP when a numeric-go move of one of its joints is half done.
    pub restart_mid_move: Option<Ip>,
    /// The line goes away on this frame: no reply, and the serving pty closes.
    pub line_gone_at: Option<u64>,
    /// From this frame on, IP1 restarts halfway through its next numeric-go
    /// move (as `restart_mid_move`).
    pub restart_after: Option<u64>,
    /// Answer this many numeric gos with 0x03 "axis busy" before accepting one.
    pub busy_numeric_gos: u32,
    /// Faults drawn at random, frame by frame.
    pub rates: FaultRates,
}

/// Faults drawn at random: each frame (or numeric go) on its own, with
/// these chances, from a generator seeded with `seed` at power-on
/// ([`Emulator::new`]), so that the same host commands meet the same faults.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultRates {
    /// Chance that a reply's last byte is garbled (XOR 0x5A).
    pub garble: f64,
    /// Chance that a reply is not sent (the command is still executed).
    pub drop: f64,
    /// Chance that a numeric go is answered 0x03 "axis busy".
    pub busy: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl FaultRates {
    /// An error naming the first chance outside [0, 1].
    pub fn check(&self) -> Result<(), String> {
        for (name, p) in [
            ("garble", self.garble),
            ("drop", self.drop),
            ("busy", self.busy),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("the {name} rate must be in [0, 1], got {p}"));
            }
        }
        Ok(())
    }
}

/// How the emulated arm behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Kinematics and ranges shared with the simulator (end stops = ranges).
    pub arm: ArmConfig,
    /// Gripper range, counts (RTX.md: -30..1200).
    pub gripper_range: [i32; 2],
    /// Range of wrist1 + wrist2, counts (RTX.md: -2642..108).
    pub wrist_sum_range: [i32; 2],
    /// Range of wrist1 - wrist2, counts (RTX.md: -3560..4882).
    pub wrist_diff_range: [i32; 2],
    /// Where each joint stands at power-on, per IP and controller, counts.
    pub start_counts: [[i32; 5]; 2],
    /// What the counters read at power-on.
    pub power_on: PowerOn,
    /// How far the yaw's end stops move per count of the elbow (RTX.md: the
    /// yaw range is shifted by elbow/3).
    pub yaw_stops_per_elbow_count: f64,
    /// Motion speed: counts per second per unit of the speed parameter.
    pub counts_per_sec_per_speed: f64,
    /// An incomplete 3-byte frame older than this is dropped with 0x0B.
    pub frame_timeout: Duration,
    /// The IP listening at power-on.
    pub listening_at_power_on: Ip,
    /// Bytes of the version reply.
    pub version: (u8, u8),
    /// Faults to inject.
    pub faults: Faults,
    /// Time on the line per byte, each way, when served on a pty (zero:
    /// instant; [`BYTE_TIME_9600`] for the arm's line rate).
    pub byte_time: Duration,
}

/// One byte at 9600 baud, 8N1: ten bits.
pub const BYTE_TIME_9600: Duration = Duration::from_micros(1042);

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            arm: ArmConfig::default(),
            gripper_range: [-30, 1200],
            wrist_sum_range: [-2642, 108],
            wrist_diff_range: [-3560, 4882],
            start_counts: [[0; 5]; 2],
            power_on: PowerOn::Homed,
            yaw_stops_per_elbow_count: 1.0 / 3.0,
            // Speed 100 -> 1000 counts/s: the shoulder at ~34 deg/s.
            counts_per_sec_per_speed: 10.0,
            frame_timeout: Duration::from_millis(50),
            listening_at_power_on: Ip::Ip0,
            version: (3, 0),
            faults: Faults::default(),
            byte_time: Duration::ZERO,
        }
    }
}

/// What the counters read when the arm is switched on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PowerOn {
    /// The true counts, as if the arm had been homed: what the emulated rig
    /// uses, so that its encoders read the simulator's counts.
    #[default]
    Homed,
    /// Zero wherever each joint stands, as incremental encoders do: a host
    /// must home the arm against its end stops before the counts mean anything.
    Unhomed,
}

impl EmulatorConfig {
    /// Where this arm's stops stand, for homing it
    /// ([`super::homing::HomingPlan::new`]).
    pub fn stop_counts(&self) -> super::homing::StopCounts {
        super::homing::StopCounts {
            arm: self.arm.clone(),
            gripper: self.gripper_range,
            wrist_sum: self.wrist_sum_range,
            wrist_diff: self.wrist_diff_range,
            yaw_stops_per_elbow_count: self.yaw_stops_per_elbow_count,
        }
    }
}

/// A draw that comes true with chance `p` (none for `p` not above 0, so a
/// chance left at 0 draws nothing).
fn chance(rng: &mut ChaCha8Rng, p: f64) -> bool {
    p > 0.0 && rng.random_bool(p.min(1.0))
}

/// How many received frames the log keeps, at least.
const RECEIVED_KEPT: usize = 10_000;

/// The emulator's parameter defaults (the firmware's are not public).
const DEFAULT_PARAMS: [i16; 16] = [0, 0, 300, 0, 100, 40, 0, 80, 2, 0, 100, 0, 10, 0, 0, 0];

/// The allowed values of a writable parameter.
fn param_allows(p: Param, v: i16) -> bool {
    match p {
        Param::Speed => (1..=1000).contains(&v),
        Param::ErrorLimit => v >= 1,
        Param::DeadBand | Param::MaxForce | Param::AccelerationTime => (0..=1000).contains(&v),
        _ => true,
    }
}

fn read_only(p: Param) -> bool {
    matches!(
        p,
        Param::Error | Param::CurrentForce | Param::ActualPosition
    )
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Goal {
    /// Numeric go / interpolation: towards this actual position (from `from`).
    To { target: f64, from: f64 },
    /// Manual go: drive in this direction until the end stop.
    Drive(f64),
}

#[derive(Debug, Clone)]
struct Motor {
    present: bool,
    range: [f64; 2],
    /// Where the joint is, simulator counts.
    actual: f64,
    /// Where the servo wants it; differs from `actual` only when blocked.
    setpoint: f64,
    /// Host counter = round(actual) - offset.
    offset: i32,
    goal: Option<Goal>,
    params: [i16; 16],
    relative: bool,
    force: bool,
    stopped: bool,
    at_end: bool,
    error_limit: bool,
}

impl Motor {
    fn new(present: bool, range: [i32; 2], at: i32) -> Self {
        Self {
            present,
            range: [f64::from(range[0]), f64::from(range[1])],
            actual: f64::from(at),
            setpoint: f64::from(at),
            offset: 0,
            goal: None,
            params: DEFAULT_PARAMS,
            relative: false,
            force: false,
            stopped: false,
            at_end: false,
            error_limit: false,
        }
    }

    fn counter(&self) -> i16 {
        clamp_i16(self.setpoint.round() as i64 - i64::from(self.offset))
    }

    fn actual_counter(&self) -> i16 {
        clamp_i16(self.actual.round() as i64 - i64::from(self.offset))
    }

    fn error(&self) -> i16 {
        clamp_i16((self.setpoint - self.actual).round() as i64)
    }

    fn param(&self, p: Param) -> i16 {
        match p {
            Param::Error => self.error(),
            Param::CurrentPosition => self.counter(),
            Param::CurrentForce => 0,
            Param::ActualPosition => self.actual_counter(),
            _ => self.params[usize::from(p.number())],
        }
    }

    fn busy(&self) -> bool {
        self.goal.is_some()
    }

    fn halt(&mut self) {
        self.goal = None;
        self.setpoint = self.actual;
    }

    fn flags(&self, powered: bool) -> MotorFlags {
        let mut f = 0;
        let bits = [
            (self.busy(), MotorFlags::TASK_IN_PROGRESS),
            (self.stopped, MotorFlags::AXIS_STOPPED),
            (self.error_limit, MotorFlags::ERROR_LIMIT),
            (self.at_end, MotorFlags::AXIS_RESET),
            (self.relative, MotorFlags::RELATIVE),
            (self.force, MotorFlags::FORCE),
            (powered, MotorFlags::ENGAGED),
        ];
        for (on, bit) in bits {
            if on {
                f |= bit;
            }
        }
        MotorFlags(f)
    }
}

fn clamp_i16(v: i64) -> i16 {
    v.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16
}

#[derive(Debug, Clone)]
struct Peripheral {
    motors: [Motor; 5],
    powered: bool,
    restart_pending: Option<ReplyCode>,
    toggle: bool,
    read_param: Option<Param>,
    write_param: Option<Param>,
    user_io_input: bool,
}

impl Peripheral {
    fn reset(&mut self) {
        for m in &mut self.motors {
            m.halt();
            m.params = DEFAULT_PARAMS;
            m.relative = false;
            m.force = false;
            m.stopped = false;
            m.error_limit = false;
        }
        self.powered = false;
        self.toggle = false;
        self.read_param = None;
        self.write_param = None;
    }

    fn motor(&self, c: Ctl) -> Result<&Motor, ReplyCode> {
        let m = &self.motors[usize::from(c.get())];
        if m.present {
            Ok(m)
        } else {
            Err(ReplyCode::SelectionOutOfRange)
        }
    }

    fn motor_mut(&mut self, c: Ctl) -> Result<&mut Motor, ReplyCode> {
        let m = &mut self.motors[usize::from(c.get())];
        if m.present {
            Ok(m)
        } else {
            Err(ReplyCode::SelectionOutOfRange)
        }
    }

    fn general(&self) -> GeneralFlags {
        let mut f = 0;
        for m in self.motors.iter().filter(|m| m.present) {
            let mf = m.flags(self.powered);
            if mf.has(MotorFlags::TASK_IN_PROGRESS) {
                f |= GeneralFlags::TASKS_IN_PROGRESS;
            }
            if mf.has(MotorFlags::AXIS_STOPPED) {
                f |= GeneralFlags::AXIS_STOPPED;
            }
            if mf.has(MotorFlags::ERROR_LIMIT) {
                f |= GeneralFlags::ERROR_LIMIT;
            }
            if mf.has(MotorFlags::AXIS_RESET) {
                f |= GeneralFlags::AXIS_RESET;
            }
        }
        if self.user_io_input {
            f |= GeneralFlags::USER_IO_INPUT;
        }
        GeneralFlags(f)
    }
}

/// The two emulated IPs on one line.
#[derive(Debug, Clone)]
pub struct Emulator {
    config: EmulatorConfig,
    ips: [Peripheral; 2],
    listening: Ip,
    pending: Vec<u8>,
    pending_since: Duration,
    now: Duration,
    frames: u64,
    received: Vec<Vec<u8>>,
    line_gone: bool,
    /// The draws of the random faults.
    rng: ChaCha8Rng,
}

impl Emulator {
    /// A freshly powered-on arm at `config.start_counts`.
    pub fn new(config: EmulatorConfig) -> Self {
        let a = &config.arm;
        let s = config.start_counts;
        // Wrist ranges one by one, from the sum and difference ranges.
        let (w1, w2) = config.stop_counts().wrist_ranges();
        let absent = [0, 0];
        let ip0 = [
            Motor::new(false, absent, 0),
            Motor::new(false, absent, 0),
            Motor::new(true, w1, s[0][2]),
            Motor::new(true, w2, s[0][3]),
            Motor::new(false, absent, 0),
        ];
        let ip1 = [
            Motor::new(true, a.elbow_range, s[1][0]),
            Motor::new(true, a.shoulder_range, s[1][1]),
            Motor::new(true, a.zed_range, s[1][2]),
            Motor::new(true, a.yaw_range, s[1][3]),
            Motor::new(true, config.gripper_range, s[1][4]),
        ];
        let (mut ip0, mut ip1) = (ip0, ip1);
        if config.power_on == PowerOn::Unhomed {
            for m in ip0.iter_mut().chain(ip1.iter_mut()) {
                m.offset = m.actual.round() as i32;
            }
        }
        let peripheral = |motors| Peripheral {
            motors,
            powered: false,
            restart_pending: Some(ReplyCode::PowerOn),
            toggle: false,
            read_param: None,
            write_param: None,
            user_io_input: false,
        };
        let rng = ChaCha8Rng::seed_from_u64(config.faults.rates.seed);
        Self {
            listening: config.listening_at_power_on,
            ips: [peripheral(ip0), peripheral(ip1)],
            config,
            pending: Vec::new(),
            pending_since: Duration::ZERO,
            now: Duration::ZERO,
            frames: 0,
            received: Vec::new(),
            line_gone: false,
            rng,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &EmulatorConfig {
        &self.config
    }

    /// The faults, to arm one while running.
    pub fn faults_mut(&mut self) -> &mut Faults {
        &mut self.config.faults
    }

    /// Command frames handled so far (complete or timed out).
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The complete command frames received, in order (the newest 10 000 at least).
    pub fn received(&self) -> &[Vec<u8>] {
        &self.received
    }

    /// Whether the line has gone away (fault injection).
    pub fn line_gone(&self) -> bool {
        self.line_gone
    }

    /// The IP listening now.
    pub fn listening(&self) -> Ip {
        self.listening
    }

    /// Where every joint physically is, simulator counts, `[ip][ctl]` (0 where
    /// an IP has no such controller). IP1: elbow, shoulder, zed, yaw, gripper.
    pub fn joint_counts(&self) -> [[i32; 5]; 2] {
        self.ips
            .each_ref()
            .map(|ip| ip.motors.each_ref().map(|m| m.actual.round() as i32))
    }

    /// The simulator's arm joints (zed, shoulder, elbow, yaw: `sim::arm` order), counts.
    pub fn arm_counts(&self) -> [i32; 4] {
        let q = self.joint_counts()[1];
        [q[2], q[1], q[0], q[3]]
    }

    /// The counters the host reads, `[ip][ctl]`.
    pub fn encoder_counts(&self) -> [[i16; 5]; 2] {
        self.ips
            .each_ref()
            .map(|ip| ip.motors.each_ref().map(Motor::counter))
    }

    /// Whether any joint has a task in progress.
    pub fn moving(&self) -> bool {
        self.ips.iter().any(|ip| ip.motors.iter().any(Motor::busy))
    }

    /// Feed bytes received at time `now` (since power-on); returns the reply bytes.
    pub fn receive(&mut self, bytes: &[u8], now: Duration) -> Vec<u8> {
        let mut out = self.tick(now);
        for &b in bytes {
            if self.line_gone {
                break;
            }
            if self.pending.is_empty() {
                self.pending_since = now;
            }
            self.pending.push(b);
            if self.pending.len() >= command_len(self.pending[0]) {
                let frame = std::mem::take(&mut self.pending);
                out.extend(self.frame(&frame));
            }
        }
        out
    }

    /// Let time pass to `now`: motion, and the timeout of an incomplete frame.
    pub fn tick(&mut self, now: Duration) -> Vec<u8> {
        let dt = now.saturating_sub(self.now).as_secs_f64();
        self.now = self.now.max(now);
        self.advance(dt);
        if !self.pending.is_empty()
            && !self.line_gone
            && now.saturating_sub(self.pending_since) > self.config.frame_timeout
        {
            self.pending.clear();
            self.frames += 1;
            return vec![ReplyCode::FrameTimeout.byte()];
        }
        Vec::new()
    }

    fn frame(&mut self, frame: &[u8]) -> Vec<u8> {
        self.frames += 1;
        // A bounded log: the newest frames are what tests and debugging need.
        if self.received.len() >= 2 * RECEIVED_KEPT {
            self.received.drain(..RECEIVED_KEPT);
        }
        self.received.push(frame.to_vec());
        let n = self.frames;
        let faults = &self.config.faults;
        if faults.line_gone_at == Some(n) {
            self.line_gone = true;
            return Vec::new();
        }
        if faults.restart_after == Some(n) {
            self.config.faults.restart_mid_move = Some(Ip::Ip1);
        }
        let ip = self.listening;
        let mut reply = self.execute(ip, frame);
        let faults = &self.config.faults;
        let (drop, garble) = (faults.rates.drop, faults.rates.garble);
        // Both chances drawn every frame, so the draws do not depend on the
        // replies.
        let (drop_now, garble_now) = (chance(&mut self.rng, drop), chance(&mut self.rng, garble));
        if faults.drop_reply_at == Some(n) || drop_now {
            reply.clear();
        }
        if (faults.garble_reply_at == Some(n) || garble_now)
            && let Some(last) = reply.last_mut()
        {
            *last ^= 0x5A;
        }
        reply
    }

    fn execute(&mut self, ip: Ip, frame: &[u8]) -> Vec<u8> {
        let p = &mut self.ips[ip.index()];
        if let Some(code) = p.restart_pending {
            // A restarted IP does nothing until GO acknowledges the restart.
            if frame == [0x00] {
                p.restart_pending = None;
                return vec![ReplyCode::Ack.byte()];
            }
            return vec![code.byte()];
        }
        let reply = match decode_command(frame) {
            Ok(cmd) => self.command(ip, cmd).unwrap_or_else(Reply::Code),
            Err(e) => Reply::Code(e.reply()),
        };
        let p = &self.ips[ip.index()];
        if p.toggle || frame == [0x29] {
            self.listening = ip.other();
        }
        reply.encode()
    }

    fn command(&mut self, ip: Ip, cmd: Command) -> Result<Reply, ReplyCode> {
        let ack = Ok(Reply::Code(ReplyCode::Ack));
        let version = self.config.version;
        let busy_fault = &mut self.config.faults.busy_numeric_gos;
        let busy_rate = self.config.faults.rates.busy;
        let rng = &mut self.rng;
        let p = &mut self.ips[ip.index()];
        match cmd {
            Command::Go => ack,
            Command::WhoIsListening => Ok(Reply::Listening(ip)),
            Command::Init => {
                // Home: drive every joint to 0 with counters that read true counts.
                p.powered = true;
                for m in p.motors.iter_mut().filter(|m| m.present) {
                    m.offset = 0;
                    m.goal = Some(Goal::To {
                        target: 0.0,
                        from: m.actual,
                    });
                }
                ack
            }
            Command::Soak(_) => Err(ReplyCode::NotSupported),
            Command::MotorStatus(c) => {
                let powered = p.powered;
                Ok(Reply::MotorStatus(c, p.motor(c)?.flags(powered), 0))
            }
            Command::GeneralStatus => Ok(Reply::GeneralStatus(p.general(), 0)),
            Command::SetMode(mode, c) => {
                match mode {
                    Mode::Position => p.motor_mut(c)?.force = false,
                    Mode::Force => p.motor_mut(c)?.force = true,
                    Mode::Absolute => p.motor_mut(c)?.relative = false,
                    Mode::Relative => p.motor_mut(c)?.relative = true,
                    Mode::UserIoIn => p.user_io_input = true,
                    Mode::UserIoOut => p.user_io_input = false,
                }
                ack
            }
            Command::Reset => {
                p.reset();
                ack
            }
            Command::DefineHome => {
                for m in p.motors.iter_mut().filter(|m| m.present) {
                    m.offset = m.setpoint.round() as i32;
                }
                ack
            }
            Command::ReloadPid => {
                for m in &mut p.motors {
                    for i in [5, 6, 7] {
                        m.params[i] = DEFAULT_PARAMS[i];
                    }
                }
                ack
            }
            Command::Stop(kind) => {
                if kind == Stop::FreeOff {
                    p.powered = true;
                } else {
                    for m in p.motors.iter_mut().filter(|m| m.present) {
                        m.halt();
                        m.stopped = true;
                    }
                    if kind == Stop::Free {
                        p.powered = false;
                    }
                }
                ack
            }
            Command::ToggleOff => {
                p.toggle = false;
                ack
            }
            Command::SwitchIp => ack,
            Command::ToggleOn => {
                p.toggle = true;
                ack
            }
            Command::Version => Ok(Reply::Version(version.0, version.1)),
            Command::ReadError(c) => Ok(Reply::Immediate(p.motor(c)?.error())),
            Command::ReadPosition(c) => Ok(Reply::Immediate(p.motor(c)?.counter())),
            Command::WritePosition(c, v) => {
                set_counter(p.motor_mut(c)?, v)?;
                Ok(Reply::WritePositionDone(checksum_of(v)))
            }
            Command::SelectRead(param, form) => {
                check_form(p, form)?;
                p.read_param = Some(param);
                Ok(Reply::ReadSelected)
            }
            Command::ReadParam(c) => {
                let param = p.read_param.ok_or(ReplyCode::CommandOutOfRange)?;
                Ok(Reply::ParamValue(p.motor(c)?.param(param)))
            }
            Command::SelectWrite(param, form) => {
                check_form(p, form)?;
                if read_only(param) {
                    return Err(ReplyCode::ReadOnly);
                }
                p.write_param = Some(param);
                Ok(Reply::WriteSelected)
            }
            Command::WriteParam(c, v) => {
                let param = p.write_param.ok_or(ReplyCode::CommandOutOfRange)?;
                let m = p.motor_mut(c)?;
                if !param_allows(param, v) {
                    return Err(ReplyCode::ParamOutOfRange);
                }
                if param == Param::CurrentPosition {
                    set_counter(m, v)?;
                } else {
                    m.params[usize::from(param.number())] = v;
                }
                Ok(Reply::ParamWritten(checksum_of(v)))
            }
            Command::ManualGo(drives) => {
                for (c, d) in Ctl::ALL.into_iter().zip(drives) {
                    if d == Drive::Stop && !p.motors[usize::from(c.get())].present {
                        continue;
                    }
                    let m = p.motor_mut(c)?;
                    match d {
                        Drive::Stop | Drive::StopUnpowered => {
                            if m.busy() {
                                m.halt();
                                m.stopped = true;
                            }
                        }
                        Drive::Forward | Drive::Backward => {
                            let dir = if d == Drive::Forward { 1.0 } else { -1.0 };
                            start(m, Goal::Drive(dir));
                        }
                    }
                }
                ack
            }
            Command::NumericGo(bits) => {
                let selected: Vec<Ctl> = Ctl::ALL
                    .into_iter()
                    .filter(|c| bits & (1 << c.get()) != 0)
                    .collect();
                for &c in &selected {
                    p.motor(c)?;
                }
                if *busy_fault > 0 {
                    *busy_fault -= 1;
                    return Err(ReplyCode::AxisBusy);
                }
                if chance(rng, busy_rate) {
                    return Err(ReplyCode::AxisBusy);
                }
                if selected
                    .iter()
                    .any(|&c| p.motors[usize::from(c.get())].busy())
                {
                    return Err(ReplyCode::AxisBusy);
                }
                for c in selected {
                    let m = &mut p.motors[usize::from(c.get())];
                    let new = f64::from(m.params[usize::from(Param::NewPosition.number())]);
                    let target = if m.relative {
                        m.setpoint + new
                    } else {
                        new + f64::from(m.offset)
                    };
                    let from = m.actual;
                    start(m, Goal::To { target, from });
                }
                ack
            }
            Command::Interpolate(_, steps) => {
                for (c, s) in Ctl::ALL.into_iter().zip(steps) {
                    if s == 0 {
                        continue;
                    }
                    let m = p.motor_mut(c)?;
                    let base = match m.goal {
                        Some(Goal::To { target, .. }) => target,
                        _ => m.setpoint,
                    };
                    let from = m.actual;
                    start(
                        m,
                        Goal::To {
                            target: base + f64::from(s),
                            from,
                        },
                    );
                }
                ack
            }
        }
    }

    /// Move every powered joint for `dt` seconds, in steps of at most one
    /// count, so that a joint blocked by an end stop (or a coupled stop) ends
    /// within a count of it rather than a whole step short.
    fn advance(&mut self, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        let fastest = self
            .ips
            .iter()
            .flat_map(|p| p.motors.iter())
            .filter(|m| m.goal.is_some())
            .map(|m| f64::from(m.params[usize::from(Param::Speed.number())]))
            .fold(0.0, f64::max)
            * self.config.counts_per_sec_per_speed;
        if fastest <= 0.0 {
            return;
        }
        let steps = (fastest * dt).ceil().clamp(1.0, 1e6);
        for _ in 0..steps as u32 {
            self.advance_step(dt / steps);
        }
    }

    fn advance_step(&mut self, dt: f64) {
        let scale = self.config.counts_per_sec_per_speed;
        let (sum_r, diff_r) = (self.config.wrist_sum_range, self.config.wrist_diff_range);
        let yaw_shift = self.config.yaw_stops_per_elbow_count;
        let yaw_range = self.config.arm.yaw_range.map(f64::from);
        for i in 0..2 {
            let restart_here = self.config.faults.restart_mid_move.map(Ip::index) == Some(i);
            let p = &mut self.ips[i];
            if !p.powered {
                continue;
            }
            if i == 1 {
                let shift = p.motors[0].actual * yaw_shift;
                p.motors[3].range = yaw_range.map(|r| r + shift);
            }
            let before: Vec<f64> = p.motors.iter().map(|m| m.actual).collect();
            let mut restart = false;
            for m in p.motors.iter_mut().filter(|m| m.present) {
                let Some(goal) = m.goal else { continue };
                let speed = f64::from(m.params[usize::from(Param::Speed.number())]) * scale;
                let step = speed * dt;
                match goal {
                    Goal::To { target, from } => {
                        let d = target - m.setpoint;
                        let mut next = if d.abs() <= step {
                            target
                        } else {
                            m.setpoint + step * d.signum()
                        };
                        let half = (from + target) / 2.0;
                        let crosses = (m.setpoint - half) * (next - half) <= 0.0 && from != target;
                        if restart_here && crosses {
                            next = half;
                            restart = true;
                        }
                        m.setpoint = next;
                    }
                    Goal::Drive(dir) => m.setpoint += dir * step,
                }
                let clamped = m.setpoint.clamp(m.range[0], m.range[1]);
                m.actual = clamped;
                m.at_end = clamped <= m.range[0] + 0.5 || clamped >= m.range[1] - 0.5;
                if restart {
                    break;
                }
            }
            if i == 0 {
                // Half a count of slack, so that moving along a stop (one
                // wrist up, the other down) is not blocked by rounding.
                coupled_limits(&mut p.motors, &before, (2, 3), |w1, w2| {
                    let (s, d) = (w1 + w2, w1 - w2);
                    s >= f64::from(sum_r[0]) - 0.5
                        && s <= f64::from(sum_r[1]) + 0.5
                        && d >= f64::from(diff_r[0]) - 0.5
                        && d <= f64::from(diff_r[1]) + 0.5
                });
            } else {
                // The yaw's stops ride on the elbow (controllers 3 and 0).
                coupled_limits(&mut p.motors, &before, (3, 0), |yaw, elbow| {
                    let shift = elbow * yaw_shift;
                    yaw >= yaw_range[0] + shift - 0.5 && yaw <= yaw_range[1] + shift + 0.5
                });
            }
            for m in p.motors.iter_mut().filter(|m| m.present) {
                finish_if_done(m);
            }
            if restart {
                p.reset();
                for m in &mut p.motors {
                    // The counters restart from zero where the joints are.
                    m.offset = m.actual.round() as i32;
                }
                p.restart_pending = Some(ReplyCode::Restarted);
                self.config.faults.restart_mid_move = None;
            }
        }
    }
}

/// A new task: clears the stop and error bits.
fn start(m: &mut Motor, goal: Goal) {
    m.goal = Some(goal);
    m.stopped = false;
    m.error_limit = false;
}

/// End a task that arrived, hit its end stop while driving manually, or exceeded
/// its error limit against an end stop.
fn finish_if_done(m: &mut Motor) {
    let Some(goal) = m.goal else { return };
    let limit = f64::from(m.params[usize::from(Param::ErrorLimit.number())]);
    let blocked = (m.setpoint - m.actual).abs();
    match goal {
        Goal::To { target, .. } if m.setpoint == target => {
            if blocked > limit {
                m.error_limit = true;
            }
            m.halt();
        }
        Goal::To { .. } if blocked > limit => {
            m.error_limit = true;
            m.halt();
        }
        Goal::Drive(_) if m.at_end => m.halt(),
        _ => {}
    }
}

/// Two joints whose stops depend on each other (the wrists' sum and
/// difference, the yaw and the elbow): a joint whose step would leave the
/// range they share stays where it was, blocked as by an end stop.
fn coupled_limits(
    motors: &mut [Motor; 5],
    before: &[f64],
    (a, b): (usize, usize),
    ok: impl Fn(f64, f64) -> bool,
) {
    if ok(motors[a].actual, motors[b].actual) {
        return;
    }
    for (j, fits) in [
        (a, ok(before[a], motors[b].actual)),
        (b, ok(motors[a].actual, before[b])),
    ] {
        if fits {
            motors[j].actual = before[j];
            motors[j].at_end = true;
            return;
        }
    }
    for j in [a, b] {
        motors[j].actual = before[j];
        motors[j].at_end = true;
    }
}

fn set_counter(m: &mut Motor, v: i16) -> Result<(), ReplyCode> {
    if m.busy() {
        return Err(ReplyCode::AxisBusy);
    }
    m.offset = m.setpoint.round() as i32 - i32::from(v);
    Ok(())
}

fn check_form(p: &Peripheral, form: SelectForm) -> Result<(), ReplyCode> {
    match form {
        SelectForm::Plain => Ok(()),
        SelectForm::WithCtl(c) => p.motor(c).map(|_| ()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    /// An emulator past power-on on both IPs, with IP1 listening and powered.
    fn ready() -> (Emulator, u64) {
        let mut e = Emulator::new(EmulatorConfig {
            counts_per_sec_per_speed: 100.0,
            ..EmulatorConfig::default()
        });
        assert_eq!(e.receive(&[0x28], ms(0)), [0x0F]);
        assert_eq!(e.receive(&[0x01], ms(1)), [0x0F]);
        assert_eq!(e.receive(&[0x00], ms(2)), [0x00]);
        assert_eq!(e.receive(&[0x01], ms(3)), [0x20]);
        assert_eq!(e.receive(&[0x29], ms(4)), [0x00]);
        assert_eq!(e.receive(&[0x00], ms(5)), [0x00]);
        assert_eq!(e.receive(&[0x01], ms(6)), [0x21]);
        assert_eq!(e.receive(&[0x27], ms(7)), [0x00]);
        (e, 7)
    }

    fn write_new_position(e: &mut Emulator, ctl: u8, v: i16, t: Duration) {
        assert_eq!(e.receive(&[0x70, 3, 0], t), [0xE0]);
        let [lo, hi] = v.to_le_bytes();
        assert_eq!(e.receive(&[0x78 + ctl, lo, hi], t), [0xF0 | checksum_of(v)]);
    }

    #[test]
    fn moves_to_new_position_over_time_and_reports_status() {
        let (mut e, _) = ready();
        write_new_position(&mut e, 1, 500, ms(10));
        assert_eq!(e.receive(&[0xA2], ms(10)), [0x00]);
        // Speed 100 * 100 counts/s: 500 counts take 50 ms.
        assert_eq!(e.receive(&[0x17], ms(30)), [0x17, 0x01, 0]);
        assert_eq!(e.receive(&[0x11], ms(30)), [0x11, 0x41, 0]);
        assert_eq!(e.receive(&[0xA2], ms(31)), [0x03], "axis busy while moving");
        assert_eq!(e.receive(&[0x17], ms(100)), [0x17, 0x00, 0]);
        assert_eq!(
            e.receive(&[0x49], ms(100)),
            [0x80 | checksum_of(500), 0xF4, 0x01]
        );
        assert_eq!(e.arm_counts(), [0, 500, 0, 0]);
    }

    #[test]
    fn nothing_moves_before_free_off() {
        let mut e = Emulator::new(EmulatorConfig::default());
        e.receive(&[0x00], ms(0));
        write_new_position(&mut e, 2, -100, ms(1));
        assert_eq!(e.receive(&[0xA4], ms(1)), [0x00]);
        e.tick(ms(2000));
        assert_eq!(e.joint_counts()[0][2], 0);
        assert_eq!(e.receive(&[0x17], ms(2000)), [0x17, 0x01, 0]);
        e.receive(&[0x27], ms(2000));
        e.tick(ms(4000));
        assert_eq!(e.joint_counts()[0][2], -100);
    }

    #[test]
    fn end_stop_blocks_and_error_limit_ends_the_task() {
        let (mut e, _) = ready();
        // Counter 100 at the top, then a target 422 counts below the stop at -3478.
        assert_eq!(e.receive(&[0x5A, 100, 0], ms(10)), [0xA2]);
        write_new_position(&mut e, 2, -3800, ms(10));
        e.receive(&[0xA4], ms(10));
        e.tick(ms(2000));
        assert_eq!(e.arm_counts()[0], -3478);
        let status = e.receive(&[0x12], ms(2000));
        assert_eq!(
            status[1] & 0x0D,
            0x0C,
            "error limit and end stop, no task: {status:?}"
        );
    }

    #[test]
    fn malformed_frames_get_error_replies() {
        let (mut e, t) = ready();
        let t = ms(t + 1);
        assert_eq!(e.receive(&[0x30], t), [0x09]);
        assert_eq!(e.receive(&[0x15], t), [0x08]);
        assert_eq!(e.receive(&[0x70, 20, 0], t), [0x05]);
        assert_eq!(e.receive(&[0x70, 0, 0], t), [0x06]);
        assert_eq!(e.receive(&[0x70, 4, 0], t), [0xE0]);
        assert_eq!(e.receive(&[0x79, 0, 0], t), [0x05], "speed 0");
        // Half a frame, then silence: 0x0B.
        assert_eq!(e.receive(&[0x70], t), Vec::<u8>::new());
        assert_eq!(e.tick(t + ms(100)), [0x0B]);
        // IP0 has no ctl 0.
        e.receive(&[0x29], t + ms(101));
        assert_eq!(e.receive(&[0x48], t + ms(102)), [0x08]);
        assert_eq!(e.receive(&[0x4A], t + ms(102)), [0x80, 0, 0]);
    }

    #[test]
    fn both_parameter_forms_and_toggle_mode_work() {
        let (mut e, _) = ready();
        assert_eq!(e.receive(&[0x71, 4, 0xCC], ms(10)), [0xE0]);
        assert_eq!(e.receive(&[0x79, 50, 0], ms(10)), [0xF0 | checksum_of(50)]);
        assert_eq!(e.receive(&[0x61, 4, 0xCC], ms(10)), [0xC0]);
        assert_eq!(e.receive(&[0x69], ms(10)), [0xD0 | checksum_of(50), 50, 0]);
        assert_eq!(e.receive(&[0x60, 4, 0], ms(10)), [0xC0]);
        assert_eq!(e.receive(&[0x69], ms(10)), [0xD0 | checksum_of(50), 50, 0]);
        // Toggle on at both IPs: then the listener alternates after every frame.
        assert_eq!(e.receive(&[0x2A], ms(11)), [0x00]);
        assert_eq!(e.receive(&[0x2A], ms(12)), [0x00]);
        assert_eq!(e.receive(&[0x01], ms(13)), [0x21]);
        assert_eq!(e.receive(&[0x01], ms(14)), [0x20]);
        // Interpolation with both prefixes: +3 on IP1's shoulder, via 0xE0 then 0xC0.
        assert_eq!(e.receive(&[0xE0, 0x30, 0], ms(15)), [0x00]);
        assert_eq!(e.receive(&[0x27], ms(16)), [0x00], "IP0 free off");
        assert_eq!(e.receive(&[0xC0, 0x30, 0], ms(17)), [0x00]);
        e.tick(ms(500));
        assert_eq!(e.arm_counts()[1], 6);
    }

    #[test]
    fn random_faults_come_at_their_rates_and_a_seed_repeats_them() {
        // 2,000 status reads (0x17: three bytes back) with 10 % garbled and
        // 5 % dropped: the counts within four binomial sigmas of their mean.
        let replies = |rates: FaultRates| {
            let (mut e, _) = ready();
            e.faults_mut().rates = rates;
            e.rng = ChaCha8Rng::seed_from_u64(e.config.faults.rates.seed);
            (0..2000)
                .map(|k| e.receive(&[0x17], ms(10 + k)))
                .collect::<Vec<_>>()
        };
        let rates = FaultRates {
            garble: 0.1,
            drop: 0.05,
            busy: 0.0,
            seed: 3,
        };
        let got = replies(rates.clone());
        let dropped = got.iter().filter(|r| r.is_empty()).count();
        let garbled = got.iter().filter(|r| r.last() == Some(&0x5A)).count();
        let within = |n: usize, p: f64| {
            (n as f64 - 2000.0 * p).abs() < 4.0 * (2000.0 * p * (1.0 - p)).sqrt()
        };
        assert!(within(dropped, 0.05), "{dropped} dropped");
        // A garbled reply is one not dropped.
        assert!(within(garbled, 0.1 * 0.95), "{garbled} garbled");
        assert_eq!(
            replies(rates.clone()),
            got,
            "the same seed, the same faults"
        );
        assert_ne!(replies(FaultRates { seed: 4, ..rates }), got);
        assert!(
            FaultRates {
                drop: 1.5,
                ..FaultRates::default()
            }
            .check()
            .is_err()
        );
    }

    #[test]
    fn busy_rate_and_restart_after() {
        let (mut e, _) = ready();
        e.faults_mut().rates.busy = 1.0;
        write_new_position(&mut e, 0, 400, ms(10));
        assert_eq!(e.receive(&[0xA1], ms(10)), [0x03], "axis busy");
        e.faults_mut().rates.busy = 0.0;
        e.faults_mut().restart_after = Some(e.frames() + 1);
        e.receive(&[0x17], ms(11));
        e.receive(&[0xA1], ms(12));
        e.tick(ms(1000));
        assert_eq!(e.joint_counts()[1][0], 200, "restarted half way");
        assert_eq!(e.receive(&[0x17], ms(1000)), [0x0E]);
    }

    #[test]
    fn faults_garble_drop_and_restart() {
        let (mut e, _) = ready();
        let n = e.frames();
        e.faults_mut().garble_reply_at = Some(n + 1);
        e.faults_mut().drop_reply_at = Some(n + 2);
        assert_eq!(e.receive(&[0x17], ms(10)), [0x17, 0, 0x5A]);
        assert_eq!(e.receive(&[0x17], ms(10)), Vec::<u8>::new());
        e.faults_mut().restart_mid_move = Some(Ip::Ip1);
        write_new_position(&mut e, 0, 400, ms(10));
        e.receive(&[0xA1], ms(10));
        e.tick(ms(1000));
        assert_eq!(e.joint_counts()[1][0], 200, "stopped half way");
        assert_eq!(e.receive(&[0x17], ms(1000)), [0x0E]);
        assert_eq!(e.receive(&[0x00], ms(1000)), [0x00]);
        assert_eq!(
            e.receive(&[0x48], ms(1000)),
            [0x80, 0, 0],
            "counter restarted"
        );
        e.faults_mut().line_gone_at = Some(e.frames() + 1);
        assert_eq!(e.receive(&[0x01], ms(1001)), Vec::<u8>::new());
        assert!(e.line_gone());
    }

    /// Manual go on the listening IP with these (ctl, drive bits) and run
    /// the clock until `t`.
    fn drive(e: &mut Emulator, drives: &[(usize, u8)], from: Duration, to: Duration) {
        let mut b = [0u8; 5];
        for &(c, d) in drives {
            b[c] = d;
        }
        let frame = [0x80, b[0] | b[1] << 2 | b[2] << 4 | b[3] << 6, b[4]];
        assert_eq!(e.receive(&frame, from), [0x00]);
        e.tick(to);
    }

    #[test]
    fn the_yaw_stop_rides_on_the_elbow() {
        let (mut e, _) = ready();
        // Elbow (ctl 0) backward to its stop, then the yaw (ctl 3) backward:
        // it stops at -1071 + (-2630) / 3, not at -1071.
        drive(&mut e, &[(0, 2)], ms(10), ms(2000));
        assert_eq!(e.joint_counts()[1][0], -2630);
        drive(&mut e, &[(3, 2)], ms(2000), ms(4000));
        let yaw = e.joint_counts()[1][3];
        assert!((yaw - (-1948)).abs() <= 1, "yaw stopped at {yaw}");
        // The yaw at its lower stop holds the elbow there: forward, the
        // elbow would lift the yaw's stop into it.
        drive(&mut e, &[(0, 1)], ms(4000), ms(4600));
        let elbow = e.joint_counts()[1][0];
        assert!(elbow <= -2628, "elbow went on to {elbow}");
        // The yaw off its stop first, then the elbow goes; the yaw forward
        // stops at its upper stop for the elbow's new place.
        drive(&mut e, &[(3, 1)], ms(4600), ms(4800));
        drive(&mut e, &[(0, 1)], ms(4800), ms(5400));
        let elbow = e.joint_counts()[1][0];
        assert!(elbow > -2630 + 3000, "elbow at {elbow}");
        drive(&mut e, &[(3, 1)], ms(5400), ms(8000));
        let yaw = e.joint_counts()[1][3];
        let stop = 1071.0 + f64::from(e.joint_counts()[1][0]) / 3.0;
        assert!(
            (f64::from(yaw) - stop).abs() <= 1.0,
            "yaw {yaw}, stop {stop}"
        );
    }

    #[test]
    fn a_yaw_at_its_upper_stop_blocks_the_elbow_going_back() {
        let mut e = Emulator::new(EmulatorConfig {
            counts_per_sec_per_speed: 100.0,
            start_counts: [[0; 5], [0, 0, 0, 1000, 0]],
            ..EmulatorConfig::default()
        });
        for (b, t) in [(0x28, 0), (0x00, 1), (0x29, 2), (0x00, 3), (0x27, 4)] {
            e.receive(&[b], ms(t));
        }
        assert_eq!(e.receive(&[0x01], ms(5)), [0x21]);
        drive(&mut e, &[(0, 2)], ms(10), ms(2000));
        // The yaw's upper stop, 1071 + elbow / 3, reaches 1000 at elbow -213.
        let elbow = e.joint_counts()[1][0];
        assert!((elbow - (-213)).abs() <= 2, "elbow blocked at {elbow}");
        assert_eq!(e.joint_counts()[1][3], 1000, "the yaw was not pushed");
    }

    #[test]
    fn the_wrists_reach_their_coupled_corner_within_a_count() {
        // A slow clock (one tick of a second) would have left a wrist a whole
        // step short of its stop.
        let (mut e, _) = ready();
        assert_eq!(e.receive(&[0x29], ms(10)), [0x00]);
        assert_eq!(e.receive(&[0x01], ms(10)), [0x20]);
        assert_eq!(e.receive(&[0x27], ms(10)), [0x00], "IP0 free off");
        drive(&mut e, &[(2, 2), (3, 2)], ms(11), ms(1011));
        drive(&mut e, &[(2, 2), (3, 1)], ms(1011), ms(2011));
        let [w1, w2] = [e.joint_counts()[0][2], e.joint_counts()[0][3]];
        assert!(
            (w1 - (-3101)).abs() <= 1 && (w2 - 459).abs() <= 1,
            "{w1}, {w2}"
        );
    }

    #[test]
    fn an_unhomed_arm_counts_from_zero_where_it_stands() {
        let e = Emulator::new(EmulatorConfig {
            start_counts: [[0, 0, -500, 300, 0], [1000, -700, -2000, 50, 400]],
            power_on: PowerOn::Unhomed,
            ..EmulatorConfig::default()
        });
        assert_eq!(e.encoder_counts(), [[0; 5]; 2]);
        assert_eq!(e.joint_counts()[1], [1000, -700, -2000, 50, 400]);
    }
}
