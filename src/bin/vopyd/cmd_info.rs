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
        "shape       {} (input), sparse input {}x{}",
        args.size,
        args.size.height() / 2,
        args.size.width() / 2
    );
    println!(
        "MACs        {:.3} G per frame, {:.3} G with post-processing",
        macs as f64 / 1e9,
        2.0 * macs as f64 / 1e9
    );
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
