//! Ray casting: one view of a scene through a pinhole camera, with K
//! anti-aliasing samples per pixel and, for the left view, the depth of the
//! ray through each pixel centre.
//!
//! Culling is done in screen space: each object's bounding box is projected
//! (clipped against the near plane) and listed in the 8×8-pixel tiles it
//! covers, so a ray only tests the handful of objects that can be in its
//! pixel. Rows are rendered in parallel; every pixel is a pure function of
//! the scene and its own seed, so the thread schedule never shows.

use super::math::{floor, Pose, V3};
use super::rig::Intrinsics;
use super::rng::{hash, mix64, tag};
use super::scene::{Hit, Scene};
use super::shadow::ShadowMap;
use super::texture::{fbm2, Rgb};
use rayon::prelude::*;
use std::sync::OnceLock;

const TILE: usize = 8;
const NEAR: f64 = 0.05;

/// A rendered view.
#[derive(Clone, Debug)]
pub struct View {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// sRGB bytes, row-major, 3 per pixel.
    pub rgb: Vec<u8>,
    /// Depth (camera z, metres) of the ray through each pixel centre; 0 where
    /// the ray hits only sky. Empty unless depth was asked for.
    pub depth: Vec<f32>,
}

/// Where and what a view renders.
#[derive(Clone, Copy, Debug)]
pub struct ViewSpec {
    /// Camera-to-world pose.
    pub pose: Pose,
    /// Intrinsics and image size.
    pub intr: Intrinsics,
    /// Anti-aliasing samples per pixel (1 = pixel centre only).
    pub samples: u32,
    /// Seed of the pixel jitter: (seed, sequence, frame, view).
    pub seed: [u64; 4],
    /// Whether to also trace the centre ray for ground-truth depth.
    pub depth: bool,
}

struct Tiles {
    nx: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

/// Screen-space bounds (u0, u1, v0, v1) of a world AABB, or None when it
/// lies entirely behind the near plane. Corners behind it are replaced by
/// where the box edges cross it, which keeps the bound tight for the long
/// facades that extend behind the camera.
fn screen_rect(lo: V3, hi: V3, w2c: &Pose, k: &Intrinsics) -> Option<(f64, f64, f64, f64)> {
    let mut c = [V3::default(); 8];
    for (i, ci) in c.iter_mut().enumerate() {
        let p = V3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        );
        *ci = w2c.point(p);
    }
    let mut r = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut any = false;
    let mut add = |p: V3| {
        let (u, v) = k.project(p);
        r.0 = r.0.min(u);
        r.1 = r.1.max(u);
        r.2 = r.2.min(v);
        r.3 = r.3.max(v);
        any = true;
    };
    for p in &c {
        if p.z >= NEAR {
            add(*p);
        }
    }
    for i in 0..8usize {
        for bit in [1usize, 2, 4] {
            let j = i | bit;
            if j == i {
                continue;
            }
            let (a, b) = (c[i], c[j]);
            if (a.z < NEAR) != (b.z < NEAR) {
                let s = (NEAR - a.z) / (b.z - a.z);
                add(a + (b - a) * s);
            }
        }
    }
    if any {
        Some(r)
    } else {
        None
    }
}

fn build_tiles(scene: &Scene, pose: &Pose, k: &Intrinsics) -> Tiles {
    let w2c = pose.inverse();
    let nx = k.width.div_ceil(TILE);
    let ny = k.height.div_ceil(TILE);
    let mut rects = Vec::with_capacity(scene.objects.len());
    let mut count = vec![0u32; nx * ny + 1];
    for (i, o) in scene.objects.iter().enumerate() {
        let Some((u0, u1, v0, v1)) = screen_rect(o.bounds.0, o.bounds.1, &w2c, k) else {
            continue;
        };
        // A sample of pixel i lies in [i - 0.5, i + 0.5]; one extra pixel of
        // margin absorbs rounding.
        let px0 = (u0 - 1.5).max(0.0);
        let px1 = (u1 + 1.5).min(k.width as f64 - 1.0);
        let py0 = (v0 - 1.5).max(0.0);
        let py1 = (v1 + 1.5).min(k.height as f64 - 1.0);
        if px0 > px1 || py0 > py1 {
            continue;
        }
        let (tx0, tx1) = (px0 as usize / TILE, px1 as usize / TILE);
        let (ty0, ty1) = (py0 as usize / TILE, py1 as usize / TILE);
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                count[ty * nx + tx + 1] += 1;
            }
        }
        rects.push((i as u32, tx0, tx1, ty0, ty1));
    }
    for t in 1..count.len() {
        count[t] += count[t - 1];
    }
    let mut fill = count.clone();
    let mut items = vec![0u32; count[nx * ny] as usize];
    for &(i, tx0, tx1, ty0, ty1) in &rects {
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                let t = ty * nx + tx;
                items[fill[t] as usize] = i;
                fill[t] += 1;
            }
        }
    }
    Tiles {
        nx,
        start: count,
        items,
    }
}

/// Nearest hit of a ray against the ground and the listed objects.
pub fn trace(scene: &Scene, candidates: &[u32], o: V3, d: V3) -> Option<Hit> {
    let mut best = scene
        .ground
        .as_ref()
        .and_then(|g| g.intersect(o, d, f64::INFINITY));
    let mut t_max = best.map_or(f64::INFINITY, |h| h.t);
    for &i in candidates {
        if let Some(h) = scene.objects[i as usize].intersect(o, d, NEAR * 0.5, t_max) {
            t_max = h.t;
            best = Some(h);
        }
    }
    best
}

fn sky(scene: &Scene, d: V3) -> Rgb {
    let l = &scene.lighting;
    let n = d.normalize();
    let up = -n.y;
    if up <= 0.0 {
        return l.horizon;
    }
    let t = up.sqrt() as f32;
    let mut c: Rgb = std::array::from_fn(|i| l.horizon[i] + (l.zenith[i] - l.horizon[i]) * t);
    // Clouds on a plane high above, looked up by direction only, so the sky
    // has texture but no parallax (it is at infinity).
    let (cx, cz) = (n.x / (up + 0.05), n.z / (up + 0.05));
    let cl = fbm2(cx * 2.0, cz * 2.0, 4, l.cloud_seed);
    let a = ((cl - (1.0 - l.clouds)) * 2.5).clamp(0.0, 0.85) as f32;
    for ci in c.iter_mut() {
        *ci += (0.92 - *ci) * a;
    }
    c
}

fn shade(scene: &Scene, h: &Hit, o: V3, d: V3, shadow: Option<&ShadowMap>) -> Rgb {
    let l = &scene.lighting;
    let dist = h.t * d.length();
    let mut sp = h.sp;
    sp.footprint = dist;
    let albedo = h.material.albedo(&sp);
    let mut n = h.normal;
    if n.dot(d) > 0.0 {
        n = -n;
    }
    let mut lambert = n.dot(l.sun_dir).max(0.0) as f32;
    if lambert > 0.0 {
        if let Some(m) = shadow {
            lambert *= m.visibility(o + d * h.t);
        }
    }
    let hemi = (0.5 - 0.5 * n.y) as f32;
    let light = l.ambient * (0.6 + 0.4 * hemi) + l.sun * lambert;
    let fog = libm::exp(-dist * l.fog_density) as f32;
    let mut c = [0.0f32; 3];
    for i in 0..3 {
        c[i] = albedo[i] * light * fog + l.fog_color[i] * (1.0 - fog);
    }
    c
}

fn srgb_lut() -> &'static [u8; 4096] {
    static LUT: OnceLock<[u8; 4096]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut t = [0u8; 4096];
        for (i, v) in t.iter_mut().enumerate() {
            let x = i as f64 / 4095.0;
            *v = (libm::pow(x, 1.0 / 2.2) * 255.0 + 0.5) as u8;
        }
        t
    })
}

/// Encodes a linear value in [0, 1] as an sRGB-like byte (gamma 2.2).
pub fn encode(x: f32) -> u8 {
    srgb_lut()[(x.clamp(0.0, 1.0) * 4095.0 + 0.5) as usize]
}

/// Sub-pixel offsets in [0, 1)² of sample `i`: the R2 low-discrepancy
/// sequence, rotated per pixel so that neighbouring pixels do not share a
/// pattern.
fn sample_offset(i: u32, rot: (f64, f64)) -> (f64, f64) {
    const A1: f64 = 0.754_877_666_246_692_7;
    const A2: f64 = 0.569_840_290_998_053_2;
    let a = 0.5 + A1 * i as f64 + rot.0;
    let b = 0.5 + A2 * i as f64 + rot.1;
    (a - floor(a), b - floor(b))
}

/// Renders one view without shadows.
pub fn render(scene: &Scene, spec: &ViewSpec) -> View {
    render_lit(scene, spec, None)
}

/// Renders one view, with sun shadows from `shadow` if given.
pub fn render_lit(scene: &Scene, spec: &ViewSpec, shadow: Option<&ShadowMap>) -> View {
    let k = spec.intr;
    let (w, h) = (k.width, k.height);
    let tiles = build_tiles(scene, &spec.pose, &k);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = if spec.depth {
        vec![0f32; w * h]
    } else {
        Vec::new()
    };
    let base = hash(&[
        spec.seed[0],
        spec.seed[1],
        spec.seed[2],
        spec.seed[3],
        tag::PIXEL,
    ]);
    let o = spec.pose.t;
    let render_row = |y: usize, row: &mut [u8], drow: Option<&mut [f32]>| {
        let ty = y / TILE;
        let mut drow = drow;
        for x in 0..w {
            let t = ty * tiles.nx + x / TILE;
            let cand = &tiles.items[tiles.start[t] as usize..tiles.start[t + 1] as usize];
            let mut acc = [0.0f32; 3];
            if spec.samples <= 1 {
                let d = spec.pose.dir(k.ray(x as f64, y as f64));
                acc = match trace(scene, cand, o, d) {
                    Some(hit) => shade(scene, &hit, o, d, shadow),
                    None => sky(scene, d),
                };
            } else {
                let hsh = mix64(base ^ ((y * w + x) as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
                let rot = (
                    (hsh >> 40) as f64 / (1u64 << 24) as f64,
                    ((hsh >> 16) & 0xff_ffff) as f64 / (1u64 << 24) as f64,
                );
                for s in 0..spec.samples {
                    let (dx, dy) = sample_offset(s, rot);
                    let d = spec
                        .pose
                        .dir(k.ray(x as f64 - 0.5 + dx, y as f64 - 0.5 + dy));
                    let c = match trace(scene, cand, o, d) {
                        Some(hit) => shade(scene, &hit, o, d, shadow),
                        None => sky(scene, d),
                    };
                    for i in 0..3 {
                        acc[i] += c[i];
                    }
                }
                let inv = 1.0 / spec.samples as f32;
                for a in acc.iter_mut() {
                    *a *= inv;
                }
            }
            for i in 0..3 {
                row[x * 3 + i] = encode(acc[i]);
            }
            if let Some(dr) = drow.as_deref_mut() {
                let d = spec.pose.dir(k.ray(x as f64, y as f64));
                dr[x] = trace(scene, cand, o, d).map_or(0.0, |hit| hit.t as f32);
            }
        }
    };
    if spec.depth {
        rgb.par_chunks_mut(w * 3)
            .zip(depth.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, (row, drow))| render_row(y, row, Some(drow)));
    } else {
        rgb.par_chunks_mut(w * 3)
            .enumerate()
            .for_each(|(y, row)| render_row(y, row, None));
    }
    View {
        width: w,
        height: h,
        rgb,
        depth,
    }
}
