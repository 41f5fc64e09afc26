//! Writing a run's folder: summary.json, trials.jsonl and the resolved config.

use crate::config::ExperimentConfig;
use crate::summary::Summary;
use crate::trial::TrialRecord;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A fresh folder `runs/<experiment>-<UTC time>` (with a suffix if taken).
pub fn fresh_run_dir(root: &Path, experiment: &str) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    let stamp = format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        (rem % 3600) / 60,
        rem % 60
    );
    let base = root.join(format!("{experiment}-{stamp}"));
    let mut dir = base.clone();
    let mut n = 1;
    while dir.exists() {
        n += 1;
        dir = PathBuf::from(format!("{}-{n}", base.display()));
    }
    dir
}

/// Days since 1970-01-01 -> (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Write summary.json, trials.jsonl and config.toml (the resolved config) into `dir`.
pub fn write(
    dir: &Path,
    config: &ExperimentConfig,
    summary: &Summary,
    records: &[TrialRecord],
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut json = serde_json::to_string_pretty(summary).map_err(std::io::Error::other)?;
    json.push('\n');
    std::fs::write(dir.join("summary.json"), json)?;
    let mut trials = std::io::BufWriter::new(std::fs::File::create(dir.join("trials.jsonl"))?);
    for r in records {
        serde_json::to_writer(&mut trials, r).map_err(std::io::Error::other)?;
        trials.write_all(b"\n")?;
    }
    trials.flush()?;
    let resolved = toml::to_string_pretty(config).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("config.toml"), resolved)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn civil_dates() {
        assert_eq!(super::civil_from_days(0), (1970, 1, 1));
        assert_eq!(super::civil_from_days(20_800), (2026, 12, 13));
    }
}
