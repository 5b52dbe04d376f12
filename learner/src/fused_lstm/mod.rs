//! The Q-network for training: the same two-layer LSTM and linear head as the actors'
//! (`skills::network`, same flat parameter order, PyTorch names in the checkpoint), with its
//! forward and backward passes over whole batches of sequences written as fused loops.
//!
//! These are the `fused` backend of the update ([`update`](crate::update)): at this size
//! (7 → 20 → 15 → 5, batch 64 × 40 steps) every framework op is overhead (candle issues #2913,
//! #1241, #2877; docs/STACK.md measured candle's stock LSTM several times slower than PyTorch here),
//! so the whole two-layer network over a whole batch of sequences is one op, forward and
//! backward, built from one register-tiled product kernel.
//!
//! Backpropagation through time for one LSTM layer (Werbos 1990), per step t going backward,
//! with dh = ∂L/∂h_t (from above and from step t+1) and dc from step t+1:
//! dc ← dh ⊙ o ⊙ (1 − tanh²c_t) + dc,  do = dh ⊙ tanh c_t,  di = dc ⊙ g,  dg = dc ⊙ i,
//! df = dc ⊙ c_{t−1},  dc_{t−1} = dc ⊙ f; through the nonlinearities σ′ = σ(1 − σ),
//! tanh′ = 1 − tanh²; then dW_ih += dgatesᵀ x_t, dW_hh += dgatesᵀ h_{t−1}, db += dgates,
//! dx_t = dgates W_ih, dh_{t−1} = dgates W_hh.

use protocol::wire::{NetworkShape, OBSERVATION_DIM};

mod kernels;
#[cfg(target_arch = "x86_64")]
use kernels::simd;
use kernels::{axpy, gemm, madd, sigmoid, tanh};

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
    /// Of `inputs` and `hidden`, those that are not padding ([`Layout::padded`]): the products
    /// skip the rest, which are zeros.
    used_inputs: usize,
    used_hidden: usize,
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
                used_inputs: inputs,
                used_hidden: hidden,
                w_ih,
                w_hh,
                b_ih,
                b_hh,
            },
            b_hh + g,
        )
    }
}

/// The passes run on hidden sizes rounded up to a multiple of this, so that every per-step
/// loop over a layer's units runs in whole vectors, 8 floats (AVX) and then at most one of 4
/// (SSE), with no scalar tail.
const LANES: usize = 4;

/// The LSTM cell's backward step on one sequence's units (a multiple of [`LANES`]), from the
/// gates (i, f, g, o) after their nonlinearities, c_{t−1}, tanh c_t, ∂L/∂h_t from above and
/// from step t+1 (`dh`), and ∂L/∂c_t from step t+1 (`dc`, replaced by ∂L/∂c_{t−1}): the gates'
/// gradients into `dz` (the module's BPTT equations, through σ′ = σ(1 − σ), tanh′ = 1 − tanh²).
#[inline(always)]
fn cell_backward<const FMA: bool>(
    gates: [&[f32]; 4],
    (c_prev, tc): (&[f32], &[f32]),
    dh: [&[f32]; 2],
    dc: &mut [f32],
    dz: [&mut [f32]; 4],
) {
    let n8 = c_prev.len() / 8 * 8;
    let [i, f, gg, o] = gates.map(|s| s.split_at(n8));
    let (cp, cp4) = c_prev.split_at(n8);
    let (tc, tc4) = tc.split_at(n8);
    let [above, dhn] = dh.map(|s| s.split_at(n8));
    let (dc, dc4) = dc.split_at_mut(n8);
    let [di, df, dg, d_o] = dz.map(|s| s.split_at_mut(n8));
    cell_backward_w::<FMA, 8>(
        [i.0, f.0, gg.0, o.0],
        (cp, tc),
        [above.0, dhn.0],
        dc,
        [di.0, df.0, dg.0, d_o.0],
    );
    cell_backward_w::<FMA, 4>(
        [i.1, f.1, gg.1, o.1],
        (cp4, tc4),
        [above.1, dhn.1],
        dc4,
        [di.1, df.1, dg.1, d_o.1],
    );
}

/// [`cell_backward`] in vectors of W: a loop of fixed length over arrays, loaded into locals
/// first and stored after, is what the compiler turns into vector code (a loop over the ten
/// slices themselves stayed scalar: it cannot tell that a store does not alias the next load).
#[inline(always)]
fn cell_backward_w<const FMA: bool, const W: usize>(
    gates: [&[f32]; 4],
    (c_prev, tc): (&[f32], &[f32]),
    dh: [&[f32]; 2],
    dc: &mut [f32],
    dz: [&mut [f32]; 4],
) {
    let [i, f, gg, o] = gates.map(|s| s.as_chunks::<W>().0);
    let (c_prev, tc) = (c_prev.as_chunks::<W>().0, tc.as_chunks::<W>().0);
    let [above, dhn] = dh.map(|s| s.as_chunks::<W>().0);
    let dcn = dc.as_chunks_mut::<W>().0;
    let [di, df, dg, d_o] = dz.map(|s| s.as_chunks_mut::<W>().0);
    for c in 0..c_prev.len() {
        let (i, f, gg, o) = (i[c], f[c], gg[c], o[c]);
        let (c_prev, tc, above, dhn, dcn_in) = (c_prev[c], tc[c], above[c], dhn[c], dcn[c]);
        let mut out = [[0.0f32; W]; 5];
        for k in 0..W {
            let dh = above[k] + dhn[k];
            let dc = madd::<FMA>(dh * o[k], 1.0 - tc[k] * tc[k], dcn_in[k]);
            out[0][k] = dc * gg[k] * i[k] * (1.0 - i[k]);
            out[1][k] = dc * c_prev[k] * f[k] * (1.0 - f[k]);
            out[2][k] = dc * i[k] * (1.0 - gg[k] * gg[k]);
            out[3][k] = dh * tc[k] * o[k] * (1.0 - o[k]);
            out[4][k] = dc * f[k];
        }
        [di[c], df[c], dg[c], d_o[c], dcn[c]] = out;
    }
}

impl Layout {
    pub fn new(shape: &NetworkShape) -> Self {
        Self::of(
            shape.inputs as usize,
            shape.h1 as usize,
            shape.h2 as usize,
            shape.actions as usize,
        )
    }

    /// The same network with each layer's units padded to a multiple of [`LANES`]: the layout
    /// the passes compute in. A padded unit has zero weights in and out, zero biases and a zero
    /// initial state, so its c and h stay exactly 0 (c_t = σ(0)·0 + σ(0)·tanh 0 = 0), its
    /// gradients are exactly 0, and the real units compute what they would alone.
    fn padded(&self) -> Self {
        let mut pl = Self::of(
            self.inputs,
            self.h1.next_multiple_of(LANES),
            self.h2.next_multiple_of(LANES),
            self.actions,
        );
        (pl.l1.used_inputs, pl.l1.used_hidden) = (self.inputs, self.h1);
        (pl.l2.used_inputs, pl.l2.used_hidden) = (self.h1, self.h2);
        pl
    }

    /// Copies `src`, parameters of this layout, into `out` in the padded layout `pl` (zeros
    /// where `pl` has units this one lacks) when `to_padded`; the other way when not (`src` in
    /// `pl`, `out` in this layout, the padding dropped).
    fn repack(&self, pl: &Self, src: &[f32], out: &mut Vec<f32>, to_padded: bool) {
        if to_padded {
            zeroed(out, pl.total);
        } else {
            zeroed(out, self.total);
        }
        let mut copy = |from: usize, to: usize, len: usize| {
            if to_padded {
                out[to..to + len].copy_from_slice(&src[from..from + len]);
            } else {
                out[from..from + len].copy_from_slice(&src[to..to + len]);
            }
        };
        for (l, pad) in [(&self.l1, &pl.l1), (&self.l2, &pl.l2)] {
            let (m, n) = (l.inputs, l.hidden);
            let (mp, np) = (pad.inputs, pad.hidden);
            // Gate q's unit k is row q·n + k here and q·np + k there.
            for q in 0..4 {
                for k in 0..n {
                    let (r, rp) = (q * n + k, q * np + k);
                    copy(l.w_ih + r * m, pad.w_ih + rp * mp, m);
                    copy(l.w_hh + r * n, pad.w_hh + rp * np, n);
                    copy(l.b_ih + r, pad.b_ih + rp, 1);
                    copy(l.b_hh + r, pad.b_hh + rp, 1);
                }
            }
        }
        for a in 0..self.actions {
            copy(self.head_w + a * self.h2, pl.head_w + a * pl.h2, self.h2);
        }
        copy(self.head_b, pl.head_b, self.actions);
    }

    fn of(i: usize, h1: usize, h2: usize, a: usize) -> Self {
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

    /// Every tensor of the flat vector in its order: PyTorch's name (as
    /// `skills::network::QNetwork::named_tensors` gives it), shape and range.
    pub fn tensors(&self) -> Vec<(String, Vec<usize>, std::ops::Range<usize>)> {
        let mut out = Vec::new();
        for (name, l) in [("lstm1", &self.l1), ("lstm2", &self.l2)] {
            let (g, m, n) = (4 * l.hidden, l.inputs, l.hidden);
            out.push((format!("{name}.weight_ih_l0"), vec![g, m], l.w_ih..l.w_hh));
            out.push((format!("{name}.weight_hh_l0"), vec![g, n], l.w_hh..l.b_ih));
            out.push((format!("{name}.bias_ih_l0"), vec![g], l.b_ih..l.b_hh));
            out.push((format!("{name}.bias_hh_l0"), vec![g], l.b_hh..l.b_hh + g));
        }
        let (a, h2) = (self.actions, self.h2);
        out.push(("head.weight".into(), vec![a, h2], self.head_w..self.head_b));
        out.push(("head.bias".into(), vec![a], self.head_b..self.total));
        out
    }
}

/// `v` as `len` zeros, in the memory it already holds where it can: the passes reuse their
/// buffers from update to update (allocating them afresh cost a fifth of an update in page
/// faults).
fn zeroed(v: &mut Vec<f32>, len: usize) {
    v.clear();
    v.resize(len, 0.0);
}

/// One layer's backward buffers: the gates' gradients [T][B][4H], the carried dh and dc
/// [B][H], the weight gradients transposed and the bias gradient.
#[derive(Clone, Debug, Default)]
pub struct LayerBuffers {
    dz: Vec<f32>,
    dh_next: Vec<f32>,
    dc_next: Vec<f32>,
    dw_ih_t: Vec<f32>,
    dw_hh_t: Vec<f32>,
    db: Vec<f32>,
}

/// Buffers a backward pass reuses.
#[derive(Clone, Debug, Default)]
pub struct Buffers {
    l1: LayerBuffers,
    l2: LayerBuffers,
    dh1: Vec<f32>,
    dh2: Vec<f32>,
    /// The gradient in the padded layout.
    grad: Vec<f32>,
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
    /// Runs the layer over `x` ([T][B][inputs]) from (h0, c0) ([B][H] each).
    fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        (t_len, b_len): (usize, usize),
        (h0, c0): (&[f32], &[f32]),
        tr: &mut LayerTrace,
    ) {
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: the processor supports AVX2 and FMA (checked just above).
            return unsafe { self.forward_avx2(p, x, (t_len, b_len), (h0, c0), tr) };
        }
        self.forward_impl::<false>(p, x, (t_len, b_len), (h0, c0), tr)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_avx2(
        &self,
        p: &[f32],
        x: &[f32],
        (t_len, b_len): (usize, usize),
        (h0, c0): (&[f32], &[f32]),
        tr: &mut LayerTrace,
    ) {
        self.forward_impl::<true>(p, x, (t_len, b_len), (h0, c0), tr)
    }

    /// Gates' pre-activations z_t = W_ih x_t + b_ih + W_hh h_{t−1} + b_hh: the input part for
    /// all steps in one product, then per step the recurrent part for the whole batch; then
    /// i, f, o = σ(·), g = tanh(·), c_t = f ⊙ c_{t−1} + i ⊙ g, h_t = o ⊙ tanh c_t.
    #[inline(always)]
    fn forward_impl<const FMA: bool>(
        &self,
        p: &[f32],
        x: &[f32],
        (t_len, b_len): (usize, usize),
        (h0, c0): (&[f32], &[f32]),
        tr: &mut LayerTrace,
    ) {
        let (m, n) = (self.inputs, self.hidden);
        let g = 4 * n;
        let tb = t_len * b_len;
        let w_ih_t = transpose(&p[self.w_ih..self.w_ih + g * m], g, m);
        let w_hh_t = transpose(&p[self.w_hh..self.w_hh + g * n], g, n);
        let b_ih = &p[self.b_ih..self.b_ih + g];
        let b_hh = &p[self.b_hh..self.b_hh + g];
        let bias: Vec<f32> = b_ih.iter().zip(b_hh).map(|(a, b)| a + b).collect();
        tr.gates.clear();
        for _ in 0..tb {
            tr.gates.extend_from_slice(&bias);
        }
        let (mu, nu) = (self.used_inputs, self.used_hidden);
        gemm::<FMA>(&mut tr.gates, g, x, (m, 1), &w_ih_t, g, (tb, g, mu));
        zeroed(&mut tr.c, (t_len + 1) * b_len * n);
        zeroed(&mut tr.h, (t_len + 1) * b_len * n);
        zeroed(&mut tr.tc, tb * n);
        tr.h[..b_len * n].copy_from_slice(h0);
        tr.c[..b_len * n].copy_from_slice(c0);
        let bn = b_len * n;
        // 2 on the g gate's pre-activations, 1 on the others (see the pass below).
        let scale: Vec<f32> = (0..g)
            .map(|j| {
                if (2 * n..3 * n).contains(&j) {
                    2.0
                } else {
                    1.0
                }
            })
            .collect();
        for t in 0..t_len {
            let z = &mut tr.gates[t * b_len * g..(t + 1) * b_len * g];
            let (h_prev, h_next) = tr.h[t * bn..(t + 2) * bn].split_at_mut(bn);
            gemm::<FMA>(z, g, h_prev, (n, 1), &w_hh_t, g, (b_len, g, nu));
            let (c_prev, c_next) = tr.c[t * bn..(t + 2) * bn].split_at_mut(bn);
            // i, f, o = σ(z) and g = tanh(z) = 2σ(2z) − 1 in one pass over the whole step.
            for row in z.chunks_exact_mut(g) {
                for (v, &s) in row.iter_mut().zip(&scale) {
                    let y = sigmoid(s * *v);
                    *v = madd::<FMA>(s - 1.0, y, y) - (s - 1.0);
                }
            }
            for b in 0..b_len {
                let zb = &z[b * g..(b + 1) * g];
                let (i, f, gg) = (&zb[..n], &zb[n..2 * n], &zb[2 * n..3 * n]);
                let s = b * n..(b + 1) * n;
                let (cp, cn) = (&c_prev[s.clone()], &mut c_next[s]);
                for k in 0..n {
                    cn[k] = madd::<FMA>(f[k], cp[k], i[k] * gg[k]);
                }
            }
            let tc = &mut tr.tc[t * bn..(t + 1) * bn];
            for (t, c) in tc.iter_mut().zip(c_next.iter()) {
                *t = tanh(*c);
            }
            for b in 0..b_len {
                let o = &z[b * g + 3 * n..(b + 1) * g];
                let s = b * n..(b + 1) * n;
                for ((h, t), o) in h_next[s.clone()].iter_mut().zip(&tc[s]).zip(o) {
                    *h = o * t;
                }
            }
        }
    }

    /// BPTT: given ∂L/∂h_t ([T][B][H]) from above, accumulates the layer's parameter gradients
    /// into `grad` and returns ∂L/∂x_t ([T][B][inputs]) when `want_dx`.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        tr: &LayerTrace,
        dh_above: &[f32],
        (t_len, b_len): (usize, usize),
        grad: &mut [f32],
        buf: &mut LayerBuffers,
        dx: Option<&mut Vec<f32>>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: the processor supports AVX2 and FMA (checked just above).
            return unsafe {
                self.backward_avx2(p, x, tr, dh_above, (t_len, b_len), grad, buf, dx)
            };
        }
        self.backward_impl::<false>(p, x, tr, dh_above, (t_len, b_len), grad, buf, dx)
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
        dims: (usize, usize),
        grad: &mut [f32],
        buf: &mut LayerBuffers,
        dx: Option<&mut Vec<f32>>,
    ) {
        self.backward_impl::<true>(p, x, tr, dh_above, dims, grad, buf, dx)
    }

    /// The gates' gradients step by step backward (the only sequential part: dh_{t−1} =
    /// dz_t W_hh for the whole batch at once), then the weight gradients over all steps in one
    /// product each: dW_ih = Σ_t dz_tᵀ x_t, dW_hh = Σ_t dz_tᵀ h_{t−1}, db = Σ_t dz_t, and
    /// dx_t = dz_t W_ih.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn backward_impl<const FMA: bool>(
        &self,
        p: &[f32],
        x: &[f32],
        tr: &LayerTrace,
        dh_above: &[f32],
        (t_len, b_len): (usize, usize),
        grad: &mut [f32],
        buf: &mut LayerBuffers,
        dx: Option<&mut Vec<f32>>,
    ) {
        let (m, n) = (self.inputs, self.hidden);
        let g = 4 * n;
        let tb = t_len * b_len;
        let bn = b_len * n;
        let w_ih = &p[self.w_ih..self.w_ih + g * m];
        let w_hh = &p[self.w_hh..self.w_hh + g * n];
        let LayerBuffers {
            dz,
            dh_next,
            dc_next,
            dw_ih_t,
            dw_hh_t,
            db,
        } = buf;
        zeroed(dz, tb * g);
        zeroed(dh_next, bn);
        zeroed(dc_next, bn);
        for t in (0..t_len).rev() {
            for b in 0..b_len {
                let at = t * b_len + b;
                let gs = &tr.gates[at * g..(at + 1) * g];
                let (i, f, gg, o) = (&gs[..n], &gs[n..2 * n], &gs[2 * n..3 * n], &gs[3 * n..]);
                let s = b * n..(b + 1) * n;
                let c_prev = &tr.c[t * bn + b * n..t * bn + (b + 1) * n];
                let tc = &tr.tc[at * n..(at + 1) * n];
                let above = &dh_above[at * n..(at + 1) * n];
                let (dhn, dcn) = (&dh_next[s.clone()], &mut dc_next[s]);
                let dzb = &mut dz[at * g..(at + 1) * g];
                let (di_df, dg_do) = dzb.split_at_mut(2 * n);
                let (di, df) = di_df.split_at_mut(n);
                let (dg, d_o) = dg_do.split_at_mut(n);
                cell_backward::<FMA>(
                    [i, f, gg, o],
                    (c_prev, tc),
                    [above, dhn],
                    dcn,
                    [di, df, dg, d_o],
                );
            }
            dh_next.iter_mut().for_each(|v| *v = 0.0);
            let dzt = &dz[t * b_len * g..(t + 1) * b_len * g];
            gemm::<FMA>(dh_next, n, dzt, (g, 1), w_hh, n, (b_len, n, g));
        }
        // Weight gradients accumulated transposed ([inputs][4H]) so the long rows are the
        // gates', then added in PyTorch's [4H][inputs] order.
        zeroed(dw_ih_t, m * g);
        let (mu, nu) = (self.used_inputs, self.used_hidden);
        gemm::<FMA>(dw_ih_t, g, x, (1, m), dz, g, (mu, g, tb));
        zeroed(dw_hh_t, n * g);
        let h_prev = &tr.h[..tb * n];
        gemm::<FMA>(dw_hh_t, g, h_prev, (1, n), dz, g, (nu, g, tb));
        zeroed(db, g);
        for row in dz.chunks_exact(g) {
            db.iter_mut().zip(row).for_each(|(d, v)| *d += v);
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
        if let Some(dx) = dx {
            zeroed(dx, tb * m);
            gemm::<FMA>(dx, m, dz, (g, 1), w_ih, m, (tb, m, g));
        }
    }
}

/// The activations of a whole forward pass, kept for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    t_len: usize,
    b_len: usize,
    /// The parameters in the padded layout the pass ran in ([`Layout::padded`]).
    params: Vec<f32>,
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
        let mut tr = Trace::default();
        self.forward_into(p, x, (t_len, b_len), states, &mut tr);
        tr
    }

    /// [`forward`](Self::forward) into `tr`, reusing its memory.
    pub fn forward_into(
        &self,
        p: &[f32],
        x: &[f32],
        (t_len, b_len): (usize, usize),
        states: &[Vec<f32>],
        tr: &mut Trace,
    ) {
        let pl = self.padded();
        self.repack(&pl, p, &mut tr.params, true);
        let p = std::mem::take(&mut tr.params);
        pl.forward_padded(&p, x, (t_len, b_len), states, (self.h1, self.h2), tr);
        tr.params = p;
    }

    /// The forward pass in this (padded) layout; `states` hold the unpadded (h1, h2) units.
    fn forward_padded(
        &self,
        p: &[f32],
        x: &[f32],
        (t_len, b_len): (usize, usize),
        states: &[Vec<f32>],
        (r1, r2): (usize, usize),
        tr: &mut Trace,
    ) {
        let (h1, h2, a) = (self.h1, self.h2, self.actions);
        let mut h10 = vec![0.0; b_len * h1];
        let mut c10 = vec![0.0; b_len * h1];
        let mut h20 = vec![0.0; b_len * h2];
        let mut c20 = vec![0.0; b_len * h2];
        for (b, s) in states.iter().enumerate().take(b_len) {
            if s.len() == 2 * (r1 + r2) {
                h10[b * h1..b * h1 + r1].copy_from_slice(&s[..r1]);
                c10[b * h1..b * h1 + r1].copy_from_slice(&s[r1..2 * r1]);
                h20[b * h2..b * h2 + r2].copy_from_slice(&s[2 * r1..2 * r1 + r2]);
                c20[b * h2..b * h2 + r2].copy_from_slice(&s[2 * r1 + r2..]);
            }
        }
        tr.t_len = t_len;
        tr.b_len = b_len;
        tr.x.clear();
        tr.x.extend_from_slice(x);
        self.l1
            .forward(p, x, (t_len, b_len), (&h10, &c10), &mut tr.l1);
        let (l1, l2) = (&tr.l1, &mut tr.l2);
        self.l2
            .forward(p, &l1.h[b_len * h1..], (t_len, b_len), (&h20, &c20), l2);
        let hw = &p[self.head_w..self.head_w + a * h2];
        let hb = &p[self.head_b..self.head_b + a];
        zeroed(&mut tr.q, t_len * b_len * a);
        for tb in 0..t_len * b_len {
            let h = &tr.l2.h[(b_len + tb) * h2..(b_len + tb + 1) * h2];
            for k in 0..a {
                tr.q[tb * a + k] = hb[k]
                    + hw[k * h2..(k + 1) * h2]
                        .iter()
                        .zip(h)
                        .map(|(w, h)| w * h)
                        .sum::<f32>();
            }
        }
    }

    /// Backpropagates ∂L/∂Q ([T][B][A]) and returns ∂L/∂parameters.
    pub fn backward(&self, p: &[f32], tr: &Trace, dq: &[f32]) -> Vec<f32> {
        let mut grad = Vec::new();
        self.backward_into(p, tr, dq, &mut grad, &mut Buffers::default());
        grad
    }

    /// [`backward`](Self::backward) into `grad`, with buffers reused from call to call.
    ///
    /// The pass runs on the parameters the forward pass kept (`p` must be those it was given).
    pub fn backward_into(
        &self,
        p: &[f32],
        tr: &Trace,
        dq: &[f32],
        grad: &mut Vec<f32>,
        buf: &mut Buffers,
    ) {
        debug_assert_eq!(p.len(), self.total);
        let pl = self.padded();
        let mut padded = std::mem::take(&mut buf.grad);
        pl.backward_padded(&tr.params, tr, dq, &mut padded, buf);
        self.repack(&pl, &padded, grad, false);
        buf.grad = padded;
    }

    fn backward_padded(
        &self,
        p: &[f32],
        tr: &Trace,
        dq: &[f32],
        grad: &mut Vec<f32>,
        buf: &mut Buffers,
    ) {
        let (h1, h2, a) = (self.h1, self.h2, self.actions);
        let (t_len, b_len) = (tr.t_len, tr.b_len);
        zeroed(grad, self.total);
        let hw = &p[self.head_w..self.head_w + a * h2];
        zeroed(&mut buf.dh2, t_len * b_len * h2);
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
                    &mut buf.dh2[tb * h2..(tb + 1) * h2],
                    d,
                    &hw[k * h2..(k + 1) * h2],
                );
            }
        }
        let x2 = &tr.l1.h[b_len * h1..];
        let dims = (t_len, b_len);
        let Buffers {
            l1, l2, dh1, dh2, ..
        } = buf;
        self.l2
            .backward(p, x2, &tr.l2, dh2, dims, grad, l2, Some(dh1));
        self.l1
            .backward(p, &tr.x, &tr.l1, dh1, dims, grad, l1, None);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_product_kernel_matches_plain_loops_at_every_edge() {
        let mut rng = protocol::rng::SplitMix64::new(3, 3);
        // Rows in blocks of 4 and a last block of 3, 2 or 1; columns in tiles of 16, 8, 4, 1.
        let sizes = [
            (1, 1, 1),
            (5, 17, 3),
            (6, 33, 5),
            (7, 96, 24),
            (9, 45, 7),
            (64, 80, 27),
            (3, 4, 0),
            (2, 29, 9),
        ];
        for (m, n, k) in sizes {
            let a: Vec<f32> = (0..m * k).map(|_| rng.symmetric(1.0) as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.symmetric(1.0) as f32).collect();
            let c0: Vec<f32> = (0..m * n).map(|_| rng.symmetric(1.0) as f32).collect();
            // A read row-major (i·k + kk) and transposed (kk·m + i) from its transpose.
            let at = transpose(&a, m, k);
            for (src, stride) in [(&a, (k, 1)), (&at, (1, m))] {
                for fma in [false, true] {
                    let mut c = c0.clone();
                    if fma {
                        gemm::<true>(&mut c, n, src, stride, &b, n, (m, n, k));
                    } else {
                        gemm::<false>(&mut c, n, src, stride, &b, n, (m, n, k));
                    }
                    for i in 0..m {
                        for j in 0..n {
                            let want: f32 = c0[i * n + j]
                                + (0..k).map(|kk| a[i * k + kk] * b[kk * n + j]).sum::<f32>();
                            assert!((c[i * n + j] - want).abs() < 1e-5, "{m}×{n}×{k} at {i},{j}");
                        }
                    }
                }
            }
        }
    }
}
