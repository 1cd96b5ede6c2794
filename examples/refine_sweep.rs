//! The edge refinement's parameter sweep (docs/training.md, "Edge
//! refinement"): a trained network's map on each validation set, refined by
//! each lattice in turn, scored by `vopyd eval`'s own code (Eigen metrics
//! at the ground truth's size, the boundary metric on the grid).
//!
//! `cargo run --example refine_sweep -- WEIGHTS DATA... [--every N]`
//!
//! Run it on validation sets, never on the held-out ones: the parameters it
//! picks are then scored on those. `--every N` scores every Nth frame of
//! each sequence only (default 1: all).

use anyhow::{bail, Context};
use std::path::PathBuf;
use vopyd::cpu::CpuEngine;
use vopyd::dataset::{Dataset, PointsSource, Sequence};
use vopyd::eval;
use vopyd::model::Weights;
use vopyd::post::GuidedMedian;

/// The lattices tried, on the 512-wide grid (each scaled to the network's
/// width as `--refine-edges` scales its default): (radius, step, sigma).
const LATTICES: [(usize, usize, f32); 6] = [
    (20, 4, 0.05),
    (20, 5, 0.05),
    (21, 7, 0.05),
    (18, 6, 0.05),
    (24, 6, 0.05),
    (20, 5, 0.07),
];

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let weights_path = PathBuf::from(args.next().context(
        "usage: refine_sweep WEIGHTS DATA... [--every N] (validation sets with ground truth)",
    )?);
    let mut sets = Vec::new();
    let mut every = 1;
    while let Some(arg) = args.next() {
        if arg == "--every" {
            let n = args.next().context("--every needs a count")?;
            every = n
                .parse()
                .with_context(|| format!("--every {n}: not a count"))?;
        } else {
            sets.push(PathBuf::from(arg));
        }
    }
    if sets.is_empty() || every == 0 {
        bail!("usage: refine_sweep WEIGHTS DATA... [--every N] (N at least 1)");
    }
    let weights = Weights::load(&weights_path)
        .with_context(|| format!("cannot load {}", weights_path.display()))?;
    let shape = weights
        .trained_size()
        .context("the weights do not say the size they were trained at")?;
    println!(
        "Edge refinement on the {shape} grid, {}\n",
        weights_path.display()
    );
    println!("| set | lattice | samples | σ | abs rel | RMSE | edge R / P / F1 | edge abs rel |");
    println!("|---|---|---|---|---|---|---|---|");
    for set in &sets {
        let mut dataset = Dataset::open(set)
            .with_context(|| format!("cannot open the dataset {}", set.display()))?;
        if every > 1 {
            for seq in &mut dataset.sequences {
                keep_every(seq, every);
            }
        }
        let name = set.file_name().unwrap_or_default().to_string_lossy();
        let filters = std::iter::once(None).chain(LATTICES.iter().map(|&(radius, step, sigma)| {
            Some(GuidedMedian {
                radius,
                step,
                sigma,
            })
        }));
        for filter in filters {
            let scaled = filter.map(|f| f.scaled_to(shape.width()));
            let mut engine = CpuEngine::new(weights.clone(), shape).with_refine_edges(scaled);
            let report = eval::evaluate(
                &mut engine,
                &dataset,
                PointsSource::Mono,
                false,
                None,
                1.0,
                &mut || (),
            )?;
            let (lattice, samples, sigma) = match scaled {
                None => ("none".to_string(), 1, String::new()),
                Some(f) => {
                    let side = 2 * (f.radius / f.step) + 1;
                    (
                        format!("{side}×{side}, {} px apart", f.step),
                        f.window_samples(),
                        format!("{}", f.sigma),
                    )
                }
            };
            let b = report.boundary;
            println!(
                "| {name} | {lattice} | {samples} | {sigma} | {:.3} | {:.3} | {:.3} / {:.3} / {:.3} | {:.3} |",
                report.metrics.abs_rel, report.metrics.rmse, b.recall, b.precision, b.f1, b.edge_abs_rel
            );
        }
    }
    Ok(())
}

/// Keeps every `every`th frame of `seq`.
fn keep_every(seq: &mut Sequence, every: usize) {
    seq.frames = seq.frames.iter().copied().step_by(every).collect();
    seq.files = std::mem::take(&mut seq.files)
        .into_iter()
        .step_by(every)
        .collect();
}
