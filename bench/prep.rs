//! Preprocessing alone: a KITTI-sized 1242×375 frame resized to the
//! network's input (area averaging), in every pixel format, and 600 VO points
//! rasterised at half resolution; and the CPU's half of the reply's map at
//! the frame's size (`post::finish_map`, what the CPU engine runs after the
//! network and the GPU engine runs as kernels/camera_map.comp). Medians of 9
//! runs, in one process.
//!
//!   cargo bench --bench prep                 # on all cores
//!   RAYON_NUM_THREADS=1 cargo bench --bench prep
use std::time::Instant;
use vopyd::engine::{DepthParams, MapKind, MapRequest, Prediction};
use vopyd::model::spec::Shape;
use vopyd::prep::{rasterize, FrameResizer, FrameView, Intrinsics, PixelFormat, PointsFrame};

fn median_ms(f: &mut dyn FnMut()) -> f64 {
    f();
    let mut times: Vec<f64> = (0..9)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..10 {
                f();
            }
            start.elapsed().as_secs_f64() * 1e2
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[4]
}

fn main() {
    let (cam_w, cam_h) = (1242, 375);
    println!(
        "prep of a {cam_w}×{cam_h} frame, {} rayon threads, ms (median of 9 × 10 calls)",
        rayon::current_num_threads()
    );
    for (h, w) in [(256, 512), (128, 256)] {
        let shape = Shape::new(h, w).expect("a valid shape");
        for format in [PixelFormat::Rgb8, PixelFormat::Bgra8, PixelFormat::Gray8] {
            let bpp = format.bytes_per_pixel();
            let data: Vec<u8> = (0..cam_w * cam_h * bpp)
                .map(|i| (i * 7 % 251) as u8)
                .collect();
            let frame =
                FrameView::new(&data, cam_w, cam_h, cam_w * bpp, format).expect("a valid frame");
            let mut resizer = FrameResizer::default();
            let mut out = Vec::new();
            let ms = median_ms(&mut || resizer.run(&frame, shape, &mut out));
            println!("  resize {format:?} to {w}×{h}: {ms:.3}");
        }
        let k = Intrinsics {
            fx: 721.5,
            fy: 721.5,
            cx: 609.6,
            cy: 172.9,
        };
        let points: Vec<glam::Vec3> = (0..600)
            .map(|i| {
                let t = i as f32;
                glam::Vec3::new(
                    (t * 0.37).sin() * 10.0,
                    (t * 0.11).cos() * 2.0,
                    4.0 + (t * 0.07) % 40.0,
                )
            })
            .collect();
        let mut grid = Vec::new();
        let ms = median_ms(&mut || {
            rasterize(
                &points,
                PointsFrame::Camera,
                &k,
                cam_w,
                cam_h,
                h / 2,
                w / 2,
                0.54,
                &mut grid,
            );
        });
        println!("  rasterise 600 points at {}×{}: {ms:.3}", w / 2, h / 2);
        let disparity: Vec<f32> = (0..h * w).map(|i| 0.001 + (i % 97) as f32 * 1e-3).collect();
        let net = Prediction {
            depth: disparity.iter().map(|d| 0.3 / d).collect(),
            disparity,
        };
        let depth = DepthParams {
            scale: 0.3,
            max_depth_m: 80.0,
        };
        for rep118 in [false, true] {
            let map = MapRequest {
                kind: MapKind::Depth,
                rep118,
                grid: (cam_h, cam_w),
            };
            let mut dst = vec![0.0; map.len()];
            // finish_map marks in place: each call starts from the network's
            // disparity again (a 0.5 MB copy, counted in the time).
            let mut scratch = net.clone();
            let ms = median_ms(&mut || {
                scratch.disparity.copy_from_slice(&net.disparity);
                vopyd::post::finish_map(&mut scratch, (h, w), &map, &depth, &mut dst);
            });
            let what = if rep118 {
                "REP 118 depth"
            } else {
                "clamped depth"
            };
            println!("  {what} from {w}×{h} to {cam_w}×{cam_h}: {ms:.3}");
        }
    }
}
