//! The training network against the actors' network, its gradient against finite differences,
//! and the update learning what only memory can solve.

use learner::fused_lstm::{Layout, time_major};
use learner::replay::{ReplayConfig, ReplayPool, Sequence, SequenceSpec, StartState};
use learner::update::{QLearner, UpdateConfig};
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::{ExperienceChunk, NetworkShape, SCHEMA_VERSION, WireStep};
use skills::network::{LstmState, QNetwork};

fn random_obs(rng: &mut SplitMix64, b: usize, t: usize) -> Vec<Vec<[f32; 7]>> {
    (0..b)
        .map(|_| {
            (0..t)
                .map(|_| std::array::from_fn(|_| rng.symmetric(1.5) as f32))
                .collect()
        })
        .collect()
}

#[test]
fn training_forward_gives_the_actors_q_values() {
    let shape = NetworkShape::paper(Skill::Insertion);
    let net = QNetwork::random(shape, 3).unwrap();
    let layout = Layout::new(&shape);
    let p = net.to_flat();
    assert_eq!(p.len(), layout.total);
    let mut rng = SplitMix64::new(1, 1);
    let obs = random_obs(&mut rng, 5, 30);
    // The learner's fused forward, from zero states.
    let zeros = vec![vec![0.0; layout.state_len()]; 5];
    let q = layout.forward(&p, &time_major(&obs, 30), 30, 5, &zeros).q;
    let a = layout.actions;
    let mut worst: f32 = 0.0;
    for (b, seq) in obs.iter().enumerate() {
        let mut st = LstmState::zeros(&shape);
        let mut qs = vec![0.0; 5];
        for (t, o) in seq.iter().enumerate() {
            net.step(&mut st, o, &mut qs);
            for (qa, qt) in qs.iter().zip(&q[(t * 5 + b) * a..(t * 5 + b + 1) * a]) {
                worst = worst.max((qa - qt).abs());
            }
        }
    }
    assert!(worst < 1e-5, "{worst}");
}

#[test]
fn backward_matches_finite_differences() {
    let shape = NetworkShape {
        inputs: 7,
        h1: 6,
        h2: 5,
        actions: 3,
    };
    let layout = Layout::new(&shape);
    let p0 = QNetwork::random(shape, 8).unwrap().to_flat();
    let mut rng = SplitMix64::new(2, 2);
    let (b, t) = (3, 7);
    let obs = random_obs(&mut rng, b, t);
    let x = time_major(&obs, t);
    let states: Vec<Vec<f32>> = (0..b)
        .map(|_| {
            (0..layout.state_len())
                .map(|_| rng.symmetric(0.5) as f32)
                .collect()
        })
        .collect();
    // L = Σ w·Q with fixed random weights w: ∂L/∂Q = w.
    let w: Vec<f32> = (0..t * b * 3).map(|_| rng.symmetric(1.0) as f32).collect();
    let loss = |p: &[f32]| -> f64 {
        let tr = layout.forward(p, &x, t, b, &states);
        tr.q.iter()
            .zip(&w)
            .map(|(q, w)| (*q as f64) * (*w as f64))
            .sum()
    };
    let tr = layout.forward(&p0, &x, t, b, &states);
    let grad = layout.backward(&p0, &tr, &w);
    let (mut checked, mut good) = (0, 0);
    for i in 0..layout.total {
        let eps = 1e-2f32;
        let mut pp = p0.clone();
        pp[i] += eps;
        let up = loss(&pp);
        pp[i] -= 2.0 * eps;
        let down = loss(&pp);
        let fd = (up - down) / (2.0 * eps as f64);
        let g = grad[i] as f64;
        if fd.abs().max(g.abs()) < 1e-3 {
            continue;
        }
        checked += 1;
        if (fd - g).abs() <= 2e-2 * fd.abs().max(g.abs()) + 1e-4 {
            good += 1;
        }
    }
    assert!(
        checked > layout.total / 2,
        "only {checked} of {} checked",
        layout.total
    );
    assert!(
        good as f64 >= 0.98 * checked as f64,
        "{good} of {checked} gradients agree"
    );
}

/// The memory task: a cue of ±1 is shown at step 0, seen two steps late (the robot's delay),
/// and only the final action (matching the cue's sign) earns the episode's single reward.
struct Memory {
    len: usize,
}

impl Memory {
    fn observe(&self, cue: f32, t: usize) -> [f32; 7] {
        let mut o = [0.0; 7];
        if t == 2 {
            o[0] = cue;
        }
        o[1] = t as f32 / self.len as f32; // a clock, so the last step is knowable
        o
    }
}

/// One episode; `memory: false` resets the LSTM state before every step, which makes the
/// network a function of the current observation only (a feed-forward policy).
fn run(
    net: &QNetwork,
    task: &Memory,
    cue: f32,
    eps: f64,
    rng: &mut SplitMix64,
    episode: u64,
    memory: bool,
) -> (bool, ExperienceChunk) {
    let shape = net.shape();
    let mut st = LstmState::zeros(&shape);
    let mut q = vec![0.0; 2];
    let mut steps = Vec::new();
    let mut ok = false;
    for t in 0..task.len {
        if !memory {
            st = LstmState::zeros(&shape);
        }
        let o = task.observe(cue, t);
        net.step(&mut st, &o, &mut q);
        let a = if rng.uniform() < eps {
            rng.below(2)
        } else if q[1] > q[0] {
            1
        } else {
            0
        };
        let last = t + 1 == task.len;
        if last {
            ok = (a == 1) == (cue > 0.0);
        }
        steps.push(WireStep {
            observation: o,
            action: a as u8,
            reward: if last {
                if ok { 1.0 } else { -1.0 }
            } else {
                0.0
            },
            done: last,
        });
    }
    let chunk = ExperienceChunk {
        schema: SCHEMA_VERSION,
        actor: "memory".into(),
        episode,
        chunk: 0,
        weight_version: 0,
        skill: Skill::Search,
        final_observation: task.observe(cue, task.len),
        lstm_state: vec![0.0; shape.state_len()],
        steps,
    };
    (ok, chunk)
}

/// Trains on the memory task and returns the best greedy success seen. With `memory: false`
/// the sequences are single steps from a zero state and the actor resets its state every
/// step: the same learner, with the LSTM's memory taken away.
fn train_memory_task(memory: bool) -> f64 {
    let shape = NetworkShape {
        inputs: 7,
        h1: 20,
        h2: 15,
        actions: 2,
    };
    let task = Memory { len: 8 };
    let mut rng = SplitMix64::new(5, 5);
    let mut learner = QLearner::new(
        shape,
        QNetwork::random(shape, 1).unwrap().to_flat(),
        UpdateConfig {
            gamma: 0.95,
            target_period: 50,
            learning_rate: 3e-3,
            ..UpdateConfig::default()
        },
    )
    .unwrap();
    let mut pool = ReplayPool::new(
        ReplayConfig {
            capacity_steps: 8_000,
            min_episodes: 10,
            max_pending_episodes: 4,
            ..ReplayConfig::default()
        },
        Skill::Search,
        shape,
    );
    let spec = if memory {
        SequenceSpec {
            burn_in: 0,
            length: None,
            start: StartState::Zero,
        }
    } else {
        SequenceSpec {
            burn_in: 0,
            length: Some(1),
            start: StartState::Zero,
        }
    };
    let mut episode = 0;
    let greedy_success = |net: &QNetwork, rng: &mut SplitMix64| {
        (0..200)
            .filter(|i| {
                run(
                    net,
                    &task,
                    if i % 2 == 0 { 1.0 } else { -1.0 },
                    0.0,
                    rng,
                    0,
                    memory,
                )
                .0
            })
            .count() as f64
            / 200.0
    };
    let mut best: f64 = 0.0;
    for round in 0..60 {
        let net = QNetwork::from_flat(shape, &learner.params).unwrap();
        let eps = (1.0 - round as f64 / 30.0).max(0.1);
        for _ in 0..10 {
            let cue = if rng.uniform() < 0.5 { 1.0 } else { -1.0 };
            let (_, chunk) = run(&net, &task, cue, eps, &mut rng, episode, memory);
            episode += 1;
            pool.insert(chunk).unwrap();
        }
        let batch_size = if memory { 32 } else { 32 * task.len };
        for _ in 0..20 {
            let batch = pool.sample(&spec, batch_size, |n| rng.below(n));
            learner.update(&batch).unwrap();
        }
        if round % 10 == 9 {
            best = best.max(greedy_success(
                &QNetwork::from_flat(shape, &learner.params).unwrap(),
                &mut rng,
            ));
            if best >= 0.95 {
                break;
            }
        }
    }
    best
}

#[test]
fn the_lstm_learner_solves_a_task_only_memory_can_solve_and_without_memory_it_does_not() {
    let with = train_memory_task(true);
    let without = train_memory_task(false);
    eprintln!("memory task, best greedy success: LSTM {with}, memoryless {without}");
    assert!(with >= 0.95, "with memory: greedy success {with}");
    assert!(without < 0.75, "without memory: greedy success {without}");
}

/// `batch` whole episodes drawn from a search pool of 12 random one-chunk episodes of `len`
/// steps, each paying `reward` at its end.
fn random_batch(seed: u64, len: usize, reward: f32, batch: usize) -> Vec<Sequence> {
    let shape = NetworkShape::paper(Skill::Search);
    let mut pool = ReplayPool::new(ReplayConfig::default(), Skill::Search, shape);
    let mut rng = SplitMix64::new(seed, seed);
    for e in 0..12u64 {
        let steps: Vec<WireStep> = (0..len)
            .map(|t| WireStep {
                observation: std::array::from_fn(|_| rng.symmetric(1.0) as f32),
                action: rng.below(4) as u8,
                reward: if t + 1 == len { reward } else { 0.0 },
                done: t + 1 == len,
            })
            .collect();
        pool.insert(ExperienceChunk {
            schema: SCHEMA_VERSION,
            actor: "random".into(),
            episode: e,
            chunk: 0,
            weight_version: 0,
            skill: Skill::Search,
            final_observation: [0.0; 7],
            lstm_state: vec![0.0; shape.state_len()],
            steps,
        })
        .unwrap();
    }
    let spec = SequenceSpec {
        burn_in: 0,
        length: None,
        start: StartState::Zero,
    };
    pool.sample(&spec, batch, |n| rng.below(n))
}

/// Prioritised replay's importance weights scale each sequence's loss and gradient, and the
/// update reports the TD errors the priorities are set from.
#[test]
fn importance_weights_scale_the_loss_and_td_errors_are_reported() {
    let shape = NetworkShape::paper(Skill::Search);
    let batch = random_batch(9, 15, 0.7, 8);
    let halved: Vec<_> = batch
        .iter()
        .cloned()
        .map(|mut s| {
            s.weight = 0.5;
            s
        })
        .collect();
    let init = QNetwork::random(shape, 4).unwrap().to_flat();
    let mut a = QLearner::new(shape, init.clone(), UpdateConfig::default()).unwrap();
    let mut b = QLearner::new(shape, init, UpdateConfig::default()).unwrap();
    let sa = a.update(&batch).unwrap();
    let sb = b.update(&halved).unwrap();
    assert!(
        (sb.loss - 0.5 * sa.loss).abs() <= 1e-6 * sa.loss.abs().max(1e-6),
        "{sa:?} {sb:?}"
    );
    assert!(
        (sb.grad_norm - 0.5 * sa.grad_norm).abs() <= 1e-4 * sa.grad_norm,
        "{sa:?} {sb:?}"
    );
    let td = a.last_td_errors();
    assert_eq!(td.len(), 8);
    assert!(
        td.iter()
            .all(|d| d.len() == 15 && d.iter().any(|v| *v != 0.0))
    );
    assert_eq!(td, b.last_td_errors());
}

/// Advantage learning lowers the target of every action the target network ranks below its
/// best by α times the gap, and leaves the best action's target alone.
#[test]
fn advantage_learning_widens_the_gap_below_the_greedy_action() {
    let shape = NetworkShape::paper(Skill::Search);
    let batch = random_batch(21, 10, 0.4, 6);
    let init = QNetwork::random(shape, 5).unwrap().to_flat();
    let mut plain = QLearner::new(shape, init.clone(), UpdateConfig::default()).unwrap();
    let al = UpdateConfig {
        advantage_alpha: 0.5,
        ..UpdateConfig::default()
    };
    let mut widened = QLearner::new(shape, init.clone(), al).unwrap();
    plain.update(&batch).unwrap();
    widened.update(&batch).unwrap();
    // δ = Q − y, so a lower target raises δ by α·gap ≥ 0; zero where a_t is the greedy one.
    let net = QNetwork::from_flat(shape, &init).unwrap();
    let (mut raised, mut unchanged) = (0, 0);
    for (b, s) in batch.iter().enumerate() {
        let mut st = LstmState::zeros(&shape);
        let mut q = vec![0.0; 4];
        for t in 0..s.actions.len() {
            net.step(&mut st, &s.observations[t], &mut q);
            let best = q.iter().cloned().fold(f32::MIN, f32::max);
            let gap = best - q[s.actions[t] as usize];
            let d = widened.last_td_errors()[b][t] - plain.last_td_errors()[b][t];
            assert!(
                (d - 0.5 * gap).abs() < 1e-4,
                "step {t}: {d} vs {}",
                0.5 * gap
            );
            if gap > 0.0 {
                raised += 1;
            } else {
                unchanged += 1;
            }
        }
    }
    assert!(raised > 0 && unchanged > 0, "{raised} {unchanged}");
}

/// Polyak averaging changes what the actors act on, not what is trained: θ̄ follows
/// θ̄ ← τ·θ̄ + (1 − τ)·θ after every update, θ is the same as without it, and θ̄ survives a
/// checkpoint.
#[test]
fn polyak_averaged_acting_weights_follow_the_recursion() {
    let shape = NetworkShape::paper(Skill::Search);
    let batch = random_batch(31, 12, 0.7, 8);
    let init = QNetwork::random(shape, 6).unwrap().to_flat();
    let tau = 0.9f32;
    let averaging = UpdateConfig {
        weight_averaging: tau,
        ..UpdateConfig::default()
    };
    let mut a = QLearner::new(shape, init.clone(), averaging).unwrap();
    let mut plain = QLearner::new(shape, init.clone(), UpdateConfig::default()).unwrap();
    let mut want = init.clone();
    for _ in 0..5 {
        a.update(&batch).unwrap();
        plain.update(&batch).unwrap();
        for (w, p) in want.iter_mut().zip(&a.params) {
            *w = tau * *w + (1.0 - tau) * p;
        }
    }
    assert_eq!(a.params, plain.params);
    assert_eq!(a.acting_params(), &want[..]);
    assert_ne!(a.acting_params(), &a.params[..]);
    assert_eq!(plain.acting_params(), &plain.params[..]);
    let back = QLearner::from_parts(shape, a.config.clone(), a.to_parts()).unwrap();
    assert_eq!(back.acting_params(), a.acting_params());
}

/// A decaying step size scales Adam's steps: with the same gradients and moments, an update
/// whose step size has decayed to a tenth moves every weight a tenth as far, and before the
/// decay starts the learner is the constant-rate one.
#[test]
fn a_decayed_step_size_scales_the_update() {
    let shape = NetworkShape::paper(Skill::Search);
    let batch = random_batch(32, 12, 0.7, 8);
    let init = QNetwork::random(shape, 7).unwrap().to_flat();
    let decaying = UpdateConfig {
        learning_rate_final: Some(1e-4),
        lr_decay_updates: 1,
        ..UpdateConfig::default()
    };
    let mut plain = QLearner::new(shape, init.clone(), UpdateConfig::default()).unwrap();
    let mut d = QLearner::new(shape, init.clone(), decaying).unwrap();
    // The first update runs at the initial step size: both learners agree.
    plain.update(&batch).unwrap();
    d.update(&batch).unwrap();
    assert_eq!(plain.params, d.params);
    // The second runs at the final one (1e-4 against 1e-3), with the same moments.
    let before = d.params.clone();
    plain.update(&batch).unwrap();
    d.update(&batch).unwrap();
    let mut compared = 0;
    for ((p, q), b) in plain.params.iter().zip(&d.params).zip(&before) {
        let (full, tenth) = (p - b, q - b);
        if full.abs() > 1e-6 {
            assert!(
                (tenth - 0.1 * full).abs() <= 1e-3 * full.abs() + 1e-9,
                "{tenth} vs {full}"
            );
            compared += 1;
        }
    }
    assert!(compared > 100, "{compared}");
}
