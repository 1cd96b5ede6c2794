//! The network's operations on single CHW images, f32.
//!
//! The reference convolution is im2col over bands of output rows, each band
//! small enough for its column matrix to stay in L2, multiplied by
//! matrixmultiply; the bands run in parallel on rayon's pool. The fast path
//! multiplies weights packed at load with [`super::gemm`], reading the
//! padded (at stride 2, phase-split) input in place, and stride-1 3×3
//! convolutions have Winograd in [`super::winograd`]. Everything else is
//! elementwise or separable and cheap next to the convolutions.

use super::gemm::PackedA;
use rayon::prelude::*;

/// Nonlinearity applied in an op's epilogue: the graph's own.
pub use crate::model::graph::Activation;

/// A square convolution's parameters, weight in `[out, in, k, k]` layout.
#[derive(Clone, Copy, Debug)]
pub struct Conv<'a> {
    /// `out · in · k · k` values.
    pub weight: &'a [f32],
    /// `out` values, or `None` for no bias.
    pub bias: Option<&'a [f32]>,
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel size k.
    pub kernel: usize,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

impl Conv<'_> {
    /// Output height and width for an `h × w` input.
    pub fn output_size(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.pad - self.kernel) / self.stride + 1,
            (w + 2 * self.pad - self.kernel) / self.stride + 1,
        )
    }

    /// Whether this is a 1×1 stride-1 unpadded convolution: a plain matrix
    /// product with the input as B, read in place.
    pub fn is_pointwise(&self) -> bool {
        self.kernel == 1 && self.stride == 1 && self.pad == 0
    }
}

/// A raw pointer that rayon tasks share; each task writes a disjoint region.
#[derive(Clone, Copy)]
pub(super) struct SharedMut(pub(super) *mut f32);
// SAFETY: only used where every task writes a disjoint set of elements.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// Going through a method makes closures capture the whole (Send) wrapper
    /// rather than its raw-pointer field.
    pub(super) fn ptr(self) -> *mut f32 {
        self.0
    }
}

/// Column-matrix budget per band (floats): 256 Ki floats = 1 MiB, half of a
/// 2 MiB L2; measured best of 128/256/512 Ki on a Sapphire Rapids core.
const BAND_FLOATS: usize = 256 * 1024;
/// Output columns per implicit-GEMM band: 16 panels, enough to keep a
/// weight panel's reuse high, few enough that small planes still split.
const BAND_COLUMNS: usize = 256;

/// Runs `f` on this thread's buffer `key`, kept from call to call, so that a
/// frame after the first allocates no scratch: a fresh `Vec` per call (or
/// per rayon job, as `for_each_init` makes them) of a few MiB costs page
/// faults and zeroing on every frame. A nested use on the same thread (a
/// rayon task stolen while this one waits) gets a fresh one.
pub(super) fn with_scratch<T: Default, R>(
    key: &'static std::thread::LocalKey<std::cell::RefCell<T>>,
    f: impl FnOnce(&mut T) -> R,
) -> R {
    key.with(|cell| match cell.try_borrow_mut() {
        Ok(mut scratch) => f(&mut scratch),
        Err(_) => f(&mut T::default()),
    })
}

thread_local! {
    /// im2col band and packed B of [`conv2d_with`]'s bands, per worker.
    static BAND: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = Default::default();
    /// Offsets and the wide output block of [`conv2d_implicit`]'s tasks, per worker.
    static IMPLICIT_TASK: std::cell::RefCell<(Vec<usize>, Vec<f32>)> = Default::default();
    /// The padded input and depth offsets of [`conv2d_implicit`], on the calling thread.
    static IMPLICIT_INPUT: std::cell::RefCell<(Vec<f32>, Vec<usize>)> = Default::default();
    /// Row sums and the masked input or inverse counts of a sparse
    /// convolution, on the calling thread.
    static SPARSE: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = Default::default();
    /// The product of [`conv_transpose2x2`], on the calling thread.
    static TRANSPOSED: std::cell::RefCell<Vec<f32>> = Default::default();
    /// The GEMM tile and packed B of [`skip_tail`]'s bands, per worker.
    static TAIL: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = Default::default();
}

/// `out[out_channels, ho, wo] = act(conv(input[in_channels, h, w]) + bias)`.
pub fn conv2d(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    act: Activation,
    out: &mut [f32],
) {
    conv2d_with(input, h, w, conv, None, act, out)
}

/// [`conv2d`], with the weights packed at load for [`super::gemm`] when
/// `packed` is given (the fast path), else multiplied by matrixmultiply (the
/// reference path).
pub fn conv2d_with(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    packed: Option<&PackedA>,
    act: Activation,
    out: &mut [f32],
) {
    // On small planes (below 16×32 outputs) im2col is 1.2–2.3× faster in
    // isolation (`cpu_conv -- encoder`, Zen 3), but taking it there made
    // whole frames no faster on 1 thread and 5–10% slower on 2: its one band
    // runs on one worker, where the implicit GEMM splits by channel blocks.
    match (packed, conv.is_pointwise()) {
        (Some(weights), false) => conv2d_implicit_gemm(input, h, w, conv, weights, act, out),
        _ => conv2d_im2col(input, h, w, conv, packed, act, out),
    }
}

/// Panics, naming the operand, unless the slices and packed weights have
/// the sizes `conv` gives them for an `h × w` input.
fn check_conv_sizes(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    packed: Option<&PackedA>,
    out: &[f32],
) {
    let (ho, wo) = conv.output_size(h, w);
    let k_dim = conv.in_channels * conv.kernel * conv.kernel;
    assert_eq!(input.len(), conv.in_channels * h * w, "conv input size");
    assert_eq!(
        conv.weight.len(),
        conv.out_channels * k_dim,
        "conv weight size"
    );
    assert_eq!(out.len(), conv.out_channels * ho * wo, "conv output size");
    if let Some(p) = packed {
        assert_eq!(
            (p.rows(), p.depth()),
            (conv.out_channels, k_dim),
            "packed weight shape"
        );
    }
}

/// [`conv2d_with`]'s path for packed weights: the convolution as an
/// implicit GEMM ([`conv2d_implicit`]), for benchmarks and tests of the path.
pub fn conv2d_implicit_gemm(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    weights: &PackedA,
    act: Activation,
    out: &mut [f32],
) {
    check_conv_sizes(input, h, w, conv, Some(weights), out);
    conv2d_implicit(input, h, w, conv, weights, None, act, out)
}

/// [`conv2d_with`] by im2col: per band of output rows, the column matrix is
/// built (or, for a 1×1 stride-1 layer, read in place), then multiplied by
/// the packed weights when given (packing B per band), else by
/// matrixmultiply (the reference path). With packed weights it agrees with
/// [`conv2d_implicit_gemm`] bit for bit: the same microkernel sums the same
/// depths in the same order.
pub fn conv2d_im2col(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    packed: Option<&PackedA>,
    act: Activation,
    out: &mut [f32],
) {
    check_conv_sizes(input, h, w, conv, packed, out);
    let (ho, wo) = conv.output_size(h, w);
    let k_dim = conv.in_channels * conv.kernel * conv.kernel;
    let pointwise = conv.is_pointwise();
    let rows_per_band = (BAND_FLOATS / (k_dim * wo)).clamp(1, ho);
    let bands = ho.div_ceil(rows_per_band);
    let out_ptr = SharedMut(out.as_mut_ptr());
    let plane = ho * wo;

    (0..bands).into_par_iter().for_each(|band| {
        with_scratch(&BAND, |(col, packed_rhs)| {
            let r0 = band * rows_per_band;
            let r1 = (r0 + rows_per_band).min(ho);
            let n = (r1 - r0) * wo;
            let (rhs, rhs_rs): (&[f32], usize) = if pointwise {
                (&input[r0 * w..], h * w)
            } else {
                col.resize(k_dim * n, 0.0);
                im2col_band(input, h, w, conv, r0, r1, wo, col);
                (col, n)
            };
            // SAFETY: this band owns rows r0..r1 of every output channel; no other
            // task touches them, and the pointers stay inside `out` and `input`.
            unsafe {
                let dst = out_ptr.ptr().add(r0 * wo);
                match packed {
                    Some(weights) => {
                        super::gemm::pack_b(rhs, k_dim, n, rhs_rs, packed_rhs);
                        super::gemm::gemm(weights, packed_rhs, n, dst, plane);
                    }
                    None => gemm_into(
                        conv.out_channels,
                        n,
                        k_dim,
                        conv.weight.as_ptr(),
                        rhs.as_ptr(),
                        rhs_rs as isize,
                        dst,
                        plane as isize,
                        0.0,
                    ),
                }
                // Bias and activation in one pass, while the band is in cache.
                for c in 0..conv.out_channels {
                    let row = std::slice::from_raw_parts_mut(dst.add(c * plane), n);
                    let bias = conv.bias.map_or(0.0, |b| b[c]);
                    bias_activate_with(row, bias, act, packed.is_some());
                }
            }
        })
    });
}

/// A convolution as an implicit GEMM: the input is zero-padded once, and the
/// GEMM reads each im2col row straight from it, so no column matrix is
/// built or packed. At stride 1, depth (ci, ky, kx) of output row oy starts
/// at `padded[ci][oy + ky][kx]`.
///
/// A stride-s convolution is first split by phase: input pixel
/// (s·i + a, s·j + b) goes to plane (a, b) at (i, j), so that every tap of
/// the kernel reads one phase plane at stride 1, and the product is the same
/// implicit GEMM over the taps' offsets into those planes ([`PhaseSplit`]).
/// The split is one pass over the input, where im2col wrote k²/s² times the
/// input and packing copied it again.
///
/// Output rows are computed on the padded width, so that a band of rows is
/// one GEMM of rows × wq columns read in place; the wq − wo columns past each
/// row (which read across the padding into the next row) are dropped. On a
/// small plane, such as ResNet's 8×16 decoder input with 18 MiB of weights,
/// the work is also split by blocks of output channels: a split by rows
/// alone made every row's GEMM read all the weights from memory again.
#[allow(clippy::too_many_arguments)]
fn conv2d_implicit(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    weights: &PackedA,
    sparsity: Option<Sparsity<'_>>,
    act: Activation,
    out: &mut [f32],
) {
    let (ho, wo) = conv.output_size(h, w);
    let split = PhaseSplit::new(conv, ho, wo);
    let (hq, wq) = (split.height, split.width);
    let rows_per_band = (BAND_COLUMNS / wq).clamp(1, ho);
    let bands = ho.div_ceil(rows_per_band);
    // Blocks of output channels: all in one on a plane with bands enough,
    // else L2 blocks, and with several workers enough blocks for two tasks
    // each (whole panels of MR rows). One block of up to 96 channels left a
    // small plane's layer to one worker: at 2 threads PyD-Net's 8×16 layers
    // were slower than at 1. One worker gains nothing from more blocks, and
    // each reads the input again.
    let threads = rayon::current_num_threads();
    let tasks = 2 * threads;
    let block_rows = if bands >= tasks {
        conv.out_channels
    } else if threads == 1 {
        super::gemm::ROW_BLOCK.min(conv.out_channels)
    } else {
        let blocks = tasks.div_ceil(bands);
        conv.out_channels
            .div_ceil(blocks)
            .next_multiple_of(super::gemm::MR)
            .min(super::gemm::ROW_BLOCK)
    };
    let blocks = conv.out_channels.div_ceil(block_rows);
    let plane = ho * wo;
    let out_ptr = SharedMut(out.as_mut_ptr());
    with_scratch(&IMPLICIT_INPUT, |(padded, depth)| {
        // The last band reads up to k + NR values past the padded planes.
        let planes = conv.in_channels * split.phase_count() * split.phase_count();
        let filled = planes * hq * wq;
        padded.resize(filled + conv.kernel + super::gemm::NR, 0.0);
        padded[filled..].fill(0.0);
        split.fill(input, h, w, sparsity.map(|s| s.mask), &mut padded[..filled]);
        depth.clear();
        depth.extend(split.offsets(conv.in_channels));
        let (padded, depth) = (&*padded, &*depth);
        (0..bands * blocks).into_par_iter().for_each(|task| {
            let (band, block) = (task / blocks, task % blocks);
            let channels = block * block_rows..((block + 1) * block_rows).min(conv.out_channels);
            with_scratch(&IMPLICIT_TASK, |(offsets, wide)| {
                let oy0 = band * rows_per_band;
                let rows = rows_per_band.min(ho - oy0);
                let n = rows * wq;
                offsets.clear();
                offsets.extend(depth.iter().map(|d| d + oy0 * wq));
                wide.resize(channels.len() * n, 0.0);
                // SAFETY: `wide` holds channels.len() rows of n; this task alone
                // writes rows oy0.. oy0 + rows of output channels `channels`.
                unsafe {
                    super::gemm::gemm_rows(
                        weights,
                        channels.clone(),
                        padded,
                        offsets,
                        n,
                        wide.as_mut_ptr(),
                        n,
                    );
                    for (c, computed) in channels.zip(wide.chunks_exact(n)) {
                        let bias = conv.bias.map_or(0.0, |b| b[c]);
                        for (y, src) in computed.chunks_exact(wq).enumerate() {
                            let at = c * plane + (oy0 + y) * wo;
                            let row = std::slice::from_raw_parts_mut(out_ptr.ptr().add(at), wo);
                            row.copy_from_slice(&src[..wo]);
                            if let Some(sparsity) = sparsity {
                                let inverse = &sparsity.inverse[(oy0 + y) * wo..][..wo];
                                for (v, r) in row.iter_mut().zip(inverse) {
                                    *v *= r;
                                }
                            }
                            bias_activate_with(row, bias, act, true);
                        }
                    }
                }
            })
        });
    });
}

/// What turns [`conv2d_implicit`] into a sparsity-invariant convolution.
#[derive(Clone, Copy)]
struct Sparsity<'a> {
    /// The input's validity mask, one plane: multiplies every channel.
    mask: &'a [f32],
    /// `1 / max(window count, 1)` per output pixel, before the bias.
    inverse: &'a [f32],
}

/// How [`conv2d_implicit`] lays out a stride-s input so that each kernel tap
/// reads it at stride 1: per input channel, one zero-padded `height × width`
/// plane for each pair of phases (a, b) that some tap reads (all s² of them
/// for k ≥ s; one for a 1×1 stride-2 projection). At stride 1 this is the
/// plain padded input.
///
/// Tap ky reads input row s·oy + ky − p, which is row oy + ⌊(ky − p)/s⌋ of
/// phase (ky − p) mod s; the planes start at the lowest such shift, so that
/// every offset is non-negative.
struct PhaseSplit {
    stride: usize,
    kernel: usize,
    pad: usize,
    /// The lowest shift ⌊−p/s⌋ (≤ 0): plane row 0 is phase row `lowest`.
    lowest: isize,
    /// The phases some tap reads along either axis, as a bit set (so that a
    /// call allocates nothing; strides stay far below 64).
    phases: u64,
    height: usize,
    width: usize,
}

impl PhaseSplit {
    fn new(conv: &Conv<'_>, ho: usize, wo: usize) -> PhaseSplit {
        let (s, k, p) = (
            conv.stride as isize,
            conv.kernel as isize,
            conv.pad as isize,
        );
        let taps = -p..k - p;
        let lowest = (-p).div_euclid(s);
        let span = ((k - 1 - p).div_euclid(s) - lowest) as usize;
        assert!(conv.stride <= 64, "stride {} above 64", conv.stride);
        let phases = taps.fold(0u64, |set, t| set | 1 << t.rem_euclid(s));
        PhaseSplit {
            stride: conv.stride,
            kernel: conv.kernel,
            pad: conv.pad,
            lowest,
            phases,
            height: ho + span,
            width: wo + span,
        }
    }

    /// How many phases some tap reads, along either axis.
    fn phase_count(&self) -> usize {
        self.phases.count_ones() as usize
    }

    /// The phases some tap reads, in order.
    fn phases(&self) -> impl Iterator<Item = usize> + Clone + '_ {
        (0..self.stride).filter(|&a| self.phases >> a & 1 == 1)
    }

    /// Writes the planes of `input` (`[channels, h, w]`, times `mask` per
    /// pixel when given) into `padded`, which holds exactly all of them;
    /// channels in parallel, each zeroing its own planes' borders.
    fn fill(&self, input: &[f32], h: usize, w: usize, mask: Option<&[f32]>, padded: &mut [f32]) {
        let (s, plane) = (self.stride, self.height * self.width);
        let source = |phase: usize, index: usize| {
            let at = s as isize * (index as isize + self.lowest) + phase as isize;
            usize::try_from(at).ok()
        };
        let per_channel = plane * self.phase_count() * self.phase_count();
        padded
            .par_chunks_exact_mut(per_channel)
            .zip(input.par_chunks_exact(h * w))
            .for_each(|(planes, channel)| {
                planes.fill(0.0);
                let mut planes = planes.chunks_exact_mut(plane);
                for a in self.phases() {
                    for b in self.phases() {
                        let dst = planes.next().expect("a plane per pair of phases");
                        // The columns of phase b that fall inside the image.
                        let inside = |j: &usize| source(b, *j).is_some_and(|x| x < w);
                        let Some(first) = (0..self.width).find(inside) else {
                            continue;
                        };
                        let x0 = source(b, first).expect("found above");
                        let count = (self.width - first).min((w - x0).div_ceil(s));
                        for (i, dst_row) in dst.chunks_exact_mut(self.width).enumerate() {
                            let Some(y) = source(a, i).filter(|&y| y < h) else {
                                continue;
                            };
                            let dst = &mut dst_row[first..first + count];
                            let src = channel[y * w + x0..(y + 1) * w].iter().step_by(s);
                            match mask {
                                Some(mask) => {
                                    let m = mask[y * w + x0..(y + 1) * w].iter().step_by(s);
                                    for ((d, v), m) in dst.iter_mut().zip(src).zip(m) {
                                        *d = v * m;
                                    }
                                }
                                None if s == 1 => {
                                    dst.copy_from_slice(&channel[y * w + x0..][..count])
                                }
                                None => {
                                    for (d, v) in dst.iter_mut().zip(src) {
                                        *d = *v;
                                    }
                                }
                            }
                        }
                    }
                }
            });
    }

    /// The offset into the planes of each GEMM depth (ci, ky, kx), in the
    /// packed weights' order, for output row 0.
    fn offsets(&self, in_channels: usize) -> impl Iterator<Item = usize> + '_ {
        let (s, k, p) = (self.stride as isize, self.kernel, self.pad as isize);
        let np = self.phase_count();
        let plane = self.height * self.width;
        let tap = move |t: usize| {
            let t = t as isize - p;
            // The phase's rank among those with planes.
            let phase = (self.phases & ((1 << t.rem_euclid(s)) - 1)).count_ones() as usize;
            (phase, (t.div_euclid(s) - self.lowest) as usize)
        };
        (0..in_channels).flat_map(move |ci| {
            (0..k).flat_map(move |ky| {
                (0..k).map(move |kx| {
                    let ((a, dy), (b, dx)) = (tap(ky), tap(kx));
                    ((ci * np + a) * np + b) * plane + dy * self.width + dx
                })
            })
        })
    }
}

/// `v = act(v + bias)` over a row, the activation chosen once, not per value.
pub fn bias_activate(row: &mut [f32], bias: f32, act: Activation) {
    bias_activate_with(row, bias, act, false)
}

/// [`bias_activate`]; with `fast`, ELU takes [`fast_elu`] (the fast path's).
pub fn bias_activate_with(row: &mut [f32], bias: f32, act: Activation, fast: bool) {
    fn each(row: &mut [f32], f: impl Fn(f32) -> f32) {
        row.iter_mut().for_each(|v| *v = f(*v));
    }
    match act {
        Activation::Linear => each(row, |v| v + bias),
        Activation::Relu => each(row, |v| (v + bias).max(0.0)),
        Activation::LeakyRelu => each(row, |v| Activation::LeakyRelu.apply(v + bias)),
        Activation::Elu if fast => each(row, |v| fast_elu(v + bias)),
        other => each(row, |v| other.apply(v + bias)),
    }
}

/// ELU (α = 1) with eˣ − 1 computed branch-free, so that a loop of it
/// vectorises; within 2e-7 of `exp_m1` over x ≤ 0. libm's `exp_m1` is a
/// scalar call of ~20 ns, which made the activation of Monodepth's residual
/// sums cost as much as their convolutions.
#[inline(always)]
pub fn fast_elu(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let t = x.clamp(-87.0, 0.0);
    // t = k·ln2 + r with k = round(t·log2 e) (t ≤ 0: truncating t·log2 e − ½
    // rounds to nearest) and |r| ≤ ln2 / 2.
    let k = (t * LOG2_E - 0.5) as i32;
    let kf = k as f32;
    let r = t - kf * LN2_HI - kf * LN2_LO;
    // eʳ − 1 by its Taylor series to r⁷ (error below 2e-8 at |r| ≤ 0.35).
    let p = r + r
        * r
        * (0.5
            + r * (1.0 / 6.0
                + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0))))));
    let scale = f32::from_bits(((k + 127) as u32) << 23);
    let em1 = scale * p + (scale - 1.0);
    if x > 0.0 {
        x
    } else {
        crate::model::graph::ELU_ALPHA * em1
    }
}

/// `c[m × n] = a[m × k] · b[k × n] + beta · c`, each operand given as a
/// pointer with its row and column strides (`c`'s columns are unit-strided).
/// Single-threaded: the callers parallelise over bands or tiles.
///
/// matrixmultiply rather than `gemm`: on these shapes (m of 8–512, k of
/// 27–4608) it measured 1.3–1.7× faster on the AVX-512 Xeon of CI, where
/// `gemm`'s AVX-512 kernels need a nightly compiler (docs/cpu.md).
///
/// # Safety
/// The pointers must address matrices of these sizes and strides, and `c`
/// must not overlap the inputs.
pub(super) unsafe fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: (*const f32, isize, isize),
    b: (*const f32, isize, isize),
    c: (*mut f32, isize),
    beta: f32,
) {
    // SAFETY: forwarded from the caller.
    unsafe {
        matrixmultiply::sgemm(
            m, k, n, 1.0, a.0, a.1, a.2, b.0, b.1, b.2, beta, c.0, c.1, 1,
        );
    }
}

/// `dst[m × n] = weight[m × k] · rhs[k × n] + beta · dst`, all row-major with
/// unit column stride; `rhs_rs` and `dst_rs` are the row strides.
///
/// # Safety
/// As [`sgemm`].
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    weight: *const f32,
    rhs: *const f32,
    rhs_rs: isize,
    dst: *mut f32,
    dst_rs: isize,
    beta: f32,
) {
    // SAFETY: forwarded from the caller.
    unsafe {
        sgemm(
            m,
            k,
            n,
            (weight, k as isize, 1),
            (rhs, rhs_rs, 1),
            (dst, dst_rs),
            beta,
        )
    }
}

/// Fills `col[(ci·k + ky)·k + kx][j]` for the output rows `r0..r1` (j = pixel in band).
#[allow(clippy::too_many_arguments)]
fn im2col_band(
    input: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    r0: usize,
    r1: usize,
    wo: usize,
    col: &mut [f32],
) {
    let k = conv.kernel;
    let n = (r1 - r0) * wo;
    let (s, p) = (conv.stride as isize, conv.pad as isize);
    for ci in 0..conv.in_channels {
        let plane = &input[ci * h * w..(ci + 1) * h * w];
        for ky in 0..k {
            for kx in 0..k {
                let row = &mut col[((ci * k + ky) * k + kx) * n..][..n];
                for (band_y, oy) in (r0..r1).enumerate() {
                    let dst = &mut row[band_y * wo..(band_y + 1) * wo];
                    let iy = oy as isize * s + ky as isize - p;
                    if iy < 0 || iy >= h as isize {
                        dst.fill(0.0);
                        continue;
                    }
                    let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                    let dx = kx as isize - p;
                    if s == 1 {
                        // Contiguous copy with zeros where the window leaves the image.
                        let lo = (-dx).clamp(0, wo as isize) as usize;
                        let hi = (w as isize - dx).clamp(0, wo as isize) as usize;
                        dst[..lo].fill(0.0);
                        if hi > lo {
                            let start = (lo as isize + dx) as usize;
                            dst[lo..hi].copy_from_slice(&src[start..start + (hi - lo)]);
                        }
                        dst[hi.max(lo)..].fill(0.0);
                    } else {
                        for (ox, d) in dst.iter_mut().enumerate() {
                            let ix = ox as isize * s + dx;
                            *d = if ix >= 0 && ix < w as isize {
                                src[ix as usize]
                            } else {
                                0.0
                            };
                        }
                    }
                }
            }
        }
    }
}

/// Sum of a one-channel map over the k×k window around each pixel (zero outside).
pub fn box_sum(map: &[f32], h: usize, w: usize, k: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; h * w];
    box_sum_into(map, h, w, k, &mut Vec::new(), &mut out);
    out
}

/// [`box_sum`] into `out`, with `rows` (the horizontal sums) as scratch.
///
/// Both passes are running sums, one add and one subtract per pixel at any
/// k (a sum per window cost k per pixel, and the 9×9 layer's two counts were
/// a millisecond of a frame). On the masks it serves, values of 0 and 1,
/// every partial sum is a small integer, so the result is exact.
pub fn box_sum_into(
    map: &[f32],
    h: usize,
    w: usize,
    k: usize,
    rows: &mut Vec<f32>,
    out: &mut [f32],
) {
    let r = k / 2;
    assert_eq!(map.len(), h * w, "box sum input size");
    assert_eq!(out.len(), h * w, "box sum output size");
    rows.resize(h * w, 0.0);
    // Along each row: the window of x is [x − r, x + r] inside the row.
    for (src, dst) in map.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
        let mut sum: f32 = src[..r.min(w)].iter().sum();
        for (x, d) in dst.iter_mut().enumerate() {
            if let Some(v) = src.get(x + r) {
                sum += v;
            }
            if x > r {
                sum -= src[x - r - 1];
            }
            *d = sum;
        }
    }
    // Down the columns, a row at a time: out[y] = out[y − 1] + rows[y + r] − rows[y − r − 1].
    let (first, rest) = out.split_at_mut(w.min(h * w));
    first.fill(0.0);
    for row in rows.chunks_exact(w).take(r + 1) {
        for (d, v) in first.iter_mut().zip(row) {
            *d += v;
        }
    }
    let mut previous: &[f32] = first;
    for (i, dst) in rest.chunks_exact_mut(w).enumerate() {
        let y = i + 1;
        dst.copy_from_slice(previous);
        if y + r < h {
            for (d, v) in dst.iter_mut().zip(&rows[(y + r) * w..][..w]) {
                *d += v;
            }
        }
        if y > r {
            for (d, v) in dst.iter_mut().zip(&rows[(y - r - 1) * w..][..w]) {
                *d -= v;
            }
        }
        previous = dst;
    }
}

/// The mask after a k×k sparse convolution: `min(box_sum(mask), 1)`, into `out`.
pub fn mask_dilate_into(mask: &[f32], h: usize, w: usize, k: usize, out: &mut [f32]) {
    with_scratch(&SPARSE, |(rows, _)| box_sum_into(mask, h, w, k, rows, out));
    for m in out {
        *m = m.min(1.0);
    }
}

/// `1 / max(cnt, 1)` per pixel, for `cnt` the window count of `mask`: one
/// reciprocal per pixel, shared by a sparse convolution's channels.
fn inverse_counts(
    mask: &[f32],
    h: usize,
    w: usize,
    k: usize,
    rows: &mut Vec<f32>,
    out: &mut Vec<f32>,
) {
    out.resize(h * w, 0.0);
    box_sum_into(mask, h, w, k, rows, out);
    for c in out.iter_mut() {
        *c = 1.0 / c.max(1.0);
    }
}

/// One sparsity-invariant convolution (Uhrig et al. 2017), stride 1, padding k/2.
///
/// `y_c = Σ W[c,ci]·x[ci]·m / max(cnt, 1) + b_c` with `cnt` the mask's window
/// sum, written into `out`; the next mask is [`mask_dilate_into`]'s. The
/// reference path: the masked input is written out and multiplied by the
/// plain [`conv2d`] (`conv` without its bias, which comes as `bias`), then
/// divided; [`sparse_conv_packed`] fuses the whole layer.
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv(
    input: &[f32],
    mask: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    bias: &[f32],
    act: Activation,
    out: &mut [f32],
) {
    let plane = h * w;
    assert!(conv.bias.is_none() && conv.stride == 1 && conv.pad == conv.kernel / 2);
    with_scratch(&SPARSE, |(rows, masked)| {
        masked.resize(input.len(), 0.0);
        masked
            .par_chunks_mut(plane)
            .zip(input.par_chunks(plane))
            .for_each(|(dst, src)| {
                for ((d, x), m) in dst.iter_mut().zip(src).zip(mask) {
                    *d = x * m;
                }
            });
        conv2d(masked, h, w, conv, Activation::Linear, out);
        inverse_counts(mask, h, w, conv.kernel, rows, masked);
        let inverse = &*masked;
        out.par_chunks_mut(plane).zip(bias).for_each(|(ch, &b)| {
            for (v, &r) in ch.iter_mut().zip(inverse) {
                *v *= r;
            }
            bias_activate(ch, b, act);
        });
    });
}

/// [`sparse_conv`] in one pass on the fast path, `conv` carrying the bias:
/// the mask is applied as the implicit GEMM pads the input, and the division
/// by the window count joins the bias and activation in its epilogue, so
/// the masked input is never written out and the output is read once.
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_packed(
    input: &[f32],
    mask: &[f32],
    h: usize,
    w: usize,
    conv: &Conv<'_>,
    weights: &PackedA,
    act: Activation,
    out: &mut [f32],
) {
    assert!(conv.stride == 1 && conv.pad == conv.kernel / 2);
    assert_eq!(mask.len(), h * w, "sparse mask size");
    with_scratch(&SPARSE, |(rows, inverse)| {
        inverse_counts(mask, h, w, conv.kernel, rows, inverse);
        conv2d_implicit(
            input,
            h,
            w,
            conv,
            weights,
            Some(Sparsity { mask, inverse }),
            act,
            out,
        )
    });
}

/// [`sparse_conv`] from raw weights: the layer's output and the next mask.
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_reference(
    input: &[f32],
    mask: &[f32],
    h: usize,
    w: usize,
    weight: &[f32],
    bias: &[f32],
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    act: Activation,
) -> (Vec<f32>, Vec<f32>) {
    let conv = Conv {
        weight,
        bias: None,
        in_channels,
        out_channels,
        kernel,
        stride: 1,
        pad: kernel / 2,
    };
    let mut out = vec![0.0; out_channels * h * w];
    sparse_conv(input, mask, h, w, &conv, bias, act, &mut out);
    let mut next = vec![0.0; h * w];
    mask_dilate_into(mask, h, w, kernel, &mut next);
    (out, next)
}

/// [`conv_transpose2x2`] on the fast path: `weights` is the weight packed
/// at load as the `(out · 4) × in` matrix A[(co·2 + dy)·2 + dx][ci]. Bands of
/// input rows, a few per thread, each multiply their own pixels and write
/// their own output rows, so both the product and the scatter run in
/// parallel (the reference's single matrixmultiply call and serial scatter
/// took 2–3× onnxruntime's time on PyD-Net's decoder).
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2x2_packed(
    input: &[f32],
    h: usize,
    w: usize,
    weights: &PackedA,
    bias: &[f32],
    out_channels: usize,
    act: Activation,
    out: &mut [f32],
) {
    let (taps, plane) = (out_channels * 4, h * w);
    assert_eq!(weights.rows(), taps, "packed transposed weight rows");
    assert_eq!(
        input.len(),
        weights.depth() * plane,
        "transposed conv input size"
    );
    assert_eq!(out.len(), taps * plane, "transposed conv output size");
    let rows_per_band = h.div_ceil(4 * rayon::current_num_threads()).max(1);
    let out_ptr = SharedMut(out.as_mut_ptr());
    (0..h.div_ceil(rows_per_band))
        .into_par_iter()
        .for_each(|band| {
            with_scratch(&BAND, |(product, packed_rhs)| {
                let (y0, y1) = (band * rows_per_band, ((band + 1) * rows_per_band).min(h));
                let n = (y1 - y0) * w;
                product.resize(taps * n, 0.0);
                super::gemm::pack_b(&input[y0 * w..], weights.depth(), n, plane, packed_rhs);
                // SAFETY: `product` holds taps rows of n.
                unsafe { super::gemm::gemm(weights, packed_rhs, n, product.as_mut_ptr(), n) };
                // SAFETY: output rows 2·y0.. 2·y1 of every channel belong to this band alone.
                unsafe {
                    scatter_taps(
                        product,
                        y0..y1,
                        h,
                        w,
                        &bias[..out_channels],
                        act,
                        out_ptr.ptr(),
                    )
                };
            })
        });
}

/// 2×2 stride-2 transposed convolution (PyTorch ConvTranspose2d), weight `[in, out, 2, 2]`.
///
/// Writes `act(y)` of shape `[out, 2h, 2w]` into `out`.
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2x2(
    input: &[f32],
    h: usize,
    w: usize,
    weight: &[f32],
    bias: &[f32],
    in_channels: usize,
    out_channels: usize,
    act: Activation,
    out: &mut [f32],
) {
    assert_eq!(
        out.len(),
        out_channels * 4 * h * w,
        "transposed conv output size"
    );
    let taps = out_channels * 4;
    with_scratch(&TRANSPOSED, |tmp| {
        tmp.resize(taps * h * w, 0.0);
        // Row r = (co·2 + dy)·2 + dx of the product is weight[ci][r] against input[ci]:
        // the weight read transposed, through strides.
        // SAFETY: tmp is taps × hw; weight is [in][taps] read transposed; input is in × hw.
        unsafe {
            sgemm(
                taps,
                in_channels,
                h * w,
                (weight.as_ptr(), 1, taps as isize),
                (input.as_ptr(), (h * w) as isize, 1),
                (tmp.as_mut_ptr(), (h * w) as isize),
                0.0,
            );
        }
        // SAFETY: `out` is the whole output (checked above), written here alone.
        unsafe {
            scatter_taps(
                tmp,
                0..h,
                h,
                w,
                &bias[..out_channels],
                act,
                out.as_mut_ptr(),
            )
        };
    })
}

/// The output of a 2×2 stride-2 transposed convolution from its product:
/// `product` holds, for the input rows `rows`, one row of `rows.len() · w`
/// values per tap r = (co·2 + dy)·2 + dx, and input pixel (y, x) of tap r
/// becomes `act(value + bias[co])` at output pixel (2y + dy, 2x + dx) of
/// channel co.
///
/// # Safety
/// `out` must point at the whole `[bias.len(), 2h, 2w]` output, and nothing
/// else may access output rows 2·rows.start.. 2·rows.end of any channel
/// meanwhile.
unsafe fn scatter_taps(
    product: &[f32],
    rows: std::ops::Range<usize>,
    h: usize,
    w: usize,
    bias: &[f32],
    act: Activation,
    out: *mut f32,
) {
    let (n, wo) = (rows.len() * w, 2 * w);
    assert_eq!(
        product.len(),
        bias.len() * 4 * n,
        "transposed conv product size"
    );
    for (co, &b) in bias.iter().enumerate() {
        for dy in 0..2 {
            for dx in 0..2 {
                let r = (co * 2 + dy) * 2 + dx;
                for (y, src) in rows
                    .clone()
                    .zip(product[r * n..(r + 1) * n].chunks_exact(w))
                {
                    // SAFETY: row 2y + dy of channel co is inside the output, and
                    // the caller gives this call those rows alone.
                    let dst_row = unsafe {
                        std::slice::from_raw_parts_mut(out.add((co * 2 * h + 2 * y + dy) * wo), wo)
                    };
                    for (d, &v) in dst_row[dx..].iter_mut().step_by(2).zip(src) {
                        *d = act.apply(v + b);
                    }
                }
            }
        }
    }
}

/// Source index pairs and weights for bilinear ×2 upsampling of one axis
/// (half-pixel centres, edge clamp: PyTorch `align_corners=False`).
fn upsample_taps(n: usize) -> Vec<(usize, usize, f32)> {
    (0..2 * n)
        .map(|o| {
            let src = ((o as f32 + 0.5) * 0.5 - 0.5).max(0.0);
            let i0 = src as usize;
            let i1 = (i0 + 1).min(n - 1);
            (i0, i1, src - i0 as f32)
        })
        .collect()
}

/// Bilinear ×2 upsampling of `channels` planes of `h × w`.
pub fn upsample2x(input: &[f32], channels: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; channels * 4 * h * w];
    upsample2x_into(input, channels, h, w, &mut out);
    out
}

/// [`upsample2x`] into `out` (`channels × 2h × 2w`).
pub fn upsample2x_into(input: &[f32], channels: usize, h: usize, w: usize, out: &mut [f32]) {
    let ty = upsample_taps(h);
    let tx = upsample_taps(w);
    let (ho, wo) = (2 * h, 2 * w);
    assert_eq!(out.len(), channels * ho * wo, "upsampled size");
    out.par_chunks_mut(wo).enumerate().for_each(|(row, dst)| {
        let c = row / ho;
        let (y0, y1, fy) = ty[row % ho];
        let r0 = &input[(c * h + y0) * w..][..w];
        let r1 = &input[(c * h + y1) * w..][..w];
        for (d, &(x0, x1, fx)) in dst.iter_mut().zip(&tx) {
            let top = r0[x0] + (r0[x1] - r0[x0]) * fx;
            let bottom = r1[x0] + (r1[x1] - r1[x0]) * fx;
            *d = top + (bottom - top) * fy;
        }
    });
}

/// Nearest ×2 upsampling of `channels` planes of `h × w`: each pixel repeated 2×2.
pub fn upsample2x_nearest(input: &[f32], channels: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; channels * 4 * h * w];
    upsample2x_nearest_into(input, channels, h, w, &mut out);
    out
}

/// [`upsample2x_nearest`] into `out` (`channels × 2h × 2w`).
pub fn upsample2x_nearest_into(
    input: &[f32],
    channels: usize,
    h: usize,
    w: usize,
    out: &mut [f32],
) {
    let (ho, wo) = (2 * h, 2 * w);
    assert_eq!(out.len(), channels * ho * wo, "upsampled size");
    out.par_chunks_mut(wo).enumerate().for_each(|(row, dst)| {
        let (c, y) = (row / ho, (row % ho) / 2);
        let src = &input[(c * h + y) * w..][..w];
        for (pair, &v) in dst.chunks_exact_mut(2).zip(src) {
            pair.fill(v);
        }
    });
}

/// k×k max pooling with stride `stride` over each plane zero-padded by
/// `pad` (zeros, not −∞: padding takes part in the maximum, as Monodepth's).
pub fn max_pool(
    input: &[f32],
    channels: usize,
    h: usize,
    w: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
) -> Vec<f32> {
    let ho = (h + 2 * pad - kernel) / stride + 1;
    let wo = (w + 2 * pad - kernel) / stride + 1;
    let mut out = vec![0.0f32; channels * ho * wo];
    max_pool_into(input, channels, h, w, (kernel, stride, pad), &mut out);
    out
}

/// [`max_pool`] into `out`, with `(kernel, stride, pad)`.
pub fn max_pool_into(
    input: &[f32],
    channels: usize,
    h: usize,
    w: usize,
    (kernel, stride, pad): (usize, usize, usize),
    out: &mut [f32],
) {
    let ho = (h + 2 * pad - kernel) / stride + 1;
    let wo = (w + 2 * pad - kernel) / stride + 1;
    assert_eq!(out.len(), channels * ho * wo, "pooled size");
    out.par_chunks_mut(wo).enumerate().for_each(|(row, dst)| {
        let (c, oy) = (row / ho, row % ho);
        let plane = &input[c * h * w..(c + 1) * h * w];
        for (ox, d) in dst.iter_mut().enumerate() {
            let mut best = f32::NEG_INFINITY;
            for ky in 0..kernel {
                for kx in 0..kernel {
                    let iy = (oy * stride + ky) as isize - pad as isize;
                    let ix = (ox * stride + kx) as isize - pad as isize;
                    let inside = (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix);
                    let v = if inside {
                        plane[iy as usize * w + ix as usize]
                    } else {
                        0.0
                    };
                    best = best.max(v);
                }
            }
            *d = best;
        }
    });
}

/// Logistic sigmoid.
pub use crate::model::graph::sigmoid;

/// Mirrors each row of `channels` planes of `h × w` (horizontal flip).
pub fn flip_horizontal(data: &[f32], w: usize) -> Vec<f32> {
    let mut out = Vec::new();
    flip_horizontal_into(data, w, &mut out);
    out
}

/// [`flip_horizontal`] into `out`, whose allocation is reused.
pub fn flip_horizontal_into(data: &[f32], w: usize, out: &mut Vec<f32>) {
    out.clear();
    out.extend(
        data.chunks_exact(w)
            .flat_map(|row| row.iter().rev().copied()),
    );
}

/// Pixels per band of the fused skip tail: a 64 × 1024 f32 tile is 256 KiB.
const TAIL_BAND: usize = 1024;

/// Input channels of the register-blocked tail: the skip module's 16.
const TAIL_INPUTS: usize = 16;
/// Expansion channels summed at once: eight independent chains of FMAs hide
/// their latency. One at a time, each of the 16 steps waited on the last.
const TAIL_SUMS: usize = 8;

/// The skip tail with every input channel of a block of pixels held in
/// registers: per block, each of the 64 expansion channels is 16 FMAs, its
/// shortcut, ReLU and projection, and nothing of the 64-channel tensor is
/// stored. The GEMM path wrote a 64 × band tile and read it back, a product
/// of depth 16 that is mostly loads and stores.
#[derive(Clone, Copy)]
struct RegisterTail<'a> {
    mixed: &'a [f32],
    dd: &'a [f32],
    /// The expansion's `[m][16]` weight and its bias.
    expand: (&'a [f32], Option<&'a [f32]>),
    shortcut: (&'a [f32], &'a [f32]),
    project: (&'a [f32], &'a [f32]),
    plane: usize,
}

impl RegisterTail<'_> {
    /// Whether this CPU has fused multiply-adds for [`Self::band`]: on
    /// x86-64, AVX2 and FMA (`mul_add` without them is a libm call); on
    /// aarch64, always.
    fn available() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            super::gemm::has_avx2_fma()
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            cfg!(target_arch = "aarch64")
        }
    }

    /// Pixels `start..start + dst.len()`, in blocks of the widest vector
    /// the CPU has. Only where [`Self::available`].
    fn band(&self, start: usize, dst: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked).
                return unsafe { self.band_avx512(start, dst) };
            }
            // SAFETY: callers check `available`: the CPU has AVX2 and FMA.
            unsafe { self.band_avx2(start, dst) }
        }
        // NEON's 32 registers of 4 hold 16 inputs of 4 pixels.
        #[cfg(not(target_arch = "x86_64"))]
        self.blocks::<4>(start, dst)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn band_avx512(&self, start: usize, dst: &mut [f32]) {
        self.blocks::<16>(start, dst)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn band_avx2(&self, start: usize, dst: &mut [f32]) {
        // 16 inputs of 8 pixels fill AVX2's 16 registers; the sums spill
        // a little, which costs less than half-width blocks.
        self.blocks::<8>(start, dst)
    }

    #[inline(always)]
    fn blocks<const L: usize>(&self, start: usize, dst: &mut [f32]) {
        let mut at = 0;
        while at < dst.len() {
            let width = L.min(dst.len() - at);
            let pixel = start + at;
            let load = |from: &[f32]| -> [f32; L] {
                let mut v = [0.0; L];
                v[..width].copy_from_slice(&from[pixel..pixel + width]);
                v
            };
            let x: [[f32; L]; TAIL_INPUTS] =
                std::array::from_fn(|i| load(&self.mixed[i * self.plane..]));
            let d = load(self.dd);
            let y = self.block(&x, &d);
            dst[at..at + width].copy_from_slice(&y[..width]);
            at += width;
        }
    }

    /// `b_o + Σ_c w_o[c] · relu(w_e[c] · x + w_s[c]·d + b[c])` for L pixels.
    #[inline(always)]
    fn block<const L: usize>(&self, x: &[[f32; L]; TAIL_INPUTS], d: &[f32; L]) -> [f32; L] {
        let ((ws, bs), wo) = (self.shortcut, self.project.0);
        let (we, be) = self.expand;
        let mut y = [self.project.1[0]; L];
        for c0 in (0..bs.len()).step_by(TAIL_SUMS) {
            let mut sums: [[f32; L]; TAIL_SUMS] = std::array::from_fn(|j| {
                let c = c0 + j;
                let (w, b) = (ws[c], bs[c] + be.map_or(0.0, |be| be[c]));
                std::array::from_fn(|l| w * d[l] + b)
            });
            let weights = &we[c0 * TAIL_INPUTS..][..TAIL_SUMS * TAIL_INPUTS];
            for (i, xi) in x.iter().enumerate() {
                for (j, sum) in sums.iter_mut().enumerate() {
                    let w = weights[j * TAIL_INPUTS + i];
                    for (s, &v) in sum.iter_mut().zip(xi) {
                        *s = w.mul_add(v, *s);
                    }
                }
            }
            for (j, sum) in sums.iter().enumerate() {
                let w = wo[c0 + j];
                for (o, &s) in y.iter_mut().zip(sum) {
                    *o = w.mul_add(s.max(0.0), *o);
                }
            }
        }
        y
    }
}

/// The skip module's tail, fused per band of pixels so that its 64-channel
/// full-resolution tensor never leaves cache:
/// `out = b_o + Σ_c w_o[c] · relu(expand(mixed)[c] + w_s[c]·dd + b_s[c])`.
///
/// `mixed` is `[expand.in_channels, plane]`, `dd` is `[plane]`; the
/// shortcut and output layers are 1×1 convolutions given as weight and bias.
pub fn skip_tail(
    mixed: &[f32],
    dd: &[f32],
    expand: &Conv<'_>,
    expand_packed: Option<&PackedA>,
    shortcut: (&[f32], &[f32]),
    project: (&[f32], &[f32]),
    out: &mut [f32],
) {
    let plane = dd.len();
    let (m, k) = (expand.out_channels, expand.in_channels);
    assert_eq!(mixed.len(), k * plane, "skip tail input size");
    assert_eq!(out.len(), plane, "skip tail output size");
    // `expand_packed` marks the fast path: the reference keeps the GEMM tail.
    if expand_packed.is_some()
        && RegisterTail::available()
        && k == TAIL_INPUTS
        && m.is_multiple_of(TAIL_SUMS)
    {
        let tail = RegisterTail {
            mixed,
            dd,
            expand: (expand.weight, expand.bias),
            shortcut,
            project,
            plane,
        };
        out.par_chunks_mut(TAIL_BAND)
            .enumerate()
            .for_each(|(band, dst)| tail.band(band * TAIL_BAND, dst));
        return;
    }
    out.par_chunks_mut(TAIL_BAND)
        .enumerate()
        .for_each(|(band, dst)| {
            with_scratch(&TAIL, |(tile, packed_rhs)| {
                let start = band * TAIL_BAND;
                let n = dst.len();
                tile.resize(m * n, 0.0);
                // SAFETY: `tile` is m × n, `mixed` rows are `plane` apart and
                // columns start..start+n exist in every row.
                unsafe {
                    match expand_packed {
                        Some(weights) => {
                            super::gemm::pack_b(&mixed[start..], k, n, plane, packed_rhs);
                            super::gemm::gemm(weights, packed_rhs, n, tile.as_mut_ptr(), n);
                        }
                        None => gemm_into(
                            m,
                            n,
                            k,
                            expand.weight.as_ptr(),
                            mixed[start..].as_ptr(),
                            plane as isize,
                            tile.as_mut_ptr(),
                            n as isize,
                            0.0,
                        ),
                    }
                }
                let dd = &dd[start..start + n];
                dst.fill(project.1[0]);
                for c in 0..m {
                    let eb = expand.bias.map_or(0.0, |b| b[c]);
                    let (ws, bs, wo) = (shortcut.0[c], shortcut.1[c] + eb, project.0[c]);
                    for ((d, &t), &x) in dst.iter_mut().zip(&tile[c * n..(c + 1) * n]).zip(dd) {
                        *d += wo * (t + ws * x + bs).max(0.0);
                    }
                }
            })
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against libm over ELU's whole negative range, at the points where
    /// the range reduction switches k, and at the ends.
    #[test]
    fn fast_elu_matches_exp_m1() {
        let mut worst = 0.0f32;
        for i in 0..=200_000 {
            let x = -100.0 + i as f32 * 0.0005 * 2.0 + if i % 7 == 0 { 1e-7 } else { 0.0 };
            let exact = Activation::Elu.apply(x);
            worst = worst.max((fast_elu(x) - exact).abs());
        }
        for x in [
            0.0f32,
            -0.0,
            1e-30,
            -1e-30,
            0.346_573_6,
            -0.346_573_6,
            3.5,
            -88.0,
            -1e9,
        ] {
            let exact = Activation::Elu.apply(x);
            worst = worst.max((fast_elu(x) - exact).abs());
        }
        assert!(worst < 2e-7, "max abs {worst}");
        assert_eq!(fast_elu(2.5), 2.5);
        assert_eq!(fast_elu(-1e9), -1.0);
    }
}
