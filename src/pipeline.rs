//! One frame through the whole flow: rasterise the VO points, run an engine,
//! and report what was used. The CLI, the benchmarks and the service all go
//! through here, so they cannot drift apart.

use crate::engine::{DepthParams, Engine, EngineError, InferRequest, MapRequest, Prediction};
use crate::model::{Shape, Variant};
use crate::prep::{self, FrameView, Intrinsics, PointsFrame, RasterStats};
use glam::Vec3;

/// Per-frame settings that do not change between frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameOptions {
    /// Stereo baseline the network's disparities are relative to, metres.
    pub baseline_m: f32,
    /// Depth cap, metres.
    pub max_depth_m: f32,
    /// Flip post-processing.
    pub post_process: bool,
}

/// Reusable buffers and the last frame's point statistics.
#[derive(Debug, Default)]
pub struct FrameRunner {
    sparse: Vec<f32>,
    /// The last prediction.
    pub prediction: Prediction,
    /// What happened to the last frame's points.
    pub points: RasterStats,
}

impl FrameRunner {
    /// An empty runner; buffers grow on the first frame and are reused after.
    pub fn new() -> FrameRunner {
        FrameRunner::default()
    }

    /// The sparse disparity grid of the last frame (H/2 × W/2).
    pub fn sparse(&self) -> &[f32] {
        &self.sparse
    }

    /// Runs one frame. Points are ignored (and not counted) for PyD-Net.
    pub fn run(
        &mut self,
        engine: &mut dyn Engine,
        frame: &FrameView<'_>,
        points: &[Vec3],
        points_frame: PointsFrame,
        k: &Intrinsics,
        options: &FrameOptions,
    ) -> Result<&Prediction, EngineError> {
        let depth = self.prepare(engine, frame, points, points_frame, k, options)?;
        let request = InferRequest {
            sparse: &self.sparse,
            post_process: options.post_process,
            depth,
        };
        engine.infer(frame, &request, &mut self.prediction)?;
        Ok(&self.prediction)
    }

    /// [`run`](Self::run), writing only the map that `map` asks for into
    /// `dst` (for example a loaned shared-memory sample) through
    /// [`Engine::infer_map`]; `prediction` is then scratch and not meaningful.
    #[allow(clippy::too_many_arguments)]
    pub fn run_map(
        &mut self,
        engine: &mut dyn Engine,
        frame: &FrameView<'_>,
        points: &[Vec3],
        points_frame: PointsFrame,
        k: &Intrinsics,
        options: &FrameOptions,
        map: &MapRequest,
        dst: &mut [f32],
    ) -> Result<(), EngineError> {
        let depth = self.prepare(engine, frame, points, points_frame, k, options)?;
        let request = InferRequest {
            sparse: &self.sparse,
            post_process: options.post_process,
            depth,
        };
        engine.infer_map(frame, &request, map, dst, &mut self.prediction)
    }

    /// Validates the intrinsics and rasterises `points` into the sparse grid
    /// of `variant` at `shape` (empty for a variant without points), as every
    /// frame is before its network runs; [`sparse`](Self::sparse) then holds
    /// the grid. Also for callers that run a network themselves, such as
    /// `vopyd eval --map`.
    #[allow(clippy::too_many_arguments)]
    pub fn rasterise(
        &mut self,
        shape: Shape,
        variant: Variant,
        frame: &FrameView<'_>,
        points: &[Vec3],
        points_frame: PointsFrame,
        k: &Intrinsics,
        baseline_m: f32,
    ) -> Result<(), EngineError> {
        k.validate().map_err(EngineError::InvalidInput)?;
        let (gh, gw) = shape.sparse(variant);
        let cam_points: &[Vec3] = if variant.uses_points() { points } else { &[] };
        self.points = prep::rasterize(
            cam_points,
            points_frame,
            k,
            frame.width(),
            frame.height(),
            gh,
            gw,
            baseline_m,
            &mut self.sparse,
        );
        Ok(())
    }

    /// Validates the intrinsics and rasterises the points; returns the depth conversion.
    fn prepare(
        &mut self,
        engine: &dyn Engine,
        frame: &FrameView<'_>,
        points: &[Vec3],
        points_frame: PointsFrame,
        k: &Intrinsics,
        options: &FrameOptions,
    ) -> Result<DepthParams, EngineError> {
        let (shape, variant) = engine.model();
        self.rasterise(
            shape,
            variant,
            frame,
            points,
            points_frame,
            k,
            options.baseline_m,
        )?;
        Ok(DepthParams {
            scale: depth_scale(options.baseline_m, k.fx, frame.width()),
            max_depth_m: options.max_depth_m,
        })
    }
}

/// `B · fx / W_cam`: the numerator that turns a disparity (fraction of width) into metres.
pub fn depth_scale(baseline_m: f32, fx: f32, cam_width: usize) -> f32 {
    baseline_m * fx / cam_width as f32
}
