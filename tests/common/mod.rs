//! Helpers shared by the integration tests.
#![allow(dead_code)]

/// REP 118 depths from a GPU's division against the CPU's (`post::depth_or_invalid`),
/// where Vulkan allows a division 2.5 ulps: NaN where the other is NaN, every
/// finite value positive and at most `cap`, finite values within 4 ulps, and
/// +Inf (never -Inf) against a finite value only where that value lies
/// within 4 ulps of `cap`.
pub fn assert_rep118_close(what: &str, got: &[f32], want: &[f32], cap: f32) {
    assert_eq!(got.len(), want.len(), "{what}: sizes differ");
    let ulps = |a: f32, b: f32| (i64::from(a.to_bits()) - i64::from(b.to_bits())).abs();
    let depth = |v: f32| v.is_finite() && v > 0.0 && v <= cap;
    for (j, (&g, &w)) in got.iter().zip(want).enumerate() {
        let ok = (g.is_nan() && w.is_nan())
            || (g == f32::INFINITY && w == f32::INFINITY)
            || (depth(g) && depth(w) && ulps(g, w) <= 4)
            || (g == f32::INFINITY && depth(w) && ulps(w, cap) <= 4)
            || (w == f32::INFINITY && depth(g) && ulps(g, cap) <= 4);
        assert!(ok, "{what}: pixel {j}: {g} against {w}");
    }
}

/// Deterministic pseudo-random values in [-1, 1) (SplitMix64), independent of the crate's RNG.
pub fn random_values(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    (0..n)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Largest absolute difference between two slices of equal length.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Direct (naive loop) convolution, NCHW single image, weight [out, in, k, k].
#[allow(clippy::too_many_arguments)]
pub fn naive_conv(
    input: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    weight: &[f32],
    bias: &[f32],
    cout: usize,
    k: usize,
    stride: usize,
    pad: usize,
) -> (Vec<f32>, usize, usize) {
    let ho = (h + 2 * pad - k) / stride + 1;
    let wo = (w + 2 * pad - k) / stride + 1;
    let mut out = vec![0.0f32; cout * ho * wo];
    for co in 0..cout {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut acc = bias[co] as f64;
                for ci in 0..cin {
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * stride + ky) as isize - pad as isize;
                            let ix = (ox * stride + kx) as isize - pad as isize;
                            if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                acc += weight[((co * cin + ci) * k + ky) * k + kx] as f64
                                    * input[(ci * h + iy as usize) * w + ix as usize] as f64;
                            }
                        }
                    }
                }
                out[(co * ho + oy) * wo + ox] = acc as f32;
            }
        }
    }
    (out, ho, wo)
}

/// The `vopyd` binary under test. With `VOPYD_TEST_RUNNER` set (for example
/// `qemu-aarch64 -L /usr/aarch64-linux-gnu`, as cross/test-aarch64.sh sets it
/// for the aarch64 build) the binary runs through that command.
pub fn vopyd_command() -> std::process::Command {
    let bin = env!("CARGO_BIN_EXE_vopyd");
    match std::env::var("VOPYD_TEST_RUNNER") {
        Ok(runner) if !runner.trim().is_empty() => {
            let mut parts = runner.split_whitespace();
            let mut cmd = std::process::Command::new(parts.next().expect("a runner command"));
            cmd.args(parts).arg(bin);
            cmd
        }
        _ => std::process::Command::new(bin),
    }
}

/// Factor by which timeouts stretch where the binary runs emulated:
/// `VOPYD_TEST_SLOWDOWN` (cross/test-aarch64.sh sets it for qemu), default 1.
pub fn slowdown() -> u32 {
    std::env::var("VOPYD_TEST_SLOWDOWN")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&v| v >= 1)
        .unwrap_or(1)
}

/// Runs the binary under test with `args` and collects its output.
pub fn vopyd(args: &[&str]) -> std::process::Output {
    vopyd_command()
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Waits for `child` to exit, polling every `poll`, up to 30 s (stretched by
/// [`slowdown`]); past that the test fails with `what` and `log()`.
pub fn wait_for_exit(
    child: &mut std::process::Child,
    poll: std::time::Duration,
    what: &str,
    log: impl Fn() -> String,
) -> std::process::ExitStatus {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30) * slowdown();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(std::time::Instant::now() < deadline, "{what}:\n{}", log());
        std::thread::sleep(poll);
    }
}

/// A process's stderr as text.
pub fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A Python interpreter that can import every one of `modules`:
/// `VOPYD_PYTHON`, else the `.venv` that .ci/setup makes, else `python3` on
/// PATH. Where it cannot, `None` after a note naming `test`, so that the test
/// skips; under CI (where .ci/setup has made .venv) that is a failure instead.
pub fn python_with(modules: &[&str], test: &str) -> Option<String> {
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python3");
    let python = std::env::var("VOPYD_PYTHON").unwrap_or_else(|_| {
        if venv.exists() {
            venv.display().to_string()
        } else {
            "python3".into()
        }
    });
    let imports = format!("import {}", modules.join(", "));
    let probe = std::process::Command::new(&python)
        .args(["-c", &imports])
        .output();
    if matches!(&probe, Ok(o) if o.status.success()) {
        return Some(python);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "{python} cannot run `{imports}`: run bash .ci/setup"
    );
    eprintln!(
        "SKIPPED {test}: {python} cannot run `{imports}` (bash .ci/setup makes .venv with them)"
    );
    None
}

/// The embedded sample frame, with its VO points rasterised for one variant.
pub struct Sample {
    pub rgb: Vec<u8>,
    pub width: usize,
    pub height: usize,
    /// The points' disparity on `variant`'s sparse grid (baseline 0.54 m).
    pub sparse: Vec<f32>,
}

impl Sample {
    /// The sample rasterised for VOPyD-Net.
    pub fn new(shape: vopyd::model::Shape) -> Sample {
        Sample::for_variant(shape, vopyd::model::Variant::VopydNet)
    }

    /// The sample with its points rasterised at `variant`'s sparse resolution.
    pub fn for_variant(shape: vopyd::model::Shape, variant: vopyd::model::Variant) -> Sample {
        use vopyd::{prep, sample};
        let img = image::load_from_memory(sample::FRAME_PNG)
            .unwrap()
            .to_rgb8();
        let (width, height) = (img.width() as usize, img.height() as usize);
        let points = prep::parse_points(sample::POINTS_TXT, sample::ORIGIN).unwrap();
        let (gh, gw) = shape.sparse(variant);
        let mut sparse = Vec::new();
        prep::rasterize(
            &points,
            prep::PointsFrame::Camera,
            &sample::INTRINSICS,
            width,
            height,
            gh,
            gw,
            0.54,
            &mut sparse,
        );
        Sample {
            rgb: img.into_raw(),
            width,
            height,
            sparse,
        }
    }

    /// The frame as the engines take it.
    pub fn frame(&self) -> vopyd::prep::FrameView<'_> {
        vopyd::prep::FrameView::new(
            &self.rgb,
            self.width,
            self.height,
            self.width * 3,
            vopyd::prep::PixelFormat::Rgb8,
        )
        .unwrap()
    }
}

/// Where cargo put libvopyd_client.so for this test (a dev-dependency's
/// libraries land beside the test binary).
pub fn library_dir() -> std::path::PathBuf {
    let dir = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    assert!(
        dir.join("libvopyd_client.so").exists(),
        "no libvopyd_client.so in {}",
        dir.display()
    );
    dir
}

/// Builds `examples/<example>`'s `target` with its Makefile into `out`,
/// against this build's client library; `None` (a skip with a note) where
/// make or the compiler is missing, except under CI.
pub fn build_example(
    example: &str,
    target: &str,
    out: &std::path::Path,
) -> Option<std::path::PathBuf> {
    let run = std::process::Command::new("make")
        .arg("-s")
        .arg("-C")
        .arg(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("examples")
                .join(example),
        )
        .arg(format!("VOPYD_LIB={}", library_dir().display()))
        .arg(format!("O={}", out.display()))
        .output();
    match run {
        Ok(o) if o.status.success() => Some(out.join(target)),
        Ok(o) => {
            let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
            let missing_tool = text.contains("not found") || text.contains("No such file");
            assert!(
                missing_tool && std::env::var_os("CI").is_none(),
                "examples/{example} does not build:\n{text}"
            );
            eprintln!(
                "SKIPPED: examples/{example} needs a compiler and libstb-dev (bash .ci/setup): {text}"
            );
            None
        }
        Err(e) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "make is not installed ({e}): run bash .ci/setup"
            );
            eprintln!("SKIPPED: make is not installed ({e})");
            None
        }
    }
}
