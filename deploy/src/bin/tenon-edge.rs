//! `tenon-edge`: trained skills on the cell's own small computer, built from the `deploy`
//! crate alone (no learner, no Zenoh, no candle, no simulator). It drives a controller that
//! speaks tenon's robot protocol over UDP (docs/robot-udp.md), e.g. `tenon sim-robot --bind`.
//!
//! ```text
//! tenon-edge run --robot udp://10.0.0.2:7600 --search search-3mm.safetensors \
//!     --insertion insertion.safetensors --case paper-1 --trials 100
//! tenon-edge bench --insertion insertion.safetensors
//! tenon-edge inspect insertion.safetensors
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use deploy::{DeployArgs, DeployError};
use protocol::Skill;

/// Run trained tenon skills beside a robot: the greedy search, then the greedy insertion from
/// wherever the search left the peg, over tenon's UDP robot protocol.
#[derive(Parser)]
#[command(name = "tenon-edge", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run trials on the robot: prints a line per trial and the summary, writes
    /// DIR/deploy-<case>.json and DIR/deploy-<case>-trials.jsonl. Exit status 2 on a bad
    /// checkpoint or setting, 1 when the robot or the link fails.
    Run {
        /// The controller: udp://HOST:PORT, speaking tenon's robot protocol.
        #[arg(long)]
        robot: String,
        #[command(flatten)]
        deploy: DeployArgs,
    },
    /// What a trained skill's file says of itself: the skill, its network, the settings it
    /// was trained with and runs with, the stage, cell and commit that trained it, and a
    /// fingerprint of its tensors.
    Inspect {
        /// The skill file (.safetensors).
        ckpt: PathBuf,
        /// One JSON object instead of lines for a person.
        #[arg(long)]
        json: bool,
    },
    /// Time one greedy step of a skill's network on this machine (one JSON line: act_us for
    /// the paper's argmax, act_us_symmetric for the symmetric policy).
    Bench {
        /// A trained skill's network to time [default: a random insertion network of the
        /// paper's shape].
        #[arg(long, conflicts_with = "search")]
        insertion: Option<PathBuf>,
        /// A trained search skill's network to time.
        #[arg(long)]
        search: Option<PathBuf>,
        /// Steps timed.
        #[arg(long, default_value_t = 20_000)]
        steps: u64,
    },
}

fn run(command: Command) -> Result<(), DeployError> {
    match command {
        Command::Run { robot, deploy } => {
            let robots = deploy::robots::Robots::standard();
            let kind = robots.find(&robot)?;
            // The skills and settings first: a bad file is refused before anything connects.
            let mut d = deploy.prepare(kind.sensor_height_mm)?;
            let mut r = (kind.open)(&robot)?;
            let out = d.run_and_report(r.as_mut(), &robot, &mut std::io::stdout());
            // Leave the controller holding position at zero force, whatever happened.
            if let Err(e) = r.release() {
                eprintln!("tenon-edge: stopping the controller: {e}");
            }
            out.map(|_| ())
        }
        Command::Inspect { ckpt, json } => {
            let i = deploy::inspect::inspect(&ckpt)?;
            let text = if json {
                serde_json::to_string(&i).map_err(|e| DeployError::Config(e.to_string()))? + "\n"
            } else {
                i.text()
            };
            deploy::out::write(&text);
            Ok(())
        }
        Command::Bench {
            insertion,
            search,
            steps,
        } => {
            let net = match (insertion, search) {
                (Some(p), _) => Some(deploy::load_skill(&p, Skill::Insertion)?),
                (None, Some(p)) => Some(deploy::load_skill(&p, Skill::Search)?),
                (None, None) => None,
            };
            let line = deploy::bench::policy(steps, net)
                .map_err(|e| DeployError::Config(e.to_string()))?;
            deploy::outln!("{line}");
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tenon-edge: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
