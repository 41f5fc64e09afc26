//! uvs experiments: where the leaf crates meet. A TOML config names the rig,
//! the feature extractor, the task and the compared estimator/law pairs; this
//! crate builds them ([`registry`]), runs trials ([`trial`]) in parallel
//! sweeps ([`sweep`]) and writes the results contract ([`summary`], [`output`]).
//! The `uvs` binary is its own crate (`experiments/cli`), and so are the
//! rerun recordings (`experiments/recording`).

pub mod config;
pub mod frames;
pub mod output;
pub mod registry;
pub mod replay;
pub mod report;
pub mod score;
pub mod summary;
pub mod sweep;
pub mod trial;

/// The tasks, from their own crate (`uvs-tasks`), which cannot reach the
/// simulator's truth.
pub use uvs_tasks as tasks;
