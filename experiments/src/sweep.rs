//! Monte Carlo sweeps: every group runs the same trials, in parallel with rayon.
//! Results do not depend on the thread count, the order trials finish in, or how
//! the sweep is split: each trial's randomness comes from (seed, trial index)
//! alone, and records are sorted before summarising.
//!
//! A config's `[sweep]` table multiplies the groups by conditions: every cell
//! of the cross product of its value lists runs every group on the same
//! trials (same seeds: cells are paired). A (cell, group) pair is an [`Arm`];
//! jobs are (arm, trial) pairs and each record carries its arm's name.
//!
//! Each record is handed to a sink the moment its trial ends (the run folder
//! appends it to trials.jsonl and flushes), so a killed run loses nothing that
//! finished. A trial that panics is recorded as `panicked` with its seed, and
//! the sweep goes on.

use crate::config::{Conditions, ExperimentConfig, SweepConfig};
use crate::registry::Registry;
use crate::tasks::Outcome;
use crate::trial::{self, TrialRecord};
use indicatif::{ParallelProgressIterator, ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

/// One (arm index into [`arms`], trial index) pair to run.
pub type Job = (usize, usize);

/// One compared thing: a `[[groups]]` entry in one sweep cell. Its name is
/// what records (`TrialRecord::group`) and summary groups are called.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    /// The group's name, with the cell's conditions when there is a sweep:
    /// `"broyden+decoupled [rig.cameras.jitter_position_mm=20, rig.render.noise_sigma=0.5]"`.
    pub name: String,
    /// Index of the group in `config.groups`.
    pub group: usize,
    /// Index of the cell in `config.sweep.cells()` (0 without a sweep).
    pub cell: usize,
    /// The cell's swept keys and values (empty without a sweep).
    pub conditions: Conditions,
    /// The experiment this arm runs: the config with the cell's values set.
    pub config: Arc<ExperimentConfig>,
}

impl Arm {
    /// The arm's `[[groups]]` entry.
    pub fn group_config(&self) -> &crate::config::GroupConfig {
        &self.config.groups[self.group]
    }
}

/// Every arm of a config, in order: cell by cell (first swept key varying
/// slowest), each cell's groups in config order. Without a sweep: one arm per
/// group, named as the group, running the config itself.
///
/// Look a record's trial up by its `group` (the arm name) among these to
/// re-run it: `arms(config).into_iter().find(|a| a.name == record.group)`.
///
/// The config must have been loaded through [`crate::config::load`] and its
/// kin, which check every cell; a cell that cannot be built (only possible
/// for a config that was never validated) panics, naming the swept key.
pub fn arms(config: &ExperimentConfig) -> Vec<Arm> {
    let cells = config.sweep.cells();
    let mut arms = Vec::with_capacity(cells.len() * config.groups.len());
    for (c, conditions) in cells.into_iter().enumerate() {
        let cell = if conditions.is_empty() {
            Arc::new(config.clone())
        } else {
            match config.cell_config(&conditions) {
                Ok(cell) => Arc::new(cell),
                Err(e) => panic!("sweep cell {c} of an unvalidated config: {e}"),
            }
        };
        for (g, group) in config.groups.iter().enumerate() {
            let name = if conditions.is_empty() {
                group.display_name()
            } else {
                format!(
                    "{} [{}]",
                    group.display_name(),
                    SweepConfig::label(&conditions)
                )
            };
            arms.push(Arm {
                name,
                group: g,
                cell: c,
                conditions: conditions.clone(),
                config: Arc::clone(&cell),
            });
        }
    }
    arms
}

/// This process's share of a sweep split over `count` machines: trials whose
/// index is `index` modulo `count` (every arm of a trial stays together).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which share, 0-based.
    pub index: usize,
    /// How many shares.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `K/N`, 0 <= K < N.
    fn from_str(s: &str) -> Result<Self, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("expected K/N, got {s:?}"))?;
        let index: usize = k
            .trim()
            .parse()
            .map_err(|_| format!("bad shard index {k:?}"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("bad shard count {n:?}"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: need 0 <= K < N"));
        }
        Ok(Self { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Every job of the sweep (or of one shard), minus those already `done`.
pub fn jobs(config: &ExperimentConfig, shard: Option<Shard>, done: &[TrialRecord]) -> Vec<Job> {
    let finished: BTreeSet<(&str, usize)> =
        done.iter().map(|r| (r.group.as_str(), r.trial)).collect();
    let names: Vec<String> = arms(config).into_iter().map(|a| a.name).collect();
    (0..config.trials)
        .filter(|t| shard.is_none_or(|s| t % s.count == s.index))
        .flat_map(|t| (0..names.len()).map(move |a| (a, t)))
        .filter(|&(a, t)| !finished.contains(&(names[a].as_str(), t)))
        .collect()
}

/// Run every (arm, trial) pair; records come back sorted by arm order, then trial.
pub fn run(registry: &Registry, config: &ExperimentConfig, progress: bool) -> Vec<TrialRecord> {
    let records = std::sync::Mutex::new(Vec::new());
    run_jobs(registry, config, &jobs(config, None, &[]), progress, |r| {
        records
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push(r);
    });
    sorted(
        config,
        records
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner),
    )
}

/// Run `jobs`, handing each record to `sink` as soon as its trial ends (from
/// whichever worker ran it, so the sink must be thread-safe), in no
/// particular order; nothing is kept here, so a sink that folds the records
/// (a [`crate::summary::Tally`]) and writes them out keeps memory flat.
pub fn run_jobs(
    registry: &Registry,
    config: &ExperimentConfig,
    jobs: &[Job],
    progress: bool,
    sink: impl Fn(TrialRecord) + Sync,
) {
    let bar = if progress {
        ProgressBar::new(jobs.len() as u64).with_style(
            ProgressStyle::with_template(
                "{bar:40} {pos}/{len} trials  {elapsed_precise} (eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    } else {
        ProgressBar::hidden()
    };
    let arms = arms(config);
    jobs.par_iter()
        .progress_with(bar.clone())
        .for_each(|&(a, t)| sink(run_guarded(registry, &arms[a], t)));
    bar.finish_and_clear();
}

/// The order [`sorted`] puts records in: arm order, then trial index
/// (records of no arm last).
pub fn order_key(config: &ExperimentConfig) -> impl Fn(&TrialRecord) -> (usize, usize) {
    let order: BTreeMap<String, usize> = arms(config)
        .into_iter()
        .enumerate()
        .map(|(i, a)| (a.name, i))
        .collect();
    move |r| (order.get(&r.group).copied().unwrap_or(usize::MAX), r.trial)
}

/// One trial of one arm, recorded under the arm's name; a panic becomes a
/// `panicked` record instead of ending the sweep.
fn run_guarded(registry: &Registry, arm: &Arm, t: usize) -> TrialRecord {
    let config = arm.config.as_ref();
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut record = trial::run(registry, config, arm.group_config(), t);
        record.group.clone_from(&arm.name);
        record
    }))
    .unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic with no message".into());
        let mut record = TrialRecord::empty(&arm.name, t, trial::trial_seed(config.seed, t));
        record.outcome = Outcome::Panicked;
        record.detail = format!("panicked: {message}");
        record
    })
}

/// Records sorted by arm order, then trial index (records of no arm last).
pub fn sorted(config: &ExperimentConfig, mut records: Vec<TrialRecord>) -> Vec<TrialRecord> {
    records.sort_by_key(order_key(config));
    records
}
