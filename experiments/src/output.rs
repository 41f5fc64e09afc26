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

/// Why a run folder could not be used.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A line of trials.jsonl is not a trial record.
    #[error("{path}:{line}: not a trial record: {message}")]
    BadRecord {
        /// The file.
        path: String,
        /// 1-based line.
        line: usize,
        /// What the parser said.
        message: String,
    },
    /// The folder already holds trials of a run.
    #[error(
        "{0} already holds trials; continue it with `uvs run --resume {0}` or choose another --out"
    )]
    NotEmpty(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + '_ {
    move |source| RunDirError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// A run's folder: `config.toml` (the resolved config, written first, so the
/// run can be resumed), `shard` (when the run is one share of a sweep),
/// `trials.jsonl` (one record appended and flushed as each trial ends) and, at
/// the end, `summary.json` with trials.jsonl rewritten in (group, trial) order.
#[derive(Debug, Clone)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Start a run in `path` (created if needed; refused if it already holds trials).
    pub fn create(
        path: &Path,
        config: &ExperimentConfig,
        shard: Option<crate::sweep::Shard>,
    ) -> Result<Self, RunDirError> {
        let dir = Self {
            path: path.to_path_buf(),
        };
        let trials = dir.trials_path();
        if trials.metadata().is_ok_and(|m| m.len() > 0) {
            return Err(RunDirError::NotEmpty(path.display().to_string()));
        }
        std::fs::create_dir_all(path).map_err(io_err(path))?;
        let resolved = toml::to_string_pretty(config).map_err(|e| RunDirError::Io {
            path: dir.config_path().display().to_string(),
            source: std::io::Error::other(e),
        })?;
        std::fs::write(dir.config_path(), resolved).map_err(io_err(&dir.config_path()))?;
        let shard_path = path.join("shard");
        match shard {
            Some(s) => {
                std::fs::write(&shard_path, format!("{s}\n")).map_err(io_err(&shard_path))?
            }
            None => {
                let _ = std::fs::remove_file(&shard_path);
            }
        }
        std::fs::write(&trials, b"").map_err(io_err(&trials))?;
        Ok(dir)
    }

    /// An existing run folder.
    pub fn open(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
        }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The resolved config the run was started with.
    pub fn config_path(&self) -> PathBuf {
        self.path.join("config.toml")
    }

    fn trials_path(&self) -> PathBuf {
        self.path.join("trials.jsonl")
    }

    /// The share of the sweep this run holds, if it is a shard.
    pub fn shard(&self) -> Result<Option<crate::sweep::Shard>, RunDirError> {
        let path = self.path.join("shard");
        match std::fs::read_to_string(&path) {
            Ok(text) => text
                .trim()
                .parse()
                .map(Some)
                .map_err(|message| RunDirError::BadRecord {
                    path: path.display().to_string(),
                    line: 1,
                    message,
                }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&path)(e)),
        }
    }

    /// The trials recorded so far. A last line cut short by a kill is dropped
    /// (and cut from the file); any other bad line is an error naming it.
    pub fn records(&self) -> Result<Vec<TrialRecord>, RunDirError> {
        let path = self.trials_path();
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(io_err(&path)(e)),
        };
        let complete = text.rfind('\n').map_or(0, |i| i + 1);
        if complete < text.len() {
            let file = std::fs::OpenOptions::new()
                .write(true)
                .open(&path)
                .map_err(io_err(&path))?;
            file.set_len(complete as u64).map_err(io_err(&path))?;
        }
        text[..complete]
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| {
                serde_json::from_str(l).map_err(|e| RunDirError::BadRecord {
                    path: path.display().to_string(),
                    line: i + 1,
                    message: e.to_string(),
                })
            })
            .collect()
    }

    /// A sink that appends each record to trials.jsonl and flushes it at once.
    pub fn appender(&self) -> Result<Appender, RunDirError> {
        let path = self.trials_path();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io_err(&path))?;
        Ok(Appender {
            path,
            file: std::sync::Mutex::new(file),
            error: std::sync::Mutex::new(None),
        })
    }

    /// Write summary.json and rewrite trials.jsonl sorted, atomically (through
    /// a temporary file), so a finished folder is the same however it was run.
    pub fn finish(&self, summary: &Summary, records: &[TrialRecord]) -> Result<(), RunDirError> {
        let mut lines = String::new();
        for r in records {
            lines.push_str(&serde_json::to_string(r).map_err(|e| RunDirError::Io {
                path: self.trials_path().display().to_string(),
                source: std::io::Error::other(e),
            })?);
            lines.push('\n');
        }
        let tmp = self.path.join("trials.jsonl.tmp");
        std::fs::write(&tmp, lines).map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, self.trials_path()).map_err(io_err(&tmp))?;
        self.write_summary(summary)
    }

    /// Write summary.json and sort trials.jsonl as it stands on disk (the
    /// records an [`Appender`] wrote as trials ended) by `key` of each
    /// record, atomically: the same file [`finish`](Self::finish) writes,
    /// without the records in memory. Only each line's key and place are
    /// kept; the lines are copied from the file in the sorted order.
    pub fn finish_on_disk<K: Ord>(
        &self,
        summary: &Summary,
        key: impl Fn(&TrialRecord) -> K,
    ) -> Result<(), RunDirError> {
        use std::io::{BufRead, Read, Seek, Write};
        let path = self.trials_path();
        let file = std::fs::File::open(&path).map_err(io_err(&path))?;
        let mut index = Vec::new();
        let mut reader = std::io::BufReader::new(file);
        let (mut line, mut offset, mut number) = (String::new(), 0u64, 0usize);
        loop {
            line.clear();
            let read = reader.read_line(&mut line).map_err(io_err(&path))?;
            if read == 0 {
                break;
            }
            number += 1;
            if !line.trim().is_empty() {
                let record: TrialRecord =
                    serde_json::from_str(&line).map_err(|e| RunDirError::BadRecord {
                        path: path.display().to_string(),
                        line: number,
                        message: e.to_string(),
                    })?;
                let text = line.trim_end_matches('\n').len();
                index.push((key(&record), offset, text));
            }
            offset += read as u64;
        }
        index.sort_by(|a, b| a.0.cmp(&b.0));
        let mut file = reader.into_inner();
        let tmp = self.path.join("trials.jsonl.tmp");
        let out = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
        let mut out = std::io::BufWriter::new(out);
        let mut buf = Vec::new();
        for (_, at, len) in &index {
            buf.resize(*len, 0);
            file.seek(std::io::SeekFrom::Start(*at))
                .and_then(|_| file.read_exact(&mut buf))
                .map_err(io_err(&path))?;
            out.write_all(&buf)
                .and_then(|()| out.write_all(b"\n"))
                .map_err(io_err(&tmp))?;
        }
        out.flush().map_err(io_err(&tmp))?;
        drop(out);
        std::fs::rename(&tmp, &path).map_err(io_err(&tmp))?;
        self.write_summary(summary)
    }

    fn write_summary(&self, summary: &Summary) -> Result<(), RunDirError> {
        let mut json = serde_json::to_string_pretty(summary).map_err(|e| RunDirError::Io {
            path: "summary.json".into(),
            source: std::io::Error::other(e),
        })?;
        json.push('\n');
        let summary_path = self.path.join("summary.json");
        std::fs::write(&summary_path, json).map_err(io_err(&summary_path))
    }
}

/// Appends records to trials.jsonl as trials end; remembers the first write error.
pub struct Appender {
    path: PathBuf,
    file: std::sync::Mutex<std::fs::File>,
    error: std::sync::Mutex<Option<std::io::Error>>,
}

impl Appender {
    /// Append one record as a line and flush it to the file.
    pub fn append(&self, record: &TrialRecord) {
        let result = serde_json::to_string(record)
            .map_err(std::io::Error::other)
            .and_then(|mut line| {
                line.push('\n');
                let mut file = self.file.lock().unwrap_or_else(|p| p.into_inner());
                // One write call per line keeps lines whole; flush before the next trial.
                file.write_all(line.as_bytes())?;
                file.flush()
            });
        if let Err(e) = result {
            self.error
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get_or_insert(e);
        }
    }

    /// The first error any append met, if one did.
    pub fn finish(self) -> Result<(), RunDirError> {
        match self.error.into_inner().unwrap_or_else(|p| p.into_inner()) {
            Some(source) => Err(RunDirError::Io {
                path: self.path.display().to_string(),
                source,
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{self, DEFAULT_CONFIG};
    use crate::summary::{Tally, summarize};
    use crate::sweep;

    #[test]
    fn records_appended_out_of_order_are_sorted_on_disk_as_from_memory() {
        let config = config::load(DEFAULT_CONFIG, "default", &[]).expect("built-in config");
        let name = sweep::arms(&config)[0].name.clone();
        let records: Vec<TrialRecord> = [5, 0, 3, 1, 4, 2]
            .into_iter()
            .map(|t| {
                let mut r = TrialRecord::empty(&name, t, 100 + t as u64);
                r.success = t % 2 == 0;
                r.final_error_mm = 0.1 * t as f64;
                r.moves = 3 + t;
                r.jacobian_error = vec![0.05, 0.1 + 0.01 * t as f64];
                r.vision.insert("found-roi".into(), t);
                r
            })
            .collect();
        let root = std::env::temp_dir().join(format!("uvs-sort-{}", std::process::id()));
        let (streamed, kept) = (root.join("streamed"), root.join("kept"));
        let dir = RunDir::create(&streamed, &config, None).expect("run folder");
        let appender = dir.appender().expect("appender");
        let mut tally = Tally::default();
        for r in &records {
            appender.append(r);
            tally.add(r);
        }
        appender.finish().expect("written");
        let summary = tally.summary(&config);
        dir.finish_on_disk(&summary, sweep::order_key(&config))
            .expect("sorted");
        let sorted = sweep::sorted(&config, records.clone());
        assert_eq!(summary, summarize(&config, &sorted));
        let other = RunDir::create(&kept, &config, None).expect("run folder");
        other.finish(&summary, &sorted).expect("written");
        for file in ["trials.jsonl", "summary.json"] {
            let read = |d: &Path| std::fs::read_to_string(d.join(file)).expect("file");
            assert_eq!(read(&streamed), read(&kept), "{file}");
        }
        let trials: Vec<usize> = dir
            .records()
            .expect("records")
            .iter()
            .map(|r| r.trial)
            .collect();
        assert_eq!(trials, [0, 1, 2, 3, 4, 5]);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn civil_dates() {
        assert_eq!(super::civil_from_days(0), (1970, 1, 1));
        assert_eq!(super::civil_from_days(20_800), (2026, 12, 13));
    }
}
