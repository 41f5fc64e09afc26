//! The corpus of malformed configs under `tests/configs/malformed/`: each
//! `NAME.toml` is refused at load with exactly the message in
//! `NAME.expected` (what `uvs run` prints after `error: `; the lists of known
//! kinds are the built-in registry's, to which the binary adds its plugins'),
//! which names the file, and where the file has it the line and the key. After changing a
//! message on purpose, `UVS_BLESS=1 cargo test --test malformed_configs`
//! rewrites the expected files; review the diff.

use std::path::Path;
use uvs_experiments::config;

#[test]
fn every_malformed_config_gets_its_own_exact_message() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/malformed");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("tests/configs/malformed")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 12, "{files:?}");
    let bless = std::env::var_os("UVS_BLESS").is_some();
    let mut messages = Vec::new();
    for file in &files {
        let name = file.file_name().and_then(|n| n.to_str()).expect("a name");
        let text = std::fs::read_to_string(file).expect("read");
        let err = match config::load(&text, name, &[]) {
            Ok(_) => panic!("{name} loads, but is in the malformed corpus"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.starts_with(name),
            "{name}: the message names the file: {err}"
        );
        let expected = file.with_extension("expected");
        if bless {
            std::fs::write(&expected, format!("{err}\n")).expect("write");
        }
        let want = std::fs::read_to_string(&expected)
            .unwrap_or_else(|e| panic!("{}: {e}", expected.display()));
        assert_eq!(err, want.trim_end(), "{name}");
        messages.push(err);
    }
    // Each case is its own: no two files share a message.
    let mut unique = messages.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), messages.len(), "{messages:#?}");
}
