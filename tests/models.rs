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
    for (file, variant) in [
        ("vopydnet.safetensors", Variant::VopydNet),
        ("pydnet.safetensors", Variant::PydNet),
    ] {
        let bytes = std::fs::read(model(file)).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert!(
            st.tensors()
                .iter()
                .all(|(_, t)| t.dtype() == safetensors::Dtype::F16),
            "{file} must be stored as F16"
        );
        let w = Weights::load(model(file)).unwrap();
        assert_eq!(w.variant(), variant, "{file}");
        assert_eq!(
            w.trained_size(),
            Some(Shape::new(128, 256).unwrap()),
            "{file}"
        );
    }
    // The demo's embedded default is the file in models/.
    assert_eq!(
        vopyd::sample::VOPYDNET_MODEL,
        &std::fs::read(model("vopydnet.safetensors")).unwrap()[..]
    );
}

fn sample_metrics(weights: Weights) -> Metrics {
    sample_report(weights, 1.0).metrics
}

fn sample_report(weights: Weights, point_scale: f32) -> eval::EvalReport {
    let dataset = Dataset::open(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/data/sample"
    )))
    .unwrap();
    let shape = weights
        .trained_size()
        .unwrap_or(Shape::new(128, 256).unwrap());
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
