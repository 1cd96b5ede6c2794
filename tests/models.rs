//! The trained models shipped in models/: their format, and that they are trained.

use std::path::{Path, PathBuf};
use vopyd::cpu::CpuEngine;
use vopyd::dataset::Dataset;
use vopyd::eval::{self, Metrics};
use vopyd::model::{Shape, Variant, Weights};

fn model(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}

#[test]
fn shipped_models_are_f16_and_record_their_training_size() {
    // Round 4 trained both at 256x512, the service's shape, and the
    // binary embeds the files in models/ as its defaults.
    for (file, variant, trained_at, embedded) in [
        (
            "vopydnet.safetensors",
            Variant::VopydNet,
            (256, 512),
            vopyd::sample::VOPYDNET_MODEL,
        ),
        (
            "pydnet.safetensors",
            Variant::PydNet,
            (256, 512),
            vopyd::sample::PYDNET_MODEL,
        ),
    ] {
        let bytes = std::fs::read(model(file)).unwrap();
        // Not assert_eq: a mismatch would print 4 MB of bytes.
        assert!(embedded == &bytes[..], "{file} is not the embedded default");
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert!(
            st.tensors()
                .iter()
                .all(|(_, t)| t.dtype() == safetensors::Dtype::F16),
            "{file} must be stored as F16"
        );
        let w = Weights::from_bytes(&bytes, file).unwrap();
        assert_eq!(w.variant(), variant, "{file}");
        assert_eq!(
            w.trained_size(),
            Some(Shape::new(trained_at.0, trained_at.1).unwrap()),
            "{file}"
        );
    }
}

fn sample_metrics(weights: Weights) -> Metrics {
    sample_report(weights, 1.0).metrics
}

/// The embedded sample's dataset, and the size `weights` run at on it.
fn sample_dataset_and_shape(weights: &Weights) -> (Dataset, Shape) {
    let dataset = Dataset::open(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/data/sample"
    )))
    .unwrap();
    let shape = weights
        .trained_size()
        .unwrap_or(Shape::new(128, 256).unwrap());
    (dataset, shape)
}

fn sample_report(weights: Weights, point_scale: f32) -> eval::EvalReport {
    let (dataset, shape) = sample_dataset_and_shape(&weights);
    let mut engine = CpuEngine::new(weights, shape);
    eval::evaluate(
        &mut engine,
        &dataset,
        vopyd::dataset::PointsSource::Mono,
        false,
        None,
        point_scale,
        &mut || {},
    )
    .unwrap()
}

#[test]
fn the_final_map_of_eval_map_is_what_eval_scores_points_and_scale_included() {
    // `evaluate_network_map` rasterises the points itself; its final map on
    // the CPU reference must be the engine's prediction, so both score alike
    // (with the points scaled too), while DD, the VO branch's map, does not.
    let weights = Weights::from_bytes(
        vopyd::sample::VOPYDNET_MODEL,
        vopyd::sample::VOPYDNET_MODEL_ORIGIN,
    )
    .unwrap();
    let (dataset, shape) = sample_dataset_and_shape(&weights);
    let net = vopyd::cpu::CpuNet::new(weights.clone(), shape);
    let points = vopyd::dataset::PointsSource::Mono;
    for scale in [1.0, 2.0] {
        let engine = sample_report(weights.clone(), scale);
        let map = |m| {
            eval::evaluate_network_map(&net, &dataset, points, None, scale, m, &mut || {}).unwrap()
        };
        let own = map(eval::NetworkMap::Final);
        for (name, a, b) in [
            ("abs rel", engine.metrics.abs_rel, own.metrics.abs_rel),
            ("rmse", engine.metrics.rmse, own.metrics.rmse),
            ("δ<1.25", engine.metrics.a1, own.metrics.a1),
            ("median ratio", engine.median_ratio, own.median_ratio),
            ("edge F1", engine.boundary.f1, own.boundary.f1),
        ] {
            assert!(
                (a - b).abs() <= 1e-6 * a.abs().max(1.0),
                "scale {scale} {name}: {a} vs {b}"
            );
        }
        let dd = map(eval::NetworkMap::Densified);
        assert!(
            (dd.metrics.abs_rel - own.metrics.abs_rel).abs() > 0.01,
            "{} vs {}",
            dd.metrics.abs_rel,
            own.metrics.abs_rel
        );
    }
}

#[test]
fn point_scale_rescales_the_score_of_a_network_that_ignores_points() {
    // PyD-Net never sees the points: scaling them by 2 leaves its depth as
    // it was, and the score divides it by 2, so its median ratio halves.
    let pydnet = || Weights::load(model("pydnet.safetensors")).unwrap();
    let at_one = sample_report(pydnet(), 1.0).median_ratio;
    let at_two = sample_report(pydnet(), 2.0).median_ratio;
    assert!(at_one.is_finite() && at_one > 0.0, "median ratio {at_one}");
    // Not exactly: the score caps depth at 80 m before the ratio, so the few
    // pixels predicted beyond it at S = 1 and not at S = 2 change rank.
    assert!(
        (at_two * 2.0 / at_one - 1.0).abs() < 1e-3,
        "median ratio {at_one} at 1, {at_two} at 2"
    );
}

#[test]
fn the_shipped_models_are_trained_not_seeded() {
    // On the sample sequence (another seed than the training data), trained
    // depth is far closer to the ground truth than the seeded stand-in's.
    let shape = Shape::new(128, 256).unwrap();
    let seeded = sample_metrics(vopyd::sample::seeded_weights(Variant::VopydNet, shape));
    let vopyd = sample_metrics(Weights::load(model("vopydnet.safetensors")).unwrap());
    let pydnet = sample_metrics(Weights::load(model("pydnet.safetensors")).unwrap());
    assert!(seeded.abs_rel > 0.5, "seeded abs rel {}", seeded.abs_rel);
    assert!(
        vopyd.abs_rel < 0.3 && vopyd.a1 > 0.6,
        "VOPyD-Net: {vopyd:?}"
    );
    assert!(pydnet.abs_rel < 0.4, "PyD-Net: {pydnet:?}");
}

/// What the VO branch of `weights` makes of each frame of the sample
/// sequence (a seed that training never saw), with its monocular points:
/// the relative error of DD against SD at the points, DD's range, and the
/// relative error of the final disparity at the points.
fn vo_branch_on_the_sample(weights: Weights) -> Vec<(f32, (f32, f32), f32)> {
    use vopyd::prep::{self, FrameView, PixelFormat, PointsFrame};
    let dataset = Dataset::open(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/data/sample"
    )))
    .unwrap();
    let shape = weights.trained_size().unwrap();
    let net = vopyd::cpu::CpuNet::new(weights, shape);
    let seq = &dataset.sequences[0];
    let (h, w) = (shape.height(), shape.width());
    (0..seq.len())
        .map(|i| {
            let left = seq.left(i).unwrap();
            let (cw, ch) = (left.width() as usize, left.height() as usize);
            let view = FrameView::new(left.as_raw(), cw, ch, 3 * cw, PixelFormat::Rgb8).unwrap();
            let image = prep::frame_to_tensor(&view, shape);
            let points = mono_points(seq, i);
            let raster = |gh: usize, gw: usize| {
                let mut grid = Vec::new();
                prep::rasterize(
                    &points,
                    PointsFrame::Camera,
                    &seq.calib.intrinsics(),
                    cw,
                    ch,
                    gh,
                    gw,
                    seq.calib.baseline as f32,
                    &mut grid,
                );
                grid
            };
            let (sd_half, sd_full) = (raster(h / 2, w / 2), raster(h, w));
            let dd = net.sparse_autoencoder(&sd_half);
            let range = dd
                .iter()
                .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
            let out = net.forward(&image, Some(&sd_half));
            (
                relative_error_at_points(&dd, &sd_half),
                range,
                relative_error_at_points(&out.disparity, &sd_full),
            )
        })
        .collect()
}

/// Frame `i`'s monocular VO points, in the camera frame.
fn mono_points(seq: &vopyd::dataset::Sequence, i: usize) -> Vec<glam::Vec3> {
    let (_, points) = seq.points(i, vopyd::dataset::PointsSource::Mono).unwrap();
    points
        .unwrap()
        .into_iter()
        .map(glam::Vec3::from_array)
        .collect()
}

/// The median over the pixels where SD has a point of |x − SD| / SD.
///
/// The median, because the branch is meant to smooth: monocular VO points
/// carry 5% depth noise and a scale drift, and where a near point sits
/// beside a far one at a depth edge the densified map lies between them.
/// The mean of the same errors is about twice the median on the sample.
fn relative_error_at_points(map: &[f32], sparse: &[f32]) -> f32 {
    let mut errors: Vec<f32> = map
        .iter()
        .zip(sparse)
        .filter(|(_, &s)| s > 0.0)
        .map(|(&m, &s)| (m - s).abs() / s)
        .collect();
    assert!(!errors.is_empty(), "no point in the frame");
    let mid = errors.len() / 2;
    *errors.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The shipped VOPyD-Net (round 4, from round 3's), whose VO branch trained
/// from the fixed start of issue 12. Round 2's, which round 3 replaced,
/// fails the two tests below (its DD spans ±10 and is 30% off SD at the
/// points).
fn shipped_vopydnet() -> Weights {
    Weights::load(model("vopydnet.safetensors")).unwrap()
}

#[test]
fn the_trained_vo_branch_follows_its_points_and_stays_a_disparity() {
    // Issue 12's contract for the VO branch, on a trained model: DD within
    // 10% of SD at the points (the median point) and inside [0, 0.3] of the
    // width everywhere, and the final disparity within 10% of SD at the points.
    let frames = vo_branch_on_the_sample(shipped_vopydnet());
    for (i, &(dd_error, (lo, hi), disparity_error)) in frames.iter().enumerate() {
        eprintln!("frame {i}: DD {dd_error:.4} off SD at the points, DD in [{lo:.4}, {hi:.4}], d {disparity_error:.4} off SD");
        assert!(
            dd_error < 0.10,
            "frame {i}: DD is {dd_error:.3} off SD at the points"
        );
        assert!(lo >= 0.0 && hi <= 0.3, "frame {i}: DD spans [{lo}, {hi}]");
        assert!(
            disparity_error < 0.10,
            "frame {i}: the disparity is {disparity_error:.3} off SD at the points"
        );
    }
}

#[test]
fn the_trained_vopydnet_reads_its_scale_from_the_points() {
    // Scaling every VO point's depth by s must move the predicted depth by
    // about s (issue 12: within 25% of it, over s = 0.25 to 4). The score
    // divides the prediction by s, so a network that follows its points
    // keeps its median ratio d/d* as at s = 1; one that ignores them (the
    // PyD-Net test above) has it times 1/s.
    let at_one = sample_report(shipped_vopydnet(), 1.0).median_ratio;
    for s in [0.25, 0.5, 2.0, 4.0] {
        let moved = s * sample_report(shipped_vopydnet(), s as f32).median_ratio / at_one;
        eprintln!("points ×{s}: median depth ×{moved:.3}");
        assert!(
            (moved / s - 1.0).abs() <= 0.25,
            "points ×{s} moved the median depth ×{moved:.3}"
        );
    }
}

/// Runs models/ship-check.py on a candidate and a shipped folder.
fn ship_check(candidate: &Path, shipped: &Path) -> std::process::Output {
    std::process::Command::new("python3")
        .arg(model("ship-check.py"))
        .arg(candidate)
        .arg(shipped)
        .output()
        .expect("python3 runs models/ship-check.py")
}

#[test]
fn ship_check_applies_the_shipping_rule_to_real_eval_reports() {
    // The shipped model's report on the embedded sample, as `vopyd eval
    // --json` writes it, stands for every held-out set; candidates are it
    // with one number moved, so each verdict has one cause.
    let report = serde_json::to_value(sample_report(shipped_vopydnet(), 1.0)).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let (shipped, candidate) = (tmp.path().join("shipped"), tmp.path().join("run"));
    std::fs::create_dir_all(&shipped).unwrap();
    std::fs::create_dir_all(&candidate).unwrap();
    let sets = ["test3", "test4", "test", "test2"];
    let scaled = |v: &serde_json::Value, edits: &[(&str, &str, f64)]| {
        let mut v = v.clone();
        for (group, key, factor) in edits {
            let x = v[group][key].as_f64().unwrap();
            v[group][key] = (x * factor).into();
        }
        v
    };
    let write = |path: PathBuf, v: &serde_json::Value| {
        std::fs::write(path, serde_json::to_string(v).unwrap()).unwrap()
    };
    // The points alone: half again the shipped model's errors.
    let points = scaled(
        &report,
        &[("metrics", "abs_rel", 1.5), ("metrics", "rmse", 1.5)],
    );
    for s in sets {
        write(shipped.join(format!("vopydnet-{s}.json")), &report);
        write(shipped.join(format!("points-{s}.json")), &points);
    }
    // Better everywhere, edges up by 10%: ships.
    let better = scaled(
        &report,
        &[
            ("metrics", "abs_rel", 0.99),
            ("metrics", "sq_rel", 0.99),
            ("metrics", "rmse", 0.99),
            ("metrics", "rmse_log", 0.99),
            ("boundary", "f1", 1.1),
        ],
    );
    let verdict = |edit: &dyn Fn(&str) -> serde_json::Value| {
        for s in sets {
            write(candidate.join(format!("eval-{s}.json")), &edit(s));
        }
        let out = ship_check(&candidate, &shipped);
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.code(), text)
    };
    let (code, text) = verdict(&|_| better.clone());
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("ships"), "{text}");

    // One Eigen metric a little worse on one of world 1's sets: refused, named.
    let (code, text) = verdict(&|s| {
        if s == "test2" {
            scaled(&better, &[("metrics", "a1", 0.999)])
        } else {
            better.clone()
        }
    });
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("test2: a1"), "{text}");

    // Edge F1 not rising on a world-2 set: refused; on a world-1 set it does not count.
    let (code, text) = verdict(&|s| match s {
        "test4" => scaled(&better, &[("boundary", "f1", 1.0 / 1.1)]),
        "test" => scaled(&better, &[("boundary", "f1", 0.5)]),
        _ => better.clone(),
    });
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("test4: edge F1"), "{text}");
    assert!(!text.contains("test: edge F1"), "{text}");

    // Better than the shipped model but not than the points alone: refused.
    write(
        shipped.join("points-test3.json"),
        &scaled(&report, &[("metrics", "abs_rel", 0.5)]),
    );
    let (code, text) = verdict(&|_| better.clone());
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("test3: abs_rel") && text.contains("points alone"),
        "{text}"
    );

    // A missing report is an error that names the file.
    std::fs::remove_file(candidate.join("eval-test.json")).unwrap();
    let out = ship_check(&candidate, &shipped);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("eval-test.json"), "{err}");
}

#[test]
fn edge_refinement_is_the_guided_median_of_the_engines_map_and_finds_more_edges() {
    use vopyd::engine::{DepthParams, MapKind, MapRequest, Prediction};
    use vopyd::pipeline::{depth_scale, FrameOptions, FrameRunner};
    use vopyd::post::{self, GuidedMedian};
    use vopyd::prep::{frame_to_tensor, FrameView, PixelFormat, PointsFrame};
    let weights = shipped_vopydnet();
    let (dataset, shape) = sample_dataset_and_shape(&weights);
    let (gw, gh) = (shape.width(), shape.height());
    let seq = &dataset.sequences[0];
    let image = seq.left(0).unwrap();
    let (w, h) = (image.width() as usize, image.height() as usize);
    let frame = FrameView::new(image.as_raw(), w, h, 3 * w, PixelFormat::Rgb8).unwrap();
    let points = mono_points(seq, 0);
    let k = seq.calib.intrinsics();
    let baseline_m = seq.calib.baseline as f32;
    let options = FrameOptions {
        baseline_m,
        max_depth_m: 80.0,
        post_process: false,
    };
    let filter = GuidedMedian::default();
    // What `--refine-edges` builds: the default filter scaled to the grid.
    let spec = vopyd::engines::EngineSpec {
        refine_edges: true,
        shape: Some(shape),
        ..Default::default()
    };
    assert_eq!(spec.edge_filter(shape), Some(filter.scaled_to(gw)));
    assert_eq!(filter.scaled_to(gw), filter, "the default is for this grid");
    let mut plain_engine = CpuEngine::new(weights.clone(), shape);
    let mut refining = vopyd::engines::build(&spec, weights).unwrap();
    let mut runner = FrameRunner::new();
    let mut run = |engine: &mut dyn vopyd::engine::Engine| -> Prediction {
        runner
            .run(engine, &frame, &points, PointsFrame::Camera, &k, &options)
            .unwrap()
            .clone()
    };
    let plain = run(&mut plain_engine);
    let refined = run(refining.as_mut());

    // The refined map is the filter applied to the engine's own map, guided
    // by the network's input image, and its depth is that disparity's.
    let guide = frame_to_tensor(&frame, shape);
    let mut want = vec![0.0; gw * gh];
    filter.apply(&plain.disparity, &guide, gw, gh, &mut want);
    assert_eq!(refined.disparity, want);
    assert_ne!(refined.disparity, plain.disparity);
    let params = DepthParams {
        scale: depth_scale(baseline_m, k.fx, w),
        max_depth_m: 80.0,
    };
    assert!(refined
        .depth
        .iter()
        .zip(&want)
        .all(|(&z, &d)| z == post::depth_of(d, &params)));

    // The service's path (a camera-size map with REP 118) finishes the
    // refined map, not the engine's.
    let map = MapRequest {
        kind: MapKind::Depth,
        rep118: true,
        grid: (h, w),
    };
    let mut served = vec![0.0; map.len()];
    runner
        .run_map(
            refining.as_mut(),
            &frame,
            &points,
            PointsFrame::Camera,
            &k,
            &options,
            &map,
            &mut served,
        )
        .unwrap();
    let mut expected = vec![0.0; map.len()];
    post::finish_map(&mut refined.clone(), (gh, gw), &map, &params, &mut expected);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&served), bits(&expected));

    // On the sample's ground truth, the refined map finds more of its depth
    // edges, and more of its edges are real.
    let gt = seq.gt_depth(0).unwrap().unwrap();
    let gt_grid = eval::resize_nearest(&gt.data, gt.width, gt.height, gw, gh);
    let boundary = |p: &Prediction| {
        let mut b = eval::Boundaries::default();
        b.add(&p.depth, &gt_grid, gw, gh);
        b.metrics()
    };
    let (before, after) = (boundary(&plain), boundary(&refined));
    eprintln!("sample frame, edge R/P/F1: {before:?} -> {after:?}");
    assert!(
        after.recall > before.recall && after.precision > before.precision,
        "{before:?} -> {after:?}"
    );
}
