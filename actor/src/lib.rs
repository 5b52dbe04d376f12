//! The paper's action thread (Algorithm 1), one per robot: act ε-greedily with the LSTM
//! Q-network (its state carried through the episode), follow the paper's exploration
//! schedule, and cut each episode into experience chunks that carry the LSTM state at their
//! start.
//!
//! [`EpsilonGreedy`] and [`chunk_episode`] here; [`curriculum`] holds the paper's stages and
//! how one stage's episode runs ([`curriculum::Stage::run`]), and [`node`] is the actor over
//! Zenoh (`run_actor`, what `tenon actor` and `tenon train` run).
//!
//! ```
//! use actor::EpsilonSchedule;
//! let s = EpsilonSchedule::paper();
//! assert_eq!(s.epsilon(0), 1.0);
//! assert!((s.epsilon(100) - 0.5).abs() < 1e-12);
//! assert_eq!(s.epsilon(1000), 0.1); // the floor
//! ```

pub mod curriculum;
pub mod node;
pub mod outbox;

use protocol::rng::SplitMix64;
use protocol::wire::{ExperienceChunk, MAX_CHUNK_STEPS, SCHEMA_VERSION, WireStep};
pub use skills::EpsilonSchedule;
use skills::network::{LstmState, QNetwork, argmax};
use skills::{EpisodeRecord, Observation, Policy};

/// ε-greedy over the LSTM Q-network. The LSTM state advances on every step, exploring or not,
/// so that it always summarises the trajectory actually taken; the state at each chunk's first
/// step is kept for the chunk.
#[derive(Clone, Debug)]
pub struct EpsilonGreedy {
    net: QNetwork,
    state: LstmState,
    epsilon: f64,
    rng: SplitMix64,
    chunk_len: usize,
    step: usize,
    chunk_states: Vec<Vec<f32>>,
    q: Vec<f32>,
}

impl EpsilonGreedy {
    /// `chunk_len` steps per experience chunk (1 to `MAX_CHUNK_STEPS`).
    pub fn new(net: QNetwork, epsilon: f64, seed: u64, chunk_len: usize) -> Self {
        let shape = net.shape();
        Self {
            state: LstmState::zeros(&shape),
            q: vec![0.0; shape.actions as usize],
            net,
            epsilon: epsilon.clamp(0.0, 1.0),
            rng: SplitMix64::new(seed, 0xac7),
            chunk_len: chunk_len.clamp(1, MAX_CHUNK_STEPS),
            step: 0,
            chunk_states: Vec::new(),
        }
    }

    /// Takes new weights and ε for the next episode (Algorithm 1: the newest weights at each
    /// episode's start).
    pub fn update(&mut self, net: QNetwork, epsilon: f64) {
        self.net = net;
        self.epsilon = epsilon.clamp(0.0, 1.0);
    }

    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    pub fn chunk_len(&self) -> usize {
        self.chunk_len
    }

    /// The LSTM state at the start of each chunk of the episode so far.
    pub fn chunk_states(&self) -> &[Vec<f32>] {
        &self.chunk_states
    }
}

impl Policy for EpsilonGreedy {
    fn begin_episode(&mut self) {
        self.state = LstmState::zeros(&self.net.shape());
        self.step = 0;
        self.chunk_states.clear();
    }

    fn act(&mut self, observation: &Observation) -> usize {
        if self.step.is_multiple_of(self.chunk_len) {
            self.chunk_states.push(self.state.to_flat());
        }
        self.step += 1;
        self.net.step(&mut self.state, observation, &mut self.q);
        if self.rng.uniform() < self.epsilon {
            self.rng.below(self.q.len())
        } else {
            argmax(&self.q)
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ChunkError {
    #[error("episode has {steps} steps and {states} chunk states for chunks of {chunk_len}")]
    StateCount {
        steps: usize,
        states: usize,
        chunk_len: usize,
    },
    #[error("action {0} does not fit the wire's u8")]
    Action(usize),
}

/// Cuts an episode into chunks of `chunk_len` steps, each with the LSTM state at its start
/// (`states`, as [`EpsilonGreedy::chunk_states`] kept them).
pub fn chunk_episode(
    record: &EpisodeRecord,
    states: &[Vec<f32>],
    actor: &str,
    episode: u64,
    weight_version: u64,
    chunk_len: usize,
) -> Result<Vec<ExperienceChunk>, ChunkError> {
    let chunk_len = chunk_len.clamp(1, MAX_CHUNK_STEPS);
    let n = record.steps.len().div_ceil(chunk_len);
    if states.len() != n {
        return Err(ChunkError::StateCount {
            steps: record.steps.len(),
            states: states.len(),
            chunk_len,
        });
    }
    record
        .steps
        .chunks(chunk_len)
        .zip(states)
        .enumerate()
        .map(|(i, (steps, state))| {
            let wire = steps
                .iter()
                .map(|s| {
                    Ok(WireStep {
                        observation: s.observation,
                        action: u8::try_from(s.action).map_err(|_| ChunkError::Action(s.action))?,
                        reward: s.reward as f32,
                        done: s.done,
                    })
                })
                .collect::<Result<Vec<_>, ChunkError>>()?;
            let last = &steps[steps.len() - 1];
            Ok(ExperienceChunk {
                schema: SCHEMA_VERSION,
                actor: actor.to_string(),
                episode,
                chunk: i as u32,
                weight_version,
                skill: record.skill,
                final_observation: last.next_observation,
                lstm_state: state.clone(),
                steps: wire,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_is_the_papers() {
        let s = EpsilonSchedule::paper();
        assert_eq!(s.epsilon(0), 1.0);
        assert!((s.epsilon(1) - 0.995).abs() < 1e-12);
        assert!((s.epsilon(180) - 0.1).abs() < 1e-12);
        assert_eq!(s.epsilon(181), 0.1);
        let l = EpsilonSchedule::later_stage();
        assert_eq!(l.epsilon(0), 0.5);
        assert_eq!(l.epsilon(80), 0.1);
    }
}
