//! The RTX driver: start-up, reads, parameter writes, numeric go, waiting for
//! completion and stopping, over a [`Transport`].
//!
//! Where RTX.md lists variants (UNCERTAIN), this driver uses:
//! - **no hardware flow control** (the transport opens the port with none);
//! - **first step of a parameter access: `[0x60|0x70, param, 0]`** (the plain form);
//! - **toggle mode off**: the driver switches IPs explicitly with 0x29 and tracks
//!   which one listens, so it never needs interpolation (neither 0xE0 nor 0xC0 is sent);
//! - **the third byte of status replies is ignored**;
//! - **counts from ArmConfig** (the rig's ranges), for zed -3478..0 and yaw +-1071.
//!
//! Other choices: start-up follows RTX.md step by step and also sends GO (and
//! 0x28 again) whenever either of its first two replies says "restarted", so both
//! firmware behaviours (a restart reply once, or until GO) work. A restart reply
//! after start-up is an error. The stop sent on errors is 0x24 dead stop (halt
//! at once, stay powered and hold position), sent to both IPs.

use super::codec::{
    Command, Ctl, DecodeError, GeneralFlags, Ip, MotorFlags, Param, Reply, ReplyCode, SelectForm,
    Stop, checksum_of, decode_reply, hex,
};
use super::emulator::EmulatorConfig;
use super::transport::{LinkError, LinkTiming, Transport};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Driver settings; every field has a default.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// Pacing and reply timeout.
    pub timing: LinkTiming,
    /// Numeric go attempts while the reply is "axis busy".
    pub busy_attempts: u32,
    /// Wait between "axis busy" attempts.
    pub busy_wait: Duration,
    /// Give up waiting for a move after this long.
    pub move_timeout: Duration,
    /// Wait between general-status polls (on top of the pacing).
    pub poll_interval: Duration,
    /// A joint within this many counts of its target has arrived.
    pub arrival_tolerance: i32,
    /// Give up waiting for homing after this long (the firmware's INIT takes ~80 s).
    pub home_timeout: Duration,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            timing: LinkTiming::default(),
            busy_attempts: 50,
            busy_wait: Duration::from_millis(20),
            move_timeout: Duration::from_secs(30),
            poll_interval: Duration::from_millis(10),
            arrival_tolerance: 2,
            home_timeout: Duration::from_secs(150),
        }
    }
}

/// What went wrong talking to the arm. Each names the command and the bytes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// The line failed or timed out.
    #[error("{command} on {ip}: {source}")]
    Link {
        /// The command.
        command: &'static str,
        /// The IP addressed.
        ip: String,
        /// What the line did.
        source: LinkError,
    },
    /// The reply bytes make no reply.
    #[error("{command} {frame} on {ip}: undecodable reply {reply}: {source}")]
    Decode {
        /// The command.
        command: &'static str,
        /// The frame sent, hex.
        frame: String,
        /// The IP addressed.
        ip: String,
        /// The reply bytes, hex.
        reply: String,
        /// Why they could not be decoded.
        source: DecodeError,
    },
    /// The arm answered with an error code.
    #[error("{command} {frame} on {ip}: the arm answered {code}")]
    Refused {
        /// The command.
        command: &'static str,
        /// The frame sent, hex.
        frame: String,
        /// The IP addressed.
        ip: String,
        /// The error code.
        code: ReplyCode,
    },
    /// A valid reply, but not the one this command gets.
    #[error("{command} {frame} on {ip}: unexpected reply {reply}")]
    Unexpected {
        /// The command.
        command: &'static str,
        /// The frame sent, hex.
        frame: String,
        /// The IP addressed.
        ip: String,
        /// The reply bytes, hex.
        reply: String,
    },
    /// A write was acknowledged with the checksum of another value.
    #[error("{command} {frame} on {ip}: acknowledged with checksum {echoed:#x}, sent {sent:#x}")]
    WriteChecksum {
        /// The command.
        command: &'static str,
        /// The frame sent, hex.
        frame: String,
        /// The IP addressed.
        ip: String,
        /// Checksum of the value sent.
        sent: u8,
        /// Checksum in the acknowledgement.
        echoed: u8,
    },
    /// An IP restarted after start-up (its state, counters included, is lost).
    #[error("{command} {frame} on {ip}: the IP has restarted (reply {code})")]
    Restarted {
        /// The command.
        command: &'static str,
        /// The frame sent, hex.
        frame: String,
        /// The IP addressed.
        ip: String,
        /// The restart code.
        code: ReplyCode,
    },
    /// Numeric go stayed "axis busy".
    #[error("numeric go {frame} on {ip}: still axis busy after {attempts} attempts")]
    StillBusy {
        /// The frame sent, hex.
        frame: String,
        /// The IP addressed.
        ip: String,
        /// Attempts made.
        attempts: u32,
    },
    /// Start-up found the same IP twice.
    #[error("start-up: both IPs answered as {ip}")]
    SameIp {
        /// The IP that answered twice.
        ip: String,
    },
    /// A move did not finish in time.
    #[error("move not finished after {waited_ms} ms: general status of {ip} is {status:#04x}")]
    MoveTimeout {
        /// The IP still busy.
        ip: String,
        /// Its general status byte.
        status: u8,
        /// How long the driver waited.
        waited_ms: u64,
    },
    /// A joint exceeded its error limit (blocked, e.g. at an end stop).
    #[error("{ip} reports error limit exceeded (general status {status:#04x})")]
    ErrorLimit {
        /// The IP.
        ip: String,
        /// Its general status byte.
        status: u8,
    },
    /// The operator asked to stop (the interrupt flag was set, e.g. by Ctrl-C)
    /// before or during a move.
    #[error("interrupted by the operator {when}")]
    Interrupted {
        /// Before or during which step.
        when: &'static str,
    },
    /// A move finished away from its target.
    #[error("{ip} {ctl}: move ended at {position} counts, target {target}")]
    NotArrived {
        /// The IP.
        ip: String,
        /// The controller.
        ctl: String,
        /// The target, counts.
        target: i16,
        /// Where it ended, counts.
        position: i16,
    },
}

/// One joint's target in a move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointTarget {
    /// The IP of the joint.
    pub ip: Ip,
    /// The joint's controller.
    pub ctl: Ctl,
    /// Target counter value.
    pub counts: i16,
}

/// The RTX driver.
pub struct RtxDriver {
    link: Transport,
    config: DriverConfig,
    listening: Option<Ip>,
    /// Set from outside (a Ctrl-C handler) to end the current move early.
    interrupt: Option<Arc<AtomicBool>>,
}

impl RtxDriver {
    /// Open a serial device (not yet started up: see [`RtxDriver::start_up`]).
    pub fn open(path: &str, config: DriverConfig) -> Result<Self, DriverError> {
        let link = Transport::open(path, config.timing).map_err(|source| DriverError::Link {
            command: "open",
            ip: "line".into(),
            source,
        })?;
        Ok(Self::new(link, config))
    }

    /// A dry run: logs every frame instead of sending it, answered by an
    /// in-process emulator built from `emulator`.
    pub fn dry_run(emulator: EmulatorConfig, config: DriverConfig) -> Self {
        Self::new(Transport::dry_run(emulator, config.timing), config)
    }

    /// A driver over any transport.
    pub fn new(link: Transport, config: DriverConfig) -> Self {
        Self {
            link,
            config,
            listening: None,
            interrupt: None,
        }
    }

    /// A flag that, once set (e.g. by a Ctrl-C handler on another thread), makes
    /// [`RtxDriver::move_to`] refuse to start a move and stop waiting for one in
    /// progress with [`DriverError::Interrupted`]. The caller then stops the arm
    /// ([`RtxDriver::emergency_stop`]): this driver never moves on by itself.
    pub fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }

    fn check_interrupt(&self, when: &'static str) -> Result<(), DriverError> {
        match &self.interrupt {
            Some(f) if f.load(Ordering::SeqCst) => Err(DriverError::Interrupted { when }),
            _ => Ok(()),
        }
    }

    /// The transport (e.g. for its dry-run log).
    pub fn transport(&self) -> &Transport {
        &self.link
    }

    /// The IP the driver believes is listening.
    pub fn listening(&self) -> Option<Ip> {
        self.listening
    }

    /// Send a frame to whichever IP listens and decode the reply.
    fn raw(&mut self, cmd: Command) -> Result<Reply, DriverError> {
        let ip = self
            .listening
            .map_or_else(|| "listening IP".to_string(), |i| i.to_string());
        let frame = cmd.encode();
        let bytes = self
            .link
            .exchange(&frame)
            .map_err(|source| DriverError::Link {
                command: cmd.name(),
                ip: ip.clone(),
                source,
            })?;
        decode_reply(&bytes).map_err(|source| DriverError::Decode {
            command: cmd.name(),
            frame: hex(&frame),
            ip,
            reply: hex(&bytes),
            source,
        })
    }

    fn unexpected(&self, cmd: Command, reply: Reply) -> DriverError {
        let (command, frame) = (cmd.name(), hex(&cmd.encode()));
        let ip = self
            .listening
            .map_or_else(|| "listening IP".to_string(), |i| i.to_string());
        match reply {
            Reply::Code(code) if code.is_restart() => DriverError::Restarted {
                command,
                frame,
                ip,
                code,
            },
            Reply::Code(code) => DriverError::Refused {
                command,
                frame,
                ip,
                code,
            },
            other => DriverError::Unexpected {
                command,
                frame,
                ip,
                reply: hex(&other.encode()),
            },
        }
    }

    fn raw_ack(&mut self, cmd: Command) -> Result<(), DriverError> {
        match self.raw(cmd)? {
            Reply::Code(ReplyCode::Ack) => Ok(()),
            other => Err(self.unexpected(cmd, other)),
        }
    }

    /// Make `ip` the listening one (0x29 if needed).
    fn select(&mut self, ip: Ip) -> Result<(), DriverError> {
        if self.listening.is_none() {
            self.listening = Some(self.who_is_listening()?);
        }
        if self.listening != Some(ip) {
            self.raw_ack(Command::SwitchIp)?;
            self.listening = Some(ip);
        }
        Ok(())
    }

    fn who_is_listening(&mut self) -> Result<Ip, DriverError> {
        match self.raw(Command::WhoIsListening)? {
            Reply::Listening(ip) => Ok(ip),
            other => Err(self.unexpected(Command::WhoIsListening, other)),
        }
    }

    /// Send `cmd` to `ip` and return its reply; restart codes are errors.
    pub fn send(&mut self, ip: Ip, cmd: Command) -> Result<Reply, DriverError> {
        self.select(ip)?;
        match self.raw(cmd)? {
            Reply::Code(c) if c.is_restart() => Err(self.unexpected(cmd, Reply::Code(c))),
            r => Ok(r),
        }
    }

    /// Send `cmd` to `ip`, expecting ACK.
    pub fn send_ack(&mut self, ip: Ip, cmd: Command) -> Result<(), DriverError> {
        match self.send(ip, cmd)? {
            Reply::Code(ReplyCode::Ack) => Ok(()),
            other => Err(self.unexpected(cmd, other)),
        }
    }

    /// RTX.md's start-up on both IPs, then 0x27 "free off" on both (nothing moves
    /// without it). Returns the IPs in the order they answered.
    pub fn start_up(&mut self) -> Result<[Ip; 2], DriverError> {
        self.listening = None;
        let first = self.hello()?;
        self.listening = Some(first);
        self.raw_ack(Command::SwitchIp)?;
        self.listening = None;
        let second = self.hello()?;
        if first == second {
            return Err(DriverError::SameIp {
                ip: first.to_string(),
            });
        }
        self.listening = Some(second);
        for ip in [second, first] {
            self.send_ack(ip, Command::Stop(Stop::FreeOff))?;
        }
        Ok([first, second])
    }

    /// Steps 1-2 of start-up on whichever IP listens.
    fn hello(&mut self) -> Result<Ip, DriverError> {
        let restarted = match self.raw(Command::ToggleOff)? {
            Reply::Code(ReplyCode::Ack) => false,
            Reply::Code(c) if c.is_restart() => true,
            other => return Err(self.unexpected(Command::ToggleOff, other)),
        };
        match self.raw(Command::WhoIsListening)? {
            Reply::Listening(ip) if !restarted => return Ok(ip),
            Reply::Listening(_) => {}
            Reply::Code(c) if c.is_restart() => {}
            other => return Err(self.unexpected(Command::WhoIsListening, other)),
        }
        // Acknowledge the restart, and make sure toggle mode is off.
        self.raw_ack(Command::Go)?;
        self.raw_ack(Command::ToggleOff)?;
        self.who_is_listening()
    }

    /// Firmware version bytes of `ip`.
    pub fn version(&mut self, ip: Ip) -> Result<(u8, u8), DriverError> {
        match self.send(ip, Command::Version)? {
            Reply::Version(a, b) => Ok((a, b)),
            other => Err(self.unexpected(Command::Version, other)),
        }
    }

    /// Current position of one joint (0x48 + ctl), counts.
    pub fn read_position(&mut self, ip: Ip, ctl: Ctl) -> Result<i16, DriverError> {
        self.read_immediate(ip, Command::ReadPosition(ctl))
    }

    /// Position error of one joint (0x40 + ctl), counts.
    pub fn read_error(&mut self, ip: Ip, ctl: Ctl) -> Result<i16, DriverError> {
        self.read_immediate(ip, Command::ReadError(ctl))
    }

    fn read_immediate(&mut self, ip: Ip, cmd: Command) -> Result<i16, DriverError> {
        match self.send(ip, cmd)? {
            Reply::Immediate(v) => Ok(v),
            other => Err(self.unexpected(cmd, other)),
        }
    }

    /// Set a joint's current position (0x58 + ctl): the joint does not move.
    pub fn write_position(&mut self, ip: Ip, ctl: Ctl, counts: i16) -> Result<(), DriverError> {
        let cmd = Command::WritePosition(ctl, counts);
        match self.send(ip, cmd)? {
            Reply::WritePositionDone(ck) => self.check_echo(ip, cmd, counts, ck),
            other => Err(self.unexpected(cmd, other)),
        }
    }

    fn check_echo(&self, ip: Ip, cmd: Command, value: i16, echoed: u8) -> Result<(), DriverError> {
        let sent = checksum_of(value);
        if sent == echoed {
            Ok(())
        } else {
            Err(DriverError::WriteChecksum {
                command: cmd.name(),
                frame: hex(&cmd.encode()),
                ip: ip.to_string(),
                sent,
                echoed,
            })
        }
    }

    /// Read a parameter in two steps.
    pub fn read_param(&mut self, ip: Ip, ctl: Ctl, param: Param) -> Result<i16, DriverError> {
        let select = Command::SelectRead(param, SelectForm::Plain);
        match self.send(ip, select)? {
            Reply::ReadSelected => {}
            other => return Err(self.unexpected(select, other)),
        }
        let read = Command::ReadParam(ctl);
        match self.send(ip, read)? {
            Reply::ParamValue(v) => Ok(v),
            other => Err(self.unexpected(read, other)),
        }
    }

    /// Write a parameter in two steps; the acknowledgement's checksum is checked.
    pub fn write_param(
        &mut self,
        ip: Ip,
        ctl: Ctl,
        param: Param,
        value: i16,
    ) -> Result<(), DriverError> {
        let select = Command::SelectWrite(param, SelectForm::Plain);
        match self.send(ip, select)? {
            Reply::WriteSelected => {}
            other => return Err(self.unexpected(select, other)),
        }
        let write = Command::WriteParam(ctl, value);
        match self.send(ip, write)? {
            Reply::ParamWritten(ck) => self.check_echo(ip, write, value, ck),
            other => Err(self.unexpected(write, other)),
        }
    }

    /// Home the arm with the firmware's own sequence: 0x08 INIT on both IPs
    /// (end stops, define home; ~80 s on a real arm), then wait until neither
    /// IP has a task in progress. This driver uses the firmware variant; the
    /// host-driven end-stop sequence of RTX.md does the same work in more frames.
    pub fn home(&mut self) -> Result<(), DriverError> {
        for ip in [Ip::Ip0, Ip::Ip1] {
            self.send_ack(ip, Command::Init)?;
        }
        let moves = self.config.move_timeout;
        self.config.move_timeout = self.config.home_timeout;
        let done = self.wait_until_done(&[Ip::Ip0, Ip::Ip1]);
        self.config.move_timeout = moves;
        done
    }

    /// Define home on `ip`: every current position := 0.
    pub fn define_home(&mut self, ip: Ip) -> Result<(), DriverError> {
        self.send_ack(ip, Command::DefineHome)
    }

    /// Numeric go on `ip` for the controllers in `bits`, retrying while "axis busy".
    pub fn numeric_go(&mut self, ip: Ip, bits: u8) -> Result<(), DriverError> {
        let cmd = Command::NumericGo(bits);
        for _ in 0..self.config.busy_attempts.max(1) {
            match self.send(ip, cmd)? {
                Reply::Code(ReplyCode::Ack) => return Ok(()),
                Reply::Code(ReplyCode::AxisBusy) => std::thread::sleep(self.config.busy_wait),
                other => return Err(self.unexpected(cmd, other)),
            }
        }
        Err(DriverError::StillBusy {
            frame: hex(&cmd.encode()),
            ip: ip.to_string(),
            attempts: self.config.busy_attempts.max(1),
        })
    }

    /// General status of `ip` (0x17).
    pub fn general_status(&mut self, ip: Ip) -> Result<GeneralFlags, DriverError> {
        match self.send(ip, Command::GeneralStatus)? {
            Reply::GeneralStatus(s, _) => Ok(s),
            other => Err(self.unexpected(Command::GeneralStatus, other)),
        }
    }

    /// Motor status of one joint (0x10 + ctl).
    pub fn motor_status(&mut self, ip: Ip, ctl: Ctl) -> Result<MotorFlags, DriverError> {
        let cmd = Command::MotorStatus(ctl);
        match self.send(ip, cmd)? {
            Reply::MotorStatus(c, s, _) if c == ctl => Ok(s),
            other => Err(self.unexpected(cmd, other)),
        }
    }

    /// Poll general status of each IP until its tasks-in-progress bit clears.
    /// Only the IPs given are polled: an IP that was not commanded has no task.
    pub fn wait_until_done(&mut self, ips: &[Ip]) -> Result<(), DriverError> {
        let start = Instant::now();
        for &ip in ips {
            loop {
                // Checked on every poll: a long move ends at the next status poll.
                self.check_interrupt("while waiting for a move to finish")?;
                let s = self.general_status(ip)?;
                if s.has(GeneralFlags::ERROR_LIMIT) {
                    return Err(DriverError::ErrorLimit {
                        ip: ip.to_string(),
                        status: s.0,
                    });
                }
                if !s.has(GeneralFlags::TASKS_IN_PROGRESS) {
                    break;
                }
                if start.elapsed() > self.config.move_timeout {
                    return Err(DriverError::MoveTimeout {
                        ip: ip.to_string(),
                        status: s.0,
                        waited_ms: start.elapsed().as_millis() as u64,
                    });
                }
                std::thread::sleep(self.config.poll_interval);
            }
        }
        Ok(())
    }

    /// Move joints: write each new_position, numeric go per IP, wait for
    /// completion, read every position back. Returns the positions read, in order.
    pub fn move_to(&mut self, targets: &[JointTarget]) -> Result<Vec<i16>, DriverError> {
        self.check_interrupt("before a move")?;
        for t in targets {
            self.write_param(t.ip, t.ctl, Param::NewPosition, t.counts)?;
        }
        let mut ips: Vec<Ip> = Vec::new();
        for ip in [Ip::Ip0, Ip::Ip1] {
            let bits = targets
                .iter()
                .filter(|t| t.ip == ip)
                .fold(0u8, |b, t| b | 1 << t.ctl.get());
            if bits != 0 {
                self.numeric_go(ip, bits)?;
                ips.push(ip);
            }
        }
        self.wait_until_done(&ips)?;
        let mut reached = Vec::with_capacity(targets.len());
        for t in targets {
            let position = self.read_position(t.ip, t.ctl)?;
            if (i32::from(position) - i32::from(t.counts)).abs() > self.config.arrival_tolerance {
                return Err(DriverError::NotArrived {
                    ip: t.ip.to_string(),
                    ctl: t.ctl.to_string(),
                    target: t.counts,
                    position,
                });
            }
            reached.push(position);
        }
        Ok(reached)
    }

    /// Stop the whole arm after an error: 0x24 dead stop, 0x29, 0x24, so both IPs
    /// get it whichever listens; a restarted IP gets GO first so the stop and the
    /// switch are not ignored. Best effort: every step is tried; the first
    /// failure is returned.
    pub fn emergency_stop(&mut self) -> Result<(), DriverError> {
        let mut first_error = None;
        for step in [
            Command::Stop(Stop::Dead),
            Command::SwitchIp,
            Command::Stop(Stop::Dead),
        ] {
            let mut outcome = self.raw(step);
            if matches!(outcome, Ok(Reply::Code(c)) if c.is_restart()) {
                outcome = self.raw(Command::Go).and_then(|_| self.raw(step));
            }
            let outcome = match outcome {
                Ok(Reply::Code(ReplyCode::Ack)) => Ok(()),
                Ok(other) => Err(self.unexpected(step, other)),
                Err(e) => Err(e),
            };
            if let Err(e) = outcome {
                first_error.get_or_insert(e);
            }
        }
        // Which IP listens is uncertain after a fault: ask.
        self.listening = None;
        match first_error {
            Some(e) => Err(e),
            None => {
                self.listening = self.who_is_listening().ok();
                Ok(())
            }
        }
    }
}
