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

thread_local! {
    /// This thread's allocations alone: for single-threaded code, which the
    /// test harness's own thread (it reports other tests as they end) must
    /// not disturb.
    static THREAD_CALLS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn count_thread_call() {
    let _ = THREAD_CALLS.try_with(|c| c.set(c.get() + 1));
}

fn thread_calls() -> usize {
    THREAD_CALLS.with(|c| c.get())
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        CALLS.fetch_add(1, Ordering::Relaxed);
        count_thread_call();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        BYTES.fetch_add(size, Ordering::Relaxed);
        CALLS.fetch_add(1, Ordering::Relaxed);
        count_thread_call();
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// The counters are global: the tests here run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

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
    let _serial = serial();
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

/// The reply's map (`post::finish_map`, what the CPU engine and the GPU
/// engine's fallback run after the network) allocates nothing, whatever
/// the grid and marking: the service calls it for every frame. It runs on
/// one thread, so this thread's allocations are counted.
#[test]
fn the_reply_map_pass_allocates_nothing() {
    use vopyd::engine::{MapKind, MapRequest};
    let _serial = serial();
    let net = (64, 128);
    let disparity: Vec<f32> = (0..net.0 * net.1).map(|i| (i % 50) as f32 * 1e-3).collect();
    let mut prediction = Prediction {
        depth: disparity.iter().map(|d| 0.3 / d).collect(),
        disparity,
    };
    let depth = DepthParams {
        scale: 0.3,
        max_depth_m: 80.0,
    };
    let mut dst = vec![0.0f32; 375 * 1242];
    for grid in [(64, 128), (375, 1242), (33, 77)] {
        for kind in [MapKind::Depth, MapKind::Disparity] {
            for rep118 in [false, true] {
                let map = MapRequest { kind, rep118, grid };
                let out = &mut dst[..map.len()];
                out.fill(0.0);
                let calls = thread_calls();
                vopyd::post::finish_map(&mut prediction, net, &map, &depth, out);
                assert_eq!(thread_calls() - calls, 0, "{map:?}");
                // Something was written: the zeros are not a map.
                assert!(out.iter().any(|v| *v != 0.0), "{map:?}");
            }
        }
    }
}
