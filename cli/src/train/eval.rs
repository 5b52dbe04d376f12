//! Greedy evaluations beside training: episodes that feed nothing back, spread over threads
//! on the evaluator's own cells, and the thread that runs them as the weights come.

use std::collections::BTreeMap;
use std::sync::{Mutex, mpsc};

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

    /// Successes before the evaluation ended: every success of one run whole, or of one given
    /// up, those before the failure that put 95 % out of reach.
    pub fn successes(&self) -> usize {
        self.episodes_run - self.failures
    }

    /// The result of episodes `outcomes` (by index) when at most `give_up_after` failures are
    /// allowed: all of them, or the episodes up to and including the failure one past the
    /// allowance, in index order (so the result is the same however the threads ran).
    fn of(outcomes: &[Option<Outcome>], give_up_after: Option<usize>) -> Self {
        let mut by_case = [CaseTally::default(); 3];
        let mut all = CaseTally::default();
        // A missing episode (none is missing before the failure that ends an evaluation) ends
        // the tally too.
        for o in outcomes.iter().map_while(|o| o.as_ref()) {
            let tally = CaseTally {
                run: 1,
                ok: usize::from(o.ok),
                time_s: if o.ok { o.time_s } else { 0.0 },
            };
            by_case[o.case].add(tally);
            all.add(tally);
            if give_up_after.is_some_and(|g| all.run - all.ok > g) {
                break;
            }
        }
        Self {
            rate: (all.run == outcomes.len()).then(|| all.ok as f64 / outcomes.len().max(1) as f64),
            mean_time_s: (all.ok > 0).then(|| all.time_s / all.ok as f64),
            episodes_run: all.run,
            failures: all.run - all.ok,
            by_case,
            updates: None,
        }
    }
}

/// One evaluation episode: its Table II case, success, and time (s).
#[derive(Clone, Copy, Debug)]
struct Outcome {
    case: usize,
    ok: bool,
    time_s: f64,
}

/// Failures among the finished episodes before episode `j`.
fn failures_before(outcomes: &[Option<Outcome>], j: usize) -> usize {
    outcomes[..j].iter().flatten().filter(|o| !o.ok).count()
}

/// One evaluation thread's share: episodes t, t + threads, … Episode j's scenario comes from
/// its own stream, so every evaluation of a stage sees the same scenarios and two evaluations
/// differ only by their weights. With `give_up_after`, a thread skips episode j once more
/// failures than that are known among the episodes before it: j is then past the failure
/// that ends the evaluation, and every episode before that failure still runs.
fn evaluate_share(
    setup: &EvalSetup,
    net: &QNetwork,
    (t, threads): (usize, usize),
    outcomes: &Mutex<Vec<Option<Outcome>>>,
    give_up_after: Option<usize>,
) -> Result<()> {
    super::priority::yield_to_learner();
    let mut robot = SimRobot::new(setup.sim.clone())?;
    // The network's own argmax: weights are chosen on what the network learned; the
    // symmetric policy averages over frames at deployment only (`tenon eval --policy`), as
    // test-time augmentation does (docs/RESULTS.md, "the symmetric policy").
    let mut policy = GreedyPolicy::new(net.clone());
    let lock = || {
        outcomes
            .lock()
            .map_err(|_| anyhow!("an evaluation thread panicked"))
    };
    for j in (t..setup.episodes).step_by(threads) {
        if let Some(g) = give_up_after
            && failures_before(&lock()?, j) > g
        {
            break;
        }
        let mut rng = SplitMix64::new(setup.seed, 0xe7a1_0000 + j as u64);
        let ep = setup
            .stage
            .run(&mut robot, setup.search.as_ref(), &mut policy, &mut rng)?;
        lock()?[j] = Some(Outcome {
            case: ep.case,
            ok: ep.record.outcome == EpisodeOutcome::Success,
            time_s: ep.record.duration_s,
        });
    }
    Ok(())
}

/// Greedy episodes that feed nothing back, spread over `setup.threads` cells. With
/// `give_up_after` failures allowed, the evaluation ends at the failure one past it (in
/// episode order): it can no longer reach the threshold, and `episodes_to_95` only asks
/// whether it did. The result does not depend on the threads' timing.
pub fn evaluate(
    setup: &EvalSetup,
    net: &QNetwork,
    give_up_after: Option<usize>,
) -> Result<EvalResult> {
    let threads = setup.threads.clamp(1, setup.episodes.max(1));
    let outcomes = Mutex::new(vec![None; setup.episodes]);
    let shares: Vec<Result<()>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let outcomes = &outcomes;
                scope.spawn(move || {
                    evaluate_share(setup, net, (t, threads), outcomes, give_up_after)
                })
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
    shares.into_iter().collect::<Result<()>>()?;
    let outcomes = outcomes
        .into_inner()
        .map_err(|_| anyhow!("an evaluation thread panicked"))?;
    Ok(EvalResult::of(&outcomes, give_up_after))
}

/// Weights to evaluate: the training episode count they stand for, the network, its updates.
type Job = (usize, QNetwork, u64);

/// A periodic evaluation's result, with the weights it evaluated.
pub struct Evaluated {
    /// The training episode count the weights stand for.
    pub at: usize,
    pub result: EvalResult,
    pub net: QNetwork,
}

/// Evaluations run beside training on their own thread: weights in, [`Evaluated`] out, in
/// order.
pub struct Evaluator {
    tx: Option<mpsc::Sender<Job>>,
    rx: mpsc::Receiver<Result<Evaluated>>,
    handle: Option<std::thread::JoinHandle<()>>,
    pending: usize,
}

impl Evaluator {
    pub fn start(setup: EvalSetup, give_up_after: Option<usize>) -> Self {
        let (tx, jobs) = mpsc::channel::<Job>();
        let (done, rx) = mpsc::channel();
        let handle = std::thread::spawn(move || {
            for (at, net, updates) in jobs {
                let r = evaluate(&setup, &net, give_up_after).map(|e| Evaluated {
                    at,
                    result: EvalResult {
                        updates: Some(updates),
                        ..e
                    },
                    net,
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
    pub fn try_take(&mut self) -> Option<Result<Evaluated>> {
        let r = self.rx.try_recv().ok()?;
        self.pending -= 1;
        Some(r)
    }

    /// The next evaluation, waiting for it.
    pub fn take(&mut self) -> Result<Evaluated> {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn outcomes(oks: &[bool]) -> Vec<Option<Outcome>> {
        oks.iter()
            .enumerate()
            .map(|(j, &ok)| {
                Some(Outcome {
                    case: j % 3,
                    ok,
                    time_s: 1.0,
                })
            })
            .collect()
    }

    #[test]
    fn an_evaluation_run_whole_has_a_rate_and_outscores_one_given_up() {
        let whole = EvalResult::of(&outcomes(&[true, false, true, true]), Some(1));
        assert_eq!(whole.rate, Some(0.75));
        assert_eq!((whole.episodes_run, whole.failures), (4, 1));
        let given_up = EvalResult::of(&outcomes(&[true, true, false, false, true]), Some(1));
        assert_eq!(given_up.rate, None);
        assert_eq!((given_up.episodes_run, given_up.failures), (4, 2));
        assert!(whole.successes() > 0 && given_up.successes() == 2);
        // Of the same length, an evaluation run whole always scores above one given up.
        let whole = EvalResult::of(&outcomes(&[false, true, true, true, true]), Some(1));
        assert!(whole.successes() > given_up.successes());
        let by_case: usize = whole.by_case.iter().map(|c| c.run).sum();
        assert_eq!(by_case, 5);
    }

    #[test]
    fn a_given_up_evaluation_ends_at_the_same_failure_whatever_ran_after_it() {
        // The second failure (index 3) ends it; what a faster thread ran after it, or did
        // not run, changes nothing.
        let mut a = outcomes(&[true, false, true, false, true, true]);
        let b = a.clone();
        a[4] = None;
        a[5] = Some(Outcome {
            case: 2,
            ok: false,
            time_s: 3.0,
        });
        let (ra, rb) = (EvalResult::of(&a, Some(1)), EvalResult::of(&b, Some(1)));
        assert_eq!((ra.episodes_run, ra.failures), (4, 2));
        assert_eq!((rb.episodes_run, rb.failures), (4, 2));
        assert_eq!(ra.by_case, rb.by_case);
        // A thread skips an episode only once the failures before it pass the allowance.
        assert_eq!(failures_before(&a, 3), 1);
        assert_eq!(failures_before(&a, 4), 2);
    }
}
