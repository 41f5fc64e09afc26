//! `uvs replay`: a stored trial re-runs bit for bit from its seed; a tampered
//! record is caught field by field; with the `rerun` feature, replays and runs
//! write rerun recordings that hold the trial's scene, images and curves.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn uvs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(args)
        .output()
        .expect("uvs runs")
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-replay-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// One small run of the built-in paper-triangles experiment, shared by the tests.
fn run_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("run");
        let out = uvs(&["run", "--set", "trials=4", "--quiet", "--out", s(&dir)]);
        assert!(out.status.success(), "uvs run failed: {:?}", text(&out));
        dir
    })
}

fn records(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("trials.jsonl"))
        .expect("trials.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON record"))
        .collect()
}

fn record_of(dir: &Path, trial: u64) -> Value {
    records(dir)
        .into_iter()
        .find(|r| r["trial"] == trial)
        .expect("the trial's record")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read dir") {
        let entry = entry.expect("entry");
        std::fs::copy(entry.path(), to.join(entry.file_name())).expect("copy");
    }
}

#[test]
fn a_replayed_trial_is_identical_and_makes_the_same_moves() {
    let dir = run_dir();
    let stored = record_of(dir, 2);
    let out = uvs(&["replay", s(dir), "--trial", "2"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "replay failed: {stdout}{stderr}");
    let group = stored["group"].as_str().expect("group name");
    assert!(
        stdout.contains(&format!("trial 2 of {group}")) && stdout.contains("identical"),
        "{stdout}"
    );
    // The replay's moves, as printed, are the stored record's.
    let moves = format!(
        "{} moves + {} probes",
        stored["moves"], stored["probe_moves"]
    );
    assert!(stdout.contains(&moves), "expected {moves:?} in {stdout}");
    assert!(stored["moves"].as_u64().expect("moves") > 0);

    // Only the one group asked for.
    let out = uvs(&["replay", s(dir), "--trial", "2", "--group", group]);
    let (stdout, _) = text(&out);
    assert!(out.status.success(), "{stdout}");
    assert_eq!(stdout.matches("identical").count(), 1, "{stdout}");
}

#[test]
fn a_tampered_record_is_reported_field_by_field_and_fails() {
    let dir = scratch("tampered");
    copy_dir(run_dir(), &dir);
    let path = dir.join("trials.jsonl");
    let mut lines = Vec::new();
    let mut stored_moves = 0;
    for mut r in records(&dir) {
        if r["trial"] == 1 {
            stored_moves = r["moves"].as_u64().expect("moves");
            r["moves"] = Value::from(stored_moves + 3);
            r["error_mm"][1] = Value::from(123.456);
        }
        lines.push(serde_json::to_string(&r).expect("json"));
    }
    std::fs::write(&path, lines.join("\n") + "\n").expect("write");

    let out = uvs(&["replay", s(&dir), "--trial", "1"]);
    let (stdout, stderr) = text(&out);
    assert!(
        !out.status.success(),
        "a tampered record must fail: {stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "moves: stored {}, replayed {stored_moves}",
            stored_moves + 3
        )),
        "{stdout}"
    );
    assert!(stdout.contains("error_mm[1]: stored 123.456"), "{stdout}");
    assert!(stdout.contains("2 fields differ"), "{stdout}");
    assert!(stderr.contains("did not replay identically"), "{stderr}");

    // The untouched trials of the same folder still replay.
    let out = uvs(&["replay", s(&dir), "--trial", "3"]);
    assert!(out.status.success(), "{:?}", text(&out));
}

#[test]
fn every_arm_of_a_sweep_replays_with_its_cells_config() {
    let dir = scratch("sweep");
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/sweep-noise.toml");
    let out = uvs(&[
        "run",
        config,
        "--set",
        "trials=2",
        "--quiet",
        "--out",
        s(&dir),
    ]);
    assert!(out.status.success(), "{:?}", text(&out));
    let arms: Vec<String> = records(&dir)
        .into_iter()
        .filter(|r| r["trial"] == 1)
        .map(|r| r["group"].as_str().expect("name").to_string())
        .collect();
    assert!(arms.len() > 2, "{arms:?}");
    let out = uvs(&["replay", s(&dir), "--trial", "1"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert_eq!(
        stdout.matches(": identical").count(),
        arms.len(),
        "{stdout}"
    );
    // One arm of the noisiest cell, by its name: it runs with that cell's noise.
    let last = arms.last().expect("an arm");
    assert!(last.contains('['), "{last}");
    let out = uvs(&["replay", s(&dir), "--trial", "1", "--group", last]);
    let (stdout, _) = text(&out);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains(&format!("of {last} (seed")), "{stdout}");
}

#[test]
fn missing_trials_and_groups_are_named() {
    let dir = run_dir();
    let out = uvs(&["replay", s(dir), "--trial", "99"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("trials.jsonl") && stderr.contains("no record of trial 99"),
        "{stderr}"
    );
    let out = uvs(&["replay", s(dir), "--trial", "1", "--group", "nope"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(
        stderr.contains("config.toml") && stderr.contains("no group \"nope\""),
        "{stderr}"
    );
    let out = uvs(&["replay", "/nonexistent/run", "--trial", "0"]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("/nonexistent/run/config.toml"), "{stderr}");
}

#[cfg(not(feature = "rerun"))]
#[test]
fn rerun_without_the_feature_says_so() {
    let dir = run_dir();
    let file = scratch("nofeature.rrd");
    let out = uvs(&["replay", s(dir), "--trial", "0", "--rerun", s(&file)]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("built without rerun"), "{stderr}");
    assert!(!file.exists());
}

#[cfg(feature = "rerun")]
#[test]
fn a_replay_writes_a_recording_of_the_trial() {
    use uvs_recording as recording;
    let dir = run_dir();
    let stored = record_of(dir, 2);
    let file = scratch("replay.rrd");
    let out = uvs(&["replay", s(dir), "--trial", "2", "--rerun", s(&file)]);
    assert!(out.status.success(), "{:?}", text(&out));
    let size = std::fs::metadata(&file).expect("the .rrd exists").len();
    // At least one pair of 768 x 576 images per capture, and there are several.
    assert!(size > 1_000_000, "{size} bytes");

    let contents = recording::contents(&file).expect("the recording reads back");
    assert!(
        contents.timelines.contains("step") && contents.timelines.contains("move"),
        "{:?}",
        contents.timelines
    );
    let rows = |suffix: &str| {
        contents
            .rows
            .iter()
            .find(|(path, _)| path.contains("trial_2") && path.ends_with(suffix))
            .map(|(_, n)| *n)
            .unwrap_or_else(|| panic!("no entity */trial_2{suffix} in {:?}", contents.rows.keys()))
    };
    for side in ["left", "right"] {
        let base = format!("/world/cameras/{side}");
        assert!(rows(&base) > 0);
        assert!(rows(&format!("{base}/image")) > 0);
        assert!(rows(&format!("{base}/image/features")) > 0);
        assert!(rows(&format!("{base}/image/truth")) > 0);
    }
    for entity in [
        "/world/hand",
        "/world/target",
        "/world/hand_path",
        "/jacobian/estimate",
        "/jacobian/estimate/J00",
        "/jacobian/true/J00",
        "/jacobian/relative_error",
        "/error/image_px/e0",
        "/error/image_px/norm",
        "/decision",
        "/outcome",
    ] {
        assert!(rows(entity) > 0, "{entity}");
    }
    // One true error per state the record scored: the start and after every
    // move; the triangles are drawn in 3-D at each of them.
    let scored = stored["error_mm"].as_array().expect("error_mm").len();
    assert_eq!(rows("/error/true_mm"), scored);
    assert_eq!(rows("/world/scene/target"), scored);
    assert_eq!(rows("/world/scene/hand"), scored);
    // One image per capture, as the record's vision counts (two images a
    // capture), and the pinhole logged once, statically, beside them; at
    // least a capture per move and the one the task finished on (unless the
    // trial ended in a collision or a rig failure right after a move).
    let images: u64 = stored["vision"]
        .as_object()
        .expect("vision")
        .values()
        .map(|v| v.as_u64().expect("count"))
        .sum();
    let moves =
        stored["moves"].as_u64().expect("moves") + stored["probe_moves"].as_u64().expect("probes");
    let outcome = stored["outcome"].as_str().expect("outcome");
    let last = u64::from(!["collided", "rig-failed"].contains(&outcome));
    let captures = rows("/world/cameras/left/image") as u64 - 1;
    assert_eq!(captures, images / 2, "{outcome}");
    assert!(
        captures >= 1 + moves + last,
        "{outcome}: {captures} captures"
    );
}

#[cfg(feature = "rerun")]
#[test]
fn a_run_records_its_first_trials() {
    use uvs_recording as recording;
    let dir = scratch("run-rerun");
    let file = scratch("run.rrd");
    let out = uvs(&[
        "run",
        "--set",
        "trials=3",
        "--quiet",
        "--out",
        s(&dir),
        "--rerun",
        s(&file),
        "--rerun-trials",
        "2",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(stdout.contains("recorded 2 trials"), "{stdout}");
    assert!(!stderr.contains("warning"), "{stderr}");
    let contents = recording::contents(&file).expect("the recording reads back");
    let has = |trial: &str| contents.rows.keys().any(|p| p.contains(trial));
    assert!(has("trial_0") && has("trial_1") && !has("trial_2"));
}

/// `uvs run CONFIG --rerun FILE` with `--set`s, into a fresh folder named
/// `name`; its stdout, the folder and the recording's contents.
#[cfg(feature = "rerun")]
fn run_recorded(
    name: &str,
    config: &str,
    set: &[&str],
) -> (String, PathBuf, uvs_recording::Contents) {
    let dir = scratch(name);
    let file = scratch(&format!("{name}.rrd"));
    let mut args = vec!["run", config, "--quiet", "--out", s(&dir)];
    args.extend(set.iter().flat_map(|kv| ["--set", kv]));
    args.extend(["--rerun", s(&file), "--rerun-trials", "1"]);
    let out = uvs(&args);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(!stderr.contains("warning"), "{stderr}");
    let contents = uvs_recording::contents(&file).expect("the recording reads back");
    (stdout, dir, contents)
}

#[cfg(feature = "rerun")]
#[test]
fn a_sweep_run_records_its_first_arm_under_the_summarys_name() {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/sweep-noise.toml");
    let (stdout, dir, contents) = run_recorded("sweep-rerun", config, &["trials=1"]);
    // The first arm is the first cell's first group, named as in summary.json.
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"),
    )
    .expect("summary JSON");
    let first = summary["groups"][0]["name"].as_str().expect("a group name");
    assert!(first.contains('['), "{first}");
    assert!(
        stdout.contains(&format!("recorded 1 trials of {first} in")),
        "{stdout}"
    );
    // Recorded under that name (beside rerun's own `/__properties`), re-run
    // with that cell's config (another config would differ from the sweep's
    // record and warn).
    let root = uvs_recording::trial_root(first, 0).to_string();
    assert!(
        contents
            .rows
            .keys()
            .all(|p| p.starts_with(&root) || p.starts_with("/__")),
        "{root} vs {:?}",
        contents.rows.keys()
    );
    assert!(
        contents
            .rows
            .contains_key(&format!("{root}/world/scene/target"))
    );
}

#[cfg(feature = "rerun")]
#[test]
fn a_stacking_recording_draws_the_blocks_and_the_gripper() {
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/paper-stacking.toml"
    );
    let (stdout, _, contents) = run_recorded("stacking-rerun", config, &["trials=1"]);
    assert!(stdout.contains("recorded 1 trials"), "{stdout}");
    let rows = |name: &str| {
        contents
            .rows
            .iter()
            .find(|(p, _)| p.ends_with(&format!("/trial_0/world/scene/{name}")))
            .map_or(0, |(_, n)| *n)
    };
    for name in [
        "block_0", "block_1", "block_2", "pad_0", "pad_1", "finger_0", "finger_1", "palm",
    ] {
        assert!(rows(name) > 1, "{name}: {:?}", contents.rows.keys());
    }
    assert_eq!(rows("block_3"), 0);
}
