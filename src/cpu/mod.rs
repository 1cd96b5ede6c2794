//! The f32 CPU reference backend: the whole network on one or two images.
//!
//! Every other backend is checked against [`CpuNet::forward`]. It favours
//! clarity of the data flow over cleverness, but it is not slow: the
//! convolutions go through im2col and a multithreaded GEMM.

pub mod ops;

use crate::engine::{Engine, EngineError, EngineInfo, InferRequest, Prediction};
use crate::model::spec::{
    self, Variant, DECODER_CHANNELS, DISPARITY_SCALE, ENCODER_CHANNELS, UP_CHANNELS,
};
use crate::model::{Shape, Weights};
use crate::post;
use crate::prep::{self, FrameView};
use ops::{Activation, Conv};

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
}

impl CpuNet {
    /// Binds validated weights to a shape.
    pub fn new(weights: Weights, shape: Shape) -> CpuNet {
        CpuNet { weights, shape }
    }

    /// The weights.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// The fixed shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    fn conv(&self, prefix: &str, stride: usize) -> Conv<'_> {
        let p = self.weights.layer(prefix);
        Conv {
            weight: p.weight,
            bias: Some(p.bias),
            in_channels: p.shape[1],
            out_channels: p.shape[0],
            kernel: p.shape[2],
            stride,
            pad: p.shape[2] / 2,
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
    /// weight and bias, which is how [`crate::model::calibrate`] works in one pass.
    pub fn forward_traced(
        &self,
        image: &[f32],
        sparse: Option<&[f32]>,
        trace: &mut dyn FnMut(&str, &mut [f32]),
    ) -> ForwardOutputs {
        let (h, w) = (self.shape.height(), self.shape.width());
        assert_eq!(image.len(), 3 * h * w, "image must be 3×{h}×{w}");
        let variant = self.weights.variant();

        let (input, densified) = match variant {
            Variant::PydNet => (image.to_vec(), None),
            Variant::VopydNet => {
                let (hh, wh) = (h / 2, w / 2);
                let zeros;
                let sd = match sparse {
                    Some(sd) => {
                        assert_eq!(sd.len(), hh * wh, "sparse disparity must be {hh}×{wh}");
                        sd
                    }
                    None => {
                        zeros = vec![0.0; hh * wh];
                        &zeros
                    }
                };
                let dd = ops::upsample2x(&self.sparse_autoencoder_traced(sd, trace), 1, hh, wh);
                let mut input = Vec::with_capacity(4 * h * w);
                input.extend_from_slice(image);
                input.extend_from_slice(&dd);
                (input, Some(dd))
            }
        };

        // Encoder level k writes f_k into the front channels of the decoder's
        // input u_k, so the concatenation with up_(k+1) costs no copy.
        let mut level_inputs: Vec<Vec<f32>> = Vec::with_capacity(6);
        for k in 1..=6 {
            let (hk, wk) = self.shape.level(k);
            let c = ENCODER_CHANNELS[k - 1];
            let (hp, wp) = self.shape.level(k - 1);
            let previous: &[f32] = if k == 1 {
                &input
            } else {
                &level_inputs[k - 2][..ENCODER_CHANNELS[k - 2] * hp * wp]
            };
            let mut a = vec![0.0; c * hk * wk];
            let name = format!("encoder.{k}.a");
            ops::conv2d(
                previous,
                hp,
                wp,
                &self.conv(&name, 2),
                Activation::LeakyRelu,
                &mut a,
            );
            trace(&name, &mut a);
            let mut u = vec![0.0; spec::decoder_input_channels(k) * hk * wk];
            ops::conv2d(
                &a,
                hk,
                wk,
                &self.conv(&format!("encoder.{k}.b"), 1),
                Activation::LeakyRelu,
                &mut u[..c * hk * wk],
            );
            trace(&format!("encoder.{k}.b"), &mut u[..c * hk * wk]);
            level_inputs.push(u);
        }

        let mut estimators = vec![Vec::new(); 6];
        for k in (1..=6).rev() {
            let (hk, wk) = self.shape.level(k);
            let mut x = std::mem::take(&mut level_inputs[k - 1]);
            for (i, &cout) in DECODER_CHANNELS.iter().enumerate() {
                let act = if i + 1 == DECODER_CHANNELS.len() {
                    Activation::Linear
                } else {
                    Activation::LeakyRelu
                };
                let mut y = vec![0.0; cout * hk * wk];
                let name = format!("decoder.{k}.conv.{i}");
                ops::conv2d(&x, hk, wk, &self.conv(&name, 1), act, &mut y);
                trace(&name, &mut y);
                x = y;
            }
            if k >= 2 {
                let up = self.weights.layer(&format!("decoder.{k}.up"));
                let below = &mut level_inputs[k - 2];
                let offset = ENCODER_CHANNELS[k - 2] * 4 * hk * wk;
                ops::conv_transpose2x2(
                    &x,
                    hk,
                    wk,
                    up.weight,
                    up.bias,
                    UP_CHANNELS,
                    UP_CHANNELS,
                    Activation::LeakyRelu,
                    &mut below[offset..],
                );
                trace(&format!("decoder.{k}.up"), &mut below[offset..]);
            }
            estimators[k - 1] = x;
        }

        let (h1, w1) = self.shape.level(1);
        let d_half: Vec<f32> = estimators[0][..h1 * w1]
            .iter()
            .map(|&v| DISPARITY_SCALE * ops::sigmoid(v))
            .collect();
        let pydnet_disparity = ops::upsample2x(&d_half, 1, h1, w1);

        let (disparity, skip_correction) = match &densified {
            Some(dd) => {
                let correction = self.skip_module_traced(dd, trace);
                let d = pydnet_disparity
                    .iter()
                    .zip(&correction)
                    .map(|(a, b)| a + b)
                    .collect();
                (d, Some(correction))
            }
            None => (pydnet_disparity.clone(), None),
        };
        ForwardOutputs {
            disparity,
            pydnet_disparity,
            densified,
            skip_correction,
            estimators,
        }
    }

    /// The sparsity-invariant autoencoder at H/2 × W/2: returns DD_half.
    pub fn sparse_autoencoder(&self, sparse: &[f32]) -> Vec<f32> {
        self.sparse_autoencoder_traced(sparse, &mut |_, _| {})
    }

    fn sparse_autoencoder_traced(
        &self,
        sparse: &[f32],
        trace: &mut dyn FnMut(&str, &mut [f32]),
    ) -> Vec<f32> {
        let (h, w) = self.shape.level(1);
        let mut x = sparse.to_vec();
        let mut mask: Vec<f32> = sparse
            .iter()
            .map(|&v| if v > 0.0 { 1.0 } else { 0.0 })
            .collect();
        let mut cin = 1;
        for (i, (&kernel, &cout)) in spec::SPARSE_KERNELS
            .iter()
            .zip(&spec::SPARSE_CHANNELS)
            .enumerate()
        {
            let name = format!("sparse.{i}");
            let p = self.weights.layer(&name);
            let act = if i < 4 {
                Activation::Relu
            } else {
                Activation::Linear
            };
            let (mut y, next) =
                ops::sparse_conv(&x, &mask, h, w, p.weight, p.bias, cin, cout, kernel, act);
            trace(&name, &mut y);
            x = y;
            mask = next;
            cin = cout;
        }
        x
    }

    /// The residual skip module on DD at H × W: returns DD'.
    pub fn skip_module(&self, dd: &[f32]) -> Vec<f32> {
        self.skip_module_traced(dd, &mut |_, _| {})
    }

    fn skip_module_traced(&self, dd: &[f32], trace: &mut dyn FnMut(&str, &mut [f32])) -> Vec<f32> {
        let (h, w) = (self.shape.height(), self.shape.width());
        let reduce = self.weights.layer("skip.reduce");
        let mut reduced = vec![0.0f32; reduce.bias.len() * h * w];
        for (c, plane) in reduced.chunks_exact_mut(h * w).enumerate() {
            let (wr, br) = (reduce.weight[c], reduce.bias[c]);
            for (r, &x) in plane.iter_mut().zip(dd) {
                *r = (wr * x + br).max(0.0);
            }
        }
        let conv = self.conv("skip.conv", 1);
        let mut mixed = vec![0.0; conv.out_channels * h * w];
        trace("skip.reduce", &mut reduced);
        ops::conv2d(&reduced, h, w, &conv, Activation::Relu, &mut mixed);
        trace("skip.conv", &mut mixed);
        let shortcut = self.weights.layer("skip.shortcut");
        let project = self.weights.layer("skip.out");
        let mut out = ops::skip_tail(
            &mixed,
            dd,
            &self.conv("skip.expand", 1),
            (shortcut.weight, shortcut.bias),
            (project.weight, project.bias),
        );
        trace("skip.out", &mut out);
        out
    }

    /// Disparity with optional flip post-processing: runs `[x, flip(x)]` and blends.
    pub fn disparity(&self, image: &[f32], sparse: Option<&[f32]>, post_process: bool) -> Vec<f32> {
        let d0 = self.forward(image, sparse).disparity;
        if !post_process {
            return d0;
        }
        let w = self.shape.width();
        let flipped_image = ops::flip_horizontal(image, w);
        let flipped_sparse = sparse.map(|sd| ops::flip_horizontal(sd, w / 2));
        let d1 = self
            .forward(&flipped_image, flipped_sparse.as_deref())
            .disparity;
        post::flip_average(&d0, &d1, w)
    }
}

/// The CPU backend behind the [`Engine`] interface.
pub struct CpuEngine {
    net: CpuNet,
    /// Read once: `info()` is asked for every frame.
    device: String,
}

impl CpuEngine {
    /// Builds the engine for weights at a shape.
    pub fn new(weights: Weights, shape: Shape) -> CpuEngine {
        CpuEngine {
            net: CpuNet::new(weights, shape),
            device: format!("{} ({} threads)", cpu_name(), rayon::current_num_threads()),
        }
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
            backend: "cpu".into(),
            device: self.device.clone(),
            precision: "fp32".into(),
            variant: self.net.weights.variant(),
            shape: self.net.shape,
        }
    }

    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError> {
        let image = prep::frame_to_tensor(frame, self.net.shape);
        let sparse = self
            .net
            .weights
            .variant()
            .uses_points()
            .then_some(request.sparse);
        let disparity = self.net.disparity(&image, sparse, request.post_process);
        post::fill_prediction(disparity, &request.depth, out);
        Ok(())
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
