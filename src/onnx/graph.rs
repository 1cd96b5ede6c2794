//! Builds the network of docs/model.md as an ONNX graph of standard operators.
//!
//! Every layer maps to plain operators that onnxruntime, TensorRT and Netron
//! know: a sparsity-invariant convolution becomes mask multiply, `Conv`
//! without bias, a box-count `Conv` of the mask with ones, `Max(count, 1)`,
//! `Div`, bias `Add` and `Min(count, 1)` for the next mask; the bilinear ×2
//! upsampling is `Resize` (linear, half-pixel centres, which clamps at the
//! edges as the spec does); the flip post-processing is a batch of two made
//! with `Gather` on reversed column indices and a per-column blend.

use super::proto::{
    AttributeProto, AttributeType, NodeProto, TensorProto, DATA_TYPE_FLOAT, DATA_TYPE_INT64,
};
use crate::model::spec::{
    DISPARITY_SCALE, ENCODER_CHANNELS, LEAKY_SLOPE, SPARSE_CHANNELS, SPARSE_KERNELS,
};
use crate::model::{Shape, Variant, Weights};
use crate::post;
use std::collections::HashSet;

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

    /// Square convolution, stride `stride`, zero padding k/2, with the layer's weights.
    /// `bias: false` leaves the bias to the caller (the sparse convolution adds it after the division).
    fn conv(&mut self, w: &Weights, prefix: &str, x: &str, stride: usize, bias: bool) -> String {
        let p = w.layer(prefix);
        let k = p.shape[2];
        let weight = self.f32s(&format!("{prefix}.weight"), p.shape, p.weight);
        let mut inputs = vec![x, weight.as_str()];
        let b;
        if bias {
            b = self.f32s(&format!("{prefix}.bias"), &[p.bias.len()], p.bias);
            inputs.push(&b);
        }
        self.node("Conv", prefix, &inputs, conv_attrs(k, stride))
    }

    fn lrelu(&mut self, x: &str) -> String {
        let attrs = vec![attribute("alpha", Attr::Float(LEAKY_SLOPE))];
        self.node("LeakyRelu", &format!("{x}/lrelu"), &[x], attrs)
    }

    fn relu(&mut self, x: &str) -> String {
        self.node("Relu", &format!("{x}/relu"), &[x], vec![])
    }

    /// Bilinear ×2 with half-pixel centres: ONNX clamps the source coordinate
    /// into the input, which is the spec's max(·, 0) and last-row clamp.
    fn upsample2x(&mut self, x: &str, output: &str) -> String {
        let name = "upsample2x/scales";
        let scales = self.shared(name, |b| b.f32s(name, &[4], &[1.0, 1.0, 2.0, 2.0]));
        let attrs = vec![
            attribute("mode", Attr::Str("linear")),
            attribute("coordinate_transformation_mode", Attr::Str("half_pixel")),
        ];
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

fn conv_attrs(k: usize, stride: usize) -> Vec<AttributeProto> {
    let (k, s, p) = (k as i64, stride as i64, (k / 2) as i64);
    vec![
        attribute("kernel_shape", Attr::Ints(vec![k, k])),
        attribute("strides", Attr::Ints(vec![s, s])),
        attribute("pads", Attr::Ints(vec![p, p, p, p])),
    ]
}

/// The five sparsity-invariant convolutions at H/2 × W/2; returns DD_half.
fn sparse_autoencoder(b: &mut Builder, w: &Weights, sparse: &str) -> String {
    let zero = b.scalar("const/zero", 0.0);
    let one = b.scalar("const/one", 1.0);
    let positive = b.node("Greater", "sparse.mask0/greater", &[sparse, &zero], vec![]);
    let cast = vec![attribute("to", Attr::Int(DATA_TYPE_FLOAT as i64))];
    let mut mask = b.node("Cast", "sparse.mask0", &[&positive], cast);
    let mut x = sparse.to_string();
    for (i, (&k, &cout)) in SPARSE_KERNELS.iter().zip(&SPARSE_CHANNELS).enumerate() {
        let prefix = format!("sparse.{i}");
        let masked = b.node("Mul", &format!("{prefix}/masked"), &[&x, &mask], vec![]);
        let num = b.conv(w, &prefix, &masked, 1, false);
        let name = format!("const/ones_{k}x{k}");
        let ones = b.shared(&name, |b| b.f32s(&name, &[1, 1, k, k], &vec![1.0; k * k]));
        let count = b.node(
            "Conv",
            &format!("{prefix}/count"),
            &[&mask, &ones],
            conv_attrs(k, 1),
        );
        let clamped = b.node(
            "Max",
            &format!("{prefix}/count_max1"),
            &[&count, &one],
            vec![],
        );
        let mean = b.node(
            "Div",
            &format!("{prefix}/normalised"),
            &[&num, &clamped],
            vec![],
        );
        // [1, C, 1, 1] so that the per-channel bias broadcasts over NCHW.
        let bias = b.f32s(
            &format!("{prefix}.bias"),
            &[1, cout, 1, 1],
            w.layer(&prefix).bias,
        );
        let y = b.node("Add", &format!("{prefix}/biased"), &[&mean, &bias], vec![]);
        if i + 1 == SPARSE_KERNELS.len() {
            // The last layer is linear and its mask is not needed.
            return y;
        }
        x = b.relu(&y);
        mask = b.node(
            "Min",
            &format!("{prefix}/next_mask"),
            &[&count, &one],
            vec![],
        );
    }
    unreachable!("the loop returns at the last layer")
}

/// The whole network on `image` (and `sparse` for VOPyD-Net), its disparity written to `output`.
pub(super) fn network(
    b: &mut Builder,
    w: &Weights,
    image: &str,
    sparse: Option<&str>,
    output: &str,
) -> String {
    let dd = match (w.variant(), sparse) {
        (Variant::VopydNet, Some(sd)) => {
            let half = sparse_autoencoder(b, w, sd);
            Some(b.upsample2x(&half, "dd"))
        }
        (Variant::VopydNet, None) => unreachable!("VOPyD-Net's graph always has a sparse input"),
        (Variant::PydNet, _) => None,
    };
    let mut x = match &dd {
        Some(dd) => b.node(
            "Concat",
            "encoder.input",
            &[image, dd],
            vec![attribute("axis", Attr::Int(1))],
        ),
        None => image.to_string(),
    };
    let mut features = Vec::with_capacity(ENCODER_CHANNELS.len());
    for k in 1..=ENCODER_CHANNELS.len() {
        let a = b.conv(w, &format!("encoder.{k}.a"), &x, 2, true);
        let a = b.lrelu(&a);
        let f = b.conv(w, &format!("encoder.{k}.b"), &a, 1, true);
        x = b.lrelu(&f);
        features.push(x.clone());
    }
    let mut up: Option<String> = None;
    let mut e1 = String::new();
    for k in (1..=ENCODER_CHANNELS.len()).rev() {
        let mut u = match &up {
            None => features[k - 1].clone(),
            Some(up) => {
                let axis = vec![attribute("axis", Attr::Int(1))];
                b.node(
                    "Concat",
                    &format!("decoder.{k}.input"),
                    &[&features[k - 1], up],
                    axis,
                )
            }
        };
        for i in 0..4 {
            u = b.conv(w, &format!("decoder.{k}.conv.{i}"), &u, 1, true);
            if i < 3 {
                u = b.lrelu(&u);
            }
        }
        if k >= 2 {
            let prefix = format!("decoder.{k}.up");
            let p = w.layer(&prefix);
            let weight = b.f32s(&format!("{prefix}.weight"), p.shape, p.weight);
            let bias = b.f32s(&format!("{prefix}.bias"), &[p.bias.len()], p.bias);
            let attrs = vec![
                attribute("kernel_shape", Attr::Ints(vec![2, 2])),
                attribute("strides", Attr::Ints(vec![2, 2])),
            ];
            let t = b.node("ConvTranspose", &prefix, &[&u, &weight, &bias], attrs);
            up = Some(b.lrelu(&t));
        } else {
            e1 = u;
        }
    }
    let start = b.i64s("pydnet.disparity/starts", &[1], &[0]);
    let end = b.i64s("pydnet.disparity/ends", &[1], &[1]);
    let axis = b.i64s("pydnet.disparity/axes", &[1], &[1]);
    let channel0 = b.node(
        "Slice",
        "pydnet.disparity/channel0",
        &[&e1, &start, &end, &axis],
        vec![],
    );
    let sig = b.node("Sigmoid", "pydnet.disparity/sigmoid", &[&channel0], vec![]);
    let scale = b.scalar("pydnet.disparity/scale", DISPARITY_SCALE);
    let half = b.node("Mul", "pydnet.disparity_half", &[&sig, &scale], vec![]);
    let Some(dd) = dd else {
        return b.upsample2x(&half, output);
    };
    let d = b.upsample2x(&half, "pydnet.disparity");
    let r = b.conv(w, "skip.reduce", &dd, 1, true);
    let r = b.relu(&r);
    let c = b.conv(w, "skip.conv", &r, 1, true);
    let c = b.relu(&c);
    let e = b.conv(w, "skip.expand", &c, 1, true);
    let s = b.conv(w, "skip.shortcut", &dd, 1, true);
    let sum = b.node("Add", "skip.sum", &[&e, &s], vec![]);
    let sum = b.relu(&sum);
    let correction = b.conv(w, "skip.out", &sum, 1, true);
    b.node("Add", output, &[&d, &correction], vec![])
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
        let mirrored = b.flip(sd, width / 2, "pp/sparse_mirrored");
        b.node("Concat", "pp/sparse_batch", &[sd, &mirrored], batch_axis())
    });
    let both = network(b, w, &images, sparse_batch.as_deref(), "pp/disparity_batch");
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
