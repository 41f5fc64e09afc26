//! Any bytes into the command decoder (the emulator's input): it must never
//! panic, and whatever it accepts must re-encode to a canonical frame that
//! decodes to the same command. (Not byte-identical: padding bytes, e.g. the
//! third byte of a mode frame, are don't-care, as on the real firmware.)
#![no_main]

use libfuzzer_sys::fuzz_target;
use uvs_rigs::rtx::codec::decode_command;

fuzz_target!(|data: &[u8]| {
    if let Ok(command) = decode_command(data) {
        let frame = command.encode();
        assert_eq!(frame.len(), data.len(), "decoded {command:?}");
        assert_eq!(
            decode_command(&frame).ok(),
            Some(command),
            "re-encoded {frame:02x?}"
        );
    }
});
