//! The loop of one stage: the learner's turns, the training episodes' metrics into the log
//! and the progress, the periodic evaluations submitted and taken, and the stage's end.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use actor::curriculum::Stage;
use actor::node::ActorReport;
use anyhow::{Context, Result};
use learner::service::LearnerService;
use protocol::wire::EpisodeMetrics;

use super::eval::{EvalResult, EvalSetup, Evaluated, Evaluator, evaluate};
use super::log::{LearnerAt, Log};
use super::progress::Progress;
use super::{Keep, StageSummary, TrainOptions};

/// How long the end of a stage may wait for its last chunks and metrics.
const DRAIN_DEADLINE: Duration = Duration::from_secs(120);

/// A finished stage: its summary and its trained network (the weights it keeps: its best
/// evaluated, or its last; a search stage's are what the next stages start from).
pub struct StageDone {
    pub summary: StageSummary,
    pub net: skills::network::QNetwork,
}

/// A periodic evaluation that can be kept: one run whole (≥ 95 %; one given up saw too few
/// episodes to rank weights by), with its weights.
struct Candidate {
    at: usize,
    successes: usize,
    episodes: usize,
    /// Mean time of the successful episodes, s.
    time: f64,
    net: skills::network::QNetwork,
}

/// The mean time of an evaluation that can be kept: run whole, with a success.
fn whole_time(e: &EvalResult) -> Option<f64> {
    e.rate.and(e.mean_time_s)
}

/// The candidate a stage keeps, by index: for `Keep::Best` the one-standard-error rule
/// (Breiman et al. 1984, "Classification and Regression Trees", §3.4.3: of the models within
/// one standard error of the best, the simplest; here, of the evaluations whose successes lie
/// within one binomial standard error of the most, the quickest), the standard error
/// √(n p̃ (1 − p̃)) taken at Laplace's p̃ = (s + 1)/(n + 2) so that a perfect score has one too;
/// for `Keep::MostSuccesses` the most successes, then the quickest. Ties go to the later
/// weights (as good here, and trained longer).
fn choose(c: &[(usize, usize, usize, f64)], keep: Keep) -> Option<usize> {
    let (_, best, n, _) = *c.iter().max_by_key(|(_, s, _, _)| *s)?;
    let floor = match keep {
        Keep::Best => {
            let p = (best as f64 + 1.0) / (n as f64 + 2.0);
            best as f64 - (n as f64 * p * (1.0 - p)).sqrt()
        }
        Keep::MostSuccesses | Keep::Last => best as f64,
    };
    let mut pick: Option<usize> = None;
    for (i, &(_, s, _, t)) in c.iter().enumerate() {
        if (s as f64) < floor {
            continue;
        }
        let better = pick.is_none_or(|p| {
            let (_, ps, _, pt) = c[p];
            match keep {
                Keep::Best => t <= pt,
                _ => s > ps || (s == ps && t <= pt),
            }
        });
        if better {
            pick = Some(i);
        }
    }
    pick
}

/// A stage while it runs.
pub struct StageLoop<'r> {
    opts: &'r TrainOptions,
    stage: &'r Stage,
    svc: LearnerService,
    eval: Evaluator,
    progress: Progress,
    log: &'r mut Log,
    episodes: &'r bus::Inbox,
    episodes_to_95: Option<usize>,
    /// The periodic evaluations run whole, with their weights, in the order they were taken.
    candidates: Vec<Candidate>,
    /// The training episode count of the next periodic evaluation.
    next_eval: usize,
    started: Instant,
}

impl<'r> StageLoop<'r> {
    pub fn new(
        opts: &'r TrainOptions,
        stage: &'r Stage,
        svc: LearnerService,
        eval: Evaluator,
        progress: Progress,
        (log, episodes): (&'r mut Log, &'r bus::Inbox),
        started: Instant,
    ) -> Self {
        Self {
            opts,
            stage,
            svc,
            eval,
            progress,
            log,
            episodes,
            episodes_to_95: None,
            candidates: Vec::new(),
            // The stage's starting weights are evaluated too: what it learned is measured
            // against them, and a stage that only lost (a search going on from another's
            // weights) can keep them.
            next_eval: 0,
            started,
        }
    }

    /// Trains until the learner has sent stop and done every update the episodes allow, or
    /// every actor has ended.
    pub fn train(&mut self, actors: &[JoinHandle<Result<ActorReport>>]) -> Result<()> {
        let mut redrawn = Instant::now();
        loop {
            let running = self.svc.poll(Duration::from_millis(2))?;
            self.drain_episodes()?;
            // With one actor (lockstep) the evaluated weights are those after every update
            // the first `next_eval` episodes allow, so a run's evaluations, like its training,
            // follow from its seed.
            if self.opts.actors > 1 || self.svc.caught_up() {
                self.submit_due()?;
            }
            while let Some(r) = self.eval.try_take() {
                self.take_eval(r)?;
                self.progress.show(self.svc.episodes(), true);
            }
            if redrawn.elapsed() >= Duration::from_millis(500) {
                // The stage's mean: in lockstep, updates come in bursts after each episode.
                let ups = self.svc.learner().updates as f64 / self.started.elapsed().as_secs_f64();
                self.progress.set_updates_per_s(ups);
                self.progress.show(self.svc.episodes(), false);
                redrawn = Instant::now();
            }
            if actors.iter().all(|h| h.is_finished()) {
                if !self.svc.stopping() {
                    // Every actor ended before the stage did (an actor's error, surfaced by the
                    // join): stop rather than wait for episodes that will not come.
                    self.svc.stop_actors()?;
                    return Ok(());
                }
                if !running {
                    return Ok(());
                }
            }
        }
    }

    /// Logs the stage's training episodes that have arrived; metrics of another stage, or
    /// that are not episode metrics, are skipped.
    fn drain_episodes(&mut self) -> Result<()> {
        while let Some(m) = self.episodes.try_recv_json::<EpisodeMetrics>() {
            let Ok(m) = m else { continue };
            if m.stage != self.stage.name {
                continue;
            }
            self.progress.record(m.success, m.epsilon as f64);
            let (loss, mean_q) = self.svc.last_stats();
            let updates = self.svc.learner().updates;
            let at = LearnerAt {
                updates,
                loss,
                mean_q,
            };
            self.log
                .train(self.stage.name, &m, &at, self.progress.rate())?;
        }
        Ok(())
    }

    /// Submits the periodic evaluations whose episode count the learner has reached, each with
    /// the learner's current weights and update count.
    fn submit_due(&mut self) -> Result<()> {
        while self.svc.episodes() as usize >= self.next_eval && self.next_eval <= self.opts.episodes
        {
            let updates = self.svc.learner().updates;
            self.eval
                .submit(self.next_eval, self.svc.network()?, updates)?;
            self.next_eval += self.opts.eval_every;
        }
        Ok(())
    }

    fn take_eval(&mut self, r: Result<Evaluated>) -> Result<()> {
        let Evaluated { at, result: e, net } = r?;
        let greedy = match e.rate {
            Some(rate) => {
                if rate >= 0.95 && self.episodes_to_95.is_none_or(|x| at < x) {
                    self.episodes_to_95 = Some(at);
                }
                format!("{:.0}% @{at}", 100.0 * rate)
            }
            None => format!("<95% @{at} ({} failed of {})", e.failures, e.episodes_run),
        };
        if let Some(time) = whole_time(&e) {
            self.candidates.push(Candidate {
                at,
                successes: e.successes(),
                episodes: e.episodes_run,
                time,
                net,
            });
        }
        self.progress.set_greedy(greedy);
        self.log.eval(self.stage.name, at, &e)
    }

    /// The last chunks and metrics of the stage, and the updates an episode that was in flight
    /// when the stop went out allows (so updates = what the episodes allow); then the
    /// evaluations left for those last updates.
    pub fn drain(&mut self, episodes_run: u64) -> Result<()> {
        let deadline = Instant::now() + DRAIN_DEADLINE;
        while (self.svc.episodes() < episodes_run
            || self.log.train_lines() < episodes_run
            || !self.svc.finished())
            && Instant::now() < deadline
        {
            self.svc.poll(Duration::from_millis(2))?;
            self.drain_episodes()?;
        }
        self.submit_due()?;
        while self.eval.pending() > 0 {
            let r = self.eval.take();
            self.take_eval(r)?;
        }
        Ok(())
    }

    /// Fig. 9, the kept weights evaluated on `last`'s scenarios (none of the periodic
    /// evaluations'), the saved network and the summary.
    pub fn finish(self, last: EvalSetup) -> Result<StageDone> {
        let (name, opts) = (self.stage.name, self.opts);
        self.log.plot(&opts.out, name)?;
        // The weights the stage keeps: its best periodic evaluation's (chosen on those
        // scenarios; the final evaluation is on others), or the last.
        let mut candidates = self.candidates;
        // In the order taken, which is the order of the episodes evaluated at.
        candidates.sort_by_key(|c| c.at);
        let scores: Vec<_> = candidates
            .iter()
            .map(|c| (c.at, c.successes, c.episodes, c.time))
            .collect();
        let (kept_from, net) = match (opts.keep, choose(&scores, opts.keep)) {
            (Keep::Last, _) | (_, None) => (None, self.svc.network()?),
            (_, Some(i)) => {
                let c = candidates.swap_remove(i);
                (Some(c.at), c.net)
            }
        };
        let final_eval = evaluate(&last, &net, None)?;
        let rate = final_eval.rate.unwrap_or(0.0);
        self.progress.finish(self.svc.episodes());
        let weights = opts.out.join(format!("{name}.safetensors"));
        std::fs::write(&weights, net.to_safetensors()?)
            .with_context(|| format!("writing {}", weights.display()))?;
        let by_case = final_eval.case_rates();
        let cases: Vec<String> = by_case
            .iter()
            .map(|(c, r)| format!("{c} {:.0}%", 100.0 * r))
            .collect();
        let wall_s = self.started.elapsed().as_secs_f64();
        let kept = kept_from.map_or("the last".to_string(), |at| format!("episode {at}'s"));
        println!(
            "stage {name} done: {} episodes, greedy success {:.0}% ({}) with {kept} weights, episodes to 95%: {}, {wall_s:.0} s",
            self.svc.episodes(),
            100.0 * rate,
            cases.join(", "),
            self.episodes_to_95
                .map_or("not reached".to_string(), |e| e.to_string()),
        );
        if self.svc.refusals().total() > 0 {
            tracing::warn!(refusals = ?self.svc.refusals(), "experience refused during the stage");
        }
        let summary = StageSummary {
            stage: name,
            episodes: self.svc.episodes() as usize,
            episodes_to_95: self.episodes_to_95,
            kept_from_episode: kept_from,
            greedy_success: rate,
            skill: self.stage.spec.skill.name(),
            greedy_success_by_case: by_case,
            greedy_mean_time_s: final_eval.mean_time_s,
            greedy_mean_time_s_by_case: final_eval.case_times(),
            updates: self.svc.learner().updates,
            wall_s,
        };
        Ok(StageDone { summary, net })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(rate: Option<f64>, run: usize, failures: usize, time: f64) -> EvalResult {
        EvalResult {
            rate,
            mean_time_s: Some(time),
            episodes_run: run,
            failures,
            by_case: Default::default(),
            updates: None,
        }
    }

    #[test]
    fn only_evaluations_run_whole_with_a_success_are_candidates() {
        assert_eq!(whole_time(&result(Some(0.97), 100, 3, 2.0)), Some(2.0));
        // Given up (6 failures in 40): not ranked, however many successes it saw.
        assert_eq!(whole_time(&result(None, 40, 6, 1.0)), None);
        let no_success = EvalResult {
            mean_time_s: None,
            ..result(Some(0.0), 2, 2, 0.0)
        };
        assert_eq!(whole_time(&no_success), None);
    }

    #[test]
    fn the_one_standard_error_rule_keeps_the_quickest_within_one_error_of_the_most_successes() {
        // Seed 1's insertion stage (docs/RESULTS.md): 99 successes at 3.04 s, 98 at 2.34 s.
        let c = [
            (170, 99, 100, 3.30),
            (210, 99, 100, 3.04),
            (220, 98, 100, 2.47),
            (230, 98, 100, 2.34),
            (240, 96, 100, 1.90),
        ];
        // p̃ = 100/102: one error is 1.39 successes, so 98 ties with 99 and 96 does not.
        assert_eq!(choose(&c, Keep::Best), Some(3));
        assert_eq!(choose(&c, Keep::MostSuccesses), Some(1));
        // A perfect score has an error too, under one success: 99 does not tie with 100.
        let perfect = [(10, 100, 100, 2.3), (20, 99, 100, 2.0), (30, 100, 100, 2.4)];
        assert_eq!(choose(&perfect, Keep::Best), Some(0));
        // Equal on both: the later.
        let tie = [(10, 97, 100, 2.0), (20, 97, 100, 2.0)];
        assert_eq!(choose(&tie, Keep::Best), Some(1));
        assert_eq!(choose(&tie, Keep::MostSuccesses), Some(1));
        assert_eq!(choose(&[], Keep::Best), None);
    }
}
