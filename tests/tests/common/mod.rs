//! What the integration tests share: running a shipped config.

use std::path::Path;
use uvs_experiments::config;
use uvs_experiments::registry::Registry;
use uvs_experiments::{summary, sweep};

/// The registry the `uvs` binary uses: the built-in components and the
/// plugin crates' (registered from outside the library, as the binary does).
pub fn registry() -> Registry {
    let mut r = Registry::builtin();
    uvs_law_trust_region::register(&mut r);
    r
}

/// Run `experiments/configs/<file>` with `--set`-style overrides; print and
/// return its summary.
pub fn run_shipped(file: &str, overrides: &[&str]) -> summary::Summary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../experiments/configs")
        .join(file);
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let registry = registry();
    let config =
        config::load_file_with(&registry, &path, &overrides).expect("shipped config is valid");
    let records = sweep::run(&registry, &config, false);
    let s = summary::summarize(&config, &records);
    eprintln!("{}", summary::table(&s));
    s
}
