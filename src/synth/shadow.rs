//! Sun shadows from a shadow map.
//!
//! Real streets are full of hard sun shadows, and a depth network trained
//! without them would read every shadow edge in KITTI as geometry. Tracing a
//! shadow ray per sample would cost more than the image itself, so the
//! objects are instead ray cast once per frame along the sun direction into
//! an orthographic depth map (about 10 cm texels over the region the camera
//! sees), which both views then look up. Shadows depend only on the scene,
//! never on the viewpoint, so the stereo pair stays consistent.

use super::math::{floor, V3};
use super::scene::Scene;
use rayon::prelude::*;

/// Texel size in metres.
const TEXEL: f64 = 0.1;
/// Texels are never more than this many (memory and time cap).
const MAX_TEXELS: f64 = 4.0e6;
/// How far a receiver must lie beyond the first surface along the sun ray
/// to be shadowed; keeps lit faces from shadowing themselves.
const BIAS: f64 = 0.12;
const TILE: usize = 16;

/// Depth along the sun's rays of the first object surface, on a grid
/// across them.
#[derive(Clone, Debug)]
pub struct ShadowMap {
    ex: V3,
    ey: V3,
    w: V3,
    s0: f64,
    t0: f64,
    texel: f64,
    nx: usize,
    ny: usize,
    depth: Vec<f32>,
}

impl ShadowMap {
    /// Builds the map for the box `lo`..`hi` (street frame) that the
    /// receivers lie in; every object of the scene can cast into it.
    pub fn build(scene: &Scene, lo: V3, hi: V3) -> ShadowMap {
        let w = -scene.lighting.sun_dir.normalize(); // direction light travels
        let a = if w.z.abs() < 0.9 {
            V3::new(0.0, 0.0, 1.0)
        } else {
            V3::new(1.0, 0.0, 0.0)
        };
        let ex = a.cross(w).normalize();
        let ey = w.cross(ex);
        let top = scene
            .objects
            .iter()
            .fold(lo.y, |m, o| m.min(o.bounds.0.y))
            .min(lo.y);
        let (lo, hi) = (V3::new(lo.x, top - 1.0, lo.z), hi);
        let corner = |i: usize| {
            V3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
        };
        let (mut s0, mut s1, mut t0, mut t1, mut w0) =
            (f64::MAX, f64::MIN, f64::MAX, f64::MIN, f64::MAX);
        for i in 0..8 {
            let p = corner(i);
            s0 = s0.min(p.dot(ex));
            s1 = s1.max(p.dot(ex));
            t0 = t0.min(p.dot(ey));
            t1 = t1.max(p.dot(ey));
            w0 = w0.min(p.dot(w));
        }
        let mut texel = TEXEL;
        let area = (s1 - s0) * (t1 - t0);
        if area / (texel * texel) > MAX_TEXELS {
            texel = (area / MAX_TEXELS).sqrt();
        }
        let nx = ((s1 - s0) / texel) as usize + 2;
        let ny = ((t1 - t0) / texel) as usize + 2;
        // Screen-space culling as for the camera, in the map's grid.
        let (tnx, tny) = (nx.div_ceil(TILE), ny.div_ceil(TILE));
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); tnx * tny];
        for (i, o) in scene.objects.iter().enumerate() {
            let (b0, b1) = o.bounds;
            let (mut os0, mut os1, mut ot0, mut ot1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for k in 0..8 {
                let p = V3::new(
                    if k & 1 == 0 { b0.x } else { b1.x },
                    if k & 2 == 0 { b0.y } else { b1.y },
                    if k & 4 == 0 { b0.z } else { b1.z },
                );
                os0 = os0.min(p.dot(ex));
                os1 = os1.max(p.dot(ex));
                ot0 = ot0.min(p.dot(ey));
                ot1 = ot1.max(p.dot(ey));
            }
            let gx0 = ((os0 - s0) / texel - 1.0).max(0.0);
            let gx1 = ((os1 - s0) / texel + 1.0).min(nx as f64 - 1.0);
            let gy0 = ((ot0 - t0) / texel - 1.0).max(0.0);
            let gy1 = ((ot1 - t0) / texel + 1.0).min(ny as f64 - 1.0);
            if gx0 > gx1 || gy0 > gy1 {
                continue;
            }
            for ty in gy0 as usize / TILE..=gy1 as usize / TILE {
                for tx in gx0 as usize / TILE..=gx1 as usize / TILE {
                    lists[ty * tnx + tx].push(i as u32);
                }
            }
        }
        // Start every ray before the first object it could meet, including
        // objects outside the region that cast into it.
        let w_first = scene
            .objects
            .iter()
            .flat_map(|o| {
                let (b0, b1) = o.bounds;
                (0..8).map(move |k| {
                    V3::new(
                        if k & 1 == 0 { b0.x } else { b1.x },
                        if k & 2 == 0 { b0.y } else { b1.y },
                        if k & 4 == 0 { b0.z } else { b1.z },
                    )
                })
            })
            .fold(w0, |m, p| m.min(p.dot(w)));
        let mut depth = vec![f32::INFINITY; nx * ny];
        let start = w_first - 1.0;
        depth.par_chunks_mut(nx).enumerate().for_each(|(gy, row)| {
            let t = t0 + gy as f64 * texel;
            for (gx, d) in row.iter_mut().enumerate() {
                let s = s0 + gx as f64 * texel;
                let o = ex * s + ey * t + w * start;
                let mut best = f64::INFINITY;
                for &i in &lists[(gy / TILE) * tnx + gx / TILE] {
                    if let Some(h) = scene.objects[i as usize].intersect(o, w, 0.0, best) {
                        best = h.t;
                    }
                }
                *d = (start + best) as f32;
            }
        });
        ShadowMap {
            ex,
            ey,
            w,
            s0,
            t0,
            texel,
            nx,
            ny,
            depth,
        }
    }

    /// Fraction of sunlight reaching point `p`, 0..1: the 2×2 nearest map
    /// tests blended bilinearly, which softens the edges over one texel.
    pub fn visibility(&self, p: V3) -> f32 {
        let gx = (p.dot(self.ex) - self.s0) / self.texel;
        let gy = (p.dot(self.ey) - self.t0) / self.texel;
        if gx < 0.0 || gy < 0.0 || gx >= (self.nx - 1) as f64 || gy >= (self.ny - 1) as f64 {
            return 1.0;
        }
        let (fx, fy) = (floor(gx), floor(gy));
        let (ix, iy) = (fx as usize, fy as usize);
        let (ax, ay) = ((gx - fx) as f32, (gy - fy) as f32);
        let dp = p.dot(self.w) - BIAS;
        let lit = |x: usize, y: usize| {
            if (self.depth[y * self.nx + x] as f64) < dp {
                0.0f32
            } else {
                1.0
            }
        };
        let top = lit(ix, iy) * (1.0 - ax) + lit(ix + 1, iy) * ax;
        let bottom = lit(ix, iy + 1) * (1.0 - ax) + lit(ix + 1, iy + 1) * ax;
        top * (1.0 - ay) + bottom * ay
    }
}
