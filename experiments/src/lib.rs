//! uvs experiments: where the leaf crates meet. A TOML config names the rig,
//! the feature extractor, the task and the compared estimator/law pairs; this
//! crate builds them ([`registry`]), runs trials ([`trial`]) in parallel
//! sweeps ([`sweep`]) and writes the results contract ([`summary`], [`output`]).

pub mod config;
pub mod output;
#[cfg(feature = "rerun")]
pub mod recording;
pub mod registry;
pub mod replay;
pub mod report;
pub mod summary;
pub mod sweep;
pub mod tasks;
pub mod trial;
