//! The paper's learning thread (Algorithm 2): the replay pool and the recurrent Q-learning
//! that trains on it.
//!
//! Built so far: [`replay`], the pool of whole episodes assembled from the actors' experience
//! chunks, its R2D2 sequence sampling, and Reverb's samples-per-insert rate limiter. The candle
//! Q-network, the update and the Zenoh service are the rest of the learner's issue.
//!
//! ```
//! use learner::replay::{ReplayConfig, ReplayPool};
//! use protocol::{Skill, wire::NetworkShape};
//! let pool = ReplayPool::new(ReplayConfig::default(), Skill::Search, NetworkShape::paper(Skill::Search));
//! assert!(!pool.ready()); // learning starts after E_threshold = 10 episodes
//! ```

pub mod replay;
