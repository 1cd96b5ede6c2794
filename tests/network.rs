//! The whole network: against an independent direct-loop implementation of
//! the spec, determinism, the effect of VO points, and post-processing.

mod common;

use common::{max_abs_diff, naive_conv, random_values};
use vopyd::calibrate::calibrate;
use vopyd::cpu::CpuNet;
use vopyd::model::spec::{Variant, DECODER_CHANNELS, ENCODER_CHANNELS};
use vopyd::model::{Shape, Weights};
use vopyd::tensor::mean_std;

fn test_image(shape: Shape, seed: u64) -> Vec<f32> {
    // Smooth structure plus noise, in [0, 1].
    let (h, w) = (shape.height(), shape.width());
    let noise = random_values(3 * h * w, seed);
    (0..3 * h * w)
        .map(|i| {
            let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
            let base = 0.5 + 0.3 * ((x as f32 * 0.05 + c as f32).sin() * (y as f32 * 0.07).cos());
            (base + 0.15 * noise[i]).clamp(0.0, 1.0)
        })
        .collect()
}

fn test_sparse(shape: Shape, seed: u64) -> Vec<f32> {
    let (h, w) = shape.level(1);
    let r = random_values(h * w, seed);
    r.iter()
        .map(|&v| {
            if v > 0.97 {
                0.01 + 0.05 * (v - 0.97) / 0.03
            } else {
                0.0
            }
        })
        .collect()
}

fn calibrated(variant: Variant, shape: Shape) -> Weights {
    let image = test_image(shape, 1);
    let sd = test_sparse(shape, 2);
    calibrate(&Weights::glorot(variant, 11), shape, &image, Some(&sd))
}

// ---- An independent implementation of docs/model.md with direct loops. ----

fn layer(w: &Weights, prefix: &str) -> (Vec<f32>, Vec<f32>, Vec<usize>) {
    let p = w.layer(prefix);
    (p.weight.to_vec(), p.bias.to_vec(), p.shape.to_vec())
}

fn conv(w: &Weights, prefix: &str, x: &[f32], h: usize, wd: usize, stride: usize) -> Vec<f32> {
    let (wt, b, s) = layer(w, prefix);
    naive_conv(x, s[1], h, wd, &wt, &b, s[0], s[2], stride, s[2] / 2).0
}

fn lrelu(v: Vec<f32>) -> Vec<f32> {
    v.into_iter()
        .map(|x| if x >= 0.0 { x } else { 0.2 * x })
        .collect()
}

fn up2(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let src = |o: usize, n: usize| {
        let s = ((o as f64 + 0.5) / 2.0 - 0.5).max(0.0);
        let i0 = s.floor() as usize;
        (i0, (i0 + 1).min(n - 1), s - i0 as f64)
    };
    let mut out = vec![0.0; c * 4 * h * w];
    for ch in 0..c {
        for oy in 0..2 * h {
            for ox in 0..2 * w {
                let (y0, y1, fy) = src(oy, h);
                let (x0, x1, fx) = src(ox, w);
                let p = |y: usize, xx: usize| x[(ch * h + y) * w + xx] as f64;
                let v = (1.0 - fy) * ((1.0 - fx) * p(y0, x0) + fx * p(y0, x1))
                    + fy * ((1.0 - fx) * p(y1, x0) + fx * p(y1, x1));
                out[(ch * 2 * h + oy) * 2 * w + ox] = v as f32;
            }
        }
    }
    out
}

fn naive_forward(wts: &Weights, shape: Shape, image: &[f32], sd: &[f32]) -> Vec<f32> {
    let (h, w) = (shape.height(), shape.width());
    let vopyd = wts.variant() == Variant::VopydNet;
    let mut input = image.to_vec();
    let mut dd = Vec::new();
    if vopyd {
        let (hh, wh) = (h / 2, w / 2);
        let mut x = sd.to_vec();
        let mut m: Vec<f32> = sd
            .iter()
            .map(|&v| if v > 0.0 { 1.0 } else { 0.0 })
            .collect();
        for i in 0..5 {
            let (wt, b, s) = layer(wts, &format!("sparse.{i}"));
            let (cout, cin, k) = (s[0], s[1], s[2]);
            let xm: Vec<f32> = (0..cin * hh * wh)
                .map(|j| x[j] * m[j % (hh * wh)])
                .collect();
            let num = naive_conv(&xm, cin, hh, wh, &wt, &vec![0.0; cout], cout, k, 1, k / 2).0;
            let cnt = naive_conv(&m, 1, hh, wh, &vec![1.0; k * k], &[0.0], 1, k, 1, k / 2).0;
            x = (0..cout * hh * wh)
                .map(|j| {
                    let y = num[j] / cnt[j % (hh * wh)].max(1.0) + b[j / (hh * wh)];
                    if i < 4 {
                        y.max(0.0)
                    } else {
                        y
                    }
                })
                .collect();
            m = cnt.iter().map(|&c| c.min(1.0)).collect();
        }
        dd = up2(&x, 1, hh, wh);
        input.extend_from_slice(&dd);
    }
    // Encoder.
    let mut feats = Vec::new();
    let mut x = input;
    for k in 1..=6 {
        let (hp, wp) = shape.level(k - 1);
        let (hk, wk) = shape.level(k);
        let a = lrelu(conv(wts, &format!("encoder.{k}.a"), &x, hp, wp, 2));
        x = lrelu(conv(wts, &format!("encoder.{k}.b"), &a, hk, wk, 1));
        feats.push(x.clone());
    }
    // Decoder.
    let mut up: Vec<f32> = Vec::new();
    let mut e1 = Vec::new();
    for k in (1..=6).rev() {
        let (hk, wk) = shape.level(k);
        let mut u = feats[k - 1].clone();
        if k < 6 {
            u.extend_from_slice(&up);
        }
        let mut y = u;
        for i in 0..4 {
            y = conv(wts, &format!("decoder.{k}.conv.{i}"), &y, hk, wk, 1);
            if i < 3 {
                y = lrelu(y);
            }
        }
        assert_eq!(y.len(), DECODER_CHANNELS[3] * hk * wk);
        if k >= 2 {
            let (wt, b, _) = layer(wts, &format!("decoder.{k}.up"));
            let mut o = vec![0.0; 8 * 4 * hk * wk];
            for co in 0..8 {
                for oy in 0..2 * hk {
                    for ox in 0..2 * wk {
                        let mut acc = b[co];
                        for ci in 0..8 {
                            acc += wt[((ci * 8 + co) * 2 + oy % 2) * 2 + ox % 2]
                                * y[(ci * hk + oy / 2) * wk + ox / 2];
                        }
                        o[(co * 2 * hk + oy) * 2 * wk + ox] = acc;
                    }
                }
            }
            up = lrelu(o);
        } else {
            e1 = y;
        }
    }
    let (h1, w1) = shape.level(1);
    let d_half: Vec<f32> = e1[..h1 * w1]
        .iter()
        .map(|&v| 0.3 / (1.0 + (-v).exp()))
        .collect();
    let mut d = up2(&d_half, 1, h1, w1);
    if vopyd {
        let r: Vec<f32> = conv(wts, "skip.reduce", &dd, h, w, 1)
            .into_iter()
            .map(|v| v.max(0.0))
            .collect();
        let c: Vec<f32> = conv(wts, "skip.conv", &r, h, w, 1)
            .into_iter()
            .map(|v| v.max(0.0))
            .collect();
        let e = conv(wts, "skip.expand", &c, h, w, 1);
        let s = conv(wts, "skip.shortcut", &dd, h, w, 1);
        let hsum: Vec<f32> = e.iter().zip(&s).map(|(a, b)| (a + b).max(0.0)).collect();
        let out = conv(wts, "skip.out", &hsum, h, w, 1);
        for (di, o) in d.iter_mut().zip(out) {
            *di += o;
        }
    }
    d
}

#[test]
fn matches_a_direct_loop_implementation_of_the_spec() {
    let shape = Shape::new(64, 128).unwrap();
    for variant in [Variant::PydNet, Variant::VopydNet] {
        let weights = calibrated(variant, shape);
        let image = test_image(shape, 1);
        let sd = test_sparse(shape, 2);
        let reference = naive_forward(&weights, shape, &image, &sd);
        let (_, std) = mean_std(&reference);
        assert!(
            std > 0.01,
            "{variant}: the reference output must vary (std {std})"
        );
        let fast = CpuNet::new(weights.clone(), shape);
        assert!(
            fast.winograd_layers() >= 8,
            "{variant}: {} Winograd layers",
            fast.winograd_layers()
        );
        let exact = CpuNet::reference(weights.clone(), shape);
        assert_eq!(exact.winograd_layers(), 0);
        for (path, net) in [("reference", exact), ("fast", fast)] {
            let ours = net.forward(&image, Some(&sd)).disparity;
            let err = max_abs_diff(&ours, &reference);
            // f32 im2col/GEMM (and Winograd F(4×4, 3×3)) against
            // f64-accumulated direct loops over ~35 layers.
            assert!(
                err < 1e-4,
                "{variant} {path}: max abs disparity error {err}"
            );
            eprintln!("{variant} {path}: max abs {err:.2e} against the spec");
        }
    }
}

#[test]
fn output_is_deterministic_and_independent_of_the_thread_count() {
    // Big enough that the GEMMs split across threads; 256×512 made this one
    // test minutes long under qemu.
    let shape = Shape::new(128, 256).unwrap();
    let weights = calibrated(Variant::VopydNet, Shape::new(64, 128).unwrap());
    let net = CpuNet::new(weights, shape);
    let image = test_image(shape, 3);
    let sd = test_sparse(shape, 4);
    let a = net.forward(&image, Some(&sd));
    let b = net.forward(&image, Some(&sd));
    assert_eq!(a, b);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let c = pool.install(|| net.forward(&image, Some(&sd)));
    assert_eq!(a.disparity, c.disparity);
}

#[test]
fn added_points_change_the_output_where_they_are() {
    let shape = Shape::new(128, 256).unwrap();
    let weights = calibrated(Variant::VopydNet, shape);
    let net = CpuNet::new(weights, shape);
    let image = test_image(shape, 5);
    let mut sd = test_sparse(shape, 6);
    // Clear a 40×40 half-resolution window, then put one point in its middle.
    let (hh, wh) = shape.level(1);
    let (pi, pj) = (32usize, 64usize);
    for i in pi - 20..pi + 20 {
        for j in pj - 20..pj + 20 {
            sd[i * wh + j] = 0.0;
        }
    }
    let before = net.forward(&image, Some(&sd));
    sd[pi * wh + pj] = 0.05;
    let after = net.forward(&image, Some(&sd));
    let (h, w) = (shape.height(), shape.width());
    let dd0 = before.densified.as_ref().unwrap();
    let dd1 = after.densified.as_ref().unwrap();
    // The autoencoder's receptive field is 4 + 2 + 1 + 1 = 8 half-res cells, so
    // DD moves within 8 cells (16 px, plus one for the upsampling) of the point
    // and nowhere else.
    let (cy, cx) = (2 * pi, 2 * pj);
    let mut near_change = 0.0f32;
    for y in 0..h {
        for x in 0..w {
            let delta = (dd1[y * w + x] - dd0[y * w + x]).abs();
            let far = y.abs_diff(cy) > 18 || x.abs_diff(cx) > 18;
            if far {
                assert_eq!(delta, 0.0, "DD changed at ({y},{x}), far from the point");
            } else {
                near_change = near_change.max(delta);
            }
        }
    }
    assert!(
        near_change > 1e-3,
        "DD did not change near the point ({near_change})"
    );
    let d_change = (cy - 4..cy + 4)
        .flat_map(|y| (cx - 4..cx + 4).map(move |x| y * w + x))
        .map(|i| (after.disparity[i] - before.disparity[i]).abs())
        .fold(0.0f32, f32::max);
    assert!(
        d_change > 1e-4,
        "the disparity did not change at the point ({d_change})"
    );
    assert_eq!(hh, 64);
}

#[test]
fn pydnet_ignores_the_sparse_input() {
    let shape = Shape::new(64, 128).unwrap();
    let net = CpuNet::new(calibrated(Variant::PydNet, shape), shape);
    let image = test_image(shape, 7);
    let with = net.forward(&image, Some(&test_sparse(shape, 8)));
    let without = net.forward(&image, None);
    assert_eq!(with, without);
    assert!(with.densified.is_none() && with.skip_correction.is_none());
}

#[test]
fn post_processing_is_the_formula_applied_to_the_two_passes() {
    let shape = Shape::new(64, 128).unwrap();
    let (h, w) = (shape.height(), shape.width());
    let net = CpuNet::new(calibrated(Variant::VopydNet, shape), shape);
    let image = test_image(shape, 9);
    let sd = test_sparse(shape, 10);
    let mirror = |x: &[f32], width: usize| -> Vec<f32> {
        let mut out = x.to_vec();
        for row in out.chunks_mut(width) {
            row.reverse();
        }
        out
    };
    let d0 = net.forward(&image, Some(&sd)).disparity;
    let d1 = net
        .forward(&mirror(&image, w), Some(&mirror(&sd, w / 2)))
        .disparity;
    let d1f = mirror(&d1, w);
    // On one thread the passes run one after the other, on two at once
    // (docs/cpu.md, "Flip post-processing"): both must give the formula.
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        let pp = pool.install(|| net.disparity(&image, Some(&sd), true));
        check_post_processing(&pp, &d0, &d1f, h, w, threads);
    }
    // Without PP it is the first pass alone.
    assert_eq!(net.disparity(&image, Some(&sd), false), d0);
}

/// `pp` against the PP formula on the direct pass `d0` and the mirrored
/// pass mirrored back, `d1f`.
fn check_post_processing(pp: &[f32], d0: &[f32], d1f: &[f32], h: usize, w: usize, threads: usize) {
    for y in 0..h {
        for j in 0..w {
            let l = j as f32 / (w - 1) as f32;
            let lm = 1.0 - (20.0 * (l - 0.05)).clamp(0.0, 1.0);
            let lr = (w - 1 - j) as f32 / (w - 1) as f32;
            let rm = 1.0 - (20.0 * (lr - 0.05)).clamp(0.0, 1.0);
            let (a, b) = (d0[y * w + j], d1f[y * w + j]);
            let want = rm * a + lm * b + (1.0 - lm - rm) * (a + b) / 2.0;
            assert!(
                (pp[y * w + j] - want).abs() < 1e-6,
                "({y},{j}) on {threads} threads"
            );
        }
    }
}

#[test]
fn calibration_gives_unit_std_layers_and_a_varying_output() {
    let shape = Shape::new(64, 128).unwrap();
    let image = test_image(shape, 1);
    let sd = test_sparse(shape, 2);
    let plain = CpuNet::new(Weights::glorot(Variant::VopydNet, 11), shape);
    let (_, plain_std) = mean_std(&plain.forward(&image, Some(&sd)).pydnet_disparity);
    let net = CpuNet::new(calibrated(Variant::VopydNet, shape), shape);
    let mut stds = Vec::new();
    let out = net.forward_traced(&image, Some(&sd), &mut |name, y| {
        stds.push((name.to_string(), mean_std(y).1))
    });
    for (name, std) in &stds {
        assert!((std - 1.0).abs() < 1e-3, "{name}: std {std}");
    }
    assert_eq!(stds.len(), 5 + 12 + 24 + 5 + 3, "every traced layer");
    let (_, cal_std) = mean_std(&out.pydnet_disparity);
    assert!(cal_std > 0.01, "calibrated PyD-Net disparity std {cal_std}");
    assert!(
        plain_std < cal_std / 10.0,
        "plain Glorot collapses: {plain_std} vs {cal_std}"
    );
    assert_eq!(ENCODER_CHANNELS.len(), 6);
}

#[test]
fn infer_map_writes_the_chosen_map_and_checks_its_length() {
    use vopyd::cpu::CpuEngine;
    use vopyd::engine::{
        DepthParams, Engine, EngineError, InferRequest, MapKind, MapRequest, Prediction,
    };
    use vopyd::prep::{FrameView, PixelFormat};
    let shape = Shape::new(64, 128).unwrap();
    let mut engine = CpuEngine::new(calibrated(Variant::VopydNet, shape), shape);
    let rgb: Vec<u8> = random_values(200 * 90 * 3, 30)
        .iter()
        .map(|v| ((v + 1.0) * 127.0) as u8)
        .collect();
    let frame = FrameView::new(&rgb, 200, 90, 600, PixelFormat::Rgb8).unwrap();
    let sparse = test_sparse(shape, 31);
    let request = InferRequest {
        sparse: &sparse,
        post_process: false,
        depth: DepthParams {
            scale: 0.3,
            max_depth_m: 80.0,
        },
    };
    let mut full = Prediction::default();
    engine.infer(&frame, &request, &mut full).unwrap();
    for kind in [MapKind::Depth, MapKind::Disparity] {
        // NaN everywhere first: an element left unwritten would show.
        let mut got = vec![f32::NAN; shape.pixels()];
        let map = MapRequest::network(kind, shape);
        engine
            .infer_map(&frame, &request, &map, &mut got, &mut Prediction::default())
            .unwrap();
        assert_eq!(got, full.map(kind));
    }
    let depth = MapRequest::network(MapKind::Depth, shape);
    let mut short = vec![0.0f32; 10];
    let err = engine.infer_map(
        &frame,
        &request,
        &depth,
        &mut short,
        &mut Prediction::default(),
    );
    assert!(matches!(err, Err(EngineError::InvalidInput(_))), "{err:?}");
    // An empty grid is refused by name.
    let empty = MapRequest {
        grid: (0, 10),
        ..depth
    };
    let err = engine.infer_map(
        &frame,
        &request,
        &empty,
        &mut [],
        &mut Prediction::default(),
    );
    assert!(
        matches!(&err, Err(EngineError::InvalidInput(m)) if m.contains("empty")),
        "{err:?}"
    );
}

/// The fast path (Winograd, the implicit and packed GEMMs, the branch-free
/// ELU) against the reference on every variant, ResNets included, at a size
/// where every fast kernel runs. Each path is held to 1e-4 of the spec
/// (above, for the PyD-Net variants), so they may differ by twice that.
/// Under emulation (the aarch64 run) the ResNets are left out: they are two
/// minutes of CI there, their convolution kernels are the PyD-Nets', and the
/// branch-free ELU has its own unit test, which runs there too.
#[test]
fn fast_path_matches_the_reference_for_every_variant() {
    let shape = Shape::new(64, 128).unwrap();
    let emulated = common::slowdown() > 1;
    for variant in Variant::ALL
        .into_iter()
        .filter(|v| !(emulated && v.is_resnet()))
    {
        let (sh, sw) = shape.sparse(variant);
        let sd: Vec<f32> = random_values(sh * sw, 4)
            .iter()
            .map(|&v| {
                if v > 0.97 {
                    0.01 + 0.05 * (v - 0.97) / 0.03
                } else {
                    0.0
                }
            })
            .collect();
        let image = test_image(shape, 3);
        let weights = calibrate(&Weights::glorot(variant, 12), shape, &image, Some(&sd));
        let fast = CpuNet::new(weights.clone(), shape);
        let exact = CpuNet::reference(weights, shape);
        assert!(fast.winograd_layers() > 0 && !fast.is_reference() && exact.is_reference());
        let (a, b) = (
            fast.forward(&image, Some(&sd)).disparity,
            exact.forward(&image, Some(&sd)).disparity,
        );
        let (_, std) = mean_std(&b);
        let err = max_abs_diff(&a, &b);
        assert!(std > 0.01, "{variant}: the output must vary (std {std})");
        assert!(
            err < 1e-4,
            "{variant}: fast against reference, max abs {err}"
        );
        eprintln!("{variant}: fast against reference, max abs {err:.2e} (std {std:.3})");
    }
}
