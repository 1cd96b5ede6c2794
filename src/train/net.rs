//! VOPyD-Net and PyD-Net as a burn module: the network's [`Graph`]
//! interpreted on burn tensors, with the extra outputs that training needs.
//!
//! The module holds one weight and bias per parameter of the graph, in the
//! graph's order (which is the weights contract's), so that exporting to and
//! importing from the safetensors contract is a walk over the same list.
//! Parameter ids are the layer's position in that list: a model rebuilt from
//! a checkpoint has the same ids, which is what lets a resumed Adam find its
//! moments again.
//!
//! Two rules are training's own. The VO branch runs at [`VO_SCALE`] times
//! its disparities ([`vo_scale`]): the sparse input is scaled on entry and
//! the skip correction is scaled back where it leaves. And in the symmetric
//! pass the VO branch sees both cameras' points as one batch of 2B, so a
//! concatenation takes from each input the first rows of the smallest batch
//! among them: the estimator reads the left camera's DD.

use super::vo_scale::{self, VO_SCALE};
use crate::model::graph::{Activation, Graph, Input, Interpolation, NodeId, Op, ParamId};
use crate::model::spec::{self, LEAKY_SLOPE};
use crate::model::{Shape, Variant, Weights, WeightsError};
use burn::module::{Param, ParamId as BurnParamId};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, relu, sigmoid};
use burn::tensor::module::{avg_pool2d, conv2d, conv_transpose2d, max_pool2d};
use burn::tensor::ops::{
    AvgPoolOptions, ConvOptions, ConvTransposeOptions, MaxPoolOptions, PadMode,
};
use burn::tensor::TensorData;
use std::collections::HashMap;
use std::sync::OnceLock;

/// One convolution's parameters, in the file's layout.
#[derive(Module, Debug)]
pub struct Layer {
    /// `[out, in, kh, kw]`, or `[in, out, 2, 2]` for the transposed convolution.
    pub weight: Param<Tensor<4>>,
    /// One per output channel.
    pub bias: Param<Tensor<1>>,
}

/// The whole network: every parameter of the variant's [`Graph`] in order.
#[derive(Module, Debug)]
pub struct TrainNet {
    /// Parameters in [`Graph::params`] order.
    pub layers: Vec<Layer>,
}

/// What one forward pass of a batch gives the loss.
pub struct TrainOutputs {
    /// Final disparities `[B, 2, H, W]`: channel 0 is d^L, channel 1 d^R.
    pub full: Tensor<4>,
    /// The estimator's disparities (D^LR, D^RL) of decoder levels 1, 2, 3, at H/2, H/4, H/8.
    pub levels: Vec<Tensor<4>>,
    /// Densified maps at H/2 for the inner loss, `[B, S, H/2, W/2]` (DD_L, and
    /// DD_R when symmetric); `None` for PyD-Net and without the autoencoder.
    pub densified: Option<Tensor<4>>,
    /// The channels of `full` that the VO points steer (the outer loss's
    /// sides): 2 in symmetric training, 1 without it, 0 for PyD-Net.
    pub vo_sides: usize,
}

/// A part of the network whose parameters `--freeze` can hold still, to
/// train the rest alone (for example the VO branch on a trained estimator).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum NetPart {
    /// The sparse autoencoder (`sparse.*`), which densifies SD into DD.
    Autoencoder,
    /// PyD-Net or Monodepth: the encoder and decoder that compute D (with
    /// their DD input channel).
    Estimator,
    /// The skip module (`skip.*`), whose correction DD′ is added to D.
    Skip,
}

impl NetPart {
    /// Every part, in the graph's order.
    pub const ALL: [NetPart; 3] = [NetPart::Autoencoder, NetPart::Estimator, NetPart::Skip];

    /// The part a parameter belongs to, from its name's first component.
    pub fn of(param: &crate::model::graph::Param) -> NetPart {
        match param.prefix.split('.').next() {
            Some("sparse") => NetPart::Autoencoder,
            Some("skip") => NetPart::Skip,
            _ => NetPart::Estimator,
        }
    }

    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            NetPart::Autoencoder => "autoencoder",
            NetPart::Estimator => "estimator",
            NetPart::Skip => "skip",
        }
    }

    /// Whether `variant` has this part (PyD-Net has only the estimator).
    pub fn exists_in(self, variant: Variant) -> bool {
        self == NetPart::Estimator || variant.uses_points()
    }
}

/// The paper's ablations of VOPyD-Net (Table 1) as switches of one network;
/// the full model has all three on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Ablation {
    /// The sparse autoencoder densifies SD; off, the estimator reads SD itself
    /// (upsampled; the baseline row).
    pub autoencoder: bool,
    /// The skip module adds its correction DD′ to the estimator's disparity.
    pub skip: bool,
    /// The VO branch also processes the right camera's points, steering d^R.
    pub symmetric: bool,
}

impl Default for Ablation {
    fn default() -> Ablation {
        Ablation {
            autoencoder: true,
            skip: true,
            symmetric: true,
        }
    }
}

impl Ablation {
    /// Whether this is the full network, which the engines run as it is.
    pub fn is_full(&self) -> bool {
        *self == Ablation::default()
    }

    /// The row's name in the ablation table, e.g. `no autoencoder, no skip`.
    pub fn describe(&self) -> String {
        let mut off = Vec::new();
        for (on, name) in [
            (self.autoencoder, "no autoencoder"),
            (self.skip, "no skip module"),
            (self.symmetric, "not symmetric"),
        ] {
            if !on {
                off.push(name);
            }
        }
        if off.is_empty() {
            "full".into()
        } else {
            off.join(", ")
        }
    }
}

/// The graph of a variant, built once. Burn tensors carry their own sizes,
/// so the topology is all the module needs and any input size works; the
/// graph is built at the default shape.
fn graph(variant: Variant) -> &'static Graph {
    static GRAPHS: [OnceLock<Graph>; Variant::ALL.len()] = [const { OnceLock::new() }; 4];
    let index = Variant::ALL
        .iter()
        .position(|&v| v == variant)
        .expect("ALL lists every variant");
    GRAPHS[index].get_or_init(|| Graph::new(variant, Shape::default()))
}

/// A trainable parameter with a fixed id (gradients are only tracked on an autodiff device).
fn param<const D: usize>(value: Tensor<D>, id: u64) -> Param<Tensor<D>> {
    let mut p = Param::from_tensor(value);
    p.id = BurnParamId::from(id);
    p
}

/// Reads `[n, c, h, w]` floats into a burn tensor on `device`.
pub fn tensor4(data: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Copies a burn tensor's values out.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("burn float tensors convert to f32")
}

impl TrainNet {
    /// Builds the network from validated weights (for `--init`, checkpoints, and tests).
    ///
    /// The VO branch's parameters are unfolded to the training scale
    /// ([`vo_scale`]); [`TrainNet::to_weights`] folds them back.
    pub fn from_weights(weights: &Weights, device: &Device) -> TrainNet {
        let variant = weights.variant();
        let layers = graph(variant)
            .params()
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let p = weights.param(l);
                let s = p.shape;
                let mut w = p.weight.to_vec();
                vo_scale::unfold(variant, &l.weight, s, &mut w);
                let mut b = p.bias.to_vec();
                vo_scale::unfold(variant, &l.bias, &[b.len()], &mut b);
                let weight =
                    Tensor::<4>::from_data(TensorData::new(w, [s[0], s[1], s[2], s[3]]), device);
                let bias = Tensor::<1>::from_data(TensorData::new(b, [p.bias.len()]), device);
                Layer {
                    weight: param(weight, 2 * i as u64),
                    bias: param(bias, 2 * i as u64 + 1),
                }
            })
            .collect();
        TrainNet { layers }
    }

    /// The network with the parameters of `parts` frozen: they get no
    /// gradient, so the optimiser leaves them as they are, and autodiff
    /// records nothing that only they need (training the skip module alone
    /// costs little more than a forward pass).
    pub fn freeze(self, parts: &[NetPart]) -> TrainNet {
        let specs = graph(self.variant()).params();
        let layers = self
            .layers
            .into_iter()
            .zip(specs)
            .map(|(layer, spec)| {
                if parts.contains(&NetPart::of(spec)) {
                    Layer {
                        weight: layer.weight.set_require_grad(false),
                        bias: layer.bias.set_require_grad(false),
                    }
                } else {
                    layer
                }
            })
            .collect();
        TrainNet { layers }
    }

    /// The variant, from which layers exist.
    pub fn variant(&self) -> Variant {
        // Every variant has its own number of layers (41, 51, 81 and 91).
        Variant::ALL
            .into_iter()
            .find(|&v| graph(v).params().len() == self.layers.len())
            .expect("a TrainNet is built from one variant's layers")
    }

    /// Writes the parameters into the weights contract (validated shapes, finite values).
    pub fn to_weights(&self, baseline_m: f32) -> Result<Weights, WeightsError> {
        let variant = self.variant();
        let mut weights = Weights::glorot(variant, 0);
        weights.set_baseline_m(baseline_m);
        for (spec, layer) in graph(variant).params().iter().zip(&self.layers) {
            let weight = layer.weight.val();
            let bias = layer.bias.val();
            for (name, shape, data) in [
                (&spec.weight, weight.dims().to_vec(), values(weight)),
                (&spec.bias, bias.dims().to_vec(), values(bias)),
            ] {
                let mut data = data;
                vo_scale::fold(variant, name, &shape, &mut data);
                if let Some((index, &value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite())
                {
                    return Err(WeightsError::NonFinite {
                        origin: "the trained model".into(),
                        name: name.clone(),
                        index,
                        value,
                    });
                }
                let slot = weights
                    .tensor_mut(name)
                    .expect("spec names exist in weights of the same variant");
                debug_assert_eq!(slot.data.len(), data.len());
                slot.data = data;
            }
        }
        Ok(weights)
    }

    /// Evaluates the nodes of the graph that `wanted` depend on, in order;
    /// `sparse` is the sparse input in disparities (VO variants).
    ///
    /// Without the autoencoder ([`Ablation::autoencoder`] off) the graph's
    /// DD_half takes the sparse input's value and its own inputs are not run.
    fn eval(
        &self,
        image: Tensor<4>,
        sparse: Option<Tensor<4>>,
        wanted: &[NodeId],
        ablation: Ablation,
    ) -> Vec<Option<Tensor<4>>> {
        let g = graph(self.variant());
        let bypass = match (
            ablation.autoencoder,
            g.outputs().densified_half,
            g.input(Input::Sparse),
        ) {
            (false, Some(half), Some(sd)) => Some((half, sd)),
            _ => None,
        };
        let mut needed = vec![false; g.nodes().len()];
        for &id in wanted {
            needed[id.index()] = true;
        }
        for (id, node) in g.iter().rev() {
            if !needed[id.index()] {
                continue;
            }
            match bypass {
                Some((half, sd)) if half == id => needed[sd.index()] = true,
                _ => {
                    for &input in &node.inputs {
                        needed[input.index()] = true;
                    }
                }
            }
        }
        let mut values: Vec<Option<Tensor<4>>> = vec![None; g.nodes().len()];
        // Next masks of sparse convolutions, by (mask node, kernel).
        let mut masks: HashMap<(NodeId, usize), Tensor<4>> = HashMap::new();
        let mut sparse = sparse;
        let mut image = Some(image);
        for (id, node) in g.iter() {
            if !needed[id.index()] {
                continue;
            }
            let input = |i: usize| {
                values[node.inputs[i].index()]
                    .clone()
                    .expect("inputs come earlier")
            };
            let act = node.op.activation();
            if let Some((half, sd)) = bypass {
                if half == id {
                    values[id.index()] = values[sd.index()].clone();
                    continue;
                }
            }
            let y = match node.op {
                Op::Input(Input::Image) => image.take().expect("one image input"),
                Op::Input(Input::Sparse) => sparse
                    .take()
                    .expect("a VO variant needs a sparse input")
                    .mul_scalar(VO_SCALE),
                Op::SparseMask => input(0).greater_elem(0.0).float(),
                Op::SparseConv { param, kernel, .. } => {
                    let (y, next) = self.sparse_conv(param, kernel, act, input(0), input(1));
                    masks.insert((node.inputs[1], kernel), next);
                    y
                }
                Op::MaskDilate { kernel } => masks
                    .remove(&(node.inputs[0], kernel))
                    .unwrap_or_else(|| box_count(input(0), kernel).clamp_max(1.0)),
                Op::Conv {
                    param, stride, pad, ..
                } => {
                    let layer = &self.layers[param.index()];
                    activate(
                        act,
                        conv2d(
                            input(0),
                            layer.weight.val(),
                            Some(layer.bias.val()),
                            ConvOptions::new([stride, stride], [pad, pad], [1, 1], 1),
                        ),
                    )
                }
                Op::ConvTranspose2x2 { param, .. } => {
                    let layer = &self.layers[param.index()];
                    activate(
                        act,
                        conv_transpose2d(
                            input(0),
                            layer.weight.val(),
                            Some(layer.bias.val()),
                            ConvTransposeOptions::new([2, 2], [0, 0], [0, 0], [1, 1], 1),
                        ),
                    )
                }
                Op::Upsample2x(Interpolation::Bilinear) => upsample2(input(0)),
                Op::Upsample2x(Interpolation::Nearest) => {
                    let x = input(0);
                    let x = interleave(x.clone(), x, 3);
                    interleave(x.clone(), x, 2)
                }
                Op::MaxPool {
                    kernel,
                    stride,
                    pad,
                } => {
                    // Zero padding takes part in the maximum (Monodepth's), so pad first.
                    let x = input(0).pad((pad, pad, pad, pad), PadMode::Constant(0.0));
                    let options =
                        MaxPoolOptions::new([kernel, kernel]).with_stride([stride, stride]);
                    max_pool2d(x, options)
                }
                Op::Concat => {
                    let parts: Vec<Tensor<4>> = (0..node.inputs.len()).map(input).collect();
                    let batch = parts.iter().map(|t| t.dims()[0]).min().expect("inputs");
                    let parts = parts.into_iter().map(|t| t.narrow(0, 0, batch)).collect();
                    Tensor::cat(parts, 1)
                }
                Op::Add { .. } => activate(act, input(0) + input(1)),
                Op::Activate(_) => activate(act, input(0)),
                Op::SliceChannels { start, len } => input(0).narrow(1, start, len),
            };
            // The VO branch's correction leaves the training scale here.
            let leaves_scale = Some(id) == g.outputs().skip_correction;
            values[id.index()] = Some(if leaves_scale {
                y.div_scalar(VO_SCALE)
            } else {
                y
            });
        }
        values
    }

    /// One sparsity-invariant convolution (Uhrig et al.): returns (output, next mask).
    fn sparse_conv(
        &self,
        param: ParamId,
        kernel: usize,
        act: Activation,
        x: Tensor<4>,
        mask: Tensor<4>,
    ) -> (Tensor<4>, Tensor<4>) {
        let layer = &self.layers[param.index()];
        let pad = kernel / 2;
        let num = conv2d(
            x * mask.clone(),
            layer.weight.val(),
            None,
            ConvOptions::new([1, 1], [pad, pad], [1, 1], 1),
        );
        let count = box_count(mask, kernel);
        let c = layer.bias.val().dims()[0];
        let y = num / count.clone().clamp_min(1.0) + layer.bias.val().reshape([1, c, 1, 1]);
        (activate(act, y), count.clamp_max(1.0))
    }

    /// The deployed network's disparity `[B, 1, H, W]` (channel 0 only), as the engines compute it.
    pub fn forward(&self, image: Tensor<4>, sparse: Option<Tensor<4>>) -> Tensor<4> {
        self.forward_ablated(image, sparse, Ablation::default())
    }

    /// [`TrainNet::forward`] of an ablated network: without the skip module the
    /// output is the estimator's disparity D.
    pub fn forward_ablated(
        &self,
        image: Tensor<4>,
        sparse: Option<Tensor<4>>,
        ablation: Ablation,
    ) -> Tensor<4> {
        let g = graph(self.variant());
        let d = if ablation.skip {
            g.outputs().disparity
        } else {
            g.outputs().base_disparity
        };
        self.eval(image, sparse, &[d], ablation)
            .swap_remove(d.index())
            .expect("the output is evaluated")
    }

    /// The symmetric training pass (Andraghetti et al. eq. 1–8): the estimator
    /// sees the left image and its densified map; one autoencoder and one skip
    /// module (shared weights) process the points seen from both cameras.
    ///
    /// `sparse` is `[B, 2, H/2, W/2]` (SD_L, SD_R); ignored for PyD-Net.
    ///
    /// `ablation` switches off parts of the VO branch (the paper's Table 1);
    /// not symmetric, only the left camera's points go through it.
    pub fn forward_train(
        &self,
        left: Tensor<4>,
        sparse: Option<Tensor<4>>,
        ablation: Ablation,
    ) -> TrainOutputs {
        let [b, _, h, w] = left.dims();
        let g = graph(self.variant());
        let outputs = g.outputs();
        let vo = self.variant().uses_points();
        let sides = match (vo, ablation.symmetric) {
            (false, _) => 0,
            (true, true) => 2,
            (true, false) => 1,
        };
        let levels_of = &outputs.estimators[..outputs.training_scales];
        let mut wanted = levels_of.to_vec();
        if ablation.skip {
            wanted.extend(outputs.skip_correction);
        }
        if ablation.autoencoder {
            wanted.extend(outputs.densified_half);
        }
        // Both sides as one batch of 2B through the shared modules.
        let vo_input = match (vo, sparse) {
            (true, Some(sd)) => Some(Tensor::cat(
                (0..sides).map(|i| sd.clone().narrow(1, i, 1)).collect(),
                0,
            )),
            (true, None) => panic!("VOPyD-Net needs a sparse input"),
            (false, _) => None,
        };
        let mut values = self.eval(left, vo_input, &wanted, ablation);
        let mut take = |id: NodeId| values[id.index()].take().expect("evaluated");
        let per_side = |t: Tensor<4>| {
            Tensor::cat(
                (0..sides).map(|i| t.clone().narrow(0, i * b, b)).collect(),
                1,
            )
        };
        let mut levels: Vec<Tensor<4>> = levels_of
            .iter()
            .map(|&e| disparity_of(take(e).narrow(1, 0, 2)))
            .collect();
        // PyD-Net's finest estimator is at H/2 and is upsampled, as its
        // inference does; Monodepth's is at H and is the full scale itself.
        let mut full = if levels[0].dims()[2] == h {
            levels.remove(0)
        } else {
            upsample2(levels[0].clone())
        };
        if let Some(r) = outputs.skip_correction.filter(|_| ablation.skip) {
            let correction = per_side(take(r));
            full = if sides == 2 {
                full + correction
            } else {
                Tensor::cat(
                    vec![
                        full.clone().narrow(1, 0, 1) + correction,
                        full.narrow(1, 1, 1),
                    ],
                    1,
                )
            };
        }
        let densified = outputs
            .densified_half
            .filter(|_| ablation.autoencoder)
            .map(|dd| per_side(take(dd).div_scalar(VO_SCALE)));
        debug_assert_eq!(full.dims(), [b, 2, h, w]);
        TrainOutputs {
            full,
            levels,
            densified,
            vo_sides: sides,
        }
    }
}

/// `act` on a burn tensor, as [`Activation::apply`] defines it.
fn activate(act: Activation, x: Tensor<4>) -> Tensor<4> {
    match act {
        Activation::Linear => x,
        Activation::Relu => relu(x),
        Activation::LeakyRelu => leaky_relu(x, LEAKY_SLOPE as f64),
        // x for x > 0, e^x − 1 below: the two clamps meet at 0 with value 0.
        Activation::Elu => {
            x.clone().clamp_min(0.0)
                + (x.clamp_max(0.0).exp() - 1.0).mul_scalar(crate::model::graph::ELU_ALPHA)
        }
        Activation::ScaledSigmoid => disparity_of(x),
    }
}

/// Sum of a mask over the k×k window around each pixel (zero outside).
fn box_count(mask: Tensor<4>, kernel: usize) -> Tensor<4> {
    let pad = kernel / 2;
    avg_pool2d(
        mask,
        AvgPoolOptions::new([kernel, kernel])
            .with_stride([1, 1])
            .with_padding([pad, pad])
            .with_count_include_pad(true),
    )
    .mul_scalar((kernel * kernel) as f32)
}

/// The estimator's disparity head: 0.3·sigmoid, a fraction of the image width.
fn disparity_of(e: Tensor<4>) -> Tensor<4> {
    sigmoid(e).mul_scalar(spec::DISPARITY_SCALE)
}

/// Bilinear ×2 upsampling with half-pixel centres and edge clamp (`docs/model.md`, step 2).
///
/// At scale 2 every output is 3/4 of its source pixel plus 1/4 of the
/// neighbour on its side, the neighbour clamped at the border; writing it that
/// way keeps the operation exact and differentiable with plain tensor ops.
pub fn upsample2(x: Tensor<4>) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    let x = interleave_neighbours(x, 3);
    let x = interleave_neighbours(x, 2);
    debug_assert_eq!(x.dims(), [n, c, 2 * h, 2 * w]);
    x
}

fn interleave_neighbours(x: Tensor<4>, dim: usize) -> Tensor<4> {
    let len = x.dims()[dim];
    let (before, after) = if len == 1 {
        (x.clone(), x.clone())
    } else {
        (
            Tensor::cat(
                vec![
                    x.clone().narrow(dim, 0, 1),
                    x.clone().narrow(dim, 0, len - 1),
                ],
                dim,
            ),
            Tensor::cat(
                vec![
                    x.clone().narrow(dim, 1, len - 1),
                    x.clone().narrow(dim, len - 1, 1),
                ],
                dim,
            ),
        )
    };
    let even = x.clone().mul_scalar(0.75) + before.mul_scalar(0.25);
    let odd = x.mul_scalar(0.75) + after.mul_scalar(0.25);
    interleave(even, odd, dim)
}

/// `even` and `odd` interleaved along `dim`: element 2i from `even`, 2i + 1 from `odd`.
fn interleave(even: Tensor<4>, odd: Tensor<4>, dim: usize) -> Tensor<4> {
    let len = even.dims()[dim];
    let stacked: Tensor<5> = Tensor::stack(vec![even, odd], dim + 1);
    let dims = stacked.dims();
    let mut out = [0usize; 4];
    out[..dim].copy_from_slice(&dims[..dim]);
    out[dim] = 2 * len;
    out[dim + 1..].copy_from_slice(&dims[dim + 2..]);
    stacked.reshape(out)
}
