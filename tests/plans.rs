//! Every engine's plan covers exactly the nodes of the network's graph: each
//! node is computed by one step (or folded into one fused step), none twice
//! and nothing that is not in the graph.

use vopyd::cpu::CpuNet;
use vopyd::model::graph::{CoverError, Graph, Input, NodeId, Op};
use vopyd::model::{Shape, Variant, Weights};

const VARIANTS: [Variant; 2] = [Variant::PydNet, Variant::VopydNet];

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
            // Only concatenations are free: every other step dispatches.
            for step in &plan.steps {
                let free = step.dispatches.is_empty();
                let concat = step.nodes.iter().all(|&n| g.node(n).op == Op::Concat);
                assert_eq!(free, concat, "{variant}: {:?}", step.nodes);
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
