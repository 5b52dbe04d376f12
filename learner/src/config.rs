//! A learner's parameters as a preset file and the flags give them: every knob of
//! [`ServiceConfig`] that a run may choose, declared once (`knobs!` below), each optional,
//! laid over the paper's defaults. The binary reads it from TOML (`tenon learner --config`,
//! `tenon train --learner-config`) and from the flags of both commands (`--gamma`, …); an
//! unknown key is an error, so a misspelt knob is never silently ignored.
//!
//! ```
//! use learner::config::LearnerFile;
//! use learner::service::ServiceConfig;
//! use protocol::Skill;
//! let file = LearnerFile { gamma: Some(0.95), sequence_length: Some(0), ..Default::default() };
//! let mut cfg = ServiceConfig::paper("run", Skill::Search, "search-1mm");
//! file.apply(&mut cfg).unwrap();
//! assert_eq!(cfg.train.update.gamma, 0.95);
//! assert_eq!(cfg.train.sequence.length, None); // 0: whole episodes
//! ```

use serde::{Deserialize, Serialize};

use crate::candle_backend::ComputeDevice;
use crate::replay::StartState;
use crate::service::ServiceConfig;
use crate::update::Backend;

/// How a preset's value for a knob lands in the field it sets, and is read back from it.
pub trait Knob<V> {
    fn set(&mut self, v: V);
    fn get(&self) -> Option<V>;
}

/// Most knobs are their field.
impl<T: Copy> Knob<T> for T {
    fn set(&mut self, v: T) {
        *self = v;
    }
    fn get(&self) -> Option<T> {
        Some(*self)
    }
}

/// `sequence_length`: 0 trains on whole episodes (`SequenceSpec::length` `None`).
impl Knob<usize> for Option<usize> {
    fn set(&mut self, v: usize) {
        *self = (v > 0).then_some(v);
    }
    fn get(&self) -> Option<usize> {
        Some(self.unwrap_or(0))
    }
}

/// `learning_rate_final`: unset keeps the step size constant.
impl Knob<f32> for Option<f32> {
    fn set(&mut self, v: f32) {
        *self = Some(v);
    }
    fn get(&self) -> Option<f32> {
        *self
    }
}

/// Declares the learner's knobs, once each: the doc comment is the flag's help and the
/// preset key's meaning, `#[arg(long)]` makes it a flag too (`#[arg(skip)]`: preset only),
/// the type is the preset value's, and the path is the `ServiceConfig` field it sets (where
/// its default lives). From this come the TOML keys ([`LearnerFile`]'s fields, unknown keys
/// refused), the flags (`#[command(flatten)]`), [`LearnerFile::override_with`],
/// [`LearnerFile::apply`], [`LearnerFile::of`] (the values a configuration holds, for the
/// help's defaults and `presets/paper.toml`'s test) and [`LearnerFile::KEYS`].
macro_rules! knobs {
    ($( $(#[$meta:meta])* $name:ident : $ty:ty => $($path:ident).+ ; )*) => {
        /// The knobs a preset (and the flags) may set; `None` keeps the default.
        #[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, clap::Args)]
        #[serde(deny_unknown_fields)]
        pub struct LearnerFile {
            $(
                $(#[$meta])*
                #[serde(default, skip_serializing_if = "Option::is_none")]
                pub $name: Option<$ty>,
            )*
        }

        impl LearnerFile {
            /// Every key, in declaration order.
            pub const KEYS: &[&str] = &[$(stringify!($name)),*];

            /// Every knob `over` sets replaces this one's (command-line flags over a preset
            /// file).
            pub fn override_with(&mut self, over: &LearnerFile) {
                $( if over.$name.is_some() { self.$name = over.$name; } )*
            }

            /// The value of every knob in `cfg`.
            pub fn of(cfg: &ServiceConfig) -> Self {
                Self { $( $name: <_ as Knob<$ty>>::get(&cfg.$($path).+), )* }
            }

            /// Each key with its value, as text (`None`: unset).
            pub fn values(&self) -> Vec<(&'static str, Option<String>)> {
                vec![$( (stringify!($name), self.$name.map(|v| v.to_string())) ),*]
            }

            fn set_fields(&self, cfg: &mut ServiceConfig) {
                $( if let Some(v) = self.$name { <_ as Knob<$ty>>::set(&mut cfg.$($path).+, v); } )*
            }
        }
    };
}

knobs! {
    /// Discount γ of the TD target (eq. 4; the paper leaves it open).
    #[arg(long)]
    gamma: f32 => train.update.gamma;
    /// Adam's step size.
    #[arg(long)]
    learning_rate: f32 => train.update.learning_rate;
    /// Steps of the return before bootstrapping (1: the paper's one-step Q-learning, eq. 4).
    #[arg(long)]
    n_step: usize => train.update.n_step;
    /// Updates between copies of the online weights into the target network.
    #[arg(long)]
    target_period: u64 => train.update.target_period;
    /// Double-DQN action selection (true or false).
    #[arg(long)]
    double_dqn: bool => train.update.double_dqn;
    /// Huber loss threshold κ.
    #[arg(long)]
    huber_kappa: f32 => train.update.huber_kappa;
    /// Global gradient norm above which the gradient is scaled down.
    #[arg(long)]
    max_grad_norm: f32 => train.update.max_grad_norm;
    /// Advantage learning's α (Bellemare et al. 2016; 0: plain Q-learning).
    #[arg(long)]
    advantage_alpha: f32 => train.update.advantage_alpha;
    /// Polyak averaging τ of the acting weights (0: act on the last update's weights).
    #[arg(long)]
    weight_averaging: f32 => train.update.weight_averaging;
    /// Adam's step size at the end of a linear decay from learning_rate (unset: constant).
    #[arg(long)]
    learning_rate_final: f32 => train.update.learning_rate_final;
    /// Updates the step size decays over (0 with learning_rate_final: the stage's planned
    /// updates, its episodes × updates_per_episode).
    #[arg(long)]
    lr_decay_updates: u64 => train.update.lr_decay_updates;
    /// Sequences per minibatch (the paper's P_batch).
    #[arg(long)]
    batch: usize => train.batch;
    /// Learner updates allowed per inserted episode (samples per insert).
    #[arg(long)]
    updates_per_episode: f64 => train.updates_per_episode;
    /// Updates between weight publications.
    #[arg(long)]
    publish_every: u64 => publish_every;
    /// Replay pool capacity in steps (the paper's P_replay).
    #[arg(long)]
    replay_capacity_steps: usize => train.replay.capacity_steps;
    /// Episodes in the pool before learning starts (the paper's E_threshold).
    #[arg(long)]
    min_episodes: usize => train.replay.min_episodes;
    /// Trained steps per sampled sequence; 0 trains on whole episodes.
    #[arg(long)]
    sequence_length: usize => train.sequence.length;
    /// Steps that only warm the LSTM up before the trained ones.
    #[arg(long)]
    burn_in: usize => train.sequence.burn_in;
    /// Where sampled sequences start the LSTM: zero, or stored (the actor's state at chunk
    /// starts).
    #[arg(long)]
    start_state: StartState => train.sequence.start;
    /// Prioritised replay's α (0: uniform sampling, the paper's).
    #[arg(long)]
    priority_exponent: f32 => train.replay.priority.exponent;
    /// Prioritised replay's β (importance weights).
    #[arg(long)]
    importance_exponent: f32 => train.replay.priority.importance;
    /// R2D2's η: a sequence's priority η·max|δ| + (1 − η)·mean|δ|.
    #[arg(long)]
    priority_eta: f32 => train.replay.priority.eta;
    /// Train sequences in random symmetric frames of the cell (true or false; see
    /// `TrainerConfig::symmetry_augmentation`).
    #[arg(long)]
    symmetry_augmentation: bool => train.symmetry_augmentation;
    /// The update's code: fused (the CPU kernels written for the paper's network, the
    /// fastest there) or candle (candle-nn's stock LSTM and candle's autograd, on --device).
    #[arg(long)]
    backend: Backend => train.update.backend;
    /// Where the candle backend computes: cpu, or cuda (a build with `--features cuda`).
    #[arg(long)]
    device: ComputeDevice => train.update.device;
    /// Threads an update runs on, the minibatch split between them (0: every core this
    /// machine offers). The fused backend's update is the same, bit for bit, whatever the
    /// number; the candle backend's differs by rounding.
    #[arg(long)]
    threads: usize => train.update.threads;
    /// Alternate with one actor, reproducibly (see `ServiceConfig::lockstep`); preset only.
    #[arg(skip)]
    lockstep: bool => lockstep;
    /// Seed of the minibatch draws; preset only (the commands have --seed).
    #[arg(skip)]
    seed: u64 => train.seed;
}

impl LearnerFile {
    /// Lays the set knobs over `cfg`, then checks the result: a value no learner can use is
    /// an error that names the key.
    pub fn apply(&self, cfg: &mut ServiceConfig) -> Result<(), String> {
        self.set_fields(cfg);
        let planned = cfg
            .max_episodes
            .map(|n| (n as f64 * cfg.train.updates_per_episode).round() as u64);
        let u = &mut cfg.train.update;
        if u.learning_rate_final.is_some()
            && u.lr_decay_updates == 0
            && let Some(n) = planned
        {
            u.lr_decay_updates = n;
        }
        cfg.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Skill;

    fn paper() -> ServiceConfig {
        ServiceConfig::paper("r", Skill::Search, "search-1mm")
    }

    #[test]
    fn an_empty_file_keeps_the_papers_defaults() {
        let mut cfg = paper();
        LearnerFile::default().apply(&mut cfg).unwrap();
        assert_eq!(cfg.train.batch, 64);
        assert_eq!(cfg.train.replay.capacity_steps, 20_000);
        assert_eq!(cfg.train.update, paper().train.update);
    }

    #[test]
    fn every_set_knob_lands_where_it_belongs() {
        let f = LearnerFile {
            gamma: Some(0.9),
            learning_rate: Some(3e-3),
            n_step: Some(3),
            target_period: Some(50),
            double_dqn: Some(false),
            huber_kappa: Some(2.0),
            max_grad_norm: Some(5.0),
            advantage_alpha: Some(0.9),
            weight_averaging: Some(0.99),
            learning_rate_final: Some(1e-4),
            lr_decay_updates: Some(5000),
            batch: Some(32),
            updates_per_episode: Some(2.5),
            publish_every: Some(4),
            replay_capacity_steps: Some(8000),
            min_episodes: Some(3),
            sequence_length: Some(1),
            burn_in: Some(2),
            start_state: Some(StartState::Zero),
            priority_exponent: Some(0.6),
            importance_exponent: Some(0.5),
            priority_eta: Some(0.8),
            symmetry_augmentation: Some(true),
            backend: Some(Backend::Candle),
            device: Some(ComputeDevice::Cpu),
            threads: Some(3),
            lockstep: Some(true),
            seed: Some(9),
        };
        let mut c = paper();
        f.apply(&mut c).unwrap();
        let u = &c.train.update;
        assert_eq!(
            (u.gamma, u.learning_rate, u.n_step, u.target_period),
            (0.9, 3e-3, 3, 50)
        );
        assert_eq!(
            (u.double_dqn, u.huber_kappa, u.max_grad_norm),
            (false, 2.0, 5.0)
        );
        assert_eq!((u.advantage_alpha, u.weight_averaging), (0.9, 0.99));
        assert_eq!(
            (u.learning_rate_final, u.lr_decay_updates),
            (Some(1e-4), 5000)
        );
        assert_eq!(
            (c.train.batch, c.train.updates_per_episode, c.publish_every),
            (32, 2.5, 4)
        );
        assert_eq!(
            (c.train.replay.capacity_steps, c.train.replay.min_episodes),
            (8000, 3)
        );
        assert_eq!(
            (c.train.sequence.length, c.train.sequence.burn_in),
            (Some(1), 2)
        );
        assert_eq!(c.train.sequence.start, StartState::Zero);
        let p = c.train.replay.priority;
        assert_eq!((p.exponent, p.importance, p.eta), (0.6, 0.5, 0.8));
        assert!(c.train.symmetry_augmentation);
        assert_eq!(
            (u.backend, u.device, u.threads),
            (Backend::Candle, ComputeDevice::Cpu, 3)
        );
        assert!(c.lockstep);
        assert_eq!(c.train.seed, 9);
    }

    #[test]
    fn the_step_size_decays_over_the_stages_planned_updates() {
        let mut c = paper();
        c.max_episodes = Some(230);
        c.train.updates_per_episode = 32.0;
        LearnerFile {
            learning_rate: Some(1e-3),
            learning_rate_final: Some(1e-4),
            ..Default::default()
        }
        .apply(&mut c)
        .unwrap();
        let u = &c.train.update;
        assert_eq!(u.lr_decay_updates, 230 * 32);
        assert_eq!(u.step_size(0), 1e-3);
        assert!((u.step_size(230 * 16) - 5.5e-4).abs() < 1e-9);
        assert!((u.step_size(230 * 32) - 1e-4).abs() < 1e-9);
        assert!((u.step_size(1 << 40) - 1e-4).abs() < 1e-9);
        // Without a final step size it stays constant.
        assert_eq!(
            paper().train.update.step_size(1 << 20),
            paper().train.update.learning_rate
        );
    }

    #[test]
    fn values_no_learner_can_use_are_errors_that_name_the_key() {
        let cases = [
            ("gamma = 1.5", "gamma"),
            ("learning_rate = nan", "learning_rate"),
            ("batch = 0", "batch"),
            ("batch = 1073741824", "batch"),
            ("publish_every = 0", "publish_every"),
            ("updates_per_episode = -1.0", "updates_per_episode"),
            ("replay_capacity_steps = 0", "replay_capacity_steps"),
            ("sequence_length = 1099511627776", "sequence_length"),
            ("advantage_alpha = 1.0", "advantage_alpha"),
            (
                "symmetry_augmentation = true\nstart_state = \"stored\"\nsequence_length = 20",
                "symmetry_augmentation",
            ),
            ("priority_exponent = -1.0", "priority_exponent"),
            ("weight_averaging = 1.0", "weight_averaging"),
            ("importance_exponent = 2.0", "importance_exponent"),
            ("threads = 100000", "threads"),
            ("device = \"cuda\"", "device"),
            // No decay horizon: neither lr_decay_updates nor a stage length.
            ("learning_rate_final = 1e-4", "learning_rate_final"),
            (
                "learning_rate_final = -1e-4\nlr_decay_updates = 100",
                "learning_rate_final",
            ),
        ];
        for (text, name) in cases {
            let f: LearnerFile = toml::from_str(text).unwrap();
            let e = f.apply(&mut paper()).unwrap_err();
            assert!(e.contains(name), "{name}: {e}");
        }
    }

    /// `presets/paper.toml` writes out every default (but `lockstep` and `seed`, which the
    /// commands set, and `learning_rate_final`, unset): applying it changes nothing.
    #[test]
    fn the_paper_preset_writes_out_every_default() {
        let text = include_str!("../../presets/paper.toml");
        let file: LearnerFile = toml::from_str(text).unwrap();
        for skill in [Skill::Search, Skill::Insertion] {
            let default = ServiceConfig::paper("r", skill, "s");
            let written = LearnerFile {
                lockstep: None,
                seed: None,
                ..LearnerFile::of(&default)
            };
            assert_eq!(file, written);
            assert_eq!(written.learning_rate_final, None);
            let mut c = ServiceConfig::paper("r", skill, "s");
            file.apply(&mut c).unwrap();
            assert_eq!(c.train, default.train);
            assert_eq!(c.publish_every, default.publish_every);
        }
    }

    #[test]
    fn a_preset_refuses_an_unknown_key_and_a_bad_value_by_name() {
        let e = toml::from_str::<LearnerFile>("gama = 0.9").unwrap_err();
        assert!(e.to_string().contains("gama"), "{e}");
        let e = toml::from_str::<LearnerFile>("start_state = \"random\"").unwrap_err();
        assert!(e.to_string().contains("random"), "{e}");
        let ok: LearnerFile = toml::from_str("start_state = \"stored\"\nbatch = 8").unwrap();
        assert_eq!(
            (ok.start_state, ok.batch),
            (Some(StartState::Stored), Some(8))
        );
    }

    #[test]
    fn every_knob_with_a_flag_is_one_and_flags_override_a_preset() {
        use clap::{Args, Command, FromArgMatches};
        let cmd = LearnerFile::augment_args(Command::new("t"));
        let flags: Vec<&str> = cmd.get_arguments().map(|a| a.get_id().as_str()).collect();
        let preset_only = ["lockstep", "seed"];
        for key in LearnerFile::KEYS {
            assert_eq!(flags.contains(key), !preset_only.contains(key), "{key}");
        }
        let m = cmd
            .try_get_matches_from([
                "t",
                "--gamma",
                "0.9",
                "--start-state",
                "stored",
                "--double-dqn",
                "false",
            ])
            .unwrap();
        let over = LearnerFile::from_arg_matches(&m).unwrap();
        let mut file: LearnerFile = toml::from_str("gamma = 0.5\nbatch = 8").unwrap();
        file.override_with(&over);
        assert_eq!(file.gamma, Some(0.9));
        assert_eq!(file.batch, Some(8));
        assert_eq!(file.start_state, Some(StartState::Stored));
        assert_eq!(file.double_dqn, Some(false));
    }
}
