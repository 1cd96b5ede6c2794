//! `vopyd devices`: the Vulkan devices `--backend gpu` can use, and their fp16 features.

use anyhow::Result;
use vopyd::gpu;

/// Flags of `vopyd devices` (none yet).
#[derive(clap::Args)]
pub struct Args {}

/// Runs `vopyd devices`.
pub fn run(_args: Args) -> Result<()> {
    let devices = gpu::list_devices()?;
    if devices.is_empty() {
        println!("no Vulkan devices (install a driver; `mesa-vulkan-drivers` provides lavapipe)");
        return Ok(());
    }
    println!(
        "{:<3} {:<40} {:<10} {:<8} {:<13} {:<14} usable",
        "#", "name", "kind", "vulkan", "shaderFloat16", "storage16bit"
    );
    for d in &devices {
        println!(
            "{:<3} {:<40} {:<10} {:<8} {:<13} {:<14} {}",
            d.index,
            d.name,
            d.kind,
            d.api_version,
            yes(d.shader_float16),
            yes(d.storage_buffer_16bit),
            yes(d.usable)
        );
    }
    let default = devices
        .iter()
        .filter(|d| d.usable)
        .min_by_key(|d| (gpu::device::rank(d), d.index));
    if let Some(d) = default {
        println!(
            "default: {} ({}); --precision auto runs {}",
            d.index,
            d.name,
            if d.shader_float16 && d.storage_buffer_16bit {
                "fp16"
            } else {
                "fp32"
            }
        );
    }
    Ok(())
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}
