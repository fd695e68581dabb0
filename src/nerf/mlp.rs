//! The fully connected layers of the NeRF's two tiny MLPs, forward and backward by hand, and the
//! matrix kernel they all run on.
//!
//! Layout: activations are feature-major over a chunk of [`CHUNK`] samples — row r of a
//! `features × CHUNK` matrix holds feature r of every sample — so that the inner loops run
//! along samples, contiguous, one SIMD lane a sample. Weights of a layer `n_in → n_out` are
//! row-major `n_out × n_in`, without biases (tiny-cuda-nn's fully fused MLPs have none either).
//!
//! Everything is one kernel, `C (+)= A · B` with B and C of width m (a multiple of the kernel's
//! column block):
//! - forward:  Y = W · X            (A = W, B = X, m = CHUNK)
//! - input gradient: dX = Wᵀ · dY    (A = Wᵀ, B = dY)
//! - weight gradient: dW += dY · Xᵀ  (A = dY, B = Xᵀ, m = n_in)
//!
//! The kernel keeps a block of C in registers and streams A and B once: per k, a row of B is
//! loaded once and multiplied with broadcasts of the block's values of A. [`Gemm`] picks it per
//! instruction set: AVX-512 and AVX2 in intrinsics (6 × 64 floats in 24 zmm accumulators; 6 × 16
//! in 12 ymm), the portable one a 4 × 16 block as LLVM vectorises it, with separate multiply and
//! add. Callers compile the whole per-chunk work inside a `#[target_feature]` function (see
//! `field`); `cargo bench --bench nerf -- kernel` measures each (one thread, GFLOP/s: AVX2 in
//! intrinsics 70–97 where LLVM's vectorisation of the generic block gave 50–56, in one run).

/// Samples a chunk: the width of every activation matrix.
pub const CHUNK: usize = 64;

/// A matrix kernel tuned for one instruction set.
pub trait Gemm {
    /// `c[n×m] = a[n×k] · b[k×m]`, or `+=` when `accumulate`; all row-major and dense.
    fn gemm(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize, m: usize, accumulate: bool);

    /// `dst[cols × rows] = srcᵀ` (see [`transpose`]).
    #[inline(always)]
    fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
        transpose(src, rows, cols, dst)
    }
}

/// Any CPU: separate multiply and add (a fused `mul_add` without hardware FMA is a libm call).
pub struct Portable;
/// x86-64 with AVX2 and FMA.
pub struct Avx2;
/// x86-64 with AVX-512F.
pub struct Avx512;

impl Gemm for Portable {
    #[inline(always)]
    fn gemm(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize, m: usize, accumulate: bool) {
        gemm_kernel::<4, 16, false>(a, b, c, n, k, m, accumulate)
    }
}

impl Gemm for Avx2 {
    /// Only for CPUs with AVX2 and FMA (`field::Isa::detect` decides; callers run inside a
    /// function compiled for them, so the kernel inlines).
    #[inline(always)]
    fn gemm(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize, m: usize, accumulate: bool) {
        #[cfg(target_arch = "x86_64")]
        {
            debug_assert!(std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"));
            // SAFETY: the CPU has AVX2 and FMA (above); the kernel checks the slice lengths.
            unsafe { avx2::gemm(a, b, c, n, k, m, accumulate) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        gemm_kernel::<4, 16, true>(a, b, c, n, k, m, accumulate)
    }
}

impl Gemm for Avx512 {
    /// Only for CPUs with AVX-512F and FMA (`field::Isa::detect` decides; callers run inside a
    /// function compiled for them, so the kernel inlines).
    #[inline(always)]
    fn gemm(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize, m: usize, accumulate: bool) {
        #[cfg(target_arch = "x86_64")]
        {
            debug_assert!(std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma"));
            // SAFETY: the CPU has AVX-512F and FMA (above); the kernel checks the slice lengths.
            unsafe { avx512::gemm(a, b, c, n, k, m, accumulate) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        gemm_kernel::<8, 32, true>(a, b, c, n, k, m, accumulate)
    }

    #[inline(always)]
    fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if rows.is_multiple_of(16) && cols.is_multiple_of(16) {
            // SAFETY: as for `gemm`; the kernel checks the slice lengths.
            return unsafe { avx512::transpose(src, rows, cols, dst) };
        }
        transpose(src, rows, cols, dst)
    }
}

/// The register block of both intrinsics kernels, `block::<R, NV>`: `C[R × W·NV] (+)= A[R × k]
/// · B[k × W·NV]` at the given strides (row-major), W the vector's lanes. Per k, the NV vectors
/// of B's row are loaded once and multiplied with broadcasts of the R values of A, so that the
/// FMA units, not the load ports, set the pace. Expanded inside each kernel's module with that
/// instruction set's intrinsics.
#[cfg(target_arch = "x86_64")]
macro_rules! register_block {
    ($features:literal, $lanes:literal, $zero:ident, $load:ident, $store:ident, $splat:ident, $fma:ident) => {
        #[inline]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        unsafe fn block<const R: usize, const NV: usize>(
            a: *const f32,
            lda: usize,
            b: *const f32,
            ldb: usize,
            c: *mut f32,
            ldc: usize,
            k: usize,
            accumulate: bool,
        ) {
            let mut acc = [[$zero(); NV]; R];
            if accumulate {
                for r in 0..R {
                    for v in 0..NV {
                        acc[r][v] = $load(c.add(r * ldc + $lanes * v));
                    }
                }
            }
            for i in 0..k {
                let mut bv = [$zero(); NV];
                for v in 0..NV {
                    bv[v] = $load(b.add(i * ldb + $lanes * v));
                }
                for r in 0..R {
                    let av = $splat(*a.add(r * lda + i));
                    for v in 0..NV {
                        acc[r][v] = $fma(av, bv[v], acc[r][v]);
                    }
                }
            }
            for r in 0..R {
                for v in 0..NV {
                    $store(c.add(r * ldc + $lanes * v), acc[r][v]);
                }
            }
        }
    };
}

/// The AVX-512 kernel in intrinsics: LLVM's own vectorisation of [`gemm_kernel`] reloads B
/// from memory for every multiply-add (24 loads a 16 FMAs, load-bound); `register_block!`
/// does not.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    register_block!(
        "avx512f,fma",
        16,
        _mm512_setzero_ps,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        _mm512_set1_ps,
        _mm512_fmadd_ps
    );

    /// All rows of one column block of width 16·NV: blocks of R rows, then 4-, 2- and 1-row
    /// tails.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    unsafe fn columns<const R: usize, const NV: usize>(
        a: *const f32,
        b: *const f32,
        c: *mut f32,
        n: usize,
        k: usize,
        m: usize,
        col: usize,
        accumulate: bool,
    ) {
        let mut row = 0;
        while row + R <= n {
            block::<R, NV>(a.add(row * k), k, b.add(col), m, c.add(row * m + col), m, k, accumulate);
            row += R;
        }
        while row + 4 <= n {
            block::<4, NV>(a.add(row * k), k, b.add(col), m, c.add(row * m + col), m, k, accumulate);
            row += 4;
        }
        while row + 2 <= n {
            block::<2, NV>(a.add(row * k), k, b.add(col), m, c.add(row * m + col), m, k, accumulate);
            row += 2;
        }
        if row < n {
            block::<1, NV>(a.add(row * k), k, b.add(col), m, c.add(row * m + col), m, k, accumulate);
        }
    }

    /// `dst[cols × rows] = srcᵀ` in 16 × 16 tiles, each transposed in registers by the usual
    /// three rounds of shuffles (32-bit, 64-bit, 128-bit interleaves).
    ///
    /// # Safety
    /// The CPU must have AVX-512F; rows and cols must be multiples of 16.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub unsafe fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
        assert!(
            rows.is_multiple_of(16) && cols.is_multiple_of(16) && src.len() >= rows * cols && dst.len() >= rows * cols
        );
        let (s, d) = (src.as_ptr(), dst.as_mut_ptr());
        for r0 in (0..rows).step_by(16) {
            for c0 in (0..cols).step_by(16) {
                let mut r = [_mm512_setzero_ps(); 16];
                for (i, v) in r.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(s.add((r0 + i) * cols + c0));
                }
                // Round 1: t[2i], t[2i+1] interleave rows 2i and 2i+1 (32-bit, within 128-bit lanes).
                let mut t = [_mm512_setzero_ps(); 16];
                for i in 0..8 {
                    t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
                    t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
                }
                // Round 2: 64-bit interleave of pairs of pairs; u[4g + j] holds, in each 128-bit
                // lane L, column 4L + j of rows 4g .. 4g + 3.
                let mut u = [_mm512_setzero_ps(); 16];
                for g in 0..4 {
                    let (a, b, c, e) = (t[4 * g], t[4 * g + 1], t[4 * g + 2], t[4 * g + 3]);
                    let pd = |x: __m512| _mm512_castps_pd(x);
                    u[4 * g] = _mm512_castpd_ps(_mm512_unpacklo_pd(pd(a), pd(c)));
                    u[4 * g + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(pd(a), pd(c)));
                    u[4 * g + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(pd(b), pd(e)));
                    u[4 * g + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(pd(b), pd(e)));
                }
                // Round 3: gather lane L of u[j], u[4 + j], u[8 + j], u[12 + j] into column 4L + j.
                for j in 0..4 {
                    let s0 = _mm512_shuffle_f32x4::<0x88>(u[j], u[4 + j]);
                    let s1 = _mm512_shuffle_f32x4::<0xdd>(u[j], u[4 + j]);
                    let s2 = _mm512_shuffle_f32x4::<0x88>(u[8 + j], u[12 + j]);
                    let s3 = _mm512_shuffle_f32x4::<0xdd>(u[8 + j], u[12 + j]);
                    let out = [
                        (j, _mm512_shuffle_f32x4::<0x88>(s0, s2)),
                        (j + 8, _mm512_shuffle_f32x4::<0xdd>(s0, s2)),
                        (j + 4, _mm512_shuffle_f32x4::<0x88>(s1, s3)),
                        (j + 12, _mm512_shuffle_f32x4::<0xdd>(s1, s3)),
                    ];
                    for (col, v) in out {
                        _mm512_storeu_ps(d.add((c0 + col) * rows + r0), v);
                    }
                }
            }
        }
    }

    /// `c[n×m] (+)= a[n×k] · b[k×m]`, m a multiple of 32: 64-wide column blocks of 6 rows
    /// (24 accumulators + 4 B registers of the 32), then a 32-wide one of 12 rows.
    ///
    /// # Safety
    /// The CPU must have AVX-512F and FMA.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    pub unsafe fn gemm(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize, m: usize, accumulate: bool) {
        assert!(m.is_multiple_of(32) && a.len() >= n * k && b.len() >= k * m && c.len() >= n * m);
        let (a, b, c) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
        let mut col = 0;
        while col + 64 <= m {
            columns::<6, 4>(a, b, c, n, k, m, col, accumulate);
            col += 64;
        }
        if col < m {
            columns::<12, 2>(a, b, c, n, k, m, col, accumulate);
        }
    }
}

/// The AVX2 kernel in intrinsics, `register_block!` on 16 ymm registers. LLVM's vectorisation
/// of [`gemm_kernel`] reloads B for every multiply-add and keeps only 8 accumulators.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    register_block!(
        "avx2,fma",
        8,
        _mm256_setzero_ps,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        _mm256_set1_ps,
        _mm256_fmadd_ps
    );

    /// `c[n×m] (+)= a[n×k] · b[k×m]`, m a multiple of 16: 16-wide column blocks of 6 rows
    /// (12 accumulators, 2 B registers and a broadcast of the 16), then one block of the 1–5 rows left.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gemm(a: &[f32], b: &[f32], c: &mut [f32], n: usize, k: usize, m: usize, accumulate: bool) {
        assert!(m.is_multiple_of(16) && a.len() >= n * k && b.len() >= k * m && c.len() >= n * m);
        let (a, b, c) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
        for col in (0..m).step_by(16) {
            let mut row = 0;
            while row + 6 <= n {
                block::<6, 2>(a.add(row * k), k, b.add(col), m, c.add(row * m + col), m, k, accumulate);
                row += 6;
            }
            let (a, b, c) = (a.add(row * k), b.add(col), c.add(row * m + col));
            match n - row {
                5 => block::<5, 2>(a, k, b, m, c, m, k, accumulate),
                4 => block::<4, 2>(a, k, b, m, c, m, k, accumulate),
                3 => block::<3, 2>(a, k, b, m, c, m, k, accumulate),
                2 => block::<2, 2>(a, k, b, m, c, m, k, accumulate),
                1 => block::<1, 2>(a, k, b, m, c, m, k, accumulate),
                _ => {}
            }
        }
    }
}

#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `C (+)= A · B` with an R × MS register block (see the module documentation).
#[inline(always)]
fn gemm_kernel<const R: usize, const MS: usize, const FMA: bool>(
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
    n: usize,
    k: usize,
    m: usize,
    accumulate: bool,
) {
    assert!(m.is_multiple_of(MS) && a.len() >= n * k && b.len() >= k * m && c.len() >= n * m);
    for col in (0..m).step_by(MS) {
        let mut row = 0;
        while row + R <= n {
            let mut acc = [[0f32; MS]; R];
            if accumulate {
                for r in 0..R {
                    acc[r].copy_from_slice(&c[(row + r) * m + col..][..MS]);
                }
            }
            for i in 0..k {
                let bv: &[f32; MS] = b[i * m + col..][..MS].try_into().unwrap();
                for r in 0..R {
                    let av = a[(row + r) * k + i];
                    for s in 0..MS {
                        acc[r][s] = madd::<FMA>(av, bv[s], acc[r][s]);
                    }
                }
            }
            for r in 0..R {
                c[(row + r) * m + col..][..MS].copy_from_slice(&acc[r]);
            }
            row += R;
        }
        while row < n {
            let mut acc = [0f32; MS];
            if accumulate {
                acc.copy_from_slice(&c[row * m + col..][..MS]);
            }
            for i in 0..k {
                let bv: &[f32; MS] = b[i * m + col..][..MS].try_into().unwrap();
                let av = a[row * k + i];
                for s in 0..MS {
                    acc[s] = madd::<FMA>(av, bv[s], acc[s]);
                }
            }
            c[row * m + col..][..MS].copy_from_slice(&acc);
            row += 1;
        }
    }
}

/// `dst[cols × rows] = srcᵀ` for a row-major `src[rows × cols]`.
#[inline(always)]
pub fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    for r in 0..rows {
        for c in 0..cols {
            dst[c * rows + r] = src[r * cols + c];
        }
    }
}

/// A chain of dense layers `dims[0] → dims[1] → … → dims.last()`, ReLU between layers and none
/// after the last (the caller applies the output activation). Its parameters are the weight
/// matrices, one after another, in one flat slice.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub dims: Vec<usize>,
}

impl Mlp {
    pub fn new(dims: Vec<usize>) -> Mlp {
        assert!(dims.len() >= 2);
        Mlp { dims }
    }

    pub fn n_layers(&self) -> usize {
        self.dims.len() - 1
    }

    pub fn n_params(&self) -> usize {
        self.dims.windows(2).map(|w| w[0] * w[1]).sum()
    }

    /// The offset of layer l's weights in the flat slice.
    pub fn layer_offset(&self, l: usize) -> usize {
        self.dims.windows(2).take(l).map(|w| w[0] * w[1]).sum()
    }

    /// Xavier-uniform initialisation, U(±√(6/(fan_in + fan_out))), as tiny-cuda-nn does.
    pub fn init_params(&self, rng: &mut super::rng::Rng) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.n_params());
        for w in self.dims.windows(2) {
            let bound = (6.0 / (w[0] + w[1]) as f32).sqrt();
            out.extend((0..w[0] * w[1]).map(|_| (rng.uniform() * 2.0 - 1.0) * bound));
        }
        out
    }

    /// The transposed weights of every layer (for the input-gradient products), same layout.
    pub fn transposed(&self, params: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; params.len()];
        for l in 0..self.n_layers() {
            let (o, i, at) = (self.dims[l + 1], self.dims[l], self.layer_offset(l));
            transpose(&params[at..at + o * i], o, i, &mut out[at..at + o * i]);
        }
        out
    }
}

/// Forward through one layer on a chunk: `y = W · x`, then ReLU when `relu`.
#[inline(always)]
pub fn dense_forward<G: Gemm>(w: &[f32], x: &[f32], y: &mut [f32], n_in: usize, n_out: usize, relu: bool) {
    G::gemm(w, x, y, n_out, n_in, CHUNK, false);
    if relu {
        for v in &mut y[..n_out * CHUNK] {
            *v = v.max(0.0);
        }
    }
}

/// Backward through one layer on a chunk. `dy` is the gradient at the layer's output after the
/// activation; when `relu` it is masked in place by `y > 0` (ReLU's derivative). Accumulates
/// `dw += dy · xᵀ` (`xt` is x transposed, CHUNK × n_in, `scratch` is n_out × n_in) and, when
/// `dx` is given, writes `dx = Wᵀ · dy`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn dense_backward<G: Gemm>(
    w_t: &[f32],
    xt: &[f32],
    y: &[f32],
    dy: &mut [f32],
    dx: Option<&mut [f32]>,
    dw: &mut [f32],
    n_in: usize,
    n_out: usize,
    relu: bool,
) {
    if relu {
        for (g, &v) in dy[..n_out * CHUNK].iter_mut().zip(&y[..n_out * CHUNK]) {
            if v <= 0.0 {
                *g = 0.0;
            }
        }
    }
    G::gemm(dy, xt, dw, n_out, CHUNK, n_in, true);
    if let Some(dx) = dx {
        G::gemm(w_t, dy, dx, n_in, n_out, CHUNK, false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::rng::Rng;

    /// The f64 reference of one layer on one sample: y = act(W · x).
    fn layer_reference(w: &[f64], x: &[f64], n_out: usize, relu: bool) -> Vec<f64> {
        (0..n_out)
            .map(|o| {
                let s: f64 = x.iter().enumerate().map(|(i, xi)| w[o * x.len() + i] * xi).sum();
                if relu {
                    s.max(0.0)
                } else {
                    s
                }
            })
            .collect()
    }

    fn random(n: usize, rng: &mut Rng) -> Vec<f32> {
        (0..n).map(|_| rng.uniform() * 2.0 - 1.0).collect()
    }

    #[test]
    fn gemm_matches_naive_for_every_kernel() {
        let mut rng = Rng::new(1);
        for (n, k, m) in [(3, 64, 64), (16, 64, 64), (64, 32, 64), (13, 7, 32), (8, 64, 32)] {
            let a = random(n * k, &mut rng);
            let b = random(k * m, &mut rng);
            let c0 = random(n * m, &mut rng);
            let naive: Vec<f64> = (0..n * m)
                .map(|e| {
                    let (r, col) = (e / m, e % m);
                    c0[e] as f64 + (0..k).map(|i| a[r * k + i] as f64 * b[i * m + col] as f64).sum::<f64>()
                })
                .collect();
            let mut cs = [c0.clone(), c0.clone(), c0.clone()];
            Portable::gemm(&a, &b, &mut cs[0], n, k, m, true);
            if crate::nerf::field::Isa::detect() != crate::nerf::field::Isa::Portable {
                Avx2::gemm(&a, &b, &mut cs[1], n, k, m, true);
            } else {
                cs[1] = cs[0].clone();
            }
            let wide =
                cfg!(target_arch = "x86_64") && crate::nerf::field::Isa::detect() == crate::nerf::field::Isa::Avx512;
            if wide {
                Avx512::gemm(&a, &b, &mut cs[2], n, k, m, true);
            } else {
                cs[2] = cs[1].clone();
            }
            for c in &cs {
                for (x, y) in c.iter().zip(&naive) {
                    // k ≤ 64 products of values in [−1, 1] summed in f32: error ≲ 64 · 6e-8 · 8.
                    assert!((*x as f64 - y).abs() < 1e-4, "{n}×{k}×{m}");
                }
            }
        }
    }

    #[test]
    fn simd_transpose_matches_the_definition() {
        let mut rng = Rng::new(2);
        for (rows, cols) in [(16, 16), (32, 64), (64, 32), (48, 16), (3, 5)] {
            let src = random(rows * cols, &mut rng);
            let mut want = vec![0.0; rows * cols];
            for r in 0..rows {
                for c in 0..cols {
                    want[c * rows + r] = src[r * cols + c];
                }
            }
            let mut got = vec![f32::NAN; rows * cols];
            if crate::nerf::field::Isa::detect() == crate::nerf::field::Isa::Avx512 {
                Avx512::transpose(&src, rows, cols, &mut got);
                assert_eq!(got, want, "{rows}×{cols}");
            }
            Avx2::transpose(&src, rows, cols, &mut got);
            assert_eq!(got, want, "{rows}×{cols}");
        }
    }

    /// Checks one layer's backward (weights and inputs) against central differences of the f64
    /// reference, for loss = Σ g ⊙ y with random g.
    fn check_layer(n_in: usize, n_out: usize, relu: bool) {
        let mut rng = Rng::new((n_in * 31 + n_out) as u64);
        let w = random(n_out * n_in, &mut rng);
        let x = random(n_in * CHUNK, &mut rng);
        let g = random(n_out * CHUNK, &mut rng);
        let mut y = vec![0.0; n_out * CHUNK];
        dense_forward::<Portable>(&w, &x, &mut y, n_in, n_out, relu);
        let mut wt = vec![0.0; w.len()];
        transpose(&w, n_out, n_in, &mut wt);
        let mut xt = vec![0.0; x.len()];
        transpose(&x, n_in, CHUNK, &mut xt);
        let mut dy = g.clone();
        let mut dx = vec![0.0; x.len()];
        let mut dw = vec![0.0; w.len()];
        dense_backward::<Portable>(&wt, &xt, &y, &mut dy, Some(&mut dx), &mut dw, n_in, n_out, relu);

        let w64: Vec<f64> = w.iter().map(|&v| v as f64).collect();
        let loss = |w: &[f64], x: &[f64], s: usize| -> f64 {
            let ys = layer_reference(w, x, n_out, relu);
            ys.iter().enumerate().map(|(o, v)| v * g[o * CHUNK + s] as f64).sum()
        };
        let sample = |s: usize| -> Vec<f64> { (0..n_in).map(|i| x[i * CHUNK + s] as f64).collect() };
        let h = 1e-6;
        // Weight gradient: sums over the chunk's samples.
        for j in (0..w.len()).step_by(5) {
            let (mut up, mut down) = (w64.clone(), w64.clone());
            up[j] += h;
            down[j] -= h;
            let fd: f64 = (0..CHUNK).map(|s| (loss(&up, &sample(s), s) - loss(&down, &sample(s), s)) / (2.0 * h)).sum();
            // 64 samples × n_in-term f32 dot products of unit-size values: error ≲ 1e-4; a ReLU
            // kink within h of a pre-activation would break the check but has probability ~1e-5.
            assert!((dw[j] as f64 - fd).abs() < 2e-4, "dw[{j}] {} vs {fd}", dw[j]);
        }
        for s in [0, 17, 63] {
            for i in 0..n_in {
                let (mut up, mut down) = (sample(s), sample(s));
                up[i] += h;
                down[i] -= h;
                let fd = (loss(&w64, &up, s) - loss(&w64, &down, s)) / (2.0 * h);
                assert!((dx[i * CHUNK + s] as f64 - fd).abs() < 1e-4, "dx[{i}][{s}]");
            }
        }
    }

    #[test]
    fn density_layers_match_finite_differences() {
        check_layer(32, 64, true);
        check_layer(64, 16, false);
    }

    #[test]
    fn colour_layers_match_finite_differences() {
        check_layer(32, 64, true);
        check_layer(64, 64, true);
        check_layer(64, 3, false);
    }
}
