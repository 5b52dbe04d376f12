//! The `candle` backend's pieces: the Q-network as candle-nn's stock layers (`candle_nn::LSTM`
//! twice, `candle_nn::Linear`), differentiated by candle's autograd, and Adam as a candle graph,
//! on any device the build enables.
//!
//! The same function as the fused kernels of [`fused_lstm`](crate::fused_lstm), one candle op per
//! gate and step: slower on a CPU at the paper's size (RESULTS.md R-10), but a graph that runs
//! wherever candle does, for any network size.
//!
//! Adam is candle-nn's `AdamW` step with weight decay 0 (PyTorch's Adam: m̂ = m/(1 − β₁ᵗ),
//! v̂ = v/(1 − β₂ᵗ), θ ← θ − lr·m̂/(√v̂ + ε); Kingma & Ba 2015, Algorithm 1), written out over
//! tensors whose moments this crate holds: `AdamW` keeps its moments and step count private,
//! so a checkpoint could not hold them and a resumed run would restart them from zero. A test
//! holds this step to `AdamW`'s (`tests/backends.rs`).

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::rnn::LSTMState;
use candle_nn::{LSTMConfig, RNN, VarBuilder};

use crate::fused_lstm::Layout;

/// Where the `candle` backend computes; a preset spells it "cpu" or "cuda".
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum ComputeDevice {
    #[default]
    Cpu,
    /// The first CUDA device; needs a build with the `cuda` feature.
    Cuda,
}

impl std::fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ComputeDevice::Cpu => "cpu",
            ComputeDevice::Cuda => "cuda",
        })
    }
}

impl ComputeDevice {
    /// Whether this build can compute on it.
    pub fn available_in_build(self) -> bool {
        match self {
            ComputeDevice::Cpu => true,
            ComputeDevice::Cuda => cfg!(feature = "cuda"),
        }
    }

    /// The candle device (for CUDA, device 0: an error when there is none or the build has no
    /// CUDA).
    pub fn open(self) -> candle_core::Result<Device> {
        match self {
            ComputeDevice::Cpu => Ok(Device::Cpu),
            ComputeDevice::Cuda => Device::new_cuda(0),
        }
    }
}

/// The network's tensors on `dev` from the flat vector (`skills::network` order), as PyTorch
/// names them.
pub fn tensors(
    layout: &Layout,
    flat: &[f32],
    dev: &Device,
) -> candle_core::Result<Vec<(String, Tensor)>> {
    layout
        .tensors()
        .into_iter()
        .map(|(name, shape, range)| Ok((name, Tensor::from_slice(&flat[range], shape, dev)?)))
        .collect()
}

/// Q [T, B, actions] (time-major, contiguous) of the stock network with these tensors (a
/// `Var`'s tensor carries the gradient) over x [B, T, inputs] (batch-first, as candle-nn's
/// RNNs take it) from the initial states [B, 2·(h1 + h2)] (h1, c1, h2, c2 per sequence).
pub fn q_values(
    layout: &Layout,
    named: &[(String, Tensor)],
    x: &Tensor,
    states: &Tensor,
) -> candle_core::Result<Tensor> {
    let map: HashMap<String, Tensor> = named.iter().cloned().collect();
    let vb = VarBuilder::from_tensors(map, DType::F32, x.device());
    let (i, h1, h2, a) = (layout.inputs, layout.h1, layout.h2, layout.actions);
    let l1 = candle_nn::lstm(i, h1, LSTMConfig::default(), vb.pp("lstm1"))?;
    let l2 = candle_nn::lstm(h1, h2, LSTMConfig::default(), vb.pp("lstm2"))?;
    let head = candle_nn::linear(h2, a, vb.pp("head"))?;
    let s1 = LSTMState::new(states.narrow(1, 0, h1)?, states.narrow(1, h1, h1)?);
    let s2 = LSTMState::new(
        states.narrow(1, 2 * h1, h2)?,
        states.narrow(1, 2 * h1 + h2, h2)?,
    );
    let y1 = l1.states_to_tensor(&l1.seq_init(x, &s1)?)?;
    let y2 = l2.states_to_tensor(&l2.seq_init(&y1, &s2)?)?;
    head.forward(&y2)?.transpose(0, 1)?.contiguous()
}

/// Adam's moments and parameters after one step of candle-nn's `AdamW` with weight decay 0
/// (see the module's doc): step `t` (from 1), gradient `g`, all flat tensors of one length.
pub struct AdamStep {
    pub params: Tensor,
    pub m: Tensor,
    pub v: Tensor,
}

#[allow(clippy::too_many_arguments)]
pub fn adam_step(
    params: &Tensor,
    m: &Tensor,
    v: &Tensor,
    g: &Tensor,
    t: i32,
    lr: f64,
    (beta1, beta2, eps): (f64, f64, f64),
) -> candle_core::Result<AdamStep> {
    let scale_m = 1.0 / (1.0 - beta1.powi(t));
    let scale_v = 1.0 / (1.0 - beta2.powi(t));
    let m = ((m * beta1)? + (g * (1.0 - beta1))?)?;
    let v = ((v * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
    let m_hat = (&m * scale_m)?;
    let v_hat = (&v * scale_v)?;
    let step = (m_hat / (v_hat.sqrt()? + eps)?)?;
    let params = (params - (step * lr)?)?;
    Ok(AdamStep { params, m, v })
}
