//! Config -> components. Estimators and laws are plugins: each registers a
//! `kind`, a serde parameter type (its defaults and its validation) and a
//! constructor. The built-in ones are registered by [`Registry::builtin`]; a
//! plugin crate depends on this library and exports a `register(&mut
//! Registry)` that adds its own (see `examples/trust-region-law`), which the
//! `uvs` binary calls after `builtin()`.

use crate::config::{Component, ExperimentConfig, GroupConfig, TaskConfig, VisionConfig};
use crate::tasks::{AlignTriangles, StackBlocks, Task};
use schemars::{JsonSchema, Schema, SchemaGenerator};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use uvs_controllers::{
    DampedLeastSquares, Decoupled, DecoupledParams, DlsParams, QpLaw, QpParams, ServoLaw,
};
use uvs_estimators::{
    Broyden, BroydenParams, JacobianEstimator, Kalman, KalmanParams, Rls, RlsParams, Robust,
    RobustParams, ThreeProbe,
};
use uvs_vision::{FeatureExtractor, TriangleTipExtractor};

/// What a component may need to know to check its parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Context {
    /// Image features the task servoes (3 for p = (x_L, x_R, y_L)).
    pub features: usize,
    /// Motors the rig commands.
    pub motors: usize,
}

pub use uvs_params::{Checked, ParamError, ParamGuard};

type Build<T> =
    Box<dyn Fn(&toml::Table, Context) -> Result<(Box<T>, toml::Table), ParamError> + Send + Sync>;

/// The parameters of empty-parameter components (e.g. the three-probe estimator).
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoParams {}

/// A kind's parameter schema (its type's `JsonSchema::json_schema`).
type SchemaFn = fn(&mut SchemaGenerator) -> Schema;

/// Known estimators and laws, by kind.
pub struct Registry {
    estimators: BTreeMap<String, Build<dyn JacobianEstimator>>,
    laws: BTreeMap<String, Build<dyn ServoLaw>>,
    estimator_schemas: BTreeMap<String, SchemaFn>,
    law_schemas: BTreeMap<String, SchemaFn>,
}

fn factory<P, T: ?Sized + 'static>(
    build: impl Fn(P, Context) -> Result<Box<T>, ParamError> + Send + Sync + 'static,
) -> Build<T>
where
    P: Serialize + DeserializeOwned + 'static,
{
    Box::new(move |table: &toml::Table, context: Context| {
        let params: P = toml::Value::Table(table.clone())
            .try_into()
            .map_err(|e: toml::de::Error| ParamError::new("", e.message()))?;
        let resolved = match toml::Value::try_from(&params) {
            Ok(toml::Value::Table(t)) => t,
            _ => toml::Table::new(),
        };
        Ok((build(params, context)?, resolved))
    })
}

impl Registry {
    /// An empty registry.
    pub fn empty() -> Self {
        Self {
            estimators: BTreeMap::new(),
            laws: BTreeMap::new(),
            estimator_schemas: BTreeMap::new(),
            law_schemas: BTreeMap::new(),
        }
    }

    /// Every estimator and law that ships with uvs.
    pub fn builtin() -> Self {
        let mut r = Self::empty();
        r.add_estimator("three-probe", |_: NoParams, _| {
            Ok(Box::new(ThreeProbe::new()))
        });
        r.add_estimator("broyden", |p: BroydenParams, _| {
            Ok(Box::new(Broyden::new(p.check(())?)))
        });
        r.add_estimator("rls", |p: RlsParams, _| {
            Ok(Box::new(Rls::new(p.check(())?)))
        });
        r.add_estimator("kalman", |p: KalmanParams, _| {
            Ok(Box::new(Kalman::new(p.check(())?)))
        });
        // Its window must hold twice the motors for robust weights to start.
        r.add_estimator("robust", |p: RobustParams, c| {
            Ok(Box::new(Robust::new(p.check(c.motors)?)))
        });
        r.add_law("decoupled", |p: DecoupledParams, c| {
            Ok(Box::new(Decoupled::new(p.check(c.features)?)))
        });
        r.add_law("dls", |p: DlsParams, c| {
            Ok(Box::new(DampedLeastSquares::new(p.check(c.features)?)))
        });
        r.add_law("qp", |p: QpParams, c| {
            Ok(Box::new(QpLaw::new(p.check(c.features)?)))
        });
        r
    }

    /// Register an estimator: its kind, parameter type and constructor (which
    /// validates the parameters). The parameter type's JSON Schema (its doc
    /// comments) describes the kind in `uvs config schema`.
    pub fn add_estimator<P>(
        &mut self,
        kind: &str,
        build: impl Fn(P, Context) -> Result<Box<dyn JacobianEstimator>, ParamError>
        + Send
        + Sync
        + 'static,
    ) where
        P: Serialize + DeserializeOwned + JsonSchema + 'static,
    {
        self.estimators.insert(kind.to_string(), factory(build));
        self.estimator_schemas
            .insert(kind.to_string(), P::json_schema);
    }

    /// Register a servo law: its kind, parameter type and constructor (which
    /// validates the parameters). The parameter type's JSON Schema (its doc
    /// comments) describes the kind in `uvs config schema`.
    pub fn add_law<P>(
        &mut self,
        kind: &str,
        build: impl Fn(P, Context) -> Result<Box<dyn ServoLaw>, ParamError> + Send + Sync + 'static,
    ) where
        P: Serialize + DeserializeOwned + JsonSchema + 'static,
    {
        self.laws.insert(kind.to_string(), factory(build));
        self.law_schemas.insert(kind.to_string(), P::json_schema);
    }

    /// The registered estimator kinds.
    pub fn estimator_kinds(&self) -> Vec<&str> {
        self.estimators.keys().map(String::as_str).collect()
    }

    /// The registered law kinds.
    pub fn law_kinds(&self) -> Vec<&str> {
        self.laws.keys().map(String::as_str).collect()
    }

    /// JSON Schema of an `estimator = { kind = ..., ... }` table: one of the
    /// registered kinds, each with its parameters.
    pub fn estimator_schema(&self, generator: &mut SchemaGenerator) -> Schema {
        component_schema("estimator", &self.estimator_schemas, generator)
    }

    /// JSON Schema of a `law = { kind = ..., ... }` table: one of the
    /// registered kinds, each with its parameters.
    pub fn law_schema(&self, generator: &mut SchemaGenerator) -> Schema {
        component_schema("law", &self.law_schemas, generator)
    }

    fn lookup<'a, T: ?Sized>(
        table: &'a BTreeMap<String, Build<T>>,
        what: &str,
        kind: &str,
    ) -> Result<&'a Build<T>, ParamError> {
        table.get(kind).ok_or_else(|| {
            let known: Vec<&str> = table.keys().map(String::as_str).collect();
            ParamError::new("kind", format!("unknown {what} {kind:?}; known: {known:?}"))
        })
    }

    /// Build an estimator; also returns its parameters with every default filled in.
    pub fn estimator(
        &self,
        c: &Component,
        context: Context,
    ) -> Result<(Box<dyn JacobianEstimator>, toml::Table), ParamError> {
        Self::lookup(&self.estimators, "estimator", &c.kind)?(&c.params, context)
    }

    /// Build a law; also returns its parameters with every default filled in.
    pub fn law(
        &self,
        c: &Component,
        context: Context,
    ) -> Result<(Box<dyn ServoLaw>, toml::Table), ParamError> {
        Self::lookup(&self.laws, "law", &c.kind)?(&c.params, context)
    }
}

/// `oneOf` the kinds: each kind's parameter object with its `kind` tag added.
fn component_schema(
    what: &str,
    kinds: &BTreeMap<String, SchemaFn>,
    generator: &mut SchemaGenerator,
) -> Schema {
    let variants: Vec<serde_json::Value> = kinds
        .iter()
        .map(|(kind, params)| {
            let mut schema = params(generator);
            let object = schema.ensure_object();
            let about = object
                .get("description")
                .and_then(|d| d.as_str())
                .map(|d| format!("The `{kind}` {what}. {d}"))
                .unwrap_or_else(|| format!("The `{kind}` {what}."));
            object.insert("title".into(), kind.as_str().into());
            object.insert("description".into(), about.into());
            object.insert("type".into(), "object".into());
            let properties = object
                .entry("properties")
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            if let Some(p) = properties.as_object_mut() {
                p.insert(
                    "kind".into(),
                    serde_json::json!({
                        "type": "string",
                        "const": kind,
                        "description": format!("Selects the `{kind}` {what}."),
                    }),
                );
            }
            let required = object
                .entry("required")
                .or_insert_with(|| serde_json::Value::Array(Vec::new()));
            if let Some(r) = required.as_array_mut() {
                r.insert(0, "kind".into());
            }
            schema.to_value()
        })
        .collect();
    let kinds: Vec<&str> = kinds.keys().map(String::as_str).collect();
    schemars::json_schema!({
        "description": format!("The {what}: `kind` is one of {kinds:?}; the other keys are its parameters."),
        "oneOf": variants,
    })
}

impl Default for Registry {
    fn default() -> Self {
        Self::builtin()
    }
}

/// Build one feature extractor (one per camera); errors name the key under `vision`.
pub fn extractor(config: &VisionConfig) -> Result<Box<dyn FeatureExtractor>, ParamError> {
    let within = |e: ParamError| e.within("vision");
    Ok(match config {
        VisionConfig::TriangleTips(p) => Box::new(TriangleTipExtractor::new(
            p.clone().check(()).map_err(within)?,
        )),
        VisionConfig::Blocks(p) => Box::new(uvs_vision::BlockExtractor::new(
            p.clone().check(()).map_err(within)?,
        )),
    })
}

/// Build the task for one group, with its estimator and law. The config was
/// validated at load, so building fails only on a config that was not; the
/// error's key is relative to the group (`law.gain`, `task.tolerance_px`).
pub fn task(
    registry: &Registry,
    config: &ExperimentConfig,
    group: &GroupConfig,
) -> Result<Box<dyn Task>, ParamError> {
    let context = config.context();
    let (estimator, _) = registry
        .estimator(&group.estimator, context)
        .map_err(|e| e.within("estimator"))?;
    let (law, _) = registry
        .law(&group.law, context)
        .map_err(|e| e.within("law"))?;
    let task = |e: ParamError| e.within("task");
    Ok(match &config.task {
        TaskConfig::AlignTriangles(p) => Box::new(AlignTriangles::new(
            p.clone().check(context.motors).map_err(task)?,
            estimator,
            law,
        )),
        TaskConfig::StackBlocks(p) => Box::new(StackBlocks::new(
            p.clone().check(context.motors).map_err(task)?,
            estimator,
            law,
        )),
    })
}
