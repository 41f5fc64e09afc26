//! Experiment configs: TOML in, validated typed config out.
//!
//! Loading happens in three checked steps, so a sweep of thousands of trials
//! fails at load time, never at trial 3,000: the file is parsed (syntax errors
//! name the line), deserialised into typed structs (unknown keys and wrong types
//! name the key and the line), overridden by `--set key=value`, then validated
//! (impossible values name the key, and its line when the file has it).

use crate::registry::{Context, Registry};
use serde::{Deserialize, Serialize};
use uvs_rigs::SimConfig;
use uvs_vision::TriangleTipParams;

/// The paper's first experiment, built into the binary: `uvs run` with no config runs it.
pub const DEFAULT_CONFIG: &str = include_str!("../configs/paper-triangles.toml");
/// The file name shown in messages about the built-in config.
pub const DEFAULT_CONFIG_NAME: &str = "experiments/configs/paper-triangles.toml (built in)";

/// One experiment: what to run, how often, and which estimator/law pairs to compare.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Name written into summary.json.
    pub experiment: String,
    /// Master seed; trial i's randomness derives from (seed, i) alone.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Number of random trials; every group runs the same trials.
    #[serde(default = "default_trials")]
    pub trials: usize,
    /// The task the hand performs.
    #[serde(default)]
    pub task: TaskConfig,
    /// The feature extractor, one instance per camera.
    #[serde(default)]
    pub vision: VisionConfig,
    /// The rig the trials run on.
    #[serde(default)]
    pub rig: RigConfig,
    /// How trials are scored from ground truth (simulated rigs only).
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// The compared estimator/law pairs: one summary group each.
    pub groups: Vec<GroupConfig>,
}

fn default_seed() -> u64 {
    1
}

fn default_trials() -> usize {
    200
}

/// The task: what the hand must do and how it decides its moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TaskConfig {
    /// The paper's first experiment: bring the hand triangle's tip onto the target triangle's tip.
    AlignTriangles(crate::tasks::AlignTrianglesParams),
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self::AlignTriangles(Default::default())
    }
}

/// The feature extractor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum VisionConfig {
    /// Tips of a tip-down (hand) and a tip-up (target) triangle, sub-pixel.
    TriangleTips(TriangleTipParams),
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self::TriangleTips(Default::default())
    }
}

/// The rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RigConfig {
    /// The simulated RTX with rendered cameras.
    Sim(SimConfig),
    /// The UMI RTX over its serial line: a real arm, or the emulator on a pty.
    Rtx(RtxConfig),
}

/// `rig.device` value that means: an emulated arm on a fresh pty per trial.
pub const EMULATOR_DEVICE: &str = "emulator";

/// The serial RTX rig (`rig.kind = "rtx"`); every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtxConfig {
    /// Serial device of the arm (e.g. "/dev/ttyUSB0"), or "emulator": spawn the
    /// in-process emulator on a fresh pty for each trial and drive it through
    /// the OS serial layer like a real arm.
    pub device: String,
    /// The commanded motors, in order (from "zed", "shoulder", "elbow", "yaw").
    pub motors: Vec<String>,
    /// Where the images come from.
    pub cameras: RtxCameras,
    /// The simulated scene, cameras, renderer and arm model behind `sim-render`
    /// and the emulator (its `arm` also gives the real arm's ranges and per-move
    /// bound); `sim.motors` follows `rig.motors`.
    pub sim: SimConfig,
    /// Speed parameter written to every commanded motor at start-up (RTX.md: 30-150 are used).
    pub speed: i16,
    /// Real arm only: define home (counters := 0) at start-up, for an arm that
    /// already stands at its home pose.
    pub define_home: bool,
    /// Timing of the serial line and of moves.
    pub link: RtxLinkConfig,
    /// The emulated arm (device = "emulator").
    pub emulator: RtxEmulatorConfig,
    /// Set (by the `uvs` binary's Ctrl-C handler) to stop the arm: checked
    /// between moves and while a move is waited for. A run-time handle, not a
    /// setting: never read from or written to TOML.
    #[serde(skip)]
    pub interrupt: Interrupt,
}

impl Default for RtxConfig {
    fn default() -> Self {
        let sim = SimConfig::default();
        Self {
            device: EMULATOR_DEVICE.into(),
            motors: sim.motors.clone(),
            cameras: RtxCameras::SimRender,
            sim,
            speed: 100,
            define_home: false,
            link: RtxLinkConfig::default(),
            emulator: RtxEmulatorConfig::default(),
            interrupt: Interrupt::default(),
        }
    }
}

impl RtxConfig {
    /// Whether this drives the emulator rather than a real device.
    pub fn is_emulator(&self) -> bool {
        self.device == EMULATOR_DEVICE
    }
}

/// Where the serial rig's images come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RtxCameras {
    /// The simulator's renderer, posed by the emulator's joints (device = "emulator" only).
    SimRender,
    /// Two folders of PNGs, replayed in name order, one pair per capture.
    ImageSequence {
        /// Folder of the left camera's PNGs.
        left: std::path::PathBuf,
        /// Folder of the right camera's PNGs.
        right: std::path::PathBuf,
    },
    /// Raw 8-bit grey frames from two shell commands' stdout (e.g. ffmpeg).
    Pipe {
        /// Shell command streaming the left camera.
        left: String,
        /// Shell command streaming the right camera.
        right: String,
        /// Frame width, pixels.
        width: u32,
        /// Frame height, pixels.
        height: u32,
    },
}

/// Timing of the serial line and of moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtxLinkConfig {
    /// Least time between frames, ms (RTX.md: drivers leave >= 8-10 ms; at least 8 on a real arm).
    pub pacing_ms: u64,
    /// How long to wait for a reply, ms (RTX.md: ~100 ms).
    pub reply_timeout_ms: u64,
    /// Give up on a move that has not finished after this long, s.
    pub move_timeout_s: f64,
}

impl Default for RtxLinkConfig {
    fn default() -> Self {
        Self {
            pacing_ms: 10,
            reply_timeout_ms: 100,
            move_timeout_s: 30.0,
        }
    }
}

/// The emulated arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtxEmulatorConfig {
    /// Motion speed, counts per second per unit of the speed parameter
    /// (10 with speed 100: 1000 counts/s, a plausible arm; larger for fast tests).
    pub counts_per_sec_per_speed: f64,
}

impl Default for RtxEmulatorConfig {
    fn default() -> Self {
        Self {
            counts_per_sec_per_speed: 10.0,
        }
    }
}

/// A stop request shared between a signal handler and the trials: clones share it.
#[derive(Debug, Clone, Default)]
pub struct Interrupt(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Interrupt {
    /// Ask every trial holding this to stop its arm.
    pub fn trigger(&self) {
        self.0.store(true, std::sync::atomic::Ordering::SeqCst);
    }

    /// Whether a stop was asked for.
    pub fn is_set(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// The shared flag, for a driver.
    pub fn flag(&self) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
        std::sync::Arc::clone(&self.0)
    }
}

impl PartialEq for Interrupt {
    /// A run-time handle is no part of what a config says: any two are equal.
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl Default for RigConfig {
    fn default() -> Self {
        Self::Sim(Default::default())
    }
}

/// Scoring from ground truth; never seen by the controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// A converged trial succeeds if the true 3-D distance is at most this, mm.
    pub success_mm: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self { success_mm: 2.0 }
    }
}

/// One compared estimator/law pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupConfig {
    /// Group name in the summary; default `"<estimator>+<law>"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The Jacobian estimator.
    pub estimator: Component,
    /// The servo law.
    pub law: Component,
}

impl GroupConfig {
    /// The group's name in the summary.
    pub fn display_name(&self) -> String {
        self.name
            .clone()
            .unwrap_or_else(|| format!("{}+{}", self.estimator.kind, self.law.kind))
    }
}

/// A pluggable component (an estimator or a law): its registry `kind` and its
/// parameters, checked against the kind's parameter type at load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Component {
    /// The registry name, e.g. `"broyden"` or `"qp"`.
    pub kind: String,
    /// The kind's parameters; missing ones take the kind's defaults.
    #[serde(flatten)]
    pub params: toml::Table,
}

/// A config that could not be used, with where it went wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {reason}")]
    Read {
        /// The file.
        file: String,
        /// The operating system's reason.
        reason: String,
    },
    /// The TOML is malformed, a key is unknown or a value has the wrong type.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A `--set key=value` override is malformed or does not fit the config.
    #[error("--set {assignment}: {message}")]
    Override {
        /// The override as given.
        assignment: String,
        /// What is wrong.
        message: String,
    },
    /// A value is impossible.
    #[error("{file}{}: key `{key}`: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
    Invalid {
        /// The file.
        file: String,
        /// The line of the key in the file, if the file has it.
        line: Option<usize>,
        /// The dotted key.
        key: String,
        /// Why the value is impossible.
        message: String,
    },
}

/// Load a config from TOML text, apply `--set` overrides, validate against the
/// built-in registry.
pub fn load(text: &str, file: &str, overrides: &[String]) -> Result<ExperimentConfig, ConfigError> {
    load_with(&Registry::builtin(), text, file, overrides)
}

/// Load a config, resolving its estimators and laws in `registry` (every
/// component's parameters come back with their defaults filled in).
pub fn load_with(
    registry: &Registry,
    text: &str,
    file: &str,
    overrides: &[String],
) -> Result<ExperimentConfig, ConfigError> {
    let parse_err = |e: toml::de::Error| ConfigError::Parse {
        file: file.to_string(),
        message: e.to_string().trim_end().to_string(),
    };
    // Typed first: errors from the file carry its lines.
    let mut config: ExperimentConfig = toml::from_str(text).map_err(parse_err)?;
    if !overrides.is_empty() {
        let mut table: toml::Table = text.parse().map_err(parse_err)?;
        for assignment in overrides {
            apply_override(&mut table, assignment)?;
        }
        config = table
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Override {
                assignment: overrides.join(" --set "),
                message: e.to_string().trim_end().to_string(),
            })?;
    }
    config
        .validate(registry)
        .map_err(|(key, message)| ConfigError::Invalid {
            file: file.to_string(),
            line: key_line(text, &key),
            key,
            message,
        })?;
    Ok(config)
}

/// Read and load a config file against the built-in registry.
pub fn load_file(
    path: &std::path::Path,
    overrides: &[String],
) -> Result<ExperimentConfig, ConfigError> {
    load_file_with(&Registry::builtin(), path, overrides)
}

/// Read and load a config file against `registry`.
pub fn load_file_with(
    registry: &Registry,
    path: &std::path::Path,
    overrides: &[String],
) -> Result<ExperimentConfig, ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    load_with(registry, &text, &file, overrides)
}

/// Set `key.path=value` in a TOML table. The value is TOML (`0.5`, `"x"`,
/// `[1, 2]`); a bare word that is not TOML is taken as a string. List entries
/// are addressed by index (`groups.0.law.kind`); missing tables are created.
fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let fail = |message: String| ConfigError::Override {
        assignment: assignment.to_string(),
        message,
    };
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| fail("expected key=value".into()))?;
    let path: Vec<&str> = key.trim().split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(fail(format!("bad key {key:?}")));
    }
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let mut root = toml::Value::Table(std::mem::take(table));
    let result = set_path(&mut root, &path, value);
    if let toml::Value::Table(t) = root {
        *table = t;
    }
    result.map_err(fail)
}

fn set_path(node: &mut toml::Value, path: &[&str], value: toml::Value) -> Result<(), String> {
    let Some((head, rest)) = path.split_first() else {
        *node = value;
        return Ok(());
    };
    let child = match node {
        toml::Value::Table(t) => t
            .entry((*head).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new())),
        toml::Value::Array(a) => {
            let n = a.len();
            let i: usize = head
                .parse()
                .map_err(|_| format!("`{head}` is not a list index"))?;
            a.get_mut(i)
                .ok_or_else(|| format!("the list has {n} entries, no index {i}"))?
        }
        _ => {
            return Err(format!(
                "cannot set `{head}` inside a value that is not a table"
            ));
        }
    };
    set_path(child, rest, value)
}

/// The 1-based line where dotted `key` (list entries by index) is set in `text`,
/// or where its nearest enclosing table is.
pub fn key_line(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table: &DeTable<'_> = doc.get_ref();
    let mut best: Option<usize> = None;
    let mut parts = key.split('.').peekable();
    let mut value: Option<&DeValue<'_>> = None;
    while let Some(part) = parts.next() {
        let entry = match value {
            Some(DeValue::Array(a)) => a
                .get(part.parse::<usize>().ok()?)
                .map(|v| (v.span().start, v.get_ref())),
            Some(DeValue::Table(t)) => {
                table = t;
                table
                    .iter()
                    .find(|(k, _)| k.get_ref() == part)
                    .map(|(k, v)| (k.span().start, v.get_ref()))
            }
            Some(_) => None,
            None => table
                .iter()
                .find(|(k, _)| k.get_ref() == part)
                .map(|(k, v)| (k.span().start, v.get_ref())),
        };
        let Some((offset, v)) = entry else { break };
        best = Some(offset);
        value = Some(v);
        if parts.peek().is_none() {
            break;
        }
    }
    best.map(|offset| text[..offset.min(text.len())].matches('\n').count() + 1)
}

impl ExperimentConfig {
    /// What components of this experiment may need to know.
    pub fn context(&self) -> Context {
        let motors = match &self.rig {
            RigConfig::Sim(sim) => sim.motors.len(),
            RigConfig::Rtx(rtx) => rtx.motors.len(),
        };
        Context {
            features: 3,
            motors,
        }
    }

    /// Check every value before any trial runs, and fill in every component's
    /// defaults; the error names the dotted key.
    pub fn validate(&mut self, registry: &Registry) -> Result<(), (String, String)> {
        if self.trials == 0 {
            return Err(("trials".into(), "must be at least 1".into()));
        }
        if self.groups.is_empty() {
            return Err((
                "groups".into(),
                "needs at least one [[groups]] entry".into(),
            ));
        }
        if !(self.metrics.success_mm.is_finite() && self.metrics.success_mm > 0.0) {
            return Err((
                "metrics.success_mm".into(),
                "must be a positive number".into(),
            ));
        }
        match &mut self.rig {
            RigConfig::Sim(sim) => sim.validate()?,
            RigConfig::Rtx(rtx) => {
                rtx.validate()?;
                // One arm, one place: a real arm runs one trial per `uvs run`.
                if !rtx.is_emulator() && self.trials * self.groups.len() != 1 {
                    return Err((
                        "trials".into(),
                        format!(
                            "a real arm (rig.device = {:?}) runs one trial of one group per run \
                             (a person sets the arm and the target up between runs); got {} \
                             trials x {} groups",
                            rtx.device,
                            self.trials,
                            self.groups.len()
                        ),
                    ));
                }
            }
        }
        match &self.vision {
            VisionConfig::TriangleTips(p) => p
                .validate()
                .map_err(|e| ("vision".to_string(), e.to_string()))?,
        }
        let context = self.context();
        match &self.task {
            TaskConfig::AlignTriangles(p) => p
                .validate(context.motors)
                .map_err(|(k, m)| (format!("task.{k}"), m))?,
        }
        let mut names = std::collections::BTreeSet::new();
        let key = |i: usize, part: &str, k: String| {
            if k.is_empty() {
                format!("groups.{i}.{part}")
            } else {
                format!("groups.{i}.{part}.{k}")
            }
        };
        for (i, group) in self.groups.iter_mut().enumerate() {
            if !names.insert(group.display_name()) {
                return Err((
                    format!("groups.{i}"),
                    format!(
                        "group name {:?} is used twice; give one a `name`",
                        group.display_name()
                    ),
                ));
            }
            let (_, params) = registry
                .estimator(&group.estimator, context)
                .map_err(|(k, m)| (key(i, "estimator", k), m))?;
            group.estimator.params = params;
            let (_, params) = registry
                .law(&group.law, context)
                .map_err(|(k, m)| (key(i, "law", k), m))?;
            group.law.params = params;
        }
        Ok(())
    }
}

impl RtxConfig {
    /// Check the serial rig's values, and make `sim.motors` follow `motors`;
    /// each message names the key.
    pub fn validate(&mut self) -> Result<(), (String, String)> {
        let bad = |key: &str, why: String| Err((key.to_string(), why));
        if self.device.trim().is_empty() {
            return bad(
                "rig.device",
                format!(
                    "needs a serial device path (e.g. \"/dev/ttyUSB0\") or {EMULATOR_DEVICE:?}"
                ),
            );
        }
        let default_motors = SimConfig::default().motors;
        if self.sim.motors != self.motors && self.sim.motors != default_motors {
            return bad(
                "rig.sim.motors",
                "the motors are set by rig.motors; leave rig.sim.motors out".into(),
            );
        }
        self.sim.motors.clone_from(&self.motors);
        // The sim's keys are relative to its own table: here it sits under rig.sim.
        self.sim.validate().map_err(|(key, why)| {
            let key = match key.strip_prefix("rig.") {
                Some("motors") => key,
                Some(rest) => format!("rig.sim.{rest}"),
                None => key,
            };
            (key, why)
        })?;
        match &self.cameras {
            RtxCameras::SimRender if !self.is_emulator() => {
                return bad(
                    "rig.cameras",
                    format!(
                        "sim-render renders the simulator's scene, which only the emulator \
                         moves: it needs rig.device = {EMULATOR_DEVICE:?}, not {:?}; give a real \
                         arm image-sequence or pipe cameras",
                        self.device
                    ),
                );
            }
            RtxCameras::SimRender => {}
            RtxCameras::ImageSequence { left, right } => {
                for (key, dir) in [("rig.cameras.left", left), ("rig.cameras.right", right)] {
                    if !dir.is_dir() {
                        return bad(key, format!("{} is not a folder", dir.display()));
                    }
                }
            }
            RtxCameras::Pipe {
                left,
                right,
                width,
                height,
            } => {
                for (key, cmd) in [("rig.cameras.left", left), ("rig.cameras.right", right)] {
                    if cmd.trim().is_empty() {
                        return bad(key, "needs a shell command".into());
                    }
                }
                if *width == 0 || *height == 0 {
                    return bad(
                        "rig.cameras.width",
                        format!("frame {width}x{height} is empty"),
                    );
                }
            }
        }
        if !(1..=1000).contains(&self.speed) {
            return bad(
                "rig.speed",
                format!("must be in 1..=1000, got {}", self.speed),
            );
        }
        if self.is_emulator() && self.define_home {
            return bad(
                "rig.define_home",
                "the emulator's counters already read the simulator's counts; only a real arm \
                 may define home"
                    .into(),
            );
        }
        let l = &self.link;
        if !self.is_emulator() && l.pacing_ms < 8 {
            return bad(
                "rig.link.pacing_ms",
                format!(
                    "a real arm needs at least 8 ms between frames (RTX.md), got {}",
                    l.pacing_ms
                ),
            );
        }
        if l.reply_timeout_ms == 0 {
            return bad("rig.link.reply_timeout_ms", "must be at least 1".into());
        }
        if !(l.move_timeout_s.is_finite() && l.move_timeout_s > 0.0) {
            return bad(
                "rig.link.move_timeout_s",
                format!("must be a positive number, got {}", l.move_timeout_s),
            );
        }
        let v = self.emulator.counts_per_sec_per_speed;
        if !(v.is_finite() && v > 0.0) {
            return bad(
                "rig.emulator.counts_per_sec_per_speed",
                format!("must be a positive number, got {v}"),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_config_loads() {
        let c = load(DEFAULT_CONFIG, "default", &[]).expect("built-in config is valid");
        assert_eq!(c.experiment, "paper-triangles");
        assert_eq!(c.groups[0].display_name(), "three-probe+decoupled");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key_and_line() {
        let text = "experiment = \"x\"\ntrials = 3\n\n[[groups]]\nestimator = { kind = \"three-probe\" }\nlaw = { kind = \"decoupled\", descend_fracton = 0.5 }\n";
        let e = load(text, "f.toml", &[]).expect_err("typo");
        let msg = e.to_string();
        assert!(
            msg.contains("descend_fracton") && msg.contains("f.toml:6"),
            "{msg}"
        );
        let text = "experiment = \"x\"\ntrials = \"many\"\n[[groups]]\nestimator = { kind = \"three-probe\" }\nlaw = { kind = \"decoupled\" }\n";
        let msg = load(text, "f.toml", &[])
            .expect_err("wrong type")
            .to_string();
        assert!(msg.contains("line 2") && msg.contains("trials"), "{msg}");
    }

    #[test]
    fn impossible_values_name_the_key_and_line() {
        let text = "experiment = \"x\"\n[[groups]]\nestimator = { kind = \"three-probe\" }\n\n[groups.law]\nkind = \"decoupled\"\ndescend_fraction = 1.5\n";
        let msg = load(text, "f.toml", &[])
            .expect_err("impossible")
            .to_string();
        assert!(
            msg.contains("f.toml:7") && msg.contains("groups.0.law.descend_fraction"),
            "{msg}"
        );
    }

    #[test]
    fn overrides_set_nested_values_and_are_checked() {
        let c = load(
            DEFAULT_CONFIG,
            "d",
            &[
                "trials=7".into(),
                "rig.render.noise_sigma=3.5".into(),
                "groups.0.law.descend_fraction=0.25".into(),
            ],
        )
        .expect("valid overrides");
        assert_eq!(c.trials, 7);
        let RigConfig::Sim(sim) = &c.rig else {
            panic!("the built-in config is a sim rig")
        };
        assert_eq!(sim.render.noise_sigma, 3.5);
        assert_eq!(
            c.groups[0].law.params["descend_fraction"].as_float(),
            Some(0.25)
        );
        let e = load(DEFAULT_CONFIG, "d", &["rig.render.nois=1".into()]).expect_err("unknown key");
        assert!(e.to_string().contains("nois"), "{e}");
        let e = load(DEFAULT_CONFIG, "d", &["trials".into()]).expect_err("no value");
        assert!(matches!(e, ConfigError::Override { .. }));
    }

    const RTX: &str = "experiment = \"x\"\ntrials = 1\n[rig]\nkind = \"rtx\"\ndevice = \"/dev/ttyUSB0\"\ncameras = { kind = \"pipe\", left = \"cat l\", right = \"cat r\", width = 64, height = 48 }\n[[groups]]\nestimator = { kind = \"three-probe\" }\nlaw = { kind = \"decoupled\" }\n";

    #[test]
    fn a_real_arm_config_loads_with_defaults_and_follows_its_motors() {
        let c = load(
            RTX,
            "r.toml",
            &["rig.motors=[\"zed\", \"shoulder\", \"elbow\"]".into()],
        )
        .expect("valid real-arm config");
        let RigConfig::Rtx(rtx) = &c.rig else {
            panic!("rtx rig")
        };
        assert!(!rtx.is_emulator());
        assert_eq!(rtx.sim.motors, rtx.motors, "sim.motors follows rig.motors");
        assert_eq!(rtx.link.pacing_ms, 10);
        assert_eq!(c.context().motors, 3);
    }

    #[test]
    fn real_arm_values_a_trial_cannot_run_with_name_the_key() {
        for (set, key) in [
            ("trials=2", "trials"),
            ("rig.link.pacing_ms=2", "rig.link.pacing_ms"),
            ("rig.speed=0", "rig.speed"),
            ("rig.cameras.width=0", "rig.cameras.width"),
            ("rig.sim.motors=[\"zed\"]", "rig.sim.motors"),
            ("rig.sim.cameras.pixel_um=-1", "rig.sim.cameras.pixel_um"),
            (
                "rig.cameras={ kind = \"image-sequence\", left = \"/nonexistent/l\", right = \"/tmp\" }",
                "rig.cameras.left",
            ),
            ("rig.device=\"emulator\"", "rig.emulator"),
        ] {
            let over: Vec<String> = if key == "rig.emulator" {
                vec![set.into(), "rig.emulator.counts_per_sec_per_speed=0".into()]
            } else {
                vec![set.into()]
            };
            match load(RTX, "r.toml", &over) {
                Err(ConfigError::Invalid { key: k, .. }) => {
                    assert!(k.starts_with(key), "{set}: key {k}, expected {key}")
                }
                other => panic!("{set}: {other:?}"),
            }
        }
    }
}
