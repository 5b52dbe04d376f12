//! `tenon bench learner`: full training steps (`Trainer::sample_batch` and `Trainer::learn`)
//! per second on one core at the paper's size.

use std::time::Instant;

use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::{ExperienceChunk, NetworkShape, OBSERVATION_DIM, SCHEMA_VERSION, WireStep};

use crate::replay::{SequenceSpec, StartState};
use crate::trainer::{Trainer, TrainerConfig};

/// The report, one JSON line.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LearnerBenchReport {
    pub bench: &'static str,
    /// Full updates (online and target forward, double-DQN target, Huber loss, backward,
    /// clipping, Adam) per second.
    pub updates_per_s: f64,
    /// Sequence steps trained per second: updates × batch × length.
    pub samples_per_s: f64,
    pub batch: usize,
    pub sequence_length: usize,
    pub updates: usize,
    /// Wall milliseconds per update spent sampling the batch from the pool.
    pub sample_ms: f64,
}

/// Fills a pool with `episodes` random episodes of `len` steps (chunks of 40, stored states),
/// then times `updates` updates of `batch` sequences of `length` steps.
pub fn run(
    shape: NetworkShape,
    initial: Vec<f32>,
    updates: usize,
    batch: usize,
    length: usize,
) -> Result<LearnerBenchReport, String> {
    let mut rng = SplitMix64::new(7, 7);
    let config = TrainerConfig {
        sequence: SequenceSpec {
            burn_in: 0,
            length: Some(length),
            start: StartState::Stored,
        },
        batch,
        seed: 7,
        ..TrainerConfig::default()
    };
    let mut trainer = Trainer::new(Skill::Insertion, shape, config, initial)
        .map_err(|e| format!("benchmark trainer: {e}"))?;
    for e in 0..100u64 {
        let len = 200;
        let steps: Vec<WireStep> = (0..len)
            .map(|t| WireStep {
                observation: std::array::from_fn(|_| rng.symmetric(1.0) as f32),
                action: rng.below(shape.actions as usize) as u8,
                reward: if t + 1 == len { 0.5 } else { 0.0 },
                done: t + 1 == len,
            })
            .collect();
        for (i, s) in steps.chunks(40).enumerate() {
            let chunk = ExperienceChunk {
                schema: SCHEMA_VERSION,
                actor: "bench".into(),
                episode: e,
                chunk: i as u32,
                weight_version: 0,
                skill: Skill::Insertion,
                final_observation: [0.0; OBSERVATION_DIM],
                lstm_state: (0..shape.state_len())
                    .map(|_| rng.symmetric(0.5) as f32)
                    .collect(),
                steps: s.to_vec(),
            };
            trainer
                .insert(chunk)
                .map_err(|e| format!("benchmark episode refused: {e:?}"))?;
        }
    }
    // Timed without the rate limiter: the benchmark asks how fast updates can go.
    let mut sample_s = 0.0;
    let start = Instant::now();
    for _ in 0..updates {
        let t0 = Instant::now();
        let b = trainer.sample_batch();
        sample_s += t0.elapsed().as_secs_f64();
        trainer.learn(&b).map_err(|e| e.to_string())?;
    }
    let wall = start.elapsed().as_secs_f64();
    Ok(LearnerBenchReport {
        bench: "learner",
        updates_per_s: updates as f64 / wall,
        samples_per_s: (updates * batch * length) as f64 / wall,
        batch,
        sequence_length: length,
        updates,
        sample_ms: sample_s * 1e3 / updates.max(1) as f64,
    })
}
