//! The radiance field: hash encoding → density MLP → (SH(direction), density features) →
//! colour MLP, with a truncated-exponential density (Instant-NGP §5.4, nerfacc's
//! `NGPRadianceField`), forward and backward by hand over chunks of samples.
//!
//! - Density MLP: `enc → hidden (ReLU) × density_hidden_layers → 16`; output 0 is the log-space
//!   density x, σ = exp(min(x − 1, 15)) (scene units⁻¹; the shift and cap as nerfacc's
//!   `trunc_exp(x − 1)`, whose gradient is the same exponential, capped so that a density can
//!   never overflow to ∞ and make a NaN).
//! - Colour MLP: `[SH₄(d) (16), density output (16)] → hidden (ReLU) × colour_hidden_layers →
//!   3`, sigmoid: colour in [0, 1].
//!
//! Parameters are one flat vector: hash tables, then density-MLP weights, then colour-MLP
//! weights. All batch work goes through the `*_block` functions, compiled once per instruction
//! set (`#[target_feature]`, chosen at run time by [`Isa::detect`]) with the matrix kernels of
//! `mlp` inlined into them. A block is a run of whole rays whose samples start at a chunk
//! boundary and are padded to whole chunks; blocks are processed in parallel and their MLP
//! gradients are summed in block order, so a step is deterministic for any thread count (it may
//! differ in the last bits between instruction sets, as FMA rounds once).

use serde::{Deserialize, Serialize};

use super::composite;
use super::hash_grid::{HashGrid, HashGridConfig};
use super::mlp::{dense_backward, dense_forward, Gemm, Mlp, CHUNK};
use super::rng::Rng;
use super::sh::{sh4, SH_DIM};

/// Outputs of the density MLP (1 log-density + 15 features; all 16 feed the colour MLP).
pub const DENSITY_OUT: usize = 16;
/// Cap of the log-density after the shift: σ ≤ e^15 ≈ 3.3e6 per scene unit.
pub const MAX_LOG_DENSITY: f32 = 15.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldConfig {
    pub grid: HashGridConfig,
    /// Width of every hidden layer (a multiple of 32).
    pub hidden_width: usize,
    pub density_hidden_layers: usize,
    pub colour_hidden_layers: usize,
}

impl Default for FieldConfig {
    /// Instant-NGP's NeRF: 16 × 2 hash features, 64-wide MLPs with 1 and 2 hidden layers.
    fn default() -> FieldConfig {
        FieldConfig {
            grid: HashGridConfig::default(),
            hidden_width: 64,
            density_hidden_layers: 1,
            colour_hidden_layers: 2,
        }
    }
}

impl FieldConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        let g = &self.grid;
        anyhow::ensure!(g.levels >= 1 && g.levels <= 64, "hash levels must be 1..=64, got {}", g.levels);
        anyhow::ensure!(
            (1..=8).contains(&g.features_per_level),
            "features per level must be 1..=8, got {}",
            g.features_per_level
        );
        anyhow::ensure!(
            (4..=24).contains(&g.log2_table_size),
            "log2 table size must be 4..=24, got {}",
            g.log2_table_size
        );
        anyhow::ensure!(
            g.base_resolution >= 1.0 && g.finest_resolution >= g.base_resolution && g.finest_resolution <= 65536.0,
            "resolutions must satisfy 1 ≤ base ≤ finest ≤ 65536, got {} and {}",
            g.base_resolution,
            g.finest_resolution
        );
        anyhow::ensure!(
            self.hidden_width >= 32 && self.hidden_width.is_multiple_of(32) && self.hidden_width <= 256,
            "hidden width must be a multiple of 32 in 32..=256, got {}",
            self.hidden_width
        );
        anyhow::ensure!(
            self.density_hidden_layers <= 4 && self.colour_hidden_layers <= 4,
            "at most 4 hidden layers an MLP"
        );
        Ok(())
    }
}

/// The instruction set the hot loops run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    Portable,
    Avx2,
    Avx512,
}

impl Isa {
    /// The best the CPU supports; `SCENE2NERF_SIMD=portable|avx2|avx512` can ask for less
    /// (benchmarks compare them). Detected once.
    pub fn detect() -> Isa {
        static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *ISA.get_or_init(|| {
            let best = best_isa();
            match std::env::var("SCENE2NERF_SIMD").as_deref() {
                Ok("portable") => Isa::Portable,
                Ok("avx2") if best != Isa::Portable => Isa::Avx2,
                _ => best,
            }
        })
    }
}

fn best_isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            return Isa::Avx2;
        }
    }
    Isa::Portable
}

/// The field's structure (parameters are passed separately).
#[derive(Clone, Debug)]
pub struct Field {
    pub config: FieldConfig,
    pub grid: HashGrid,
    pub density_mlp: Mlp,
    pub colour_mlp: Mlp,
    /// Rows of the encoding matrix: the hash output padded to a multiple of 32.
    pub enc_rows: usize,
    pub density_offset: usize,
    pub colour_offset: usize,
    pub n_params: usize,
}

/// The samples of one block of a training batch (see the module documentation), as the steady
/// and the transient field's block passes read them.
#[derive(Clone, Copy)]
pub struct BlockSamples<'a> {
    /// Unit-cube positions, a multiple of CHUNK long (padding samples sit anywhere).
    pub positions: &'a [[f32; 3]],
    /// Their hash encoding (`HashGrid::encode` with `enc_rows` rows, padding rows zero).
    pub enc: &'a [f32],
    pub t: &'a [f32],
    pub delta: &'a [f32],
    /// Per ray of the block: first sample (relative to the block) and sample count.
    pub rays: &'a [(u32, u32)],
    /// Per ray: SH encoding of its direction.
    pub sh: &'a [[f32; SH_DIM]],
}

/// One block of a training batch: its samples and per ray the target colour.
pub struct BlockInput<'a> {
    pub samples: BlockSamples<'a>,
    /// Per ray: target colour.
    pub target: &'a [[f32; 3]],
    pub background: [f32; 3],
    pub stop_transmittance: f32,
    /// ∂loss/∂(squared error sum): 1 / (3 · rays in the whole batch) for the mean squared error.
    pub loss_scale: f32,
    /// Per ray: the weight of its squared error in the loss (`error_map`'s importance weights);
    /// empty for 1 every ray.
    pub weight: &'a [f32],
}

/// What a block's forward/backward pass gives besides gradients.
#[derive(Clone, Debug, Default)]
pub struct BlockStats {
    /// Σ over rays and channels of the squared error (unweighted).
    pub squared_error: f64,
    /// Samples that contributed before early stop.
    pub used_samples: usize,
    /// Per ray of the block: its squared error summed over the channels (for `error_map`).
    pub ray_squared_error: Vec<f32>,
}

impl Field {
    pub fn new(config: &FieldConfig) -> Field {
        Field::with_outputs(config, 3)
    }

    /// A field whose colour MLP ends in `outputs` values instead of RGB (the transient field's
    /// direct response and indirect coefficients, `nerf::transient::field`); the steady
    /// training and query paths of this module assume 3.
    pub fn with_outputs(config: &FieldConfig, outputs: usize) -> Field {
        let grid = HashGrid::new(&config.grid);
        let enc_rows = grid.output_dim().div_ceil(32) * 32;
        let h = config.hidden_width;
        let mut ddims = vec![enc_rows];
        ddims.extend(std::iter::repeat_n(h, config.density_hidden_layers));
        ddims.push(DENSITY_OUT);
        let mut cdims = vec![SH_DIM + DENSITY_OUT];
        cdims.extend(std::iter::repeat_n(h, config.colour_hidden_layers));
        cdims.push(outputs);
        let density_mlp = Mlp::new(ddims);
        let colour_mlp = Mlp::new(cdims);
        let density_offset = grid.n_params();
        let colour_offset = density_offset + density_mlp.n_params();
        let n_params = colour_offset + colour_mlp.n_params();
        Field {
            config: config.clone(),
            grid,
            density_mlp,
            colour_mlp,
            enc_rows,
            density_offset,
            colour_offset,
            n_params,
        }
    }

    /// Fresh parameters for `seed`.
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        let mut p = self.grid.init_params(&mut Rng::stream(seed, 0x1417, 0));
        p.extend(self.density_mlp.init_params(&mut Rng::stream(seed, 0x1417, 1)));
        p.extend(self.colour_mlp.init_params(&mut Rng::stream(seed, 0x1417, 2)));
        debug_assert_eq!(p.len(), self.n_params);
        p
    }

    /// The MLP weights transposed (layout of `params[density_offset..]`), needed by backward.
    pub fn transposed_mlp(&self, params: &[f32]) -> Vec<f32> {
        let mut t = self.density_mlp.transposed(&params[self.density_offset..self.colour_offset]);
        t.extend(self.colour_mlp.transposed(&params[self.colour_offset..]));
        t
    }

    /// Number of MLP parameters (the length of a block's MLP gradient).
    pub fn n_mlp_params(&self) -> usize {
        self.n_params - self.density_offset
    }
}

/// σ from the density MLP's first output, and dσ/dx.
#[inline(always)]
pub fn density_activation(x: f32) -> f32 {
    (x - 1.0).min(MAX_LOG_DENSITY).exp()
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Forward through `mlp` for chunk `c`: `input` is that chunk's input matrix, `acts[l]` the
/// whole block's output buffer of layer l.
#[inline(always)]
fn mlp_forward_chunk<G: Gemm>(mlp: &Mlp, w: &[f32], input: &[f32], acts: &mut [Vec<f32>], c: usize) {
    let last = mlp.n_layers() - 1;
    for l in 0..=last {
        let (n_in, n_out) = (mlp.dims[l], mlp.dims[l + 1]);
        let wl = &w[mlp.layer_offset(l)..][..n_in * n_out];
        let (before, after) = acts.split_at_mut(l);
        let x = if l == 0 { input } else { &before[l - 1][c * n_in * CHUNK..][..n_in * CHUNK] };
        let y = &mut after[0][c * n_out * CHUNK..][..n_out * CHUNK];
        dense_forward::<G>(wl, x, y, n_in, n_out, l < last);
    }
}

/// Backward through `mlp` for chunk `c`: `dy` holds the gradient at the last layer's output
/// (pre-activation of the caller's output activation); on return `dx` holds the gradient at the
/// input. `xt` needs max_dim · CHUNK values, `scratch` 2 · max_dim · CHUNK.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn mlp_backward_chunk<G: Gemm>(
    mlp: &Mlp,
    w_t: &[f32],
    input: &[f32],
    acts: &[Vec<f32>],
    c: usize,
    dy: &mut [f32],
    dx: &mut [f32],
    dw: &mut [f32],
    xt: &mut [f32],
    scratch: &mut [f32],
) {
    let last = mlp.n_layers() - 1;
    let max_dim = *mlp.dims.iter().max().unwrap();
    let (cur, next) = scratch[..2 * max_dim * CHUNK].split_at_mut(max_dim * CHUNK);
    let (mut cur, mut next) = (cur, next);
    cur[..mlp.dims[last + 1] * CHUNK].copy_from_slice(&dy[..mlp.dims[last + 1] * CHUNK]);
    for l in (0..=last).rev() {
        let (n_in, n_out) = (mlp.dims[l], mlp.dims[l + 1]);
        let at = mlp.layer_offset(l);
        let x = if l == 0 { input } else { &acts[l - 1][c * n_in * CHUNK..][..n_in * CHUNK] };
        let y = &acts[l][c * n_out * CHUNK..][..n_out * CHUNK];
        G::transpose(x, n_in, CHUNK, xt);
        let target = if l == 0 { &mut *dx } else { &mut next[..] };
        dense_backward::<G>(
            &w_t[at..at + n_in * n_out],
            xt,
            y,
            cur,
            Some(target),
            &mut dw[at..at + n_in * n_out],
            n_in,
            n_out,
            l < last,
        );
        if l > 0 {
            std::mem::swap(&mut cur, &mut next);
        }
    }
}

/// Per-block activations.
#[derive(Default)]
pub(crate) struct Activations {
    pub(crate) enc: Vec<f32>,
    pub(crate) dens: Vec<Vec<f32>>,
    pub(crate) colour_in: Vec<f32>,
    pub(crate) colour: Vec<Vec<f32>>,
}

/// `v` as `n` copies of `x`, reusing its allocation.
#[inline(always)]
pub(crate) fn reset<T: Clone>(v: &mut Vec<T>, n: usize, x: T) {
    v.clear();
    v.resize(n, x);
}

/// `v` with length `n`, its old contents left in place: only for buffers that are then
/// written whole (matrix products, copies), where zeroing a megabyte a block is wasted work.
#[inline(always)]
pub(crate) fn fit(v: &mut Vec<f32>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    }
    v.truncate(n);
}

/// Resizes a list of per-layer buffers to `dims` (each × `n` samples); each is then written
/// whole by its layer's product.
fn fit_layers(layers: &mut Vec<Vec<f32>>, dims: &[usize], n: usize) {
    layers.resize_with(dims.len(), Vec::new);
    for (buf, &d) in layers.iter_mut().zip(dims) {
        fit(buf, d * n);
    }
}

/// A worker thread's buffers, kept between blocks and steps: a block's activations are about a
/// megabyte, and allocating them afresh each block costs page faults and TLB shootdowns (the
/// allocator hands buffers this large back to the kernel) worth ~15 % of a step.
#[derive(Default)]
pub struct BlockScratch {
    acts: Activations,
    ray_of: Vec<u32>,
    d_sigma: Vec<f32>,
    d_rgb: Vec<[f32; 3]>,
    sig: Vec<f32>,
    rgb: Vec<[f32; 3]>,
    back: BackwardScratch,
}

/// The buffers of [`backward_block`], kept in a thread's scratch.
#[derive(Default)]
pub(crate) struct BackwardScratch {
    xt: Vec<f32>,
    scratch: Vec<f32>,
    d_out: Vec<f32>,
    d_cin: Vec<f32>,
    d_dens: Vec<f32>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<BlockScratch> = std::cell::RefCell::new(BlockScratch::default());
}

/// Runs `f` with this thread's [`BlockScratch`]. (The thread-local is reached outside the
/// `#[target_feature]` functions: a closure inside one is compiled without its features.)
pub fn with_scratch<R>(f: impl FnOnce(&mut BlockScratch) -> R) -> R {
    SCRATCH.with_borrow_mut(f)
}

/// The forward pass of a block into `acts`. `enc` is the block's hash encoding when the
/// caller has it already (training encodes the whole batch at once, `HashGrid::encode_batch`);
/// otherwise it is computed into `acts.enc`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn forward_block<G: Gemm>(
    field: &Field,
    params: &[f32],
    positions: &[[f32; 3]],
    enc: Option<&[f32]>,
    sh_of: &dyn Fn(usize) -> Option<[f32; SH_DIM]>,
    with_colour: bool,
    acts: &mut Activations,
) {
    let n = positions.len();
    debug_assert!(n.is_multiple_of(CHUNK));
    let nch = n / CHUNK;
    let er = field.enc_rows;
    let Activations { enc: own_enc, dens, colour_in, colour } = acts;
    let enc: &[f32] = match enc {
        Some(e) => e,
        None => {
            fit(own_enc, nch * er * CHUNK);
            let used_rows = field.grid.output_dim();
            if er > used_rows {
                // The padding rows multiply their weights: they must be zero, whatever the
                // buffer held.
                for c in 0..nch {
                    own_enc[(c * er + used_rows) * CHUNK..(c + 1) * er * CHUNK].fill(0.0);
                }
            }
            field.grid.encode(&params[..field.density_offset], positions, own_enc, er);
            own_enc
        }
    };
    assert!(enc.len() >= nch * er * CHUNK);
    let dm = &field.density_mlp;
    fit_layers(dens, &dm.dims[1..], n);
    let dw = &params[field.density_offset..field.colour_offset];
    for c in 0..nch {
        mlp_forward_chunk::<G>(dm, dw, &enc[c * er * CHUNK..][..er * CHUNK], dens, c);
    }
    if !with_colour {
        return;
    }
    let cm = &field.colour_mlp;
    let cin = cm.dims[0];
    fit(colour_in, nch * cin * CHUNK);
    let dout = dens.last().unwrap();
    for c in 0..nch {
        let block = &mut colour_in[c * cin * CHUNK..][..cin * CHUNK];
        for j in 0..CHUNK {
            // Padding samples get a zero direction encoding.
            let sh = sh_of(c * CHUNK + j).unwrap_or([0.0; SH_DIM]);
            for (r, v) in sh.iter().enumerate() {
                block[r * CHUNK + j] = *v;
            }
        }
        block[SH_DIM * CHUNK..].copy_from_slice(&dout[c * DENSITY_OUT * CHUNK..][..DENSITY_OUT * CHUNK]);
    }
    fit_layers(colour, &cm.dims[1..], n);
    let cw = &params[field.colour_offset..];
    for c in 0..nch {
        mlp_forward_chunk::<G>(cm, cw, &colour_in[c * cin * CHUNK..][..cin * CHUNK], colour, c);
    }
}

/// σ of sample i from the activations.
#[inline(always)]
pub(crate) fn sigma_at(acts: &Activations, i: usize) -> f32 {
    let (c, j) = (i / CHUNK, i % CHUNK);
    density_activation(acts.dens.last().unwrap()[c * DENSITY_OUT * CHUNK + j])
}

#[inline(always)]
fn rgb_at(acts: &Activations, i: usize) -> [f32; 3] {
    let (c, j) = (i / CHUNK, i % CHUNK);
    let out = acts.colour.last().unwrap();
    std::array::from_fn(|k| sigmoid(out[c * 3 * CHUNK + k * CHUNK + j]))
}

/// The forward pass of a training block: marks each sample with its ray in `ray_of`
/// (`u32::MAX` for padding) and runs [`forward_block`] on the given encoding, each sample's
/// direction encoding its ray's (zero for padding).
#[inline(always)]
pub(crate) fn forward_training_block<G: Gemm>(
    field: &Field,
    params: &[f32],
    b: &BlockSamples,
    ray_of: &mut Vec<u32>,
    acts: &mut Activations,
) {
    reset(ray_of, b.positions.len(), u32::MAX);
    for (r, &(s, len)) in b.rays.iter().enumerate() {
        ray_of[s as usize..(s + len) as usize].fill(r as u32);
    }
    let sh_of = |i: usize| (ray_of[i] != u32::MAX).then(|| b.sh[ray_of[i] as usize]);
    forward_block::<G>(field, params, b.positions, Some(b.enc), &sh_of, true, acts);
}

/// The backward of a training block through both MLPs, chunk by chunk, after the caller has
/// differentiated its loss to σ (`d_sigma`, ∂L/∂x of the log-density output) and to the
/// head's outputs: `head_live(i)` says whether sample i has a head gradient, and
/// `head_gradient(c, d_out)` writes chunk c's gradient at the head's pre-activation outputs
/// (outputs × CHUNK, row-major). Writes the block's encoding gradient to `d_enc` and adds the
/// MLP gradient to `d_mlp`. A chunk whose samples all lie past their rays' early stop (or are
/// padding) has no gradient: its encoding gradient is zero and its backward is skipped.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn backward_block<G: Gemm>(
    field: &Field,
    mlp_t: &[f32],
    acts: &Activations,
    enc: &[f32],
    d_sigma: &[f32],
    head_live: impl Fn(usize) -> bool,
    head_gradient: impl Fn(usize, &mut [f32]),
    d_enc: &mut [f32],
    d_mlp: &mut [f32],
    b: &mut BackwardScratch,
) {
    let nch = d_sigma.len() / CHUNK;
    let (dm, cm) = (&field.density_mlp, &field.colour_mlp);
    let (dt, ct) = mlp_t.split_at(dm.n_params());
    let (d_dw, d_cw) = d_mlp.split_at_mut(dm.n_params());
    let er = field.enc_rows;
    let cin = cm.dims[0];
    let outputs = *cm.dims.last().unwrap();
    let max_dim = dm.dims.iter().chain(&cm.dims).copied().max().unwrap();
    let BackwardScratch { xt, scratch, d_out, d_cin, d_dens } = b;
    fit(xt, max_dim * CHUNK);
    fit(scratch, 2 * max_dim * CHUNK);
    fit(d_out, outputs * CHUNK);
    fit(d_cin, cin * CHUNK);
    fit(d_dens, DENSITY_OUT * CHUNK);
    for c in 0..nch {
        let live = (c * CHUNK..(c + 1) * CHUNK).any(|i| d_sigma[i] != 0.0 || head_live(i));
        if !live {
            d_enc[c * er * CHUNK..][..er * CHUNK].fill(0.0);
            continue;
        }
        head_gradient(c, d_out);
        mlp_backward_chunk::<G>(
            cm,
            ct,
            &acts.colour_in[c * cin * CHUNK..][..cin * CHUNK],
            &acts.colour,
            c,
            d_out,
            d_cin,
            d_cw,
            xt,
            scratch,
        );
        d_dens.copy_from_slice(&d_cin[SH_DIM * CHUNK..]);
        for j in 0..CHUNK {
            d_dens[j] += d_sigma[c * CHUNK + j];
        }
        let dx = &mut d_enc[c * er * CHUNK..][..er * CHUNK];
        mlp_backward_chunk::<G>(
            dm,
            dt,
            &enc[c * er * CHUNK..][..er * CHUNK],
            &acts.dens,
            c,
            d_dens,
            dx,
            d_dw,
            xt,
            scratch,
        );
    }
}

#[inline(always)]
fn train_block_generic<G: Gemm>(
    field: &Field,
    params: &[f32],
    mlp_t: &[f32],
    input: &BlockInput,
    d_enc: &mut [f32],
    d_mlp: &mut [f32],
    s: &mut BlockScratch,
) -> BlockStats {
    let n = input.samples.positions.len();
    let BlockScratch { acts, ray_of, d_sigma, d_rgb, sig, rgb, back } = s;
    forward_training_block::<G>(field, params, &input.samples, ray_of, acts);

    // Composite each ray and differentiate the squared error back to σ and colour.
    reset(d_sigma, n, 0.0);
    reset(d_rgb, n, [0.0; 3]);
    let mut stats = BlockStats::default();
    for (r, &(s, len)) in input.samples.rays.iter().enumerate() {
        let range = s as usize..(s + len) as usize;
        sig.clear();
        rgb.clear();
        sig.extend(range.clone().map(|i| sigma_at(acts, i)));
        rgb.extend(range.clone().map(|i| rgb_at(acts, i)));
        let out = composite::forward(
            sig,
            rgb,
            &input.samples.delta[range.clone()],
            &input.samples.t[range.clone()],
            input.background,
            input.stop_transmittance,
        );
        let mut g = [0.0f32; 3];
        let weight = input.weight.get(r).copied().unwrap_or(1.0);
        let mut ray_error = 0.0f32;
        for k in 0..3 {
            let e = out.colour[k] - input.target[r][k];
            stats.squared_error += (e * e) as f64;
            ray_error += e * e;
            g[k] = 2.0 * e * input.loss_scale * weight;
        }
        stats.ray_squared_error.push(ray_error);
        stats.used_samples += out.used;
        composite::backward(
            sig,
            rgb,
            &input.samples.delta[range.clone()],
            &out,
            g,
            &mut d_sigma[range.clone()],
            &mut d_rgb[range.clone()],
        );
        for (k, i) in range.enumerate() {
            // dσ/dx = σ (the truncated exponential's straight-through gradient).
            d_sigma[i] *= sig[k];
        }
    }

    let out_rgb = acts.colour.last().unwrap();
    let d_rgb = &*d_rgb;
    let head_gradient = |c: usize, d_out: &mut [f32]| {
        for j in 0..CHUNK {
            let i = c * CHUNK + j;
            for k in 0..3 {
                let y = sigmoid(out_rgb[c * 3 * CHUNK + k * CHUNK + j]);
                d_out[k * CHUNK + j] = d_rgb[i][k] * y * (1.0 - y);
            }
        }
    };
    let head_live = |i: usize| d_rgb[i] != [0.0; 3];
    backward_block::<G>(field, mlp_t, acts, input.samples.enc, d_sigma, head_live, head_gradient, d_enc, d_mlp, back);
    stats
}

per_isa! {
    /// Forward and backward of one training block: writes the encoding gradient of the block's
    /// samples to `d_enc` (chunk-major, `enc_rows` rows) and adds the MLP gradient to `d_mlp`.
    pub fn train_block(
        field: &Field,
        params: &[f32],
        mlp_t: &[f32],
        input: &BlockInput,
        d_enc: &mut [f32],
        d_mlp: &mut [f32],
        scratch: &mut BlockScratch
    ) -> BlockStats = train_block_generic
}

#[inline(always)]
fn query_block_generic<G: Gemm>(
    field: &Field,
    params: &[f32],
    positions: &[[f32; 3]],
    sh: &[[f32; SH_DIM]],
    sigma: &mut [f32],
    rgb: &mut [[f32; 3]],
    scratch: &mut BlockScratch,
) {
    let n = positions.len();
    let with_colour = !sh.is_empty();
    let sh_of = |i: usize| sh.get(i).copied();
    let acts = &mut scratch.acts;
    forward_block::<G>(field, params, positions, None, &sh_of, with_colour, acts);
    for i in 0..n {
        sigma[i] = sigma_at(acts, i);
        if with_colour {
            rgb[i] = rgb_at(acts, i);
        }
    }
}

per_isa! {
    /// [`query_block`] on the given scratch buffers.
    pub fn query_block_isa(
        field: &Field,
        params: &[f32],
        positions: &[[f32; 3]],
        sh: &[[f32; SH_DIM]],
        sigma: &mut [f32],
        rgb: &mut [[f32; 3]],
        scratch: &mut BlockScratch
    ) -> () = query_block_generic
}

/// Evaluates the field at `positions` (a multiple of CHUNK long): density into `sigma` and,
/// when `sh` (one SH encoding a sample) is not empty, colour into `rgb`.
pub fn query_block(
    field: &Field,
    params: &[f32],
    positions: &[[f32; 3]],
    sh: &[[f32; SH_DIM]],
    sigma: &mut [f32],
    rgb: &mut [[f32; 3]],
) {
    with_scratch(|s| query_block_isa(field, params, positions, sh, sigma, rgb, s))
}

/// The density σ at any number of unit-cube points, in parallel blocks.
pub fn query_density(field: &Field, params: &[f32], positions: &[[f32; 3]]) -> Vec<f32> {
    use rayon::prelude::*;
    const BLOCK: usize = 16 * CHUNK;
    let mut sigma = vec![0.0f32; positions.len()];
    sigma.par_chunks_mut(BLOCK).zip(positions.par_chunks(BLOCK)).for_each(|(out, pos)| {
        let padded = pos.len().div_ceil(CHUNK) * CHUNK;
        let mut p = pos.to_vec();
        p.resize(padded, [0.5; 3]);
        let mut s = vec![0.0; padded];
        query_block(field, params, &p, &[], &mut s, &mut []);
        out.copy_from_slice(&s[..pos.len()]);
    });
    sigma
}

/// Convenience: the SH encoding of a world direction.
pub fn direction_encoding(d: [f32; 3]) -> [f32; SH_DIM] {
    sh4(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> (Field, Vec<f32>) {
        let config = FieldConfig {
            grid: HashGridConfig {
                levels: 4,
                features_per_level: 2,
                log2_table_size: 10,
                base_resolution: 4.0,
                finest_resolution: 32.0,
            },
            hidden_width: 32,
            density_hidden_layers: 1,
            colour_hidden_layers: 1,
        };
        let field = Field::new(&config);
        let mut params = field.init_params(1);
        // Larger hash values than the 1e-4 initialisation so that the field varies in space.
        for p in &mut params[..field.density_offset] {
            *p *= 5000.0;
        }
        (field, params)
    }

    /// The loss of `train_block` recomputed from `query_block` (no gradients): the two paths
    /// must agree, and finite differences of it check the whole backward chain.
    fn loss(field: &Field, params: &[f32], input: &BlockInput) -> f64 {
        let n = input.samples.positions.len();
        let mut sh = vec![[0.0; SH_DIM]; n];
        for (r, &(s, len)) in input.samples.rays.iter().enumerate() {
            sh[s as usize..(s + len) as usize].fill(input.samples.sh[r]);
        }
        let mut sigma = vec![0.0; n];
        let mut rgb = vec![[0.0; 3]; n];
        query_block(field, params, input.samples.positions, &sh, &mut sigma, &mut rgb);
        let mut total = 0.0;
        for (r, &(s, len)) in input.samples.rays.iter().enumerate() {
            let range = s as usize..(s + len) as usize;
            let out = composite::forward(
                &sigma[range.clone()],
                &rgb[range.clone()],
                &input.samples.delta[range.clone()],
                &input.samples.t[range.clone()],
                input.background,
                input.stop_transmittance,
            );
            let weight = input.weight.get(r).copied().unwrap_or(1.0) as f64;
            for k in 0..3 {
                let e = (out.colour[k] - input.target[r][k]) as f64;
                total += e * e * input.loss_scale as f64 * weight;
            }
        }
        total
    }

    #[test]
    fn whole_field_gradient_matches_finite_differences() {
        let (field, params) = tiny();
        // Two rays of 40 and 50 samples along x, padded to 128 samples.
        let mut positions = Vec::new();
        let mut t = Vec::new();
        for r in 0..2 {
            let len = [40, 50][r];
            for k in 0..len {
                positions.push([0.1 + 0.8 * k as f32 / len as f32, 0.3 + 0.3 * r as f32, 0.5]);
                t.push(k as f32 * 0.02);
            }
        }
        positions.resize(128, [0.5; 3]);
        t.resize(128, 0.0);
        let delta = vec![0.02; 128];
        let rays = [(0u32, 40u32), (40, 50)];
        let sh = [sh4([0.6, 0.0, 0.8]), sh4([0.0, 1.0, 0.0])];
        let target = [[0.9, 0.1, 0.4], [0.2, 0.7, 0.5]];
        let mut enc = vec![0.0; 2 * field.enc_rows * CHUNK];
        field.grid.encode(&params[..field.density_offset], &positions, &mut enc, field.enc_rows);
        let samples = BlockSamples { positions: &positions, enc: &enc, t: &t, delta: &delta, rays: &rays, sh: &sh };
        let input = BlockInput {
            samples,
            target: &target,
            background: [0.1, 0.2, 0.3],
            stop_transmittance: 0.0,
            loss_scale: 1.0,
            // Unequal ray weights (as `error_map` gives): the gradient is the weighted loss's.
            weight: &[0.7, 1.6],
        };
        let mlp_t = field.transposed_mlp(&params);
        let mut d_enc = vec![0.0; 2 * field.enc_rows * CHUNK];
        let mut d_mlp = vec![0.0; field.n_mlp_params()];
        let stats = with_scratch(|s| train_block(&field, &params, &mlp_t, &input, &mut d_enc, &mut d_mlp, s));
        let base = loss(&field, &params, &input);
        let weighted: f64 = stats.ray_squared_error.iter().zip(input.weight).map(|(&e, &w)| (e * w) as f64).sum();
        assert!((weighted - base).abs() < 1e-5 * base.max(1e-3), "{weighted} vs {base}");
        let unweighted: f64 = stats.ray_squared_error.iter().map(|&e| e as f64).sum();
        assert!(
            (stats.squared_error - unweighted).abs() < 1e-5 * unweighted,
            "{} vs {unweighted}",
            stats.squared_error
        );
        let mut grads = vec![0.0; field.n_params];
        field.grid.backward(&positions, &d_enc, field.enc_rows, &mut grads[..field.density_offset]);
        grads[field.density_offset..].copy_from_slice(&d_mlp);

        // Central differences in f32 forward with f64 accumulation: h = 1e-2 · scale keeps the
        // f32 rounding of the loss (~1e-7 relative) small against the change; tolerance 5 % of
        // the gradient plus an absolute floor for the smallest ones.
        let mut checked = 0;
        let mut probe = |j: usize| {
            let h = 1e-2 * params[j].abs().max(0.05);
            let mut p = params.clone();
            p[j] += h;
            let up = loss(&field, &p, &input);
            p[j] -= 2.0 * h;
            let down = loss(&field, &p, &input);
            let fd = (up - down) / (2.0 * h as f64);
            let g = grads[j] as f64;
            assert!((g - fd).abs() < 0.05 * fd.abs().max(g.abs()) + 2e-4, "param {j}: backward {g} vs fd {fd}");
            checked += (g.abs() > 1e-3) as usize;
        };
        let hash_touched: Vec<usize> = (0..field.density_offset).filter(|&j| grads[j].abs() > 1e-3).collect();
        for &j in hash_touched.iter().step_by(hash_touched.len() / 15 + 1) {
            probe(j);
        }
        for j in (field.density_offset..field.n_params).step_by(97) {
            probe(j);
        }
        assert!(checked > 15, "only {checked} parameters had a gradient");
    }

    #[test]
    fn density_cannot_overflow() {
        assert!(density_activation(1e30).is_finite());
        assert_eq!(density_activation(f32::INFINITY), MAX_LOG_DENSITY.exp());
        assert!(density_activation(-1e30) == 0.0);
    }
}
