//! Serves an [`Emulator`] on a pseudo-terminal, so the real driver (or any
//! serial program) can talk to it through a device path like `/dev/pts/7`.

use super::emulator::{Emulator, EmulatorConfig};
use serialport::{SerialPort, TTYPort};
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Why the emulator could not be served.
#[derive(Debug, thiserror::Error)]
pub enum PtyError {
    /// No pseudo-terminal could be opened.
    #[error("cannot open a pseudo-terminal: {reason}")]
    Open {
        /// The system's reason.
        reason: String,
    },
    /// The pseudo-terminal has no path.
    #[error("the pseudo-terminal's slave side has no path")]
    NoPath,
    /// The serving thread could not start.
    #[error("cannot start the emulator thread: {reason}")]
    Thread {
        /// The system's reason.
        reason: String,
    },
}

/// A running emulator: its pty path, its state, and the thread serving it.
/// Dropping the handle stops the thread and closes the pty.
pub struct EmulatorHandle {
    emulator: Arc<Mutex<Emulator>>,
    path: String,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EmulatorHandle {
    /// Open a pty and serve a freshly powered-on emulator on it.
    pub fn spawn(config: EmulatorConfig) -> Result<Self, PtyError> {
        let (mut master, slave) = TTYPort::pair().map_err(|e| PtyError::Open {
            reason: e.to_string(),
        })?;
        let path = slave.name().ok_or(PtyError::NoPath)?;
        // Short reads so the motion clock and the frame timeout keep ticking.
        master
            .set_timeout(Duration::from_millis(1))
            .map_err(|e| PtyError::Open {
                reason: e.to_string(),
            })?;
        let byte_time = config.byte_time;
        let emulator = Arc::new(Mutex::new(Emulator::new(config)));
        let stop = Arc::new(AtomicBool::new(false));
        let (emu, stop_flag) = (Arc::clone(&emulator), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("rtx-emulator".into())
            .spawn(move || serve(master, slave, &emu, &stop_flag, byte_time))
            .map_err(|e| PtyError::Thread {
                reason: e.to_string(),
            })?;
        Ok(Self {
            emulator,
            path,
            stop,
            thread: Some(thread),
        })
    }

    /// The device path to open (the pty's slave side).
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Lock the emulator, e.g. to arm a fault or read its log.
    pub fn lock(&self) -> MutexGuard<'_, Emulator> {
        // A panic in the serving thread leaves plain data behind: still readable.
        self.emulator.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Where every joint physically is, `[ip][ctl]`, simulator counts.
    pub fn joint_counts(&self) -> [[i32; 5]; 2] {
        self.lock().joint_counts()
    }

    /// The simulator's arm joints (zed, shoulder, elbow, yaw), counts.
    pub fn arm_counts(&self) -> [i32; 4] {
        self.lock().arm_counts()
    }

    /// Whether the serving thread has ended (the line went away, or stopped).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stop serving and close the pty.
    pub fn shutdown(mut self) {
        self.stop_thread();
    }

    fn stop_thread(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for EmulatorHandle {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

/// Open a pty, print its path on stdout, and serve until the process ends or
/// the line goes away (for a person running the emulator by hand).
pub fn serve_forever(config: EmulatorConfig) -> Result<(), PtyError> {
    let handle = EmulatorHandle::spawn(config)?;
    println!("{}", handle.path());
    while !handle.is_finished() {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

fn serve(
    mut master: TTYPort,
    slave: TTYPort,
    emu: &Mutex<Emulator>,
    stop: &AtomicBool,
    byte_time: Duration,
) {
    // Holding the slave open keeps the pty alive while the driver reopens it.
    let _slave = slave;
    let start = Instant::now();
    let mut buf = [0u8; 64];
    while !stop.load(Ordering::Relaxed) {
        let got = match master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::Interrupted => 0,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                0
            }
        };
        if got > 0 && !byte_time.is_zero() {
            // The bytes the pty handed over at once take their time on a
            // real line: the frame is complete only after the last one.
            std::thread::sleep(byte_time * got as u32);
        }
        let (out, gone) = {
            let mut e = emu.lock().unwrap_or_else(|p| p.into_inner());
            let now = start.elapsed();
            let out = if got > 0 {
                e.receive(&buf[..got], now)
            } else {
                e.tick(now)
            };
            (out, e.line_gone())
        };
        if !out.is_empty() && send(&mut master, &out, byte_time).is_err() {
            break;
        }
        if gone {
            // Dropping both ends hangs the line up for the driver.
            break;
        }
    }
}

/// Write the reply, one byte per `byte_time` (at once when it is zero).
fn send(master: &mut TTYPort, out: &[u8], byte_time: Duration) -> std::io::Result<()> {
    if byte_time.is_zero() {
        return master.write_all(out);
    }
    for b in out {
        std::thread::sleep(byte_time);
        master.write_all(std::slice::from_ref(b))?;
        master.flush()?;
    }
    Ok(())
}
