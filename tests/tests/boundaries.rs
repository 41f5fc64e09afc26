//! The control path cannot see ground truth: the crates that decide moves
//! (controllers, estimators, vision) do not depend on the rigs crate, where the
//! simulator's truth lives, and the task interface receives no rig.

use std::path::Path;

fn dependencies(krate: &str) -> String {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(krate)
        .join("Cargo.toml");
    let text = std::fs::read_to_string(&manifest)
        .unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
    // Everything from [dependencies] to the next table.
    let start = text.find("[dependencies]").unwrap_or(text.len());
    let rest = &text[start..];
    let end = rest[1..].find("\n[").map_or(rest.len(), |i| i + 1);
    rest[..end].to_string()
}

#[test]
fn control_crates_do_not_depend_on_rigs_or_experiments() {
    for krate in ["controllers", "estimators", "vision"] {
        let deps = dependencies(krate);
        assert!(
            deps.contains("nalgebra"),
            "{krate}: could not read its dependencies: {deps}"
        );
        for forbidden in ["uvs-rigs", "uvs-experiments"] {
            assert!(
                !deps.contains(forbidden),
                "{krate} depends on {forbidden}: it could reach ground truth"
            );
        }
    }
}

#[test]
fn the_task_interface_takes_observations_and_counts_only() {
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/src/tasks");
    for entry in std::fs::read_dir(&source).expect("tasks folder") {
        let path = entry.expect("entry").path();
        let text = std::fs::read_to_string(&path).expect("readable");
        for forbidden in [
            "GroundTruth",
            "SimRig",
            "true_jacobian",
            "hand_point_mm",
            "target_point_mm",
        ] {
            assert!(
                !text.contains(forbidden),
                "{} mentions {forbidden}",
                path.display()
            );
        }
    }
}
