//! Frames on the wire: pacing between frames, reading a whole reply within a
//! timeout, and a dry run that logs what would be sent.
//!
//! The line is 9600 baud, 8N1, raw, no flow control (RTX.md; the one driver that
//! mentions hardware flow control is the odd one out, so this transport uses none).

use super::codec::{hex, reply_len};
use super::emulator::{Emulator, EmulatorConfig};
use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits};
use std::io::ErrorKind;
use std::time::{Duration, Instant};

/// Timing of the line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkTiming {
    /// Least time between the end of one exchange and the next frame (RTX.md: >= 8-10 ms).
    pub pacing: Duration,
    /// How long to wait for each reply byte (RTX.md: ~100 ms).
    pub reply_timeout: Duration,
}

impl Default for LinkTiming {
    fn default() -> Self {
        Self {
            pacing: Duration::from_millis(10),
            reply_timeout: Duration::from_millis(100),
        }
    }
}

/// Why an exchange on the line failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    /// The serial port could not be opened.
    #[error("cannot open serial port {path}: {reason}")]
    Open {
        /// The device path.
        path: String,
        /// The system's reason.
        reason: String,
    },
    /// Writing a frame failed (the line may be gone).
    #[error("writing frame {frame} failed: {reason}")]
    Write {
        /// The frame, hex.
        frame: String,
        /// The system's reason.
        reason: String,
    },
    /// Reading the reply failed (the line may be gone).
    #[error("reading the reply to {frame} failed after {got}: {reason}")]
    Read {
        /// The frame sent, hex.
        frame: String,
        /// Reply bytes received before the failure, hex.
        got: String,
        /// The system's reason.
        reason: String,
    },
    /// No (complete) reply within the timeout.
    #[error("no complete reply to {frame} within {waited_ms} ms (got {got})")]
    Timeout {
        /// The frame sent, hex.
        frame: String,
        /// Reply bytes received, hex.
        got: String,
        /// The reply timeout, ms.
        waited_ms: u64,
    },
}

enum Line {
    Serial(Box<dyn SerialPort>),
    /// Frames go to an in-process emulator and into a log, never to a device.
    DryRun {
        emulator: Box<Emulator>,
        start: Instant,
        log: Vec<String>,
    },
}

/// One frame out, one reply back, paced.
pub struct Transport {
    line: Line,
    timing: LinkTiming,
    last_exchange: Option<Instant>,
    /// Every exchange, one line each (`--log FILE`).
    log: Option<ExchangeLog>,
}

/// A file that gets one line per exchange: the time since it was opened, the
/// frame sent and the reply (or what went wrong), in hex.
struct ExchangeLog {
    out: std::io::BufWriter<std::fs::File>,
    start: Instant,
}

impl Transport {
    /// Open a serial device at 9600 8N1, raw, no flow control.
    pub fn open(path: &str, timing: LinkTiming) -> Result<Self, LinkError> {
        let port = serialport::new(path, 9600)
            .data_bits(DataBits::Eight)
            .parity(Parity::None)
            .stop_bits(StopBits::One)
            .flow_control(FlowControl::None)
            .timeout(timing.reply_timeout)
            .open()
            .map_err(|e| LinkError::Open {
                path: path.to_string(),
                reason: format!("{e}{}", open_hint(&e)),
            })?;
        Ok(Self::from_port(port, timing))
    }

    /// Use an already opened port.
    pub fn from_port(port: Box<dyn SerialPort>, timing: LinkTiming) -> Self {
        Self {
            line: Line::Serial(port),
            timing,
            last_exchange: None,
            log: None,
        }
    }

    /// Log every exchange from now on to `path` (appended to): a `# opened`
    /// line, then one line each, `<ms> sent <frame> reply <bytes>` or
    /// `<ms> sent <frame> error <why>`.
    pub fn log_to(&mut self, path: &std::path::Path) -> std::io::Result<()> {
        use std::io::Write;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        let mut out = std::io::BufWriter::new(file);
        let since_epoch = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        writeln!(out, "# opened at unix time {} s", since_epoch.as_secs())?;
        out.flush()?;
        self.log = Some(ExchangeLog {
            out,
            start: Instant::now(),
        });
        Ok(())
    }

    /// A dry run: nothing is sent anywhere; every frame is logged (see
    /// [`Transport::dry_run_log`]) and answered by an in-process emulator so the
    /// driver's logic runs as it would against the arm.
    pub fn dry_run(emulator: EmulatorConfig, timing: LinkTiming) -> Self {
        Self {
            line: Line::DryRun {
                emulator: Box::new(Emulator::new(emulator)),
                start: Instant::now(),
                log: Vec::new(),
            },
            timing,
            last_exchange: None,
            log: None,
        }
    }

    /// The frames a dry run would have sent, one line each (`None` on a real line).
    pub fn dry_run_log(&self) -> Option<&[String]> {
        match &self.line {
            Line::DryRun { log, .. } => Some(log),
            Line::Serial(_) => None,
        }
    }

    /// The line's timing.
    pub fn timing(&self) -> LinkTiming {
        self.timing
    }

    /// Send one frame and read its whole reply (1 or 3 bytes, by its first byte).
    /// A first byte that starts no reply is returned alone, for the caller to name.
    pub fn exchange(&mut self, frame: &[u8]) -> Result<Vec<u8>, LinkError> {
        if let Some(last) = self.last_exchange {
            let since = last.elapsed();
            if since < self.timing.pacing {
                std::thread::sleep(self.timing.pacing - since);
            }
        }
        let result = match &mut self.line {
            Line::Serial(port) => serial_exchange(port.as_mut(), frame, self.timing),
            Line::DryRun {
                emulator,
                start,
                log,
            } => {
                log.push(format!("would send {}", hex(frame)));
                let reply = emulator.receive(frame, start.elapsed());
                if reply.is_empty() {
                    Err(LinkError::Timeout {
                        frame: hex(frame),
                        got: hex(&reply),
                        waited_ms: self.timing.reply_timeout.as_millis() as u64,
                    })
                } else {
                    Ok(reply)
                }
            }
        };
        self.last_exchange = Some(Instant::now());
        if let Some(log) = &mut self.log {
            use std::io::Write;
            let ms = log.start.elapsed().as_secs_f64() * 1e3;
            let what = match &result {
                Ok(reply) => format!("reply {}", hex(reply)),
                Err(e) => format!("error {e}"),
            };
            // A log that cannot be written must not stop the arm mid-task;
            // flushed every line so that a crash keeps what went before.
            let _ = writeln!(log.out, "{ms:.1} sent {} {what}", hex(frame));
            let _ = log.out.flush();
        }
        result
    }
}

/// What a person can do about a port that does not open.
fn open_hint(e: &serialport::Error) -> &'static str {
    use serialport::ErrorKind as K;
    let text = e.to_string().to_lowercase();
    match e.kind() {
        _ if text.contains("busy") => {
            " (the device is busy: another program holds it open, e.g. another uvs, a \
             terminal program or ModemManager)"
        }
        K::NoDevice | K::Io(ErrorKind::NotFound) => {
            " (no such device: is the USB-serial adapter plugged in? see `ls /dev/ttyUSB*`)"
        }
        K::Io(ErrorKind::PermissionDenied) => {
            " (permission denied: add yourself to the dialout group and log in again)"
        }
        _ => "",
    }
}

fn serial_exchange(
    port: &mut dyn SerialPort,
    frame: &[u8],
    timing: LinkTiming,
) -> Result<Vec<u8>, LinkError> {
    // A late reply to an earlier frame must not pass for this frame's reply.
    let _ = port.clear(ClearBuffer::Input);
    port.write_all(frame)
        .and_then(|()| port.flush())
        .map_err(|e| LinkError::Write {
            frame: hex(frame),
            reason: e.to_string(),
        })?;
    let mut reply = Vec::with_capacity(3);
    let mut want = 1;
    let deadline = Instant::now() + timing.reply_timeout;
    while reply.len() < want {
        let left = deadline.saturating_duration_since(Instant::now());
        let timeout = || LinkError::Timeout {
            frame: hex(frame),
            got: hex(&reply),
            waited_ms: timing.reply_timeout.as_millis() as u64,
        };
        if left.is_zero() {
            return Err(timeout());
        }
        let _ = port.set_timeout(left);
        let mut byte = [0u8; 1];
        match port.read(&mut byte) {
            Ok(1) => {
                reply.push(byte[0]);
                if reply.len() == 1 {
                    want = reply_len(byte[0]).unwrap_or(1);
                }
            }
            Ok(_) => {
                return Err(LinkError::Read {
                    frame: hex(frame),
                    got: hex(&reply),
                    reason: "end of file: the line is gone".into(),
                });
            }
            Err(e) if e.kind() == ErrorKind::TimedOut => return Err(timeout()),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => {
                return Err(LinkError::Read {
                    frame: hex(frame),
                    got: hex(&reply),
                    reason: e.to_string(),
                });
            }
        }
    }
    Ok(reply)
}
