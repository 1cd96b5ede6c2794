//! The interface every backend implements: a frame and its sparse disparity
//! in, disparity and depth at network resolution out.
//!
//! The boundary sits at the raw frame rather than at a tensor so that a GPU
//! backend can convert and resize the frame on the device.

use crate::model::{Shape, Variant};
use crate::prep::FrameView;

/// Converts disparity to metric depth: `depth = scale / disparity`, capped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthParams {
    /// `B · fx / W_cam`: baseline in metres times the focal length over the camera width.
    pub scale: f32,
    /// Depth written where the disparity is tiny or not positive, and the cap for all others.
    pub max_depth_m: f32,
}

/// Per-frame inputs besides the frame itself.
#[derive(Clone, Copy, Debug)]
pub struct InferRequest<'a> {
    /// Sparse disparity at H/2 × W/2 (see [`crate::prep::rasterize`]); unused by PyD-Net.
    pub sparse: &'a [f32],
    /// Run the flip post-processing (two passes).
    pub post_process: bool,
    /// How to turn disparity into depth.
    pub depth: DepthParams,
}

/// Disparity and depth at network resolution, row-major H×W.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Prediction {
    /// Disparity as a fraction of the image width.
    pub disparity: Vec<f32>,
    /// Depth in metres.
    pub depth: Vec<f32>,
}

/// What an engine runs on, for logs and benchmark reports.
#[derive(Clone, Debug, PartialEq)]
pub struct EngineInfo {
    /// `cpu` or `gpu`.
    pub backend: String,
    /// Human-readable device name.
    pub device: String,
    /// `fp32` or `fp16`.
    pub precision: String,
    /// Network variant.
    pub variant: Variant,
    /// Fixed network shape.
    pub shape: Shape,
}

/// Why an engine could not produce a prediction.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The frame or request does not fit the engine (sizes, formats).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// The device failed (lost, out of memory, ...).
    #[error("device error: {0}")]
    Device(String),
}

/// A backend that runs the network on frames.
pub trait Engine {
    /// Describes the backend, device and precision.
    fn info(&self) -> EngineInfo;

    /// Runs one frame, writing into `out` (its buffers are reused between frames).
    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError>;
}
