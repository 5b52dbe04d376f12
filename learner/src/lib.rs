//! The paper's learning thread (Algorithm 2): the replay pool and the recurrent Q-learning
//! that trains on it.
//!
//! - [`replay`]: the pool of whole episodes assembled from the actors' experience chunks, its
//!   R2D2 sequence sampling, and Reverb's samples-per-insert rate limiter;
//! - [`fused_lstm`]: the training network's fused forward and backward passes (the `fused`
//!   backend); [`candle_backend`]: the same network as candle-nn's stock layers, and Adam as a candle
//!   graph (the `candle` backend, on any device the build enables);
//! - [`update`]: the double-DQN update (clipping, Adam, the target network's period) on either
//!   backend, the minibatch split in shards over the threads it is given; its TD maths
//!   (n-step returns, the double-DQN bootstrap, advantage learning, the Huber loss) in `td`;
//! - [`trainer`]: the training step without transport (pool, update, rate limiter,
//!   augmentation, priorities), one type for the service, the benchmark and the studies;
//! - [`service`]: the [`trainer::Trainer`] fed over Zenoh, with checkpoints; [`config`]: the
//!   learner's knobs as a preset file and flags give them (its checkpoint file is
//!   the `durable` crate's).
//!
//! ```
//! use learner::replay::{ReplayConfig, ReplayPool};
//! use protocol::{Skill, wire::NetworkShape};
//! let pool = ReplayPool::new(ReplayConfig::default(), Skill::Search, NetworkShape::paper(Skill::Search));
//! assert!(!pool.ready()); // learning starts after E_threshold = 10 episodes
//! ```

pub mod bench;
pub mod candle_backend;
pub mod checkpoint;
pub mod config;
pub mod fused_lstm;
pub mod replay;
pub mod service;
mod td;
pub mod trainer;
pub mod update;
