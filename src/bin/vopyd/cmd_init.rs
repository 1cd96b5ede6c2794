//! `vopyd init-weights`: deterministic seeded weights.

use anyhow::Result;
use std::path::PathBuf;
use vopyd::model::weights::StorageDtype;
use vopyd::model::{Variant, Weights};

/// Flags of `vopyd init-weights`.
#[derive(clap::Args)]
pub struct Args {
    /// Network variant: vopydnet, pydnet, monodepth or vomonodepth.
    #[arg(long, default_value = "vopydnet")]
    pub variant: Variant,
    /// Seed; the same seed gives the same file on every platform.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
    /// Store half floats (half the size).
    #[arg(long)]
    pub f16: bool,
}

/// Runs `vopyd init-weights`.
pub fn run(args: Args) -> Result<()> {
    let weights = Weights::glorot(args.variant, args.seed);
    let dtype = if args.f16 {
        StorageDtype::F16
    } else {
        StorageDtype::F32
    };
    weights.save(&args.out, dtype)?;
    eprintln!(
        "wrote {} ({}, seed {}, {} parameters, {:?}); these weights are untrained",
        args.out.display(),
        args.variant,
        args.seed,
        weights.parameter_count(),
        dtype
    );
    Ok(())
}
