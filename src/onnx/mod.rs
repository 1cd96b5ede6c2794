//! Export of the network to ONNX, so that users can run the same weights in
//! onnxruntime, view them in Netron or build a TensorRT engine with trtexec.
//!
//! A tool, not part of the service: nothing in the inference path reads it.
//! The graph follows docs/model.md exactly (the "ONNX export" section there
//! names the inputs and outputs); `tests/onnx.rs` runs it in onnxruntime
//! against the CPU backend.

mod graph;
pub mod proto;

pub use graph::{flip_blend_weights, lowering};

use crate::model::{Shape, Weights};
use prost::Message;
use proto::{
    Dimension, DimensionValue, GraphProto, ModelProto, OperatorSetIdProto, StringStringEntryProto,
    TensorShapeProto, TensorTypeProto, TypeProto, ValueInfoProto, DATA_TYPE_FLOAT,
};
use std::path::Path;

/// The opset written by default (ONNX 1.12, IR version 8).
pub const DEFAULT_OPSET: i64 = 17;
/// The oldest opset the graph can be written for: every operator it uses
/// has had its current form since opset 13, which TensorRT 8.2 (JetPack 4.6,
/// the last release for the TX2) parses.
pub const MIN_OPSET: i64 = 13;
/// The newest opset the graph is written for (Resize changed in 18).
pub const MAX_OPSET: i64 = 17;
/// Graph input: the RGB image `[N, 3, H, W]` in [0, 1], resized to the network size.
pub const INPUT_IMAGE: &str = "image";
/// Graph input of VOPyD-Net: sparse disparity `[N, 1, H/2, W/2]`, 0 where there is no point.
pub const INPUT_SPARSE: &str = "sparse";
/// Graph output: disparity `[N, 1, H, W]`, a fraction of the image width.
pub const OUTPUT_DISPARITY: &str = "disparity";
/// Name of the symbolic batch dimension with [`ExportOptions::dynamic_batch`].
pub const BATCH_SYMBOL: &str = "N";

/// What to put in the exported graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExportOptions {
    /// Include the flip post-processing: the graph runs the input and its
    /// mirror as one batch and blends them, so its output is `vopyd --pp`'s.
    pub post_process: bool,
    /// Operator set version, [`MIN_OPSET`]..=[`MAX_OPSET`].
    pub opset: i64,
    /// Declare the batch dimension as the symbol `N` instead of 1.
    pub dynamic_batch: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            post_process: false,
            opset: DEFAULT_OPSET,
            dynamic_batch: false,
        }
    }
}

/// Why a model could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// An opset the graph is not written for.
    #[error("ONNX opset {0} is not supported: choose {MIN_OPSET} to {MAX_OPSET} (17 is the default; 13 for TensorRT 8.2 on JetPack 4.6)")]
    UnsupportedOpset(i64),
    /// The output file could not be written.
    #[error("cannot write the ONNX model to {path}: {error} (check that the folder exists and is writable)")]
    Write {
        /// Destination.
        path: String,
        /// Underlying error, in the message already (so not a `source`,
        /// which anyhow would print a second time).
        error: std::io::Error,
    },
}

/// IR version of the ONNX release that introduced `opset`.
fn ir_version(opset: i64) -> i64 {
    // ONNX 1.8: opset 13, IR 7; 1.12: opset 17, IR 8 (onnx/helper.py VERSION_TABLE).
    if opset >= 17 {
        8
    } else {
        7
    }
}

fn tensor_value(name: &str, dims: &[Option<usize>], doc: &str) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| Dimension {
            value: Some(match d {
                Some(n) => DimensionValue::DimValue(*n as i64),
                None => DimensionValue::DimParam(BATCH_SYMBOL.into()),
            }),
        })
        .collect();
    ValueInfoProto {
        name: Some(name.into()),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: Some(DATA_TYPE_FLOAT),
                shape: Some(TensorShapeProto { dim }),
            }),
        }),
        doc_string: Some(doc.into()),
    }
}

/// The network with `weights` at `shape` as an ONNX model.
pub fn export(
    weights: &Weights,
    shape: Shape,
    options: &ExportOptions,
) -> Result<ModelProto, OnnxError> {
    if !(MIN_OPSET..=MAX_OPSET).contains(&options.opset) {
        return Err(OnnxError::UnsupportedOpset(options.opset));
    }
    let variant = weights.variant();
    let (h, w) = (shape.height(), shape.width());
    let n = (!options.dynamic_batch).then_some(1);
    let mut inputs = vec![tensor_value(
        INPUT_IMAGE,
        &[n, Some(3), Some(h), Some(w)],
        "RGB in [0, 1], NCHW, resized to the network size (docs/model.md, Preprocessing)",
    )];
    if variant.uses_points() {
        let (hs, ws) = shape.sparse(variant);
        inputs.push(tensor_value(
            INPUT_SPARSE,
            &[n, Some(1), Some(hs), Some(ws)],
            if variant.sparse_level() == 0 {
                "sparse disparity from the VO points at the network's resolution, a fraction of the width; 0 = no point"
            } else {
                "sparse disparity from the VO points at half resolution, a fraction of the width; 0 = no point"
            },
        ));
    }
    let mut b = graph::Builder::default();
    let image = b.input(INPUT_IMAGE);
    let sparse = variant.uses_points().then(|| b.input(INPUT_SPARSE));
    if options.post_process {
        graph::post_processed(
            &mut b,
            weights,
            shape,
            &image,
            sparse.as_deref(),
            OUTPUT_DISPARITY,
        );
    } else {
        graph::network(
            &mut b,
            weights,
            shape,
            &image,
            sparse.as_deref(),
            OUTPUT_DISPARITY,
        );
    }
    let output = tensor_value(
        OUTPUT_DISPARITY,
        &[n, Some(1), Some(h), Some(w)],
        "disparity as a fraction of the image width; depth = baseline_m * fx / (W_cam * disparity)",
    );
    let pp = if options.post_process {
        " with flip post-processing"
    } else {
        ""
    };
    let metadata = [
        ("variant", variant.name().to_string()),
        ("size", shape.to_string()),
        ("post_process", options.post_process.to_string()),
        ("baseline_m", weights.baseline_m().to_string()),
    ];
    Ok(ModelProto {
        ir_version: Some(ir_version(options.opset)),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(options.opset),
        }],
        producer_name: Some("vopyd".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        doc_string: Some(format!(
            "{} at {shape}{pp}, exported by vopyd export-onnx (docs/model.md)",
            variant.title()
        )),
        graph: Some(GraphProto {
            node: b.nodes,
            name: Some(variant.name().into()),
            initializer: b.initializers,
            doc_string: None,
            input: inputs,
            output: vec![output],
        }),
        metadata_props: metadata
            .into_iter()
            .map(|(k, v)| StringStringEntryProto {
                key: Some(k.into()),
                value: Some(v),
            })
            .collect(),
    })
}

/// The model in the protobuf wire format of a `.onnx` file.
pub fn encode(model: &ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}

/// Writes the model to `path`.
pub fn write(model: &ModelProto, path: &Path) -> Result<(), OnnxError> {
    std::fs::write(path, encode(model)).map_err(|error| OnnxError::Write {
        path: path.display().to_string(),
        error,
    })
}

#[cfg(test)]
mod tests;
