//! Monte Carlo sweeps: every group runs the same trials, in parallel with rayon.
//! Results do not depend on the thread count, the order trials finish in, or how
//! the sweep is split: each trial's randomness comes from (seed, trial index)
//! alone, and records are sorted before summarising.
//!
//! Each record is handed to a sink the moment its trial ends (the run folder
//! appends it to trials.jsonl and flushes), so a killed run loses nothing that
//! finished. A trial that panics is recorded as `panicked` with its seed, and
//! the sweep goes on.

use crate::config::ExperimentConfig;
use crate::registry::Registry;
use crate::tasks::Outcome;
use crate::trial::{self, TrialRecord};
use indicatif::{ParallelProgressIterator, ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::collections::BTreeSet;

/// One (group index, trial index) pair to run.
pub type Job = (usize, usize);

/// This process's share of a sweep split over `count` machines: trials whose
/// index is `index` modulo `count` (every group of a trial stays together).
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
    let finished: BTreeSet<(String, usize)> =
        done.iter().map(|r| (r.group.clone(), r.trial)).collect();
    let names: Vec<String> = config.groups.iter().map(|g| g.display_name()).collect();
    (0..config.trials)
        .filter(|t| shard.is_none_or(|s| t % s.count == s.index))
        .flat_map(|t| (0..config.groups.len()).map(move |g| (g, t)))
        .filter(|&(g, t)| !finished.contains(&(names[g].clone(), t)))
        .collect()
}

/// Run every (group, trial) pair; records come back sorted by group order, then trial.
pub fn run(registry: &Registry, config: &ExperimentConfig, progress: bool) -> Vec<TrialRecord> {
    let records = run_jobs(registry, config, &jobs(config, None, &[]), progress, |_| {});
    sorted(config, records)
}

/// Run `jobs`, handing each record to `sink` as soon as its trial ends (from
/// whichever worker ran it, so the sink must be thread-safe); returns the
/// records in no particular order.
pub fn run_jobs(
    registry: &Registry,
    config: &ExperimentConfig,
    jobs: &[Job],
    progress: bool,
    sink: impl Fn(&TrialRecord) + Sync,
) -> Vec<TrialRecord> {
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
    let records = jobs
        .par_iter()
        .progress_with(bar.clone())
        .map(|&(g, t)| {
            let record = run_guarded(registry, config, g, t);
            sink(&record);
            record
        })
        .collect();
    bar.finish_and_clear();
    records
}

/// One trial; a panic becomes a `panicked` record instead of ending the sweep.
fn run_guarded(registry: &Registry, config: &ExperimentConfig, g: usize, t: usize) -> TrialRecord {
    let group = &config.groups[g];
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        trial::run(registry, config, group, t)
    }))
    .unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic with no message".into());
        let mut record =
            TrialRecord::empty(&group.display_name(), t, trial::trial_seed(config.seed, t));
        record.outcome = Outcome::Panicked;
        record.detail = format!("panicked: {message}");
        record
    })
}

/// Records sorted by group order, then trial index.
pub fn sorted(config: &ExperimentConfig, mut records: Vec<TrialRecord>) -> Vec<TrialRecord> {
    let order = |name: &str| {
        config
            .groups
            .iter()
            .position(|g| g.display_name() == name)
            .unwrap_or(usize::MAX)
    };
    records.sort_by_key(|r| (order(&r.group), r.trial));
    records
}
