//! The Q-network's fast forward pass for acting (batch 1, LSTM state carried), and its
//! checkpoint format.
//!
//! The network is the paper's: two LSTM layers (h1 = 20, h2 = 15 by default) and a linear head
//! with one output per action. Parameters follow PyTorch's names and layouts, so a checkpoint
//! loads into `torch.nn.LSTM` / `torch.nn.Linear` (and into candle, whose LSTM uses the same):
//!
//! | tensor | shape |
//! |---|---|
//! | `lstm1.weight_ih_l0`, `lstm1.weight_hh_l0` | [4·h1, inputs], [4·h1, h1] |
//! | `lstm1.bias_ih_l0`, `lstm1.bias_hh_l0` | [4·h1] |
//! | `lstm2.weight_ih_l0`, `lstm2.weight_hh_l0` | [4·h2, h1], [4·h2, h2] |
//! | `lstm2.bias_ih_l0`, `lstm2.bias_hh_l0` | [4·h2] |
//! | `head.weight`, `head.bias` | [actions, h2], [actions] |
//!
//! Gate order within the 4·h rows is PyTorch's i, f, g, o (Hochreiter & Schmidhuber 1997, with
//! the forget gate of Gers et al. 2000):
//! i = σ(W_ii x + b_ii + W_hi h + b_hi), f = σ(…), g = tanh(…), o = σ(…),
//! c′ = f ⊙ c + i ⊙ g, h′ = o ⊙ tanh(c′); Q(s, ·) = W_head h2′ + b_head.

use protocol::wire::{NetworkShape, OBSERVATION_DIM};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::settings::SkillMetadata;

#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    #[error("invalid network shape: {0}")]
    Shape(String),
    #[error("checkpoint is not readable safetensors: {0}")]
    Format(String),
    #[error("checkpoint tensor {name}: {why}")]
    Tensor { name: String, why: String },
    #[error(transparent)]
    Metadata(#[from] crate::settings::MetadataError),
}

/// The index of the largest value (the greedy action of eq. (8)'s max over Q(s, ·)); ties go
/// to the lowest index, and an empty slice gives 0.
pub fn argmax(q: &[f32]) -> usize {
    let mut best = 0;
    for a in 1..q.len() {
        if q[a] > q[best] {
            best = a;
        }
    }
    best
}

/// A network acting greedily, its LSTM state carried through the episode and zeroed at each
/// start: the policy of the greedy evaluations and of the studies.
#[derive(Clone, Debug)]
pub struct GreedyPolicy {
    net: QNetwork,
    state: LstmState,
}

impl GreedyPolicy {
    pub fn new(net: QNetwork) -> Self {
        Self {
            state: LstmState::zeros(&net.shape()),
            net,
        }
    }

    pub fn network(&self) -> &QNetwork {
        &self.net
    }

    /// Q(s, ·) for this step (advances the state), into `q` (length `actions`).
    pub fn q_values(&mut self, observation: &crate::Observation, q: &mut [f32]) {
        self.net.step(&mut self.state, observation, q);
    }
}

impl crate::Policy for GreedyPolicy {
    fn begin_episode(&mut self) {
        self.state = LstmState::zeros(&self.net.shape());
    }

    fn act(&mut self, observation: &crate::Observation) -> usize {
        self.net.greedy(&mut self.state, observation)
    }
}

/// One LSTM layer's parameters, PyTorch layout, f32.
#[derive(Clone, Debug, PartialEq)]
struct Lstm {
    inputs: usize,
    hidden: usize,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    b_ih: Vec<f32>,
    b_hh: Vec<f32>,
}

/// The LSTM state an actor carries through an episode: (h, c) of both layers.
#[derive(Clone, Debug, PartialEq)]
pub struct LstmState {
    pub h1: Vec<f32>,
    pub c1: Vec<f32>,
    pub h2: Vec<f32>,
    pub c2: Vec<f32>,
}

impl LstmState {
    pub fn zeros(shape: &NetworkShape) -> Self {
        let (a, b) = (shape.h1 as usize, shape.h2 as usize);
        Self {
            h1: vec![0.0; a],
            c1: vec![0.0; a],
            h2: vec![0.0; b],
            c2: vec![0.0; b],
        }
    }

    /// Flattened as the wire carries it: h1, c1, h2, c2.
    pub fn to_flat(&self) -> Vec<f32> {
        [&self.h1[..], &self.c1, &self.h2, &self.c2].concat()
    }
}

/// The Q-network for acting.
#[derive(Clone, Debug, PartialEq)]
pub struct QNetwork {
    shape: NetworkShape,
    l1: Lstm,
    l2: Lstm,
    head_w: Vec<f32>,
    head_b: Vec<f32>,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl Lstm {
    fn zeros(inputs: usize, hidden: usize) -> Self {
        Self {
            inputs,
            hidden,
            w_ih: vec![0.0; 4 * hidden * inputs],
            w_hh: vec![0.0; 4 * hidden * hidden],
            b_ih: vec![0.0; 4 * hidden],
            b_hh: vec![0.0; 4 * hidden],
        }
    }

    /// One step; `gates` is scratch of 4·hidden.
    fn step(&self, x: &[f32], h: &mut [f32], c: &mut [f32], gates: &mut [f32]) {
        let (n, m) = (self.hidden, self.inputs);
        for (r, g) in gates.iter_mut().enumerate() {
            let wi = &self.w_ih[r * m..(r + 1) * m];
            let wh = &self.w_hh[r * n..(r + 1) * n];
            let mut acc = self.b_ih[r] + self.b_hh[r];
            for (w, v) in wi.iter().zip(x) {
                acc += w * v;
            }
            for (w, v) in wh.iter().zip(h.iter()) {
                acc += w * v;
            }
            *g = acc;
        }
        for k in 0..n {
            let i = sigmoid(gates[k]);
            let f = sigmoid(gates[n + k]);
            let g = gates[2 * n + k].tanh();
            let o = sigmoid(gates[3 * n + k]);
            c[k] = f * c[k] + i * g;
            h[k] = o * c[k].tanh();
        }
    }
}

impl QNetwork {
    /// All parameters zero (every Q-value zero).
    pub fn zeros(shape: NetworkShape) -> Result<Self, NetworkError> {
        shape
            .validate()
            .map_err(|e| NetworkError::Shape(e.to_string()))?;
        let (i, a, b, n) = (
            shape.inputs as usize,
            shape.h1 as usize,
            shape.h2 as usize,
            shape.actions as usize,
        );
        Ok(Self {
            shape,
            l1: Lstm::zeros(i, a),
            l2: Lstm::zeros(a, b),
            head_w: vec![0.0; n * b],
            head_b: vec![0.0; n],
        })
    }

    /// PyTorch's default initialisation, U(−1/√h, 1/√h) (U(−1/√fan_in, ·) for the head), from
    /// a seeded generator: the same seed gives the same network.
    pub fn random(shape: NetworkShape, seed: u64) -> Result<Self, NetworkError> {
        let mut net = Self::zeros(shape)?;
        let mut rng = protocol::rng::SplitMix64::new(seed, 0x5eed);
        let mut uniform = move |a: f32| rng.symmetric(a as f64) as f32;
        for l in [&mut net.l1, &mut net.l2] {
            let a = 1.0 / (l.hidden as f32).sqrt();
            for v in l
                .w_ih
                .iter_mut()
                .chain(l.w_hh.iter_mut())
                .chain(l.b_ih.iter_mut())
                .chain(l.b_hh.iter_mut())
            {
                *v = uniform(a);
            }
        }
        let a = 1.0 / (shape.h2 as f32).sqrt();
        for v in net.head_w.iter_mut().chain(net.head_b.iter_mut()) {
            *v = uniform(a);
        }
        Ok(net)
    }

    pub fn shape(&self) -> NetworkShape {
        self.shape
    }

    /// One step: advances `state` by the observation and writes Q(s, ·) into `q`
    /// (length `actions`).
    pub fn step(&self, state: &mut LstmState, x: &[f32; OBSERVATION_DIM], q: &mut [f32]) {
        // Scratch for the gates: on the stack for networks of the paper's size (zeroing 16 kB
        // for the largest allowed shape would cost more than the step itself).
        const SMALL: usize = 4 * 64;
        let need = 4 * self.l1.hidden.max(self.l2.hidden);
        let mut small = [0.0f32; SMALL];
        let mut large = Vec::new();
        let gates: &mut [f32] = if need <= SMALL {
            &mut small
        } else {
            large.resize(need, 0.0);
            &mut large
        };
        self.l1.step(
            x,
            &mut state.h1,
            &mut state.c1,
            &mut gates[..4 * self.l1.hidden],
        );
        self.l2.step(
            &state.h1,
            &mut state.h2,
            &mut state.c2,
            &mut gates[..4 * self.l2.hidden],
        );
        let b = self.shape.h2 as usize;
        for (a, qa) in q.iter_mut().enumerate().take(self.shape.actions as usize) {
            let w = &self.head_w[a * b..(a + 1) * b];
            *qa = self.head_b[a] + w.iter().zip(&state.h2).map(|(w, h)| w * h).sum::<f32>();
        }
    }

    /// The greedy action for this step (advances `state`); ties go to the lowest index.
    pub fn greedy(&self, state: &mut LstmState, x: &[f32; OBSERVATION_DIM]) -> usize {
        let mut q = [0.0f32; 64];
        let n = self.shape.actions as usize;
        self.step(state, x, &mut q[..n]);
        argmax(&q[..n])
    }

    /// All parameters in one vector, tensor after tensor in the order of the table above
    /// (lstm1 w_ih, w_hh, b_ih, b_hh; lstm2 likewise; head weight, bias), each row-major.
    pub fn to_flat(&self) -> Vec<f32> {
        self.named_tensors()
            .into_iter()
            .flat_map(|(_, _, d)| d.iter().copied())
            .collect()
    }

    /// The inverse of [`QNetwork::to_flat`]; the length must match the shape and every number
    /// be finite.
    pub fn from_flat(shape: NetworkShape, flat: &[f32]) -> Result<Self, NetworkError> {
        let mut net = Self::zeros(shape)?;
        let names: Vec<String> = net.named_tensors().into_iter().map(|(n, _, _)| n).collect();
        let total: usize = net.named_tensors().iter().map(|(_, _, d)| d.len()).sum();
        if flat.len() != total {
            return Err(NetworkError::Shape(format!(
                "{} parameters given, the shape has {total}",
                flat.len()
            )));
        }
        if !flat.iter().all(|v| v.is_finite()) {
            return Err(NetworkError::Shape("a parameter is not finite".into()));
        }
        let mut at = 0;
        for name in names {
            let slot = net
                .slot_mut(&name)
                .ok_or_else(|| NetworkError::Shape(format!("no tensor {name}")))?;
            let n = slot.len();
            slot.copy_from_slice(&flat[at..at + n]);
            at += n;
        }
        Ok(net)
    }

    /// Every parameter tensor in flat order: its PyTorch name, shape and values.
    pub fn named_tensors(&self) -> Vec<(String, Vec<usize>, &[f32])> {
        let mut out = Vec::new();
        for (name, l) in [("lstm1", &self.l1), ("lstm2", &self.l2)] {
            let (n, m) = (l.hidden, l.inputs);
            out.push((format!("{name}.weight_ih_l0"), vec![4 * n, m], &l.w_ih[..]));
            out.push((format!("{name}.weight_hh_l0"), vec![4 * n, n], &l.w_hh[..]));
            out.push((format!("{name}.bias_ih_l0"), vec![4 * n], &l.b_ih[..]));
            out.push((format!("{name}.bias_hh_l0"), vec![4 * n], &l.b_hh[..]));
        }
        let (a, b) = (self.shape.actions as usize, self.shape.h2 as usize);
        out.push(("head.weight".into(), vec![a, b], &self.head_w[..]));
        out.push(("head.bias".into(), vec![a], &self.head_b[..]));
        out
    }

    /// The checkpoint: safetensors, f32 little-endian, PyTorch names, no metadata.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, NetworkError> {
        self.to_safetensors_with(None)
    }

    /// The checkpoint with what the skill's file says of itself in `__metadata__`
    /// ([`SkillMetadata`]); the tensors are the same bytes as [`Self::to_safetensors`]'.
    pub fn to_safetensors_with(
        &self,
        metadata: Option<&SkillMetadata>,
    ) -> Result<Vec<u8>, NetworkError> {
        let tensors = self.named_tensors();
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
            .into_iter()
            .map(|(n, s, d)| (n, s, d.iter().flat_map(|v| v.to_le_bytes()).collect()))
            .collect();
        let views = bytes
            .iter()
            .map(|(n, s, d)| {
                TensorView::new(Dtype::F32, s.clone(), d)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| NetworkError::Format(e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        safetensors::tensor::serialize(views, metadata.map(SkillMetadata::to_map))
            .map_err(|e| NetworkError::Format(e.to_string()))
    }

    /// Loads a checkpoint for `shape` from untrusted bytes: every tensor present, f32, of the
    /// shape's size, and finite.
    pub fn from_safetensors(shape: NetworkShape, bytes: &[u8]) -> Result<Self, NetworkError> {
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| NetworkError::Format(e.to_string()))?;
        let mut net = Self::zeros(shape)?;
        let wanted: Vec<(String, Vec<usize>)> = net
            .named_tensors()
            .into_iter()
            .map(|(n, s, _)| (n, s))
            .collect();
        for (name, dims) in wanted {
            let view = st.tensor(&name).map_err(|e| NetworkError::Tensor {
                name: name.clone(),
                why: e.to_string(),
            })?;
            let bad = |why: String| NetworkError::Tensor {
                name: name.clone(),
                why,
            };
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!("dtype {:?}, expected F32", view.dtype())));
            }
            if view.shape() != dims.as_slice() {
                return Err(bad(format!("shape {:?}, expected {dims:?}", view.shape())));
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if !values.iter().all(|v| v.is_finite()) {
                return Err(bad("holds a non-finite number".into()));
            }
            let slot = net
                .slot_mut(&name)
                .ok_or_else(|| bad("unknown tensor".into()))?;
            if slot.len() != values.len() {
                return Err(bad(format!(
                    "{} values, expected {}",
                    values.len(),
                    slot.len()
                )));
            }
            slot.copy_from_slice(&values);
        }
        Ok(net)
    }

    /// What a checkpoint says of itself: `None` for a file written before skill files carried
    /// metadata; an error for bytes that are not safetensors or metadata that is not a skill's.
    pub fn read_metadata(bytes: &[u8]) -> Result<Option<SkillMetadata>, NetworkError> {
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| NetworkError::Format(e.to_string()))?;
        Ok(SkillMetadata::from_map(header.metadata().as_ref())?)
    }

    fn slot_mut(&mut self, name: &str) -> Option<&mut Vec<f32>> {
        let (layer, rest) = match name.split_once('.') {
            Some(("lstm1", r)) => (Some(&mut self.l1), r),
            Some(("lstm2", r)) => (Some(&mut self.l2), r),
            Some(("head", r)) => (None, r),
            _ => return None,
        };
        match (layer, rest) {
            (Some(l), "weight_ih_l0") => Some(&mut l.w_ih),
            (Some(l), "weight_hh_l0") => Some(&mut l.w_hh),
            (Some(l), "bias_ih_l0") => Some(&mut l.b_ih),
            (Some(l), "bias_hh_l0") => Some(&mut l.b_hh),
            (None, "weight") => Some(&mut self.head_w),
            (None, "bias") => Some(&mut self.head_b),
            _ => None,
        }
    }
}
