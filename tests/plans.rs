//! Every engine's plan covers exactly the nodes of the network's graph: each
//! node is computed by one step (or folded into one fused step), none twice
//! and nothing that is not in the graph.

use vopyd::cpu::CpuNet;
use vopyd::model::graph::{CoverError, Graph, Input, NodeId, Op};
use vopyd::model::{Shape, Variant, Weights};

const VARIANTS: [Variant; 4] = Variant::ALL;

fn shape() -> Shape {
    Shape::new(64, 128).unwrap()
}

#[test]
fn the_cover_check_finds_missing_repeated_and_foreign_nodes() {
    let g = Graph::new(Variant::PydNet, shape());
    let all: Vec<NodeId> = g.iter().map(|(id, _)| id).collect();
    assert_eq!(g.check_cover(all.iter().copied()), Ok(()));
    let last = &g.nodes().last().unwrap().name;
    assert_eq!(
        g.check_cover(all[..all.len() - 1].iter().copied()),
        Err(CoverError::Missing { name: last.clone() })
    );
    let twice = all.iter().copied().chain([all[3]]);
    assert_eq!(
        g.check_cover(twice),
        Err(CoverError::Twice {
            name: g.nodes()[3].name.clone()
        })
    );
    let other = Graph::new(Variant::VopydNet, shape());
    let foreign = other.iter().map(|(id, _)| id);
    assert!(matches!(
        g.check_cover(foreign),
        Err(CoverError::Foreign { .. })
    ));
}

#[test]
fn cpu_plan_covers_the_graph() {
    for variant in VARIANTS {
        let net = CpuNet::new(Weights::glorot(variant, 1), shape());
        let covered = net.plan().steps.iter().flat_map(|s| s.nodes());
        assert_eq!(net.graph().check_cover(covered), Ok(()), "{variant}");
    }
}

#[test]
fn onnx_export_covers_the_graph() {
    for variant in VARIANTS {
        let weights = Weights::glorot(variant, 1);
        let g = Graph::new(variant, shape());
        let lowering = vopyd::onnx::lowering(&weights, shape());
        // Every node but the graph inputs becomes at least one ONNX node ...
        for &(id, onnx_nodes) in &lowering {
            let is_input = matches!(g.node(id).op, Op::Input(_));
            assert_eq!(
                onnx_nodes == 0,
                is_input,
                "{variant}: {} became {onnx_nodes} ONNX nodes",
                g.node(id).name
            );
        }
        assert!(g.input(Input::Image).is_some());
        assert_eq!(
            g.check_cover(lowering.iter().map(|&(id, _)| id)),
            Ok(()),
            "{variant}"
        );
        // ... and every ONNX node of the export comes from one graph node.
        let model = vopyd::onnx::export(&weights, shape(), &Default::default()).unwrap();
        let total: usize = lowering.iter().map(|&(_, n)| n).sum();
        assert_eq!(model.graph.unwrap().node.len(), total, "{variant}");
    }
}

#[test]
fn gpu_plan_covers_the_graph() {
    for variant in VARIANTS {
        let weights = Weights::glorot(variant, 1);
        let g = Graph::new(variant, shape());
        for storage_bytes in [2, 4] {
            let plan = vopyd::gpu::plan::build(&weights, shape(), true, storage_bytes).unwrap();
            let covered = plan.steps.iter().flat_map(|s| s.nodes.iter().copied());
            assert_eq!(g.check_cover(covered), Ok(()), "{variant}");
            // The steps' dispatches are in order, disjoint, and all but
            // post-processing (not a graph node) belong to a step.
            let mut next = 0;
            for step in &plan.steps {
                assert_eq!(step.dispatches.start, next, "{variant}");
                next = step.dispatches.end;
            }
            let rest: Vec<&str> = plan.dispatches[next..]
                .iter()
                .map(|d| d.name.as_str())
                .collect();
            assert_eq!(rest, ["post", "post.pp"], "{variant}");
            // Only concatenations are free: every other step dispatches. A
            // concatenation dispatches only copies of inputs that a sparse
            // kernel wrote into a tensor of their own (VOMonodepth's DD).
            for step in &plan.steps {
                let concat = step.nodes.iter().all(|&n| g.node(n).op == Op::Concat);
                if concat {
                    let names: Vec<&str> = plan.dispatches[step.dispatches.clone()]
                        .iter()
                        .map(|d| d.name.as_str())
                        .collect();
                    let want: &[&str] = if variant == Variant::VoMonodepth
                        && g.node(step.nodes[0]).name == "encoder.input"
                    {
                        &["sparse.4/copy"]
                    } else {
                        &[]
                    };
                    assert_eq!(names, want, "{variant}: {:?}", step.nodes);
                } else {
                    assert!(!step.dispatches.is_empty(), "{variant}: {:?}", step.nodes);
                }
            }
        }
    }
}

#[test]
fn the_architecture_page_shows_the_graph_the_code_builds() {
    let page =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/architecture.md"))
            .unwrap();
    let (_, rest) = page
        .split_once("<!-- graph vopydnet 256x512 -->\n```\n")
        .expect("the marker");
    let (listing, _) = rest
        .split_once("```\n<!-- end graph -->")
        .expect("the end marker");
    let code = Graph::new(Variant::VopydNet, Shape::default()).to_text();
    let trimmed: String = code
        .lines()
        .map(|l| l.trim_end().to_string() + "\n")
        .collect();
    assert_eq!(
        listing, trimmed,
        "docs/architecture.md: rerun vopyd info --graph --size 256x512"
    );
}

#[test]
fn weights_beyond_one_binding_are_split_into_windows_no_layer_straddles() {
    use vopyd::gpu::kernels::KernelSpec;
    use vopyd::gpu::plan::WEIGHT_WINDOW_BYTES;
    // Monodepth-ResNet50 in fp32 is 234 MB of weights, more than a 128 MiB window.
    let weights = Weights::glorot(Variant::Monodepth, 1);
    let plan = vopyd::gpu::plan::build(&weights, shape(), true, 4).unwrap();
    let window = WEIGHT_WINDOW_BYTES / 4;
    assert!(plan.weights.len() > window, "{}", plan.weights.len());
    let windows: std::collections::BTreeSet<u32> =
        plan.dispatches.iter().map(|d| d.window.wts).collect();
    let last = plan.weights.len().div_ceil(window) as u32 - 1;
    assert_eq!(
        windows,
        (0..=last).collect(),
        "every window is used, none beyond the buffer"
    );
    let mut convs = 0;
    for d in &plan.dispatches {
        if let KernelSpec::Conv2d(s) = d.spec {
            // The layer's weights and bias sit inside the dispatch's window,
            // and are the layer's: the first weight is where the file has it.
            let taps = (s.cout * s.cin * s.k * s.k) as usize;
            assert!(s.w_off as usize + taps <= window, "{}", d.name);
            assert!(s.b_off as usize + s.cout as usize <= window, "{}", d.name);
            let at = d.window.wts as usize * window + s.w_off as usize;
            let layer = weights.layer(&d.name);
            assert_eq!(plan.weights[at..at + taps], *layer.weight, "{}", d.name);
            convs += 1;
        }
    }
    assert!(convs > 50, "{convs} direct convolutions checked");
}
