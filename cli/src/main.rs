//! `tenon`: teach robots tight-clearance assembly by deep reinforcement learning.
//!
//! This binary is the one entry point. Today it runs the simulator's benchmark and a
//! simulated cell; the learner, actors and `tenon train` arrive with their crates.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use sim_robot::SimConfig;

#[derive(Parser)]
#[command(
    name = "tenon",
    version,
    about = "Teach robots tight-clearance peg-in-hole assembly by deep reinforcement learning",
    long_about = "tenon implements and extends Inoue et al., \"Deep Reinforcement Learning for High \
Precision Assembly Tasks\" (IROS 2017): a robot learns to find a hole and insert a steel peg \
with 10-20 µm clearance from force/torque and position readings alone.\n\n\
Benchmarks print one JSON line each, so two commits can be compared with a diff."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure a component's speed; prints one JSON line.
    Bench {
        #[command(subcommand)]
        what: Bench,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// The simulated cell at full fidelity on one core: a seeded mix of search and insertion
    /// episodes (Table II's three cases) driven by random actions.
    Sim {
        /// Print the report as one JSON line (the default; kept for symmetry with other benches).
        #[arg(long)]
        json: bool,
        /// Episodes to run, half search and half insertion.
        #[arg(long, default_value_t = 24)]
        episodes: usize,
        /// Seed of the scenario and action draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// sim-robot configuration in TOML (any subset of the fields of `SimConfig`).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn load_sim_config(path: Option<&PathBuf>) -> Result<SimConfig> {
    let config = match path {
        None => SimConfig::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading sim-robot configuration {}", p.display()))?;
            toml::from_str(&text)
                .with_context(|| format!("parsing sim-robot configuration {}", p.display()))?
        }
    };
    config.validate()?;
    Ok(config)
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Bench { what } => match what {
            Bench::Sim {
                json: _,
                episodes,
                seed,
                config,
            } => {
                if episodes == 0 {
                    bail!("--episodes must be at least 1");
                }
                let config = load_sim_config(config.as_ref())?;
                let report = sim_robot::bench::run(config, episodes, seed)?;
                println!("{}", serde_json::to_string(&report)?);
            }
        },
    }
    Ok(())
}
