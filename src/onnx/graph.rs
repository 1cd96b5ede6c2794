//! Writes the network's [`Graph`] (docs/model.md) node by node as an ONNX
//! graph of standard operators.
//!
//! Every node maps to plain operators that onnxruntime, TensorRT and Netron
//! know: a sparsity-invariant convolution becomes mask multiply, `Conv`
//! without bias, a box-count `Conv` of the mask with ones, `Max(count, 1)`,
//! `Div`, bias `Add` and `Min(count, 1)` for the next mask; the bilinear ×2
//! upsampling is `Resize` (linear, half-pixel centres, which clamps at the
//! edges as the spec does); the flip post-processing is a batch of two made
//! with `Gather` on reversed column indices and a per-column blend.

use super::proto::{
    AttributeProto, AttributeType, NodeProto, TensorProto, DATA_TYPE_FLOAT, DATA_TYPE_INT64,
};
use crate::model::graph::{Activation, Graph, Input, Interpolation, NodeId, Op, Param, ELU_ALPHA};
use crate::model::spec::{DISPARITY_SCALE, LEAKY_SLOPE};
use crate::model::{Shape, Weights};
use crate::post;
use std::collections::{HashMap, HashSet};

/// Nodes and initializers under construction, with the names given out so far.
#[derive(Default)]
pub(super) struct Builder {
    pub(super) nodes: Vec<NodeProto>,
    pub(super) initializers: Vec<TensorProto>,
    names: HashSet<String>,
}

/// An attribute value, typed as ONNX wants it.
enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Float(f32),
    Str(&'static str),
}

fn attribute(name: &str, value: Attr) -> AttributeProto {
    let mut a = AttributeProto {
        name: Some(name.to_string()),
        ..AttributeProto::default()
    };
    let kind = match value {
        Attr::Int(i) => {
            a.i = Some(i);
            AttributeType::Int
        }
        Attr::Ints(v) => {
            a.ints = v;
            AttributeType::Ints
        }
        Attr::Float(f) => {
            a.f = Some(f);
            AttributeType::Float
        }
        Attr::Str(s) => {
            a.s = Some(s.as_bytes().to_vec());
            AttributeType::String
        }
    };
    a.r#type = Some(kind as i32);
    a
}

impl Builder {
    /// Claims a value name. Names are built from layer prefixes, so a clash
    /// is a bug in this file, not in the weights.
    fn claim(&mut self, name: &str) -> String {
        assert!(
            self.names.insert(name.to_string()),
            "ONNX value name {name} used twice"
        );
        name.to_string()
    }

    /// Marks a graph input's name as taken.
    pub(super) fn input(&mut self, name: &str) -> String {
        self.claim(name)
    }

    fn tensor(&mut self, name: &str, dims: &[usize], data_type: i32, raw: Vec<u8>) -> String {
        let name = self.claim(name);
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: Some(data_type),
            name: Some(name.clone()),
            raw_data: Some(raw),
        });
        name
    }

    /// An f32 initializer (little-endian raw data).
    fn f32s(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensor(name, dims, DATA_TYPE_FLOAT, raw)
    }

    /// An int64 initializer.
    fn i64s(&mut self, name: &str, dims: &[usize], data: &[i64]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensor(name, dims, DATA_TYPE_INT64, raw)
    }

    /// A constant shared by several nodes: `make` creates it on first use.
    fn shared(&mut self, name: &str, make: impl FnOnce(&mut Self) -> String) -> String {
        if self.names.contains(name) {
            name.to_string()
        } else {
            make(self)
        }
    }

    /// One node whose single output (and node name) is `output`.
    fn node(
        &mut self,
        op: &str,
        output: &str,
        inputs: &[&str],
        attrs: Vec<AttributeProto>,
    ) -> String {
        let output = self.claim(output);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name: Some(output.clone()),
            op_type: Some(op.to_string()),
            attribute: attrs,
            domain: None,
        });
        output
    }

    fn scalar(&mut self, name: &str, value: f32) -> String {
        self.shared(name, |b| b.f32s(name, &[], &[value]))
    }

    /// The initializers of a layer's weight (as stored) and bias (shaped `bias_dims`).
    fn layer_params(
        &mut self,
        w: &Weights,
        param: &Param,
        bias_dims: &[usize],
    ) -> (String, String) {
        let p = w.param(param);
        let weight = self.f32s(&param.weight, p.shape, p.weight);
        let bias = self.f32s(&param.bias, bias_dims, p.bias);
        (weight, bias)
    }

    /// `act` on `x`; `output` names the result (Linear passes `x` through).
    fn activation(&mut self, act: Activation, x: &str, output: &str) -> String {
        match act {
            Activation::Linear => x.to_string(),
            Activation::Relu => self.node("Relu", output, &[x], vec![]),
            Activation::LeakyRelu => {
                let attrs = vec![attribute("alpha", Attr::Float(LEAKY_SLOPE))];
                self.node("LeakyRelu", output, &[x], attrs)
            }
            Activation::Elu => {
                let attrs = vec![attribute("alpha", Attr::Float(ELU_ALPHA))];
                self.node("Elu", output, &[x], attrs)
            }
            Activation::ScaledSigmoid => {
                let sig = self.node("Sigmoid", &format!("{output}/sigmoid"), &[x], vec![]);
                let scale = self.scalar("const/disparity_scale", DISPARITY_SCALE);
                self.node("Mul", output, &[&sig, &scale], vec![])
            }
        }
    }

    /// ×2 upsampling. Bilinear with half-pixel centres: ONNX clamps the
    /// source coordinate into the input, which is the spec's max(·, 0) and
    /// last-row clamp. Nearest: asymmetric coordinates with floor, so output
    /// o reads input ⌊o/2⌋.
    fn upsample2x(&mut self, mode: Interpolation, x: &str, output: &str) -> String {
        let name = "upsample2x/scales";
        let scales = self.shared(name, |b| b.f32s(name, &[4], &[1.0, 1.0, 2.0, 2.0]));
        let attrs = match mode {
            Interpolation::Bilinear => vec![
                attribute("mode", Attr::Str("linear")),
                attribute("coordinate_transformation_mode", Attr::Str("half_pixel")),
            ],
            Interpolation::Nearest => vec![
                attribute("mode", Attr::Str("nearest")),
                attribute("coordinate_transformation_mode", Attr::Str("asymmetric")),
                attribute("nearest_mode", Attr::Str("floor")),
            ],
        };
        self.node("Resize", output, &[x, "", &scales], attrs)
    }

    /// Mirrors the last axis (width `w`) by gathering reversed column indices.
    fn flip(&mut self, x: &str, w: usize, output: &str) -> String {
        let reversed: Vec<i64> = (0..w as i64).rev().collect();
        let name = format!("flip/index_{w}");
        let index = self.shared(&name, |b| b.i64s(&name, &[w], &reversed));
        self.node(
            "Gather",
            output,
            &[x, &index],
            vec![attribute("axis", Attr::Int(3))],
        )
    }
}

fn conv_attrs(k: usize, stride: usize, pad: usize) -> Vec<AttributeProto> {
    let (k, s, p) = (k as i64, stride as i64, pad as i64);
    vec![
        attribute("kernel_shape", Attr::Ints(vec![k, k])),
        attribute("strides", Attr::Ints(vec![s, s])),
        attribute("pads", Attr::Ints(vec![p, p, p, p])),
    ]
}

/// Writes the graph's nodes as ONNX nodes, remembering each node's value name.
struct Emitter<'a> {
    b: &'a mut Builder,
    w: &'a Weights,
    graph: &'a Graph,
    /// The ONNX value of every node emitted so far, by node index.
    values: Vec<String>,
    /// The box counts of sparse masks, by (mask node, kernel): a sparse
    /// convolution and the next mask share one.
    counts: HashMap<(NodeId, usize), String>,
    /// How many ONNX nodes each graph node became, by node index.
    emitted: Vec<usize>,
}

impl Emitter<'_> {
    fn value(&self, id: NodeId) -> &str {
        &self.values[id.index()]
    }

    /// The box count of mask `mask` over a k×k window, made once per pair.
    fn count(&mut self, mask: NodeId, kernel: usize, name: &str) -> String {
        if let Some(c) = self.counts.get(&(mask, kernel)) {
            return c.clone();
        }
        let k = kernel;
        let ones_name = format!("const/ones_{k}x{k}");
        let ones = self.b.shared(&ones_name, |b| {
            b.f32s(&ones_name, &[1, 1, k, k], &vec![1.0; k * k])
        });
        let m = self.values[mask.index()].clone();
        let count = self
            .b
            .node("Conv", name, &[&m, &ones], conv_attrs(k, 1, k / 2));
        self.counts.insert((mask, kernel), count.clone());
        count
    }

    /// Emits node `id`, its last ONNX value named `output`.
    fn emit(&mut self, id: NodeId, output: &str) -> String {
        let node = self.graph.node(id);
        let name = node.name.as_str();
        let ins: Vec<String> = node
            .inputs
            .iter()
            .map(|&i| self.value(i).to_string())
            .collect();
        let act = node.op.activation();
        // The op's own value is `output` when no activation follows it; else
        // it keeps the node's name and the activation's value is `output`
        // (or, for an inner node, the name with the activation's suffix).
        let core = if act == Activation::Linear {
            output
        } else {
            name
        }
        .to_string();
        let act_out = if output == name {
            format!("{name}/{}", act_suffix(act))
        } else {
            output.to_string()
        };
        let before = self.b.nodes.len();
        let b = &mut *self.b;
        let x = ins.first().map(String::as_str).unwrap_or("");
        let value = match node.op {
            Op::Input(_) => unreachable!("inputs are named by the caller"),
            Op::SparseMask => {
                let zero = b.scalar("const/zero", 0.0);
                let positive = b.node("Greater", &format!("{name}/greater"), &[x, &zero], vec![]);
                let cast = vec![attribute("to", Attr::Int(DATA_TYPE_FLOAT as i64))];
                b.node("Cast", output, &[&positive], cast)
            }
            Op::SparseConv { param, kernel, .. } => {
                let param = self.graph.param(param);
                let cout = param.out_channels;
                // [1, C, 1, 1] so that the per-channel bias, added after the division, broadcasts.
                let (weight, bias) = self.b.layer_params(self.w, param, &[1, cout, 1, 1]);
                let b = &mut *self.b;
                let masked = b.node("Mul", &format!("{name}/masked"), &[x, &ins[1]], vec![]);
                let num = b.node(
                    "Conv",
                    name,
                    &[&masked, &weight],
                    conv_attrs(kernel, 1, kernel / 2),
                );
                let count = self.count(node.inputs[1], kernel, &format!("{name}/count"));
                let b = &mut *self.b;
                let one = b.scalar("const/one", 1.0);
                let clamped = b.node(
                    "Max",
                    &format!("{name}/count_max1"),
                    &[&count, &one],
                    vec![],
                );
                let mean = b.node(
                    "Div",
                    &format!("{name}/normalised"),
                    &[&num, &clamped],
                    vec![],
                );
                // The numerator's Conv carries the layer's name, so the sum may not.
                let biased = if act == Activation::Linear && output != name {
                    output.to_string()
                } else {
                    format!("{name}/biased")
                };
                let y = b.node("Add", &biased, &[&mean, &bias], vec![]);
                b.activation(act, &y, &act_out)
            }
            Op::MaskDilate { kernel } => {
                let count = self.count(node.inputs[0], kernel, &format!("{name}/count"));
                let b = &mut *self.b;
                let one = b.scalar("const/one", 1.0);
                b.node("Min", output, &[&count, &one], vec![])
            }
            Op::Conv {
                param,
                kernel,
                stride,
                pad,
                ..
            } => {
                let param = self.graph.param(param);
                let (weight, bias) = self.b.layer_params(self.w, param, &[param.out_channels]);
                let b = &mut *self.b;
                let y = b.node(
                    "Conv",
                    &core,
                    &[x, &weight, &bias],
                    conv_attrs(kernel, stride, pad),
                );
                b.activation(act, &y, &act_out)
            }
            Op::ConvTranspose2x2 { param, .. } => {
                let param = self.graph.param(param);
                let (weight, bias) = self.b.layer_params(self.w, param, &[param.out_channels]);
                let b = &mut *self.b;
                let attrs = vec![
                    attribute("kernel_shape", Attr::Ints(vec![2, 2])),
                    attribute("strides", Attr::Ints(vec![2, 2])),
                ];
                let y = b.node("ConvTranspose", &core, &[x, &weight, &bias], attrs);
                b.activation(act, &y, &act_out)
            }
            Op::Upsample2x(mode) => b.upsample2x(mode, x, output),
            Op::MaxPool {
                kernel,
                stride,
                pad,
            } => {
                // Zero padding first: MaxPool's own padding would be −∞.
                let p = pad as i64;
                let pads_name = format!("const/pads_{pad}");
                let pads = b.shared(&pads_name, |b| {
                    b.i64s(&pads_name, &[8], &[0, 0, p, p, 0, 0, p, p])
                });
                let padded = b.node("Pad", &format!("{name}/padded"), &[x, &pads], vec![]);
                let (k, s) = (kernel as i64, stride as i64);
                let attrs = vec![
                    attribute("kernel_shape", Attr::Ints(vec![k, k])),
                    attribute("strides", Attr::Ints(vec![s, s])),
                ];
                b.node("MaxPool", output, &[&padded], attrs)
            }
            Op::Concat => {
                let refs: Vec<&str> = ins.iter().map(String::as_str).collect();
                b.node(
                    "Concat",
                    output,
                    &refs,
                    vec![attribute("axis", Attr::Int(1))],
                )
            }
            Op::Add { .. } => {
                let y = b.node("Add", &core, &[x, &ins[1]], vec![]);
                b.activation(act, &y, &act_out)
            }
            Op::Activate(_) => b.activation(act, x, output),
            Op::SliceChannels { start, len } => {
                let (from, to) = (start as i64, (start + len) as i64);
                let consts = format!("const/channels_{from}_{to}");
                let starts = b.shared(&format!("{consts}/starts"), |b| {
                    b.i64s(&format!("{consts}/starts"), &[1], &[from])
                });
                let ends = b.shared(&format!("{consts}/ends"), |b| {
                    b.i64s(&format!("{consts}/ends"), &[1], &[to])
                });
                let axes = b.shared("const/axis_1", |b| b.i64s("const/axis_1", &[1], &[1]));
                b.node("Slice", output, &[x, &starts, &ends, &axes], vec![])
            }
        };
        self.emitted[id.index()] = self.b.nodes.len() - before;
        value
    }
}

/// The suffix of an activation's value after its node's name.
fn act_suffix(act: Activation) -> &'static str {
    match act {
        Activation::Linear => "linear",
        Activation::Relu => "relu",
        Activation::LeakyRelu => "lrelu",
        Activation::Elu => "elu",
        Activation::ScaledSigmoid => "disparity",
    }
}

/// The ONNX nodes each graph node of `w`'s variant at `shape` becomes (the
/// inputs none): what tests check covers the graph.
pub fn lowering(w: &Weights, shape: Shape) -> Vec<(NodeId, usize)> {
    let graph = Graph::new(w.variant(), shape);
    let mut b = Builder::default();
    let image = b.input("image");
    let sparse = graph.input(Input::Sparse).map(|_| b.input("sparse"));
    let emitter = emit_network(&mut b, w, &graph, &image, sparse.as_deref(), "disparity");
    graph
        .iter()
        .map(|(id, _)| (id, emitter[id.index()]))
        .collect()
}

/// The whole network on `image` (and `sparse` for VOPyD-Net), its disparity written to `output`.
pub(super) fn network(
    b: &mut Builder,
    w: &Weights,
    shape: Shape,
    image: &str,
    sparse: Option<&str>,
    output: &str,
) -> String {
    let graph = Graph::new(w.variant(), shape);
    emit_network(b, w, &graph, image, sparse, output);
    output.to_string()
}

/// Emits every node of `graph`; returns how many ONNX nodes each became.
fn emit_network(
    b: &mut Builder,
    w: &Weights,
    graph: &Graph,
    image: &str,
    sparse: Option<&str>,
    output: &str,
) -> Vec<usize> {
    let n = graph.nodes().len();
    let mut e = Emitter {
        b,
        w,
        graph,
        values: Vec::with_capacity(n),
        counts: HashMap::new(),
        emitted: vec![0; n],
    };
    for (id, node) in graph.iter() {
        let value = match node.op {
            Op::Input(Input::Image) => image.to_string(),
            Op::Input(Input::Sparse) => sparse
                .expect("a graph with a sparse input is exported with one")
                .to_string(),
            _ if id == graph.outputs().disparity => e.emit(id, output),
            _ => e.emit(id, &node.name),
        };
        e.values.push(value);
    }
    e.emitted
}

/// Per-column weights of the direct and the mirrored pass in the flip
/// average, `rm + (1 − lm − rm)/2` and `lm + (1 − lm − rm)/2`: the blend of
/// [`post::flip_average`] folded into two multiplies.
pub fn flip_blend_weights(width: usize) -> (Vec<f32>, Vec<f32>) {
    let lm: Vec<f32> = (0..width).map(|j| post::left_ramp(j, width)).collect();
    (0..width)
        .map(|j| {
            let (l, r) = (lm[j], lm[width - 1 - j]);
            let shared = 0.5 * (1.0 - l - r);
            (r + shared, l + shared)
        })
        .unzip()
}

/// The flip post-processing around the network: runs the batch
/// `[x, flip(x)]` (the batch doubled, so any batch size works) and blends
/// the two disparities as [`post::flip_average`] does, into `output`.
pub(super) fn post_processed(
    b: &mut Builder,
    w: &Weights,
    shape: Shape,
    image: &str,
    sparse: Option<&str>,
    output: &str,
) -> String {
    let (h, width) = (shape.height(), shape.width());
    let batch_axis = || vec![attribute("axis", Attr::Int(0))];
    let mirrored = b.flip(image, width, "pp/image_mirrored");
    let images = b.node(
        "Concat",
        "pp/image_batch",
        &[image, &mirrored],
        batch_axis(),
    );
    let sparse_batch = sparse.map(|sd| {
        let mirrored = b.flip(sd, shape.sparse(w.variant()).1, "pp/sparse_mirrored");
        b.node("Concat", "pp/sparse_batch", &[sd, &mirrored], batch_axis())
    });
    let both = network(
        b,
        w,
        shape,
        &images,
        sparse_batch.as_deref(),
        "pp/disparity_batch",
    );
    // [2N, 1, H, W] → [2, N, 1, H, W]: the direct passes first, then the mirrored ones.
    let split = b.i64s("pp/split_shape", &[5], &[2, -1, 1, h as i64, width as i64]);
    let pairs = b.node("Reshape", "pp/pairs", &[&both, &split], vec![]);
    let first = b.i64s("pp/index_direct", &[], &[0]);
    let second = b.i64s("pp/index_mirrored", &[], &[1]);
    let d0 = b.node("Gather", "pp/direct", &[&pairs, &first], batch_axis());
    let d1 = b.node("Gather", "pp/mirrored", &[&pairs, &second], batch_axis());
    let d1f = b.flip(&d1, width, "pp/mirrored_unflipped");
    let (direct, mirrored) = flip_blend_weights(width);
    let wd = b.f32s("pp/direct_weight", &[width], &direct);
    let wm = b.f32s("pp/mirrored_weight", &[width], &mirrored);
    let a = b.node("Mul", "pp/direct_weighted", &[&d0, &wd], vec![]);
    let m = b.node("Mul", "pp/mirrored_weighted", &[&d1f, &wm], vec![]);
    b.node("Add", output, &[&a, &m], vec![])
}
