//! The service's own cost per frame, apart from the network: receive,
//! validate, read the points and rasterise them, copy the frame in (as a GPU
//! engine's upload would), copy the map out into a loaned sample, publish.
//!
//! A server runs in a thread of this process around an engine that does no
//! inference; a client in the main thread sends 1242×375 RGB frames with
//! 2000 VO points and waits for each reply. Reported: the server's receive →
//! publish time from the reply header, and the client's full round trip.
//!
//! `cargo bench --bench service_overhead [-- FRAMES]`

use std::time::{Duration, Instant};
use vopyd::engine::{
    Engine, EngineBackend, EngineError, EngineInfo, InferRequest, Precision, Prediction,
};
use vopyd::ipc::{Client, FrameSpec, Limits, Status};
use vopyd::model::{Shape, Variant};
use vopyd::pipeline::FrameOptions;
use vopyd::prep::{FrameView, PixelFormat};
use vopyd::service::config::Output;
use vopyd::service::{Ports, Server, ServerSettings};

const WIDTH: u32 = 1242;
const HEIGHT: u32 = 375;
const POINTS: usize = 2000;

/// Stands in for the network: copies the frame into a staging buffer (a GPU
/// engine's one copy in) and leaves a constant map.
struct NoInference {
    shape: Shape,
    staging: Vec<u8>,
}

impl Engine for NoInference {
    fn info(&self) -> EngineInfo {
        EngineInfo {
            // It runs on the CPU; the device says it infers nothing.
            backend: EngineBackend::Cpu,
            device: "memcpy only".into(),
            precision: Precision::Fp32,
            variant: Variant::VopydNet,
            shape: self.shape,
            refine_edges: false,
        }
    }

    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError> {
        let row = frame.width() * frame.format().bytes_per_pixel();
        self.staging.resize(row * frame.height(), 0);
        for (y, dst) in self.staging.chunks_exact_mut(row).enumerate() {
            dst.copy_from_slice(&frame.data()[y * frame.stride()..][..row]);
        }
        let n = self.shape.pixels();
        out.disparity.resize(n, 0.05);
        out.depth.resize(n, request.depth.scale / 0.05);
        Ok(())
    }
}

fn summary(name: &str, mut ms: Vec<f64>) {
    ms.sort_by(f64::total_cmp);
    let q = |p| vopyd::stats::quantile(&ms, p);
    println!(
        "{name}: p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} frames)",
        q(0.5),
        q(0.9),
        q(0.99),
        ms[ms.len() - 1],
        ms.len()
    );
}

fn main() {
    let frames: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(500);
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let name = format!("vopyd-bench-{}", std::process::id());
    let shape = Shape::new(256, 512).unwrap();
    let settings = ServerSettings {
        name: name.clone(),
        limits: Limits {
            max_frame_bytes: 16 << 20,
            max_points: 65536,
        },
        queue: 2,
        output: Output::Depth,
        options: FrameOptions {
            baseline_m: 0.54,
            max_depth_m: 80.0,
            post_process: false,
        },
        stats_interval: Duration::from_millis(250),
        stats_file: std::env::temp_dir().join(format!("{name}.stats.json")),
    };
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let server_settings = settings.clone();
    std::thread::spawn(move || {
        let mut engine = NoInference {
            shape,
            staging: Vec::new(),
        };
        let ports = Ports::open(&server_settings, shape.pixels()).expect("services");
        ready_tx.send(()).unwrap();
        Server::new(&mut engine, server_settings)
            .run(&ports, &mut vopyd::notify::Notifier::from_env())
            .expect("server");
    });
    ready_rx.recv().unwrap();
    let mut client = Client::connect(&name).expect("client");

    let image: Vec<u8> = (0..WIDTH * HEIGHT * 3).map(|i| (i % 251) as u8).collect();
    let points: Vec<glam::Vec3> = (0..POINTS)
        .map(|i| {
            let z = 4.0 + (i % 50) as f32;
            glam::Vec3::new(
                ((i % 97) as f32 - 48.0) * z / 700.0,
                ((i % 31) as f32 - 15.0) * z / 700.0,
                z,
            )
        })
        .collect();
    let k = vopyd::sample::INTRINSICS;
    let spec = FrameSpec::packed(WIDTH, HEIGHT, PixelFormat::Rgb8, POINTS as u32, k);
    let mut server_ms = Vec::with_capacity(frames);
    let mut round_trip_ms = Vec::with_capacity(frames);
    let warmup = 20;
    for i in 0..frames + warmup {
        let mut frame = client.loan_frame(&spec).unwrap();
        frame.write_image(&image, WIDTH as usize * 3).unwrap();
        frame.write_points(&points).unwrap();
        let started = Instant::now();
        let seq = client.send(frame).unwrap();
        let reply = client
            .receive_for(seq, Duration::from_secs(5))
            .unwrap()
            .expect("a reply");
        let elapsed = started.elapsed();
        let h = *reply.header();
        assert_eq!(reply.status(), Ok(Status::Ok));
        assert_eq!(reply.data().len(), shape.pixels());
        drop(reply);
        if i >= warmup {
            server_ms.push((h.t_finished_ns - h.t_received_ns) as f64 / 1e6);
            round_trip_ms.push(elapsed.as_secs_f64() * 1e3);
        }
        // Let the server go back to sleep, as between camera frames.
        std::thread::sleep(Duration::from_millis(2));
    }
    println!(
        "service overhead, {WIDTH}x{HEIGHT} RGB + {POINTS} points in, {}x{} f32 map out, no inference:",
        shape.height(),
        shape.width()
    );
    summary(
        "  server receive -> map in shared memory (header)",
        server_ms,
    );
    summary(
        "  client send -> reply received (adds wake-ups)",
        round_trip_ms,
    );
    // The server's own receive -> published latency (after send and notify), from its stats.
    std::thread::sleep(Duration::from_millis(600));
    let stats = vopyd::service::StatsSnapshot::read(&settings.stats_file).expect("stats");
    let p50 = stats.latency_p50_ms;
    println!(
        "  server receive -> published (its stats, last {} frames): p50 {:.3} ms, p99 {:.3} ms",
        stats.frames_ok.min(1024),
        stats.latency_p50_ms,
        stats.latency_p99_ms
    );
    let _ = std::fs::remove_file(&settings.stats_file);
    println!(
        "  goal p50 < 0.3 ms: {}",
        if p50 < 0.3 { "met" } else { "NOT met" }
    );
    std::process::exit(0);
}
