//! End-stop homing over a pseudo-terminal: an emulated arm switched on with
//! its counters at zero wherever it stands is homed by the host, and every
//! counter then reads its true count; the rig refuses to move an arm that was
//! not homed.

mod common;

use common::Flat;
use uvs_rigs::rtx::codec::{Command, Ip};
use uvs_rigs::rtx::{
    BYTE_TIME_9600, DriverConfig, EmulatorConfig, EmulatorHandle, Homing, HomingPlan, PowerOn,
    RtxDriver, RtxRig, RtxRigConfig,
};
use uvs_rigs::{Rig, RigError};

/// An unhomed arm at `start` (`[ip][ctl]`; IP0's wrists at ctl 2 and 3),
/// moving at 2,000 counts a second at the default speed.
fn unhomed(start: [[i32; 5]; 2], byte_timing: bool) -> EmulatorHandle {
    EmulatorHandle::spawn(EmulatorConfig {
        counts_per_sec_per_speed: 50.0,
        start_counts: start,
        power_on: PowerOn::Unhomed,
        byte_time: if byte_timing {
            BYTE_TIME_9600
        } else {
            std::time::Duration::ZERO
        },
        ..EmulatorConfig::default()
    })
    .expect("pty")
}

/// Home the arm at `start` and check every counter against the true count.
fn homes_from(start: [[i32; 5]; 2], byte_timing: bool) {
    let emu = unhomed(start, byte_timing);
    assert_eq!(
        emu.lock().encoder_counts(),
        [[0; 5]; 2],
        "switched on unhomed"
    );
    let mut driver = RtxDriver::open(emu.path(), DriverConfig::default()).expect("open");
    driver.start_up().expect("start-up");
    assert!(!driver.is_homed().expect("marker"));
    let plan = HomingPlan::new(&emu.lock().config().stop_counts());
    let reports = driver.home_by_end_stops(&plan).expect("homing");
    assert_eq!(reports.len(), 10, "one report a joint a stage");
    assert!(driver.is_homed().expect("marker"));
    let (truth, counters) = {
        let e = emu.lock();
        (e.joint_counts(), e.encoder_counts())
    };
    for (ip, ctls) in [(0, [2, 3].as_slice()), (1, [0, 1, 2, 3, 4].as_slice())] {
        for &c in ctls {
            let (t, r) = (truth[ip][c], i32::from(counters[ip][c]));
            assert!(
                (t - r).abs() <= 2,
                "IP{ip} ctl {c}: counter {r}, true {t} (start {start:?})"
            );
            assert!(t.abs() <= 2, "IP{ip} ctl {c} at {t}, not at the zero pose");
        }
    }
}

#[test]
fn an_arm_anywhere_in_its_ranges_is_homed_to_its_true_counts() {
    // elbow, shoulder, zed, yaw, gripper; the wrists mid-range.
    homes_from([[0, 0, 400, -300, 0], [700, -1200, -1500, 250, 600]], false);
}

#[test]
fn an_arm_at_its_stops_with_the_elbow_at_an_extreme_is_homed() {
    // The elbow at its forward stop moves the yaw's stops by +735: the yaw
    // stands beyond the static range near its moved upper stop; the shoulder
    // and zed sit on the stops homing seeks (shoulder forward, zed up), the
    // wrists in their homing corner, at 9600 baud's byte timing.
    homes_from([[0, 0, -3101, 459, 0], [2206, 2630, 0, 1790, 1200]], true);
}

#[test]
fn an_arm_with_the_elbow_and_yaw_on_their_back_stops_is_homed() {
    homes_from(
        [[0, 0, -1000, 200, 0], [-2630, -2630, -3478, -1948, -30]],
        false,
    );
}

#[test]
fn a_reset_clears_the_homing_marker() {
    let emu = unhomed([[0; 5]; 2], false);
    let mut driver = RtxDriver::open(emu.path(), DriverConfig::default()).expect("open");
    driver.start_up().expect("start-up");
    // The plan first: the emulator's lock must not be held while it serves.
    let plan = HomingPlan::new(&emu.lock().config().stop_counts());
    driver.home_by_end_stops(&plan).expect("homing");
    assert!(driver.is_homed().expect("marker"));
    driver.send_ack(Ip::Ip1, Command::Reset).expect("reset");
    assert!(!driver.is_homed().expect("marker"), "a reset IP is unhomed");
}

#[test]
fn the_rig_refuses_to_move_an_unhomed_arm_and_moves_one_it_homed() {
    let start = [[0; 5], [300, 200, -400, 0, 0]];
    let emu = unhomed(start, false);
    let mut rig =
        RtxRig::open(emu.path(), &RtxRigConfig::default(), Box::new(Flat)).expect("rig opens");
    assert!(!rig.is_homed());
    let before = emu.arm_counts();
    let err = rig
        .move_to(&[10, 10, -10])
        .expect_err("an unhomed arm moved");
    assert!(err.to_string().contains("not homed"), "{err}");
    assert!(err.to_string().contains("nothing moved"), "{err}");
    assert_eq!(emu.arm_counts(), before, "nothing moved");
    drop(rig);

    let config = RtxRigConfig {
        homing: Homing::EndStops(HomingPlan::new(&emu.lock().config().stop_counts())),
        ..RtxRigConfig::default()
    };
    let mut rig = RtxRig::open(emu.path(), &config, Box::new(Flat)).expect("rig homes");
    assert!(rig.is_homed());
    assert_eq!(rig.positions(), [0, 0, 0], "homing ends at the zero pose");
    rig.move_to(&[150, -120, -200]).expect("move");
    // sim order: zed, shoulder, elbow, yaw; the counters now read true counts
    // (to the count or two a stall is found within).
    let moved = emu.arm_counts();
    for (got, want) in moved.iter().zip([-200, 150, -120, 0]) {
        assert!((got - want).abs() <= 2, "{moved:?}");
    }
}

#[test]
fn the_rig_refuses_a_yaw_beyond_the_stop_the_elbow_puts_it_at() {
    let emu = unhomed([[0; 5]; 2], false);
    let config = RtxRigConfig {
        motors: vec!["elbow".into(), "yaw".into()],
        homing: Homing::Assume,
        ..RtxRigConfig::default()
    };
    let mut rig = RtxRig::open(emu.path(), &config, Box::new(Flat)).expect("rig");
    // With the elbow at -300 the yaw's upper stop is 1071 - 100 = 971: 1000
    // is inside the static range but beyond the stop.
    rig.move_to(&[-300, 500]).expect("within the moved stop");
    rig.move_to(&[-300, 900]).expect("within the moved stop");
    let err = rig
        .move_to(&[-300, 1000])
        .expect_err("beyond the moved stop");
    assert!(
        matches!(&err, RigError::OutOfRange { motor, max: 971, .. } if motor.starts_with("yaw")),
        "{err}"
    );
    assert_eq!(emu.arm_counts()[3], 900, "nothing moved");
}
