//! `tenon train`: the paper's curriculum on simulated cells, a learner service and N actor
//! nodes over loopback Zenoh in one process, each with its own session as separate processes
//! would have (the same code `tenon learner` and `tenon actor` run).
//!
//! Stages: search at d0 = 1 mm (ε from 1.0); search at d0 = 3 mm from those weights (ε from
//! 0.5); insertion. Every `eval_every` training episodes (counted over all actors), the
//! weights of that moment are evaluated on `eval_episodes` greedy episodes that feed nothing
//! back, on the evaluator's own cells; the first evaluation that succeeds ≥ 95% gives
//! `episodes_to_95`. With one actor the learner and actor alternate (lockstep), so a run is
//! reproducible from its seed, its periodic evaluations included (each evaluates the weights
//! after every update its episodes allow).
//!
//! Insertion episodes start where the trained search, run greedily, leaves the peg; where it
//! fails, from the simulator's placement just inside the mouth. Writes `metrics.jsonl`,
//! TensorBoard scalars under `tb/`, the Fig. 9 plot per stage and `summary.json`.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use actor::curriculum::{
    STAGE_NAMES, SearchInPlace, SkillParams, Stage, curriculum, insertion_after_search,
    per_configuration,
};
use actor::node::{NodeConfig, run_actor};
use anyhow::{Context, Result, bail};
use bus::Endpoints;
use bus::zenoh::Wait;
use bus::zenoh::handlers::FifoChannel;
use learner::config::LearnerFile;
use learner::service::{LearnerService, ServiceConfig};
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::{EpisodeMetrics, Keys, NetworkShape};
use serde::Serialize;
use sim_robot::{SimConfig, SimRobot};
use skills::network::{GreedyPolicy, QNetwork};
use skills::{EpisodeOutcome, run_episode};

/// The options of one run.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub out: PathBuf,
    pub seed: u64,
    /// Simulated robots, each an actor node with its own Zenoh session.
    pub actors: usize,
    /// Training episodes per stage (the paper's M = 230), all actors together.
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_episodes: usize,
    pub sim: SimConfig,
    /// The learner's knobs (a preset file with the command line's flags over it), laid
    /// over the paper's defaults for every stage.
    pub learner: LearnerFile,
    /// Only these stages, in curriculum order.
    pub stages: Vec<String>,
    /// Rotation step Rd of the insertion's rotating actions, degrees (left open by the paper).
    pub rotation_step_deg: f64,
    /// The search's success drop Δzs, mm (the paper's 0.5).
    pub search_drop_mm: f64,
    /// Run every periodic evaluation to the end, even once 95 % is out of reach.
    pub full_evaluations: bool,
    /// One skill per Table II configuration, as the paper trained them (seven stages),
    /// instead of one search and one insertion skill drawing from all the cases.
    pub per_configuration: bool,
}

mod results;

const RUN: &str = "train";

impl TrainOptions {
    /// Rd from the options; the state's moment about the peg tip of the training cell.
    fn skill_params(&self) -> SkillParams {
        SkillParams {
            rotation_step_rad: self.rotation_step_deg.to_radians(),
            moment_reference_m: self.sim.sensor_height_mm * 1e-3,
            search_drop_m: self.search_drop_mm * 1e-3,
        }
    }
}

#[derive(Serialize)]
struct StageSummary {
    stage: &'static str,
    episodes: usize,
    episodes_to_95: Option<usize>,
    greedy_success: f64,
    /// The skill the stage trains (`Skill::name`: "search" or "insertion").
    skill: &'static str,
    /// The final evaluation's success rate per Table II case it drew from (paper-1: 10 µm
    /// at 0° from 1 mm; paper-A: from 3 mm; paper-B: 20 µm at 1.6°).
    greedy_success_by_case: std::collections::BTreeMap<&'static str, f64>,
    /// Mean time of the successful greedy episodes of the final evaluation, s.
    greedy_mean_time_s: Option<f64>,
    /// The same per Table II case (cases with a success).
    greedy_mean_time_s_by_case: std::collections::BTreeMap<&'static str, f64>,
    updates: u64,
    wall_s: f64,
}

#[derive(Serialize)]
struct Summary {
    wall_s: f64,
    actors: usize,
    stages: Vec<StageSummary>,
}

/// What an evaluation runs on: the cells, the stage, how many episodes from which seed, over
/// how many threads, and the search skill an insertion starts from.
#[derive(Clone)]
struct EvalSetup {
    sim: SimConfig,
    stage: Stage,
    episodes: usize,
    seed: u64,
    threads: usize,
    search: Option<SearchInPlace>,
}

/// What an evaluation found.
#[derive(Clone, Copy, Debug)]
struct EvalResult {
    /// Success rate over all episodes; `None` when the evaluation stopped once the
    /// threshold was out of reach.
    rate: Option<f64>,
    /// Mean time of the successful episodes, s.
    mean_time_s: Option<f64>,
    episodes_run: usize,
    failures: usize,
    /// (episodes run, successes, their summed time in s) per Table II case
    /// (`actor::curriculum::CASE_NAMES`).
    by_case: [(usize, usize, f64); 3],
    /// The learner's update count of the evaluated weights (periodic evaluations).
    updates: Option<u64>,
}

impl EvalResult {
    /// Success rate per case the evaluation ran, by the case's name.
    fn case_rates(&self) -> std::collections::BTreeMap<&'static str, f64> {
        actor::curriculum::CASE_NAMES
            .iter()
            .zip(self.by_case)
            .filter(|(_, (n, _, _))| *n > 0)
            .map(|(name, (n, ok, _))| (*name, ok as f64 / n as f64))
            .collect()
    }

    /// Mean time of the successful episodes per case that had one, s.
    fn case_times(&self) -> std::collections::BTreeMap<&'static str, f64> {
        actor::curriculum::CASE_NAMES
            .iter()
            .zip(self.by_case)
            .filter(|(_, (_, ok, _))| *ok > 0)
            .map(|(name, (_, ok, time))| (*name, time / ok as f64))
            .collect()
    }
}

/// Lowers the calling thread's scheduling priority (its nice value + 10, this thread only).
///
/// In one process the learner is the critical path: every stage needs its planned updates,
/// and several actors wait for them anyway (the samples-per-insert limit). The evaluations,
/// and the actors when there are several, run at a lower priority so that they fill the cores
/// the learner leaves idle instead of taking them from it: with 4 actors on 2 cores they
/// slowed its updates (insertion 13.6 updates/s against 18.4 with 1 actor).
fn yield_to_learner() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: nice(2) only changes a scheduling attribute; on Linux the nice value is
        // per thread, so it applies to the calling thread alone, and raising one's own nice
        // (capped at 19) needs no privilege. It returns the new value, or −1 with errno set.
        let r = unsafe {
            *libc::__errno_location() = 0;
            libc::nice(10)
        };
        if r == -1 && std::io::Error::last_os_error().raw_os_error() != Some(0) {
            tracing::debug!(
                "could not lower a worker thread's priority: {}",
                std::io::Error::last_os_error()
            );
        }
    }
}

/// Greedy episodes that feed nothing back, spread over `threads` cells. Episode j's scenario
/// comes from its own stream, so every evaluation of a stage sees the same scenarios and two
/// evaluations differ only by their weights. With `give_up_after` failures allowed, the
/// evaluation stops as soon as one more has failed: it can no longer reach the threshold, and
/// `episodes_to_95` only asks whether it did.
fn evaluate(setup: &EvalSetup, net: &QNetwork, give_up_after: Option<usize>) -> Result<EvalResult> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let EvalSetup {
        sim,
        stage,
        episodes,
        seed,
        threads,
        search,
    } = setup;
    let (episodes, seed) = (*episodes, *seed);
    let search = search.as_ref();
    let threads = (*threads).clamp(1, episodes.max(1));
    let failures = AtomicUsize::new(0);
    /// (episodes run, successes, their summed time in s) per Table II case.
    type Tally = [(usize, usize, f64); 3];
    let results: Vec<Result<Tally>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let failures = &failures;
                scope.spawn(move || -> Result<Tally> {
                    yield_to_learner();
                    let mut robot = SimRobot::new(sim.clone())?;
                    let mut policy = GreedyPolicy::new(net.clone());
                    let mut by_case: Tally = [(0, 0, 0.0); 3];
                    for j in (t..episodes).step_by(threads) {
                        if give_up_after.is_some_and(|g| failures.load(Ordering::Relaxed) > g) {
                            break;
                        }
                        let mut rng = SplitMix64::new(seed, 0xe7a1_0000 + j as u64);
                        // The episode's case: its first draw, from a copy of its stream.
                        let case = stage.draw(&mut rng.clone()).case.min(2);
                        let rec = match (search, stage.spec.skill) {
                            (Some(s), Skill::Insertion) => {
                                insertion_after_search(&mut robot, stage, s, &mut policy, &mut rng)?
                                    .0
                            }
                            _ => {
                                let sc = stage.scenario(&mut rng);
                                run_episode(&mut robot, &stage.spec, &mut policy, &sc)?
                            }
                        };
                        by_case[case].0 += 1;
                        if rec.outcome == EpisodeOutcome::Success {
                            by_case[case].1 += 1;
                            by_case[case].2 += rec.duration_s;
                        } else {
                            failures.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Ok(by_case)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("an evaluation thread panicked")))
            })
            .collect()
    });
    let mut by_case: Tally = [(0, 0, 0.0); 3];
    for r in results {
        for (all, this) in by_case.iter_mut().zip(r?) {
            all.0 += this.0;
            all.1 += this.1;
            all.2 += this.2;
        }
    }
    let run: usize = by_case.iter().map(|c| c.0).sum();
    let ok: usize = by_case.iter().map(|c| c.1).sum();
    let time: f64 = by_case.iter().map(|c| c.2).sum();
    Ok(EvalResult {
        rate: (run == episodes).then(|| ok as f64 / episodes.max(1) as f64),
        mean_time_s: (ok > 0).then(|| time / ok as f64),
        episodes_run: run,
        failures: run - ok,
        by_case,
        updates: None,
    })
}

/// Submits the periodic evaluations whose episode count the learner has reached, each with the
/// learner's current weights and update count.
fn submit_due(
    eval: &mut Evaluator,
    svc: &LearnerService,
    next_eval: &mut usize,
    opts: &TrainOptions,
) -> Result<()> {
    while svc.episodes() as usize >= *next_eval && *next_eval <= opts.episodes {
        eval.submit(*next_eval, svc.network()?, svc.learner().updates)?;
        *next_eval += opts.eval_every;
    }
    Ok(())
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Evaluations run beside training on their own thread: (episode count, weights) in,
/// (episode count, rate, mean time) out.
struct Evaluator {
    tx: Option<mpsc::Sender<(usize, QNetwork, u64)>>,
    rx: mpsc::Receiver<Result<(usize, EvalResult)>>,
    handle: Option<std::thread::JoinHandle<()>>,
    pending: usize,
}

impl Evaluator {
    fn start(setup: EvalSetup, give_up_after: Option<usize>) -> Self {
        let (tx, jobs) = mpsc::channel::<(usize, QNetwork, u64)>();
        let (done, rx) = mpsc::channel();
        let handle = std::thread::spawn(move || {
            for (at, net, updates) in jobs {
                let r = evaluate(&setup, &net, give_up_after).map(|e| {
                    (
                        at,
                        EvalResult {
                            updates: Some(updates),
                            ..e
                        },
                    )
                });
                if done.send(r).is_err() {
                    break;
                }
            }
        });
        Self {
            tx: Some(tx),
            rx,
            handle: Some(handle),
            pending: 0,
        }
    }

    fn submit(&mut self, at: usize, net: QNetwork, updates: u64) -> Result<()> {
        self.tx
            .as_ref()
            .context("evaluator closed")?
            .send((at, net, updates))
            .map_err(|_| anyhow::anyhow!("the evaluation thread ended"))?;
        self.pending += 1;
        Ok(())
    }

    fn try_take(&mut self) -> Option<Result<(usize, EvalResult)>> {
        let r = self.rx.try_recv().ok()?;
        self.pending -= 1;
        Some(r)
    }

    fn take(&mut self) -> Result<(usize, EvalResult)> {
        let r = self
            .rx
            .recv()
            .map_err(|_| anyhow::anyhow!("the evaluation thread ended"))?;
        self.pending -= 1;
        r
    }
}

impl Drop for Evaluator {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The stage's progress line: a bar redrawn in place on a terminal, a line per evaluation
/// otherwise.
struct Progress {
    tty: bool,
    stage: &'static str,
    /// Training episodes of the stage.
    total: usize,
    recent: Vec<bool>,
    /// ε of the latest episode.
    epsilon: f64,
    updates_per_s: f64,
    /// The latest evaluation, as shown.
    greedy: String,
}

impl Progress {
    fn record(&mut self, success: bool) {
        self.recent.push(success);
        if self.recent.len() > 20 {
            self.recent.remove(0);
        }
    }

    fn rate(&self) -> f64 {
        if self.recent.is_empty() {
            return 0.0;
        }
        self.recent.iter().filter(|&&s| s).count() as f64 / self.recent.len() as f64
    }

    fn show(&self, episodes: u64) {
        let (stage, total, eps, ups, greedy) = (
            self.stage,
            self.total,
            self.epsilon,
            self.updates_per_s,
            &self.greedy,
        );
        let width = 30usize;
        let filled = ((episodes as usize).min(total) * width) / total.max(1);
        let bar: String = "#".repeat(filled) + &"-".repeat(width - filled);
        let line = format!(
            "{stage:>10} [{bar}] {episodes:>4}/{total}  success(last 20) {:>3.0}%  ε {eps:.3}  {ups:>4.0} updates/s  greedy {greedy}",
            100.0 * self.rate()
        );
        if self.tty {
            print!("\r{line}");
            let _ = std::io::stdout().flush();
        } else {
            println!("{line}");
        }
    }
}

/// Where a run's numbers go: `metrics.jsonl`, TensorBoard scalars under `tb/`, and the
/// stage's series for its Fig. 9.
struct Log {
    metrics: std::fs::File,
    tb: crate::tb::EventWriter,
    train_lines: usize,
    rewards: Vec<f64>,
    steps: Vec<f64>,
}

impl Log {
    fn begin_stage(&mut self) {
        self.train_lines = 0;
        self.rewards.clear();
        self.steps.clear();
    }

    /// One training episode: a metrics line, its scalars, the Fig. 9 series.
    fn train(
        &mut self,
        stage: &str,
        m: &EpisodeMetrics,
        svc: &LearnerService,
        progress: &mut Progress,
    ) -> Result<()> {
        self.train_lines += 1;
        let n = self.train_lines;
        progress.record(m.success);
        let (loss, q) = svc.last_stats();
        let line = serde_json::json!({
            "kind": "train", "stage": stage, "episode": n, "actor": m.actor,
            "epsilon": m.epsilon, "steps": m.steps, "reward": m.reward, "success": m.success,
            "duration_s": m.duration_s, "weight_version": m.weight_version,
            "updates": svc.learner().updates, "loss": loss, "mean_q": q,
        });
        writeln!(self.metrics, "{line}")?;
        let step = n as i64;
        self.tb.scalar(&format!("{stage}/reward"), step, m.reward)?;
        self.tb
            .scalar(&format!("{stage}/steps"), step, m.steps as f64)?;
        self.tb
            .scalar(&format!("{stage}/success_last20"), step, progress.rate())?;
        self.tb
            .scalar(&format!("{stage}/epsilon"), step, m.epsilon as f64)?;
        self.tb.scalar(&format!("{stage}/loss"), step, loss)?;
        self.tb.scalar(&format!("{stage}/mean_q"), step, q)?;
        self.rewards.push(m.reward);
        self.steps.push(m.steps as f64);
        Ok(())
    }

    fn eval(&mut self, stage: &str, at: usize, e: &EvalResult) -> Result<()> {
        writeln!(
            self.metrics,
            "{}",
            serde_json::json!({
                "kind": "eval", "stage": stage, "episode": at, "greedy_success": e.rate,
                "reached_95": e.rate.is_some_and(|r| r >= 0.95),
                "episodes_run": e.episodes_run, "failures": e.failures, "updates": e.updates,
            })
        )?;
        if let Some(rate) = e.rate {
            self.tb
                .scalar(&format!("{stage}/greedy_success"), at as i64, rate)?;
        }
        self.tb.flush()?;
        Ok(())
    }
}

/// Runs the curriculum; returns the summary's path.
pub fn run(opts: &TrainOptions) -> Result<PathBuf> {
    if opts.episodes == 0 || opts.eval_every == 0 || opts.eval_episodes == 0 {
        bail!("--episodes, --eval-every and --eval-episodes must be at least 1");
    }
    if opts.learner.lockstep.is_some() || opts.learner.seed.is_some() {
        bail!(
            "the learner preset sets `lockstep` or `seed`: tenon train chooses lockstep from --actors (1: lockstep) and seeds from --seed"
        );
    }
    // Checked once before anything starts (each stage applies it again).
    opts.learner
        .apply(&mut ServiceConfig::paper(RUN, Skill::Search, "search-1mm"))
        .map_err(|e| anyhow::anyhow!("learner preset: {e}"))?;
    if opts.actors == 0 || opts.actors > 64 {
        bail!("--actors {}: choose 1 to 64 simulated robots", opts.actors);
    }
    opts.sim.validate()?;
    let all = if opts.per_configuration {
        per_configuration(&opts.skill_params())
    } else {
        curriculum(&opts.skill_params())
    };
    for s in &all {
        s.spec.validate()?;
    }
    // A stage is chosen by its name, or per configuration also by the stage's part of it
    // (`insertion` picks every case's insertion).
    let chosen = |s: &Stage| {
        opts.stages.is_empty()
            || opts
                .stages
                .iter()
                .any(|n| n == s.name || s.name.split_once('_').is_some_and(|(_, st)| st == n))
    };
    let stages: Vec<Stage> = all.into_iter().filter(chosen).collect();
    if stages.is_empty() {
        bail!("no stage selected: choose from {STAGE_NAMES}");
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating the output folder {}", opts.out.display()))?;
    let metrics_path = opts.out.join("metrics.jsonl");
    let metrics = std::fs::File::create(&metrics_path)
        .with_context(|| format!("creating {}", metrics_path.display()))?;
    let tb_dir = opts.out.join("tb");
    let mut log = Log {
        metrics,
        tb: crate::tb::EventWriter::create(&tb_dir)
            .with_context(|| format!("creating TensorBoard events in {}", tb_dir.display()))?,
        train_lines: 0,
        rewards: Vec::new(),
        steps: Vec::new(),
    };
    println!(
        "writing {} (TensorBoard: tensorboard --logdir {})",
        log.tb.path().display(),
        tb_dir.display()
    );
    let start = Instant::now();
    let mut rng = SplitMix64::new(opts.seed, 0x7a1);

    // One listening session for the learner; each actor connects with its own.
    let endpoint = bus::free_loopback_endpoint()?;
    let session = bus::open(&Endpoints::listen(&endpoint))
        .with_context(|| format!("opening the learner's session on {endpoint}"))?;
    let keys = Keys::new(RUN)?;
    let episode_sub = session
        .declare_subscriber(keys.metrics_episode())
        .with(FifoChannel::new(65_536))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to episode metrics: {e}"))?;
    let actor_sessions: Vec<bus::Session> = (0..opts.actors)
        .map(|_| bus::open(&Endpoints::connect(&endpoint)))
        .collect::<Result<_, _>>()?;
    let eval_threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(8);
    let tty = std::io::stdout().is_terminal();

    let mut summaries = Vec::new();
    let mut search_weights: Option<Vec<f32>> = None;
    let mut case = None;
    for stage in &stages {
        // One skill per configuration: a new case starts from fresh weights.
        if stage.case != case {
            search_weights = None;
            case = stage.case;
        }
        let stage_start = Instant::now();
        let shape = NetworkShape::paper(stage.spec.skill);
        let init = match (stage.spec.skill, &search_weights) {
            (Skill::Search, Some(w)) => w.clone(),
            _ => QNetwork::random(shape, rng.next_u64())?.to_flat(),
        };
        let mut cfg = ServiceConfig::paper(RUN, stage.spec.skill, stage.name);
        cfg.shape = shape;
        cfg.schedule = stage.schedule;
        // The stage's length first: a decaying step size spans its planned updates.
        cfg.max_episodes = Some(opts.episodes as u64);
        opts.learner
            .apply(&mut cfg)
            .map_err(|e| anyhow::anyhow!("learner preset: {e}"))?;
        // Weights after every episode's worth of updates unless the preset says otherwise.
        if opts.learner.publish_every.is_none() {
            cfg.publish_every = (cfg.updates_per_episode.round() as u64).max(1);
        }
        cfg.lockstep = opts.actors == 1;
        cfg.seed = rng.next_u64();
        let mut svc =
            LearnerService::start(&session, cfg, init).context("starting the learner service")?;
        // Insertion starts where the trained search leaves the peg (the paper's "search skill
        // already in place"), when this run trained one.
        let search_in_place = match (stage.spec.skill, &search_weights) {
            (Skill::Insertion, Some(w)) => {
                let search = curriculum(&opts.skill_params())
                    .into_iter()
                    .find(|s| s.spec.skill == Skill::Search)
                    .context("the curriculum has no search stage")?;
                Some(SearchInPlace {
                    net: QNetwork::from_flat(NetworkShape::paper(Skill::Search), w)?,
                    spec: search.spec,
                })
            }
            (Skill::Insertion, None) => {
                println!(
                    "insertion without a search stage in this run: episodes start from the simulator's placement just inside the mouth"
                );
                None
            }
            _ => None,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let actor_seed = rng.next_u64();
        let handles: Vec<_> = actor_sessions
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let s = s.clone();
                let sim = opts.sim.clone();
                let stop = stop.clone();
                let mut cfg =
                    NodeConfig::new(RUN, &format!("sim-{i}"), actor_seed ^ (i as u64 + 1));
                cfg.skill_params = opts.skill_params();
                cfg.lockstep = opts.actors == 1;
                cfg.search_in_place = search_in_place.clone();
                let several = opts.actors > 1;
                std::thread::spawn(move || -> Result<actor::node::ActorReport> {
                    // One actor in lockstep is on the critical path itself: it and the learner
                    // take turns.
                    if several {
                        yield_to_learner();
                    }
                    let mut robot = SimRobot::new(sim)?;
                    Ok(run_actor(&s, &mut robot, &cfg, &stop)?)
                })
            })
            .collect();
        let setup = EvalSetup {
            sim: opts.sim.clone(),
            stage: stage.clone(),
            episodes: opts.eval_episodes,
            seed: rng.next_u64(),
            threads: eval_threads,
            search: search_in_place.clone(),
        };
        let mut eval = Evaluator::start(
            setup.clone(),
            (!opts.full_evaluations)
                .then(|| opts.eval_episodes - (opts.eval_episodes * 95).div_ceil(100)),
        );
        let mut progress = Progress {
            tty,
            stage: stage.name,
            total: opts.episodes,
            recent: Vec::new(),
            epsilon: stage.schedule.epsilon(0),
            updates_per_s: 0.0,
            greedy: "-".to_string(),
        };
        let mut episodes_to_95 = None;
        let mut next_eval = opts.eval_every;
        log.begin_stage();
        let mut update_clock = Instant::now();
        if !tty {
            println!(
                "stage {}: {} episodes over {} actor(s), evaluation every {} with {} greedy episodes",
                stage.name, opts.episodes, opts.actors, opts.eval_every, opts.eval_episodes
            );
        }
        let handle_eval = |r: Result<(usize, EvalResult)>,
                           log: &mut Log,
                           greedy: &mut String,
                           episodes_to_95: &mut Option<usize>|
         -> Result<()> {
            let (at, e) = r?;
            match e.rate {
                Some(rate) => {
                    if rate >= 0.95 && episodes_to_95.is_none_or(|x| at < x) {
                        *episodes_to_95 = Some(at);
                    }
                    *greedy = format!("{:.0}% @{at}", 100.0 * rate);
                }
                None => {
                    *greedy = format!("<95% @{at} ({} failed of {})", e.failures, e.episodes_run)
                }
            }
            log.eval(stage.name, at, &e)
        };
        loop {
            let running = svc.poll(Duration::from_millis(2))?;
            while let Ok(Some(sample)) = episode_sub.try_recv() {
                let Ok(m) =
                    protocol::codec::from_json::<EpisodeMetrics>(&sample.payload().to_bytes())
                else {
                    continue;
                };
                if m.stage != stage.name {
                    continue;
                }
                progress.epsilon = m.epsilon as f64;
                log.train(stage.name, &m, &svc, &mut progress)?;
            }
            // With one actor (lockstep) the evaluated weights are those after every update
            // the first `next_eval` episodes allow, so a run's evaluations, like its training,
            // follow from its seed (the poll loop used to catch the learner part-way).
            if opts.actors > 1 || svc.caught_up() {
                submit_due(&mut eval, &svc, &mut next_eval, opts)?;
            }
            while let Some(r) = eval.try_take() {
                handle_eval(r, &mut log, &mut progress.greedy, &mut episodes_to_95)?;
                if !tty {
                    progress.show(svc.episodes());
                }
            }
            if update_clock.elapsed() >= Duration::from_millis(500) {
                // The stage's mean: in lockstep, updates come in bursts after each episode.
                progress.updates_per_s =
                    svc.learner().updates as f64 / stage_start.elapsed().as_secs_f64();
                update_clock = Instant::now();
                if tty {
                    progress.show(svc.episodes());
                }
            }
            if handles.iter().all(|h| h.is_finished()) {
                if !svc.stopping() {
                    // Every actor ended before the stage did (an actor's error, surfaced by the
                    // join below): stop rather than wait for episodes that will not come.
                    svc.stop_actors()?;
                    break;
                }
                if !running {
                    break;
                }
            }
        }
        let mut episodes_run = 0u64;
        for h in handles {
            let report = h
                .join()
                .map_err(|_| anyhow::anyhow!("an actor thread panicked"))??;
            episodes_run += report.episodes;
        }
        // The last chunks and metrics of the stage, and the updates an episode that was in
        // flight when the stop went out allows (so updates = what the episodes allow).
        let deadline = Instant::now() + Duration::from_secs(120);
        while (svc.episodes() < episodes_run
            || (log.train_lines as u64) < episodes_run
            || !svc.finished())
            && Instant::now() < deadline
        {
            svc.poll(Duration::from_millis(2))?;
            while let Ok(Some(sample)) = episode_sub.try_recv() {
                if let Ok(m) =
                    protocol::codec::from_json::<EpisodeMetrics>(&sample.payload().to_bytes())
                    && m.stage == stage.name
                {
                    log.train(stage.name, &m, &svc, &mut progress)?;
                }
            }
        }
        // Evaluations the loop left for the last updates (now done).
        submit_due(&mut eval, &svc, &mut next_eval, opts)?;
        while eval.pending > 0 {
            let r = eval.take();
            handle_eval(r, &mut log, &mut progress.greedy, &mut episodes_to_95)?;
        }
        let png = opts.out.join(format!("learning-{}.png", stage.name));
        crate::plot::fig9(&png, stage.name, &log.rewards, &log.steps)
            .with_context(|| format!("writing {}", png.display()))?;
        let net = svc.network()?;
        let last = evaluate(
            &EvalSetup {
                seed: rng.next_u64(),
                ..setup
            },
            &net,
            None,
        )?;
        let rate = last.rate.unwrap_or(0.0);
        let mean_time = last.mean_time_s;
        progress.show(svc.episodes());
        if tty {
            println!();
        }
        std::fs::write(
            opts.out.join(format!("{}.safetensors", stage.name)),
            net.to_safetensors()?,
        )?;
        if stage.spec.skill == Skill::Search {
            search_weights = Some(svc.learner().acting_params().to_vec());
        }
        let by_case = last.case_rates();
        let cases: Vec<String> = by_case
            .iter()
            .map(|(c, r)| format!("{c} {:.0}%", 100.0 * r))
            .collect();
        println!(
            "stage {} done: {} episodes, greedy success {:.0}% ({}), episodes to 95%: {}, {:.0} s",
            stage.name,
            svc.episodes(),
            100.0 * rate,
            cases.join(", "),
            episodes_to_95.map_or("not reached".to_string(), |e| e.to_string()),
            stage_start.elapsed().as_secs_f64()
        );
        if svc.refusals().total() > 0 {
            tracing::warn!(refusals = ?svc.refusals(), "experience refused during the stage");
        }
        summaries.push(StageSummary {
            stage: stage.name,
            episodes: svc.episodes() as usize,
            episodes_to_95,
            greedy_success: rate,
            skill: stage.spec.skill.name(),
            greedy_success_by_case: by_case,
            greedy_mean_time_s: mean_time,
            greedy_mean_time_s_by_case: last.case_times(),
            updates: svc.learner().updates,
            wall_s: stage_start.elapsed().as_secs_f64(),
        });
    }
    let summary = Summary {
        wall_s: start.elapsed().as_secs_f64(),
        actors: opts.actors,
        stages: summaries,
    };
    let path = opts.out.join("summary.json");
    write_json(&path, &summary)?;
    let table = results::table_ii(&summary.stages);
    let results_path = opts.out.join("results.md");
    std::fs::write(&results_path, &table)
        .with_context(|| format!("writing {}", results_path.display()))?;
    println!("\n{table}");
    Ok(path)
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    fn own_nice() -> i32 {
        // SAFETY: getpriority reads the calling thread's nice value (PRIO_PROCESS, who = 0).
        unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
    }

    #[test]
    fn a_worker_lowers_its_own_priority_and_no_other_threads() {
        let before = own_nice();
        let (worker_before, worker_after) = std::thread::spawn(|| {
            let b = own_nice();
            super::yield_to_learner();
            (b, own_nice())
        })
        .join()
        .expect("worker");
        assert_eq!(worker_before, before);
        assert_eq!(worker_after, (before + 10).min(19));
        assert_eq!(own_nice(), before, "the calling thread keeps its priority");
    }
}
