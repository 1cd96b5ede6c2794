//! The f32 CPU reference backend: the whole network on one or two images.
//!
//! Every other backend is checked against [`CpuNet::forward`]. It interprets
//! the network's [`Graph`] node by node ([`plan`] says where each output
//! lives and which nodes run fused), favouring clarity of the data flow over
//! cleverness, but it is not slow: the convolutions go through im2col and a
//! multithreaded GEMM.

pub mod gemm;
pub mod ops;
pub mod plan;
pub mod winograd;

use crate::engine::LayerTime;
use crate::engine::{
    check_sparse_len, Engine, EngineBackend, EngineError, EngineInfo, InferRequest, Precision,
    Prediction,
};
use crate::model::graph::{Graph, Input, Interpolation, NodeId, Op};
use crate::model::spec::Variant;
use crate::model::{Shape, Weights};
use crate::post::{self, GuidedMedian};
use crate::prep::{self, FrameView};
use gemm::PackedA;
use ops::Conv;
use plan::{Plan, Slot, Step};
use rayon::prelude::*;
use std::time::Instant;
use winograd::WinogradConv;

/// Everything one forward pass produces, at network resolution.
#[derive(Clone, Debug, PartialEq)]
pub struct ForwardOutputs {
    /// Final disparity d (H×W), a fraction of the image width.
    pub disparity: Vec<f32>,
    /// PyD-Net's own disparity D (H×W), before the skip correction.
    pub pydnet_disparity: Vec<f32>,
    /// Densified sparse input DD (H×W); VOPyD-Net only.
    pub densified: Option<Vec<f32>>,
    /// Skip-module correction DD' (H×W); VOPyD-Net only.
    pub skip_correction: Option<Vec<f32>>,
    /// Estimator outputs e_k (8 channels at H/2^k × W/2^k) for k = 1..6, index k-1.
    pub estimators: Vec<Vec<f32>>,
}

/// The network bound to its weights at one fixed shape.
pub struct CpuNet {
    weights: Weights,
    shape: Shape,
    graph: Graph,
    plan: Plan,
    /// By convolution node: how the fast path computes it (all `None` in
    /// the reference, which multiplies with matrixmultiply).
    fast: Vec<Option<FastConv>>,
    /// The plan's buffers between passes, one set per pass that ran at
    /// once (two with PP on several threads): allocated by the first,
    /// reused by every later one, so that a frame does not page-fault and
    /// zero hundreds of MiB of fresh activations (ResNet50's are 600 MiB).
    pool: BufferPool,
    /// The nodes [`ForwardOutputs`] reads after a pass.
    kept: Vec<NodeId>,
    /// PP's mirrored image and sparse map and the direct pass's disparity,
    /// kept between frames like the pool.
    flips: std::sync::Mutex<[Vec<f32>; 3]>,
    /// PP's blend weights across a row ([`post::flip_ramp`] of the width).
    ramp: Vec<f32>,
}

/// A convolution's weights prepared at load for the fast path.
enum FastConv {
    /// Winograd F(4×4, 3×3): stride-1 3×3 layers with enough pixels.
    Winograd(WinogradConv),
    /// im2col and the GEMM with these packed weights: the others.
    Packed(PackedA),
}

impl FastConv {
    /// Whether a 3×3 stride-1 convolution of `in_channels` to an `out_plane`
    /// of pixels takes Winograd.
    fn winograd_pays(kernel: usize, stride: usize, in_channels: usize, out_plane: usize) -> bool {
        kernel == 3
            && stride == 1
            && out_plane >= WINOGRAD_MIN_PIXELS
            && in_channels >= WINOGRAD_MIN_CHANNELS
    }

    /// `out = act(conv(input) + bias)`; a sparse convolution's product
    /// passes no bias (`conv.bias` is `None`, and its Winograd form was
    /// built with zeros).
    fn run(
        &self,
        input: &[f32],
        h: usize,
        w: usize,
        conv: &Conv<'_>,
        act: ops::Activation,
        out: &mut [f32],
    ) {
        match self {
            FastConv::Winograd(fast) => fast.run(input, h, w, act, out),
            FastConv::Packed(packed) => ops::conv2d_with(input, h, w, conv, Some(packed), act, out),
        }
    }
}

/// Below this many output pixels a 3×3 convolution stays direct: its 4×4
/// tiles would be mostly padding, and its time is the weights' traffic,
/// which Winograd's 36/9 larger weights only add to (the GPU plan's rule).
const WINOGRAD_MIN_PIXELS: usize = 256;

/// Elements per parallel task of a residual sum.
const ADD_CHUNK: usize = 64 * 1024;

/// Below this many input channels the transforms outweigh the multiplies they save.
const WINOGRAD_MIN_CHANNELS: usize = 4;

impl CpuNet {
    /// Binds validated weights to a shape, with the fast convolutions
    /// (Winograd F(4×4, 3×3) wherever it pays).
    pub fn new(weights: Weights, shape: Shape) -> CpuNet {
        let mut net = CpuNet::reference(weights, shape);
        net.fast = net
            .graph
            .iter()
            .map(|(id, node)| {
                let (stride, sparse) = match node.op {
                    Op::Conv { stride, .. } => (stride, false),
                    Op::SparseConv { .. } => (1, true),
                    Op::ConvTranspose2x2 { param, .. } => {
                        // A = the (out · 4) × in matrix of weight [in][out][2][2], read transposed.
                        let p = net.weights.param(net.graph.param(param));
                        let (inputs, taps) = (p.shape[0], p.shape[1] * 4);
                        return Some(FastConv::Packed(PackedA::new(
                            p.weight, taps, inputs, 1, taps,
                        )));
                    }
                    _ => return None,
                };
                let conv = net.conv(id);
                let in_channels = net.graph.node(node.inputs[0]).shape.channels;
                // A sparse convolution stays direct, where the implicit GEMM
                // fuses its mask and normalisation: at the autoencoder's 16
                // channels Winograd saves too little to pay for the passes
                // over the masked input and the output that it needs.
                let winograd = !sparse
                    && FastConv::winograd_pays(
                        conv.kernel,
                        stride,
                        in_channels,
                        node.shape.plane(),
                    );
                Some(if winograd {
                    FastConv::Winograd(WinogradConv::new(
                        conv.weight,
                        conv.bias.expect("convolutions have a bias"),
                        conv.in_channels,
                        conv.out_channels,
                    ))
                } else {
                    let depth = conv.in_channels * conv.kernel * conv.kernel;
                    FastConv::Packed(PackedA::new(
                        conv.weight,
                        conv.out_channels,
                        depth,
                        depth,
                        1,
                    ))
                })
            })
            .collect();
        net
    }

    /// Binds validated weights to a shape with every convolution computed
    /// directly (im2col and GEMM), the summation order closest to the
    /// spec's: what the fast path and the other engines' tests compare with.
    pub fn reference(weights: Weights, shape: Shape) -> CpuNet {
        let graph = Graph::new(weights.variant(), shape);
        let kept = kept_outputs(&graph);
        let plan = Plan::new(&graph, &kept);
        let nodes = graph.nodes().len();
        CpuNet {
            kept,
            weights,
            shape,
            graph,
            plan,
            fast: (0..nodes).map(|_| None).collect(),
            pool: Default::default(),
            flips: Default::default(),
            ramp: post::flip_ramp(shape.width()),
        }
    }

    /// Whether this is [`CpuNet::reference`]: no convolution prepared for
    /// the fast path, and the activations' exact `exp_m1`.
    pub fn is_reference(&self) -> bool {
        self.fast.iter().all(Option::is_none)
    }

    /// How many convolutions take the Winograd path.
    pub fn winograd_layers(&self) -> usize {
        self.fast
            .iter()
            .filter(|f| matches!(f, Some(FastConv::Winograd(_))))
            .count()
    }

    /// The weights.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// The fixed shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// The graph this engine interprets.
    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    /// How it runs the graph.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// The convolution of a [`Op::Conv`] or [`Op::SparseConv`] node.
    fn conv(&self, id: NodeId) -> Conv<'_> {
        let node = self.graph.node(id);
        let param = node.op.param().expect("a convolution has parameters");
        let p = self.weights.param(self.graph.param(param));
        let (stride, pad) = match node.op {
            Op::Conv { stride, pad, .. } => (stride, pad),
            _ => (1, p.shape[2] / 2),
        };
        Conv {
            weight: p.weight,
            bias: Some(p.bias),
            in_channels: p.shape[1],
            out_channels: p.shape[0],
            kernel: p.shape[2],
            stride,
            pad,
        }
    }

    /// Runs one image: `image` is `3 × H × W` in [0, 1]; `sparse` the
    /// `H/2 × W/2` sparse disparity (ignored, and may be `None`, for PyD-Net).
    pub fn forward(&self, image: &[f32], sparse: Option<&[f32]>) -> ForwardOutputs {
        self.forward_traced(image, sparse, &mut |_, _| {})
    }

    /// [`forward`](Self::forward), handing each layer's output (after its
    /// activation) to `trace` with the layer's parameter prefix, in execution
    /// order, before the next layer reads it. The skip module's fused tail
    /// reports only `skip.out`. A trace may rescale the output in place: for
    /// these positively homogeneous layers that equals scaling the layer's
    /// weight and bias, which is how [`crate::calibrate`] works in one pass.
    ///
    /// # Panics
    /// If `image` or `sparse` has the wrong length ([`CpuEngine`] checks
    /// both before it calls this).
    pub fn forward_traced(
        &self,
        image: &[f32],
        sparse: Option<&[f32]>,
        trace: &mut dyn FnMut(&str, &mut [f32]),
    ) -> ForwardOutputs {
        self.forward_with(image, sparse, trace, None)
    }

    fn forward_with(
        &self,
        image: &[f32],
        sparse: Option<&[f32]>,
        trace: &mut dyn FnMut(&str, &mut [f32]),
        times: Option<&mut Vec<LayerTime>>,
    ) -> ForwardOutputs {
        let outputs = self.graph.outputs();
        let arena = self.pass(image, sparse, trace, times);
        let value = |id: NodeId| arena.read(self.plan.slot(id)).to_vec();
        ForwardOutputs {
            disparity: value(outputs.disparity),
            pydnet_disparity: value(outputs.base_disparity),
            densified: outputs.densified.map(value),
            skip_correction: outputs.skip_correction.map(value),
            estimators: outputs.estimators.iter().map(|&e| value(e)).collect(),
        }
    }

    /// One pass from the network's inputs; returns its buffers.
    fn pass(
        &self,
        image: &[f32],
        sparse: Option<&[f32]>,
        trace: &mut dyn FnMut(&str, &mut [f32]),
        times: Option<&mut Vec<LayerTime>>,
    ) -> Arena<'_> {
        let g = &self.graph;
        let image_seed = g.input(Input::Image).map(|id| {
            let want = g.node(id).shape;
            assert_eq!(image.len(), want.len(), "image must be {want}");
            (id, Some(image))
        });
        let sparse_seed = g.input(Input::Sparse).map(|id| {
            let want = g.node(id).shape;
            if let Some(sd) = sparse {
                assert_eq!(sd.len(), want.len(), "sparse disparity must be {want}");
            }
            (id, sparse)
        });
        match (image_seed, sparse_seed) {
            (Some(a), Some(b)) => self.run(&[a, b], trace, times),
            (Some(a), None) | (None, Some(a)) => self.run(&[a], trace, times),
            (None, None) => self.run(&[], trace, times),
        }
    }

    /// The sparsity-invariant autoencoder alone on a sparse disparity map:
    /// DD_half. Empty for a variant without VO input.
    pub fn sparse_autoencoder(&self, sparse: &[f32]) -> Vec<f32> {
        let g = &self.graph;
        match (g.input(Input::Sparse), g.outputs().densified_half) {
            (Some(input), Some(half)) => self.part(&[(input, Some(sparse))], half),
            _ => Vec::new(),
        }
    }

    /// The skip module alone on a densified map DD: the correction DD'.
    /// Empty for a variant without VO input.
    pub fn skip_module(&self, dd: &[f32]) -> Vec<f32> {
        let o = self.graph.outputs();
        match (o.densified, o.skip_correction) {
            (Some(dd_node), Some(correction)) => self.part(&[(dd_node, Some(dd))], correction),
            _ => Vec::new(),
        }
    }

    /// The value of node `want` computed from the `seeds` alone.
    fn part(&self, seeds: &[(NodeId, Option<&[f32]>)], want: NodeId) -> Vec<f32> {
        for &(id, data) in seeds {
            let shape = self.graph.node(id).shape;
            assert_eq!(
                data.map_or(shape.len(), <[f32]>::len),
                shape.len(),
                "{} must be {shape}",
                self.graph.node(id).name
            );
        }
        let arena = self.run_for(seeds, &[want], &mut |_, _| {}, None);
        arena.read(self.plan.slot(want)).to_vec()
    }

    /// [`CpuNet::run_for`] of the whole pass's outputs.
    fn run(
        &self,
        seeds: &[(NodeId, Option<&[f32]>)],
        trace: &mut dyn FnMut(&str, &mut [f32]),
        times: Option<&mut Vec<LayerTime>>,
    ) -> Arena<'_> {
        self.run_for(seeds, &self.kept, trace, times)
    }

    /// Runs the steps that `wanted` needs, with the `seeds` nodes given
    /// (zeros for `None`; their ancestors are not computed); returns the
    /// buffers. With `times`, adds each step's wall time to the entry of its
    /// name there (appending entries the first time).
    fn run_for(
        &self,
        seeds: &[(NodeId, Option<&[f32]>)],
        wanted: &[NodeId],
        trace: &mut dyn FnMut(&str, &mut [f32]),
        mut times: Option<&mut Vec<LayerTime>>,
    ) -> Arena<'_> {
        let g = &self.graph;
        let mut needed = vec![false; g.nodes().len()];
        let mut seeded = vec![false; g.nodes().len()];
        for &id in wanted {
            needed[id.index()] = true;
        }
        for (id, _) in seeds {
            seeded[id.index()] = true;
        }
        for (id, node) in g.iter().rev() {
            if needed[id.index()] && !seeded[id.index()] {
                for &input in &node.inputs {
                    needed[input.index()] = true;
                }
            }
        }
        let mut arena = Arena::new(&self.plan, &self.pool);
        for &(id, data) in seeds {
            let slot = arena.slice_mut(self.plan.slot(id));
            match data {
                Some(data) => slot.copy_from_slice(data),
                None => slot.fill(0.0),
            }
        }
        let mut timed = 0;
        for step in &self.plan.steps {
            let runs = step
                .nodes()
                .any(|id| needed[id.index()] && !seeded[id.index()]);
            if runs {
                let start = times.is_some().then(Instant::now);
                self.run_step(*step, &mut arena, trace);
                if let (Some(times), Some(start)) = (times.as_deref_mut(), start) {
                    let ms = start.elapsed().as_secs_f64() * 1e3;
                    let name = self.step_name(*step);
                    match times.get_mut(timed) {
                        Some(t) if t.name == name => t.ms += ms,
                        _ => times.insert(
                            timed,
                            LayerTime {
                                name: name.to_string(),
                                ms,
                                kernel: None,
                            },
                        ),
                    }
                    timed += 1;
                }
            }
        }
        arena
    }

    /// Convolution node `id` on `input` (`h × w`), on the path this net
    /// prepared for it: fast where it has a [`FastConv`], else the reference.
    #[allow(clippy::too_many_arguments)]
    fn convolve(
        &self,
        id: NodeId,
        input: &[f32],
        h: usize,
        w: usize,
        conv: &Conv<'_>,
        act: ops::Activation,
        out: &mut [f32],
    ) {
        match &self.fast[id.index()] {
            Some(fast) => fast.run(input, h, w, conv, act, out),
            None => ops::conv2d(input, h, w, conv, act, out),
        }
    }

    /// The name a step's time is reported under: its (last) node's.
    fn step_name(&self, step: Step) -> &str {
        let id = match step {
            Step::Node(id) | Step::InPlace(id) | Step::Concat(id) => id,
            Step::ResidualTail { out, .. } => out,
        };
        &self.graph.node(id).name
    }

    fn run_step(&self, step: Step, arena: &mut Arena, trace: &mut dyn FnMut(&str, &mut [f32])) {
        let g = &self.graph;
        match step {
            Step::Node(id) => self.run_node(id, arena, trace),
            Step::InPlace(_) => {}
            Step::Concat(id) => {
                for (input, offset) in plan::concat_offsets(g, id) {
                    let from = self.plan.slot(input);
                    let slot = self.plan.slot(id);
                    let to = Slot {
                        offset: slot.offset + offset,
                        len: from.len,
                        ..slot
                    };
                    if from != to {
                        arena.copy(from, to);
                    }
                }
            }
            Step::ResidualTail {
                expand,
                shortcut,
                out,
                ..
            } => {
                let sc = self.conv(shortcut);
                let project = self.conv(out);
                let expand_packed = match &self.fast[expand.index()] {
                    Some(FastConv::Packed(p)) => Some(p),
                    _ => None,
                };
                let slot = self.plan.slot(out);
                let inputs = [
                    self.plan.slot(g.node(expand).inputs[0]),
                    self.plan.slot(g.node(shortcut).inputs[0]),
                ];
                arena.compute(slot, &inputs, |ins, y| {
                    ops::skip_tail(
                        ins[0],
                        ins[1],
                        &self.conv(expand),
                        expand_packed,
                        (sc.weight, sc.bias.expect("convolutions have a bias")),
                        (
                            project.weight,
                            project.bias.expect("convolutions have a bias"),
                        ),
                        y,
                    )
                });
                self.trace(out, arena.slice_mut(slot), trace);
            }
        }
    }

    /// Hands a parameterised node's output to the trace under its layer name.
    fn trace(&self, id: NodeId, output: &mut [f32], trace: &mut dyn FnMut(&str, &mut [f32])) {
        if let Some(param) = self.graph.node(id).op.param() {
            trace(&self.graph.param(param).prefix, output);
        }
    }

    fn run_node(&self, id: NodeId, arena: &mut Arena, trace: &mut dyn FnMut(&str, &mut [f32])) {
        let node = self.graph.node(id);
        let slot = self.plan.slot(id);
        let input = |i: usize| self.plan.slot(node.inputs[i]);
        let shape_of = |i: usize| self.graph.node(node.inputs[i]).shape;
        let act = node.op.activation();
        match node.op {
            Op::Input(_) => unreachable!("inputs are seeded, never computed"),
            Op::SparseMask => arena.compute(slot, &[input(0)], |ins, mask| {
                for (m, &v) in mask.iter_mut().zip(ins[0]) {
                    *m = if v > 0.0 { 1.0 } else { 0.0 };
                }
            }),
            Op::SparseConv { .. } => {
                let conv = self.conv(id);
                let (h, w) = (shape_of(0).height, shape_of(0).width);
                arena.compute(slot, &[input(0), input(1)], |ins, out| {
                    let (x, mask) = (ins[0], ins[1]);
                    match &self.fast[id.index()] {
                        Some(FastConv::Packed(packed)) => {
                            ops::sparse_conv_packed(x, mask, h, w, &conv, packed, act, out)
                        }
                        Some(FastConv::Winograd(_)) => unreachable!("sparse layers stay direct"),
                        None => {
                            let product = Conv { bias: None, ..conv };
                            let bias = conv.bias.expect("convolutions have a bias");
                            ops::sparse_conv(x, mask, h, w, &product, bias, act, out)
                        }
                    }
                });
                self.trace(id, arena.slice_mut(slot), trace);
            }
            Op::MaskDilate { kernel } => {
                let s = shape_of(0);
                arena.compute(slot, &[input(0)], |ins, out| {
                    ops::mask_dilate_into(ins[0], s.height, s.width, kernel, out)
                });
            }
            Op::Conv {
                kernel: 1,
                stride: 1,
                pad: 0,
                ..
            } if shape_of(0).channels == 1 => {
                // A 1×1 convolution of one channel is a scale and shift per
                // output channel; no GEMM worth the name.
                let conv = self.conv(id);
                let bias = conv.bias.expect("convolutions have a bias");
                arena.compute(slot, &[input(0)], |ins, y| {
                    let x = ins[0];
                    y.par_chunks_mut(x.len())
                        .enumerate()
                        .for_each(|(c, plane)| {
                            let wc = conv.weight[c];
                            plane.iter_mut().zip(x).for_each(|(r, &v)| *r = wc * v);
                            ops::bias_activate(plane, bias[c], act);
                        });
                });
                self.trace(id, arena.slice_mut(slot), trace);
            }
            Op::Conv { .. } => {
                let conv = self.conv(id);
                let s = shape_of(0);
                arena.compute(slot, &[input(0)], |ins, out| {
                    self.convolve(id, ins[0], s.height, s.width, &conv, act, out)
                });
                self.trace(id, arena.slice_mut(slot), trace);
            }
            Op::ConvTranspose2x2 { param, .. } => {
                let p = self.weights.param(self.graph.param(param));
                let s = shape_of(0);
                arena.compute(slot, &[input(0)], |ins, out| match &self.fast[id.index()] {
                    Some(FastConv::Packed(packed)) => ops::conv_transpose2x2_packed(
                        ins[0], s.height, s.width, packed, p.bias, p.shape[1], act, out,
                    ),
                    _ => ops::conv_transpose2x2(
                        ins[0], s.height, s.width, p.weight, p.bias, p.shape[0], p.shape[1], act,
                        out,
                    ),
                });
                self.trace(id, arena.slice_mut(slot), trace);
            }
            Op::Upsample2x(mode) => {
                let s = shape_of(0);
                arena.compute(slot, &[input(0)], |ins, y| match mode {
                    Interpolation::Bilinear => {
                        ops::upsample2x_into(ins[0], s.channels, s.height, s.width, y)
                    }
                    Interpolation::Nearest => {
                        ops::upsample2x_nearest_into(ins[0], s.channels, s.height, s.width, y)
                    }
                });
            }
            Op::MaxPool {
                kernel,
                stride,
                pad,
            } => {
                let s = shape_of(0);
                arena.compute(slot, &[input(0)], |ins, y| {
                    ops::max_pool_into(
                        ins[0],
                        s.channels,
                        s.height,
                        s.width,
                        (kernel, stride, pad),
                        y,
                    )
                });
            }
            Op::Concat => unreachable!("concatenations are Concat or InPlace steps"),
            Op::Add { .. } => {
                let fast = !self.is_reference();
                arena.compute(slot, &[input(0), input(1)], |ins, y| {
                    y.par_chunks_mut(ADD_CHUNK)
                        .zip(ins[0].par_chunks(ADD_CHUNK))
                        .zip(ins[1].par_chunks(ADD_CHUNK))
                        .for_each(|((y, a), b)| {
                            for ((v, &p), &q) in y.iter_mut().zip(a).zip(b) {
                                *v = p + q;
                            }
                            ops::bias_activate_with(y, 0.0, act, fast);
                        });
                });
            }
            Op::Activate(_) => arena.compute(slot, &[input(0)], |ins, y| {
                for (v, &x) in y.iter_mut().zip(ins[0]) {
                    *v = act.apply(x);
                }
            }),
            Op::SliceChannels { start, len } => {
                let plane = shape_of(0).plane();
                arena.compute(slot, &[input(0)], |ins, y| {
                    y.copy_from_slice(&ins[0][start * plane..(start + len) * plane])
                });
            }
        }
    }

    /// Disparity with optional flip post-processing: runs `[x, flip(x)]` and blends.
    pub fn disparity(&self, image: &[f32], sparse: Option<&[f32]>, post_process: bool) -> Vec<f32> {
        self.disparity_timed(image, sparse, post_process, None)
    }

    /// [`disparity`](Self::disparity), adding each step's wall time to
    /// `times` (by name, both passes summed with PP) when given.
    pub fn disparity_timed(
        &self,
        image: &[f32],
        sparse: Option<&[f32]>,
        post_process: bool,
        times: Option<&mut Vec<LayerTime>>,
    ) -> Vec<f32> {
        let mut out = Vec::new();
        self.disparity_into(image, sparse, post_process, times, &mut out);
        out
    }

    /// [`disparity_timed`](Self::disparity_timed) into `out`, whose
    /// allocation a stream of frames reuses.
    pub fn disparity_into(
        &self,
        image: &[f32],
        sparse: Option<&[f32]>,
        post_process: bool,
        mut times: Option<&mut Vec<LayerTime>>,
        out: &mut Vec<f32>,
    ) {
        let slot = self.plan.slot(self.graph.outputs().disparity);
        if !post_process {
            out.clear();
            out.extend_from_slice(
                self.pass(image, sparse, &mut |_, _| {}, times.as_deref_mut())
                    .read(slot),
            );
            return;
        }
        let w = self.shape.width();
        let sparse_width = self.shape.sparse(self.graph.variant()).1;
        // A pass beside another on the same net finds them taken and allocates its own.
        let mut flips = std::mem::take(&mut *self.flips.lock().unwrap_or_else(|e| e.into_inner()));
        let [flipped_image, flipped_sparse, direct] = &mut flips;
        ops::flip_horizontal_into(image, w, flipped_image);
        if let Some(sd) = sparse {
            ops::flip_horizontal_into(sd, sparse_width, flipped_sparse);
        }
        let flipped_sparse = sparse.map(|_| flipped_sparse.as_slice());
        // On several threads the two passes run at once, each one's
        // parallel loops stolen by the workers the other leaves idle: one
        // after the other, each layer on the smallest planes (one or two
        // tasks) left a worker waiting, a dozen or more a pass. Timed steps
        // (`bench --layers`) stay one pass after the other, so that each
        // step's time is its own.
        out.clear();
        out.resize(slot.len, 0.0);
        if times.is_none() && rayon::current_num_threads() > 1 {
            let (direct, mirrored) = rayon::join(
                || self.pass(image, sparse, &mut |_, _| {}, None),
                || self.pass(flipped_image, flipped_sparse, &mut |_, _| {}, None),
            );
            post::flip_average_into(direct.read(slot), mirrored.read(slot), &self.ramp, out);
        } else {
            // One set of buffers serves both passes, so the direct
            // disparity is copied out before the mirrored pass overwrites it.
            direct.clear();
            direct.extend_from_slice(
                self.pass(image, sparse, &mut |_, _| {}, times.as_deref_mut())
                    .read(slot),
            );
            let mirrored = self.pass(flipped_image, flipped_sparse, &mut |_, _| {}, times);
            post::flip_average_into(direct, mirrored.read(slot), &self.ramp, out);
        }
        *self.flips.lock().unwrap_or_else(|e| e.into_inner()) = flips;
    }
}

/// The nodes [`ForwardOutputs`] reads after the pass.
fn kept_outputs(graph: &Graph) -> Vec<NodeId> {
    let o = graph.outputs();
    let mut keep = vec![o.disparity, o.base_disparity];
    keep.extend(o.densified);
    keep.extend(o.skip_correction);
    keep.extend(&o.estimators);
    keep
}

/// The buffers of one pass, taken from the net's pool (allocated when first
/// written, the first time) and given back when the pass is done.
struct Arena<'p> {
    plan: &'p Plan,
    buffers: Vec<Vec<f32>>,
    pool: &'p BufferPool,
}

/// Sets of a plan's buffers, each taken by one pass at a time.
type BufferPool = std::sync::Mutex<Vec<Vec<Vec<f32>>>>;

impl<'p> Arena<'p> {
    fn new(plan: &'p Plan, pool: &'p BufferPool) -> Arena<'p> {
        // A pass running beside another on the same net takes the next set,
        // or starts one of its own.
        let taken = pool.lock().unwrap_or_else(|e| e.into_inner()).pop();
        let mut buffers = taken.unwrap_or_default();
        if buffers.len() != plan.buffers.len() {
            buffers = vec![Vec::new(); plan.buffers.len()];
        }
        Arena {
            plan,
            buffers,
            pool,
        }
    }

    fn read(&self, slot: Slot) -> &[f32] {
        &self.buffers[slot.buffer][slot.offset..slot.offset + slot.len]
    }

    fn allocate(&mut self, buffer: usize) {
        if self.buffers[buffer].is_empty() {
            self.buffers[buffer] = vec![0.0; self.plan.buffers[buffer]];
        }
    }

    fn slice_mut(&mut self, slot: Slot) -> &mut [f32] {
        self.allocate(slot.buffer);
        &mut self.buffers[slot.buffer][slot.offset..slot.offset + slot.len]
    }

    /// Stores a node's output computed elsewhere (the sparse branch's).
    fn put(&mut self, slot: Slot, data: Vec<f32>) {
        debug_assert_eq!(data.len(), slot.len);
        self.slice_mut(slot).copy_from_slice(&data);
    }

    /// Copies slot `from` into slot `to` of the same length.
    fn copy(&mut self, from: Slot, to: Slot) {
        debug_assert_eq!(from.len, to.len);
        self.allocate(to.buffer);
        if from.buffer == to.buffer {
            self.buffers[to.buffer].copy_within(from.offset..from.offset + from.len, to.offset);
        } else {
            let mut dst = std::mem::take(&mut self.buffers[to.buffer]);
            dst[to.offset..to.offset + to.len].copy_from_slice(self.read(from));
            self.buffers[to.buffer] = dst;
        }
    }

    /// Runs `f` on the input slices and the output slot, writing in place
    /// unless an input shares the output's buffer.
    fn compute(&mut self, slot: Slot, inputs: &[Slot], f: impl FnOnce(&[&[f32]], &mut [f32])) {
        self.allocate(slot.buffer);
        let mut ins: [&[f32]; 2] = [&[], &[]];
        assert!(inputs.len() <= ins.len(), "at most two inputs");
        if inputs.iter().any(|i| i.buffer == slot.buffer) {
            let mut out = vec![0.0; slot.len];
            for (dst, &i) in ins.iter_mut().zip(inputs) {
                *dst = self.read(i);
            }
            f(&ins[..inputs.len()], &mut out);
            self.put(slot, out);
            return;
        }
        let mut out = std::mem::take(&mut self.buffers[slot.buffer]);
        for (dst, &i) in ins.iter_mut().zip(inputs) {
            *dst = self.read(i);
        }
        f(
            &ins[..inputs.len()],
            &mut out[slot.offset..slot.offset + slot.len],
        );
        self.buffers[slot.buffer] = out;
    }
}

impl Drop for Arena<'_> {
    fn drop(&mut self) {
        let buffers = std::mem::take(&mut self.buffers);
        self.pool
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(buffers);
    }
}

/// The CPU backend behind the [`Engine`] interface.
pub struct CpuEngine {
    net: CpuNet,
    /// Read once: `info()` is asked for every frame.
    device: String,
    /// Time every step (`bench --layers`).
    profile: bool,
    /// The last frame's step times, when profiling.
    times: Vec<LayerTime>,
    /// The frame's resize, kept between frames.
    resizer: prep::FrameResizer,
    /// The network input of the last frame.
    image: Vec<f32>,
    /// Edge refinement of every frame's disparity (`--refine-edges`).
    refine_edges: Option<GuidedMedian>,
    /// The disparity before refinement, kept between frames.
    unrefined: Vec<f32>,
}

impl CpuEngine {
    /// Builds the engine for weights at a shape.
    pub fn new(weights: Weights, shape: Shape) -> CpuEngine {
        CpuEngine::on(CpuNet::new(weights, shape))
    }

    fn on(net: CpuNet) -> CpuEngine {
        CpuEngine {
            net,
            device: format!("{} ({} threads)", cpu_name(), rayon::current_num_threads()),
            profile: false,
            times: Vec::new(),
            resizer: prep::FrameResizer::default(),
            image: Vec::new(),
            refine_edges: None,
            unrefined: Vec::new(),
        }
    }

    /// The engine on [`CpuNet::reference`]: every convolution direct.
    pub fn reference(weights: Weights, shape: Shape) -> CpuEngine {
        CpuEngine::on(CpuNet::reference(weights, shape))
    }

    /// Times every step of each frame, for [`Engine::layer_times`].
    pub fn with_profile(mut self, profile: bool) -> CpuEngine {
        self.profile = profile;
        self
    }

    /// Refines every frame's disparity with `filter` (as it is: the
    /// caller scales it to the grid), guided by the network's input image,
    /// after flip post-processing and before depth.
    ///
    /// # Panics
    /// If `filter` does not [validate](GuidedMedian::validate).
    pub fn with_refine_edges(mut self, filter: Option<GuidedMedian>) -> CpuEngine {
        if let Some(f) = &filter {
            f.validate().expect("valid edge refinement parameters");
        }
        self.refine_edges = filter;
        self
    }

    /// The underlying network.
    pub fn net(&self) -> &CpuNet {
        &self.net
    }
}

impl Engine for CpuEngine {
    fn model(&self) -> (Shape, Variant) {
        (self.net.shape, self.net.weights.variant())
    }

    fn info(&self) -> EngineInfo {
        EngineInfo {
            backend: EngineBackend::Cpu,
            device: self.device.clone(),
            precision: Precision::Fp32,
            variant: self.net.weights.variant(),
            shape: self.net.shape,
            refine_edges: self.refine_edges.is_some(),
        }
    }

    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError> {
        let graph = &self.net.graph;
        let sparse_input = graph.input(Input::Sparse).map(|id| graph.node(id).shape);
        if let Some(want) = sparse_input {
            check_sparse_len(request.sparse.len(), want)?;
        }
        on_pool(|| {
            self.resizer.run(frame, self.net.shape, &mut self.image);
            let sparse = sparse_input.map(|_| request.sparse);
            self.times.clear();
            let times = self.profile.then_some(&mut self.times);
            let mut disparity = std::mem::take(&mut out.disparity);
            self.net.disparity_into(
                &self.image,
                sparse,
                request.post_process,
                times,
                &mut disparity,
            );
            if let Some(filter) = &self.refine_edges {
                let (h, w) = (self.net.shape.height(), self.net.shape.width());
                std::mem::swap(&mut disparity, &mut self.unrefined);
                disparity.resize(h * w, 0.0);
                let started = Instant::now();
                filter.apply(&self.unrefined, &self.image, w, h, &mut disparity);
                if self.profile {
                    self.times.push(LayerTime {
                        name: "post.refine_edges".into(),
                        ms: started.elapsed().as_secs_f64() * 1e3,
                        kernel: None,
                    });
                }
            }
            post::fill_prediction(disparity, &request.depth, out);
        });
        Ok(())
    }

    fn layer_times(&self) -> &[LayerTime] {
        &self.times
    }
}

/// Runs `f` on a thread of rayon's global pool, and every parallel loop in
/// it from there. Called from another thread (the service's, the CLI's),
/// each of a frame's hundred-odd parallel loops was injected into the pool
/// and waited for across threads: a wake-up of the workers and a sleep and
/// wake-up of the caller per loop, while the caller's core sat idle. From a
/// worker, a loop starts on the spot and the others steal its halves.
fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        return f();
    }
    let done = std::sync::atomic::AtomicBool::new(false);
    rayon::scope(|scope| {
        for _ in 1..rayon::current_num_threads() {
            scope.spawn(|_| keep_stealing(&done));
        }
        let result = f();
        done.store(true, std::sync::atomic::Ordering::Release);
        result
    })
}

/// How long a worker keeps looking for a frame's next parallel loop before
/// it goes back to sleep.
const STEAL_SPIN: std::time::Duration = std::time::Duration::from_micros(500);

/// Keeps a worker awake through a frame, stealing each parallel loop's
/// halves as they appear. Between two loops rayon's idle workers sleep, and
/// on a virtual machine waking a sleeping core costs tens of microseconds
/// per loop, a hundred loops a frame. Bounded: it returns after
/// [`STEAL_SPIN`] without work, so that the frame's own thread, should it
/// pick this job up while it waits, is held no longer than that.
fn keep_stealing(done: &std::sync::atomic::AtomicBool) {
    let mut last_work = std::time::Instant::now();
    while !done.load(std::sync::atomic::Ordering::Acquire) {
        match rayon::yield_now() {
            Some(rayon::Yield::Executed) => last_work = std::time::Instant::now(),
            _ if last_work.elapsed() > STEAL_SPIN => return,
            // Yield, not spin: where the frame's own thread shares this
            // core (a loaded machine, qemu), it gets the core back at once.
            _ => std::thread::yield_now(),
        }
    }
}

/// The CPU's model name from /proc/cpuinfo, or the architecture.
fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}
