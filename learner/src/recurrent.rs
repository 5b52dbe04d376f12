//! The Q-network for training: the same two-layer LSTM and linear head as the actors'
//! (`skills::network`, same flat parameter order, PyTorch names in the checkpoint), with its
//! forward and backward passes over whole batches of sequences written as fused loops.
//!
//! Why not a framework's LSTM: at this size (7 → 20 → 15 → 5, batch 64 × 40 steps) every
//! framework op is overhead (candle issues #2913, #1241, #2877; STACK.md measured candle's stock
//! LSTM several times slower than PyTorch here). One time step of one layer for the whole batch
//! is here one pass of `axpy` loops over contiguous rows, which the compiler vectorises.
//!
//! Backpropagation through time for one LSTM layer (Werbos 1990), per step t going backward,
//! with dh = ∂L/∂h_t (from above and from step t+1) and dc from step t+1:
//! dc ← dh ⊙ o ⊙ (1 − tanh²c_t) + dc,  do = dh ⊙ tanh c_t,  di = dc ⊙ g,  dg = dc ⊙ i,
//! df = dc ⊙ c_{t−1},  dc_{t−1} = dc ⊙ f; through the nonlinearities σ′ = σ(1 − σ),
//! tanh′ = 1 − tanh²; then dW_ih += dgatesᵀ x_t, dW_hh += dgatesᵀ h_{t−1}, db += dgates,
//! dx_t = dgates W_ih, dh_{t−1} = dgates W_hh.

use protocol::wire::{NetworkShape, OBSERVATION_DIM};

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::sync::OnceLock;

    /// Whether this processor has AVX2 and FMA (checked once).
    pub fn avx2() -> bool {
        static HAS: OnceLock<bool> = OnceLock::new();
        *HAS.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
}

/// Where each tensor lives in the flat parameter vector (order of `skills::network`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub inputs: usize,
    pub h1: usize,
    pub h2: usize,
    pub actions: usize,
    l1: LayerLayout,
    l2: LayerLayout,
    head_w: usize,
    head_b: usize,
    pub total: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct LayerLayout {
    inputs: usize,
    hidden: usize,
    w_ih: usize,
    w_hh: usize,
    b_ih: usize,
    b_hh: usize,
}

impl LayerLayout {
    fn new(at: usize, inputs: usize, hidden: usize) -> (Self, usize) {
        let g = 4 * hidden;
        let w_ih = at;
        let w_hh = w_ih + g * inputs;
        let b_ih = w_hh + g * hidden;
        let b_hh = b_ih + g;
        (
            Self {
                inputs,
                hidden,
                w_ih,
                w_hh,
                b_ih,
                b_hh,
            },
            b_hh + g,
        )
    }
}

impl Layout {
    pub fn new(shape: &NetworkShape) -> Self {
        let (i, h1, h2, a) = (
            shape.inputs as usize,
            shape.h1 as usize,
            shape.h2 as usize,
            shape.actions as usize,
        );
        let (l1, at) = LayerLayout::new(0, i, h1);
        let (l2, at) = LayerLayout::new(at, h1, h2);
        let head_w = at;
        let head_b = head_w + a * h2;
        Self {
            inputs: i,
            h1,
            h2,
            actions: a,
            l1,
            l2,
            head_w,
            head_b,
            total: head_b + a,
        }
    }

    /// Floats of the LSTM state: h1, c1, h2, c2.
    pub fn state_len(&self) -> usize {
        2 * (self.h1 + self.h2)
    }
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// tanh x = 1 − 2 / (e^{2x} + 1): one `exp` (libm's `tanhf` goes through `expm1f` and was a
/// third of an update's time); saturates cleanly at ±1.
#[inline(always)]
fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / ((2.0 * x).exp() + 1.0)
}

/// `y[..] += a * x[..]`.
#[inline(always)]
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// `out[r] += Σ_j v[j] · wt[j][r]` for r in 0..g, with `wt` row-major [v.len()][g]: the
/// gates' pre-activations from the stacked input [x; h]. Eight outputs at a time stay in
/// registers across the whole sum, so each weight is loaded once per use.
#[inline(always)]
fn gemv_t(out: &mut [f32], v: &[f32], wt: &[f32], g: usize) {
    let mut r = 0;
    while r + 8 <= g {
        gemv_t_block::<8>(out, v, wt, g, r);
        r += 8;
    }
    while r + 4 <= g {
        gemv_t_block::<4>(out, v, wt, g, r);
        r += 4;
    }
    while r < g {
        gemv_t_block::<1>(out, v, wt, g, r);
        r += 1;
    }
}

/// Outputs r..r+W of [`gemv_t`], accumulated in W registers.
#[inline(always)]
fn gemv_t_block<const W: usize>(out: &mut [f32], v: &[f32], wt: &[f32], g: usize, r: usize) {
    let mut acc = [0.0f32; W];
    acc.copy_from_slice(&out[r..r + W]);
    for (j, &vj) in v.iter().enumerate() {
        let w = &wt[j * g + r..j * g + r + W];
        for l in 0..W {
            acc[l] += vj * w[l];
        }
    }
    out[r..r + W].copy_from_slice(&acc);
}

/// Activations of one layer over a batch, time-major: index [t][b][k].
#[derive(Clone, Debug, Default)]
struct LayerTrace {
    /// i, f, g, o after their nonlinearities: [T][B][4H].
    gates: Vec<f32>,
    /// c_t and h_t for t = 0..T, with the initial state at slot 0: [T+1][B][H].
    c: Vec<f32>,
    h: Vec<f32>,
    /// tanh c_t: [T][B][H].
    tc: Vec<f32>,
}

/// Weights of one layer transposed for the forward pass's axpy form: [inputs][4H], [H][4H].
struct Transposed {
    w_ih_t: Vec<f32>,
    w_hh_t: Vec<f32>,
}

fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

impl LayerLayout {
    fn transposed(&self, p: &[f32]) -> Transposed {
        let g = 4 * self.hidden;
        Transposed {
            w_ih_t: transpose(&p[self.w_ih..self.w_ih + g * self.inputs], g, self.inputs),
            w_hh_t: transpose(&p[self.w_hh..self.w_hh + g * self.hidden], g, self.hidden),
        }
    }

    /// Runs the layer over `x` ([T][B][inputs]) from (h0, c0) ([B][H] each), with AVX2 and FMA
    /// where the processor has them (detected at run time; the same loops either way).
    fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        t_len: usize,
        b_len: usize,
        h0: &[f32],
        c0: &[f32],
    ) -> LayerTrace {
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: the processor supports AVX2 and FMA (checked just above).
            return unsafe { self.forward_avx2(p, x, t_len, b_len, h0, c0) };
        }
        self.forward_impl(p, x, t_len, b_len, h0, c0)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_avx2(
        &self,
        p: &[f32],
        x: &[f32],
        t_len: usize,
        b_len: usize,
        h0: &[f32],
        c0: &[f32],
    ) -> LayerTrace {
        self.forward_impl(p, x, t_len, b_len, h0, c0)
    }

    #[inline(always)]
    fn forward_impl(
        &self,
        p: &[f32],
        x: &[f32],
        t_len: usize,
        b_len: usize,
        h0: &[f32],
        c0: &[f32],
    ) -> LayerTrace {
        let (m, n) = (self.inputs, self.hidden);
        let g = 4 * n;
        let wt = self.transposed(p);
        let b_ih = &p[self.b_ih..self.b_ih + g];
        let b_hh = &p[self.b_hh..self.b_hh + g];
        let mut tr = LayerTrace {
            gates: vec![0.0; t_len * b_len * g],
            c: vec![0.0; (t_len + 1) * b_len * n],
            h: vec![0.0; (t_len + 1) * b_len * n],
            tc: vec![0.0; t_len * b_len * n],
        };
        tr.h[..b_len * n].copy_from_slice(h0);
        tr.c[..b_len * n].copy_from_slice(c0);
        // [W_ih; W_hh] transposed and stacked: row j < m is input j, row m + j is h_j.
        let mut stacked = Vec::with_capacity((m + n) * g);
        stacked.extend_from_slice(&wt.w_ih_t);
        stacked.extend_from_slice(&wt.w_hh_t);
        let bias: Vec<f32> = b_ih.iter().zip(b_hh).map(|(a, b)| a + b).collect();
        let mut pre = vec![0.0f32; g];
        let mut v = vec![0.0f32; m + n];
        for t in 0..t_len {
            for b in 0..b_len {
                pre.copy_from_slice(&bias);
                let hp = (t * b_len + b) * n;
                v[..m].copy_from_slice(&x[(t * b_len + b) * m..(t * b_len + b + 1) * m]);
                v[m..].copy_from_slice(&tr.h[hp..hp + n]);
                gemv_t(&mut pre, &v, &stacked, g);
                let gi = (t * b_len + b) * g;
                let hc = ((t + 1) * b_len + b) * n;
                for k in 0..n {
                    let i = sigmoid(pre[k]);
                    let f = sigmoid(pre[n + k]);
                    let gg = tanh(pre[2 * n + k]);
                    let o = sigmoid(pre[3 * n + k]);
                    tr.gates[gi + k] = i;
                    tr.gates[gi + n + k] = f;
                    tr.gates[gi + 2 * n + k] = gg;
                    tr.gates[gi + 3 * n + k] = o;
                    let c = f * tr.c[hp + k] + i * gg;
                    let tc = tanh(c);
                    tr.c[hc + k] = c;
                    tr.tc[(t * b_len + b) * n + k] = tc;
                    tr.h[hc + k] = o * tc;
                }
            }
        }
        tr
    }

    /// BPTT: given ∂L/∂h_t ([T][B][H]) from above, accumulates the layer's parameter gradients
    /// into `grad` and returns ∂L/∂x_t ([T][B][inputs]). AVX2 and FMA where available.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        tr: &LayerTrace,
        dh_above: &[f32],
        t_len: usize,
        b_len: usize,
        grad: &mut [f32],
    ) -> Vec<f32> {
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: the processor supports AVX2 and FMA (checked just above).
            return unsafe { self.backward_avx2(p, x, tr, dh_above, t_len, b_len, grad) };
        }
        self.backward_impl(p, x, tr, dh_above, t_len, b_len, grad)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn backward_avx2(
        &self,
        p: &[f32],
        x: &[f32],
        tr: &LayerTrace,
        dh_above: &[f32],
        t_len: usize,
        b_len: usize,
        grad: &mut [f32],
    ) -> Vec<f32> {
        self.backward_impl(p, x, tr, dh_above, t_len, b_len, grad)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn backward_impl(
        &self,
        p: &[f32],
        x: &[f32],
        tr: &LayerTrace,
        dh_above: &[f32],
        t_len: usize,
        b_len: usize,
        grad: &mut [f32],
    ) -> Vec<f32> {
        let (m, n) = (self.inputs, self.hidden);
        let g = 4 * n;
        // [dx; dh] = dgates · [W_ih W_hh]: rows r of both weights side by side, so one
        // register-accumulated pass (`gemv_t`) gives both.
        let (w_ih, w_hh) = (
            &p[self.w_ih..self.w_ih + g * m],
            &p[self.w_hh..self.w_hh + g * n],
        );
        let mut wide = Vec::with_capacity(g * (m + n));
        for r in 0..g {
            wide.extend_from_slice(&w_ih[r * m..(r + 1) * m]);
            wide.extend_from_slice(&w_hh[r * n..(r + 1) * n]);
        }
        let mut back = vec![0.0f32; m + n];
        // Gradients of the weights accumulated transposed ([inputs][4H]), as axpy rows.
        let mut dw_ih_t = vec![0.0f32; m * g];
        let mut dw_hh_t = vec![0.0f32; n * g];
        let mut db = vec![0.0f32; g];
        let mut dx = vec![0.0f32; t_len * b_len * m];
        let mut dh_next = vec![0.0f32; b_len * n];
        let mut dc_next = vec![0.0f32; b_len * n];
        let mut dgates = vec![0.0f32; g];
        for t in (0..t_len).rev() {
            for b in 0..b_len {
                let gi = (t * b_len + b) * g;
                let hp = (t * b_len + b) * n; // h_{t−1}, c_{t−1}
                let sb = b * n;
                for k in 0..n {
                    let i = tr.gates[gi + k];
                    let f = tr.gates[gi + n + k];
                    let gg = tr.gates[gi + 2 * n + k];
                    let o = tr.gates[gi + 3 * n + k];
                    let tc = tr.tc[(t * b_len + b) * n + k];
                    let dh = dh_above[(t * b_len + b) * n + k] + dh_next[sb + k];
                    let dc = dh * o * (1.0 - tc * tc) + dc_next[sb + k];
                    dgates[k] = dc * gg * i * (1.0 - i);
                    dgates[n + k] = dc * tr.c[hp + k] * f * (1.0 - f);
                    dgates[2 * n + k] = dc * i * (1.0 - gg * gg);
                    dgates[3 * n + k] = dh * tc * o * (1.0 - o);
                    dc_next[sb + k] = dc * f;
                }
                axpy(&mut db, 1.0, &dgates);
                let xb = &x[(t * b_len + b) * m..(t * b_len + b + 1) * m];
                for (j, &xj) in xb.iter().enumerate() {
                    if xj != 0.0 {
                        axpy(&mut dw_ih_t[j * g..(j + 1) * g], xj, &dgates);
                    }
                }
                for j in 0..n {
                    let hj = tr.h[hp + j];
                    axpy(&mut dw_hh_t[j * g..(j + 1) * g], hj, &dgates);
                }
                back.iter_mut().for_each(|v| *v = 0.0);
                gemv_t(&mut back, &dgates, &wide, m + n);
                dx[(t * b_len + b) * m..(t * b_len + b + 1) * m].copy_from_slice(&back[..m]);
                dh_next[sb..sb + n].copy_from_slice(&back[m..]);
            }
        }
        for r in 0..g {
            for j in 0..m {
                grad[self.w_ih + r * m + j] += dw_ih_t[j * g + r];
            }
            for j in 0..n {
                grad[self.w_hh + r * n + j] += dw_hh_t[j * g + r];
            }
            grad[self.b_ih + r] += db[r];
            grad[self.b_hh + r] += db[r];
        }
        dx
    }
}

/// The activations of a whole forward pass, kept for the backward pass.
pub struct Trace {
    t_len: usize,
    b_len: usize,
    x: Vec<f32>,
    l1: LayerTrace,
    l2: LayerTrace,
    /// Q-values: [T][B][A].
    pub q: Vec<f32>,
}

impl Trace {
    pub fn q(&self, t: usize, b: usize) -> &[f32] {
        let a = self.q.len() / (self.t_len * self.b_len).max(1);
        &self.q[(t * self.b_len + b) * a..(t * self.b_len + b + 1) * a]
    }
}

impl Layout {
    /// Runs the network over `x` ([T][B][inputs], time-major) from the initial states
    /// (`states[b]` = h1, c1, h2, c2).
    pub fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        t_len: usize,
        b_len: usize,
        states: &[Vec<f32>],
    ) -> Trace {
        let (h1, h2, a) = (self.h1, self.h2, self.actions);
        let mut h10 = vec![0.0; b_len * h1];
        let mut c10 = vec![0.0; b_len * h1];
        let mut h20 = vec![0.0; b_len * h2];
        let mut c20 = vec![0.0; b_len * h2];
        for (b, s) in states.iter().enumerate().take(b_len) {
            if s.len() == self.state_len() {
                h10[b * h1..(b + 1) * h1].copy_from_slice(&s[..h1]);
                c10[b * h1..(b + 1) * h1].copy_from_slice(&s[h1..2 * h1]);
                h20[b * h2..(b + 1) * h2].copy_from_slice(&s[2 * h1..2 * h1 + h2]);
                c20[b * h2..(b + 1) * h2].copy_from_slice(&s[2 * h1 + h2..]);
            }
        }
        let l1 = self.l1.forward(p, x, t_len, b_len, &h10, &c10);
        let l2 = self
            .l2
            .forward(p, &l1.h[b_len * h1..], t_len, b_len, &h20, &c20);
        let hw = &p[self.head_w..self.head_w + a * h2];
        let hb = &p[self.head_b..self.head_b + a];
        let mut q = vec![0.0; t_len * b_len * a];
        for tb in 0..t_len * b_len {
            let h = &l2.h[(b_len + tb) * h2..(b_len + tb + 1) * h2];
            for k in 0..a {
                q[tb * a + k] = hb[k]
                    + hw[k * h2..(k + 1) * h2]
                        .iter()
                        .zip(h)
                        .map(|(w, h)| w * h)
                        .sum::<f32>();
            }
        }
        Trace {
            t_len,
            b_len,
            x: x.to_vec(),
            l1,
            l2,
            q,
        }
    }

    /// Backpropagates ∂L/∂Q ([T][B][A]) and returns ∂L/∂parameters.
    pub fn backward(&self, p: &[f32], tr: &Trace, dq: &[f32]) -> Vec<f32> {
        let (h1, h2, a) = (self.h1, self.h2, self.actions);
        let (t_len, b_len) = (tr.t_len, tr.b_len);
        let mut grad = vec![0.0; self.total];
        let hw = &p[self.head_w..self.head_w + a * h2];
        let mut dh2 = vec![0.0; t_len * b_len * h2];
        for tb in 0..t_len * b_len {
            let h = &tr.l2.h[(b_len + tb) * h2..(b_len + tb + 1) * h2];
            for k in 0..a {
                let d = dq[tb * a + k];
                if d == 0.0 {
                    continue;
                }
                grad[self.head_b + k] += d;
                axpy(
                    &mut grad[self.head_w + k * h2..self.head_w + (k + 1) * h2],
                    d,
                    h,
                );
                axpy(
                    &mut dh2[tb * h2..(tb + 1) * h2],
                    d,
                    &hw[k * h2..(k + 1) * h2],
                );
            }
        }
        let x2 = &tr.l1.h[b_len * h1..];
        let dh1 = self
            .l2
            .backward(p, x2, &tr.l2, &dh2, t_len, b_len, &mut grad);
        self.l1
            .backward(p, &tr.x, &tr.l1, &dh1, t_len, b_len, &mut grad);
        grad
    }
}

/// Packs observations [B][T][7] into the time-major input of [`Layout::forward`].
pub fn time_major(obs: &[Vec<[f32; OBSERVATION_DIM]>], t_len: usize) -> Vec<f32> {
    let b_len = obs.len();
    let mut x = vec![0.0; t_len * b_len * OBSERVATION_DIM];
    for (b, seq) in obs.iter().enumerate() {
        for (t, o) in seq.iter().enumerate().take(t_len) {
            x[(t * b_len + b) * OBSERVATION_DIM..(t * b_len + b + 1) * OBSERVATION_DIM]
                .copy_from_slice(o);
        }
    }
    x
}
