//! Any text as an experiment config, alone and after the built-in one (so
//! the fuzzer starts from a valid file and mutates keys and values): loading
//! must give a config or an error naming where, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use uvs_experiments::config::{DEFAULT_CONFIG, load};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Err(e) = load(text, "fuzz.toml", &[]) {
        assert!(!e.to_string().is_empty());
    }
    let _ = load(&format!("{DEFAULT_CONFIG}\n{text}"), "fuzz.toml", &[]);
});
