//! Writes the documentation picture of a synthetic frame: image, ground-truth
//! depth and mono VO points, stacked vertically.
//!
//! `cargo run --example synth_figure -- [DATASET_DIR] [OUT.png] [FRAME_INDEX]`;
//! with no arguments it reads frame 0 of the shipped sample and writes
//! docs/img/synth_sample.png.

use std::path::PathBuf;
use vopyd::dataset::Dataset;
use vopyd::synth::figure;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let root = PathBuf::from(args.next().unwrap_or_else(|| "examples/data/sample".into()));
    let out = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "docs/img/synth_sample.png".into()),
    );
    let i: usize = args.next().map_or(Ok(0), |a| a.parse())?;
    let ds = Dataset::open(&root)?;
    let seq = ds
        .sequences
        .first()
        .expect("Dataset::open fails when there are none");
    let img = seq.left(i)?;
    let depth = seq.gt_depth(i)?.ok_or_else(|| {
        anyhow::anyhow!("{}: frame {i} has no ground-truth depth", seq.dir.display())
    })?;
    let pts = seq.vo_stereo(i)?.unwrap_or_default();
    let c = &seq.calib;
    let uvz: Vec<(f64, f64, f64)> = pts
        .iter()
        .filter(|p| p[2] > 0.0)
        .map(|p| {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            (c.fx * x / z + c.cx, c.fy * y / z + c.cy, z)
        })
        .collect();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let pic = figure::compose(img.as_raw(), &depth.data, w, h, &uvz);
    // The image crate's default PNG level: smaller than synth's fast one,
    // which matters more for a picture in the repository than speed.
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    image::save_buffer(
        &out,
        &pic,
        w as u32,
        3 * h as u32,
        image::ExtendedColorType::Rgb8,
    )?;
    println!("wrote {} ({} points)", out.display(), uvz.len());
    Ok(())
}
