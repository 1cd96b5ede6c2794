//! `vopyd eval`: the Eigen depth metrics of a weights file on a dataset with ground truth.

use crate::common::{self, EngineArgs, PointsArg};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use vopyd::dataset::Dataset;
use vopyd::eval::{self, EvalReport, MAX_DEPTH_M, MIN_DEPTH_M};

/// Flags of `vopyd eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder: `vopyd synth` output or KITTI raw (DATE/DRIVE/...).
    #[arg(long)]
    pub data: PathBuf,
    /// Weights file to evaluate.
    #[arg(long)]
    pub weights: PathBuf,
    /// KITTI's separate depth tree (data_depth_annotated), if ground truth lives there.
    #[arg(long)]
    pub depth_root: Option<PathBuf>,
    /// Flip post-processing.
    #[arg(long)]
    pub pp: bool,
    /// Which VO points VOPyD-Net gets (PyD-Net ignores them).
    #[arg(long, value_enum, default_value = "vo_mono")]
    pub points: PointsArg,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Also write the metrics as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The header of the paper's results table.
pub const TABLE_HEADER: &str =
    "| Method | PP | Abs Rel | Sq Rel | RMSE | RMSE log | δ<1.25 | δ<1.25² | δ<1.25³ |\n|---|---|---|---|---|---|---|---|---|";

/// One row of the paper's results table.
pub fn table_row(method: &str, pp: bool, r: &EvalReport) -> String {
    let m = &r.metrics;
    format!(
        "| {method} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
        if pp { "✓" } else { "" },
        m.abs_rel,
        m.sq_rel,
        m.rmse,
        m.rmse_log,
        m.a1,
        m.a2,
        m.a3
    )
}

/// Runs `vopyd eval`.
pub fn run(args: Args) -> Result<()> {
    let weights = common::load_weights(&args.weights)?;
    let variant = weights.variant();
    let baseline = weights.baseline_m();
    let shape = args.engine.shape(&weights);
    let mut dataset = Dataset::open(&args.data)?;
    if let Some(root) = &args.depth_root {
        dataset = dataset.with_depth_root(root);
    }
    let frames = dataset.frame_count();
    let mut engine = common::build_engine(&args.engine, weights)?;
    eprintln!(
        "evaluating {variant} ({}) at {shape} on {frames} frames of {}, depth capped to [{MIN_DEPTH_M}, {MAX_DEPTH_M}] m",
        args.weights.display(),
        args.data.display()
    );
    let bar = ProgressBar::new(frames as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} frames  {elapsed} (eta {eta})")
            .expect("valid template"),
    );
    let report = eval::evaluate(
        engine.as_mut(),
        &dataset,
        args.points.into(),
        args.pp,
        baseline,
        &mut || bar.inc(1),
    )?;
    bar.finish_and_clear();
    println!("{TABLE_HEADER}");
    println!("{}", table_row(variant.name(), args.pp, &report));
    eprintln!(
        "{} images evaluated, {} without ground truth skipped",
        report.images, report.skipped
    );
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "weights": args.weights,
            "variant": variant.name(),
            "size": shape.to_string(),
            "pp": args.pp,
            "points": args.points.as_str(),
            "data": args.data,
            "min_depth_m": MIN_DEPTH_M,
            "max_depth_m": MAX_DEPTH_M,
            "images": report.images,
            "skipped": report.skipped,
            "metrics": report.metrics,
        });
        std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
