//! Draws round 4's learning curves for issue 28: validation edge F1 (the
//! boundary metric of docs/training.md) against images seen, one panel per
//! validation set, from the `val.csv` of every round-4 run carried in
//! models/round4/, with the floor (0.3), the target (0.5) and the scores of
//! the models round 4 started from as reference lines: whether the gap is
//! closing is then a glance.
//!
//! `cargo run --example edge_curve --features charts -- [ROUND4_DIR] [OUT.png]`;
//! with no arguments it reads models/round4 and writes docs/img/edge_curve.png.

use anyhow::{bail, Context};
use std::path::PathBuf;
use vopyd::chart::{self, LegendCorner, LineChart, Series};

/// Validation edge F1 on val3 and val4 of the models round 4 started from
/// (`vopyd eval --points vo_mono`, each at its own size: VOPyD-Net 256×512,
/// PyD-Net 128×256), the "shipped (0)" rows of
/// docs/results/2026-12-23-round4.md.
const STARTS: [(&str, [f64; 2]); 2] = [
    ("round 3's VOPyD-Net (round 4's start)", [0.110, 0.096]),
    ("round 2's PyD-Net (round 4's start)", [0.043, 0.056]),
];

/// One run's (images seen, [val3, val4] edge F1) per checkpoint.
fn read_run(dir: &std::path::Path) -> anyhow::Result<Vec<(f64, [f64; 2])>> {
    let config: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("config.json"))
            .with_context(|| format!("cannot read {}/config.json", dir.display()))?,
    )?;
    let batch = config["batch"]
        .as_f64()
        .with_context(|| format!("{}/config.json has no batch", dir.display()))?;
    let path = dir.join("val.csv");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{} has no {name} column", path.display()))
    };
    let (step, set, f1) = (column("step")?, column("set")?, column("edge_f1")?);
    let mut points: Vec<(f64, [f64; 2])> = Vec::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let parse = |k: usize| -> anyhow::Result<f64> {
            fields
                .get(k)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{}:{}: no number in column {k}", path.display(), i + 2))
        };
        let images = parse(step)? * batch;
        let which = match fields.get(set) {
            Some(s) if s.ends_with("val3") => 0,
            Some(s) if s.ends_with("val4") => 1,
            other => bail!(
                "{}:{}: set {other:?} is neither val3 nor val4",
                path.display(),
                i + 2
            ),
        };
        match points.last_mut() {
            Some((x, y)) if *x == images => y[which] = parse(f1)?,
            _ => {
                let mut y = [f64::NAN; 2];
                y[which] = parse(f1)?;
                points.push((images, y));
            }
        }
    }
    Ok(points)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let root = PathBuf::from(args.next().unwrap_or_else(|| "models/round4".into()));
    let out = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "docs/img/edge_curve.png".into()),
    );
    let mut runs = Vec::new();
    for entry in
        std::fs::read_dir(&root).with_context(|| format!("cannot read {}", root.display()))?
    {
        let dir = entry?.path();
        if dir.join("val.csv").is_file() {
            let name = dir
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            runs.push((name, read_run(&dir)?));
        }
    }
    if runs.is_empty() {
        bail!("no run with a val.csv under {}", root.display());
    }
    runs.sort_by(|a, b| a.0.cmp(&b.0));
    let most = runs
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.0))
        .fold(0.0f64, f64::max);
    let flat = |name: &str, y: f64| Series::new(name, vec![(0.0, y), (most, y)]);
    let mut panels = Vec::new();
    for (set, title) in ["val3 (world 2, KITTI rig)", "val4 (world 2, varied rigs)"]
        .iter()
        .enumerate()
    {
        let mut series: Vec<Series> = runs
            .iter()
            .map(|(name, points)| {
                let points = points
                    .iter()
                    .filter(|(_, y)| y[set].is_finite())
                    .map(|(x, y)| (*x, y[set]))
                    .collect();
                Series::new(name.clone(), points)
            })
            .collect();
        series.extend(STARTS.iter().map(|(name, y)| flat(name, y[set])));
        series.push(flat("floor (0.3)", 0.3));
        series.push(flat("target (0.5)", 0.5));
        let spec = LineChart {
            title: format!("{title}: edge F1, vo_mono points"),
            x_label: "images seen in round 4 (256×512)".into(),
            y_label: "boundary F1 (higher is better)".into(),
            legend: LegendCorner::Below,
            height: 700,
            ..LineChart::default()
        };
        panels.push(chart::line_chart(&spec, &series)?);
    }
    chart::save_png(&chart::stack(&panels), &out)?;
    println!(
        "wrote {} from {} runs under {}",
        out.display(),
        runs.len(),
        root.display()
    );
    Ok(())
}
