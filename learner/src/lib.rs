//! The paper's learning thread (Algorithm 2): the replay pool and the recurrent Q-learning
//! that trains on it.
//!
//! - [`replay`]: the pool of whole episodes assembled from the actors' experience chunks, its
//!   R2D2 sequence sampling, and Reverb's samples-per-insert rate limiter;
//! - [`recurrent`]: the training network's fused forward and backward passes (the `fused`
//!   backend); [`stock`]: the same network as candle-nn's stock layers, and Adam as a candle
//!   graph (the `candle` backend, on any device the build enables);
//! - [`update`]: the double-DQN update (target network, n-step returns, Huber loss, clipping,
//!   Adam) on either backend, the minibatch split in shards over the threads it is given;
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
pub mod config;
pub mod recurrent;
pub mod replay;
pub mod service;
pub mod stock;
pub mod trainer;
pub mod update;
