//! `uvs rtx-emulator`'s fault options: a chance outside [0, 1] is refused
//! with a message naming it, before any pty is opened.

use std::process::Command;

#[test]
fn a_fault_rate_outside_zero_to_one_is_refused_by_name() {
    for (flag, name) in [
        ("--garble-rate", "garble"),
        ("--drop-rate", "drop"),
        ("--busy-rate", "busy"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_uvs"))
            .args(["rtx-emulator", flag, "1.5"])
            .output()
            .expect("runs uvs");
        assert!(!out.status.success(), "{flag} 1.5 was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("the {name} rate must be in [0, 1], got 1.5")),
            "{flag}: {err}"
        );
    }
}
