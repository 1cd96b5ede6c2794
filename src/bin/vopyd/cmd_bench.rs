//! `vopyd bench`: FPS, latency, peak memory and energy per frame over a
//! matrix of configurations (variant × PP × precision × backend), printed in
//! the form of the paper's Table 3, as JSON and as a PNG chart; or, with
//! `--service`, the same frame streamed through a running server.

#[cfg(feature = "charts")]
mod figure;
mod matrix;
mod report;
mod service;
mod table;

use crate::common;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use vopyd::engine::{Backend, Precision};
use vopyd::model::{Shape, Variant};
use vopyd::power::{self, PowerChoice};
use vopyd::sample;

/// Which variants to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum VariantArg {
    /// PyD-Net and VOPyD-Net, the variants vopyd ships trained.
    All,
    /// Monodepth-ResNet50 and VOMonodepth-ResNet50 (no trained model ships: with --seeded or --weights).
    Resnet,
    /// PyD-Net.
    Pydnet,
    /// VOPyD-Net.
    Vopydnet,
    /// Monodepth-ResNet50.
    Monodepth,
    /// VOMonodepth-ResNet50.
    Vomonodepth,
}

impl VariantArg {
    /// The variants the choice stands for.
    fn variants(self) -> Vec<Variant> {
        match self {
            VariantArg::All => vec![Variant::PydNet, Variant::VopydNet],
            VariantArg::Resnet => vec![Variant::Monodepth, Variant::VoMonodepth],
            VariantArg::Pydnet => vec![Variant::PydNet],
            VariantArg::Vopydnet => vec![Variant::VopydNet],
            VariantArg::Monodepth => vec![Variant::Monodepth],
            VariantArg::Vomonodepth => vec![Variant::VoMonodepth],
        }
    }
}

/// Which post-processing settings to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PpArg {
    /// One pass per frame.
    Off,
    /// Flip post-processing: two passes per frame.
    On,
    /// Both, off first.
    Both,
}

/// Which power reader to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PowerArg {
    /// INA3221 rails (Jetson) if readable, else RAPL (x86) if readable, else none.
    Auto,
    /// Do not measure power.
    Off,
    /// Jetson INA3221 rails through sysfs.
    Ina3221,
    /// Intel RAPL energy counters (powercap; usually root only).
    Rapl,
    /// A `tegrastats --interval 100` child process.
    Tegrastats,
}

/// Flags of `vopyd bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Weights file (default: the shipped trained model of each variant).
    /// A file fixes the variant to its own.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Time seeded, calibrated stand-in weights instead of the shipped models (the same
    /// speed; for shapes or variants without a trained model).
    #[arg(long, conflicts_with = "weights")]
    pub seeded: bool,
    /// Variants to run, comma-separated (e.g. all,resnet for the paper's four rows).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "all")]
    pub variant: Vec<VariantArg>,
    /// Post-processing settings to run; `--pp` alone means on.
    #[arg(long, value_enum, default_value = "both", num_args = 0..=1, default_missing_value = "on")]
    pub pp: PpArg,
    /// Refine every frame's depth edges, as every command does by default
    /// (`post.refine_edges` in `--layers`).
    #[arg(long, overrides_with = "no_refine_edges")]
    pub refine_edges: bool,
    /// Time the network's map without edge refinement, to see what the
    /// refinement costs.
    #[arg(long, overrides_with = "refine_edges")]
    pub no_refine_edges: bool,
    /// Backends to run, comma-separated (cpu,gpu).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "cpu")]
    pub backend: Vec<Backend>,
    /// Precisions to run, comma-separated (auto,fp16,fp32); the cpu backend is fp32 only.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "auto")]
    pub precision: Vec<Precision>,
    /// Fixed network input size HEIGHTxWIDTH (multiples of 64).
    #[arg(long, default_value = "256x512", value_parser = common::parse_shape)]
    pub size: Shape,
    /// Vulkan device index from `vopyd devices` (gpu backend; default: the best GPU).
    #[arg(long)]
    pub device: Option<usize>,
    /// Timed frames per configuration (the paper averages over 200).
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Untimed frames first (caches, thread pool, clocks).
    #[arg(long, default_value_t = 5)]
    pub warmup: usize,
    /// Also write the results as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also draw a PNG chart: FPS per configuration, and the time per layer of the first GPU
    /// configuration (else of the first CPU one).
    #[arg(long)]
    pub chart: Option<PathBuf>,
    /// Print the time of every layer of the last frame: each GPU dispatch (Vulkan timestamps) or
    /// each CPU step of the graph (wall clock); --chart turns them on too.
    #[arg(long)]
    pub layers: bool,
    /// GPU: run every convolution that this kernel family can take with it (direct, winograd or
    /// gemm), instead of the planner's rule; to compare the families layer by layer with --layers.
    #[arg(long)]
    pub conv_family: Option<vopyd::gpu::ConvFamily>,
    /// GPU, fp16: keep fp16 storage but multiply in fp32 even where the device has
    /// shaderFloat16, to measure what fp16 arithmetic buys on this device.
    #[arg(long)]
    pub fp32_products: bool,
    /// The map each frame makes, as `vopyd serve` replies: network (both maps on the network's
    /// grid, as `vopyd infer` writes them) or camera (the depth map at the frame's size; made on
    /// the device by the gpu backend).
    #[arg(long, value_enum, default_value = "network")]
    pub output_size: vopyd::service::config::OutputSize,
    /// With --output-size, or alone on the network's grid: clamp, or nan (REP 118's NaN / +Inf).
    #[arg(long, value_enum, default_value = "clamp")]
    pub invalid: vopyd::service::config::Invalid,
    /// Power reader.
    #[arg(long, value_enum, default_value = "auto")]
    pub power: PowerArg,
    /// Filesystem root the power readers look under (a recorded sysfs tree for testing).
    #[arg(long, default_value = "/")]
    pub sysfs_root: PathBuf,
    /// One-line machine description for the table, JSON and chart (default: generated).
    #[arg(long)]
    pub machine: Option<String>,
    /// Also print the table as Markdown.
    #[arg(long)]
    pub markdown: bool,

    /// Drive a running `vopyd serve` instead of an engine in this process.
    #[arg(long, help_heading = "Service (--service)")]
    pub service: bool,
    /// Service name of the server.
    #[arg(long, default_value = "vopyd", help_heading = "Service (--service)")]
    pub name: String,
    /// Frames per second to send.
    #[arg(long, default_value_t = 30.0, help_heading = "Service (--service)")]
    pub rate: f64,
    /// The server's pid, for its CPU use (default: the pid in its stats file).
    #[arg(long, help_heading = "Service (--service)")]
    pub server_pid: Option<u32>,
    /// The server's stats file, when it was given service.stats_file.
    #[arg(long, help_heading = "Service (--service)")]
    pub stats_file: Option<PathBuf>,
    /// Stop waiting for replies once none came for this long after the last send or reply, ms.
    #[arg(long, default_value_t = 5000, help_heading = "Service (--service)")]
    pub timeout_ms: u64,
}

/// Writes `value` as pretty JSON.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// Runs `vopyd bench`.
pub fn run(args: Args) -> Result<()> {
    #[cfg(not(feature = "charts"))]
    if let Some(path) = &args.chart {
        anyhow::bail!(
            "cannot write {}: this vopyd was built without the charts feature (the board's service build); write --json and chart it on a workstation",
            path.display()
        );
    }
    if args.service {
        return service::run(&args);
    }
    let file_weights = args
        .weights
        .as_deref()
        .map(common::load_weights)
        .transpose()?;
    let mut variants: Vec<Variant> = Vec::new();
    for v in args.variant.iter().flat_map(|v| v.variants()) {
        if !variants.contains(&v) {
            variants.push(v);
        }
    }
    if let Some(w) = &file_weights {
        // A file fixes the variant; naming another one is a mistake worth saying.
        let named_only_default = args.variant == [VariantArg::All];
        if !named_only_default && !variants.contains(&w.variant()) {
            anyhow::bail!(
                "--variant {} but {} holds {}: drop --variant or pick another file",
                variants
                    .iter()
                    .map(|v| v.name())
                    .collect::<Vec<_>>()
                    .join(","),
                args.weights.as_ref().expect("a file").display(),
                w.variant().name()
            )
        }
        variants = vec![w.variant()];
    }
    let pps: &[bool] = match args.pp {
        PpArg::Off => &[false],
        PpArg::On => &[true],
        PpArg::Both => &[false, true],
    };
    let frames = args.frames.max(1);
    let mut notes = Vec::new();
    let engines = matrix::engines(&args.backend, &args.precision, &variants, &mut notes)?;
    let choice = match args.power {
        PowerArg::Auto => PowerChoice::Auto,
        PowerArg::Off => PowerChoice::Off,
        PowerArg::Ina3221 => PowerChoice::Ina3221,
        PowerArg::Rapl => PowerChoice::Rapl,
        PowerArg::Tegrastats => PowerChoice::Tegrastats,
    };
    let mut power_notes = Vec::new();
    let mut reader = power::open(choice, &args.sysfs_root, &mut power_notes).context(
        "cannot open the power reader asked for (--power auto tries each and goes on without)",
    )?;
    let power_info = report::PowerInfo {
        source: reader
            .as_ref()
            .map(|r| format!("{}, total {}", r.name(), r.total().describe())),
        unavailable: reader.is_none().then(|| {
            if choice == PowerChoice::Off {
                "--power off".to_string()
            } else {
                power_notes.join("; ")
            }
        }),
    };
    let machine = report::Machine::describe(args.machine.as_deref());
    let input = matrix::Input::sample()?;
    let runs = engines.len() * pps.len();
    eprintln!(
        "bench: {runs} configurations at {}, {} warm-up + {frames} frames each, on {}",
        args.size, args.warmup, machine.description
    );
    for n in &notes {
        eprintln!("note: {n}");
    }
    let profile = args.layers || args.chart.is_some();
    let bar = matrix::progress_bar();
    let mut records = Vec::new();
    for config in &engines {
        let weights = match &file_weights {
            Some(w) => w.clone(),
            None if args.seeded => sample::seeded_weights(config.variant, args.size),
            None => sample::trained(config.variant)?.0,
        };
        let baseline_m = weights.baseline_m();
        let spec = vopyd::engines::EngineSpec {
            backend: config.backend,
            precision: config.precision,
            device: args.device,
            shape: Some(args.size),
            profile,
            conv_family: args.conv_family,
            fp32_products: args.fp32_products,
            refine_edges: !args.no_refine_edges,
        };
        let mut built = matrix::Built::new(&spec, weights).with_context(|| {
            format!(
                "cannot build the {} {} engine",
                config.variant.title(),
                config.backend.name()
            )
        })?;
        for &pp in pps {
            let record = matrix::run(
                &mut built,
                &input,
                pp,
                matrix::RunSettings {
                    warmup: args.warmup,
                    frames,
                    baseline_m,
                    output: vopyd::service::ros::RosOutput {
                        size: args.output_size,
                        invalid: args.invalid,
                    },
                    power: &mut reader,
                    progress: &bar,
                },
            )?;
            bar.suspend(|| {
                eprintln!(
                    "  {} PP {} {} {}: {:.2} FPS, p50 {:.2} ms",
                    record.method,
                    if pp { "on" } else { "off" },
                    record.backend,
                    record.precision,
                    record.fps,
                    record.latency_ms.p50
                )
            });
            records.push(record);
        }
    }
    bar.finish_and_clear();
    let report = report::MatrixReport {
        machine,
        power: power_info,
        configurations: records,
    };
    print!("{}", table::format(&report));
    if args.markdown {
        print!("\n{}", table::markdown(&report));
    }
    for (i, r) in report.configurations.iter().enumerate() {
        if let Some(gpu) = &r.gpu {
            // PP runs on the same engine as the row before it: its plan is not repeated.
            let same_engine = i > 0 && {
                let p = &report.configurations[i - 1];
                p.pp != r.pp
                    && p.variant == r.variant
                    && p.backend == r.backend
                    && p.precision == r.precision
            };
            if !same_engine {
                println!(
                    "{} {} ({} products) on {}: device memory {} (activations {}, {} without liveness sharing); load {:.0} ms, pipelines {:.0} ms, cache {}",
                    r.method,
                    r.precision,
                    gpu.products,
                    r.device,
                    table::mib(gpu.device_memory_bytes),
                    table::mib(gpu.activation_bytes),
                    table::mib(gpu.activation_bytes_unaliased),
                    gpu.load_ms,
                    gpu.pipelines_ms,
                    gpu.pipeline_cache
                );
            }
        }
        if args.layers && !r.layers_ms.is_empty() {
            println!(
                "{} {} {} PP {}:",
                r.method,
                r.backend,
                r.precision,
                if r.pp { "on" } else { "off" }
            );
            print!("{}", table::layers(&r.layers_ms, r.backend));
            if !r.families_ms.is_empty() {
                print!("{}", table::families(&r.families_ms));
            }
        }
    }
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    #[cfg(feature = "charts")]
    if let Some(path) = &args.chart {
        figure::write(&report, path)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
