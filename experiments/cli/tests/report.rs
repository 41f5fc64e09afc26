//! `uvs report`: figures and report.md from a real run folder, checked for
//! what they must hold; clear errors for a broken folder.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

fn uvs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uvs"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-report-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    uvs()
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("uvs runs")
}

fn ok(args: &[&std::ffi::OsStr]) {
    let out = run(args);
    assert!(
        out.status.success(),
        "uvs {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// One compare-estimators run (8 trials) shared by the tests of this file.
fn compare_estimators() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("ce");
        let config =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/compare-estimators.toml");
        ok(&[
            "run".as_ref(),
            config.as_os_str(),
            "--set".as_ref(),
            "trials=8".as_ref(),
            "--quiet".as_ref(),
            "--out".as_ref(),
            dir.as_os_str(),
        ]);
        dir
    })
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn group_names(dir: &Path) -> Vec<String> {
    let summary: serde_json::Value =
        serde_json::from_str(&read(&dir.join("summary.json"))).expect("summary.json is JSON");
    summary["groups"]
        .as_array()
        .expect("groups")
        .iter()
        .map(|g| g["name"].as_str().expect("a name").to_string())
        .collect()
}

/// The `width="W" height="H"` of an SVG's root element.
fn svg_size(svg: &str) -> (u32, u32) {
    let attr = |name: &str| -> u32 {
        let start = svg.find(&format!("{name}=\"")).expect("size attribute") + name.len() + 2;
        svg[start..]
            .split('"')
            .next()
            .and_then(|v| v.parse().ok())
            .expect("a number")
    };
    (attr("width"), attr("height"))
}

/// Check a figure pair: the PNG decodes, has the SVG's size, is not blank
/// (several colours, varied pixels); the SVG holds every `text`.
fn check_figure(dir: &Path, stem: &str, texts: &[&str]) {
    let svg = read(&dir.join(format!("{stem}.svg")));
    for t in texts {
        assert!(svg.contains(t), "{stem}.svg lacks {t:?}");
    }
    let png = image::open(dir.join(format!("{stem}.png")))
        .unwrap_or_else(|e| panic!("{stem}.png: {e}"))
        .to_rgb8();
    assert_eq!(
        png.dimensions(),
        svg_size(&svg),
        "{stem}: PNG and SVG sizes"
    );
    assert!(
        png.width() >= 800 && png.height() >= 500,
        "{stem}: too small"
    );
    let colours: BTreeSet<[u8; 3]> = png.pixels().map(|p| p.0).collect();
    assert!(
        colours.len() >= 8,
        "{stem}.png has {} colours",
        colours.len()
    );
    let grey: Vec<f64> = png
        .pixels()
        .map(|p| p.0.iter().map(|&c| f64::from(c)).sum::<f64>() / 3.0)
        .collect();
    let mean = grey.iter().sum::<f64>() / grey.len() as f64;
    let var = grey.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / grey.len() as f64;
    assert!(var > 50.0, "{stem}.png is nearly blank (variance {var})");
    // Dark pixels: text, axes and lines are drawn, not only the background.
    let dark = grey.iter().filter(|g| **g < 100.0).count();
    assert!(dark > 2000, "{stem}.png has {dark} dark pixels");
}

#[test]
fn report_on_compare_estimators_has_every_figure_and_table_row() {
    let dir = compare_estimators();
    let out = scratch("ce-report");
    ok(&[
        "report".as_ref(),
        dir.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let names = group_names(dir);
    assert_eq!(names.len(), 4);
    let mut with_names: Vec<&str> = names.iter().map(String::as_str).collect();
    with_names.extend(["move number", "true 3-D error (mm)"]);
    check_figure(&out, "error-vs-move", &with_names);
    let mut with_names: Vec<&str> = names.iter().map(String::as_str).collect();
    with_names.extend(["final error (mm)", "trials", "success ≤ 2 mm"]);
    check_figure(&out, "final-error-hist", &with_names);
    let swept: Vec<_> = std::fs::read_dir(&out)
        .expect("the report folder")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("success-vs-"))
        .collect();
    assert!(swept.is_empty(), "nothing was swept, yet {swept:?}");

    let md = read(&out.join("report.md"));
    assert!(md.starts_with("# compare-estimators\n"), "{md}");
    for name in &names {
        let rows = md
            .lines()
            .filter(|l| l.starts_with(&format!("| {name} | ")) && l.contains(" % ("))
            .count();
        assert_eq!(rows, 1, "results rows for {name}");
    }
    assert!(md.contains("No conditions were swept"), "{md}");
    let mut links = 0;
    for piece in md.split("](").skip(1) {
        let target = piece.split(')').next().expect("a link target");
        assert!(
            !target.contains('/') && out.join(target).is_file(),
            "report.md links to {target}, not a file beside it"
        );
        links += 1;
    }
    assert_eq!(links, 4, "two figures, PNG embedded and SVG linked");
}

#[test]
fn the_same_folder_gives_the_same_bytes() {
    let dir = compare_estimators();
    let (a, b) = (scratch("same-a"), scratch("same-b"));
    for out in [&a, &b] {
        ok(&[
            "report".as_ref(),
            dir.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ]);
    }
    let files: Vec<_> = std::fs::read_dir(&a)
        .expect("a report")
        .map(|e| e.expect("an entry").file_name())
        .collect();
    assert_eq!(files.len(), 5, "{files:?}");
    for f in files {
        let (x, y) = (
            std::fs::read(a.join(&f)).expect("a"),
            std::fs::read(b.join(&f)).expect("b"),
        );
        assert!(x == y, "{f:?} differs between two reports of one folder");
    }
}

fn copy_run(from: &Path, name: &str, skip: &str) -> PathBuf {
    let to = scratch(name);
    std::fs::create_dir_all(&to).expect("a scratch folder");
    for f in ["summary.json", "trials.jsonl", "config.toml"] {
        if f != skip {
            std::fs::copy(from.join(f), to.join(f)).expect("copy");
        }
    }
    to
}

#[test]
fn a_broken_folder_fails_naming_the_file_and_line() {
    let dir = compare_estimators();
    let missing = copy_run(dir, "no-trials", "trials.jsonl");
    let out = run(&["report".as_ref(), missing.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!("{}", missing.join("trials.jsonl").display())),
        "{err}"
    );
    assert!(!missing.join("report.md").exists());

    let bad = copy_run(dir, "bad-line", "");
    let text = read(&bad.join("trials.jsonl"));
    let mut lines: Vec<&str> = text.lines().collect();
    lines[2] = "{\"group\": \"three-probe+decoupled\", \"trial\": ";
    std::fs::write(bad.join("trials.jsonl"), lines.join("\n") + "\n").expect("write");
    let out = run(&["report".as_ref(), bad.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("trials.jsonl:3:"), "{err}");

    let bad = copy_run(dir, "bad-config", "");
    std::fs::write(
        bad.join("config.toml"),
        read(&bad.join("config.toml")).replacen("seed = 1", "seed = \"one\"", 1),
    )
    .expect("write");
    let out = run(&["report".as_ref(), bad.as_os_str()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("config.toml:2:"), "{err}");
}

/// A swept folder made from the real run: every group copied into two cells
/// of a condition, the second cell with its successes turned into failures.
/// The success figure must exist and show both arms; report.md must have the
/// cell table.
#[test]
fn a_swept_folder_gets_a_success_plot_per_key() {
    let dir = compare_estimators();
    let swept = scratch("swept");
    std::fs::create_dir_all(&swept).expect("a scratch folder");
    std::fs::copy(dir.join("config.toml"), swept.join("config.toml")).expect("copy");
    let key = "rig.render.noise_sigma";
    let mut summary: serde_json::Value =
        serde_json::from_str(&read(&dir.join("summary.json"))).expect("JSON");
    let groups = summary["groups"].as_array().expect("groups").clone();
    let mut cells = Vec::new();
    let mut trials = String::new();
    let records = read(&dir.join("trials.jsonl"));
    for (sigma, fail) in [(0.5, false), (2.0, true)] {
        for g in &groups {
            let mut g = g.clone();
            let base = g["name"].as_str().expect("name").to_string();
            let name = format!("{base} [{key}={sigma}]");
            g["name"] = name.clone().into();
            g["conditions"] = serde_json::json!({ key: sigma });
            if fail {
                g["succeeded"] = 0.into();
                g["success_rate"] = 0.0.into();
            }
            cells.push(g);
            for line in records.lines() {
                let mut r: serde_json::Value = serde_json::from_str(line).expect("a record");
                if r["group"] == base.as_str() {
                    r["group"] = name.clone().into();
                    trials.push_str(&r.to_string());
                    trials.push('\n');
                }
            }
        }
    }
    summary["groups"] = cells.into();
    std::fs::write(swept.join("summary.json"), summary.to_string()).expect("write");
    std::fs::write(swept.join("trials.jsonl"), trials).expect("write");
    ok(&["report".as_ref(), swept.as_os_str()]);

    let names = group_names(dir);
    let mut texts: Vec<&str> = names.iter().map(String::as_str).collect();
    texts.extend([key, "success rate", "0.5", "2"]);
    check_figure(&swept, &format!("success-vs-{key}"), &texts);
    check_figure(
        &swept,
        "error-vs-move",
        &["noise_sigma=0.5", "noise_sigma=2"],
    );
    let md = read(&swept.join("report.md"));
    assert!(md.contains(&format!("Swept conditions: `{key}`")), "{md}");
    assert!(md.contains(&format!("](success-vs-{key}.png)")), "{md}");
    // The cell table: the failing cell shows 0 % for every arm.
    let row = md
        .lines()
        .find(|l| l.starts_with("| 2.0 | "))
        .expect("the noise 2 row of the cell table");
    assert_eq!(row.matches("| 0.0 %").count(), 4, "{row}");
}

/// A real `[sweep]` run (the shipped sweep-noise config, 2 trials per cell):
/// one success plot per swept key, the arms named by their `[[groups]]` name,
/// one row per cell in the report's cell table.
#[test]
fn a_real_sweep_gets_a_success_plot_per_swept_key() {
    let dir = scratch("sweep-noise");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sweep-noise.toml");
    ok(&[
        "run".as_ref(),
        config.as_os_str(),
        "--set".as_ref(),
        "trials=2".as_ref(),
        "--quiet".as_ref(),
        "--out".as_ref(),
        dir.as_os_str(),
    ]);
    ok(&["report".as_ref(), dir.as_os_str()]);
    let summary: serde_json::Value =
        serde_json::from_str(&read(&dir.join("summary.json"))).expect("JSON");
    let groups = summary["groups"].as_array().expect("groups");
    let keys: BTreeSet<String> = groups
        .iter()
        .flat_map(|g| g["conditions"].as_object().expect("conditions").keys())
        .cloned()
        .collect();
    let cells: BTreeSet<String> = groups.iter().map(|g| g["conditions"].to_string()).collect();
    assert!(keys.len() >= 2 && cells.len() >= 4, "{keys:?} {cells:?}");
    let arms = ["three-probe+decoupled", "broyden+decoupled"];
    for key in &keys {
        let mut texts = arms.to_vec();
        texts.push(key);
        check_figure(&dir, &format!("success-vs-{key}"), &texts);
    }
    let md = read(&dir.join("report.md"));
    let table = md
        .split("### Success rate by cell\n\n")
        .nth(1)
        .expect("the cell table");
    let rows = table
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .count();
    assert_eq!(rows, cells.len(), "{table}");
    assert!(
        table
            .lines()
            .next()
            .is_some_and(|h| arms.iter().all(|a| h.contains(a))),
        "{table}"
    );
}
