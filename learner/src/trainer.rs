//! The training step of Algorithm 2 without transport: the replay pool, the Q-learner, the
//! samples-per-insert rate limiter, symmetry augmentation and the priorities, in one type.
//! The learner service feeds it the chunks Zenoh brings; `tenon bench learner` and the
//! studies feed it directly. There is one training step in the code, this one.
//!
//! ```
//! use learner::trainer::{Trainer, TrainerConfig};
//! use protocol::{Skill, wire::NetworkShape};
//! use skills::network::QNetwork;
//! let shape = NetworkShape::paper(Skill::Search);
//! let init = QNetwork::random(shape, 1).unwrap().to_flat();
//! let mut t = Trainer::new(Skill::Search, shape, TrainerConfig::default(), init).unwrap();
//! assert!(!t.may_train()); // nothing in the pool yet (E_threshold = 10 episodes)
//! assert_eq!(t.train_allowed().unwrap(), 0);
//! ```

use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::{ExperienceChunk, NetworkShape};

use crate::replay::{
    RateLimiter, Rejection, ReplayConfig, ReplayPool, Sequence, SequenceSpec, StartState,
};
use crate::update::{LearnerParts, QLearner, UpdateConfig, UpdateError, UpdateStats};

/// The knobs of the training step. Defaults are the paper's (P_batch 64, whole-episode
/// sequences from zeros, 16 updates per episode, P_replay 20,000 steps, E_threshold 10).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainerConfig {
    pub replay: ReplayConfig,
    pub update: UpdateConfig,
    /// Sequences per minibatch (P_batch).
    pub batch: usize,
    pub sequence: SequenceSpec,
    /// Train each sampled sequence in a random one of the cell's eight symmetric frames
    /// (`skills::symmetry`: rotations and reflections in the plate's plane, under which the
    /// task and its rewards are unchanged): eight times the data, and the symmetry learnt
    /// rather than left to chance. Needs sequences that start from zeros.
    pub symmetry_augmentation: bool,
    /// Updates allowed per inserted episode (Reverb's samples per insert): results do not
    /// depend on how fast the actors run.
    pub updates_per_episode: f64,
    /// Seed of the minibatch and symmetry draws.
    pub seed: u64,
}

impl Default for TrainerConfig {
    fn default() -> Self {
        Self {
            replay: ReplayConfig::default(),
            update: UpdateConfig::default(),
            batch: 64,
            sequence: SequenceSpec {
                burn_in: 0,
                length: None,
                start: StartState::Zero,
            },
            symmetry_augmentation: false,
            updates_per_episode: 16.0,
            seed: 1,
        }
    }
}

/// Largest minibatch a configuration may ask for (a bigger one is a typo, not a plan).
pub const MAX_BATCH: usize = 4096;
/// Largest replay pool, in steps (10⁸ steps are several GB of observations).
pub const MAX_REPLAY_STEPS: usize = 100_000_000;
/// Longest sequence or burn-in, in steps.
pub const MAX_SEQUENCE_STEPS: usize = 10_000;

impl TrainerConfig {
    /// Refuses values no training step can use; the message names the knob as a preset
    /// spells it.
    pub fn validate(&self) -> Result<(), String> {
        self.update.validate()?;
        self.replay.priority.validate()?;
        if !(1..=MAX_BATCH).contains(&self.batch) {
            return Err(format!("batch {}: must lie in 1..={MAX_BATCH}", self.batch));
        }
        if !(self.updates_per_episode.is_finite() && self.updates_per_episode >= 0.0) {
            return Err(format!(
                "updates_per_episode {}: must be a finite number ≥ 0",
                self.updates_per_episode
            ));
        }
        if !(1..=MAX_REPLAY_STEPS).contains(&self.replay.capacity_steps) {
            return Err(format!(
                "replay_capacity_steps {}: must lie in 1..={MAX_REPLAY_STEPS}",
                self.replay.capacity_steps
            ));
        }
        if self.symmetry_augmentation
            && self.sequence.start == StartState::Stored
            && self.sequence.length.is_some()
        {
            return Err(
                "symmetry_augmentation needs start_state \"zero\" (or whole episodes): stored LSTM states are in the actor's frame"
                    .into(),
            );
        }
        if self.sequence.burn_in > MAX_SEQUENCE_STEPS
            || self.sequence.length.is_some_and(|n| n > MAX_SEQUENCE_STEPS)
        {
            return Err(format!(
                "burn_in and sequence_length must be at most {MAX_SEQUENCE_STEPS} steps"
            ));
        }
        Ok(())
    }
}

/// Why a trainer could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    #[error("configuration: {0}")]
    Config(String),
    #[error("the weights do not fit the {0:?} network (wrong length or a non-finite value)")]
    Weights(NetworkShape),
}

/// The pool, the learner and the rate limiter, with the generator of their draws.
#[derive(Debug)]
pub struct Trainer {
    config: TrainerConfig,
    skill: Skill,
    learner: QLearner,
    pool: ReplayPool,
    limiter: RateLimiter,
    rng: SplitMix64,
    last: Option<UpdateStats>,
}

/// What a checkpoint keeps of a trainer, by reference.
pub struct TrainerState<'a> {
    pub learner: LearnerParts,
    pub pool: &'a ReplayPool,
    pub limiter: &'a RateLimiter,
    pub rng: &'a SplitMix64,
}

impl Trainer {
    /// A new trainer from initial weights (flat, `skills::network` order).
    pub fn new(
        skill: Skill,
        shape: NetworkShape,
        config: TrainerConfig,
        init: Vec<f32>,
    ) -> Result<Self, TrainerError> {
        config.validate().map_err(TrainerError::Config)?;
        let learner = QLearner::new(shape, init, config.update.clone())
            .ok_or(TrainerError::Weights(shape))?;
        Ok(Self {
            pool: ReplayPool::new(config.replay.clone(), skill, shape),
            limiter: RateLimiter::new(config.updates_per_episode, 0.0),
            rng: SplitMix64::new(config.seed, 0x1ea7),
            learner,
            skill,
            config,
            last: None,
        })
    }

    /// A trainer exactly as checkpointed: the learner's parts, the pool, the rate limiter and
    /// the draws' generator.
    pub fn restore(
        skill: Skill,
        shape: NetworkShape,
        config: TrainerConfig,
        learner: LearnerParts,
        pool: ReplayPool,
        limiter: RateLimiter,
        rng: SplitMix64,
    ) -> Result<Self, TrainerError> {
        config.validate().map_err(TrainerError::Config)?;
        let learner = QLearner::from_parts(shape, config.update.clone(), learner)
            .ok_or(TrainerError::Weights(shape))?;
        Ok(Self {
            config,
            skill,
            learner,
            pool,
            limiter,
            rng,
            last: None,
        })
    }

    /// What a checkpoint needs to [`restore`](Self::restore) this trainer.
    pub fn state(&self) -> TrainerState<'_> {
        TrainerState {
            learner: self.learner.to_parts(),
            pool: &self.pool,
            limiter: &self.limiter,
            rng: &self.rng,
        }
    }

    pub fn config(&self) -> &TrainerConfig {
        &self.config
    }

    pub fn learner(&self) -> &QLearner {
        &self.learner
    }

    pub fn pool(&self) -> &ReplayPool {
        &self.pool
    }

    pub fn limiter(&self) -> &RateLimiter {
        &self.limiter
    }

    /// The last update's statistics, if there was one.
    pub fn last_stats(&self) -> Option<UpdateStats> {
        self.last
    }

    /// One experience chunk into the pool, which validates it.
    pub fn insert(&mut self, chunk: ExperienceChunk) -> Result<Option<usize>, Rejection> {
        self.pool.insert(chunk)
    }

    /// Whether the pool and the rate limiter allow another update now.
    pub fn may_train(&self) -> bool {
        self.pool.ready() && self.limiter.may_sample(1, self.pool.inserted_episodes())
    }

    /// A minibatch of `batch` sequences from the pool, each in a random symmetric frame of
    /// the cell when `symmetry_augmentation` is on. The sequences are drawn first, then the
    /// frames, from the trainer's one generator.
    pub fn sample_batch(&mut self) -> Vec<Sequence> {
        let rng = &mut self.rng;
        let mut batch = self
            .pool
            .sample(&self.config.sequence, self.config.batch, |n| rng.below(n));
        if self.config.symmetry_augmentation {
            for s in &mut batch {
                s.transform(self.skill, self.rng.below(skills::symmetry::SYMMETRIES));
            }
        }
        batch
    }

    /// One update on `batch`: the Q-learning step (`QLearner::update`), the priorities from
    /// its TD errors, and the rate limiter's count.
    pub fn learn(&mut self, batch: &[Sequence]) -> Result<UpdateStats, UpdateError> {
        let stats = self.learner.update(batch)?;
        self.pool
            .set_priorities(batch, self.learner.last_td_errors());
        self.limiter.sampled(1);
        self.last = Some(stats);
        Ok(stats)
    }

    /// One update if the pool and the rate limiter allow it.
    pub fn train_step(&mut self) -> Result<Option<UpdateStats>, UpdateError> {
        if !self.may_train() {
            return Ok(None);
        }
        let batch = self.sample_batch();
        self.learn(&batch).map(Some)
    }

    /// Every update the episodes inserted so far allow; returns how many were done.
    pub fn train_allowed(&mut self) -> Result<u64, UpdateError> {
        let mut n = 0;
        while self.train_step()?.is_some() {
            n += 1;
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::wire::{OBSERVATION_DIM, SCHEMA_VERSION, WireStep};
    use skills::network::QNetwork;

    /// Episode `e` of 12 random steps as one chunk, its reward at the end.
    fn episode(e: u64, shape: NetworkShape) -> ExperienceChunk {
        let mut rng = SplitMix64::new(e, 3);
        let len = 12;
        ExperienceChunk {
            schema: SCHEMA_VERSION,
            actor: "t".into(),
            episode: e,
            chunk: 0,
            weight_version: 0,
            skill: Skill::Search,
            final_observation: [0.0; OBSERVATION_DIM],
            lstm_state: vec![0.0; shape.state_len()],
            steps: (0..len)
                .map(|t| WireStep {
                    observation: std::array::from_fn(|_| rng.symmetric(1.0) as f32),
                    action: rng.below(shape.actions as usize) as u8,
                    reward: if t + 1 == len { 0.5 } else { 0.0 },
                    done: t + 1 == len,
                })
                .collect(),
        }
    }

    fn trainer(seed: u64) -> Trainer {
        let shape = NetworkShape::paper(Skill::Search);
        let mut config = TrainerConfig {
            batch: 4,
            updates_per_episode: 2.0,
            symmetry_augmentation: true,
            seed,
            ..TrainerConfig::default()
        };
        config.replay.min_episodes = 3;
        let init = QNetwork::random(shape, 1).unwrap().to_flat();
        Trainer::new(Skill::Search, shape, config, init).unwrap()
    }

    #[test]
    fn each_inserted_episode_allows_its_updates_once_the_pool_is_ready() {
        let mut t = trainer(1);
        let shape = t.learner().shape();
        for e in 1..=2 {
            t.insert(episode(e, shape)).unwrap();
            assert_eq!(t.train_allowed().unwrap(), 0, "before E_threshold");
        }
        t.insert(episode(3, shape)).unwrap();
        assert_eq!(t.train_allowed().unwrap(), 6, "3 episodes × 2");
        assert_eq!(t.train_step().unwrap(), None, "caught up");
        t.insert(episode(4, shape)).unwrap();
        assert!(t.train_step().unwrap().is_some_and(|s| s.trained_steps > 0));
        assert_eq!(t.train_allowed().unwrap(), 1);
        assert_eq!(t.learner().updates, 8);
        assert!(t.last_stats().is_some());
        // A chunk of an episode the pool has finished is refused, and trains nothing.
        assert_eq!(t.insert(episode(4, shape)), Err(Rejection::Duplicate));
        assert_eq!(t.train_allowed().unwrap(), 0);
    }

    #[test]
    fn the_same_seed_and_experience_train_the_same_weights() {
        let run = |seed| {
            let mut t = trainer(seed);
            let shape = t.learner().shape();
            for e in 1..=5 {
                t.insert(episode(e, shape)).unwrap();
                t.train_allowed().unwrap();
            }
            t.learner().params.clone()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8), "the seed draws the minibatches and frames");
    }

    #[test]
    fn a_configuration_no_step_can_use_is_refused_by_name() {
        let shape = NetworkShape::paper(Skill::Search);
        let init = QNetwork::random(shape, 1).unwrap().to_flat();
        let bad = TrainerConfig {
            batch: 0,
            ..TrainerConfig::default()
        };
        let e = Trainer::new(Skill::Search, shape, bad, init.clone()).unwrap_err();
        assert!(e.to_string().contains("batch"), "{e}");
        let e = Trainer::new(
            Skill::Search,
            shape,
            TrainerConfig::default(),
            init[1..].to_vec(),
        );
        assert!(matches!(e, Err(TrainerError::Weights(_))));
    }
}
