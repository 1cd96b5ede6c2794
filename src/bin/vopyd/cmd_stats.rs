//! `vopyd stats`: what a running (or stopped) server has counted, from its stats file.

use anyhow::Result;
use std::path::PathBuf;
use vopyd::service::{stats, StatsSnapshot};

/// Flags of `vopyd stats`.
#[derive(clap::Args)]
pub struct Args {
    /// Service name of the server.
    #[arg(long, default_value = "vopyd")]
    pub name: String,
    /// Stats file, when the server was given service.stats_file.
    #[arg(long)]
    pub file: Option<PathBuf>,
    /// Print the JSON record instead of one line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `vopyd stats`.
pub fn run(args: Args) -> Result<()> {
    let path = args
        .file
        .unwrap_or_else(|| stats::default_stats_path(&args.name));
    let snapshot = StatsSnapshot::read(&path).map_err(anyhow::Error::msg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&snapshot)?);
    } else {
        println!(
            "{} (pid {}, {}, up {:.0} s)",
            snapshot.line(),
            snapshot.pid,
            snapshot.state,
            snapshot.uptime_s
        );
    }
    Ok(())
}
