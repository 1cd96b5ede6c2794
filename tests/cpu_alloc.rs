//! The CPU engine's allocations per frame, counted by a global allocator
//! over every thread (rayon's workers included). Its own test binary, so
//! that no other test allocates beside it.
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use vopyd::cpu::CpuEngine;
use vopyd::engine::{DepthParams, Engine, InferRequest, Prediction};
use vopyd::model::{Shape, Variant};
use vopyd::prep::FrameView;
use vopyd::sample;

mod common;

struct Counting;

static BYTES: AtomicUsize = AtomicUsize::new(0);
static CALLS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        CALLS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        BYTES.fetch_add(size, Ordering::Relaxed);
        CALLS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// What a frame allocates once the engine has run a few: (bytes, calls),
/// the least of three frames. Each rayon worker grows its own scratch the
/// first time the largest task of a kind lands on it, and which worker gets
/// which task varies, so a few frames may still grow one.
fn steady_frame(
    engine: &mut CpuEngine,
    frame: &FrameView<'_>,
    request: &InferRequest<'_>,
) -> (usize, usize) {
    let mut out = Prediction::default();
    for _ in 0..8 {
        engine.infer(frame, request, &mut out).unwrap();
    }
    (0..3)
        .map(|_| {
            let (bytes, calls) = (BYTES.load(Ordering::Relaxed), CALLS.load(Ordering::Relaxed));
            engine.infer(frame, request, &mut out).unwrap();
            (
                BYTES.load(Ordering::Relaxed) - bytes,
                CALLS.load(Ordering::Relaxed) - calls,
            )
        })
        .min()
        .unwrap()
}

/// The activations (the plan's buffers, 2.9 to 15 MiB here) are allocated by
/// the first frame and reused by every later one, and so are the
/// convolutions' scratch, the resize's taps and the output. What a later
/// frame still allocates is small and bounded, measured at 64×128:
///
/// - without PP: under 2% of the activations, in a handful of calls (the
///   pass's bookkeeping, the bilinear taps, one plane computed beside its
///   input's buffer): PyD-Net and VOPyD-Net 0.2%, Monodepth 0.0%;
/// - with PP, the same twice: under 5% (0.4%, 0.5%, 0.0%).
///
/// The zero the GPU engine holds is not reached here.
#[test]
fn a_frame_after_the_first_reuses_its_activations() {
    let shape = Shape::new(64, 128).unwrap();
    // Emulated (qemu, cross/test-aarch64.sh), Monodepth-ResNet50's 58M
    // seeded weights cost minutes before its first frame; the two shipped
    // variants cover the same engine code there, and x86_64 runs all three.
    let variants: &[Variant] = if common::slowdown() > 1 {
        &[Variant::PydNet, Variant::VopydNet]
    } else {
        &[Variant::PydNet, Variant::VopydNet, Variant::Monodepth]
    };
    for &variant in variants {
        let sample = common::Sample::for_variant(shape, variant);
        let (frame, sparse) = (sample.frame(), &sample.sparse);
        let mut engine = CpuEngine::new(sample::seeded_weights(variant, shape), shape);
        let activations = engine.net().plan().buffers.iter().sum::<usize>() * 4;
        for pp in [false, true] {
            let request = InferRequest {
                sparse,
                post_process: pp,
                depth: DepthParams {
                    scale: 0.3,
                    max_depth_m: 80.0,
                },
            };
            let (bytes, calls) = steady_frame(&mut engine, &frame, &request);
            let share = bytes as f64 / activations as f64;
            let (most_share, most_calls) = if pp { (0.05, 32) } else { (0.02, 16) };
            eprintln!(
                "{variant} pp {pp}: {bytes} bytes ({:.1}%) in {calls} allocations",
                100.0 * share
            );
            assert!(
                share < most_share && calls <= most_calls,
                "{variant} pp {pp}: {bytes} bytes ({:.1}% of {activations}) in {calls} allocations",
                100.0 * share
            );
        }
    }
}
