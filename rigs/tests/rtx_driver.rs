//! The RTX driver and rig against the emulator on a real pseudo-terminal.

mod common;

use common::Flat;
use uvs_rigs::rtx::codec::{Ctl, Ip, Param};
use uvs_rigs::rtx::{
    DriverConfig, EmulatorConfig, EmulatorHandle, RtxDriver, RtxRig, RtxRigConfig,
};
use uvs_rigs::{Rig, RigError};

/// Fast motion so moves take milliseconds.
fn emulator(config: EmulatorConfig) -> EmulatorHandle {
    EmulatorHandle::spawn(EmulatorConfig {
        counts_per_sec_per_speed: 500.0,
        ..config
    })
    .expect("pty")
}

fn rig_config() -> RtxRigConfig {
    RtxRigConfig {
        define_home: true,
        ..RtxRigConfig::default()
    }
}

fn frames_starting(emu: &EmulatorHandle, first: u8) -> usize {
    emu.lock()
        .received()
        .iter()
        .filter(|f| f[0] == first)
        .count()
}

#[test]
fn start_up_acknowledges_the_restarts_and_finds_both_ips() {
    let emu = emulator(EmulatorConfig::default());
    let mut driver = RtxDriver::open(emu.path(), DriverConfig::default()).expect("open");
    let ips = driver.start_up().expect("start-up");
    assert_eq!(ips, [Ip::Ip0, Ip::Ip1]);
    let received = emu.lock().received().to_vec();
    let expected: Vec<Vec<u8>> = [
        // IP0: toggle off and who -> restarted; GO; toggle off; who.
        0x28, 0x01, 0x00, 0x28, 0x01, // switch, then IP1 the same way
        0x29, 0x28, 0x01, 0x00, 0x28, 0x01, // free off on IP1, switch, free off on IP0
        0x27, 0x29, 0x27,
    ]
    .iter()
    .map(|&b| vec![b])
    .collect();
    assert_eq!(received, expected);
    assert_eq!(driver.version(Ip::Ip1).expect("version"), (3, 0));
    assert_eq!(
        driver
            .read_param(Ip::Ip1, Ctl::ALL[1], Param::Speed)
            .expect("speed"),
        100
    );
}

#[test]
fn rig_moves_after_define_home_and_reads_positions_back() {
    // The arm stands away from the config's zero; define home makes it count 0 there.
    let mut start = [[0; 5]; 2];
    start[1] = [100, 300, -500, 0, 0]; // elbow, shoulder, zed, yaw, gripper
    let emu = emulator(EmulatorConfig {
        start_counts: start,
        ..EmulatorConfig::default()
    });
    let mut rig = RtxRig::open(emu.path(), &rig_config(), Box::new(Flat)).expect("rig");
    let names: Vec<&str> = rig.motors().iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["shoulder", "elbow", "zed"]);
    assert_eq!(rig.motors()[2].min, -3478);
    assert_eq!(rig.positions(), [0, 0, 0]);

    rig.move_to(&[200, -150, -300]).expect("move");
    assert_eq!(rig.positions(), [200, -150, -300]);
    // Physically: start + target, in the simulator's (zed, shoulder, elbow, yaw) order.
    assert_eq!(emu.arm_counts(), [-800, 500, -50, 0]);
    assert_eq!(
        rig.refresh_positions().expect("read back"),
        [200, -150, -300]
    );

    rig.move_by(&[-100, 50, 10]).expect("relative move");
    assert_eq!(rig.positions(), [100, -100, -290]);
    // One numeric go selecting elbow, shoulder and zed (bits 0, 1, 2) per move.
    assert_eq!(frames_starting(&emu, 0xA7), 2);
    assert!(rig.capture().is_ok());
}

#[test]
fn a_move_waits_for_completion_by_polling_general_status() {
    // Slow motion: speed 10 -> 100 counts/s with the default scale; 40 counts.
    let emu = EmulatorHandle::spawn(EmulatorConfig::default()).expect("pty");
    let config = RtxRigConfig {
        speed: 10,
        ..rig_config()
    };
    let mut rig = RtxRig::open(emu.path(), &config, Box::new(Flat)).expect("rig");
    rig.move_to(&[40, 0, 0]).expect("move");
    assert!(!emu.lock().moving(), "move_to returned before arrival");
    assert_eq!(emu.arm_counts()[1], 40);
    assert!(
        frames_starting(&emu, 0x17) >= 2,
        "waited without polling general status"
    );
}

#[test]
fn out_of_range_and_too_large_moves_are_refused_without_sending() {
    let emu = emulator(EmulatorConfig::default());
    let mut rig = RtxRig::open(emu.path(), &rig_config(), Box::new(Flat)).expect("rig");
    let before = emu.lock().frames();
    for target in [
        vec![0, 0, 10],        // zed above its top
        vec![2700, 0, 0],      // shoulder past +2630
        vec![0, 900, 0],       // a step over the per-move bound
        vec![0, 0],            // wrong dimension
        vec![0, -2631 - 1, 0], // elbow below its range
    ] {
        let r = rig.move_to(&target);
        assert!(
            matches!(
                r,
                Err(RigError::OutOfRange { .. }
                    | RigError::StepTooLarge { .. }
                    | RigError::WrongDimension { .. })
            ),
            "{target:?}: {r:?}"
        );
    }
    assert_eq!(emu.lock().frames(), before, "a refused move sent bytes");
    assert_eq!(emu.arm_counts(), [0; 4]);
}

#[test]
fn axis_busy_numeric_go_is_retried() {
    let emu = emulator(EmulatorConfig::default());
    let mut rig = RtxRig::open(emu.path(), &rig_config(), Box::new(Flat)).expect("rig");
    emu.lock().faults_mut().busy_numeric_gos = 3;
    rig.move_to(&[10, 20, -30]).expect("move after retries");
    assert_eq!(frames_starting(&emu, 0xA7), 4);
    assert_eq!(rig.positions(), [10, 20, -30]);
}

#[test]
fn dry_run_logs_the_frames_and_sends_nothing() {
    let emulator = EmulatorConfig {
        counts_per_sec_per_speed: 500.0,
        ..EmulatorConfig::default()
    };
    let driver = RtxDriver::dry_run(emulator, DriverConfig::default());
    let mut rig = RtxRig::with_driver(driver, &rig_config(), Box::new(Flat)).expect("rig");
    rig.move_to(&[5, 0, 0]).expect("dry move");
    let log = rig.driver().transport().dry_run_log().expect("a dry run");
    assert_eq!(log.first().map(String::as_str), Some("would send [0x28]"));
    // new_position of the shoulder (ctl 1) := 5, then numeric go.
    let tail: Vec<&str> = log.iter().map(String::as_str).collect();
    assert!(tail.contains(&"would send [0x79 0x05 0x00]"), "{tail:?}");
    assert!(tail.contains(&"would send [0xa7]"), "{tail:?}");
}

#[test]
fn every_move_sent_was_checked_first() {
    // Random targets, many illegal: the emulator must see a numeric go exactly
    // for the moves check_move allowed.
    use rand::{RngExt, SeedableRng};
    let emu = emulator(EmulatorConfig::default());
    let mut rig = RtxRig::open(emu.path(), &rig_config(), Box::new(Flat)).expect("rig");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut allowed = 0;
    for _ in 0..20 {
        let current = rig.positions();
        let target: Vec<i32> = current
            .iter()
            .map(|&c| c + rng.random_range(-900..=900))
            .collect();
        let legal = uvs_rigs::check_move(rig.motors(), &current, &target).is_ok();
        let r = rig.move_to(&target);
        assert_eq!(r.is_ok(), legal, "{target:?}: {r:?}");
        allowed += usize::from(legal);
        assert_eq!(frames_starting(&emu, 0xA7), allowed);
    }
    assert!(allowed > 0, "the test made no legal move");
}

#[test]
fn homing_runs_the_firmware_init_and_waits_for_it() {
    let mut start = [[0; 5]; 2];
    start[1] = [100, 300, -500, 40, 0]; // elbow, shoulder, zed, yaw, gripper
    start[0] = [0, 0, -200, 150, 0]; // wrist1, wrist2 at ctl 2, 3
    let emu = emulator(EmulatorConfig {
        start_counts: start,
        ..EmulatorConfig::default()
    });
    let mut driver = RtxDriver::open(emu.path(), DriverConfig::default()).expect("open");
    driver.start_up().expect("start-up");
    driver.home().expect("homing");
    // Both IPs got INIT, and every joint now stands at home and reads 0.
    assert_eq!(frames_starting(&emu, 0x08), 2);
    assert_eq!(emu.arm_counts(), [0, 0, 0, 0]);
    for ctl in [0, 1, 2] {
        let ctl = Ctl::new(ctl).expect("controller number");
        assert_eq!(driver.read_position(Ip::Ip1, ctl).expect("read"), 0);
    }
}
