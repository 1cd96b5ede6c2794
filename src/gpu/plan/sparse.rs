//! The sparse branch's kernels: the upload of the sparse map with its mask
//! (kernels/sparse_input.comp) and sparsity-invariant convolutions
//! (kernels/sparse_conv.comp). Both read and write whole tensors.

use super::{per_pixel, Batch, Builder, IoLayout, Placed, NONE};
use crate::gpu::kernels::{Act, SparseConvSpec, SparseInputSpec};

/// Adjacent pixels of a row per invocation of kernels/sparse_conv.comp: each
/// vec4 of weights read from shared memory feeds four pixels, and a kernel
/// row's input segment is read once for all four (K + 3 values instead of
/// 4K); four pixels' 16 accumulators are 64 floats, inside a Pascal thread's
/// registers.
const SPARSE_CONV_PIXELS: usize = 4;

impl Builder<'_> {
    /// The uploaded sparse disparity to the autoencoder's input `x` and mask `m`.
    pub(super) fn sparse_input(&mut self, io: IoLayout, x: usize, m: usize) {
        let (x, m) = (self.operand(x, 0), self.operand(m, 0));
        let (h, w) = (x.h, x.w);
        let spec = move |p: &Placed| SparseInputSpec {
            h: h as u32,
            w: w as u32,
            sd_off: io.sparse as u32,
            x_off: x.off(p),
            m_off: m.off(p),
            bstride: x.bstride,
            out_f32: x.f32,
        };
        self.push(
            "sparse_input",
            per_pixel(h * w),
            Batch::Axis(1),
            &[x.tensor, m.tensor],
            spec,
        )
        .fp32_math = true;
    }

    /// One sparsity-invariant convolution of `x` under mask `m` into `y`,
    /// writing the next mask into `next` if there is one.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn sparse_conv(
        &mut self,
        prefix: &str,
        x: usize,
        m: usize,
        y: usize,
        next: Option<usize>,
        k: usize,
        act: Act,
    ) {
        let (cin, cout) = (self.defs[x].channels, self.defs[y].channels);
        let (x, m, y) = (self.operand(x, 0), self.operand(m, 0), self.operand(y, 0));
        let next = next.map(|t| self.operand(t, 0));
        let (h, w) = (y.h, y.w);
        // sparse_conv.comp's MAX_K, MAX_COUT4 and MAX_WTS: the spec's sparse
        // layers (kernels 9 to 1, 16 channels) are inside them.
        assert!(
            k <= 9 && cout <= 16 && k * k * cin * cout.div_ceil(4) * 4 <= 6400,
            "{prefix}: a {k}x{k} sparse convolution {cin} -> {cout} is outside sparse_conv.comp's bounds"
        );
        // Shapes are multiples of 64, so sparse planes are multiples of 32 wide.
        assert!(
            w % SPARSE_CONV_PIXELS == 0,
            "{prefix}: a sparse plane {w} wide does not split into rows of {SPARSE_CONV_PIXELS} pixels"
        );
        let (w_off, b_off) = self.pack.params(prefix, true);
        let spec = move |p: &Placed| SparseConvSpec {
            cin: cin as u32,
            cout: cout as u32,
            h: h as u32,
            w: w as u32,
            k: k as u32,
            x_off: x.off(p),
            x_bstride: x.bstride,
            m_off: m.off(p),
            m_bstride: m.bstride,
            y_off: y.off(p),
            y_bstride: y.bstride,
            mn_off: next.map_or(NONE, |t| t.off(p)),
            w_off,
            b_off,
            act: act as u32,
            wide: y.f32,
            px: SPARSE_CONV_PIXELS as u32,
        };
        let mut touched = vec![x.tensor, m.tensor, y.tensor];
        touched.extend(next.map(|t| t.tensor));
        let groups = [(h * w).div_ceil(64 * SPARSE_CONV_PIXELS) as u32, 1, 1];
        self.push(prefix, groups, Batch::Axis(1), &touched, spec)
            .fp32_math = true;
    }
}
