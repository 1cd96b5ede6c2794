//! The picture a person looks at: the frame with its VO points drawn on it,
//! above the colour-mapped depth.

use crate::prep::{FrameView, Intrinsics, PointsFrame};
use glam::{Vec3, Vec4};
use image::{Rgb, RgbImage};

/// Colour of a depth on the turbo map: near is red, far is blue, in inverse depth so near detail shows.
pub fn depth_colour(depth_m: f32, max_depth_m: f32, min_depth_m: f32) -> Rgb<u8> {
    let inv = 1.0 / depth_m.clamp(min_depth_m, max_depth_m);
    let (lo, hi) = (1.0 / max_depth_m, 1.0 / min_depth_m);
    let t = ((inv - lo) / (hi - lo)).clamp(0.0, 1.0) as f64;
    let c = colorous::TURBO.eval_continuous(t);
    Rgb([c.r, c.g, c.b])
}

/// Nearest depth shown at full colour in the pictures.
pub const MIN_SHOWN_DEPTH_M: f32 = 2.0;

/// Builds the picture: the frame resized to the network width, the VO points as
/// small dots coloured by depth, and below it the depth map (`h × w`, metres).
#[allow(clippy::too_many_arguments)]
pub fn depth_picture(
    frame: &FrameView<'_>,
    points: &[Vec3],
    points_frame: PointsFrame,
    k: &Intrinsics,
    depth: &[f32],
    h: usize,
    w: usize,
    max_depth_m: f32,
) -> RgbImage {
    let scale_x = w as f32 / frame.width() as f32;
    let top_h = ((frame.height() as f32 * scale_x).round() as usize).max(1);
    let mut img = RgbImage::new(w as u32, (top_h + h) as u32);
    // Frame: nearest-neighbour is enough for a preview.
    for y in 0..top_h {
        let sy = ((y as f32 + 0.5) / scale_x) as usize;
        for x in 0..w {
            let sx = ((x as f32 + 0.5) / scale_x) as usize;
            let p = frame.rgb(sx.min(frame.width() - 1), sy.min(frame.height() - 1));
            img.put_pixel(x as u32, y as u32, Rgb(p));
        }
    }
    for p in points {
        let c = match points_frame {
            PointsFrame::Camera => *p,
            PointsFrame::World(t) => (t * Vec4::new(p.x, p.y, p.z, 1.0)).truncate(),
        };
        if !c.is_finite() || c.z <= 0.0 {
            continue;
        }
        let u = (k.fx * c.x / c.z + k.cx + 0.5) * scale_x;
        let v = (k.fy * c.y / c.z + k.cy + 0.5) * scale_x;
        let colour = depth_colour(c.z, max_depth_m, MIN_SHOWN_DEPTH_M);
        for dy in -1i32..=1 {
            for dx in -1i32..=1 {
                let (x, y) = (u as i32 + dx, v as i32 + dy);
                if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < top_h {
                    img.put_pixel(x as u32, y as u32, colour);
                }
            }
        }
    }
    for y in 0..h {
        for x in 0..w {
            let colour = depth_colour(depth[y * w + x], max_depth_m, MIN_SHOWN_DEPTH_M);
            img.put_pixel(x as u32, (top_h + y) as u32, colour);
        }
    }
    img
}
