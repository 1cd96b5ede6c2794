//! Training (feature `train`): each loss term against hand-computed values,
//! burn's network against the CPU engine, a smoke run, exact resume, and the
//! errors for bad data.

use burn::prelude::*;
use std::path::{Path, PathBuf};
use vopyd::cpu::CpuNet;
use vopyd::dataset::{Dataset, PointsSource};
use vopyd::model::{Shape, Variant};
use vopyd::synth::{self, SynthConfig};
use vopyd::train::data::{batch, Augment};
use vopyd::train::loss::{
    appearance, gt_edge_band, gt_gradient_loss, gt_l1_loss, gt_l1_loss_weighted, gt_loss,
    gt_loss_weighted, lr_consistency, masked_l1, smoothness, ssim_dissimilarity, total_loss,
    warp_horizontal, BatchTensors,
};
use vopyd::train::net::{tensor4, upsample2, values, TrainOutputs};
use vopyd::train::trainer::training_device;
use vopyd::train::{learning_rate, TrainConfig, TrainDataError, TrainNet, TrainSet, Trainer};
use vopyd::train::{GtPenalty, LossOptions, Supervision};

mod common;

fn device() -> Device {
    Device::flex()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn row_image(rows: &[&[f32]]) -> Tensor<4> {
    let w = rows[0].len();
    let data: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    tensor4(data, [1, 1, rows.len(), w], &device())
}

#[test]
fn ssim_dissimilarity_of_identical_images_is_zero() {
    let x = tensor4(
        common::random_values(2 * 3 * 8 * 9, 11)
            .iter()
            .map(|v| v.abs())
            .collect(),
        [2, 3, 8, 9],
        &device(),
    );
    let d = values(ssim_dissimilarity(x.clone(), x));
    assert_eq!(d.len(), 2 * 3 * 6 * 7, "valid 3x3 windows only");
    assert!(
        d.iter().all(|v| v.abs() < 1e-6),
        "max {}",
        d.iter().fold(0.0f32, |m, v| m.max(v.abs()))
    );
}

#[test]
fn appearance_of_two_flat_images_by_hand() {
    // x = 0, y = 0.1 everywhere: μx = 0, μy = 0.1, no variance, so
    // SSIM = C1·C2 / ((0.01 + C1)·C2) = C1 / (0.01 + C1).
    let x = tensor4(vec![0.0; 25], [1, 1, 5, 5], &device());
    let y = tensor4(vec![0.1; 25], [1, 1, 5, 5], &device());
    let c1 = 0.01f32 * 0.01;
    let ssim = c1 / (0.01 + c1);
    let expected = 0.85 * (1.0 - ssim) / 2.0 + 0.15 * 0.1;
    let got = values(appearance(x.clone(), y, 0.85))[0];
    assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    assert!(values(appearance(x.clone(), x, 0.85))[0].abs() < 1e-7);
}

#[test]
fn warping_by_a_constant_disparity_shifts_by_d_times_width() {
    let w = 8;
    let row: Vec<f32> = (0..w).map(|x| (x * x) as f32).collect();
    let image = row_image(&[&row, &row]);
    // d = 2/w: +1 samples two pixels to the right, edge clamped.
    let d = tensor4(vec![2.0 / w as f32; 2 * w], [1, 1, 2, w], &device());
    let right = values(warp_horizontal(image.clone(), d.clone(), 1.0));
    let want: Vec<f32> = (0..w).map(|x| row[(x + 2).min(w - 1)]).collect();
    assert_eq!(&right[..w], &want[..]);
    // −1 samples two to the left.
    let left = values(warp_horizontal(image.clone(), d, -1.0));
    let want: Vec<f32> = (0..w).map(|x| row[x.saturating_sub(2)]).collect();
    assert_eq!(&left[w..], &want[..]);
    // Half a pixel: the mean of the two neighbours.
    let half = tensor4(vec![0.5 / w as f32; 2 * w], [1, 1, 2, w], &device());
    let got = values(warp_horizontal(image, half, 1.0));
    for x in 0..w - 1 {
        assert!(
            (got[x] - (row[x] + row[x + 1]) / 2.0).abs() < 1e-4,
            "x {x}: {}",
            got[x]
        );
    }
}

#[test]
fn warping_reaches_every_channel() {
    let w = 4;
    let data: Vec<f32> = (0..2 * w).map(|i| i as f32).collect();
    let image = tensor4(data, [1, 2, 1, w], &device());
    let d = tensor4(vec![1.0 / w as f32; w], [1, 1, 1, w], &device());
    let got = values(warp_horizontal(image, d, 1.0));
    assert_eq!(got, vec![1.0, 2.0, 3.0, 3.0, 5.0, 6.0, 7.0, 7.0]);
}

#[test]
fn lr_consistency_is_zero_for_consistent_disparities_and_measures_the_mismatch() {
    let w = 16;
    let d = |v: f32| tensor4(vec![v / w as f32; 3 * w], [1, 1, 3, w], &device());
    assert!(values(lr_consistency(d(3.0), d(3.0), -1.0))[0].abs() < 1e-7);
    assert!(values(lr_consistency(d(3.0), d(3.0), 1.0))[0].abs() < 1e-7);
    // Left 2 px, right 4 px everywhere: |2 − 4| / w.
    let got = values(lr_consistency(d(2.0), d(4.0), -1.0))[0];
    assert!((got - 2.0 / w as f32).abs() < 1e-6, "{got}");
}

#[test]
fn smoothness_by_hand() {
    // Disparity steps by 1 between the columns, image flat: mean |∂x d| = 1, ∂y d = 0.
    let d = row_image(&[&[0.0, 1.0], &[0.0, 1.0]]);
    let flat = tensor4(vec![0.5; 3 * 4], [1, 3, 2, 2], &device());
    assert!((values(smoothness(d.clone(), flat))[0] - 1.0).abs() < 1e-6);
    // The same step over an image edge of 1 in every channel is weighted by exp(−1).
    let edge = tensor4(
        [[0.0f32, 1.0, 0.0, 1.0]; 3].concat(),
        [1, 3, 2, 2],
        &device(),
    );
    let got = values(smoothness(d.clone(), edge))[0];
    assert!((got - (-1.0f32).exp()).abs() < 1e-6, "{got}");
    let constant = row_image(&[&[0.3, 0.3], &[0.3, 0.3]]);
    assert_eq!(
        values(smoothness(
            constant,
            tensor4(vec![0.0; 12], [1, 3, 2, 2], &device())
        ))[0],
        0.0
    );
}

#[test]
fn masked_l1_ignores_pixels_without_points() {
    let target = row_image(&[&[0.0, 0.2, 0.0, 0.4]]);
    let prediction = row_image(&[&[9.0, 0.1, -7.0, 0.1]]);
    // Only pixels 1 and 3 count: (0.1 + 0.3) / 2.
    let got = values(masked_l1(prediction.clone(), target))[0];
    assert!((got - 0.2).abs() < 1e-6, "{got}");
    let empty = row_image(&[&[0.0, 0.0, 0.0, 0.0]]);
    assert_eq!(values(masked_l1(prediction, empty))[0], 0.0);
}

#[test]
fn upsampling_by_hand() {
    let up = values(upsample2(row_image(&[&[1.0, 2.0]])));
    // 1×2 → 2×4: rows repeat (one source row), columns 1, 1.25, 1.75, 2.
    assert_eq!(up, vec![1.0, 1.25, 1.75, 2.0, 1.0, 1.25, 1.75, 2.0]);
}

#[test]
fn learning_rate_halves_at_three_and_four_fifths() {
    let lrs: Vec<f64> = (0..10).map(|e| learning_rate(1e-4, e, 10)).collect();
    assert_eq!(lrs[..6], [1e-4; 6]);
    assert_eq!(lrs[6..8], [5e-5; 2]);
    assert_eq!(lrs[8..], [2.5e-5; 2]);
}

/// burn's forward on weights, against the CPU engine on the same weights.
fn check_against_cpu(variant: Variant, shape: Shape) {
    let weights = vopyd::sample::seeded_weights(variant, shape);
    let (h, w) = (shape.height(), shape.width());
    let image: Vec<f32> = common::random_values(3 * shape.pixels(), 5)
        .iter()
        .map(|v| 0.5 + 0.5 * v)
        .collect();
    let (gh, gw) = shape.sparse(variant);
    let sparse: Vec<f32> = (0..gh * gw)
        .map(|i| {
            if i % 37 == 0 {
                0.02 + 0.001 * (i % 50) as f32
            } else {
                0.0
            }
        })
        .collect();
    let cpu = CpuNet::reference(weights.clone(), shape)
        .forward(&image, Some(&sparse))
        .disparity;
    let net = TrainNet::from_weights(&weights, &device());
    let burn = values(
        net.forward(
            tensor4(image, [1, 3, h, w], &device()),
            variant
                .uses_points()
                .then(|| tensor4(sparse, [1, 1, gh, gw], &device())),
        ),
    );
    let std = {
        let m = cpu.iter().sum::<f32>() / cpu.len() as f32;
        (cpu.iter().map(|v| (v - m) * (v - m)).sum::<f32>() / cpu.len() as f32).sqrt()
    };
    assert!(
        std > 1e-3,
        "the output must vary for the comparison to mean anything (std {std})"
    );
    let diff = max_abs_diff(&cpu, &burn);
    assert!(
        diff <= 1e-4,
        "{variant} {shape}: burn vs CPU engine max abs {diff}"
    );
    // And the export is exactly the weights it came from.
    assert_eq!(net.to_weights(weights.baseline_m()).unwrap(), weights);
}

#[test]
fn burn_network_matches_the_cpu_engine_vopydnet() {
    check_against_cpu(Variant::VopydNet, Shape::new(64, 128).unwrap());
}

#[test]
fn burn_network_matches_the_cpu_engine_pydnet() {
    check_against_cpu(Variant::PydNet, Shape::new(64, 128).unwrap());
}

#[test]
fn burn_network_matches_the_cpu_engine_for_the_resnet_variants_at_two_sizes() {
    // The paper's shape, and a non-square one that ends at 3×10 at H/64;
    // each variant at one of them, the other pairing than tests/onnx.rs.
    check_against_cpu(Variant::Monodepth, Shape::new(256, 512).unwrap());
    check_against_cpu(Variant::VoMonodepth, Shape::new(192, 640).unwrap());
}

#[test]
fn vomonodepth_steps_lower_the_loss() {
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::train::initial_weights(Variant::VoMonodepth, shape);
    let mut cfg = config(Variant::VoMonodepth, &data_dir, 1);
    cfg.batch = 1;
    let mut trainer = Trainer::new(cfg, &init, 0.54, &tmp.path().join("run")).unwrap();
    // The same frame, unaugmented: two updates must lower its loss.
    let (fixed, none) = ([1], [Augment::NONE]);
    let first = trainer.step(&set, &fixed, &none, 1e-4);
    trainer.step(&set, &fixed, &none, 1e-4);
    let last = trainer.step(&set, &fixed, &none, 1e-4);
    assert!(
        last.total < first.total,
        "VOMonodepth: 2 steps did not lower the loss: {} -> {}",
        first.total,
        last.total
    );
    // Every term of the paper's loss is live, the VO ones included.
    assert!(first.inner > 0.0 && first.outer > 0.0, "{first:?}");
    // And the trained weights are a valid VOMonodepth file the CPU engine runs.
    let exported = trainer.weights().unwrap();
    assert_eq!(exported.variant(), Variant::VoMonodepth);
    let s = &set.samples[1];
    let d = CpuNet::reference(exported, shape)
        .forward(&s.left(), Some(&s.sparse_full(0)))
        .disparity;
    assert!(d.iter().all(|v| v.is_finite()));
}

/// A tiny synthetic dataset: 2 sequences × 3 frames at 256×80.
fn tiny_dataset(dir: &Path) -> Dataset {
    let mut cfg = SynthConfig::new(256, 80);
    cfg.sequences = 2;
    cfg.frames = 3;
    cfg.samples = 1;
    cfg.seed = 3;
    synth::generate(&cfg, dir, &mut || {}).unwrap();
    Dataset::open(dir).unwrap()
}

/// [`tiny_dataset`] in a temporary folder, loaded at 64×128 with stereo points.
struct TinySet {
    tmp: tempfile::TempDir,
    data_dir: PathBuf,
    shape: Shape,
    set: TrainSet,
}

fn tiny_set() -> TinySet {
    let tmp = tempfile::tempdir().unwrap();
    let data_dir = tmp.path().join("data");
    let dataset = tiny_dataset(&data_dir);
    let shape = Shape::new(64, 128).unwrap();
    let set = TrainSet::load(&dataset, shape, PointsSource::Stereo, &|| {}).unwrap();
    TinySet {
        tmp,
        data_dir,
        shape,
        set,
    }
}

fn config(variant: Variant, data: &Path, epochs: usize) -> TrainConfig {
    TrainConfig {
        variant: variant.name().into(),
        size: "64x128".into(),
        epochs,
        batch: 2,
        learning_rate: 1e-3,
        points: PointsSource::Stereo,
        seed: 7,
        data: data.to_path_buf(),
        init: None,
        reinit_vo: false,
        checkpoint_every: 0,
        max_steps: None,
        ablation: Default::default(),
        val: Vec::new(),
        full_res_loss: false,
        smoothness: 0.1,
        supervision: Supervision::SelfSupervised,
        gt_weight: 1.0,
        gt_gradient: 0.0,
        gt_loss: Default::default(),
        gt_edge_weight: 0.0,
        gt_scales: Default::default(),
        freeze: Vec::new(),
    }
}

#[test]
fn a_few_steps_lower_the_loss_and_the_checkpoint_resumes_exactly() {
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    assert_eq!(set.samples.len(), 6);
    let init = vopyd::sample::seeded_weights(Variant::VopydNet, shape);

    // Smoke: the same batch, unaugmented, for a few steps.
    let mut trainer = Trainer::new(
        config(Variant::VopydNet, &data_dir, 4),
        &init,
        0.54,
        &tmp.path().join("smoke"),
    )
    .unwrap();
    let fixed = [0, 3];
    let none = [Augment::NONE; 2];
    let first = trainer.step(&set, &fixed, &none, 1e-3).total;
    for _ in 0..5 {
        trainer.step(&set, &fixed, &none, 1e-3);
    }
    let last = trainer.step(&set, &fixed, &none, 1e-3).total;
    assert!(
        last < first,
        "6 steps did not lower the loss: {first} -> {last}"
    );

    // The trained (no longer initial) weights, exported to the file format and
    // loaded back, give the CPU engine burn's own forward.
    let path = tmp.path().join("trained.safetensors");
    trainer
        .weights()
        .unwrap()
        .save(&path, vopyd::model::weights::StorageDtype::F32)
        .unwrap();
    let exported = vopyd::model::Weights::load(&path).unwrap();
    assert_ne!(exported, init, "training changed the weights");
    let s = &set.samples[0];
    let cpu = CpuNet::reference(exported.clone(), shape)
        .forward(&s.left(), Some(&s.sparse_half(0)))
        .disparity;
    // The CPU engine's own fast path (Winograd, GEMM) on the same weights:
    // how far two fp32 summation orders drift apart on this trained net.
    let fast = CpuNet::new(exported, shape)
        .forward(&s.left(), Some(&s.sparse_half(0)))
        .disparity;
    let reordering = max_abs_diff(&cpu, &fast);
    let dev = training_device();
    let burn = values(trainer.net().forward(
        tensor4(s.left(), [1, 3, 64, 128], &dev),
        Some(tensor4(s.sparse_half(0), [1, 1, 32, 64], &dev)),
    ));
    // Burn must agree with the reference as closely as the CPU engine's two
    // paths agree with each other (twice that, at least 1e-4, at most 1e-3):
    // a wrong layer or weight layout is off by 1e-2 or more. Six steps grow
    // some weights, and on some machines the drift passes 1e-4 (3.3e-4
    // between the CPU paths, 1.1e-4 for burn, on an AMD EPYC, 2026-12-24).
    let diff = max_abs_diff(&cpu, &burn);
    let tolerance = (2.0 * reordering).clamp(1e-4, 1e-3);
    assert!(
        diff <= tolerance,
        "exported trained weights: CPU engine vs burn max abs {diff} (the CPU paths differ by {reordering})"
    );

    // Resume: run A continues past its first checkpoint; B is resumed from a copy of it.
    let a = tmp.path().join("a");
    let mut run_a = Trainer::new(config(Variant::VopydNet, &data_dir, 2), &init, 0.54, &a).unwrap();
    run_a.run_epoch(&set, &mut |_| {}).unwrap();
    let b = tmp.path().join("b");
    copy_dir(&a, &b);
    let mut continued = Vec::new();
    run_a
        .run_epoch(&set, &mut |r| continued.push(r.terms.total))
        .unwrap();
    let mut run_b = Trainer::resume(&b).unwrap();
    assert_eq!(run_b.state().epochs_done, 1);
    let mut resumed = Vec::new();
    run_b
        .run_epoch(&set, &mut |r| resumed.push(r.terms.total))
        .unwrap();
    assert_eq!(continued.len(), resumed.len());
    let rel = (continued[0] - resumed[0]).abs() / continued[0].abs();
    assert!(
        rel < 1e-5,
        "next-step loss after resume {} vs uninterrupted {}",
        resumed[0],
        continued[0]
    );
    // Both logs hold every step once.
    let rows = vopyd::train::trainer::read_log(&b.join("losses.csv")).unwrap();
    assert_eq!(rows.len(), 2 * trainer.steps_per_epoch(&set));
    assert!(
        Trainer::new(config(Variant::VopydNet, &data_dir, 2), &init, 0.54, &a).is_err(),
        "a used run folder is refused"
    );
}

#[test]
fn pydnet_trains_without_points() {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = tiny_dataset(&tmp.path().join("data"));
    let shape = Shape::new(64, 128).unwrap();
    let set = TrainSet::load(&dataset, shape, PointsSource::Mono, &|| {}).unwrap();
    let init = vopyd::sample::seeded_weights(Variant::PydNet, shape);
    let mut t = Trainer::new(
        config(Variant::PydNet, &tmp.path().join("data"), 1),
        &init,
        0.54,
        &tmp.path().join("run"),
    )
    .unwrap();
    let terms = t.step(&set, &[1, 2], &[Augment::NONE; 2], 1e-4);
    assert!(terms.total.is_finite() && terms.appearance > 0.0);
    assert_eq!(
        (terms.inner, terms.outer),
        (0.0, 0.0),
        "no VO terms without the autoencoder"
    );
}

#[test]
fn flip_augmentation_swaps_and_mirrors_the_views() {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = tiny_dataset(&tmp.path().join("data"));
    let shape = Shape::new(64, 128).unwrap();
    let set = TrainSet::load(&dataset, shape, PointsSource::Stereo, &|| {}).unwrap();
    let flip = Augment {
        flip: true,
        ..Augment::NONE
    };
    let b = batch(&set, &[0], &[flip], &training_device());
    let left = values(b.left);
    let s = &set.samples[0];
    let (right, sd_right) = (s.right(), s.sparse_half(1));
    let w = 128;
    // Left pixel (c, y, x) is the right image's (c, y, w − 1 − x).
    for (c, y, x) in [(0, 0, 0), (1, 10, 5), (2, 63, 127)] {
        assert_eq!(
            left[(c * 64 + y) * w + x],
            right[(c * 64 + y) * w + (w - 1 - x)]
        );
    }
    let half = values(b.sparse_half);
    let (gh, gw) = (32, 64);
    for y in 0..gh {
        for x in 0..gw {
            assert_eq!(half[y * gw + x], sd_right[y * gw + (gw - 1 - x)]);
        }
    }
}

#[test]
fn bad_data_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let shape = Shape::new(64, 128).unwrap();
    let seq = data.join("seq_0001");

    // An empty points file.
    let empty = seq.join("vo_mono/data/0000000001.txt");
    let empty = if empty.exists() {
        empty
    } else {
        seq.join("vo_mono/0000000001.txt")
    };
    std::fs::write(&empty, "").unwrap();
    let err = TrainSet::load(
        &Dataset::open(&data).unwrap(),
        shape,
        PointsSource::Mono,
        &|| {},
    )
    .err()
    .unwrap();
    assert!(matches!(err, TrainDataError::EmptyPoints { .. }), "{err}");
    assert!(
        err.to_string().contains(&empty.display().to_string()),
        "{err}"
    );

    // A missing points file.
    std::fs::remove_file(&empty).unwrap();
    let err = TrainSet::load(
        &Dataset::open(&data).unwrap(),
        shape,
        PointsSource::Mono,
        &|| {},
    )
    .err()
    .unwrap();
    assert!(matches!(err, TrainDataError::MissingPoints { .. }), "{err}");
    assert!(
        err.to_string().contains(&empty.display().to_string()),
        "{err}"
    );

    // A right image of another size.
    let ds = Dataset::open(&data).unwrap();
    let right = ds.sequences[0].right_path(0).unwrap();
    image::RgbImage::new(100, 40).save(&right).unwrap();
    let err = TrainSet::load(&ds, shape, PointsSource::Stereo, &|| {})
        .err()
        .unwrap();
    assert!(matches!(err, TrainDataError::SizeMismatch { .. }), "{err}");
    assert!(
        err.to_string().contains(&right.display().to_string()),
        "{err}"
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn the_train_command_writes_checkpoint_log_chart_and_f16_model() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let run = tmp.path().join("run");
    let s = |p: &Path| p.display().to_string();
    let out = common::vopyd(&[
        "train",
        "--data",
        &s(&data),
        "--variant",
        "pydnet",
        "--out",
        &s(&run),
        "--size",
        "64x128",
        "--epochs",
        "1",
        "--batch",
        "3",
    ]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    let log = common::stderr(&out);
    assert!(
        log.contains("epoch 1/1") && log.contains("checkpoint saved"),
        "{log}"
    );
    // 6 frames, batch 3: two steps, one row each after the header.
    let csv = std::fs::read_to_string(run.join("losses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    let chart = image::open(run.join("losses.png")).unwrap();
    assert!(chart.width() >= 400 && chart.height() >= 200);
    let shipped = vopyd::model::Weights::load(run.join("model.f16.safetensors")).unwrap();
    assert_eq!(shipped.trained_size(), Some(Shape::new(64, 128).unwrap()));
    let f32_bytes = std::fs::metadata(run.join("model.safetensors"))
        .unwrap()
        .len();
    let f16_bytes = std::fs::metadata(run.join("model.f16.safetensors"))
        .unwrap()
        .len();
    // Half the tensor bytes; the headers (a few KiB each) are the same.
    assert!(
        f16_bytes * 2 < f32_bytes + 16 * 1024,
        "F16 is half the size: {f16_bytes} vs {f32_bytes}"
    );
    // The run evaluated through burn (`--run`) scores as its exported model
    // does through the CPU engine: same network, two implementations.
    let metrics = |args: &[&str]| {
        let out = common::vopyd(args);
        assert!(out.status.success(), "{}", common::stderr(&out));
        let table = String::from_utf8_lossy(&out.stdout).to_string();
        let row = table.lines().last().unwrap().to_string();
        row.split('|')
            .skip(3)
            .map(str::trim)
            .collect::<Vec<_>>()
            .join("|")
    };
    // The network's own map: `--run` has no edge refinement to add.
    let common_args = [
        "eval",
        "--data",
        &s(&data),
        "--points",
        "vo_stereo",
        "--no-refine-edges",
    ];
    let by_burn = metrics(&[&common_args[..], &["--run", &s(&run)]].concat());
    let weights = s(&run.join("model.safetensors"));
    let by_cpu = metrics(&[&common_args[..], &["--weights", &weights]].concat());
    assert_eq!(by_burn, by_cpu);
    // Burn's engine has no edge refinement: asked for it (the last flag
    // wins), `--run` says how to score the run refined instead.
    let run_dir = s(&run);
    let refined_run = [&common_args[..], &["--run", &run_dir, "--refine-edges"]].concat();
    let out = common::vopyd(&refined_run);
    assert!(!out.status.success());
    let err = common::stderr(&out);
    let checkpoint = s(&run.join("checkpoint").join("model.safetensors"));
    assert!(
        err.contains("without edge refinement") && err.contains(&checkpoint),
        "{err}"
    );

    let again = common::vopyd(&["train", "--data", &s(&data), "--resume", &s(&run)]);
    assert!(
        again.status.success() && common::stderr(&again).contains("nothing to do"),
        "{}",
        common::stderr(&again)
    );

    // A GPU device this build lacks is an error that says how to get it.
    #[cfg(not(feature = "train-wgpu"))]
    {
        let out = common::vopyd(&[
            "train",
            "--device",
            "wgpu",
            "--data",
            &s(&data),
            "--out",
            &s(&tmp.path().join("gpu")),
        ]);
        assert!(!out.status.success());
        assert!(
            common::stderr(&out).contains("--features train-wgpu"),
            "{}",
            common::stderr(&out)
        );
    }

    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = common::vopyd(&[
        "train",
        "--data",
        &s(&empty),
        "--out",
        &s(&tmp.path().join("r2")),
    ]);
    assert!(!out.status.success());
    assert!(
        common::stderr(&out).contains(&s(&empty)),
        "{}",
        common::stderr(&out)
    );
}

#[test]
fn validation_scores_every_checkpoint_and_keeps_the_best() {
    let tmp = tempfile::tempdir().unwrap();
    let s = |p: &Path| p.display().to_string();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    // A second validation set that differs from the first.
    let val2 = tmp.path().join("val2");
    let mut cfg = SynthConfig::new(256, 80);
    cfg.frames = 2;
    cfg.samples = 1;
    cfg.seed = 9;
    synth::generate(&cfg, &val2, &mut || {}).unwrap();
    let run = tmp.path().join("run");
    let train = |extra: &[&str]| {
        let base = [
            "train",
            "--data",
            &s(&data),
            "--variant",
            "vopydnet",
            "--out",
            &s(&run),
            "--size",
            "64x128",
            "--epochs",
            "1",
            "--batch",
            "2",
            "--checkpoint-every",
            "1",
        ];
        common::vopyd(&[&base[..], extra].concat())
    };

    // A set without ground truth is refused before the run folder exists.
    let no_gt = tmp.path().join("no_gt");
    copy_dir(&data, &no_gt);
    for seq in std::fs::read_dir(&no_gt).unwrap() {
        let gt = seq.unwrap().path().join("proj_depth");
        if gt.exists() {
            std::fs::remove_dir_all(gt).unwrap();
        }
    }
    let out = train(&["--val", &s(&no_gt)]);
    assert!(!out.status.success());
    let err = common::stderr(&out);
    assert!(
        err.contains(&s(&no_gt)) && err.contains("ground-truth"),
        "{err}"
    );
    assert!(!run.exists(), "a refused run leaves nothing behind");

    let out = train(&["--val", &s(&data), "--val", &s(&val2)]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    assert!(
        common::stderr(&out).contains("validation at step 3"),
        "{}",
        common::stderr(&out)
    );

    // 6 frames, batch 2: steps 1 and 2 checkpoint inside the epoch, step 3 at
    // its end; each is scored once on each set.
    let csv = std::fs::read_to_string(run.join("val.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let keys: Vec<(&str, &str)> = rows.iter().map(|r| (r[0], r[1])).collect();
    let (d, v) = (s(&data), s(&val2));
    assert_eq!(
        keys,
        [
            ("1", &*d),
            ("1", &*v),
            ("2", &*d),
            ("2", &*v),
            ("3", &*d),
            ("3", &*v)
        ],
        "{csv}"
    );

    // The last rows score the run's final weights as `vopyd eval` does the
    // network's own map (validation picks checkpoints of the network, so it
    // does not refine).
    let eval = |weights: &Path, set: &Path| {
        let json = tmp.path().join("eval.json");
        let out = common::vopyd(&[
            "eval",
            "--data",
            &s(set),
            "--weights",
            &s(weights),
            "--points",
            "vo_stereo",
            "--no-refine-edges",
            "--json",
            &s(&json),
        ]);
        assert!(out.status.success(), "{}", common::stderr(&out));
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
        let m = &report["metrics"];
        let b = &report["boundary"];
        let mut values: Vec<f64> = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
            .map(|k| m[k].as_f64().unwrap())
            .to_vec();
        values
            .extend(["recall", "precision", "f1", "edge_abs_rel"].map(|k| b[k].as_f64().unwrap()));
        values
    };
    let column =
        |row: &[&str]| -> Vec<f64> { row[2..].iter().map(|v| v.parse().unwrap()).collect() };
    let final_weights = run.join("model.safetensors");
    for (row, set) in [(&rows[4], &data), (&rows[5], &val2)] {
        let expected = eval(&final_weights, set);
        assert_eq!(
            column(row).len(),
            expected.len(),
            "{row:?}: the boundary metric is recorded"
        );
        for (got, &want) in column(row).iter().zip(&expected) {
            assert!(
                (got - want).abs() <= 1e-6 * want.abs().max(1.0),
                "{row:?} against {expected:?}"
            );
        }
    }

    // best/ holds the step with the lowest mean abs rel over the two sets.
    let mean =
        |step: usize| (column(&rows[2 * step - 2])[0] + column(&rows[2 * step - 1])[0]) / 2.0;
    let best_step = (1..=3).fold(1, |b, step| if mean(step) < mean(b) { step } else { b });
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("best/best.json")).unwrap())
            .unwrap();
    assert_eq!(record["step"].as_u64(), Some(best_step as u64), "{record}");
    let kept = eval(&run.join("best/model.safetensors"), &data)[0];
    assert!(
        (kept - column(&rows[2 * best_step - 2])[0]).abs() <= 1e-6 * kept,
        "best/ is step {best_step}'s checkpoint"
    );
    let f16 = vopyd::model::Weights::load(run.join("best/model.f16.safetensors")).unwrap();
    assert_eq!(f16.trained_size(), Some(Shape::new(64, 128).unwrap()));

    // A resumed run keeps its sets unless --val replaces them, and a bad
    // replacement is refused before it is recorded.
    let config = std::fs::read_to_string(run.join("config.json")).unwrap();
    let out = common::vopyd(&["train", "--resume", &s(&run), "--val", &s(&no_gt)]);
    assert!(!out.status.success() && common::stderr(&out).contains(&s(&no_gt)));
    assert_eq!(
        std::fs::read_to_string(run.join("config.json")).unwrap(),
        config
    );
}

#[test]
fn the_photometric_gradient_reaches_the_disparity() {
    // Sampling a ramp image(x) = x² at x + d·w: ∂/∂d = 2x'·w on the rebuilt pixel,
    // here with d = 0.5 px: the derivative of the bilinear blend is (v1 − v0)·w.
    let device = training_device();
    let w = 8;
    let row: Vec<f32> = (0..w).map(|x| (x * x) as f32).collect();
    let image = tensor4(row.clone(), [1, 1, 1, w], &device);
    let d = tensor4(vec![0.5 / w as f32; w], [1, 1, 1, w], &device).require_grad();
    let out = warp_horizontal(image, d.clone(), 1.0).sum();
    let grads = out.backward();
    let g = values(d.grad(&grads).expect("the disparity gets a gradient"));
    for x in 0..w - 1 {
        let want = (row[x + 1] - row[x]) * w as f32;
        assert!(
            (g[x] - want).abs() < 1e-3 * want.abs().max(1.0),
            "x {x}: {} vs {want}",
            g[x]
        );
    }
}

/// DD and the final disparity at the pixels where SD has a point: the mean
/// relative error |x − SD| / SD over those pixels.
fn relative_error_at_points(map: &[f32], sparse: &[f32]) -> f32 {
    let (sum, n) = map
        .iter()
        .zip(sparse)
        .filter(|(_, &s)| s > 0.0)
        .fold((0.0f32, 0usize), |(sum, n), (&m, &s)| {
            (sum + (m - s).abs() / s, n + 1)
        });
    assert!(n > 0, "no point in the frame");
    sum / n as f32
}

#[test]
fn the_vo_branch_starts_as_an_average_of_the_points_and_its_residual_grows() {
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::train::initial_weights(Variant::VopydNet, shape);
    // The exported start, run by the CPU engine: DD follows the points and
    // stays a disparity everywhere, where round 2's start gave DD in ±10.
    let cpu = CpuNet::reference(init.clone(), shape);
    // Isolated points (17 cells apart, beyond the autoencoder's reach of 8):
    // DD is each point's own disparity, up to the ±10% weight noise that
    // averages out over the taps.
    let (gh, gw) = shape.level(1);
    let mut isolated = vec![0.0f32; gh * gw];
    for (n, i) in [
        (4usize, 4usize),
        (4, 21),
        (4, 38),
        (21, 12),
        (21, 30),
        (21, 50),
    ]
    .iter()
    .enumerate()
    {
        isolated[i.0 * gw + i.1] = 0.01 + 0.02 * n as f32;
    }
    let err = relative_error_at_points(&cpu.sparse_autoencoder(&isolated), &isolated);
    assert!(err < 0.05, "DD at isolated points is {err:.3} off SD");
    // A rendered frame's points: DD is a local average of them, so it stays a
    // disparity everywhere and near SD at the points.
    let sd = set.samples[0].sparse_half(0);
    let dd = cpu.sparse_autoencoder(&sd);
    let err = relative_error_at_points(&dd, &sd);
    assert!(err < 0.3, "DD at the points is {err:.3} off SD");
    let (lo, hi) = dd
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(lo >= 0.0 && hi <= 0.3, "DD spans [{lo}, {hi}]");
    // The skip module starts at zero...
    let dd_full = vopyd::cpu::ops::upsample2x(&dd, 1, shape.height() / 2, shape.width() / 2);
    let residual0 = cpu.skip_module(&dd_full);
    assert!(
        residual0.iter().all(|&v| v == 0.0),
        "the residual starts at 0"
    );
    // ...and grows in a short run, because its inputs are O(1) at the training scale.
    let mut trainer = Trainer::new(
        config(Variant::VopydNet, &data_dir, 1),
        &init,
        0.54,
        &tmp.path().join("run"),
    )
    .unwrap();
    for step in 0..8 {
        let pair = [step % 6, (step + 3) % 6];
        trainer.step(&set, &pair, &[Augment::NONE; 2], 1e-3);
    }
    let trained = CpuNet::reference(trainer.weights().unwrap(), shape);
    let dd = trained.sparse_autoencoder(&sd);
    let dd_full = vopyd::cpu::ops::upsample2x(&dd, 1, shape.height() / 2, shape.width() / 2);
    let residual = trained.skip_module(&dd_full);
    let std = {
        let m = residual.iter().sum::<f32>() / residual.len() as f32;
        (residual.iter().map(|v| (v - m).powi(2)).sum::<f32>() / residual.len() as f32).sqrt()
    };
    // 1e-4 of the width is a tenth of a pixel at 1242 px: small, but 8 steps in.
    assert!(std > 1e-4, "the residual did not grow: std {std}");
}

#[test]
fn a_checkpoint_inside_an_epoch_resumes_at_the_next_step() {
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::sample::seeded_weights(Variant::PydNet, shape);
    let mut cfg = config(Variant::PydNet, &data_dir, 1);
    cfg.checkpoint_every = 1;
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    let mut run_a = Trainer::new(cfg, &init, 0.54, &a).unwrap();
    assert_eq!(run_a.steps_per_epoch(&set), 3);
    // Copy the run folder as it is after step 1 of 3, as a stopped run leaves it.
    let mut losses = Vec::new();
    run_a
        .run_epoch(&set, &mut |r| {
            losses.push(r.terms.total);
            if r.step == 0 {
                copy_dir(&a, &b);
                copy_dir(&a, &c);
            }
        })
        .unwrap();
    // A run carried without Adam's moments (models/round3/) resumes at the same
    // step from the same weights, so its next loss is the stopped run's.
    std::fs::remove_file(c.join("checkpoint/optimizer.bpk")).unwrap();
    let carried = finish_resumed_epoch(&c, &set);
    let rel = (carried[0] - losses[1]).abs() / losses[1].abs();
    assert!(
        rel < 1e-5,
        "step 1: {} carried vs {}",
        carried[0],
        losses[1]
    );
    let resumed = finish_resumed_epoch(&b, &set);
    for (i, loss) in resumed.iter().enumerate() {
        let rel = (loss - losses[i + 1]).abs() / losses[i + 1].abs();
        assert!(
            rel < 1e-5,
            "step {}: {loss} resumed vs {}",
            i + 1,
            losses[i + 1]
        );
    }
    let rows = vopyd::train::trainer::read_log(&b.join("losses.csv")).unwrap();
    assert_eq!(rows.len(), 3, "every step logged once");
}

#[test]
fn a_step_budget_stops_inside_an_epoch_and_a_larger_one_resumes_there() {
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::sample::seeded_weights(Variant::PydNet, shape);
    let cfg = config(Variant::PydNet, &data_dir, 1);
    let (whole, budgeted) = (tmp.path().join("whole"), tmp.path().join("budgeted"));
    let mut uninterrupted = Vec::new();
    Trainer::new(cfg.clone(), &init, 0.54, &whole)
        .unwrap()
        .run_epoch(&set, &mut |r| uninterrupted.push(r.terms.total))
        .unwrap();
    assert_eq!(uninterrupted.len(), 3);

    let mut run = Trainer::new(
        TrainConfig {
            max_steps: Some(2),
            ..cfg
        },
        &init,
        0.54,
        &budgeted,
    )
    .unwrap();
    assert_eq!(run.remaining_steps(&set), 2);
    let mut steps = Vec::new();
    run.run_epoch(&set, &mut |r| steps.push(r.step)).unwrap();
    assert_eq!(
        steps,
        vec![0, 1],
        "the budget ends the epoch after 2 of its 3 steps"
    );
    assert!(run.finished());
    assert_eq!(run.state().epochs_done, 0, "the epoch is not done");
    assert!(
        budgeted.join("model.safetensors").exists(),
        "the budget's end is checkpointed"
    );

    // Raising the budget (`train --resume --max-steps`) goes on at step 2,
    // from the checkpoint, as the run without a budget did.
    let mut resumed = Trainer::resume(&budgeted).unwrap();
    assert!(resumed.finished(), "config.json keeps the budget");
    resumed.set_max_steps(None).unwrap();
    assert!(
        !Trainer::resume(&budgeted).unwrap().finished(),
        "config.json records the new budget"
    );
    let mut rest = Vec::new();
    resumed
        .run_epoch(&set, &mut |r| rest.push((r.step, r.terms.total)))
        .unwrap();
    assert_eq!(rest.len(), 1);
    assert_eq!(rest[0].0, 2);
    let rel = (rest[0].1 - uninterrupted[2]).abs() / uninterrupted[2].abs();
    assert!(
        rel < 1e-5,
        "step 2: {} resumed vs {}",
        rest[0].1,
        uninterrupted[2]
    );
    assert!(resumed.finished());
    assert_eq!(resumed.state().epochs_done, 1);
}

/// Resumes the run stopped after step 1 of 3 in `run_dir`, checks that it
/// continues at step 1 and finishes the epoch, and returns the losses of
/// steps 1 and 2.
fn finish_resumed_epoch(run_dir: &Path, set: &TrainSet) -> Vec<f32> {
    let mut run = Trainer::resume(run_dir).unwrap();
    assert_eq!(run.state().steps_done, 1);
    assert_eq!(run.state().epochs_done, 0);
    let mut steps = Vec::new();
    run.run_epoch(set, &mut |r| steps.push((r.step, r.terms.total)))
        .unwrap();
    assert_eq!(steps.iter().map(|r| r.0).collect::<Vec<_>>(), vec![1, 2]);
    assert!(run.finished());
    steps.into_iter().map(|r| r.1).collect()
}

/// The parameters of the layers whose names start with `prefix`, flattened.
fn layer_values(weights: &vopyd::model::Weights, prefix: &str) -> Vec<f32> {
    weights
        .tensors()
        .filter(|(name, _)| name.starts_with(prefix))
        .flat_map(|(_, t)| t.data.clone())
        .collect()
}

fn ablated(data_dir: &Path, run: &Path, ablation: vopyd::train::Ablation, shape: Shape) -> Trainer {
    let init = vopyd::train::initial_weights(Variant::VopydNet, shape);
    let mut cfg = config(Variant::VopydNet, data_dir, 1);
    cfg.ablation = ablation;
    Trainer::new(cfg, &init, 0.54, run).unwrap()
}

#[test]
fn ablations_switch_off_what_they_name_and_nothing_else() {
    use vopyd::train::Ablation;
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::train::initial_weights(Variant::VopydNet, shape);
    let steps = |t: &mut Trainer| {
        for step in 0..3 {
            let pair = [step % 6, (step + 3) % 6];
            t.step(&set, &pair, &[Augment::NONE; 2], 1e-3);
        }
    };
    let full = Ablation::default();

    // No skip module: its layers get no gradient and export a zero
    // correction, so the CPU engine computes d = D, as training did.
    let no_skip = Ablation {
        skip: false,
        ..full
    };
    let mut t = ablated(&data_dir, &tmp.path().join("no-skip"), no_skip, shape);
    steps(&mut t);
    let w = t.weights().unwrap();
    assert!(layer_values(&w, "skip.out").iter().all(|&v| v == 0.0));
    assert_eq!(
        layer_values(&w, "skip.conv"),
        layer_values(&init, "skip.conv")
    );
    assert_ne!(layer_values(&w, "sparse."), layer_values(&init, "sparse."));
    assert_ne!(
        layer_values(&w, "encoder.1.a"),
        layer_values(&init, "encoder.1.a")
    );
    let s = &set.samples[0];
    let out = CpuNet::reference(w, shape).forward(&s.left(), Some(&s.sparse_half(0)));
    assert_eq!(
        out.disparity, out.pydnet_disparity,
        "d = D without the skip module"
    );
    assert!(t.deployable());

    // No autoencoder: its layers get no gradient, there is no inner term,
    // and the run writes no deployable model.
    let no_ae = Ablation {
        autoencoder: false,
        ..full
    };
    let run = tmp.path().join("no-ae");
    let mut t = ablated(&data_dir, &run, no_ae, shape);
    let terms = t.step(&set, &[0, 3], &[Augment::NONE; 2], 1e-3);
    assert_eq!(terms.inner, 0.0);
    assert!(terms.outer > 0.0);
    steps(&mut t);
    let w = t.weights().unwrap();
    assert_eq!(layer_values(&w, "sparse."), layer_values(&init, "sparse."));
    assert_ne!(
        layer_values(&w, "skip.out"),
        layer_values(&init, "skip.out")
    );
    assert!(!t.deployable());
    t.run_epoch(&set, &mut |_| {}).unwrap();
    assert!(run.join("checkpoint/model.safetensors").exists());
    assert!(
        !run.join("model.safetensors").exists(),
        "no model the engines would run wrong"
    );
    // The burn engine evaluates it as trained: DD is SD itself, so the
    // output differs from the same weights with their autoencoder.
    let dev = Device::flex();
    let image = tensor4(s.left(), [1, 3, 64, 128], &dev);
    let sd = tensor4(s.sparse_half(0), [1, 1, 32, 64], &dev);
    let bypassed = values(
        t.net()
            .forward_ablated(image.clone(), Some(sd.clone()), no_ae),
    );
    let with_ae = values(t.net().forward(image, Some(sd)));
    assert!(max_abs_diff(&bypassed, &with_ae) > 1e-6);

    // Not symmetric: one side through the VO branch, and the right
    // disparity is the estimator's own.
    let no_sym = Ablation {
        symmetric: false,
        ..full
    };
    let net = TrainNet::from_weights(&init, &training_device());
    let tensors = batch(&set, &[0, 3], &[Augment::NONE; 2], &training_device());
    for (ablation, sides) in [(full, 2), (no_sym, 1)] {
        let out = net.forward_train(
            tensors.left.clone(),
            Some(tensors.sparse_half.clone()),
            ablation,
        );
        assert_eq!(out.vo_sides, sides);
        assert_eq!(out.densified.unwrap().dims()[1], sides);
    }
    // The skip module starts at zero: train a few steps so that its
    // correction shows where it is applied.
    let mut t = ablated(&data_dir, &tmp.path().join("no-sym"), no_sym, shape);
    steps(&mut t);
    let out = t.net().forward_train(
        tensors.left.clone(),
        Some(tensors.sparse_half.clone()),
        no_sym,
    );
    let right = values(out.full.clone().narrow(1, 1, 1));
    let estimator = values(upsample2(out.levels[0].clone()).narrow(1, 1, 1));
    assert!(
        max_abs_diff(&right, &estimator) < 1e-6,
        "d^R = D^R without symmetry"
    );
    let left = values(out.full.narrow(1, 0, 1));
    let estimator = values(upsample2(out.levels[0].clone()).narrow(1, 0, 1));
    assert!(
        max_abs_diff(&left, &estimator) > 1e-7,
        "d^L carries the VO correction"
    );

    // PyD-Net has no VO branch to ablate.
    let mut cfg = config(Variant::PydNet, &data_dir, 1);
    cfg.ablation = no_skip;
    let pyd = vopyd::sample::seeded_weights(Variant::PydNet, shape);
    let err = Trainer::new(cfg, &pyd, 0.54, &tmp.path().join("pyd"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("has none"), "{err}");
}

/// The parameters outside the VO branch (neither `sparse.*` nor `skip.*`), flattened.
fn estimator_values(weights: &vopyd::model::Weights) -> Vec<f32> {
    weights
        .tensors()
        .filter(|(name, _)| !name.starts_with("sparse.") && !name.starts_with("skip."))
        .flat_map(|(_, t)| t.data.clone())
        .collect()
}

#[test]
fn freezing_holds_its_parts_still_and_trains_the_rest_as_before() {
    use vopyd::train::NetPart;
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::train::initial_weights(Variant::VopydNet, shape);
    let trainer = |name: &str, freeze: Vec<NetPart>, epochs: usize| {
        let mut cfg = config(Variant::VopydNet, &data_dir, epochs);
        cfg.freeze = freeze;
        Trainer::new(cfg, &init, 0.54, &tmp.path().join(name))
    };
    // What the weights export as before any step (the VO scale's unfold and
    // fold may round, so compare with this rather than with `init`).
    let untouched = trainer("untouched", vec![], 1).unwrap().weights().unwrap();
    let mut runs = [
        trainer("free", vec![], 1).unwrap(),
        trainer("vo-branch", vec![NetPart::Estimator], 1).unwrap(),
        trainer("skip", vec![NetPart::Estimator, NetPart::Autoencoder], 1).unwrap(),
    ];
    let losses = runs
        .iter_mut()
        .map(|t| t.step(&set, &[0, 3], &[Augment::NONE; 2], 1e-3).total)
        .collect::<Vec<_>>();
    assert_eq!(losses[0], losses[1], "freezing changes no forward pass");
    assert_eq!(losses[0], losses[2]);
    let [free, vo_branch, skip] = runs.map(|t| t.weights().unwrap());

    // Frozen parts are exactly as they started ...
    assert_eq!(estimator_values(&vo_branch), estimator_values(&untouched));
    assert_eq!(estimator_values(&skip), estimator_values(&untouched));
    assert_eq!(
        layer_values(&skip, "sparse."),
        layer_values(&untouched, "sparse.")
    );
    assert_ne!(estimator_values(&free), estimator_values(&untouched));
    // ... and the parts that train take the step they take when nothing is
    // frozen: a parameter's gradient does not depend on what else trains.
    // Adam's first step is about lr = 1e-3 per parameter; allow 1% of it.
    for (prefix, frozen_run) in [
        ("sparse.", &vo_branch),
        ("skip.", &vo_branch),
        ("skip.", &skip),
    ] {
        let trained = layer_values(frozen_run, prefix);
        assert_ne!(trained, layer_values(&untouched, prefix), "{prefix} trains");
        let diff = max_abs_diff(&trained, &layer_values(&free, prefix));
        assert!(diff < 1e-5, "{prefix}: {diff} from the unfrozen run's step");
    }

    // A resumed run keeps its parts frozen.
    let run = tmp.path().join("resumed");
    let mut t = trainer("resumed", vec![NetPart::Estimator], 2).unwrap();
    t.run_epoch(&set, &mut |_| {}).unwrap();
    drop(t);
    let mut t = Trainer::resume(&run).unwrap();
    assert_eq!(t.config().freeze, vec![NetPart::Estimator]);
    t.run_epoch(&set, &mut |_| {}).unwrap();
    assert!(t.finished());
    let w = t.weights().unwrap();
    assert_eq!(estimator_values(&w), estimator_values(&untouched));
    assert_ne!(layer_values(&w, "skip."), layer_values(&vo_branch, "skip."));

    // Refused by name: a part the network lacks or the run ablates, or
    // nothing left to train.
    let pyd = vopyd::sample::seeded_weights(Variant::PydNet, shape);
    let mut cfg = config(Variant::PydNet, &data_dir, 1);
    cfg.freeze = vec![NetPart::Autoencoder];
    let err = Trainer::new(cfg.clone(), &pyd, 0.54, &tmp.path().join("pyd"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("has no autoencoder"), "{err}");
    cfg.freeze = vec![NetPart::Estimator];
    let err = Trainer::new(cfg, &pyd, 0.54, &tmp.path().join("pyd"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("nothing to train"), "{err}");
    let err = trainer("all", NetPart::ALL.to_vec(), 1).err().unwrap();
    assert!(err.to_string().contains("nothing to train"), "{err}");
    let no_skip = vopyd::train::Ablation {
        skip: false,
        ..Default::default()
    };
    for (freeze, says) in [
        (vec![NetPart::Skip], "--no-skip"),
        (
            vec![NetPart::Estimator, NetPart::Autoencoder],
            "nothing to train",
        ),
    ] {
        let mut cfg = config(Variant::VopydNet, &data_dir, 1);
        cfg.freeze = freeze;
        cfg.ablation = no_skip;
        let err = Trainer::new(cfg, &init, 0.54, &tmp.path().join("no-skip"))
            .err()
            .unwrap();
        assert!(err.to_string().contains(says), "{err}");
    }
    assert!(!tmp.path().join("pyd").exists() && !tmp.path().join("no-skip").exists());
}

// ---- Training that sharpens edges (issue 28, item 3) ----

/// A batch of images only (no points, no ground truth) for loss-level tests.
fn image_batch(left: Tensor<4>, right: Tensor<4>) -> BatchTensors {
    let [b, _, h, w] = left.dims();
    BatchTensors {
        left,
        right,
        sparse_half: Tensor::zeros([b, 2, h / 2, w / 2], &device()),
        sparse_full: Tensor::zeros([b, 2, h, w], &device()),
        gt: None,
    }
}

/// Network outputs at 64×128 and its three lower scales, without a VO branch.
fn outputs(scales: Vec<Tensor<4>>) -> TrainOutputs {
    let mut scales = scales.into_iter();
    TrainOutputs {
        full: scales.next().unwrap(),
        levels: scales.collect(),
        densified: None,
        vo_sides: 0,
    }
}

/// Random disparities in [0.01, 0.05] of the width at 64×128, 32×64, 16×32 and 8×16.
fn random_disparities(seed: u64) -> Vec<Tensor<4>> {
    (0..4)
        .map(|s| {
            let (h, w) = (64 >> s, 128 >> s);
            let v = common::random_values(2 * h * w, seed + s as u64)
                .iter()
                .map(|v| 0.03 + 0.02 * v)
                .collect();
            tensor4(v, [1, 2, h, w], &device())
        })
        .collect()
}

fn random_image(seed: u64) -> Tensor<4> {
    let v = common::random_values(3 * 64 * 128, seed)
        .iter()
        .map(|v| 0.5 + 0.4 * v)
        .collect();
    tensor4(v, [1, 3, 64, 128], &device())
}

fn options(full_res: bool, smoothness: f32) -> LossOptions {
    let mut o = LossOptions {
        full_res,
        gt_weight: 1.0,
        gt_gradient: 0.0,
        ..LossOptions::default()
    };
    o.weights.smoothness = smoothness;
    o
}

#[test]
fn the_full_resolution_loss_of_an_exact_disparity_is_zero_at_every_scale() {
    // The right view is the left one shifted by k = 2 px: R(x) = L(x + k), so
    // d = k/w at every scale rebuilds each view from the other exactly. The
    // texture is constant near the borders, where the warp clamps.
    let (h, w, k) = (64usize, 128usize, 2usize);
    let texture = |c: usize, y: usize, x: usize| {
        let x = x.clamp(8, w - 9) as f32;
        0.5 + 0.4 * (0.9 * x + 0.3 * y as f32 + c as f32).sin()
    };
    let image = |shift: usize| {
        let v = (0..3)
            .flat_map(|c| (0..h).flat_map(move |y| (0..w).map(move |x| texture(c, y, x + shift))))
            .collect();
        tensor4(v, [1, 3, h, w], &device())
    };
    let batch = image_batch(image(0), image(k));
    let exact = outputs(
        (0..4)
            .map(|s| Tensor::full([1, 2, h >> s, w >> s], k as f32 / w as f32, &device()))
            .collect(),
    );
    let (_, full) = total_loss(&exact, &batch, &options(true, 0.1));
    assert!(
        full.appearance < 1e-4 && full.lr < 1e-6,
        "an exact disparity leaves appearance {} and left-right {}",
        full.appearance,
        full.lr
    );
    // Per scale, the same shift is half a pixel at H/4 and a quarter at H/8
    // of a texture too fine for them: the paper's per-scale terms cannot be
    // zero there, so the option is what made them so.
    let (_, per_scale) = total_loss(&exact, &batch, &options(false, 0.1));
    assert!(
        per_scale.appearance > 100.0 * full.appearance.max(1e-5),
        "per scale {} vs full resolution {}",
        per_scale.appearance,
        full.appearance
    );
}

#[test]
fn the_full_resolution_loss_of_a_constant_disparity_repeats_the_full_size_term_at_every_scale() {
    // Upsampling a constant map gives the same constant, so with the option
    // every scale's appearance term is the input-size one, computed here on
    // its own; the paper's per-scale terms see pooled images and differ.
    let (left, right) = (random_image(61), random_image(62));
    let batch = image_batch(left.clone(), right.clone());
    let d = 0.02;
    let constant = outputs(
        (0..4)
            .map(|s| Tensor::full([1, 2, 64 >> s, 128 >> s], d, &device()))
            .collect(),
    );
    let dl = Tensor::full([1, 1, 64, 128], d, &device());
    let a0 = values(appearance(
        left.clone(),
        warp_horizontal(right.clone(), dl.clone(), -1.0),
        0.85,
    ))[0]
        + values(appearance(right, warp_horizontal(left, dl, 1.0), 0.85))[0];
    let (_, full) = total_loss(&constant, &batch, &options(true, 0.1));
    assert!(
        (full.appearance - 4.0 * a0).abs() <= 1e-5 * a0,
        "{} vs 4 × {a0}",
        full.appearance
    );
    // A constant disparity agrees with itself in either view.
    assert!(full.lr.abs() < 1e-6, "left-right {}", full.lr);
    let (_, per_scale) = total_loss(&constant, &batch, &options(false, 0.1));
    assert!(
        (per_scale.appearance - 4.0 * a0).abs() > 1e-3,
        "per scale {} vs 4 × {a0}",
        per_scale.appearance
    );
}

#[test]
fn the_full_resolution_loss_upsamples_each_scale_bilinearly_and_keeps_smoothness_at_its_scale() {
    use burn::tensor::module::{avg_pool2d, interpolate};
    use burn::tensor::ops::{AvgPoolOptions, InterpolateMode, InterpolateOptions};
    let (left, right) = (random_image(21), random_image(22));
    let scales = random_disparities(30);
    let batch = image_batch(left.clone(), right.clone());
    let (total, terms) = total_loss(&outputs(scales.clone()), &batch, &options(true, 0.1));
    let up = |d: Tensor<4>, corners: bool| {
        interpolate(
            d,
            InterpolateOptions::new(InterpolateMode::Bilinear)
                .with_align_corners(corners)
                .with_output_size([64, 128]),
        )
    };
    let halve = |t: Tensor<4>| avg_pool2d(t, AvgPoolOptions::new([2, 2]).with_stride([2, 2]));
    let side = |t: &Tensor<4>, i: usize| t.clone().narrow(1, i, 1);
    let v = |t: Tensor<1>| values(t)[0];
    let expected = |corners: bool| {
        let (mut ap, mut ds, mut lr, mut total) = (0.0, 0.0, 0.0, 0.0);
        let mut small = (left.clone(), right.clone());
        for (s, d) in scales.iter().enumerate() {
            if s > 0 {
                small = (halve(small.0), halve(small.1));
            }
            let full = if s == 0 {
                d.clone()
            } else {
                up(d.clone(), corners)
            };
            let (fl, fr) = (side(&full, 0), side(&full, 1));
            let a = v(appearance(
                left.clone(),
                warp_horizontal(right.clone(), fl.clone(), -1.0),
                0.85,
            )) + v(appearance(
                right.clone(),
                warp_horizontal(left.clone(), fr.clone(), 1.0),
                0.85,
            ));
            let l =
                v(lr_consistency(fl.clone(), fr.clone(), -1.0)) + v(lr_consistency(fr, fl, 1.0));
            let sm = v(smoothness(side(d, 0), small.0.clone()))
                + v(smoothness(side(d, 1), small.1.clone()));
            let occ = v(side(d, 0).mean()) + v(side(d, 1).mean());
            ap += a;
            ds += sm;
            lr += l;
            total += a + 0.1 / (1 << s) as f32 * sm + l + 0.01 * occ;
        }
        (ap, ds, lr, total)
    };
    let (ap, ds, lr, want_total) = expected(false);
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * b.abs().max(1.0);
    assert!(
        close(terms.appearance, ap),
        "appearance {} vs {ap}",
        terms.appearance
    );
    assert!(close(terms.lr, lr), "left-right {} vs {lr}", terms.lr);
    assert!(
        close(terms.smoothness, ds),
        "smoothness {} vs {ds}",
        terms.smoothness
    );
    assert!(
        close(values(total)[0], want_total),
        "total {} vs {want_total}",
        terms.total
    );
    // The check tells the resampling apart: corner-aligned upsampling differs.
    let (ap_corners, _, _, _) = expected(true);
    assert!(
        !close(ap_corners, ap),
        "{ap_corners} vs {ap}: the fixture cannot tell"
    );
    // And the option changes the loss on this fixture.
    let (_, per_scale) = total_loss(&outputs(scales), &batch, &options(false, 0.1));
    assert!(
        (per_scale.appearance - terms.appearance).abs() > 1e-3,
        "{per_scale:?} vs {terms:?}"
    );
    assert_eq!(
        per_scale.smoothness, terms.smoothness,
        "smoothness is at each scale's size in both"
    );
}

#[test]
fn the_smoothness_weight_scales_its_term_in_the_total() {
    let batch = image_batch(random_image(41), random_image(42));
    let scales = random_disparities(50);
    let out = outputs(scales.clone());
    let total = |w: f32| total_loss(&out, &batch, &options(false, w)).1.total;
    // Σ over scales of (L_ds^L + L_ds^R) / 2^s, on images pooled to each scale.
    let mut images = (batch.left.clone(), batch.right.clone());
    let mut weighted = 0.0;
    for (s, d) in scales.iter().enumerate() {
        if s > 0 {
            let halve = |t: Tensor<4>| {
                burn::tensor::module::avg_pool2d(
                    t,
                    burn::tensor::ops::AvgPoolOptions::new([2, 2]).with_stride([2, 2]),
                )
            };
            images = (halve(images.0), halve(images.1));
        }
        let ds = values(smoothness(d.clone().narrow(1, 0, 1), images.0.clone()))[0]
            + values(smoothness(d.clone().narrow(1, 1, 1), images.1.clone()))[0];
        weighted += ds / (1 << s) as f32;
    }
    assert!(
        weighted > 1e-3,
        "the fixture has a smoothness term ({weighted})"
    );
    let (t0, t1, t2) = (total(0.0), total(0.1), total(0.2));
    // Doubling the weight doubles its contribution.
    for (got, want) in [(t1 - t0, 0.1 * weighted), (t2 - t0, 0.2 * weighted)] {
        assert!((got - want).abs() <= 1e-5, "{got} vs {want}");
    }
}

#[test]
fn the_loss_options_reach_the_trainer_and_old_configs_load_with_the_papers() {
    let TinySet {
        tmp,
        data_dir,
        shape,
        set,
    } = tiny_set();
    let init = vopyd::sample::seeded_weights(Variant::PydNet, shape);
    let first_step = |name: &str, edit: &dyn Fn(&mut TrainConfig)| {
        let mut cfg = config(Variant::PydNet, &data_dir, 1);
        edit(&mut cfg);
        let mut t = Trainer::new(cfg.clone(), &init, 0.54, &tmp.path().join(name)).unwrap();
        // Kept across a resume, as config.json records them.
        assert_eq!(TrainConfig::load(&tmp.path().join(name)).unwrap(), cfg);
        t.step(&set, &[0, 3], &[Augment::NONE; 2], 1e-4)
    };
    let paper = first_step("paper", &|_| {});
    let full = first_step("full", &|c| c.full_res_loss = true);
    assert!(
        (full.appearance - paper.appearance).abs() > 1e-4,
        "--full-res-loss changed nothing: {} vs {}",
        full.appearance,
        paper.appearance
    );
    let none = first_step("s0", &|c| c.smoothness = 0.0);
    let double = first_step("s2", &|c| c.smoothness = 0.2);
    let (one, two) = (paper.total - none.total, double.total - none.total);
    assert!(
        one > 0.0 && (two - 2.0 * one).abs() <= 1e-3 * two,
        "{one} then {two}"
    );
    // Nonsense is refused with the flag's name.
    let mut bad = config(Variant::PydNet, &data_dir, 1);
    bad.smoothness = -1.0;
    let err = Trainer::new(bad, &init, 0.54, &tmp.path().join("bad"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("--smoothness"), "{err}");
    for (supervision, weight) in [
        (Supervision::Gt, f32::NAN),
        (Supervision::SelfSupervised, 1.0),
    ] {
        let mut bad = config(Variant::PydNet, &data_dir, 1);
        (bad.supervision, bad.gt_edge_weight) = (supervision, weight);
        let err = Trainer::new(bad, &init, 0.54, &tmp.path().join("bad-edge"))
            .err()
            .unwrap();
        assert!(err.to_string().contains("--gt-edge-weight"), "{err}");
    }
    let mut bad = config(Variant::PydNet, &data_dir, 1);
    bad.gt_scales = vopyd::train::GtScales::Final;
    let err = Trainer::new(bad, &init, 0.54, &tmp.path().join("bad-scales"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("--gt-scales final"), "{err}");

    // A config.json from before these options loads with the paper's loss.
    let mut json: serde_json::Value =
        serde_json::to_value(config(Variant::PydNet, &data_dir, 1)).unwrap();
    for key in [
        "full_res_loss",
        "smoothness",
        "supervision",
        "gt_weight",
        "gt_gradient",
        "gt_loss",
        "gt_edge_weight",
        "gt_scales",
    ] {
        assert!(json.as_object_mut().unwrap().remove(key).is_some(), "{key}");
    }
    let old: TrainConfig = serde_json::from_value(json).unwrap();
    assert_eq!(old, config(Variant::PydNet, &data_dir, 1));
    let defaults = old.loss_options().unwrap();
    assert_eq!(defaults.weights, vopyd::train::LossWeights::default());
    assert!(!defaults.full_res && defaults.supervision == Supervision::SelfSupervised);
    assert_eq!(defaults.gt_gradient, 0.0);
    assert_eq!(defaults.gt_loss, GtPenalty::Berhu);
    assert_eq!(defaults.gt_edge_weight, 0.0);
    assert_eq!(defaults.gt_scales, vopyd::train::GtScales::All);
}

#[test]
fn the_l1_gt_loss_is_the_mean_absolute_log_residual_and_keeps_an_uncertain_edge_sharp() {
    // Log residuals 0.5, 0.1 and 0 on the valid pixels (pixel 2 has none).
    let target = row_image(&[&[0.1, 0.2, 0.0, 0.4]]);
    let prediction = row_image(&[&[0.1 * 0.5f32.exp(), 0.2 * (-0.1f32).exp(), 5.0, 0.4]]);
    let got = values(gt_l1_loss(prediction, target))[0];
    assert!((got - 0.2).abs() < 1e-6, "{got}");
    assert_eq!(
        values(gt_l1_loss(row_image(&[&[0.1; 4]]), row_image(&[&[0.0; 4]])))[0],
        0.0
    );

    // A step of log 2 that the data puts at x = 15 in one row and x = 17 in
    // the other: where the network cannot tell which, berHu (quadratic on
    // residuals this large) prefers a ramp between them, L1 a step.
    // Expected values summed by hand over the 64 pixels (in log disparity,
    // h = ln 2): the step at 16 is off by h at one pixel of each row; the
    // ramp 15→17 by h and h/2 in the first row and h/2 in the second; the
    // ramp 14→18 by 3h/4, h/2, h/4 and h/4, h/2, h/4.
    let h = 2f32.ln();
    let at = |edge: f32| -> Vec<f32> {
        (0..32)
            .map(|x| if x as f32 >= edge { 0.1 * h.exp() } else { 0.1 })
            .collect()
    };
    let ramp = |lo: f32, hi: f32| -> Vec<f32> {
        (0..32)
            .map(|x| 0.1 * (h * ((x as f32 - lo) / (hi - lo)).clamp(0.0, 1.0)).exp())
            .collect()
    };
    let target = row_image(&[&at(15.0), &at(17.0)]);
    let both = |row: Vec<f32>| row_image(&[&row, &row]);
    let (step, narrow, wide) = (
        both(at(16.0)),
        both(ramp(15.0, 17.0)),
        both(ramp(14.0, 18.0)),
    );
    let l1 = |p: Tensor<4>| values(gt_l1_loss(p, target.clone()))[0];
    let berhu = |p: Tensor<4>| values(gt_loss(p, target.clone()))[0];
    // L1: 2h/64 for the step and the narrow ramp alike, 2.5h/64 for the wide one.
    assert!((l1(step.clone()) - 2.0 * h / 64.0).abs() < 1e-5);
    assert!((l1(narrow.clone()) - 2.0 * h / 64.0).abs() < 1e-5);
    assert!((l1(wide.clone()) - 2.5 * h / 64.0).abs() < 1e-5);
    // berHu: c = h/5 (a fifth of the largest residual, h, in both), so a
    // residual of h costs (h² + c²)/2c = 2.6h and one of h/2 costs
    // (h²/4 + c²)/2c = 0.725h: 5.2h for the step, 4.05h for the ramp.
    assert!((berhu(step) - 5.2 * h / 64.0).abs() < 1e-5);
    assert!((berhu(narrow) - 4.05 * h / 64.0).abs() < 1e-5);
}

#[test]
fn the_gt_gradient_loss_matches_log_disparity_differences_by_hand() {
    let e = 1f32.exp();
    // Log residuals R = 0, 0, -1, -1 along a row of 4: spacing 1 has the
    // pairs (0,1), (1,2), (2,3) with |ΔR| 0, 1, 0, mean 1/3; spacing 2 has
    // (0,2), (1,3), both 1, mean 1; spacings 4 and 8 have no pair in 4
    // pixels, and a single row no vertical pair: 1/3 + 1.
    let target = row_image(&[&[0.1, 0.1, 0.1 * e, 0.1 * e]]);
    let flat = row_image(&[&[0.1; 4]]);
    let got = values(gt_gradient_loss(flat, target.clone()))[0];
    assert!((got - 4.0 / 3.0).abs() < 1e-5, "{got}");
    // The same step down a column: vertical pairs alike.
    let column = row_image(&[&[0.1], &[0.1], &[0.1 * e], &[0.1 * e]]);
    let got = values(gt_gradient_loss(
        row_image(&[&[0.1], &[0.1], &[0.1], &[0.1]]),
        column,
    ))[0];
    assert!((got - 4.0 / 3.0).abs() < 1e-5, "{got}");
    // The right edges at any level cost nothing: only differences count.
    let scaled = row_image(&[&[0.3, 0.3, 0.3 * e, 0.3 * e]]);
    assert!(values(gt_gradient_loss(scaled, target.clone()))[0].abs() < 1e-6);
    // A pixel without ground truth drops its pairs: with pixel 1 invalid,
    // spacing 1 keeps (2,3) alone (|ΔR| 0) and spacing 2 keeps (0,2) (1).
    let holed = row_image(&[&[0.1, 0.0, 0.1 * e, 0.1 * e]]);
    let got = values(gt_gradient_loss(row_image(&[&[0.1, 9.0, 0.1, 0.1]]), holed))[0];
    assert!((got - 1.0).abs() < 1e-5, "{got}");
    // No ground truth at all: 0, not NaN.
    let empty = row_image(&[&[0.0; 4]]);
    assert_eq!(
        values(gt_gradient_loss(row_image(&[&[0.1; 4]]), empty))[0],
        0.0
    );
}

#[test]
fn the_gt_gradient_term_ranks_a_blurred_edge_worse_than_a_level_error_and_berhu_the_reverse() {
    // A step of log 2 in the middle of 32 pixels, predicted blurred over 4
    // pixels (a linear ramp in log disparity) or everywhere 10% too large.
    let step: Vec<f32> = (0..32).map(|x| if x < 16 { 0.1 } else { 0.2 }).collect();
    let ramp: Vec<f32> = (0..32)
        .map(|x: i32| 0.1 * (((x - 14) as f32 / 4.0).clamp(0.0, 1.0) * 2f32.ln()).exp())
        .collect();
    let target = row_image(&[&step]);
    let blurred = row_image(&[&ramp]);
    let offset = row_image(&[&step.iter().map(|d| 1.1 * d).collect::<Vec<_>>()]);
    // The definition, summed directly: mean |R(x + s) − R(x)| over the 32 − s
    // pairs at each spacing.
    let r: Vec<f32> = (0..32).map(|x| (ramp[x] / step[x]).ln()).collect();
    let want: f32 = [1usize, 2, 4, 8]
        .iter()
        .map(|&s| (0..32 - s).map(|x| (r[x + s] - r[x]).abs()).sum::<f32>() / (32 - s) as f32)
        .sum();
    let grad = |p: Tensor<4>| values(gt_gradient_loss(p, target.clone()))[0];
    let berhu = |p: Tensor<4>| values(gt_loss(p, target.clone()))[0];
    assert!(
        (grad(blurred.clone()) - want).abs() < 1e-5,
        "{} vs {want}",
        grad(blurred.clone())
    );
    assert!(grad(offset.clone()).abs() < 1e-6);
    // berHu: 3 of 32 pixels off against all 32 off by ln 1.1.
    assert!(
        berhu(blurred.clone()) < 0.5 * berhu(offset.clone()),
        "berHu {} (blur) vs {} (level)",
        berhu(blurred),
        berhu(offset)
    );
}

/// A disparity step of ×2 between columns 5 and 6 of `rows` rows of 12.
fn step_rows(rows: usize) -> Tensor<4> {
    let row: Vec<f32> = (0..12).map(|x| if x <= 5 { 0.1 } else { 0.2 }).collect();
    let rows: Vec<&[f32]> = (0..rows).map(|_| &row[..]).collect();
    row_image(&rows)
}

#[test]
fn the_gt_edge_band_is_the_boundary_metrics_window_around_ground_truth_edges() {
    // By hand: the step's log difference (ln 2) spans the neighbours of
    // columns 5 (4 and 6) and 6 (5 and 7), so they are the edges; the 5×5
    // window widens them to columns 3..=8, on every one of 3 rows.
    let band = values(gt_edge_band(step_rows(3)));
    let want: Vec<f32> = (0..36)
        .map(|i| {
            if (3..=8).contains(&(i % 12)) {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    assert_eq!(band, want);
    // A pixel without ground truth is in no band and makes no edge: with
    // column 7 empty, column 6's neighbours are not both valid, so only
    // column 5 is an edge, and the band is 3..=7 less column 7.
    let mut holed: Vec<f32> = (0..12).map(|x| if x <= 5 { 0.1 } else { 0.2 }).collect();
    holed[7] = 0.0;
    let band = values(gt_edge_band(row_image(&[&holed])));
    let want: Vec<f32> = (0..12)
        .map(|x| if (3..=6).contains(&x) { 1.0 } else { 0.0 })
        .collect();
    assert_eq!(band, want);
    // A 10% step is below the 0.15 log step: no edge.
    let small: Vec<f32> = (0..12).map(|x| if x <= 5 { 0.1 } else { 0.11 }).collect();
    assert!(values(gt_edge_band(row_image(&[&small])))
        .iter()
        .all(|&b| b == 0.0));

    // Against the metric's own count of the pixels near a ground-truth edge,
    // on a blocky map of depths with holes, edges both ways and at borders.
    let (w, h) = (40, 24);
    let blocks = common::random_values(8 * 5, 91);
    let holes = common::random_values(w * h, 92);
    let depth: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if holes[i] > 0.9 {
                0.0
            } else {
                32.0 + 27.0 * blocks[(y / 5) * 8 + x / 5]
            }
        })
        .collect();
    let mut metric = vopyd::eval::Boundaries::default();
    metric.add(&depth, &depth, w, h);
    let want = metric.metrics().near_edge_pixels;
    let disparity: Vec<f32> = depth
        .iter()
        .map(|&d| if d > 0.0 { 0.5 / d } else { 0.0 })
        .collect();
    let band = values(gt_edge_band(tensor4(disparity, [1, 1, h, w], &device())));
    let got = band.iter().filter(|&&b| b == 1.0).count();
    assert!(band.iter().all(|&b| b == 0.0 || b == 1.0));
    assert!(want > 100, "the map should have edges: {want}");
    assert_eq!(got, want);
}

#[test]
fn the_gt_edge_weight_weighs_the_band_in_the_gt_terms_mean() {
    // On the 3-row step, the band is columns 3..=8: 18 of 36 pixels. Log
    // residuals 0.1 there and 0.3 elsewhere: L1 weighs them alike, 0.2; with
    // the band at 1 + 3, (18·4·0.1 + 18·0.3) / (18·4 + 18) = 0.14.
    let target = step_rows(3);
    let off: Vec<f32> = values(target.clone())
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            d * if (3..=8).contains(&(i % 12)) {
                0.1f32
            } else {
                0.3
            }
            .exp()
        })
        .collect();
    let prediction = tensor4(off, [1, 1, 3, 12], &device());
    let weights = gt_edge_band(target.clone()).mul_scalar(3.0).add_scalar(1.0);
    let l1 = |w: Option<Tensor<4>>| {
        values(gt_l1_loss_weighted(prediction.clone(), target.clone(), w))[0]
    };
    assert!((l1(None) - 0.2).abs() < 1e-6, "{}", l1(None));
    assert!(
        (l1(Some(weights.clone())) - 0.14).abs() < 1e-6,
        "{}",
        l1(Some(weights.clone()))
    );
    assert_eq!(
        l1(None),
        values(gt_l1_loss(prediction.clone(), target.clone()))[0]
    );
    // berHu alike: c = 0.3 / 5 = 0.06, so both residuals are quadratic:
    // (0.01 + 0.0036) / 0.12 and (0.09 + 0.0036) / 0.12.
    let (near, far) = (0.0136 / 0.12, 0.0936 / 0.12);
    let berhu = values(gt_loss_weighted(
        prediction.clone(),
        target.clone(),
        Some(weights),
    ))[0];
    assert!((berhu - (4.0 * near + far) / 5.0).abs() < 1e-5, "{berhu}");

    // Through the loss: `--gt-edge-weight 3` on the full-size disparity
    // gives the weighted mean, 0 gives the plain one.
    let with_gt = |weight: f32| {
        l1_gt_terms(vec![prediction.clone()], &target, |o| {
            o.gt_edge_weight = weight
        })
        .1
    };
    assert!((with_gt(3.0) - 0.14).abs() < 1e-6, "{}", with_gt(3.0));
    assert!((with_gt(0.0) - 0.2).abs() < 1e-6, "{}", with_gt(0.0));
}

/// The total loss and the ground-truth term of network outputs `scales`
/// (full size first) against `target` under `--supervision gt` with the L1
/// penalty, the options changed by `adjust`; the images are blank.
fn l1_gt_terms(
    scales: Vec<Tensor<4>>,
    target: &Tensor<4>,
    adjust: impl Fn(&mut LossOptions),
) -> (f32, f32) {
    let [b, _, h, w] = target.dims();
    let mut batch = image_batch(
        Tensor::zeros([b, 3, h, w], &device()),
        Tensor::zeros([b, 3, h, w], &device()),
    );
    batch.gt = Some(target.clone());
    let mut options = LossOptions {
        supervision: Supervision::Gt,
        gt_loss: GtPenalty::L1,
        ..LossOptions::default()
    };
    adjust(&mut options);
    let (total, terms) = total_loss(&outputs(scales), &batch, &options);
    (values(total)[0], terms.gt)
}

#[test]
fn gt_scales_final_judges_the_final_map_alone() {
    use vopyd::train::GtScales;
    // Constant maps, so that upsampling each level to 8×16 is exact: the
    // final map is off by a factor e^0.1 in disparity, the levels at H/2,
    // H/4 and H/8 by e^0.5, e^0.3 and e^0.2. Their L1 log residuals are
    // those exponents on every pixel.
    let target = Tensor::<4>::full([1, 1, 8, 16], 0.1, &device());
    let scales = [(8, 0.1f32), (4, 0.5), (2, 0.3), (1, 0.2)]
        .iter()
        .map(|&(h, r)| Tensor::<4>::full([1, 1, h, 2 * h], 0.1 * r.exp(), &device()))
        .collect::<Vec<_>>();
    let gt_term =
        |gt_scales: GtScales| l1_gt_terms(scales.clone(), &target, |o| o.gt_scales = gt_scales);
    let (total, all) = gt_term(GtScales::All);
    assert!((all - 1.1).abs() < 1e-5, "{all}");
    assert!((total - all).abs() < 1e-5, "{total} {all}");
    let (total, last) = gt_term(GtScales::Final);
    assert!((last - 0.1).abs() < 1e-5, "{last}");
    assert!((total - last).abs() < 1e-5, "{total} {last}");
}

#[test]
fn the_gt_loss_is_berhu_of_log_disparity_on_valid_pixels() {
    let target = row_image(&[&[0.1, 0.2, 0.0, 0.4]]);
    // Pixel 2 has no ground truth: whatever is predicted there does not count.
    let exact = row_image(&[&[0.1, 0.2, 7.0, 0.4]]);
    assert!(values(gt_loss(exact, target.clone()))[0].abs() < 1e-7);
    // Log residuals 0.5, 0.1 and 0: c = 0.5 / 5 = 0.1, so 0.5 is in the
    // quadratic part, (0.25 + 0.01) / 0.2 = 1.3, and 0.1 in the linear one.
    let prediction = row_image(&[&[0.1 * 0.5f32.exp(), 0.2 * (-0.1f32).exp(), 0.0, 0.4]]);
    let got = values(gt_loss(prediction, target))[0];
    let want = (1.3 + 0.1 + 0.0) / 3.0;
    assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    let empty = row_image(&[&[0.0; 4]]);
    assert_eq!(values(gt_loss(row_image(&[&[0.1; 4]]), empty))[0], 0.0);
}

/// Mean |rebuilt − view| where `gt` (one side of the batch's ground truth) is valid.
fn photometric_error(view: &[f32], rebuilt: &[f32], gt: &[f32]) -> f32 {
    let plane = gt.len();
    let (mut sum, mut n) = (0.0, 0);
    for c in 0..3 {
        for i in 0..plane {
            if gt[i] > 0.0 {
                sum += (view[c * plane + i] - rebuilt[c * plane + i]).abs();
                n += 1;
            }
        }
    }
    sum / n as f32
}

#[test]
fn ground_truth_loads_as_disparity_and_follows_its_view_through_the_flip() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let dataset = tiny_dataset(&data);
    let shape = Shape::new(64, 128).unwrap();
    let set = TrainSet::load_with_gt(&dataset, shape, PointsSource::Stereo, &|| {}).unwrap();
    assert!(set.has_gt());
    // d = B·fx/(z·W) of the ground-truth pixel at each cell's centre.
    let seq = &dataset.sequences[0];
    let depth = seq.gt_depth(0).unwrap().unwrap();
    let image_width = seq.left(0).unwrap().width() as f32;
    let scale = seq.calib.baseline as f32 * seq.calib.intrinsics().fx / image_width;
    let gt = set.samples[0].gt.as_ref().unwrap();
    let mut valid = 0;
    for y in 0..64 {
        for x in 0..128 {
            let sx = ((x as f32 + 0.5) * depth.width as f32 / 128.0) as usize;
            let sy = ((y as f32 + 0.5) * depth.height as f32 / 64.0) as usize;
            let z = depth.at(sx, sy);
            let want = if z > 1e-3 && z < 80.0 { scale / z } else { 0.0 };
            assert!((gt[y * 128 + x] - want).abs() <= 1e-6 * want, "({x}, {y})");
            valid += (want > 0.0) as usize;
        }
    }
    assert!(valid > 64 * 128 / 2, "{valid} valid pixels");

    // Unflipped, the ground truth is d^L's and rebuilds the left view from the right.
    let dev = device();
    let plain = batch(&set, &[0], &[Augment::NONE], &dev);
    let plain_gt = plain.gt.clone().unwrap();
    let (gl, gr) = (
        values(plain_gt.clone().narrow(1, 0, 1)),
        values(plain_gt.narrow(1, 1, 1)),
    );
    assert_eq!(gl, *gt);
    assert!(
        gr.iter().all(|&v| v == 0.0),
        "no ground truth of the right camera"
    );
    let left = values(plain.left.clone());
    let err = |d: Vec<f32>, sign: f32, from: &Tensor<4>, view: &[f32], mask: &[f32]| {
        let rebuilt = values(warp_horizontal(
            from.clone(),
            tensor4(d, [1, 1, 64, 128], &dev),
            sign,
        ));
        photometric_error(view, &rebuilt, mask)
    };
    let zeros = vec![0.0; 64 * 128];
    let with_gt = err(gl.clone(), -1.0, &plain.right, &left, &gl);
    let without = err(zeros.clone(), -1.0, &plain.right, &left, &gl);
    assert!(
        with_gt < 0.5 * without,
        "left view: {with_gt} with gt, {without} without"
    );

    // Flipped, the mirrored left image is the right view: its mirrored
    // ground truth is d^R's, and the new left view has none.
    let flip = Augment {
        flip: true,
        ..Augment::NONE
    };
    let flipped = batch(&set, &[0], &[flip], &dev);
    let flipped_gt = flipped.gt.clone().unwrap();
    let (fl, fr) = (
        values(flipped_gt.clone().narrow(1, 0, 1)),
        values(flipped_gt.narrow(1, 1, 1)),
    );
    assert!(fl.iter().all(|&v| v == 0.0));
    for y in 0..64 {
        for x in 0..128 {
            assert_eq!(fr[y * 128 + x], gt[y * 128 + 127 - x]);
        }
    }
    let right = values(flipped.right.clone());
    let with_gt = err(fr.clone(), 1.0, &flipped.left, &right, &fr);
    let without = err(zeros, 1.0, &flipped.left, &right, &fr);
    assert!(
        with_gt < 0.5 * without,
        "flipped right view: {with_gt} with gt, {without} without"
    );
    // The unmirrored map on the mirrored view is wrong, which the check sees.
    let wrong = err(gt.clone(), 1.0, &flipped.left, &right, gt);
    assert!(with_gt < 0.7 * wrong, "{with_gt} vs unmirrored {wrong}");
}

#[test]
fn a_frame_without_ground_truth_is_an_error_naming_its_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let dataset = tiny_dataset(&data);
    let missing = dataset.sequences[1].depth_path(2).unwrap();
    std::fs::remove_file(&missing).unwrap();
    let shape = Shape::new(64, 128).unwrap();
    let err = TrainSet::load_with_gt(&dataset, shape, PointsSource::Stereo, &|| {})
        .err()
        .unwrap();
    assert!(
        matches!(err, TrainDataError::MissingGroundTruth { .. }),
        "{err}"
    );
    let msg = err.to_string();
    let folder = missing.parent().unwrap().display().to_string();
    assert!(
        msg.contains(&folder) && msg.contains(&missing.display().to_string()),
        "{msg}"
    );
    // Self-supervision needs none.
    let set = TrainSet::load(&dataset, shape, PointsSource::Stereo, &|| {}).unwrap();
    assert!(!set.has_gt());
}

#[test]
fn gt_supervision_steps_lower_the_gt_loss_and_both_adds_it_to_the_stereo_loss() {
    let tmp = tempfile::tempdir().unwrap();
    let data_dir = tmp.path().join("data");
    let dataset = tiny_dataset(&data_dir);
    let shape = Shape::new(64, 128).unwrap();
    let set = TrainSet::load_with_gt(&dataset, shape, PointsSource::Stereo, &|| {}).unwrap();
    let init = vopyd::train::initial_weights(Variant::VopydNet, shape);
    let trainer_with = |name: &str, supervision: Supervision, gt_weight: f32, gt_gradient: f32| {
        let mut cfg = config(Variant::VopydNet, &data_dir, 1);
        cfg.supervision = supervision;
        cfg.gt_weight = gt_weight;
        cfg.gt_gradient = gt_gradient;
        Trainer::new(cfg, &init, 0.54, &tmp.path().join(name)).unwrap()
    };
    let trainer = |name: &str, supervision: Supervision, gt_weight: f32| {
        trainer_with(name, supervision, gt_weight, 0.0)
    };
    let (fixed, none) = ([0, 3], [Augment::NONE; 2]);
    let mut gt = trainer("gt", Supervision::Gt, 1.0);
    let first = gt.step(&set, &fixed, &none, 1e-3);
    assert!(first.gt > 0.0, "{first:?}");
    assert_eq!(
        (
            first.appearance,
            first.smoothness,
            first.lr,
            first.occlusion
        ),
        (0.0, 0.0, 0.0, 0.0),
        "no stereo term in gt mode"
    );
    // The VO terms stay, and the total is them plus the ground-truth term.
    let vo = 5.0 * first.inner + 2.0 * first.outer;
    assert!(first.inner > 0.0 && (first.total - (first.gt + vo)).abs() < 1e-5 * first.total);
    let mut last = first;
    for _ in 0..5 {
        last = gt.step(&set, &fixed, &none, 1e-3);
    }
    assert!(
        last.gt < 0.9 * first.gt,
        "6 steps: gt loss {} -> {}",
        first.gt,
        last.gt
    );

    // `both`: the stereo loss of `self` plus the weighted ground-truth term.
    let self_only =
        trainer("self", Supervision::SelfSupervised, 1.0).step(&set, &fixed, &none, 1e-3);
    let both = trainer("both", Supervision::Both, 2.5).step(&set, &fixed, &none, 1e-3);
    assert_eq!(self_only.gt, 0.0);
    assert!((both.appearance - self_only.appearance).abs() < 1e-6 * both.appearance);
    assert!(
        (both.gt - first.gt).abs() < 1e-5 * first.gt,
        "the same first batch"
    );
    let want = self_only.total + 2.5 * both.gt;
    assert!(
        (both.total - want).abs() < 1e-5 * want,
        "{} vs {want}",
        both.total
    );

    // The gradient-matching term joins the ground-truth term linearly in
    // its weight, on the same first batch, and leaves the stereo terms alone.
    let with = |name: &str, g: f32| {
        trainer_with(name, Supervision::Both, 1.0, g).step(&set, &fixed, &none, 1e-3)
    };
    let (plain_gt, one, two) = (with("g0", 0.0), with("g1", 1.0), with("g2", 2.0));
    let (d1, d2) = (one.gt - plain_gt.gt, two.gt - plain_gt.gt);
    assert!(
        d1 > 0.0 && (d2 - 2.0 * d1).abs() < 1e-3 * d2,
        "{d1} then {d2}"
    );
    assert!((one.appearance - plain_gt.appearance).abs() < 1e-6 * one.appearance);
    assert!((one.total - (plain_gt.total + d1)).abs() < 1e-4 * one.total);

    // The L1 penalty replaces berHu in the ground-truth term, on the same batch.
    let mut cfg = config(Variant::VopydNet, &data_dir, 1);
    cfg.supervision = Supervision::Gt;
    cfg.gt_loss = GtPenalty::L1;
    let l1 = Trainer::new(cfg, &init, 0.54, &tmp.path().join("l1"))
        .unwrap()
        .step(&set, &fixed, &none, 1e-3);
    assert!(
        l1.gt > 0.0 && (l1.gt - first.gt).abs() > 1e-3 * first.gt,
        "l1 {} vs berHu {}",
        l1.gt,
        first.gt
    );
    assert!((l1.inner - first.inner).abs() <= 1e-6 * first.inner);

    // Data loaded without ground truth is refused by a run that needs it.
    let plain = TrainSet::load(&dataset, shape, PointsSource::Stereo, &|| {}).unwrap();
    let mut needs = trainer("needs", Supervision::Gt, 1.0);
    let err = needs.run_epoch(&plain, &mut |_| {}).err().unwrap();
    assert!(err.to_string().contains("--supervision gt"), "{err}");
}

#[test]
fn the_train_command_takes_the_loss_options_and_logs_the_gt_term() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    tiny_dataset(&data);
    let run = tmp.path().join("run");
    let s = |p: &Path| p.display().to_string();
    let train = |data: &Path, run: &Path, extra: &[&str]| {
        let base = [
            "train",
            "--data",
            &s(data),
            "--variant",
            "pydnet",
            "--out",
            &s(run),
            "--size",
            "64x128",
            "--epochs",
            "1",
            "--batch",
            "2",
        ];
        common::vopyd(&[&base[..], extra].concat())
    };
    let out = train(
        &data,
        &run,
        &[
            "--supervision",
            "both",
            "--gt-weight",
            "2.5",
            "--gt-gradient",
            "0.5",
            "--gt-loss",
            "l1",
            "--gt-edge-weight",
            "4",
            "--gt-scales",
            "final",
            "--full-res-loss",
            "--smoothness",
            "0.2",
            "--max-steps",
            "1",
        ],
    );
    assert!(out.status.success(), "{}", common::stderr(&out));
    let config = TrainConfig::load(&run).unwrap();
    assert_eq!(
        (
            config.supervision,
            config.gt_weight,
            config.full_res_loss,
            config.smoothness,
            config.gt_gradient,
            config.gt_loss
        ),
        (Supervision::Both, 2.5, true, 0.2, 0.5, GtPenalty::L1)
    );
    assert_eq!(config.gt_edge_weight, 4.0);
    assert_eq!(config.gt_scales, vopyd::train::GtScales::Final);
    let csv = std::fs::read_to_string(run.join("losses.csv")).unwrap();
    assert!(csv.lines().next().unwrap().ends_with(",outer,gt"), "{csv}");
    // A resumed run keeps its loss and its log's columns.
    let out = common::vopyd(&["train", "--resume", &s(&run), "--max-steps", "2"]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    let rows = vopyd::train::trainer::read_log(&run.join("losses.csv")).unwrap();
    assert_eq!(rows.len(), 2);
    assert!(
        rows.iter()
            .all(|(_, _, t)| t.gt > 0.0 && t.appearance > 0.0),
        "{rows:?}"
    );
    // Its settings cannot be changed on resume.
    let out = common::vopyd(&["train", "--resume", &s(&run), "--smoothness", "0.3"]);
    assert!(!out.status.success());
    assert!(
        common::stderr(&out).contains("--smoothness"),
        "{}",
        common::stderr(&out)
    );

    // --freeze takes repeats and commas, and records each part once.
    let frozen = tmp.path().join("frozen");
    let out = common::vopyd(&[
        "train",
        "--data",
        &s(&data),
        "--variant",
        "vopydnet",
        "--out",
        &s(&frozen),
        "--size",
        "64x128",
        "--batch",
        "2",
        "--max-steps",
        "1",
        "--freeze",
        "skip,estimator",
        "--freeze",
        "estimator",
    ]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    assert!(
        common::stderr(&out).contains("vopydnet with its estimator and skip frozen"),
        "{}",
        common::stderr(&out)
    );
    assert_eq!(
        TrainConfig::load(&frozen).unwrap().freeze,
        [
            vopyd::train::NetPart::Estimator,
            vopyd::train::NetPart::Skip
        ]
    );

    // Bad values and flags the supervision would ignore are refused by the
    // parser, before any data is read, naming the flag.
    let bad_run = tmp.path().join("bad");
    for (extra, says) in [
        (&["--smoothness", "-1"][..], "--smoothness"),
        (&["--smoothness", "NaN"], "--smoothness"),
        (&["--smoothness", "x"], "--smoothness"),
        (&["--supervision", "gt", "--gt-weight", "0"], "--gt-weight"),
        (
            &["--supervision", "both", "--gt-weight", "inf"],
            "--gt-weight",
        ),
        (&["--supervision", "sup"], "--supervision"),
        (&["--gt-weight", "2"], "--gt-weight"),
        (&["--gt-gradient", "1"], "--gt-gradient"),
        (&["--gt-loss", "l1"], "--gt-loss"),
        (&["--gt-edge-weight", "1"], "--gt-edge-weight"),
        (&["--gt-scales", "final"], "--gt-scales"),
        (&["--supervision", "gt", "--gt-scales", "h2"], "--gt-scales"),
        (
            &["--supervision", "gt", "--gt-edge-weight", "-1"],
            "--gt-edge-weight",
        ),
        (&["--supervision", "gt", "--gt-loss", "l2"], "--gt-loss"),
        (
            &["--supervision", "gt", "--gt-gradient", "-1"],
            "--gt-gradient",
        ),
        (
            &["--supervision", "gt", "--smoothness", "0.2"],
            "--smoothness",
        ),
        (
            &["--supervision", "gt", "--full-res-loss"],
            "--full-res-loss",
        ),
        (&["--freeze", "wheels"], "--freeze"),
        (&["--freeze", "autoencoder"], "has no autoencoder"),
    ] {
        let out = train(&data, &bad_run, extra);
        let err = common::stderr(&out);
        assert!(!out.status.success(), "{extra:?} was accepted");
        assert!(err.contains(says), "{extra:?}: {err}");
        assert!(!bad_run.exists(), "{extra:?} left a run folder");
    }

    // Ground-truth supervision on data without it fails before the run folder is made.
    let no_gt = tmp.path().join("no_gt");
    copy_dir(&data, &no_gt);
    let folder = no_gt.join("seq_0001/proj_depth/groundtruth/image_02");
    assert!(
        folder.is_dir(),
        "the fixture's ground truth is where synth writes it"
    );
    std::fs::remove_dir_all(&folder).unwrap();
    let refused = tmp.path().join("refused");
    let out = train(&no_gt, &refused, &["--supervision", "gt"]);
    assert!(!out.status.success());
    let err = common::stderr(&out);
    assert!(err.contains(&s(&folder)), "{err}");
    assert!(!refused.exists(), "a refused run leaves nothing behind");
}
