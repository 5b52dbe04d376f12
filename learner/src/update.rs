//! The learning step of Algorithm 2 on a minibatch of sequences: Q-learning (the paper's
//! eqs. 8–12, Watkins 1989) with a target network (Mnih et al. 2015), double-DQN action
//! selection (van Hasselt et al. 2016), optional n-step returns, the Huber loss, gradient
//! clipping by global norm and Adam (Kingma & Ba 2015).
//!
//! Two backends compute the same update ([`Backend`]): `fused`, the CPU kernels of
//! [`fused_lstm`](crate::fused_lstm) with the Huber loss's gradient written out, and `candle`,
//! candle-nn's stock layers and candle's autograd on any device the build enables
//! ([`candle_backend`](crate::candle_backend)). Both split the minibatch into shards, each shard's loss and
//! gradient computed on its own (the sequences are independent), on as many threads as the
//! configuration gives, and add the shards' gradients in shard order. The fused backend's
//! shards are [`SHARD_SEQUENCES`] sequences whatever the threads, so its update does not depend
//! on their number, bit for bit; the candle backend makes one shard per thread (its cost is
//! mostly per op), so its update depends on it only by rounding.

use std::sync::OnceLock;

use candle_core::{DType, Device, Tensor, Var};
use protocol::wire::{NetworkShape, OBSERVATION_DIM};

use crate::candle_backend::{self, ComputeDevice};
use crate::fused_lstm::{Buffers, Layout, Trace, time_major};
use crate::replay::Sequence;
use crate::td::{BatchQ, huber, trained_steps};

/// An update that could not be computed (a fault of this crate or of the device: the inputs
/// are checked before they reach the pool).
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    #[error("update: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("update: a worker thread could not start or panicked")]
    Worker,
}

/// Which code computes an update; a preset spells it "fused" or "candle".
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
pub enum Backend {
    /// The fused CPU kernels of `fused_lstm` (forward and backpropagation through time over a
    /// whole shard in a few matrix products) and Adam on the flat vector: the fastest at the
    /// paper's size.
    #[default]
    Fused,
    /// candle-nn's LSTM and Linear layers, candle's autograd, Adam as a candle graph, on the
    /// configured device.
    Candle,
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Backend::Fused => "fused",
            Backend::Candle => "candle",
        })
    }
}

/// Sequences per shard of a minibatch on the CPU: small enough that a shard's activations
/// over a 300-step episode stay in a core's cache, and that 64 sequences make 8 shards for the
/// threads to share. On a CUDA device the whole minibatch is one shard.
pub const SHARD_SEQUENCES: usize = 8;

/// Most threads an update may be given.
pub const MAX_THREADS: usize = 256;

/// The cores this process may use (`std::thread::available_parallelism`, which honours CPU
/// affinity and cgroup quotas), read once.
pub fn machine_threads() -> usize {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Every knob of the update, with its default. The paper leaves γ, the optimiser, the
/// learning rate and the target network open (docs/PAPER.md, "Left open").
#[derive(Clone, Debug, PartialEq)]
pub struct UpdateConfig {
    /// Discount γ of eq. (4).
    pub gamma: f32,
    /// Adam's step size.
    pub learning_rate: f32,
    pub adam_beta1: f32,
    pub adam_beta2: f32,
    pub adam_epsilon: f32,
    /// Updates between copies of the online weights into the target network.
    pub target_period: u64,
    /// Pick the bootstrap action with the online network, value it with the target one.
    pub double_dqn: bool,
    /// Steps of the return before bootstrapping (1: the paper's one-step Q-learning).
    pub n_step: usize,
    /// Huber loss threshold κ (quadratic inside, linear outside).
    pub huber_kappa: f32,
    /// Global gradient norm above which the gradient is scaled down.
    pub max_grad_norm: f32,
    /// Advantage learning's α (Baird 1999; Bellemare et al. 2016, "Increasing the action
    /// gap"): the target becomes y − α·(max_b Q̂(s, b) − Q̂(s, a)) with Q̂ the target network,
    /// which widens the gap between the greedy action and the others. 0: plain Q-learning.
    pub advantage_alpha: f32,
    /// Polyak averaging of the acting weights (Polyak & Juditsky 1992): after each update
    /// θ̄ ← τ·θ̄ + (1 − τ)·θ, and the actors (and the stage's saved skill) act on θ̄ rather
    /// than on the last update's θ; training is unchanged. 0: act on θ.
    pub weight_averaging: f32,
    /// Adam's step size at update `lr_decay_updates`, reached by linear decay from
    /// `learning_rate` and kept after (a step-size schedule, meant to steady the greedy policy
    /// late in a stage; on the search it did not lift the tilted case, RESULTS.md R-2).
    /// `None`: constant.
    pub learning_rate_final: Option<f32>,
    /// Updates over which the step size decays (see `learning_rate_final`).
    pub lr_decay_updates: u64,
    /// Which code computes the update.
    pub backend: Backend,
    /// Where the `candle` backend computes (the `fused` one is CPU only).
    pub device: ComputeDevice,
    /// Threads an update runs on; 0: every core the machine offers ([`machine_threads`]).
    /// The fused backend's update is the same, bit for bit, whatever the number; the candle
    /// backend's differs by rounding.
    pub threads: usize,
}

impl Default for UpdateConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            learning_rate: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_epsilon: 1e-8,
            target_period: 100,
            double_dqn: true,
            n_step: 1,
            huber_kappa: 1.0,
            max_grad_norm: 10.0,
            advantage_alpha: 0.0,
            weight_averaging: 0.0,
            learning_rate_final: None,
            lr_decay_updates: 0,
            backend: Backend::Fused,
            device: ComputeDevice::Cpu,
            threads: 0,
        }
    }
}

impl UpdateConfig {
    /// Adam's step size for the update after `updates` updates: `learning_rate`, decayed
    /// linearly to `learning_rate_final` over `lr_decay_updates` when one is set.
    pub fn step_size(&self, updates: u64) -> f32 {
        match self.learning_rate_final {
            Some(end) if self.lr_decay_updates > 0 => {
                let f = (updates as f64 / self.lr_decay_updates as f64).min(1.0) as f32;
                self.learning_rate + (end - self.learning_rate) * f
            }
            _ => self.learning_rate,
        }
    }

    /// Refuses values no update can use.
    pub fn validate(&self) -> Result<(), String> {
        let unit = |name: &str, v: f32| {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} {v}: must lie in [0, 1]"))
            }
        };
        unit("gamma", self.gamma)?;
        if !(self.advantage_alpha.is_finite() && (0.0..1.0).contains(&self.advantage_alpha)) {
            return Err(format!(
                "advantage_alpha {}: must lie in [0, 1)",
                self.advantage_alpha
            ));
        }
        if !(self.weight_averaging.is_finite() && (0.0..1.0).contains(&self.weight_averaging)) {
            return Err(format!(
                "weight_averaging {}: must lie in [0, 1)",
                self.weight_averaging
            ));
        }
        unit("adam_beta1", self.adam_beta1)?;
        unit("adam_beta2", self.adam_beta2)?;
        let positive = |name: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} {v}: must be a finite number > 0"))
            }
        };
        positive("learning_rate", self.learning_rate)?;
        if let Some(f) = self.learning_rate_final {
            positive("learning_rate_final", f)?;
            if self.lr_decay_updates == 0 {
                return Err(format!(
                    "learning_rate_final {f}: needs lr_decay_updates > 0 (the updates to decay over)"
                ));
            }
        }
        positive("adam_epsilon", self.adam_epsilon)?;
        positive("huber_kappa", self.huber_kappa)?;
        positive("max_grad_norm", self.max_grad_norm)?;
        if self.n_step == 0 || self.n_step > 1000 {
            return Err(format!("n_step {}: must be 1 to 1000", self.n_step));
        }
        if self.target_period == 0 {
            return Err("target_period 0: must be at least 1".into());
        }
        if self.threads > MAX_THREADS {
            return Err(format!(
                "threads {}: must be 0 (every core) to {MAX_THREADS}",
                self.threads
            ));
        }
        if self.backend == Backend::Fused && self.device != ComputeDevice::Cpu {
            return Err(format!(
                "device {}: the fused backend runs on the CPU; choose backend \"candle\" for it",
                self.device
            ));
        }
        if !self.device.available_in_build() {
            return Err(format!(
                "device {}: this build has no CUDA (build tenon with `--features cuda`)",
                self.device
            ));
        }
        Ok(())
    }

    /// The threads an update runs on: `threads`, or every core when 0.
    pub fn resolved_threads(&self) -> usize {
        if self.threads == 0 {
            machine_threads()
        } else {
            self.threads
        }
    }

    /// Sequences per shard of a minibatch of `batch`: [`SHARD_SEQUENCES`] for the fused
    /// backend, so that its updates do not depend on the threads; one shard per thread for the
    /// candle backend on the CPU, whose cost is mostly per op; the whole minibatch on CUDA.
    pub fn shard_sequences(&self, batch: usize) -> usize {
        match (self.backend, self.device) {
            (_, ComputeDevice::Cuda) => batch.max(1),
            (Backend::Fused, ComputeDevice::Cpu) => SHARD_SEQUENCES,
            (Backend::Candle, ComputeDevice::Cpu) => batch.div_ceil(self.resolved_threads()).max(1),
        }
    }
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateStats {
    pub loss: f32,
    /// Mean Q(s, a) of the trained steps.
    pub mean_q: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
    /// Steps that carried a loss.
    pub trained_steps: usize,
}

/// The trained state of a [`QLearner`], as a checkpoint keeps it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearnerParts {
    pub params: Vec<f32>,
    pub target: Vec<f32>,
    /// The Polyak-averaged acting weights θ̄ (a copy of `params` while averaging is off).
    pub averaged: Vec<f32>,
    pub adam_m: Vec<f32>,
    pub adam_v: Vec<f32>,
    pub updates: u64,
}

/// The online and target networks and the optimiser's state.
#[derive(Clone, Debug, PartialEq)]
pub struct QLearner {
    pub config: UpdateConfig,
    layout: Layout,
    shape: NetworkShape,
    pub params: Vec<f32>,
    pub target: Vec<f32>,
    averaged: Vec<f32>,
    adam_m: Vec<f32>,
    adam_v: Vec<f32>,
    pub updates: u64,
    work: Workspace,
}

/// The passes' buffers, kept from update to update: state of no kind (a clone starts with
/// none, and two learners compare equal whatever their buffers hold).
#[derive(Default)]
struct Workspace {
    /// The summed gradient (fused backend).
    grad: Vec<f32>,
    /// TD errors δ = Q − y of the last batch: [sequence][step], 0 where no loss was taken.
    td: Vec<Vec<f32>>,
    shards: Vec<ShardOut>,
    /// One per thread.
    scratch: Vec<Scratch>,
    /// The `candle` backend's device, opened at its first update.
    device: Option<Device>,
}

/// What one shard's loss and gradient came to.
#[derive(Default)]
struct ShardOut {
    /// ∂L/∂θ of the shard's part of the loss (fused backend).
    grad: Vec<f32>,
    /// The same as a flat tensor on the device (candle backend).
    grad_tensor: Option<Tensor>,
    /// Σ w·huber(δ) / N over the shard's trained steps (N: the whole batch's).
    loss: f64,
    sum_q: f64,
    count: usize,
}

/// A thread's buffers for the fused passes.
#[derive(Default)]
struct Scratch {
    online: Trace,
    target: Trace,
    back: Buffers,
    states: Vec<Vec<f32>>,
    dq: Vec<f32>,
}

impl Clone for Workspace {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl PartialEq for Workspace {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Workspace")
    }
}

impl Workspace {
    /// Sizes the TD errors to the batch, zeroed.
    fn reset(&mut self, batch: &[Sequence]) {
        self.td.resize_with(batch.len(), Vec::new);
        for (d, s) in self.td.iter_mut().zip(batch) {
            d.clear();
            d.resize(s.actions.len(), 0.0);
        }
    }
}

impl UpdateStats {
    const NOTHING: Self = Self {
        loss: 0.0,
        mean_q: 0.0,
        grad_norm: 0.0,
        trained_steps: 0,
    };
}

/// A shard's inputs, time-major [T + 1][B][inputs]: s_0 … s_{T−1} of each sequence, padded to
/// the longest, and s_T (the last step's next state), so that Q at input t+1 is the bootstrap
/// value of step t from the LSTM state the sequence itself built.
fn shard_inputs(batch: &[Sequence], t_len: usize) -> Vec<f32> {
    let zero = [0.0; OBSERVATION_DIM];
    let inputs: Vec<Vec<[f32; OBSERVATION_DIM]>> = batch
        .iter()
        .map(|s| {
            let mut v = s.observations.clone();
            v.resize(t_len, zero);
            v.push(s.next_observations.last().copied().unwrap_or(zero));
            v
        })
        .collect();
    time_major(&inputs, t_len + 1)
}

/// A shard's longest sequence and its number of sequences.
fn job_dims(seqs: &[Sequence]) -> (usize, usize) {
    let t_len = seqs.iter().map(|q| q.actions.len()).max().unwrap_or(0);
    (t_len, seqs.len())
}

/// One shard's part of the loss L = Σ w·huber(Q(s_t, a_t) − y_t) / N over the batch's N
/// trained steps, and its gradient ∂L/∂θ, by the fused kernels: the forward passes of both
/// networks, the TD targets, ∂L/∂Q(s_t, a_t) = w·clamp(δ, −κ, κ) / N (zero elsewhere), and
/// backpropagation through time. The targets y are constants: no gradient flows into the
/// target network or through the bootstrap.
fn fused_shard(cx: ShardContext, job: &mut ShardJob, s: &mut Scratch) {
    let (layout, c, n, params, target) = (cx.layout, cx.config, cx.n, cx.params, cx.target);
    let (seqs, td, out) = (job.seqs, &mut *job.td, &mut *job.out);
    let (t_len, b_len) = job_dims(seqs);
    let x = shard_inputs(seqs, t_len);
    s.states.clear();
    s.states
        .extend(seqs.iter().map(|q| q.initial_state.clone()));
    let dims = (t_len + 1, b_len);
    layout.forward_into(params, &x, dims, &s.states, &mut s.online);
    layout.forward_into(target, &x, dims, &s.states, &mut s.target);
    let q = BatchQ {
        online: &s.online.q,
        target: &s.target.q,
        b_len,
        a_len: layout.actions,
    };
    let trained = trained_steps(c, seqs, &q, td);
    s.dq.clear();
    s.dq.resize(s.online.q.len(), 0.0);
    let kappa = c.huber_kappa;
    let mut loss = 0.0f64;
    for ((&i, &y), &w) in trained
        .index
        .iter()
        .zip(&trained.targets)
        .zip(&trained.weights)
    {
        let delta = s.online.q[i as usize] - y;
        loss += (w * huber(delta, kappa)) as f64;
        s.dq[i as usize] = w * delta.clamp(-kappa, kappa) / n;
    }
    out.loss = loss / n as f64;
    out.sum_q = trained.sum_q;
    out.count = trained.index.len();
    if out.count == 0 {
        out.grad.clear();
        out.grad.resize(layout.total, 0.0);
        return;
    }
    layout.backward_into(params, &s.online, &s.dq, &mut out.grad, &mut s.back);
}

/// The same as [`fused_shard`] as a candle graph on `dev`: the stock network
/// ([`candle_backend::q_values`]) over the online weights as `Var`s and the target weights, the TD
/// targets from their Q-values, the Huber loss over the gathered Q(s_t, a_t), and candle's
/// autograd; the gradient stays on the device, flat.
fn candle_shard(cx: ShardContext, job: &mut ShardJob, dev: &Device) -> Result<(), UpdateError> {
    let (layout, c, n, params, target) = (cx.layout, cx.config, cx.n, cx.params, cx.target);
    let (seqs, td, out) = (job.seqs, &mut *job.td, &mut *job.out);
    let (t_len, b_len) = job_dims(seqs);
    let x = Tensor::from_vec(
        shard_inputs(seqs, t_len),
        (t_len + 1, b_len, layout.inputs),
        dev,
    )?
    .transpose(0, 1)?
    .contiguous()?;
    let sl = layout.state_len();
    let mut states = vec![0.0f32; b_len * sl];
    for (dst, q) in states.chunks_exact_mut(sl).zip(seqs) {
        if q.initial_state.len() == sl {
            dst.copy_from_slice(&q.initial_state);
        }
    }
    let s0 = Tensor::from_vec(states, (b_len, sl), dev)?;
    let vars = candle_backend::tensors(layout, params, dev)?
        .into_iter()
        .map(|(name, t)| Ok((name, Var::from_tensor(&t)?)))
        .collect::<Result<Vec<_>, candle_core::Error>>()?;
    let named: Vec<(String, Tensor)> = vars
        .iter()
        .map(|(name, v)| (name.clone(), v.as_tensor().clone()))
        .collect();
    let q_online = candle_backend::q_values(layout, &named, &x, &s0)?;
    let q_target = candle_backend::q_values(
        layout,
        &candle_backend::tensors(layout, target, dev)?,
        &x,
        &s0,
    )?;
    let online = q_online.flatten_all()?.to_vec1::<f32>()?;
    let targets = q_target.flatten_all()?.to_vec1::<f32>()?;
    let q = BatchQ {
        online: &online,
        target: &targets,
        b_len,
        a_len: layout.actions,
    };
    let trained = trained_steps(c, seqs, &q, td);
    let count = trained.index.len();
    out.sum_q = trained.sum_q;
    out.count = count;
    if count == 0 {
        out.loss = 0.0;
        out.grad_tensor = Some(Tensor::zeros(layout.total, DType::F32, dev)?);
        return Ok(());
    }
    let kappa = c.huber_kappa as f64;
    let index = Tensor::from_vec(trained.index, count, dev)?;
    let y = Tensor::from_vec(trained.targets, count, dev)?;
    let w = Tensor::from_vec(trained.weights, count, dev)?;
    let delta = (q_online.flatten_all()?.index_select(&index, 0)? - y)?;
    let abs = delta.abs()?;
    let quad = abs.minimum(kappa)?;
    let huber = ((quad.sqr()? * 0.5)? + ((abs - &quad)? * kappa)?)?;
    let loss = ((huber * w)?.sum_all()? / n as f64)?;
    let grads = loss.backward()?;
    let parts = vars
        .iter()
        .map(|(_, v)| match grads.get(v.as_tensor()) {
            Some(g) => g.flatten_all(),
            None => Tensor::zeros(v.elem_count(), DType::F32, dev),
        })
        .collect::<Result<Vec<_>, _>>()?;
    out.grad_tensor = Some(Tensor::cat(&parts, 0)?);
    out.loss = loss.to_scalar::<f32>()? as f64;
    Ok(())
}

/// What every shard of one update shares: the network, the knobs, the online and target
/// weights, and N, the trained steps of the whole batch.
#[derive(Clone, Copy)]
struct ShardContext<'a> {
    layout: &'a Layout,
    config: &'a UpdateConfig,
    params: &'a [f32],
    target: &'a [f32],
    n: f32,
}

/// One shard's work: its sequences, their rows of TD errors and what it comes to.
struct ShardJob<'a> {
    seqs: &'a [Sequence],
    td: &'a mut [Vec<f32>],
    out: &'a mut ShardOut,
}

/// Stack of the candle backend's worker threads: candle's backward walks the graph
/// recursively, and a 300-step episode through two LSTM layers is thousands of ops deep
/// (docs/STACK.md). Address space only: the pages a thread never touches cost nothing.
const CANDLE_STACK_BYTES: usize = 256 << 20;

/// Runs `f` on every job, the jobs split in contiguous groups over `scratch.len()` threads,
/// each with its own scratch buffers: the first group on the calling thread, or, with
/// `stack`, every group on a thread of that stack size.
fn run_sharded<F>(
    jobs: &mut [ShardJob],
    scratch: &mut [Scratch],
    stack: Option<usize>,
    f: F,
) -> Result<(), UpdateError>
where
    F: Fn(&mut ShardJob, &mut Scratch) -> Result<(), UpdateError> + Sync,
{
    let threads = scratch.len().clamp(1, jobs.len().max(1));
    let per = jobs.len().div_ceil(threads).max(1);
    let mut groups = jobs.chunks_mut(per).zip(scratch.iter_mut());
    let here = if stack.is_none() { groups.next() } else { None };
    let f = &f;
    std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for (group, sc) in groups {
            let builder = std::thread::Builder::new().stack_size(stack.unwrap_or(2 << 20));
            let work = move || group.iter_mut().try_for_each(|j| f(j, sc));
            handles.push(
                builder
                    .spawn_scoped(scope, work)
                    .map_err(|_| UpdateError::Worker)?,
            );
        }
        let mut result = match here {
            Some((group, sc)) => group.iter_mut().try_for_each(|j| f(j, sc)),
            None => Ok(()),
        };
        for h in handles {
            let r = h.join().unwrap_or(Err(UpdateError::Worker));
            if result.is_ok() {
                result = r;
            }
        }
        result
    })
}

impl QLearner {
    /// Starts from `params` (flat, `skills::network` order), the target a copy of them.
    pub fn new(shape: NetworkShape, params: Vec<f32>, config: UpdateConfig) -> Option<Self> {
        let layout = Layout::new(&shape);
        if params.len() != layout.total || !params.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(Self {
            config,
            layout,
            shape,
            target: params.clone(),
            averaged: params.clone(),
            adam_m: vec![0.0; params.len()],
            adam_v: vec![0.0; params.len()],
            params,
            updates: 0,
            work: Workspace::default(),
        })
    }

    /// Adam's first and second moments, in parameter order.
    pub fn optimizer_state(&self) -> (&[f32], &[f32]) {
        (&self.adam_m, &self.adam_v)
    }

    /// A learner exactly as checkpointed: online and target weights, Adam's moments, the
    /// update count. `None` when a vector does not fit the shape or holds a non-finite value.
    pub fn from_parts(
        shape: NetworkShape,
        config: UpdateConfig,
        parts: LearnerParts,
    ) -> Option<Self> {
        let layout = Layout::new(&shape);
        let fits = |v: &[f32]| v.len() == layout.total && v.iter().all(|x| x.is_finite());
        if !(fits(&parts.params)
            && fits(&parts.target)
            && fits(&parts.averaged)
            && fits(&parts.adam_m)
            && fits(&parts.adam_v))
        {
            return None;
        }
        Some(Self {
            config,
            layout,
            shape,
            params: parts.params,
            target: parts.target,
            averaged: parts.averaged,
            adam_m: parts.adam_m,
            adam_v: parts.adam_v,
            updates: parts.updates,
            work: Workspace::default(),
        })
    }

    /// Everything [`from_parts`](Self::from_parts) needs.
    pub fn to_parts(&self) -> LearnerParts {
        LearnerParts {
            params: self.params.clone(),
            target: self.target.clone(),
            averaged: self.averaged.clone(),
            adam_m: self.adam_m.clone(),
            adam_v: self.adam_v.clone(),
            updates: self.updates,
        }
    }

    /// The weights to act on: θ̄ with `weight_averaging`, else the online weights θ.
    pub fn acting_params(&self) -> &[f32] {
        if self.config.weight_averaging > 0.0 {
            &self.averaged
        } else {
            &self.params
        }
    }

    pub fn shape(&self) -> NetworkShape {
        self.shape
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The threads an update runs on.
    pub fn threads(&self) -> usize {
        self.config.resolved_threads()
    }

    /// The loss of a batch; its gradient with respect to the online parameters is left in
    /// the shards of the workspace, one part per shard, summed by [`update`](Self::update).
    ///
    /// L = Σ w·huber(Q(s_t, a_t) − y_t) / N over the N trained steps of the batch; each shard
    /// computes its own sequences' part ([`fused_shard`], [`candle_shard`]).
    fn loss_and_gradient(&mut self, batch: &[Sequence]) -> Result<UpdateStats, UpdateError> {
        self.work.reset(batch);
        let n = batch
            .iter()
            .map(|s| s.loss_mask.iter().filter(|&&m| m != 0.0).count())
            .sum::<usize>();
        if n == 0 {
            return Ok(UpdateStats::NOTHING);
        }
        let shard = self.config.shard_sequences(batch.len());
        let shards = batch.len().div_ceil(shard);
        let threads = self.config.resolved_threads().min(shards);
        let Workspace {
            td,
            shards: outs,
            scratch,
            device,
            ..
        } = &mut self.work;
        // Exactly this batch's shards: the step adds them all.
        outs.resize_with(shards, ShardOut::default);
        outs.truncate(shards);
        scratch.resize_with(threads, Scratch::default);
        let mut jobs: Vec<ShardJob> = batch
            .chunks(shard)
            .zip(td.chunks_mut(shard))
            .zip(outs.iter_mut())
            .map(|((seqs, td), out)| ShardJob { seqs, td, out })
            .collect();
        let c = &self.config;
        let cx = ShardContext {
            layout: &self.layout,
            config: c,
            params: &self.params,
            target: &self.target,
            n: n as f32,
        };
        match c.backend {
            Backend::Fused => run_sharded(&mut jobs, &mut scratch[..threads], None, |j, sc| {
                fused_shard(cx, j, sc);
                Ok(())
            })?,
            Backend::Candle => {
                let dev = match device {
                    Some(d) => d,
                    None => device.insert(c.device.open()?),
                };
                let dev = &*dev;
                let stack = Some(CANDLE_STACK_BYTES);
                run_sharded(&mut jobs, &mut scratch[..threads], stack, |j, _| {
                    candle_shard(cx, j, dev)
                })?
            }
        }
        let (mut loss, mut sum_q, mut count) = (0.0f64, 0.0f64, 0usize);
        for o in &self.work.shards {
            loss += o.loss;
            sum_q += o.sum_q;
            count += o.count;
        }
        Ok(UpdateStats {
            loss: loss as f32,
            mean_q: (sum_q / count.max(1) as f64) as f32,
            grad_norm: 0.0,
            trained_steps: count,
        })
    }

    /// The TD errors δ = Q − y of the last update's batch, per sequence and step (0 where no
    /// loss was taken): what prioritised replay sets its priorities from.
    pub fn last_td_errors(&self) -> &[Vec<f32>] {
        &self.work.td
    }

    /// One update: loss, gradient, clipping, Adam, and the target network's period.
    pub fn update(&mut self, batch: &[Sequence]) -> Result<UpdateStats, UpdateError> {
        let mut stats = self.loss_and_gradient(batch)?;
        if stats.trained_steps == 0 {
            return Ok(stats);
        }
        let step = self.config.step_size(self.updates);
        let t = (self.updates + 1).min(i32::MAX as u64) as i32;
        let applied = match self.config.backend {
            Backend::Fused => self.fused_step(step, t, &mut stats),
            Backend::Candle => self.candle_step(step, t, &mut stats)?,
        };
        if !applied {
            return Ok(stats);
        }
        self.updates += 1;
        let c = &self.config;
        let tau = c.weight_averaging;
        if tau > 0.0 {
            for (a, p) in self.averaged.iter_mut().zip(&self.params) {
                *a = tau * *a + (1.0 - tau) * p;
            }
        } else {
            self.averaged.copy_from_slice(&self.params);
        }
        if self.updates.is_multiple_of(c.target_period.max(1)) {
            self.target.copy_from_slice(&self.params);
        }
        Ok(stats)
    }

    /// The fused backend's step: the shards' gradients added in shard order, clipped to
    /// `max_grad_norm` by global norm, and Adam on the flat vector (Kingma & Ba 2015,
    /// Algorithm 1, as PyTorch and candle-nn write it: m̂ = m/(1 − β₁ᵗ), v̂ = v/(1 − β₂ᵗ),
    /// θ ← θ − α·m̂/(√v̂ + ε)). False (nothing changed) when the gradient is not finite.
    fn fused_step(&mut self, step: f32, t: i32, stats: &mut UpdateStats) -> bool {
        let grad = &mut self.work.grad;
        grad.clear();
        grad.resize(self.layout.total, 0.0);
        for o in &self.work.shards {
            grad.iter_mut().zip(&o.grad).for_each(|(g, v)| *g += v);
        }
        stats.grad_norm = grad.iter().map(|g| (g * g) as f64).sum::<f64>().sqrt() as f32;
        if !stats.grad_norm.is_finite() {
            return false;
        }
        let c = &self.config;
        if stats.grad_norm > c.max_grad_norm {
            let s = c.max_grad_norm / stats.grad_norm;
            grad.iter_mut().for_each(|g| *g *= s);
        }
        let (b1, b2) = (c.adam_beta1 as f64, c.adam_beta2 as f64);
        let scale_m = (1.0 / (1.0 - b1.powi(t))) as f32;
        let scale_v = (1.0 / (1.0 - b2.powi(t))) as f32;
        let (b1, b2) = (b1 as f32, b2 as f32);
        let moments = self.adam_m.iter_mut().zip(self.adam_v.iter_mut());
        for ((p, g), (m, v)) in self.params.iter_mut().zip(grad.iter()).zip(moments) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step * (*m * scale_m) / ((*v * scale_v).sqrt() + c.adam_epsilon);
        }
        true
    }

    /// The candle backend's step, a graph on the device: the shards' gradients added in shard
    /// order, clipped by global norm, and candle-nn's Adam step ([`candle_backend::adam_step`]); the
    /// weights and moments come back to the flat vectors a checkpoint keeps.
    fn candle_step(
        &mut self,
        step: f32,
        t: i32,
        stats: &mut UpdateStats,
    ) -> Result<bool, UpdateError> {
        let Some(dev) = self.work.device.clone() else {
            return Err(candle_core::Error::Msg("candle step without its device".into()).into());
        };
        let mut sum: Option<Tensor> = None;
        for o in &self.work.shards {
            if let Some(g) = &o.grad_tensor {
                sum = Some(match sum {
                    None => g.clone(),
                    Some(s) => (s + g)?,
                });
            }
        }
        let Some(mut g) = sum else {
            return Ok(false);
        };
        let norm = g.sqr()?.sum_all()?.sqrt()?.to_scalar::<f32>()?;
        stats.grad_norm = norm;
        if !norm.is_finite() {
            return Ok(false);
        }
        let c = &self.config;
        if norm > c.max_grad_norm {
            g = (g * (c.max_grad_norm / norm) as f64)?;
        }
        let total = self.layout.total;
        let flat = |v: &[f32]| Tensor::from_slice(v, total, &dev);
        let next = candle_backend::adam_step(
            &flat(&self.params)?,
            &flat(&self.adam_m)?,
            &flat(&self.adam_v)?,
            &g,
            t,
            step as f64,
            (
                c.adam_beta1 as f64,
                c.adam_beta2 as f64,
                c.adam_epsilon as f64,
            ),
        )?;
        self.params = next.params.to_vec1::<f32>()?;
        self.adam_m = next.m.to_vec1::<f32>()?;
        self.adam_v = next.v.to_vec1::<f32>()?;
        Ok(true)
    }
}
