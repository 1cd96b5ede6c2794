//! `vopyd serve` end to end: real server processes, clients in this process,
//! in `vopyd send` and in the Python example, and the C header.
//!
//! Every test uses its own service name, so tests run in parallel and beside
//! a server a developer may have running.

mod common;
#[path = "common/server.rs"]
mod server;

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vopyd::ipc::header::{monotonic_ns, DepthHeader, FrameHeader, POINTS_WORLD};
use vopyd::ipc::{Client, FrameSpec, Status};
use vopyd::prep::{Intrinsics, PixelFormat};
use vopyd::service::StatsSnapshot;

use common::{stderr, vopyd};
use server::{assert_same, connect, reply, reply_timeout, unique, Fixture, Server};
use server::{frame_rgb, points, H, K, K_TEXT, W};

fn write_png(path: &Path, rgb: &[u8]) {
    image::RgbImage::from_raw(W, H, rgb.to_vec())
        .unwrap()
        .save(path)
        .unwrap();
}

fn write_points(path: &Path, points: &[glam::Vec3]) {
    // `{}` prints the shortest text that reads back to the same f32.
    let text: String = points
        .iter()
        .map(|p| format!("{} {} {}\n", p.x, p.y, p.z))
        .collect();
    std::fs::write(path, text).unwrap();
}

/// `vopyd infer` on the same inputs; returns the map it writes.
fn infer(
    f: &Fixture,
    tag: &str,
    rgb: &[u8],
    pts: &[glam::Vec3],
    extra: &[&str],
    disparity: bool,
) -> Vec<f32> {
    let png = f.path(&format!("{tag}.png"));
    let txt = f.path(&format!("{tag}.txt"));
    let npy = f.path(&format!("{tag}.npy"));
    write_png(&png, rgb);
    write_points(&txt, pts);
    let weights = f.s("w.safetensors");
    let out_flag = if disparity {
        "--out-disparity"
    } else {
        "--out-depth"
    };
    let mut args = vec![
        "infer",
        "--weights",
        &weights,
        "--image",
        png.to_str().unwrap(),
        "--points",
        txt.to_str().unwrap(),
        "--intrinsics",
        K_TEXT,
        "--size",
        "64x128",
        out_flag,
        npy.to_str().unwrap(),
    ];
    // The CPU backend unless the test picks one.
    if !extra.contains(&"--backend") {
        args.extend(["--backend", "cpu"]);
    }
    args.extend_from_slice(extra);
    let out = vopyd(&args);
    assert!(out.status.success(), "infer failed: {}", stderr(&out));
    let (shape, map) = vopyd::npy::read_f32(&npy).unwrap();
    assert_eq!(shape, vec![64, 128]);
    map
}

/// Sends a frame of `rgb` (packed RGB) as `format` with `stride` padding; returns its seq.
fn send_frame(
    client: &mut Client,
    rgb: &[u8],
    pts: &[glam::Vec3],
    format: PixelFormat,
    pad: u32,
) -> u64 {
    let bpp = format.bytes_per_pixel() as u32;
    let spec = FrameSpec {
        width: W,
        height: H,
        stride: W * bpp + pad,
        format,
        num_points: pts.len() as u32,
        intrinsics: K,
    };
    let mut frame = client.loan_frame(&spec).unwrap();
    let stride = spec.stride as usize;
    let image = frame.image_mut();
    for y in 0..H as usize {
        for x in 0..W as usize {
            let p = &rgb[(y * W as usize + x) * 3..][..3];
            let dst = &mut image[y * stride + x * bpp as usize..][..bpp as usize];
            match format {
                PixelFormat::Rgb8 => dst.copy_from_slice(p),
                PixelFormat::Bgr8 => dst.copy_from_slice(&[p[2], p[1], p[0]]),
                PixelFormat::Rgba8 => dst.copy_from_slice(&[p[0], p[1], p[2], 7]),
                PixelFormat::Bgra8 => dst.copy_from_slice(&[p[2], p[1], p[0], 7]),
                PixelFormat::Gray8 => dst[0] = p[0],
            }
        }
    }
    frame.write_points(pts).unwrap();
    client.send(frame).unwrap()
}

#[test]
fn headers_match_the_c_header() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("offsets.c");
    let fields_f = [
        "version",
        "pixel_format",
        "seq",
        "stamp_ns",
        "width",
        "height",
        "stride",
        "num_points",
        "fx",
        "fy",
        "cx",
        "cy",
        "points_frame",
        "reserved",
        "t_cw",
    ];
    let fields_d = [
        "version",
        "status",
        "seq",
        "stamp_ns",
        "width",
        "height",
        "kind",
        "depth_scale",
        "points_used",
        "points_rejected",
        "t_received_ns",
        "t_started_ns",
        "t_finished_ns",
    ];
    let mut c = String::from("#include <stdio.h>\n#include \"vopyd_ipc.h\"\nint main(void) {\n");
    c += "printf(\"%zu %zu\\n\", sizeof(vopyd_frame_header), sizeof(vopyd_depth_header));\n";
    for f in fields_f {
        c += &format!("printf(\"%zu\\n\", offsetof(vopyd_frame_header, {f}));\n");
    }
    for f in fields_d {
        c += &format!("printf(\"%zu\\n\", offsetof(vopyd_depth_header, {f}));\n");
    }
    c += "return 0; }\n";
    std::fs::write(&src, c).unwrap();
    let exe = dir.path().join("offsets");
    let include = Path::new(env!("CARGO_MANIFEST_DIR")).join("include");
    let cc = match Command::new("gcc")
        .args(["-std=c11", "-Wall", "-Werror", "-I"])
        .arg(&include)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            // CI installs gcc (.ci/setup); there a missing compiler is a failure, not a skip.
            assert!(
                std::env::var_os("CI").is_none(),
                "gcc is not installed ({e}): run bash .ci/setup"
            );
            eprintln!("SKIPPED headers_match_the_c_header: gcc is not installed ({e})");
            return;
        }
    };
    assert!(
        cc.status.success(),
        "the C header does not compile: {}",
        stderr(&cc)
    );
    // C++ sees the same header (static_assert / alignof branch).
    if let Ok(cxx) = Command::new("g++")
        .args(["-std=c++11", "-x", "c++", "-fsyntax-only", "-I"])
        .arg(&include)
        .arg(&src)
        .output()
    {
        assert!(
            cxx.status.success(),
            "the header does not compile as C++: {}",
            stderr(&cxx)
        );
    }
    let out = Command::new(&exe).output().unwrap();
    let values: Vec<usize> = String::from_utf8(out.stdout)
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    use std::mem::{offset_of, size_of};
    let rust_f = [
        offset_of!(FrameHeader, version),
        offset_of!(FrameHeader, pixel_format),
        offset_of!(FrameHeader, seq),
        offset_of!(FrameHeader, stamp_ns),
        offset_of!(FrameHeader, width),
        offset_of!(FrameHeader, height),
        offset_of!(FrameHeader, stride),
        offset_of!(FrameHeader, num_points),
        offset_of!(FrameHeader, fx),
        offset_of!(FrameHeader, fy),
        offset_of!(FrameHeader, cx),
        offset_of!(FrameHeader, cy),
        offset_of!(FrameHeader, points_frame),
        offset_of!(FrameHeader, reserved),
        offset_of!(FrameHeader, t_cw),
    ];
    let rust_d = [
        offset_of!(DepthHeader, version),
        offset_of!(DepthHeader, status),
        offset_of!(DepthHeader, seq),
        offset_of!(DepthHeader, stamp_ns),
        offset_of!(DepthHeader, width),
        offset_of!(DepthHeader, height),
        offset_of!(DepthHeader, kind),
        offset_of!(DepthHeader, depth_scale),
        offset_of!(DepthHeader, points_used),
        offset_of!(DepthHeader, points_rejected),
        offset_of!(DepthHeader, t_received_ns),
        offset_of!(DepthHeader, t_started_ns),
        offset_of!(DepthHeader, t_finished_ns),
    ];
    let mut expected = vec![size_of::<FrameHeader>(), size_of::<DepthHeader>()];
    expected.extend(rust_f);
    expected.extend(rust_d);
    assert_eq!(values, expected, "C and Rust layouts differ");
    assert_eq!(expected[..2], [128, 72]);
}

#[test]
fn config_errors_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("[service]\nnmae = \"x\"\n", "nmae"),
        ("[engine]\nbackend = \"tpu\"\n", "backend"),
        ("[model]\nheight = 100\n", "model.height"),
        ("[service]\nqueue = 0\n", "service.queue"),
        // Above the 2^20 bound that keeps payload sizes far from wrapping.
        ("[service]\nmax_points = 1048577\n", "service.max_points"),
        // A multiple of 64, but above the 4096 a side that sizes fit in.
        ("[model]\nheight = 8192\n", "model.height"),
        ("[service]\noutput = \"normals\"\n", "output"),
        ("[modle]\nheight = 64\n", "modle"),
        ("[model]\nmax_depth_m = \"far\"\n", "max_depth_m"),
        ("[engine]\nprecision = \"fp16\"\nbackend = \"cpu\"\n[model]\nheight = 64\nwidth = 128\n", "engine.precision"),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("c{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let out = vopyd(&["serve", "--config", path.to_str().unwrap()]);
        assert!(!out.status.success(), "{text:?} was accepted");
        assert!(
            stderr(&out).contains(key),
            "the error for {text:?} does not name {key}: {}",
            stderr(&out)
        );
    }
    let out = vopyd(&["serve", "--backend", "tpu"]);
    assert!(
        !out.status.success() && stderr(&out).contains("backend"),
        "{}",
        stderr(&out)
    );
}

/// `vopyd serve` with `config`, the service `name` and fast stats into `stats`, then `extra`.
fn serve_args(config: &str, name: &str, stats: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec![
        "serve",
        "--config",
        config,
        "--name",
        name,
        "--stats-interval",
        "0.2",
    ];
    args.extend(["--stats-file", stats.to_str().unwrap()]);
    args.extend_from_slice(extra);
    args.iter().map(|s| s.to_string()).collect()
}

#[test]
fn rust_client_maps_equal_infer() {
    let f = Fixture::new();
    let name = unique("equal");
    // The config file gives the settings; --name overrides the file's service.name.
    let config = f.path("serve.toml");
    std::fs::write(
        &config,
        format!(
            "[model]\nweights = {:?}\nheight = 64\nwidth = 128\nmax_depth_m = 80.0\n\
             [engine]\nbackend = \"cpu\"\nprecision = \"auto\"\ndevice = 0\npost_processing = false\n\
             [service]\nname = \"overridden-by-the-flag\"\noutput = \"depth\"\nmax_frame_bytes = 16777216\nmax_points = 65536\nqueue = 2\n",
            f.s("w.safetensors")
        ),
    )
    .unwrap();
    let stats = f.path("equal.stats.json");
    let args = serve_args(config.to_str().unwrap(), &name, &stats, &[]);
    let server = Server::spawn_args(&name, &args, stats, f.path("equal.log"));
    let mut client = connect(&name);

    let rgb = frame_rgb(0);
    let pts = points(300);
    let want = infer(&f, "a", &rgb, &pts, &[], false);

    let before = monotonic_ns();
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    let (h, map) = reply(&client, seq);
    assert_eq!(Status::from_code(h.status), Some(Status::Ok), "{h:?}");
    assert_eq!((h.seq, h.width, h.height, h.kind), (seq, 128, 64, 0));
    assert!(
        before <= h.t_received_ns
            && h.t_received_ns <= h.t_started_ns
            && h.t_started_ns <= h.t_finished_ns
    );
    assert_eq!(h.points_used + h.points_rejected, 300);
    assert!(
        h.points_rejected >= 1,
        "the point behind the camera is rejected"
    );
    let scale = 0.54 * K.fx / W as f32;
    assert!((h.depth_scale - scale).abs() < 1e-6, "{h:?}");
    assert_same("RGB frame", &map, &want);

    // The same pixels as BGR with padded rows, and as RGBA, give the same map.
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Bgr8, 13);
    assert_same("padded BGR frame", &reply(&client, seq).1, &want);
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgba8, 0);
    assert_same("RGBA frame", &reply(&client, seq).1, &want);

    // World points with a pose.
    let t_cw = glam::Mat4::from_translation(glam::Vec3::new(0.3, -0.2, 1.5));
    let world: Vec<glam::Vec3> = pts
        .iter()
        .map(|p| t_cw.inverse().transform_point3(*p))
        .collect();
    let pose_text: String = (0..4)
        .map(|r| {
            let row = t_cw.row(r);
            format!("{} {} {} {}\n", row.x, row.y, row.z, row.w)
        })
        .collect();
    std::fs::write(f.path("b.pose"), pose_text).unwrap();
    let want_world = infer(&f, "b", &rgb, &world, &["--pose", &f.s("b.pose")], false);
    let spec = FrameSpec::packed(W, H, PixelFormat::Rgb8, world.len() as u32, K);
    let mut frame = client.loan_frame(&spec).unwrap();
    frame.write_image(&rgb, W as usize * 3).unwrap();
    frame.write_points(&world).unwrap();
    frame.set_world_pose(&t_cw);
    assert_eq!(frame.header().points_frame, POINTS_WORLD);
    let seq = client.send(frame).unwrap();
    assert_same("world points", &reply(&client, seq).1, &want_world);

    // A frame without points.
    let want_none = infer(&f, "c", &rgb, &[], &[], false);
    let seq = send_frame(&mut client, &rgb, &[], PixelFormat::Rgb8, 0);
    assert_same("no points", &reply(&client, seq).1, &want_none);

    let s = server.wait_stats("5 frames", |s| s.frames_ok == 5);
    assert_eq!((s.frames_rejected, s.frames_dropped), (0, 0));
    assert!(s.latency_p50_ms > 0.0 && s.latency_p99_ms >= s.latency_p50_ms);
}

#[test]
fn disparity_output_and_send_command() {
    let f = Fixture::new();
    let name = unique("disp");
    let _server = Server::spawn(&f, &name, &["--output", "disparity"]);
    let rgb = frame_rgb(1);
    let pts = points(120);
    let want = infer(&f, "d", &rgb, &pts, &[], true);
    let frames = f.path("frames");
    std::fs::create_dir(&frames).unwrap();
    write_png(&frames.join("000.png"), &rgb);
    write_points(&frames.join("000.txt"), &pts);
    write_png(&frames.join("001.png"), &frame_rgb(2));
    // Its reply timeout stretches with the tests' (under qemu a frame takes seconds).
    let timeout_ms = reply_timeout().as_millis().to_string();
    let out = vopyd(&[
        "send",
        "--frames",
        frames.to_str().unwrap(),
        "--name",
        &name,
        "--intrinsics",
        K_TEXT,
        "--timeout-ms",
        &timeout_ms,
        "--out",
        &f.s("out"),
    ]);
    assert!(out.status.success(), "send failed: {}", stderr(&out));
    let (shape, got) = vopyd::npy::read_f32(&f.path("out/000.disparity.npy")).unwrap();
    assert_eq!(shape, vec![64, 128]);
    assert_same("disparity via vopyd send", &got, &want);
    assert!(f.path("out/001.disparity.npy").exists());
}

#[test]
fn every_malformed_field_gets_its_own_status() {
    let f = Fixture::new();
    let name = unique("bad");
    let mut server = Server::spawn(
        &f,
        &name,
        &["--max-points", "100", "--max-frame-bytes", "1000000"],
    );
    let mut client = connect(&name);
    let good = FrameSpec::packed(W, H, PixelFormat::Rgb8, 10, K).header();
    let full = good.payload_bytes().unwrap() as usize;
    type Case = (&'static str, Status, fn(&mut FrameHeader), usize);
    let cases: Vec<Case> = vec![
        ("version 2", Status::BadVersion, |h| h.version = 2, full),
        ("version 0", Status::BadVersion, |h| h.version = 0, full),
        (
            "pixel format 0",
            Status::BadPixelFormat,
            |h| h.pixel_format = 0,
            full,
        ),
        (
            "pixel format 6",
            Status::BadPixelFormat,
            |h| h.pixel_format = 6,
            full,
        ),
        ("zero width", Status::EmptyFrame, |h| h.width = 0, full),
        ("zero height", Status::EmptyFrame, |h| h.height = 0, full),
        (
            "huge size",
            Status::FrameTooLarge,
            |h| (h.width, h.height, h.stride) = (60000, 60000, 180000),
            full,
        ),
        (
            "huge stride",
            Status::FrameTooLarge,
            |h| h.stride = u32::MAX,
            full,
        ),
        (
            "stride below width·3",
            Status::StrideTooSmall,
            |h| h.stride = W * 3 - 1,
            full,
        ),
        (
            "stride below width·4 for RGBA",
            Status::StrideTooSmall,
            |h| h.pixel_format = 3,
            full,
        ),
        (
            "image cut short",
            Status::PayloadTooShort,
            |_| {},
            (W * H * 3) as usize - 1,
        ),
        (
            "points cut short",
            Status::PayloadTooShort,
            |_| {},
            full - 1,
        ),
        ("empty payload", Status::PayloadTooShort, |_| {}, 0),
        (
            "too many points",
            Status::TooManyPoints,
            |h| h.num_points = 101,
            full,
        ),
        ("NaN fx", Status::BadFocalLength, |h| h.fx = f32::NAN, full),
        ("zero fx", Status::BadFocalLength, |h| h.fx = 0.0, full),
        ("negative fy", Status::BadFocalLength, |h| h.fy = -1.0, full),
        (
            "infinite fy",
            Status::BadFocalLength,
            |h| h.fy = f32::INFINITY,
            full,
        ),
        (
            "NaN cx",
            Status::BadPrincipalPoint,
            |h| h.cx = f32::NAN,
            full,
        ),
        (
            "points frame 2",
            Status::BadPointsFrame,
            |h| h.points_frame = 2,
            full,
        ),
        (
            "NaN in the pose",
            Status::BadPose,
            |h| {
                h.points_frame = POINTS_WORLD;
                h.t_cw[3] = f32::NAN
            },
            full,
        ),
    ];
    for (i, (what, status, mutate, bytes)) in cases.iter().enumerate() {
        let mut header = good;
        header.seq = 1000 + i as u64;
        mutate(&mut header);
        let frame = client.loan_raw(header, *bytes).unwrap();
        let seq = client.send(frame).unwrap();
        let (h, map) = reply(&client, seq);
        assert_eq!(
            Status::from_code(h.status),
            Some(*status),
            "{what}: got status {} instead of {status}",
            h.status
        );
        assert!(
            h.status < 0 && map.is_empty() && h.width == 0 && h.height == 0,
            "{what}: {h:?}"
        );
        assert!(
            server.alive(),
            "the server died on {what}:\n{}",
            server.log()
        );
    }
    // Distinct codes for distinct fields.
    let mut codes: Vec<i32> = cases.iter().map(|c| c.1.code()).collect();
    codes.sort();
    codes.dedup();
    assert_eq!(codes.len(), 11);

    // And a good frame still works.
    let seq = send_frame(
        &mut client,
        &frame_rgb(0),
        &points(10),
        PixelFormat::Rgb8,
        0,
    );
    assert_eq!(reply(&client, seq).0.status, 0);
    let s = server.wait_stats("all frames", |s| {
        s.frames_ok == 1 && s.frames_rejected == cases.len() as u64
    });
    assert_eq!(s.rejected_by_status["PAYLOAD_TOO_SHORT"], 3);
    assert_eq!(
        s.frames_dropped, 0,
        "seq jumps of malformed frames are not drops here: {s:?}"
    );
}

#[test]
fn python_example_matches_infer() {
    let Some(python) = common::python_with(&["iceoryx2", "numpy"], "python_example_matches_infer")
    else {
        return;
    };
    let f = Fixture::new();
    let name = unique("py");
    let _server = Server::spawn(&f, &name, &[]);
    let rgb = frame_rgb(3);
    let pts = points(200);
    let want = infer(&f, "p", &rgb, &pts, &[], false);
    let mut ppm = format!("P6\n{W} {H}\n255\n").into_bytes();
    ppm.extend_from_slice(&rgb);
    std::fs::write(f.path("p.ppm"), ppm).unwrap();
    // examples/python/infer.py, the package's CLI, on a binary PPM (which it
    // reads without Pillow), running this checkout's python/ rather than a
    // copy of it that .venv may hold from before (tests/python_client.rs
    // tests a pip install of it).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(&python)
        .arg(root.join("examples/python/infer.py"))
        .env("PYTHONPATH", root.join("python"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .args([
            "--name",
            &name,
            "--image",
            &f.s("p.ppm"),
            "--points",
            &f.s("p.txt"),
        ])
        .args([
            "--intrinsics",
            K_TEXT,
            "--out",
            &f.s("py.npy"),
            // The tests' reply timeout, which stretches under qemu.
            "--timeout",
            &reply_timeout().as_secs_f64().to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the Python client failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        stderr(&out)
    );
    let (shape, got) = vopyd::npy::read_f32(&f.path("py.npy")).unwrap();
    assert_eq!(shape, vec![64, 128]);
    assert_same("Python client", &got, &want);
}

#[test]
fn killed_client_does_not_disturb_the_server() {
    let f = Fixture::new();
    let name = unique("killc");
    let mut server = Server::spawn(&f, &name, &[]);
    let mut bystander = connect(&name);
    let frames = f.path("frames");
    std::fs::create_dir(&frames).unwrap();
    for i in 0..200 {
        write_png(&frames.join(format!("{i:03}.png")), &frame_rgb(i % 5));
    }
    // Its reply timeout stretches with the tests' (under qemu a frame takes seconds).
    let timeout_ms = reply_timeout().as_millis().to_string();
    let mut sender = common::vopyd_command()
        .args([
            "send",
            "--frames",
            frames.to_str().unwrap(),
            "--name",
            &name,
            "--intrinsics",
            K_TEXT,
            "--timeout-ms",
            &timeout_ms,
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    server.wait_stats("the sender's frames", |s| s.frames_ok >= 3);
    sender.kill().unwrap();
    let status = sender.wait().unwrap();
    assert!(
        !status.success(),
        "the sender finished before it was killed"
    );
    // Frames keep working for the other client, straight away and after the dead node is reclaimed.
    let rgb = frame_rgb(0);
    let want = infer(&f, "k", &rgb, &points(50), &[], false);
    for _ in 0..3 {
        let seq = send_frame(&mut bystander, &rgb, &points(50), PixelFormat::Rgb8, 0);
        assert_same(
            "after a client was killed",
            &reply(&bystander, seq).1,
            &want,
        );
        std::thread::sleep(Duration::from_millis(300));
    }
    // A new client can connect too.
    let mut late = connect(&name);
    let seq = send_frame(&mut late, &rgb, &points(50), PixelFormat::Rgb8, 0);
    assert_same("new client", &reply(&late, seq).1, &want);
    assert!(server.alive(), "{}", server.log());
}

#[test]
fn killed_server_restarts_and_clients_carry_on() {
    let f = Fixture::new();
    let name = unique("kills");
    let rgb = frame_rgb(4);
    let pts = points(80);
    let want = infer(&f, "r", &rgb, &pts, &[], false);
    let mut first = Server::spawn(&f, &name, &[]);
    let mut client = connect(&name);
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    assert_same("before the kill", &reply(&client, seq).1, &want);

    first.signal(libc::SIGKILL);
    first.wait_exit();
    let dead_pid = first.child.id() as i32;
    let second = Server::spawn(&f, &name, &[]);
    // The new server removed the dead one's resources (or another node did:
    // every node created anywhere sweeps dead nodes, so the log may not say).
    let mut stale = 0;
    iceoryx2::node::Node::<iceoryx2::service::ipc::Service>::list(
        iceoryx2::config::Config::global_config(),
        |state| {
            if let iceoryx2::node::NodeState::Dead(view) = &state {
                use iceoryx2::node::NodeView;
                if view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.process_id().value() == dead_pid)
                {
                    stale += 1;
                }
            }
            iceoryx2::prelude::CallbackProgression::Continue
        },
    )
    .unwrap();
    assert_eq!(
        stale,
        0,
        "the killed server's node was not cleaned up:\n{}",
        second.log()
    );
    // The connected client carries on without reconnecting.
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    assert_same("after the restart", &reply(&client, seq).1, &want);
    drop(client);

    // Killed again with no client left: the next server still starts cleanly.
    drop(second);
    let _third = Server::spawn(&f, &name, &[]);
    let mut client = connect(&name);
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    assert_same("after the second restart", &reply(&client, seq).1, &want);
}

#[test]
fn a_seq_wrapping_past_u64_max_is_served_and_counts_no_drops() {
    let f = Fixture::new();
    let name = unique("wrap");
    let mut server = Server::spawn(&f, &name, &[]);
    let client = connect(&name);
    let rgb = frame_rgb(0);
    let pts = points(20);
    let spec = FrameSpec::packed(W, H, PixelFormat::Rgb8, pts.len() as u32, K);
    // One publisher, so the server compares each seq with the one before.
    for seq in [u64::MAX - 1, u64::MAX, 0, 1] {
        let mut header = spec.header();
        header.seq = seq;
        let bytes = header.payload_bytes().unwrap() as usize;
        let mut frame = client.loan_raw(header, bytes).unwrap();
        frame.write_image(&rgb, W as usize * 3).unwrap();
        frame.write_points(&pts).unwrap();
        let sent = client.send(frame).unwrap();
        let (h, _) = reply(&client, sent);
        assert_eq!(h.status, 0, "frame {seq}: {h:?}");
        assert!(
            server.alive(),
            "the server died after seq {seq}:\n{}",
            server.log()
        );
    }
    let s = server.wait_stats("four frames", |s| s.frames_ok == 4);
    assert_eq!(s.frames_dropped, 0, "{s:?}");
}

#[test]
fn overload_keeps_the_newest_frame_and_counts_drops() {
    let f = Fixture::new();
    let name = unique("burst");
    let mut server = Server::spawn(&f, &name, &["--queue", "2"]);
    let mut client = connect(&name);
    let rgb = frame_rgb(0);
    let pts = points(100);
    // The server counts drops from gaps in a client's seq, so it must have seen the client once.
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    assert_eq!(reply(&client, seq).0.status, 0);
    let burst = 40;
    let mut last = 0;
    for _ in 0..burst {
        last = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    }
    let (h, _) = reply(&client, last);
    assert_eq!(h.status, 0, "the last frame of the burst is processed");
    let s = server.wait_stats("every frame accounted for", |s| {
        s.frames_ok + s.frames_dropped == burst + 1
    });
    assert!(
        s.frames_dropped > 0,
        "a burst of {burst} frames into a queue of 2 dropped nothing: {s:?}"
    );
    assert!(s.frames_ok >= 2, "{s:?}");
    assert!(server.alive());
    // Still serving afterwards.
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    assert_eq!(reply(&client, seq).0.status, 0);
    // `vopyd stats` reads the same counters.
    let out = vopyd(&[
        "stats",
        "--name",
        &server.name,
        "--file",
        server.stats.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(&format!("{} dropped", s.frames_dropped)) || text.contains("dropped"),
        "{text}"
    );
    let out = vopyd(&["stats", "--file", server.stats.to_str().unwrap(), "--json"]);
    let json: StatsSnapshot = serde_json::from_slice(&out.stdout).unwrap();
    assert!(json.frames_dropped >= s.frames_dropped);
}

#[test]
fn sigterm_publishes_the_frame_in_flight_and_exits_0() {
    let f = Fixture::new();
    let name = unique("term");
    // A large network with post-processing makes the frame slow enough to catch in flight.
    let mut server = Server::spawn(&f, &name, &["--size", "256x512", "--pp"]);
    let mut client = connect(&name);
    let rgb = frame_rgb(0);
    // A first frame shows how long one takes here; the signal comes a third of the way into the second.
    let seq = send_frame(&mut client, &rgb, &points(100), PixelFormat::Rgb8, 0);
    let (first, _) = reply(&client, seq);
    let took = Duration::from_nanos(first.t_finished_ns - first.t_received_ns);
    let seq = send_frame(&mut client, &rgb, &points(100), PixelFormat::Rgb8, 0);
    std::thread::sleep(took / 3);
    let signalled = monotonic_ns();
    server.signal(libc::SIGTERM);
    let (h, map) = reply(&client, seq);
    let status = server.wait_exit();
    assert_eq!(h.status, 0);
    assert_eq!(map.len(), 256 * 512);
    assert!(
        h.t_received_ns < signalled && signalled < h.t_finished_ns,
        "SIGTERM came {} ms after receipt and the frame took {} ms: not in flight",
        (signalled as i64 - h.t_received_ns as i64) / 1_000_000,
        (h.t_finished_ns - h.t_received_ns) / 1_000_000
    );
    assert!(status.success(), "exit status {status}:\n{}", server.log());
    assert_eq!(server.stats().state, "stopped");
}

#[test]
fn a_paused_and_resumed_server_keeps_serving() {
    // `docker pause`, the cgroup freezer and debuggers stop a process and
    // continue it: SIGCONT cuts the server's wait short, which iceoryx2
    // reports as an interrupt. That is not a request to stop.
    let f = Fixture::new();
    let name = unique("pause");
    let mut server = Server::spawn(&f, &name, &[]);
    let mut client = connect(&name);
    let rgb = frame_rgb(0);
    let seq = send_frame(&mut client, &rgb, &points(100), PixelFormat::Rgb8, 0);
    let (before, want) = reply(&client, seq);
    assert_eq!(before.status, 0);
    for _ in 0..3 {
        server.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(200));
        server.signal(libc::SIGCONT);
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        server.alive(),
        "the server ended after SIGCONT:\n{}",
        server.log()
    );
    let seq = send_frame(&mut client, &rgb, &points(100), PixelFormat::Rgb8, 0);
    let (after, got) = reply(&client, seq);
    assert_eq!(after.status, 0);
    assert_same("the same frame after the pauses", &got, &want);
    // And a SIGINT (Ctrl-C), which iceoryx2 also reports as an interrupt, still ends it cleanly.
    server.signal(libc::SIGINT);
    let status = server.wait_exit();
    assert!(status.success(), "exit status {status}:\n{}", server.log());
}

#[test]
fn idle_server_sleeps() {
    let f = Fixture::new();
    let name = unique("idle");
    let server = Server::spawn(&f, &name, &["--stats-interval", "1"]);
    let ticks = || {
        let mut stat = String::new();
        std::fs::File::open(format!("/proc/{}/stat", server.child.id()))
            .unwrap()
            .read_to_string(&mut stat)
            .unwrap();
        // utime and stime: fields 14 and 15, counted after the parenthesised name.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        let fields: Vec<u64> = rest
            .split(' ')
            .skip(11)
            .take(2)
            .map(|v| v.parse().unwrap())
            .collect();
        fields[0] + fields[1]
    };
    std::thread::sleep(Duration::from_millis(300));
    let before = ticks();
    std::thread::sleep(Duration::from_secs(2));
    let used = ticks() - before;
    // Clock ticks are 10 ms: busy polling would burn ~200 in 2 s.
    assert!(used <= 10, "the idle server used {used} CPU ticks in 2 s");
}

#[test]
fn edge_refinement_is_on_unless_the_config_turns_it_off() {
    use vopyd::service::Config;
    assert!(Config::default().engine.refine_edges);
    let on = Config::parse("[engine]\nbackend = \"cpu\"\n", "test").unwrap();
    assert!(on.engine.refine_edges, "a config that does not name it");
    let off = Config::parse("[engine]\nrefine_edges = false\n", "test").unwrap();
    assert!(!off.engine.refine_edges);
    let err = Config::parse("[engine]\nrefine_edges = \"yes\"\n", "test")
        .unwrap_err()
        .to_string();
    assert!(err.contains("refine_edges"), "{err}");
}

#[test]
fn the_documented_config_parses() {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/ipc.md")).unwrap();
    let start = doc.find("```toml\n").expect("docs/ipc.md has a toml block") + 8;
    let end = start + doc[start..].find("```").unwrap();
    let c = vopyd::service::Config::parse(&doc[start..end], "docs/ipc.md").unwrap();
    assert_eq!(c, {
        let mut d = vopyd::service::Config::default();
        d.model.weights = Some("models/vopydnet.safetensors".into());
        d.model.baseline_m = Some(0.54);
        d
    });
    // The example names the shipped model by its path, which is what the
    // default serves from the binary.
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/serve.toml");
    assert_eq!(vopyd::service::Config::load(&example).unwrap(), {
        let mut d = vopyd::service::Config::default();
        d.model.weights = Some("models/vopydnet.safetensors".into());
        d
    });
}

#[test]
fn a_client_without_server_is_told_to_start_one() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let err = Client::connect(&unique("nobody")).unwrap_err().to_string();
    assert!(err.contains("start `vopyd serve`"), "{err}");
    let out = vopyd(&[
        "send",
        "--frames",
        env!("CARGO_MANIFEST_DIR"),
        "--intrinsics",
        K_TEXT,
    ]);
    assert!(!out.status.success());
    let out = vopyd(&["stats", "--name", &unique("nobody")]);
    assert!(
        !out.status.success() && stderr(&out).contains("vopyd serve"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn client_moves_between_threads() {
    fn send_sync<T: Send + Sync>() {}
    fn send<T: Send>() {}
    send_sync::<Client>();
    send::<vopyd::ipc::FrameLoan>();
    send::<vopyd::ipc::Depth>();
}

/// The notify protocol against a fake NOTIFY_SOCKET: READY only after the
/// warm-up frame, WATCHDOG=1 at about half of the watchdog timeout from the
/// serving loop, STATUS lines with the stats, STOPPING and exit 0 on SIGTERM.
#[test]
fn systemd_notify_protocol_against_a_fake_socket() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::net::UnixDatagram;
    let f = Fixture::new();
    let name = unique("notify");
    let socket_path = f.path("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut child = common::vopyd_command()
        .args([
            "serve",
            "--name",
            &name,
            "--weights",
            &f.s("w.safetensors"),
            "--size",
            "64x128",
            "--backend",
            "cpu",
        ])
        .args([
            "--stats-interval",
            "0.3",
            "--stats-file",
            &f.s("notify.stats.json"),
        ])
        .env("NOTIFY_SOCKET", &socket_path)
        // WatchdogSec=1: pings expected every 0.5 s. No WATCHDOG_PID: the
        // child's pid is not known before it starts, and without it any pid matches.
        .env("WATCHDOG_USEC", "1000000")
        .env_remove("WATCHDOG_PID")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (log_tx, log_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = log_tx.send((Instant::now(), line));
        }
    });

    let start = Instant::now();
    let mut messages: Vec<(Instant, String)> = Vec::new();
    let mut buf = [0u8; 4096];
    let mut ready_at = None;
    while start.elapsed() < Duration::from_secs(120) * common::slowdown() {
        if let Ok(n) = socket.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).into_owned();
            let now = Instant::now();
            if ready_at.is_none() && text.contains("READY=1") {
                ready_at = Some(now);
            }
            messages.push((now, text));
        }
        if let Some(t) = ready_at {
            if t.elapsed() > Duration::from_millis(3200) {
                break;
            }
        }
    }
    let ready_at = ready_at.unwrap_or_else(|| panic!("no READY=1; got {messages:?}"));
    // READY is composed after the warm-up frame: it reports how long that took.
    let ready = &messages.iter().find(|(t, _)| *t == ready_at).unwrap().1;
    assert!(
        ready.contains("warm-up frame"),
        "READY without a finished warm-up: {ready:?}"
    );
    let log: Vec<String> = log_rx.try_iter().map(|(_, l)| l).collect();
    assert!(
        log.iter().any(|l| l.contains("warm-up frame took")),
        "no warm-up line in {log:?}"
    );
    assert!(
        messages[0].1.starts_with("READY=1"),
        "first message: {:?}",
        messages[0]
    );

    let pings: Vec<Instant> = messages
        .iter()
        .filter(|(_, m)| m.contains("WATCHDOG=1"))
        .map(|(t, _)| *t)
        .collect();
    // 3.2 s after READY at one ping per 0.5 s: 6, give or take scheduling.
    assert!(
        (4..=8).contains(&pings.len()),
        "{} pings in 3.2 s: {messages:?}",
        pings.len()
    );
    for pair in pings.windows(2) {
        let gap = pair[1] - pair[0];
        assert!(
            gap < Duration::from_millis(900),
            "a ping gap of {gap:?} risks the 1 s watchdog"
        );
    }
    let statuses: Vec<&String> = messages
        .iter()
        .map(|(_, m)| m)
        .filter(|m| m.starts_with("STATUS="))
        .collect();
    assert!(
        statuses.len() >= 3,
        "stats every 0.3 s should update STATUS: {messages:?}"
    );
    assert!(
        statuses
            .iter()
            .all(|s| s.contains("FPS") && s.contains("dropped")),
        "{statuses:?}"
    );

    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let status = child.wait().unwrap();
    assert!(status.success(), "exit after SIGTERM: {status}");
    let mut stopping = false;
    while let Ok(n) = socket.recv(&mut buf) {
        stopping |= String::from_utf8_lossy(&buf[..n]).contains("STOPPING=1");
    }
    assert!(stopping, "no STOPPING=1 on SIGTERM");
}

/// With `--backend gpu` the server runs the Vulkan engine (lavapipe here) and
/// answers exactly what `vopyd infer --backend gpu` computes for the frame.
#[test]
fn gpu_backend_maps_equal_infer_on_the_gpu() {
    let f = Fixture::new();
    let name = unique("gpu");
    let _server = Server::spawn(&f, &name, &["--backend", "gpu", "--precision", "fp32"]);
    let mut client = connect(&name);
    let rgb = frame_rgb(2);
    let pts = points(200);
    let want = infer(
        &f,
        "g",
        &rgb,
        &pts,
        &["--backend", "gpu", "--precision", "fp32"],
        false,
    );
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    let (h, map) = reply(&client, seq);
    assert_eq!(Status::from_code(h.status), Some(Status::Ok), "{h:?}");
    assert_same("gpu depth", &map, &want);
}

/// `serve` (engine.refine_edges, on by default) replies with the map that
/// `infer --refine-edges` writes on `backend`, and that map is not the
/// unrefined one (`--no-refine-edges`).
fn refined_maps_equal_infer_on(backend: &str) {
    let f = Fixture::new();
    let rgb = frame_rgb(3);
    let pts = points(200);
    let engine = ["--backend", backend, "--precision", "fp32"];
    let plain_flags = [&engine[..], &["--no-refine-edges"]].concat();
    let plain = infer(&f, "plain", &rgb, &pts, &plain_flags, false);
    let refined_flags = [&engine[..], &["--refine-edges"]].concat();
    let want = infer(&f, "refined", &rgb, &pts, &refined_flags, false);
    assert_ne!(want, plain, "{backend}: refinement changes the map");
    let name = unique("refined");
    let _server = Server::spawn(&f, &name, &engine);
    let mut client = connect(&name);
    let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
    let (h, map) = reply(&client, seq);
    assert_eq!(Status::from_code(h.status), Some(Status::Ok), "{h:?}");
    assert_same(&format!("{backend} refined depth"), &map, &want);
}

#[test]
fn refined_maps_equal_infer_with_refine_edges() {
    refined_maps_equal_infer_on("cpu");
}

/// The same with the GPU engine's kernel (kernels/guided_median.comp).
#[test]
fn gpu_refined_maps_equal_infer_with_refine_edges() {
    refined_maps_equal_infer_on("gpu");
}

#[test]
fn bench_service_counts_add_up() {
    let f = Fixture::new();
    let name = unique("bench");
    let server = Server::spawn(&f, &name, &[]);
    let json = f.path("service.json");
    // Every frame gets a reply, so the bench only waits out this timeout for
    // a reply slower than it (under qemu), which counts as missing: the sums
    // below allow for it.
    let timeout_ms = (reply_timeout() / 10).as_millis().to_string();
    let out = vopyd(&[
        "bench",
        "--service",
        "--timeout-ms",
        &timeout_ms,
        "--name",
        &name,
        "--stats-file",
        server.stats.to_str().unwrap(),
        "--rate",
        "5",
        "--frames",
        "6",
        "--warmup",
        "1",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}\n{}", stderr(&out), server.log());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} missing: {r}"));
    assert_eq!(n("sent"), 6);
    assert_eq!(n("sent"), n("received") + n("missing"), "{r}");
    assert_eq!(n("received"), n("ok") + n("rejected") + n("dropped"), "{r}");
    assert_eq!(n("rejected"), 0, "valid frames: {r}");
    let drop_rate = r["drop_rate"].as_f64().unwrap();
    assert!((drop_rate - n("dropped") as f64 / 6.0).abs() < 1e-12, "{r}");
    // The sample frame at the camera's size.
    assert_eq!(r["frame"], serde_json::json!([1242, 375]));
    // The pid came from the server's stats file, and it is this child.
    assert_eq!(n("server_pid"), u64::from(server.child.id()));
    assert_eq!(
        r["server_pids"],
        serde_json::json!([server.child.id()]),
        "{r}"
    );
    assert!(
        r["server_pid_from"]
            .as_str()
            .unwrap()
            .starts_with("stats file"),
        "{r}"
    );
    assert!(r["server_cpu_percent"].as_f64().unwrap() >= 0.0, "{r}");
    if n("received") > 0 {
        let lat = &r["latency_ms"];
        assert!(
            lat["p50"].as_f64().unwrap() <= lat["p99"].as_f64().unwrap(),
            "{r}"
        );
    }
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains(&format!("sent 6, replies {}", n("received"))),
        "{text}"
    );
}

#[test]
fn bench_service_report_survives_a_server_restart() {
    let f = Fixture::new();
    let name = unique("benchkill");
    let mut first = Server::spawn(&f, &name, &[]);
    let json = f.path("restart.json");
    let timeout_ms = (reply_timeout() / 10).as_millis().to_string();
    let bench = common::vopyd_command()
        .args([
            "bench",
            "--service",
            "--timeout-ms",
            &timeout_ms,
            "--name",
            &name,
            "--stats-file",
            first.stats.to_str().unwrap(),
            "--rate",
            "20",
            "--frames",
            "80",
            "--warmup",
            "1",
            "--json",
            json.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    first.wait_stats("the bench's frames", |s| s.frames_ok >= 10);
    first.signal(libc::SIGKILL);
    first.wait_exit();
    // The same name and stats file: the bench's client carries on with the new server.
    let second = Server::spawn(&f, &name, &[]);
    let out = bench.wait_with_output().unwrap();
    assert!(out.status.success(), "{}\n{}", stderr(&out), second.log());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(
        r["server_pids"],
        serde_json::json!([first.child.id(), second.child.id()]),
        "{r}"
    );
    assert!(r["server_cpu_percent"].as_f64().unwrap() >= 0.0, "{r}");
    let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} missing: {r}"));
    assert_eq!(n("sent"), n("received") + n("missing"), "{r}");
    assert!(n("ok") >= 10, "{r}");
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("restarted"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn two_benches_at_once_survive_dropped_frames_and_add_up() {
    let f = Fixture::new();
    let name = unique("twobench");
    // The issue's case: two benches started together at 40 Hz each; at
    // 128x256 the server cannot keep up with both, so it drops frames, the
    // warm-up's among them, and answers each with DROPPED.
    let server = Server::spawn(&f, &name, &["--size", "128x256", "--queue", "2"]);
    let timeout_ms = (reply_timeout() / 10).as_millis().to_string();
    let (warmup, frames) = (5u64, 40u64);
    let benches: Vec<(std::path::PathBuf, std::process::Child)> = (0..2)
        .map(|i| {
            let json = f.path(&format!("bench{i}.json"));
            let child = common::vopyd_command()
                .args([
                    "bench",
                    "--service",
                    "--timeout-ms",
                    &timeout_ms,
                    "--name",
                    &name,
                    "--stats-file",
                    server.stats.to_str().unwrap(),
                    "--rate",
                    "40",
                    "--frames",
                    &frames.to_string(),
                    "--warmup",
                    &warmup.to_string(),
                    "--json",
                    json.to_str().unwrap(),
                ])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (json, child)
        })
        .collect();
    let mut reports = Vec::new();
    for (json, child) in benches {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}\n{}", stderr(&out), server.log());
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        reports.push(r);
    }
    let n = |r: &serde_json::Value, k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k}: {r}"));
    let sum = |k: &str| reports.iter().map(|r| n(r, k)).sum::<u64>();
    for r in &reports {
        assert_eq!((n(r, "warmup"), n(r, "sent")), (warmup, frames), "{r}");
        assert_eq!(
            n(r, "received"),
            n(r, "ok") + n(r, "rejected") + n(r, "dropped"),
            "{r}"
        );
        assert_eq!(n(r, "sent"), n(r, "received") + n(r, "missing"), "{r}");
        assert_eq!(n(r, "rejected"), 0, "{r}");
    }
    assert_eq!(
        sum("missing"),
        0,
        "a running server left frames unanswered: {reports:?}"
    );
    // Every frame either bench sent, warm-up frames sent again included, is
    // one the server answered with a map or dropped, and it counted the same.
    let sent_all = 2 * warmup + sum("warmup_dropped") + sum("sent");
    let s = server.wait_stats("both benches' frames", |s| {
        s.frames_ok + s.frames_dropped >= sent_all
    });
    assert_eq!(
        (s.frames_ok, s.frames_dropped, s.frames_rejected),
        (
            2 * warmup + sum("ok"),
            sum("warmup_dropped") + sum("dropped"),
            0
        ),
        "the server's counters against the benches' {reports:?}"
    );
    eprintln!(
        "two benches at 40 Hz: {} ok, {} dropped, {} warm-up frames dropped and sent again",
        sum("ok"),
        sum("dropped"),
        sum("warmup_dropped")
    );
}

#[test]
fn bench_service_without_a_server_says_to_start_one() {
    let name = unique("nobench");
    let out = vopyd(&["bench", "--service", "--name", &name, "--frames", "1"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("vopyd serve"), "{}", stderr(&out));
}

#[test]
fn the_shipped_config_serves_the_shipped_model() {
    // examples/serve.toml as it ships (its weights path is relative to the
    // repository root, where the tests run), on the CPU so that the map
    // equals the CPU `vopyd infer` bit for bit.
    let f = Fixture::new();
    let name = unique("shipped");
    let stats = f.path("shipped.stats.json");
    let args = serve_args("examples/serve.toml", &name, &stats, &["--backend", "cpu"]);
    let server = Server::spawn_args(&name, &args, stats, f.path("shipped.log"));
    let mut client = connect(&name);
    let decoded = image::load_from_memory(vopyd::sample::FRAME_PNG)
        .unwrap()
        .to_rgb8();
    let (w, h) = decoded.dimensions();
    let pts = vopyd::prep::parse_points(vopyd::sample::POINTS_TXT, "sample").unwrap();
    let k = vopyd::sample::INTRINSICS;
    let spec = FrameSpec::packed(w, h, PixelFormat::Rgb8, pts.len() as u32, k);
    let mut frame = client.loan_frame(&spec).unwrap();
    frame.write_image(decoded.as_raw(), w as usize * 3).unwrap();
    frame.write_points(&pts).unwrap();
    let seq = client.send(frame).unwrap();
    let (header, map) = reply(&client, seq);
    assert_eq!(
        Status::from_code(header.status),
        Some(Status::Ok),
        "{header:?}"
    );
    let log = server.log();
    assert!(
        log.contains("serving vopydnet from models/vopydnet.safetensors"),
        "the log names the model: {log}"
    );

    let npy = f.path("shipped.npy");
    let image = f.path("sample.png");
    std::fs::write(&image, vopyd::sample::FRAME_PNG).unwrap();
    let points = f.path("sample.txt");
    std::fs::write(&points, vopyd::sample::POINTS_TXT).unwrap();
    let intrinsics = format!("{},{},{},{}", k.fx, k.fy, k.cx, k.cy);
    let out = vopyd(&[
        "infer",
        "--weights",
        "models/vopydnet.safetensors",
        "--image",
        image.to_str().unwrap(),
        "--points",
        points.to_str().unwrap(),
        "--intrinsics",
        &intrinsics,
        "--backend",
        "cpu",
        "--out-depth",
        npy.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "infer failed: {}", stderr(&out));
    let (shape, want) = vopyd::npy::read_f32(&npy).unwrap();
    let shape: Vec<usize> = shape.iter().map(|&n| n as usize).collect();
    let trained = vopyd::sample::trained_vopydnet().trained_size().unwrap();
    assert_eq!(
        shape,
        vec![trained.height(), trained.width()],
        "infer runs the trained size"
    );
    assert_eq!(
        (header.height as usize, header.width as usize),
        (shape[0], shape[1])
    );
    assert_same("the shipped config's depth", &map, &want);
}

/// Uniform in [0, 1) from a SplitMix64 state: the tests' moments, seeded so a failure replays.
fn next_unit(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn clients_racing_a_server_start_connect_whole_or_report_no_server() {
    use vopyd::ipc::services::ServiceError;
    use vopyd::ipc::ClientError;
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let f = Fixture::new();
    let rgb = frame_rgb(2);
    let pts = points(30);
    let mut rng = 30;
    // Spawn to services, measured by the first trial's waiting client: the
    // other clients start anywhere in 1.2 times that.
    let mut start_took: Option<Duration> = None;
    let (mut connected, mut no_server) = (0, 0);
    for trial in 0..50 {
        let name = unique("race");
        let delay = start_took.map_or(Duration::ZERO, |t| t.mul_f64(1.2 * next_unit(&mut rng)));
        // Half the clients try once, half wait out the start.
        let one_try = trial % 2 == 1;
        let spawned = Instant::now();
        let mut server = Server::start(&f, &name, &[]);
        std::thread::sleep(delay);
        let result = if one_try {
            Client::connect(&name)
        } else {
            Client::connect_timeout(&name, reply_timeout())
        };
        let context = || {
            format!(
                "trial {trial}, {} ms into the start, {}",
                delay.as_millis(),
                if one_try { "one try" } else { "waiting" }
            )
        };
        match result {
            Ok(mut client) => {
                start_took.get_or_insert(spawned.elapsed());
                connected += 1;
                // All four ports work: the frame goes out and its map comes back.
                let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
                let (h, map) = reply(&client, seq);
                assert_eq!(h.status, 0, "{}: {h:?}", context());
                assert_eq!(map.len(), 64 * 128, "{}", context());
            }
            Err(ClientError::Service(ServiceError::Missing(_))) if one_try => no_server += 1,
            Err(e) => panic!("{}: {e}\n{}", context(), server.log()),
        }
        // Stopped once serving: a SIGTERM before iceoryx2's handler would leave resources behind.
        server.wait_serving();
        server.signal(libc::SIGTERM);
        assert!(
            server.wait_exit().success(),
            "{}\n{}",
            context(),
            server.log()
        );
    }
    eprintln!("50 clients racing a server start: {connected} connected, {no_server} found no server (one try)");
    assert_eq!(connected + no_server, 50);
}

#[test]
fn sub_microsecond_receive_timeouts_return_instead_of_blocking() {
    let f = Fixture::new();
    let name = unique("subus");
    let _server = Server::spawn(&f, &name, &[]);
    let client = connect(&name);
    // Timeouts around iceoryx2's rounding to whole microseconds (0 there is
    // "forever"), many times over, so that the time left at the wait falls
    // below 1 µs in some of them.
    let timeouts: Vec<Duration> = (0..300)
        .flat_map(|_| [0u64, 1, 100, 500, 900, 999, 1000, 1100, 1500, 2000, 3000])
        .map(Duration::from_nanos)
        .collect();
    let n = timeouts.len();
    let (tx, rx) = std::sync::mpsc::channel();
    // A hang stays in this thread (the test then fails), not in the harness.
    std::thread::spawn(move || {
        for t in timeouts {
            let started = Instant::now();
            let none = client.receive(t).unwrap().is_none();
            let none_for = client.receive_for(7, t).unwrap().is_none();
            tx.send((t, none && none_for, started.elapsed())).unwrap();
        }
    });
    for _ in 0..n {
        let (t, none, took) = rx
            .recv_timeout(Duration::from_secs(5) * common::slowdown())
            .expect("receive with a sub-microsecond timeout blocked");
        assert!(none, "a server that sends nothing answered within {t:?}");
        // Generous: this detects hangs, it does not time the call.
        assert!(
            took < Duration::from_millis(100) * common::slowdown(),
            "receive({t:?}) took {took:?}"
        );
    }
}

#[test]
fn two_clients_overloading_a_server_get_one_reply_per_frame() {
    use std::collections::HashMap;
    let f = Fixture::new();
    let name = unique("two");
    // Queue 1: frames are lost both ways, overwritten in the queue and skipped for a newer one.
    let server = Server::spawn(&f, &name, &["--queue", "1", "--size", "128x256"]);
    let rgb = frame_rgb(3);
    let pts = points(40);
    // One frame shows what the server takes; each client then sends at 1.5
    // times that rate, three times what the server can do for both.
    let took = {
        let mut probe = connect(&name);
        let seq = send_frame(&mut probe, &rgb, &pts, PixelFormat::Rgb8, 0);
        let (h, _) = reply(&probe, seq);
        // Counted in the server's frames_ok below.
        assert_eq!(h.status, 0, "{h:?}");
        Duration::from_nanos(h.t_finished_ns - h.t_received_ns)
    };
    let period = (took * 2 / 3).max(Duration::from_millis(2));
    let frames = 40;
    let barrier = std::sync::Arc::new(std::sync::Barrier::new(2));
    let run = |barrier: std::sync::Arc<std::sync::Barrier>| {
        let (name, rgb, pts) = (name.clone(), rgb.clone(), pts.clone());
        std::thread::spawn(move || {
            let mut client = connect(&name);
            let mut replies: HashMap<u64, Vec<i32>> = HashMap::new();
            let mut sent = Vec::new();
            // A first frame alone, so that the server knows this client's seq before the overload.
            let seq = send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0);
            sent.push(seq);
            replies
                .entry(seq)
                .or_default()
                .push(reply(&client, seq).0.status);
            barrier.wait();
            let take = |client: &Client, wait: Duration, replies: &mut HashMap<u64, Vec<i32>>| {
                if let Some(d) = client.receive(wait).unwrap() {
                    replies
                        .entry(d.header().seq)
                        .or_default()
                        .push(d.header().status);
                }
            };
            let start = Instant::now();
            for k in 1..=frames {
                let due = start + period * k;
                while let Some(left) = due.checked_duration_since(Instant::now()) {
                    take(&client, left, &mut replies);
                }
                sent.push(send_frame(&mut client, &rgb, &pts, PixelFormat::Rgb8, 0));
            }
            let deadline = Instant::now() + reply_timeout();
            while sent.iter().any(|s| !replies.contains_key(s)) {
                let left = deadline.saturating_duration_since(Instant::now());
                assert!(
                    !left.is_zero(),
                    "replies missing after {:?}",
                    reply_timeout()
                );
                take(&client, left, &mut replies);
            }
            // Anything still on its way would be a second reply.
            std::thread::sleep(Duration::from_millis(200));
            while let Some(d) = client.receive(Duration::ZERO).unwrap() {
                replies
                    .entry(d.header().seq)
                    .or_default()
                    .push(d.header().status);
            }
            let (mut ok, mut dropped) = (0u64, 0u64);
            for seq in &sent {
                match replies[seq].as_slice() {
                    [0] => ok += 1,
                    [s] if *s == Status::Dropped.code() => dropped += 1,
                    other => panic!("frame {seq:#x} got the replies {other:?}"),
                }
            }
            (sent.len() as u64, ok, dropped)
        })
    };
    let a = run(barrier.clone());
    let b = run(barrier);
    let (a, b) = (a.join().unwrap(), b.join().unwrap());
    let (sent, ok, dropped) = (a.0 + b.0, a.1 + b.1, a.2 + b.2);
    assert_eq!(sent, 2 * (frames as u64 + 1));
    assert!(
        dropped > 0,
        "a server at a third of the rate dropped nothing: {a:?} {b:?}"
    );
    assert!(
        a.1 > 1 && b.1 > 1,
        "a client got no map beyond its first: {a:?} {b:?}"
    );
    // The probe's frame came first, answered with a map.
    server.wait_stats("every frame", |s| {
        s.frames_ok + s.frames_dropped == sent + 1
    });
    let out = vopyd(&["stats", "--file", server.stats.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s: StatsSnapshot = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (s.frames_ok, s.frames_dropped, s.frames_rejected),
        (ok + 1, dropped, 0),
        "the server's counters against the clients' sums {a:?} {b:?}"
    );
    eprintln!(
        "two clients at {:.0} ms per frame against {:.0} ms per frame: {ok} ok, {dropped} dropped of {sent}",
        period.as_secs_f64() * 1e3,
        took.as_secs_f64() * 1e3
    );
}

// ROS-style output (issue 30, item 6; docs/ipc.md "ROS-style output").

/// `frame_rgb(variant)` resized by `num / den` along both axes, each output
/// pixel the input pixel under it (a second and a third camera size).
fn frame_rgb_resized(variant: u32, num: u32, den: u32) -> (Vec<u8>, u32, u32) {
    let src = frame_rgb(variant);
    let (w, h) = (W * num / den, H * num / den);
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = (x * den / num, y * den / num);
            rgb.extend_from_slice(&src[((sy * W + sx) * 3) as usize..][..3]);
        }
    }
    (rgb, w, h)
}

/// The three camera frames of the ROS tests: the test frame, twice its size
/// and half of it (above and below the 64×128 network on both axes), with
/// intrinsics scaled alike so that the same points land in the same places.
fn ros_frames() -> Vec<(Vec<u8>, u32, u32, Intrinsics)> {
    [(1, 1), (2, 1), (1, 2)]
        .iter()
        .map(|&(num, den)| {
            let (rgb, w, h) = frame_rgb_resized(3, num, den);
            let s = num as f32 / den as f32;
            let k = Intrinsics {
                fx: K.fx * s,
                fy: K.fy * s,
                cx: K.cx * s,
                cy: K.cy * s,
            };
            (rgb, w, h, k)
        })
        .collect()
}

/// Serves every [`ros_frames`] frame through a server with `backend` and `extra` flags; returns the replies in order.
fn ros_replies(
    f: &Fixture,
    backend: &[&str],
    tag: &str,
    extra: &[&str],
) -> Vec<(DepthHeader, Vec<f32>)> {
    let name = unique(tag);
    let flags = [backend, extra].concat();
    let _server = Server::spawn(f, &name, &flags);
    let mut client = connect(&name);
    let pts = points(200);
    ros_frames()
        .iter()
        .map(|(rgb, w, h, k)| {
            let spec = FrameSpec::packed(*w, *h, PixelFormat::Rgb8, pts.len() as u32, *k);
            let mut frame = client.loan_frame(&spec).unwrap();
            frame.write_image(rgb, *w as usize * 3).unwrap();
            frame.write_points(&pts).unwrap();
            let seq = client.send(frame).unwrap();
            let (h, map) = reply(&client, seq);
            assert_eq!(
                Status::from_code(h.status),
                Some(Status::Ok),
                "{tag}: {h:?}"
            );
            assert_eq!(map.len(), (h.width * h.height) as usize, "{tag}: {h:?}");
            (h, map)
        })
        .collect()
}

/// docs/ipc.md's resampling rule, written out here on its own: camera pixel
/// (x, y) of a `ch`×`cw` map holds the network pixel under its centre,
/// column `floor((x + 0.5) · W_net / W_cam)` and row alike.
fn nearest_by_the_rule(net: &[f32], (nh, nw): (u32, u32), (ch, cw): (u32, u32)) -> Vec<f32> {
    let under = |o: u32, out: u32, inp: u32| {
        let i = ((o as f64 + 0.5) * inp as f64 / out as f64).floor() as u32;
        assert!(i < inp);
        i
    };
    let mut map = Vec::with_capacity((ch * cw) as usize);
    for y in 0..ch {
        let row = under(y, ch, nh);
        for x in 0..cw {
            map.push(net[(row * nw + under(x, cw, nw)) as usize]);
        }
    }
    map
}

/// Bit for bit, except that any NaN equals any NaN.
fn assert_same_bits(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: sizes differ");
    let wrong: Vec<(usize, f32, f32)> = got
        .iter()
        .zip(want)
        .enumerate()
        .filter(|(_, (a, b))| !(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())))
        .map(|(i, (a, b))| (i, *a, *b))
        .collect();
    assert!(
        wrong.is_empty(),
        "{what}: {} of {} values differ, first (index, got, want): {:?}",
        wrong.len(),
        got.len(),
        &wrong[..wrong.len().min(5)]
    );
}

/// REP 118 depths: bit for bit with `same_division`, else as a GPU's
/// division allows ([`common::assert_rep118_close`]).
fn assert_rep118(what: &str, got: &[f32], want: &[f32], cap: f32, same_division: bool) {
    if same_division {
        assert_same_bits(what, got, want);
    } else {
        common::assert_rep118_close(what, got, want, cap);
    }
}

#[test]
fn camera_size_and_nan_output_follow_the_documented_rule() {
    ros_output_follows_the_rule(&["--backend", "cpu"], true);
}

/// The GPU engine (lavapipe where there is no GPU) makes the marked and
/// camera-size maps on the device (kernels/camera_map.comp). Its depth
/// kernels divide in GLSL: exact on lavapipe, but a GPU's division may be
/// off by an ulp or two, so its depths are held to 4 ulps of the CPU's
/// `scale / d` (and +Inf against a finite depth only within 4 ulps of the cap).
#[test]
fn gpu_camera_size_and_nan_output_follow_the_documented_rule() {
    ros_output_follows_the_rule(&["--backend", "gpu", "--precision", "fp32"], false);
}

/// Serves the [`ros_frames`] through servers with every ROS-style setting on
/// `backend` and checks each reply against the network-size disparity of the
/// same frame, by docs/ipc.md's rules. `same_division`: the engine's clamped
/// depth is exactly `min(scale / d, cap)` in f32.
fn ros_output_follows_the_rule(backend: &[&str], same_division: bool) {
    let f = Fixture::new();
    // The network's own disparity of each frame, as today's default server computes it.
    let disparity = ros_replies(&f, backend, "ros-disp", &["--output", "disparity"]);
    for (h, _) in &disparity {
        assert_eq!((h.height, h.width, h.kind), (64, 128, 1), "{h:?}");
    }
    // A depth cap at the median depth of the first frame, so that about half
    // of every map lies beyond it.
    let (h0, d0) = &disparity[0];
    let mut depths: Vec<f32> = d0.iter().map(|&d| h0.depth_scale / d).collect();
    depths.sort_by(f32::total_cmp);
    let cap = depths[depths.len() / 2];
    assert!(cap.is_finite() && cap > 0.0, "median depth {cap}");
    let cap_flag = format!("{cap}");
    let net = ros_replies(&f, backend, "ros-net", &["--max-depth", &cap_flag]);
    let camera = ros_replies(
        &f,
        backend,
        "ros-cam",
        &["--max-depth", &cap_flag, "--output-size", "camera"],
    );
    let nan_net = ros_replies(
        &f,
        backend,
        "ros-nan",
        &["--max-depth", &cap_flag, "--invalid", "nan"],
    );
    let nan_camera = ros_replies(
        &f,
        backend,
        "ros-cam-nan",
        &[
            "--max-depth",
            &cap_flag,
            "--output-size",
            "camera",
            "--invalid",
            "nan",
        ],
    );
    let disparity_camera_nan = ros_replies(
        &f,
        backend,
        "ros-cam-disp",
        &[
            "--output",
            "disparity",
            "--output-size",
            "camera",
            "--invalid",
            "nan",
        ],
    );
    let frames = ros_frames();
    let (mut beyond, mut no_estimate) = (0usize, 0usize);
    for (i, (_, w, h, _)) in frames.iter().enumerate() {
        let (hd, d) = &disparity[i];
        let scale = hd.depth_scale;
        let tag = |what: &str| format!("frame {i} ({w}x{h}), {what}");
        // The reply header says the map's size: the network's, or the frame's.
        for (what, replies, size) in [
            ("network depth", &net, (64, 128)),
            ("camera depth", &camera, (*h, *w)),
            ("network nan", &nan_net, (64, 128)),
            ("camera nan", &nan_camera, (*h, *w)),
            ("camera disparity nan", &disparity_camera_nan, (*h, *w)),
        ] {
            let r = &replies[i].0;
            assert_eq!((r.height, r.width), size, "{}: {r:?}", tag(what));
            assert_eq!(r.depth_scale.to_bits(), scale.to_bits(), "{}", tag(what));
            assert_eq!(
                r.kind,
                u32::from(what.contains("disparity")),
                "{}",
                tag(what)
            );
        }
        // Camera size, clamped: the network-size map of the same frame, resampled by the rule.
        assert_same_bits(
            &tag("camera depth"),
            &camera[i].1,
            &nearest_by_the_rule(&net[i].1, (64, 128), (*h, *w)),
        );
        // REP 118 at the network's size, from the disparity: NaN without an
        // estimate (not a positive finite number), +Inf beyond the cap, else
        // the depth, which is then the clamped map's value.
        let rep118: Vec<f32> = d
            .iter()
            .map(|&d| {
                if !(d.is_finite() && d > 0.0) {
                    f32::NAN
                } else if scale / d > cap {
                    f32::INFINITY
                } else {
                    scale / d
                }
            })
            .collect();
        assert_rep118(
            &tag("network nan"),
            &nan_net[i].1,
            &rep118,
            cap,
            same_division,
        );
        for (j, (&z, &clamped)) in rep118.iter().zip(&net[i].1).enumerate() {
            if z.is_finite() && same_division {
                assert_eq!(
                    z.to_bits(),
                    clamped.to_bits(),
                    "{}: pixel {j}",
                    tag("finite depth")
                );
            } else if z.is_finite() {
                let ulps = (i64::from(z.to_bits()) - i64::from(clamped.to_bits())).abs();
                assert!(
                    ulps <= 4,
                    "{}: pixel {j}: {z} against {clamped}",
                    tag("finite depth")
                );
            } else {
                assert_eq!(clamped, cap, "{}: pixel {j}", tag("clamped where invalid"));
            }
        }
        // And at the camera's size: the same values moved by the same rule,
        // so NaN and +Inf lie exactly under the network pixels that hold them.
        let want = nearest_by_the_rule(&rep118, (64, 128), (*h, *w));
        let got = &nan_camera[i].1;
        assert_rep118(&tag("camera nan"), got, &want, cap, same_division);
        let inf = got.iter().filter(|v| **v == f32::INFINITY).count();
        let nan = got.iter().filter(|v| v.is_nan()).count();
        if same_division {
            assert_eq!(inf, want.iter().filter(|v| **v == f32::INFINITY).count());
        }
        // NaN comes from the disparity's sign alone, never from a division.
        assert_eq!(nan, want.iter().filter(|v| v.is_nan()).count());
        assert!(
            got.iter().all(|v| v.is_nan() || *v > 0.0),
            "{}",
            tag("signs")
        );
        assert!(!got.contains(&f32::NEG_INFINITY), "{}", tag("no -Inf"));
        beyond += inf;
        no_estimate += nan;
        // A disparity map keeps its far values and marks only the missing ones.
        let marked: Vec<f32> = d
            .iter()
            .map(|&d| {
                if d.is_finite() && d > 0.0 {
                    d
                } else {
                    f32::NAN
                }
            })
            .collect();
        assert_same_bits(
            &tag("camera disparity nan"),
            &disparity_camera_nan[i].1,
            &nearest_by_the_rule(&marked, (64, 128), (*h, *w)),
        );
    }
    assert!(beyond > 0, "no pixel lay beyond the {cap} m cap");
    eprintln!("camera-size REP 118 maps: {beyond} +Inf, {no_estimate} NaN (the seeded network has an estimate everywhere unless NaN shows here)");
}

#[test]
fn ros_output_options_reject_bad_values_by_key() {
    let dir = tempfile::tempdir().unwrap();
    for (text, key, allowed) in [
        (
            "[service]\noutput_size = \"full\"\n",
            "service.output_size",
            ["\"network\"", "\"camera\""],
        ),
        (
            "[service]\ninvalid = \"zero\"\n",
            "service.invalid",
            ["\"clamp\"", "\"nan\""],
        ),
    ] {
        let path = dir.path().join("c.toml");
        std::fs::write(&path, text).unwrap();
        let out = vopyd(&["serve", "--config", path.to_str().unwrap()]);
        let err = stderr(&out);
        assert!(!out.status.success(), "{text:?} was accepted");
        assert!(
            err.contains(key),
            "the error for {text:?} does not name {key}: {err}"
        );
        for value in allowed {
            assert!(
                err.contains(value),
                "the error for {text:?} does not offer {value}: {err}"
            );
        }
        let parsed = vopyd::service::Config::parse(text, "test")
            .unwrap_err()
            .to_string();
        assert!(
            parsed.contains(key) && parsed.contains(allowed[1]),
            "{parsed}"
        );
    }
    for (flag, allowed) in [
        ("--output-size", ["network", "camera"]),
        ("--invalid", ["clamp", "nan"]),
    ] {
        let out = vopyd(&["serve", flag, "full"]);
        let err = stderr(&out);
        assert!(!out.status.success() && err.contains(flag), "{err}");
        assert!(allowed.iter().all(|v| err.contains(v)), "{err}");
    }
    // The defaults stay as before: network size, clamped; the shipped file says so.
    let d = vopyd::service::Config::default();
    assert_eq!(d.ros_output(), vopyd::service::ros::RosOutput::default());
    let shipped = vopyd::service::Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/vopyd.toml"),
    )
    .unwrap();
    assert_eq!(
        shipped.ros_output(),
        vopyd::service::ros::RosOutput::default()
    );
    assert!(vopyd::service::ros::RosOutput::default().is_plain());
}

#[test]
fn camera_size_output_rejects_frames_beyond_its_memory_bound() {
    let f = Fixture::new();
    let name = unique("ros-big");
    let _server = Server::spawn(&f, &name, &["--output-size", "camera"]);
    let mut client = connect(&name);
    // 2048×1025 GRAY8 is 2.1 MB, well inside max_frame_bytes, but one pixel
    // row over the 2²¹ pixels a camera-size map may have; 2048×1024 is not.
    for (h, want) in [(1025, Status::FrameTooLarge), (1024, Status::Ok)] {
        let spec = FrameSpec::packed(2048, h, PixelFormat::Gray8, 0, K);
        let frame = client.loan_frame(&spec).unwrap();
        let seq = client.send(frame).unwrap();
        let (r, map) = reply(&client, seq);
        assert_eq!(Status::from_code(r.status), Some(want), "{h} rows: {r:?}");
        if want == Status::Ok {
            assert_eq!((r.height, r.width, map.len()), (h, 2048, 2048 * h as usize));
        }
    }
}
