//! The fast path's matrix product: C = A·B with A a layer's weights,
//! packed once at load, and B packed per band of pixels or tiles.
//!
//! A general GEMM (matrixmultiply, which the reference path uses) packs both
//! operands on every call. For a convolution band that repacks the whole
//! weight matrix per band, and on a CPU with wide FMA units the packing took
//! as long as the multiplies. Here A is packed at load, B once per call, and
//! a 6×16 register-blocked microkernel does the rest. The kernel is plain
//! Rust over fixed-size arrays, which the compiler turns into one vector
//! register per row of 16 (AVX-512), two (AVX2) or four (NEON); the x86
//! builds for AVX2+FMA and AVX-512 are picked at run time.

/// Rows of A per microkernel call.
pub const MR: usize = 6;
/// Columns of B per microkernel call.
pub const NR: usize = 16;
/// Depth per block: a 6×256 A panel and a 256×16 B panel stay in L1.
const KC: usize = 256;
/// A panels per row block: 96 rows × 256 depths of A (96 KiB) stay in L2
/// while every B panel of the call passes them. Without the blocking each B
/// panel swept the whole depth block of A, 1 MiB for a ResNet 1024×1024
/// layer, from L3 every time.
const MC_PANELS: usize = 16;
/// Rows of A per L2 block. A product with few columns splits over threads
/// by ranges of this many rows (see [`gemm_rows`]): each block's weights are
/// then read once, not once per band of columns.
pub const ROW_BLOCK: usize = MC_PANELS * MR;

/// The instruction sets the kernel is compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

fn detect() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if has_avx2_fma() {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

/// Whether the CPU runs code compiled for AVX2 and FMA (the Winograd
/// transforms' and this GEMM's AVX2 builds).
#[cfg(target_arch = "x86_64")]
pub(super) fn has_avx2_fma() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

/// An m × k matrix packed for the microkernel: per depth block, per panel of
/// [`MR`] rows (zero beyond m), the panel's MR values of each depth in turn.
#[derive(Clone, Debug)]
pub struct PackedA {
    m: usize,
    k: usize,
    data: Vec<f32>,
    isa: Isa,
}

impl PackedA {
    /// Packs `a[i][p] = a[i * rs + p * cs]` for i < m, p < k.
    pub fn new(a: &[f32], m: usize, k: usize, rs: usize, cs: usize) -> PackedA {
        assert!(m > 0 && k > 0, "an empty matrix");
        assert!(
            (m - 1) * rs + (k - 1) * cs < a.len(),
            "matrix outside its slice"
        );
        let panels = m.div_ceil(MR);
        let mut data = vec![0.0f32; panels * MR * k];
        let mut at = 0;
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            for panel in 0..panels {
                for p in k0..k0 + kc {
                    for r in 0..MR {
                        let i = panel * MR + r;
                        if i < m {
                            data[at] = a[i * rs + p * cs];
                        }
                        at += 1;
                    }
                }
            }
        }
        PackedA {
            m,
            k,
            data,
            isa: detect(),
        }
    }

    /// Rows.
    pub fn rows(&self) -> usize {
        self.m
    }

    /// Depth.
    pub fn depth(&self) -> usize {
        self.k
    }
}

/// Packs the k × n matrix `b[p][j] = b[p * rs + j]` for [`gemm`]: per depth
/// block, per panel of [`NR`] columns (zero beyond n), the panel's NR values
/// of each depth in turn. `out` is resized, so a reused buffer stops
/// allocating after its first call.
pub fn pack_b(b: &[f32], k: usize, n: usize, rs: usize, out: &mut Vec<f32>) {
    assert!(k > 0 && n > 0, "an empty matrix");
    assert!((k - 1) * rs + n <= b.len(), "matrix outside its slice");
    let panels = n.div_ceil(NR);
    out.resize(panels * NR * k, 0.0);
    let mut at = 0;
    for k0 in (0..k).step_by(KC) {
        let kc = KC.min(k - k0);
        for panel in 0..panels {
            let j0 = panel * NR;
            let width = NR.min(n - j0);
            let panel_out = &mut out[at..at + kc * NR];
            at += kc * NR;
            if width == NR {
                // Fixed-size copies: a vector move each, not a memcpy call.
                for (p, dst) in (k0..k0 + kc).zip(panel_out.as_chunks_mut::<NR>().0) {
                    let src: &[f32; NR] = b[p * rs + j0..][..NR].try_into().expect("NR values");
                    *dst = *src;
                }
            } else {
                for (p, dst) in (k0..k0 + kc).zip(panel_out.chunks_exact_mut(NR)) {
                    dst[..width].copy_from_slice(&b[p * rs + j0..][..width]);
                    dst[width..].fill(0.0);
                }
            }
        }
    }
}

/// Where the microkernel finds the NR values of B at each depth.
#[derive(Clone, Copy)]
enum Rhs<'a> {
    /// [`pack_b`]'s panels.
    Packed(&'a [f32]),
    /// Straight from an image: depth p's row of B starts at `offsets[p]`
    /// in `base` (an implicit im2col; see [`gemm_rows`]).
    Rows {
        base: &'a [f32],
        offsets: &'a [usize],
    },
}

/// `c[i][j] = Σ_p a[i][p]·b[p][j]` for i < a.rows(), j < n, with `b` from
/// [`pack_b`] of a `a.depth() × n` matrix and `c[i][j]` at `c[i * rsc + j]`.
///
/// # Safety
/// `c` must address `a.rows()` rows of `n` floats `rsc` apart, which
/// nothing else reads or writes during the call.
pub unsafe fn gemm(a: &PackedA, b: &[f32], n: usize, c: *mut f32, rsc: usize) {
    assert_eq!(b.len(), n.div_ceil(NR) * NR * a.k, "packed B size");
    // SAFETY: forwarded.
    unsafe { dispatch(a, 0..a.m, Rhs::Packed(b), n, c, rsc) }
}

/// [`gemm`] with `b[p][j] = base[offsets[p] + j]`: a convolution's
/// im2col matrix read in place from a zero-padded input, without building
/// it. Reads up to `n` rounded up to [`NR`] values from each offset.
/// Only rows `rows` of A and C are computed (a block of [`ROW_BLOCK`] rows,
/// or all rows: the start on a panel of [`MR`]), and `c` points at row
/// `rows.start`.
///
/// # Safety
/// As [`gemm`], for the rows in `rows`.
pub unsafe fn gemm_rows(
    a: &PackedA,
    rows: std::ops::Range<usize>,
    base: &[f32],
    offsets: &[usize],
    n: usize,
    c: *mut f32,
    rsc: usize,
) {
    assert_eq!(offsets.len(), a.k, "one offset per depth");
    let reach = n.div_ceil(NR) * NR;
    assert!(
        offsets.iter().all(|&o| o + reach <= base.len()),
        "B rows outside their slice"
    );
    assert!(
        rows.start.is_multiple_of(MR) && rows.start < rows.end && rows.end <= a.m,
        "rows {rows:?} of {} (starting on a panel)",
        a.m
    );
    // SAFETY: forwarded; every load is inside `base` (checked).
    unsafe { dispatch(a, rows, Rhs::Rows { base, offsets }, n, c, rsc) }
}

type Rows = std::ops::Range<usize>;

unsafe fn dispatch(a: &PackedA, rows: Rows, b: Rhs<'_>, n: usize, c: *mut f32, rsc: usize) {
    // SAFETY: forwarded; the feature checks were done by `detect`.
    unsafe {
        match a.isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => gemm_avx512(a, rows, b, n, c, rsc),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => gemm_avx2(a, rows, b, n, c, rsc),
            Isa::Baseline => gemm_generic::<Portable>(a, rows, b, n, c, rsc),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gemm_avx2(a: &PackedA, rows: Rows, b: Rhs<'_>, n: usize, c: *mut f32, rsc: usize) {
    // SAFETY: forwarded.
    unsafe { gemm_generic::<Avx2>(a, rows, b, n, c, rsc) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn gemm_avx512(a: &PackedA, rows: Rows, b: Rhs<'_>, n: usize, c: *mut f32, rsc: usize) {
    // SAFETY: forwarded.
    unsafe { gemm_generic::<Avx512>(a, rows, b, n, c, rsc) }
}

/// One MR × NR tile: Σ over `kc` depths of an A panel column times a B row.
type Tile = [[f32; NR]; MR];

/// A microkernel, static so that the row closure inlines into its loop.
trait Kernel {
    /// Whether [`Kernel::tile_pair`] is a kernel of its own: with 32 vector
    /// registers AVX-512 holds two tiles' accumulators, so that each
    /// broadcast of A feeds two FMAs and twelve independent sums hide the
    /// FMA latency that six left exposed.
    const PAIR: bool = false;

    /// The tile of `kc` depths of the A panel `ap` against the rows `row(p)`.
    ///
    /// # Safety
    /// `row(p)` must point at NR readable floats for every p < kc, and the
    /// CPU must have the kernel's instruction set.
    unsafe fn tile(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile;

    /// The tiles of two B panels against the same A panel.
    ///
    /// # Safety
    /// As [`Kernel::tile`], for both row functions.
    #[inline(always)]
    unsafe fn tile_pair(
        kc: usize,
        ap: &[f32],
        row0: impl Fn(usize) -> *const f32,
        row1: impl Fn(usize) -> *const f32,
    ) -> [Tile; 2] {
        // SAFETY: forwarded.
        unsafe { [Self::tile(kc, ap, row0), Self::tile(kc, ap, row1)] }
    }
}

struct Portable;
impl Kernel for Portable {
    #[inline(always)]
    unsafe fn tile(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
        kernel_baseline(kc, ap, row)
    }
}

#[cfg(target_arch = "x86_64")]
struct Avx2;
#[cfg(target_arch = "x86_64")]
impl Kernel for Avx2 {
    #[inline(always)]
    unsafe fn tile(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
        // SAFETY: forwarded.
        unsafe { kernel_avx2(kc, ap, row) }
    }
}

#[cfg(target_arch = "x86_64")]
struct Avx512;
#[cfg(target_arch = "x86_64")]
impl Kernel for Avx512 {
    const PAIR: bool = true;

    #[inline(always)]
    unsafe fn tile(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
        // SAFETY: forwarded.
        unsafe { kernel_avx512(kc, ap, row) }
    }

    #[inline(always)]
    unsafe fn tile_pair(
        kc: usize,
        ap: &[f32],
        row0: impl Fn(usize) -> *const f32,
        row1: impl Fn(usize) -> *const f32,
    ) -> [Tile; 2] {
        // SAFETY: forwarded.
        unsafe { kernel_avx512_pair(kc, ap, row0, row1) }
    }
}

/// The portable kernel: NEON on aarch64 (its baseline), scalar SSE2 on x86-64
/// machines without AVX2 (rare enough not to tune). `row(p)` points at the
/// NR values of B at depth p.
#[inline(always)]
fn kernel_baseline(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
    #[cfg(target_arch = "aarch64")]
    {
        // SAFETY: NEON is part of aarch64's baseline; the caller's rows hold NR values.
        unsafe { kernel_neon(kc, ap, row) }
    }
    #[cfg(not(target_arch = "aarch64"))]
    {
        let mut acc = [[0.0f32; NR]; MR];
        for (p, av) in ap[..kc * MR].as_chunks::<MR>().0.iter().enumerate() {
            // SAFETY: the caller's rows hold NR values.
            let bv = unsafe { &*(row(p) as *const [f32; NR]) };
            for (out, &x) in acc.iter_mut().zip(av) {
                for (v, &y) in out.iter_mut().zip(bv) {
                    *v += x * y;
                }
            }
        }
        acc
    }
}

#[cfg(target_arch = "aarch64")]
#[inline(always)]
unsafe fn kernel_neon(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
    use std::arch::aarch64::*;
    assert!(ap.len() >= kc * MR);
    // SAFETY: A loads stay inside the panel (checked); B rows are the caller's.
    unsafe {
        let mut acc = [[vdupq_n_f32(0.0); 4]; MR];
        let mut a = ap.as_ptr();
        for p in 0..kc {
            let b = row(p);
            let bv = [
                vld1q_f32(b),
                vld1q_f32(b.add(4)),
                vld1q_f32(b.add(8)),
                vld1q_f32(b.add(12)),
            ];
            for (i, out) in acc.iter_mut().enumerate() {
                let x = vdupq_n_f32(*a.add(i));
                for (v, &y) in out.iter_mut().zip(&bv) {
                    *v = vfmaq_f32(*v, x, y);
                }
            }
            a = a.add(MR);
        }
        let mut tile = [[0.0f32; NR]; MR];
        for (out, lanes) in tile.iter_mut().zip(&acc) {
            for (q, v) in lanes.iter().enumerate() {
                vst1q_f32(out.as_mut_ptr().add(4 * q), *v);
            }
        }
        tile
    }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn kernel_avx2(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
    use std::arch::x86_64::*;
    assert!(ap.len() >= kc * MR);
    // SAFETY: the caller runs with AVX2 and FMA; A loads stay inside the
    // panel (checked), B rows are the caller's.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
        let mut a = ap.as_ptr();
        for p in 0..kc {
            let b = row(p);
            let (b0, b1) = (_mm256_loadu_ps(b), _mm256_loadu_ps(b.add(8)));
            for (i, out) in acc.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*a.add(i));
                out[0] = _mm256_fmadd_ps(x, b0, out[0]);
                out[1] = _mm256_fmadd_ps(x, b1, out[1]);
            }
            a = a.add(MR);
        }
        let mut tile = [[0.0f32; NR]; MR];
        for (out, v) in tile.iter_mut().zip(&acc) {
            _mm256_storeu_ps(out.as_mut_ptr(), v[0]);
            _mm256_storeu_ps(out.as_mut_ptr().add(8), v[1]);
        }
        tile
    }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn kernel_avx512(kc: usize, ap: &[f32], row: impl Fn(usize) -> *const f32) -> Tile {
    use std::arch::x86_64::*;
    assert!(ap.len() >= kc * MR);
    // SAFETY: the caller runs with AVX-512F; A loads stay inside the panel
    // (checked), B rows are the caller's.
    unsafe {
        let mut acc = [_mm512_setzero_ps(); MR];
        let mut a = ap.as_ptr();
        for p in 0..kc {
            let bv = _mm512_loadu_ps(row(p));
            for (i, v) in acc.iter_mut().enumerate() {
                *v = _mm512_fmadd_ps(_mm512_set1_ps(*a.add(i)), bv, *v);
            }
            a = a.add(MR);
        }
        let mut tile = [[0.0f32; NR]; MR];
        for (out, v) in tile.iter_mut().zip(&acc) {
            _mm512_storeu_ps(out.as_mut_ptr(), *v);
        }
        tile
    }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn kernel_avx512_pair(
    kc: usize,
    ap: &[f32],
    row0: impl Fn(usize) -> *const f32,
    row1: impl Fn(usize) -> *const f32,
) -> [Tile; 2] {
    use std::arch::x86_64::*;
    assert!(ap.len() >= kc * MR);
    // SAFETY: as kernel_avx512, for both panels.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); MR]; 2];
        let mut a = ap.as_ptr();
        for p in 0..kc {
            let (b0, b1) = (_mm512_loadu_ps(row0(p)), _mm512_loadu_ps(row1(p)));
            #[allow(clippy::needless_range_loop)] // i indexes A and both tiles
            for i in 0..MR {
                let x = _mm512_set1_ps(*a.add(i));
                acc[0][i] = _mm512_fmadd_ps(x, b0, acc[0][i]);
                acc[1][i] = _mm512_fmadd_ps(x, b1, acc[1][i]);
            }
            a = a.add(MR);
        }
        let mut tiles = [[[0.0f32; NR]; MR]; 2];
        for (tile, sums) in tiles.iter_mut().zip(&acc) {
            for (out, v) in tile.iter_mut().zip(sums) {
                _mm512_storeu_ps(out.as_mut_ptr(), *v);
            }
        }
        tiles
    }
}

#[inline(always)]
unsafe fn gemm_generic<K: Kernel>(
    a: &PackedA,
    rows: Rows,
    b: Rhs<'_>,
    n: usize,
    c: *mut f32,
    rsc: usize,
) {
    let (m, k) = (rows.end, a.k);
    let m_panels = a.m.div_ceil(MR);
    let (first, last) = (rows.start / MR, rows.end.div_ceil(MR));
    let n_panels = n.div_ceil(NR);
    for k0 in (0..k).step_by(KC) {
        let kc = KC.min(k - k0);
        let a_block = &a.data[k0 * m_panels * MR..][..kc * m_panels * MR];
        for ic in (first..last).step_by(MC_PANELS) {
            let mut jp = 0;
            while jp < n_panels {
                let pair = K::PAIR && jp + 1 < n_panels;
                for ip in ic..(ic + MC_PANELS).min(last) {
                    let ap = &a_block[ip * kc * MR..][..kc * MR];
                    let tiles = match b {
                        Rhs::Packed(b) => {
                            let panel = |q: usize| {
                                b[k0 * n_panels * NR + q * kc * NR..][..kc * NR].as_ptr()
                            };
                            let p0 = panel(jp);
                            // SAFETY: each depth's NR values are inside its panel.
                            unsafe {
                                if pair {
                                    let p1 = panel(jp + 1);
                                    K::tile_pair(kc, ap, |p| p0.add(p * NR), |p| p1.add(p * NR))
                                } else {
                                    [K::tile(kc, ap, |p| p0.add(p * NR)), [[0.0; NR]; MR]]
                                }
                            }
                        }
                        Rhs::Rows { base, offsets } => {
                            let offsets = &offsets[k0..k0 + kc];
                            let row = |p: usize| base.as_ptr().add(offsets[p] + jp * NR);
                            // SAFETY: gemm_rows checked every row's reach, which covers
                            // the second panel whenever there is one.
                            unsafe {
                                if pair {
                                    K::tile_pair(kc, ap, row, |p| row(p).add(NR))
                                } else {
                                    [K::tile(kc, ap, row), [[0.0; NR]; MR]]
                                }
                            }
                        }
                    };
                    let (i0, height) = (ip * MR, MR.min(m - ip * MR));
                    for (q, acc) in tiles.iter().enumerate().take(1 + pair as usize) {
                        let j0 = (jp + q) * NR;
                        let width = NR.min(n - j0);
                        for (r, row) in acc.iter().enumerate().take(height) {
                            let at = (i0 + r - rows.start) * rsc + j0;
                            if width == NR {
                                // A whole row of the tile, fixed-size so that it is
                                // vector moves, not a call to memcpy per row: on
                                // short depths (Winograd's, 16 channels) those calls
                                // took a tenth of a frame.
                                // SAFETY: as below, with width = NR.
                                let dst = unsafe { &mut *(c.add(at) as *mut [f32; NR]) };
                                if k0 == 0 {
                                    *dst = *row;
                                } else {
                                    for (d, v) in dst.iter_mut().zip(row) {
                                        *d += v;
                                    }
                                }
                                continue;
                            }
                            // SAFETY: row i0 + r < m and columns j0.. j0 + width ≤ n
                            // of c, whose first row is `rows.start`.
                            let dst = unsafe { std::slice::from_raw_parts_mut(c.add(at), width) };
                            if k0 == 0 {
                                dst.copy_from_slice(&row[..width]);
                            } else {
                                for (d, v) in dst.iter_mut().zip(row) {
                                    *d += v;
                                }
                            }
                        }
                    }
                }
                jp += 1 + pair as usize;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0f64; m * n];
        for i in 0..m {
            for p in 0..k {
                for j in 0..n {
                    c[i * n + j] += a[i * k + p] as f64 * b[p * n + j] as f64;
                }
            }
        }
        c
    }

    /// Every edge: m and n not multiples of the panel sizes, k across
    /// several depth blocks, a C with a row stride wider than n.
    #[test]
    fn matches_the_naive_product() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (5, 3, 17),
            (6, 256, 16),
            (13, 600, 37),
            (64, 96, 130),
        ] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 37) % 19) as f32 / 9.0 - 1.0)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 11) % 23) as f32 / 11.0 - 1.0)
                .collect();
            let packed = PackedA::new(&a, m, k, k, 1);
            let mut bp = Vec::new();
            pack_b(&b, k, n, n, &mut bp);
            let rsc = n + 3;
            let mut c = vec![f32::NAN; m * rsc];
            unsafe { gemm(&packed, &bp, n, c.as_mut_ptr(), rsc) };
            let want = naive(&a, &b, m, k, n);
            for i in 0..m {
                for j in 0..n {
                    let (got, want) = (c[i * rsc + j] as f64, want[i * n + j]);
                    assert!(
                        (got - want).abs() < 1e-5 * (k as f64),
                        "{m}×{k}×{n} at ({i},{j}): {got} vs {want}"
                    );
                }
                assert!(c[i * rsc + n].is_nan(), "wrote past the row");
            }
        }
    }

    /// Row blocks computed separately, from B rows read in place, give the
    /// whole product; m = 200 ends on a partial block and a partial panel.
    #[test]
    fn row_blocks_of_gemm_rows_make_the_whole_product() {
        let (m, k, n) = (200, 300, 21);
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7) % 17) as f32 / 8.0 - 1.0)
            .collect();
        // B's row p starts at 3p + 5 of a longer base, with NR of slack.
        let base: Vec<f32> = (0..3 * k + 5 + n + NR)
            .map(|i| ((i * 5) % 13) as f32 / 6.0 - 1.0)
            .collect();
        let offsets: Vec<usize> = (0..k).map(|p| 3 * p + 5).collect();
        let b: Vec<f32> = (0..k * n).map(|i| base[offsets[i / n] + i % n]).collect();
        let packed = PackedA::new(&a, m, k, k, 1);
        assert_eq!(ROW_BLOCK, 96);
        let mut c = vec![f32::NAN; m * n];
        for rows in [0..96, 96..192, 192..200] {
            let at = rows.start * n;
            unsafe { gemm_rows(&packed, rows, &base, &offsets, n, c[at..].as_mut_ptr(), n) };
        }
        let want = naive(&a, &b, m, k, n);
        for (i, (&got, &want)) in c.iter().zip(&want).enumerate() {
            assert!(
                (got as f64 - want).abs() < 1e-5 * k as f64,
                "({}, {}): {got} vs {want}",
                i / n,
                i % n
            );
        }
    }

    /// A transposed A (column stride 1 across rows) packs to the same product.
    #[test]
    fn packs_a_strided_a() {
        let (m, k) = (7, 5);
        let a: Vec<f32> = (0..m * k).map(|i| i as f32).collect();
        let at: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
        let (x, y) = (PackedA::new(&a, m, k, k, 1), PackedA::new(&at, m, k, 1, m));
        assert_eq!(x.data, y.data);
    }
}
