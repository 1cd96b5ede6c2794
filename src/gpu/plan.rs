//! The fixed-shape plan: every tensor, every dispatch with its specialization
//! constants and workgroup counts, and the packed weights, derived once from
//! the model spec. Pure data, no Vulkan: the engine turns it into pipelines
//! and one recorded command buffer per batch size.

use super::kernels::{
    Act, Conv2dSpec, ConvTranspose2x2Spec, FrameToTensorSpec, Kernel, KernelSpec, PostprocessSpec,
    SkipTailSpec, SparseConvSpec, SparseInputSpec, SpecConstants, Upsample2xSpec, WinoGemmSpec,
    WinoInSpec, WinoOutSpec,
};
use super::memory::{self, Lifetime};
use crate::model::spec::{
    self, Variant, DECODER_CHANNELS, ENCODER_CHANNELS, SPARSE_CHANNELS, SPARSE_KERNELS,
};
use crate::model::{Shape, Weights};

/// Words of the per-frame header at the start of the io buffer.
pub const HEADER_WORDS: usize = 16;
/// Header word indices (kernels/common.glsl has the same).
pub mod header {
    /// Frame width in pixels.
    pub const FRAME_W: usize = 0;
    /// Frame height in pixels.
    pub const FRAME_H: usize = 1;
    /// Frame row stride in bytes.
    pub const STRIDE: usize = 2;
    /// Pixel format code.
    pub const FORMAT: usize = 3;
    /// Depth scale (f32 bits).
    pub const DEPTH_SCALE: usize = 4;
    /// Depth cap (f32 bits).
    pub const MAX_DEPTH: usize = 5;
}

/// Where things live in the host-visible io buffer, in 32-bit words.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IoLayout {
    /// Sparse disparity H/2 × W/2 (f32).
    pub sparse: usize,
    /// Output disparity H × W (f32).
    pub disparity: usize,
    /// Output depth H × W (f32).
    pub depth: usize,
    /// Start of the packed u8 frame; it runs to the end of the buffer, so it can grow.
    pub frame: usize,
}

/// How a dispatch's workgroup count scales with the batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Batch {
    /// The given axis of the workgroup count is multiplied by the batch size.
    Axis(usize),
    /// Runs once per frame whatever the batch.
    Once,
}

/// One compute dispatch of the plan.
#[derive(Clone, Debug, PartialEq)]
pub struct Dispatch {
    /// Layer or step name, for timings.
    pub name: String,
    /// The kernel and its specialization constants.
    pub spec: KernelSpec,
    /// Workgroups for one batch item.
    pub groups: [u32; 3],
    /// How the batch enters the workgroup count.
    pub batch: Batch,
    /// `Some(pp)`: recorded only into the command buffer with (or without) post-processing.
    pub only_pp: Option<bool>,
    /// Multiply in fp32 even in an fp16-arithmetic plan (the fp32 branch, see [`TensorInfo::wide`]).
    pub fp32_math: bool,
}

impl Dispatch {
    /// The kernel it runs.
    pub fn kernel(&self) -> Kernel {
        self.spec.kernel()
    }

    /// Workgroup counts for `batch` items.
    pub fn groups_for(&self, batch: u32) -> [u32; 3] {
        let mut g = self.groups;
        if let Batch::Axis(axis) = self.batch {
            g[axis] *= batch;
        }
        g
    }
}

/// A tensor of the activation arena, for inspection.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    /// Name (layer prefix, `image`, `u.{k}`, ...).
    pub name: String,
    /// Element offset of batch item 0.
    pub offset: usize,
    /// Channels.
    pub channels: usize,
    /// Height.
    pub height: usize,
    /// Width.
    pub width: usize,
    /// Stored as fp32 whatever the plan's precision; `offset` then counts fp32 elements.
    ///
    /// The sparse-input branch (image and DD, sparse autoencoder, skip
    /// module) is: its values span a wide range near clusters of VO points,
    /// and it is ~15% of the MACs.
    pub wide: bool,
}

/// The resolved plan.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Dispatches in execution order.
    pub dispatches: Vec<Dispatch>,
    /// Activation arena size in elements (both batch items).
    pub act_elements: usize,
    /// The arena size had no two tensors shared memory.
    pub unaliased_elements: usize,
    /// Every weight and bias, packed in the order the offsets name (storage precision).
    pub weights: Vec<f32>,
    /// The fp32 branch's weights and biases, kept fp32.
    pub weights32: Vec<f32>,
    /// Layout of the io buffer.
    pub io: IoLayout,
    /// Elements of the fp32 disparity buffer.
    pub accf_elements: usize,
    /// Every activation tensor.
    pub tensors: Vec<TensorInfo>,
}

/// Input words of the accf buffer: D at 0, d at 2·H·W (each for two items).
const D_ITEMS: usize = 2;

/// Where the placed tensors are, for the specialization constants.
struct Placed<'a> {
    defs: &'a [Def],
    offsets: &'a [usize],
    storage_bytes: usize,
}

impl Placed<'_> {
    /// Offset of tensor `t` plus `extra` elements, in the elements of the
    /// view the kernel reads it through (fp32 for wide tensors).
    fn at(&self, t: usize, extra: usize) -> u32 {
        let offset = if self.defs[t].wide {
            self.offsets[t] * self.storage_bytes / 4
        } else {
            self.offsets[t]
        };
        (offset + extra) as u32
    }
}

/// The specialization constants of a dispatch, once tensors are placed.
type MakeSpec = Box<dyn Fn(&Placed) -> KernelSpec>;

struct Pending {
    name: String,
    groups: [u32; 3],
    batch: Batch,
    only_pp: Option<bool>,
    fp32_math: bool,
    tensors: Vec<usize>,
    spec: MakeSpec,
}

struct Def {
    name: String,
    channels: usize,
    h: usize,
    w: usize,
    wide: bool,
}

impl Def {
    fn item(&self) -> usize {
        self.channels * self.h * self.w
    }
}

struct Builder<'a> {
    weights: &'a Weights,
    packed: Vec<f32>,
    packed32: Vec<f32>,
    defs: Vec<Def>,
    pending: Vec<Pending>,
}

const NONE: u32 = u32::MAX;

/// Largest shared input tile of conv2d.comp (elements) and its channel chunk.
const MAX_TILE: usize = 7000;
const MAX_CHUNK: usize = 8;

impl Builder<'_> {
    fn tensor(&mut self, name: impl Into<String>, channels: usize, h: usize, w: usize) -> usize {
        self.defs.push(Def {
            name: name.into(),
            channels,
            h,
            w,
            wide: false,
        });
        self.defs.len() - 1
    }

    /// A tensor that stays fp32 (see [`TensorInfo::wide`]).
    fn wide(&mut self, name: impl Into<String>, channels: usize, h: usize, w: usize) -> usize {
        let t = self.tensor(name, channels, h, w);
        self.defs[t].wide = true;
        t
    }

    /// Whether tensor `t` is fp32 (the kernels' `_F32` flags).
    fn flag(&self, t: usize) -> u32 {
        self.defs[t].wide as u32
    }

    /// Packs `{prefix}.weight` and `.bias` (in the fp32 buffer if `wide`); returns their offsets.
    fn params(&mut self, prefix: &str, wide: bool) -> (u32, u32) {
        let p = self.weights.layer(prefix);
        let packed = if wide {
            &mut self.packed32
        } else {
            &mut self.packed
        };
        let w = packed.len() as u32;
        packed.extend_from_slice(p.weight);
        let b = packed.len() as u32;
        packed.extend_from_slice(p.bias);
        (w, b)
    }

    /// Elements of one batch item of tensor `t`.
    fn bstride(&self, t: usize) -> u32 {
        self.defs[t].item() as u32
    }

    /// Adds a dispatch touching `tensors`; `spec` gives its constants once
    /// the tensors are placed (see [`Placed::at`]). Returns it, to mark it.
    fn push<S: SpecConstants>(
        &mut self,
        name: impl Into<String>,
        groups: [u32; 3],
        batch: Batch,
        tensors: &[usize],
        spec: impl Fn(&Placed) -> S + 'static,
    ) -> &mut Pending {
        self.pending.push(Pending {
            name: name.into(),
            groups,
            batch,
            only_pp: None,
            fp32_math: false,
            tensors: tensors.to_vec(),
            spec: Box::new(move |p| spec(p).into()),
        });
        self.pending.last_mut().expect("just pushed")
    }

    /// Conv of channels `[0, cin)` of `input` into channels from `out_ch` of `output`.
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        prefix: &str,
        input: usize,
        in_ch: usize,
        output: usize,
        out_ch: usize,
        stride: usize,
        act: Act,
    ) {
        let layer = self.weights.layer(prefix);
        let (cout, cin, k) = (layer.shape[0], layer.shape[1], layer.shape[2]);
        let (hin, win) = (self.defs[input].h, self.defs[input].w);
        let (hout, wout) = (self.defs[output].h, self.defs[output].w);
        let wide = self.defs[input].wide && self.defs[output].wide;
        if k == 3 && stride == 1 {
            self.winograd(prefix, input, in_ch, output, out_ch, act, None);
            return;
        }
        let (w_off, b_off) = self.params(prefix, wide);
        // Invocations per workgroup (conv2d.comp's LX, LY): 8 × 8, fewer for
        // outputs narrower than 64 or lower than 8, each computing 8 pixels.
        let lx = wout.div_ceil(8).next_power_of_two().min(8);
        let ly = hout.next_power_of_two().min(8);
        let ith = (ly - 1) * stride + k;
        // conv2d.comp pads tile rows to a multiple of 4 for vec4 loads.
        let itw = ((8 * lx - 1) * stride + k).next_multiple_of(4);
        let max_chunk = (MAX_TILE / (ith * itw)).clamp(1, MAX_CHUNK);
        let chunk = (1..=max_chunk.min(cin))
            .rev()
            .find(|c| cin % c == 0)
            .unwrap_or(1);
        let (in_bstride, out_bstride) = (self.bstride(input), self.bstride(output));
        let (in_f32, out_f32) = (self.flag(input), self.flag(output));
        let groups = [
            wout.div_ceil(8 * lx) as u32,
            hout.div_ceil(ly) as u32,
            cout.div_ceil(8) as u32,
        ];
        let spec = move |p: &Placed| Conv2dSpec {
            cin: cin as u32,
            cout: cout as u32,
            hin: hin as u32,
            win: win as u32,
            hout: hout as u32,
            wout: wout as u32,
            k: k as u32,
            stride: stride as u32,
            in_off: p.at(input, in_ch * hin * win),
            in_bstride,
            out_off: p.at(output, out_ch * hout * wout),
            out_bstride,
            w_off,
            b_off,
            act: act as u32,
            ci_chunk: chunk as u32,
            in_f32,
            out_f32,
            w_f32: wide as u32,
            lx: lx as u32,
            ly: ly as u32,
        };
        self.push(prefix, groups, Batch::Axis(2), &[input, output], spec)
            .fp32_math = wide;
    }
}

impl Builder<'_> {
    /// A stride-1 3×3 convolution as Winograd F(4×4, 3×3): input transform,
    /// 36 matrix products, output transform with bias, activation and the
    /// channel-slice write (kernels/wino_*.comp). The transformed weights
    /// U = G g Gᵀ are computed here, once, in f64. `reduce` (the offsets of
    /// a fused 1→Cin 1×1 conv + ReLU, in the fp32 weights) makes the input a
    /// one-channel map, as for skip.conv.
    #[allow(clippy::too_many_arguments)]
    fn winograd(
        &mut self,
        prefix: &str,
        input: usize,
        in_ch: usize,
        output: usize,
        out_ch: usize,
        act: Act,
        reduce: Option<(u32, u32)>,
    ) {
        let layer = self.weights.layer(prefix);
        let (cout, cin) = (layer.shape[0], layer.shape[1]);
        // The fp32 branch (see TensorInfo::wide) keeps V, bias and output fp32.
        let wide = self.defs[input].wide && self.defs[output].wide;
        let (hin, win) = (self.defs[input].h, self.defs[input].w);
        let (hout, wout) = (self.defs[output].h, self.defs[output].w);
        let (th, tw) = (hout.div_ceil(4), wout.div_ceil(4));
        let tiles = th * tw;
        // Rows of V and M padded for wino_gemm's vec4 loads of TB tiles.
        let tp = tiles.next_multiple_of(WINO_TB);
        let cop = cout.next_multiple_of(WINO_CB);
        // U is kept fp32 (the weights buffer of the fp32 branch): rounding it
        // to fp16 is amplified by the output transform to ~4e-3 of the range.
        self.packed32
            .resize(self.packed32.len().next_multiple_of(4), 0.0);
        let u_off = self.packed32.len() as u32;
        self.packed32
            .extend(winograd_weights(layer.weight, cout, cin, cop));
        let bias = if wide {
            &mut self.packed32
        } else {
            &mut self.packed
        };
        let b_off = bias.len() as u32;
        bias.extend_from_slice(layer.bias);
        let v_name = format!("{prefix}.wino.v");
        let v = if wide {
            self.wide(v_name, 36 * cin, 1, tp)
        } else {
            self.tensor(v_name, 36 * cin, 1, tp)
        };
        let (red, red_w, red_b) = reduce.map_or((0, 0, 0), |(w, b)| (1, w, b));
        // M stays fp32 in fp16 plans: the output transform sums its 36
        // values with weights up to 64 that cancel, and fp16 rounding of M
        // there costs ~4e-3 of the layer's range (V in fp16 costs 10x less).
        let m = self.wide(format!("{prefix}.wino.m"), 36 * cout, 1, tp);
        let (in_bstride, v_bstride) = (self.bstride(input), self.bstride(v));
        let (m_bstride, out_bstride) = (self.bstride(m), self.bstride(output));
        let (in_f32, v_f32, out_f32) = (self.flag(input), self.flag(v), self.flag(output));
        let (th, tw, tp) = (th as u32, tw as u32, tp as u32);
        let spec = move |p: &Placed| WinoInSpec {
            cin: cin as u32,
            hin: hin as u32,
            win: win as u32,
            th,
            tw,
            in_off: p.at(input, in_ch * hin * win),
            in_bstride,
            v_off: p.at(v, 0),
            v_bstride,
            in_f32,
            tp,
            v_f32,
            in_reduce: red,
            red_w,
            red_b,
        };
        let groups = [tiles.div_ceil(4 * 64) as u32, cin as u32, 1];
        self.push(
            format!("{prefix}.in"),
            groups,
            Batch::Axis(2),
            &[input, v],
            spec,
        )
        .fp32_math = wide;
        let spec = move |p: &Placed| WinoGemmSpec {
            cin: cin as u32,
            cout: cout as u32,
            tp,
            v_off: p.at(v, 0),
            v_bstride,
            m_off: p.at(m, 0),
            m_bstride,
            u_off,
            cop: cop as u32,
            v_f32,
        };
        let invocations = tp as usize / WINO_TB * (cop / WINO_CB);
        let groups = [invocations.div_ceil(64) as u32, 1, 36];
        self.push(
            format!("{prefix}.gemm"),
            groups,
            Batch::Axis(2),
            &[v, m],
            spec,
        )
        .fp32_math = wide;
        let spec = move |p: &Placed| WinoOutSpec {
            cout: cout as u32,
            hout: hout as u32,
            wout: wout as u32,
            th,
            tw,
            m_off: p.at(m, 0),
            m_bstride,
            out_off: p.at(output, out_ch * hout * wout),
            out_bstride,
            b_off,
            act: act as u32,
            out_f32,
            tp,
            w_f32: wide as u32,
        };
        let groups = [tiles.div_ceil(4 * 64) as u32, cout as u32, 1];
        self.push(
            format!("{prefix}.out"),
            groups,
            Batch::Axis(2),
            &[m, output],
            spec,
        )
        .fp32_math = wide;
    }
}

/// Tiles × output channels per invocation of kernels/wino_gemm.comp (its TB, CB).
const WINO_TB: usize = 8;
const WINO_CB: usize = 16;

/// Winograd F(4×4, 3×3) weights U = G g Gᵀ of a `[cout][cin][3][3]` kernel,
/// laid out `[36][cin][cop]` (output channels innermost, zero beyond `cout`)
/// so that kernels/wino_gemm.comp reads a block of output channels at once.
pub fn winograd_weights(weight: &[f32], cout: usize, cin: usize, cop: usize) -> Vec<f32> {
    const G: [[f64; 3]; 6] = [
        [0.25, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    let mut u = vec![0.0f32; 36 * cin * cop];
    for co in 0..cout {
        for ci in 0..cin {
            let g = &weight[(co * cin + ci) * 9..][..9];
            for i in 0..6 {
                for j in 0..6 {
                    let mut s = 0.0f64;
                    for a in 0..3 {
                        for b in 0..3 {
                            s += G[i][a] * g[a * 3 + b] as f64 * G[j][b];
                        }
                    }
                    u[((i * 6 + j) * cin + ci) * cop + co] = s as f32;
                }
            }
        }
    }
    u
}

fn per_pixel(n: usize) -> [u32; 3] {
    [n.div_ceil(64) as u32, 1, 1]
}

/// The per-frame steps that are not layers of the network: moving the
/// inputs in and the outputs out.
impl Builder<'_> {
    /// The u8 frame to the 3-channel image (and its mirror as batch item 1).
    fn frame_to_tensor(&mut self, io: IoLayout, image: usize) {
        let def = &self.defs[image];
        let (h, w) = (def.h, def.w);
        let (out_bstride, out_f32) = (self.bstride(image), self.flag(image));
        let spec = move |p: &Placed| FrameToTensorSpec {
            h: h as u32,
            w: w as u32,
            hdr: 0,
            frame: io.frame as u32,
            out_off: p.at(image, 0),
            out_bstride,
            out_f32,
        };
        self.push(
            "frame_to_tensor",
            per_pixel(h * w),
            Batch::Axis(1),
            &[image],
            spec,
        )
        .fp32_math = true;
    }

    /// The uploaded sparse disparity to the autoencoder's input `x` and mask `m`.
    fn sparse_input(&mut self, io: IoLayout, x: usize, m: usize) {
        let (h, w) = (self.defs[x].h, self.defs[x].w);
        let (bstride, out_f32) = (self.bstride(x), self.flag(x));
        let spec = move |p: &Placed| SparseInputSpec {
            h: h as u32,
            w: w as u32,
            sd_off: io.sparse as u32,
            x_off: p.at(x, 0),
            m_off: p.at(m, 0),
            bstride,
            out_f32,
        };
        self.push(
            "sparse_input",
            per_pixel(h * w),
            Batch::Axis(1),
            &[x, m],
            spec,
        )
        .fp32_math = true;
    }

    /// One sparsity-invariant convolution of `x` under mask `m` into `y`,
    /// writing the next mask into `next` if there is one.
    #[allow(clippy::too_many_arguments)]
    fn sparse_conv(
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
        let (h, w) = (self.defs[y].h, self.defs[y].w);
        let (w_off, b_off) = self.params(prefix, true);
        let (x_bstride, m_bstride, y_bstride) = (self.bstride(x), self.bstride(m), self.bstride(y));
        let wide = self.flag(y);
        let spec = move |p: &Placed| SparseConvSpec {
            cin: cin as u32,
            cout: cout as u32,
            h: h as u32,
            w: w as u32,
            k: k as u32,
            x_off: p.at(x, 0),
            x_bstride,
            m_off: p.at(m, 0),
            m_bstride,
            y_off: p.at(y, 0),
            y_bstride,
            mn_off: next.map_or(NONE, |t| p.at(t, 0)),
            w_off,
            b_off,
            act: act as u32,
            wide,
        };
        let mut touched = vec![x, m, y];
        touched.extend(next);
        self.push(prefix, per_pixel(h * w), Batch::Axis(1), &touched, spec)
            .fp32_math = true;
    }

    /// Bilinear ×2 of one channel of `input` into channel `out_ch` of `output`.
    fn upsample(&mut self, name: &str, input: usize, output: usize, out_ch: usize) {
        let (h, w) = (self.defs[input].h, self.defs[input].w);
        let (in_bstride, out_bstride) = (self.bstride(input), self.bstride(output));
        let (in_f32, out_f32) = (self.flag(input), self.flag(output));
        let wide = self.defs[input].wide && self.defs[output].wide;
        let spec = move |p: &Placed| Upsample2xSpec {
            h: h as u32,
            w: w as u32,
            in_off: p.at(input, 0),
            in_bstride,
            out_off: p.at(output, out_ch * 4 * h * w),
            out_bstride,
            mode: 0,
            in_f32,
            out_f32,
        };
        self.push(
            name,
            per_pixel(4 * h * w),
            Batch::Axis(1),
            &[input, output],
            spec,
        )
        .fp32_math = wide;
    }

    /// PyD-Net's disparity: the scaled sigmoid of channel 0 of `input`,
    /// bilinear ×2, into the fp32 disparity buffer at `d_off`.
    fn disparity_head(&mut self, input: usize, d_off: u32) {
        let (h, w) = (self.defs[input].h, self.defs[input].w);
        let (in_bstride, in_f32) = (self.bstride(input), self.flag(input));
        let spec = move |p: &Placed| Upsample2xSpec {
            h: h as u32,
            w: w as u32,
            in_off: p.at(input, 0),
            in_bstride,
            out_off: d_off,
            out_bstride: (4 * h * w) as u32,
            mode: 1,
            in_f32,
            out_f32: 0,
        };
        self.push(
            "disparity",
            per_pixel(4 * h * w),
            Batch::Axis(1),
            &[input],
            spec,
        );
    }

    /// The 2×2 transposed convolution of `input` into channels from `out_ch` of `output`.
    fn conv_transpose(&mut self, prefix: &str, input: usize, output: usize, out_ch: usize) {
        let (h, w) = (self.defs[input].h, self.defs[input].w);
        let (w_off, b_off) = self.params(prefix, false);
        let (in_bstride, out_bstride) = (self.bstride(input), self.bstride(output));
        let spec = move |p: &Placed| ConvTranspose2x2Spec {
            h: h as u32,
            w: w as u32,
            in_off: p.at(input, 0),
            in_bstride,
            out_off: p.at(output, out_ch * 4 * h * w),
            out_bstride,
            w_off,
            b_off,
        };
        self.push(
            prefix,
            per_pixel(h * w),
            Batch::Axis(1),
            &[input, output],
            spec,
        );
    }

    /// The skip module after skip.conv (`mixed`), with DD in channel 3 of
    /// `image`: d = D + out(relu(expand(mixed) + shortcut(DD))), into the
    /// fp32 disparity buffer.
    fn skip_tail(&mut self, mixed: usize, image: usize, d_off: u32, final_off: u32) {
        let (h, w) = (self.defs[mixed].h, self.defs[mixed].w);
        let (we, be) = self.params("skip.expand", true);
        let (ws, bs) = self.params("skip.shortcut", true);
        let (wo, bo) = self.params("skip.out", true);
        let (mix_bstride, dd_bstride) = (self.bstride(mixed), self.bstride(image));
        let (mix_f32, dd_f32) = (self.flag(mixed), self.flag(image));
        let spec = move |p: &Placed| SkipTailSpec {
            h: h as u32,
            w: w as u32,
            mix_off: p.at(mixed, 0),
            mix_bstride,
            dd_off: p.at(image, 3 * h * w),
            dd_bstride,
            d_off,
            out_off: final_off,
            we,
            be,
            ws,
            bs,
            wo,
            bo,
            mix_f32,
            dd_f32,
            w_f32: 1,
        };
        self.push(
            "skip.tail",
            per_pixel(h * w),
            Batch::Axis(1),
            &[mixed, image],
            spec,
        )
        .fp32_math = true;
    }

    /// Post-processing (flip blend if `pp`) and depth into the io buffer,
    /// recorded only into the command buffer with (or without) PP.
    fn postprocess(&mut self, io: IoLayout, shape: Shape, input: u32, pp: bool) {
        let (h, w) = (shape.height(), shape.width());
        let spec = move |_: &Placed| PostprocessSpec {
            h: h as u32,
            w: w as u32,
            d_off: input,
            pp: pp as u32,
            hdr: 0,
            disp_out: io.disparity as u32,
            depth_out: io.depth as u32,
        };
        let name = if pp { "post.pp" } else { "post" };
        self.push(name, per_pixel(h * w), Batch::Once, &[], spec)
            .only_pp = Some(pp);
    }
}

/// Builds the plan for `weights` at `shape` with activations of
/// `storage_bytes` (4 or 2) per element. `alias` lets tensors whose lifetimes
/// do not intersect share memory (off only to inspect intermediates).
pub fn build(weights: &Weights, shape: Shape, alias: bool, storage_bytes: usize) -> Plan {
    let variant = weights.variant();
    let (h, w) = (shape.height(), shape.width());
    let (h2, w2) = shape.level(1);
    let hw = h * w;
    let io = IoLayout {
        sparse: HEADER_WORDS,
        disparity: HEADER_WORDS + h2 * w2,
        depth: HEADER_WORDS + h2 * w2 + hw,
        frame: HEADER_WORDS + h2 * w2 + 2 * hw,
    };
    let d_off = 0u32;
    let final_off = (D_ITEMS * hw) as u32;
    let mut b = Builder {
        weights,
        packed: Vec::new(),
        packed32: Vec::new(),
        defs: Vec::new(),
        pending: Vec::new(),
    };

    let c0 = variant.input_channels();
    let image = b.wide("image", c0, h, w);
    b.frame_to_tensor(io, image);

    if variant == Variant::VopydNet {
        let mut x = b.wide("sparse.input", 1, h2, w2);
        let mut m = b.wide("sparse.mask.0", 1, h2, w2);
        b.sparse_input(io, x, m);
        for (i, (&k, &cout)) in SPARSE_KERNELS.iter().zip(&SPARSE_CHANNELS).enumerate() {
            let prefix = format!("sparse.{i}");
            let y = b.wide(prefix.clone(), cout, h2, w2);
            let next = (i < 4).then(|| b.wide(format!("sparse.mask.{}", i + 1), 1, h2, w2));
            let act = if i < 4 { Act::Relu } else { Act::Linear };
            b.sparse_conv(&prefix, x, m, y, next, k, act);
            x = y;
            if let Some(t) = next {
                m = t;
            }
        }
        b.upsample("upsample.dd", x, image, 3);
    }

    // Encoder level k writes f_k into the front channels of u_k, the decoder's input.
    let mut u = Vec::new();
    let mut prev = image;
    for k in 1..=6 {
        let (hk, wk) = shape.level(k);
        let c = ENCODER_CHANNELS[k - 1];
        let a = b.tensor(format!("encoder.{k}.a"), c, hk, wk);
        let uk = b.tensor(format!("u.{k}"), spec::decoder_input_channels(k), hk, wk);
        b.conv(&format!("encoder.{k}.a"), prev, 0, a, 0, 2, Act::Leaky);
        b.conv(&format!("encoder.{k}.b"), a, 0, uk, 0, 1, Act::Leaky);
        prev = uk;
        u.push(uk);
    }

    let mut e1 = 0;
    for k in (1..=6).rev() {
        let (hk, wk) = shape.level(k);
        let mut x = u[k - 1];
        for (i, &cout) in DECODER_CHANNELS.iter().enumerate() {
            let prefix = format!("decoder.{k}.conv.{i}");
            let y = b.tensor(prefix.clone(), cout, hk, wk);
            let act = if i + 1 == DECODER_CHANNELS.len() {
                Act::Linear
            } else {
                Act::Leaky
            };
            b.conv(&prefix, x, 0, y, 0, 1, act);
            x = y;
        }
        if k >= 2 {
            b.conv_transpose(
                &format!("decoder.{k}.up"),
                x,
                u[k - 2],
                ENCODER_CHANNELS[k - 2],
            );
        } else {
            e1 = x;
        }
    }
    b.disparity_head(e1, d_off);

    let mut post_input = d_off;
    if variant == Variant::VopydNet {
        // skip.reduce (1x1, 1 -> 16, ReLU) is computed inside skip.conv's
        // input load, so its 16-channel full-resolution output never exists.
        let mixed = b.wide("skip.conv", 16, h, w);
        let (rw, rb) = b.params("skip.reduce", true);
        b.winograd("skip.conv", image, 3, mixed, 0, Act::Relu, Some((rw, rb)));
        b.skip_tail(mixed, image, d_off, final_off);
        post_input = final_off;
    }
    for pp in [false, true] {
        b.postprocess(io, shape, post_input, pp);
    }
    b.finish(io, alias, storage_bytes, 2 * D_ITEMS * hw)
}

impl Builder<'_> {
    /// Places the tensors by liveness and resolves every dispatch's constants.
    fn finish(self, io: IoLayout, alias: bool, storage_bytes: usize, accf_elements: usize) -> Plan {
        // Liveness: a tensor lives from the first to the last dispatch touching it.
        let mut life: Vec<Option<(usize, usize)>> = vec![None; self.defs.len()];
        for (i, p) in self.pending.iter().enumerate() {
            for &t in &p.tensors {
                let l = life[t].get_or_insert((i, i));
                l.1 = i;
            }
        }
        let lifetimes: Vec<Lifetime> = self
            .defs
            .iter()
            .zip(&life)
            .map(|(d, l)| {
                let (first, last) = l.expect("every tensor is used");
                Lifetime {
                    size: 2 * d.item() * if d.wide { 4 / storage_bytes } else { 1 },
                    first,
                    last,
                }
            })
            .collect();
        let (offsets, act_elements) = memory::place(&lifetimes, alias);
        let (_, unaliased_elements) = memory::place(&lifetimes, false);
        let placed = Placed {
            defs: &self.defs,
            offsets: &offsets,
            storage_bytes,
        };
        let dispatches = self
            .pending
            .iter()
            .map(|p| Dispatch {
                name: p.name.clone(),
                spec: (p.spec)(&placed),
                groups: p.groups,
                batch: p.batch,
                only_pp: p.only_pp,
                fp32_math: p.fp32_math,
            })
            .collect();
        let tensors = self
            .defs
            .iter()
            .enumerate()
            .map(|(i, d)| TensorInfo {
                name: d.name.clone(),
                offset: placed.at(i, 0) as usize,
                channels: d.channels,
                height: d.h,
                width: d.w,
                wide: d.wide,
            })
            .collect();
        Plan {
            dispatches,
            act_elements,
            unaliased_elements,
            weights: self.packed,
            weights32: self.packed32,
            io,
            accf_elements,
            tensors,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_parameter_is_packed_once_and_aliasing_saves_memory() {
        for variant in [Variant::PydNet, Variant::VopydNet] {
            let weights = Weights::glorot(variant, 1);
            let plan = build(&weights, Shape::default(), true, 2);
            // Winograd layers hold 36 transformed values per 9 weights,
            // output channels padded to the GEMM's block, and start on a
            // vec4 (up to 3 zeros before each).
            let wino: Vec<WinoGemmSpec> = plan
                .dispatches
                .iter()
                .filter_map(|d| match d.spec {
                    KernelSpec::WinoGemm(s) => Some(s),
                    _ => None,
                })
                .collect();
            let extra: usize = wino
                .iter()
                .map(|s| {
                    let (cin, cout, cop) = (s.cin as usize, s.cout as usize, s.cop as usize);
                    36 * cin * cop - 9 * cin * cout
                })
                .sum();
            assert!(extra > 0);
            let packed = plan.weights.len() + plan.weights32.len();
            let expected = spec::parameter_count(variant) + extra;
            assert!(
                (expected..expected + 4 * wino.len()).contains(&packed),
                "{packed} packed, {expected} expected"
            );
            assert!(plan.act_elements * 2 < plan.unaliased_elements, "{variant}");
            let names: Vec<_> = plan.dispatches.iter().map(|d| d.name.as_str()).collect();
            assert_eq!(names.first(), Some(&"frame_to_tensor"));
            assert_eq!(names.last(), Some(&"post.pp"));
        }
    }

    /// Y = Aᵀ [U ⊙ (Bᵀ d B)] A on a 6×6 patch, with the kernels' Bᵀ and Aᵀ.
    fn winograd_tile(u: &[f32], d: &[[f64; 6]; 6]) -> [[f64; 4]; 4] {
        const BT: [[f64; 6]; 6] = [
            [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
            [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
            [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
            [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
            [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
            [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
        ];
        const AT: [[f64; 6]; 4] = [
            [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
            [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
            [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
            [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
        ];
        let mut m = [[0.0f64; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                let mut v = 0.0;
                for a in 0..6 {
                    for b in 0..6 {
                        v += BT[i][a] * d[a][b] * BT[j][b];
                    }
                }
                m[i][j] = v * u[i * 6 + j] as f64;
            }
        }
        let mut y = [[0.0f64; 4]; 4];
        for (i, row) in y.iter_mut().enumerate() {
            for (j, out) in row.iter_mut().enumerate() {
                for a in 0..6 {
                    for b in 0..6 {
                        *out += AT[i][a] * m[a][b] * AT[j][b];
                    }
                }
            }
        }
        y
    }

    #[test]
    fn winograd_weights_reproduce_the_direct_3x3_convolution() {
        // One output channel of two (the second padded to 16), input channel 1 of 3.
        let (cout, cin, cop) = (2, 3, 16);
        let weight: Vec<f32> = (0..cout * cin * 9)
            .map(|i| ((i * 7919) % 23) as f32 / 11.0 - 1.0)
            .collect();
        let u = winograd_weights(&weight, cout, cin, cop);
        assert_eq!(u.len(), 36 * cin * cop);
        let (co, ci) = (1, 1);
        let uc: Vec<f32> = (0..36).map(|c| u[(c * cin + ci) * cop + co]).collect();
        assert!(
            (0..36).all(|c| u[(c * cin + ci) * cop + 5] == 0.0),
            "padding is zero"
        );
        let mut d = [[0.0f64; 6]; 6];
        for (y, row) in d.iter_mut().enumerate() {
            for (x, v) in row.iter_mut().enumerate() {
                *v = ((y * 6 + x) as f64 * 0.37).sin();
            }
        }
        let g = &weight[(co * cin + ci) * 9..][..9];
        let y = winograd_tile(&uc, &d);
        for oy in 0..4 {
            for ox in 0..4 {
                let mut direct = 0.0f64;
                for a in 0..3 {
                    for b in 0..3 {
                        direct += g[a * 3 + b] as f64 * d[oy + a][ox + b];
                    }
                }
                assert!(
                    (y[oy][ox] - direct).abs() < 1e-5,
                    "({oy},{ox}): {} vs {direct}",
                    y[oy][ox]
                );
            }
        }
    }
}
