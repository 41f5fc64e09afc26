//! The `uvs` command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use uvs_experiments::config::{
    self, DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, ExperimentConfig, Interrupt, RigConfig,
};
use uvs_experiments::output::RunDir;
use uvs_experiments::registry::Registry;
use uvs_experiments::{output, summary, sweep};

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
    let registry = Registry::builtin();
    match cli.command {
        Command::Run {
            config,
            set,
            out,
            threads,
            quiet,
            resume,
            shard,
        } => {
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
            let appender = dir.appender()?;
            let mut records = pool.install(|| {
                sweep::run_jobs(&registry, &config, &jobs, !quiet, |r| appender.append(r))
            });
            appender.finish()?;
            records.extend(done);
            let records = sweep::sorted(&config, records);
            let summary = summary::summarize(&config, &records);
            print!("{}", summary::table(&summary));
            dir.finish(&summary, &records)?;
            println!("wrote {}", dir.path().display());
            if interrupt.as_ref().is_some_and(Interrupt::is_set) {
                for r in records.iter().filter(|r| r.detail.contains("interrupted")) {
                    eprintln!("trial {} ({}): {}", r.trial, r.group, r.detail);
                }
                anyhow::bail!(
                    "interrupted by Ctrl-C; the trials so far are in {}",
                    dir.path().display()
                );
            }
        }
        Command::Merge { dirs, out } => {
            let merged = merge(&registry, &dirs, &out)?;
            print!("{}", summary::table(&merged));
            println!("wrote {}", out.display());
        }
        Command::RtxEmulator {
            counts_per_sec_per_speed,
            start,
        } => {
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
                ..uvs_rigs::rtx::EmulatorConfig::default()
            })
            .context("serving the RTX emulator")?;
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
    }
    Ok(())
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
    if let Some(&(g, t)) = missing.first() {
        anyhow::bail!(
            "{} trials are missing, e.g. trial {t} of group {}: is a shard unfinished (uvs run --resume)?",
            missing.len(),
            config.groups[g].display_name()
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
