//! The results contract: summary.json (one group per compared pair, per sweep
//! cell) and the printed table. Computed from trial records sorted by (group,
//! trial), so the summary is the same for any thread count or order of completion.

use crate::config::ExperimentConfig;
use crate::sweep;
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
    /// The swept keys and their values, as in the config's `[sweep]` (absent without a sweep).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub sweep: BTreeMap<String, Vec<serde_json::Value>>,
    /// One entry per compared estimator/law pair (per sweep cell: cell by
    /// cell, each cell's groups in config order).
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
    /// The group's name (with a sweep: the `[[groups]]` name and the cell's conditions).
    pub name: String,
    /// With a sweep: the `[[groups]]` entry's own name (absent without a sweep).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub group: Option<String>,
    /// With a sweep: the cell's value of every swept key (absent without a sweep).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub conditions: BTreeMap<String, serde_json::Value>,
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
    /// Law steps beyond a motor's limits, summed over trials (clamped before sending).
    pub limit_violations: usize,
    /// Relative Jacobian error at the first image-guided move (median over trials).
    pub jacobian_error_first: f64,
    /// Relative Jacobian error at the last image-guided move (median over trials).
    pub jacobian_error_last: f64,
    /// Law steps by status, summed over trials (`optimal`, `clamped`,
    /// `relaxed`, `fallback`; see the trial record).
    pub law_statuses: BTreeMap<String, usize>,
    /// Observed moves by what the estimator did with them, summed over trials.
    pub estimator_updates: BTreeMap<String, usize>,
    /// Images by what the extractors made of them, summed over trials.
    pub vision: BTreeMap<String, usize>,
    /// What the tasks did to keep or get their features back, by kind,
    /// summed over trials (see the trial record's `recoveries`).
    pub recoveries: BTreeMap<String, usize>,
    /// Moves nothing justified, by kind (`missing-view`, `wrong-reading`,
    /// `refused`), summed over trials (see the trial record's
    /// `unsafe_moves`); empty when none.
    pub unsafe_moves: BTreeMap<String, usize>,
    /// Set-up corrections per trial, the mean: cameras re-aimed because
    /// their rough placement did not show the workspace; stacking: layouts
    /// drawn again before one passed the layout screen (the trial record's
    /// `setup_redraws`).
    pub setup_redraws: f64,
    /// Stacking: image-guided moves spent on each block, over every block of
    /// every trial (absent for other tasks).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub moves_per_block: Option<Spread>,
    /// This group against the first group (of the same sweep cell) on the same
    /// trials (absent for the first group).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paired: Option<Paired>,
}

/// Distribution of per-trial differences (this group minus the baseline).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Difference {
    /// Mean difference.
    pub mean: f64,
    /// Median difference.
    pub median: f64,
    /// 5th percentile.
    pub p05: f64,
    /// 95th percentile.
    pub p95: f64,
}

impl Difference {
    fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().filter(|x| !x.is_nan()).collect();
        v.sort_by(f64::total_cmp);
        let mean = if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        };
        Self {
            mean,
            median: quantile(&v, 0.5),
            p05: quantile(&v, 0.05),
            p95: quantile(&v, 0.95),
        }
    }
}

/// Paired comparison of a group with the baseline (the first group), trial by trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Paired {
    /// The baseline group's name.
    pub baseline: String,
    /// Trials both groups ran.
    pub trials: usize,
    /// Trials both groups succeeded in.
    pub both_succeeded: usize,
    /// Trials only this group succeeded in.
    pub only_this_succeeded: usize,
    /// Trials only the baseline succeeded in.
    pub only_baseline_succeeded: usize,
    /// Moves, this minus baseline, over trials both succeeded in.
    pub moves: Difference,
    /// Final error (mm), this minus baseline, over trials both succeeded in.
    pub final_error_mm: Difference,
    /// Relative J error at the last move, this minus baseline, over all trials.
    pub jacobian_error_last: Difference,
}

/// What the summary needs of one trial: a few numbers, not its record.
#[derive(Debug, Clone)]
struct Row {
    trial: usize,
    success: bool,
    outcome: Outcome,
    final_error_mm: f64,
    moves: usize,
    probe_moves: usize,
    limit_violations: usize,
    setup_redraws: u32,
    jacobian_error_first: Option<f64>,
    jacobian_error_last: Option<f64>,
    moves_per_block: Vec<usize>,
}

/// One arm's trials as rows, with their counts summed.
#[derive(Debug, Clone, Default)]
struct ArmTally {
    rows: Vec<Row>,
    law_statuses: BTreeMap<String, usize>,
    estimator_updates: BTreeMap<String, usize>,
    vision: BTreeMap<String, usize>,
    recoveries: BTreeMap<String, usize>,
    unsafe_moves: BTreeMap<String, usize>,
}

/// Trial records folded into what the summary needs as they arrive, so that
/// a sweep need not keep its records: its memory then does not grow with
/// them (about 100 bytes a trial against some 3 KB a record). The summary
/// is the same whatever order the records came in.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    arms: BTreeMap<String, ArmTally>,
}

impl Tally {
    /// Fold in one record.
    pub fn add(&mut self, r: &TrialRecord) {
        let arm = self.arms.entry(r.group.clone()).or_default();
        arm.rows.push(Row {
            trial: r.trial,
            success: r.success,
            outcome: r.outcome.clone(),
            final_error_mm: r.final_error_mm,
            moves: r.moves,
            probe_moves: r.probe_moves,
            limit_violations: r.limit_violations,
            setup_redraws: r.setup_redraws,
            jacobian_error_first: r.jacobian_error.first().copied(),
            jacobian_error_last: r.jacobian_error.last().copied(),
            moves_per_block: r.moves_per_block.clone(),
        });
        for (total, counts) in [
            (&mut arm.law_statuses, &r.law_statuses),
            (&mut arm.estimator_updates, &r.estimator_updates),
            (&mut arm.vision, &r.vision),
            (&mut arm.recoveries, &r.recoveries),
            (&mut arm.unsafe_moves, &r.unsafe_moves),
        ] {
            for (k, v) in counts {
                *total.entry(k.clone()).or_default() += v;
            }
        }
    }

    /// The summary of everything folded in, for `config`.
    pub fn summary(&self, config: &ExperimentConfig) -> Summary {
        let empty = ArmTally::default();
        let arm_tally = |name: &str| -> (&ArmTally, Vec<&Row>) {
            let t = self.arms.get(name).unwrap_or(&empty);
            let mut rows: Vec<&Row> = t.rows.iter().collect();
            rows.sort_by_key(|r| r.trial);
            (t, rows)
        };
        let arms = sweep::arms(config);
        let json = |v: &toml::Value| serde_json::to_value(v).unwrap_or(serde_json::Value::Null);
        let groups = arms
            .iter()
            .map(|arm| {
                let g = arm.group_config();
                let name = arm.name.clone();
                let (t, rs) = arm_tally(&name);
                // Paired within the cell: same conditions, same trials.
                let baseline = arms
                    .iter()
                    .find(|b| b.cell == arm.cell && b.group == 0)
                    .filter(|_| arm.group > 0);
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
                    group: (!arm.conditions.is_empty()).then(|| g.display_name()),
                    conditions: arm
                        .conditions
                        .iter()
                        .map(|(k, v)| (k.clone(), json(v)))
                        .collect(),
                    estimator: g.estimator.kind.clone(),
                    law: g.law.kind.clone(),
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
                    limit_violations: rs.iter().map(|r| r.limit_violations).sum(),
                    law_statuses: t.law_statuses.clone(),
                    estimator_updates: t.estimator_updates.clone(),
                    vision: t.vision.clone(),
                    recoveries: t.recoveries.clone(),
                    unsafe_moves: t.unsafe_moves.clone(),
                    setup_redraws: if rs.is_empty() {
                        0.0
                    } else {
                        rs.iter().map(|r| f64::from(r.setup_redraws)).sum::<f64>() / rs.len() as f64
                    },
                    outcomes,
                    jacobian_error_first: Spread::of(
                        rs.iter().filter_map(|r| r.jacobian_error_first),
                    )
                    .median,
                    jacobian_error_last: Spread::of(
                        rs.iter().filter_map(|r| r.jacobian_error_last),
                    )
                    .median,
                    moves_per_block: rs.iter().any(|r| !r.moves_per_block.is_empty()).then(|| {
                        Spread::of(
                            rs.iter()
                                .flat_map(|r| r.moves_per_block.iter().map(|&m| m as f64)),
                        )
                    }),
                    paired: baseline.map(|b| paired(&b.name, &arm_tally(&b.name).1, &rs)),
                    name,
                }
            })
            .collect();
        Summary {
            experiment: config.experiment.clone(),
            seed: config.seed,
            trials: config.trials,
            sweep: config
                .sweep
                .0
                .iter()
                .map(|(k, values)| (k.clone(), values.iter().map(json).collect()))
                .collect(),
            groups,
        }
    }
}

fn paired(baseline_name: &str, baseline: &[&Row], this: &[&Row]) -> Paired {
    // Both sorted by trial.
    let pairs: Vec<(&Row, &Row)> = this
        .iter()
        .filter_map(|t| {
            baseline
                .binary_search_by_key(&t.trial, |b| b.trial)
                .ok()
                .map(|i| (baseline[i], *t))
        })
        .collect();
    let both: Vec<&(&Row, &Row)> = pairs
        .iter()
        .filter(|(b, t)| b.success && t.success)
        .collect();
    let last = |r: &Row| r.jacobian_error_last.unwrap_or(f64::NAN);
    Paired {
        baseline: baseline_name.to_string(),
        trials: pairs.len(),
        both_succeeded: both.len(),
        only_this_succeeded: pairs
            .iter()
            .filter(|(b, t)| t.success && !b.success)
            .count(),
        only_baseline_succeeded: pairs
            .iter()
            .filter(|(b, t)| b.success && !t.success)
            .count(),
        moves: Difference::of(both.iter().map(|(b, t)| t.moves as f64 - b.moves as f64)),
        final_error_mm: Difference::of(
            both.iter()
                .map(|(b, t)| t.final_error_mm - b.final_error_mm),
        ),
        jacobian_error_last: Difference::of(pairs.iter().map(|(b, t)| last(t) - last(b))),
    }
}

/// Summarise records (any order) for a config.
pub fn summarize(config: &ExperimentConfig, records: &[TrialRecord]) -> Summary {
    let mut tally = Tally::default();
    for r in records {
        tally.add(r);
    }
    tally.summary(config)
}

/// `a 3, b 1`, or `none`.
fn listed(counts: &BTreeMap<String, usize>) -> String {
    if counts.is_empty() {
        return "none".into();
    }
    let items: Vec<String> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
    items.join(", ")
}

/// The summary as a plain-text table.
pub fn table(summary: &Summary) -> String {
    // Sweep arms carry their conditions in the name: widen the column to fit.
    let w = summary
        .groups
        .iter()
        .map(|g| g.name.chars().count())
        .max()
        .unwrap_or(0)
        .max(28);
    let mut out = format!(
        "{} (seed {}, {} trials per group)\n{:<w$} {:>8} {:>9} {:>8} {:>8} {:>7} {:>5} {:>5} {:>7} {:>7}\n",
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
            "{:<w$} {:>7.1}% {:>9.2} {:>8.2} {:>8.2} {:>7.1} {:>5.1} {:>5.0} {:>7.3} {:>7.3}\n",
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
        out.push_str(&format!("{:<28} outcomes: {}\n", "", listed(&g.outcomes)));
        out.push_str(&format!(
            "{:<28} law steps: {}; J updates: {}\n",
            "",
            listed(&g.law_statuses),
            listed(&g.estimator_updates)
        ));
        if !g.recoveries.is_empty() || g.setup_redraws > 0.0 {
            out.push_str(&format!(
                "{:<28} recoveries: {}; set-up redraws {:.2} per trial\n",
                "",
                listed(&g.recoveries),
                g.setup_redraws
            ));
        }
        out.push_str(&format!(
            "{:<28} unsafe moves: {}\n",
            "",
            if g.unsafe_moves.is_empty() {
                "none".to_string()
            } else {
                listed(&g.unsafe_moves)
            }
        ));
        if let Some(m) = &g.moves_per_block {
            out.push_str(&format!(
                "{:<28} moves per block: median {:.1}, p95 {:.1}, max {:.0}\n",
                "", m.median, m.p95, m.max
            ));
        }
        if let Some(p) = &g.paired {
            out.push_str(&format!(
                "{:<28} vs {}: moves {:+.1} (median), final error {:+.2} mm (median), only this / only baseline succeeded {} / {}\n",
                "",
                p.baseline,
                p.moves.median,
                p.final_error_mm.median,
                p.only_this_succeeded,
                p.only_baseline_succeeded
            ));
        }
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
