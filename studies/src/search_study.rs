//! Learning the search skill in one process without Zenoh, with the learner's own training
//! step (`learner::trainer::Trainer`): does the Q-network learn when exploration follows a
//! scripted policy, or holds its exploring actions, instead of uniform random actions?
//! Separates "the data lacks the behaviour" from "the learner cannot learn it". Prints the
//! greedy success per case (48 fixed scenarios) every 23 episodes.

use std::path::PathBuf;

use actor::curriculum::stage;
use anyhow::{Context, Result};
use learner::config::LearnerFile;
use learner::service::ServiceConfig;
use learner::trainer::Trainer;
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use sim_robot::SimRobot;
use skills::baseline::FollowTipMoment;
use skills::network::{GreedyPolicy, QNetwork};
use skills::{EpisodeOutcome, EpsilonSchedule, Observation, Policy, run_episode};

use crate::common::CellArgs;

/// `tenon train`'s learner defaults, which the flags go over.

#[derive(clap::Args)]
pub struct Args {
    /// Training episodes.
    #[arg(long, default_value_t = 230)]
    episodes: usize,
    /// Seed of the initial weights, the scenarios and the exploration.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where exploring actions come from: random, or half from `FollowTipMoment`.
    #[arg(long, value_enum, default_value_t = Explore::Random)]
    explore: Explore,
    /// Hold each exploring action for a zeta-distributed 1 to N steps (temporally extended
    /// ε-greedy, Dabney et al. 2020); 0: one step.
    #[arg(long, default_value_t = 0)]
    repeat: usize,
    /// The search stage to learn (e.g. paper-B_search-1mm for the tilted case alone).
    #[arg(long, default_value = "search-1mm")]
    stage: String,
    /// Hidden sizes of the two LSTM layers (the paper's 20 and 15).
    #[arg(long, num_args = 2, value_names = ["H1", "H2"])]
    hidden: Option<Vec<u16>>,
    /// Write the final weights here.
    #[arg(long)]
    save: Option<PathBuf>,
    #[command(flatten)]
    cell: CellArgs,
    #[command(flatten, next_help_heading = "Learner (over presets/train.toml)")]
    knobs: LearnerFile,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Explore {
    Random,
    Baseline,
}

/// ε-greedy on the network, where the exploring action comes from the baseline (with
/// probability `scripted`) or uniformly at random, optionally held for several steps.
struct Explorer {
    greedy: GreedyPolicy,
    rng: SplitMix64,
    epsilon: f64,
    scripted: f64,
    repeat_max: usize,
    held: Option<(usize, usize)>,
}

impl Explorer {
    /// zeta(2) by inversion over 1..=max: P(n) ∝ n^-2.
    fn duration(&mut self) -> usize {
        let max = self.repeat_max.max(1);
        let z: f64 = (1..=max).map(|n| 1.0 / (n * n) as f64).sum();
        let mut u = self.rng.uniform() * z;
        for n in 1..=max {
            u -= 1.0 / (n * n) as f64;
            if u <= 0.0 {
                return n;
            }
        }
        max
    }
}

impl Policy for Explorer {
    fn begin_episode(&mut self) {
        self.greedy.begin_episode();
        self.held = None;
    }

    fn act(&mut self, o: &Observation) -> usize {
        let g = self.greedy.act(o); // keeps the LSTM state moving
        if let Some((a, n)) = self.held {
            self.held = (n > 1).then_some((a, n - 1));
            return a;
        }
        if self.rng.uniform() >= self.epsilon {
            return g;
        }
        if self.repeat_max > 0 {
            let a = self.rng.below(4);
            let n = self.duration();
            self.held = (n > 1).then_some((a, n - 1));
            return a;
        }
        if self.rng.uniform() < self.scripted {
            FollowTipMoment {
                sensor_height_m: 0.0,
            }
            .act(o)
        } else {
            self.rng.below(4)
        }
    }
}

pub fn run(args: Args) -> Result<()> {
    let params = args.cell.skill_params();
    let st = stage(&args.stage, &params).with_context(|| format!("no stage {}", args.stage))?;
    if st.spec.skill != Skill::Search {
        anyhow::bail!("--stage {}: not a search stage", args.stage);
    }
    let mut shape = NetworkShape::paper(Skill::Search);
    if let Some(h) = &args.hidden {
        (shape.h1, shape.h2) = (h[0], h[1]);
    }
    let mut knobs: LearnerFile = experiment::config::train_preset()?;
    knobs.override_with(&args.knobs);
    let mut cfg = ServiceConfig::paper("study", Skill::Search, st.name);
    cfg.max_episodes = Some(args.episodes as u64);
    cfg.train.seed = args.seed;
    knobs.apply(&mut cfg).map_err(anyhow::Error::msg)?;
    let init = QNetwork::random(shape, args.seed)?.to_flat();
    let mut trainer = Trainer::new(Skill::Search, shape, cfg.train, init)?;
    let sim = args.cell.sim();
    let (mut robot, mut eval_robot) = (SimRobot::new(sim.clone())?, SimRobot::new(sim)?);
    let schedule = EpsilonSchedule::paper();
    let mut rng = SplitMix64::new(args.seed, 77);
    let scripted = match args.explore {
        Explore::Baseline => 0.5,
        Explore::Random => 0.0,
    };
    let mut successes = 0;
    for e in 0..args.episodes {
        let epsilon = schedule.epsilon(e as u64);
        let mut p = Explorer {
            greedy: GreedyPolicy::new(QNetwork::from_flat(shape, &trainer.learner().params)?),
            rng: SplitMix64::new(rng.next_u64(), 1),
            epsilon,
            scripted,
            repeat_max: args.repeat,
            held: None,
        };
        let d = st.draw(&mut rng);
        let rec = run_episode(&mut robot, &st.spec_of(&d), &mut p, &st.scenario_of(&d))?;
        successes += (rec.outcome == EpisodeOutcome::Success) as usize;
        let states = vec![vec![0.0; shape.state_len()]; rec.steps.len().div_ceil(40)];
        for c in actor::chunk_episode(&rec, &states, "study", e as u64 + 1, 0, 40)? {
            trainer
                .insert(c)
                .map_err(|r| anyhow::anyhow!("chunk refused: {r:?}"))?;
        }
        trainer.train_allowed()?;
        if (e + 1) % 23 == 0 {
            let net = QNetwork::from_flat(shape, &trainer.learner().params)?;
            let (flat, tilted) = greedy_by_case(&mut eval_robot, &st, &net)?;
            println!(
                "episode {:3}  ε {epsilon:.2}  training successes so far {successes:3}  greedy flat {}/{}  tilted {}/{}",
                e + 1,
                flat.0,
                flat.1,
                tilted.0,
                tilted.1
            );
        }
    }
    if let Some(path) = &args.save {
        let net = QNetwork::from_flat(shape, &trainer.learner().params)?;
        std::fs::write(path, net.to_safetensors()?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("weights written to {}", path.display());
    }
    Ok(())
}

/// Greedy (successes, episodes) on the flat (S1, 0°) and the tilted (S2, 1.6°) case, over the
/// same 48 draws every time.
fn greedy_by_case(
    robot: &mut SimRobot,
    st: &actor::curriculum::Stage,
    net: &QNetwork,
) -> Result<((usize, usize), (usize, usize))> {
    let (mut flat, mut tilted) = ((0, 0), (0, 0));
    let mut rng = SplitMix64::new(999, 1);
    for _ in 0..48 {
        let d = st.draw(&mut rng);
        let mut g = GreedyPolicy::new(net.clone());
        let r = run_episode(robot, &st.spec, &mut g, &st.scenario_of(&d))?;
        let tally = if d.plate_tilt_rad > 0.0 {
            &mut tilted
        } else {
            &mut flat
        };
        tally.0 += (r.outcome == EpisodeOutcome::Success) as usize;
        tally.1 += 1;
    }
    Ok((flat, tilted))
}
