//! The learning step of Algorithm 2 on a minibatch of sequences: Q-learning (the paper's
//! eqs. 8–12, Watkins 1989) with a target network (Mnih et al. 2015), double-DQN action
//! selection (van Hasselt et al. 2016), optional n-step returns, the Huber loss, gradient
//! clipping by global norm and Adam (Kingma & Ba 2015).

use candle_core::{Device, Tensor, Var};
use protocol::wire::{NetworkShape, OBSERVATION_DIM};

use crate::qnet::{SharedBuffers, input_tensors, q_values};
use crate::recurrent::{Layout, time_major};
use crate::replay::Sequence;
use skills::network::argmax;

/// An update that candle could not compute (a fault of this crate: its inputs are checked
/// before they reach the pool).
#[derive(Debug, thiserror::Error)]
#[error("update: {0}")]
pub struct UpdateError(#[from] candle_core::Error);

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
    /// late in a stage; on the search it did not lift the tilted case, docs/RESULTS.md).
    /// `None`: constant.
    pub learning_rate_final: Option<f32>,
    /// Updates over which the step size decays (see `learning_rate_final`).
    pub lr_decay_updates: u64,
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
        Ok(())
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
    online: SharedBuffers,
    target: SharedBuffers,
    grad: Vec<f32>,
    /// TD errors δ = Q − y of the last batch: [sequence][step], 0 where no loss was taken.
    td: Vec<Vec<f32>>,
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
    /// Zeroes the gradient and sizes the TD errors to the batch.
    fn reset(&mut self, params: usize, batch: &[Sequence]) {
        self.grad.clear();
        self.grad.resize(params, 0.0);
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

/// The batch as the op's inputs: s_0 … s_{T−1} of each sequence, padded to the longest, and
/// s_T (the last step's next state), so that Q at input t+1 is the bootstrap value of step t
/// from the LSTM state the sequence itself built; and the stored initial states.
fn batch_inputs(
    layout: &Layout,
    batch: &[Sequence],
    t_len: usize,
) -> Result<(Tensor, Tensor), UpdateError> {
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
    let states: Vec<&[f32]> = batch.iter().map(|s| &s.initial_state[..]).collect();
    Ok(input_tensors(
        layout,
        time_major(&inputs, t_len + 1),
        (t_len + 1, batch.len()),
        &states,
    )?)
}

/// The two networks' Q-values over a batch, time-major: [t][b][a] for the T + 1 inputs.
struct BatchQ<'a> {
    online: &'a [f32],
    target: &'a [f32],
    b_len: usize,
    a_len: usize,
}

impl BatchQ<'_> {
    fn at(&self, t: usize, b: usize) -> std::ops::Range<usize> {
        let i = (t * self.b_len + b) * self.a_len;
        i..i + self.a_len
    }

    /// Q(s_t, ·) of sequence b, online network.
    fn online(&self, t: usize, b: usize) -> &[f32] {
        &self.online[self.at(t, b)]
    }

    /// Q̂(s_t, ·) of sequence b, target network.
    fn target(&self, t: usize, b: usize) -> &[f32] {
        &self.target[self.at(t, b)]
    }
}

/// The n-step return of step t: G = Σ_{k<n} γ^k r_{t+k} (eq. 4 summed over n steps, n = 1
/// the paper's), stopped at the episode's end or the sequence's padding, where nothing is
/// bootstrapped; otherwise also the step j = t + n (or the sequence's end) whose value
/// completes it, and γ^(j − t).
fn n_step_return(c: &UpdateConfig, s: &Sequence, t: usize) -> (f32, Option<(usize, f32)>) {
    let len = s.actions.len();
    let (mut g, mut discount, mut j) = (0.0f32, 1.0f32, t);
    loop {
        g += discount * s.rewards[j];
        discount *= c.gamma;
        if s.dones[j] != 0.0 || s.valid[j] == 0.0 {
            return (g, None);
        }
        j += 1;
        if j == t + c.n_step.max(1) || j == len {
            return (g, Some((j, discount)));
        }
    }
}

/// The bootstrap value of s_j: max_a Q̂(s_j, a) with the target network (eq. 8, Mnih et al.
/// 2015), or with double DQN Q̂(s_j, argmax_a Q(s_j, a)), the action the online network picks
/// (van Hasselt et al. 2016).
fn bootstrap_value(c: &UpdateConfig, q: &BatchQ, j: usize, b: usize) -> f32 {
    let q_next = q.target(j, b);
    let a_star = if c.double_dqn {
        argmax(q.online(j, b))
    } else {
        argmax(q_next)
    };
    q_next[a_star]
}

/// The TD target of step t of sequence b (eqs. 8–10): y = G + γ^n·V(s_{t+n}) where the return
/// bootstraps, G where the episode ended; with advantage learning (Baird 1999; Bellemare et
/// al. 2016) less by α·(max_b Q̂(s_t, b) − Q̂(s_t, a_t)), for an action the target network
/// ranks below its best.
fn td_target(c: &UpdateConfig, s: &Sequence, t: usize, b: usize, q: &BatchQ) -> f32 {
    let (g, next) = n_step_return(c, s, t);
    let y = match next {
        Some((j, discount)) => g + discount * bootstrap_value(c, q, j, b),
        None => g,
    };
    if c.advantage_alpha > 0.0 {
        let qt = q.target(t, b);
        y - c.advantage_alpha * (qt[argmax(qt)] - qt[s.actions[t] as usize])
    } else {
        y
    }
}

/// The steps that carry a loss: where Q(s_t, a_t) sits in the online Q-values, its target and
/// its importance weight (1 when sampling is uniform), and the sum of their Q(s_t, a_t).
struct Trained {
    index: Vec<u32>,
    targets: Vec<f32>,
    weights: Vec<f32>,
    sum_q: f64,
}

/// Every step with a loss, its TD error δ = Q(s_t, a_t) − y_t written into `td`.
fn trained_steps(c: &UpdateConfig, batch: &[Sequence], q: &BatchQ, td: &mut [Vec<f32>]) -> Trained {
    let mut out = Trained {
        index: Vec::new(),
        targets: Vec::new(),
        weights: Vec::new(),
        sum_q: 0.0,
    };
    for (b, s) in batch.iter().enumerate() {
        for t in (0..s.actions.len()).filter(|&t| s.loss_mask[t] != 0.0) {
            let y = td_target(c, s, t, b, q);
            let i = q.at(t, b).start + s.actions[t] as usize;
            td[b][t] = q.online[i] - y;
            out.sum_q += q.online[i] as f64;
            out.index.push(i as u32);
            out.targets.push(y);
            out.weights.push(s.weight);
        }
    }
    out
}

/// L = Σ w·huber(Q(s_t, a_t) − y_t) / N and its gradient ∂L/∂θ (into `grad`) by candle's
/// autograd. Huber: ½δ² for |δ| ≤ κ, κ(|δ| − ½κ) beyond, as ½q² + κ(|δ| − q) with
/// q = min(|δ|, κ); its derivative is clamp(δ, −κ, κ).
fn huber_backward(
    q_online: &Tensor,
    theta: &Var,
    trained: Trained,
    kappa: f64,
    grad: &mut [f32],
) -> Result<UpdateStats, UpdateError> {
    let count = trained.index.len();
    let n = count as f64;
    let dev = Device::Cpu;
    let index = Tensor::from_vec(trained.index, count, &dev)?;
    let y = Tensor::from_vec(trained.targets, count, &dev)?;
    let w = Tensor::from_vec(trained.weights, count, &dev)?;
    let delta = (q_online.flatten_all()?.index_select(&index, 0)? - y)?;
    let abs = delta.abs()?;
    let quad = abs.minimum(kappa)?;
    let huber = ((quad.sqr()? * 0.5)? + ((abs - &quad)? * kappa)?)?;
    let loss = ((huber * w)?.sum_all()? / n)?;
    let grads = loss.backward()?;
    if let Some(g) = grads.get(theta.as_tensor()) {
        grad.copy_from_slice(&g.to_vec1::<f32>()?);
    }
    let grad_norm = grad.iter().map(|g| (g * g) as f64).sum::<f64>().sqrt() as f32;
    Ok(UpdateStats {
        loss: loss.to_scalar::<f32>()?,
        mean_q: (trained.sum_q / n) as f32,
        grad_norm,
        trained_steps: count,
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

    /// The loss of a batch; its gradient with respect to the online parameters is left in
    /// the workspace (`self.work.grad`).
    ///
    /// A candle graph: the network op gives Q for every step of every sequence; Q(s_t, a_t)
    /// is gathered and the loss L = Σ w·huber(Q(s_t, a_t) − y_t) / N over the N trained steps
    /// differentiated by candle's autograd. The targets y ([`td_target`]) are constants (no
    /// gradient flows into the target network or through the bootstrap).
    fn loss_and_gradient(&mut self, batch: &[Sequence]) -> Result<UpdateStats, UpdateError> {
        self.work.reset(self.layout.total, batch);
        let b_len = batch.len();
        let t_len = batch.iter().map(|s| s.actions.len()).max().unwrap_or(0);
        if b_len == 0 || t_len == 0 {
            return Ok(UpdateStats::NOTHING);
        }
        let layout = &self.layout;
        let (x, s0) = batch_inputs(layout, batch, t_len)?;
        let dev = Device::Cpu;
        let theta = Var::from_slice(&self.params, layout.total, &dev)?;
        let q_online = q_values(layout, &self.work.online, &x, theta.as_tensor(), &s0)?;
        let target = Tensor::from_slice(&self.target, layout.total, &dev)?;
        let q_target = q_values(layout, &self.work.target, &x, &target, &s0)?.detach();
        let online = q_online.flatten_all()?.to_vec1::<f32>()?;
        let targets = q_target.flatten_all()?.to_vec1::<f32>()?;
        let q = BatchQ {
            online: &online,
            target: &targets,
            b_len,
            a_len: layout.actions,
        };
        let trained = trained_steps(&self.config, batch, &q, &mut self.work.td);
        if trained.index.is_empty() {
            return Ok(UpdateStats::NOTHING);
        }
        let kappa = self.config.huber_kappa as f64;
        huber_backward(&q_online, &theta, trained, kappa, &mut self.work.grad)
    }

    /// The TD errors δ = Q − y of the last update's batch, per sequence and step (0 where no
    /// loss was taken): what prioritised replay sets its priorities from.
    pub fn last_td_errors(&self) -> &[Vec<f32>] {
        &self.work.td
    }

    /// One update: loss, gradient, clipping, Adam, and the target network's period.
    pub fn update(&mut self, batch: &[Sequence]) -> Result<UpdateStats, UpdateError> {
        let stats = self.loss_and_gradient(batch)?;
        let grad = &mut self.work.grad;
        if stats.trained_steps == 0 || !stats.grad_norm.is_finite() {
            return Ok(stats);
        }
        let c = &self.config;
        if stats.grad_norm > c.max_grad_norm {
            let s = c.max_grad_norm / stats.grad_norm;
            grad.iter_mut().for_each(|g| *g *= s);
        }
        let step = c.step_size(self.updates);
        self.updates += 1;
        let t = self.updates.min(i32::MAX as u64) as i32;
        let (b1, b2) = (c.adam_beta1, c.adam_beta2);
        let lr = step * (1.0 - b2.powi(t)).sqrt() / (1.0 - b1.powi(t));
        let moments = self.adam_m.iter_mut().zip(self.adam_v.iter_mut());
        for ((p, g), (m, v)) in self.params.iter_mut().zip(grad.iter()).zip(moments) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr * *m / (v.sqrt() + c.adam_epsilon);
        }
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
}
