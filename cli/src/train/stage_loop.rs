//! The loop of one stage: the learner's turns, the training episodes' metrics into the log
//! and the progress, the periodic evaluations submitted and taken, and the stage's end.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use actor::curriculum::Stage;
use actor::node::ActorReport;
use anyhow::{Context, Result};
use learner::service::LearnerService;
use protocol::wire::EpisodeMetrics;

use super::eval::{EvalResult, EvalSetup, Evaluator, evaluate};
use super::log::{LearnerAt, Log};
use super::progress::Progress;
use super::{StageSummary, TrainOptions};

/// How long the end of a stage may wait for its last chunks and metrics.
const DRAIN_DEADLINE: Duration = Duration::from_secs(120);

/// A finished stage: its summary and its trained network (its acting weights; a search
/// stage's are what the next stages start from).
pub struct StageDone {
    pub summary: StageSummary,
    pub net: skills::network::QNetwork,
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
            next_eval: opts.eval_every,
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

    fn take_eval(&mut self, r: Result<(usize, EvalResult)>) -> Result<()> {
        let (at, e) = r?;
        let greedy = match e.rate {
            Some(rate) => {
                if rate >= 0.95 && self.episodes_to_95.is_none_or(|x| at < x) {
                    self.episodes_to_95 = Some(at);
                }
                format!("{:.0}% @{at}", 100.0 * rate)
            }
            None => format!("<95% @{at} ({} failed of {})", e.failures, e.episodes_run),
        };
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

    /// Fig. 9, the final evaluation on `last`'s scenarios, the saved network and the summary.
    pub fn finish(self, last: EvalSetup) -> Result<StageDone> {
        let (name, opts) = (self.stage.name, self.opts);
        self.log.plot(&opts.out, name)?;
        let net = self.svc.network()?;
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
        println!(
            "stage {name} done: {} episodes, greedy success {:.0}% ({}), episodes to 95%: {}, {wall_s:.0} s",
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
