//! The `uvs` command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use uvs_experiments::config::{
    self, DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, ExperimentConfig, Interrupt, RigConfig,
};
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
        } => {
            let config = load(&registry, config.as_ref(), &set)?;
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
            let records = pool.install(|| sweep::run(&registry, &config, !quiet));
            let summary = summary::summarize(&config, &records);
            print!("{}", summary::table(&summary));
            let dir = out.unwrap_or_else(|| {
                output::fresh_run_dir(std::path::Path::new("runs"), &config.experiment)
            });
            output::write(&dir, &config, &summary, &records)
                .with_context(|| format!("writing results to {}", dir.display()))?;
            println!("wrote {}", dir.display());
            if interrupt.as_ref().is_some_and(Interrupt::is_set) {
                for r in records.iter().filter(|r| r.detail.contains("interrupted")) {
                    eprintln!("trial {} ({}): {}", r.trial, r.group, r.detail);
                }
                anyhow::bail!(
                    "interrupted by Ctrl-C; the trials so far are in {}",
                    dir.display()
                );
            }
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
