//! `tenon train`: the paper's curriculum on the simulated cell, learner and actor in one
//! process, taking turns as the paper's two threads did on one laptop (Algorithms 1 and 2).
//!
//! Stages: search at d0 = 1 mm (ε from 1.0); search at d0 = 3 mm from those weights (ε from
//! 0.5); insertion. Every `eval_every` training episodes, `eval_episodes` greedy episodes that
//! feed nothing back; the first that succeed ≥ 95% give `episodes_to_95`.
//!
//! Not yet: actors as separate processes over Zenoh (`--actors` > 1 is refused), TensorBoard
//! scalars and the Fig. 9 plots. Insertion episodes start where the simulator puts a peg that
//! a successful search left ("just inside the mouth"), not after a greedy search run.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use actor::curriculum::{STAGE_NAMES, Stage, curriculum};
use actor::{EpsilonGreedy, chunk_episode};
use anyhow::{Context, Result, bail};
use learner::replay::{RateLimiter, ReplayConfig, ReplayPool, SequenceSpec, StartState};
use learner::update::{QLearner, UpdateConfig};
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use serde::Serialize;
use sim_robot::{SimConfig, SimRobot};
use skills::network::QNetwork;
use skills::{EpisodeOutcome, run_episode};

/// The options of one run.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub out: PathBuf,
    pub seed: u64,
    /// Training episodes per stage (the paper's M = 230).
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Learner updates allowed per inserted step (Reverb's samples per insert, in sequences).
    pub updates_per_episode: usize,
    pub batch: usize,
    pub sim: SimConfig,
    pub update: UpdateConfig,
    /// Only these stages, in curriculum order.
    pub stages: Vec<String>,
    /// Rotation step Rd of the insertion's rotating actions, degrees (left open by the paper).
    pub rotation_step_deg: f64,
}

#[derive(Serialize)]
struct StageSummary {
    stage: &'static str,
    episodes: usize,
    episodes_to_95: Option<usize>,
    greedy_success: f64,
    /// Mean time of the successful greedy episodes of the final evaluation, s.
    greedy_mean_time_s: Option<f64>,
    updates: u64,
    wall_s: f64,
}

#[derive(Serialize)]
struct Summary {
    wall_s: f64,
    actors: usize,
    stages: Vec<StageSummary>,
}

#[derive(Serialize)]
struct EpisodeLine<'a> {
    kind: &'static str,
    stage: &'a str,
    episode: usize,
    epsilon: f64,
    steps: usize,
    reward: f64,
    success: bool,
    duration_s: f64,
    updates: u64,
    loss: f32,
    mean_q: f32,
}

/// Greedy episodes that feed nothing back: (success rate, mean success time).
fn evaluate(
    robot: &mut SimRobot,
    stage: &Stage,
    net: &QNetwork,
    episodes: usize,
    rng: &mut SplitMix64,
) -> Result<(f64, Option<f64>)> {
    let mut policy = EpsilonGreedy::new(net.clone(), 0.0, rng.next_u64(), 40);
    let (mut ok, mut time) = (0usize, 0.0);
    for _ in 0..episodes {
        let sc = stage.scenario(rng);
        let rec = run_episode(robot, &stage.spec, &mut policy, &sc)?;
        if rec.outcome == EpisodeOutcome::Success {
            ok += 1;
            time += rec.duration_s;
        }
    }
    let rate = ok as f64 / episodes.max(1) as f64;
    Ok((rate, (ok > 0).then(|| time / ok as f64)))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Runs the curriculum; returns the summary's path.
pub fn run(opts: &TrainOptions) -> Result<PathBuf> {
    if opts.episodes == 0 || opts.eval_every == 0 || opts.eval_episodes == 0 || opts.batch == 0 {
        bail!("--episodes, --eval-every, --eval-episodes and --batch must be at least 1");
    }
    opts.sim.validate()?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating the output folder {}", opts.out.display()))?;
    let metrics_path = opts.out.join("metrics.jsonl");
    let mut metrics = std::fs::File::create(&metrics_path)
        .with_context(|| format!("creating {}", metrics_path.display()))?;
    let start = Instant::now();
    let mut rng = SplitMix64::new(opts.seed, 0x7a1);
    let mut robot = SimRobot::new(opts.sim.clone())?;
    let mut summaries = Vec::new();
    let mut search_weights: Option<Vec<f32>> = None;
    let all = curriculum(opts.rotation_step_deg.to_radians());
    for s in &all {
        s.spec.validate()?;
    }
    let stages: Vec<Stage> = all
        .into_iter()
        .filter(|s| opts.stages.is_empty() || opts.stages.iter().any(|n| n == s.name))
        .collect();
    if stages.is_empty() {
        bail!("no stage selected: choose from {STAGE_NAMES}");
    }
    for stage in &stages {
        let stage_start = Instant::now();
        let shape = NetworkShape::paper(stage.spec.skill);
        let init = match (stage.spec.skill, &search_weights) {
            (Skill::Search, Some(w)) => w.clone(),
            _ => QNetwork::random(shape, rng.next_u64())?.to_flat(),
        };
        let mut learner = QLearner::new(shape, init, opts.update.clone())
            .context("initial weights do not fit the network")?;
        let mut pool = ReplayPool::new(ReplayConfig::default(), stage.spec.skill, shape);
        // Reverb-style: updates track inserted steps, whatever the actor's pace.
        let seq = SequenceSpec {
            burn_in: 0,
            length: None,
            start: StartState::Zero,
        };
        let mut limiter = RateLimiter::new(opts.updates_per_episode as f64, 0.0);
        let mut policy = EpsilonGreedy::new(
            QNetwork::from_flat(shape, &learner.params)?,
            1.0,
            rng.next_u64(),
            40,
        );
        let mut episodes_to_95 = None;
        let mut recent: Vec<bool> = Vec::new();
        let (mut last_loss, mut last_q) = (0.0, 0.0);
        let mut update_time = 0.0;
        println!(
            "stage {}: {} episodes, evaluation every {} with {} greedy episodes",
            stage.name, opts.episodes, opts.eval_every, opts.eval_episodes
        );
        for ep in 0..opts.episodes {
            let eps = stage.schedule.epsilon(ep as u64);
            policy.update(QNetwork::from_flat(shape, &learner.params)?, eps);
            let sc = stage.scenario(&mut rng);
            let rec = run_episode(&mut robot, &stage.spec, &mut policy, &sc)?;
            let success = rec.outcome == EpisodeOutcome::Success;
            let chunks = chunk_episode(
                &rec,
                policy.chunk_states(),
                "sim-0",
                ep as u64,
                learner.updates,
                40,
            )?;
            for c in chunks {
                if let Err(why) = pool.insert(c) {
                    tracing::warn!(?why, "own experience refused");
                }
            }
            if pool.ready() {
                let t0 = Instant::now();
                for _ in 0..opts.updates_per_episode {
                    if !limiter.may_sample(1, pool.inserted_episodes()) {
                        break;
                    }
                    let batch = pool.sample(&seq, opts.batch, |n| rng.below(n));
                    let stats = learner.update(&batch);
                    limiter.sampled(1);
                    last_loss = stats.loss;
                    last_q = stats.mean_q;
                }
                update_time += t0.elapsed().as_secs_f64();
            }
            recent.push(success);
            if recent.len() > 20 {
                recent.remove(0);
            }
            let line = EpisodeLine {
                kind: "train",
                stage: stage.name,
                episode: ep + 1,
                epsilon: eps,
                steps: rec.steps.len(),
                reward: rec.reward,
                success,
                duration_s: rec.duration_s,
                updates: learner.updates,
                loss: last_loss,
                mean_q: last_q,
            };
            writeln!(metrics, "{}", serde_json::to_string(&line)?)?;
            if (ep + 1) % opts.eval_every == 0 {
                let net = QNetwork::from_flat(shape, &learner.params)?;
                let (rate, _) = evaluate(&mut robot, stage, &net, opts.eval_episodes, &mut rng)?;
                if rate >= 0.95 && episodes_to_95.is_none() {
                    episodes_to_95 = Some(ep + 1);
                }
                let ups = learner.updates as f64 / update_time.max(1e-9);
                println!(
                    "  {:>10} episode {:>4}/{}  success(last 20) {:>3.0}%  greedy {:>3.0}%  ε {:.3}  updates {} ({:.0}/s)  loss {:.4}",
                    stage.name,
                    ep + 1,
                    opts.episodes,
                    100.0 * recent.iter().filter(|&&s| s).count() as f64 / recent.len() as f64,
                    100.0 * rate,
                    eps,
                    learner.updates,
                    ups,
                    last_loss
                );
                writeln!(
                    metrics,
                    "{}",
                    serde_json::json!({"kind": "eval", "stage": stage.name, "episode": ep + 1, "greedy_success": rate})
                )?;
            }
        }
        let net = QNetwork::from_flat(shape, &learner.params)?;
        let (rate, mean_time) = evaluate(&mut robot, stage, &net, opts.eval_episodes, &mut rng)?;
        std::fs::write(
            opts.out.join(format!("{}.safetensors", stage.name)),
            net.to_safetensors()?,
        )?;
        if stage.spec.skill == Skill::Search {
            search_weights = Some(learner.params.clone());
        }
        println!(
            "stage {} done: greedy success {:.0}%, episodes to 95%: {}",
            stage.name,
            100.0 * rate,
            episodes_to_95.map_or("not reached".to_string(), |e| e.to_string())
        );
        summaries.push(StageSummary {
            stage: stage.name,
            episodes: opts.episodes,
            episodes_to_95,
            greedy_success: rate,
            greedy_mean_time_s: mean_time,
            updates: learner.updates,
            wall_s: stage_start.elapsed().as_secs_f64(),
        });
    }
    let summary = Summary {
        wall_s: start.elapsed().as_secs_f64(),
        actors: 1,
        stages: summaries,
    };
    let path = opts.out.join("summary.json");
    write_json(&path, &summary)?;
    Ok(path)
}
