//! The components this binary knows: the built-in ones and each plugin
//! crate's. Adding a law or estimator crate: add it to Cargo.toml and call
//! its `register` here (one line).

use uvs_experiments::registry::Registry;

/// [`Registry::builtin`] plus every plugin crate's components.
pub fn registry() -> Registry {
    let mut r = Registry::builtin();
    uvs_law_trust_region::register(&mut r);
    r
}
