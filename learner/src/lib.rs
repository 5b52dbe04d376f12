//! The paper's learning thread (Algorithm 2): the replay pool and the recurrent Q-learning
//! that trains on it.
//!
//! Built so far: [`replay`], the pool of whole episodes assembled from the actors' experience
//! chunks, its R2D2 sequence sampling, and Reverb's samples-per-insert rate limiter;
//! [`recurrent`], the training network's fused forward and backward passes, which [`qnet`]
//! makes a candle op; [`update`], the double-DQN update as a candle graph with a target
//! network, n-step returns, Huber loss, clipping and Adam.
//! The Zenoh service, checkpoints and `tenon learner` are the rest of the learner's issue.
//!
//! ```
//! use learner::replay::{ReplayConfig, ReplayPool};
//! use protocol::{Skill, wire::NetworkShape};
//! let pool = ReplayPool::new(ReplayConfig::default(), Skill::Search, NetworkShape::paper(Skill::Search));
//! assert!(!pool.ready()); // learning starts after E_threshold = 10 episodes
//! ```

pub mod bench;
pub mod config;
pub mod qnet;
pub mod recurrent;
pub mod replay;
pub mod service;
pub mod update;
