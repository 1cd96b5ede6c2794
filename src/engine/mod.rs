//! The interface every backend implements: a frame and its sparse disparity
//! in, disparity and depth at network resolution out.
//!
//! The boundary sits at the raw frame rather than at a tensor so that a GPU
//! backend can convert and resize the frame on the device.

mod backend;

pub use backend::{check_precision, Backend, EngineBackend, Precision};

use crate::model::graph::TensorShape;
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

/// The time one layer (a GPU dispatch, a CPU step) took in the last frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerTime {
    /// The dispatch or step: the layer's name in the graph.
    pub name: String,
    /// Milliseconds: GPU timestamps on the GPU, wall clock on the CPU (both
    /// passes summed with PP there, since the CPU runs them one after the other).
    pub ms: f64,
    /// The GPU kernel the dispatch ran (kernels/<kernel>.comp); `None` for CPU steps.
    pub kernel: Option<&'static str>,
}

/// Which of the two output maps a caller wants.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapKind {
    /// Disparity, a fraction of the width.
    Disparity,
    /// Depth in metres.
    Depth,
}

/// The map a caller wants out of a frame: which one, on which grid, and
/// how a pixel without a usable value is written. The network's grid with
/// `rep118` off is exactly the engine's own map; anything else is the
/// documented per-pixel rule and nearest resampling of
/// [`crate::post::finish_map`], which a GPU engine runs on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapRequest {
    /// Disparity or depth.
    pub kind: MapKind,
    /// REP 118 ([`crate::post::depth_or_invalid`]): NaN where the disparity
    /// is no estimate, and for depth +Inf beyond the cap, instead of the
    /// clamped depth.
    pub rep118: bool,
    /// Rows and columns of the map: the network's, or a camera's, resampled
    /// by [`crate::post::nearest_source`].
    pub grid: (usize, usize),
}

impl MapRequest {
    /// `kind` exactly as the engine computes it, on the network's grid.
    pub fn network(kind: MapKind, shape: Shape) -> MapRequest {
        MapRequest {
            kind,
            rep118: false,
            grid: (shape.height(), shape.width()),
        }
    }

    /// Whether this is the engine's own map, with no pass after it.
    pub fn is_plain(&self, shape: Shape) -> bool {
        !self.rep118 && self.grid == (shape.height(), shape.width())
    }

    /// Values of the map.
    pub fn len(&self) -> usize {
        self.grid.0 * self.grid.1
    }

    /// Whether the grid is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The error for a request that no engine can answer: an empty grid, or
    /// an output buffer of the wrong length.
    pub fn check(&self, dst_len: usize) -> Result<(), EngineError> {
        if self.is_empty() {
            return Err(EngineError::InvalidInput(format!(
                "the map's grid {}x{} is empty",
                self.grid.0, self.grid.1
            )));
        }
        check_map_len(dst_len, self.len())
    }
}

impl Prediction {
    /// One of the two maps.
    pub fn map(&self, kind: MapKind) -> &[f32] {
        match kind {
            MapKind::Disparity => &self.disparity,
            MapKind::Depth => &self.depth,
        }
    }
}

/// The error for an output buffer of `got` values where the map has `want`.
pub fn check_map_len(got: usize, want: usize) -> Result<(), EngineError> {
    if got == want {
        Ok(())
    } else {
        Err(EngineError::InvalidInput(format!(
            "the output buffer holds {got} values, the map has {want}"
        )))
    }
}

/// The error for a sparse disparity of `got` values where the network's
/// sparse input is `want` (one channel; H/2 × W/2 for VOPyD-Net).
pub fn check_sparse_len(got: usize, want: TensorShape) -> Result<(), EngineError> {
    if got == want.len() {
        Ok(())
    } else {
        Err(EngineError::InvalidInput(format!(
            "sparse disparity has {got} values, the network needs {}x{} = {}",
            want.height,
            want.width,
            want.len()
        )))
    }
}

/// What an engine runs on, for logs and benchmark reports.
#[derive(Clone, Debug, PartialEq)]
pub struct EngineInfo {
    /// What runs it.
    pub backend: EngineBackend,
    /// Human-readable device name.
    pub device: String,
    /// `Fp32` or `Fp16` as the engine computes, never `Auto`.
    pub precision: Precision,
    /// Network variant.
    pub variant: Variant,
    /// Fixed network shape.
    pub shape: Shape,
    /// Every frame's depth edges are refined (`--refine-edges`).
    pub refine_edges: bool,
}

/// Why an engine could not produce a prediction.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The frame or request does not fit the engine (sizes, formats).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// The request asks for something this engine cannot do (fp16 on the CPU).
    #[error("{0}")]
    Unsupported(String),
    /// The backend itself failed: for the GPU engine a `gpu::GpuError` (no
    /// device, lost, out of memory, ...), boxed so that this interface
    /// depends on no engine. A caller that must tell a lost device from a
    /// missing driver asks [`EngineError::backend`] for the backend's type.
    #[error(transparent)]
    Backend(Box<dyn std::error::Error + Send + Sync + 'static>),
}

impl EngineError {
    /// The backend's own error, if this is one of type `E`.
    pub fn backend<E: std::error::Error + 'static>(&self) -> Option<&E> {
        match self {
            EngineError::Backend(e) => e.downcast_ref(),
            _ => None,
        }
    }
}

/// A backend that runs the network on frames.
pub trait Engine {
    /// Describes the backend, device and precision.
    fn info(&self) -> EngineInfo;

    /// The fixed network shape and variant, asked for every frame: engines
    /// override this so that no description strings are built per frame.
    fn model(&self) -> (Shape, Variant) {
        let info = self.info();
        (info.shape, info.variant)
    }

    /// Runs one frame, writing into `out` (its buffers are reused between frames).
    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError>;

    /// Runs one frame and writes the map that `map` asks for into `dst`
    /// (`map.grid` values), for example a loaned shared-memory sample. `dst`
    /// is initialised memory (the service lends it zero-filled), so an
    /// engine that leaves elements unwritten publishes stale values, never
    /// undefined memory. This default runs [`infer`](Self::infer) into
    /// `scratch` and then [`crate::post::finish_map`] (so `scratch` is not a
    /// prediction afterwards), allocating nothing; engines whose output
    /// sits in mapped device memory override it to copy from there straight
    /// into `dst`, and the GPU engine runs the whole pass on the device.
    fn infer_map(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        map: &MapRequest,
        dst: &mut [f32],
        scratch: &mut Prediction,
    ) -> Result<(), EngineError> {
        map.check(dst.len())?;
        self.infer(frame, request, scratch)?;
        let (shape, _) = self.model();
        let net = (shape.height(), shape.width());
        crate::post::finish_map(scratch, net, map, &request.depth, dst);
        Ok(())
    }

    /// The time of every layer of the last frame; empty unless the engine
    /// was built to profile (`engines::EngineSpec::profile`).
    fn layer_times(&self) -> &[LayerTime] {
        &[]
    }
}
