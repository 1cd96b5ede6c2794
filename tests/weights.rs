//! The weights file: round trips and every kind of bad file with its own error.

use safetensors::{tensor::TensorView, Dtype};
use std::collections::HashMap;
use vopyd::model::spec::{self, Variant};
use vopyd::model::weights::StorageDtype;
use vopyd::model::{Weights, WeightsError};

/// Serialises raw tensors: (name, dtype, shape, little-endian bytes).
fn safetensors_bytes(
    tensors: &[(String, Dtype, Vec<usize>, Vec<u8>)],
    metadata: Option<HashMap<String, String>>,
) -> Vec<u8> {
    let views = tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()));
    safetensors::serialize(views, metadata).unwrap()
}

/// The tensors of a valid file of `variant`, as f32 bytes, for editing.
fn valid_tensors(variant: Variant) -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    let w = Weights::glorot(variant, 3);
    w.tensors()
        .map(|(n, t)| {
            (
                n.to_string(),
                Dtype::F32,
                t.shape.clone(),
                t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            )
        })
        .collect()
}

fn load(bytes: &[u8]) -> Result<Weights, WeightsError> {
    Weights::from_bytes(bytes, "test.safetensors")
}

#[test]
fn f32_round_trip_is_exact_and_keeps_metadata() {
    for variant in [Variant::PydNet, Variant::VopydNet] {
        let mut w = Weights::glorot(variant, 42);
        w.set_baseline_m(0.3);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        w.save(&path, StorageDtype::F32).unwrap();
        let back = Weights::load(&path).unwrap();
        assert_eq!(back, w);
        assert_eq!(back.variant(), variant);
        assert_eq!(back.baseline_m(), 0.3);
        assert_eq!(back.tensors().count(), spec::tensor_specs(variant).len());
        assert_eq!(back.parameter_count(), spec::parameter_count(variant));
    }
}

#[test]
fn the_same_weights_always_give_the_same_bytes() {
    let w = Weights::glorot(Variant::VopydNet, 5);
    let first = w.to_bytes(StorageDtype::F32);
    // The metadata map is hashed with a fresh random state each time.
    for _ in 0..8 {
        assert_eq!(w.to_bytes(StorageDtype::F32), first);
    }
    assert_eq!(first.len() % 8, 0, "data stays 8-byte aligned");
    assert_eq!(load(&first).unwrap(), w);
}

#[test]
fn f16_round_trip_rounds_to_half_precision() {
    let w = Weights::glorot(Variant::VopydNet, 1);
    let bytes = w.to_bytes(StorageDtype::F16);
    assert!(bytes.len() < w.to_bytes(StorageDtype::F32).len() * 6 / 10);
    let back = load(&bytes).unwrap();
    for (name, t) in w.tensors() {
        let b = back.tensor(name).unwrap();
        for (x, y) in t.data.iter().zip(&b.data) {
            assert_eq!(*y, half::f16::from_f32(*x).to_f32(), "{name}");
        }
    }
}

#[test]
fn variant_is_inferred_from_names_without_metadata() {
    for variant in [Variant::PydNet, Variant::VopydNet] {
        let bytes = safetensors_bytes(&valid_tensors(variant), None);
        let w = load(&bytes).unwrap();
        assert_eq!(w.variant(), variant);
        assert_eq!(w.baseline_m(), 0.54);
    }
}

#[test]
fn a_missing_tensor_is_named_with_its_expected_shape() {
    let tensors: Vec<_> = valid_tensors(Variant::VopydNet)
        .into_iter()
        .filter(|t| t.0 != "decoder.3.conv.0.weight")
        .collect();
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    match &err {
        WeightsError::Missing { name, expected, .. } => {
            assert_eq!(name, "decoder.3.conv.0.weight");
            assert_eq!(expected, &vec![96, 72, 3, 3]);
        }
        other => panic!("expected Missing, got {other:?}"),
    }
    assert!(err
        .to_string()
        .contains("decoder.3.conv.0.weight is missing (expected shape [96, 72, 3, 3]"));
}

#[test]
fn an_extra_tensor_is_rejected_by_name() {
    let mut tensors = valid_tensors(Variant::PydNet);
    tensors.push(("encoder.7.a.weight".into(), Dtype::F32, vec![1], vec![0; 4]));
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    assert!(
        matches!(&err, WeightsError::Unexpected { name, .. } if name == "encoder.7.a.weight"),
        "{err:?}"
    );
    // Sparse tensors in a file that says it is PyD-Net are extra too.
    let tensors = valid_tensors(Variant::VopydNet);
    let meta = HashMap::from([("variant".to_string(), "pydnet".to_string())]);
    let err = load(&safetensors_bytes(&tensors, Some(meta))).unwrap_err();
    assert!(
        matches!(
            &err,
            WeightsError::Unexpected {
                variant: Variant::PydNet,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn a_misshapen_tensor_reports_both_shapes() {
    let mut tensors = valid_tensors(Variant::VopydNet);
    let t = tensors
        .iter_mut()
        .find(|t| t.0 == "sparse.0.weight")
        .unwrap();
    t.2 = vec![16, 1, 3, 27];
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    assert!(
        matches!(&err, WeightsError::WrongShape { name, expected, found, .. }
            if name == "sparse.0.weight" && expected == &vec![16, 1, 9, 9] && found == &vec![16, 1, 3, 27]),
        "{err:?}"
    );
}

#[test]
fn a_wrong_dtype_is_named() {
    let mut tensors = valid_tensors(Variant::PydNet);
    let t = tensors
        .iter_mut()
        .find(|t| t.0 == "encoder.2.b.bias")
        .unwrap();
    t.1 = Dtype::I32;
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    assert!(
        matches!(&err, WeightsError::WrongDtype { name, .. } if name == "encoder.2.b.bias"),
        "{err:?}"
    );
    assert!(err.to_string().contains("expected F32 or F16"));
}

#[test]
fn a_nan_or_infinity_is_located() {
    for bad in [f32::NAN, f32::INFINITY] {
        let mut tensors = valid_tensors(Variant::PydNet);
        let t = tensors
            .iter_mut()
            .find(|t| t.0 == "decoder.1.conv.3.weight")
            .unwrap();
        t.3[4 * 17..4 * 18].copy_from_slice(&bad.to_le_bytes());
        let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
        assert!(
            matches!(&err, WeightsError::NonFinite { name, index: 17, .. } if name == "decoder.1.conv.3.weight"),
            "{err:?}"
        );
    }
}

#[test]
fn truncated_and_foreign_files_are_not_safetensors() {
    let bytes = Weights::glorot(Variant::PydNet, 0).to_bytes(StorageDtype::F32);
    for cut in [3, 8, 100, bytes.len() / 2, bytes.len() - 1] {
        let err = load(&bytes[..cut]).unwrap_err();
        assert!(
            matches!(err, WeightsError::NotSafetensors { .. }),
            "cut at {cut}: {err:?}"
        );
        assert!(err
            .to_string()
            .contains("test.safetensors is not a valid safetensors file"));
    }
    let err = load(b"PK\x03\x04 this is a zip, not weights").unwrap_err();
    assert!(
        matches!(err, WeightsError::NotSafetensors { .. }),
        "{err:?}"
    );
}

#[test]
fn bad_metadata_is_named() {
    let tensors = valid_tensors(Variant::PydNet);
    let meta = HashMap::from([("variant".to_string(), "resnet".to_string())]);
    let err = load(&safetensors_bytes(&tensors, Some(meta))).unwrap_err();
    assert!(
        matches!(&err, WeightsError::UnknownVariant { value, .. } if value == "resnet"),
        "{err:?}"
    );
    let meta = HashMap::from([("baseline_m".to_string(), "-2".to_string())]);
    let err = load(&safetensors_bytes(&tensors, Some(meta))).unwrap_err();
    assert!(
        matches!(&err, WeightsError::BadMetadata { key, .. } if key == "baseline_m"),
        "{err:?}"
    );
}

#[test]
fn a_missing_file_names_the_path() {
    let err = Weights::load("/nonexistent/w.safetensors").unwrap_err();
    assert!(matches!(err, WeightsError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/w.safetensors"));
}

#[test]
fn glorot_is_deterministic_and_within_its_limits() {
    let a = Weights::glorot(Variant::VopydNet, 7);
    assert_eq!(a, Weights::glorot(Variant::VopydNet, 7));
    assert_ne!(a, Weights::glorot(Variant::VopydNet, 8));
    // decoder.1.conv.1: fan_in 96·9, fan_out 64·9 → limit √(6/1440).
    let t = a.tensor("decoder.1.conv.1.weight").unwrap();
    let limit = (6.0f32 / 1440.0).sqrt();
    assert!(t.data.iter().all(|v| v.abs() <= limit));
    let (mean, std) = vopyd::tensor::mean_std(&t.data);
    assert!(mean.abs() < 0.002, "mean {mean}");
    // Uniform on [−l, l] has std l/√3.
    assert!(
        (std / (limit as f64 / 3f64.sqrt()) - 1.0).abs() < 0.02,
        "std {std}"
    );
    assert!(a
        .tensor("decoder.1.conv.1.bias")
        .unwrap()
        .data
        .iter()
        .all(|&v| v == 0.0));
}

/// Pins the stream: the first values of seed 0, so that any platform or
/// dependency change that alters the seeded weights is caught (ChaCha8 and
/// the 24-bit mapping are exact, so these hold bit for bit everywhere).
#[test]
fn glorot_stream_is_pinned() {
    let w = Weights::glorot(Variant::VopydNet, 0);
    let first = &w.tensor("sparse.0.weight").unwrap().data[..3];
    let limit = (6.0f64 / (81.0 + 16.0 * 81.0)).sqrt() as f32;
    for v in first {
        assert!(v.abs() <= limit);
    }
    // Recorded from the implementation; bit patterns, so the comparison is exact.
    let pinned = [
        f32::from_bits(0x3ca7_4e44),
        f32::from_bits(0x3ce2_1db9),
        f32::from_bits(0x3cf8_9afc),
    ];
    assert_eq!(first, &pinned[..], "seeded weights changed: {first:?}");
}

#[test]
fn an_oversized_training_size_is_named_with_the_file() {
    let tensors = valid_tensors(Variant::PydNet);
    // A multiple of 64, but far above the 4096 a side that any buffer size fits.
    let meta = HashMap::from([("size".to_string(), "8192x64".to_string())]);
    let err = load(&safetensors_bytes(&tensors, Some(meta))).unwrap_err();
    assert!(
        matches!(&err, WeightsError::BadMetadata { key, value, .. } if key == "size" && value == "8192x64"),
        "{err:?}"
    );
    let text = err.to_string();
    assert!(
        text.contains("test.safetensors") && text.contains("4096"),
        "{text}"
    );
    // The largest allowed side still loads.
    let meta = HashMap::from([("size".to_string(), "4096x64".to_string())]);
    let w = load(&safetensors_bytes(&tensors, Some(meta))).unwrap();
    assert_eq!(w.trained_size(), Some(spec::Shape::new(4096, 64).unwrap()));
}

#[test]
fn resnet_files_are_recognised_and_bad_ones_name_the_tensor() {
    let mut tensors = valid_tensors(Variant::Monodepth);
    // Without metadata, encoder.conv1 makes it a ResNet file.
    let w = load(&safetensors_bytes(&tensors, None)).unwrap();
    assert_eq!(w.variant(), Variant::Monodepth);
    assert_eq!(w.parameter_count(), 58_452_008);
    drop(w);

    // A ResNet tensor of the wrong shape.
    let i = tensors
        .iter()
        .position(|t| t.0 == "encoder.group3.4.b.weight")
        .unwrap();
    let good_shape = std::mem::replace(&mut tensors[i].2, vec![256, 256, 1, 9]);
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    assert!(
        matches!(&err, WeightsError::WrongShape { name, expected, found, .. }
            if name == "encoder.group3.4.b.weight" && expected == &vec![256, 256, 3, 3] && found == &vec![256, 256, 1, 9]),
        "{err:?}"
    );
    tensors[i].2 = good_shape;

    // A PyD-Net layer among ResNet ones is named as foreign to the variant.
    tensors.push((
        "encoder.1.a.weight".into(),
        Dtype::F32,
        vec![16, 3, 3, 3],
        vec![0; 16 * 27 * 4],
    ));
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    assert!(
        matches!(&err, WeightsError::Unexpected { name, variant: Variant::Monodepth, .. }
            if name == "encoder.1.a.weight"),
        "{err:?}"
    );
    assert!(
        err.to_string()
            .contains("unexpected tensor encoder.1.a.weight: monodepth has no such parameter"),
        "{err}"
    );
    tensors.pop();

    // VOPyD-Net's VO layers on it make it VOMonodepth, whose conv1 reads 4
    // channels: the 3-channel conv1 is the tensor named.
    tensors.extend(
        valid_tensors(Variant::VopydNet)
            .into_iter()
            .filter(|t| t.0.starts_with("sparse.") || t.0.starts_with("skip.")),
    );
    let err = load(&safetensors_bytes(&tensors, None)).unwrap_err();
    assert!(
        matches!(&err, WeightsError::WrongShape { name, expected, .. }
            if name == "encoder.conv1.weight" && expected == &vec![64, 4, 7, 7]),
        "{err:?}"
    );

    // And ResNet names in a file that says it is PyD-Net.
    let meta = HashMap::from([("variant".to_string(), "pydnet".to_string())]);
    let err = load(&safetensors_bytes(&tensors, Some(meta))).unwrap_err();
    assert!(
        matches!(&err, WeightsError::Unexpected { variant: Variant::PydNet, name, .. }
            if name.starts_with("decoder.disp") || name.starts_with("decoder.iconv") || name.starts_with("decoder.upconv")),
        "{err:?}"
    );
}
