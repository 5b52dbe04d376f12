//! The Q-network in candle: the two LSTM layers and the linear head of [`recurrent`] over a
//! whole batch of sequences, as one candle custom op with its own backward pass.
//!
//! The update ([`update`](crate::update)) is a candle graph: this op gives Q(s_t, ·) for every
//! step of every sequence, candle gathers Q(s_t, a_t), takes the masked, importance-weighted
//! Huber loss against the TD targets and differentiates it; the op's `bwd` turns candle's
//! ∂L/∂Q into ∂L/∂θ by backpropagation through time in the fused kernels of [`recurrent`].
//! candle's stock `candle_nn::lstm` computes the same function one op per gate and step,
//! several times slower at this size (docs/STACK.md; candle issues #2913, #1241, #2877): the tests
//! check this op against it, Q-values and gradients both (`tests/candle_network.rs`).
//!
//! Inputs: x [T, B, inputs] (time-major), θ [P] (flat, `skills::network` order), the initial
//! LSTM states [B, 2·(h1 + h2)] (h1, c1, h2, c2 per sequence). Output: Q [T, B, actions].
//!
//! [`recurrent`]: crate::recurrent

use std::sync::{Arc, Mutex, MutexGuard};

use candle_core::{CpuStorage, CustomOp3, Device, Layout as TensorLayout, Shape, Tensor};

use crate::recurrent::{Buffers, Layout, Trace};

/// What the op's forward leaves for its backward, and the buffers both reuse from update to
/// update (allocating them afresh cost a fifth of an update in page faults).
#[derive(Default)]
pub struct OpBuffers {
    trace: Trace,
    back: Buffers,
    grad: Vec<f32>,
    states: Vec<Vec<f32>>,
}

/// Buffers for one network's passes, shared with the ops that use them.
pub type SharedBuffers = Arc<Mutex<OpBuffers>>;

/// The network as a candle op. One op value serves one forward (and its backward): the
/// forward's activations are kept in its buffers.
pub struct QNetOp {
    layout: Layout,
    buffers: SharedBuffers,
}

impl QNetOp {
    pub fn new(layout: Layout, buffers: SharedBuffers) -> Self {
        Self { layout, buffers }
    }

    fn lock(&self) -> candle_core::Result<MutexGuard<'_, OpBuffers>> {
        self.buffers
            .lock()
            .map_err(|_| candle_core::Error::Msg("q-network buffers poisoned".into()))
    }
}

/// The f32 elements of a contiguous CPU tensor.
fn f32s<'a>(s: &'a CpuStorage, l: &TensorLayout, what: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        return Err(candle_core::Error::Msg(format!("{what}: expected f32")));
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => Err(candle_core::Error::Msg(format!("{what}: not contiguous"))),
    }
}

impl CustomOp3 for QNetOp {
    fn name(&self) -> &'static str {
        "tenon-lstm2-q"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &TensorLayout,
        sp: &CpuStorage,
        lp: &TensorLayout,
        ss: &CpuStorage,
        ls: &TensorLayout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let l = &self.layout;
        let (t_len, b_len, inputs) = lx.shape().dims3()?;
        let (sb, sl) = ls.shape().dims2()?;
        if inputs != l.inputs || lp.shape().elem_count() != l.total {
            return Err(candle_core::Error::Msg(format!(
                "q-network: inputs {inputs} and {} parameters, expected {} and {}",
                lp.shape().elem_count(),
                l.inputs,
                l.total
            )));
        }
        if sb != b_len || sl != l.state_len() {
            return Err(candle_core::Error::Msg(format!(
                "q-network: states [{sb}, {sl}] for batch {b_len}, expected [{b_len}, {}]",
                l.state_len()
            )));
        }
        let x = f32s(sx, lx, "x")?;
        let p = f32s(sp, lp, "parameters")?;
        let s = f32s(ss, ls, "states")?;
        let mut guard = self.lock()?;
        let w = &mut *guard;
        w.states.resize_with(b_len, Vec::new);
        for (dst, src) in w.states.iter_mut().zip(s.chunks_exact(sl)) {
            dst.clear();
            dst.extend_from_slice(src);
        }
        l.forward_into(p, x, (t_len, b_len), &w.states, &mut w.trace);
        Ok((
            CpuStorage::F32(w.trace.q.clone()),
            Shape::from((t_len, b_len, l.actions)),
        ))
    }

    /// ∂L/∂θ from ∂L/∂Q by backpropagation through time ([`Layout::backward_into`]); the
    /// inputs and the initial states are data, with no gradient.
    fn bwd(
        &self,
        _x: &Tensor,
        params: &Tensor,
        _states: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let p = params.flatten_all()?.to_vec1::<f32>()?;
        let dq = grad_res.flatten_all()?.to_vec1::<f32>()?;
        let mut guard = self.lock()?;
        let w = &mut *guard;
        if w.trace.q.len() != res.elem_count() || dq.len() != res.elem_count() {
            return Err(candle_core::Error::Msg(
                "q-network backward without its forward".into(),
            ));
        }
        self.layout
            .backward_into(&p, &w.trace, &dq, &mut w.grad, &mut w.back);
        let grad = Tensor::from_slice(&w.grad, p.len(), params.device())?;
        Ok((None, Some(grad), None))
    }
}

/// The network's inputs as tensors: x [T, B, inputs] and the initial states [B, S], zeros
/// for a sequence that starts from none.
pub fn input_tensors(
    layout: &Layout,
    x: Vec<f32>,
    (t_len, b_len): (usize, usize),
    states: &[&[f32]],
) -> candle_core::Result<(Tensor, Tensor)> {
    let sl = layout.state_len();
    let mut flat = vec![0.0f32; b_len * sl];
    for (dst, s) in flat.chunks_exact_mut(sl).zip(states) {
        if s.len() == sl {
            dst.copy_from_slice(s);
        }
    }
    let dev = Device::Cpu;
    Ok((
        Tensor::from_vec(x, (t_len, b_len, layout.inputs), &dev)?,
        Tensor::from_vec(flat, (b_len, sl), &dev)?,
    ))
}

/// Q [T, B, actions] of the network with parameters `params` (a tensor of [P]; a `Var`'s
/// tensor carries the gradient), reusing `buffers`.
pub fn q_values(
    layout: &Layout,
    buffers: &SharedBuffers,
    x: &Tensor,
    params: &Tensor,
    states: &Tensor,
) -> candle_core::Result<Tensor> {
    x.apply_op3(params, states, QNetOp::new(*layout, buffers.clone()))
}
