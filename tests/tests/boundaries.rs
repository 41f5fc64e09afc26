//! The crate graph is the ground-truth wall. The crates that decide moves
//! (vision, estimators, controllers, and the tasks that hold them) cannot
//! name the simulator, where the truth lives: they do not depend on
//! `uvs-rigs`, and the tasks see a rig only through `uvs-rig-api`. The graph
//! is read with `cargo metadata`, so this is what cargo builds, not a guess
//! from the text of the manifests.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Each workspace crate and the workspace crates it may depend on (normal
/// and build dependencies; dev-dependencies only reach tests). A new crate
/// must be placed here.
const ALLOWED: &[(&str, &[&str])] = &[
    // The parameter vocabulary every component shares, below the leaves.
    ("uvs-params", &[]),
    ("uvs-vision", &["uvs-params"]),
    ("uvs-estimators", &["uvs-params"]),
    ("uvs-controllers", &["uvs-params"]),
    ("uvs-rig-api", &[]),
    ("uvs-rigs", &["uvs-rig-api", "uvs-params"]),
    (
        "uvs-tasks",
        &[
            "uvs-params",
            "uvs-rig-api",
            "uvs-vision",
            "uvs-estimators",
            "uvs-controllers",
        ],
    ),
    (
        "uvs-experiments",
        &[
            "uvs-params",
            "uvs-vision",
            "uvs-estimators",
            "uvs-controllers",
            "uvs-rigs",
            "uvs-tasks",
        ],
    ),
    ("uvs-recording", &["uvs-experiments", "uvs-tasks"]),
    (
        "uvs-law-trust-region",
        &["uvs-params", "uvs-experiments", "uvs-controllers"],
    ),
    (
        "uvs-cli",
        &[
            "uvs-experiments",
            "uvs-rigs",
            "uvs-law-trust-region",
            "uvs-recording",
        ],
    ),
    ("uvs-tests", &[]),
];

/// Every workspace crate and its workspace dependencies (not dev), from `cargo metadata`.
fn workspace_graph() -> BTreeMap<String, BTreeSet<String>> {
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata is JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let members: BTreeSet<String> = packages
        .iter()
        .filter_map(|p| p["name"].as_str().map(String::from))
        .collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .filter(|d| d["kind"].as_str() != Some("dev"))
                .filter_map(|d| d["name"].as_str())
                .filter(|name| members.contains(*name))
                .map(String::from)
                .collect();
            (p["name"].as_str().expect("name").to_string(), deps)
        })
        .collect()
}

#[test]
fn every_crate_depends_only_on_the_crates_its_layer_allows() {
    let graph = workspace_graph();
    let allowed: BTreeMap<&str, BTreeSet<String>> = ALLOWED
        .iter()
        .map(|(k, deps)| (*k, deps.iter().map(|d| d.to_string()).collect()))
        .collect();
    assert!(graph.len() >= 10, "cargo metadata saw {graph:?}");
    for (krate, deps) in &graph {
        let Some(ok) = allowed.get(krate.as_str()) else {
            panic!("{krate} is not in ALLOWED: place it in the layering first");
        };
        assert_eq!(deps, ok, "{krate}'s workspace dependencies");
    }
}

/// Everything `krate` reaches through normal dependencies.
fn reachable(graph: &BTreeMap<String, BTreeSet<String>>, krate: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![krate.to_string()];
    while let Some(k) = todo.pop() {
        for d in graph.get(&k).into_iter().flatten() {
            if seen.insert(d.clone()) {
                todo.push(d.clone());
            }
        }
    }
    seen
}

#[test]
fn nothing_in_the_control_path_reaches_the_simulator() {
    let graph = workspace_graph();
    for krate in [
        "uvs-vision",
        "uvs-estimators",
        "uvs-controllers",
        "uvs-rig-api",
        "uvs-tasks",
    ] {
        let reach = reachable(&graph, krate);
        for forbidden in ["uvs-rigs", "uvs-experiments"] {
            assert!(
                !reach.contains(forbidden),
                "{krate} reaches {forbidden}: it could see ground truth ({reach:?})"
            );
        }
    }
    // The leaf crates do not know each other: they share only the
    // parameter vocabulary, which itself depends on no uvs crate.
    assert!(reachable(&graph, "uvs-params").is_empty());
    for leaf in [
        "uvs-vision",
        "uvs-estimators",
        "uvs-controllers",
        "uvs-rig-api",
    ] {
        let reach = reachable(&graph, leaf);
        assert!(
            reach.iter().all(|c| c == "uvs-params"),
            "{leaf} depends on a uvs crate other than uvs-params: {reach:?}"
        );
    }
}
