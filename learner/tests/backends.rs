//! The update's two backends compute the same updates, and neither depends on the number of
//! threads it is given: the `fused` kernels against candle-nn's stock LSTM with candle's
//! autograd, over several updates (weights, Adam's moments, the statistics, the TD errors);
//! the candle backend's Adam step against candle-nn's `AdamW`; and a resumed candle learner
//! continuing exactly.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use learner::candle_backend::{self, ComputeDevice};
use learner::replay::Sequence;
use learner::update::{Backend, QLearner, SHARD_SEQUENCES, UpdateConfig};
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use skills::network::QNetwork;

/// `n` sequences padded to `len` steps, some ending their episode early (padding after),
/// some cut mid-episode (bootstrapped from s_T), from stored LSTM states.
fn batch(seed: u64, shape: NetworkShape, n: usize, len: usize) -> Vec<Sequence> {
    let mut rng = SplitMix64::new(seed, 11);
    let actions = shape.actions as usize;
    (0..n)
        .map(|i| {
            let real = if i % 3 == 0 { len / 2 + i % 4 } else { len };
            let ends = i % 3 != 1;
            let mut obs = || -> [f32; 7] { std::array::from_fn(|_| rng.symmetric(1.2) as f32) };
            let observations: Vec<[f32; 7]> = (0..len).map(|_| obs()).collect();
            let next_observations: Vec<[f32; 7]> = (0..len).map(|_| obs()).collect();
            let valid: Vec<f32> = (0..len).map(|t| (t < real) as u8 as f32).collect();
            let dones: Vec<f32> = (0..len)
                .map(|t| (ends && t + 1 == real) as u8 as f32)
                .collect();
            let rewards: Vec<f32> = (0..len)
                .map(|t| {
                    if t < real {
                        rng.symmetric(0.3) as f32 + dones[t]
                    } else {
                        0.0
                    }
                })
                .collect();
            Sequence {
                initial_state: (0..shape.state_len())
                    .map(|_| rng.symmetric(0.5) as f32)
                    .collect(),
                actions: (0..len).map(|_| rng.below(actions) as u8).collect(),
                observations,
                next_observations,
                rewards,
                dones,
                loss_mask: valid.clone(),
                valid,
                origin: (i as u64, 0),
                weight: 0.5 + 0.5 * (i % 2) as f32,
            }
        })
        .collect()
}

fn learner(shape: NetworkShape, backend: Backend, threads: usize) -> QLearner {
    let init = QNetwork::random(shape, 5).unwrap().to_flat();
    let config = UpdateConfig {
        backend,
        threads,
        // Often enough that the target network moves within the test.
        target_period: 2,
        learning_rate: 3e-3,
        ..UpdateConfig::default()
    };
    QLearner::new(shape, init, config).unwrap()
}

/// Largest |a − b| relative to the largest |a|.
fn relative(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
        / scale
}

#[test]
fn fused_and_candle_backends_give_the_same_updates() {
    let shapes = [
        NetworkShape::paper(protocol::Skill::Search),
        NetworkShape {
            inputs: 7,
            h1: 32,
            h2: 24,
            actions: 5,
        },
    ];
    for shape in shapes {
        let mut fused = learner(shape, Backend::Fused, 1);
        let mut candle = learner(shape, Backend::Candle, 1);
        let start = fused.params.clone();
        for u in 0..6u64 {
            // 20 sequences: three shards (8, 8, 4).
            let b = batch(u, shape, 20, 14);
            let f = fused.update(&b).unwrap();
            let c = candle.update(&b).unwrap();
            assert_eq!(f.trained_steps, c.trained_steps);
            assert!(f.trained_steps > 0);
            for (what, x, y) in [
                ("loss", f.loss, c.loss),
                ("mean Q", f.mean_q, c.mean_q),
                ("gradient norm", f.grad_norm, c.grad_norm),
            ] {
                assert!(
                    (x - y).abs() <= 1e-4 * x.abs().max(1.0),
                    "{shape:?} update {u}: {what} {x} against {y}"
                );
            }
            let rel = relative(&fused.params, &candle.params);
            assert!(
                rel < 1e-4,
                "{shape:?} update {u}: weights differ by {rel:e}"
            );
            let (fm, fv) = fused.optimizer_state();
            let (cm, cv) = candle.optimizer_state();
            assert!(relative(fm, cm) < 1e-3, "{shape:?} update {u}: Adam's m");
            assert!(relative(fv, cv) < 1e-3, "{shape:?} update {u}: Adam's v");
            assert!(relative(&fused.target, &candle.target) < 1e-4);
            for (a, b) in fused.last_td_errors().iter().zip(candle.last_td_errors()) {
                assert!(relative(a, b) < 1e-3, "{shape:?} update {u}: TD errors");
            }
        }
        assert_eq!((fused.updates, candle.updates), (6, 6));
        // Not vacuous: the updates moved the weights well beyond the tolerance.
        let moved = relative(&start, &fused.params);
        assert!(moved > 1e-3, "{shape:?}: the weights moved only {moved:e}");
    }
}

/// Three updates of a learner on `threads` threads: weights, Adam's m and the TD errors.
fn on_threads(backend: Backend, threads: usize) -> (Vec<f32>, Vec<f32>, Vec<Vec<f32>>) {
    let shape = NetworkShape::paper(protocol::Skill::Insertion);
    let mut l = learner(shape, backend, threads);
    assert_eq!(l.threads(), threads);
    for u in 0..3u64 {
        // 5 fused shards: unevenly shared between 2 and 3 threads.
        l.update(&batch(10 + u, shape, 4 * SHARD_SEQUENCES + 3, 12))
            .unwrap();
    }
    let (m, _) = l.optimizer_state();
    (l.params.clone(), m.to_vec(), l.last_td_errors().to_vec())
}

#[test]
fn a_fused_update_is_the_same_bit_for_bit_on_any_number_of_threads() {
    let one = on_threads(Backend::Fused, 1);
    for n in [2, 3, 5] {
        assert!(
            on_threads(Backend::Fused, n) == one,
            "{n} threads differ from 1"
        );
    }
}

#[test]
fn a_candle_update_is_the_same_within_rounding_on_any_number_of_threads() {
    let one = on_threads(Backend::Candle, 1);
    for n in [2, 3] {
        let other = on_threads(Backend::Candle, n);
        let rel = relative(&one.0, &other.0);
        assert!(rel < 1e-5, "{n} threads: weights differ by {rel:e}");
        assert!(relative(&one.1, &other.1) < 1e-4, "{n} threads: Adam's m");
        for (a, b) in one.2.iter().zip(&other.2) {
            assert!(relative(a, b) < 1e-4, "{n} threads: TD errors");
        }
    }
}

/// The candle backend's Adam ([`candle_backend::adam_step`]) is candle-nn's `AdamW` with weight decay 0,
/// step for step.
#[test]
fn the_candle_adam_step_is_candle_nns_adamw_without_decay() {
    let dev = Device::Cpu;
    let mut rng = SplitMix64::new(4, 4);
    let n = 37;
    let init: Vec<f32> = (0..n).map(|_| rng.symmetric(1.0) as f32).collect();
    let var = Var::from_slice(&init, n, &dev).unwrap();
    let params = ParamsAdamW {
        lr: 2e-3,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.0,
    };
    let mut adamw = AdamW::new(vec![var.clone()], params).unwrap();
    let (mut p, mut m, mut v) = (
        Tensor::from_slice(&init, n, &dev).unwrap(),
        Tensor::zeros(n, candle_core::DType::F32, &dev).unwrap(),
        Tensor::zeros(n, candle_core::DType::F32, &dev).unwrap(),
    );
    for t in 1..=8 {
        let g: Vec<f32> = (0..n).map(|_| rng.symmetric(2.0) as f32).collect();
        let g = Tensor::from_vec(g, n, &dev).unwrap();
        // L = Σ θ ⊙ g has the gradient g.
        let grads = (var.as_tensor() * &g)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        adamw.step(&grads).unwrap();
        let next = candle_backend::adam_step(&p, &m, &v, &g, t, 2e-3, (0.9, 0.999, 1e-8)).unwrap();
        (p, m, v) = (next.params, next.m, next.v);
        let want = var.as_tensor().to_vec1::<f32>().unwrap();
        let got = p.to_vec1::<f32>().unwrap();
        assert_eq!(want, got, "step {t}");
    }
    assert!(relative(&init, &p.to_vec1::<f32>().unwrap()) > 1e-3);
}

#[test]
fn a_candle_learner_resumes_exactly_from_its_parts() {
    let shape = NetworkShape::paper(protocol::Skill::Search);
    let mut a = learner(shape, Backend::Candle, 2);
    for u in 0..3 {
        a.update(&batch(u, shape, 10, 9)).unwrap();
    }
    let mut b = QLearner::from_parts(shape, a.config.clone(), a.to_parts()).unwrap();
    for u in 3..6 {
        let s = batch(u, shape, 10, 9);
        assert_eq!(a.update(&s).unwrap(), b.update(&s).unwrap());
    }
    assert_eq!(a.to_parts(), b.to_parts());
}

#[test]
fn a_device_the_build_lacks_and_a_fused_gpu_are_refused_by_name() {
    let cuda = UpdateConfig {
        backend: Backend::Candle,
        device: ComputeDevice::Cuda,
        ..UpdateConfig::default()
    };
    if !cfg!(feature = "cuda") {
        let e = cuda.validate().unwrap_err();
        assert!(
            e.contains("device cuda") && e.contains("features cuda"),
            "{e}"
        );
    }
    let fused_gpu = UpdateConfig {
        device: ComputeDevice::Cuda,
        ..UpdateConfig::default()
    };
    let e = fused_gpu.validate().unwrap_err();
    assert!(e.contains("fused backend runs on the CPU"), "{e}");
    let many = UpdateConfig {
        threads: 100_000,
        ..UpdateConfig::default()
    };
    assert!(many.validate().unwrap_err().contains("threads 100000"));
}
