//! A sweep run through the `uvs` binary: the shipped sweep config (shrunk with
//! `--set sweep=...`), split into shards and merged, and resumed from a cut-off
//! trials.jsonl, gives byte for byte what one uninterrupted run gives.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn uvs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uvs"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-sweep-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn run_to_end(args: &[&str]) {
    let out = uvs()
        .args(args)
        .arg("--quiet")
        .stdout(Stdio::null())
        .output()
        .expect("uvs runs");
    assert!(
        out.status.success(),
        "uvs {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn read(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file))
        .unwrap_or_else(|e| panic!("{}/{file}: {e}", dir.display()))
}

fn utf8(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

const SWEEP: &str =
    "sweep={ \"rig.render.noise_sigma\" = [1, 4], \"rig.cameras.jitter_position_mm\" = [20, 100] }";

#[test]
fn a_sweep_shards_merges_and_resumes_to_the_result_of_one_run() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sweep-noise.toml");
    let config = utf8(&config);
    let common = ["--set", "trials=3", "--set", SWEEP];
    let whole = scratch("whole");
    let mut args = vec!["run", config];
    args.extend(common);
    args.extend(["--out", utf8(&whole)]);
    run_to_end(&args);

    // 4 cells x 2 groups = 8 summary groups, each with its cell's conditions.
    let summary: serde_json::Value =
        serde_json::from_str(&read(&whole, "summary.json")).expect("summary.json");
    let groups = summary["groups"].as_array().expect("groups");
    assert_eq!(groups.len(), 8);
    assert_eq!(
        groups[0]["name"],
        "three-probe+decoupled [rig.cameras.jitter_position_mm=20, rig.render.noise_sigma=1]"
    );
    assert_eq!(
        groups[7]["conditions"],
        serde_json::json!({ "rig.cameras.jitter_position_mm": 100, "rig.render.noise_sigma": 4 })
    );
    assert!(groups.iter().all(|g| g["trials"] == 3));
    let lines = read(&whole, "trials.jsonl");
    assert_eq!(lines.lines().count(), 24);

    // Three shards, merged.
    let shards: Vec<PathBuf> = (0..3).map(|k| scratch(&format!("shard{k}"))).collect();
    for (k, dir) in shards.iter().enumerate() {
        let shard = format!("{k}/3");
        let mut args = vec!["run", config];
        args.extend(common);
        args.extend(["--shard", &shard, "--out", utf8(dir)]);
        run_to_end(&args);
    }
    let merged = scratch("merged");
    let out = uvs()
        .arg("merge")
        .args(&shards)
        .arg("--out")
        .arg(&merged)
        .output()
        .expect("uvs merge runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(read(&merged, "summary.json"), read(&whole, "summary.json"));
    assert_eq!(read(&merged, "trials.jsonl"), lines);
    // A shard short: merge names a missing arm.
    let out = uvs()
        .arg("merge")
        .args(&shards[..2])
        .arg("--out")
        .arg(scratch("partial"))
        .output()
        .expect("uvs merge runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("missing") && err.contains("rig.render.noise_sigma="),
        "{err}"
    );

    // A run killed after 10 trials (the 11th cut short mid-line), resumed.
    let killed = scratch("killed");
    std::fs::create_dir_all(&killed).expect("mkdir");
    std::fs::copy(whole.join("config.toml"), killed.join("config.toml")).expect("copy");
    let cut: Vec<&str> = lines.lines().collect();
    // Not the sorted order a run ends with: trials end in any order.
    let mut partial: String = cut
        .iter()
        .rev()
        .take(10)
        .map(|l| format!("{l}\n"))
        .collect();
    partial.push_str(&cut[3][..40]);
    std::fs::write(killed.join("trials.jsonl"), partial).expect("write");
    run_to_end(&["run", "--resume", utf8(&killed)]);
    assert_eq!(read(&killed, "summary.json"), read(&whole, "summary.json"));
    assert_eq!(read(&killed, "trials.jsonl"), lines);

    for d in shards.into_iter().chain([whole, merged, killed]) {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_bad_sweep_stops_the_run_before_any_trial() {
    let out_dir = scratch("bad");
    let out = uvs()
        .args([
            "run",
            "--quiet",
            "--set",
            "sweep={ \"rig.render.noise_sigma\" = [1, -1] }",
        ])
        .arg("--out")
        .arg(&out_dir)
        .output()
        .expect("uvs runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sweep.\"rig.render.noise_sigma\"") && err.contains("-1"),
        "{err}"
    );
    assert!(!out_dir.exists(), "nothing was started");
}
