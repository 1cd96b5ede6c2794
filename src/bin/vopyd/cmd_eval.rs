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
    // `--run` exists only with the train feature, and clap panics on a
    // requirement that names a missing argument.
    #[cfg_attr(feature = "train", arg(long, required_unless_present_any = ["points_only", "run"]))]
    #[cfg_attr(
        not(feature = "train"),
        arg(long, required_unless_present = "points_only")
    )]
    pub weights: Option<PathBuf>,
    /// A training run folder: evaluate its last checkpoint with the burn model
    /// it was trained as, ablations included (built with --features train).
    #[cfg(feature = "train")]
    #[arg(long, conflicts_with_all = ["weights", "points_only"])]
    pub run: Option<PathBuf>,
    /// Evaluate the VO points alone, densified with no network: `linear` interpolates
    /// inverse depth over their triangulation (nearest outside it), `nearest` copies the
    /// nearest point. The row a network fed those points must beat.
    #[arg(long, value_enum, conflicts_with_all = ["weights", "pp"])]
    pub points_only: Option<eval::PointsOnly>,
    /// KITTI's separate depth tree (data_depth_annotated), if ground truth lives there.
    #[arg(long)]
    pub depth_root: Option<PathBuf>,
    /// Flip post-processing.
    #[arg(long)]
    pub pp: bool,
    /// Which VO points VOPyD-Net gets (PyD-Net ignores them).
    #[arg(long, value_enum, default_value = "vo_mono")]
    pub points: PointsArg,
    /// Stereo baseline in metres for every frame (default: each sequence's
    /// calibrated one, which is what training rasterised its points with).
    #[arg(long, conflicts_with = "points_only")]
    pub baseline: Option<f32>,
    /// Multiply every VO point's position (so its depth) by S, and score the
    /// prediction divided by S: a network that reads scale from its points
    /// scores as at 1 and keeps a median ratio near 1; one that ignores them
    /// has a median ratio near 1/S.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 1.0,
        conflicts_with = "points_only"
    )]
    pub point_scale: f32,
    #[command(flatten)]
    pub engine: EngineArgs,
    /// Also write the metrics as JSON (with the depth bands of --by-depth).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also print abs rel, bias, RMSE, δ<1.25 and the boundary metric by
    /// ground-truth depth band (0–10, 10–20, 20–40, 40–80 m), pooled over
    /// pixels: where in depth the error is, and which objects' edges are lost.
    #[arg(long)]
    pub by_depth: bool,
    /// Which of a VO network's maps to score as the depth map: its output
    /// (final), the base network's own disparity before the skip module's
    /// correction (base: PyD-Net's D in VOPyD-Net), or the VO branch's
    /// densified map DD, the estimator's input (densified). On the CPU
    /// reference, without --pp: where along the network the points' edges
    /// are lost.
    #[arg(
        long,
        value_enum,
        default_value = "final",
        conflicts_with = "points_only"
    )]
    pub map: eval::NetworkMap,
}

/// The header of the paper's results table, with the boundary metric
/// (docs/training.md, "The boundary metric") beside it.
pub const TABLE_HEADER: &str =
    "| Method | PP | Abs Rel | Sq Rel | RMSE | RMSE log | δ<1.25 | δ<1.25² | δ<1.25³ | Edge R | Edge P | Edge F1 | Edge Abs Rel |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|";

/// One row of the paper's results table.
pub fn table_row(method: &str, pp: bool, r: &EvalReport) -> String {
    let m = &r.metrics;
    let b = &r.boundary;
    format!(
        "| {method} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
        if pp { "✓" } else { "" },
        m.abs_rel,
        m.sq_rel,
        m.rmse,
        m.rmse_log,
        m.a1,
        m.a2,
        m.a3,
        b.recall,
        b.precision,
        b.f1,
        b.edge_abs_rel
    )
}

/// The `--by-depth` table: one row per ground-truth depth band.
fn depth_band_table(r: &EvalReport) -> String {
    let mut table = String::from(
        "| GT depth | pixels | Abs Rel | bias | RMSE | δ<1.25 | GT edges | Edge R | Edge P | Edge F1 | Edge Abs Rel |\n|---|---|---|---|---|---|---|---|---|---|---|",
    );
    for (b, e) in r.by_depth.iter().zip(&r.boundary_by_depth) {
        table += &format!(
            "\n| {:.0}–{:.0} m | {} | {:.3} | {:+.3} | {:.3} | {:.3} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            b.from_m,
            b.to_m,
            b.pixels,
            b.abs_rel,
            b.bias,
            b.rmse,
            b.a1,
            e.gt_edges,
            e.recall,
            e.precision,
            e.f1,
            e.edge_abs_rel
        );
    }
    table
}

fn progress_bar(frames: usize) -> ProgressBar {
    ProgressBar::new(frames as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} frames  {elapsed} (eta {eta})")
            .expect("valid template"),
    )
}

/// Writes `report` as JSON with the settings every evaluation has and the
/// fields of `method` (what was evaluated).
fn write_json(
    path: &std::path::Path,
    args: &Args,
    report: &EvalReport,
    method: serde_json::Value,
) -> Result<()> {
    let mut json = serde_json::json!({
        "points": args.points.as_str(),
        "data": args.data,
        // null: each sequence's calibrated baseline.
        "baseline_m": args.baseline,
        "min_depth_m": MIN_DEPTH_M,
        "max_depth_m": MAX_DEPTH_M,
        "point_scale": args.point_scale,
        "images": report.images,
        "skipped": report.skipped,
        "metrics": report.metrics,
        "median_ratio": report.median_ratio,
        "by_depth": report.by_depth,
        "boundary": report.boundary,
        "boundary_by_depth": report.boundary_by_depth,
    });
    if let (Some(all), serde_json::Value::Object(fields)) = (json.as_object_mut(), method) {
        all.extend(fields);
    }
    std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The dataset `--data` names, with `--depth-root`'s ground truth if given.
fn open_dataset(args: &Args) -> Result<Dataset> {
    let mut dataset = Dataset::open(&args.data)?;
    if let Some(root) = &args.depth_root {
        dataset = dataset.with_depth_root(root);
    }
    Ok(dataset)
}

/// Prints a network's row (`--by-depth`'s table too) and the summary line.
fn print_network_report(args: &Args, method: &str, report: &EvalReport) {
    println!("{TABLE_HEADER}");
    println!("{}", table_row(method, args.pp, report));
    if args.by_depth {
        println!("\n{}", depth_band_table(report));
    }
    eprintln!(
        "{} images evaluated, {} without ground truth skipped; median depth ratio {:.3}{}",
        report.images,
        report.skipped,
        report.median_ratio,
        if args.point_scale == 1.0 {
            String::new()
        } else {
            format!(" with the points scaled by {}", args.point_scale)
        }
    );
}

fn run_points_only(args: &Args, mode: eval::PointsOnly) -> Result<()> {
    if args.engine.refine_edges {
        anyhow::bail!("--refine-edges refines a network's map; --points-only scores the points alone, with no network: drop one of them");
    }
    let dataset = open_dataset(args)?;
    let frames = dataset.frame_count();
    eprintln!(
        "evaluating the {} points alone ({mode:?} densification) on {frames} frames of {}, depth capped to [{MIN_DEPTH_M}, {MAX_DEPTH_M}] m",
        args.points.as_str(),
        args.data.display()
    );
    // The boundary metric is on a network's grid: --size, or the size the
    // networks serve at.
    let grid = args.engine.size.unwrap_or_default();
    let bar = progress_bar(frames);
    let report =
        eval::evaluate_points_only(&dataset, args.points.into(), mode, grid, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    let method = format!(
        "{} points alone ({})",
        args.points.as_str(),
        format!("{mode:?}").to_lowercase()
    );
    println!("{TABLE_HEADER}");
    println!("{}", table_row(&method, false, &report));
    if args.by_depth {
        println!("\n{}", depth_band_table(&report));
    }
    eprintln!(
        "{} images evaluated, {} without ground truth skipped",
        report.images, report.skipped
    );
    if let Some(path) = &args.json {
        write_json(
            path,
            args,
            &report,
            serde_json::json!({ "points_only": mode, "size": grid.to_string() }),
        )?;
    }
    Ok(())
}

/// `vopyd eval --map base|densified`: one of the network's inner maps,
/// scored as if it were the depth map, on the CPU reference.
fn run_network_map(args: &Args) -> Result<()> {
    let map = args.map;
    let refuse = |flag: &str| {
        anyhow::anyhow!(
            "--map {} scores a map inside the network, which only the CPU reference (fp32, without post-processing) exposes: drop {flag}",
            map.name()
        )
    };
    if args.pp {
        return Err(refuse("--pp"));
    }
    if args.engine.refine_edges {
        return Err(refuse("--refine-edges"));
    }
    if args.engine.backend != vopyd::engine::Backend::Cpu {
        return Err(refuse("--backend"));
    }
    if args.engine.precision == vopyd::engine::Precision::Fp16 {
        return Err(refuse("--precision fp16"));
    }
    #[cfg(feature = "train")]
    if args.run.is_some() {
        return Err(refuse(
            "--run and pass --weights RUN/checkpoint/model.safetensors (a run without ablations)",
        ));
    }
    let path = args
        .weights
        .clone()
        .expect("clap requires --weights without --points-only or --run");
    let weights = common::load_weights(&path)?;
    let shape = args.engine.spec().shape_for(&weights);
    let variant = weights.variant();
    let net = vopyd::cpu::CpuNet::new(weights, shape);
    let dataset = open_dataset(args)?;
    let frames = dataset.frame_count();
    eprintln!(
        "evaluating {variant}'s {} map ({}) on the cpu reference at {shape} on {frames} frames of {}, depth capped to [{MIN_DEPTH_M}, {MAX_DEPTH_M}] m",
        map.name(),
        path.display(),
        args.data.display()
    );
    let bar = progress_bar(frames);
    let report = eval::evaluate_network_map(
        &net,
        &dataset,
        args.points.into(),
        args.baseline,
        args.point_scale,
        map,
        &mut || bar.inc(1),
    )?;
    bar.finish_and_clear();
    print_network_report(args, &format!("{variant} ({} map)", map.name()), &report);
    if let Some(json) = &args.json {
        let method = serde_json::json!({
            "weights": path,
            "variant": variant.name(),
            "size": shape.to_string(),
            "pp": false,
            "map": map,
        });
        write_json(json, args, &report, method)?;
    }
    Ok(())
}

/// Runs `vopyd eval`.
pub fn run(args: Args) -> Result<()> {
    if !(args.point_scale.is_finite() && args.point_scale > 0.0) {
        anyhow::bail!(
            "--point-scale must be a positive number, got {}",
            args.point_scale
        );
    }
    if let Some(mode) = args.points_only {
        return run_points_only(&args, mode);
    }
    if args.map != eval::NetworkMap::Final {
        return run_network_map(&args);
    }
    #[cfg(feature = "train")]
    let run_dir = args.run.clone();
    #[cfg(not(feature = "train"))]
    let run_dir: Option<PathBuf> = None;
    let (weights_path, mut engine, ablation) = match &run_dir {
        #[cfg(feature = "train")]
        Some(run) => {
            let path = run.join("checkpoint").join("model.safetensors");
            if args.engine.refine_edges {
                anyhow::bail!("--run scores the network as burn runs it, without edge refinement; to score the run refined, pass --weights {}", path.display());
            }
            let config = vopyd::train::TrainConfig::load(run)?;
            let weights = common::load_weights(&path)?;
            let shape = args.engine.spec().shape_for(&weights);
            let engine: Box<dyn vopyd::engine::Engine> = Box::new(vopyd::train::BurnEngine::new(
                &weights,
                config.ablation,
                shape,
            ));
            (path, engine, Some(config.ablation.describe()))
        }
        _ => {
            let path = args
                .weights
                .clone()
                .expect("clap requires --weights without --points-only or --run");
            let weights = common::load_weights(&path)?;
            let ablation: Option<String> = None;
            (path, common::build_engine(&args.engine, weights)?, ablation)
        }
    };
    let (shape, variant) = engine.model();
    let dataset = open_dataset(&args)?;
    let frames = dataset.frame_count();
    eprintln!(
        "evaluating {variant} ({}) on {} at {shape}{} on {frames} frames of {}, depth capped to [{MIN_DEPTH_M}, {MAX_DEPTH_M}] m",
        weights_path.display(),
        engine.info().backend,
        common::post_steps(false, engine.info().refine_edges),
        args.data.display()
    );
    let bar = progress_bar(frames);
    let report = eval::evaluate(
        engine.as_mut(),
        &dataset,
        args.points.into(),
        args.pp,
        args.baseline,
        args.point_scale,
        &mut || bar.inc(1),
    )?;
    bar.finish_and_clear();
    let method = match &ablation {
        Some(a) => format!("{variant} ({a})"),
        None => variant.name().to_string(),
    };
    print_network_report(&args, &method, &report);
    if let Some(path) = &args.json {
        let method = serde_json::json!({
            "weights": weights_path,
            "variant": variant.name(),
            "size": shape.to_string(),
            "pp": args.pp,
            "refine_edges": engine.info().refine_edges,
            "ablation": ablation,
            "map": args.map,
        });
        write_json(path, &args, &report, method)?;
    }
    Ok(())
}
