//! Experiment configs: TOML in, validated typed config out.
//!
//! Loading happens in three checked steps, so a sweep of thousands of trials
//! fails at load time, never at trial 3,000: the file is parsed (syntax errors
//! name the line), deserialised into typed structs (unknown keys and wrong types
//! name the key and the line), overridden by `--set key=value`, then validated
//! (impossible values name the key, and its line when the file has it).

use crate::registry::{Context, Registry};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use uvs_params::{ParamError, ParamGuard};
use uvs_rigs::SimConfig;
use uvs_vision::TriangleTipParams;

/// The paper's first experiment, built into the binary: `uvs run` with no config runs it.
pub const DEFAULT_CONFIG: &str = include_str!("../configs/paper-triangles.toml");
/// The file name shown in messages about the built-in config.
pub const DEFAULT_CONFIG_NAME: &str = "experiments/configs/paper-triangles.toml (built in)";

/// One experiment: what to run, how often, and which estimator/law pairs to compare.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// Caps on one trial, so a runaway ends with its own outcome.
    #[serde(default)]
    pub limits: TrialLimits,
    /// The compared estimator/law pairs: one summary group each (per sweep
    /// cell). Missing or empty is refused at load with its own message.
    #[serde(default)]
    pub groups: Vec<GroupConfig>,
    /// Conditions to sweep: each key is a dotted config key (as for `--set`,
    /// in quotes: `"rig.render.noise_sigma" = [0.5, 1, 2]`) with the list of
    /// values it takes. The run covers the cross product of the lists (the
    /// cells); every cell runs every group on the same trials.
    #[serde(default, skip_serializing_if = "SweepConfig::is_empty")]
    pub sweep: SweepConfig,
}

fn default_seed() -> u64 {
    1
}

fn default_trials() -> usize {
    200
}

/// The `[sweep]` table: dotted config key -> the values it takes. Keys are kept
/// in alphabetical order, whatever order the file gives them in: the order of
/// the cross product (the first key varies slowest) and of the keys in arm
/// names, so a run, its resume and its shards always agree.
///
/// In TOML the key is quoted (`"rig.render.noise_sigma" = [0.5, 1, 2]`); the
/// unquoted form (`rig.render.noise_sigma = [...]`, i.e. nested tables) means
/// the same and is read as the dotted key.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
#[serde(transparent)]
pub struct SweepConfig(pub BTreeMap<String, Vec<toml::Value>>);

/// One cell of a sweep: each swept key with its value in this cell (empty
/// without a sweep).
pub type Conditions = BTreeMap<String, toml::Value>;

/// Top-level keys a sweep may not vary: what makes trials comparable across
/// cells (`trials`, `seed`), the compared groups themselves (`groups`: add
/// groups to compare components), and the sweep and the experiment's name.
pub const UNSWEEPABLE: [&str; 5] = ["groups", "sweep", "trials", "seed", "experiment"];

impl SweepConfig {
    /// No swept keys.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// How many cells the cross product has (1 without a sweep).
    pub fn cell_count(&self) -> usize {
        self.0.values().map(Vec::len).product()
    }

    /// Every cell, in order: the cross product of the value lists, the first
    /// key varying slowest. Without a sweep: one cell with no conditions.
    pub fn cells(&self) -> Vec<Conditions> {
        let mut cells = vec![Conditions::new()];
        for (key, values) in &self.0 {
            cells = cells
                .iter()
                .flat_map(|cell| {
                    values.iter().map(move |v| {
                        let mut c = cell.clone();
                        c.insert(key.clone(), v.clone());
                        c
                    })
                })
                .collect();
        }
        cells
    }

    /// A cell's conditions as text: `key=value, key=value` (values in TOML).
    pub fn label(conditions: &Conditions) -> String {
        conditions
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl<'de> Deserialize<'de> for SweepConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let table = toml::Table::deserialize(d)?;
        let mut keys = BTreeMap::new();
        flatten_sweep(&mut keys, "", table).map_err(serde::de::Error::custom)?;
        Ok(Self(keys))
    }
}

/// `[sweep]` entries to dotted keys: nested tables are the unquoted form.
fn flatten_sweep(
    out: &mut BTreeMap<String, Vec<toml::Value>>,
    prefix: &str,
    table: toml::Table,
) -> Result<(), String> {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Array(values) => {
                if out.insert(key.clone(), values).is_some() {
                    return Err(format!("sweep key \"{key}\" is given twice"));
                }
            }
            toml::Value::Table(t) => flatten_sweep(out, &key, t)?,
            other => {
                return Err(format!(
                    "sweep key \"{key}\" needs a list of values, e.g. \"{key}\" = [{other}], not a single {}",
                    other.type_str()
                ));
            }
        }
    }
    Ok(())
}

impl JsonSchema for SweepConfig {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "SweepConfig".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "object",
            "description": "Swept conditions: each key is a dotted config key, as for `--set` \
                (e.g. \"rig.render.noise_sigma\"), with the list of values it takes. Not under \
                groups, sweep, trials, seed or experiment.",
            "additionalProperties": {
                "type": "array",
                "minItems": 1,
                "uniqueItems": true,
                "description": "The values the key takes, one per cell of the cross product."
            }
        })
    }
}

/// The task: what the hand must do and how it decides its moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TaskConfig {
    /// The paper's first experiment: bring the hand triangle's tip onto the target triangle's tip.
    AlignTriangles(crate::tasks::AlignTrianglesParams),
    /// The paper's second experiment: pick up the blocks one by one and stack
    /// them on the middle one (needs `rig.blocks`, a "yaw" motor and
    /// `vision.kind = "blocks"`).
    StackBlocks(crate::tasks::StackBlocksParams),
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self::AlignTriangles(Default::default())
    }
}

/// The feature extractor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum VisionConfig {
    /// Tips of a tip-down (hand) and a tip-up (target) triangle, sub-pixel.
    TriangleTips(TriangleTipParams),
    /// Blocks, towers, the fingertips and a held block (the stacking scene).
    Blocks(uvs_vision::BlockParams),
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self::TriangleTips(Default::default())
    }
}

/// The rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RigConfig {
    /// The simulated RTX with rendered cameras.
    Sim(SimConfig),
    /// The UMI RTX over its serial line: a real arm, or the emulator on a pty.
    Rtx(RtxConfig),
}

/// `rig.device` value that means: an emulated arm on a fresh pty per trial.
pub const EMULATOR_DEVICE: &str = "emulator";

/// The longest `rig.link.move_timeout_s` accepted, seconds (an hour).
pub const MAX_MOVE_TIMEOUT_S: f64 = 3600.0;

/// The serial RTX rig (`rig.kind = "rtx"`); every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// Real arm only: how the rig knows its counters are true before it moves
    /// (the emulator is switched on homed).
    pub homing: RtxHoming,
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
            homing: RtxHoming::Check,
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

/// How a real arm's rig makes sure its counters are true.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum RtxHoming {
    /// Look for the marker `uvs rtx home` leaves in the arm's user RAM and
    /// refuse every move without it.
    #[default]
    Check,
    /// Home against the end stops at start-up (about a minute on the arm).
    EndStops,
    /// Trust the counters as they read: an arm homed by other means
    /// (`uvs run --assume-homed`).
    Assume,
}

/// Where the serial rig's images come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RtxLinkConfig {
    /// Least time between frames, ms (RTX.md: drivers leave >= 8-10 ms; at least 8 on a real arm).
    pub pacing_ms: u64,
    /// How long to wait for a reply, ms (RTX.md: ~100 ms).
    pub reply_timeout_ms: u64,
    /// Give up on a move that has not finished after this long, s (at most
    /// [`MAX_MOVE_TIMEOUT_S`]).
    pub move_timeout_s: f64,
    /// Append every frame sent and its reply to this file (`uvs run --log FILE`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log: Option<std::path::PathBuf>,
}

impl Default for RtxLinkConfig {
    fn default() -> Self {
        Self {
            pacing_ms: 10,
            reply_timeout_ms: 100,
            move_timeout_s: 30.0,
            log: None,
        }
    }
}

/// The emulated arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RtxEmulatorConfig {
    /// Motion speed, counts per second per unit of the speed parameter
    /// (10 with speed 100: 1000 counts/s, a plausible arm; larger for fast tests).
    pub counts_per_sec_per_speed: f64,
    /// Chance that a reply's last byte is garbled, per frame (as `uvs
    /// rtx-emulator --garble-rate`); drawn from the trial's seed.
    pub garble_rate: f64,
    /// Chance that a reply is not sent (the command still runs), per frame.
    pub drop_rate: f64,
    /// Chance that a numeric go is answered "axis busy".
    pub busy_rate: f64,
}

impl Default for RtxEmulatorConfig {
    fn default() -> Self {
        Self {
            counts_per_sec_per_speed: 10.0,
            garble_rate: 0.0,
            drop_rate: 0.0,
            busy_rate: 0.0,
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// A converged trial succeeds if the true 3-D distance is at most this, mm.
    pub success_mm: f64,
    /// A reading whose hand or target tip lies farther than this from the
    /// true tip, in either image, is wrong: a move to a new pose decided on
    /// it is unsafe (the trial record's `unsafe_moves`), pixels. The tips
    /// are good to a few tenths of a pixel; a wrong reading is an outlier
    /// or a misread, several pixels off.
    pub wrong_reading_px: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            success_mm: 2.0,
            wrong_reading_px: 2.0,
        }
    }
}

/// Caps on one trial. A trial that reaches one ends as `capped`, with the
/// cap in its detail; what it measured until then is kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrialLimits {
    /// The most decisions (captures) a trial may take. The tasks' own
    /// budgets end a trial long before (the align task: about 60 captures
    /// at most; stacking: a few hundred); this catches a loop that never
    /// ends.
    pub max_decisions: usize,
    /// The most wall-clock seconds a trial may run; none by default: the
    /// cap depends on the machine, so with it the results would too. For a
    /// real arm, where a hung device would otherwise stop the sweep.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_seconds: Option<f64>,
}

impl Default for TrialLimits {
    fn default() -> Self {
        Self {
            max_decisions: 5000,
            max_seconds: None,
        }
    }
}

/// One compared estimator/law pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GroupConfig {
    /// Group name in the summary; default `"<estimator>+<law>"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The Jacobian estimator.
    #[schemars(schema_with = "estimator_schema")]
    pub estimator: Component,
    /// The servo law.
    #[schemars(schema_with = "law_schema")]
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

/// The JSON Schema of the experiment config, every key with its doc line
/// (`uvs config schema`): `estimator` and `law` tables are one of the kinds
/// `registry` knows, each with its parameters.
pub fn schema(registry: &Registry) -> serde_json::Value {
    let mut generator = schemars::generate::SchemaSettings::draft2020_12().into_generator();
    let estimator = registry.estimator_schema(&mut generator).to_value();
    let law = registry.law_schema(&mut generator).to_value();
    generator
        .definitions_mut()
        .insert(ESTIMATOR_DEF.into(), estimator);
    generator.definitions_mut().insert(LAW_DEF.into(), law);
    let mut root = generator
        .into_root_schema_for::<ExperimentConfig>()
        .to_value();
    describe_tags(&mut root);
    root
}

const ESTIMATOR_DEF: &str = "Estimator";
const LAW_DEF: &str = "Law";

fn estimator_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
    component_ref(generator, ESTIMATOR_DEF, "estimator")
}

fn law_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
    component_ref(generator, LAW_DEF, "law")
}

/// A reference to the registry's schema of a component; [`schema`] puts it in
/// the definitions first (a generator without it gets any `kind` table).
fn component_ref(
    generator: &mut schemars::SchemaGenerator,
    name: &str,
    what: &str,
) -> schemars::Schema {
    generator.definitions_mut().entry(name).or_insert_with(|| {
        serde_json::json!({
            "type": "object",
            "description": format!("The {what}: a registered kind and its parameters."),
            "properties": { "kind": {
                "type": "string",
                "description": format!("The {what}'s registry name."),
            } },
            "required": ["kind"],
        })
    });
    let path = generator
        .settings()
        .definitions_path
        .trim_start_matches('#');
    let path = path.trim_end_matches('/');
    schemars::Schema::new_ref(format!("#{path}/{name}"))
}

/// Give each tagged variant's `kind` property (added by schemars, without a
/// doc line) its variant's description.
fn describe_tags(node: &mut serde_json::Value) {
    match node {
        serde_json::Value::Object(map) => {
            if let Some(serde_json::Value::Array(variants)) = map.get_mut("oneOf") {
                for variant in variants.iter_mut() {
                    let about = variant
                        .get("description")
                        .and_then(|d| d.as_str())
                        .map(str::to_string);
                    if let Some(kind) = variant.pointer_mut("/properties/kind")
                        && let Some(tag) = kind.as_object_mut()
                        && !tag.contains_key("description")
                    {
                        let value = tag
                            .get("const")
                            .map(ToString::to_string)
                            .unwrap_or_default();
                        let text = match about {
                            Some(a) => format!("Selects {value}: {a}"),
                            None => format!("Selects {value}."),
                        };
                        tag.insert("description".into(), text.into());
                    }
                }
            }
            for v in map.values_mut() {
                describe_tags(v);
            }
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(describe_tags),
        _ => {}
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
        // Without a [vision] table the config uses the default extractor:
        // a --set of one of its keys changes that one (it would otherwise
        // make a table that names no kind).
        let sets_vision = overrides.iter().any(|a| {
            a.trim_start().starts_with("vision.") && !a.trim_start().starts_with("vision.kind")
        });
        if sets_vision
            && !table.contains_key("vision")
            && let Ok(toml::Value::Table(default)) = toml::Value::try_from(&config.vision)
            && let Some(kind) = default.get("kind")
        {
            let mut vision = toml::Table::new();
            vision.insert("kind".into(), kind.clone());
            table.insert("vision".into(), toml::Value::Table(vision));
        }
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
        .map_err(|e| ConfigError::Invalid {
            file: file.to_string(),
            line: key_line(text, e.key()),
            key: e.key().to_string(),
            message: e.reason().to_string(),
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

/// A dotted key's parts; a part in double quotes may hold dots
/// (`sweep."rig.render.noise_sigma"` is two parts).
fn split_key(key: &str) -> Vec<String> {
    let mut parts = Vec::new();
    let mut rest = key;
    loop {
        let (part, tail) = match rest.strip_prefix('"').and_then(|r| r.split_once('"')) {
            Some((quoted, tail)) => (quoted, tail.strip_prefix('.')),
            None => match rest.split_once('.') {
                Some((part, tail)) => (part, Some(tail)),
                None => (rest, None),
            },
        };
        parts.push(part.to_string());
        match tail {
            Some(t) => rest = t,
            None => return parts,
        }
    }
}

/// The 1-based line where dotted `key` (list entries by index) is set in `text`,
/// or where its nearest enclosing table is.
pub fn key_line(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table: &DeTable<'_> = doc.get_ref();
    let mut best: Option<usize> = None;
    let segments = split_key(key);
    let mut parts = segments.iter().map(String::as_str).peekable();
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
    /// The commanded motors' names.
    pub fn rig_motors(&self) -> &[String] {
        match &self.rig {
            RigConfig::Sim(sim) => &sim.motors,
            RigConfig::Rtx(rtx) => &rtx.motors,
        }
    }

    /// Stacking needs blocks, a wrist yaw and the block vision.
    fn validate_stacking(&self) -> Result<(), ParamError> {
        let (blocks_key, motors) = match &self.rig {
            RigConfig::Sim(sim) => (sim.blocks.is_none().then_some("rig.blocks"), &sim.motors),
            // The emulator renders the blocks scene of rig.sim; a real arm
            // has real blocks in front of its cameras.
            RigConfig::Rtx(rtx) if rtx.is_emulator() => (
                rtx.sim.blocks.is_none().then_some("rig.sim.blocks"),
                &rtx.motors,
            ),
            RigConfig::Rtx(rtx) => (None, &rtx.motors),
        };
        if let Some(key) = blocks_key {
            return Err(ParamError::new(
                key,
                format!("stack-blocks needs a [{key}] table (the blocks scene)"),
            ));
        }
        if !motors.iter().any(|m| m == "yaw") {
            return Err(ParamError::new(
                "rig.motors",
                "stack-blocks turns the hand: list \"yaw\" among the motors",
            ));
        }
        if !matches!(self.vision, VisionConfig::Blocks(_)) {
            return Err(ParamError::new(
                "vision.kind",
                "stack-blocks needs vision.kind = \"blocks\"",
            ));
        }
        Ok(())
    }

    /// What components of this experiment may need to know.
    pub fn context(&self) -> Context {
        let motors = match &self.rig {
            RigConfig::Sim(sim) => sim.motors.len(),
            RigConfig::Rtx(rtx) => rtx.motors.len(),
        };
        // Stacking turns the wrist on its own loop: J maps the other motors.
        let motors = match &self.task {
            TaskConfig::StackBlocks(_) => {
                motors - usize::from(self.rig_motors().iter().any(|m| m == "yaw"))
            }
            TaskConfig::AlignTriangles(_) => motors,
        };
        Context {
            features: 3,
            motors,
        }
    }

    /// Check every value before any trial runs, and fill in every component's
    /// defaults; the error names the dotted key.
    pub fn validate(&mut self, registry: &Registry) -> Result<(), ParamError> {
        self.validate_setup()?;
        self.resolve_groups(registry)?;
        self.validate_sweep(registry)
    }

    /// Everything [`validate`](Self::validate) checks but the components and
    /// the sweep: the trials, the rig, the vision and the task.
    fn validate_setup(&mut self) -> Result<(), ParamError> {
        if self.trials == 0 {
            return Err(ParamError::new("trials", "must be at least 1"));
        }
        if self.groups.is_empty() {
            return Err(ParamError::new(
                "groups",
                "needs at least one [[groups]] entry",
            ));
        }
        if !(self.metrics.success_mm.is_finite() && self.metrics.success_mm > 0.0) {
            return Err(ParamError::new(
                "metrics.success_mm",
                "must be a positive number",
            ));
        }
        if self.limits.max_decisions == 0 {
            return Err(ParamError::new(
                "limits.max_decisions",
                "must be at least 1",
            ));
        }
        if let Some(t) = self.limits.max_seconds
            && !(t.is_finite() && t > 0.0)
        {
            return Err(ParamError::new(
                "limits.max_seconds",
                format!("must be a positive number of seconds, got {t}"),
            ));
        }
        match &mut self.rig {
            RigConfig::Sim(sim) => sim.check_ref(()).map_err(|e| e.within("rig"))?,
            RigConfig::Rtx(rtx) => {
                rtx.validate()?;
                // One arm, one place: a real arm runs one trial per `uvs run`.
                if !rtx.is_emulator() && self.trials * self.groups.len() != 1 {
                    return Err(ParamError::new(
                        "trials",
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
            VisionConfig::TriangleTips(p) => p.check_ref(()).map_err(|e| e.within("vision"))?,
            VisionConfig::Blocks(p) => p.check_ref(()).map_err(|e| e.within("vision"))?,
        }
        let context = self.context();
        match &self.task {
            TaskConfig::AlignTriangles(p) => {
                p.check_ref(context.motors).map_err(|e| e.within("task"))?
            }
            TaskConfig::StackBlocks(p) => {
                p.check_ref(context.motors).map_err(|e| e.within("task"))?;
                self.validate_stacking()?;
            }
        }
        Ok(())
    }

    /// Resolve every group's estimator and law in `registry`: parameters
    /// checked, defaults filled in; group names unique.
    fn resolve_groups(&mut self, registry: &Registry) -> Result<(), ParamError> {
        let context = self.context();
        let mut names = std::collections::BTreeSet::new();
        for (i, group) in self.groups.iter_mut().enumerate() {
            if !names.insert(group.display_name()) {
                return Err(ParamError::new(
                    format!("groups.{i}"),
                    format!(
                        "group name {:?} is used twice; give one a `name`",
                        group.display_name()
                    ),
                ));
            }
            let (_, params) = registry
                .estimator(&group.estimator, context)
                .map_err(|e| e.within("estimator").within(&format!("groups.{i}")))?;
            group.estimator.params = params;
            let (_, params) = registry
                .law(&group.law, context)
                .map_err(|e| e.within("law").within(&format!("groups.{i}")))?;
            group.law.params = params;
        }
        Ok(())
    }

    /// Check the sweep: every key settable, every cell a valid experiment
    /// (each value alone first, so an error names its key, then the whole
    /// cross product). Errors name the key as `sweep."<key>"`.
    fn validate_sweep(&self, registry: &Registry) -> Result<(), ParamError> {
        if self.sweep.is_empty() {
            return Ok(());
        }
        if let RigConfig::Rtx(rtx) = &self.rig
            && !rtx.is_emulator()
        {
            return Err(ParamError::new(
                "sweep",
                format!(
                    "a real arm (rig.device = {:?}) runs one trial of one group per run: it \
                     cannot sweep conditions",
                    rtx.device
                ),
            ));
        }
        for (key, values) in &self.sweep.0 {
            let name = sweep_key(key);
            let path: Vec<&str> = key.split('.').collect();
            if path.iter().any(|p| p.trim().is_empty()) {
                return Err(ParamError::new(name, "is not a dotted config key"));
            }
            if UNSWEEPABLE.contains(&path[0]) {
                return Err(ParamError::new(
                    name,
                    format!(
                        "`{}` cannot be swept (none of {UNSWEEPABLE:?} can); to compare \
                         estimators or laws, add [[groups]] entries",
                        path[0]
                    ),
                ));
            }
            if values.is_empty() {
                return Err(ParamError::new(name, "needs at least one value"));
            }
            for (i, v) in values.iter().enumerate() {
                if values[..i].iter().any(|w| same_value(v, w)) {
                    return Err(ParamError::new(
                        name,
                        format!("the value {v} is listed twice"),
                    ));
                }
            }
        }
        let check = |cell: &Conditions| -> Result<(), ParamError> {
            let mut config = self.cell_config(cell)?;
            config.resolve_groups(registry).map_err(|e| {
                ParamError::new(
                    blame(cell, e.key()),
                    format!(
                        "in the cell {}: {}: {}",
                        SweepConfig::label(cell),
                        e.key(),
                        e.reason()
                    ),
                )
            })
        };
        for (key, values) in &self.sweep.0 {
            for v in values {
                check(&Conditions::from([(key.clone(), v.clone())]))?;
            }
        }
        if self.sweep.0.len() > 1 {
            for cell in self.sweep.cells() {
                check(&cell)?;
            }
        }
        Ok(())
    }

    /// The experiment one sweep cell runs: this config (without its sweep)
    /// with each of `conditions` set as by `--set`, its rig, vision and task
    /// checked. The groups stay as they are (resolved at load). Errors name
    /// the swept key as `sweep."<key>"`.
    pub fn cell_config(&self, conditions: &Conditions) -> Result<Self, ParamError> {
        let mut base = self.clone();
        base.sweep = SweepConfig::default();
        if conditions.is_empty() {
            return Ok(base);
        }
        let label = SweepConfig::label(conditions);
        let mut table = toml::Table::try_from(&base).map_err(|e| {
            ParamError::new("sweep", format!("cannot write the config as TOML: {e}"))
        })?;
        for (key, value) in conditions {
            let path: Vec<&str> = key.split('.').collect();
            // An rtx rig's sim.motors follows rig.motors (validation fills it in).
            if path == ["rig", "motors"]
                && let Some(toml::Value::Table(rig)) = table.get_mut("rig")
                && let Some(toml::Value::Table(sim)) = rig.get_mut("sim")
            {
                sim.remove("motors");
            }
            let mut root = toml::Value::Table(std::mem::take(&mut table));
            let result = set_path(&mut root, &path, value.clone());
            if let toml::Value::Table(t) = root {
                table = t;
            }
            result.map_err(|m| ParamError::new(sweep_key(key), format!("{label}: {m}")))?;
        }
        let mut cell: Self = table.try_into().map_err(|e: toml::de::Error| {
            let message = e.message().trim_end().to_string();
            ParamError::new(blame(conditions, &message), format!("{label}: {message}"))
        })?;
        // The run-time stop handle is no part of the TOML: share the original's.
        if let (RigConfig::Rtx(to), RigConfig::Rtx(from)) = (&mut cell.rig, &self.rig) {
            to.interrupt = from.interrupt.clone();
        }
        cell.validate_setup().map_err(|e| {
            ParamError::new(
                blame(conditions, e.key()),
                format!("{label}: {}: {}", e.key(), e.reason()),
            )
        })?;
        Ok(cell)
    }
}

/// A swept key as it is named in errors: `sweep."rig.render.noise_sigma"`.
fn sweep_key(key: &str) -> String {
    format!("sweep.\"{key}\"")
}

/// The swept key to name for an error about `what` (a dotted key or a
/// message) in a cell: the one `what` is about if it names one, else the first.
fn blame(conditions: &Conditions, what: &str) -> String {
    let hit = conditions.keys().find(|k| {
        what.starts_with(k.as_str())
            || k.starts_with(what)
            || k.split('.')
                .next_back()
                .is_some_and(|leaf| what.contains(&format!("`{leaf}`")))
    });
    sweep_key(hit.or(conditions.keys().next()).map_or("", String::as_str))
}

/// Equal sweep values, an integer and a float of the same number included.
fn same_value(a: &toml::Value, b: &toml::Value) -> bool {
    match (a, b) {
        (toml::Value::Integer(i), toml::Value::Float(f))
        | (toml::Value::Float(f), toml::Value::Integer(i)) => *i as f64 == *f,
        _ => a == b,
    }
}

impl RtxConfig {
    /// Check the serial rig's values, and make `sim.motors` follow `motors`;
    /// each message names the key.
    pub fn validate(&mut self) -> Result<(), ParamError> {
        let bad = |key: &str, why: String| Err(ParamError::new(key, why));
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
        // The sim's keys are relative to its own table, here rig.sim; its
        // motors are rig.motors.
        self.sim.check_ref(()).map_err(|e| match e.key() {
            "motors" => e.within("rig"),
            _ => e.within("rig.sim"),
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
            RtxCameras::ImageSequence { .. } if !self.is_emulator() => {
                return bad(
                    "rig.cameras",
                    format!(
                        "image-sequence replays recorded pictures: a real arm (rig.device = {:?}) \
                         would be servoed on pictures of something else; give it live pipe \
                         cameras",
                        self.device
                    ),
                );
            }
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
                if let Some(why) = uvs_rigs::rtx::frame_too_large(*width, *height) {
                    return bad("rig.cameras.width", why);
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
        // A move of the arm takes seconds; an hour is a typo, and a huge
        // value would not fit a Duration at all.
        if !(l.move_timeout_s.is_finite()
            && l.move_timeout_s > 0.0
            && l.move_timeout_s <= MAX_MOVE_TIMEOUT_S)
        {
            return bad(
                "rig.link.move_timeout_s",
                format!(
                    "must be a positive number of seconds up to {MAX_MOVE_TIMEOUT_S}, got {:e}",
                    l.move_timeout_s
                ),
            );
        }
        let e = &self.emulator;
        let v = e.counts_per_sec_per_speed;
        if !(v.is_finite() && v > 0.0) {
            return bad(
                "rig.emulator.counts_per_sec_per_speed",
                format!("must be a positive number, got {v}"),
            );
        }
        for (key, p) in [
            ("rig.emulator.garble_rate", e.garble_rate),
            ("rig.emulator.drop_rate", e.drop_rate),
            ("rig.emulator.busy_rate", e.busy_rate),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return bad(key, format!("a chance must be in [0, 1], got {p}"));
            }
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
    fn scene_ranges_load_and_a_bad_range_names_its_key_and_line() {
        let text = include_str!("../configs/scene-variety.toml");
        let c = load(text, "scene-variety.toml", &[]).expect("shipped config loads");
        let RigConfig::Sim(sim) = &c.rig else {
            panic!("a sim rig")
        };
        let vary = sim.vary.as_ref().expect("[rig.vary]");
        assert_eq!(vary.elevation_deg, Some([20.0, 50.0]));
        assert_eq!(c.groups.len(), 3);
        let base = "experiment = \"x\"\n[rig]\nkind = \"sim\"\n\n[rig.vary]\n";
        let group = "\n[[groups]]\nestimator = { kind = \"three-probe\" }\nlaw = { kind = \"decoupled\" }\n";
        for (line, key) in [
            ("elevation_deg = [50.0, 20.0]", "rig.vary.elevation_deg"),
            ("noise_sigma = [-1.0, 3.0]", "rig.vary.noise_sigma"),
            ("white = [100.0, 300.0]", "rig.vary.white"),
        ] {
            let msg = load(&format!("{base}{line}\n{group}"), "f.toml", &[])
                .expect_err("bad range")
                .to_string();
            assert!(msg.contains(key) && msg.contains("f.toml:6"), "{msg}");
        }
        let msg = load(
            &format!("{base}elevaton_deg = [20.0, 30.0]\n{group}"),
            "f.toml",
            &[],
        )
        .expect_err("typo")
        .to_string();
        assert!(msg.contains("elevaton_deg"), "{msg}");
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

    #[test]
    fn a_set_of_a_vision_key_without_a_vision_table_changes_the_default_extractor() {
        let text = "experiment = \"x\"\ntrials = 1\n[[groups]]\nestimator = { kind = \"three-probe\" }\nlaw = { kind = \"decoupled\" }\n";
        let c = load(text, "x.toml", &["vision.track_window_px=0".into()]).expect("valid override");
        let VisionConfig::TriangleTips(p) = &c.vision else {
            panic!("the default extractor: {:?}", c.vision)
        };
        assert_eq!(p.track_window_px, 0.0);
        let e = load(text, "x.toml", &["vision.track_windw_px=0".into()]).expect_err("typo");
        assert!(e.to_string().contains("track_windw_px"), "{e}");
        let c = load(text, "x.toml", &["vision.kind=\"blocks\"".into()]).expect("valid kind");
        assert!(matches!(c.vision, VisionConfig::Blocks(_)));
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
            ("rig.link.move_timeout_s=1e300", "rig.link.move_timeout_s"),
            ("rig.speed=0", "rig.speed"),
            ("rig.cameras.width=0", "rig.cameras.width"),
            ("rig.cameras.width=4000000", "rig.cameras.width"),
            ("rig.sim.motors=[\"zed\"]", "rig.sim.motors"),
            ("rig.sim.cameras.pixel_um=-1", "rig.sim.cameras.pixel_um"),
            (
                "rig.cameras={ kind = \"image-sequence\", left = \"/tmp\", right = \"/tmp\" }",
                "rig.cameras",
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

    #[test]
    fn a_real_arm_is_never_servoed_on_recorded_pictures() {
        let sequence =
            "rig.cameras={ kind = \"image-sequence\", left = \"/tmp\", right = \"/tmp\" }";
        match load(RTX, "r.toml", &[sequence.into()]) {
            Err(ConfigError::Invalid { key, message, .. }) => {
                assert_eq!(key, "rig.cameras");
                assert!(message.contains("recorded pictures"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        // The emulator may replay them (its folders are still checked).
        let over = [
            "rig.device=\"emulator\"".to_string(),
            "rig.cameras={ kind = \"image-sequence\", left = \"/nonexistent/l\", right = \"/tmp\" }"
                .into(),
        ];
        match load(RTX, "r.toml", &over) {
            Err(ConfigError::Invalid { key, .. }) => assert_eq!(key, "rig.cameras.left"),
            other => panic!("{other:?}"),
        }
    }

    /// The built-in config with a `[sweep]` table (lines 1.. of `sweep` after it).
    fn with_sweep(sweep: &str) -> String {
        format!("{DEFAULT_CONFIG}\n[sweep]\n{sweep}\n")
    }

    fn sweep_line(text: &str, needle: &str) -> usize {
        text.lines()
            .position(|l| l.contains(needle))
            .map(|i| i + 1)
            .expect("the needle is in the text")
    }

    #[test]
    fn a_sweep_loads_with_its_keys_in_order_and_its_cells_apply() {
        let text = with_sweep(
            "\"rig.render.noise_sigma\" = [0.5, 1, 2]\nrig.cameras.jitter_position_mm = [20, 50]",
        );
        let c = load(&text, "s.toml", &[]).expect("a valid sweep");
        let keys: Vec<&str> = c.sweep.0.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            ["rig.cameras.jitter_position_mm", "rig.render.noise_sigma"],
            "quoted and unquoted keys, alphabetical"
        );
        assert_eq!(c.sweep.cell_count(), 6);
        let cells = c.sweep.cells();
        assert_eq!(
            SweepConfig::label(&cells[1]),
            "rig.cameras.jitter_position_mm=20, rig.render.noise_sigma=1"
        );
        let cell = c.cell_config(&cells[5]).expect("a valid cell");
        let RigConfig::Sim(sim) = &cell.rig else {
            panic!("a sim rig")
        };
        assert_eq!(
            (sim.cameras.jitter_position_mm, sim.render.noise_sigma),
            (50.0, 2.0)
        );
        assert!(cell.sweep.is_empty(), "a cell is a plain experiment");
        assert_eq!(cell.groups, c.groups);
        // The resolved config (config.toml of a run) loads to the same sweep.
        let written = toml::to_string_pretty(&c).expect("toml");
        assert!(written.contains("[sweep]"), "{written}");
        let again = load(&written, "config.toml", &[]).expect("reloads");
        assert_eq!(again, c);
        // Without a sweep nothing is written for it.
        let plain = load(DEFAULT_CONFIG, "d", &[]).expect("valid");
        assert!(
            !toml::to_string_pretty(&plain)
                .expect("toml")
                .contains("sweep")
        );
        assert_eq!(plain.sweep.cells(), vec![Conditions::new()]);
    }

    #[test]
    fn a_bad_sweep_names_the_key_and_its_line() {
        for (sweep, needle, why) in [
            ("\"rig.render.nois\" = [1, 2]", "rig.render.nois", "nois"),
            (
                "\"rig.cameras.width\" = [768, 8]",
                "rig.cameras.width",
                "too small",
            ),
            (
                "\"rig.render.noise_sigma\" = [1, -2]",
                "rig.render.noise_sigma",
                "-2",
            ),
            (
                "\"rig.render.noise_sigma\" = []",
                "rig.render.noise_sigma",
                "at least one",
            ),
            (
                "\"rig.render.noise_sigma\" = [1, 1.0]",
                "rig.render.noise_sigma",
                "twice",
            ),
            ("\"trials\" = [10, 20]", "trials", "cannot be swept"),
            ("\"seed\" = [1, 2]", "seed", "cannot be swept"),
            (
                "\"groups.0.law.descend_fraction\" = [0.3, 0.6]",
                "groups.0.law.descend_fraction",
                "cannot be swept",
            ),
            (
                "\"task.tolerance_px\" = [1, \"x\"]",
                "task.tolerance_px",
                "invalid type",
            ),
            ("\"rig..x\" = [1]", "rig..x", "not a dotted config key"),
        ] {
            let text = with_sweep(&format!("{sweep}\n\"rig.render.blur_sigma_px\" = [0.5]"));
            match load(&text, "s.toml", &[]) {
                Err(ConfigError::Invalid {
                    file,
                    line,
                    key,
                    message,
                }) => {
                    assert_eq!(file, "s.toml");
                    assert_eq!(key, format!("sweep.\"{needle}\""), "{sweep}: {message}");
                    let quoted = format!("\"{needle}\"");
                    assert_eq!(line, Some(sweep_line(&text, &quoted)), "{sweep}");
                    assert!(message.contains(why), "{sweep}: {message}");
                }
                other => panic!("{sweep}: {other:?}"),
            }
        }
        // A value that is not a list is a parse error at the sweep table.
        let text = with_sweep("\"rig.render.noise_sigma\" = 3");
        let e = load(&text, "s.toml", &[])
            .expect_err("not a list")
            .to_string();
        assert!(
            e.contains("needs a list of values") && e.contains("rig.render.noise_sigma"),
            "{e}"
        );
    }

    #[test]
    fn cells_that_are_fine_alone_but_not_together_fail_at_load() {
        // Each value is fine with the other key's default; 5000 > 1000 is not.
        let text = with_sweep(
            "\"vision.min_area_px\" = [200, 5000]\n\"vision.max_area_px\" = [60000, 1000]",
        );
        match load(&text, "s.toml", &[]) {
            Err(ConfigError::Invalid { key, message, .. }) => {
                assert!(key.starts_with("sweep.\"vision."), "{key}: {message}");
                assert!(
                    message.contains("vision.max_area_px=1000, vision.min_area_px=5000")
                        && message.contains("must exceed"),
                    "{key}: {message}"
                );
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn quoted_keys_find_their_line() {
        let text = "a = 1\n[sweep]\n\"x.y\" = [1]\nz = [2]\n";
        assert_eq!(key_line(text, "sweep.\"x.y\""), Some(3));
        assert_eq!(key_line(text, "sweep.z"), Some(4));
        assert_eq!(split_key("sweep.\"x.y\".z"), ["sweep", "x.y", "z"]);
    }
}
