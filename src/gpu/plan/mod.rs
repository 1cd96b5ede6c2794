//! The fixed-shape plan: every tensor, every dispatch with its specialization
//! constants and workgroup counts, and the packed weights, derived once from
//! the model spec. Pure data, no Vulkan: the engine turns it into pipelines
//! and one recorded command buffer per batch size.
//!
//! The planner is split by job, as ncnn's is:
//! - [`fuse`]: the fusion rules, matched on the graph;
//! - [`place`]: which tensor each node's output is a view of, which stay
//!   fp32, and where the tensors lie in the arena by liveness;
//! - [`pack`]: the weights buffers, in windows no layer straddles;
//! - one emitter module per kernel family, each turning a node (or a fused
//!   group) into dispatches with their [`KernelSpec`]s: [`conv`] (direct and
//!   transposed convolutions, and the rule that picks a family), [`gemm`]
//!   (implicit GEMM with the residual epilogue), [`winograd`],
//!   [`sparse`] (the sparse input and sparsity-invariant convolutions),
//!   [`resample`] (upsampling and pooling), [`elementwise`] (add, activation),
//!   [`head`] (the disparity heads and the fused skip tail) and [`io`] (the
//!   frame upload and post-processing);
//! - this module: the plan's types and the lowering, one `match` arm per
//!   [`Op`] (no wildcard, so a new op is a compile error here).

mod conv;
mod elementwise;
mod fuse;
mod gemm;
mod head;
mod io;
mod pack;
mod place;
mod resample;
mod sparse;
mod winograd;

pub use conv::{conv_family, ConvFamily, MAX_CONV_KERNEL};
pub use io::{
    camera_map_groups, guided_median_groups, CameraMapMode, MAX_CAMERA_SIDE, MAX_GUIDED_REACH,
};

use super::error::GpuError;
use super::kernels::{Act, Bool32, Kernel, KernelSpec, SpecConstants};
use crate::model::graph::{Activation, Graph, Input, Interpolation, NodeId, Op};
use crate::model::{Shape, Weights};
use fuse::Fusions;
use pack::Packer;
use place::{Def, Placed};
use std::ops::Range;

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
    /// Width of the reply's map (kernels/camera_map.comp).
    pub const CAM_W: usize = 6;
    /// Height of the reply's map.
    pub const CAM_H: usize = 7;
    /// Word offset of the reply's map in the io buffer.
    pub const CAM_OFF: usize = 8;
    /// [`CameraMapMode`](super::CameraMapMode) of the reply's map.
    pub const CAM_MODE: usize = 9;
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
    /// The [`WEIGHT_WINDOW_BYTES`] windows of the weights and the fp32
    /// weights that the dispatch's weight offsets count from.
    pub window: WeightWindow,
    /// The workgroup count is read from the engine's indirect buffer, which
    /// the host writes for each frame; `groups` is then the most it may be.
    pub indirect: bool,
}

/// Which window of each weights buffer a dispatch sees: the buffers are
/// bound in windows of [`WEIGHT_WINDOW_BYTES`], so a network whose weights
/// exceed a device's largest storage-buffer binding (128 MiB on many, and
/// ResNet50's are 234 MB in fp32) still runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct WeightWindow {
    /// Window index into the weights (storage precision).
    pub wts: u32,
    /// Window index into the fp32 weights.
    pub wts32: u32,
}

/// Bytes of one weights window: 2^27, the smallest maxStorageBufferRange
/// Vulkan allows, so every device binds one. No layer's parameters straddle
/// a window: the packer pads to the next one instead.
pub const WEIGHT_WINDOW_BYTES: usize = 1 << 27;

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

/// The dispatches that compute some graph nodes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Step {
    /// The graph nodes computed (a fused group, or one node).
    pub nodes: Vec<NodeId>,
    /// Their dispatches in [`Plan::dispatches`]; empty for a concatenation
    /// whose inputs were written in place.
    pub dispatches: Range<usize>,
}

/// The resolved plan.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Dispatches in execution order.
    pub dispatches: Vec<Dispatch>,
    /// How the graph's nodes map to the dispatches, in execution order
    /// (post-processing, which is not a graph node, is in none).
    pub steps: Vec<Step>,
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

/// The specialization constants of a dispatch, once tensors are placed.
type MakeSpec = Box<dyn Fn(&Placed) -> KernelSpec>;

/// A dispatch whose tensors are not placed yet.
struct Pending {
    window: WeightWindow,
    name: String,
    groups: [u32; 3],
    batch: Batch,
    only_pp: Option<bool>,
    fp32_math: bool,
    indirect: bool,
    tensors: Vec<usize>,
    spec: MakeSpec,
}

/// What the emitters build: the tensors, the packed weights and the
/// dispatches, in execution order.
struct Builder<'a> {
    pack: Packer<'a>,
    defs: Vec<Def>,
    pending: Vec<Pending>,
    /// The convolution family to use wherever it can run (see [`conv_family`]).
    force: Option<ConvFamily>,
}

/// The "no tensor" offset of an optional operand.
const NONE: u32 = u32::MAX;

/// A tensor as one dispatch reads or writes it: what every kernel's
/// `*_off`, `*_bstride` and `*_f32` constants are made of.
#[derive(Clone, Copy, Debug)]
struct Operand {
    tensor: usize,
    /// Elements from the tensor's start to the first channel touched.
    skip: usize,
    /// Elements of one channel.
    plane: usize,
    /// Height of the tensor.
    h: usize,
    /// Width of the tensor.
    w: usize,
    /// Elements of one batch item (the kernels' `*_bstride`).
    bstride: u32,
    /// The tensor is fp32 (the kernels' `*_f32`; see [`TensorInfo::wide`]).
    f32: Bool32,
}

impl Operand {
    /// The first element touched, once tensors are placed (the kernels' `*_off`).
    fn off(&self, p: &Placed) -> u32 {
        p.at(self.tensor, self.skip)
    }

    /// The same tensor from `c` channels further on.
    fn channel(self, c: usize) -> Operand {
        Operand {
            skip: self.skip + c * self.plane,
            ..self
        }
    }

    /// Whether the tensor is fp32.
    fn wide(&self) -> bool {
        self.f32 != 0
    }
}

impl Builder<'_> {
    /// Tensor `t` from its channel `channel` on.
    fn operand(&self, t: usize, channel: usize) -> Operand {
        let d = &self.defs[t];
        Operand {
            tensor: t,
            skip: channel * d.h * d.w,
            plane: d.h * d.w,
            h: d.h,
            w: d.w,
            bstride: d.item() as u32,
            f32: d.wide as Bool32,
        }
    }

    /// The tensor and channels of a node's output.
    fn view(&self, v: View) -> Operand {
        self.operand(v.tensor, v.channel)
    }

    /// Adds a dispatch touching `tensors`; `spec` gives its constants once
    /// the tensors are placed (see [`Operand::off`]). Returns it, to mark it.
    fn push<S: SpecConstants>(
        &mut self,
        name: impl Into<String>,
        groups: [u32; 3],
        batch: Batch,
        tensors: &[usize],
        spec: impl Fn(&Placed) -> S + 'static,
    ) -> &mut Pending {
        self.pending.push(Pending {
            window: self.pack.window,
            name: name.into(),
            groups,
            batch,
            only_pp: None,
            fp32_math: false,
            indirect: false,
            tensors: tensors.to_vec(),
            spec: Box::new(move |p| spec(p).into()),
        });
        self.pending.last_mut().expect("just pushed")
    }
}

/// Workgroups of 64 over `n` elements (the batch item goes on y).
fn per_pixel(n: usize) -> [u32; 3] {
    [n.div_ceil(64) as u32, 1, 1]
}

/// Workgroups of 64 over a plane of `n` elements, one row of them per channel
/// (the batch item goes on z).
fn per_channel(n: usize, channels: usize) -> [u32; 3] {
    [n.div_ceil(64) as u32, channels as u32, 1]
}

/// Builds the plan for `weights` at `shape` with activations of
/// `storage_bytes` (4 or 2) per element. `alias` lets tensors whose lifetimes
/// do not intersect share memory (off only to inspect intermediates).
///
/// The plan is a lowering of the network's [`Graph`]: each node becomes a
/// dispatch, a part of a fused dispatch ([`Fusions`]), or, for a
/// concatenation, nothing at all, since its inputs write straight into its
/// tensor at their channel offsets.
pub fn build(
    weights: &Weights,
    shape: Shape,
    alias: bool,
    storage_bytes: usize,
) -> Result<Plan, GpuError> {
    build_forcing(weights, shape, alias, storage_bytes, None)
}

/// [`build`], with every convolution that `force`'s family can run lowered
/// to it instead of the one [`conv_family`]'s rule picks: to measure the
/// families against each other (`vopyd bench --conv-family`) and to test
/// each on every layer shape. Convolutions inside a fusion keep the family
/// the fusion is made of.
pub fn build_forcing(
    weights: &Weights,
    shape: Shape,
    alias: bool,
    storage_bytes: usize,
    force: Option<ConvFamily>,
) -> Result<Plan, GpuError> {
    build_with(weights, shape, alias, storage_bytes, force, None)
}

/// [`build_forcing`], with every frame's disparity refined by `refine`
/// (kernels/guided_median.comp) before depth, when it is `Some`.
pub fn build_with(
    weights: &Weights,
    shape: Shape,
    alias: bool,
    storage_bytes: usize,
    force: Option<ConvFamily>,
    refine: Option<crate::post::GuidedMedian>,
) -> Result<Plan, GpuError> {
    let graph = Graph::new(weights.variant(), shape);
    let (h, w) = (shape.height(), shape.width());
    let (h2, w2) = shape.sparse(weights.variant());
    let hw = h * w;
    let io = IoLayout {
        sparse: HEADER_WORDS,
        disparity: HEADER_WORDS + h2 * w2,
        depth: HEADER_WORDS + h2 * w2 + hw,
        frame: HEADER_WORDS + h2 * w2 + 2 * hw,
    };
    let mut b = Builder {
        pack: Packer::new(weights, storage_bytes),
        defs: Vec::new(),
        pending: Vec::new(),
        force,
    };
    let fusions = Fusions::find(&graph, force);
    let views = place::views(&graph, &fusions, &mut b)?;
    let view = |id: NodeId| {
        views[id.index()].ok_or_else(|| unsupported(&graph, id, "its output has no tensor"))
    };
    // D (the estimator's disparity) and d (after the VO correction) live in
    // the fp32 disparity buffer, each for two batch items.
    let d_off = 0u32;
    let final_off = (D_ITEMS * hw) as u32;
    let mut steps = Vec::new();
    let mut image = None;
    for (id, node) in graph.iter() {
        if fusions.owner[id.index()].is_some() {
            continue;
        }
        let before = b.pending.len();
        // No wildcard: an op added to the graph must be given an arm here.
        match node.op {
            Op::Input(Input::Image) => {
                let v = view(id)?;
                image = Some(v);
                b.frame_to_tensor(io, v)
            }
            Op::Input(Input::Sparse) => {
                return Err(unsupported(
                    &graph,
                    id,
                    "the sparse map is uploaded only with the mask read from it",
                ))
            }
            Op::SparseMask => {
                let x = own_tensor(&graph, node.inputs[0], view(node.inputs[0])?)?;
                b.sparse_input(io, x, own_tensor(&graph, id, view(id)?)?);
            }
            Op::SparseConv { param, kernel, act } => {
                let x = own_tensor(&graph, node.inputs[0], view(node.inputs[0])?)?;
                let m = own_tensor(&graph, node.inputs[1], view(node.inputs[1])?)?;
                let y = own_tensor(&graph, id, view(id)?)?;
                let next = match fusions.next_mask[id.index()] {
                    Some(mask) => Some(own_tensor(&graph, mask, view(mask)?)?),
                    None => None,
                };
                let prefix = &graph.param(param).prefix;
                b.sparse_conv(prefix, x, m, y, next, kernel, act_code(act));
            }
            Op::MaskDilate { .. } => {
                return Err(unsupported(
                    &graph,
                    id,
                    "a mask dilation is computed only by the sparse convolution that counts it",
                ))
            }
            Op::Conv {
                param,
                kernel,
                stride,
                pad,
                act,
            } => {
                if !conv::pads_half_kernel(kernel, pad) {
                    return Err(unsupported(
                        &graph,
                        id,
                        "conv2d pads k/2 on odd kernels only",
                    ));
                }
                if kernel > MAX_CONV_KERNEL || stride > 2 {
                    return Err(unsupported(
                        &graph,
                        id,
                        "conv2d takes kernels up to 7x7 and strides 1 and 2",
                    ));
                }
                let prefix = &graph.param(param).prefix;
                let out = view(id)?;
                let act = act_code(act);
                match fusions.reduce[id.index()] {
                    Some(reduce) => {
                        let Op::Conv { param: r, .. } = graph.node(reduce).op else {
                            unreachable!("the reduce rule matches convolutions only")
                        };
                        let input = b.view(view(graph.node(reduce).inputs[0])?);
                        let reduce_prefix = graph.param(r).prefix.clone();
                        b.winograd(prefix, input, b.view(out), act, Some(&reduce_prefix));
                    }
                    None => b.conv(prefix, view(node.inputs[0])?, out, stride, act),
                }
            }
            Op::ConvTranspose2x2 { param, act } => {
                if act != Activation::LeakyRelu {
                    return Err(unsupported(
                        &graph,
                        id,
                        "conv_transpose2x2 applies leaky ReLU only",
                    ));
                }
                let input = own_tensor(&graph, node.inputs[0], view(node.inputs[0])?)?;
                b.conv_transpose(&graph.param(param).prefix, input, view(id)?);
            }
            Op::Upsample2x(Interpolation::Bilinear) => match fusions.head[id.index()] {
                Some((logits, channel)) => b.disparity_head(view(logits)?, channel, d_off),
                None => b.upsample(
                    &node.name,
                    view(node.inputs[0])?,
                    view(id)?,
                    node.shape.channels,
                ),
            },
            Op::Upsample2x(Interpolation::Nearest) => {
                let (x, y) = (view(node.inputs[0])?, view(id)?);
                b.upsample_nearest(&node.name, x, y, node.shape.channels);
            }
            Op::MaxPool {
                kernel,
                stride,
                pad,
            } => {
                let (x, y) = (view(node.inputs[0])?, view(id)?);
                b.max_pool(&node.name, x, y, node.shape.channels, kernel, stride, pad);
            }
            Op::Concat => {
                let whole = view(id)?;
                let mut channel = whole.channel;
                for &input in &node.inputs {
                    let part = view(input)?;
                    let channels = graph.node(input).shape.channels;
                    let target = View {
                        tensor: whole.tensor,
                        channel,
                    };
                    if part != target {
                        if place::writes_own_tensor(&graph.node(input).op) {
                            // A sparse kernel's own output: one copy into place.
                            let name = format!("{}/copy", graph.node(input).name);
                            b.activate(&name, part, target, channels, Act::Linear);
                        } else {
                            return Err(unsupported(
                                &graph,
                                id,
                                "an input is not written in place (it feeds two concatenations)",
                            ));
                        }
                    }
                    channel += channels;
                }
            }
            Op::Add { act } => match fusions.tail[id.index()] {
                Some(tail) => b.skip_tail(
                    tail,
                    view(tail.mixed)?,
                    view(tail.dd)?,
                    &graph,
                    d_off,
                    final_off,
                ),
                None => match fusions.residual[id.index()] {
                    Some((conv, other)) => {
                        let Op::Conv { param, stride, .. } = graph.node(conv).op else {
                            unreachable!("the residual rule matches convolutions only")
                        };
                        let input = b.view(view(graph.node(conv).inputs[0])?);
                        let residual = b.view(view(other)?);
                        let (prefix, out) = (&graph.param(param).prefix, b.view(view(id)?));
                        b.gemm(prefix, input, out, stride, act_code(act), Some(residual));
                    }
                    None => {
                        let (x0, x1) = (view(node.inputs[0])?, view(node.inputs[1])?);
                        let code = act_code(act);
                        b.add(&node.name, x0, x1, view(id)?, node.shape.channels, code);
                    }
                },
            },
            Op::Activate(act) => match fusions.head[id.index()] {
                Some((logits, channel)) if act == Activation::ScaledSigmoid => {
                    b.disparity_full(view(logits)?, channel, d_off)
                }
                _ => {
                    let (x, y) = (view(node.inputs[0])?, view(id)?);
                    b.activate(&node.name, x, y, node.shape.channels, act_code(act));
                }
            },
            Op::SliceChannels { .. } => {
                return Err(unsupported(
                    &graph,
                    id,
                    "a channel slice is computed only inside the disparity head",
                ))
            }
        }
        steps.push(Step {
            nodes: fusions.covered_by(id),
            dispatches: before..b.pending.len(),
        });
    }
    let output = graph.outputs().disparity;
    let post_input = if fusions.tail[output.index()].is_some() {
        final_off
    } else if fusions.head[output.index()].is_some() {
        d_off
    } else {
        return Err(unsupported(
            &graph,
            output,
            "the disparity output must be the disparity head or the fused skip tail",
        ));
    };
    // Edge refinement reads the blended disparity from past the accf
    // buffer's inputs and writes the io buffer's disparity and depth.
    let unrefined = (2 * D_ITEMS * hw) as u32;
    for pp in [false, true] {
        let to = refine.map(|_| unrefined);
        b.postprocess(io, shape, post_input, pp, to);
    }
    let mut accf = 2 * D_ITEMS * hw;
    if let Some(filter) = refine {
        let image = image.expect("every graph reads the image");
        b.guided_median(io, shape, image, unrefined, &filter)?;
        accf += hw;
    }
    b.camera_map(io, shape);
    Ok(b.finish(io, alias, storage_bytes, accf, steps))
}

/// A node's output inside a plan tensor: its channels start at `channel`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct View {
    tensor: usize,
    channel: usize,
}

fn unsupported(graph: &Graph, id: NodeId, why: &str) -> GpuError {
    let node = graph.node(id);
    GpuError::Unsupported(format!("graph node {} ({:?}): {why}", node.name, node.op))
}

/// The tensor of a node that must own it whole (kernels that take no channel offset).
fn own_tensor(graph: &Graph, id: NodeId, view: View) -> Result<usize, GpuError> {
    if view.channel == 0 {
        Ok(view.tensor)
    } else {
        Err(unsupported(
            graph,
            id,
            "this kernel reads and writes whole tensors, not channel slices",
        ))
    }
}

fn act_code(act: Activation) -> Act {
    match act {
        Activation::Linear => Act::Linear,
        Activation::Relu => Act::Relu,
        Activation::LeakyRelu => Act::Leaky,
        Activation::Elu => Act::Elu,
        Activation::ScaledSigmoid => Act::Sigmoid,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::kernels::WinoGemmSpec;
    use crate::model::spec::{self, Variant};

    #[test]
    fn every_parameter_is_packed_once_and_aliasing_saves_memory() {
        for variant in [Variant::PydNet, Variant::VopydNet] {
            let weights = Weights::glorot(variant, 1);
            let plan = build(&weights, Shape::default(), true, 2).unwrap();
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
            assert_eq!(names[names.len() - 2..], ["post.pp", "post.camera"]);
        }
    }

    #[test]
    fn edge_refinement_reads_the_blend_past_the_disparities_and_writes_the_outputs() {
        use crate::gpu::kernels::{GuidedMedianSpec, PostprocessSpec};
        use crate::post::GuidedMedian;
        let weights = Weights::glorot(Variant::VopydNet, 1);
        let shape = Shape::default();
        let hw = shape.pixels();
        let plain = build(&weights, shape, true, 2).unwrap();
        let filter = GuidedMedian::default();
        let plan = build_with(&weights, shape, true, 2, None, Some(filter)).unwrap();
        let names: Vec<_> = plan.dispatches.iter().map(|d| d.name.as_str()).collect();
        assert_eq!(
            names[names.len() - 4..],
            ["post", "post.pp", "post.refine_edges", "post.camera"]
        );
        // One more plane of fp32 scratch, and nothing else changes size.
        assert_eq!(plan.accf_elements, plain.accf_elements + hw);
        assert_eq!(plan.act_elements, plain.act_elements);
        let scratch = (2 * D_ITEMS * hw) as u32;
        for d in &plan.dispatches {
            match d.spec {
                KernelSpec::Postprocess(PostprocessSpec {
                    to_accf, disp_out, ..
                }) => {
                    assert_eq!((to_accf, disp_out), (1, scratch), "{}", d.name)
                }
                KernelSpec::GuidedMedian(GuidedMedianSpec {
                    step,
                    reach,
                    d_in,
                    disp_out,
                    depth_out,
                    scale_bits,
                    ..
                }) => {
                    assert_eq!((step, reach), (4, 5));
                    assert_eq!(d_in, scratch);
                    assert_eq!(
                        (disp_out, depth_out),
                        (plan.io.disparity as u32, plan.io.depth as u32)
                    );
                    // 2^(scale·|Δc|²) = exp(−|Δc|² / (2σ²)) at |Δc| = σ: e^(−1/2).
                    let s = f32::from_bits(scale_bits);
                    let w = (s * filter.sigma * filter.sigma).exp2();
                    assert!((w - (-0.5f32).exp()).abs() < 1e-6, "{w}");
                    assert_eq!(d.only_pp, None, "refinement runs with and without PP");
                    // 16 blocks of 8 of the 128 lattice columns, for each of 4
                    // classes of column; 8 blocks of the 64 rows likewise.
                    assert_eq!(d.groups, [4 * 16, 4 * 8, 1]);
                }
                _ => {}
            }
        }
        // The widest filter the kernel's shared memory holds is built; one
        // sample further is refused, by name.
        let widest = GuidedMedian {
            radius: 24,
            step: 4,
            sigma: 0.05,
        };
        assert!(build_with(&weights, shape, true, 2, None, Some(widest)).is_ok());
        let wide = GuidedMedian {
            radius: 28,
            ..widest
        };
        let err = build_with(&weights, shape, true, 2, None, Some(wide))
            .err()
            .unwrap();
        assert!(err.to_string().contains("reaches 7 samples"), "{err}");
    }
}
