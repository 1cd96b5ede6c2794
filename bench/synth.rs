//! Rendering speed of `vopyd synth`: frames per second at 1242×375 with 4
//! samples per pixel, median over several frames of one sequence. A frame is
//! both views, the ground-truth depth and the VO points; PNG encoding is
//! timed separately because it is not part of the rendering.
//!
//! `cargo bench --bench synth [-- FRAMES]`

use std::time::Instant;
use vopyd::synth::{SequenceRenderer, SynthConfig};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let frames: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(9);
    let mut cfg = SynthConfig::new(1242, 375);
    cfg.samples = 4;
    cfg.frames = frames + 1;
    let r = SequenceRenderer::new(&cfg, 0);
    let _warm = r.render(0);
    let (mut render_s, mut png_s) = (Vec::new(), Vec::new());
    let dir = std::env::temp_dir().join(format!("vopyd-bench-synth-{}", std::process::id()));
    for f in 1..=frames {
        let t = Instant::now();
        let fr = r.render(f);
        render_s.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        vopyd::synth::write_frame(&dir, f, &fr, 0).expect("write to the temp folder");
        png_s.push(t.elapsed().as_secs_f64());
    }
    let _ = std::fs::remove_dir_all(&dir);
    let (mr, mp) = (median(&mut render_s), median(&mut png_s));
    println!(
        "synth 1242x375, 4 samples, {} threads: render {:.1} ms/frame = {:.2} frames/s; \
         writing PNGs+points {:.1} ms/frame; together {:.2} frames/s (median of {frames})",
        rayon::current_num_threads(),
        mr * 1e3,
        1.0 / mr,
        mp * 1e3,
        1.0 / (mr + mp),
    );
}
