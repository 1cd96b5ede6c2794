//! VOPyD-Net and PyD-Net as a burn module, following `docs/model.md` layer
//! for layer, with the extra outputs that training needs.
//!
//! The module holds one weight and bias per layer of [`spec::layers`], in that
//! order, so that exporting to and importing from the safetensors contract is a
//! walk over the same list. Parameter ids are the layer's position in that
//! list: a model rebuilt from a checkpoint has the same ids, which is what
//! lets a resumed Adam find its moments again.

use crate::model::spec::{self, LayerKind, LayerSpec, LEAKY_SLOPE};
use crate::model::{Variant, Weights, WeightsError};
use burn::module::{Param, ParamId};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, relu, sigmoid};
use burn::tensor::module::{avg_pool2d, conv2d, conv_transpose2d};
use burn::tensor::ops::{AvgPoolOptions, ConvOptions, ConvTransposeOptions};
use burn::tensor::TensorData;
use std::sync::OnceLock;

/// One convolution's parameters, in the file's layout.
#[derive(Module, Debug)]
pub struct Layer {
    /// `[out, in, kh, kw]`, or `[in, out, 2, 2]` for the transposed convolution.
    pub weight: Param<Tensor<4>>,
    /// One per output channel.
    pub bias: Param<Tensor<1>>,
}

/// The whole network: every layer of [`spec::layers`] in order.
#[derive(Module, Debug)]
pub struct TrainNet {
    /// Parameters in [`spec::layers`] order.
    pub layers: Vec<Layer>,
}

/// What one forward pass of a batch gives the loss.
pub struct TrainOutputs {
    /// Final disparities `[B, 2, H, W]`: channel 0 is d^L, channel 1 d^R.
    pub full: Tensor<4>,
    /// The estimator's disparities (D^LR, D^RL) of decoder levels 1, 2, 3, at H/2, H/4, H/8.
    pub levels: Vec<Tensor<4>>,
    /// Densified maps at H/2 for the inner loss, `[B, 2, H/2, W/2]` (DD_L, DD_R); `None` for PyD-Net.
    pub densified: Option<Tensor<4>>,
}

/// [`spec::layers`] of a variant, built once: every convolution of every
/// forward pass looks its layer up here.
fn layer_specs(variant: Variant) -> &'static [LayerSpec] {
    static PYDNET: OnceLock<Vec<LayerSpec>> = OnceLock::new();
    static VOPYDNET: OnceLock<Vec<LayerSpec>> = OnceLock::new();
    match variant {
        Variant::PydNet => PYDNET.get_or_init(|| spec::layers(variant)),
        Variant::VopydNet => VOPYDNET.get_or_init(|| spec::layers(variant)),
    }
}

fn layer_index(variant: Variant, prefix: &str) -> usize {
    layer_specs(variant)
        .iter()
        .position(|l| l.prefix == prefix)
        .unwrap_or_else(|| panic!("{prefix} is not a layer of {variant}"))
}

/// A trainable parameter with a fixed id (gradients are only tracked on an autodiff device).
fn param<const D: usize>(value: Tensor<D>, id: u64) -> Param<Tensor<D>> {
    let mut p = Param::from_tensor(value);
    p.id = ParamId::from(id);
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
    pub fn from_weights(weights: &Weights, device: &Device) -> TrainNet {
        let layers = layer_specs(weights.variant())
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let p = weights.layer(&l.prefix);
                let s = p.shape;
                let weight = Tensor::<4>::from_data(
                    TensorData::new(p.weight.to_vec(), [s[0], s[1], s[2], s[3]]),
                    device,
                );
                let bias = Tensor::<1>::from_data(
                    TensorData::new(p.bias.to_vec(), [p.bias.len()]),
                    device,
                );
                Layer {
                    weight: param(weight, 2 * i as u64),
                    bias: param(bias, 2 * i as u64 + 1),
                }
            })
            .collect();
        TrainNet { layers }
    }

    /// The variant, from which layers exist.
    pub fn variant(&self) -> Variant {
        if self.layers.len() == layer_specs(Variant::VopydNet).len() {
            Variant::VopydNet
        } else {
            Variant::PydNet
        }
    }

    /// Writes the parameters into the weights contract (validated shapes, finite values).
    pub fn to_weights(&self, baseline_m: f32) -> Result<Weights, WeightsError> {
        let variant = self.variant();
        let mut weights = Weights::glorot(variant, 0);
        weights.set_baseline_m(baseline_m);
        for (spec, layer) in layer_specs(variant).iter().zip(&self.layers) {
            for (suffix, data) in [
                ("weight", values(layer.weight.val())),
                ("bias", values(layer.bias.val())),
            ] {
                let name = format!("{}.{suffix}", spec.prefix);
                if let Some((index, &value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite())
                {
                    return Err(WeightsError::NonFinite {
                        origin: "the trained model".into(),
                        name,
                        index,
                        value,
                    });
                }
                let slot = weights
                    .tensor_mut(&name)
                    .expect("spec names exist in weights of the same variant");
                debug_assert_eq!(slot.data.len(), data.len());
                slot.data = data;
            }
        }
        Ok(weights)
    }

    fn layer(&self, variant: Variant, prefix: &str) -> &Layer {
        &self.layers[layer_index(variant, prefix)]
    }

    fn conv(&self, variant: Variant, prefix: &str, x: Tensor<4>) -> Tensor<4> {
        let index = layer_index(variant, prefix);
        let spec = &layer_specs(variant)[index];
        let layer = &self.layers[index];
        match spec.kind {
            LayerKind::Conv { kernel, stride } => conv2d(
                x,
                layer.weight.val(),
                Some(layer.bias.val()),
                ConvOptions::new([stride, stride], [kernel / 2, kernel / 2], [1, 1], 1),
            ),
            LayerKind::ConvTranspose2x2 => conv_transpose2d(
                x,
                layer.weight.val(),
                Some(layer.bias.val()),
                ConvTransposeOptions::new([2, 2], [0, 0], [0, 0], [1, 1], 1),
            ),
            LayerKind::SparseConv { .. } => unreachable!("sparse layers go through sparse_conv"),
        }
    }

    /// One sparsity-invariant convolution (Uhrig et al.): returns (output, next mask).
    fn sparse_conv(
        &self,
        variant: Variant,
        i: usize,
        x: Tensor<4>,
        mask: Tensor<4>,
    ) -> (Tensor<4>, Tensor<4>) {
        let layer = self.layer(variant, &format!("sparse.{i}"));
        let k = spec::SPARSE_KERNELS[i];
        let pad = k / 2;
        let num = conv2d(
            x * mask.clone(),
            layer.weight.val(),
            None,
            ConvOptions::new([1, 1], [pad, pad], [1, 1], 1),
        );
        let count = avg_pool2d(
            mask,
            AvgPoolOptions::new([k, k])
                .with_stride([1, 1])
                .with_padding([pad, pad])
                .with_count_include_pad(true),
        )
        .mul_scalar((k * k) as f32);
        let c = layer.bias.val().dims()[0];
        let y = num / count.clone().clamp_min(1.0) + layer.bias.val().reshape([1, c, 1, 1]);
        let y = if i < 4 { relu(y) } else { y };
        (y, count.clamp_max(1.0))
    }

    /// The sparse autoencoder on `[N, 1, H/2, W/2]` sparse disparities.
    pub fn densify(&self, sparse: Tensor<4>) -> Tensor<4> {
        let variant = Variant::VopydNet;
        let mut mask = sparse.clone().greater_elem(0.0).float();
        let mut x = sparse;
        for i in 0..5 {
            let (y, m) = self.sparse_conv(variant, i, x, mask);
            x = y;
            mask = m;
        }
        x
    }

    /// The skip module on `[N, 1, H, W]` densified maps: the residual DD'.
    pub fn skip(&self, dd: Tensor<4>) -> Tensor<4> {
        let v = Variant::VopydNet;
        let h = relu(self.conv(v, "skip.reduce", dd.clone()));
        let h = relu(self.conv(v, "skip.conv", h));
        let h = self.conv(v, "skip.expand", h);
        let s = self.conv(v, "skip.shortcut", dd);
        self.conv(v, "skip.out", relu(h + s))
    }

    /// PyD-Net on `[B, C, H, W]` input: the decoder outputs e_1..e_6 (index k − 1).
    pub fn estimator(&self, input: Tensor<4>) -> Vec<Tensor<4>> {
        let v = self.variant();
        let lrelu = |t: Tensor<4>| leaky_relu(t, LEAKY_SLOPE as f64);
        let mut features = Vec::with_capacity(6);
        let mut x = input;
        for k in 1..=6 {
            x = lrelu(self.conv(v, &format!("encoder.{k}.a"), x));
            x = lrelu(self.conv(v, &format!("encoder.{k}.b"), x));
            features.push(x.clone());
        }
        let mut decoded = vec![None; 6];
        let mut up: Option<Tensor<4>> = None;
        for k in (1..=6).rev() {
            let f = features[k - 1].clone();
            let mut u = match up.take() {
                Some(up) => Tensor::cat(vec![f, up], 1),
                None => f,
            };
            for i in 0..4 {
                u = self.conv(v, &format!("decoder.{k}.conv.{i}"), u);
                if i < 3 {
                    u = lrelu(u);
                }
            }
            if k >= 2 {
                up = Some(lrelu(self.conv(v, &format!("decoder.{k}.up"), u.clone())));
            }
            decoded[k - 1] = Some(u);
        }
        decoded
            .into_iter()
            .map(|e| e.expect("every level decoded"))
            .collect()
    }

    /// The VO branch on `[N, 1, H/2, W/2]` sparse maps: DD at H/2, DD at H,
    /// and the skip module's residual DD' at H.
    fn vo_branch(&self, sparse: Tensor<4>) -> (Tensor<4>, Tensor<4>, Tensor<4>) {
        let dd_half = self.densify(sparse);
        let dd = upsample2(dd_half.clone());
        let residual = self.skip(dd.clone());
        (dd_half, dd, residual)
    }

    /// The deployed network's disparity `[B, 1, H, W]` (channel 0 only), as the engines compute it.
    pub fn forward(&self, image: Tensor<4>, sparse: Option<Tensor<4>>) -> Tensor<4> {
        let (input, residual) = match (self.variant(), sparse) {
            (Variant::VopydNet, Some(sd)) => {
                let (_, dd, residual) = self.vo_branch(sd);
                (Tensor::cat(vec![image, dd], 1), Some(residual))
            }
            (Variant::VopydNet, None) => panic!("VOPyD-Net needs a sparse input"),
            (Variant::PydNet, _) => (image, None),
        };
        let e1 = self.estimator(input).swap_remove(0);
        let d = upsample2(disparity_of(e1.narrow(1, 0, 1)));
        match residual {
            Some(r) => d + r,
            None => d,
        }
    }

    /// The symmetric training pass (Andraghetti et al. eq. 1–8): the estimator
    /// sees the left image and its densified map; one autoencoder and one skip
    /// module (shared weights) process the points seen from both cameras.
    ///
    /// `sparse` is `[B, 2, H/2, W/2]` (SD_L, SD_R); ignored for PyD-Net.
    pub fn forward_train(&self, left: Tensor<4>, sparse: Option<Tensor<4>>) -> TrainOutputs {
        let [b, _, h, w] = left.dims();
        let (input, residual, densified) = match (self.variant(), sparse) {
            (Variant::VopydNet, Some(sd)) => {
                // Both sides as one batch of 2B through the shared modules.
                let both = Tensor::cat(vec![sd.clone().narrow(1, 0, 1), sd.narrow(1, 1, 1)], 0);
                let (dd_half, dd, residual) = self.vo_branch(both);
                let dd_left = dd.narrow(0, 0, b);
                let per_side = |t: Tensor<4>| {
                    Tensor::cat(vec![t.clone().narrow(0, 0, b), t.narrow(0, b, b)], 1)
                };
                (
                    Tensor::cat(vec![left, dd_left], 1),
                    Some(per_side(residual)),
                    Some(per_side(dd_half)),
                )
            }
            (Variant::VopydNet, None) => panic!("VOPyD-Net needs a sparse input"),
            (Variant::PydNet, _) => (left, None, None),
        };
        let decoded = self.estimator(input);
        let levels: Vec<Tensor<4>> = decoded[..3]
            .iter()
            .map(|e| disparity_of(e.clone().narrow(1, 0, 2)))
            .collect();
        let mut full = upsample2(levels[0].clone());
        if let Some(r) = residual {
            full = full + r;
        }
        debug_assert_eq!(full.dims(), [b, 2, h, w]);
        TrainOutputs {
            full,
            levels,
            densified,
        }
    }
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
    let stacked: Tensor<5> = Tensor::stack(vec![even, odd], dim + 1);
    let dims = stacked.dims();
    let mut out = [0usize; 4];
    out[..dim].copy_from_slice(&dims[..dim]);
    out[dim] = 2 * len;
    out[dim + 1..].copy_from_slice(&dims[dim + 2..]);
    stacked.reshape(out)
}
