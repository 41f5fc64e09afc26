//! Never lose a run: kill `uvs run` at a random moment, resume it, and get
//! exactly what an uninterrupted run gives; split a sweep into shards and merge.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn uvs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uvs"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn run_to_end(args: &[&str]) {
    let status = uvs()
        .args(args)
        .arg("--quiet")
        .stdout(Stdio::null())
        .status()
        .expect("uvs runs");
    assert!(status.success(), "uvs {args:?} failed");
}

fn read(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file))
        .unwrap_or_else(|e| panic!("{}/{file}: {e}", dir.display()))
}

#[test]
fn a_killed_run_resumes_to_the_uninterrupted_result() {
    let (whole, killed) = (scratch("whole"), scratch("killed"));
    // Long enough that the kill below lands mid-run (about 8 trials a
    // second on two cores), short enough for CI.
    let trials = "trials=400";
    // A moment somewhere in the run, different each time the test runs.
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let delay = Duration::from_millis(1500 + u64::from(nanos % 15_000));
    let mut child = uvs()
        .args(["run", "--set", trials, "--quiet", "--out"])
        .arg(&killed)
        .stdout(Stdio::null())
        .spawn()
        .expect("uvs starts");
    let start = Instant::now();
    while start.elapsed() < delay && child.try_wait().expect("child state").is_none() {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL"); // no chance to clean up
    let _ = child.wait();
    let before = read(&killed, "trials.jsonl").lines().count();
    eprintln!("killed after {delay:?} with {before} trials written");

    run_to_end(&["run", "--resume", killed.to_str().expect("utf-8 path")]);
    run_to_end(&[
        "run",
        "--set",
        trials,
        "--out",
        whole.to_str().expect("utf-8 path"),
    ]);
    assert_eq!(read(&killed, "summary.json"), read(&whole, "summary.json"));
    let lines = read(&killed, "trials.jsonl");
    assert_eq!(
        lines,
        read(&whole, "trials.jsonl"),
        "same records, same order"
    );
    let mut seen = std::collections::BTreeSet::new();
    for line in lines.lines() {
        let v: serde_json::Value = serde_json::from_str(line).expect("a record");
        assert!(
            seen.insert((v["group"].to_string(), v["trial"].as_u64())),
            "duplicate: {line}"
        );
    }
    assert_eq!(seen.len(), 400, "no trial lost");
    for d in [whole, killed] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn shards_merge_into_the_summary_of_one_run() {
    let whole = scratch("one");
    let config = "experiments/configs/compare-estimators.toml";
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let config = root.join(config);
    let config = config.to_str().expect("utf-8 path");
    run_to_end(&[
        "run",
        config,
        "--set",
        "trials=12",
        "--out",
        whole.to_str().expect("utf-8"),
    ]);
    let shards: Vec<PathBuf> = (0..4).map(|k| scratch(&format!("shard{k}"))).collect();
    for (k, dir) in shards.iter().enumerate() {
        let shard = format!("{k}/4");
        run_to_end(&[
            "run",
            config,
            "--set",
            "trials=12",
            "--shard",
            &shard,
            "--out",
            dir.to_str().expect("utf-8"),
        ]);
    }
    let merged = scratch("merged");
    let mut merge = uvs();
    merge
        .arg("merge")
        .args(&shards)
        .arg("--out")
        .arg(&merged)
        .stdout(Stdio::null());
    assert!(merge.status().expect("uvs merge runs").success());
    assert_eq!(
        read(&merged, "summary.json"),
        read(&whole, "summary.json"),
        "byte for byte"
    );
    assert_eq!(read(&merged, "trials.jsonl"), read(&whole, "trials.jsonl"));
    // Three shards of four are not the whole sweep: merge says what is missing.
    let out = uvs()
        .arg("merge")
        .args(&shards[..3])
        .arg("--out")
        .arg(scratch("partial"))
        .output()
        .expect("uvs merge runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing"));
    for d in shards.into_iter().chain([whole, merged]) {
        let _ = std::fs::remove_dir_all(d);
    }
}
