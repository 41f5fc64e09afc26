//! `uvs config schema`: a JSON Schema (2020-12) of experiment configs in which
//! every key has a doc line, and which the shipped configs satisfy.

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use uvs_experiments::config;
use uvs_experiments::registry::Registry;

/// The `uvs` binary's registry: the built-in kinds and the plugin crates'.
fn registry() -> Registry {
    let mut r = Registry::builtin();
    uvs_law_trust_region::register(&mut r);
    r
}

fn schema() -> Value {
    config::schema(&registry())
}

/// Every `properties` entry anywhere in the schema, as (JSON pointer, schema).
fn properties<'a>(node: &'a Value, at: String, out: &mut Vec<(String, &'a Value)>) {
    match node {
        Value::Object(map) => {
            if let Some(Value::Object(props)) = map.get("properties") {
                for (k, v) in props {
                    out.push((format!("{at}/properties/{k}"), v));
                }
            }
            for (k, v) in map {
                properties(v, format!("{at}/{k}"), out);
            }
        }
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                properties(v, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
}

#[test]
fn every_key_has_a_doc_line() {
    let schema = schema();
    let mut props = Vec::new();
    properties(&schema, String::new(), &mut props);
    let undocumented: Vec<&str> = props
        .iter()
        .filter(|(_, v)| {
            v.get("description")
                .and_then(Value::as_str)
                .is_none_or(|d| d.trim().is_empty())
        })
        .map(|(at, _)| at.as_str())
        .collect();
    assert!(
        undocumented.is_empty(),
        "keys without a description: {undocumented:#?}"
    );
    // The walk saw the whole config: rig, vision, task, estimator and law params.
    let seen = |suffix: &str| props.iter().any(|(at, _)| at.ends_with(suffix));
    for key in [
        "/properties/sweep",
        "/properties/noise_sigma",
        "/properties/jitter_position_mm",
        "/properties/min_area_px",
        "/properties/probe_counts",
        "/properties/descend_fraction",
        "/properties/forgetting",
        "/properties/initial_radius_px",
        "/properties/outlier_px",
        "/properties/pacing_ms",
    ] {
        assert!(seen(key), "no {key} in the schema");
    }
    assert!(props.len() > 150, "only {} keys", props.len());
}

#[test]
fn estimators_and_laws_are_one_of_the_registered_kinds() {
    let schema = schema();
    let registry = registry();
    for (def, kinds) in [
        ("Estimator", registry.estimator_kinds()),
        ("Law", registry.law_kinds()),
    ] {
        let variants = schema["$defs"][def]["oneOf"].as_array().expect("oneOf");
        let consts: Vec<&str> = variants
            .iter()
            .map(|v| v["properties"]["kind"]["const"].as_str().expect("a kind"))
            .collect();
        assert_eq!(consts, kinds, "{def}");
        for v in variants {
            assert_eq!(v["required"][0], "kind");
            assert_eq!(v["additionalProperties"], false, "{v}");
        }
    }
    let qp = &schema["$defs"]["Law"]["oneOf"]
        .as_array()
        .expect("oneOf")
        .iter()
        .find(|v| v["title"] == "qp")
        .expect("the qp law")["properties"];
    assert!(qp["gain"]["description"].is_string() && qp["polish"]["type"] == "boolean");
}

fn compile(schema: Value) -> (boon::Schemas, boon::SchemaIndex) {
    let mut schemas = boon::Schemas::new();
    let mut compiler = boon::Compiler::new();
    compiler
        .add_resource("urn:uvs:config", schema)
        .expect("the schema loads");
    let index = compiler
        .compile("urn:uvs:config", &mut schemas)
        .expect("the schema is a valid JSON Schema");
    (schemas, index)
}

fn json(toml_text: &str) -> Value {
    let table: toml::Table = toml_text.parse().expect("TOML");
    serde_json::to_value(table).expect("JSON")
}

#[test]
fn the_shipped_configs_satisfy_the_schema_and_typos_do_not() {
    let (schemas, index) = compile(schema());
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("configs/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 8, "{files:?}");
    assert!(
        files.iter().any(|f| f.ends_with("scene-variety.toml")),
        "{files:?}"
    );
    for file in &files {
        let text = std::fs::read_to_string(file).expect("read");
        if let Err(e) = schemas.validate(&json(&text), index) {
            panic!("{}: {e}", file.display());
        }
        // So does the resolved config (`uvs config show`, a run's config.toml).
        let resolved = config::load_file_with(&registry(), file, &[]).expect("loads");
        let resolved = toml::to_string_pretty(&resolved).expect("TOML");
        if let Err(e) = schemas.validate(&json(&resolved), index) {
            panic!("{} resolved: {e}\n{resolved}", file.display());
        }
    }
    let base = std::fs::read_to_string(dir.join("paper-triangles.toml")).expect("read");
    for (from, to) in [
        ("trials = 200", "trails = 200"),
        ("tolerance_px = 1.0", "tolerance_px = \"one\""),
        ("kind = \"three-probe\"", "kind = \"four-probe\""),
        ("descend_fraction = 0.5", "descend_fractoin = 0.5"),
        ("kind = \"sim\"", "kind = \"sim\"\nnoise = 3"),
        (
            "kind = \"sim\"",
            "kind = \"sim\"\nvary = { elevaton_deg = [20, 40] }",
        ),
        (
            "kind = \"sim\"",
            "kind = \"sim\"\nvary = { elevation_deg = 30 }",
        ),
    ] {
        assert!(base.contains(from), "{from}");
        let bad = base.replace(from, to);
        assert!(
            schemas.validate(&json(&bad), index).is_err(),
            "{to:?} passed the schema"
        );
    }
}

#[test]
fn uvs_config_schema_prints_it() {
    let out = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["config", "schema"])
        .output()
        .expect("uvs runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(printed, schema());
    assert_eq!(
        printed["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
}
