//! The network's last steps, which write the fp32 disparity buffer: the
//! disparity heads (kernels/upsample2x.comp's sigmoid mode for PyD-Net,
//! kernels/activate.comp's for Monodepth) and the fused skip tail
//! (kernels/skip_tail.comp).

use super::fuse::Tail;

/// Pixels per invocation of kernels/skip_tail.comp: each weight read from
/// shared memory feeds four pixels' products (register blocking, as the
/// GEMM's 8×8 tile does), and 16 vec4 activations plus 8 floats a pixel
/// stay well inside a Pascal thread's registers.
const SKIP_TAIL_PIXELS: usize = 4;
use super::{per_channel, per_pixel, Batch, Builder, Placed, View};
use crate::gpu::kernels::{Act, ActivateSpec, SkipTailSpec, Upsample2xSpec};
use crate::model::graph::{Graph, NodeId};

impl Builder<'_> {
    /// PyD-Net's disparity: the scaled sigmoid of channel 0 of `input`,
    /// bilinear ×2, into the fp32 disparity buffer at `d_off`.
    pub(super) fn disparity_head(&mut self, view: View, channel: usize, d_off: u32) {
        let input = self.view(view).channel(channel);
        let (h, w) = (input.h, input.w);
        let spec = move |p: &Placed| Upsample2xSpec {
            h: h as u32,
            w: w as u32,
            in_off: input.off(p),
            in_bstride: input.bstride,
            out_off: d_off,
            out_bstride: (4 * h * w) as u32,
            mode: 1,
            in_f32: input.f32,
            out_f32: 0,
        };
        self.push(
            "disparity",
            per_pixel(4 * h * w),
            Batch::Axis(1),
            &[input.tensor],
            spec,
        );
    }

    /// Monodepth's disparity: the scaled sigmoid of channel `channel` of
    /// `view`, at full resolution, into the fp32 disparity buffer at `d_off`.
    pub(super) fn disparity_full(&mut self, view: View, channel: usize, d_off: u32) {
        let input = self.view(view).channel(channel);
        let plane = input.plane;
        let spec = move |p: &Placed| ActivateSpec {
            plane: plane as u32,
            in_off: input.off(p),
            in_bstride: input.bstride,
            out_off: d_off,
            out_bstride: plane as u32,
            act: Act::Sigmoid as u32,
            in_f32: input.f32,
            out_f32: 0,
            out_accf: 1,
        };
        self.push(
            "disparity",
            per_channel(plane, 1),
            Batch::Axis(2),
            &[input.tensor],
            spec,
        );
    }

    /// The fused skip tail ([`Tail`]) on `mixed` and `dd`: d = D +
    /// out(relu(expand(mixed) + shortcut(dd))), into the fp32 disparity buffer.
    pub(super) fn skip_tail(
        &mut self,
        tail: Tail,
        mixed: View,
        dd: View,
        graph: &Graph,
        d_off: u32,
        final_off: u32,
    ) {
        let prefix = |id: NodeId| {
            let param = graph
                .node(id)
                .op
                .param()
                .expect("the tail's nodes are convolutions");
            graph.param(param).prefix.clone()
        };
        let (mix, dd) = (self.view(mixed), self.view(dd));
        let (h, w) = (mix.h, mix.w);
        let len = |id: NodeId| {
            let p = self.pack.weights.layer(&prefix(id));
            p.weight.len() + p.bias.len()
        };
        let total = len(tail.expand) + len(tail.shortcut) + len(tail.out);
        self.pack.reserve(true, total);
        let (we, be) = self.pack.params(&prefix(tail.expand), true);
        let (ws, bs) = self.pack.params(&prefix(tail.shortcut), true);
        let (wo, bo) = self.pack.params(&prefix(tail.out), true);
        let spec = move |p: &Placed| SkipTailSpec {
            h: h as u32,
            w: w as u32,
            mix_off: mix.off(p),
            mix_bstride: mix.bstride,
            dd_off: dd.off(p),
            dd_bstride: dd.bstride,
            d_off,
            out_off: final_off,
            we,
            be,
            ws,
            bs,
            wo,
            bo,
            mix_f32: mix.f32,
            dd_f32: dd.f32,
            w_f32: 1,
            px: SKIP_TAIL_PIXELS as u32,
        };
        self.push(
            "skip.tail",
            [(h * w).div_ceil(64 * SKIP_TAIL_PIXELS) as u32, 1, 1],
            Batch::Axis(1),
            &[mix.tensor, dd.tensor],
            spec,
        )
        .fp32_math = true;
    }
}
