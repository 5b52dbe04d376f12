//! A stage's progress: on a terminal one `indicatif` bar per stage, redrawn in place, with the
//! episode rate and the ETA; otherwise a plain line per evaluation.

use std::collections::VecDeque;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

/// Training episodes the success rate is taken over.
const WINDOW: usize = 20;

pub struct Progress {
    /// Hidden when the output is not a terminal.
    bar: ProgressBar,
    tty: bool,
    stage: &'static str,
    total: usize,
    recent: VecDeque<bool>,
    /// ε of the latest episode.
    epsilon: f64,
    updates_per_s: f64,
    /// The latest evaluation, as shown.
    greedy: String,
}

impl Progress {
    pub fn new(stage: &'static str, total: usize, epsilon: f64, tty: bool) -> Self {
        let bar = if tty {
            let style = ProgressStyle::with_template(
                "{prefix:>10} [{bar:30}] {pos:>4}/{len} episodes  {rate}  ETA {eta:>4}  {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:5.2} episodes/s", s.per_sec());
            })
            .progress_chars("#>-");
            let bar =
                ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stdout())
                    .with_style(style)
                    .with_prefix(stage);
            bar.enable_steady_tick(Duration::from_millis(500));
            bar
        } else {
            ProgressBar::hidden()
        };
        let p = Self {
            bar,
            tty,
            stage,
            total,
            recent: VecDeque::with_capacity(WINDOW + 1),
            epsilon,
            updates_per_s: 0.0,
            greedy: "-".to_string(),
        };
        p.bar.set_message(p.message());
        p
    }

    /// One training episode.
    pub fn record(&mut self, success: bool, epsilon: f64) {
        self.recent.push_back(success);
        if self.recent.len() > WINDOW {
            self.recent.pop_front();
        }
        self.epsilon = epsilon;
    }

    /// Success rate of the last 20 training episodes.
    pub fn rate(&self) -> f64 {
        if self.recent.is_empty() {
            return 0.0;
        }
        self.recent.iter().filter(|&&s| s).count() as f64 / self.recent.len() as f64
    }

    pub fn set_updates_per_s(&mut self, ups: f64) {
        self.updates_per_s = ups;
    }

    /// The latest evaluation, as shown.
    pub fn set_greedy(&mut self, greedy: String) {
        self.greedy = greedy;
    }

    fn message(&self) -> String {
        format!(
            "success(last {WINDOW}) {:>3.0}%  ε {:.3}  {:>4.0} updates/s  greedy {}",
            100.0 * self.rate(),
            self.epsilon,
            self.updates_per_s,
            self.greedy
        )
    }

    /// Redraws the bar at `episodes` (a terminal); elsewhere, with `line`, prints a line.
    pub fn show(&self, episodes: u64, line: bool) {
        if self.tty {
            self.bar.set_position(episodes.min(self.total as u64));
            self.bar.set_message(self.message());
        } else if line {
            deploy::outln!(
                "{:>10} {episodes:>4}/{} episodes  {}",
                self.stage,
                self.total,
                self.message()
            );
        }
    }

    /// Leaves the finished bar in place.
    pub fn finish(&self, episodes: u64) {
        self.show(episodes, true);
        self.bar.finish();
    }
}
