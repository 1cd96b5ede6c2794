//! Structure of the exported graph; tests/onnx.rs checks its numbers in onnxruntime.

use super::proto::*;
use super::*;
use crate::model::spec::{self, LayerKind};
use crate::model::Variant;
use prost::Message;
use std::collections::{HashMap, HashSet};

fn model(variant: Variant, post_process: bool) -> ModelProto {
    let weights = Weights::glorot(variant, 7);
    let options = ExportOptions {
        post_process,
        ..ExportOptions::default()
    };
    export(&weights, Shape::new(64, 128).unwrap(), &options).unwrap()
}

fn cases() -> Vec<(Variant, bool)> {
    [Variant::PydNet, Variant::VopydNet]
        .into_iter()
        .flat_map(|v| [(v, false), (v, true)])
        .collect()
}

fn graph(m: &ModelProto) -> &GraphProto {
    m.graph.as_ref().unwrap()
}

fn ints(node: &NodeProto, name: &str) -> Vec<i64> {
    let a = node
        .attribute
        .iter()
        .find(|a| a.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{:?} has no attribute {name}", node.name));
    assert_eq!(a.r#type, Some(AttributeType::Ints as i32));
    a.ints.clone()
}

fn f32s(t: &TensorProto) -> Vec<f32> {
    assert_eq!(t.data_type, Some(DATA_TYPE_FLOAT));
    t.raw_data
        .as_ref()
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

#[test]
fn declares_opset_17_and_ir_8_and_rejects_other_opsets() {
    let m = model(Variant::VopydNet, false);
    assert_eq!(m.ir_version, Some(8));
    assert_eq!(
        m.opset_import,
        vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(17)
        }]
    );
    let weights = Weights::glorot(Variant::PydNet, 1);
    let shape = Shape::default();
    let with = |opset| ExportOptions {
        opset,
        ..ExportOptions::default()
    };
    let m13 = export(&weights, shape, &with(13)).unwrap();
    assert_eq!(m13.ir_version, Some(7));
    assert_eq!(m13.opset_import[0].version, Some(13));
    for bad in [12, 18] {
        let err = export(&weights, shape, &with(bad)).unwrap_err();
        assert!(matches!(err, OnnxError::UnsupportedOpset(o) if o == bad));
        assert!(err.to_string().contains("choose 13 to 17"), "{err}");
    }
}

#[test]
fn every_spec_tensor_is_one_initializer_holding_the_file_values() {
    for (variant, pp) in cases() {
        let weights = Weights::glorot(variant, 7);
        let m = export(
            &weights,
            Shape::new(64, 128).unwrap(),
            &ExportOptions {
                post_process: pp,
                ..ExportOptions::default()
            },
        )
        .unwrap();
        let g = graph(&m);
        let by_name: HashMap<&str, &TensorProto> = g
            .initializer
            .iter()
            .map(|t| (t.name.as_deref().unwrap(), t))
            .collect();
        assert_eq!(
            by_name.len(),
            g.initializer.len(),
            "initializer names repeat"
        );
        let specs = spec::tensor_specs(variant);
        let mut parameters = 0;
        for s in &specs {
            let t = by_name
                .get(s.name.as_str())
                .unwrap_or_else(|| panic!("{variant}: no initializer {}", s.name));
            let dims: Vec<usize> = t.dims.iter().map(|&d| d as usize).collect();
            if s.name.starts_with("sparse.") && s.name.ends_with(".bias") {
                // Added after the division, so shaped to broadcast over NCHW.
                assert_eq!(dims, vec![1, s.shape[0], 1, 1], "{}", s.name);
            } else {
                assert_eq!(dims, s.shape, "{}", s.name);
            }
            let values = f32s(t);
            assert_eq!(values, weights.tensor(&s.name).unwrap().data, "{}", s.name);
            parameters += values.len();
        }
        assert_eq!(parameters, spec::parameter_count(variant));
        // Everything else is a small constant of the graph's own, under its own prefixes.
        let spec_names: HashSet<&str> = specs.iter().map(|s| s.name.as_str()).collect();
        let extra: Vec<&TensorProto> = g
            .initializer
            .iter()
            .filter(|t| !spec_names.contains(t.name.as_deref().unwrap()))
            .collect();
        assert_eq!(
            g.initializer.len() - extra.len(),
            if variant == Variant::PydNet { 82 } else { 102 }
        );
        for t in extra {
            let name = t.name.as_deref().unwrap();
            assert!(
                ["const/", "upsample2x/", "pydnet.disparity/", "flip/", "pp/"]
                    .iter()
                    .any(|p| name.starts_with(p)),
                "unexpected initializer {name}"
            );
            assert!(
                t.raw_data.as_ref().unwrap().len() <= 8 * 128,
                "{name} is large"
            );
        }
    }
}

#[test]
fn nodes_are_in_topological_order_and_none_is_dead() {
    for (variant, pp) in cases() {
        let m = model(variant, pp);
        let g = graph(&m);
        let mut known: HashSet<&str> = g
            .initializer
            .iter()
            .map(|t| t.name.as_deref().unwrap())
            .collect();
        known.extend(g.input.iter().map(|v| v.name.as_deref().unwrap()));
        let inputs: Vec<&str> = g.input.iter().map(|v| v.name.as_deref().unwrap()).collect();
        let want_inputs = if variant.uses_points() {
            vec!["image", "sparse"]
        } else {
            vec!["image"]
        };
        assert_eq!(inputs, want_inputs);
        for node in &g.node {
            for input in &node.input {
                assert!(
                    input.is_empty() || known.contains(input.as_str()),
                    "{variant} pp={pp}: {:?} reads {input} before it is produced",
                    node.name
                );
            }
            assert_eq!(node.output.len(), 1);
            assert!(
                known.insert(&node.output[0]),
                "{} produced twice",
                node.output[0]
            );
            assert_eq!(node.domain, None, "standard operators only");
        }
        let outputs: Vec<&str> = g
            .output
            .iter()
            .map(|v| v.name.as_deref().unwrap())
            .collect();
        assert_eq!(outputs, vec!["disparity"]);
        assert_eq!(g.node.last().unwrap().output[0], "disparity");
        let consumed: HashSet<&str> = g
            .node
            .iter()
            .flat_map(|n| n.input.iter().map(String::as_str))
            .collect();
        for node in &g.node[..g.node.len() - 1] {
            assert!(
                consumed.contains(node.output[0].as_str()),
                "{} is never used",
                node.output[0]
            );
        }
        for t in &g.initializer {
            let name = t.name.as_deref().unwrap();
            assert!(consumed.contains(name), "initializer {name} is never used");
        }
    }
}

#[test]
fn operators_follow_the_spec_layer_by_layer() {
    for (variant, pp) in cases() {
        let m = model(variant, pp);
        let g = graph(&m);
        let count = |op: &str| {
            g.node
                .iter()
                .filter(|n| n.op_type.as_deref() == Some(op))
                .count()
        };
        let layers = spec::layers(variant);
        let dense = layers
            .iter()
            .filter(|l| matches!(l.kind, LayerKind::Conv { .. }))
            .count();
        let sparse = layers
            .iter()
            .filter(|l| matches!(l.kind, LayerKind::SparseConv { .. }))
            .count();
        // A sparse convolution is two Convs: the masked input and the mask's box count.
        assert_eq!(count("Conv"), dense + 2 * sparse, "{variant}");
        assert_eq!(count("ConvTranspose"), 5);
        // Encoder 2 × 6, decoder 3 × 6, upsampled estimators 5.
        assert_eq!(count("LeakyRelu"), 35);
        assert_eq!(count("Sigmoid"), 1);
        let vo = variant.uses_points();
        assert_eq!(count("Resize"), if vo { 2 } else { 1 });
        // Sparse 0–3, skip reduce, conv and sum.
        assert_eq!(count("Relu"), if vo { 7 } else { 0 });
        // Flip of image (and sparse) in, of the mirrored disparity out, plus the two halves.
        assert_eq!(
            count("Gather"),
            if pp {
                if vo {
                    5
                } else {
                    4
                }
            } else {
                0
            }
        );
        for layer in &layers {
            let node = g
                .node
                .iter()
                .find(|n| n.name.as_deref() == Some(layer.prefix.as_str()))
                .unwrap_or_else(|| panic!("no node {}", layer.prefix));
            assert_eq!(node.input[1], format!("{}.weight", layer.prefix));
            match layer.kind {
                LayerKind::Conv { kernel, stride } => {
                    let (k, s, p) = (kernel as i64, stride as i64, (kernel / 2) as i64);
                    assert_eq!(node.op_type.as_deref(), Some("Conv"));
                    assert_eq!(ints(node, "kernel_shape"), vec![k, k], "{}", layer.prefix);
                    assert_eq!(ints(node, "strides"), vec![s, s], "{}", layer.prefix);
                    assert_eq!(ints(node, "pads"), vec![p; 4], "{}", layer.prefix);
                    assert_eq!(node.input[2], format!("{}.bias", layer.prefix));
                }
                LayerKind::SparseConv { kernel } => {
                    let k = kernel as i64;
                    assert_eq!(ints(node, "kernel_shape"), vec![k, k]);
                    assert_eq!(ints(node, "pads"), vec![k / 2; 4]);
                    assert_eq!(node.input.len(), 2, "the bias comes after the division");
                }
                LayerKind::ConvTranspose2x2 => {
                    assert_eq!(node.op_type.as_deref(), Some("ConvTranspose"));
                    assert_eq!(ints(node, "strides"), vec![2, 2]);
                }
            }
        }
    }
}

#[test]
fn flip_blend_weights_by_hand_and_against_flip_average() {
    let w = 512;
    let (direct, mirrored) = flip_blend_weights(w);
    // Column 0: lm = 1, rm = 0: all from the mirrored pass.
    assert_eq!((direct[0], mirrored[0]), (0.0, 1.0));
    assert_eq!((direct[511], mirrored[511]), (1.0, 0.0));
    // Middle: lm = rm = 0, the mean of the two.
    assert_eq!((direct[256], mirrored[256]), (0.5, 0.5));
    // Column 26: lm = 1 − 20·(26/511 − 0.05) = 0.982387, rm = 0, shared (1 − lm)/2 = 0.008806.
    assert!((direct[26] - 0.008_806).abs() < 1e-5, "{}", direct[26]);
    assert!((mirrored[26] - 0.991_194).abs() < 1e-5, "{}", mirrored[26]);
    let h = 3;
    let d0: Vec<f32> = (0..h * w).map(|i| (i as f32 * 0.37).sin()).collect();
    let d1: Vec<f32> = (0..h * w).map(|i| (i as f32 * 0.11).cos()).collect();
    let want = crate::post::flip_average(&d0, &d1, w);
    for (i, &want) in want.iter().enumerate() {
        let (r, j) = (i / w, i % w);
        let got = direct[j] * d0[i] + mirrored[j] * d1[r * w + w - 1 - j];
        assert!((got - want).abs() < 1e-6, "{i}: {got} vs {want}");
    }
}

#[test]
fn inputs_and_outputs_carry_the_network_shape() {
    let dims = |v: &ValueInfoProto| -> Vec<DimensionValue> {
        let t = v.r#type.as_ref().unwrap().tensor_type.as_ref().unwrap();
        assert_eq!(t.elem_type, Some(DATA_TYPE_FLOAT));
        t.shape
            .as_ref()
            .unwrap()
            .dim
            .iter()
            .map(|d| d.value.clone().unwrap())
            .collect()
    };
    let fixed = |v: &[i64]| {
        v.iter()
            .map(|&d| DimensionValue::DimValue(d))
            .collect::<Vec<_>>()
    };
    let m = model(Variant::VopydNet, true);
    let g = graph(&m);
    assert_eq!(dims(&g.input[0]), fixed(&[1, 3, 64, 128]));
    assert_eq!(dims(&g.input[1]), fixed(&[1, 1, 32, 64]));
    assert_eq!(dims(&g.output[0]), fixed(&[1, 1, 64, 128]));
    let weights = Weights::glorot(Variant::PydNet, 2);
    let options = ExportOptions {
        dynamic_batch: true,
        ..ExportOptions::default()
    };
    let m = export(&weights, Shape::default(), &options).unwrap();
    let input = dims(&graph(&m).input[0]);
    assert_eq!(input[0], DimensionValue::DimParam("N".into()));
    assert_eq!(input[1..], fixed(&[3, 256, 512])[..]);
    let meta: HashMap<_, _> = m
        .metadata_props
        .iter()
        .map(|e| (e.key.clone().unwrap(), e.value.clone().unwrap()))
        .collect();
    assert_eq!(meta["variant"], "pydnet");
    assert_eq!(meta["size"], "256x512");
    assert_eq!(meta["baseline_m"], "0.54");
}

#[test]
fn wire_format_uses_the_onnx_field_numbers() {
    // Hand-encoded: dims (1, varint) 2 and 3 unpacked, data_type (2) 1,
    // name (8, length-delimited) "w", raw_data (9) 4 bytes.
    let t = TensorProto {
        dims: vec![2, 3],
        data_type: Some(DATA_TYPE_FLOAT),
        name: Some("w".into()),
        raw_data: Some(vec![0, 0, 128, 63]),
    };
    let want = [
        0x08, 2, 0x08, 3, 0x10, 1, 0x42, 1, b'w', 0x4a, 4, 0, 0, 128, 63,
    ];
    assert_eq!(t.encode_to_vec(), want);
    // An INT attribute of value 0 is still written (proto2 optional): name (1), i (3), type (20).
    let a = AttributeProto {
        name: Some("axis".into()),
        i: Some(0),
        r#type: Some(AttributeType::Int as i32),
        ..AttributeProto::default()
    };
    // prost writes in tag order: name, i, type.
    let mut want = vec![0x0a, 4];
    want.extend_from_slice(b"axis");
    want.extend_from_slice(&[0x18, 0, 0xa0, 0x01, 2]);
    assert_eq!(a.encode_to_vec(), want);
    let m = model(Variant::VopydNet, true);
    assert_eq!(ModelProto::decode(encode(&m).as_slice()).unwrap(), m);
}

#[test]
fn unwritable_output_names_the_path() {
    let m = model(Variant::PydNet, false);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no/such/dir/model.onnx");
    let err = write(&m, &path).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains(&path.display().to_string()) && text.contains("writable"),
        "{text}"
    );
    let ok = dir.path().join("model.onnx");
    write(&m, &ok).unwrap();
    assert_eq!(std::fs::read(&ok).unwrap(), encode(&m));
}
