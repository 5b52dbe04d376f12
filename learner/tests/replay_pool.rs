//! The replay pool: assembly of episodes from chunks, FIFO in steps, sequence sampling, rate
//! limiting, and refusal of every kind of bad chunk.

use learner::replay::*;
use protocol::Skill;
use protocol::wire::{ExperienceChunk, NetworkShape, SCHEMA_VERSION, WireStep};

fn shape() -> NetworkShape {
    NetworkShape::paper(Skill::Search)
}

/// Episode `episode` of `actor`, `len` steps, split in chunks of `chunk` steps. Observation
/// entry 0 holds the step index, so a test can see which steps it got.
fn episode(actor: &str, episode: u64, len: usize, chunk: usize) -> Vec<ExperienceChunk> {
    let steps: Vec<WireStep> = (0..len)
        .map(|t| WireStep {
            observation: [t as f32, episode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
            action: (t % 4) as u8,
            reward: if t + 1 == len { 0.5 } else { 0.0 },
            done: t + 1 == len,
        })
        .collect();
    steps
        .chunks(chunk)
        .enumerate()
        .map(|(i, s)| ExperienceChunk {
            schema: SCHEMA_VERSION,
            actor: actor.into(),
            episode,
            chunk: i as u32,
            weight_version: 0,
            skill: Skill::Search,
            final_observation: [
                (i * chunk + s.len()) as f32,
                episode as f32,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            lstm_state: vec![(i * chunk) as f32; shape().state_len()],
            steps: s.to_vec(),
        })
        .collect()
}

fn pool(capacity: usize) -> ReplayPool {
    ReplayPool::new(
        ReplayConfig {
            capacity_steps: capacity,
            min_episodes: 2,
            max_pending_episodes: 4,
            ..ReplayConfig::default()
        },
        Skill::Search,
        shape(),
    )
}

#[test]
fn chunks_in_any_order_make_one_episode() {
    let mut p = pool(1000);
    let mut chunks = episode("a", 1, 100, 40);
    chunks.reverse();
    let mut done = None;
    for c in chunks {
        if let Some(len) = p.insert(c).unwrap() {
            done = Some(len);
        }
    }
    assert_eq!(done, Some(100));
    assert_eq!(p.episodes(), 1);
    assert_eq!(p.steps(), 100);
    let ep = p.iter().next().unwrap();
    assert!(
        ep.observations
            .iter()
            .enumerate()
            .all(|(t, o)| o[0] == t as f32)
    );
    assert_eq!(
        ep.states.iter().map(|s| s.0).collect::<Vec<_>>(),
        vec![0, 40, 80]
    );
    assert_eq!(ep.next_observation(99)[0], 100.0);
    assert_eq!(ep.next_observation(10)[0], 11.0);
}

#[test]
fn fifo_in_steps_keeps_whole_episodes() {
    let mut p = pool(250);
    for e in 0..5 {
        for c in episode("a", e, 100, 40) {
            p.insert(c).unwrap();
        }
    }
    // 5 × 100 steps inserted, at most 250 held: the two newest whole episodes.
    assert_eq!(p.steps(), 200);
    assert_eq!(p.iter().map(|e| e.episode).collect::<Vec<_>>(), vec![3, 4]);
    assert_eq!(p.inserted_steps(), 500);
    assert!(p.ready());
}

#[test]
fn duplicates_stale_wrong_and_invalid_chunks_are_counted() {
    let mut p = pool(1000);
    let chunks = episode("a", 1, 80, 40);
    p.insert(chunks[0].clone()).unwrap();
    assert_eq!(p.insert(chunks[0].clone()), Err(Rejection::Duplicate));
    p.insert(chunks[1].clone()).unwrap();
    // The episode is complete: any of its chunks again is a re-sent duplicate.
    assert!(p.is_complete("a", 1));
    assert_eq!(p.insert(chunks[1].clone()), Err(Rejection::Duplicate));
    assert_eq!(p.insert(chunks[0].clone()), Err(Rejection::Duplicate));
    let mut bad = episode("b", 1, 10, 10).remove(0);
    bad.steps[3].observation[2] = f32::NAN;
    assert_eq!(p.insert(bad), Err(Rejection::Invalid));
    let mut other = episode("b", 2, 10, 10).remove(0);
    other.skill = Skill::Insertion;
    other.steps.iter_mut().for_each(|s| s.action = 0);
    assert_eq!(p.insert(other), Err(Rejection::WrongSkill));
    // A chunk after the episode's end.
    let mut c = episode("c", 1, 80, 40);
    p.insert(c.remove(1)).unwrap(); // the last chunk (done)
    let mut late = c.remove(0);
    late.chunk = 5;
    assert_eq!(p.insert(late), Err(Rejection::PastEnd));
    assert_eq!(p.rejected_total(), 6);
    assert_eq!(p.rejected(Rejection::Duplicate), 3);
}

#[test]
fn pending_episodes_are_bounded_and_lost_ones_abandoned() {
    let mut p = pool(10_000);
    // Four actors each start an episode that never finishes: the pool holds four.
    for a in ["a", "b", "c", "d"] {
        p.insert(episode(a, 1, 80, 40).remove(0)).unwrap();
    }
    assert_eq!(
        p.insert(episode("e", 1, 80, 40).remove(0)),
        Err(Rejection::PendingFull)
    );
    // Actor a starts its next episode: its lost episode 1 is dropped, and the new one fits.
    for c in episode("a", 2, 30, 40) {
        p.insert(c).unwrap();
    }
    assert_eq!(p.abandoned_episodes(), 1);
    assert_eq!(p.pending_episodes(), 3);
    assert_eq!(p.episodes(), 1);
    // The abandoned episode re-sent whole (as an actor's outbox does) completes after the
    // newer one, and then is a duplicate.
    for c in episode("a", 1, 80, 40) {
        p.insert(c).unwrap();
    }
    assert_eq!(p.episodes(), 2);
    assert_eq!(p.iter().map(|e| e.episode).collect::<Vec<_>>(), vec![2, 1]);
    assert_eq!(
        p.insert(episode("a", 1, 80, 40).remove(1)),
        Err(Rejection::Duplicate)
    );
}

#[test]
fn the_set_of_completed_episodes_stays_a_few_ranges() {
    let mut s = learner::replay::EpisodeSet::default();
    for id in (1000..2000).chain(2001..3000).rev() {
        assert!(s.insert(id));
    }
    assert!(!s.insert(1500), "already held");
    assert_eq!((s.len(), s.ranges()), (1999, 2));
    assert!(s.contains(1000) && s.contains(2999) && !s.contains(2000) && !s.contains(999));
    assert!(s.insert(2000));
    assert_eq!((s.len(), s.ranges()), (2000, 1));
    assert!(s.insert(0) && s.insert(u64::MAX) && s.insert(u64::MAX - 1));
    assert_eq!(s.ranges(), 3);
    assert_eq!(s.iter().take(3).collect::<Vec<_>>(), vec![0, 1000, 1001]);
}

#[test]
fn sequences_have_burn_in_stored_states_and_padding() {
    let mut p = pool(10_000);
    for c in episode("a", 1, 100, 40) {
        p.insert(c).unwrap();
    }
    let spec = SequenceSpec {
        burn_in: 10,
        length: Some(30),
        start: StartState::Stored,
    };
    let mut k = 0;
    let seqs = p.sample(&spec, 3, |n| {
        k += 1;
        (k - 1) % n
    });
    // Stored starts are chunk boundaries: 0, 40, 80.
    let firsts: Vec<f32> = seqs.iter().map(|s| s.observations[0][0]).collect();
    assert_eq!(firsts, vec![0.0, 40.0, 80.0]);
    for s in &seqs {
        assert_eq!(
            s.initial_state,
            vec![s.observations[0][0]; shape().state_len()]
        );
        assert_eq!(s.observations.len(), 40);
        assert!(s.loss_mask[..10].iter().all(|&m| m == 0.0));
    }
    // The sequence from step 80 has 20 real steps, the last one ending the episode.
    let last = &seqs[2];
    assert_eq!(last.valid.iter().sum::<f32>(), 20.0);
    assert_eq!(last.dones[19], 1.0);
    assert_eq!(last.loss_mask.iter().sum::<f32>(), 10.0);
    assert_eq!(last.next_observations[19][0], 100.0);
    // Zero starts: any step, zero state.
    let z = p.sample(
        &SequenceSpec {
            burn_in: 5,
            length: Some(8),
            start: StartState::Zero,
        },
        1,
        |_| 57,
    );
    assert_eq!(z[0].observations[0][0], 57.0);
    assert!(z[0].initial_state.iter().all(|&v| v == 0.0));
    // Whole episodes: every step trains.
    let w = p.sample(
        &SequenceSpec {
            burn_in: 5,
            length: None,
            start: StartState::Zero,
        },
        1,
        |_| 0,
    );
    assert_eq!(w[0].loss_mask.iter().sum::<f32>(), 100.0);
}

#[test]
fn the_rate_limiter_holds_sampling_to_the_ratio() {
    let mut r = RateLimiter::new(4.0, 100.0);
    assert!(r.may_sample(100, 0));
    r.sampled(100);
    assert!(!r.may_sample(64, 0));
    assert!(r.may_sample(64, 16)); // 164 ≤ 4 × 16 + 100
    r.sampled(64);
    assert!(!r.may_sample(64, 16));
    assert_eq!(r.total_sampled(), 164.0);
}

fn prioritised_pool(capacity: usize, exponent: f32) -> ReplayPool {
    ReplayPool::new(
        ReplayConfig {
            capacity_steps: capacity,
            min_episodes: 1,
            max_pending_episodes: 4,
            priority: PriorityConfig {
                exponent,
                ..PriorityConfig::default()
            },
        },
        Skill::Search,
        shape(),
    )
}

/// A SplitMix-like generator for `pick`, so the test needs no other crate.
fn picker(seed: u64) -> impl FnMut(usize) -> usize {
    let mut rng = protocol::rng::SplitMix64::new(seed, 1);
    move |n| rng.below(n)
}

#[test]
fn prioritised_sampling_draws_in_proportion_to_td_error_and_weights_undo_the_bias() {
    let whole = SequenceSpec {
        burn_in: 0,
        length: None,
        start: StartState::Zero,
    };
    let mut p = prioritised_pool(10_000, 1.0);
    for e in 0..10 {
        for c in episode("a", e, 20, 20) {
            p.insert(c).unwrap();
        }
    }
    let mut pick = picker(3);
    // New steps enter at one priority: every episode is as likely as the others.
    let batch = p.sample(&whole, 2000, &mut pick);
    assert!(batch.iter().all(|s| s.weight == 1.0));
    // Episode 3's steps get |δ| = 5, every other's 0.05: with α = 1 episode 3 is drawn with
    // probability 5 / (5 + 9 · 0.05) ≈ 0.92.
    let td: Vec<Vec<f32>> = batch
        .iter()
        .map(|s| {
            let value = if s.observations[0][1] == 3.0 {
                5.0
            } else {
                0.05
            };
            vec![value; s.actions.len()]
        })
        .collect();
    p.set_priorities(&batch, &td);
    let batch = p.sample(&whole, 2000, &mut pick);
    let threes = batch.iter().filter(|s| s.observations[0][1] == 3.0).count();
    assert!((1700..=1950).contains(&threes), "{threes} of 2000");
    // The favoured episode carries the smallest importance weight, the rare ones weight 1.
    let w3 = batch
        .iter()
        .find(|s| s.observations[0][1] == 3.0)
        .unwrap()
        .weight;
    let w_other = batch
        .iter()
        .find(|s| s.observations[0][1] != 3.0)
        .unwrap()
        .weight;
    assert!(
        w3 < w_other && (w_other - 1.0).abs() < 1e-6,
        "{w3} {w_other}"
    );
    // Sequences of evicted episodes are skipped; new episodes enter at the highest priority.
    let mut small = prioritised_pool(40, 1.0);
    for e in 0..2 {
        for c in episode("a", e, 20, 20) {
            small.insert(c).unwrap();
        }
    }
    let old = small.sample(&whole, 4, &mut pick);
    for c in episode("a", 2, 20, 20) {
        small.insert(c).unwrap();
    }
    small.set_priorities(&old, &vec![vec![9.0; 20]; 4]);
    assert_eq!(small.episodes(), 2);
}

#[test]
fn uniform_sampling_ignores_priorities() {
    let spec = SequenceSpec {
        burn_in: 2,
        length: Some(5),
        start: StartState::Zero,
    };
    let mut p = prioritised_pool(10_000, 0.0);
    for e in 0..4 {
        for c in episode("a", e, 30, 10) {
            p.insert(c).unwrap();
        }
    }
    let mut pick = picker(5);
    let batch = p.sample(&spec, 64, &mut pick);
    p.set_priorities(&batch, &vec![vec![100.0; 7]; 64]);
    let again = p.sample(&spec, 4000, &mut pick);
    assert!(again.iter().all(|s| s.weight == 1.0));
    // Starts stay uniform over the 4 × 30 positions: each episode about a quarter.
    for e in 0..4 {
        let n = again
            .iter()
            .filter(|s| s.observations[0][1] == e as f32)
            .count();
        assert!((850..=1150).contains(&n), "episode {e}: {n}");
    }
}
