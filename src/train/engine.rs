//! The burn model behind the [`Engine`] interface, on burn's CPU backend
//! without autodiff: a run's checkpoint evaluated exactly as it was trained,
//! ablations included (`vopyd eval --run RUN/`). The engines proper run only
//! the full network of the weights contract; an ablation without the
//! autoencoder has no such form.

use super::net::{tensor4, values, Ablation, TrainNet};
use crate::cpu::ops::flip_horizontal;
use crate::engine::{
    check_sparse_len, Engine, EngineBackend, EngineError, EngineInfo, InferRequest, Precision,
    Prediction,
};
use crate::model::graph::{Graph, Input, TensorShape};
use crate::model::{Shape, Variant, Weights};
use crate::prep::{self, FrameView};
use burn::prelude::*;

/// A [`TrainNet`] at a fixed shape.
pub struct BurnEngine {
    net: TrainNet,
    /// The sparse input's shape (VO variants), read off the graph once.
    sparse: Option<TensorShape>,
    ablation: Ablation,
    variant: Variant,
    shape: Shape,
    device: Device,
}

impl BurnEngine {
    /// The network of `weights` with `ablation`, at `shape`.
    pub fn new(weights: &Weights, ablation: Ablation, shape: Shape) -> BurnEngine {
        let device = Device::flex();
        let graph = Graph::new(weights.variant(), shape);
        BurnEngine {
            net: TrainNet::from_weights(weights, &device),
            sparse: graph.input(Input::Sparse).map(|id| graph.node(id).shape),
            ablation,
            variant: weights.variant(),
            shape,
            device,
        }
    }

    fn forward(&self, image: Vec<f32>, sparse: Option<Vec<f32>>) -> Vec<f32> {
        let (h, w) = (self.shape.height(), self.shape.width());
        let (h2, w2) = self.shape.sparse(self.variant);
        let image = tensor4(image, [1, 3, h, w], &self.device);
        let sparse = sparse.map(|s| tensor4(s, [1, 1, h2, w2], &self.device));
        values(self.net.forward_ablated(image, sparse, self.ablation))
    }
}

impl Engine for BurnEngine {
    fn info(&self) -> EngineInfo {
        EngineInfo {
            backend: EngineBackend::Burn,
            device: format!("burn flex CPU ({})", self.ablation.describe()),
            precision: Precision::Fp32,
            variant: self.variant,
            shape: self.shape,
            refine_edges: false,
        }
    }

    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError> {
        let sparse = match self.sparse {
            Some(want) => {
                check_sparse_len(request.sparse.len(), want)?;
                Some(request.sparse)
            }
            None => None,
        };
        let w = self.shape.width();
        let image = prep::frame_to_tensor(frame, self.shape);
        let mut disparity = self.forward(image.clone(), sparse.map(<[f32]>::to_vec));
        if request.post_process {
            let flipped = self.forward(
                flip_horizontal(&image, w),
                sparse.map(|s| flip_horizontal(s, self.shape.sparse(self.variant).1)),
            );
            disparity = crate::post::flip_average(&disparity, &flipped, w);
        }
        crate::post::fill_prediction(disparity, &request.depth, out);
        Ok(())
    }
}
