//! `vopyd export-onnx` end to end: the exported graph run in onnxruntime
//! agrees with the CPU backend, and bad arguments get errors that name them.

mod common;

use common::{max_abs_diff, stderr, vopyd};
use std::path::Path;
use std::process::{Command, Output};
use vopyd::cpu::CpuNet;
use vopyd::model::{Shape, Variant, Weights};
use vopyd::npy;

/// The bound of the issue: onnxruntime against the CPU backend, max abs disparity.
const TOLERANCE: f32 = 1e-4;
/// Small enough for a quick run, and not the default size, so `--size` is exercised.
const SIZE: &str = "128x256";

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "vopyd failed: {}", stderr(&o));
    o
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Runs each model on its feeds in onnxruntime's CPU provider and saves the output.
/// One line per model: `model.onnx out.npy name=in.npy...`; inputs gain leading
/// dimensions up to NCHW (`[3, H, W]` → `[1, 3, H, W]`, `[h, w]` → `[1, 1, h, w]`).
const RUN_ORT: &str = r#"
import sys
import numpy as np
import onnxruntime as ort
for line in sys.stdin.read().splitlines():
    model, out, *feeds = line.split("\t")
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    inputs = {}
    for feed in feeds:
        name, path = feed.split("=", 1)
        x = np.load(path).astype(np.float32)
        while x.ndim < 4:
            x = x[None]
        inputs[name] = x
    want = sorted(i.name for i in sess.get_inputs())
    assert sorted(inputs) == want, (sorted(inputs), want)
    (result,) = sess.run(["disparity"], inputs)
    np.save(out, np.ascontiguousarray(result, dtype=np.float32))
"#;

/// Runs [`RUN_ORT`] on `jobs`, failing the test with Python's stderr if it fails.
fn run_ort(python: &str, jobs: &str) {
    let mut child = Command::new(python)
        .args(["-c", RUN_ORT])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::io::Write::write_all(&mut child.stdin.take().unwrap(), jobs.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "onnxruntime failed: {}", stderr(&out));
}

#[test]
fn onnxruntime_matches_the_cpu_backend_for_both_variants_with_and_without_pp() {
    let shape = Shape::parse(SIZE).unwrap();
    ort_matches_cpu(
        "onnxruntime_matches_the_cpu_backend_for_both_variants_with_and_without_pp",
        &[(Variant::PydNet, shape), (Variant::VopydNet, shape)],
    );
}

#[test]
fn onnxruntime_matches_the_cpu_backend_for_the_resnet_variants_at_two_sizes() {
    // The paper's shape, and a non-square one that ends at 3×10 at H/64;
    // each variant at one of them (both at both doubles a two-minute test).
    let cases = [
        (Variant::VoMonodepth, Shape::parse("256x512").unwrap()),
        (Variant::Monodepth, Shape::parse("192x640").unwrap()),
    ];
    ort_matches_cpu(
        "onnxruntime_matches_the_cpu_backend_for_the_resnet_variants_at_two_sizes",
        &cases,
    );
}

/// Exports calibrated seeded weights of each case with and without PP, runs
/// them in onnxruntime, and checks the disparity against the CPU backend.
fn ort_matches_cpu(test: &str, cases: &[(Variant, Shape)]) {
    let Some(python) = common::python_with(&["onnxruntime", "numpy"], test) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut jobs = String::new();
    let mut runs = Vec::new();
    for &(variant, shape) in cases {
        // Calibrated seeded weights: activations O(1), so 1e-4 is a real bound
        // (Glorot weights would let the output collapse to a near-constant).
        let size = shape.to_string();
        let vdir = dir.path().join(format!("{}-{size}", variant.name()));
        std::fs::create_dir(&vdir).unwrap();
        let weights = vdir.join("w.safetensors");
        ok(vopyd(&[
            "export-seeded",
            "--variant",
            variant.name(),
            "--size",
            &size,
            "--out",
            &s(&weights),
            "--inputs",
            &s(&vdir),
        ]));
        for pp in [false, true] {
            let (weights_s, model_s) = (s(&weights), s(&vdir.join(format!("pp{pp}.onnx"))));
            let mut args = vec!["export-onnx", "--weights", &weights_s, "--size", &size];
            args.extend(["--out", &model_s]);
            if pp {
                args.push("--pp");
            }
            let out = ok(vopyd(&args));
            assert!(stderr(&out).contains("opset 17"), "{}", stderr(&out));
            let result = vdir.join(format!("ort_pp{pp}.npy"));
            jobs += &format!(
                "{model_s}\t{}\timage={}",
                s(&result),
                s(&vdir.join("image.npy"))
            );
            if variant.uses_points() {
                jobs += &format!("\tsparse={}", s(&vdir.join("sparse.npy")));
            }
            jobs.push('\n');
            runs.push((variant, shape, pp, weights.clone(), vdir.clone(), result));
        }
    }
    run_ort(&python, &jobs);

    let mut direct = None;
    for (variant, shape, pp, weights, vdir, result) in runs {
        let (h, w) = (shape.height() as u64, shape.width() as u64);
        let (_, image) = npy::read_f32(&vdir.join("image.npy")).unwrap();
        let (_, sparse) = npy::read_f32(&vdir.join("sparse.npy")).unwrap();
        let net = CpuNet::reference(Weights::load(&weights).unwrap(), shape);
        let sparse = variant.uses_points().then_some(sparse.as_slice());
        let want = net.disparity(&image, sparse, pp);
        let (dims, got) = npy::read_f32(&result).unwrap();
        assert_eq!(dims, vec![1, 1, h, w], "{variant} {shape} pp={pp}");
        let diff = max_abs_diff(&got, &want);
        let (mean, std) = vopyd::tensor::mean_std(&want);
        eprintln!(
            "{variant} {shape} pp={pp}: max abs {diff:.2e} (disparity mean {mean:.3}, std {std:.3})"
        );
        assert!(
            diff <= TOLERANCE,
            "{variant} {shape} pp={pp}: onnxruntime differs from cpu by {diff:e}"
        );
        // The bound means something only if the map is not flat.
        assert!(
            std > 0.01,
            "{variant} {shape}: disparity std {std} is too flat to compare"
        );
        if pp {
            // And the PP graph really post-processes: it differs from the direct pass.
            let d: &Vec<f32> = direct.as_ref().unwrap();
            assert!(
                max_abs_diff(&got, d) > 1e-3,
                "{variant} {shape}: --pp changed nothing"
            );
        } else {
            direct = Some(want);
        }
    }
}

#[test]
fn dynamic_batch_pp_graph_post_processes_each_image_on_its_own() {
    let Some(python) = common::python_with(
        &["onnxruntime", "numpy"],
        "dynamic_batch_pp_graph_post_processes_each_image_on_its_own",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| s(&dir.path().join(name));
    let shape = Shape::parse(SIZE).unwrap();
    ok(vopyd(&[
        "export-seeded",
        "--size",
        SIZE,
        "--out",
        &p("w.safetensors"),
        "--inputs",
        &p(""),
    ]));
    ok(vopyd(&[
        "export-onnx",
        "--weights",
        &p("w.safetensors"),
        "--size",
        SIZE,
        "--pp",
        "--dynamic-batch",
        "--out",
        &p("m.onnx"),
    ]));
    // A batch of two different images: the sample and its mirror image (with its points mirrored).
    let (_, image) = npy::read_f32(&dir.path().join("image.npy")).unwrap();
    let (_, sparse) = npy::read_f32(&dir.path().join("sparse.npy")).unwrap();
    let (h, w) = (shape.height(), shape.width());
    let mirror = |v: &[f32], w: usize| -> Vec<f32> {
        v.chunks_exact(w)
            .flat_map(|row| row.iter().rev().copied())
            .collect()
    };
    let (image2, sparse2) = (mirror(&image, w), mirror(&sparse, w / 2));
    let images = [image.clone(), image2.clone()].concat();
    let sparses = [sparse.clone(), sparse2.clone()].concat();
    let (h, w64, h2, w2) = (h as u64, w as u64, h as u64 / 2, w as u64 / 2);
    npy::write_f32(&dir.path().join("images.npy"), &[2, 3, h, w64], &images).unwrap();
    npy::write_f32(&dir.path().join("sparses.npy"), &[2, 1, h2, w2], &sparses).unwrap();
    let jobs = format!(
        "{}\t{}\timage={}\tsparse={}\n",
        p("m.onnx"),
        p("out.npy"),
        p("images.npy"),
        p("sparses.npy")
    );
    run_ort(&python, &jobs);
    let (dims, got) = npy::read_f32(&dir.path().join("out.npy")).unwrap();
    assert_eq!(dims, vec![2, 1, h, w64]);
    let net = CpuNet::reference(
        Weights::load(dir.path().join("w.safetensors")).unwrap(),
        shape,
    );
    let n = (h * w64) as usize;
    for (i, (img, sd)) in [(&image, &sparse), (&image2, &sparse2)]
        .into_iter()
        .enumerate()
    {
        let want = net.disparity(img, Some(sd), true);
        let diff = max_abs_diff(&got[i * n..(i + 1) * n], &want);
        assert!(
            diff <= TOLERANCE,
            "batch item {i}: onnxruntime differs from cpu by {diff:e}"
        );
    }
    // The two items differ, so a graph that mixed them up would fail above.
    assert!(max_abs_diff(&got[..n], &got[n..]) > 1e-3);
}

#[test]
fn seeded_export_equals_export_of_the_seeded_weights_file() {
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("w.safetensors");
    let (a, b) = (dir.path().join("a.onnx"), dir.path().join("b.onnx"));
    ok(vopyd(&[
        "export-seeded",
        "--variant",
        "pydnet",
        "--size",
        SIZE,
        "--out",
        &s(&weights),
    ]));
    ok(vopyd(&[
        "export-onnx",
        "--variant",
        "pydnet",
        "--size",
        SIZE,
        "--out",
        &s(&a),
        "--pp",
    ]));
    ok(vopyd(&[
        "export-onnx",
        "--weights",
        &s(&weights),
        "--size",
        SIZE,
        "--out",
        &s(&b),
        "--pp",
    ]));
    let bytes = std::fs::read(&a).unwrap();
    // 1,971,624 f32 parameters, plus the graph.
    assert!(bytes.len() > 4 * 1_971_624, "{} bytes", bytes.len());
    assert_eq!(bytes, std::fs::read(&b).unwrap());
}

#[test]
fn bad_arguments_get_errors_that_name_them() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("w.safetensors");
    Weights::glorot(Variant::PydNet, 3)
        .save(&good, vopyd::model::weights::StorageDtype::F32)
        .unwrap();
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"not weights").unwrap();
    let out = dir.path().join("m.onnx");
    // export-onnx --weights WEIGHTS --out OUT EXTRA... must fail naming every needle.
    let fails = |weights: &Path, out: &Path, extra: &[&str], needles: &[&str]| {
        let (weights, out) = (s(weights), s(out));
        let mut args = vec!["export-onnx", "--weights", &weights, "--out", &out];
        args.extend(extra);
        let o = vopyd(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let text = stderr(&o);
        for n in needles {
            assert!(text.contains(n), "{args:?}: {text:?} lacks {n:?}");
        }
        assert!(!text.contains("panicked"), "{text}");
    };
    let missing = dir.path().join("nope.safetensors");
    fails(&missing, &out, &[], &["nope.safetensors"]);
    fails(
        &junk,
        &out,
        &[],
        &["junk.safetensors", "not a valid safetensors file"],
    );
    fails(
        &good,
        &out,
        &["--variant", "vopydnet"],
        &["holds pydnet weights, not vopydnet"],
    );
    let unwritable = dir.path().join("missing-dir/m.onnx");
    fails(&good, &unwritable, &[], &["missing-dir/m.onnx", "writable"]);
    fails(
        &good,
        &out,
        &["--opset", "11"],
        &["opset 11 is not supported"],
    );
    fails(&good, &out, &["--size", "100x200"], &["multiples of 64"]);
    assert!(!out.exists(), "a failed export left a file");
}
