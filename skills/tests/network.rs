//! The acting network against an LSTM written out independently in f64, and its checkpoint.

use protocol::wire::{NetworkShape, Skill};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use skills::Policy;
use skills::network::{GreedyPolicy, LstmState, QNetwork, argmax};

/// Reads a tensor as f64, row-major.
fn read(st: &SafeTensors, name: &str) -> Vec<f64> {
    st.tensor(name)
        .unwrap()
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
        .collect()
}

/// The LSTM equations, one layer, one step, in f64 with nested loops (PyTorch gate order).
fn lstm_step(w_ih: &[f64], w_hh: &[f64], b: &[f64], x: &[f64], h: &mut Vec<f64>, c: &mut Vec<f64>) {
    let n = h.len();
    let m = x.len();
    let pre = |gate: usize, k: usize| {
        let row = gate * n + k;
        let mut s = b[row];
        for j in 0..m {
            s += w_ih[row * m + j] * x[j];
        }
        for j in 0..n {
            s += w_hh[row * n + j] * h[j];
        }
        s
    };
    let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
    let mut h_new = vec![0.0; n];
    let mut c_new = vec![0.0; n];
    for k in 0..n {
        let i = sig(pre(0, k));
        let f = sig(pre(1, k));
        let g = pre(2, k).tanh();
        let o = sig(pre(3, k));
        c_new[k] = f * c[k] + i * g;
        h_new[k] = o * c_new[k].tanh();
    }
    *h = h_new;
    *c = c_new;
}

#[test]
fn hand_written_forward_matches_an_independent_f64_lstm_to_1e5() {
    for (skill, seed) in [
        (Skill::Search, 1u64),
        (Skill::Insertion, 2),
        (Skill::Search, 3),
    ] {
        let shape = NetworkShape::paper(skill);
        let net = QNetwork::random(shape, seed).unwrap();
        let bytes = net.to_safetensors().unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let bias = |l: &str| -> Vec<f64> {
            read(&st, &format!("{l}.bias_ih_l0"))
                .iter()
                .zip(read(&st, &format!("{l}.bias_hh_l0")))
                .map(|(a, b)| a + b)
                .collect()
        };
        let (w1i, w1h, b1) = (
            read(&st, "lstm1.weight_ih_l0"),
            read(&st, "lstm1.weight_hh_l0"),
            bias("lstm1"),
        );
        let (w2i, w2h, b2) = (
            read(&st, "lstm2.weight_ih_l0"),
            read(&st, "lstm2.weight_hh_l0"),
            bias("lstm2"),
        );
        let (hw, hb) = (read(&st, "head.weight"), read(&st, "head.bias"));
        let (n1, n2, na) = (shape.h1 as usize, shape.h2 as usize, shape.actions as usize);
        let (mut h1, mut c1, mut h2, mut c2) =
            (vec![0.0; n1], vec![0.0; n1], vec![0.0; n2], vec![0.0; n2]);
        let mut state = LstmState::zeros(&shape);
        let mut q = vec![0.0f32; na];
        let mut rng = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let mut worst: f64 = 0.0;
        for _ in 0..60 {
            let mut x = [0.0f32; 7];
            for v in x.iter_mut() {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *v = ((rng >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0;
            }
            net.step(&mut state, &x, &mut q);
            let xf: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            lstm_step(&w1i, &w1h, &b1, &xf, &mut h1, &mut c1);
            lstm_step(&w2i, &w2h, &b2, &h1.clone(), &mut h2, &mut c2);
            for a in 0..na {
                let mut r = hb[a];
                for k in 0..n2 {
                    r += hw[a * n2 + k] * h2[k];
                }
                worst = worst.max((r - q[a] as f64).abs());
            }
        }
        assert!(worst < 1e-5, "{skill}: worst |ΔQ| = {worst:e}");
        let flat = state.to_flat();
        assert_eq!(flat.len(), shape.state_len());
    }
}

#[test]
fn checkpoints_round_trip_and_bad_ones_are_refused() {
    let shape = NetworkShape::paper(Skill::Insertion);
    let net = QNetwork::random(shape, 9).unwrap();
    let bytes = net.to_safetensors().unwrap();
    assert_eq!(QNetwork::from_safetensors(shape, &bytes).unwrap(), net);
    // The default network's checkpoint is about 21 kB (docs/STACK.md).
    assert!(
        (15_000..30_000).contains(&bytes.len()),
        "{} bytes",
        bytes.len()
    );

    // Wrong shape for these weights.
    assert!(QNetwork::from_safetensors(NetworkShape::paper(Skill::Search), &bytes).is_err());
    // Garbage and truncation.
    assert!(QNetwork::from_safetensors(shape, b"not safetensors").is_err());
    assert!(QNetwork::from_safetensors(shape, &bytes[..bytes.len() / 2]).is_err());
    // A missing tensor, and a non-finite one.
    let one = vec![0u8; 4 * 5];
    let partial = safetensors::tensor::serialize(
        [(
            "head.bias".to_string(),
            TensorView::new(Dtype::F32, vec![5], &one).unwrap(),
        )],
        None,
    )
    .unwrap();
    assert!(QNetwork::from_safetensors(shape, &partial).is_err());
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    let nan = f32::NAN.to_le_bytes();
    owned[0].2[..4].copy_from_slice(&nan);
    let views: Vec<(String, TensorView)> = owned
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), d).unwrap(),
            )
        })
        .collect();
    let poisoned = safetensors::tensor::serialize(views, None).unwrap();
    assert!(QNetwork::from_safetensors(shape, &poisoned).is_err());
}

#[test]
fn greedy_takes_the_largest_q_and_carries_the_state() {
    let shape = NetworkShape::paper(Skill::Search);
    let net = QNetwork::random(shape, 4).unwrap();
    let x = [0.1, -0.2, -1.0, 0.3, -0.4, 1.0, 0.0];
    let mut s1 = LstmState::zeros(&shape);
    let mut s2 = LstmState::zeros(&shape);
    let mut q = vec![0.0; 4];
    net.step(&mut s1, &x, &mut q);
    let a = net.greedy(&mut s2, &x);
    let best = (0..4).max_by(|&i, &j| q[i].total_cmp(&q[j])).unwrap();
    assert_eq!(a, best);
    assert_eq!(s1, s2);
    assert_ne!(s1, LstmState::zeros(&shape));
}

#[test]
fn argmax_takes_the_first_of_equal_largest_values() {
    assert_eq!(argmax(&[0.1, 0.3, -2.0, 0.2]), 1);
    assert_eq!(argmax(&[0.5, 0.5, 0.5]), 0);
    assert_eq!(argmax(&[-1.0, 2.0, 2.0]), 1);
    assert_eq!(argmax(&[]), 0);
}

#[test]
fn the_greedy_policy_carries_its_state_through_an_episode_and_zeroes_it_at_the_next() {
    let shape = NetworkShape::paper(Skill::Search);
    let xs: Vec<[f32; 7]> = (0..16)
        .map(|k| {
            let t = k as f32 * 0.9;
            let (s, c) = (3.0 * t.sin(), 3.0 * t.cos());
            [s, c, -1.0, 2.0 * c, -2.0 * s, 0.0, 0.0]
        })
        .collect();
    // A network whose greedy actions here depend on the state it carries, so the check below
    // tells a carried state from a fresh one at every step.
    let carried = |net: &QNetwork| -> Vec<usize> {
        let mut state = LstmState::zeros(&shape);
        xs.iter().map(|x| net.greedy(&mut state, x)).collect()
    };
    let stateless = |net: &QNetwork| -> Vec<usize> {
        xs.iter()
            .map(|x| net.greedy(&mut LstmState::zeros(&shape), x))
            .collect()
    };
    let net = (0..200)
        .map(|seed| QNetwork::random(shape, seed).unwrap())
        .find(|n| carried(n) != stateless(n))
        .expect("a random network whose actions depend on its state");
    let want = carried(&net);
    let mut policy = GreedyPolicy::new(net.clone());
    assert_eq!(policy.network(), &net);
    for _ in 0..2 {
        policy.begin_episode();
        let got: Vec<usize> = xs.iter().map(|x| policy.act(x)).collect();
        assert_eq!(got, want);
    }
}
