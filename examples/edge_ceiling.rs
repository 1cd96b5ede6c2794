//! How much edge F1 a map can keep after a known loss of detail: the
//! boundary metric (docs/training.md) of each set's own ground truth,
//! computed on the network's grid at 1/2 and 1/4 of it and upsampled (the
//! best a head at that resolution can do), and blurred by σ = 3 and 6 px
//! (issue 28's reference rows), beside the exact ground truth.
//!
//! `cargo run --release --example edge_ceiling -- [--size HxW] DATA...`
//! (default grid 256x512, VOPyD-Net's). Each DATA is a dataset folder with
//! dense rendered ground truth, as `vopyd synth` writes it.

use anyhow::{bail, Context};
use std::path::PathBuf;
use vopyd::dataset::Dataset;
use vopyd::eval::ceiling::{evaluate_degraded_ground_truth, Degradation};
use vopyd::model::Shape;

const DEGRADATIONS: [Degradation; 5] = [
    Degradation::Exact,
    Degradation::Coarser(2),
    Degradation::Coarser(4),
    Degradation::Blurred(3.0),
    Degradation::Blurred(6.0),
];

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1).peekable();
    let mut grid = Shape::default();
    if args.peek().map(String::as_str) == Some("--size") {
        args.next();
        let size = args.next().context("--size needs HxW, e.g. 256x512")?;
        grid = Shape::parse(&size).with_context(|| format!("--size {size}"))?;
    }
    let sets: Vec<PathBuf> = args.map(PathBuf::from).collect();
    if sets.is_empty() {
        bail!("usage: edge_ceiling [--size HxW] DATA... (dataset folders with ground truth)");
    }
    println!("Edge recall / precision / F1 and edge abs rel on the {grid} grid\n");
    println!("| set | map | recall | precision | F1 | edge abs rel |");
    println!("|---|---|---|---|---|---|");
    for set in &sets {
        let dataset = Dataset::open(set)
            .with_context(|| format!("cannot open the dataset {}", set.display()))?;
        let name = set.file_name().unwrap_or_default().to_string_lossy();
        for degradation in DEGRADATIONS {
            let report = evaluate_degraded_ground_truth(&dataset, grid, degradation, &mut || ())?;
            let b = report.boundary;
            println!(
                "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
                degradation.describe(),
                b.recall,
                b.precision,
                b.f1,
                b.edge_abs_rel
            );
        }
    }
    Ok(())
}
