//! Faults on the line: the driver stops the arm and says what happened.

mod common;

use common::Flat;
use uvs_rigs::rtx::codec::Ip;
use uvs_rigs::rtx::{DriverConfig, EmulatorConfig, EmulatorHandle, RtxRig, RtxRigConfig};
use uvs_rigs::{Rig, RigError};

/// A started rig on a fast emulator.
fn started(speed_scale: f64) -> (EmulatorHandle, RtxRig) {
    let emu = EmulatorHandle::spawn(EmulatorConfig {
        counts_per_sec_per_speed: speed_scale,
        ..EmulatorConfig::default()
    })
    .expect("pty");
    let config = RtxRigConfig {
        define_home: true,
        driver: DriverConfig::default(),
        ..RtxRigConfig::default()
    };
    let rig = RtxRig::open(emu.path(), &config, Box::new(Flat)).expect("rig");
    (emu, rig)
}

fn message(r: Result<(), RigError>) -> String {
    match r {
        Err(RigError::Device(m)) => {
            eprintln!("reported: {m}");
            m
        }
        other => panic!("expected a device error, got {other:?}"),
    }
}

/// Frames received after frame `from` (1-based count).
fn frames_after(emu: &EmulatorHandle, from: u64) -> Vec<Vec<u8>> {
    let e = emu.lock();
    let skip = usize::try_from(from).expect("small");
    e.received()[skip..].to_vec()
}

/// The stop the driver sends on errors: dead stop on both IPs.
fn has_stop_on_both(frames: &[Vec<u8>]) -> bool {
    let tail: Vec<u8> = frames.iter().map(|f| f[0]).collect();
    tail.windows(3).any(|w| w == [0x24, 0x29, 0x24])
        || tail.windows(5).any(|w| w == [0x24, 0x29, 0x00, 0x29, 0x24])
        || tail.windows(4).any(|w| w == [0x00, 0x24, 0x29, 0x24])
}

/// The frames whose first byte is `first`, after frame `from`.
fn count_after(emu: &EmulatorHandle, from: u64, first: u8) -> usize {
    frames_after(emu, from)
        .iter()
        .filter(|f| f[0] == first)
        .count()
}

#[test]
fn a_garbled_reply_is_met_by_sending_the_frame_again() {
    let (emu, mut rig) = started(500.0);
    let n = emu.lock().frames();
    // The first frame of the move selects new_position for writing: its
    // reply 0xE0 comes back as 0xBA; the select is sent again.
    emu.lock().faults_mut().garble_reply_at = Some(n + 1);
    rig.move_to(&[100, 0, 0]).expect("the move goes on");
    assert_eq!(rig.positions(), [100, 0, 0]);
    assert_eq!(rig.driver().resent(), 1);
    assert_eq!(
        count_after(&emu, n, 0x70),
        4,
        "three selects and the resent one"
    );
}

#[test]
fn a_reply_garbled_every_time_stops_the_arm_and_names_the_byte() {
    let (emu, mut rig) = started(500.0);
    let n = emu.lock().frames();
    emu.lock().faults_mut().rates.garble = 1.0;
    let msg = message(rig.move_to(&[100, 0, 0]));
    assert!(msg.contains("select parameter write"), "{msg}");
    assert!(msg.contains("0xba"), "{msg}");
    // The stop goes out; its acknowledgement is garbled too.
    assert!(msg.contains("stopping the arm failed too"), "{msg}");
    assert_eq!(
        rig.driver().resent(),
        u64::from(DriverConfig::default().retries),
        "sent again as often as allowed"
    );
    let after = frames_after(&emu, n);
    assert!(has_stop_on_both(&after), "{after:?}");
    assert!(
        !after.iter().any(|f| f[0] == 0xA7),
        "moved after a bad reply"
    );
    assert_eq!(rig.positions(), [0, 0, 0]);
}

#[test]
fn a_garbled_position_reply_fails_its_checksum_and_is_read_again() {
    let (emu, mut rig) = started(500.0);
    rig.move_to(&[120, -40, -60]).expect("move");
    let n = emu.lock().frames();
    emu.lock().faults_mut().garble_reply_at = Some(n + 1);
    assert_eq!(
        rig.refresh_positions().expect("read again"),
        [120, -40, -60]
    );
    assert_eq!(count_after(&emu, n, 0x49), 2, "the shoulder read twice");
}

#[test]
fn a_lost_reply_to_numeric_go_is_not_answered_by_a_second_go_while_it_moves() {
    // Slow enough (200 counts a second) that the arm is still moving when
    // the status is asked, after the reply's 100 ms timeout.
    let (emu, mut rig) = started(2.0);
    let n = emu.lock().frames();
    // Frame n+1..n+6: three parameter writes; n+7: numeric go; drop the reply to it.
    emu.lock().faults_mut().drop_reply_at = Some(n + 7);
    rig.move_to(&[100, 100, -100]).expect("the move goes on");
    assert_eq!(rig.positions(), [100, 100, -100]);
    assert_eq!(count_after(&emu, n, 0xA7), 1, "one numeric go");
}

#[test]
fn replies_that_never_come_time_out_and_stop_the_arm() {
    let (emu, mut rig) = started(500.0);
    let n = emu.lock().frames();
    emu.lock().faults_mut().rates.drop = 1.0;
    let msg = message(rig.move_to(&[100, 100, -100]));
    assert!(msg.contains("no complete reply"), "{msg}");
    assert!(
        msg.contains("arm stopped") || msg.contains("stopping the arm failed"),
        "{msg}"
    );
    assert!(!frames_after(&emu, n).iter().any(|f| f[0] == 0xA7), "no go");
}

#[test]
fn a_restart_in_the_middle_of_a_move_stops_and_reports() {
    let (emu, mut rig) = started(20.0);
    emu.lock().faults_mut().restart_mid_move = Some(Ip::Ip1);
    let n = emu.lock().frames();
    let msg = message(rig.move_to(&[400, 0, 0]));
    assert!(msg.contains("restarted"), "{msg}");
    assert!(msg.contains("arm stopped"), "{msg}");
    // The shoulder stopped half way; the driver acknowledged the restart and stopped.
    assert_eq!(emu.arm_counts()[1], 200);
    let after = frames_after(&emu, n);
    assert!(has_stop_on_both(&after), "{after:?}");
    assert!(!emu.lock().moving());
}

#[test]
fn the_line_going_away_is_reported_with_the_failed_stop() {
    let (emu, mut rig) = started(500.0);
    let n = emu.lock().frames();
    emu.lock().faults_mut().line_gone_at = Some(n + 2);
    let msg = message(rig.move_to(&[100, 0, 0]));
    assert!(msg.contains("write parameter"), "{msg}");
    assert!(msg.contains("stopping the arm failed too"), "{msg}");
    // And the rig keeps failing cleanly instead of hanging.
    let again = message(rig.move_to(&[100, 0, 0]));
    assert!(again.contains("RTX"), "{again}");
}
