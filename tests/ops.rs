//! Each CPU operation against hand-computed results and direct loop implementations.

mod common;

use common::{max_abs_diff, naive_conv, random_values};
use vopyd::cpu::ops::{self, Activation, Conv};

#[test]
fn conv2d_matches_direct_loops_for_every_kernel_stride_and_band_split() {
    // Shapes chosen so that row bands do not divide the output evenly, and
    // widths that are not multiples of any SIMD width.
    for &(cin, cout, h, w, k, stride) in &[
        (3, 16, 18, 22, 3, 2),
        (4, 16, 16, 20, 3, 2),
        (16, 32, 13, 19, 3, 2),
        (3, 64, 21, 27, 7, 2),
        (24, 48, 9, 11, 1, 2),
        (8, 8, 12, 17, 5, 3),
        (4, 5, 9, 13, 3, 1),
        (24, 96, 40, 37, 3, 1),
        (8, 16, 40, 52, 3, 2),
        (1, 16, 17, 21, 9, 1),
        (16, 16, 11, 15, 5, 1),
        (16, 16, 20, 35, 7, 1),
        (16, 64, 7, 9, 1, 1),
        (64, 1, 6, 10, 1, 1),
    ] {
        let input = random_values(cin * h * w, 1);
        let weight = random_values(cout * cin * k * k, 2);
        let bias = random_values(cout, 3);
        let pad = k / 2;
        let (expected, ho, wo) =
            naive_conv(&input, cin, h, w, &weight, &bias, cout, k, stride, pad);
        let conv = Conv {
            weight: &weight,
            bias: Some(&bias),
            in_channels: cin,
            out_channels: cout,
            kernel: k,
            stride,
            pad,
        };
        assert_eq!(conv.output_size(h, w), (ho, wo));
        let mut out = vec![f32::NAN; cout * ho * wo];
        ops::conv2d(&input, h, w, &conv, Activation::Linear, &mut out);
        let err = max_abs_diff(&out, &expected);
        // f32 accumulation over up to 216 terms of magnitude ≤ 1.
        assert!(
            err < 1e-4,
            "conv {cin}->{cout} k{k} s{stride} {h}x{w}: max error {err}"
        );
        // The fast paths: packed weights, by im2col and as an implicit GEMM
        // over the phase-split input at strides above 1. Both feed the same
        // microkernel the same depths in the same order, so they agree bit
        // for bit.
        let depth = cin * k * k;
        let packed = vopyd::cpu::gemm::PackedA::new(&weight, cout, depth, depth, 1);
        let run = |path: &dyn Fn(&mut [f32])| {
            let mut fast = vec![f32::NAN; cout * ho * wo];
            path(&mut fast);
            let err = max_abs_diff(&fast, &expected);
            assert!(
                err < 1e-4,
                "packed conv {cin}->{cout} k{k} s{stride} {h}x{w}: max error {err}"
            );
            fast
        };
        let by_im2col = run(&|out| {
            ops::conv2d_im2col(&input, h, w, &conv, Some(&packed), Activation::Linear, out)
        });
        let pointwise = k == 1 && stride == 1;
        if !pointwise {
            let implicit = run(&|out| {
                ops::conv2d_implicit_gemm(&input, h, w, &conv, &packed, Activation::Linear, out)
            });
            let differ = by_im2col
                .iter()
                .zip(&implicit)
                .filter(|(a, b)| a.to_bits() != b.to_bits());
            assert_eq!(
                differ.count(),
                0,
                "im2col and implicit differ: {cin}->{cout} k{k} s{stride} {h}x{w}"
            );
        }
        let chosen = run(&|out| {
            ops::conv2d_with(&input, h, w, &conv, Some(&packed), Activation::Linear, out)
        });
        assert!(chosen
            .iter()
            .zip(&by_im2col)
            .all(|(a, b)| a.to_bits() == b.to_bits()));

        let mut leaky = vec![0.0; out.len()];
        ops::conv2d(&input, h, w, &conv, Activation::LeakyRelu, &mut leaky);
        for (l, e) in leaky.iter().zip(&expected) {
            let want = if *e >= 0.0 { *e } else { 0.2 * e };
            assert!((l - want).abs() < 1e-4);
        }
    }
}

#[test]
fn stride_two_conv_halves_even_sizes() {
    let conv = Conv {
        weight: &[0.0; 9],
        bias: None,
        in_channels: 1,
        out_channels: 1,
        kernel: 3,
        stride: 2,
        pad: 1,
    };
    assert_eq!(conv.output_size(256, 512), (128, 256));
    assert_eq!(conv.output_size(4, 8), (2, 4));
}

/// 7×7 grid, a single point of value 2 at (3, 3), a 3×3 kernel with distinct
/// taps 1..9 and bias 0.5: inside the 3×3 neighbourhood the count is exactly 1,
/// so each output is 2·tap + 0.5; outside it is the bias alone.
#[test]
fn sparse_conv_isolated_point_normalisation_and_mask_growth() {
    let (h, w) = (7, 7);
    let mut x = vec![0.0f32; h * w];
    x[3 * w + 3] = 2.0;
    let mask: Vec<f32> = x.iter().map(|&v| if v > 0.0 { 1.0 } else { 0.0 }).collect();
    let weight: Vec<f32> = (1..=9).map(|v| v as f32).collect();
    let (y, next) =
        ops::sparse_conv_reference(&x, &mask, h, w, &weight, &[0.5], 1, 1, 3, Activation::Relu);
    // Output (2,2) sees the point through tap (ky, kx) = (2, 2), value 9.
    assert_eq!(y[2 * w + 2], 2.0 * 9.0 + 0.5);
    assert_eq!(y[3 * w + 3], 2.0 * 5.0 + 0.5);
    assert_eq!(y[4 * w + 4], 2.0 * 1.0 + 0.5);
    assert_eq!(y[2 * w + 4], 2.0 * 7.0 + 0.5);
    assert_eq!(y[0], 0.5);
    assert_eq!(y[3 * w + 5], 0.5);
    for yy in 0..h {
        for xx in 0..w {
            let inside = yy.abs_diff(3) <= 1 && xx.abs_diff(3) <= 1;
            assert_eq!(
                next[yy * w + xx],
                if inside { 1.0 } else { 0.0 },
                "mask at ({yy},{xx})"
            );
        }
    }
    // The second layer's count over the grown 3×3 mask: 9 at the centre, 1 at
    // a diagonal two away, 3 beside an edge. With unit weights and a constant
    // input of 1 the normalised output is exactly 1 wherever the count is
    // positive, and the bias elsewhere.
    let ones = vec![1.0f32; h * w];
    let (y2, next2) = ops::sparse_conv_reference(
        &ones,
        &next,
        h,
        w,
        &[1.0; 9],
        &[0.0],
        1,
        1,
        3,
        Activation::Linear,
    );
    let count = ops::box_sum(&next, h, w, 3);
    assert_eq!(count[3 * w + 3], 9.0);
    assert_eq!(count[w + 1], 1.0);
    assert_eq!(count[3 * w + 1], 3.0);
    assert_eq!(count[0], 0.0);
    for i in 0..h * w {
        assert_eq!(y2[i], if count[i] > 0.0 { 1.0 } else { 0.0 });
    }
    // The mask grows to the 5×5 block.
    assert_eq!(next2.iter().sum::<f32>(), 25.0);
}

/// Two neighbouring points 2 and 4 with unit weights: where both are in the
/// window the output is their mean, where one is, that one's value.
#[test]
fn box_sum_counts_every_window_exactly() {
    // Masks of 0 and 1 against the window sum written out, at kernels from
    // 1 to wider than the map, on a map thin enough for windows to clip.
    let (h, w) = (7, 12);
    let mask: Vec<f32> = random_values(h * w, 31)
        .iter()
        .map(|&v| if v > 0.2 { 1.0 } else { 0.0 })
        .collect();
    for k in [1, 3, 5, 9, 15, 27] {
        let sums = ops::box_sum(&mask, h, w, k);
        let r = (k / 2) as isize;
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut want = 0.0;
                for yy in (y - r).max(0)..(y + r + 1).min(h as isize) {
                    for xx in (x - r).max(0)..(x + r + 1).min(w as isize) {
                        want += mask[yy as usize * w + xx as usize];
                    }
                }
                assert_eq!(
                    sums[y as usize * w + x as usize],
                    want,
                    "k {k} at ({y}, {x})"
                );
            }
        }
    }
}

#[test]
fn sparse_conv_divides_by_the_number_of_valid_inputs() {
    let (h, w) = (7, 7);
    let mut x = vec![0.0f32; h * w];
    x[3 * w + 3] = 2.0;
    x[3 * w + 4] = 4.0;
    let mask: Vec<f32> = x.iter().map(|&v| if v > 0.0 { 1.0 } else { 0.0 }).collect();
    let (y, _) = ops::sparse_conv_reference(
        &x,
        &mask,
        h,
        w,
        &[1.0; 9],
        &[0.0],
        1,
        1,
        3,
        Activation::Relu,
    );
    assert_eq!(y[3 * w + 3], 3.0);
    assert_eq!(y[3 * w + 4], 3.0);
    assert_eq!(y[3 * w + 2], 2.0);
    assert_eq!(y[3 * w + 5], 4.0);
    assert_eq!(y[3 * w + 6], 0.0);
}

#[test]
fn sparse_conv_multichannel_matches_direct_formula() {
    for (h, w, cin, cout, k) in [
        (9, 11, 3, 4, 5),
        (13, 37, 16, 16, 3),
        (12, 19, 1, 16, 9),
        (7, 23, 16, 1, 1),
    ] {
        sparse_layer_matches_direct_formula(h, w, cin, cout, k);
    }
}

/// The reference and the fast path's fused sparse convolution (the mask
/// applied while padding, the normalisation in the GEMM's epilogue) against
/// the formula on direct loops, at widths that cross the GEMM's panels.
fn sparse_layer_matches_direct_formula(h: usize, w: usize, cin: usize, cout: usize, k: usize) {
    let x = random_values(cin * h * w, 7);
    let mask: Vec<f32> = random_values(h * w, 8)
        .iter()
        .map(|&v| if v > 0.3 { 1.0 } else { 0.0 })
        .collect();
    let weight = random_values(cout * cin * k * k, 9);
    let bias = random_values(cout, 10);
    let (y, next) = ops::sparse_conv_reference(
        &x,
        &mask,
        h,
        w,
        &weight,
        &bias,
        cin,
        cout,
        k,
        Activation::Relu,
    );
    let masked: Vec<f32> = (0..cin * h * w).map(|i| x[i] * mask[i % (h * w)]).collect();
    let (num, _, _) = naive_conv(
        &masked,
        cin,
        h,
        w,
        &weight,
        &vec![0.0; cout],
        cout,
        k,
        1,
        k / 2,
    );
    let (cnt, _, _) = naive_conv(&mask, 1, h, w, &vec![1.0; k * k], &[0.0], 1, k, 1, k / 2);
    let conv = Conv {
        weight: &weight,
        bias: Some(&bias),
        in_channels: cin,
        out_channels: cout,
        kernel: k,
        stride: 1,
        pad: k / 2,
    };
    let depth = cin * k * k;
    let packed = vopyd::cpu::gemm::PackedA::new(&weight, cout, depth, depth, 1);
    let mut fast = vec![f32::NAN; cout * h * w];
    ops::sparse_conv_packed(&x, &mask, h, w, &conv, &packed, Activation::Relu, &mut fast);
    for c in 0..cout {
        for i in 0..h * w {
            let want = (num[c * h * w + i] / cnt[i].max(1.0) + bias[c]).max(0.0);
            // Sums of up to 144 products of magnitude ≤ 1, in f32.
            assert!(
                (y[c * h * w + i] - want).abs() < 1e-5,
                "reference {h}x{w} k{k}"
            );
            assert!(
                (fast[c * h * w + i] - want).abs() < 1e-5,
                "fast {h}x{w} k{k}"
            );
        }
    }
    let mut dilated = vec![f32::NAN; h * w];
    ops::mask_dilate_into(&mask, h, w, k, &mut dilated);
    for i in 0..h * w {
        assert_eq!(next[i], cnt[i].min(1.0));
        assert_eq!(dilated[i], next[i]);
    }
}

#[test]
fn transposed_conv_by_hand() {
    // in [[1, 2], [3, 4]], weight taps [[1, 10], [100, 1000]], bias 0.5:
    // out[2y + dy][2x + dx] = in[y][x] · w[dy][dx] + 0.5.
    let input = [1.0, 2.0, 3.0, 4.0];
    let weight = [1.0, 10.0, 100.0, 1000.0];
    let mut out = vec![0.0; 16];
    ops::conv_transpose2x2(
        &input,
        2,
        2,
        &weight,
        &[0.5],
        1,
        1,
        Activation::Linear,
        &mut out,
    );
    #[rustfmt::skip]
    let expected = [
        1.5, 10.5, 2.5, 20.5,
        100.5, 1000.5, 200.5, 2000.5,
        3.5, 30.5, 4.5, 40.5,
        300.5, 3000.5, 400.5, 4000.5,
    ];
    assert_eq!(out, expected);
    // Leaky ReLU on a negative tap.
    ops::conv_transpose2x2(
        &input,
        2,
        2,
        &[-1.0, 0.0, 0.0, 0.0],
        &[0.0],
        1,
        1,
        Activation::LeakyRelu,
        &mut out,
    );
    assert!((out[0] + 0.2).abs() < 1e-7);
    assert!((out[2] + 0.4).abs() < 1e-7);
}

#[test]
fn transposed_conv_multichannel_matches_direct_formula() {
    // The second shape splits into several bands of rows on the fast path.
    for (cin, cout, h, w) in [(8, 8, 3, 5), (12, 3, 13, 19)] {
        transposed_conv_matches_direct_formula(cin, cout, h, w);
    }
}

/// The reference and the fast path (weights packed as the (out · 4) × in
/// matrix) against the formula on direct loops.
fn transposed_conv_matches_direct_formula(cin: usize, cout: usize, h: usize, w: usize) {
    let input = random_values(cin * h * w, 11);
    let weight = random_values(cin * cout * 4, 12); // [in, out, 2, 2]
    let bias = random_values(cout, 13);
    let mut out = vec![0.0; cout * 4 * h * w];
    ops::conv_transpose2x2(
        &input,
        h,
        w,
        &weight,
        &bias,
        cin,
        cout,
        Activation::Linear,
        &mut out,
    );
    let packed = vopyd::cpu::gemm::PackedA::new(&weight, cout * 4, cin, 1, cout * 4);
    let mut fast = vec![f32::NAN; out.len()];
    ops::conv_transpose2x2_packed(
        &input,
        h,
        w,
        &packed,
        &bias,
        cout,
        Activation::Linear,
        &mut fast,
    );
    for (f, r) in fast.iter().zip(&out) {
        assert!((f - r).abs() < 1e-5, "fast {f} against reference {r}");
    }
    for co in 0..cout {
        for y in 0..2 * h {
            for x in 0..2 * w {
                let mut acc = bias[co];
                for ci in 0..cin {
                    acc += weight[((ci * cout + co) * 2 + y % 2) * 2 + x % 2]
                        * input[(ci * h + y / 2) * w + x / 2];
                }
                assert!((out[(co * 2 * h + y) * 2 * w + x] - acc).abs() < 1e-5);
            }
        }
    }
}

#[test]
fn bilinear_upsampling_at_the_borders() {
    // Source x for output o is (o + 0.5)/2 − 0.5, clamped to [0, n − 1].
    // A 1×3 row becomes 2×6; both rows sample source row 0.
    let row = [0.0, 4.0, 8.0];
    let expected_row = [0.0, 1.0, 3.0, 5.0, 7.0, 8.0];
    assert_eq!(
        ops::upsample2x(&row, 1, 1, 3),
        [expected_row, expected_row].concat()
    );
    // 2×2 → 4×4: corners copy the corner values, the inside blends 3:1.
    let img = [0.0, 4.0, 8.0, 12.0];
    let up = ops::upsample2x(&img, 1, 2, 2);
    #[rustfmt::skip]
    let expected = [
        0.0, 1.0, 3.0, 4.0,
        2.0, 3.0, 5.0, 6.0,
        6.0, 7.0, 9.0, 10.0,
        8.0, 9.0, 11.0, 12.0,
    ];
    assert_eq!(up, expected);
    // Channels are independent.
    let two = ops::upsample2x(&[1.0, 1.0, 5.0, 5.0], 2, 1, 2);
    assert_eq!(two, [vec![1.0; 8], vec![5.0; 8]].concat());
}

#[test]
fn flip_reverses_every_row() {
    assert_eq!(
        ops::flip_horizontal(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3),
        vec![3.0, 2.0, 1.0, 6.0, 5.0, 4.0]
    );
}

#[test]
fn skip_tail_matches_unfused_layers() {
    // 2500 pixels end bands of 1024 on a partial vector block; 7 is less
    // than one block of any width. 60 expansion channels are not whole
    // groups of the register-blocked path's sums: the GEMM path runs.
    for (plane, m) in [(2500, 64), (7, 64), (2500, 60)] {
        skip_tail_case(plane, m);
    }
}

fn skip_tail_case(plane: usize, m: usize) {
    let k = 16;
    let mixed = random_values(k * plane, 20);
    let dd = random_values(plane, 21);
    let we = random_values(m * k, 22);
    let be = random_values(m, 23);
    let ws = random_values(m, 24);
    let bs = random_values(m, 25);
    let wo = random_values(m, 26);
    let bo = [0.25];
    let expand = Conv {
        weight: &we,
        bias: Some(&be),
        in_channels: k,
        out_channels: m,
        kernel: 1,
        stride: 1,
        pad: 0,
    };
    let packed = vopyd::cpu::gemm::PackedA::new(&we, m, k, k, 1);
    for weights in [None, Some(&packed)] {
        let mut out = vec![f32::NAN; plane];
        ops::skip_tail(
            &mixed,
            &dd,
            &expand,
            weights,
            (&ws, &bs),
            (&wo, &bo),
            &mut out,
        );
        for p in 0..plane {
            let mut acc = bo[0] as f64;
            for c in 0..m {
                let mut e = be[c] as f64;
                for i in 0..k {
                    e += (we[c * k + i] * mixed[i * plane + p]) as f64;
                }
                acc += wo[c] as f64 * (e + (ws[c] * dd[p] + bs[c]) as f64).max(0.0);
            }
            assert!(
                (out[p] as f64 - acc).abs() < 1e-4,
                "pixel {p} of {plane}, {m} channels, packed {}",
                weights.is_some()
            );
        }
    }
}

#[test]
fn nearest_upsampling_repeats_each_pixel_two_by_two() {
    // Two channels of 2×3.
    let x: Vec<f32> = (0..12).map(|v| v as f32).collect();
    let y = ops::upsample2x_nearest(&x, 2, 2, 3);
    assert_eq!(y.len(), 2 * 4 * 6);
    for c in 0..2 {
        for oy in 0..4 {
            for ox in 0..6 {
                assert_eq!(y[(c * 4 + oy) * 6 + ox], x[(c * 2 + oy / 2) * 3 + ox / 2]);
            }
        }
    }
}

#[test]
fn max_pool_pads_with_zeros_not_minus_infinity() {
    // 4×4 of negative values but one: 3×3 stride 2 padding 1 gives 2×2, and
    // every window reaches the zero padding, so only the positive value shows.
    let mut x = vec![-1.0f32; 16];
    x[2 * 4 + 2] = 5.0;
    let y = ops::max_pool(&x, 1, 4, 4, 3, 2, 1);
    // Window of output (i, j) covers rows 2i-1..2i+1 and columns 2j-1..2j+1.
    assert_eq!(y, vec![0.0, 0.0, 0.0, 5.0]);
    // Without padding, a 2×2 window over the interior keeps negatives.
    let y = ops::max_pool(&x, 1, 4, 4, 2, 2, 0);
    assert_eq!(y, vec![-1.0, -1.0, -1.0, 5.0]);
}
