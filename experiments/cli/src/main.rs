//! The `uvs` command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use uvs_experiments::config::{
    self, DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, ExperimentConfig, Interrupt, RigConfig,
};
use uvs_experiments::output::RunDir;
use uvs_experiments::registry::Registry;
use uvs_experiments::{output, replay, summary, sweep};

mod plugins;
mod rtx;

/// uvs: uncalibrated stereo visual servoing experiments.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run an experiment's Monte Carlo sweep; print a table; write summary.json and trials.jsonl.
    Run {
        /// The experiment config (TOML). Default: the built-in paper-triangles experiment.
        config: Option<PathBuf>,
        /// Override a config value, e.g. `--set trials=50 --set rig.render.noise_sigma=3`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Output folder. Default: a fresh folder under runs/.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (0 = all cores). Results do not depend on it.
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Continue a killed run in DIR: skip its finished trials, run the rest,
        /// end with the summary an uninterrupted run gives.
        #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "set", "out", "shard"])]
        resume: Option<PathBuf>,
        /// Run only share K of N of the trials (0 <= K < N), for sweeps split
        /// over machines; `uvs merge` joins the shares.
        #[arg(long, value_name = "K/N")]
        shard: Option<sweep::Shard>,
        /// Also write a rerun recording of the first trials of the first group
        /// (of the first cell of a [sweep]), re-run from their seeds after the
        /// sweep, to this .rrd file.
        #[arg(long, value_name = "FILE.rrd")]
        rerun: Option<PathBuf>,
        /// How many trials `--rerun` records.
        #[arg(long, value_name = "K", default_value_t = 3, requires = "rerun")]
        rerun_trials: usize,
        /// A real arm: trust its counters as they read, for an arm homed by
        /// other means (`rig.homing = "assume"`; said on stderr).
        #[arg(long, conflicts_with = "resume")]
        assume_homed: bool,
        /// A real arm: append every frame sent and its reply to FILE
        /// (`rig.link.log`).
        #[arg(long, value_name = "FILE", conflicts_with = "resume")]
        log: Option<PathBuf>,
    },
    /// Re-run one trial of a finished run from its seed and compare the new
    /// record with the stored one, field by field; fails if they differ.
    Replay {
        /// The run folder (config.toml, trials.jsonl).
        dir: PathBuf,
        /// The trial's index.
        #[arg(long)]
        trial: usize,
        /// Only this group (default: every group with a record of the trial).
        #[arg(long)]
        group: Option<String>,
        /// Write a rerun recording of the replay to this .rrd file.
        #[arg(long, value_name = "FILE.rrd")]
        rerun: Option<PathBuf>,
    },
    /// Merge the run folders of a sharded sweep into the summary one run gives.
    Merge {
        /// The shards' run folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Where to write the merged summary.json, trials.jsonl and config.toml.
        #[arg(long)]
        out: PathBuf,
    },
    /// Serve an emulated RTX (both IPs) on a new pseudo-terminal until Ctrl-C:
    /// prints the device path to point a host driver at.
    RtxEmulator {
        /// Motion speed, counts per second per unit of the speed parameter.
        #[arg(long, default_value_t = 10.0)]
        counts_per_sec_per_speed: f64,
        /// Joint counts at power-on, IP1: elbow, shoulder, zed, yaw, gripper.
        #[arg(
            long,
            value_delimiter = ',',
            allow_negative_numbers = true,
            default_value = "0,0,0,0,0"
        )]
        start: Vec<i32>,
        /// Chance that a reply's last byte is garbled, per frame.
        #[arg(long, default_value_t = 0.0)]
        garble_rate: f64,
        /// Chance that a reply is not sent (the command still runs), per frame.
        #[arg(long, default_value_t = 0.0)]
        drop_rate: f64,
        /// Chance that a numeric go is answered "axis busy".
        #[arg(long, default_value_t = 0.0)]
        busy_rate: f64,
        /// From this many frames on, IP1 restarts halfway through its next move.
        #[arg(long)]
        restart_after: Option<u64>,
        /// The line goes away (the pty closes) at this frame.
        #[arg(long)]
        unplug_after: Option<u64>,
        /// Seed of the random faults' draws.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Switch on with counters that read the true counts, as if homed
        /// (default: zero wherever each joint stands, as the arm's
        /// incremental encoders do; home it with `uvs rtx home`).
        #[arg(long)]
        homed: bool,
        /// Take 9600 baud's time per byte each way (about 1 ms) instead of
        /// answering at once.
        #[arg(long)]
        byte_timing: bool,
    },
    /// The bench commands for a real arm (or an emulator's pty): `status`,
    /// `home`, `jog MOTOR COUNTS`, `stop`.
    Rtx {
        #[command(subcommand)]
        command: rtx::RtxCommand,
    },
    /// Export the first rendered stereo frame of each of N trials' set-ups as
    /// PNGs, with the true tip positions in frames.json, for other vision tools.
    Frames {
        /// The experiment config (TOML). Default: the built-in one.
        config: Option<PathBuf>,
        /// Override a config value.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// How many set-ups (trials 0..N of the config's seed).
        #[arg(long, default_value_t = 20)]
        trials: usize,
        /// Instead: every capture of this one trial, run with `--group`'s
        /// components, with what the vision found in each (steps.json).
        #[arg(long, conflicts_with = "trials")]
        trial: Option<usize>,
        /// The group (index from 0) that `--trial` runs.
        #[arg(long, default_value_t = 0, requires = "trial")]
        group: usize,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run uvs's vision on frames `uvs frames` exported (each image searched
    /// whole, as a first frame), score it against their truth and time it;
    /// writes DIR/uvs-vision.json.
    Vision {
        /// The folder with frames.json.
        dir: PathBuf,
        /// The config whose `vision` table to use. Default: the built-in one.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override a config value.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Timed runs per image; the fastest counts.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
    /// Plots (SVG and PNG) and a Markdown report from a finished run folder.
    Report {
        /// The run folder (summary.json, trials.jsonl, config.toml).
        dir: PathBuf,
        /// Where to write the figures and report.md. Default: DIR.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Work with configs.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Print the fully resolved config, every default filled in.
    Show {
        /// The experiment config (TOML). Default: the built-in one.
        config: Option<PathBuf>,
        /// Override a config value.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Print the JSON Schema of experiment configs: every key with its doc
    /// line; `estimator` and `law` list every registered kind's parameters.
    Schema,
}

fn load(registry: &Registry, path: Option<&PathBuf>, set: &[String]) -> Result<ExperimentConfig> {
    Ok(match path {
        Some(p) => config::load_file_with(registry, p, set)?,
        None => config::load_with(registry, DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, set)?,
    })
}

fn main() -> std::process::ExitCode {
    // Errors are for people: the message and its causes, no backtrace.
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let registry = plugins::registry();
    match cli.command {
        Command::Run {
            config,
            set,
            out,
            threads,
            quiet,
            resume,
            shard,
            rerun,
            rerun_trials,
            assume_homed,
            log,
        } => {
            check_rerun(rerun.as_ref())?;
            let mut set = set;
            if assume_homed {
                set.push("rig.homing=\"assume\"".into());
            }
            if let Some(log) = &log {
                let path = toml::Value::String(log.display().to_string());
                set.push(format!("rig.link.log={path}"));
            }
            let (config, dir, shard, done) = match resume {
                Some(dir) => {
                    let run = RunDir::open(&dir);
                    let config = config::load_file_with(&registry, &run.config_path(), &[])?;
                    let done = run.records()?;
                    (config, run, run_shard(&dir)?, done)
                }
                None => {
                    let config = load(&registry, config.as_ref(), &set)?;
                    let dir = out.unwrap_or_else(|| {
                        output::fresh_run_dir(std::path::Path::new("runs"), &config.experiment)
                    });
                    let run = RunDir::create(&dir, &config, shard)?;
                    (config, run, shard, Vec::new())
                }
            };
            let mut threads = threads;
            let mut interrupt = None;
            if let RigConfig::Rtx(rtx) = &config.rig {
                if !rtx.is_emulator() {
                    // One arm on one line: trials cannot run side by side.
                    threads = 1;
                }
                install_stop_on_ctrl_c(&rtx.interrupt)?;
                interrupt = Some(rtx.interrupt.clone());
                if !rtx.is_emulator() && rtx.homing == config::RtxHoming::Assume {
                    eprintln!(
                        "the arm on {} is assumed homed: its counters are trusted as they read",
                        rtx.device
                    );
                }
            }
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .context("starting the worker threads")?;
            let jobs = sweep::jobs(&config, shard, &done);
            if !done.is_empty() {
                eprintln!(
                    "resuming: {} trials done, {} to run",
                    done.len(),
                    jobs.len()
                );
            }
            // Each record goes to trials.jsonl as its trial ends and is folded
            // into the summary's tally; only what the end needs is kept (the
            // first trials of the first group for --rerun, the interrupted
            // trials' details), so memory stays flat however many trials.
            let appender = dir.appender()?;
            let tally = std::sync::Mutex::new(summary::Tally::default());
            let kept = std::sync::Mutex::new(Vec::new());
            let first_group = replay::first_group(&config).map(|(name, ..)| name);
            let first = |r: &uvs_experiments::trial::TrialRecord| {
                rerun.is_some() && first_group.as_deref() == Some(r.group.as_str())
            };
            let keep = |r: uvs_experiments::trial::TrialRecord| {
                if !(first(&r) || r.detail.contains("interrupted")) {
                    return;
                }
                let mut kept = locked(&kept);
                kept.push(r);
                // Of the first group, only the `rerun_trials` lowest trials.
                let spare = |r: &uvs_experiments::trial::TrialRecord| {
                    first(r) && !r.detail.contains("interrupted")
                };
                if kept.iter().filter(|r| spare(r)).count() > rerun_trials
                    && let Some(i) = (0..kept.len())
                        .filter(|&i| spare(&kept[i]))
                        .max_by_key(|&i| kept[i].trial)
                {
                    kept.remove(i);
                }
            };
            for r in done {
                locked(&tally).add(&r);
                keep(r);
            }
            pool.install(|| {
                sweep::run_jobs(&registry, &config, &jobs, !quiet, |r| {
                    appender.append(&r);
                    locked(&tally).add(&r);
                    keep(r);
                })
            });
            appender.finish()?;
            let summary = locked(&tally).summary(&config);
            print!("{}", summary::table(&summary));
            dir.finish_on_disk(&summary, sweep::order_key(&config))?;
            println!("wrote {}", dir.path().display());
            let kept = sweep::sorted(&config, std::mem::take(&mut *locked(&kept)));
            if let Some(path) = &rerun {
                record_first_trials(&registry, &config, &kept, path, rerun_trials)?;
            }
            if interrupt.as_ref().is_some_and(Interrupt::is_set) {
                for r in kept.iter().filter(|r| r.detail.contains("interrupted")) {
                    eprintln!("trial {} ({}): {}", r.trial, r.group, r.detail);
                }
                anyhow::bail!(
                    "interrupted by Ctrl-C; the trials so far are in {}",
                    dir.path().display()
                );
            }
        }
        Command::Replay {
            dir,
            trial,
            group,
            rerun,
        } => {
            check_rerun(rerun.as_ref())?;
            replay(&registry, &dir, trial, group.as_deref(), rerun.as_deref())?;
        }
        Command::Merge { dirs, out } => {
            let merged = merge(&registry, &dirs, &out)?;
            print!("{}", summary::table(&merged));
            println!("wrote {}", out.display());
        }
        Command::RtxEmulator {
            counts_per_sec_per_speed,
            start,
            garble_rate,
            drop_rate,
            busy_rate,
            restart_after,
            unplug_after,
            seed,
            homed,
            byte_timing,
        } => {
            let rates = uvs_rigs::rtx::FaultRates {
                garble: garble_rate,
                drop: drop_rate,
                busy: busy_rate,
                seed,
            };
            rates
                .check()
                .map_err(|e| anyhow::anyhow!("rtx-emulator: {e}"))?;
            anyhow::ensure!(
                counts_per_sec_per_speed.is_finite() && counts_per_sec_per_speed > 0.0,
                "--counts-per-sec-per-speed must be a positive number"
            );
            anyhow::ensure!(
                start.len() == 5,
                "--start needs 5 counts (elbow,shoulder,zed,yaw,gripper), got {}",
                start.len()
            );
            let mut start_counts = [[0; 5]; 2];
            for (slot, v) in start_counts[1].iter_mut().zip(&start) {
                *slot = *v;
            }
            eprintln!("RTX emulator: both IPs on the pty below (9600 8N1); Ctrl-C ends it");
            uvs_rigs::rtx::serve_forever(uvs_rigs::rtx::EmulatorConfig {
                counts_per_sec_per_speed,
                start_counts,
                power_on: if homed {
                    uvs_rigs::rtx::PowerOn::Homed
                } else {
                    uvs_rigs::rtx::PowerOn::Unhomed
                },
                byte_time: if byte_timing {
                    uvs_rigs::rtx::BYTE_TIME_9600
                } else {
                    std::time::Duration::ZERO
                },
                faults: uvs_rigs::rtx::Faults {
                    rates,
                    restart_after,
                    line_gone_at: unplug_after,
                    ..uvs_rigs::rtx::Faults::default()
                },
                ..uvs_rigs::rtx::EmulatorConfig::default()
            })
            .context("serving the RTX emulator")?;
        }
        Command::Rtx { command } => rtx::run(command)?,
        Command::Frames {
            config,
            set,
            trials,
            trial,
            group,
            out,
        } => {
            let cfg = load(&registry, config.as_ref(), &set)?;
            if let Some(trial) = trial {
                let (steps, outcome) =
                    uvs_experiments::frames::export_trial(&registry, &cfg, group, trial, &out)?;
                println!(
                    "wrote {} captures and steps.json to {} ({outcome})",
                    steps.len(),
                    out.display()
                );
                return Ok(());
            }
            let done = uvs_experiments::frames::export(&cfg, trials, &out)?;
            for (trial, why) in &done.skipped {
                eprintln!("trial {trial}: no frame: {why}");
            }
            println!(
                "wrote {} stereo frames and frames.json to {}",
                done.records.len(),
                out.display()
            );
        }
        Command::Vision {
            dir,
            config,
            set,
            repeats,
        } => {
            let cfg = load(&registry, config.as_ref(), &set)?;
            let scored = uvs_experiments::score::score(&cfg, &dir, repeats)?;
            let s = &scored.summary;
            println!(
                "{} images: both tips found in {} ({:.2} %); tip error RMS {:.3} px, largest {:.2} px where found; extraction {:.3} ms median, {:.3} ms mean (one thread, fastest of {}); wrote {}",
                s.images,
                s.both_found,
                100.0 * s.both_found as f64 / s.images.max(1) as f64,
                s.tip_rms_px,
                s.tip_max_px,
                s.median_time_ms,
                s.mean_time_ms,
                s.repeats,
                dir.join("uvs-vision.json").display()
            );
        }
        Command::Report { dir, out } => {
            let report = uvs_experiments::report::run(&dir, out.as_deref())?;
            println!(
                "wrote {} and {} figure files",
                report.markdown.display(),
                report.figures.len()
            );
        }
        Command::Config {
            command: ConfigCommand::Show { config, set },
        } => {
            let config = load(&registry, config.as_ref(), &set)?;
            print!(
                "{}",
                toml::to_string_pretty(&config).context("printing the config")?
            );
        }
        Command::Config {
            command: ConfigCommand::Schema,
        } => {
            let schema = config::schema(&registry);
            println!(
                "{}",
                serde_json::to_string_pretty(&schema).context("printing the schema")?
            );
        }
    }
    Ok(())
}

/// `--rerun` needs the `rerun` feature: say so before anything runs.
fn check_rerun(path: Option<&PathBuf>) -> Result<()> {
    if path.is_some() && !cfg!(feature = "rerun") {
        anyhow::bail!(
            "--rerun: this uvs binary was built without rerun support (cargo feature `rerun`); \
             rebuild it with the feature: `cargo build --release -p uvs-cli --features rerun`"
        );
    }
    Ok(())
}

/// `uvs replay`: re-run trial `trial` of every group (or of `group`) in `dir`,
/// print whether each record is identical, fail if any differs.
fn replay(
    registry: &Registry,
    dir: &std::path::Path,
    trial: usize,
    group: Option<&str>,
    rerun: Option<&std::path::Path>,
) -> Result<()> {
    let plan = replay::ReplayPlan::load(registry, dir, trial, group)?;
    #[cfg(feature = "rerun")]
    let stream = rerun.map(uvs_recording::create).transpose()?;
    let mut differing = 0;
    for job in &plan.jobs {
        #[cfg(feature = "rerun")]
        let mut recorder = stream
            .as_ref()
            .map(|s| uvs_recording::TrialRecorder::new(s, &job.stored.group, trial));
        #[cfg(feature = "rerun")]
        let observer = recorder
            .as_mut()
            .map(|r| r as &mut dyn replay::TrialObserver);
        #[cfg(not(feature = "rerun"))]
        let observer = None;
        let result = job.run(registry, observer);
        #[cfg(feature = "rerun")]
        if let Some(r) = recorder {
            r.finish()
                .map_err(|e| anyhow::anyhow!("recording trial {trial}: {e}"))?;
        }
        let r = &result.replayed;
        let head = format!("trial {trial} of {} (seed {})", r.group, r.seed);
        if result.differences.is_empty() {
            println!(
                "{head}: identical ({:?}, {} moves + {} probes, final error {:.3} mm)",
                r.outcome, r.moves, r.probe_moves, r.final_error_mm
            );
        } else {
            differing += 1;
            println!("{head}: {} fields differ:", result.differences.len());
            const SHOWN: usize = 20;
            for d in result.differences.iter().take(SHOWN) {
                println!("  {d}");
            }
            if result.differences.len() > SHOWN {
                println!("  ... and {} more", result.differences.len() - SHOWN);
            }
        }
    }
    #[cfg(feature = "rerun")]
    if let (Some(stream), Some(path)) = (&stream, rerun) {
        uvs_recording::finish(stream, path)?;
        println!("wrote {}", path.display());
    }
    #[cfg(not(feature = "rerun"))]
    let _ = rerun;
    anyhow::ensure!(
        differing == 0,
        "trial {trial} did not replay identically: {differing} of {} groups differ from {}",
        plan.jobs.len(),
        dir.join("trials.jsonl").display()
    );
    Ok(())
}

/// The value behind `m`, even if a thread panicked holding it (a trial's
/// panic is caught and recorded; the tally and the kept records stay whole).
fn locked<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `uvs run --rerun`: record the first `count` trials of the first arm (the
/// first sweep cell's first group, with the cell's config and the name its
/// records carry) that this run holds, re-run from their seeds; warn if one
/// does not reproduce.
#[cfg(feature = "rerun")]
fn record_first_trials(
    registry: &Registry,
    config: &ExperimentConfig,
    records: &[uvs_experiments::trial::TrialRecord],
    path: &std::path::Path,
    count: usize,
) -> Result<()> {
    use uvs_recording as recording;
    let Some((name, group_config, group)) = replay::first_group(config) else {
        return Ok(());
    };
    let stream = recording::create(path)?;
    let mut recorded = 0;
    for stored in records.iter().filter(|r| r.group == name).take(count) {
        let mut recorder = recording::TrialRecorder::new(&stream, &name, stored.trial);
        let again = replay::run_trial(
            registry,
            &group_config,
            &group,
            &name,
            stored.trial,
            Some(&mut recorder),
        );
        recorder
            .finish()
            .map_err(|e| anyhow::anyhow!("recording trial {}: {e}", stored.trial))?;
        let differences = replay::differences(stored, &again);
        if let Some(d) = differences.first() {
            eprintln!(
                "warning: the recorded trial {} of {name} differs from the sweep's ({d})",
                stored.trial
            );
        }
        recorded += 1;
    }
    recording::finish(&stream, path)?;
    println!("recorded {recorded} trials of {name} in {}", path.display());
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn record_first_trials(
    _: &Registry,
    _: &ExperimentConfig,
    _: &[uvs_experiments::trial::TrialRecord],
    _: &std::path::Path,
    _: usize,
) -> Result<()> {
    check_rerun(Some(&PathBuf::new()))
}

fn run_shard(dir: &std::path::Path) -> Result<Option<sweep::Shard>> {
    Ok(RunDir::open(dir).shard()?)
}

/// Join the shards' records: one config (the same in every shard), every
/// (group, trial) exactly once; write the folder one run would have written.
fn merge(registry: &Registry, dirs: &[PathBuf], out: &std::path::Path) -> Result<summary::Summary> {
    let first = RunDir::open(&dirs[0]);
    let text = std::fs::read_to_string(first.config_path())
        .with_context(|| format!("reading {}", first.config_path().display()))?;
    let config = config::load_file_with(registry, &first.config_path(), &[])?;
    let mut records = Vec::new();
    for dir in dirs {
        let run = RunDir::open(dir);
        let other = std::fs::read_to_string(run.config_path())
            .with_context(|| format!("reading {}", run.config_path().display()))?;
        anyhow::ensure!(
            other == text,
            "{} was run with another config than {}",
            dir.display(),
            dirs[0].display()
        );
        records.extend(run.records()?);
    }
    let records = sweep::sorted(&config, records);
    let mut seen = std::collections::BTreeSet::new();
    for r in &records {
        anyhow::ensure!(
            seen.insert((r.group.clone(), r.trial)),
            "trial {} of group {} is in more than one shard",
            r.trial,
            r.group
        );
    }
    let missing = sweep::jobs(&config, None, &records);
    if let Some(&(a, t)) = missing.first() {
        anyhow::bail!(
            "{} trials are missing, e.g. trial {t} of group {}: is a shard unfinished (uvs run --resume)?",
            missing.len(),
            sweep::arms(&config)[a].name
        );
    }
    let merged = summary::summarize(&config, &records);
    let run = RunDir::create(out, &config, None)?;
    run.finish(&merged, &records)?;
    Ok(merged)
}

/// First Ctrl-C: ask the running trial to stop the arm (it sends the dead stop
/// between moves, or at the next status poll of a move) and report; a second
/// Ctrl-C ends the process at once.
fn install_stop_on_ctrl_c(interrupt: &Interrupt) -> Result<()> {
    let interrupt = interrupt.clone();
    ctrlc::set_handler(move || {
        if interrupt.is_set() {
            eprintln!("\nsecond Ctrl-C: exiting now");
            std::process::exit(130);
        }
        eprintln!("\nCtrl-C: stopping the arm (Ctrl-C again to exit at once)");
        interrupt.trigger();
    })
    .context("installing the Ctrl-C handler")
}
