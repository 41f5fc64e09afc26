//! `uvs rtx`: the bench commands for a real arm (or the emulator's pty):
//! status, end-stop homing, a checked jog of one motor, the dead stop.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use uvs_rigs::rtx::codec::{Ctl, GeneralFlags, Ip, MotorFlags};
use uvs_rigs::rtx::{DriverConfig, EmulatorConfig, HomingPlan, JointTarget, RtxDriver};

/// The line rate of the RTX (RTX.md): the only one it talks at.
const RTX_BAUD: u32 = 9600;

/// The line: which device, at which rate, logged where.
#[derive(Args)]
pub struct Line {
    /// The arm's serial device (e.g. /dev/ttyUSB0, or the path `uvs
    /// rtx-emulator` prints).
    #[arg(long)]
    device: String,
    /// The line rate; the RTX talks at 9600 baud only.
    #[arg(long, default_value_t = RTX_BAUD)]
    baud: u32,
    /// Append every frame sent and its reply to this file.
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
}

/// `uvs rtx ...`.
#[derive(Subcommand)]
pub enum RtxCommand {
    /// Both IPs and every motor: position, error and status bits; whether the
    /// arm is homed. Moves nothing (start-up powers the outputs, as any host does).
    Status(Line),
    /// Home every joint against its end stops (RTX.md's host-driven
    /// sequence), then move to the zero pose and mark the arm homed.
    Home(Line),
    /// Move one motor by COUNTS (relative), checked against its range first.
    Jog {
        /// zed, shoulder, elbow, yaw, gripper, wrist1 or wrist2.
        motor: String,
        /// Counts to move by (negative: backwards).
        #[arg(allow_negative_numbers = true)]
        counts: i32,
        #[command(flatten)]
        line: Line,
        /// Trust the counters of an arm homed by other means.
        #[arg(long)]
        assume_homed: bool,
    },
    /// The dead stop (0x24) to both IPs.
    Stop(Line),
}

/// A motor of the arm: its IP, its controller and its range in counts.
struct Motor {
    name: &'static str,
    ip: Ip,
    ctl: u8,
    range: [i32; 2],
}

/// Every motor, with the ranges of RTX.md (the emulator's).
fn motors() -> Vec<Motor> {
    let e = EmulatorConfig::default();
    let a = &e.arm;
    let (wrist1, wrist2) = e.stop_counts().wrist_ranges();
    let m = |name, ip, ctl, range| Motor {
        name,
        ip,
        ctl,
        range,
    };
    vec![
        m("elbow", Ip::Ip1, 0, a.elbow_range),
        m("shoulder", Ip::Ip1, 1, a.shoulder_range),
        m("zed", Ip::Ip1, 2, a.zed_range),
        m("yaw", Ip::Ip1, 3, a.yaw_range),
        m("gripper", Ip::Ip1, 4, e.gripper_range),
        m("wrist1", Ip::Ip0, 2, wrist1),
        m("wrist2", Ip::Ip0, 3, wrist2),
    ]
}

fn ctl(n: u8) -> Ctl {
    Ctl::new(n).expect("controllers 0-4")
}

/// Open the line (not started up).
fn connect(line: &Line) -> Result<RtxDriver> {
    if line.baud != RTX_BAUD {
        bail!(
            "--baud {}: the RTX talks at {RTX_BAUD} baud, 8N1, only (RTX.md); a line at \
             another rate gets no reply it can read",
            line.baud
        );
    }
    let config = DriverConfig {
        log: line.log.clone(),
        ..DriverConfig::default()
    };
    RtxDriver::open(&line.device, config)
        .with_context(|| format!("opening the arm on {}", line.device))
}

/// Open the line and start the arm up; a Ctrl-C stops what it is doing.
fn open(line: &Line) -> Result<RtxDriver> {
    let mut driver = connect(line)?;
    let flag = Arc::new(AtomicBool::new(false));
    let handler = Arc::clone(&flag);
    ctrlc::set_handler(move || {
        if handler.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nCtrl-C: stopping the arm (Ctrl-C again to exit at once)");
    })
    .context("installing the Ctrl-C handler")?;
    driver.set_interrupt(flag);
    driver.start_up().with_context(|| {
        format!(
            "starting up the arm on {} (no reply at {RTX_BAUD} baud: is it switched on, the \
             cable right, the adapter at 9600 8N1?)",
            line.device
        )
    })?;
    Ok(driver)
}

/// Run `f` on the started arm; on any error, the dead stop, and both said.
fn with_arm(line: &Line, f: impl FnOnce(&mut RtxDriver) -> Result<()>) -> Result<()> {
    let mut driver = open(line)?;
    let outcome = f(&mut driver);
    if let Err(e) = outcome {
        return Err(match driver.emergency_stop() {
            Ok(()) => e.context("arm stopped (dead stop sent to both IPs)"),
            Err(s) => e.context(format!("stopping the arm failed too: {s}")),
        });
    }
    Ok(())
}

fn bits(flags: u8, names: &[(u8, &str)]) -> String {
    let on: Vec<&str> = names
        .iter()
        .filter(|(b, _)| flags & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if on.is_empty() {
        "-".into()
    } else {
        on.join(",")
    }
}

fn status(driver: &mut RtxDriver) -> Result<()> {
    let general = [
        (GeneralFlags::TASKS_IN_PROGRESS, "busy"),
        (GeneralFlags::AXIS_STOPPED, "stopped"),
        (GeneralFlags::ERROR_LIMIT, "error-limit"),
        (GeneralFlags::AXIS_RESET, "reset"),
        (GeneralFlags::USER_IO_CHANGED, "io-changed"),
        (GeneralFlags::USER_IO_INPUT, "io-input"),
    ];
    let motor = [
        (MotorFlags::TASK_IN_PROGRESS, "busy"),
        (MotorFlags::AXIS_STOPPED, "stopped"),
        (MotorFlags::ERROR_LIMIT, "error-limit"),
        (MotorFlags::AXIS_RESET, "reset/end-stop"),
        (MotorFlags::RELATIVE, "relative"),
        (MotorFlags::FORCE, "force"),
        (MotorFlags::ENGAGED, "engaged"),
    ];
    for ip in [Ip::Ip0, Ip::Ip1] {
        let (major, minor) = driver.version(ip)?;
        let g = driver.general_status(ip)?;
        println!(
            "{ip}: version {major}.{minor}, status {:#04x} ({})",
            g.0,
            bits(g.0, &general)
        );
    }
    println!(
        "{:<9} {:>4} {:>5} {:>8} {:>6}  status",
        "motor", "ip", "ctl", "position", "error"
    );
    for m in motors() {
        let c = ctl(m.ctl);
        let position = driver.read_position(m.ip, c)?;
        let error = driver.read_error(m.ip, c)?;
        let s = driver.motor_status(m.ip, c)?;
        println!(
            "{:<9} {:>4} {:>5} {position:>8} {error:>6}  {:#04x} ({})",
            m.name,
            m.ip.to_string(),
            m.ctl,
            s.0,
            bits(s.0, &motor)
        );
    }
    let homed = driver.is_homed()?;
    println!(
        "homed: {}",
        if homed {
            "yes (the homing marker stands in IP1's user RAM)"
        } else {
            "no (no homing marker: `uvs rtx home`, or --assume-homed for an arm homed by other means)"
        }
    );
    Ok(())
}

fn home(driver: &mut RtxDriver) -> Result<()> {
    let plan = HomingPlan::default();
    eprintln!(
        "homing: {} stages against the end stops, then to the zero pose",
        plan.stages.len()
    );
    let reports = driver.home_by_end_stops(&plan)?;
    let names = motors();
    for r in reports {
        let name = names
            .iter()
            .find(|m| m.ip == r.seek.ip && m.ctl == r.seek.ctl.get())
            .map_or("?", |m| m.name);
        let written = r
            .seek
            .counts_at_stop
            .map_or("(passing stop)".to_string(), |c| format!("set to {c}"));
        println!(
            "{name:<9} stalled at counter {:>6} after {:>6} ms, {written}",
            r.counter_at_stop, r.elapsed_ms
        );
    }
    println!("homed: every joint at 0, the marker written to IP1's user RAM");
    Ok(())
}

fn jog(driver: &mut RtxDriver, motor: &str, counts: i32, assume_homed: bool) -> Result<()> {
    let all = motors();
    let Some(m) = all.iter().find(|m| m.name == motor) else {
        let known: Vec<&str> = all.iter().map(|m| m.name).collect();
        bail!("unknown motor {motor:?}; known: {}", known.join(", "));
    };
    if assume_homed {
        eprintln!("--assume-homed: the counters are trusted as they read");
    } else if !driver.is_homed()? {
        bail!(
            "the arm is not homed (no homing marker in IP1's user RAM), so its counts cannot \
             be checked against the ranges: `uvs rtx home` first, or --assume-homed for an \
             arm homed by other means; nothing moved"
        );
    }
    let c = ctl(m.ctl);
    let from = i32::from(driver.read_position(m.ip, c)?);
    let to = from.saturating_add(counts);
    if to < m.range[0] || to > m.range[1] {
        bail!(
            "{motor}: {from} + {counts} = {to} counts is outside its range {}..={}; nothing moved",
            m.range[0],
            m.range[1]
        );
    }
    let target = JointTarget {
        ip: m.ip,
        ctl: c,
        counts: i16::try_from(to).context("a count beyond 16 bits")?,
    };
    let reached = driver.move_to(&[target])?;
    println!("{motor}: {from} -> {}", reached[0]);
    Ok(())
}

/// Run one `uvs rtx` command.
pub fn run(command: RtxCommand) -> Result<()> {
    match command {
        RtxCommand::Status(line) => with_arm(&line, status),
        RtxCommand::Home(line) => with_arm(&line, home),
        RtxCommand::Jog {
            motor,
            counts,
            line,
            assume_homed,
        } => with_arm(&line, |d| jog(d, &motor, counts, assume_homed)),
        RtxCommand::Stop(line) => {
            // No start-up: a stop goes out at once, whatever state the arm is in.
            let mut driver = connect(&line)?;
            driver
                .emergency_stop()
                .context("sending the dead stop to both IPs")?;
            println!("dead stop sent to both IPs");
            Ok(())
        }
    }
}
