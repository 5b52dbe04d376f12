//! `tenon bench …`: each component's speed as one JSON line, so two commits can be compared.

use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};
use clap::Subcommand;
use experiment::config::load_sim_config_over;
use learner::bench::LearnerBench;
use sim_robot::SimConfig;

#[derive(Subcommand)]
pub enum Bench {
    /// The UDP bridge against the controller emulator in real time on loopback: the 40 ms
    /// step as the host holds it (`cycle_ms_p50`, `cycle_ms_p99`, `late_cycles`: steps over
    /// 42 ms), failed cycles, and the cycles commands wait for. 1,000 steps take 40 s.
    Udp {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Steps (40 ms each) to time.
        #[arg(long, default_value_t = 1000)]
        cycles: usize,
        /// Probability that a datagram is dropped, each way.
        #[arg(long, default_value_t = 0.0)]
        loss: f64,
        /// A delay per datagram drawn from 0 to this, each way, ms.
        #[arg(long, default_value_t = 0.0)]
        jitter_ms: f64,
    },
    /// The simulated cell at full fidelity on one core: a seeded mix of search and insertion
    /// episodes (Table II's three cases) driven by random actions, on the default cell and on
    /// the training cell (`tenon train`'s, `SimConfig::training`), one JSON line each.
    /// `physics_hz` counts the physics steps actually taken (split at the mouth) per simulated
    /// second; `configured_physics_hz` is the unsplit rate. `trace_hash` fingerprints every
    /// sensor sample, bit for bit: two builds that print the same hash for the same episodes
    /// and seed simulated the same trajectories, so only their speed differs.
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
        /// sim-robot configuration in TOML (any subset of the fields of `SimConfig`), over each
        /// cell benchmarked.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Which cell to run: `default`, `training` or `both`.
        #[arg(long, value_enum, default_value_t = BenchCell::Both)]
        cell: BenchCell,
        /// Run each cell this many times, the cells taking turns, and report the median round
        /// (`realtime_factor`, of an even count the lower middle one) with every round's speed
        /// (`realtime_factors`, `realtime_factor_min`, `realtime_factor_max`). Rounds must
        /// simulate the same trajectories (the same `trace_hash`), or the bench fails. On a
        /// machine whose speed drifts, 5 rounds say more than one.
        #[arg(long, default_value_t = 1)]
        rounds: usize,
    },
    /// Full learner updates (online and target forward, double-DQN target, Huber loss,
    /// backward through time, clipping, Adam) on random experience: by default as `tenon
    /// train` trains insertion, batch 64 of whole 300-step episodes, the paper's LSTM 20 and 15,
    /// 5 actions. Reports updates/s and trained steps/s.
    ///
    /// Examples: `tenon bench learner --sequence-length 40` (64 × 40 stored-state sequences);
    /// `--backend candle --threads 1`; `--hidden 128,64`.
    Learner {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Updates to time (after one untimed).
        #[arg(long, default_value_t = 50)]
        updates: usize,
        /// Sequences per minibatch (the paper's P_batch = 64).
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Trained steps per sequence; 0: whole episodes, as `tenon train` samples them.
        #[arg(long, visible_alias = "length", default_value_t = 0)]
        sequence_length: usize,
        /// Steps of each episode in the benchmark's pool (insertion's k_max = 300).
        #[arg(long, default_value_t = 300)]
        episode_steps: usize,
        /// The update's code: fused (the CPU kernels) or candle (candle-nn's LSTM, autograd).
        #[arg(long, value_enum, default_value_t = learner::update::Backend::Fused)]
        backend: learner::update::Backend,
        /// Where the candle backend computes.
        #[arg(long, value_enum, default_value_t = learner::candle_backend::ComputeDevice::Cpu)]
        device: learner::candle_backend::ComputeDevice,
        /// Threads per update; 0: every core.
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// The LSTM layers' sizes, H1,H2 (the paper's: 20,15).
        #[arg(long, value_parser = parse_hidden, default_value = "20,15")]
        hidden: (u16, u16),
    },
    /// Zenoh transport on loopback TCP: experience ingest from N actor sessions into the
    /// learner's replay pool (steps/s), and the latency from publishing weights to all N
    /// actors holding them decoded, checksummed and loaded.
    Transport {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Actor sessions.
        #[arg(long, default_value_t = 8)]
        actors: usize,
        /// 100-step episodes each actor sends (3 chunks each).
        #[arg(long, default_value_t = 200)]
        episodes: usize,
        /// Weight publications timed.
        #[arg(long, default_value_t = 200)]
        rounds: usize,
    },
    /// The acting network's hand-written forward pass: one greedy step at batch 1 with the LSTM
    /// state carried (the paper's network: 7 inputs, LSTM 20 and 15, 5 actions).
    Policy {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Greedy steps to time.
        #[arg(long, default_value_t = 200_000)]
        steps: u64,
    },
}

/// The cells `tenon bench sim` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchCell {
    Default,
    Training,
    Both,
}

/// `--hidden H1,H2`: two LSTM sizes from 1 to 1024.
fn parse_hidden(s: &str) -> Result<(u16, u16), String> {
    let bad = || format!("{s:?}: expected two sizes from 1 to 1024, as H1,H2 (e.g. 20,15)");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let size = |v: &str| {
        v.trim()
            .parse::<u16>()
            .ok()
            .filter(|n| (1..=1024).contains(n))
            .ok_or_else(bad)
    };
    Ok((size(a)?, size(b)?))
}

/// `tenon bench sim`: each cell `rounds` times, the cells in turn, one JSON line per cell.
fn sim(
    episodes: usize,
    seed: u64,
    config: Option<&PathBuf>,
    cell: BenchCell,
    rounds: usize,
) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if rounds == 0 || rounds > 100 {
        bail!("--rounds must be 1 to 100");
    }
    let mut cells = Vec::new();
    if cell != BenchCell::Training {
        cells.push((
            "default",
            load_sim_config_over(SimConfig::default(), config)?,
        ));
    }
    if cell != BenchCell::Default {
        cells.push((
            "training",
            load_sim_config_over(SimConfig::training(), config)?,
        ));
    }
    let mut runs: Vec<Vec<_>> = cells.iter().map(|_| Vec::new()).collect();
    for round in 1..=rounds {
        for ((name, c), runs) in cells.iter().zip(&mut runs) {
            if rounds > 1 {
                eprintln!("round {round}/{rounds}: the {name} cell");
            }
            runs.push(sim_robot::bench::run(name, c.clone(), episodes, seed)?);
        }
    }
    for runs in runs {
        let report = sim_robot::bench::summarize(runs)?;
        deploy::outln!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

/// `tenon bench learner`: the settings checked, then the update timed.
fn learner(b: &LearnerBench) -> Result<()> {
    if b.updates == 0 || b.updates > 1_000_000 || b.batch == 0 || b.batch > 4096 {
        bail!("--updates must be 1 to 1,000,000 and --batch 1 to 4096");
    }
    if b.episode_steps == 0 || b.episode_steps > 10_000 || b.sequence_length > b.episode_steps {
        bail!(
            "--episode-steps must be 1 to 10,000 and --sequence-length at most --episode-steps ({})",
            b.episode_steps
        );
    }
    let config = learner::update::UpdateConfig {
        backend: b.backend,
        device: b.device,
        threads: b.threads,
        ..Default::default()
    };
    config.validate().map_err(|e| anyhow!("--{e}"))?;
    let report = learner::bench::run(b).map_err(|e| anyhow!("learner benchmark: {e}"))?;
    deploy::outln!("{}", serde_json::to_string(&report)?);
    Ok(())
}

/// `tenon bench …`: one JSON line.
pub fn run(what: Bench) -> Result<()> {
    match what {
        Bench::Sim {
            json: _,
            episodes,
            seed,
            config,
            cell,
            rounds,
        } => sim(episodes, seed, config.as_ref(), cell, rounds)?,
        Bench::Learner {
            json: _,
            updates,
            batch,
            sequence_length,
            episode_steps,
            backend,
            device,
            threads,
            hidden: (h1, h2),
        } => learner(&LearnerBench {
            backend,
            device,
            threads,
            batch,
            sequence_length,
            episode_steps,
            h1,
            h2,
            updates,
        })?,
        Bench::Transport {
            json: _,
            actors,
            episodes,
            rounds,
        } => {
            let r = crate::bench_transport::run(actors, episodes, rounds)?;
            deploy::outln!("{}", serde_json::to_string(&r)?);
        }
        Bench::Udp {
            json: _,
            cycles,
            loss,
            jitter_ms,
        } => {
            if cycles == 0 || cycles > 1_000_000 {
                bail!("--cycles {cycles}: from 1 to 1,000,000");
            }
            let faults = robot_udp::emulator::Faults {
                loss,
                jitter_ms,
                ..Default::default()
            };
            let r = crate::bench_udp::run(cycles, faults, SimConfig::training())?;
            deploy::outln!("{}", serde_json::to_string(&r)?);
        }
        Bench::Policy { json: _, steps } => {
            if steps == 0 {
                bail!("--steps must be at least 1");
            }
            deploy::outln!("{}", deploy::bench::policy(steps, None)?);
        }
    }
    Ok(())
}
