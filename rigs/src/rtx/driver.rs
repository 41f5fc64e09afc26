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
    Command, Ctl, DecodeError, GeneralFlags, Ip, Mode, MotorFlags, Param, Reply, ReplyCode,
    SelectForm, Stop, checksum_of, decode_reply, hex,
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
    /// Times a frame is sent again when its reply was lost or garbled (only
    /// frames that do the same when sent twice; see [`RtxDriver::send_expect`]).
    pub retries: u32,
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
    /// Log every frame sent and its reply to this file (`--log FILE`).
    pub log: Option<std::path::PathBuf>,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            timing: LinkTiming::default(),
            retries: 3,
            busy_attempts: 50,
            busy_wait: Duration::from_millis(20),
            move_timeout: Duration::from_secs(30),
            poll_interval: Duration::from_millis(10),
            arrival_tolerance: 2,
            home_timeout: Duration::from_secs(150),
            log: None,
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
    /// The exchange log could not be created.
    #[error("cannot write the serial log {path}: {reason}")]
    Log {
        /// The log's path.
        path: String,
        /// The system's reason.
        reason: String,
    },
    /// A joint seeking its end stop while homing did not stall in time.
    #[error("homing: {ip} {ctl} still moving after {waited_ms} ms (no end stop found)")]
    HomingTimeout {
        /// The IP.
        ip: String,
        /// The controller.
        ctl: String,
        /// How long the driver waited.
        waited_ms: u64,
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

/// A failure that a garbled or lost reply explains: worth sending again.
/// The arm's own error codes are not (see [`RtxDriver::send_expect`]).
fn transient(e: &DriverError) -> bool {
    matches!(
        e,
        DriverError::Link {
            source: LinkError::Timeout { .. },
            ..
        } | DriverError::Decode { .. }
            | DriverError::Unexpected { .. }
    )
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
    /// Controllers in relative mode, a bit each, per IP: a numeric go to them
    /// is never sent twice.
    relative: [u8; 2],
    /// Frames sent again after a lost or garbled reply, since start.
    resent: u64,
}

impl RtxDriver {
    /// Open a serial device (not yet started up: see [`RtxDriver::start_up`]).
    pub fn open(path: &str, config: DriverConfig) -> Result<Self, DriverError> {
        let mut link =
            Transport::open(path, config.timing).map_err(|source| DriverError::Link {
                command: "open",
                ip: "line".into(),
                source,
            })?;
        if let Some(log) = &config.log {
            link.log_to(log).map_err(|e| DriverError::Log {
                path: log.display().to_string(),
                reason: e.to_string(),
            })?;
        }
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
            relative: [0; 2],
            resent: 0,
        }
    }

    /// A flag that, once set (e.g. by a Ctrl-C handler on another thread), makes
    /// [`RtxDriver::move_to`] refuse to start a move and stop waiting for one in
    /// progress with [`DriverError::Interrupted`]. The caller then stops the arm
    /// ([`RtxDriver::emergency_stop`]): this driver never moves on by itself.
    pub fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }

    pub(crate) fn check_interrupt(&self, when: &'static str) -> Result<(), DriverError> {
        match &self.interrupt {
            Some(f) if f.load(Ordering::SeqCst) => Err(DriverError::Interrupted { when }),
            _ => Ok(()),
        }
    }

    /// The driver's settings.
    pub fn config(&self) -> &DriverConfig {
        &self.config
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
            if let Err(e) = self.raw_ack(Command::SwitchIp) {
                // Whether the switch happened is unknown: ask next time.
                self.listening = None;
                return Err(e);
            }
            self.listening = Some(ip);
        }
        Ok(())
    }

    fn who_is_listening(&mut self) -> Result<Ip, DriverError> {
        self.exchange_expect(None, Command::WhoIsListening, |r| match r {
            Reply::Listening(ip) => Some(ip),
            _ => None,
        })
    }

    /// Who listens: `None` for an IP that restarted and awaits GO (it
    /// answers its restart code).
    fn who_is_listening_or_restarted(&mut self) -> Result<Option<Ip>, DriverError> {
        self.exchange_expect(None, Command::WhoIsListening, |r| match r {
            Reply::Listening(ip) => Some(Some(ip)),
            Reply::Code(c) if c.is_restart() => Some(None),
            _ => None,
        })
    }

    /// Send `cmd` to `ip` once and return its reply; restart codes are errors.
    pub fn send(&mut self, ip: Ip, cmd: Command) -> Result<Reply, DriverError> {
        self.select(ip)?;
        match self.raw(cmd)? {
            Reply::Code(c) if c.is_restart() => Err(self.unexpected(cmd, Reply::Code(c))),
            r => Ok(r),
        }
    }

    /// Send `cmd` to `ip` until `expect` takes its reply. A reply lost (no
    /// answer in time) or garbled (undecodable, or a reply of another command)
    /// is met by sending the frame again, up to [`DriverConfig::retries`]
    /// times, when sending it twice does what sending it once does: every
    /// command but the IP switch (whose outcome is asked with 0x01 instead),
    /// numeric go ([`RtxDriver::numeric_go`] looks at the status first) and
    /// interpolation. An error code is the arm's answer, never retried (a
    /// garbled byte never turns into one: the garble faults flip high bits).
    pub fn send_expect<T>(
        &mut self,
        ip: Ip,
        cmd: Command,
        expect: impl Fn(Reply) -> Option<T>,
    ) -> Result<T, DriverError> {
        self.exchange_expect(Some(ip), cmd, expect)
    }

    /// [`RtxDriver::send_expect`] to `ip`, or (`None`) to whichever IP
    /// listens, restart codes included in what `expect` sees.
    fn exchange_expect<T>(
        &mut self,
        ip: Option<Ip>,
        cmd: Command,
        expect: impl Fn(Reply) -> Option<T>,
    ) -> Result<T, DriverError> {
        let repeatable = !matches!(
            cmd,
            Command::SwitchIp | Command::NumericGo(_) | Command::Interpolate(..)
        );
        let mut tries = 0;
        loop {
            let reply = match ip {
                Some(ip) => self.send(ip, cmd),
                None => self.raw(cmd),
            };
            let outcome = reply.and_then(|r| expect(r).ok_or_else(|| self.unexpected(cmd, r)));
            match outcome {
                Ok(v) => {
                    if let Some(ip) = ip {
                        self.note_mode(ip, cmd);
                    }
                    return Ok(v);
                }
                Err(e) if repeatable && tries < self.config.retries && transient(&e) => {
                    tries += 1;
                    self.resent += 1;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Frames sent again after a lost or garbled reply, since the driver opened.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    fn note_mode(&mut self, ip: Ip, cmd: Command) {
        let bits = &mut self.relative[ip.index()];
        match cmd {
            Command::SetMode(Mode::Relative, c) => *bits |= 1 << c.get(),
            Command::SetMode(Mode::Absolute, c) => *bits &= !(1 << c.get()),
            Command::Reset => *bits = 0,
            _ => {}
        }
    }

    /// Send `cmd` to `ip`, expecting ACK.
    pub fn send_ack(&mut self, ip: Ip, cmd: Command) -> Result<(), DriverError> {
        self.send_expect(ip, cmd, |r| {
            (r == Reply::Code(ReplyCode::Ack)).then_some(())
        })
    }

    /// RTX.md's start-up on both IPs, then 0x27 "free off" on both (nothing moves
    /// without it). Returns the IPs in the order they answered.
    pub fn start_up(&mut self) -> Result<[Ip; 2], DriverError> {
        self.listening = None;
        let first = self.hello()?;
        self.listening = Some(first);
        if let Err(e) = self.raw_ack(Command::SwitchIp) {
            // A lost reply: whether the line switched is asked, not guessed.
            if !transient(&e) {
                return Err(e);
            }
            if self.who_is_listening_or_restarted()? == Some(first) {
                self.raw_ack(Command::SwitchIp)?;
            }
        }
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
        let ack = |r| (r == Reply::Code(ReplyCode::Ack)).then_some(());
        let restarted = self.exchange_expect(None, Command::ToggleOff, |r| match r {
            Reply::Code(ReplyCode::Ack) => Some(false),
            Reply::Code(c) if c.is_restart() => Some(true),
            _ => None,
        })?;
        match self.who_is_listening_or_restarted()? {
            Some(ip) if !restarted => return Ok(ip),
            _ => {}
        }
        // Acknowledge the restart, and make sure toggle mode is off.
        self.exchange_expect(None, Command::Go, ack)?;
        self.exchange_expect(None, Command::ToggleOff, ack)?;
        self.who_is_listening()
    }

    /// Firmware version bytes of `ip`.
    pub fn version(&mut self, ip: Ip) -> Result<(u8, u8), DriverError> {
        self.send_expect(ip, Command::Version, |r| match r {
            Reply::Version(a, b) => Some((a, b)),
            _ => None,
        })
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
        self.send_expect(ip, cmd, |r| match r {
            Reply::Immediate(v) => Some(v),
            _ => None,
        })
    }

    /// Set a joint's current position (0x58 + ctl): the joint does not move.
    pub fn write_position(&mut self, ip: Ip, ctl: Ctl, counts: i16) -> Result<(), DriverError> {
        let cmd = Command::WritePosition(ctl, counts);
        let ck = self.send_expect(ip, cmd, |r| match r {
            Reply::WritePositionDone(ck) => Some(ck),
            _ => None,
        })?;
        self.check_echo(ip, cmd, counts, ck)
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
        self.send_expect(ip, select, |r| (r == Reply::ReadSelected).then_some(()))?;
        self.send_expect(ip, Command::ReadParam(ctl), |r| match r {
            Reply::ParamValue(v) => Some(v),
            _ => None,
        })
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
        self.send_expect(ip, select, |r| (r == Reply::WriteSelected).then_some(()))?;
        let write = Command::WriteParam(ctl, value);
        let ck = self.send_expect(ip, write, |r| match r {
            Reply::ParamWritten(ck) => Some(ck),
            _ => None,
        })?;
        self.check_echo(ip, write, value, ck)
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

    /// Numeric go on `ip` for the controllers in `bits`, retrying while "axis
    /// busy". A lost or garbled reply leaves unknown whether the arm went: a
    /// task in progress (general status) says it did; otherwise the go is sent
    /// again, which in absolute mode moves nothing that has arrived (never to
    /// a controller in relative mode, where it would move again).
    pub fn numeric_go(&mut self, ip: Ip, bits: u8) -> Result<(), DriverError> {
        let cmd = Command::NumericGo(bits);
        let mut resends = 0;
        for _ in 0..self.config.busy_attempts.max(1) {
            let lost = match self.send(ip, cmd) {
                Ok(Reply::Code(ReplyCode::Ack)) => return Ok(()),
                Ok(Reply::Code(ReplyCode::AxisBusy)) => {
                    std::thread::sleep(self.config.busy_wait);
                    continue;
                }
                Ok(other @ Reply::Code(_)) => return Err(self.unexpected(cmd, other)),
                Ok(other) => self.unexpected(cmd, other),
                Err(e) if transient(&e) => e,
                Err(e) => return Err(e),
            };
            if resends >= self.config.retries || self.relative[ip.index()] & bits != 0 {
                return Err(lost);
            }
            if self
                .general_status(ip)?
                .has(GeneralFlags::TASKS_IN_PROGRESS)
            {
                return Ok(());
            }
            resends += 1;
            self.resent += 1;
        }
        Err(DriverError::StillBusy {
            frame: hex(&cmd.encode()),
            ip: ip.to_string(),
            attempts: self.config.busy_attempts.max(1),
        })
    }

    /// General status of `ip` (0x17).
    pub fn general_status(&mut self, ip: Ip) -> Result<GeneralFlags, DriverError> {
        self.send_expect(ip, Command::GeneralStatus, |r| match r {
            Reply::GeneralStatus(s, _) => Some(s),
            _ => None,
        })
    }

    /// Motor status of one joint (0x10 + ctl).
    pub fn motor_status(&mut self, ip: Ip, ctl: Ctl) -> Result<MotorFlags, DriverError> {
        self.send_expect(ip, Command::MotorStatus(ctl), |r| match r {
            Reply::MotorStatus(c, s, _) if c == ctl => Some(s),
            _ => None,
        })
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
