//! Simulated visual-odometry points.
//!
//! A VO front end tracks corner-like pixels, so the points are picked where
//! the rendered left image has corners (Shi–Tomasi response, one per grid
//! cell) and given the ground-truth depth of their pixel plus the error the
//! pipeline would make:
//! - stereo: triangulation from a disparity with Gaussian error of σ pixels,
//!   so the depth error grows as z²/(f·B)·σ;
//! - monocular: a log-normal relative error and a scale error that drifts
//!   slowly over the sequence (a few percent), as scale recovery does.

use super::math::V3;
use super::rig::Intrinsics;
use super::rng::{tag, Rng};
use std::f64::consts::TAU;

/// Pixel area of a KITTI frame; point counts are given for this size and
/// scaled by area for others.
pub const KITTI_AREA: f64 = 1242.0 * 375.0;

/// Parameters of the simulated VO points.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct VoParams {
    /// Mean number of stereo points per frame; each frame draws between 2/3
    /// and 4/3 of it.
    pub stereo_points: usize,
    /// Standard deviation of the stereo disparity error, pixels.
    pub stereo_sigma_px: f64,
    /// Stereo points farther than this are not tracked, metres.
    pub stereo_max_depth: f64,
    /// Number of monocular points per frame.
    pub mono_points: usize,
    /// Standard deviation of the log of the monocular relative depth error.
    pub mono_sigma: f64,
    /// Largest |scale − 1| of the monocular scale drift.
    pub mono_scale_drift: f64,
    /// Monocular points farther than this are not tracked, metres.
    pub mono_max_depth: f64,
}

impl VoParams {
    /// Defaults for a `width`×`height` frame: 1500 stereo and 300 mono points
    /// at KITTI size (mono ≈ 0.06% of the pixels), scaled by area.
    pub fn for_size(width: usize, height: usize) -> Self {
        let area = (width * height) as f64 / KITTI_AREA;
        Self {
            stereo_points: ((1500.0 * area) as usize).max(1),
            stereo_sigma_px: 0.5,
            stereo_max_depth: 80.0,
            mono_points: ((300.0 * area) as usize).max(1),
            mono_sigma: 0.05,
            mono_scale_drift: 0.04,
            mono_max_depth: 80.0,
        }
    }
}

/// One simulated point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoPoint {
    /// Left-camera frame position in metres (x right, y down, z forward).
    pub p: V3,
    /// Pixel it was tracked at.
    pub pixel: (usize, usize),
}

/// The monocular scale factor of `frame` in sequence `seq`: a per-sequence
/// offset plus a slow sinusoid (period 150–400 frames), |s − 1| ≤ `drift`.
pub fn mono_scale(seed: u64, seq: u64, frame: u64, drift: f64) -> f64 {
    let mut r = Rng::new(&[seed, seq, tag::MONO_SCALE]);
    let offset = r.range(-0.5, 0.5) * drift;
    let amp = drift - offset.abs();
    let period = r.range(150.0, 400.0);
    let phase = r.range(0.0, TAU);
    1.0 + offset + amp * libm::sin(TAU * frame as f64 / period + phase)
}

/// Corner candidates: the strongest Shi–Tomasi response in each cell of a
/// grid sized for about `2.5·want` cells, strongest first. Ties are broken
/// by pixel index so the order never depends on the sort algorithm.
pub fn corners(rgb: &[u8], width: usize, height: usize, want: usize) -> Vec<(usize, usize, f32)> {
    let gray: Vec<f32> = rgb
        .chunks_exact(3)
        .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
        .collect();
    let cell = (((width * height) as f64 / (2.5 * want.max(1) as f64)).sqrt() as usize).max(2);
    let (cw, ch) = (width.div_ceil(cell), height.div_ceil(cell));
    let mut best: Vec<(f32, usize)> = vec![(0.0, usize::MAX); cw * ch];
    let g = |x: usize, y: usize| gray[y * width + x];
    let mut gx = vec![0f32; width * height];
    let mut gy = vec![0f32; width * height];
    for y in 1..height.saturating_sub(1) {
        for x in 1..width.saturating_sub(1) {
            gx[y * width + x] = 0.5 * (g(x + 1, y) - g(x - 1, y));
            gy[y * width + x] = 0.5 * (g(x, y + 1) - g(x, y - 1));
        }
    }
    for y in 2..height.saturating_sub(2) {
        for x in 2..width.saturating_sub(2) {
            let (mut a, mut b, mut c) = (0f32, 0f32, 0f32);
            for yy in y - 1..=y + 1 {
                for xx in x - 1..=x + 1 {
                    let (ix, iy) = (gx[yy * width + xx], gy[yy * width + xx]);
                    a += ix * ix;
                    b += ix * iy;
                    c += iy * iy;
                }
            }
            let half_diff = 0.5 * (a - c);
            let min_eig = 0.5 * (a + c) - (half_diff * half_diff + b * b).sqrt();
            let ci = (y / cell) * cw + x / cell;
            if min_eig > best[ci].0 {
                best[ci] = (min_eig, y * width + x);
            }
        }
    }
    let mut out: Vec<(usize, usize, f32)> = best
        .into_iter()
        .filter(|&(r, i)| i != usize::MAX && r > 1.0)
        .map(|(r, i)| (i % width, i / width, r))
        .collect();
    out.sort_by(|a, b| {
        b.2.total_cmp(&a.2)
            .then((a.1 * width + a.0).cmp(&(b.1 * width + b.0)))
    });
    out
}

fn back_project(k: &Intrinsics, px: (usize, usize), z: f64) -> V3 {
    k.ray(px.0 as f64, px.1 as f64) * z
}

/// Simulates both point sets of a frame from its left image and depth.
/// Returns (stereo, mono).
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    rgb: &[u8],
    depth: &[f32],
    k: &Intrinsics,
    baseline: f64,
    params: &VoParams,
    seed: u64,
    seq: u64,
    frame: u64,
) -> (Vec<VoPoint>, Vec<VoPoint>) {
    let (w, h) = (k.width, k.height);
    let mut rs = Rng::new(&[seed, seq, frame, tag::VO_STEREO]);
    let n_stereo = ((params.stereo_points as f64 * rs.range(2.0 / 3.0, 4.0 / 3.0)) as usize).max(1);
    let cand = corners(rgb, w, h, n_stereo.max(params.mono_points));
    let fb = k.fx * baseline;
    let mut stereo = Vec::with_capacity(n_stereo);
    for &(x, y, _) in &cand {
        if stereo.len() >= n_stereo {
            break;
        }
        let z = depth[y * w + x] as f64;
        if z <= 0.0 || z > params.stereo_max_depth {
            continue;
        }
        let disp = fb / z + params.stereo_sigma_px * rs.normal();
        // A matcher never reports a disparity below half a pixel as a point.
        if disp < 0.5 {
            continue;
        }
        stereo.push(VoPoint {
            p: back_project(k, (x, y), fb / disp),
            pixel: (x, y),
        });
    }
    // Mono VO picks a random subset of the stronger corners.
    let mut rm = Rng::new(&[seed, seq, frame, tag::VO_MONO]);
    let scale = mono_scale(seed, seq, frame, params.mono_scale_drift);
    let mut pool: Vec<(usize, usize)> = cand
        .iter()
        .filter(|&&(x, y, _)| {
            let z = depth[y * w + x] as f64;
            z > 0.0 && z <= params.mono_max_depth
        })
        .take(params.mono_points * 3)
        .map(|&(x, y, _)| (x, y))
        .collect();
    let n_mono = params.mono_points.min(pool.len());
    for i in 0..n_mono {
        let j = i + rm.below(pool.len() - i);
        pool.swap(i, j);
    }
    let mut mono: Vec<VoPoint> = Vec::with_capacity(n_mono);
    for &(x, y) in &pool[..n_mono] {
        let z = depth[y * w + x] as f64;
        let zm = scale * z * libm::exp(params.mono_sigma * rm.normal());
        mono.push(VoPoint {
            p: back_project(k, (x, y), zm),
            pixel: (x, y),
        });
    }
    (stereo, mono)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mono_scale_drifts_slowly_within_bound() {
        for seq in 0..5 {
            let mut prev = mono_scale(1, seq, 0, 0.04);
            for f in 0..1000 {
                let s = mono_scale(1, seq, f, 0.04);
                assert!((s - 1.0).abs() <= 0.04 + 1e-12);
                assert!((s - prev).abs() < 0.002);
                prev = s;
            }
        }
    }

    #[test]
    fn corners_are_found_on_a_checkerboard() {
        let (w, h) = (64, 32);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                if ((x / 8) + (y / 8)) % 2 == 0 {
                    rgb[(y * w + x) * 3..][..3].fill(255);
                }
            }
        }
        let c = corners(&rgb, w, h, 20);
        assert!(!c.is_empty());
        // Every candidate sits within a pixel of a checker corner.
        for &(x, y, _) in &c {
            let dx = (x % 8).min(8 - x % 8);
            let dy = (y % 8).min(8 - y % 8);
            assert!(dx <= 1 && dy <= 1, "({x},{y})");
        }
    }
}
