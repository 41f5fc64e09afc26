//! The RTX serial protocol as bytes: every command (host to arm) and every reply
//! (arm to host), with no I/O. Facts from shared/RTX.md.
//!
//! Commands are 1 or 3 bytes, replies are 1 or 3 bytes; the first byte always
//! tells the length ([`command_len`], [`reply_len`]). 16-bit values are signed
//! little-endian. Value-carrying replies protect the value with a 4-bit
//! checksum ([`checksum`]).

use std::fmt;

/// Checksum of a 16-bit value: the four nibbles of `lo` and `hi` XORed together.
pub fn checksum(lo: u8, hi: u8) -> u8 {
    (lo & 0x0F) ^ (lo >> 4) ^ (hi & 0x0F) ^ (hi >> 4)
}

/// Checksum of a signed value as it goes on the line.
pub fn checksum_of(value: i16) -> u8 {
    let [lo, hi] = value.to_le_bytes();
    checksum(lo, hi)
}

/// A controller number on one IP, 0..=4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Ctl(u8);

impl Ctl {
    /// Highest controller number.
    pub const MAX: u8 = 4;

    /// A controller number; `None` above 4.
    pub const fn new(n: u8) -> Option<Self> {
        if n <= Self::MAX { Some(Self(n)) } else { None }
    }

    /// The number, 0..=4.
    pub const fn get(self) -> u8 {
        self.0
    }

    /// All five controllers.
    pub const ALL: [Ctl; 5] = [Ctl(0), Ctl(1), Ctl(2), Ctl(3), Ctl(4)];
}

impl fmt::Display for Ctl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ctl {}", self.0)
    }
}

/// The 16 controller parameters (RTX.md "Parameters 0-15").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Param {
    /// Position error (read-only).
    Error = 0,
    /// Current position, counts.
    CurrentPosition = 1,
    /// Error limit, counts.
    ErrorLimit = 2,
    /// Target of the next numeric go, counts.
    NewPosition = 3,
    /// Speed.
    Speed = 4,
    /// Proportional gain.
    Kp = 5,
    /// Integral gain.
    Ki = 6,
    /// Derivative gain.
    Kd = 7,
    /// Dead band, counts.
    DeadBand = 8,
    /// Drive offset.
    Offset = 9,
    /// Maximum force.
    MaxForce = 10,
    /// Current force (read-only).
    CurrentForce = 11,
    /// Acceleration time.
    AccelerationTime = 12,
    /// User RAM.
    UserRam = 13,
    /// User I/O.
    UserIo = 14,
    /// Actual position = current position - error (read-only).
    ActualPosition = 15,
}

impl Param {
    /// All parameters, by number.
    pub const ALL: [Param; 16] = [
        Param::Error,
        Param::CurrentPosition,
        Param::ErrorLimit,
        Param::NewPosition,
        Param::Speed,
        Param::Kp,
        Param::Ki,
        Param::Kd,
        Param::DeadBand,
        Param::Offset,
        Param::MaxForce,
        Param::CurrentForce,
        Param::AccelerationTime,
        Param::UserRam,
        Param::UserIo,
        Param::ActualPosition,
    ];

    /// The parameter with number `n`, if any.
    pub fn from_number(n: u8) -> Option<Self> {
        Self::ALL.get(usize::from(n)).copied()
    }

    /// The parameter's number.
    pub fn number(self) -> u8 {
        self as u8
    }
}

/// Controller modes, set with `[0x18 + m, ctl, 0]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Mode {
    /// Position control.
    Position = 0,
    /// Force control.
    Force = 1,
    /// Absolute targets.
    Absolute = 2,
    /// Relative targets.
    Relative = 3,
    /// User I/O as input.
    UserIoIn = 4,
    /// User I/O as output.
    UserIoOut = 5,
}

/// The four stop commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// 0x24: stop at once, stay powered.
    Dead,
    /// 0x25: ramp down, stay powered.
    Ramp,
    /// 0x26: stop and remove power (free the motors).
    Free,
    /// 0x27 "free off": enable the PWM outputs. Nothing moves before it.
    FreeOff,
}

/// How the first step of a two-step parameter access is framed (RTX.md: both
/// work on real arms).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SelectForm {
    /// `[0x60 | 0x70, param, 0]`.
    Plain,
    /// `[0x60 + ctl | 0x70 + ctl, param, 0xCC]`.
    WithCtl(Ctl),
}

/// What manual go does with one controller (2 bits each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drive {
    /// 0: stop, powered.
    Stop = 0,
    /// 1: drive forward (towards higher counts).
    Forward = 1,
    /// 2: drive backward.
    Backward = 2,
    /// 3: stop, unpowered.
    StopUnpowered = 3,
}

impl Drive {
    fn from_bits(b: u8) -> Self {
        match b & 3 {
            0 => Drive::Stop,
            1 => Drive::Forward,
            2 => Drive::Backward,
            _ => Drive::StopUnpowered,
        }
    }
}

/// Prefix byte of an interpolation frame (RTX.md: UNCERTAIN, 0xE0 or 0xC0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InterpPrefix {
    /// `0xE0 | nibble`.
    E0,
    /// `0xC0 | nibble`.
    C0,
}

/// Every command of RTX.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// 0x00: acknowledge an IP restart.
    Go,
    /// 0x01: which IP is listening?
    WhoIsListening,
    /// 0x08: firmware INIT (homes the arm, ~80 s).
    Init,
    /// 0x09..=0x0B: firmware soak tests (the byte).
    Soak(u8),
    /// 0x10 + ctl: motor status.
    MotorStatus(Ctl),
    /// 0x17: general status.
    GeneralStatus,
    /// `[0x18 + m, ctl, 0]`: set a controller's mode.
    SetMode(Mode, Ctl),
    /// 0x20: reset the IP.
    Reset,
    /// 0x21: define home (every current position := 0).
    DefineHome,
    /// 0x22: reload the default PID values.
    ReloadPid,
    /// 0x24..=0x27: the stops.
    Stop(Stop),
    /// 0x28: toggle mode off.
    ToggleOff,
    /// 0x29: switch to the other IP once.
    SwitchIp,
    /// 0x2A: toggle mode on.
    ToggleOn,
    /// 0x38: firmware version.
    Version,
    /// 0x40 + ctl: read the position error now.
    ReadError(Ctl),
    /// 0x48 + ctl: read the current position now.
    ReadPosition(Ctl),
    /// `[0x58 + ctl, lo, hi]`: set the current position now.
    WritePosition(Ctl, i16),
    /// First step of a parameter read: `[0x60, param, 0]` or `[0x60 + ctl, param, 0xCC]`.
    SelectRead(Param, SelectForm),
    /// 0x68 + ctl: second step of a parameter read.
    ReadParam(Ctl),
    /// First step of a parameter write: `[0x70, param, 0]` or `[0x70 + ctl, param, 0xCC]`.
    SelectWrite(Param, SelectForm),
    /// `[0x78 + ctl, lo, hi]`: second step of a parameter write.
    WriteParam(Ctl, i16),
    /// `[0x80, b1, b2]`: manual go, one drive per controller.
    ManualGo([Drive; 5]),
    /// `0xA0 | bits`: move every selected controller to its new_position (bits 0..=4).
    NumericGo(u8),
    /// `[prefix | nib(ctl4), ctl0 | ctl1 << 4, ctl2 | ctl3 << 4]`: signed 4-bit steps.
    Interpolate(InterpPrefix, [i8; 5]),
}

fn nib(step: i8) -> u8 {
    (step as u8) & 0x0F
}

fn signed_nib(n: u8) -> i8 {
    // Sign-extend the low nibble.
    (((n & 0x0F) << 4) as i8) >> 4
}

impl Command {
    /// The frame on the line (1 or 3 bytes).
    pub fn encode(&self) -> Vec<u8> {
        let word = |base: u8, v: i16| {
            let [lo, hi] = v.to_le_bytes();
            vec![base, lo, hi]
        };
        let select = |base: u8, p: Param, form: SelectForm| match form {
            SelectForm::Plain => vec![base, p.number(), 0],
            SelectForm::WithCtl(c) => vec![base + c.get(), p.number(), 0xCC],
        };
        match *self {
            Command::Go => vec![0x00],
            Command::WhoIsListening => vec![0x01],
            Command::Init => vec![0x08],
            Command::Soak(b) => vec![b],
            Command::MotorStatus(c) => vec![0x10 + c.get()],
            Command::GeneralStatus => vec![0x17],
            Command::SetMode(m, c) => vec![0x18 + m as u8, c.get(), 0],
            Command::Reset => vec![0x20],
            Command::DefineHome => vec![0x21],
            Command::ReloadPid => vec![0x22],
            Command::Stop(Stop::Dead) => vec![0x24],
            Command::Stop(Stop::Ramp) => vec![0x25],
            Command::Stop(Stop::Free) => vec![0x26],
            Command::Stop(Stop::FreeOff) => vec![0x27],
            Command::ToggleOff => vec![0x28],
            Command::SwitchIp => vec![0x29],
            Command::ToggleOn => vec![0x2A],
            Command::Version => vec![0x38],
            Command::ReadError(c) => vec![0x40 + c.get()],
            Command::ReadPosition(c) => vec![0x48 + c.get()],
            Command::WritePosition(c, v) => word(0x58 + c.get(), v),
            Command::SelectRead(p, form) => select(0x60, p, form),
            Command::ReadParam(c) => vec![0x68 + c.get()],
            Command::SelectWrite(p, form) => select(0x70, p, form),
            Command::WriteParam(c, v) => word(0x78 + c.get(), v),
            Command::ManualGo(d) => {
                let b1 = (d[0] as u8) | (d[1] as u8) << 2 | (d[2] as u8) << 4 | (d[3] as u8) << 6;
                vec![0x80, b1, d[4] as u8]
            }
            Command::NumericGo(bits) => vec![0xA0 | (bits & 0x1F)],
            Command::Interpolate(prefix, s) => {
                let base = match prefix {
                    InterpPrefix::E0 => 0xE0,
                    InterpPrefix::C0 => 0xC0,
                };
                vec![
                    base | nib(s[4]),
                    nib(s[0]) | nib(s[1]) << 4,
                    nib(s[2]) | nib(s[3]) << 4,
                ]
            }
        }
    }

    /// A short name for messages.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Go => "GO",
            Command::WhoIsListening => "who-is-listening",
            Command::Init => "INIT",
            Command::Soak(_) => "soak",
            Command::MotorStatus(_) => "motor status",
            Command::GeneralStatus => "general status",
            Command::SetMode(..) => "set mode",
            Command::Reset => "reset IP",
            Command::DefineHome => "define home",
            Command::ReloadPid => "reload PID",
            Command::Stop(Stop::Dead) => "dead stop",
            Command::Stop(Stop::Ramp) => "ramp stop",
            Command::Stop(Stop::Free) => "free stop",
            Command::Stop(Stop::FreeOff) => "free off",
            Command::ToggleOff => "toggle off",
            Command::SwitchIp => "switch IP",
            Command::ToggleOn => "toggle on",
            Command::Version => "version",
            Command::ReadError(_) => "read error",
            Command::ReadPosition(_) => "read position",
            Command::WritePosition(..) => "write position",
            Command::SelectRead(..) => "select parameter read",
            Command::ReadParam(_) => "read parameter",
            Command::SelectWrite(..) => "select parameter write",
            Command::WriteParam(..) => "write parameter",
            Command::ManualGo(_) => "manual go",
            Command::NumericGo(_) => "numeric go",
            Command::Interpolate(..) => "interpolate",
        }
    }
}

/// Length of a command frame from its first byte.
pub fn command_len(first: u8) -> usize {
    match first {
        0x18..=0x1D | 0x58..=0x67 | 0x70..=0x7F | 0x80 | 0xC0..=0xCF | 0xE0..=0xEF => 3,
        _ => 1,
    }
}

/// Why the arm would refuse a frame; each maps to its one-byte error reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    /// No such command (reply 0x09).
    #[error("command byte {byte:#04x} is not a command")]
    Unknown {
        /// The offending byte.
        byte: u8,
    },
    /// The controller number or selection is out of range (reply 0x08).
    #[error("frame starting {byte:#04x} selects controller {ctl}, out of range")]
    Selection {
        /// The first byte.
        byte: u8,
        /// The selected controller number.
        ctl: u8,
    },
    /// The parameter number is out of range (reply 0x05).
    #[error("parameter {param} is out of range 0..=15")]
    Param {
        /// The parameter number.
        param: u8,
    },
    /// The frame has the wrong length.
    #[error("frame starting {byte:#04x} needs {expected} bytes, got {got}")]
    Length {
        /// The first byte.
        byte: u8,
        /// Bytes the command needs.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
}

impl CommandError {
    /// The one-byte reply the arm gives for this error.
    pub fn reply(&self) -> ReplyCode {
        match self {
            CommandError::Unknown { .. } | CommandError::Length { .. } => {
                ReplyCode::CommandOutOfRange
            }
            CommandError::Selection { .. } => ReplyCode::SelectionOutOfRange,
            CommandError::Param { .. } => ReplyCode::ParamOutOfRange,
        }
    }
}

/// Parse a complete command frame (what the arm's IP does).
pub fn decode_command(frame: &[u8]) -> Result<Command, CommandError> {
    let Some(&b0) = frame.first() else {
        return Err(CommandError::Length {
            byte: 0,
            expected: 1,
            got: 0,
        });
    };
    let expected = command_len(b0);
    if frame.len() != expected {
        return Err(CommandError::Length {
            byte: b0,
            expected,
            got: frame.len(),
        });
    }
    let ctl = |base: u8| {
        Ctl::new(b0 - base).ok_or(CommandError::Selection {
            byte: b0,
            ctl: b0 - base,
        })
    };
    let word = || i16::from_le_bytes([frame[1], frame[2]]);
    let param = |n: u8| Param::from_number(n).ok_or(CommandError::Param { param: n });
    let select = |base: u8| -> Result<(Param, SelectForm), CommandError> {
        let p = param(frame[1])?;
        match frame[2] {
            0 if b0 == base => Ok((p, SelectForm::Plain)),
            0xCC => Ok((p, SelectForm::WithCtl(ctl(base)?))),
            _ => Err(CommandError::Unknown { byte: b0 }),
        }
    };
    Ok(match b0 {
        0x00 => Command::Go,
        0x01 => Command::WhoIsListening,
        0x08 => Command::Init,
        0x09..=0x0B => Command::Soak(b0),
        0x10..=0x16 => Command::MotorStatus(ctl(0x10)?),
        0x17 => Command::GeneralStatus,
        0x18..=0x1D => {
            let mode = match b0 - 0x18 {
                0 => Mode::Position,
                1 => Mode::Force,
                2 => Mode::Absolute,
                3 => Mode::Relative,
                4 => Mode::UserIoIn,
                _ => Mode::UserIoOut,
            };
            let c = Ctl::new(frame[1]).ok_or(CommandError::Selection {
                byte: b0,
                ctl: frame[1],
            })?;
            Command::SetMode(mode, c)
        }
        0x20 => Command::Reset,
        0x21 => Command::DefineHome,
        0x22 => Command::ReloadPid,
        0x24 => Command::Stop(Stop::Dead),
        0x25 => Command::Stop(Stop::Ramp),
        0x26 => Command::Stop(Stop::Free),
        0x27 => Command::Stop(Stop::FreeOff),
        0x28 => Command::ToggleOff,
        0x29 => Command::SwitchIp,
        0x2A => Command::ToggleOn,
        0x38 => Command::Version,
        0x40..=0x47 => Command::ReadError(ctl(0x40)?),
        0x48..=0x4F => Command::ReadPosition(ctl(0x48)?),
        0x58..=0x5F => Command::WritePosition(ctl(0x58)?, word()),
        0x60..=0x67 => {
            let (p, form) = select(0x60)?;
            Command::SelectRead(p, form)
        }
        0x68..=0x6F => Command::ReadParam(ctl(0x68)?),
        0x70..=0x77 => {
            let (p, form) = select(0x70)?;
            Command::SelectWrite(p, form)
        }
        0x78..=0x7F => Command::WriteParam(ctl(0x78)?, word()),
        0x80 => {
            let b1 = frame[1];
            Command::ManualGo([
                Drive::from_bits(b1),
                Drive::from_bits(b1 >> 2),
                Drive::from_bits(b1 >> 4),
                Drive::from_bits(b1 >> 6),
                Drive::from_bits(frame[2]),
            ])
        }
        0xA0..=0xBF => Command::NumericGo(b0 & 0x1F),
        0xC0..=0xCF | 0xE0..=0xEF => {
            let prefix = if b0 & 0xF0 == 0xE0 {
                InterpPrefix::E0
            } else {
                InterpPrefix::C0
            };
            Command::Interpolate(
                prefix,
                [
                    signed_nib(frame[1]),
                    signed_nib(frame[1] >> 4),
                    signed_nib(frame[2]),
                    signed_nib(frame[2] >> 4),
                    signed_nib(b0),
                ],
            )
        }
        _ => return Err(CommandError::Unknown { byte: b0 }),
    })
}

/// The one-byte replies 0x00..=0x0F.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ReplyCode {
    /// 0x00: acknowledged.
    Ack = 0x00,
    /// 0x01: in progress.
    InProgress = 0x01,
    /// 0x02: stored (reserved).
    Stored = 0x02,
    /// 0x03: axis busy (retry).
    AxisBusy = 0x03,
    /// 0x04: IP busy.
    IpBusy = 0x04,
    /// 0x05: parameter out of range.
    ParamOutOfRange = 0x05,
    /// 0x06: read-only.
    ReadOnly = 0x06,
    /// 0x07: read-only (second code).
    ReadOnly2 = 0x07,
    /// 0x08: selection out of range.
    SelectionOutOfRange = 0x08,
    /// 0x09: command out of range.
    CommandOutOfRange = 0x09,
    /// 0x0A: not supported.
    NotSupported = 0x0A,
    /// 0x0B: frame timeout (an incomplete frame).
    FrameTimeout = 0x0B,
    /// 0x0C: frame overrun.
    FrameOverrun = 0x0C,
    /// 0x0D: parity error.
    Parity = 0x0D,
    /// 0x0E: IP restarted.
    Restarted = 0x0E,
    /// 0x0F: IP restarted (the first reply after power-on).
    PowerOn = 0x0F,
}

impl ReplyCode {
    /// The code for a byte 0x00..=0x0F.
    pub fn from_byte(b: u8) -> Option<Self> {
        use ReplyCode::*;
        Some(match b {
            0x00 => Ack,
            0x01 => InProgress,
            0x02 => Stored,
            0x03 => AxisBusy,
            0x04 => IpBusy,
            0x05 => ParamOutOfRange,
            0x06 => ReadOnly,
            0x07 => ReadOnly2,
            0x08 => SelectionOutOfRange,
            0x09 => CommandOutOfRange,
            0x0A => NotSupported,
            0x0B => FrameTimeout,
            0x0C => FrameOverrun,
            0x0D => Parity,
            0x0E => Restarted,
            0x0F => PowerOn,
            _ => return None,
        })
    }

    /// The byte on the line.
    pub fn byte(self) -> u8 {
        self as u8
    }

    /// Either "restarted" code.
    pub fn is_restart(self) -> bool {
        matches!(self, ReplyCode::Restarted | ReplyCode::PowerOn)
    }

    /// The name RTX.md gives the code.
    pub fn name(self) -> &'static str {
        use ReplyCode::*;
        match self {
            Ack => "ACK",
            InProgress => "in progress",
            Stored => "stored",
            AxisBusy => "axis busy",
            IpBusy => "IP busy",
            ParamOutOfRange => "parameter out of range",
            ReadOnly | ReadOnly2 => "read-only",
            SelectionOutOfRange => "selection out of range",
            CommandOutOfRange => "command out of range",
            NotSupported => "not supported",
            FrameTimeout => "frame timeout",
            FrameOverrun => "frame overrun",
            Parity => "parity error",
            Restarted => "IP restarted",
            PowerOn => "IP restarted (power-on)",
        }
    }
}

impl fmt::Display for ReplyCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:#04x} ({})", self.byte(), self.name())
    }
}

/// Which IP: 0 (wrist) or 1 (elbow, shoulder, zed, yaw, gripper).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Ip {
    /// IP0: wrist1 (ctl 2), wrist2 (ctl 3).
    Ip0,
    /// IP1: elbow 0, shoulder 1, zed 2, yaw 3, gripper 4.
    Ip1,
}

impl Ip {
    /// The index, 0 or 1.
    pub fn index(self) -> usize {
        match self {
            Ip::Ip0 => 0,
            Ip::Ip1 => 1,
        }
    }

    /// The other IP.
    pub fn other(self) -> Self {
        match self {
            Ip::Ip0 => Ip::Ip1,
            Ip::Ip1 => Ip::Ip0,
        }
    }

    /// The reply byte naming this IP (0x20 or 0x21).
    pub fn reply_byte(self) -> u8 {
        0x20 + self.index() as u8
    }
}

impl fmt::Display for Ip {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "IP{}", self.index())
    }
}

/// Motor status bits (reply to 0x10 + ctl).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MotorFlags(pub u8);

impl MotorFlags {
    /// Task in progress.
    pub const TASK_IN_PROGRESS: u8 = 0x01;
    /// Axis stopped.
    pub const AXIS_STOPPED: u8 = 0x02;
    /// Error limit exceeded.
    pub const ERROR_LIMIT: u8 = 0x04;
    /// Axis reset (also seen at an end stop).
    pub const AXIS_RESET: u8 = 0x08;
    /// Relative mode.
    pub const RELATIVE: u8 = 0x10;
    /// Force mode.
    pub const FORCE: u8 = 0x20;
    /// Engaged (powered).
    pub const ENGAGED: u8 = 0x40;

    /// Whether every bit of `mask` is set.
    pub fn has(self, mask: u8) -> bool {
        self.0 & mask == mask
    }
}

/// General status bits (reply to 0x17).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GeneralFlags(pub u8);

impl GeneralFlags {
    /// Some task in progress.
    pub const TASKS_IN_PROGRESS: u8 = 0x01;
    /// Some axis stopped.
    pub const AXIS_STOPPED: u8 = 0x02;
    /// Some error limit exceeded.
    pub const ERROR_LIMIT: u8 = 0x04;
    /// Some axis reset.
    pub const AXIS_RESET: u8 = 0x08;
    /// User I/O changed.
    pub const USER_IO_CHANGED: u8 = 0x10;
    /// User I/O configured as input.
    pub const USER_IO_INPUT: u8 = 0x20;

    /// Whether every bit of `mask` is set.
    pub fn has(self, mask: u8) -> bool {
        self.0 & mask == mask
    }
}

/// Every reply of RTX.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// A one-byte code 0x00..=0x0F.
    Code(ReplyCode),
    /// 0x20 / 0x21: this IP is listening.
    Listening(Ip),
    /// `[0x80 | ck, lo, hi]`: an immediate read (error or position); checksum verified.
    Immediate(i16),
    /// `0xA0 | ck`: immediate write done; `ck` is the checksum of the value received.
    WritePositionDone(u8),
    /// 0xC0: parameter selected for reading.
    ReadSelected,
    /// `[0xD0 | ck, lo, hi]`: a parameter value; checksum verified.
    ParamValue(i16),
    /// 0xE0: parameter selected for writing.
    WriteSelected,
    /// `0xF0 | ck`: parameter written; `ck` is the checksum of the value received.
    ParamWritten(u8),
    /// `[0x10 + ctl, status, extra]`: motor status (the extra byte is UNCERTAIN: kept raw).
    MotorStatus(Ctl, MotorFlags, u8),
    /// `[0x17, status, extra]`: general status.
    GeneralStatus(GeneralFlags, u8),
    /// `[0x38, a, b]`: firmware version bytes.
    Version(u8, u8),
}

impl Reply {
    /// The reply on the line.
    pub fn encode(&self) -> Vec<u8> {
        let word = |base: u8, v: i16| {
            let [lo, hi] = v.to_le_bytes();
            vec![base | checksum(lo, hi), lo, hi]
        };
        match *self {
            Reply::Code(c) => vec![c.byte()],
            Reply::Listening(ip) => vec![ip.reply_byte()],
            Reply::Immediate(v) => word(0x80, v),
            Reply::WritePositionDone(ck) => vec![0xA0 | (ck & 0x0F)],
            Reply::ReadSelected => vec![0xC0],
            Reply::ParamValue(v) => word(0xD0, v),
            Reply::WriteSelected => vec![0xE0],
            Reply::ParamWritten(ck) => vec![0xF0 | (ck & 0x0F)],
            Reply::MotorStatus(c, s, x) => vec![0x10 + c.get(), s.0, x],
            Reply::GeneralStatus(s, x) => vec![0x17, s.0, x],
            Reply::Version(a, b) => vec![0x38, a, b],
        }
    }
}

/// Why reply bytes could not be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The first byte starts no reply.
    #[error("reply byte {byte:#04x} starts no known reply")]
    UnknownReply {
        /// The byte.
        byte: u8,
    },
    /// The reply is shorter or longer than its first byte says.
    #[error("reply starting {byte:#04x} needs {expected} bytes, got {got}")]
    Length {
        /// The first byte.
        byte: u8,
        /// Bytes the reply needs.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// A value reply whose checksum does not match its value.
    #[error(
        "reply byte {byte:#04x} carries checksum {got:#x}, but value bytes {lo:#04x} {hi:#04x} give {expected:#x}"
    )]
    Checksum {
        /// The first byte.
        byte: u8,
        /// The checksum in the first byte.
        got: u8,
        /// The checksum of the value bytes.
        expected: u8,
        /// Low value byte.
        lo: u8,
        /// High value byte.
        hi: u8,
    },
}

/// Length of a reply from its first byte; `None` if no reply starts with it.
pub fn reply_len(first: u8) -> Option<usize> {
    match first {
        0x00..=0x0F | 0x20 | 0x21 | 0xA0..=0xAF | 0xC0 | 0xE0 | 0xF0..=0xFF => Some(1),
        0x10..=0x14 | 0x17 | 0x38 | 0x80..=0x8F | 0xD0..=0xDF => Some(3),
        _ => None,
    }
}

/// Decode one complete reply.
pub fn decode_reply(bytes: &[u8]) -> Result<Reply, DecodeError> {
    let Some(&b0) = bytes.first() else {
        return Err(DecodeError::Length {
            byte: 0,
            expected: 1,
            got: 0,
        });
    };
    let expected = reply_len(b0).ok_or(DecodeError::UnknownReply { byte: b0 })?;
    if bytes.len() != expected {
        return Err(DecodeError::Length {
            byte: b0,
            expected,
            got: bytes.len(),
        });
    }
    let value = || {
        let (lo, hi) = (bytes[1], bytes[2]);
        let expected = checksum(lo, hi);
        if b0 & 0x0F == expected {
            Ok(i16::from_le_bytes([lo, hi]))
        } else {
            Err(DecodeError::Checksum {
                byte: b0,
                got: b0 & 0x0F,
                expected,
                lo,
                hi,
            })
        }
    };
    Ok(match b0 {
        0x00..=0x0F => match ReplyCode::from_byte(b0) {
            Some(c) => Reply::Code(c),
            None => return Err(DecodeError::UnknownReply { byte: b0 }),
        },
        0x20 => Reply::Listening(Ip::Ip0),
        0x21 => Reply::Listening(Ip::Ip1),
        0xA0..=0xAF => Reply::WritePositionDone(b0 & 0x0F),
        0xC0 => Reply::ReadSelected,
        0xE0 => Reply::WriteSelected,
        0xF0..=0xFF => Reply::ParamWritten(b0 & 0x0F),
        0x10..=0x14 => match Ctl::new(b0 - 0x10) {
            Some(c) => Reply::MotorStatus(c, MotorFlags(bytes[1]), bytes[2]),
            None => return Err(DecodeError::UnknownReply { byte: b0 }),
        },
        0x17 => Reply::GeneralStatus(GeneralFlags(bytes[1]), bytes[2]),
        0x38 => Reply::Version(bytes[1], bytes[2]),
        0x80..=0x8F => Reply::Immediate(value()?),
        0xD0..=0xDF => Reply::ParamValue(value()?),
        _ => return Err(DecodeError::UnknownReply { byte: b0 }),
    })
}

/// Bytes as hex for messages, e.g. `[0x70 0x03 0x00]`.
pub fn hex(bytes: &[u8]) -> String {
    let parts: Vec<String> = bytes.iter().map(|b| format!("{b:#04x}")).collect();
    format!("[{}]", parts.join(" "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(n: u8) -> Ctl {
        Ctl::new(n).expect("valid ctl")
    }

    #[test]
    fn checksum_xors_the_four_nibbles() {
        assert_eq!(checksum(0x00, 0x00), 0);
        assert_eq!(checksum(0x12, 0x34), 4, "1 ^ 2 ^ 3 ^ 4");
        assert_eq!(checksum_of(-1), 0); // 0xFF 0xFF: four equal nibbles cancel
        assert_eq!(checksum_of(0x0105), 5 ^ 1);
    }

    #[test]
    fn every_command_encodes_to_its_frame_and_back() {
        let cases: Vec<(Command, Vec<u8>)> = vec![
            (Command::Go, vec![0x00]),
            (Command::WhoIsListening, vec![0x01]),
            (Command::Init, vec![0x08]),
            (Command::Soak(0x0A), vec![0x0A]),
            (Command::MotorStatus(c(3)), vec![0x13]),
            (Command::GeneralStatus, vec![0x17]),
            (Command::SetMode(Mode::Position, c(1)), vec![0x18, 1, 0]),
            (Command::SetMode(Mode::Absolute, c(2)), vec![0x1A, 2, 0]),
            (Command::SetMode(Mode::UserIoOut, c(4)), vec![0x1D, 4, 0]),
            (Command::Reset, vec![0x20]),
            (Command::DefineHome, vec![0x21]),
            (Command::ReloadPid, vec![0x22]),
            (Command::Stop(Stop::Dead), vec![0x24]),
            (Command::Stop(Stop::Ramp), vec![0x25]),
            (Command::Stop(Stop::Free), vec![0x26]),
            (Command::Stop(Stop::FreeOff), vec![0x27]),
            (Command::ToggleOff, vec![0x28]),
            (Command::SwitchIp, vec![0x29]),
            (Command::ToggleOn, vec![0x2A]),
            (Command::Version, vec![0x38]),
            (Command::ReadError(c(4)), vec![0x44]),
            (Command::ReadPosition(c(2)), vec![0x4A]),
            (Command::WritePosition(c(1), -2629), vec![0x59, 0xBB, 0xF5]),
            (
                Command::SelectRead(Param::NewPosition, SelectForm::Plain),
                vec![0x60, 3, 0],
            ),
            (
                Command::SelectRead(Param::Speed, SelectForm::WithCtl(c(2))),
                vec![0x62, 4, 0xCC],
            ),
            (Command::ReadParam(c(0)), vec![0x68]),
            (
                Command::SelectWrite(Param::NewPosition, SelectForm::Plain),
                vec![0x70, 3, 0],
            ),
            (
                Command::SelectWrite(Param::NewPosition, SelectForm::WithCtl(c(1))),
                vec![0x71, 3, 0xCC],
            ),
            (Command::WriteParam(c(3), 0x0102), vec![0x7B, 0x02, 0x01]),
            (
                Command::ManualGo([
                    Drive::Forward,
                    Drive::Backward,
                    Drive::Stop,
                    Drive::StopUnpowered,
                    Drive::Backward,
                ]),
                vec![0x80, 0b1100_1001, 2],
            ),
            (Command::NumericGo(0x0C), vec![0xAC]),
            (Command::NumericGo(0x1F), vec![0xBF]),
            (
                Command::Interpolate(InterpPrefix::E0, [1, -1, 7, -8, -2]),
                vec![0xEE, 0xF1, 0x87],
            ),
            (
                Command::Interpolate(InterpPrefix::C0, [0, 0, 0, 0, 3]),
                vec![0xC3, 0, 0],
            ),
        ];
        for (cmd, frame) in cases {
            assert_eq!(cmd.encode(), frame, "{cmd:?}");
            assert_eq!(command_len(frame[0]), frame.len(), "{cmd:?}");
            assert_eq!(decode_command(&frame), Ok(cmd), "{frame:?}");
        }
    }

    #[test]
    fn malformed_commands_map_to_their_error_replies() {
        let code = |f: &[u8]| decode_command(f).map_err(|e| e.reply().byte());
        assert_eq!(code(&[0x30]), Err(0x09));
        assert_eq!(code(&[0x15]), Err(0x08));
        assert_eq!(code(&[0x4D]), Err(0x08));
        assert_eq!(code(&[0x5D, 0, 0]), Err(0x08));
        assert_eq!(code(&[0x70, 16, 0]), Err(0x05));
        assert_eq!(code(&[0x60, 3, 0x11]), Err(0x09));
        assert_eq!(code(&[0x18, 5, 0]), Err(0x08));
        assert_eq!(code(&[0x70, 3]), Err(0x09));
    }

    #[test]
    fn every_reply_decodes_from_its_bytes() {
        let cases: Vec<(Vec<u8>, Reply)> = vec![
            (vec![0x00], Reply::Code(ReplyCode::Ack)),
            (vec![0x03], Reply::Code(ReplyCode::AxisBusy)),
            (vec![0x0B], Reply::Code(ReplyCode::FrameTimeout)),
            (vec![0x0F], Reply::Code(ReplyCode::PowerOn)),
            (vec![0x20], Reply::Listening(Ip::Ip0)),
            (vec![0x21], Reply::Listening(Ip::Ip1)),
            // 0x0105: nibbles 5,0,1,0 -> ck 4.
            (vec![0x84, 0x05, 0x01], Reply::Immediate(0x0105)),
            (vec![0xA4], Reply::WritePositionDone(4)),
            (vec![0xC0], Reply::ReadSelected),
            (vec![0xD0, 0xFF, 0xFF], Reply::ParamValue(-1)),
            (vec![0xE0], Reply::WriteSelected),
            (vec![0xF7], Reply::ParamWritten(7)),
            (
                vec![0x12, 0x41, 0x00],
                Reply::MotorStatus(c(2), MotorFlags(0x41), 0),
            ),
            (
                vec![0x17, 0x01, 0x55],
                Reply::GeneralStatus(GeneralFlags(0x01), 0x55),
            ),
            (vec![0x38, 3, 1], Reply::Version(3, 1)),
        ];
        for (bytes, reply) in cases {
            assert_eq!(reply_len(bytes[0]), Some(bytes.len()), "{bytes:?}");
            assert_eq!(decode_reply(&bytes), Ok(reply), "{bytes:?}");
            assert_eq!(reply.encode(), bytes, "{reply:?}");
        }
        for code in 0..=0x0F {
            let r = ReplyCode::from_byte(code).expect("code");
            assert_eq!(r.byte(), code);
            assert!(!r.name().is_empty());
        }
    }

    #[test]
    fn bad_replies_name_the_byte() {
        assert_eq!(
            decode_reply(&[0x85, 0x05, 0x01]),
            Err(DecodeError::Checksum {
                byte: 0x85,
                got: 5,
                expected: 4,
                lo: 5,
                hi: 1
            })
        );
        assert_eq!(
            decode_reply(&[0x55]),
            Err(DecodeError::UnknownReply { byte: 0x55 })
        );
        assert_eq!(
            decode_reply(&[0x17, 0]),
            Err(DecodeError::Length {
                byte: 0x17,
                expected: 3,
                got: 2
            })
        );
        let msg = decode_reply(&[0x55]).map_err(|e| e.to_string());
        assert_eq!(msg, Err("reply byte 0x55 starts no known reply".into()));
    }

    #[test]
    fn status_flags_read_bits() {
        let m = MotorFlags(0x41);
        assert!(m.has(MotorFlags::TASK_IN_PROGRESS));
        assert!(m.has(MotorFlags::ENGAGED));
        assert!(!m.has(MotorFlags::ERROR_LIMIT));
        assert!(GeneralFlags(0x05).has(GeneralFlags::ERROR_LIMIT));
    }
}
