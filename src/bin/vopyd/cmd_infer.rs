//! `vopyd infer`: one frame from files to disparity, depth and a picture.

use crate::common::{self, EngineArgs, ImageFile};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use vopyd::engine::Engine;
use vopyd::pipeline::{FrameOptions, FrameRunner};
use vopyd::prep::{Intrinsics, PointsFrame};
use vopyd::viz;

/// Flags of `vopyd infer`.
#[derive(clap::Args)]
pub struct Args {
    /// Weights file (safetensors, see docs/model.md).
    #[arg(long)]
    pub weights: PathBuf,
    /// Camera frame (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// VO points, one `x y z` per line (camera frame unless --pose is given).
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// Camera intrinsics in the frame's pixels: FX,FY,CX,CY.
    #[arg(long, value_parser = common::parse_intrinsics, allow_hyphen_values = true)]
    pub intrinsics: Intrinsics,
    /// World-to-camera pose (4x4 or 3x4 row-major) when the points are in world coordinates.
    #[arg(long)]
    pub pose: Option<PathBuf>,
    /// Flip post-processing (two passes, better borders).
    #[arg(long)]
    pub pp: bool,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Depth cap in metres.
    #[arg(long, default_value_t = 80.0)]
    pub max_depth: f32,
    /// Stereo baseline in metres (default: the weights' `baseline_m`).
    #[arg(long)]
    pub baseline: Option<f32>,
    /// Write the disparity (fraction of width) as float32 .npy [H, W].
    #[arg(long)]
    pub out_disparity: Option<PathBuf>,
    /// Write the depth in metres as float32 .npy [H, W].
    #[arg(long)]
    pub out_depth: Option<PathBuf>,
    /// Write the picture: frame with points, above the colour-mapped depth (and the
    /// ground truth below it, with --ground-truth).
    #[arg(long)]
    pub out_png: Option<PathBuf>,
    /// A ground-truth depth PNG of the frame (KITTI's format: 16-bit, metres × 256,
    /// 0 = none), drawn under the prediction in --out-png on the same colour bar.
    #[arg(long, requires = "out_png")]
    pub ground_truth: Option<PathBuf>,
}

/// Runs `vopyd infer`.
pub fn run(args: Args) -> Result<()> {
    let weights = common::load_weights(&args.weights)?;
    let image = ImageFile::open(&args.image)?;
    let points = match &args.points {
        Some(p) => common::read_points(p)?,
        None => Vec::new(),
    };
    let points_frame = common::points_frame(args.pose.as_ref())?;
    let engine = common::build_engine(&args.engine, weights.clone())?;
    let options = FrameOptions {
        baseline_m: args.baseline.unwrap_or(weights.baseline_m()),
        max_depth_m: args.max_depth,
        post_process: args.pp,
    };
    let ground_truth = args
        .ground_truth
        .as_deref()
        .map(vopyd::dataset::read_depth_png)
        .transpose()?;
    let outputs = Outputs {
        disparity: args.out_disparity.as_deref(),
        depth: args.out_depth.as_deref(),
        png: args.out_png.as_deref(),
        ground_truth: ground_truth.as_ref().map(|gt| viz::GroundTruth {
            depth: &gt.data,
            width: gt.width,
            height: gt.height,
        }),
    };
    run_and_write(
        engine,
        &image,
        &points,
        points_frame,
        &args.intrinsics,
        &options,
        &outputs,
    )
}

/// Where to write the results of one frame.
pub struct Outputs<'a> {
    /// Disparity .npy.
    pub disparity: Option<&'a Path>,
    /// Depth .npy.
    pub depth: Option<&'a Path>,
    /// Picture.
    pub png: Option<&'a Path>,
    /// Ground truth to draw in the picture.
    pub ground_truth: Option<viz::GroundTruth<'a>>,
}

/// Runs one frame, prints a summary and writes the requested files.
pub fn run_and_write(
    mut engine: Box<dyn Engine>,
    image: &ImageFile,
    points: &[glam::Vec3],
    points_frame: PointsFrame,
    k: &Intrinsics,
    options: &FrameOptions,
    outputs: &Outputs<'_>,
) -> Result<()> {
    let info = engine.info();
    if !info.variant.uses_points() && !points.is_empty() {
        eprintln!(
            "warning: {} does not use VO points; the {} points are ignored",
            info.variant,
            points.len()
        );
    }
    let frame = image.view();
    let mut runner = FrameRunner::new();
    let started = std::time::Instant::now();
    runner.run(engine.as_mut(), &frame, points, points_frame, k, options)?;
    let elapsed = started.elapsed();
    let (h, w) = (info.shape.height(), info.shape.width());
    let prediction = &runner.prediction;
    let stats = runner.points;
    eprintln!(
        "{} {} on {} ({}), {}x{} -> {h}x{w}{}: {:.1} ms",
        info.variant,
        info.backend,
        info.device,
        info.precision,
        frame.width(),
        frame.height(),
        common::post_steps(options.post_process, info.refine_edges),
        elapsed.as_secs_f64() * 1e3
    );
    if info.variant.uses_points() {
        eprintln!(
            "points: {} used in {} cells, {} rejected ({} non-finite, {} behind the camera, {} too near, {} outside the frame)",
            stats.used,
            stats.cells,
            stats.rejected(),
            stats.non_finite,
            stats.behind,
            stats.too_near,
            stats.outside
        );
    }
    let mut sorted = prediction.depth.clone();
    sorted.sort_by(f32::total_cmp);
    eprintln!(
        "depth: min {:.2} m, median {:.2} m, max {:.2} m",
        sorted[0],
        sorted[sorted.len() / 2],
        sorted[sorted.len() - 1]
    );
    let shape = [h as u64, w as u64];
    if let Some(path) = outputs.disparity {
        vopyd::npy::write_f32(path, &shape, &prediction.disparity)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = outputs.depth {
        vopyd::npy::write_f32(path, &shape, &prediction.depth)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = outputs.png {
        let picture = viz::depth_picture(
            &frame,
            points,
            points_frame,
            k,
            &prediction.depth,
            h,
            w,
            options.max_depth_m,
            outputs.ground_truth,
        );
        picture
            .save(path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
