//! Greedy evaluations beside training: episodes that feed nothing back, spread over threads
//! on the evaluator's own cells, and the thread that runs them as the weights come.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

use actor::curriculum::{CASE_NAMES, SearchInPlace, Stage};
use anyhow::{Context, Result, anyhow};
use protocol::rng::SplitMix64;
use sim_robot::{SimConfig, SimRobot};
use skills::EpisodeOutcome;
use skills::network::{GreedyPolicy, QNetwork};

/// What an evaluation runs on: the cells, the stage, how many episodes from which seed, over
/// how many threads, and the search skill an insertion starts from.
#[derive(Clone)]
pub struct EvalSetup {
    pub sim: SimConfig,
    pub stage: Stage,
    pub episodes: usize,
    pub seed: u64,
    pub threads: usize,
    pub search: Option<SearchInPlace>,
}

/// Episodes run, successes and their summed time (s) of one Table II case.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CaseTally {
    pub run: usize,
    pub ok: usize,
    pub time_s: f64,
}

impl CaseTally {
    fn add(&mut self, other: CaseTally) {
        self.run += other.run;
        self.ok += other.ok;
        self.time_s += other.time_s;
    }
}

/// What an evaluation found.
#[derive(Clone, Copy, Debug)]
pub struct EvalResult {
    /// Success rate over all episodes; `None` when the evaluation stopped once the
    /// threshold was out of reach.
    pub rate: Option<f64>,
    /// Mean time of the successful episodes, s.
    pub mean_time_s: Option<f64>,
    pub episodes_run: usize,
    pub failures: usize,
    /// Per Table II case (`CASE_NAMES` order).
    pub by_case: [CaseTally; 3],
    /// The learner's update count of the evaluated weights (periodic evaluations).
    pub updates: Option<u64>,
}

impl EvalResult {
    /// Success rate per case the evaluation ran, by the case's name.
    pub fn case_rates(&self) -> BTreeMap<&'static str, f64> {
        CASE_NAMES
            .iter()
            .zip(self.by_case)
            .filter(|(_, c)| c.run > 0)
            .map(|(name, c)| (*name, c.ok as f64 / c.run as f64))
            .collect()
    }

    /// Mean time of the successful episodes per case that had one, s.
    pub fn case_times(&self) -> BTreeMap<&'static str, f64> {
        CASE_NAMES
            .iter()
            .zip(self.by_case)
            .filter(|(_, c)| c.ok > 0)
            .map(|(name, c)| (*name, c.time_s / c.ok as f64))
            .collect()
    }

    fn of(by_case: [CaseTally; 3], episodes: usize) -> Self {
        let mut all = CaseTally::default();
        by_case.iter().for_each(|c| all.add(*c));
        Self {
            rate: (all.run == episodes).then(|| all.ok as f64 / episodes.max(1) as f64),
            mean_time_s: (all.ok > 0).then(|| all.time_s / all.ok as f64),
            episodes_run: all.run,
            failures: all.run - all.ok,
            by_case,
            updates: None,
        }
    }
}

/// One evaluation thread's share: episodes t, t + threads, … Episode j's scenario comes from
/// its own stream, so every evaluation of a stage sees the same scenarios and two evaluations
/// differ only by their weights.
fn evaluate_share(
    setup: &EvalSetup,
    net: &QNetwork,
    t: usize,
    threads: usize,
    failures: &AtomicUsize,
    give_up_after: Option<usize>,
) -> Result<[CaseTally; 3]> {
    super::priority::yield_to_learner();
    let mut robot = SimRobot::new(setup.sim.clone())?;
    let mut policy = GreedyPolicy::new(net.clone());
    let mut by_case = [CaseTally::default(); 3];
    for j in (t..setup.episodes).step_by(threads) {
        if give_up_after.is_some_and(|g| failures.load(Ordering::Relaxed) > g) {
            break;
        }
        let mut rng = SplitMix64::new(setup.seed, 0xe7a1_0000 + j as u64);
        let ep = setup
            .stage
            .run(&mut robot, setup.search.as_ref(), &mut policy, &mut rng)?;
        let tally = &mut by_case[ep.case];
        tally.run += 1;
        if ep.record.outcome == EpisodeOutcome::Success {
            tally.ok += 1;
            tally.time_s += ep.record.duration_s;
        } else {
            // Counted as it happens, so that every thread stops soon once one has given up.
            failures.fetch_add(1, Ordering::Relaxed);
        }
    }
    Ok(by_case)
}

/// Greedy episodes that feed nothing back, spread over `setup.threads` cells. With
/// `give_up_after` failures allowed, the evaluation stops as soon as one more has failed: it
/// can no longer reach the threshold, and `episodes_to_95` only asks whether it did.
pub fn evaluate(
    setup: &EvalSetup,
    net: &QNetwork,
    give_up_after: Option<usize>,
) -> Result<EvalResult> {
    let threads = setup.threads.clamp(1, setup.episodes.max(1));
    let failures = AtomicUsize::new(0);
    let shares: Vec<Result<[CaseTally; 3]>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let failures = &failures;
                scope.spawn(move || evaluate_share(setup, net, t, threads, failures, give_up_after))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow!("an evaluation thread panicked")))
            })
            .collect()
    });
    let mut by_case = [CaseTally::default(); 3];
    for share in shares {
        for (all, this) in by_case.iter_mut().zip(share?) {
            all.add(this);
        }
    }
    Ok(EvalResult::of(by_case, setup.episodes))
}

/// Weights to evaluate: the training episode count they stand for, the network, its updates.
type Job = (usize, QNetwork, u64);

/// Evaluations run beside training on their own thread: (episode count, weights) in,
/// (episode count, result) out, in order.
pub struct Evaluator {
    tx: Option<mpsc::Sender<Job>>,
    rx: mpsc::Receiver<Result<(usize, EvalResult)>>,
    handle: Option<std::thread::JoinHandle<()>>,
    pending: usize,
}

impl Evaluator {
    pub fn start(setup: EvalSetup, give_up_after: Option<usize>) -> Self {
        let (tx, jobs) = mpsc::channel::<Job>();
        let (done, rx) = mpsc::channel();
        let handle = std::thread::spawn(move || {
            for (at, net, updates) in jobs {
                let r = evaluate(&setup, &net, give_up_after).map(|e| {
                    let updates = Some(updates);
                    (at, EvalResult { updates, ..e })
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

    pub fn submit(&mut self, at: usize, net: QNetwork, updates: u64) -> Result<()> {
        self.tx
            .as_ref()
            .context("evaluator closed")?
            .send((at, net, updates))
            .map_err(|_| anyhow!("the evaluation thread ended"))?;
        self.pending += 1;
        Ok(())
    }

    /// Evaluations submitted and not yet taken.
    pub fn pending(&self) -> usize {
        self.pending
    }

    /// A finished evaluation, if there is one.
    pub fn try_take(&mut self) -> Option<Result<(usize, EvalResult)>> {
        let r = self.rx.try_recv().ok()?;
        self.pending -= 1;
        Some(r)
    }

    /// The next evaluation, waiting for it.
    pub fn take(&mut self) -> Result<(usize, EvalResult)> {
        let r = self
            .rx
            .recv()
            .map_err(|_| anyhow!("the evaluation thread ended"))?;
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
