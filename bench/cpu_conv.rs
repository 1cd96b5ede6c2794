//! The CPU engine's convolution paths side by side, on the layer shapes of
//! the networks: the reference (im2col and matrixmultiply), im2col with the
//! GEMM on weights packed at load, the implicit GEMM (no column matrix) and
//! Winograd F(4×4, 3×3) for stride-1 3×3 layers. The engine takes Winograd
//! where it pays (src/cpu/mod.rs), the implicit GEMM for the other layers and
//! im2col for 1×1 stride-1 layers. Median of 5 runs each, in
//! one process, so their ratios hold on a loaded machine.
//!
//!   RAYON_NUM_THREADS=1 cargo bench --bench cpu_conv
//!   cargo bench --bench cpu_conv -- gemm     # the GEMM alone
//!   cargo bench --bench cpu_conv -- tail     # VOPyD-Net's fused skip tail
//!   cargo bench --bench cpu_conv -- winograd # the 3×3 layers at 256×512 and 128×256
//!   cargo bench --bench cpu_conv -- encoder  # PyD-Net's encoder levels at both sizes
//!   cargo bench --bench cpu_conv -- 128,192,4,8,3,2  # one layer: in,out,h,w,k,stride
use std::time::Instant;
use vopyd::cpu::gemm::PackedA;
use vopyd::cpu::ops::{conv2d, conv2d_im2col, conv2d_implicit_gemm, Activation, Conv};
use vopyd::cpu::winograd::WinogradConv;

/// (in, out, height, width, kernel, stride) of input planes: PyD-Net's
/// decoder at 256×512, its encoder's strided layers (the first and the
/// second), the sparse autoencoder's 9×9, 5×5 and 3×3, ResNet50's first
/// convolution, its strided 1×1 projection, its bottleneck 1×1s (group 1's
/// expansion, group 3's projection and reduction) and its H/64 decoder input.
const SHAPES: [(usize, usize, usize, usize, usize, usize); 17] = [
    (96, 64, 128, 256, 3, 1),
    (64, 32, 128, 256, 3, 1),
    (32, 8, 128, 256, 3, 1),
    (16, 16, 128, 256, 3, 1),
    (8, 16, 256, 512, 3, 1),
    (128, 96, 32, 64, 3, 1),
    (192, 192, 8, 16, 3, 1),
    (4, 16, 256, 512, 3, 2),
    (16, 32, 128, 256, 3, 2),
    (16, 16, 128, 256, 5, 1),
    (1, 16, 128, 256, 9, 1),
    (3, 64, 256, 512, 7, 2),
    (512, 1024, 32, 64, 1, 2),
    (256, 64, 32, 64, 1, 1),
    (1024, 1024, 16, 32, 1, 1),
    (1024, 256, 16, 32, 1, 1),
    (2048, 512, 4, 8, 3, 1),
];

/// Median of 5 timings of `f`, each over enough calls to take ~20 ms, so
/// that a layer of a tenth of a millisecond is not timed by one call.
fn median_ms(f: &mut dyn FnMut()) -> f64 {
    let start = Instant::now();
    f();
    let once = start.elapsed().as_secs_f64();
    let reps = ((0.02 / once) as usize).clamp(1, 1000);
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..reps {
                f();
            }
            start.elapsed().as_secs_f64() * 1e3 / reps as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[2]
}

fn main() {
    let one: Option<Vec<usize>> = std::env::args().skip(1).find(|a| a.contains(',')).map(|a| {
        a.split(',')
            .map(|v| v.parse().expect("in,out,h,w,k,stride"))
            .collect()
    });
    if std::env::args().any(|a| a == "gemm") {
        return gemm_rates();
    }
    if std::env::args().any(|a| a == "tail") {
        return skip_tail();
    }
    println!(
        "{:<24} {:>14} {:>14} {:>14} {:>14}   (ms, GFLOP/s; Winograd's counts the direct FLOPs)",
        "layer", "reference", "im2col", "implicit", "winograd"
    );
    let shapes = match one.as_deref() {
        Some(&[cin, cout, h, w, k, stride]) => vec![(cin, cout, h, w, k, stride)],
        Some(_) => panic!("a layer is in,out,h,w,k,stride"),
        // The stride-1 3×3 layers, then the same layers of a 128×256
        // network (half the plane each way), where tile rows are short
        // and every Winograd product narrow.
        None if std::env::args().any(|a| a == "winograd") => {
            let stride1 = SHAPES.iter().filter(|s| s.4 == 3 && s.5 == 1);
            let halved = stride1
                .clone()
                .map(|&(i, o, h, w, k, s)| (i, o, h / 2, w / 2, k, s));
            stride1.copied().chain(halved).collect()
        }
        // PyD-Net's encoder at 256×512 and 128×256: each level's stride-2
        // 3×3 and the stride-1 3×3 after it, down to planes of 2×4.
        None if std::env::args().any(|a| a == "encoder") => {
            let mut shapes = Vec::new();
            for (h, w) in [(256, 512), (128, 256)] {
                let mut cin = 4;
                for (level, &cout) in vopyd::model::spec::ENCODER_CHANNELS.iter().enumerate() {
                    let (hl, wl) = (h >> level, w >> level);
                    shapes.push((cin, cout, hl, wl, 3, 2));
                    shapes.push((cout, cout, hl / 2, wl / 2, 3, 1));
                    cin = cout;
                }
            }
            shapes
        }
        None => SHAPES.to_vec(),
    };
    for (cin, cout, h, w, k, stride) in shapes {
        let input: Vec<f32> = (0..cin * h * w).map(|i| (i % 97) as f32 / 97.0).collect();
        let weight: Vec<f32> = (0..cout * cin * k * k)
            .map(|i| (i % 13) as f32 / 130.0 - 0.05)
            .collect();
        let bias = vec![0.1f32; cout];
        let conv = Conv {
            weight: &weight,
            bias: Some(&bias),
            in_channels: cin,
            out_channels: cout,
            kernel: k,
            stride,
            pad: k / 2,
        };
        let (ho, wo) = conv.output_size(h, w);
        let mut out = vec![0.0f32; cout * ho * wo];
        let gflop = 2.0 * (cin * cout * k * k * ho * wo) as f64 / 1e6;
        let cell = |ms: f64| format!("{ms:7.2} {:5.1}", gflop / ms);
        let reference = median_ms(&mut || conv2d(&input, h, w, &conv, Activation::Relu, &mut out));
        let packed = PackedA::new(&weight, cout, cin * k * k, cin * k * k, 1);
        let im2col = median_ms(&mut || {
            conv2d_im2col(
                &input,
                h,
                w,
                &conv,
                Some(&packed),
                Activation::Relu,
                &mut out,
            )
        });
        let implicit = median_ms(&mut || {
            conv2d_implicit_gemm(&input, h, w, &conv, &packed, Activation::Relu, &mut out)
        });
        let winograd = if k == 3 && stride == 1 {
            let fast = WinogradConv::new(&weight, &bias, cin, cout);
            cell(median_ms(&mut || {
                fast.run(&input, h, w, Activation::Relu, &mut out)
            }))
        } else {
            "-".into()
        };
        println!(
            "{:<24} {:>14} {:>14} {:>14} {:>14}",
            format!("{cin}→{cout} {k}×{k}/{stride} {h}×{w}"),
            cell(reference),
            cell(im2col),
            cell(implicit),
            winograd
        );
    }
}

/// `-- gemm`: the GEMM alone, from a product that fits in L1 to ResNet50's
/// largest 1×1, against the machine's FMA peak.
fn gemm_rates() {
    use vopyd::cpu::gemm::{gemm, pack_b};
    println!("GEMM m×k×n, GFLOP/s, one call at a time (RAYON_NUM_THREADS does not apply)");
    for (m, k, n) in [
        (6, 256, 16),
        (96, 256, 64),
        (96, 256, 256),
        (1024, 256, 256),
        (1024, 1024, 256),
    ] {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.01).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.01).collect();
        let packed = PackedA::new(&a, m, k, k, 1);
        let mut rhs = Vec::new();
        pack_b(&b, k, n, n, &mut rhs);
        let mut c = vec![0.0f32; m * n];
        let reps = (2_000_000_000 / (2 * m * k * n)).max(1);
        let ms = median_ms(&mut || {
            for _ in 0..reps {
                // SAFETY: c holds m rows of n.
                unsafe { gemm(&packed, &rhs, n, c.as_mut_ptr(), n) };
            }
        });
        let gflops = 2.0 * (m * k * n * reps) as f64 / ms / 1e6;
        println!("{:<24} {gflops:6.1}", format!("{m}×{k}×{n}"));
    }
}

/// `-- tail`: VOPyD-Net's fused skip tail at 256×512 (16 → 64 channels,
/// ReLU with the shortcut, 64 → 1), on matrixmultiply (the reference) and
/// on the GEMM with weights packed at load (the fast path).
fn skip_tail() {
    use vopyd::cpu::ops::skip_tail;
    let (plane, k, m) = (256 * 512, 16, 64);
    let values = |n: usize, seed: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 31 + seed) % 97) as f32 / 97.0 - 0.5)
            .collect()
    };
    let (mixed, dd) = (values(k * plane, 1), values(plane, 2));
    let (we, be, ws, bs, wo) = (
        values(m * k, 3),
        values(m, 4),
        values(m, 5),
        values(m, 6),
        values(m, 7),
    );
    let expand = Conv {
        weight: &we,
        bias: Some(&be),
        in_channels: k,
        out_channels: m,
        kernel: 1,
        stride: 1,
        pad: 0,
    };
    let gflop = 2.0 * (plane * m * (k + 2)) as f64 / 1e6;
    let mut out = vec![0.0f32; plane];
    let packed = PackedA::new(&we, m, k, k, 1);
    for (name, weights) in [("reference", None), ("packed", Some(&packed))] {
        let ms = median_ms(&mut || {
            skip_tail(
                &mixed,
                &dd,
                &expand,
                weights,
                (&ws, &bs),
                (&wo, &[0.1]),
                &mut out,
            )
        });
        println!(
            "skip tail 16→64→1 at 256×512, {name:<9}: {ms:7.2} ms {:6.1} GFLOP/s",
            gflop / ms
        );
    }
}
