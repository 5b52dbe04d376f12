//! The training network's candle op against candle's own LSTM (`candle_nn::lstm`, one op per
//! gate and step, PyTorch's parameter names): the same Q-values from the same weights, inputs
//! and stored states, and the same gradient through candle's autograd.

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::rnn::LSTMState;
use candle_nn::{LSTMConfig, RNN, VarBuilder};
use learner::qnet::{SharedBuffers, input_tensors, q_values};
use learner::recurrent::Layout;
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use skills::network::QNetwork;

const T: usize = 12;
const B: usize = 5;

struct Case {
    shape: NetworkShape,
    layout: Layout,
    net: QNetwork,
    /// x, time-major [T][B][inputs].
    x: Vec<f32>,
    /// Per sequence h1, c1, h2, c2.
    states: Vec<Vec<f32>>,
    /// ∂L/∂Q of the test loss L = Σ Q ⊙ R, time-major [T][B][A].
    r: Vec<f32>,
}

fn case(skill: Skill, seed: u64) -> Case {
    let shape = NetworkShape::paper(skill);
    let layout = Layout::new(&shape);
    let net = QNetwork::random(shape, seed).unwrap();
    let mut rng = SplitMix64::new(seed, 3);
    let mut draw =
        |n: usize, a: f64| -> Vec<f32> { (0..n).map(|_| rng.symmetric(a) as f32).collect() };
    let x = draw(T * B * layout.inputs, 1.5);
    let states = (0..B).map(|_| draw(layout.state_len(), 0.8)).collect();
    let r = draw(T * B * layout.actions, 1.0);
    Case {
        shape,
        layout,
        net,
        x,
        states,
        r,
    }
}

/// The stock candle network over Vars named as PyTorch names them: Q [T, B, A] and the Vars.
fn stock_q(c: &Case) -> (Tensor, Vec<(String, Var)>) {
    let dev = Device::Cpu;
    let vars: Vec<(String, Var)> = c
        .net
        .named_tensors()
        .into_iter()
        .map(|(name, shape, data)| {
            (
                name,
                Var::from_tensor(&Tensor::from_slice(data, shape, &dev).unwrap()).unwrap(),
            )
        })
        .collect();
    let map: HashMap<String, Tensor> = vars
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect();
    let vb = VarBuilder::from_tensors(map, DType::F32, &dev);
    let (i, h1, h2, a) = (c.layout.inputs, c.layout.h1, c.layout.h2, c.layout.actions);
    let l1 = candle_nn::lstm(i, h1, LSTMConfig::default(), vb.pp("lstm1")).unwrap();
    let l2 = candle_nn::lstm(h1, h2, LSTMConfig::default(), vb.pp("lstm2")).unwrap();
    let head = candle_nn::linear(h2, a, vb.pp("head")).unwrap();
    // Batch-first input [B, T, inputs] and the stored states.
    let x = Tensor::from_slice(&c.x, (T, B, i), &dev)
        .unwrap()
        .transpose(0, 1)
        .unwrap()
        .contiguous()
        .unwrap();
    let part = |from: usize, n: usize| {
        let v: Vec<f32> = c
            .states
            .iter()
            .flat_map(|s| s[from..from + n].to_vec())
            .collect();
        Tensor::from_vec(v, (B, n), &dev).unwrap()
    };
    let s1 = LSTMState::new(part(0, h1), part(h1, h1));
    let s2 = LSTMState::new(part(2 * h1, h2), part(2 * h1 + h2, h2));
    let y1 = l1.states_to_tensor(&l1.seq_init(&x, &s1).unwrap()).unwrap();
    let y2 = l2
        .states_to_tensor(&l2.seq_init(&y1, &s2).unwrap())
        .unwrap();
    let q = head.forward(&y2).unwrap().transpose(0, 1).unwrap();
    (q.contiguous().unwrap(), vars)
}

/// The fused op: Q [T, B, A] and the flat parameter Var.
fn fused_q(c: &Case) -> (Tensor, Var) {
    let states: Vec<&[f32]> = c.states.iter().map(|s| &s[..]).collect();
    let (x, s0) = input_tensors(&c.layout, c.x.clone(), (T, B), &states).unwrap();
    let theta = Var::from_slice(&c.net.to_flat(), c.layout.total, &Device::Cpu).unwrap();
    let buffers = SharedBuffers::default();
    let q = q_values(&c.layout, &buffers, &x, theta.as_tensor(), &s0).unwrap();
    (q, theta)
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn fused_op_gives_candle_lstm_q_values() {
    for (skill, seed) in [(Skill::Search, 1), (Skill::Insertion, 2)] {
        let c = case(skill, seed);
        let (stock, _) = stock_q(&c);
        let (fused, _) = fused_q(&c);
        assert_eq!(stock.dims(), fused.dims());
        assert_eq!(stock.dims(), &[T, B, c.shape.actions as usize]);
        let worst = flat(&stock)
            .iter()
            .zip(flat(&fused))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{skill:?}: worst |ΔQ| = {worst:e}");
        // Not vacuous: the Q-values differ between steps and sequences.
        let q = flat(&fused);
        assert!(q.iter().any(|v| (v - q[0]).abs() > 1e-3));
    }
}

#[test]
fn fused_backward_gives_candle_autograd_gradient() {
    for (skill, seed) in [(Skill::Search, 3), (Skill::Insertion, 4)] {
        let c = case(skill, seed);
        let a = c.layout.actions;
        let r = Tensor::from_slice(&c.r, (T, B, a), &Device::Cpu).unwrap();
        let (stock, vars) = stock_q(&c);
        let stock_grads = (stock * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let (fused, theta) = fused_q(&c);
        let fused_grads = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let g = flat(fused_grads.get(theta.as_tensor()).unwrap());
        assert_eq!(g.len(), c.layout.total);
        let mut at = 0;
        for (name, var) in &vars {
            let want = flat(stock_grads.get(var.as_tensor()).unwrap());
            let got = &g[at..at + want.len()];
            at += want.len();
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(scale > 1e-3, "{name}: gradient vanishes ({scale:e})");
            let worst = want
                .iter()
                .zip(got)
                .map(|(w, g)| (w - g).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst <= 1e-4 * scale.max(1.0),
                "{skill:?} {name}: worst |Δ∂L/∂θ| = {worst:e} (scale {scale:e})"
            );
        }
        assert_eq!(at, c.layout.total);
    }
}
