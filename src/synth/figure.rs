//! A picture of one frame for documentation and eyeballing: the left image,
//! its ground-truth depth colour-mapped, and the VO points drawn on the
//! image, stacked vertically.

/// Colour of a depth for the pictures: turbo on inverse depth, so near
/// structure gets most of the colour range (as disparity maps are shown).
pub fn depth_color(z: f32, z_min: f32, z_max: f32) -> [u8; 3] {
    if z.is_nan() || z <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((1.0 / z - 1.0 / z_max) / (1.0 / z_min - 1.0 / z_max)).clamp(0.0, 1.0);
    let c = colorous::TURBO.eval_continuous(t as f64);
    [c.r, c.g, c.b]
}

/// Stacks image, depth and points into one RGB picture of `width` ×
/// 3·`height`. `points` are (u, v, z): pixel position and depth.
pub fn compose(
    rgb: &[u8],
    depth: &[f32],
    width: usize,
    height: usize,
    points: &[(f64, f64, f64)],
) -> Vec<u8> {
    let (z_min, z_max) = (3.0f32, 80.0f32);
    let mut out = Vec::with_capacity(rgb.len() * 3);
    out.extend_from_slice(rgb);
    for &z in depth {
        out.extend_from_slice(&depth_color(z, z_min, z_max));
    }
    // Darkened image under the points so their colours stand out.
    let base = out.len();
    out.extend(rgb.iter().map(|&c| (c as u32 * 6 / 10) as u8));
    for &(u, v, z) in points {
        let (cu, cv) = ((u + 0.5).floor() as i64, (v + 0.5).floor() as i64);
        let c = depth_color(z as f32, z_min, z_max);
        for dy in -1..=1i64 {
            for dx in -1..=1i64 {
                let (x, y) = (cu + dx, cv + dy);
                if x >= 0 && y >= 0 && (x as usize) < width && (y as usize) < height {
                    let i = base + (y as usize * width + x as usize) * 3;
                    out[i..i + 3].copy_from_slice(&c);
                }
            }
        }
    }
    out
}
