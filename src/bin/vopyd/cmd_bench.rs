//! `vopyd bench`: FPS and latency of one engine configuration on the sample frame.

use crate::common::{self, Backend, EngineArgs, ImageFile};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;
use vopyd::model::Variant;
use vopyd::pipeline::{FrameOptions, FrameRunner};
use vopyd::prep::{parse_points, PointsFrame};
use vopyd::sample;
use vopyd::stats::{self, LatencySummary};

/// Flags of `vopyd bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Weights file (default: seeded, calibrated weights of --variant: same speed as trained ones).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Variant for seeded weights when no file is given.
    #[arg(long, default_value = "vopydnet")]
    pub variant: Variant,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Flip post-processing (two passes per frame).
    #[arg(long)]
    pub pp: bool,
    /// Timed frames.
    #[arg(long, default_value_t = 50)]
    pub frames: usize,
    /// Untimed frames first (caches, thread pool, clocks).
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Also write the result as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// GPU backend: GPU time of every dispatch of the last frame (timestamps).
    #[arg(long)]
    pub layers: bool,
}

/// The JSON record of one run.
#[derive(Serialize)]
struct Report {
    variant: String,
    backend: String,
    device: String,
    precision: String,
    pp: bool,
    height: usize,
    width: usize,
    frames: usize,
    warmup: usize,
    fps: f64,
    latency_ms: LatencySummary,
    gmacs_per_frame: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    gpu: Option<GpuReport>,
}

/// What only the GPU backend reports.
#[derive(Serialize)]
struct GpuReport {
    device_memory_bytes: u64,
    activation_bytes: u64,
    activation_bytes_unaliased: u64,
    load_ms: f64,
    pipelines_ms: f64,
    pipeline_cache: String,
    layers_ms: Vec<(String, f64)>,
}

/// Runs `vopyd bench`.
pub fn run(args: Args) -> Result<()> {
    let weights = match &args.weights {
        Some(path) => common::load_weights(path)?,
        None => sample::seeded_weights(args.variant, args.engine.shape_or_default()),
    };
    let options = FrameOptions {
        baseline_m: weights.baseline_m(),
        max_depth_m: 80.0,
        post_process: args.pp,
    };
    let mut gpu_engine = None;
    let mut boxed = None;
    let engine: &mut dyn vopyd::engine::Engine = if args.engine.backend == Backend::Gpu {
        gpu_engine.insert(common::build_gpu(&args.engine, &weights, args.layers)?)
    } else {
        boxed
            .insert(common::build_engine(&args.engine, weights)?)
            .as_mut()
    };
    let info = engine.info();
    let image = ImageFile::decode(sample::FRAME_PNG, sample::ORIGIN)?;
    let points = parse_points(sample::POINTS_TXT, sample::ORIGIN)?;
    let frame = image.view();
    let mut runner = FrameRunner::new();
    let mut run_once = |runner: &mut FrameRunner| {
        runner
            .run(
                &mut *engine,
                &frame,
                &points,
                PointsFrame::Camera,
                &sample::INTRINSICS,
                &options,
            )
            .map(|_| ())
    };
    eprintln!(
        "bench: {} {} on {} ({}), {}{}, {} warm-up + {} frames",
        info.variant,
        info.backend,
        info.device,
        info.precision,
        info.shape,
        if args.pp { " with PP" } else { "" },
        args.warmup,
        args.frames
    );
    for _ in 0..args.warmup {
        run_once(&mut runner)?;
    }
    let mut latencies = Vec::with_capacity(args.frames);
    let total = Instant::now();
    for _ in 0..args.frames.max(1) {
        let t = Instant::now();
        run_once(&mut runner)?;
        latencies.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let seconds = total.elapsed().as_secs_f64();
    let latency = stats::summarize(&latencies);
    let passes = if args.pp { 2 } else { 1 };
    let report = Report {
        variant: info.variant.to_string(),
        backend: info.backend.clone(),
        device: info.device.clone(),
        precision: info.precision.clone(),
        pp: args.pp,
        height: info.shape.height(),
        width: info.shape.width(),
        frames: latencies.len(),
        warmup: args.warmup,
        fps: latencies.len() as f64 / seconds,
        latency_ms: latency,
        gmacs_per_frame: passes as f64 * vopyd::model::spec::macs(info.variant, info.shape) as f64
            / 1e9,
        gpu: gpu_engine.as_ref().map(|g| {
            let memory = g.memory();
            let load = g.load_report();
            GpuReport {
                device_memory_bytes: memory.total(),
                activation_bytes: memory.activations,
                activation_bytes_unaliased: memory.activations_unaliased,
                load_ms: load.total.as_secs_f64() * 1e3,
                pipelines_ms: load.pipelines.as_secs_f64() * 1e3,
                pipeline_cache: format!("{:?}", load.cache),
                layers_ms: g
                    .layer_times()
                    .iter()
                    .map(|l| (l.name.clone(), l.ms))
                    .collect(),
            }
        }),
    };
    println!(
        "{:<9} {:<4} {:<5} {:<3} {:>8} {:>9} {:>9} {:>9}",
        "method", "bk", "prec", "PP", "FPS", "p50 ms", "p90 ms", "p99 ms"
    );
    println!(
        "{:<9} {:<4} {:<5} {:<3} {:>8.2} {:>9.2} {:>9.2} {:>9.2}",
        report.variant,
        report.backend,
        report.precision,
        if report.pp { "yes" } else { "no" },
        report.fps,
        latency.p50,
        latency.p90,
        latency.p99
    );
    if let Some(gpu) = &report.gpu {
        println!(
            "device memory {:.1} MiB (activations {:.1} MiB, {:.1} MiB without liveness sharing); load {:.0} ms, pipelines {:.0} ms, cache {}",
            gpu.device_memory_bytes as f64 / 1048576.0,
            gpu.activation_bytes as f64 / 1048576.0,
            gpu.activation_bytes_unaliased as f64 / 1048576.0,
            gpu.load_ms,
            gpu.pipelines_ms,
            gpu.pipeline_cache
        );
        if args.layers {
            let total: f64 = gpu.layers_ms.iter().map(|l| l.1).sum();
            println!("{:<22} {:>9} {:>6}", "dispatch", "GPU ms", "%");
            for (name, ms) in &gpu.layers_ms {
                println!("{name:<22} {ms:>9.3} {:>6.1}", 100.0 * ms / total.max(1e-9));
            }
            println!("{:<22} {total:>9.3}", "total");
        }
    } else if args.layers {
        eprintln!("--layers needs --backend gpu; ignored");
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
