//! The Vulkan engine against the f32 CPU reference, run through whatever
//! Vulkan device exists (lavapipe in CI) with the Khronos validation layer
//! and its synchronization validation on: any validation message fails the
//! test, a SYNC-HAZARD (a missing barrier that lavapipe forgives) included.
//!
//! Without a Vulkan loader or device the tests say so and pass, so that the
//! suite still runs on machines without Vulkan; CI installs lavapipe.

use vopyd::calibrate::calibrate;
use vopyd::cpu::{ops, CpuNet};
use vopyd::engine::{DepthParams, Engine as _, InferRequest, MapKind, MapRequest, Prediction};
use vopyd::gpu::{
    live_objects, CacheStatus, ConvFamily, GpuEngine, GpuError, GpuOptions, KernelVariant,
    Precision, ValidationLog,
};
use vopyd::model::{spec, Shape, Variant, Weights};
use vopyd::post;
use vopyd::prep::{self, FrameView, PixelFormat};
use vopyd::tensor::mean_std;

mod common;
use common::Sample;

/// Counts this thread's heap allocations, so a test can show that a frame
/// allocates nothing (the engine's own Rust code; the Vulkan driver's C
/// allocations are not seen, and the issue is about what we create).
struct CountingAlloc;

thread_local! {
    static ALLOCATIONS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn count_allocation() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        count_allocation();
        std::alloc::System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        std::alloc::System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        count_allocation();
        std::alloc::System.realloc(ptr, layout, size)
    }
}

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn allocations() -> usize {
    ALLOCATIONS.with(|c| c.get())
}

/// One engine at a time: on a 2-core CI machine, concurrent lavapipe
/// devices (each with a thread per core) next to the CPU reference only
/// oversubscribe the cores and make every test slower.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn options(precision: Precision, alias: bool) -> GpuOptions {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // The loader only warns without it, but the validation layer counts that as a message.
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    GpuOptions {
        precision,
        device: None,
        validation: true,
        sync_validation: true,
        validation_log: None,
        profile: false,
        cache_dir: None,
        frame_capacity: 1 << 20,
        alias,
        fp16_arithmetic: true,
        frame_timeout: std::time::Duration::from_secs(600),
        conv_family: None,
        refine_edges: false,
    }
}

/// Builds an engine, or `None` (with a note) where this machine has no Vulkan at all.
fn engine(weights: &Weights, shape: Shape, options: &GpuOptions) -> Option<GpuEngine> {
    match GpuEngine::new(weights, shape, options) {
        Ok(e) => Some(e),
        Err(e @ (GpuError::NoLoader(_) | GpuError::NoDevice))
            if std::env::var_os("CI").is_none() =>
        {
            eprintln!("skipping: {e}");
            None
        }
        Err(e) => panic!("cannot build the GPU engine: {e}"),
    }
}

fn assert_clean(engine: &GpuEngine) {
    let messages = engine.validation_messages();
    assert!(
        messages.is_empty(),
        "validation messages:\n{}",
        messages.join("\n")
    );
}

const DEPTH: DepthParams = DepthParams {
    scale: 0.54 * 721.5377 / 1242.0,
    max_depth_m: 80.0,
};

fn request(sparse: &[f32], pp: bool) -> InferRequest<'_> {
    InferRequest {
        sparse,
        post_process: pp,
        depth: DEPTH,
    }
}

fn calibrated(variant: Variant, shape: Shape, sample: &Sample, seed: u64) -> (Weights, Vec<f32>) {
    let image = prep::frame_to_tensor(&sample.frame(), shape);
    let weights = calibrate(
        &Weights::glorot(variant, seed),
        shape,
        &image,
        Some(&sample.sparse),
    );
    (weights, image)
}

/// (mean abs, max abs) difference.
fn diff(a: &[f32], b: &[f32]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let mut sum = 0.0f64;
    let mut max = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        let d = (*x as f64 - *y as f64).abs();
        sum += d;
        max = max.max(d);
    }
    (sum / a.len() as f64, max)
}

fn end_to_end(precision: Precision, mean_tol: f64, max_tol: f64) {
    end_to_end_of(
        Variant::VopydNet,
        Shape::default(),
        precision,
        mean_tol,
        max_tol,
    );
}

/// `variant` at `shape` on the GPU at `precision` against the CPU reference,
/// with and without PP, on calibrated seeded weights and the sample frame.
fn end_to_end_of(
    variant: Variant,
    shape: Shape,
    precision: Precision,
    mean_tol: f64,
    max_tol: f64,
) {
    end_to_end_with(variant, shape, &options(precision, true), mean_tol, max_tol);
}

/// [`end_to_end_of`] with engine options of the caller's.
fn end_to_end_with(variant: Variant, shape: Shape, opts: &GpuOptions, mean_tol: f64, max_tol: f64) {
    let precision = opts.precision;
    let sample = Sample::for_variant(shape, variant);
    let (weights, image) = calibrated(variant, shape, &sample, 7);
    let net = CpuNet::reference(weights.clone(), shape);
    let Some(mut gpu) = engine(&weights, shape, opts) else {
        return;
    };
    for pp in [false, true] {
        let sparse = variant.uses_points().then_some(sample.sparse.as_slice());
        let cpu = net.disparity(&image, sparse, pp);
        let std = mean_std(&cpu).1;
        assert!(std > 0.01, "the reference disparity must vary (std {std})");
        let mut out = Prediction::default();
        gpu.run(&sample.frame(), &request(&sample.sparse, pp), &mut out)
            .unwrap();
        let (mean, max) = diff(&out.disparity, &cpu);
        eprintln!(
            "{variant} {shape} {} pp={pp}: disparity std {std:.4}, |gpu - cpu| mean {mean:.3e} max {max:.3e}",
            precision.name()
        );
        assert!(
            mean <= mean_tol && max <= max_tol,
            "{variant} {shape} {} pp={pp}: mean {mean:.3e} (≤ {mean_tol:e}), max {max:.3e} (≤ {max_tol:e})",
            precision.name()
        );
        let depth: Vec<f32> = out
            .disparity
            .iter()
            .map(|&d| post::depth_of(d, &DEPTH))
            .collect();
        assert_eq!(depth, out.depth, "depth is scale / disparity, capped");
    }
    assert_clean(&gpu);
}

#[test]
fn fp32_matches_the_cpu_reference_at_256x512() {
    let _serial = serial();
    end_to_end(Precision::Fp32, 1e-4, 1e-3);
}

#[test]
fn fp16_matches_the_cpu_reference_at_256x512() {
    let _serial = serial();
    end_to_end(Precision::Fp16, 5e-4, 1e-2);
}

/// fp16 storage with fp32 products (`fp16_arithmetic: false`, what a device
/// without shaderFloat16 runs and `bench --fp32-products` measures): every
/// kernel family in its fp16-storage SPIR-V, within the fp16 bounds.
#[test]
fn fp16_storage_with_fp32_products_matches_the_cpu_reference() {
    let _serial = serial();
    let mut opts = options(Precision::Fp16, true);
    opts.fp16_arithmetic = false;
    let shape = Shape::new(64, 128).unwrap();
    let weights = vopyd::sample::seeded_weights(Variant::VopydNet, shape);
    if let Some(gpu) = engine(&weights, shape, &opts) {
        assert_eq!(gpu.kernel_variant(), KernelVariant::F16Storage);
    }
    end_to_end_with(Variant::VopydNet, shape, &opts, 5e-4, 1e-2);
}

/// The ResNet variants at both precisions, small enough for lavapipe in CI
/// (64×192 is non-square and ends at 1×3 at H/64, where a 2-row conv2d
/// workgroup once went wrong).
#[test]
fn resnet_variants_match_the_cpu_reference_at_a_small_size() {
    let _serial = serial();
    // Each variant at one precision, to keep CI's lavapipe time down; the
    // ignored full-size tests below cover the other pairs.
    let vo = Shape::new(64, 192).unwrap();
    end_to_end_of(Variant::VoMonodepth, vo, Precision::Fp16, 5e-4, 1e-2);
    let mono = Shape::new(64, 128).unwrap();
    end_to_end_of(Variant::Monodepth, mono, Precision::Fp32, 1e-4, 1e-3);
}

/// Each convolution family on every convolution it can run, not only those
/// the planner's rule gives it: the GEMM on 3×3, 7×7 and strided layers,
/// wide planes and the fp32 sparse branch's layers too; the direct kernel on
/// the 1×1 layers and small planes the rule now sends to the GEMM. Same
/// bounds as the rule's plans.
#[test]
fn every_convolution_family_matches_the_cpu_on_every_layer_it_takes() {
    let _serial = serial();
    for family in [ConvFamily::Gemm, ConvFamily::Direct] {
        for (variant, size, precision) in [
            (Variant::VopydNet, (64, 128), Precision::Fp16),
            (Variant::VopydNet, (64, 128), Precision::Fp32),
            (Variant::VoMonodepth, (64, 192), Precision::Fp32),
        ] {
            eprintln!("forced {family}:");
            let mut opts = options(precision, true);
            opts.conv_family = Some(family);
            let shape = Shape::new(size.0, size.1).unwrap();
            let (mean_tol, max_tol) = match precision {
                Precision::Fp16 => (5e-4, 1e-2),
                _ => (1e-4, 1e-3),
            };
            end_to_end_with(variant, shape, &opts, mean_tol, max_tol);
        }
    }
}

/// The same at the paper's shape and at 192×640: about 10 minutes each on
/// lavapipe, so CI runs the small-size test above and these run by hand on
/// a machine with a GPU (`cargo test --test gpu resnet -- --ignored`).
#[test]
#[ignore = "about 10 minutes on lavapipe; run with --ignored on a GPU"]
fn resnet_variants_match_the_cpu_reference_in_fp32() {
    let _serial = serial();
    for (variant, size) in [
        (Variant::VoMonodepth, (256, 512)),
        (Variant::Monodepth, (192, 640)),
    ] {
        let shape = Shape::new(size.0, size.1).unwrap();
        end_to_end_of(variant, shape, Precision::Fp32, 1e-4, 1e-3);
    }
}

#[test]
#[ignore = "about 10 minutes on lavapipe; run with --ignored on a GPU"]
fn resnet_variants_match_the_cpu_reference_in_fp16() {
    let _serial = serial();
    for (variant, size) in [
        (Variant::Monodepth, (256, 512)),
        (Variant::VoMonodepth, (192, 640)),
    ] {
        let shape = Shape::new(size.0, size.1).unwrap();
        end_to_end_of(variant, shape, Precision::Fp16, 5e-4, 1e-2);
    }
}

#[test]
fn pydnet_matches_the_cpu_reference() {
    let _serial = serial();
    let shape = Shape::new(128, 256).unwrap();
    let sample = Sample::new(shape);
    let (weights, image) = calibrated(Variant::PydNet, shape, &sample, 3);
    let net = CpuNet::reference(weights.clone(), shape);
    let Some(mut gpu) = engine(&weights, shape, &options(Precision::Fp32, true)) else {
        return;
    };
    for pp in [false, true] {
        let cpu = net.disparity(&image, None, pp);
        let mut out = Prediction::default();
        gpu.run(&sample.frame(), &request(&[], pp), &mut out)
            .unwrap();
        let (mean, max) = diff(&out.disparity, &cpu);
        assert!(
            mean <= 1e-4 && max <= 1e-3,
            "pp={pp}: mean {mean:e} max {max:e}"
        );
    }
    assert_clean(&gpu);
}

/// Max |gpu − cpu| relative to the reference's largest magnitude.
fn rel(gpu: &[f32], cpu: &[f32]) -> f64 {
    let scale = cpu
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs() as f64))
        .max(1e-6);
    diff(gpu, cpu).1 / scale
}

/// Each operation at a small shape against the CPU op applied to the GPU's
/// own input of that op (read back from an unaliased arena), for both batch
/// items (the second is the mirrored PP pass).
fn per_op(precision: Precision, tol: f64) {
    let shape = Shape::new(64, 128).unwrap();
    let sample = Sample::new(shape);
    let (weights, _) = calibrated(Variant::VopydNet, shape, &sample, 11);
    let Some(mut gpu) = engine(&weights, shape, &options(precision, false)) else {
        return;
    };
    let mut out = Prediction::default();
    gpu.run(&sample.frame(), &request(&sample.sparse, true), &mut out)
        .unwrap();
    assert_clean(&gpu);
    let name = precision.name();
    let (h, w) = (shape.height(), shape.width());
    let (h2, w2) = shape.level(1);
    let hw = h * w;
    let read = |n: &str| gpu.read_tensor(n).unwrap();
    let item = |v: &[f32], i: usize| v[i * v.len() / 2..(i + 1) * v.len() / 2].to_vec();
    let check = |what: &str, g: &[f32], c: &[f32]| {
        let r = rel(g, c);
        assert!(r <= tol, "{name} {what}: relative error {r:.3e} > {tol:e}");
    };

    // Frame conversion, direct and mirrored.
    // The image and DD live in the input concatenation of the estimator.
    let image = read("encoder.input");
    let cpu_image = prep::frame_to_tensor(&sample.frame(), shape);
    for i in 0..2 {
        let g = &item(&image, i)[..3 * hw];
        let c = if i == 0 {
            cpu_image.clone()
        } else {
            ops::flip_horizontal(&cpu_image, w)
        };
        check(&format!("frame_to_tensor item {i}"), g, &c);
    }

    // Sparse input, then each fused sparse convolution on its GPU input.
    let sd = read("sparse");
    check("sparse input", &item(&sd, 0), &sample.sparse);
    check(
        "sparse input flipped",
        &item(&sd, 1),
        &ops::flip_horizontal(&sample.sparse, w2),
    );
    let mut cin = 1;
    for (i, (&k, &cout)) in spec::SPARSE_KERNELS
        .iter()
        .zip(&spec::SPARSE_CHANNELS)
        .enumerate()
    {
        let x = read(if i == 0 {
            "sparse"
        } else {
            ["sparse.0", "sparse.1", "sparse.2", "sparse.3"][i - 1]
        });
        let m = read(&format!("sparse.mask.{i}"));
        let y = read(&format!("sparse.{i}"));
        let p = weights.layer(&format!("sparse.{i}"));
        let act = if i < 4 {
            ops::Activation::Relu
        } else {
            ops::Activation::Linear
        };
        for b in 0..2 {
            let (cy, cm) = ops::sparse_conv_reference(
                &item(&x, b),
                &item(&m, b),
                h2,
                w2,
                p.weight,
                p.bias,
                cin,
                cout,
                k,
                act,
            );
            check(&format!("sparse.{i} item {b}"), &item(&y, b), &cy);
            if i < 4 {
                check(
                    &format!("sparse.{i} mask item {b}"),
                    &item(&read(&format!("sparse.mask.{}", i + 1)), b),
                    &cm,
                );
            }
        }
        cin = cout;
    }
    let dd_half = read("sparse.4");
    for b in 0..2 {
        let g = &item(&image, b)[3 * hw..];
        check(
            &format!("upsample DD item {b}"),
            g,
            &ops::upsample2x(&item(&dd_half, b), 1, h2, w2),
        );
    }

    // Every dense convolution on its GPU input slice.
    let conv_check = |prefix: &str,
                      input: &str,
                      in_ch: usize,
                      output: &str,
                      out_ch: usize,
                      stride: usize,
                      act: ops::Activation| {
        let p = weights.layer(prefix);
        let info = |n: &str| gpu.tensors().iter().find(|t| t.name == n).unwrap().clone();
        let (ti, to) = (info(input), info(output));
        let (xin, yout) = (read(input), read(output));
        let (cin, cout) = (p.shape[1], p.shape[0]);
        let conv = ops::Conv {
            weight: p.weight,
            bias: Some(p.bias),
            in_channels: cin,
            out_channels: cout,
            kernel: p.shape[2],
            stride,
            pad: p.shape[2] / 2,
        };
        let (pin, pout) = (ti.height * ti.width, to.height * to.width);
        for b in 0..2 {
            let x = &item(&xin, b)[in_ch * pin..(in_ch + cin) * pin];
            let mut c = vec![0.0; cout * pout];
            ops::conv2d(x, ti.height, ti.width, &conv, act, &mut c);
            check(
                &format!("{prefix} item {b}"),
                &item(&yout, b)[out_ch * pout..(out_ch + cout) * pout],
                &c,
            );
        }
    };
    use ops::Activation::{LeakyRelu, Linear, Relu};
    // Level k's features live in the decoder's input concatenation, except
    // at the deepest level, which has none.
    let u = |k: usize| {
        if k == 6 {
            "encoder.6.b".to_string()
        } else {
            format!("decoder.{k}.input")
        }
    };
    let mut prev = "encoder.input".to_string();
    for k in 1..=6 {
        conv_check(
            &format!("encoder.{k}.a"),
            &prev,
            0,
            &format!("encoder.{k}.a"),
            0,
            2,
            LeakyRelu,
        );
        conv_check(
            &format!("encoder.{k}.b"),
            &format!("encoder.{k}.a"),
            0,
            &u(k),
            0,
            1,
            LeakyRelu,
        );
        prev = u(k);
    }
    for k in (1..=6).rev() {
        let mut input = u(k);
        for i in 0..4 {
            let out_name = format!("decoder.{k}.conv.{i}");
            conv_check(
                &out_name,
                &input,
                0,
                &out_name,
                0,
                1,
                if i == 3 { Linear } else { LeakyRelu },
            );
            input = out_name;
        }
        if k >= 2 {
            let up = weights.layer(&format!("decoder.{k}.up"));
            let e = read(&input);
            let below = read(&u(k - 1));
            let (hk, wk) = shape.level(k);
            let c = spec::ENCODER_CHANNELS[k - 2];
            for b in 0..2 {
                let mut cpu = vec![0.0; 8 * 4 * hk * wk];
                ops::conv_transpose2x2(
                    &item(&e, b),
                    hk,
                    wk,
                    up.weight,
                    up.bias,
                    8,
                    8,
                    LeakyRelu,
                    &mut cpu,
                );
                check(
                    &format!("decoder.{k}.up item {b}"),
                    &item(&below, b)[c * 4 * hk * wk..],
                    &cpu,
                );
            }
        }
    }
    // skip.reduce is fused into skip.conv's input: check the pair on the GPU's DD.
    {
        let (red, conv) = (weights.layer("skip.reduce"), weights.layer("skip.conv"));
        let mixed = read("skip.conv");
        let c = ops::Conv {
            weight: conv.weight,
            bias: Some(conv.bias),
            in_channels: 16,
            out_channels: 16,
            kernel: 3,
            stride: 1,
            pad: 1,
        };
        for b in 0..2 {
            let dd = &item(&image, b)[3 * hw..];
            let reduced: Vec<f32> = (0..16)
                .flat_map(|ch| {
                    dd.iter()
                        .map(move |&x| (red.weight[ch] * x + red.bias[ch]).max(0.0))
                })
                .collect();
            let mut cpu = vec![0.0; 16 * hw];
            ops::conv2d(&reduced, h, w, &c, Relu, &mut cpu);
            check(
                &format!("skip.reduce+conv item {b}"),
                &item(&mixed, b),
                &cpu,
            );
        }
    }

    // PyD-Net's disparity, the fused skip tail, then PP and depth.
    let acc = gpu.read_disparities().unwrap();
    let e1 = read("decoder.1.conv.3");
    let mixed = read("skip.conv");
    let mut finals = Vec::new();
    for b in 0..2 {
        let e = item(&e1, b);
        let half: Vec<f32> = e[..h2 * w2]
            .iter()
            .map(|&v| spec::DISPARITY_SCALE * ops::sigmoid(v))
            .collect();
        let d = ops::upsample2x(&half, 1, h2, w2);
        check(
            &format!("disparity D item {b}"),
            &acc[b * hw..(b + 1) * hw],
            &d,
        );
        let dd = &item(&image, b)[3 * hw..];
        let sh = weights.layer("skip.shortcut");
        let po = weights.layer("skip.out");
        let ex = weights.layer("skip.expand");
        let conv = ops::Conv {
            weight: ex.weight,
            bias: Some(ex.bias),
            in_channels: 16,
            out_channels: 64,
            kernel: 1,
            stride: 1,
            pad: 0,
        };
        let mut corr = vec![0.0; dd.len()];
        ops::skip_tail(
            &item(&mixed, b),
            dd,
            &conv,
            None,
            (sh.weight, sh.bias),
            (po.weight, po.bias),
            &mut corr,
        );
        let g = &acc[(2 + b) * hw..(3 + b) * hw];
        let cpu: Vec<f32> = acc[b * hw..(b + 1) * hw]
            .iter()
            .zip(&corr)
            .map(|(a, c)| a + c)
            .collect();
        check(&format!("skip tail item {b}"), g, &cpu);
        finals.push(g.to_vec());
    }
    let pp = post::flip_average(&finals[0], &finals[1], w);
    let (_, max) = diff(&out.disparity, &pp);
    assert!(max <= 1e-6, "{name} PP blend: max {max:e}");
    let depth: Vec<f32> = pp.iter().map(|&d| post::depth_of(d, &DEPTH)).collect();
    check("depth", &out.depth, &depth);
    assert_clean(&gpu);
}

#[test]
fn each_op_matches_the_cpu_fp32() {
    let _serial = serial();
    per_op(Precision::Fp32, 2e-5);
}

#[test]
fn each_op_matches_the_cpu_fp16() {
    let _serial = serial();
    // fp16 storage of a layer's input and of Winograd's transformed input V
    // costs up to ~4e-3 of the layer's range: the worst op reached 3.5e-3
    // and 4.0e-3 on two calibrations that differ only by the f32 rounding
    // of the resized sample frame (docs/gpu.md). A wrong kernel is off by
    // far more than 5e-3.
    per_op(Precision::Fp16, 5e-3);
}

#[test]
fn frame_conversion_handles_every_format_stride_and_scale() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::PydNet, 1);
    let Some(mut gpu) = engine(&weights, shape, &options(Precision::Fp32, false)) else {
        return;
    };
    let mut out = Prediction::default();
    // Shrinking (non-integer ratio), enlarging, and exactly the network size.
    for (fw, fh) in [(301, 97), (50, 40), (128, 64)] {
        for format in PixelFormat::ALL {
            let bpp = format.bytes_per_pixel();
            let stride = fw * bpp + 5;
            let data: Vec<u8> = (0..stride * fh)
                .map(|i| ((i * 37 + i / 7) % 251) as u8)
                .collect();
            let frame = FrameView::new(&data, fw, fh, stride, format).unwrap();
            gpu.run(&frame, &request(&[], false), &mut out).unwrap();
            let g = gpu.read_tensor("image").unwrap();
            let c = prep::frame_to_tensor(&frame, shape);
            let (_, max) = diff(&g[..c.len()], &c);
            assert!(max <= 2e-6, "{fw}x{fh} {format:?}: max {max:e}");
        }
    }
    assert_clean(&gpu);
}

#[test]
fn frames_larger_than_the_reservation_grow_it_once() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::PydNet, 1);
    let mut opts = options(Precision::Fp32, true);
    opts.frame_capacity = 1000;
    let Some(mut gpu) = engine(&weights, shape, &opts) else {
        return;
    };
    let data = vec![128u8; 640 * 480 * 3];
    let frame = FrameView::new(&data, 640, 480, 640 * 3, PixelFormat::Rgb8).unwrap();
    let mut out = Prediction::default();
    gpu.run(&frame, &request(&[], false), &mut out).unwrap();
    let before = gpu.memory().io;
    gpu.run(&frame, &request(&[], false), &mut out).unwrap();
    assert_eq!(
        gpu.memory().io,
        before,
        "no reallocation for the same frame size"
    );
    assert!(out.disparity.iter().all(|d| d.is_finite()));
    assert_clean(&gpu);
}

#[test]
fn pipeline_cache_is_written_reused_and_survives_corruption() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::PydNet, 1);
    let mut opts = options(Precision::Fp32, true);
    opts.cache_dir = Some(dir.path().to_path_buf());
    let Some(cold) = engine(&weights, shape, &opts) else {
        return;
    };
    assert_eq!(cold.load_report().cache, CacheStatus::Cold);
    drop(cold);
    let files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "one cache file per device and driver");
    let warm = engine(&weights, shape, &opts).unwrap();
    assert_eq!(warm.load_report().cache, CacheStatus::Warm);
    drop(warm);
    let good = std::fs::read(&files[0]).unwrap();
    // Intact, but keyed to another device: ignored, and saying why.
    let mut foreign = good.clone();
    foreign[8] ^= 0xff;
    std::fs::write(&files[0], &foreign).unwrap();
    let other = engine(&weights, shape, &opts).unwrap();
    assert!(
        matches!(&other.load_report().cache, CacheStatus::Ignored(why) if why.contains("another device")),
        "{:?}",
        other.load_report().cache
    );
    drop(other);
    let mut bytes = good;
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    bytes.truncate(bytes.len().max(60) - 3);
    std::fs::write(&files[0], &bytes).unwrap();
    let recovered = engine(&weights, shape, &opts).unwrap();
    assert!(matches!(
        recovered.load_report().cache,
        CacheStatus::Ignored(_)
    ));
    assert_clean(&recovered);
}

#[test]
fn bad_device_index_and_bad_inputs_are_errors_not_panics() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::VopydNet, 1);
    let mut opts = options(Precision::Fp32, true);
    opts.device = Some(99);
    match GpuEngine::new(&weights, shape, &opts) {
        Err(GpuError::NoSuchDevice { index: 99, .. }) => {}
        Err(e @ (GpuError::NoLoader(_) | GpuError::NoDevice)) => eprintln!("skipping: {e}"),
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("device 99 does not exist"),
    }
    let Some(mut gpu) = engine(&weights, shape, &options(Precision::Fp32, true)) else {
        return;
    };
    let data = vec![0u8; 30 * 20 * 3];
    let frame = FrameView::new(&data, 30, 20, 90, PixelFormat::Rgb8).unwrap();
    let err = gpu
        .run(
            &frame,
            &request(&[0.0; 7], false),
            &mut Prediction::default(),
        )
        .unwrap_err();
    assert!(matches!(err, GpuError::InvalidInput(_)), "{err}");
    assert_clean(&gpu);
}

#[test]
fn layer_timestamps_cover_every_dispatch() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::VopydNet, 1);
    let mut opts = options(Precision::Fp32, true);
    opts.profile = true;
    let Some(mut gpu) = engine(&weights, shape, &opts) else {
        return;
    };
    let sample = Sample::new(shape);
    let mut out = Prediction::default();
    gpu.run(&sample.frame(), &request(&sample.sparse, true), &mut out)
        .unwrap();
    // Later frames, profiled, without and with PP, allocate nothing.
    let frame = sample.frame();
    for pp in [false, true, false] {
        let req = request(&sample.sparse, pp);
        gpu.run(&frame, &req, &mut out).unwrap();
        let before = allocations();
        gpu.run(&frame, &req, &mut out).unwrap();
        assert_eq!(
            allocations() - before,
            0,
            "a profiled frame allocated (pp {pp})"
        );
        assert!(gpu.layer_times().iter().any(|l| l.ms > 0.0));
    }
    gpu.run(&frame, &request(&sample.sparse, true), &mut out)
        .unwrap();
    let names: Vec<String> = gpu.layer_times().iter().map(|l| l.name.clone()).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    assert_eq!(names.first(), Some(&"frame_to_tensor"));
    // The camera-size map's dispatch closes every frame (0 workgroups here).
    assert_eq!(names[names.len() - 2..], ["post.pp", "post.camera"]);
    // A camera-size REP 118 map made on the device allocates nothing either.
    let map = MapRequest {
        kind: MapKind::Depth,
        rep118: true,
        grid: (375, 1242),
    };
    let mut dst = vec![0.0; map.len()];
    let mut scratch = Prediction::default();
    let req = request(&sample.sparse, false);
    gpu.infer_map(&frame, &req, &map, &mut dst, &mut scratch)
        .unwrap();
    let before = allocations();
    gpu.infer_map(&frame, &req, &map, &mut dst, &mut scratch)
        .unwrap();
    assert_eq!(allocations() - before, 0, "a camera-size frame allocated");
    assert!(names.contains(&"decoder.1.conv.0.gemm") && !names.contains(&"post"));
    assert!(gpu.memory().activations < gpu.memory().activations_unaliased);
    assert_clean(&gpu);
}

#[test]
fn a_failure_after_device_creation_leaks_nothing() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::VopydNet, 1);
    // Kept here, so it also holds what the layer reports while the device
    // and the instance are destroyed (objects left alive, by its object tracker).
    let log = ValidationLog::default();
    let mut opts = options(Precision::Fp32, true);
    opts.validation_log = Some(log.clone());
    assert_eq!(live_objects(), 0, "no engine exists yet");
    // The count sees an engine's objects, and all of them go with it.
    let Some(gpu) = engine(&weights, shape, &opts) else {
        return;
    };
    let held = live_objects();
    assert!(held > 10, "an engine holds {held} objects");
    drop(gpu);
    assert_eq!(live_objects(), 0, "a dropped engine left objects alive");

    // A frame reservation larger than any buffer the device can bind: the
    // instance, the device and the first buffers exist when it fails.
    opts.frame_capacity = 1 << 40;
    match GpuEngine::new(&weights, shape, &opts) {
        Err(GpuError::OutOfMemory {
            context,
            needed_mib,
        }) => {
            assert!(context.contains("inputs and outputs"), "{context}");
            assert!(needed_mib > 1e6, "the plan's need is stated: {needed_mib}");
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("a 1 TiB frame reservation cannot be had"),
    }
    assert_eq!(
        live_objects(),
        0,
        "the failed construction left objects alive"
    );
    let messages = log.messages();
    assert!(
        messages.is_empty(),
        "validation messages:\n{}",
        messages.join("\n")
    );
}

/// Synchronization validation can fail these tests: a frame recorded without
/// the barriers between dispatches, each of which reads what the one before
/// wrote, is reported as read-after-write hazards, though lavapipe, running
/// one dispatch after the other, computes it right. Without synchronization
/// validation the same fault goes unseen.
///
/// Not every such pair is reported: layer 1.3.239 says nothing when the
/// second dispatch of the pair is frame_to_tensor, conv2d or conv_gemm
/// (docs/gpu.md, "Checks that stand in for a real GPU"), so the fault
/// planted here is every barrier, not one.
#[test]
fn missing_barriers_are_reported_as_sync_hazards() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let weights = Weights::glorot(Variant::PydNet, 1);
    let sample = Sample::new(shape);
    let frame = sample.frame();
    let mut out = Prediction::default();
    for sync in [true, false] {
        let mut opts = options(Precision::Fp32, true);
        opts.sync_validation = sync;
        let Some(mut gpu) = engine(&weights, shape, &opts) else {
            return;
        };
        gpu.run(&frame, &request(&[], false), &mut out).unwrap();
        assert_clean(&gpu);
        gpu.record_without_barriers().unwrap();
        gpu.run(&frame, &request(&[], false), &mut out).unwrap();
        let messages = gpu.validation_messages();
        if sync {
            let hazards = messages
                .iter()
                .filter(|m| m.contains("SYNC-HAZARD-READ-AFTER-WRITE"))
                .count();
            assert!(
                hazards > 0,
                "no SYNC-HAZARD reported for missing barriers; messages:\n{}",
                messages.join("\n")
            );
        } else {
            assert!(messages.is_empty(), "{}", messages.join("\n"));
        }
    }
}

/// The reply's map off the network's grid or with REP 118 marking, made on
/// the device by the frame's last dispatch (kernels/camera_map.comp),
/// against the CPU's rule (`post::finish_map`) applied to the same engine's
/// network-size maps of the same frame: every mode, with and without PP,
/// grids that shrink, enlarge and keep the network's, and one beyond the
/// device's bound, which falls back to the CPU. The skip module's output
/// bias is moved down by the median disparity, so that about half of the
/// pixels have no estimate (d ≤ 0: NaN), and the cap is set at the median
/// depth of the rest (+Inf beyond it).
///
/// Tolerances: exact bits (any NaN equal to any NaN), except REP 118 depth,
/// a division on the device (the same as kernels/postprocess.comp's, which
/// Vulkan allows 2.5 ulps): its finite values within 4 ulps of the CPU's
/// `scale / d`, and a pixel may be +Inf on one side only where that
/// division lies within 4 ulps of the cap.
#[test]
fn camera_size_and_rep118_maps_made_on_the_gpu_follow_the_cpu_rule() {
    let _serial = serial();
    let shape = Shape::new(64, 128).unwrap();
    let variant = Variant::VopydNet;
    let sample = Sample::for_variant(shape, variant);
    let (mut weights, _) = calibrated(variant, shape, &sample, 7);
    let Some(mut probe) = engine(&weights, shape, &options(Precision::Fp32, true)) else {
        return;
    };
    let mut out = Prediction::default();
    probe
        .run(&sample.frame(), &request(&sample.sparse, false), &mut out)
        .unwrap();
    drop(probe);
    let mut sorted = out.disparity.clone();
    sorted.sort_by(f32::total_cmp);
    weights.tensor_mut("skip.out.bias").unwrap().data[0] -= sorted[sorted.len() / 2];
    for precision in [Precision::Fp32, Precision::Fp16] {
        let Some(mut gpu) = engine(&weights, shape, &options(precision, true)) else {
            return;
        };
        let frame = sample.frame();
        let mut net = Prediction::default();
        gpu.run(&frame, &request(&sample.sparse, false), &mut net)
            .unwrap();
        let mut positive: Vec<f32> = net.disparity.iter().copied().filter(|d| *d > 0.0).collect();
        positive.sort_by(f32::total_cmp);
        let none = net.disparity.len() - positive.len();
        assert!(
            (net.disparity.len() / 4..net.disparity.len() * 3 / 4).contains(&none),
            "{none} of {} pixels without an estimate",
            net.disparity.len()
        );
        let depth = DepthParams {
            scale: DEPTH.scale,
            max_depth_m: DEPTH.scale / positive[positive.len() / 2],
        };
        let (mut infinite, mut nan) = (0, 0);
        for pp in [false, true] {
            let req = InferRequest {
                sparse: &sample.sparse,
                post_process: pp,
                depth,
            };
            gpu.run(&frame, &req, &mut net).unwrap();
            for grid in [
                (64, 128),
                (90, 200),
                (375, 1242),
                (33, 77),
                (1, 1),
                (2, 20_000),
                // At the device's bound on one side, then one past it (a
                // CPU fallback) on the other.
                (16_384, 2),
                (16_385, 1),
            ] {
                for kind in [MapKind::Disparity, MapKind::Depth] {
                    for rep118 in [false, true] {
                        let map = MapRequest { kind, rep118, grid };
                        let side = vopyd::gpu::plan::MAX_CAMERA_SIDE;
                        let on_device = grid.0 <= side && grid.1 <= side;
                        let tag =
                            format!("{precision:?} pp={pp} {grid:?} {kind:?} rep118={rep118}");
                        let mut want = vec![0.0; map.len()];
                        post::finish_map(&mut net.clone(), (64, 128), &map, &depth, &mut want);
                        let mut got = vec![-7.0; map.len()];
                        gpu.infer_map(&frame, &req, &map, &mut got, &mut Prediction::default())
                            .unwrap();
                        if kind == MapKind::Depth && rep118 && on_device {
                            common::assert_rep118_close(&tag, &got, &want, depth.max_depth_m);
                            infinite += got.iter().filter(|v| v.is_infinite()).count();
                            nan += got.iter().filter(|v| v.is_nan()).count();
                        } else {
                            let same = got
                                .iter()
                                .zip(&want)
                                .filter(|(a, b)| {
                                    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
                                })
                                .count();
                            assert_eq!(
                                same,
                                want.len(),
                                "{tag}: {} of {} differ",
                                want.len() - same,
                                want.len()
                            );
                        }
                    }
                }
            }
        }
        assert!(
            infinite > 0 && nan > 0,
            "{precision:?}: {infinite} +Inf, {nan} NaN"
        );
        assert_clean(&gpu);
    }
}

/// `refine_edges` on the GPU engine (kernels/guided_median.comp): its map
/// is the CPU filter's, applied to the GPU's own unrefined map with the
/// network's input image as the guide, on 99% of the pixels, and a weighted
/// median of its window to within its fp16 weights' rounding on the rest,
/// in fp32 and fp16, with and without PP; the service's camera-size map is
/// made from it.
#[test]
fn refined_maps_on_the_gpu_are_the_guided_median_of_its_map() {
    let _serial = serial();
    // At 128 wide the lattice's step is 1; at 256 it is 2, so 4 classes of
    // pixel share the kernel's workgroups.
    for (shape, pps) in [
        (Shape::new(64, 128).unwrap(), &[false, true][..]),
        (Shape::new(128, 256).unwrap(), &[false][..]),
    ] {
        refined_maps_match_the_cpu_filter(shape, pps);
    }
}

fn refined_maps_match_the_cpu_filter(shape: Shape, pps: &[bool]) {
    let variant = Variant::VopydNet;
    let sample = Sample::for_variant(shape, variant);
    let (weights, image) = calibrated(variant, shape, &sample, 7);
    let filter = post::GuidedMedian::default().scaled_to(shape.width());
    let (w, h) = (shape.width(), shape.height());
    let frame = sample.frame();
    for precision in [Precision::Fp32, Precision::Fp16] {
        let Some(mut plain) = engine(&weights, shape, &options(precision, true)) else {
            return;
        };
        let mut refining_options = options(precision, true);
        refining_options.refine_edges = true;
        let Some(mut refining) = engine(&weights, shape, &refining_options) else {
            return;
        };
        for &pp in pps {
            let tag = format!("{shape} {precision:?} pp={pp}");
            let req = request(&sample.sparse, pp);
            let mut unrefined = Prediction::default();
            plain.run(&frame, &req, &mut unrefined).unwrap();
            let mut got = Prediction::default();
            refining.run(&frame, &req, &mut got).unwrap();
            let mut cpu = vec![0.0; w * h];
            filter.apply(&unrefined.disparity, &image, w, h, &mut cpu);
            assert_ne!(
                cpu, unrefined.disparity,
                "{tag}: the filter changes the map"
            );
            let (mut same, mut worst) = (0, 0.0f32);
            for (p, (&a, &b)) in got.disparity.iter().zip(&cpu).enumerate() {
                if a == b {
                    same += 1;
                    continue;
                }
                let slack = median_slack(a, p, &unrefined.disparity, &image, (w, h), &filter);
                let slack = slack
                    .unwrap_or_else(|| panic!("{tag}: pixel {p}'s {a} is no sample of its window"));
                worst = worst.max(slack);
            }
            eprintln!(
                "{tag}: {same} of {} pixels as the CPU's, the rest weighted medians to within {worst:.2e} of the weight",
                w * h
            );
            // The kernel keeps its weights in fp16 (relative rounding 2^-11
            // each, so at most 2^-11 of the total in any sum of them).
            assert!(
                worst <= 1.0 / 1024.0,
                "{tag}: a pixel is {worst:e} of its window's weight from a median"
            );
            assert!(
                same * 100 >= 99 * w * h,
                "{tag}: {same} of {} pixels",
                w * h
            );
            let depth: Vec<f32> = got
                .disparity
                .iter()
                .map(|&d| post::depth_of(d, &DEPTH))
                .collect();
            assert_eq!(
                depth, got.depth,
                "{tag}: depth is scale / refined disparity"
            );
            let map = MapRequest {
                kind: MapKind::Depth,
                rep118: false,
                grid: (90, 200),
            };
            let mut expected = vec![0.0; map.len()];
            post::finish_map(&mut got.clone(), (h, w), &map, &DEPTH, &mut expected);
            let mut served = vec![0.0; map.len()];
            refining
                .infer_map(&frame, &req, &map, &mut served, &mut Prediction::default())
                .unwrap();
            assert_eq!(served, expected, "{tag}");
        }
        assert_clean(&refining);
    }
}

/// How far `value` is from being the weighted median of pixel `p`'s filter
/// window (the definition in `post::guided`: the least sample value whose
/// samples at or below it weigh at least half the total), as a share of the
/// window's total weight; weights in f32 from `exp`, as the CPU filter's.
/// 0 when it is one; `None` when it is not a sample of the window at all.
fn median_slack(
    value: f32,
    p: usize,
    disparity: &[f32],
    guide: &[f32],
    (w, h): (usize, usize),
    filter: &post::GuidedMedian,
) -> Option<f32> {
    let (reach, step) = ((filter.radius / filter.step) as isize, filter.step as isize);
    let (x, y) = ((p % w) as isize, (p / w) as isize);
    let colour = |q: usize| [guide[q], guide[w * h + q], guide[2 * w * h + q]];
    let c = colour(p);
    let (mut total, mut below, mut at_or_below, mut sampled) = (0.0f32, 0.0f32, 0.0f32, false);
    for j in -reach..=reach {
        for i in -reach..=reach {
            let (qx, qy) = (x + i * step, y + j * step);
            if qx < 0 || qy < 0 || qx >= w as isize || qy >= h as isize {
                continue;
            }
            let q = qy as usize * w + qx as usize;
            let cq = colour(q);
            let distance: f32 = (0..3).map(|k| (cq[k] - c[k]).powi(2)).sum();
            let weight = (-distance / (2.0 * filter.sigma * filter.sigma)).exp();
            total += weight;
            let d = disparity[q];
            sampled |= d == value;
            below += if d < value { weight } else { 0.0 };
            at_or_below += if d <= value { weight } else { 0.0 };
        }
    }
    let half = 0.5 * total;
    // A median: less than half strictly below, at least half at or below.
    sampled.then(|| ((below - half).max(0.0) + (half - at_or_below).max(0.0)) / total)
}
