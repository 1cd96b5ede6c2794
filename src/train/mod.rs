//! Self-supervised training of VOPyD-Net and PyD-Net from stereo pairs and VO
//! points (Andraghetti et al. 2019), with burn on its pure-Rust CPU backend.
//!
//! Behind the `train` cargo feature: the deployed service carries none of it.
//! The training model is burn's own definition of `docs/model.md`
//! ([`net::TrainNet`]); it exports to the same safetensors contract the
//! engines load, and the tests check that the CPU engine given the export
//! computes what burn computes.

pub mod data;
pub mod engine;
pub mod loss;
pub mod net;
pub mod trainer;
pub mod vo_scale;

pub use data::{PointsSource, TrainDataError, TrainSet};
pub use engine::BurnEngine;
pub use loss::{GtPenalty, GtScales, LossOptions, LossTerms, LossWeights, Supervision};
pub use net::{Ablation, NetPart, TrainNet};
pub use trainer::{
    learning_rate, StepReport, TrainConfig, TrainDevice, TrainError, TrainState, Trainer,
};

use crate::model::{Shape, Variant, Weights};

/// Disparity (fraction of the width) the estimator's heads start at: about
/// 16 m on a KITTI-like rig, a plausible median for a driving scene.
pub const INITIAL_DISPARITY: f32 = 0.02;

/// The default starting point of a run: the seeded weights calibrated to unit
/// activations (LSUV, Mishkin & Matas 2016), with the output heads scaled down
/// (×0.1) and their disparity channels biased to [`INITIAL_DISPARITY`], and the
/// VO branch started afresh for the training scale
/// ([`vo_scale::reinit_vo_branch`]): the autoencoder as a local average of the
/// points, and the skip module's last layer zeroed, so the VO residual starts
/// at 0 and grows as it helps (zero-init residual branch, Goyal et al. 2017).
///
/// The bias matters for short runs: 0.3·sigmoid(0) = 0.15 of the width is
/// far too near for most of a street, and Adam moves a bias by about the
/// learning rate per step, so from there a 1e-4 run needs thousands of steps
/// just to reach plausible depths.
pub fn initial_weights(variant: Variant, shape: Shape) -> Weights {
    let mut weights = crate::sample::seeded_weights(variant, shape);
    let graph = crate::model::graph::Graph::new(variant, shape);
    // The disparity heads: PyD-Net's decoder.k.conv.3, Monodepth's decoder.dispk.
    let heads = graph.outputs().estimators.iter().filter_map(|&e| {
        let param = graph.node(e).op.param()?;
        Some(graph.param(param).prefix.clone())
    });
    let logit = (INITIAL_DISPARITY / crate::model::spec::DISPARITY_SCALE).ln()
        - (1.0 - INITIAL_DISPARITY / crate::model::spec::DISPARITY_SCALE).ln();
    for prefix in heads {
        for suffix in ["weight", "bias"] {
            if let Some(t) = weights.tensor_mut(&format!("{prefix}.{suffix}")) {
                t.data.iter_mut().for_each(|v| *v *= 0.1);
            }
        }
        if let Some(t) = weights.tensor_mut(&format!("{prefix}.bias")) {
            t.data[0] = logit;
            t.data[1] = logit;
        }
    }
    vo_scale::reinit_vo_branch(&mut weights, crate::sample::SEED);
    weights
}
