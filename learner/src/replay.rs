//! The replay pool (Mnih et al. 2015; the paper's P_replay = 20,000 steps, FIFO), holding
//! whole episodes assembled from the actors' experience chunks, and the sequence sampling of
//! recurrent replay (R2D2, Kapturowski et al. 2019): fixed-length sequences with a burn-in,
//! started from the actor's stored LSTM state or from zero, or whole episodes; uniformly or,
//! optionally, prioritised by TD error (Schaul et al. 2016, with R2D2's sequence priority
//! p = η·max|δ| + (1 − η)·mean|δ| and importance weights (N·P)^−β).
//!
//! Chunks are trusted only after [`ExperienceChunk::validate`]; the pool additionally refuses
//! duplicates (a chunk it holds, or any chunk of an episode it already completed: the pool
//! keeps the set of every completed episode id per actor, as ranges), and more pending
//! episodes than it allows, and counts every refusal by reason.
//!
//! Contract with the actors: an actor sends each episode's chunks in order (Zenoh keeps a
//! publisher's order), and re-sends a whole episode until it is acknowledged (the actor's
//! outbox), so episodes may arrive again or out of order. An older episode still incomplete
//! when a newer one of the same actor starts lost a chunk on the way: its chunks are dropped
//! (counted as abandoned) and its re-sending starts it again.

use std::collections::{BTreeMap, HashMap, VecDeque};

use serde::{Deserialize, Serialize};

use protocol::wire::{ExperienceChunk, NetworkShape, OBSERVATION_DIM, WireStep};

/// Defaults are the paper's: P_replay = 20,000 steps, learning after E_threshold = 10 episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayConfig {
    /// Capacity in steps; whole episodes are evicted oldest first to stay within it.
    pub capacity_steps: usize,
    /// Episodes the pool must hold before sampling is allowed (E_threshold).
    pub min_episodes: usize,
    /// Incomplete episodes held while their chunks arrive, all actors together.
    pub max_pending_episodes: usize,
    /// Prioritised sampling; the default (exponent 0) samples uniformly.
    pub priority: PriorityConfig,
}

/// Prioritised experience replay (Schaul et al. 2016) over sequences (R2D2): a sequence is
/// drawn with probability P ∝ p^α, p = η·max|δ| + (1 − η)·mean|δ| over its trained steps, and
/// its loss weighted by (N·P)^−β / max over the batch. New steps enter at the highest
/// priority seen, so each is drawn soon after it arrives.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PriorityConfig {
    /// α: 0 samples uniformly (the paper's replay), 1 in proportion to the priority.
    pub exponent: f32,
    /// β: how much of the sampling bias the importance weights undo (1: all).
    pub importance: f32,
    /// η: the weight of a sequence's largest |δ| against its mean.
    pub eta: f32,
}

impl Default for PriorityConfig {
    /// Uniform sampling; β = 0.4 (Schaul et al.) and η = 0.9 (R2D2) once α is set.
    fn default() -> Self {
        Self {
            exponent: 0.0,
            importance: 0.4,
            eta: 0.9,
        }
    }
}

impl PriorityConfig {
    /// Whether sampling is prioritised at all.
    pub fn enabled(&self) -> bool {
        self.exponent > 0.0
    }

    /// Refuses values no sampler can use.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.exponent.is_finite() && (0.0..=10.0).contains(&self.exponent)) {
            return Err(format!(
                "priority_exponent {}: must lie in [0, 10]",
                self.exponent
            ));
        }
        for (name, v) in [
            ("importance_exponent", self.importance),
            ("priority_eta", self.eta),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(format!("{name} {v}: must lie in [0, 1]"));
            }
        }
        Ok(())
    }
}

/// Priority of a step no update has valued yet, before any TD error is known.
const FIRST_PRIORITY: f32 = 1.0;
/// Added to |δ| so that no step's probability falls to zero.
const PRIORITY_FLOOR: f32 = 1e-3;

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity_steps: 20_000,
            min_episodes: 10,
            max_pending_episodes: 256,
            priority: PriorityConfig::default(),
        }
    }
}

/// Why a chunk was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Rejection {
    /// Failed [`ExperienceChunk::validate`] (schema, shape, non-finite numbers, ...).
    Invalid,
    /// The same (actor, episode, chunk) arrived before, or the episode is complete already
    /// (in the pool or evicted from it): a re-sent episode.
    Duplicate,
    /// Too many incomplete episodes.
    PendingFull,
    /// A chunk for another skill than the pool's.
    WrongSkill,
    /// A chunk past the episode's end (after a `done` step).
    PastEnd,
}

/// One complete episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredEpisode {
    pub actor: String,
    pub episode: u64,
    pub observations: Vec<[f32; OBSERVATION_DIM]>,
    /// s′ of the last step.
    pub final_observation: [f32; OBSERVATION_DIM],
    pub actions: Vec<u8>,
    pub rewards: Vec<f32>,
    /// The actor's LSTM state at each chunk's first step: (step index, state).
    pub states: Vec<(usize, Vec<f32>)>,
    /// The pool's number for it, increasing in insertion order (sequences name their
    /// episode by it, so priorities find it again after older episodes were evicted).
    pub serial: u64,
    /// Each step's priority |δ| + floor (prioritised sampling).
    pub priority: Vec<f32>,
}

impl StoredEpisode {
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// s_{t+1}: the next observation of step t.
    pub fn next_observation(&self, t: usize) -> [f32; OBSERVATION_DIM] {
        self.observations
            .get(t + 1)
            .copied()
            .unwrap_or(self.final_observation)
    }

    fn state_at(&self, t: usize) -> Option<&[f32]> {
        self.states
            .iter()
            .find(|(i, _)| *i == t)
            .map(|(_, s)| s.as_slice())
    }
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct Pending {
    chunks: BTreeMap<u32, ExperienceChunk>,
    /// Index of the chunk holding the `done` step, once seen.
    last: Option<u32>,
}

/// How a sampled sequence's LSTM state starts (R2D2, Sec. 3); a preset spells it "zero" or
/// "stored".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StartState {
    /// From the state the actor had there (sequences start at a chunk boundary, burn-in
    /// included).
    Stored,
    /// From zeros, anywhere in an episode.
    Zero,
}

impl std::fmt::Display for StartState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StartState::Stored => "stored",
            StartState::Zero => "zero",
        })
    }
}

/// What to sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SequenceSpec {
    /// Steps that only warm the LSTM up (no loss on them).
    pub burn_in: usize,
    /// Steps trained on; `None` trains on whole episodes.
    pub length: Option<usize>,
    pub start: StartState,
}

/// One sampled sequence, padded to `burn_in + length` steps.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    /// LSTM state before the first step (zeros or the actor's stored one).
    pub initial_state: Vec<f32>,
    pub observations: Vec<[f32; OBSERVATION_DIM]>,
    pub next_observations: Vec<[f32; OBSERVATION_DIM]>,
    pub actions: Vec<u8>,
    pub rewards: Vec<f32>,
    /// 1 where the step ends its episode (no bootstrap past it).
    pub dones: Vec<f32>,
    /// 1 on steps that carry a loss: trained, and not padding.
    pub loss_mask: Vec<f32>,
    /// 1 on real steps (burn-in included), 0 on padding.
    pub valid: Vec<f32>,
    /// Where it was cut: the episode's serial and the first step (burn-in included).
    pub origin: (u64, usize),
    /// Importance weight of its loss: 1 when sampling is uniform.
    pub weight: f32,
}

impl Sequence {
    /// The same sequence in the frame of symmetry `g` of the cell (`skills::symmetry`): its
    /// states and actions rotated or reflected, its rewards unchanged. Padding stays zero.
    pub fn transform(&mut self, skill: protocol::Skill, g: usize) {
        use skills::symmetry::{transform_action, transform_observation};
        for o in self
            .observations
            .iter_mut()
            .chain(self.next_observations.iter_mut())
        {
            *o = transform_observation(skill, g, o);
        }
        for a in &mut self.actions {
            if let Some(b) = transform_action(skill, g, *a as usize) {
                *a = b as u8;
            }
        }
    }
}

/// A set of episode ids as disjoint, non-adjacent inclusive ranges: an actor's episodes are
/// mostly consecutive, so the set stays a few ranges however many episodes it holds.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeSet {
    /// start → end, inclusive.
    ranges: BTreeMap<u64, u64>,
    len: u64,
}

impl EpisodeSet {
    pub fn contains(&self, id: u64) -> bool {
        self.ranges
            .range(..=id)
            .next_back()
            .is_some_and(|(_, &end)| id <= end)
    }

    /// Adds `id`; returns whether it was new.
    pub fn insert(&mut self, id: u64) -> bool {
        if self.contains(id) {
            return false;
        }
        let before = self
            .ranges
            .range(..id)
            .next_back()
            .filter(|(_, end)| id > 0 && **end == id - 1)
            .map(|(&s, _)| s);
        let after = id
            .checked_add(1)
            .and_then(|n| self.ranges.get(&n).map(|&e| (n, e)));
        let start = before.unwrap_or(id);
        let mut end = id;
        if let Some((n, e)) = after {
            self.ranges.remove(&n);
            end = e;
        }
        self.ranges.insert(start, end);
        self.len += 1;
        true
    }

    /// Episodes held.
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Ranges held (its memory).
    pub fn ranges(&self) -> usize {
        self.ranges.len()
    }

    pub fn iter(&self) -> impl Iterator<Item = u64> + '_ {
        self.ranges.iter().flat_map(|(&s, &e)| s..=e)
    }
}

/// The pool. It serialises whole (a checkpoint holds it), pending episodes included.
#[derive(Debug, Serialize, Deserialize)]
pub struct ReplayPool {
    config: ReplayConfig,
    shape: NetworkShape,
    skill: protocol::Skill,
    episodes: VecDeque<StoredEpisode>,
    steps: usize,
    pending: HashMap<(String, u64), Pending>,
    /// Every episode id completed, by actor (evicted ones included): a chunk of one is a
    /// duplicate.
    finished: HashMap<String, EpisodeSet>,
    seen: HashMap<(String, u64), Vec<u32>>,
    rejected: HashMap<Rejection, u64>,
    inserted_steps: u64,
    inserted_episodes: u64,
    abandoned: u64,
    next_serial: u64,
    /// The highest priority seen, which new steps enter with.
    max_priority: f32,
}

impl ReplayPool {
    pub fn new(config: ReplayConfig, skill: protocol::Skill, shape: NetworkShape) -> Self {
        Self {
            config,
            shape,
            skill,
            episodes: VecDeque::new(),
            steps: 0,
            pending: HashMap::new(),
            finished: HashMap::new(),
            seen: HashMap::new(),
            rejected: HashMap::new(),
            inserted_steps: 0,
            inserted_episodes: 0,
            abandoned: 0,
            next_serial: 0,
            max_priority: FIRST_PRIORITY,
        }
    }

    /// Incomplete episodes dropped because a later episode of their actor completed first.
    pub fn abandoned_episodes(&self) -> u64 {
        self.abandoned
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    pub fn pending_episodes(&self) -> usize {
        self.pending.len()
    }

    /// Steps of complete episodes inserted since the start (evicted ones included).
    pub fn inserted_steps(&self) -> u64 {
        self.inserted_steps
    }

    pub fn inserted_episodes(&self) -> u64 {
        self.inserted_episodes
    }

    pub fn rejected(&self, why: Rejection) -> u64 {
        self.rejected.get(&why).copied().unwrap_or(0)
    }

    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().sum()
    }

    /// Whether learning may start (E_threshold episodes held).
    pub fn ready(&self) -> bool {
        self.episodes.len() >= self.config.min_episodes
    }

    pub fn iter(&self) -> impl Iterator<Item = &StoredEpisode> {
        self.episodes.iter()
    }

    fn refuse(&mut self, why: Rejection) -> Result<Option<usize>, Rejection> {
        *self.rejected.entry(why).or_insert(0) += 1;
        Err(why)
    }

    /// Takes one chunk. Returns the length of the episode it completed, if it did.
    pub fn insert(&mut self, chunk: ExperienceChunk) -> Result<Option<usize>, Rejection> {
        if chunk.validate(&self.shape).is_err() {
            return self.refuse(Rejection::Invalid);
        }
        if chunk.skill != self.skill {
            return self.refuse(Rejection::WrongSkill);
        }
        let key = (chunk.actor.clone(), chunk.episode);
        if self.is_complete(&chunk.actor, chunk.episode) {
            return self.refuse(Rejection::Duplicate);
        }
        if self
            .seen
            .get(&key)
            .is_some_and(|c| c.contains(&chunk.chunk))
        {
            return self.refuse(Rejection::Duplicate);
        }
        if !self.pending.contains_key(&key) {
            // An actor runs its episodes one after another and its chunks arrive in order: a
            // newer episode starting means its older ones still pending lost a chunk on the
            // way and will never complete.
            self.abandon_older(&key.0, key.1);
            if self.pending.len() >= self.config.max_pending_episodes {
                return self.refuse(Rejection::PendingFull);
            }
        }
        let pending = self.pending.entry(key.clone()).or_default();
        if pending.last.is_some_and(|l| chunk.chunk > l) {
            return self.refuse(Rejection::PastEnd);
        }
        if chunk.steps.last().is_some_and(|s| s.done) {
            if pending
                .chunks
                .keys()
                .next_back()
                .is_some_and(|&k| k > chunk.chunk)
            {
                return self.refuse(Rejection::PastEnd);
            }
            pending.last = Some(chunk.chunk);
        }
        self.seen.entry(key.clone()).or_default().push(chunk.chunk);
        pending.chunks.insert(chunk.chunk, chunk);
        let complete = pending
            .last
            .is_some_and(|l| pending.chunks.len() as u64 == l as u64 + 1);
        if !complete {
            return Ok(None);
        }
        let Some(pending) = self.pending.remove(&key) else {
            return Ok(None);
        };
        self.seen.remove(&key);
        self.finished
            .entry(key.0.clone())
            .or_default()
            .insert(key.1);
        Ok(Some(self.store(key, pending)))
    }

    /// Whether this actor's episode is complete in the pool, or was (evicted since).
    pub fn is_complete(&self, actor: &str, episode: u64) -> bool {
        self.finished
            .get(actor)
            .is_some_and(|s| s.contains(episode))
    }

    /// The completed episodes of each actor.
    pub fn completed(&self) -> impl Iterator<Item = (&str, &EpisodeSet)> {
        self.finished.iter().map(|(a, s)| (a.as_str(), s))
    }

    fn abandon_older(&mut self, actor: &str, episode: u64) {
        let before = self.pending.len();
        self.pending
            .retain(|(a, e), _| !(a == actor && *e < episode));
        self.seen.retain(|(a, e), _| !(a == actor && *e < episode));
        self.abandoned += (before - self.pending.len()) as u64;
    }

    fn store(&mut self, key: (String, u64), pending: Pending) -> usize {
        let mut ep = StoredEpisode {
            actor: key.0,
            episode: key.1,
            observations: Vec::new(),
            final_observation: [0.0; OBSERVATION_DIM],
            actions: Vec::new(),
            rewards: Vec::new(),
            states: Vec::new(),
            serial: self.next_serial,
            priority: Vec::new(),
        };
        self.next_serial += 1;
        for (_, c) in pending.chunks {
            ep.states.push((ep.actions.len(), c.lstm_state));
            for WireStep {
                observation,
                action,
                reward,
                ..
            } in c.steps
            {
                ep.observations.push(observation);
                ep.actions.push(action);
                ep.rewards.push(reward);
            }
            ep.final_observation = c.final_observation;
        }
        let len = ep.len();
        ep.priority = vec![self.max_priority; len];
        self.steps += len;
        self.inserted_steps += len as u64;
        self.inserted_episodes += 1;
        self.episodes.push_back(ep);
        // FIFO in steps, whole episodes; the newest always stays.
        while self.steps > self.config.capacity_steps && self.episodes.len() > 1 {
            if let Some(old) = self.episodes.pop_front() {
                self.steps -= old.len();
            }
        }
        len
    }

    /// Samples `batch` sequences with `pick(n)` giving a uniform index in [0, n): sequence
    /// starts are uniform over all the valid start positions of the pool (R2D2).
    pub fn sample(
        &self,
        spec: &SequenceSpec,
        batch: usize,
        mut pick: impl FnMut(usize) -> usize,
    ) -> Vec<Sequence> {
        if self.episodes.is_empty() {
            return Vec::new();
        }
        // Candidate starts per episode (the burn-in's first step).
        let starts = |ep: &StoredEpisode| -> Vec<usize> {
            match (spec.length, spec.start) {
                (None, _) => vec![0],
                (Some(_), StartState::Stored) => ep.states.iter().map(|(i, _)| *i).collect(),
                (Some(_), StartState::Zero) => (0..ep.len()).collect(),
            }
        };
        let counts: Vec<usize> = self.episodes.iter().map(|e| starts(e).len()).collect();
        let total: usize = counts.iter().sum();
        let width = match spec.length {
            Some(l) => spec.burn_in + l,
            None => self.episodes.iter().map(|e| e.len()).max().unwrap_or(0),
        };
        let mut out = Vec::with_capacity(batch);
        let prio = self.config.priority;
        if !prio.enabled() {
            for _ in 0..batch {
                let mut r = pick(total.max(1)).min(total.saturating_sub(1));
                let mut e = 0;
                while r >= counts[e] {
                    r -= counts[e];
                    e += 1;
                }
                let ep = &self.episodes[e];
                let begin = starts(ep)[r];
                out.push(self.cut(ep, begin, spec, width));
            }
            return out;
        }
        // Prioritised: every candidate start with its p^α, drawn by inverting the
        // cumulative sum.
        let trained = |ep: &StoredEpisode, begin: usize| -> std::ops::Range<usize> {
            match spec.length {
                None => 0..ep.len(),
                Some(l) => {
                    let from = (begin + spec.burn_in).min(ep.len());
                    from..(from + l).min(ep.len())
                }
            }
        };
        let mut candidates: Vec<(usize, usize)> = Vec::with_capacity(total);
        let mut cumulative: Vec<f64> = Vec::with_capacity(total);
        let mut sum = 0.0f64;
        for (e, ep) in self.episodes.iter().enumerate() {
            for begin in starts(ep) {
                let steps = &ep.priority[trained(ep, begin)];
                let p = if steps.is_empty() {
                    PRIORITY_FLOOR
                } else {
                    let max = steps.iter().fold(0.0f32, |m, v| m.max(*v));
                    let mean = steps.iter().sum::<f32>() / steps.len() as f32;
                    prio.eta * max + (1.0 - prio.eta) * mean
                };
                sum += (p as f64).powf(prio.exponent as f64);
                candidates.push((e, begin));
                cumulative.push(sum);
            }
        }
        const RESOLUTION: usize = 1 << 30;
        let n = candidates.len() as f64;
        let mut weights = Vec::with_capacity(batch);
        for _ in 0..batch {
            let u = (pick(RESOLUTION) as f64 + 0.5) / RESOLUTION as f64 * sum;
            let i = cumulative
                .partition_point(|&c| c < u)
                .min(candidates.len() - 1);
            let p_i = (cumulative[i] - if i == 0 { 0.0 } else { cumulative[i - 1] }) / sum;
            weights.push((n * p_i).powf(-(prio.importance as f64)));
            let (e, begin) = candidates[i];
            out.push(self.cut(&self.episodes[e], begin, spec, width));
        }
        let max_w = weights.iter().fold(0.0f64, |m, w| m.max(*w));
        for (s, w) in out.iter_mut().zip(weights) {
            s.weight = if max_w > 0.0 && max_w.is_finite() {
                (w / max_w) as f32
            } else {
                1.0
            };
        }
        out
    }

    /// Sets the priorities of the steps `batch` trained to their new |δ| (`td[b][j]`, the
    /// sequence's step j; ignored where no loss was taken). Sequences of episodes evicted
    /// since are skipped. A no-op when sampling is uniform.
    pub fn set_priorities(&mut self, batch: &[Sequence], td: &[Vec<f32>]) {
        if !self.config.priority.enabled() {
            return;
        }
        for (s, d) in batch.iter().zip(td) {
            let (serial, begin) = s.origin;
            // Serials increase along the deque.
            let Ok(e) = self.episodes.binary_search_by_key(&serial, |ep| ep.serial) else {
                continue;
            };
            let ep = &mut self.episodes[e];
            for (j, (&m, &delta)) in s.loss_mask.iter().zip(d).enumerate() {
                if m == 0.0 || !delta.is_finite() {
                    continue;
                }
                if let Some(p) = ep.priority.get_mut(begin + j) {
                    *p = delta.abs() + PRIORITY_FLOOR;
                    self.max_priority = self.max_priority.max(*p);
                }
            }
        }
    }

    fn cut(&self, ep: &StoredEpisode, begin: usize, spec: &SequenceSpec, width: usize) -> Sequence {
        let initial_state = match spec.start {
            StartState::Stored => ep
                .state_at(begin)
                .map(<[f32]>::to_vec)
                .unwrap_or_else(|| vec![0.0; self.shape.state_len()]),
            StartState::Zero => vec![0.0; self.shape.state_len()],
        };
        // Whole episodes have no burn-in: every step trains.
        let burn = if spec.length.is_some() {
            spec.burn_in
        } else {
            0
        };
        let mut s = Sequence {
            initial_state,
            observations: Vec::with_capacity(width),
            next_observations: Vec::with_capacity(width),
            actions: Vec::with_capacity(width),
            rewards: Vec::with_capacity(width),
            dones: Vec::with_capacity(width),
            loss_mask: Vec::with_capacity(width),
            valid: Vec::with_capacity(width),
            origin: (ep.serial, begin),
            weight: 1.0,
        };
        for j in 0..width {
            let t = begin + j;
            if t < ep.len() {
                s.observations.push(ep.observations[t]);
                s.next_observations.push(ep.next_observation(t));
                s.actions.push(ep.actions[t]);
                s.rewards.push(ep.rewards[t]);
                s.dones.push(if t + 1 == ep.len() { 1.0 } else { 0.0 });
                s.loss_mask.push(if j >= burn { 1.0 } else { 0.0 });
                s.valid.push(1.0);
            } else {
                s.observations.push([0.0; OBSERVATION_DIM]);
                s.next_observations.push([0.0; OBSERVATION_DIM]);
                s.actions.push(0);
                s.rewards.push(0.0);
                s.dones.push(0.0);
                s.loss_mask.push(0.0);
                s.valid.push(0.0);
            }
        }
        s
    }
}

/// Samples-per-insert rate limiting, as DeepMind's Reverb does (Cassirer et al. 2021): the
/// learner may draw a batch only while the sequence steps it has sampled stay within
/// `ratio × inserted steps + tolerance`, so results do not depend on how fast the actors run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RateLimiter {
    /// Sampled steps per inserted step.
    pub samples_per_insert: f64,
    /// Sampled steps allowed beyond the ratio.
    pub tolerance_steps: f64,
    sampled: f64,
}

impl RateLimiter {
    pub fn new(samples_per_insert: f64, tolerance_steps: f64) -> Self {
        Self {
            samples_per_insert,
            tolerance_steps,
            sampled: 0.0,
        }
    }

    /// Whether a batch of `steps` sampled steps may be drawn now, given `inserted` steps.
    pub fn may_sample(&self, steps: usize, inserted: u64) -> bool {
        self.sampled + steps as f64
            <= self.samples_per_insert * inserted as f64 + self.tolerance_steps
    }

    /// Records a drawn batch.
    pub fn sampled(&mut self, steps: usize) {
        self.sampled += steps as f64;
    }

    pub fn total_sampled(&self) -> f64 {
        self.sampled
    }
}
