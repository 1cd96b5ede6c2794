//! `vopyd info`: what a weights file holds and what it costs to run.

use crate::common;
use anyhow::Result;
use std::path::PathBuf;
use vopyd::model::{spec, Shape};

/// Flags of `vopyd info`.
#[derive(clap::Args)]
pub struct Args {
    /// Weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// Network size HEIGHTxWIDTH at which to count MACs.
    #[arg(long, default_value = "256x512", value_parser = common::parse_shape)]
    pub size: Shape,
    /// List every tensor with its shape.
    #[arg(long)]
    pub tensors: bool,
    /// Print the network's graph at the size, one node a line.
    #[arg(long)]
    pub graph: bool,
    /// Also build the GPU plan and report its device memory and load times.
    #[arg(long)]
    pub gpu: bool,
    /// Precision of the GPU plan (with --gpu).
    #[arg(long, value_enum, default_value = "auto")]
    pub precision: vopyd::engine::Precision,
    /// Vulkan device (with --gpu).
    #[arg(long)]
    pub device: Option<usize>,
}

/// Runs `vopyd info`.
pub fn run(args: Args) -> Result<()> {
    let weights = common::load_weights(&args.weights)?;
    let variant = weights.variant();
    let macs = spec::macs(variant, args.size);
    println!("file        {}", args.weights.display());
    println!("variant     {variant}");
    println!("baseline    {} m", weights.baseline_m());
    println!("tensors     {}", weights.tensors().count());
    println!("parameters  {}", weights.parameter_count());
    println!(
        "shape       {} (input){}",
        args.size,
        if variant.uses_points() {
            let (hs, ws) = args.size.sparse(variant);
            format!(", sparse input {hs}x{ws}")
        } else {
            String::new()
        }
    );
    println!(
        "MACs        {:.3} G per frame, {:.3} G with post-processing",
        macs as f64 / 1e9,
        2.0 * macs as f64 / 1e9
    );
    if args.gpu {
        let spec = vopyd::engines::EngineSpec {
            backend: vopyd::engine::Backend::Gpu,
            shape: Some(args.size),
            precision: args.precision,
            device: args.device,
            profile: false,
            conv_family: None,
            fp32_products: false,
            refine_edges: false,
        };
        let t = std::time::Instant::now();
        let engine = vopyd::engines::build_gpu(&spec, &weights)?;
        let cold = t.elapsed();
        let load = engine.load_report().clone();
        drop(engine);
        // A second load shows what the pipeline cache saves.
        let t = std::time::Instant::now();
        let engine = vopyd::engines::build_gpu(&spec, &weights)?;
        let warm = t.elapsed();
        let m = engine.memory();
        let mib = |b: u64| b as f64 / 1048576.0;
        println!(
            "gpu         {} ({})",
            engine.device().name,
            vopyd::engine::Engine::info(&engine).precision
        );
        println!(
            "gpu memory  {:.1} MiB peak: activations {:.1} MiB (liveness-shared; {:.1} MiB unshared), weights {:.1} MiB, disparities {:.1} MiB, io {:.1} MiB",
            mib(m.total()),
            mib(m.activations),
            mib(m.activations_unaliased),
            mib(m.weights),
            mib(m.disparities),
            mib(m.io)
        );
        println!(
            "gpu load    first {:.0} ms (pipelines {:.0} ms, cache {:?}), second {:.0} ms (pipelines {:.0} ms, cache {:?})",
            cold.as_secs_f64() * 1e3,
            load.pipelines.as_secs_f64() * 1e3,
            load.cache,
            warm.as_secs_f64() * 1e3,
            engine.load_report().pipelines.as_secs_f64() * 1e3,
            engine.load_report().cache
        );
    }
    if args.graph {
        print!(
            "{}",
            vopyd::model::graph::Graph::new(variant, args.size).to_text()
        );
    }
    if args.tensors {
        for layer in spec::layers(variant) {
            println!(
                "  {:<22} {:>16} {:>9} params {:>8.1} MMAC",
                layer.prefix,
                format!("{:?}", layer.weight_shape()),
                layer.parameters(),
                layer.macs(args.size) as f64 / 1e6
            );
        }
    }
    Ok(())
}
