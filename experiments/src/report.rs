//! `uvs report DIR`: figures and a Markdown report from a finished run folder.
//!
//! Reads the folder's `summary.json` (the table), `trials.jsonl` (the
//! per-trial curves and final errors) and `config.toml` (the success
//! threshold, and the config itself for the appendix), and writes, next to
//! them or into another folder:
//!
//! - `error-vs-move.{svg,png}`: the true 3-D error against move number
//!   (index 0 = the start, then after every move, probes included), per group:
//!   the median over trials as a line, the 25-75 % band darker, the 10-90 %
//!   band lighter. A trial that has ended keeps its final error for the moves
//!   after its end, so every point is over all of a group's trials and the
//!   curve ends at the group's final-error median; the x axis ends where 95 %
//!   of the trials had ended. Log y axis when the bands span two decades or
//!   more. A sweep gets one panel per condition cell, one line per arm.
//! - `final-error-hist.{svg,png}`: histograms of the final error on shared
//!   bins and axes (log-spaced bins when the errors span more than a decade),
//!   the success threshold `metrics.success_mm` marked: one panel per group,
//!   or with a sweep one panel per cell with its arms overlaid (outlines).
//! - `success-vs-<key>.{svg,png}` for each swept condition key: the success rate
//!   against the key's values, one line per arm (estimator/law pair), **pooled
//!   over the other swept keys** (all trials of all cells with that value: with
//!   equal trials per cell, the mean of the cells' rates), with 95 % Wilson
//!   intervals. The per-cell rates are in the report's table.
//! - `report.md`: the tables and the figures (PNG embedded, SVG linked, all by
//!   relative links), ready to paste.
//!
//! The output depends on the folder's contents alone: the same folder gives
//! the same bytes.

mod plot;

use crate::config::ExperimentConfig;
use crate::summary::quantile;
use crate::trial::TrialRecord;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Why a report could not be made; every case names the file (and the line).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file of the run folder could not be read.
    #[error("{file}: cannot read: {reason}")]
    Read {
        /// The file.
        file: String,
        /// The operating system's reason, and a hint.
        reason: String,
    },
    /// A file is not what `uvs run` writes.
    #[error("{file}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// The files disagree with each other.
    #[error("{file}: {message}")]
    Inconsistent {
        /// The file.
        file: String,
        /// What disagrees.
        message: String,
    },
    /// An output file could not be written.
    #[error("{file}: cannot write: {reason}")]
    Write {
        /// The file.
        file: String,
        /// The operating system's reason.
        reason: String,
    },
    /// Plotting failed.
    #[error("drawing {file}: {message}")]
    Plot {
        /// The figure's file.
        file: String,
        /// What the plotting library said.
        message: String,
    },
}

/// A quantity's median, 95th percentile and maximum, as summary.json has it
/// (JSON null, for a quantity with no value, reads as NaN).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct SpreadView {
    /// The median.
    #[serde(deserialize_with = "null_as_nan")]
    pub median: f64,
    /// The 95th percentile.
    #[serde(deserialize_with = "null_as_nan")]
    pub p95: f64,
    /// The largest value.
    #[serde(deserialize_with = "null_as_nan")]
    pub max: f64,
}

/// A distribution of per-trial differences, as summary.json has it.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct DifferenceView {
    /// Median difference.
    #[serde(deserialize_with = "null_as_nan")]
    pub median: f64,
    /// 5th percentile.
    #[serde(deserialize_with = "null_as_nan")]
    pub p05: f64,
    /// 95th percentile.
    #[serde(deserialize_with = "null_as_nan")]
    pub p95: f64,
}

/// A group against its baseline on the same trials, as summary.json has it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PairedView {
    /// The baseline group's name.
    pub baseline: String,
    /// Trials both groups ran.
    pub trials: usize,
    /// Trials only this group succeeded in.
    pub only_this_succeeded: usize,
    /// Trials only the baseline succeeded in.
    pub only_baseline_succeeded: usize,
    /// Moves, this minus baseline, over trials both succeeded in.
    pub moves: DifferenceView,
    /// Final error (mm), this minus baseline, over trials both succeeded in.
    pub final_error_mm: DifferenceView,
}

/// One group of summary.json, the fields the report uses (others are ignored).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct GroupView {
    /// The group's name.
    pub name: String,
    /// With a sweep: the `[[groups]]` entry's own name.
    #[serde(default)]
    pub group: Option<String>,
    /// The estimator's kind.
    pub estimator: String,
    /// The law's kind.
    pub law: String,
    /// Trials run.
    pub trials: usize,
    /// Trials that succeeded.
    pub succeeded: usize,
    /// succeeded / trials.
    pub success_rate: f64,
    /// Final true 3-D error, mm.
    pub final_error_mm: SpreadView,
    /// Image-guided moves.
    pub moves: SpreadView,
    /// Probe moves (median).
    #[serde(deserialize_with = "null_as_nan")]
    pub probe_moves: f64,
    /// How many trials ended each way.
    pub outcomes: BTreeMap<String, usize>,
    /// Trials that ended in a collision.
    pub collisions: usize,
    /// Law steps by status (absent in runs older than the field: empty).
    #[serde(default)]
    pub law_statuses: BTreeMap<String, usize>,
    /// Observed moves by the estimator's update kind.
    #[serde(default)]
    pub estimator_updates: BTreeMap<String, usize>,
    /// Images by what the extractors made of them.
    #[serde(default)]
    pub vision: BTreeMap<String, usize>,
    /// Relative J error at the first image-guided move (median).
    #[serde(deserialize_with = "null_as_nan")]
    pub jacobian_error_first: f64,
    /// Relative J error at the last image-guided move (median).
    #[serde(deserialize_with = "null_as_nan")]
    pub jacobian_error_last: f64,
    /// The swept condition values of the group's cell (dotted config key ->
    /// value); empty when nothing was swept.
    #[serde(default)]
    pub conditions: BTreeMap<String, serde_json::Value>,
    /// Against the first group (of the same cell); absent for that group.
    #[serde(default)]
    pub paired: Option<PairedView>,
}

/// summary.json, the fields the report uses.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SummaryView {
    /// The experiment's name.
    pub experiment: String,
    /// The master seed.
    pub seed: u64,
    /// Trials per group.
    pub trials: usize,
    /// The groups, in config order.
    pub groups: Vec<GroupView>,
}

fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A finished run folder, read and cross-checked.
#[derive(Debug, Clone)]
pub struct RunData {
    /// summary.json.
    pub summary: SummaryView,
    /// trials.jsonl, grouped by summary group (same order), each by trial.
    pub records: Vec<Vec<TrialRecord>>,
    /// config.toml.
    pub config: ExperimentConfig,
    /// config.toml as written.
    pub config_text: String,
}

fn read(path: &Path) -> Result<String, ReportError> {
    std::fs::read_to_string(path).map_err(|e| ReportError::Read {
        file: path.display().to_string(),
        reason: if e.kind() == std::io::ErrorKind::NotFound {
            format!(
                "{e}; `uvs report` needs the folder of a finished `uvs run` (summary.json, trials.jsonl, config.toml)"
            )
        } else {
            e.to_string()
        },
    })
}

/// Line and column (1-based) of byte `offset` in `text`.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

/// Read and check a run folder.
pub fn load(dir: &Path) -> Result<RunData, ReportError> {
    let summary_path = dir.join("summary.json");
    let text = read(&summary_path)?;
    let summary: SummaryView = serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        file: summary_path.display().to_string(),
        line: e.line(),
        column: e.column(),
        message: format!("not a uvs summary: {e}"),
    })?;

    let config_path = dir.join("config.toml");
    let config_text = read(&config_path)?;
    let config: ExperimentConfig = toml::from_str(&config_text).map_err(|e| {
        let (line, column) = e.span().map_or((1, 1), |s| line_col(&config_text, s.start));
        ReportError::Parse {
            file: config_path.display().to_string(),
            line,
            column,
            message: format!("not a uvs config: {}", e.message()),
        }
    })?;

    let trials_path = dir.join("trials.jsonl");
    let trials_file = trials_path.display().to_string();
    let text = read(&trials_path)?;
    let index: BTreeMap<&str, usize> = summary
        .groups
        .iter()
        .enumerate()
        .map(|(i, g)| (g.name.as_str(), i))
        .collect();
    let mut records: Vec<Vec<TrialRecord>> = vec![Vec::new(); summary.groups.len()];
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let record: TrialRecord = serde_json::from_str(line).map_err(|e| ReportError::Parse {
            file: trials_file.clone(),
            line: i + 1,
            column: e.column(),
            message: format!("not a trial record: {e}"),
        })?;
        let Some(&g) = index.get(record.group.as_str()) else {
            return Err(ReportError::Parse {
                file: trials_file.clone(),
                line: i + 1,
                column: 1,
                message: format!("group {:?} is not in summary.json", record.group),
            });
        };
        records[g].push(record);
    }
    for (g, rs) in summary.groups.iter().zip(&mut records) {
        rs.sort_by_key(|r| r.trial);
        if rs.len() != g.trials {
            return Err(ReportError::Inconsistent {
                file: trials_file.clone(),
                message: format!(
                    "holds {} trials of group {:?}, summary.json says {}; is the run unfinished (`uvs run --resume`)?",
                    rs.len(),
                    g.name,
                    g.trials
                ),
            });
        }
    }
    Ok(RunData {
        summary,
        records,
        config,
        config_text,
    })
}

/// What a report wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// The Markdown report.
    pub markdown: PathBuf,
    /// The figures, SVG and PNG of each, in the order the report shows them.
    pub figures: Vec<PathBuf>,
}

/// Read the run folder `dir` and write the figures and report.md into `out`
/// (default: `dir`).
pub fn run(dir: &Path, out: Option<&Path>) -> Result<Report, ReportError> {
    let data = load(dir)?;
    write(&data, out.unwrap_or(dir))
}

/// Where a group sits in a sweep: its arm (the estimator/law pair, named
/// without the condition suffix) and its cell (the condition values).
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    /// Arm names, in order of first appearance.
    pub arms: Vec<String>,
    /// Cells (condition values), in order of first appearance.
    pub cells: Vec<BTreeMap<String, serde_json::Value>>,
    /// Per group: (arm, cell).
    pub place: Vec<(usize, usize)>,
    /// Swept keys, sorted.
    pub keys: Vec<String>,
}

/// The arm's name: the `[[groups]]` entry's name that summary.json gives a
/// swept group, else the group name without the ` [key=value, ...]` suffix a
/// sweep adds (a group without conditions is its own arm).
fn arm_name(g: &GroupView) -> String {
    if let Some(name) = &g.group {
        return name.clone();
    }
    if !g.conditions.is_empty()
        && g.name.ends_with(']')
        && let Some(i) = g.name.rfind(" [")
    {
        return g.name[..i].to_string();
    }
    g.name.clone()
}

impl Layout {
    pub(crate) fn of(summary: &SummaryView) -> Self {
        let mut arms: Vec<String> = Vec::new();
        let mut cells: Vec<BTreeMap<String, serde_json::Value>> = Vec::new();
        let mut place = Vec::new();
        let mut keys: Vec<String> = Vec::new();
        for g in &summary.groups {
            let arm = arm_name(g);
            let a = arms.iter().position(|x| *x == arm).unwrap_or_else(|| {
                arms.push(arm);
                arms.len() - 1
            });
            let c = cells
                .iter()
                .position(|x| *x == g.conditions)
                .unwrap_or_else(|| {
                    cells.push(g.conditions.clone());
                    cells.len() - 1
                });
            for k in g.conditions.keys() {
                if !keys.contains(k) {
                    keys.push(k.clone());
                }
            }
            place.push((a, c));
        }
        keys.sort();
        Self {
            arms,
            cells,
            place,
            keys,
        }
    }

    /// A cell's label: `key=value, ...` with keys shortened to their last
    /// dotted part when that is unambiguous.
    pub(crate) fn cell_label(&self, cell: usize) -> String {
        let c = &self.cells[cell];
        if c.is_empty() {
            return "all trials".into();
        }
        c.iter()
            .map(|(k, v)| format!("{}={}", self.short_key(k), value_label(v)))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The last dotted part of `key`, if no other swept key ends the same way.
    pub(crate) fn short_key<'a>(&self, key: &'a str) -> &'a str {
        let last = key.rsplit('.').next().unwrap_or(key);
        let clashes = self
            .keys
            .iter()
            .filter(|k| k.rsplit('.').next() == Some(last))
            .count();
        if clashes > 1 { key } else { last }
    }
}

/// A condition value as text: strings bare, numbers and others as JSON.
pub(crate) fn value_label(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The success rate of one arm at one value of a swept key, pooled over the
/// other keys' values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rate {
    pub succeeded: usize,
    pub trials: usize,
}

impl Rate {
    pub(crate) fn rate(self) -> f64 {
        if self.trials == 0 {
            f64::NAN
        } else {
            self.succeeded as f64 / self.trials as f64
        }
    }

    /// The 95 % Wilson score interval of the rate.
    pub(crate) fn wilson(self) -> (f64, f64) {
        if self.trials == 0 {
            return (f64::NAN, f64::NAN);
        }
        let (n, p, z) = (self.trials as f64, self.rate(), 1.959_964);
        let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
        let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
        ((centre - half).max(0.0), (centre + half).min(1.0))
    }
}

/// One swept key: its values (numeric ascending, or in order of appearance)
/// and, per arm, the pooled rate at each value.
#[derive(Debug, Clone)]
pub(crate) struct KeySweep {
    pub key: String,
    pub values: Vec<serde_json::Value>,
    /// rates[arm][value]
    pub rates: Vec<Vec<Rate>>,
}

pub(crate) fn key_sweep(summary: &SummaryView, layout: &Layout, key: &str) -> KeySweep {
    let mut values: Vec<serde_json::Value> = Vec::new();
    for g in &summary.groups {
        if let Some(v) = g.conditions.get(key)
            && !values.contains(v)
        {
            values.push(v.clone());
        }
    }
    if values.iter().all(|v| v.as_f64().is_some()) {
        values.sort_by(|a, b| {
            a.as_f64()
                .unwrap_or(f64::NAN)
                .total_cmp(&b.as_f64().unwrap_or(f64::NAN))
        });
    }
    let mut rates = vec![
        vec![
            Rate {
                succeeded: 0,
                trials: 0
            };
            values.len()
        ];
        layout.arms.len()
    ];
    for (g, &(arm, _)) in summary.groups.iter().zip(&layout.place) {
        if let Some(v) = g.conditions.get(key)
            && let Some(i) = values.iter().position(|x| x == v)
        {
            rates[arm][i].succeeded += g.succeeded;
            rates[arm][i].trials += g.trials;
        }
    }
    KeySweep {
        key: key.to_string(),
        values,
        rates,
    }
}

/// A file name part from a config key: letters, digits, `.`, `-`, `_` kept.
fn file_part(key: &str) -> String {
    key.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Write the figures and report.md for `data` into `out` (created if needed).
pub fn write(data: &RunData, out: &Path) -> Result<Report, ReportError> {
    std::fs::create_dir_all(out).map_err(|e| ReportError::Write {
        file: out.display().to_string(),
        reason: e.to_string(),
    })?;
    let layout = Layout::of(&data.summary);
    let success_mm = data.config.metrics.success_mm;
    let mut figures = Vec::new();

    let curves = plot::ErrorFigure::new(data, &layout);
    figures.extend(plot::save(&curves, out, "error-vs-move")?);
    let hist = plot::HistFigure::new(data, &layout, success_mm);
    figures.extend(plot::save(&hist, out, "final-error-hist")?);
    let mut sweeps = Vec::new();
    for key in &layout.keys {
        let sweep = key_sweep(&data.summary, &layout, key);
        let stem = format!("success-vs-{}", file_part(key));
        figures.extend(plot::save(
            &plot::SuccessFigure {
                sweep: &sweep,
                layout: &layout,
            },
            out,
            &stem,
        )?);
        sweeps.push((stem, sweep));
    }

    let md = markdown(data, &layout, &curves, &sweeps);
    let path = out.join("report.md");
    std::fs::write(&path, md).map_err(|e| ReportError::Write {
        file: path.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(Report {
        markdown: path,
        figures,
    })
}

/// A number with `decimals` decimals, or a dash for NaN.
fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "–".into()
    }
}

/// A number with a sign, or a dash for NaN.
fn signed(v: f64, decimals: usize) -> String {
    if v.is_finite() && (v * 10f64.powi(decimals as i32)).round() == 0.0 {
        format!("{:.decimals$}", 0.0)
    } else if v.is_finite() {
        format!("{v:+.decimals$}")
    } else {
        "–".into()
    }
}

/// Markdown table cell text: `|` escaped, newlines flattened.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// A table of counts by kind, one row per group (nothing when no group has any).
fn counts_table(
    w: &mut String,
    title: &str,
    about: &str,
    s: &SummaryView,
    counts: impl Fn(&GroupView) -> &BTreeMap<String, usize>,
) {
    let mut kinds: Vec<&String> = s.groups.iter().flat_map(|g| counts(g).keys()).collect();
    kinds.sort();
    kinds.dedup();
    if kinds.is_empty() {
        return;
    }
    let _ = writeln!(w, "### {title}\n");
    if !about.is_empty() {
        let _ = writeln!(w, "{about}\n");
    }
    let header: Vec<String> = kinds.iter().map(|k| cell(k)).collect();
    let _ = writeln!(w, "| group | {} |", header.join(" | "));
    let _ = writeln!(w, "|---|{}", "---:|".repeat(kinds.len()));
    for g in &s.groups {
        let row: Vec<String> = kinds
            .iter()
            .map(|k| counts(g).get(*k).copied().unwrap_or(0).to_string())
            .collect();
        let _ = writeln!(w, "| {} | {} |", cell(&g.name), row.join(" | "));
    }
    let _ = writeln!(w);
}

fn markdown(
    data: &RunData,
    layout: &Layout,
    curves: &plot::ErrorFigure,
    sweeps: &[(String, KeySweep)],
) -> String {
    let s = &data.summary;
    let success_mm = data.config.metrics.success_mm;
    let mut md = String::new();
    let w = &mut md;
    // Writing to a String cannot fail.
    let _ = writeln!(w, "# {}\n", cell(&s.experiment));
    let _ = writeln!(
        w,
        "Experiment `{}`, master seed {}, {} trials per group, {} groups. A trial \
         succeeds when it converges with the hand within {} mm of the target \
         (true 3-D distance, `metrics.success_mm`). Every group runs the same \
         trials (same scenes, cameras and noise).\n",
        s.experiment,
        s.seed,
        s.trials,
        s.groups.len(),
        num(success_mm, 2)
            .trim_end_matches('0')
            .trim_end_matches('.')
    );
    if !layout.keys.is_empty() {
        let _ = writeln!(
            w,
            "Swept conditions: {} ({} cells x {} estimator/law pairs).\n",
            layout
                .keys
                .iter()
                .map(|k| format!("`{k}`"))
                .collect::<Vec<_>>()
                .join(", "),
            layout.cells.len(),
            layout.arms.len()
        );
    }

    let _ = writeln!(w, "## Results\n");
    let _ = writeln!(
        w,
        "| group | success | moves median | moves p95 | final error median (mm) | final error p95 (mm) | final error max (mm) | probe moves | J error first | J error last | collisions |"
    );
    let _ = writeln!(w, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for g in &s.groups {
        let _ = writeln!(
            w,
            "| {} | {:.1} % ({}/{}) | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            cell(&g.name),
            100.0 * g.success_rate,
            g.succeeded,
            g.trials,
            num(g.moves.median, 1),
            num(g.moves.p95, 1),
            num(g.final_error_mm.median, 2),
            num(g.final_error_mm.p95, 2),
            num(g.final_error_mm.max, 2),
            num(g.probe_moves, 0),
            num(g.jacobian_error_first, 3),
            num(g.jacobian_error_last, 3),
            g.collisions
        );
    }
    let _ = writeln!(
        w,
        "\nMoves are image-guided moves after the probes; J error is the median \
         relative error ||Ĵ − J||_F / ||J||_F of the estimate used at the first \
         and at the last image-guided move, against the true local Jacobian.\n"
    );

    counts_table(w, "Outcomes", "", s, |g| &g.outcomes);
    counts_table(
        w,
        "Law step statuses",
        "Each law step as its law reported it: `optimal` (its own step), \
         `clamped` (shrunk into the step bounds), `relaxed` (the QP dropped \
         constraints to find a step), `fallback` (the QP's solver failed; \
         its fallback step).",
        s,
        |g| &g.law_statuses,
    );
    counts_table(
        w,
        "Estimator updates",
        "What the estimator did with each observed move.",
        s,
        |g| &g.estimator_updates,
    );
    counts_table(
        w,
        "Vision",
        "Each image the extractors read: found (and how it was searched), or why not.",
        s,
        |g| &g.vision,
    );

    if s.groups.iter().any(|g| g.paired.is_some()) {
        let _ = writeln!(w, "### Against the baseline, trial by trial\n");
        let _ = writeln!(
            w,
            "| group | baseline | trials | only this succeeded | only baseline succeeded | moves difference median [5 %, 95 %] | final error difference median (mm) [5 %, 95 %] |"
        );
        let _ = writeln!(w, "|---|---|---:|---:|---:|---:|---:|");
        for g in &s.groups {
            if let Some(p) = &g.paired {
                let _ = writeln!(
                    w,
                    "| {} | {} | {} | {} | {} | {} [{}, {}] | {} [{}, {}] |",
                    cell(&g.name),
                    cell(&p.baseline),
                    p.trials,
                    p.only_this_succeeded,
                    p.only_baseline_succeeded,
                    signed(p.moves.median, 1),
                    signed(p.moves.p05, 1),
                    signed(p.moves.p95, 1),
                    signed(p.final_error_mm.median, 2),
                    signed(p.final_error_mm.p05, 2),
                    signed(p.final_error_mm.p95, 2),
                );
            }
        }
        let _ = writeln!(
            w,
            "\nDifferences are this group minus the baseline on the same trial, over \
             the trials both succeeded in.\n"
        );
    }

    let _ = writeln!(w, "## Error against move number\n");
    let _ = writeln!(
        w,
        "![True 3-D error against move number](error-vs-move.png)\n\n\
         True 3-D distance between hand and target against move number (0 = \
         start, then after every move; the first {} are probes{}). Line: median \
         over a group's trials; dark band: 25–75 %; light band: 10–90 %. A trial \
         that has ended keeps its final error, so every point is over all \
         trials; the axis ends at move {}, by which 95 % of the trials had \
         ended.{} [SVG](error-vs-move.svg)\n",
        num(curves.probes, 0),
        if curves.probes_vary {
            " (median; it varies by trial)"
        } else {
            ""
        },
        curves.x_max,
        if curves.log_y { " Log scale." } else { "" }
    );
    if curves.without_truth > 0 {
        let _ = writeln!(
            w,
            "{} trials have no ground truth (no 3-D error) and are not in the figure.\n",
            curves.without_truth
        );
    }

    let _ = writeln!(w, "## Final error\n");
    let _ = writeln!(
        w,
        "![Histograms of the final error](final-error-hist.png)\n\n\
         Final true 3-D error per group; dashed line: the success threshold, {} \
         mm. Shared axes. [SVG](final-error-hist.svg)\n",
        num(success_mm, 2)
            .trim_end_matches('0')
            .trim_end_matches('.')
    );

    let _ = writeln!(w, "## Success against swept conditions\n");
    if sweeps.is_empty() {
        let _ = writeln!(
            w,
            "No conditions were swept (the config has no `[sweep]`), so there is no \
             success-rate plot.\n"
        );
    } else {
        for (stem, sweep) in sweeps {
            let _ = writeln!(
                w,
                "![Success rate against {k}]({stem}.png)\n\n\
                 Success rate against `{k}`, one line per estimator/law pair, \
                 pooled over the other swept conditions; whiskers: 95 % Wilson \
                 intervals. [SVG]({stem}.svg)\n",
                k = sweep.key
            );
        }
        let _ = writeln!(w, "### Success rate by cell\n");
        let _ = writeln!(
            w,
            "| {} | {} |",
            layout
                .keys
                .iter()
                .map(|k| format!("`{}`", cell(k)))
                .collect::<Vec<_>>()
                .join(" | "),
            layout
                .arms
                .iter()
                .map(|a| cell(a))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        let _ = writeln!(
            w,
            "|{}{}",
            "---|".repeat(layout.keys.len()),
            "---:|".repeat(layout.arms.len())
        );
        for (c, values) in layout.cells.iter().enumerate() {
            let keys: Vec<String> = layout
                .keys
                .iter()
                .map(|k| values.get(k).map_or("–".into(), |v| cell(&value_label(v))))
                .collect();
            let rates: Vec<String> = (0..layout.arms.len())
                .map(|a| {
                    s.groups
                        .iter()
                        .zip(&layout.place)
                        .find(|(_, p)| **p == (a, c))
                        .map_or("–".into(), |(g, _)| {
                            format!("{:.1} %", 100.0 * g.success_rate)
                        })
                })
                .collect();
            let _ = writeln!(w, "| {} | {} |", keys.join(" | "), rates.join(" | "));
        }
        let _ = writeln!(w);
    }

    let _ = writeln!(w, "## Config\n");
    let _ = writeln!(
        w,
        "<details><summary>config.toml (the resolved config of the run)</summary>\n\n```toml\n{}\n```\n\n</details>",
        data.config_text.trim_end()
    );
    md
}

/// Quantile `q` of `values` (NaNs left out), NaN if none.
pub(crate) fn quantile_of(values: &mut Vec<f64>, q: f64) -> f64 {
    values.retain(|v| !v.is_nan());
    values.sort_by(f64::total_cmp);
    quantile(values, q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_brackets_the_rate() {
        let r = Rate {
            succeeded: 8,
            trials: 10,
        };
        let (lo, hi) = r.wilson();
        assert!(lo < 0.8 && 0.8 < hi, "{lo} {hi}");
        assert!((lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3);
        let (lo, hi) = Rate {
            succeeded: 0,
            trials: 5,
        }
        .wilson();
        assert!(lo.abs() < 1e-12, "{lo}");
        assert!((hi - 0.4345).abs() < 1e-3, "{hi}");
    }

    #[test]
    fn arms_drop_the_condition_suffix() {
        let mut g: GroupView = serde_json::from_str(
            r#"{"name":"broyden+decoupled [rig.render.noise_sigma=0.5]","estimator":"broyden",
               "law":"decoupled","trials":1,"succeeded":1,"success_rate":1.0,
               "final_error_mm":{"median":1.0,"p95":1.0,"max":null},
               "moves":{"median":1.0,"p95":1.0,"max":1.0},"probe_moves":3.0,
               "outcomes":{},"collisions":0,"jacobian_error_first":null,
               "jacobian_error_last":0.1,"conditions":{"rig.render.noise_sigma":0.5}}"#,
        )
        .expect("a group");
        assert!(g.final_error_mm.max.is_nan());
        assert_eq!(arm_name(&g), "broyden+decoupled");
        g.conditions.clear();
        assert_eq!(arm_name(&g), g.name);
    }

    #[test]
    fn line_and_column_of_an_offset() {
        assert_eq!(line_col("ab\ncd\ne", 4), (2, 2));
        assert_eq!(line_col("ab", 0), (1, 1));
    }
}
