//! Any bytes into the command decoder (the emulator's input): it must never
//! panic, and whatever it accepts must encode back to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uvs_rigs::rtx::codec::decode_command;

fuzz_target!(|data: &[u8]| {
    if let Ok(command) = decode_command(data) {
        assert_eq!(command.encode(), data, "decoded {command:?}");
    }
});
