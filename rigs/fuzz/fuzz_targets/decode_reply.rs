//! Any bytes into the reply decoder: it must never panic, and whatever it
//! accepts must encode back to exactly the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uvs_rigs::rtx::codec::{decode_reply, reply_len};

fuzz_target!(|data: &[u8]| {
    if let Ok(reply) = decode_reply(data) {
        assert_eq!(reply.encode(), data, "decoded {reply:?}");
        assert_eq!(reply_len(data[0]), Some(data.len()));
    }
});
