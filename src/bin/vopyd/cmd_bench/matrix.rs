//! The configurations of a bench run and the timed loop of one of them.

use super::report::{GpuReport, OutputReport, PeakMemory, Record};
use crate::common::ImageFile;
use anyhow::{bail, Context, Result};
use glam::Vec3;
use indicatif::{ProgressBar, ProgressStyle};
use std::time::Instant;
use vopyd::engine::{check_precision, Backend, Engine, MapKind, Precision};
use vopyd::engines::{self, EngineSpec};
use vopyd::gpu::{GpuEngine, KernelVariant};
use vopyd::model::{Variant, Weights};
use vopyd::pipeline::{FrameOptions, FrameRunner};
use vopyd::power::{PowerReader, Sampler};
use vopyd::prep::PointsFrame;
use vopyd::sample;
use vopyd::service::ros::{Invalid, OutputSize, RosOutput};
use vopyd::stats;

/// One engine to build: backend, precision, variant. PP varies per frame on the same engine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EngineConfig {
    /// Backend.
    pub backend: Backend,
    /// Requested precision.
    pub precision: Precision,
    /// Network variant.
    pub variant: Variant,
}

/// The engines to build, in the order they run (backend, precision, variant),
/// and a note for every combination left out.
pub fn engines(
    backends: &[Backend],
    precisions: &[Precision],
    variants: &[Variant],
    notes: &mut Vec<String>,
) -> Result<Vec<EngineConfig>> {
    let mut out = Vec::new();
    let mut resolved: Vec<Backend> = Vec::new();
    for &backend in backends {
        let (backend, note) = engines::resolve(backend);
        notes.extend(note);
        if !resolved.contains(&backend) {
            resolved.push(backend);
        }
    }
    for backend in resolved {
        for &precision in precisions {
            if let Err(e) = check_precision(backend, precision) {
                notes.push(format!("cpu × fp16 left out: {e}"));
                continue;
            }
            // `auto` and `fp32` are the same engine on the CPU: run it once.
            if backend == Backend::Cpu
                && out.iter().any(|c: &EngineConfig| c.backend == Backend::Cpu)
            {
                continue;
            }
            for &variant in variants {
                out.push(EngineConfig {
                    backend,
                    precision,
                    variant,
                });
            }
        }
    }
    if out.is_empty() {
        let rule = check_precision(Backend::Cpu, Precision::Fp16).unwrap_err();
        bail!("no configuration to run: {rule}");
    }
    Ok(out)
}

/// A built engine, with the GPU engine's extra reports reachable.
pub enum Built {
    /// The CPU reference engine (or any without extra reports).
    Plain(Box<dyn Engine>),
    /// The Vulkan engine.
    Gpu(Box<GpuEngine>),
}

impl Built {
    /// Builds the engine `spec` asks for from `weights`.
    pub fn new(spec: &EngineSpec, weights: Weights) -> Result<Built> {
        let spec = *spec;
        Ok(match spec.backend {
            Backend::Gpu => Built::Gpu(Box::new(engines::build_gpu(&spec, &weights)?)),
            _ => Built::Plain(engines::build(&spec, weights)?),
        })
    }

    fn engine(&mut self) -> &mut dyn Engine {
        match self {
            Built::Plain(e) => e.as_mut(),
            Built::Gpu(g) => g.as_mut(),
        }
    }

    fn gpu_report(&self) -> Option<GpuReport> {
        let Built::Gpu(g) = self else { return None };
        let memory = g.memory();
        let load = g.load_report();
        Some(GpuReport {
            device_memory_bytes: memory.total(),
            activation_bytes: memory.activations,
            activation_bytes_unaliased: memory.activations_unaliased,
            load_ms: load.total.as_secs_f64() * 1e3,
            pipelines_ms: load.pipelines.as_secs_f64() * 1e3,
            pipeline_cache: format!("{:?}", load.cache),
            products: match g.kernel_variant() {
                KernelVariant::F16Arith => "fp16",
                KernelVariant::F16Storage | KernelVariant::F32 => "fp32",
            },
        })
    }

    fn layers_ms(&mut self) -> Vec<(String, f64)> {
        self.engine()
            .layer_times()
            .iter()
            .map(|l| (l.name.clone(), l.ms))
            .collect()
    }

    /// The kernel of each GPU dispatch of [`Self::layers_ms`]; empty on the CPU.
    fn layer_kernels(&mut self) -> Vec<&'static str> {
        self.engine()
            .layer_times()
            .iter()
            .filter_map(|l| l.kernel)
            .collect()
    }
}

/// The dispatch times `layers_ms` of `kernels` summed by kernel family,
/// largest first; empty where there are no kernels (the CPU).
fn families_ms(layers_ms: &[(String, f64)], kernels: &[&'static str]) -> Vec<(String, f64)> {
    let mut sums: Vec<(String, f64)> = Vec::new();
    for ((_, ms), &kernel) in layers_ms.iter().zip(kernels) {
        let family = kernel_family(kernel);
        match sums.iter_mut().find(|(f, _)| f == family) {
            Some((_, sum)) => *sum += ms,
            None => sums.push((family.to_string(), *ms)),
        }
    }
    sums.sort_by(|a, b| b.1.total_cmp(&a.1));
    sums
}

/// The family a kernel belongs to, as `--layers` sums them: the three
/// convolution families by algorithm (docs/gpu.md), every other kernel by itself.
pub fn kernel_family(kernel: &'static str) -> &'static str {
    match kernel {
        "conv2d" => "direct conv (conv2d)",
        "conv_gemm" | "gemm_reduce" => "gemm conv (conv_gemm, gemm_reduce)",
        "wino_in" | "wino_gemm" | "wino_out" => "winograd conv (wino_*)",
        other => other,
    }
}

/// The frame every configuration runs: the embedded sample and its VO points.
pub struct Input {
    image: ImageFile,
    points: Vec<Vec3>,
}

impl Input {
    /// Decodes the embedded sample.
    pub fn sample() -> Result<Input> {
        Ok(Input {
            image: ImageFile::decode(sample::FRAME_PNG, sample::ORIGIN)?,
            points: vopyd::prep::parse_points(sample::POINTS_TXT, sample::ORIGIN)?,
        })
    }

    /// The frame and its points.
    pub fn parts(&self) -> (&ImageFile, &[Vec3]) {
        (&self.image, &self.points)
    }
}

/// How many frames, and the power reader to sample while they run.
pub struct RunSettings<'a> {
    /// Untimed frames first.
    pub warmup: usize,
    /// Timed frames.
    pub frames: usize,
    /// Depth conversion baseline.
    pub baseline_m: f32,
    /// The reply's map each frame makes: plain (both maps, as `infer`
    /// makes them), or the depth map at the camera's size and/or marked.
    pub output: RosOutput,
    /// The power reader, handed to a sampler for the timed frames and back.
    pub power: &'a mut Option<Box<dyn PowerReader>>,
    /// Progress output.
    pub progress: &'a ProgressBar,
}

/// Runs one configuration (an engine and a PP setting) and measures it.
pub fn run(
    built: &mut Built,
    input: &Input,
    pp: bool,
    settings: RunSettings<'_>,
) -> Result<Record> {
    let info = built.engine().info();
    let options = FrameOptions {
        baseline_m: settings.baseline_m,
        max_depth_m: 80.0,
        post_process: pp,
    };
    let frame = input.image.view();
    let mut runner = FrameRunner::new();
    let output = settings.output;
    let name = format!(
        "{} {} {}{}{}{}",
        info.variant.title(),
        info.backend,
        info.precision,
        if pp { " PP" } else { "" },
        if info.refine_edges { " refined" } else { "" },
        output_label(&output)
    );
    // The reply's map, as `serve` makes it: one buffer for every frame.
    let network = (info.shape.height(), info.shape.width());
    let camera = (frame.height(), frame.width());
    let map = (!output.is_plain()).then(|| output.map_request(MapKind::Depth, network, camera));
    let mut reply = vec![0.0f32; map.map_or(0, |m| m.len())];
    let bar = settings.progress;
    bar.set_length((settings.warmup + settings.frames) as u64);
    bar.set_position(0);
    bar.set_message(format!("{name} warm-up"));
    let rss_reset = reset_peak_rss();
    let mut once = |runner: &mut FrameRunner| {
        let (engine, k) = (built.engine(), &sample::INTRINSICS);
        let (points, camera) = (&input.points, PointsFrame::Camera);
        match &map {
            None => runner
                .run(engine, &frame, points, camera, k, &options)
                .map(|_| ()),
            Some(map) => {
                runner.run_map(engine, &frame, points, camera, k, &options, map, &mut reply)
            }
        }
        .with_context(|| format!("{name} failed"))
    };
    for _ in 0..settings.warmup {
        once(&mut runner)?;
        bar.inc(1);
    }
    bar.set_message(name.clone());
    let sampler = settings.power.take().map(Sampler::start);
    let mut latencies = Vec::with_capacity(settings.frames);
    let total = Instant::now();
    for _ in 0..settings.frames {
        let t = Instant::now();
        once(&mut runner)?;
        latencies.push(t.elapsed().as_secs_f64() * 1e3);
        bar.inc(1);
    }
    let seconds = total.elapsed().as_secs_f64();
    let energy = match sampler {
        Some(s) => {
            let (reader, integrated) =
                s.stop().context("the power reader failed during the run")?;
            let report = integrated.report(
                reader.name(),
                reader.rails(),
                &reader.total(),
                seconds,
                latencies.len(),
            );
            *settings.power = Some(reader);
            report
        }
        None => None,
    };
    let latency = stats::summarize(&latencies);
    let gpu = built.gpu_report();
    let peak_memory = match &gpu {
        Some(g) => PeakMemory {
            bytes: Some(g.device_memory_bytes),
            what: "gpu_device_memory",
        },
        None => PeakMemory {
            bytes: peak_rss_bytes(),
            what: if rss_reset {
                "process_peak_rss"
            } else {
                "process_peak_rss_since_start"
            },
        },
    };
    let passes = if pp { 2 } else { 1 };
    let (layers_ms, layer_kernels) = (built.layers_ms(), built.layer_kernels());
    Ok(Record {
        method: info.variant.title().into(),
        variant: info.variant.name().into(),
        backend: info.backend,
        device: info.device.clone(),
        precision: info.precision,
        pp,
        height: info.shape.height(),
        width: info.shape.width(),
        output: map.map(|m| OutputReport::of(&m, &reply)),
        frames: latencies.len(),
        warmup: settings.warmup,
        seconds,
        fps: 1e3 / latency.mean,
        latency_ms: latency,
        gmacs_per_frame: passes as f64 * vopyd::model::spec::macs(info.variant, info.shape) as f64
            / 1e9,
        peak_memory,
        energy,
        families_ms: families_ms(&layers_ms, &layer_kernels),
        layers_ms,
        layer_kernels,
        gpu,
    })
}

/// The name's suffix for a reply map other than the plain one.
fn output_label(output: &RosOutput) -> &'static str {
    match (output.size, output.invalid) {
        (OutputSize::Network, Invalid::Clamp) => "",
        (OutputSize::Camera, Invalid::Clamp) => " camera-size",
        (OutputSize::Network, Invalid::Nan) => " REP 118",
        (OutputSize::Camera, Invalid::Nan) => " camera-size REP 118",
    }
}

/// Resets the process's peak RSS (VmHWM) so the next reading covers one
/// configuration only; false where the kernel does not allow it.
fn reset_peak_rss() -> bool {
    // "5" resets the peak resident set size (Linux ≥ 4.0, proc(5)).
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// VmHWM of /proc/self/status in bytes.
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress_bar() -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{msg:28} [{bar:30}] {pos}/{len} frames, {per_sec}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar
}
