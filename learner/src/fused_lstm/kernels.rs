//! The fused kernels' arithmetic: the vectorised e^x, σ and tanh of the gates, and the
//! register-tiled matrix product every pass is built from (with FMA where the processor has it,
//! checked once at run time).

#[cfg(target_arch = "x86_64")]
pub(super) mod simd {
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

/// e^x for the gates, in arithmetic the compiler vectorises (libm's `expf` is a call per
/// element and was a sixth of an update's time). Cephes' `expf`: e^x = 2ⁿ·e^r with
/// n = round(x / ln 2) and r = x − n·ln 2 (ln 2 split in two so r is exact), e^r by its
/// degree-7 minimax polynomial on [−ln 2 / 2, ln 2 / 2]; relative error below 2·10⁻⁷.
/// x is clamped to [−87, 88] (2ⁿ stays a normal float); NaN stays NaN.
#[inline(always)]
pub(super) fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // 2ⁿ without a float-to-int conversion (which does not vectorise): n + 127 is a whole
    // number in [1, 254], and adding 2²³ puts it in the mantissa bits, exactly.
    let biased = (n + (127.0 + 8_388_608.0)).to_bits() & 0x007f_ffff;
    y * f32::from_bits(biased << 23)
}

/// `y[..] += a * x[..]`.
#[inline(always)]
pub(super) fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

#[inline(always)]
pub(super) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh x = 1 − 2 / (e^{2x} + 1): one `exp`; saturates cleanly at ±1.
#[inline(always)]
pub(super) fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

/// a·b + c, fused where the processor has FMA (chosen at compile time per kernel variant).
#[inline(always)]
pub(super) fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// The one matrix product every pass is made of: C += A·B, with C row-major (row stride
/// `ldc`), A(i, k) = a[i·ars + k·aks] (so A may be read transposed), B row-major [k][ldb];
/// C is m × n, the sum runs over k. Tiles of 4 rows × 16 columns stay in registers over
/// the whole sum, so each loaded element of B serves four multiply-adds.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn gemm<const FMA: bool>(
    c: &mut [f32],
    ldc: usize,
    a: &[f32],
    (ars, aks): (usize, usize),
    b: &[f32],
    ldb: usize,
    (m, n, k): (usize, usize, usize),
) {
    let mut i = 0;
    while i + 4 <= m {
        gemm_rows::<FMA, 4>(c, ldc, a, (ars, aks), b, ldb, (i, n, k));
        i += 4;
    }
    // The last rows in one block (each block is a pass over B).
    match m - i {
        3 => gemm_rows::<FMA, 3>(c, ldc, a, (ars, aks), b, ldb, (i, n, k)),
        2 => gemm_rows::<FMA, 2>(c, ldc, a, (ars, aks), b, ldb, (i, n, k)),
        1 => gemm_rows::<FMA, 1>(c, ldc, a, (ars, aks), b, ldb, (i, n, k)),
        _ => {}
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn gemm_rows<const FMA: bool, const MR: usize>(
    c: &mut [f32],
    ldc: usize,
    a: &[f32],
    stride: (usize, usize),
    b: &[f32],
    ldb: usize,
    (i0, n, k): (usize, usize, usize),
) {
    let mut j = 0;
    while j + 16 <= n {
        gemm_tile::<FMA, MR, 16>(c, ldc, a, stride, b, ldb, (i0, j, k));
        j += 16;
    }
    while j + 8 <= n {
        gemm_tile::<FMA, MR, 8>(c, ldc, a, stride, b, ldb, (i0, j, k));
        j += 8;
    }
    while j + 4 <= n {
        gemm_tile::<FMA, MR, 4>(c, ldc, a, stride, b, ldb, (i0, j, k));
        j += 4;
    }
    while j < n {
        gemm_tile::<FMA, MR, 1>(c, ldc, a, stride, b, ldb, (i0, j, k));
        j += 1;
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn gemm_tile<const FMA: bool, const MR: usize, const NR: usize>(
    c: &mut [f32],
    ldc: usize,
    a: &[f32],
    (ars, aks): (usize, usize),
    b: &[f32],
    ldb: usize,
    (i0, j0, k): (usize, usize, usize),
) {
    let mut acc = [[0.0f32; NR]; MR];
    for (r, acc) in acc.iter_mut().enumerate() {
        let at = (i0 + r) * ldc + j0;
        acc.copy_from_slice(&c[at..at + NR]);
    }
    if k == 0 {
        return;
    }
    // Every index the sum reads, checked once here rather than at each step of it (the
    // checks inside cost as much as the products at these sizes).
    assert!((i0 + MR - 1) * ars + (k - 1) * aks < a.len());
    assert!((k - 1) * ldb + j0 + NR <= b.len());
    for kk in 0..k {
        let bo = kk * ldb + j0;
        // SAFETY: bo + NR ≤ (k − 1)·ldb + j0 + NR ≤ b.len(), asserted above.
        let bv: &[f32; NR] = unsafe { &*b.as_ptr().add(bo).cast::<[f32; NR]>() };
        for (r, acc) in acc.iter_mut().enumerate() {
            // SAFETY: (i0 + r)·ars + kk·aks ≤ (i0 + MR − 1)·ars + (k − 1)·aks < a.len().
            let av = unsafe { *a.get_unchecked((i0 + r) * ars + kk * aks) };
            for l in 0..NR {
                acc[l] = madd::<FMA>(av, bv[l], acc[l]);
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        let at = (i0 + r) * ldc + j0;
        c[at..at + NR].copy_from_slice(acc);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vectorised_exp_keeps_to_f32_precision_and_its_range() {
        let mut worst: f64 = 0.0;
        let mut x = -87.0f32;
        while x <= 88.0 {
            let want = (x as f64).exp();
            worst = worst.max(((exp(x) as f64) - want).abs() / want);
            x += 0.001_7;
        }
        assert!(worst < 5e-7, "relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(f32::NAN).is_nan());
        // Clamped, not overflowed: finite and positive at the extremes.
        assert!(exp(1e6).is_finite() && exp(-1e6) > 0.0);
        assert!((tanh(30.0) - 1.0).abs() < 1e-7 && (tanh(-30.0) + 1.0).abs() < 1e-7);
        assert!((sigmoid(0.0) - 0.5).abs() < 1e-7);
    }
}
