//! Post-processing: flip averaging (Godard et al. 2017), edge refinement
//! ([`guided`]), disparity to depth, and the reply's map: REP 118's NaN / +Inf and the nearest
//! resampling to a camera's grid (docs/ipc.md, "ROS-style output").
//!
//! The resampling is nearest-neighbour with half-pixel centres, in exact
//! integer arithmetic ([`nearest_source`]). Nearest, not bilinear: a
//! bilinear sample across a depth edge is a depth that no surface has (a
//! "flying pixel" between foreground and background once the map becomes a
//! point cloud), and it would mix NaN and +Inf into their neighbours.
//! Nearest only ever repeats or skips the network's own values, so it
//! commutes with every per-pixel step: the order of the steps, on the CPU or
//! a GPU (kernels/camera_map.comp), cannot change a single bit of the result.

use crate::engine::{DepthParams, MapKind, MapRequest, Prediction};

pub mod guided;
pub use guided::GuidedMedian;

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

/// The network index that output index `o` of `n_out` samples takes from
/// `n_in`: the input sample whose cell holds the output sample's centre,
/// `floor((o + 0.5) · n_in / n_out)`, in integers so that every
/// implementation (this one, a shader, a client's test) agrees exactly.
#[inline]
pub fn nearest_source(o: usize, n_out: usize, n_in: usize) -> usize {
    debug_assert!(o < n_out && n_in > 0);
    let i = ((2 * o as u64 + 1) * n_in as u64) / (2 * n_out as u64);
    // (2o + 1) < 2·n_out, so i < n_in already; the min guards the arithmetic.
    (i as usize).min(n_in - 1)
}

/// Whether a disparity is an estimate: a positive finite number.
#[inline]
pub fn has_estimate(disparity: f32) -> bool {
    disparity.is_finite() && disparity > 0.0
}

/// REP 118 depth of one disparity: NaN without an estimate, +Inf beyond
/// `max_depth_m`, otherwise `scale / d` (the same f32 division as
/// [`crate::post::depth_of`], which caps it instead).
#[inline]
pub fn depth_or_invalid(disparity: f32, params: &DepthParams) -> f32 {
    if !has_estimate(disparity) {
        return f32::NAN;
    }
    let z = params.scale / disparity;
    if z > params.max_depth_m {
        f32::INFINITY
    } else {
        z
    }
}

/// Writes the map `map` asks for into `dst` from the network-size
/// `prediction`: the map itself, or its disparity marked by REP 118
/// ([`depth_or_invalid`], [`has_estimate`]), resampled from the network's
/// grid `net` (rows, columns) onto `map.grid` by [`nearest_source`] along
/// both axes. The CPU half of [`crate::engine::Engine::infer_map`];
/// kernels/camera_map.comp is the same rule on the GPU.
///
/// It allocates nothing: with REP 118 the marking is done in place, once
/// per network pixel, so `prediction.disparity` then holds the marked
/// values (the prediction is the engine's scratch there).
///
/// # Panics
/// If `dst` is not `map.grid` or `prediction` not `net` (callers check
/// with [`MapRequest::check`]).
pub fn finish_map(
    prediction: &mut Prediction,
    net: (usize, usize),
    map: &MapRequest,
    depth: &DepthParams,
    dst: &mut [f32],
) {
    let source: &[f32] = match (map.kind, map.rep118) {
        (kind, false) => prediction.map(kind),
        // NaN / +Inf come from the disparity itself: a clamped depth cannot
        // tell "no estimate" from "at the cap".
        (kind, true) => {
            let marked = &mut prediction.disparity;
            match kind {
                MapKind::Depth => marked
                    .iter_mut()
                    .for_each(|v| *v = depth_or_invalid(*v, depth)),
                MapKind::Disparity => marked.iter_mut().for_each(|v| {
                    if !has_estimate(*v) {
                        *v = f32::NAN;
                    }
                }),
            }
            marked
        }
    };
    assert_eq!(source.len(), net.0 * net.1, "network map size");
    assert_eq!(dst.len(), map.len(), "destination map size");
    let (rows, cols) = map.grid;
    let mut last = None;
    for y in 0..rows {
        let r = nearest_source(y, rows, net.0);
        let (done, row) = dst.split_at_mut(y * cols);
        let row = &mut row[..cols];
        match last {
            // Camera rows over one network row follow each other: a copy.
            Some(prev) if prev == r => row.copy_from_slice(&done[(y - 1) * cols..]),
            _ => gather_nearest(&source[r * net.1..][..net.1], row),
        }
        last = Some(r);
    }
}

/// `out[x] = from[nearest_source(x, out.len(), from.len())]`, stepping the
/// source index instead of dividing for every sample: with `num = (2x + 1)
/// · n_in` and `den = 2 · n_out`, the index `c` keeps `c · den ≤ num < (c +
/// 1) · den`, which is the floor of the rule's quotient exactly.
fn gather_nearest(from: &[f32], out: &mut [f32]) {
    let (n_in, n_out) = (from.len() as u64, out.len() as u64);
    let den = 2 * n_out;
    let mut num = n_in;
    let mut c = num / den;
    let mut next = (c + 1) * den;
    for o in out.iter_mut() {
        while num >= next {
            c += 1;
            next += den;
        }
        *o = from[(c as usize).min(from.len() - 1)];
        num += 2 * n_in;
    }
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

    #[test]
    fn nearest_takes_the_cell_under_each_centre() {
        // 2 → 5: centres at 0.2, 0.6, 1.0, 1.4, 1.8 input cells; 1.0 is on
        // the boundary and goes to the cell it starts.
        let got: Vec<usize> = (0..5).map(|o| nearest_source(o, 5, 2)).collect();
        assert_eq!(got, [0, 0, 1, 1, 1]);
        // Same size: the identity.
        assert!((0..7).all(|o| nearest_source(o, 7, 7) == o));
        // Shrinking 6 → 3 takes the second of each pair (centres 1, 3, 5).
        let got: Vec<usize> = (0..3).map(|o| nearest_source(o, 3, 6)).collect();
        assert_eq!(got, [1, 3, 5]);
        // 128 → 200 (a test frame's width) stays in range and never goes back.
        let cols: Vec<usize> = (0..200).map(|o| nearest_source(o, 200, 128)).collect();
        assert_eq!((cols[0], cols[199]), (0, 127));
        assert!(cols.windows(2).all(|w| w[1] >= w[0] && w[1] - w[0] <= 1));
        // Sizes at the limits do not overflow.
        assert_eq!(
            nearest_source(u32::MAX as usize - 1, u32::MAX as usize, 4096),
            4095
        );
    }

    /// A 2×2 prediction whose disparity is `d` (depth = 1 / d where positive).
    fn two_by_two(d: [f32; 4]) -> Prediction {
        Prediction {
            disparity: d.to_vec(),
            depth: d
                .iter()
                .map(|&v| if v > 0.0 { 1.0 / v } else { -1.0 })
                .collect(),
        }
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn finish_map_repeats_values_and_keeps_nan_and_inf_in_place() {
        let mut p = two_by_two([1.0, f32::NAN, 3.0, f32::INFINITY]);
        let depth = DepthParams {
            scale: 1.0,
            max_depth_m: 10.0,
        };
        let map = MapRequest {
            kind: MapKind::Disparity,
            rep118: false,
            grid: (3, 5),
        };
        let mut dst = vec![0.0; 3 * 5];
        finish_map(&mut p, (2, 2), &map, &depth, &mut dst);
        // Rows 0 → 0, 1 → 1 (centre 1.0 is on the boundary), 2 → 1.
        let want_row = |r: [f32; 2]| [r[0], r[0], r[1], r[1], r[1]];
        let want: Vec<f32> = [
            want_row([1.0, f32::NAN]),
            want_row([3.0, f32::INFINITY]),
            want_row([3.0, f32::INFINITY]),
        ]
        .concat();
        assert_eq!(bits(&dst), bits(&want));
        // Depth comes from the prediction's own depth map, not a new division.
        let map = MapRequest {
            kind: MapKind::Depth,
            grid: (1, 2),
            ..map
        };
        let mut dst = [0.0; 2];
        finish_map(
            &mut two_by_two([0.5, 4.0, 2.0, 0.25]),
            (2, 2),
            &map,
            &depth,
            &mut dst,
        );
        // Row 0 of 2 → 1 (centre 1.0); columns 0, 1.
        assert_eq!(dst, [0.5, 4.0]);
    }

    #[test]
    fn finish_map_marks_rep118_on_the_network_grid_and_on_a_camera_grid() {
        let depth = DepthParams {
            scale: 2.0,
            max_depth_m: 10.0,
        };
        // 0.5 → 4 m; 0.1 → 20 m, beyond the cap; 0 and -1 are no estimate.
        let p = || two_by_two([0.5, 0.1, 0.0, -1.0]);
        let rep118 = |kind, grid| MapRequest {
            kind,
            rep118: true,
            grid,
        };
        let mut net = [0.0; 4];
        let mut marked = p();
        finish_map(
            &mut marked,
            (2, 2),
            &rep118(MapKind::Depth, (2, 2)),
            &depth,
            &mut net,
        );
        assert_eq!(net[..2], [4.0, f32::INFINITY]);
        assert!(net[2].is_nan() && net[3].is_nan());
        // The marking is done in place: the scratch holds the reply's values.
        assert_eq!(bits(&marked.disparity), bits(&net));
        // A disparity map keeps its far values and marks only the missing ones.
        let mut disp = [0.0; 4];
        finish_map(
            &mut p(),
            (2, 2),
            &rep118(MapKind::Disparity, (2, 2)),
            &depth,
            &mut disp,
        );
        assert_eq!(disp[..2], [0.5, 0.1]);
        assert!(disp[2].is_nan() && disp[3].is_nan());
        // 2×2 → 4×1: rows 0,0,1,1 of column 1 (centre 1.0 → column 1).
        let mut cam = [0.0; 4];
        finish_map(
            &mut p(),
            (2, 2),
            &rep118(MapKind::Depth, (4, 1)),
            &depth,
            &mut cam,
        );
        assert_eq!(cam[..2], [f32::INFINITY, f32::INFINITY]);
        assert!(cam[2].is_nan() && cam[3].is_nan());
    }

    #[test]
    fn the_stepped_gather_is_the_rule_on_every_pair_of_sizes() {
        for n_in in [1, 2, 3, 7, 64, 128, 512] {
            let from: Vec<f32> = (0..n_in).map(|i| i as f32).collect();
            for n_out in [1, 2, 5, 63, 64, 65, 200, 1242, 4097] {
                let mut out = vec![-1.0; n_out];
                gather_nearest(&from, &mut out);
                let want: Vec<f32> = (0..n_out)
                    .map(|o| nearest_source(o, n_out, n_in) as f32)
                    .collect();
                assert_eq!(out, want, "{n_in} -> {n_out}");
            }
        }
    }

    #[test]
    fn rep118_depth_marks_no_estimate_and_too_far() {
        let p = DepthParams {
            scale: 2.0,
            max_depth_m: 10.0,
        };
        assert_eq!(depth_or_invalid(0.5, &p), 4.0);
        // Exactly at the cap is still a depth; beyond it is +Inf.
        assert_eq!(depth_or_invalid(0.2, &p), 10.0);
        assert_eq!(depth_or_invalid(0.1, &p), f32::INFINITY);
        assert_eq!(depth_or_invalid(1e-30, &p), f32::INFINITY);
        for none in [0.0, -0.0, -0.1, f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            assert!(depth_or_invalid(none, &p).is_nan(), "{none}");
        }
        // Finite depths are the capped conversion's, bit for bit.
        for d in [0.2, 0.5, 0.77, 1.3, 7.0] {
            assert_eq!(
                depth_or_invalid(d, &p).to_bits(),
                crate::post::depth_of(d, &p).to_bits()
            );
        }
        assert!(has_estimate(0.3) && !has_estimate(0.0) && !has_estimate(f32::INFINITY));
    }
}
