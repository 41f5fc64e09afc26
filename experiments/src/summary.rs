//! The results contract: summary.json (one group per compared pair) and the
//! printed table. Computed from trial records sorted by (group, trial), so the
//! summary is the same for any thread count or order of completion.

use crate::config::ExperimentConfig;
use crate::tasks::Outcome;
use crate::trial::TrialRecord;
use serde::Serialize;
use std::collections::BTreeMap;

/// summary.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// The experiment's name.
    pub experiment: String,
    /// The master seed.
    pub seed: u64,
    /// Trials per group.
    pub trials: usize,
    /// One entry per compared estimator/law pair, in config order.
    pub groups: Vec<GroupSummary>,
}

/// Median, 95th percentile and maximum of a quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// The median (mean of the two middle values for an even count).
    pub median: f64,
    /// The 95th percentile (linear interpolation between closest ranks).
    pub p95: f64,
    /// The largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of `values`; NaNs are left out; all-NaN or empty gives NaNs.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().filter(|x| !x.is_nan()).collect();
        v.sort_by(f64::total_cmp);
        Self {
            median: quantile(&v, 0.5),
            p95: quantile(&v, 0.95),
            max: v.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// Quantile `q` of sorted values, linear between closest ranks.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// One group's results.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupSummary {
    /// The group's name.
    pub name: String,
    /// The estimator's kind.
    pub estimator: String,
    /// The law's kind.
    pub law: String,
    /// Trials run.
    pub trials: usize,
    /// Trials that converged within `metrics.success_mm`.
    pub succeeded: usize,
    /// succeeded / trials.
    pub success_rate: f64,
    /// True 3-D distance at the end, mm, over all trials.
    pub final_error_mm: Spread,
    /// Image-guided moves after the probes, over all trials.
    pub moves: Spread,
    /// Probe moves per trial (the median).
    pub probe_moves: f64,
    /// How many trials ended each way.
    pub outcomes: BTreeMap<String, usize>,
    /// Trials that ended in a collision.
    pub collisions: usize,
    /// Relative Jacobian error at the first image-guided move (median over trials).
    pub jacobian_error_first: f64,
    /// Relative Jacobian error at the last image-guided move (median over trials).
    pub jacobian_error_last: f64,
}

/// Summarise records (any order) for a config.
pub fn summarize(config: &ExperimentConfig, records: &[TrialRecord]) -> Summary {
    let groups = config
        .groups
        .iter()
        .map(|g| {
            let name = g.display_name();
            let mut rs: Vec<&TrialRecord> = records.iter().filter(|r| r.group == name).collect();
            rs.sort_by_key(|r| r.trial);
            let succeeded = rs.iter().filter(|r| r.success).count();
            let mut outcomes = BTreeMap::new();
            for r in &rs {
                let key = serde_json::to_value(&r.outcome)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default();
                *outcomes.entry(key).or_insert(0) += 1;
            }
            GroupSummary {
                estimator: g.estimator.kind().to_string(),
                law: g.law.kind().to_string(),
                trials: rs.len(),
                succeeded,
                success_rate: if rs.is_empty() {
                    0.0
                } else {
                    succeeded as f64 / rs.len() as f64
                },
                final_error_mm: Spread::of(rs.iter().map(|r| r.final_error_mm)),
                moves: Spread::of(rs.iter().map(|r| r.moves as f64)),
                probe_moves: Spread::of(rs.iter().map(|r| r.probe_moves as f64)).median,
                collisions: rs.iter().filter(|r| r.outcome == Outcome::Collided).count(),
                outcomes,
                jacobian_error_first: Spread::of(
                    rs.iter().filter_map(|r| r.jacobian_error.first().copied()),
                )
                .median,
                jacobian_error_last: Spread::of(
                    rs.iter().filter_map(|r| r.jacobian_error.last().copied()),
                )
                .median,
                name,
            }
        })
        .collect();
    Summary {
        experiment: config.experiment.clone(),
        seed: config.seed,
        trials: config.trials,
        groups,
    }
}

/// The summary as a plain-text table.
pub fn table(summary: &Summary) -> String {
    let mut out = format!(
        "{} (seed {}, {} trials per group)\n{:<28} {:>8} {:>9} {:>8} {:>8} {:>7} {:>5} {:>5} {:>7} {:>7}\n",
        summary.experiment,
        summary.seed,
        summary.trials,
        "group",
        "success",
        "err med",
        "p95",
        "max mm",
        "moves",
        "p95",
        "max",
        "J err0",
        "J err1"
    );
    for g in &summary.groups {
        out.push_str(&format!(
            "{:<28} {:>7.1}% {:>9.2} {:>8.2} {:>8.2} {:>7.1} {:>5.1} {:>5.0} {:>7.3} {:>7.3}\n",
            g.name,
            100.0 * g.success_rate,
            g.final_error_mm.median,
            g.final_error_mm.p95,
            g.final_error_mm.max,
            g.moves.median,
            g.moves.p95,
            g.moves.max,
            g.jacobian_error_first,
            g.jacobian_error_last,
        ));
        let ends: Vec<String> = g.outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect();
        out.push_str(&format!("{:<28} outcomes: {}\n", "", ends.join(", ")));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_between_ranks() {
        let s = Spread::of([4.0, 1.0, 3.0, 2.0, f64::NAN]);
        assert_eq!(s.median, 2.5);
        assert!((s.p95 - 3.85).abs() < 1e-12);
        assert_eq!(s.max, 4.0);
        assert!(Spread::of([]).median.is_nan());
    }
}
