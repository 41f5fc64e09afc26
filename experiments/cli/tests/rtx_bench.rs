//! `uvs rtx status | home | jog | stop` against `uvs rtx-emulator` on a pty,
//! as a person at the bench would use them, with the emulator taking 9600
//! baud's time per byte.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Output, Stdio};

/// The emulator in its own process; killed when dropped.
struct Emulator {
    child: Child,
    path: String,
}

impl Emulator {
    fn start() -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_uvs"))
            .args([
                "rtx-emulator",
                "--counts-per-sec-per-speed",
                "20",
                "--byte-timing",
                "--start",
                "500,-800,-1200,300,200",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("starts the emulator");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("the emulator prints its pty");
        Self {
            child,
            path: line.trim().to_string(),
        }
    }

    fn rtx(&self, args: &[&str]) -> Output {
        let mut all = vec!["rtx"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--device", &self.path]);
        Command::new(env!("CARGO_BIN_EXE_uvs"))
            .args(all)
            .output()
            .expect("runs uvs")
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_bench_session_status_refused_jog_home_jog_stop() {
    let emu = Emulator::start();
    assert!(emu.path.starts_with("/dev/"), "pty path {:?}", emu.path);

    let out = emu.rtx(&["status"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    for motor in [
        "elbow", "shoulder", "zed", "yaw", "gripper", "wrist1", "wrist2",
    ] {
        assert!(stdout.contains(motor), "{motor} missing:\n{stdout}");
    }
    assert!(stdout.contains("IP0: version 3.0"), "{stdout}");
    assert!(stdout.contains("homed: no"), "{stdout}");

    // Switched on unhomed: the counters mean nothing, so a jog is refused.
    let out = emu.rtx(&["jog", "zed", "-100"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("not homed"), "{stderr}");
    assert!(stderr.contains("nothing moved"), "{stderr}");

    let out = emu.rtx(&["home"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("homed: every joint at 0"), "{stdout}");
    assert!(stdout.contains("yaw"), "{stdout}");

    let out = emu.rtx(&["status"]);
    assert!(text(&out).0.contains("homed: yes"), "{}", text(&out).0);

    let out = emu.rtx(&["jog", "zed", "-100"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("zed: 0 -> -100"), "{stdout}");

    // Beyond the range: refused before a byte of the move goes out.
    let out = emu.rtx(&["jog", "zed", "200"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("zed: -100 + 200 = 100 counts is outside its range -3478..=0"),
        "{stderr}"
    );
    let out = emu.rtx(&["jog", "wrist3", "5"]);
    assert!(text(&out).1.contains("unknown motor \"wrist3\""));

    let out = emu.rtx(&["stop"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("dead stop sent to both IPs"), "{stdout}");
}

#[test]
fn a_wrong_baud_rate_and_a_missing_device_are_named() {
    let out = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["rtx", "status", "--device", "/dev/null", "--baud", "19200"])
        .output()
        .expect("runs uvs");
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--baud 19200: the RTX talks at 9600 baud"),
        "{stderr}"
    );

    let out = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["rtx", "status", "--device", "/dev/ttyUSB-uvs-missing"])
        .output()
        .expect("runs uvs");
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("cannot open serial port /dev/ttyUSB-uvs-missing")
            && stderr.contains("no such device"),
        "{stderr}"
    );
}

#[test]
fn the_serial_log_holds_every_frame_and_its_reply() {
    let emu = Emulator::start();
    let dir = std::env::temp_dir().join(format!("uvs-rtx-log-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let log = dir.join("serial.log");
    let out = emu.rtx(&["status", "--log", log.to_str().expect("utf-8 path")]);
    assert!(out.status.success(), "{}", text(&out).1);
    let logged = std::fs::read_to_string(&log).expect("the log");
    assert!(logged.starts_with("# opened"), "{logged}");
    // Start-up's first frame (toggle off) meets the power-on restart code.
    assert!(logged.contains("sent [0x28] reply [0x0f]"), "{logged}");
    // The version reads of both IPs.
    assert_eq!(logged.matches("sent [0x38] reply").count(), 2, "{logged}");
    std::fs::remove_dir_all(&dir).ok();
}
