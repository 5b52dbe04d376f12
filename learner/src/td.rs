//! The temporal-difference maths of the update, apart from the engine that computes Q and
//! gradients (`update`): the n-step return (eq. 4 summed over n steps), the bootstrap with a
//! target network and double DQN (eq. 8), the TD target with advantage learning (eqs. 8–10),
//! the TD error of each trained step, and Huber's loss (eq. 12's squared error, made robust).

use skills::network::argmax;

use crate::replay::Sequence;
use crate::update::UpdateConfig;

/// Huber's loss of δ: ½δ² for |δ| ≤ κ, κ(|δ| − ½κ) beyond, as ½q² + κ(|δ| − q) with
/// q = min(|δ|, κ). Its derivative is clamp(δ, −κ, κ).
pub(crate) fn huber(delta: f32, kappa: f32) -> f32 {
    let a = delta.abs();
    let q = a.min(kappa);
    0.5 * q * q + kappa * (a - q)
}

/// The two networks' Q-values over a batch, time-major: [t][b][a] for the T + 1 inputs.
pub(crate) struct BatchQ<'a> {
    pub online: &'a [f32],
    pub target: &'a [f32],
    pub b_len: usize,
    pub a_len: usize,
}

impl BatchQ<'_> {
    pub fn at(&self, t: usize, b: usize) -> std::ops::Range<usize> {
        let i = (t * self.b_len + b) * self.a_len;
        i..i + self.a_len
    }

    /// Q(s_t, ·) of sequence b, online network.
    pub fn online(&self, t: usize, b: usize) -> &[f32] {
        &self.online[self.at(t, b)]
    }

    /// Q̂(s_t, ·) of sequence b, target network.
    pub fn target(&self, t: usize, b: usize) -> &[f32] {
        &self.target[self.at(t, b)]
    }
}

/// The n-step return of step t: G = Σ_{k<n} γ^k r_{t+k} (eq. 4 summed over n steps, n = 1
/// the paper's), stopped at the episode's end or the sequence's padding, where nothing is
/// bootstrapped; otherwise also the step j = t + n (or the sequence's end) whose value
/// completes it, and γ^(j − t).
pub(crate) fn n_step_return(
    c: &UpdateConfig,
    s: &Sequence,
    t: usize,
) -> (f32, Option<(usize, f32)>) {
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
pub(crate) fn bootstrap_value(c: &UpdateConfig, q: &BatchQ, j: usize, b: usize) -> f32 {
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
pub(crate) fn td_target(c: &UpdateConfig, s: &Sequence, t: usize, b: usize, q: &BatchQ) -> f32 {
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
pub(crate) struct Trained {
    pub index: Vec<u32>,
    pub targets: Vec<f32>,
    pub weights: Vec<f32>,
    pub sum_q: f64,
}

/// Every step with a loss, its TD error δ = Q(s_t, a_t) − y_t written into `td`.
pub(crate) fn trained_steps(
    c: &UpdateConfig,
    batch: &[Sequence],
    q: &BatchQ,
    td: &mut [Vec<f32>],
) -> Trained {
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
