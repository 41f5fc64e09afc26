//! The `uvs` command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use uvs_experiments::config::{self, DEFAULT_CONFIG, DEFAULT_CONFIG_NAME, ExperimentConfig};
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
