//! Stride-1 3×3 convolutions by Winograd F(4×4, 3×3) on the CPU.
//!
//! The output is cut into 4×4 tiles and the tiles into chunks along one
//! tile row, each chunk small enough for its transformed input V and product
//! M to stay in L2. Per chunk: V = Bᵀ d B for every input channel, then 36
//! GEMMs M_p = U_p · V_p (output × input channels against input channels ×
//! tiles), then Y = Aᵀ M A with bias and activation fused, written straight
//! into the output (which may be a slice of a concatenation). The chunks run
//! in parallel on rayon's pool.
//!
//! Every transform is a fixed sum over six contiguous streams, so the compiler
//! vectorises it across tiles: the vertical halves run along image rows, the
//! horizontal halves along the tiles of M.

use super::gemm::{gemm, pack_b, PackedA};
use super::ops::{Activation, SharedMut};
use rayon::prelude::*;

/// Floats of V and M per chunk: 384 Ki floats = 1.5 MiB of a 2 MiB L2.
const CHUNK_FLOATS: usize = 384 * 1024;

/// Fewer tiles than this per chunk starve the GEMM of columns.
const MIN_CHUNK_TILES: usize = 16;

/// A 3×3 convolution with its weights transformed once, at load.
#[derive(Clone, Debug)]
pub struct WinogradConv {
    /// U_p = (G g Gᵀ)_p, out × in, for each of the 36 points p.
    u: Vec<PackedA>,
    bias: Vec<f32>,
    in_channels: usize,
    out_channels: usize,
    /// Whether the CPU runs the AVX2 build of the transforms, detected once.
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
}

/// Bᵀ d for one column of a 6×6 patch.
#[inline(always)]
fn input_transform(d: [f32; 6]) -> [f32; 6] {
    [
        4.0 * d[0] - 5.0 * d[2] + d[4],
        -4.0 * (d[1] + d[2]) + d[3] + d[4],
        4.0 * (d[1] - d[2]) - d[3] + d[4],
        2.0 * (d[3] - d[1]) - d[2] + d[4],
        2.0 * (d[1] - d[3]) - d[2] + d[4],
        4.0 * d[1] - 5.0 * d[3] + d[5],
    ]
}

/// Aᵀ m for one column of a 6×6 product.
#[inline(always)]
fn output_transform(m: [f32; 6]) -> [f32; 4] {
    let (s12, d12) = (m[1] + m[2], m[1] - m[2]);
    let (s34, d34) = (m[3] + m[4], m[3] - m[4]);
    [
        m[0] + s12 + s34,
        d12 + 2.0 * d34,
        s12 + 4.0 * s34,
        d12 + 8.0 * d34 + m[5],
    ]
}

impl WinogradConv {
    /// Transforms a `[out][in][3][3]` weight; `bias` has `out` values.
    pub fn new(weight: &[f32], bias: &[f32], in_channels: usize, out_channels: usize) -> Self {
        assert_eq!(
            weight.len(),
            out_channels * in_channels * 9,
            "3×3 weight size"
        );
        assert_eq!(bias.len(), out_channels, "bias size");
        // [36][in][out]: each point's matrix is read transposed.
        let u = crate::model::winograd::winograd_weights(
            weight,
            out_channels,
            in_channels,
            out_channels,
        );
        WinogradConv {
            u: u.chunks_exact(in_channels * out_channels)
                .map(|up| PackedA::new(up, out_channels, in_channels, 1, out_channels))
                .collect(),
            bias: bias.to_vec(),
            in_channels,
            out_channels,
            #[cfg(target_arch = "x86_64")]
            avx2: super::gemm::has_avx2_fma(),
        }
    }

    /// `out[out, h, w] = act(conv3×3(input[in, h, w]) + bias)`, zero padding 1.
    pub fn run(&self, input: &[f32], h: usize, w: usize, act: Activation, out: &mut [f32]) {
        let (cin, cout) = (self.in_channels, self.out_channels);
        assert_eq!(input.len(), cin * h * w, "winograd input size");
        assert_eq!(out.len(), cout * h * w, "winograd output size");
        let (th, tw) = (h.div_ceil(4), w.div_ceil(4));
        let chunk = (CHUNK_FLOATS / (36 * (cin + cout)))
            .max(MIN_CHUNK_TILES)
            .min(tw);
        let chunks_per_row = tw.div_ceil(chunk);
        let out_ptr = SharedMut(out.as_mut_ptr());
        (0..th * chunks_per_row).into_par_iter().for_each(|item| {
            super::ops::with_scratch(&SCRATCH, |scratch| {
                let ty = item / chunks_per_row;
                let tx0 = (item % chunks_per_row) * chunk;
                let n = chunk.min(tw - tx0);
                let job = Chunk {
                    input,
                    h,
                    w,
                    ty,
                    tx0,
                    n,
                    act,
                    out: out_ptr,
                };
                self.chunk(job, scratch);
            })
        });
    }

    /// One chunk, compiled for the widest vector unit the CPU has.
    fn chunk(&self, job: Chunk<'_>, s: &mut Scratch) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: the CPU has AVX2 and FMA (checked at construction).
            return unsafe { self.chunk_avx2(job, s) };
        }
        self.chunk_inline(job, s)
    }

    /// [`Self::chunk_inline`] compiled for AVX2 and FMA: twice the vector
    /// width of x86-64's SSE2 baseline. (aarch64's baseline has NEON.)
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn chunk_avx2(&self, job: Chunk<'_>, s: &mut Scratch) {
        self.chunk_inline(job, s)
    }

    #[inline(always)]
    fn chunk_inline(&self, job: Chunk<'_>, s: &mut Scratch) {
        let Chunk {
            input,
            h,
            w,
            ty,
            tx0,
            n,
            act,
            out,
        } = job;
        let (cin, cout) = (self.in_channels, self.out_channels);
        // The input columns of the chunk, x = 4·tx0 − 1 + 4t + r, are held
        // de-interleaved by phase r, so that tile t's six columns are
        // phases 0..3 at t and phases 0, 1 at t + 1: every transform then
        // reads and writes contiguous runs over t.
        let stride = n + 1;
        let block = 4 * stride;
        s.rows.resize(6 * block, 0.0);
        s.cols.resize(6 * block, 0.0);
        s.v.resize(36 * cin * n, 0.0);
        s.m.resize(36 * cout * n, 0.0);
        s.q.resize(24 * n, 0.0);
        s.tile_rows.resize(16 * n, 0.0);
        let x0 = 4 * tx0 as isize - 1;
        for ci in 0..cin {
            let plane = &input[ci * h * w..(ci + 1) * h * w];
            // The six input rows of the tile row, zero outside the image,
            // split into phases straight from the input: quad t holds
            // columns x0 + 4t .. x0 + 4t + 3. The quads wholly inside the
            // image go by a fixed stride; the few at either edge (x0 is −1
            // in a row's first chunk) read column by column.
            let inside = |t: usize| {
                let x = x0 + 4 * t as isize;
                x >= 0 && x + 4 <= w as isize
            };
            let first = (0..stride).find(|&t| inside(t)).unwrap_or(stride);
            let last = (first..stride).find(|&t| !inside(t)).unwrap_or(stride);
            for (j, row) in s.rows.chunks_exact_mut(block).enumerate() {
                let y = (4 * ty + j) as isize - 1;
                if y < 0 || y >= h as isize {
                    row.fill(0.0);
                    continue;
                }
                let src = &plane[y as usize * w..][..w];
                let (p0, rest) = row.split_at_mut(stride);
                let (p1, rest) = rest.split_at_mut(stride);
                let (p2, p3) = rest.split_at_mut(stride);
                let mut phases = [p0, p1, p2, p3];
                let column = |x: isize| usize::try_from(x).ok().and_then(|x| src.get(x).copied());
                for t in (0..first).chain(last..stride) {
                    for (r, phase) in phases.iter_mut().enumerate() {
                        phase[t] = column(x0 + (4 * t + r) as isize).unwrap_or(0.0);
                    }
                }
                if first < last {
                    let start = (x0 + 4 * first as isize) as usize;
                    let quads = src[start..start + 4 * (last - first)].chunks_exact(4);
                    let [p0, p1, p2, p3] = &mut phases;
                    for (t, quad) in (first..last).zip(quads) {
                        p0[t] = quad[0];
                        p1[t] = quad[1];
                        p2[t] = quad[2];
                        p3[t] = quad[3];
                    }
                }
            }
            // Vertical half: Bᵀ down each column.
            {
                let mut r = s.rows.chunks_exact(block);
                let mut next = || r.next().expect("six rows");
                let (r0, r1, r2, r3, r4, r5) = (next(), next(), next(), next(), next(), next());
                let mut c = s.cols.chunks_exact_mut(block);
                let mut next = || c.next().expect("six rows");
                let (c0, c1, c2, c3, c4, c5) = (next(), next(), next(), next(), next(), next());
                for x in 0..block {
                    let v = input_transform([r0[x], r1[x], r2[x], r3[x], r4[x], r5[x]]);
                    c0[x] = v[0];
                    c1[x] = v[1];
                    c2[x] = v[2];
                    c3[x] = v[3];
                    c4[x] = v[4];
                    c5[x] = v[5];
                }
            }
            // Horizontal half: Bᵀ across each tile's six columns, into V[p][ci][t].
            for k in 0..6 {
                let mut phases = s.cols[k * block..(k + 1) * block].chunks_exact(stride);
                let mut next = || phases.next().expect("four phases");
                let (p0, p1, p2, p3) = (next(), next(), next(), next());
                let mut rows = s.v.chunks_exact_mut(n).skip(k * 6 * cin + ci).step_by(cin);
                let mut next = || rows.next().expect("V holds 36 rows per input channel");
                let (v0, v1, v2, v3, v4, v5) = (next(), next(), next(), next(), next(), next());
                for t in 0..n {
                    let v = input_transform([p0[t], p1[t], p2[t], p3[t], p0[t + 1], p1[t + 1]]);
                    v0[t] = v[0];
                    v1[t] = v[1];
                    v2[t] = v[2];
                    v3[t] = v[3];
                    v4[t] = v[4];
                    v5[t] = v[5];
                }
            }
        }
        for (p, up) in self.u.iter().enumerate() {
            pack_b(
                &s.v[p * cin * n..(p + 1) * cin * n],
                cin,
                n,
                n,
                &mut s.packed,
            );
            // SAFETY: M_p is cout rows of n inside `s.m`, which only this call uses.
            unsafe { gemm(up, &s.packed, n, s.m.as_mut_ptr().add(p * cout * n), n) };
        }
        let rows_here = h.min(4 * ty + 4) - 4 * ty;
        let cols_here = (w - 4 * tx0).min(4 * n);
        for co in 0..cout {
            // Horizontal half: Aᵀ over kx for each of the six rows, into q[k][j][t].
            for (k, q) in s.q.chunks_exact_mut(4 * n).enumerate() {
                let mut rows = s.m.chunks_exact(n).skip(k * 6 * cout + co).step_by(cout);
                let mut next = || rows.next().expect("M holds 36 rows per output channel");
                let (m0, m1, m2, m3, m4, m5) = (next(), next(), next(), next(), next(), next());
                let mut q = q.chunks_exact_mut(n);
                let mut next = || q.next().expect("four columns");
                let (q0, q1, q2, q3) = (next(), next(), next(), next());
                for t in 0..n {
                    let y = output_transform([m0[t], m1[t], m2[t], m3[t], m4[t], m5[t]]);
                    q0[t] = y[0];
                    q1[t] = y[1];
                    q2[t] = y[2];
                    q3[t] = y[3];
                }
            }
            // Vertical half, into tile_rows[i][j][t]: output row i, column 4t + j.
            for j in 0..4 {
                let q = |k: usize| &s.q[(k * 4 + j) * n..][..n];
                let (q0, q1, q2, q3, q4, q5) = (q(0), q(1), q(2), q(3), q(4), q(5));
                let mut r = s.tile_rows.chunks_exact_mut(4 * n);
                let mut next = || &mut r.next().expect("four rows")[j * n..(j + 1) * n];
                let (r0, r1, r2, r3) = (next(), next(), next(), next());
                for t in 0..n {
                    let y = output_transform([q0[t], q1[t], q2[t], q3[t], q4[t], q5[t]]);
                    r0[t] = y[0];
                    r1[t] = y[1];
                    r2[t] = y[2];
                    r3[t] = y[3];
                }
            }
            // Bias and activation, interleaving the columns back, into the output rows.
            for (i, row) in s.tile_rows.chunks_exact(4 * n).take(rows_here).enumerate() {
                // SAFETY: this chunk alone writes rows 4ty.. and columns 4tx0..
                // of every output channel, and stays inside `out`.
                let dst = unsafe {
                    std::slice::from_raw_parts_mut(
                        out.ptr().add((co * h + 4 * ty + i) * w + 4 * tx0),
                        cols_here,
                    )
                };
                let mut phases = row.chunks_exact(n);
                let mut next = || phases.next().expect("four phases");
                let columns = [next(), next(), next(), next()];
                interleave_activate(columns, self.bias[co], act, dst);
            }
        }
    }
}

/// `dst[4t + j] = act(columns[j][t] + bias)`, the activation chosen once.
#[inline(always)]
fn interleave_activate(columns: [&[f32]; 4], bias: f32, act: Activation, dst: &mut [f32]) {
    #[inline(always)]
    fn each(columns: [&[f32]; 4], dst: &mut [f32], f: impl Fn(f32) -> f32) {
        let t = dst.len() / 4;
        let mut quads = dst.chunks_exact_mut(4);
        for (t, quad) in quads.by_ref().enumerate() {
            quad[0] = f(columns[0][t]);
            quad[1] = f(columns[1][t]);
            quad[2] = f(columns[2][t]);
            quad[3] = f(columns[3][t]);
        }
        for (j, v) in quads.into_remainder().iter_mut().enumerate() {
            *v = f(columns[j][t]);
        }
    }
    match act {
        Activation::Linear => each(columns, dst, |v| v + bias),
        Activation::Relu => each(columns, dst, |v| (v + bias).max(0.0)),
        Activation::LeakyRelu => each(columns, dst, |v| Activation::LeakyRelu.apply(v + bias)),
        Activation::Elu => each(columns, dst, |v| super::ops::fast_elu(v + bias)),
        other => each(columns, dst, |v| other.apply(v + bias)),
    }
}

/// One unit of work: tiles `tx0..tx0 + n` of tile row `ty` of an `h × w`
/// convolution, written into `out`.
#[derive(Clone, Copy)]
struct Chunk<'a> {
    input: &'a [f32],
    h: usize,
    w: usize,
    ty: usize,
    tx0: usize,
    n: usize,
    act: Activation,
    out: SharedMut,
}

thread_local! {
    /// Each worker's [`Scratch`], kept from frame to frame.
    static SCRATCH: std::cell::RefCell<Scratch> = Default::default();
}

/// A worker's buffers, reused by every chunk it runs.
#[derive(Default)]
struct Scratch {
    rows: Vec<f32>,
    cols: Vec<f32>,
    v: Vec<f32>,
    m: Vec<f32>,
    q: Vec<f32>,
    tile_rows: Vec<f32>,
    packed: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::ops::{conv2d, Conv};

    /// Deterministic values in [-1, 1).
    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.5) - 1.0)
            .collect()
    }

    /// Winograd against the direct im2col convolution, at
    /// sizes that are not multiples of 4, one and several chunks per tile
    /// row, and an activation in the epilogue.
    #[test]
    fn matches_the_direct_convolution() {
        for &(cin, cout, h, w, act) in &[
            (3, 5, 7, 9, Activation::Linear),
            (8, 16, 16, 16, Activation::LeakyRelu),
            (5, 7, 13, 130, Activation::Elu),
            (32, 24, 6, 300, Activation::Relu),
            // Chunks of 34 tiles, three a tile row: the middle one lies
            // inside the image and splits its rows straight from the input.
            (160, 160, 4, 280, Activation::Relu),
        ] {
            let input = values(cin * h * w, 1);
            let weight: Vec<f32> = values(cout * cin * 9, 2).iter().map(|v| v * 0.3).collect();
            let bias = values(cout, 3);
            let conv = Conv {
                weight: &weight,
                bias: Some(&bias),
                in_channels: cin,
                out_channels: cout,
                kernel: 3,
                stride: 1,
                pad: 1,
            };
            let mut direct = vec![0.0; cout * h * w];
            conv2d(&input, h, w, &conv, act, &mut direct);
            let mut fast = vec![f32::NAN; cout * h * w];
            WinogradConv::new(&weight, &bias, cin, cout).run(&input, h, w, act, &mut fast);
            // The exact sum, in f64, with the same activation.
            let mut exact = vec![0.0f64; cout * h * w];
            let mut scale = 0.0f64;
            for co in 0..cout {
                for y in 0..h {
                    for x in 0..w {
                        let (mut sum, mut magnitude) = (bias[co] as f64, bias[co].abs() as f64);
                        for ci in 0..cin {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let (iy, ix) = (y + ky, x + kx);
                                    if iy < 1 || ix < 1 || iy > h || ix > w {
                                        continue;
                                    }
                                    let term = weight[((co * cin + ci) * 3 + ky) * 3 + kx] as f64
                                        * input[(ci * h + iy - 1) * w + ix - 1] as f64;
                                    sum += term;
                                    magnitude += term.abs();
                                }
                            }
                        }
                        exact[(co * h + y) * w + x] = act.apply(sum as f32) as f64;
                        scale = scale.max(magnitude);
                    }
                }
            }
            let worst = |got: &[f32]| {
                got.iter()
                    .zip(&exact)
                    .map(|(&a, &b)| (a as f64 - b).abs())
                    .fold(0.0f64, f64::max)
            };
            let (fast_err, direct_err) = (worst(&fast), worst(&direct));
            // F(4×4, 3×3) in f32: errors of a few ulps of the largest sum of
            // magnitudes, a few times the direct sum's (Lavin & Gray 2016).
            assert!(
                fast_err < 1e-6 * scale && fast_err < 8.0 * direct_err.max(1e-7),
                "{cin}→{cout} at {h}×{w}: max abs {fast_err} (direct {direct_err}, scale {scale})"
            );
        }
    }

    /// A hand-computed case: a 4×4 image of ones under a kernel of ones sums
    /// each pixel's in-image neighbours (4 in a corner, 6 on an edge, 9 inside).
    #[test]
    fn sums_the_neighbourhood_of_ones() {
        let mut out = vec![0.0; 16];
        WinogradConv::new(&[1.0; 9], &[0.5], 1, 1).run(
            &[1.0; 16],
            4,
            4,
            Activation::Linear,
            &mut out,
        );
        let want = [
            4.0, 6.0, 6.0, 4.0, 6.0, 9.0, 9.0, 6.0, 6.0, 9.0, 9.0, 6.0, 4.0, 6.0, 6.0, 4.0,
        ];
        for (got, want) in out.iter().zip(want) {
            assert!((got - (want + 0.5)).abs() < 1e-5, "{out:?}");
        }
    }
}
