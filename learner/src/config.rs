//! A learner's parameters as a preset file gives them: every knob of [`ServiceConfig`] that a
//! run may choose, each optional, laid over the paper's defaults. The binary reads it from
//! TOML (`tenon learner --config`, `tenon train --learner-config`); an unknown key is an
//! error, so a misspelt knob is never silently ignored.
//!
//! ```
//! use learner::config::LearnerFile;
//! use learner::service::ServiceConfig;
//! use protocol::Skill;
//! let file = LearnerFile { gamma: Some(0.95), sequence_length: Some(0), ..Default::default() };
//! let mut cfg = ServiceConfig::paper("run", Skill::Search, "search-1mm");
//! file.apply(&mut cfg).unwrap();
//! assert_eq!(cfg.update.gamma, 0.95);
//! assert_eq!(cfg.sequence.length, None); // 0: whole episodes
//! ```

use serde::{Deserialize, Serialize};

use crate::replay::StartState;
use crate::service::ServiceConfig;

/// Where sampled sequences start the LSTM (R2D2's two choices).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StartStateName {
    /// From the actor's stored state at a chunk boundary.
    Stored,
    /// From zeros.
    Zero,
}

/// The knobs a preset may set; `None` keeps the default.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerFile {
    /// Discount γ (eq. 4).
    pub gamma: Option<f32>,
    /// Adam's step size.
    pub learning_rate: Option<f32>,
    /// Steps of the return before bootstrapping (1: one-step Q-learning, eq. 4).
    pub n_step: Option<usize>,
    /// Updates between target-network copies.
    pub target_period: Option<u64>,
    /// Double-DQN action selection.
    pub double_dqn: Option<bool>,
    /// Huber threshold κ.
    pub huber_kappa: Option<f32>,
    /// Global gradient norm clip.
    pub max_grad_norm: Option<f32>,
    /// Advantage learning's α (0: plain Q-learning).
    pub advantage_alpha: Option<f32>,
    /// Polyak averaging τ of the acting weights (0: act on the last update's weights).
    pub weight_averaging: Option<f32>,
    /// Adam's step size at the end of the decay (linear from `learning_rate`); unset:
    /// constant.
    pub learning_rate_final: Option<f32>,
    /// Updates the step size decays over; unset or 0 with `learning_rate_final`: the stage's
    /// planned updates (its episodes × `updates_per_episode`).
    pub lr_decay_updates: Option<u64>,
    /// Sequences per minibatch (P_batch).
    pub batch: Option<usize>,
    /// Updates allowed per inserted episode (samples per insert).
    pub updates_per_episode: Option<f64>,
    /// Updates between weight publications.
    pub publish_every: Option<u64>,
    /// Replay pool capacity in steps (P_replay).
    pub replay_capacity_steps: Option<usize>,
    /// Episodes before learning starts (E_threshold).
    pub min_episodes: Option<usize>,
    /// Trained steps per sequence; 0 trains on whole episodes.
    pub sequence_length: Option<usize>,
    /// Steps that only warm the LSTM up before the trained ones.
    pub burn_in: Option<usize>,
    /// Where sequences start the LSTM.
    pub start_state: Option<StartStateName>,
    /// Prioritised replay's α (0: uniform sampling, the paper's).
    pub priority_exponent: Option<f32>,
    /// Prioritised replay's β (importance weights).
    pub importance_exponent: Option<f32>,
    /// R2D2's η: a sequence's priority η·max|δ| + (1 − η)·mean|δ|.
    pub priority_eta: Option<f32>,
    /// Train sequences in random symmetric frames of the cell (see
    /// [`ServiceConfig::symmetry_augmentation`]).
    pub symmetry_augmentation: Option<bool>,
    /// Alternate with one actor, reproducibly (see [`ServiceConfig::lockstep`]).
    pub lockstep: Option<bool>,
    /// Seed of the minibatch draws.
    pub seed: Option<u64>,
}

impl LearnerFile {
    /// Every knob `over` sets replaces this one's (command-line flags over a preset file).
    pub fn override_with(&mut self, over: &LearnerFile) {
        macro_rules! take {
            ($($f:ident),*) => { $( if over.$f.is_some() { self.$f = over.$f; } )* };
        }
        take!(
            gamma,
            learning_rate,
            n_step,
            target_period,
            double_dqn,
            huber_kappa,
            max_grad_norm,
            advantage_alpha,
            weight_averaging,
            learning_rate_final,
            lr_decay_updates,
            batch,
            updates_per_episode,
            publish_every,
            replay_capacity_steps,
            min_episodes,
            sequence_length,
            burn_in,
            start_state,
            priority_exponent,
            importance_exponent,
            priority_eta,
            symmetry_augmentation,
            lockstep,
            seed
        );
    }

    /// Lays the set knobs over `cfg`, then checks the result: a value no learner can use is
    /// an error that names the key.
    pub fn apply(&self, cfg: &mut ServiceConfig) -> Result<(), String> {
        let u = &mut cfg.update;
        macro_rules! set {
            ($field:ident => $target:expr) => {
                if let Some(v) = self.$field {
                    $target = v;
                }
            };
        }
        set!(gamma => u.gamma);
        set!(learning_rate => u.learning_rate);
        set!(n_step => u.n_step);
        set!(target_period => u.target_period);
        set!(double_dqn => u.double_dqn);
        set!(huber_kappa => u.huber_kappa);
        set!(max_grad_norm => u.max_grad_norm);
        set!(advantage_alpha => u.advantage_alpha);
        set!(weight_averaging => u.weight_averaging);
        if let Some(f) = self.learning_rate_final {
            u.learning_rate_final = Some(f);
        }
        set!(lr_decay_updates => u.lr_decay_updates);
        set!(batch => cfg.batch);
        set!(updates_per_episode => cfg.updates_per_episode);
        set!(publish_every => cfg.publish_every);
        set!(replay_capacity_steps => cfg.replay.capacity_steps);
        set!(min_episodes => cfg.replay.min_episodes);
        set!(burn_in => cfg.sequence.burn_in);
        set!(priority_exponent => cfg.replay.priority.exponent);
        set!(importance_exponent => cfg.replay.priority.importance);
        set!(priority_eta => cfg.replay.priority.eta);
        set!(symmetry_augmentation => cfg.symmetry_augmentation);
        set!(lockstep => cfg.lockstep);
        set!(seed => cfg.seed);
        if let Some(n) = self.sequence_length {
            cfg.sequence.length = (n > 0).then_some(n);
        }
        if let Some(s) = self.start_state {
            cfg.sequence.start = match s {
                StartStateName::Stored => StartState::Stored,
                StartStateName::Zero => StartState::Zero,
            };
        }
        let planned = cfg
            .max_episodes
            .map(|n| (n as f64 * cfg.updates_per_episode).round() as u64);
        let u = &mut cfg.update;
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
        assert_eq!(cfg.batch, 64);
        assert_eq!(cfg.replay.capacity_steps, 20_000);
        assert_eq!(cfg.update, paper().update);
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
            start_state: Some(StartStateName::Zero),
            priority_exponent: Some(0.6),
            importance_exponent: Some(0.5),
            priority_eta: Some(0.8),
            symmetry_augmentation: Some(true),
            lockstep: Some(true),
            seed: Some(9),
        };
        let mut c = paper();
        f.apply(&mut c).unwrap();
        let u = &c.update;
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
            (c.batch, c.updates_per_episode, c.publish_every),
            (32, 2.5, 4)
        );
        assert_eq!((c.replay.capacity_steps, c.replay.min_episodes), (8000, 3));
        assert_eq!((c.sequence.length, c.sequence.burn_in), (Some(1), 2));
        assert_eq!(c.sequence.start, StartState::Zero);
        let p = c.replay.priority;
        assert_eq!((p.exponent, p.importance, p.eta), (0.6, 0.5, 0.8));
        assert!(c.symmetry_augmentation);
        assert!(c.lockstep);
        assert_eq!(c.seed, 9);
    }

    #[test]
    fn the_step_size_decays_over_the_stages_planned_updates() {
        let mut c = paper();
        c.max_episodes = Some(230);
        c.updates_per_episode = 32.0;
        LearnerFile {
            learning_rate: Some(1e-3),
            learning_rate_final: Some(1e-4),
            ..Default::default()
        }
        .apply(&mut c)
        .unwrap();
        let u = &c.update;
        assert_eq!(u.lr_decay_updates, 230 * 32);
        assert_eq!(u.step_size(0), 1e-3);
        assert!((u.step_size(230 * 16) - 5.5e-4).abs() < 1e-9);
        assert!((u.step_size(230 * 32) - 1e-4).abs() < 1e-9);
        assert!((u.step_size(1 << 40) - 1e-4).abs() < 1e-9);
        // Without a final step size it stays constant.
        assert_eq!(
            paper().update.step_size(1 << 20),
            paper().update.learning_rate
        );
    }

    #[test]
    fn values_no_learner_can_use_are_errors_that_name_the_key() {
        let cases = [
            LearnerFile {
                gamma: Some(1.5),
                ..Default::default()
            },
            LearnerFile {
                learning_rate: Some(f32::NAN),
                ..Default::default()
            },
            LearnerFile {
                batch: Some(0),
                ..Default::default()
            },
            LearnerFile {
                batch: Some(1 << 30),
                ..Default::default()
            },
            LearnerFile {
                publish_every: Some(0),
                ..Default::default()
            },
            LearnerFile {
                updates_per_episode: Some(-1.0),
                ..Default::default()
            },
            LearnerFile {
                replay_capacity_steps: Some(0),
                ..Default::default()
            },
            LearnerFile {
                sequence_length: Some(1 << 40),
                ..Default::default()
            },
            LearnerFile {
                advantage_alpha: Some(1.0),
                ..Default::default()
            },
            LearnerFile {
                symmetry_augmentation: Some(true),
                start_state: Some(StartStateName::Stored),
                sequence_length: Some(20),
                ..Default::default()
            },
            LearnerFile {
                priority_exponent: Some(-1.0),
                ..Default::default()
            },
            LearnerFile {
                weight_averaging: Some(1.0),
                ..Default::default()
            },
            LearnerFile {
                importance_exponent: Some(2.0),
                ..Default::default()
            },
            // No decay horizon: neither lr_decay_updates nor a stage length.
            LearnerFile {
                learning_rate_final: Some(1e-4),
                ..Default::default()
            },
            LearnerFile {
                learning_rate_final: Some(-1e-4),
                lr_decay_updates: Some(100),
                ..Default::default()
            },
        ];
        let names = [
            "gamma",
            "learning_rate",
            "batch",
            "batch",
            "publish_every",
            "updates_per_episode",
            "replay_capacity_steps",
            "sequence_length",
            "advantage_alpha",
            "symmetry_augmentation",
            "priority_exponent",
            "weight_averaging",
            "importance_exponent",
            "learning_rate_final",
            "learning_rate_final",
        ];
        for (f, name) in cases.iter().zip(names) {
            let e = f.apply(&mut paper()).unwrap_err();
            assert!(e.contains(name), "{name}: {e}");
        }
    }
}
