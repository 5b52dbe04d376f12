//! The fused kernels of the training network (`learner::fused_lstm`, the `fused` backend)
//! against candle's own LSTM (`candle_nn::lstm`, one op per gate and step, PyTorch's parameter
//! names) as the `candle` backend builds it (`learner::candle_backend`): the same Q-values from the same
//! weights, inputs and stored states, and the same gradient through candle's autograd.

use candle_core::{Device, Tensor, Var};
use learner::candle_backend;
use learner::fused_lstm::Layout;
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

/// The paper's networks (20/15 units: the fused passes pad the second layer to 16) and one
/// whose layers are both padded, by 3 and by 2 units.
fn shapes() -> [(&'static str, NetworkShape); 3] {
    [
        ("search", NetworkShape::paper(Skill::Search)),
        ("insertion", NetworkShape::paper(Skill::Insertion)),
        (
            "13/6",
            NetworkShape {
                inputs: 7,
                h1: 13,
                h2: 6,
                actions: 3,
            },
        ),
    ]
}

fn case(shape: NetworkShape, seed: u64) -> Case {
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
    let vars: Vec<(String, Var)> = candle_backend::tensors(&c.layout, &c.net.to_flat(), &dev)
        .unwrap()
        .into_iter()
        .map(|(name, t)| (name, Var::from_tensor(&t).unwrap()))
        .collect();
    let named: Vec<(String, Tensor)> = vars
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect();
    // The names and the order are the actors' network's.
    let want: Vec<String> = c
        .net
        .named_tensors()
        .into_iter()
        .map(|(n, _, _)| n)
        .collect();
    let got: Vec<String> = vars.iter().map(|(n, _)| n.clone()).collect();
    assert_eq!(got, want);
    let i = c.layout.inputs;
    // Batch-first input [B, T, inputs] and the stored states [B, S].
    let x = Tensor::from_slice(&c.x, (T, B, i), &dev)
        .unwrap()
        .transpose(0, 1)
        .unwrap()
        .contiguous()
        .unwrap();
    let s0: Vec<f32> = c.states.concat();
    let s0 = Tensor::from_vec(s0, (B, c.layout.state_len()), &dev).unwrap();
    let q = candle_backend::q_values(&c.layout, &named, &x, &s0).unwrap();
    (q, vars)
}

/// The fused passes: Q [T][B][A] and, given ∂L/∂Q, ∂L/∂θ.
fn fused(c: &Case, dq: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let p = c.net.to_flat();
    let tr = c.layout.forward(&p, &c.x, T, B, &c.states);
    let grad = c.layout.backward(&p, &tr, dq);
    (tr.q.clone(), grad)
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn fused_op_gives_candle_lstm_q_values() {
    for ((skill, shape), seed) in shapes().into_iter().zip(1..) {
        let c = case(shape, seed);
        let (stock, _) = stock_q(&c);
        let (q, _) = fused(&c, &c.r);
        assert_eq!(stock.dims(), &[T, B, c.shape.actions as usize]);
        let worst = flat(&stock)
            .iter()
            .zip(&q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{skill}: worst |ΔQ| = {worst:e}");
        // Not vacuous: the Q-values differ between steps and sequences.
        assert!(q.iter().any(|v| (v - q[0]).abs() > 1e-3));
    }
}

#[test]
fn fused_backward_gives_candle_autograd_gradient() {
    for ((skill, shape), seed) in shapes().into_iter().zip(3..) {
        let c = case(shape, seed);
        let a = c.layout.actions;
        let r = Tensor::from_slice(&c.r, (T, B, a), &Device::Cpu).unwrap();
        let (stock, vars) = stock_q(&c);
        let stock_grads = (stock * &r).unwrap().sum_all().unwrap().backward().unwrap();
        // L = Σ Q ⊙ R: ∂L/∂Q = R.
        let (_, g) = fused(&c, &c.r);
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
                "{skill} {name}: worst |Δ∂L/∂θ| = {worst:e} (scale {scale:e})"
            );
        }
        assert_eq!(at, c.layout.total);
    }
}
