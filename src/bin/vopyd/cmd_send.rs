//! `vopyd send`: a client that streams a folder of frames to a running
//! `vopyd serve` and writes the maps it gets back.

use crate::common::{self, ImageFile};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Duration;
use vopyd::ipc::header::KIND_DISPARITY;
use vopyd::ipc::{Client, FrameSpec, Status};
use vopyd::prep::{Intrinsics, PixelFormat};

/// Flags of `vopyd send`.
#[derive(clap::Args)]
pub struct Args {
    /// Folder of frames (PNG/JPEG, sent in name order); `STEM.txt` beside a frame holds its VO
    /// points (`x y z` per line), `STEM.pose` a world-to-camera pose making them world points.
    #[arg(long)]
    pub frames: PathBuf,
    /// Camera intrinsics in the frames' pixels: FX,FY,CX,CY.
    #[arg(long, value_parser = common::parse_intrinsics, allow_hyphen_values = true)]
    pub intrinsics: Intrinsics,
    /// Service name of the server.
    #[arg(long, default_value = "vopyd")]
    pub name: String,
    /// Where to write `STEM.depth.npy` (or `STEM.disparity.npy`); default: only print a summary.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// How long to wait for each reply, milliseconds.
    #[arg(long, default_value_t = 10000)]
    pub timeout_ms: u64,
}

/// Frame files of a folder, in name order.
fn frame_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list frames folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("no .png or .jpg frames in {}", dir.display());
    }
    Ok(files)
}

/// Runs `vopyd send`.
pub fn run(args: Args) -> Result<()> {
    crate::cmd_serve::quiet_iceoryx2();
    let files = frame_files(&args.frames)?;
    let mut client = Client::connect(&args.name)?;
    // Replies to someone else's earlier frames are not ours.
    client.drain()?;
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    }
    let mut failed = 0usize;
    for file in &files {
        let stem = file
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("frame")
            .to_string();
        let image = ImageFile::open(file)?;
        let points_path = file.with_file_name(format!("{stem}.txt"));
        let points = if points_path.exists() {
            common::read_points(&points_path)?
        } else {
            Vec::new()
        };
        let pose_path = file.with_file_name(format!("{stem}.pose"));
        let spec = FrameSpec::packed(
            image.width as u32,
            image.height as u32,
            PixelFormat::Rgb8,
            points.len() as u32,
            args.intrinsics,
        );
        let mut frame = client.loan_frame(&spec)?;
        frame.write_image(&image.rgb, image.width * 3)?;
        frame.write_points(&points)?;
        if pose_path.exists() {
            frame.set_world_pose(&common::read_pose(&pose_path)?);
        }
        let seq = client.send(frame)?;
        let Some(reply) = client.receive_for(seq, Duration::from_millis(args.timeout_ms))? else {
            bail!(
                "no reply to {} within {} ms: is `vopyd serve --name {}` running and not overloaded?",
                file.display(),
                args.timeout_ms,
                args.name
            );
        };
        let h = *reply.header();
        match reply.status() {
            Ok(Status::Ok) => {
                let kind = if h.kind == KIND_DISPARITY {
                    "disparity"
                } else {
                    "depth"
                };
                let ms = (h.t_finished_ns.saturating_sub(h.t_received_ns)) as f64 / 1e6;
                eprintln!(
                    "{}: {}x{} {kind}, {} points used, {} rejected, {ms:.1} ms in the server",
                    file.display(),
                    h.height,
                    h.width,
                    h.points_used,
                    h.points_rejected
                );
                if let Some(out) = &args.out {
                    let path = out.join(format!("{stem}.{kind}.npy"));
                    vopyd::npy::write_f32(&path, &[h.height as u64, h.width as u64], reply.data())?;
                }
            }
            status => {
                failed += 1;
                eprintln!(
                    "{}: rejected by the server: {}",
                    file.display(),
                    s_name(status)
                );
            }
        }
    }
    if failed > 0 {
        bail!(
            "{failed} of {} frames were rejected (see above)",
            files.len()
        );
    }
    Ok(())
}

fn s_name(status: Result<Status, i32>) -> String {
    match status {
        Ok(s) => s.to_string(),
        Err(code) => format!("unknown status {code} (newer server?)"),
    }
}
