//! The fixed-shape plan: every tensor, every dispatch with its specialization
//! constants and workgroup counts, and the packed weights, derived once from
//! the model spec. Pure data, no Vulkan: the engine turns it into pipelines
//! and one recorded command buffer per batch size.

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
    /// Kernel file stem in kernels/.
    pub kernel: &'static str,
    /// Specialization constants, ids 0.. in order.
    pub spec: Vec<u32>,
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

/// A specialization value before placement: a constant or a tensor offset.
#[derive(Clone, Copy, Debug)]
enum Spec {
    Val(u32),
    /// Offset of tensor `.0` plus `.1` elements.
    Act(usize, usize),
}

struct Pending {
    dispatch: Dispatch,
    spec: Vec<Spec>,
    tensors: Vec<usize>,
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

    fn flag(&self, t: usize) -> Spec {
        Spec::Val(self.defs[t].wide as u32)
    }

    /// Marks the last dispatch as computing in fp32.
    fn fp32_math(&mut self) {
        self.pending
            .last_mut()
            .expect("a dispatch")
            .dispatch
            .fp32_math = true;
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

    fn bstride(&self, t: usize) -> Spec {
        Spec::Val(self.defs[t].item() as u32)
    }

    fn push(
        &mut self,
        name: impl Into<String>,
        kernel: &'static str,
        spec: Vec<Spec>,
        groups: [u32; 3],
        batch: Batch,
        tensors: Vec<usize>,
    ) {
        self.pending.push(Pending {
            dispatch: Dispatch {
                name: name.into(),
                kernel,
                spec: Vec::new(),
                groups,
                batch,
                only_pp: None,
                fp32_math: false,
            },
            spec,
            tensors,
        });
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
        act: u32,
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
        let spec = vec![
            Spec::Val(cin as u32),
            Spec::Val(cout as u32),
            Spec::Val(hin as u32),
            Spec::Val(win as u32),
            Spec::Val(hout as u32),
            Spec::Val(wout as u32),
            Spec::Val(k as u32),
            Spec::Val(stride as u32),
            Spec::Act(input, in_ch * hin * win),
            self.bstride(input),
            Spec::Act(output, out_ch * hout * wout),
            self.bstride(output),
            Spec::Val(w_off),
            Spec::Val(b_off),
            Spec::Val(act),
            Spec::Val(chunk as u32),
            self.flag(input),
            self.flag(output),
            Spec::Val(wide as u32),
            Spec::Val(lx as u32),
            Spec::Val(ly as u32),
        ];
        let groups = [
            wout.div_ceil(8 * lx) as u32,
            hout.div_ceil(ly) as u32,
            cout.div_ceil(8) as u32,
        ];
        self.push(
            prefix,
            "conv2d",
            spec,
            groups,
            Batch::Axis(2),
            vec![input, output],
        );
        if wide {
            self.fp32_math();
        }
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
        act: u32,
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
        let spec = vec![
            Spec::Val(cin as u32),
            Spec::Val(hin as u32),
            Spec::Val(win as u32),
            Spec::Val(th as u32),
            Spec::Val(tw as u32),
            Spec::Act(input, in_ch * hin * win),
            self.bstride(input),
            Spec::Act(v, 0),
            self.bstride(v),
            self.flag(input),
            Spec::Val(tp as u32),
            self.flag(v),
            Spec::Val(red),
            Spec::Val(red_w),
            Spec::Val(red_b),
        ];
        let groups = [tiles.div_ceil(4 * 64) as u32, cin as u32, 1];
        self.push(
            format!("{prefix}.in"),
            "wino_in",
            spec,
            groups,
            Batch::Axis(2),
            vec![input, v],
        );
        if wide {
            self.fp32_math();
        }
        let spec = vec![
            Spec::Val(cin as u32),
            Spec::Val(cout as u32),
            Spec::Val(tp as u32),
            Spec::Act(v, 0),
            self.bstride(v),
            Spec::Act(m, 0),
            self.bstride(m),
            Spec::Val(u_off),
            Spec::Val(cop as u32),
            self.flag(v),
        ];
        let invocations = tp / WINO_TB * (cop / WINO_CB);
        let groups = [invocations.div_ceil(64) as u32, 1, 36];
        self.push(
            format!("{prefix}.gemm"),
            "wino_gemm",
            spec,
            groups,
            Batch::Axis(2),
            vec![v, m],
        );
        if wide {
            self.fp32_math();
        }
        let spec = vec![
            Spec::Val(cout as u32),
            Spec::Val(hout as u32),
            Spec::Val(wout as u32),
            Spec::Val(th as u32),
            Spec::Val(tw as u32),
            Spec::Act(m, 0),
            self.bstride(m),
            Spec::Act(output, out_ch * hout * wout),
            self.bstride(output),
            Spec::Val(b_off),
            Spec::Val(act),
            self.flag(output),
            Spec::Val(tp as u32),
            Spec::Val(wide as u32),
        ];
        let groups = [tiles.div_ceil(4 * 64) as u32, cout as u32, 1];
        self.push(
            format!("{prefix}.out"),
            "wino_out",
            spec,
            groups,
            Batch::Axis(2),
            vec![m, output],
        );
        if wide {
            self.fp32_math();
        }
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

const ACT_LINEAR: u32 = 0;
const ACT_RELU: u32 = 1;
const ACT_LEAKY: u32 = 2;

fn per_pixel(n: usize) -> [u32; 3] {
    [n.div_ceil(64) as u32, 1, 1]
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
    let spec = vec![
        Spec::Val(h as u32),
        Spec::Val(w as u32),
        Spec::Val(0),
        Spec::Val(io.frame as u32),
        Spec::Act(image, 0),
        b.bstride(image),
        b.flag(image),
    ];
    b.push(
        "frame_to_tensor",
        "frame_to_tensor",
        spec,
        per_pixel(hw),
        Batch::Axis(1),
        vec![image],
    );
    b.fp32_math();

    if variant == Variant::VopydNet {
        let plane = (h2 * w2) as u32;
        let mut x = b.wide("sparse.input", 1, h2, w2);
        let mut m = b.wide("sparse.mask.0", 1, h2, w2);
        let spec = vec![
            Spec::Val(h2 as u32),
            Spec::Val(w2 as u32),
            Spec::Val(io.sparse as u32),
            Spec::Act(x, 0),
            Spec::Act(m, 0),
            Spec::Val(plane),
            b.flag(x),
        ];
        b.push(
            "sparse_input",
            "sparse_input",
            spec,
            per_pixel(h2 * w2),
            Batch::Axis(1),
            vec![x, m],
        );
        b.fp32_math();
        let mut cin = 1;
        for (i, (&k, &cout)) in SPARSE_KERNELS.iter().zip(&SPARSE_CHANNELS).enumerate() {
            let prefix = format!("sparse.{i}");
            let y = b.wide(prefix.clone(), cout, h2, w2);
            let next = (i < 4).then(|| b.wide(format!("sparse.mask.{}", i + 1), 1, h2, w2));
            let (w_off, b_off) = b.params(&prefix, true);
            let spec = vec![
                Spec::Val(cin as u32),
                Spec::Val(cout as u32),
                Spec::Val(h2 as u32),
                Spec::Val(w2 as u32),
                Spec::Val(k as u32),
                Spec::Act(x, 0),
                b.bstride(x),
                Spec::Act(m, 0),
                Spec::Val(plane),
                Spec::Act(y, 0),
                b.bstride(y),
                next.map_or(Spec::Val(NONE), |t| Spec::Act(t, 0)),
                Spec::Val(w_off),
                Spec::Val(b_off),
                Spec::Val(if i < 4 { ACT_RELU } else { ACT_LINEAR }),
                b.flag(y),
            ];
            let mut touched = vec![x, m, y];
            touched.extend(next);
            b.push(
                prefix,
                "sparse_conv",
                spec,
                per_pixel(h2 * w2),
                Batch::Axis(1),
                touched,
            );
            b.fp32_math();
            x = y;
            if let Some(t) = next {
                m = t;
            }
            cin = cout;
        }
        let spec = vec![
            Spec::Val(h2 as u32),
            Spec::Val(w2 as u32),
            Spec::Act(x, 0),
            b.bstride(x),
            Spec::Act(image, 3 * hw),
            b.bstride(image),
            Spec::Val(0),
            b.flag(x),
            b.flag(image),
        ];
        b.push(
            "upsample.dd",
            "upsample2x",
            spec,
            per_pixel(hw),
            Batch::Axis(1),
            vec![x, image],
        );
        b.fp32_math();
    }

    // Encoder level k writes f_k into the front channels of u_k, the decoder's input.
    let mut u = Vec::new();
    let (mut prev, mut prev_ch) = (image, c0);
    for k in 1..=6 {
        let (hk, wk) = shape.level(k);
        let c = ENCODER_CHANNELS[k - 1];
        let a = b.tensor(format!("encoder.{k}.a"), c, hk, wk);
        let uk = b.tensor(format!("u.{k}"), spec::decoder_input_channels(k), hk, wk);
        b.conv(&format!("encoder.{k}.a"), prev, 0, a, 0, 2, ACT_LEAKY);
        b.conv(&format!("encoder.{k}.b"), a, 0, uk, 0, 1, ACT_LEAKY);
        let _ = prev_ch;
        prev = uk;
        prev_ch = c;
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
                ACT_LINEAR
            } else {
                ACT_LEAKY
            };
            b.conv(&prefix, x, 0, y, 0, 1, act);
            x = y;
        }
        if k >= 2 {
            let prefix = format!("decoder.{k}.up");
            let below = u[k - 2];
            let (w_off, b_off) = b.params(&prefix, false);
            let (hb, wb) = shape.level(k - 1);
            let spec = vec![
                Spec::Val(hk as u32),
                Spec::Val(wk as u32),
                Spec::Act(x, 0),
                b.bstride(x),
                Spec::Act(below, ENCODER_CHANNELS[k - 2] * hb * wb),
                b.bstride(below),
                Spec::Val(w_off),
                Spec::Val(b_off),
            ];
            b.push(
                prefix,
                "conv_transpose2x2",
                spec,
                per_pixel(hk * wk),
                Batch::Axis(1),
                vec![x, below],
            );
        } else {
            e1 = x;
        }
    }
    let spec = vec![
        Spec::Val(h2 as u32),
        Spec::Val(w2 as u32),
        Spec::Act(e1, 0),
        b.bstride(e1),
        Spec::Val(d_off),
        Spec::Val(hw as u32),
        Spec::Val(1),
        b.flag(e1),
        Spec::Val(0),
    ];
    b.push(
        "disparity",
        "upsample2x",
        spec,
        per_pixel(hw),
        Batch::Axis(1),
        vec![e1],
    );

    let mut post_input = d_off;
    if variant == Variant::VopydNet {
        // skip.reduce (1x1, 1 -> 16, ReLU) is computed inside skip.conv's
        // input load, so its 16-channel full-resolution output never exists.
        let mixed = b.wide("skip.conv", 16, h, w);
        let (rw, rb) = b.params("skip.reduce", true);
        b.winograd("skip.conv", image, 3, mixed, 0, ACT_RELU, Some((rw, rb)));
        let (we, be) = b.params("skip.expand", true);
        let (ws, bs) = b.params("skip.shortcut", true);
        let (wo, bo) = b.params("skip.out", true);
        let spec = vec![
            Spec::Val(h as u32),
            Spec::Val(w as u32),
            Spec::Act(mixed, 0),
            b.bstride(mixed),
            Spec::Act(image, 3 * hw),
            b.bstride(image),
            Spec::Val(d_off),
            Spec::Val(final_off),
            Spec::Val(we),
            Spec::Val(be),
            Spec::Val(ws),
            Spec::Val(bs),
            Spec::Val(wo),
            Spec::Val(bo),
            b.flag(mixed),
            b.flag(image),
            Spec::Val(1),
        ];
        b.push(
            "skip.tail",
            "skip_tail",
            spec,
            per_pixel(hw),
            Batch::Axis(1),
            vec![mixed, image],
        );
        b.fp32_math();
        post_input = final_off;
    }
    for pp in [false, true] {
        let spec = vec![
            Spec::Val(h as u32),
            Spec::Val(w as u32),
            Spec::Val(post_input),
            Spec::Val(pp as u32),
            Spec::Val(0),
            Spec::Val(io.disparity as u32),
            Spec::Val(io.depth as u32),
        ];
        b.push(
            if pp { "post.pp" } else { "post" },
            "postprocess",
            spec,
            per_pixel(hw),
            Batch::Once,
            vec![],
        );
        b.pending.last_mut().expect("just pushed").dispatch.only_pp = Some(pp);
    }

    // Liveness: a tensor lives from the first to the last dispatch touching it.
    let mut life: Vec<Option<(usize, usize)>> = vec![None; b.defs.len()];
    for (i, p) in b.pending.iter().enumerate() {
        for &t in &p.tensors {
            let l = life[t].get_or_insert((i, i));
            l.1 = i;
        }
    }
    let lifetimes: Vec<Lifetime> = b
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
    let dispatches = b
        .pending
        .into_iter()
        .map(|p| {
            let mut d = p.dispatch;
            d.spec = p
                .spec
                .iter()
                .map(|s| match *s {
                    Spec::Val(v) => v,
                    Spec::Act(t, extra) if b.defs[t].wide => {
                        (offsets[t] * storage_bytes / 4 + extra) as u32
                    }
                    Spec::Act(t, extra) => (offsets[t] + extra) as u32,
                })
                .collect();
            d
        })
        .collect();
    let tensors = b
        .defs
        .iter()
        .zip(&offsets)
        .map(|(d, &offset)| TensorInfo {
            name: d.name.clone(),
            offset: if d.wide {
                offset * storage_bytes / 4
            } else {
                offset
            },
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
        weights: b.packed,
        weights32: b.packed32,
        io,
        accf_elements: 2 * D_ITEMS * hw,
        tensors,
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
            let wino: Vec<_> = plan
                .dispatches
                .iter()
                .filter(|d| d.kernel == "wino_gemm")
                .collect();
            let extra: usize = wino
                .iter()
                .map(|d| {
                    let (cin, cout, cop) =
                        (d.spec[0] as usize, d.spec[1] as usize, d.spec[8] as usize);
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
