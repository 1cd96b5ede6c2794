//! The bench chart: FPS per configuration, and the per-dispatch GPU time of
//! the first GPU configuration (or a note saying why there is none).

use super::report::MatrixReport;
use anyhow::Result;
use std::path::Path;
use vopyd::chart::{self, BarChart};

/// Chart width, pixels.
pub const WIDTH: u32 = 900;

/// The label of a configuration in the chart.
fn label(r: &super::report::Record) -> String {
    format!(
        "{} {} {}{}",
        r.method,
        r.backend,
        r.precision,
        if r.pp { " PP" } else { "" }
    )
}

fn layers(report: &MatrixReport) -> Option<(&super::report::Record, &[(String, f64)])> {
    report.configurations.iter().find_map(|r| {
        r.gpu
            .as_ref()
            .filter(|g| !g.layers_ms.is_empty())
            .map(|g| (r, g.layers_ms.as_slice()))
    })
}

/// Height of the note panel drawn when no GPU configuration ran.
const NOTE_HEIGHT: u32 = 140;

/// The figure is `WIDTH` wide and `BarChart::height_for(configurations)` plus
/// this high (tests/cli.rs checks the PNG's size against it).
fn layers_height(report: &MatrixReport) -> u32 {
    layers(report).map_or(NOTE_HEIGHT, |(_, l)| BarChart::height_for(l.len()))
}

/// Draws the figure and writes it to `path` as PNG.
pub fn write(report: &MatrixReport, path: &Path) -> Result<()> {
    let fps: Vec<(String, f64)> = report
        .configurations
        .iter()
        .map(|r| (label(r), r.fps))
        .collect();
    let first = &report.configurations[0];
    let top = chart::bar_chart(
        &BarChart {
            title: format!(
                "FPS per configuration, {}x{}, {} frames",
                first.height, first.width, first.frames
            ),
            value_label: format!(
                "FPS (1000 / mean latency) on {}",
                report.machine.description
            ),
            width: WIDTH,
            height: BarChart::height_for(fps.len()),
        },
        &fps,
    )?;
    let bottom = match layers(report) {
        Some((r, layers)) => chart::bar_chart(
            &BarChart {
                title: format!("GPU time per dispatch, last frame of {}", label(r)),
                value_label: "ms (Vulkan timestamps)".into(),
                width: WIDTH,
                height: layers_height(report),
            },
            layers,
        )?,
        None => chart::message_panel(
            "GPU time per dispatch",
            "no GPU configuration ran (add --backend gpu for per-dispatch GPU times)",
            WIDTH,
            layers_height(report),
        )?,
    };
    chart::save_png(&chart::stack(&[top, bottom]), path)?;
    Ok(())
}
