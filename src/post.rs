//! Post-processing: flip averaging (Godard et al. 2017) and disparity to depth.

use crate::engine::{DepthParams, Prediction};

/// Weight of the flipped pass at column `j` of `w`: `1 − clip(20·(j/(w−1) − 0.05), 0, 1)`.
pub fn left_ramp(j: usize, w: usize) -> f32 {
    let l = if w > 1 {
        j as f32 / (w - 1) as f32
    } else {
        0.0
    };
    1.0 - (20.0 * (l - 0.05)).clamp(0.0, 1.0)
}

/// Blends the direct pass `d0` with the pass on the mirrored input `d1`
/// (as the network produced it, still mirrored), row-major with width `w`:
/// `rm·d0 + lm·flip(d1) + (1 − lm − rm)·(d0 + flip(d1))/2`.
pub fn flip_average(d0: &[f32], d1: &[f32], w: usize) -> Vec<f32> {
    let mut out = vec![0.0; d0.len()];
    flip_average_into(d0, d1, &flip_ramp(w), &mut out);
    out
}

/// [`left_ramp`] of every column of a row `w` wide, for [`flip_average_into`].
pub fn flip_ramp(w: usize) -> Vec<f32> {
    (0..w).map(|j| left_ramp(j, w)).collect()
}

/// [`flip_average`] into `out` (of `d0`'s length) with the row's
/// [`flip_ramp`] made once by the caller, allocating nothing.
pub fn flip_average_into(d0: &[f32], d1: &[f32], ramp: &[f32], out: &mut [f32]) {
    let w = ramp.len();
    assert!(
        d0.len() == d1.len() && d0.len() == out.len(),
        "flip average sizes"
    );
    for ((dst, r0), r1) in out
        .chunks_exact_mut(w)
        .zip(d0.chunks_exact(w))
        .zip(d1.chunks_exact(w))
    {
        for j in 0..w {
            let a = r0[j];
            let b = r1[w - 1 - j];
            let (l, r) = (ramp[j], ramp[w - 1 - j]);
            dst[j] = r * a + l * b + (1.0 - l - r) * 0.5 * (a + b);
        }
    }
}

/// Depth in metres of one disparity: `scale / d`, capped at `max_depth_m`
/// (and `max_depth_m` where the disparity is not positive).
#[inline]
pub fn depth_of(disparity: f32, params: &DepthParams) -> f32 {
    if disparity > 0.0 {
        (params.scale / disparity).min(params.max_depth_m)
    } else {
        params.max_depth_m
    }
}

/// Stores `disparity` and its depth into `out`, reusing its buffers.
pub fn fill_prediction(disparity: Vec<f32>, params: &DepthParams, out: &mut Prediction) {
    out.depth.clear();
    out.depth
        .extend(disparity.iter().map(|&d| depth_of(d, params)));
    out.disparity = disparity;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_weights_by_hand() {
        let w = 512;
        // Column 0: l = 0, fully the flipped pass.
        assert_eq!(left_ramp(0, w), 1.0);
        // Column 0.05·W (25.6, so 25 and 26): l = 25/511 = 0.048924, 20·(l − 0.05) < 0 → 1;
        // l = 26/511 = 0.050881 → 1 − 20·0.000881 = 0.98239.
        assert_eq!(left_ramp(25, w), 1.0);
        assert!((left_ramp(26, w) - (1.0 - 20.0 * (26.0 / 511.0 - 0.05))).abs() < 1e-6);
        assert!((left_ramp(26, w) - 0.982_387).abs() < 1e-5);
        // Middle: l ≈ 0.5, clipped → 0.
        assert_eq!(left_ramp(256, w), 0.0);
        // Past 0.1 the ramp is 0: l = 52/511 = 0.10176.
        assert_eq!(left_ramp(52, w), 0.0);
    }

    #[test]
    fn flip_average_edges_and_middle() {
        let w = 512;
        let d0: Vec<f32> = (0..w).map(|j| 1.0 + j as f32).collect();
        let d1: Vec<f32> = (0..w).map(|j| 1000.0 + j as f32).collect();
        let out = flip_average(&d0, &d1, w);
        // Column 0: lm = 1, rm = 0 → flip(d1)[0] = d1[511].
        assert_eq!(out[0], 1511.0);
        // Last column: lm = 0, rm = 1 → d0[511].
        assert_eq!(out[511], 512.0);
        // Middle: lm = rm = 0 → mean of d0[256] = 257 and d1[255] = 1255.
        assert_eq!(out[256], 0.5 * (257.0 + 1255.0));
    }

    #[test]
    fn depth_is_scale_over_disparity_capped() {
        let p = DepthParams {
            scale: 0.54 * 721.0 / 1242.0,
            max_depth_m: 80.0,
        };
        assert!((depth_of(0.01, &p) - 31.348_47).abs() < 1e-3);
        assert_eq!(depth_of(1e-6, &p), 80.0);
        assert_eq!(depth_of(0.0, &p), 80.0);
        assert_eq!(depth_of(-0.1, &p), 80.0);
    }
}
