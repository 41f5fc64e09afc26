//! Monte Carlo sweeps: every group runs the same trials, in parallel with rayon.
//! Results do not depend on the thread count: each trial's randomness comes from
//! (seed, trial index) alone, and records are sorted before summarising.

use crate::config::ExperimentConfig;
use crate::registry::Registry;
use crate::trial::{self, TrialRecord};
use indicatif::{ParallelProgressIterator, ProgressBar, ProgressStyle};
use rayon::prelude::*;

/// Run every (group, trial) pair; records come back sorted by group order, then trial.
pub fn run(registry: &Registry, config: &ExperimentConfig, progress: bool) -> Vec<TrialRecord> {
    let jobs: Vec<(usize, usize)> = (0..config.groups.len())
        .flat_map(|g| (0..config.trials).map(move |t| (g, t)))
        .collect();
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
    let mut records: Vec<(usize, TrialRecord)> = jobs
        .par_iter()
        .progress_with(bar.clone())
        .map(|&(g, t)| (g, trial::run(registry, config, &config.groups[g], t)))
        .collect();
    bar.finish_and_clear();
    records.sort_by_key(|(g, r)| (*g, r.trial));
    records.into_iter().map(|(_, r)| r).collect()
}
