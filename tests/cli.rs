//! The `vopyd` binary end to end: files in, files out, errors that name the problem.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use vopyd::cpu::CpuNet;
use vopyd::model::{Shape, Weights};
use vopyd::prep::{self, FrameView, Intrinsics, PixelFormat, PointsFrame};

use common::{stderr, vopyd};

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "vopyd failed: {}", stderr(&o));
    o
}

struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    fn new() -> Fixture {
        Fixture {
            dir: tempfile::tempdir().unwrap(),
        }
    }
    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
    fn s(&self, name: &str) -> String {
        self.path(name).display().to_string()
    }
    /// A 320×100 frame with a gradient and a bright block, and points in front of the camera.
    fn write_inputs(&self) -> (Vec<u8>, Vec<glam::Vec3>) {
        let (w, h) = (320u32, 100u32);
        let img = image::RgbImage::from_fn(w, h, |x, y| {
            let block = (100..180).contains(&x) && (30..70).contains(&y);
            image::Rgb([(x % 256) as u8, (y * 2) as u8, if block { 250 } else { 40 }])
        });
        img.save(self.path("frame.png")).unwrap();
        let points: Vec<glam::Vec3> = (0..200)
            .map(|i| {
                let u = (i * 37 % 320) as f32;
                let v = (i * 11 % 100) as f32;
                let z = 4.0 + (i % 13) as f32;
                glam::Vec3::new((u - 160.0) * z / 200.0, (v - 50.0) * z / 200.0, z)
            })
            .collect();
        let text: String = std::iter::once("# x y z\n".to_string())
            .chain(points.iter().map(|p| format!("{} {} {}\n", p.x, p.y, p.z)))
            .collect();
        std::fs::write(self.path("points.txt"), text).unwrap();
        (img.into_raw(), points)
    }
    /// Seeded VOPyD-Net weights (`init-weights --seed 5`) as w.safetensors.
    fn write_seeded_vopydnet(&self) {
        ok(vopyd(&[
            "init-weights",
            "--variant",
            "vopydnet",
            "--seed",
            "5",
            "--out",
            &self.s("w.safetensors"),
        ]));
    }
}

const K: &str = "200,200,160,50";

fn read_npy(path: &Path) -> (Vec<u64>, Vec<f32>) {
    vopyd::npy::read_f32(path).unwrap()
}

#[test]
fn infer_writes_the_library_result_as_npy_and_a_picture() {
    let f = Fixture::new();
    let (rgb, points) = f.write_inputs();
    f.write_seeded_vopydnet();
    let out = ok(vopyd(&[
        "infer",
        "--weights",
        &f.s("w.safetensors"),
        "--image",
        &f.s("frame.png"),
        "--points",
        &f.s("points.txt"),
        "--intrinsics",
        K,
        "--size",
        "128x256",
        // The network's own map: edge refinement, on by default, has its
        // own test below.
        "--no-refine-edges",
        "--out-disparity",
        &f.s("d.npy"),
        "--out-depth",
        &f.s("z.npy"),
        "--out-png",
        &f.s("p.png"),
    ]));
    assert!(
        stderr(&out).contains("points: 200 used"),
        "{}",
        stderr(&out)
    );
    let (shape, disparity) = read_npy(&f.path("d.npy"));
    assert_eq!(shape, vec![128, 256]);
    let (_, depth) = read_npy(&f.path("z.npy"));

    // The same frame through the library directly.
    let shape = Shape::new(128, 256).unwrap();
    let weights = Weights::load(f.path("w.safetensors")).unwrap();
    let k = Intrinsics::parse(K).unwrap();
    let frame = FrameView::new(&rgb, 320, 100, 960, PixelFormat::Rgb8).unwrap();
    let mut sd = Vec::new();
    prep::rasterize(
        &points,
        PointsFrame::Camera,
        &k,
        320,
        100,
        64,
        128,
        0.54,
        &mut sd,
    );
    let net = CpuNet::new(weights, shape);
    let expected = net
        .forward(&prep::frame_to_tensor(&frame, shape), Some(&sd))
        .disparity;
    // The text round trip of the points file costs a few ulps in z.
    let err = expected
        .iter()
        .zip(&disparity)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-6, "CLI and library differ by {err}");

    // Depth is B·fx/(d·W_cam), capped at 80 m.
    for (d, z) in disparity.iter().zip(&depth) {
        let want = if *d > 0.0 {
            (0.54 * 200.0 / 320.0 / d).min(80.0)
        } else {
            80.0
        };
        assert!((z - want).abs() <= 1e-4 * want, "{d} → {z}, want {want}");
    }

    // The picture, at the frame's 320×100: the frame above the depth resized
    // to it, and the 90-pixel colour bar beside them.
    let picture = image::open(f.path("p.png")).unwrap().to_rgb8();
    assert_eq!((picture.width(), picture.height()), (320 + 90, 2 * 100));
    // The top half is the frame itself, pixel for pixel, but under the dots
    // of the points (7×7 each at most).
    let frame = image::open(f.path("frame.png")).unwrap().to_rgb8();
    let same = (0..100)
        .flat_map(|y| (0..320).map(move |x| (x, y)))
        .filter(|&(x, y)| picture.get_pixel(x, y) == frame.get_pixel(x, y))
        .count();
    assert!(
        same >= 320 * 100 / 2,
        "{same} of the frame's pixels shown as they are"
    );
}

#[test]
fn refine_edges_writes_the_guided_median_of_the_networks_map() {
    let f = Fixture::new();
    let (rgb, _) = f.write_inputs();
    f.write_seeded_vopydnet();
    let infer = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "infer".to_string(),
            "--weights".into(),
            f.s("w.safetensors"),
            "--image".into(),
            f.s("frame.png"),
            "--points".into(),
            f.s("points.txt"),
            "--intrinsics".into(),
            K.into(),
            "--size".into(),
            "128x256".into(),
            "--out-disparity".into(),
            f.s(out),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        ok(vopyd(&args.iter().map(String::as_str).collect::<Vec<_>>()));
        read_npy(&f.path(out)).1
    };
    let plain = infer("plain.npy", &["--no-refine-edges"]);
    let refined = infer("refined.npy", &[]);
    // On by default, and `--refine-edges` says so explicitly; the last of
    // the two flags wins.
    assert_eq!(infer("explicit.npy", &["--refine-edges"]), refined);
    assert_eq!(
        infer("last.npy", &["--refine-edges", "--no-refine-edges"]),
        plain
    );
    // The filter of the library, on the CLI's own map and the network's
    // input image, gives the CLI's refined map exactly (edge refinement is
    // an engine option: infer, demo, eval, bench and serve take it alike).
    let frame = FrameView::new(&rgb, 320, 100, 960, PixelFormat::Rgb8).unwrap();
    let shape = Shape::new(128, 256).unwrap();
    let guide = prep::frame_to_tensor(&frame, shape);
    let mut want = vec![0.0; plain.len()];
    // The default window, for a 512-wide grid, scaled to this one's 256.
    let filter = vopyd::post::GuidedMedian::default().scaled_to(256);
    assert_eq!((filter.radius, filter.step), (10, 2));
    filter.apply(&plain, &guide, 256, 128, &mut want);
    assert_eq!(refined, want);
    assert_ne!(refined, plain);

    // Where there is no network map to refine, the flag is refused by name.
    let data = f.s("no-such-data");
    for extra in [
        &["--points-only", "linear"][..],
        &["--weights", "w.safetensors", "--map", "base"],
    ] {
        let mut args = vec!["eval", "--data", &data, "--refine-edges"];
        args.extend_from_slice(extra);
        let out = vopyd(&args);
        assert!(!out.status.success());
        assert!(stderr(&out).contains("--refine-edges"), "{}", stderr(&out));
    }
}

#[test]
fn post_processing_changes_the_result() {
    let f = Fixture::new();
    f.write_inputs();
    ok(vopyd(&[
        "init-weights",
        "--seed",
        "2",
        "--out",
        &f.s("w.safetensors"),
    ]));
    let (w, img) = (f.s("w.safetensors"), f.s("frame.png"));
    let run = |pp: bool, out: &str| {
        let mut args = vec!["infer", "--weights", &w, "--image", &img, "--points"];
        let pts = f.s("points.txt");
        let o = f.s(out);
        args.extend([
            pts.as_str(),
            "--intrinsics",
            K,
            "--size",
            "64x128",
            "--out-disparity",
            o.as_str(),
        ]);
        if pp {
            args.push("--pp");
        }
        ok(vopyd(&args));
        read_npy(&f.path(out)).1
    };
    assert_ne!(run(false, "a.npy"), run(true, "b.npy"));
}

#[test]
fn pydnet_warns_that_points_are_ignored() {
    let f = Fixture::new();
    f.write_inputs();
    ok(vopyd(&[
        "init-weights",
        "--variant",
        "pydnet",
        "--out",
        &f.s("p.safetensors"),
    ]));
    let out = ok(vopyd(&[
        "infer",
        "--weights",
        &f.s("p.safetensors"),
        "--image",
        &f.s("frame.png"),
        "--points",
        &f.s("points.txt"),
        "--intrinsics",
        K,
        "--size",
        "64x128",
    ]));
    assert!(
        stderr(&out).contains("pydnet does not use VO points; the 200 points are ignored"),
        "{}",
        stderr(&out)
    );
}

/// Runs vopyd with `args`, expecting failure with `message` in its stderr.
fn fails_with(args: &[&str], message: &str) {
    let o = vopyd(args);
    assert!(!o.status.success(), "vopyd {args:?} succeeded");
    assert!(
        stderr(&o).contains(message),
        "vopyd {args:?}: no {message:?} in {}",
        stderr(&o)
    );
}

#[test]
fn bad_inputs_fail_with_a_message_naming_the_problem() {
    let f = Fixture::new();
    f.write_inputs();
    ok(vopyd(&["init-weights", "--out", &f.s("w.safetensors")]));
    std::fs::write(f.path("junk.safetensors"), b"not weights at all").unwrap();
    std::fs::write(f.path("bad.txt"), "1 2 3\n4 5 6\n7 eight 9\n").unwrap();
    std::fs::write(f.path("pose.txt"), "1 0 0 0\n0 1 0 0\n").unwrap();
    let (w, img) = (f.s("w.safetensors"), f.s("frame.png"));
    let infer = |weights: &str, image: &str, intrinsics: &str, extra: &[&str]| -> Vec<String> {
        let mut args = vec![
            "infer",
            "--weights",
            weights,
            "--image",
            image,
            "--intrinsics",
            intrinsics,
        ];
        args.extend(extra);
        args.into_iter().map(String::from).collect()
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            infer(&w, &img, K, &["--points", &f.s("bad.txt")]),
            "bad.txt:3: \"eight\" is not a number",
        ),
        (
            infer(&w, &img, K, &["--size", "100x200"]),
            "multiples of 64",
        ),
        (
            infer(&f.s("junk.safetensors"), &img, K, &[]),
            "is not a valid safetensors file",
        ),
        (infer(&w, &f.s("missing.png"), K, &[]), "cannot read image"),
        (
            infer(&w, &img, "0,200,160,50", &[]),
            "focal lengths must be positive",
        ),
        (infer(&w, &img, K, &["--pose", &f.s("pose.txt")]), "found 8"),
    ];
    for (args, message) in cases {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        fails_with(&refs, message);
    }
}

#[test]
fn a_pose_file_moves_world_points_into_the_camera() {
    let f = Fixture::new();
    let (_, points) = f.write_inputs();
    ok(vopyd(&[
        "init-weights",
        "--seed",
        "4",
        "--out",
        &f.s("w.safetensors"),
    ]));
    // World = camera shifted by 3 m along z: x_c = x_w + (0, 0, −3); 3×4 KITTI form.
    let world: String = points
        .iter()
        .map(|p| format!("{} {} {}\n", p.x, p.y, p.z + 3.0))
        .collect();
    std::fs::write(f.path("world.txt"), world).unwrap();
    std::fs::write(f.path("pose.txt"), "1 0 0 0\n0 1 0 0\n0 0 1 -3\n").unwrap();
    let common = [
        "--weights",
        &f.s("w.safetensors"),
        "--image",
        &f.s("frame.png"),
        "--intrinsics",
        K,
        "--size",
        "64x128",
    ];
    let cam_out = f.s("cam.npy");
    let world_out = f.s("world.npy");
    let mut a: Vec<&str> = vec!["infer"];
    a.extend(common);
    let pts = f.s("points.txt");
    a.extend(["--points", &pts, "--out-disparity", &cam_out]);
    ok(vopyd(&a));
    let mut b: Vec<&str> = vec!["infer"];
    b.extend(common);
    let wpts = f.s("world.txt");
    let pose = f.s("pose.txt");
    b.extend([
        "--points",
        &wpts,
        "--pose",
        &pose,
        "--out-disparity",
        &world_out,
    ]);
    ok(vopyd(&b));
    let (_, da) = read_npy(&f.path("cam.npy"));
    let (_, db) = read_npy(&f.path("world.npy"));
    let err = da
        .iter()
        .zip(&db)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-5, "{err}");
}

#[test]
fn init_weights_is_deterministic_and_info_counts_it() {
    let f = Fixture::new();
    ok(vopyd(&[
        "init-weights",
        "--variant",
        "pydnet",
        "--seed",
        "9",
        "--out",
        &f.s("a.safetensors"),
    ]));
    ok(vopyd(&[
        "init-weights",
        "--variant",
        "pydnet",
        "--seed",
        "9",
        "--out",
        &f.s("b.safetensors"),
    ]));
    assert_eq!(
        std::fs::read(f.path("a.safetensors")).unwrap(),
        std::fs::read(f.path("b.safetensors")).unwrap()
    );
    // A reader that has gone (`vopyd info | head`) ends the process as
    // SIGPIPE does any Unix tool, not with a panic on stderr. The pipe's read
    // end is closed before the child starts, so its first write fails.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let closed = common::vopyd_command()
        .args(["info", "--weights", &f.s("a.safetensors")])
        .stdout(writer)
        .output()
        .unwrap();
    assert!(
        !stderr(&closed).contains("panicked"),
        "vopyd info into a closed pipe: {}",
        stderr(&closed)
    );
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            closed.status.signal(),
            Some(libc::SIGPIPE),
            "{:?}",
            closed.status
        );
    }
    let info = ok(vopyd(&["info", "--weights", &f.s("a.safetensors")]));
    let text = String::from_utf8(info.stdout).unwrap();
    assert!(text.contains("variant     pydnet"), "{text}");
    assert!(text.contains("tensors     82"), "{text}");
    assert!(text.contains("parameters  1971624"), "{text}");
    // The MAC count printed is the sum of the layer table.
    let macs = vopyd::model::spec::macs(vopyd::model::Variant::PydNet, Shape::default());
    assert!(
        text.contains(&format!("MACs        {:.3} G", macs as f64 / 1e9)),
        "{text}"
    );
    ok(vopyd(&[
        "init-weights",
        "--variant",
        "vopydnet",
        "--f16",
        "--out",
        &f.s("v.safetensors"),
    ]));
    let text = String::from_utf8(
        ok(vopyd(&[
            "info",
            "--weights",
            &f.s("v.safetensors"),
            "--tensors",
        ]))
        .stdout,
    )
    .unwrap();
    assert!(
        text.contains("parameters  1987786") && text.contains("tensors     102"),
        "{text}"
    );
    assert!(text.contains("sparse.0"), "{text}");
}

#[test]
fn demo_runs_with_no_arguments_on_the_shipped_model() {
    let f = Fixture::new();
    let out = common::vopyd_command()
        .arg("demo")
        .current_dir(f.dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let log = stderr(&out);
    assert!(
        log.contains("models/vopydnet.safetensors") && log.contains("trained"),
        "{log}"
    );
    // The picture is at the frame's size (1242x375): the frame above the
    // depth, the sample's ground truth under it, and a colour bar beside them.
    let picture = image::open(f.path("vopyd-demo.png")).unwrap().to_rgb8();
    assert!(picture.width() > 1242, "{}", picture.width());
    assert_eq!(picture.height(), 3 * 375);
    // The third panel is the ground truth (same size as the frame), on the
    // depth colours, and dark grey where it has none (the sky).
    let gt = vopyd::dataset::read_depth_png(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/data/sample/seq_0000/proj_depth/groundtruth/image_02/0000000000.png"
    )))
    .unwrap();
    assert_eq!((gt.width, gt.height), (1242, 375));
    let (mut valid, mut invalid) = (0, 0);
    for y in (0..375).step_by(7) {
        for x in (0..1242).step_by(11) {
            let z = gt.at(x, y);
            let want = if z > 0.0 {
                valid += 1;
                vopyd::viz::depth_colour(z, 80.0, vopyd::viz::MIN_SHOWN_DEPTH_M)
            } else {
                invalid += 1;
                image::Rgb([40, 40, 40])
            };
            assert_eq!(
                *picture.get_pixel(x as u32, 2 * 375 + y as u32),
                want,
                "({x}, {y}) at {z} m"
            );
        }
    }
    assert!(
        valid > 0 && invalid > 0,
        "{valid} with ground truth, {invalid} without"
    );
}

#[test]
fn the_embedded_intrinsics_are_those_of_the_shipped_calibration() {
    let calib = vopyd::dataset::read_calib(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/data/sample/seq_0000/calib_cam_to_cam.txt"
    )))
    .unwrap();
    let k = vopyd::sample::INTRINSICS;
    assert_eq!(
        (
            calib.fx as f32,
            calib.fy as f32,
            calib.cx as f32,
            calib.cy as f32
        ),
        (k.fx, k.fy, k.cx, k.cy)
    );
    // The file holds 7 significant digits: −389.6304 / 721.5377.
    assert!((calib.baseline - 0.54).abs() < 1e-6);
}

/// Weights of `variant` with every value 0.
fn zero_weights(variant: vopyd::model::Variant) -> Weights {
    let mut w = Weights::glorot(variant, 0);
    let names: Vec<String> = w.tensors().map(|(n, _)| n.to_string()).collect();
    for n in names {
        w.tensor_mut(&n)
            .unwrap()
            .data
            .iter_mut()
            .for_each(|v| *v = 0.0);
    }
    w
}

/// PyD-Net weights whose disparity is the constant 0.3·sigmoid(b) everywhere:
/// every weight zero, only the level-1 head's channel-0 bias set.
fn constant_disparity_weights(path: &Path, b: f32) -> f32 {
    let mut w = zero_weights(vopyd::model::Variant::PydNet);
    w.tensor_mut("decoder.1.conv.3.bias").unwrap().data[0] = b;
    w.save(path, vopyd::model::weights::StorageDtype::F32)
        .unwrap();
    0.3 / (1.0 + (-b).exp())
}

/// Renders one small synthetic sequence of `frames` frames into `data`, for the eval tests.
fn synth_small(data: &str, frames: u32) {
    let frames = frames.to_string();
    ok(vopyd(&[
        "synth",
        "--out",
        data,
        "--sequences",
        "1",
        "--frames",
        &frames,
        "--size",
        "256x80",
        "--samples",
        "1",
    ]));
}

/// Abs rel, RMSE and δ<1.25 of a constant disparity `d` (a fraction of the
/// width) on the first `frames` frames of the sequence `seq`, computed here
/// from its ground-truth PNGs: depth B·fx/(d·W), capped to eval's range.
fn constant_disparity_metrics(
    seq: &Path,
    frames: usize,
    d: f32,
    baseline: f64,
    fx: f64,
) -> [(&'static str, f64); 3] {
    let (mut abs_rel, mut rmse, mut a1) = (0.0f64, 0.0f64, 0.0f64);
    let share = 1.0 / frames as f64;
    for frame in 0..frames {
        let gt = vopyd::dataset::read_depth_png(
            &seq.join(format!("proj_depth/groundtruth/image_02/{frame:010}.png")),
        )
        .unwrap();
        let z = (baseline * fx / (d as f64 * gt.width as f64)).clamp(1e-3, 80.0);
        let valid: Vec<f64> = gt
            .data
            .iter()
            .filter(|&&g| g > 1e-3 && g < 80.0)
            .map(|&g| g as f64)
            .collect();
        let n = valid.len() as f64;
        abs_rel += valid.iter().map(|g| (z - g).abs() / g).sum::<f64>() / n * share;
        rmse += (valid.iter().map(|g| (z - g) * (z - g)).sum::<f64>() / n).sqrt() * share;
        a1 += valid.iter().filter(|&&g| (z / g).max(g / z) < 1.25).count() as f64 / n * share;
    }
    [("abs_rel", abs_rel), ("rmse", rmse), ("a1", a1)]
}

#[test]
fn eval_map_scores_each_of_vopydnets_maps_against_metrics_computed_here() {
    let f = Fixture::new();
    let data = f.s("data");
    synth_small(&data, 2);
    // VOPyD-Net with every weight 0, so each map is a constant one bias sets:
    // DD is sparse.4's bias (its sum over points is 0), PyD-Net's D is
    // 0.3·sigmoid of the level-1 head's bias (the base map), and the skip module's
    // correction is skip.out's bias, so d = D + that.
    let mut w = zero_weights(vopyd::model::Variant::VopydNet);
    let (b, correction, dd) = (-2.0f32, 0.01f32, 0.05f32);
    w.tensor_mut("decoder.1.conv.3.bias").unwrap().data[0] = b;
    w.tensor_mut("skip.out.bias").unwrap().data[0] = correction;
    w.tensor_mut("sparse.4.bias").unwrap().data[0] = dd;
    let weights = f.path("maps.safetensors");
    w.save(&weights, vopyd::model::weights::StorageDtype::F32)
        .unwrap();
    let pydnet = 0.3 / (1.0 + (-b).exp());
    let seq = f.path("data").join("seq_0000");
    let calib = vopyd::dataset::read_calib(&seq.join("calib_cam_to_cam.txt")).unwrap();
    let eval = |extra: &[&str]| {
        let base = [
            "eval",
            "--data",
            &data,
            "--weights",
            f.s("maps.safetensors").leak(),
            "--size",
            "64x128",
        ];
        vopyd(&[&base[..], extra].concat())
    };
    for (map, d) in [
        ("final", pydnet + correction),
        ("base", pydnet),
        ("densified", dd),
    ] {
        let json_path = f.path(&format!("{map}.json"));
        let out = ok(eval(&["--map", map, "--json", json_path.to_str().unwrap()]));
        let table = String::from_utf8_lossy(&out.stdout).to_string();
        if map != "final" {
            assert!(
                table.contains(&format!("| vopydnet ({map} map) |")),
                "{table}"
            );
        }
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
        assert_eq!(json["map"], map);
        for (name, want) in constant_disparity_metrics(&seq, 2, d, calib.baseline, calib.fx) {
            let got = json["metrics"][name].as_f64().unwrap();
            assert!(
                (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                "--map {map} {name}: eval {got}, here {want}"
            );
        }
    }
    // The maps differ enough for the test to tell them apart.
    let abs_rel = |d| constant_disparity_metrics(&seq, 2, d, calib.baseline, calib.fx)[0].1;
    assert!((abs_rel(pydnet) - abs_rel(dd)).abs() > 0.05);

    // What has no inner map, or cannot show it, is refused by name.
    let pyd = f.path("const.safetensors");
    constant_disparity_weights(&pyd, -2.0);
    for (extra, says) in [
        (vec!["--map", "densified", "--pp"], "--pp"),
        (vec!["--map", "base", "--backend", "gpu"], "--backend"),
        (
            vec!["--map", "base", "--precision", "fp16"],
            "--precision fp16",
        ),
    ] {
        let out = eval(&extra);
        assert!(!out.status.success());
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(says),
            "{extra:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let out = vopyd(&[
        "eval",
        "--data",
        &data,
        "--weights",
        pyd.to_str().unwrap(),
        "--map",
        "densified",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--map densified") && err.contains("pydnet"),
        "{err}"
    );
}

#[test]
fn eval_matches_metrics_computed_here_from_the_ground_truth() {
    let f = Fixture::new();
    let data = f.s("data");
    synth_small(&data, 2);
    // A 1.1 m rig, not the weights' 0.54 m: by default eval converts with
    // each sequence's calibrated baseline, as training rasterises with it.
    let seq = f.path("data").join("seq_0000");
    let calib_path = seq.join("calib_cam_to_cam.txt");
    let text = std::fs::read_to_string(&calib_path).unwrap();
    let moved: Vec<String> = text
        .lines()
        .map(|line| match line.strip_prefix("P_rect_03:") {
            Some(values) => {
                let mut v: Vec<f64> = values
                    .split_whitespace()
                    .map(|x| x.parse().unwrap())
                    .collect();
                v[3] = -v[0] * 1.1;
                let v: Vec<String> = v.iter().map(|x| format!("{x:e}")).collect();
                format!("P_rect_03: {}", v.join(" "))
            }
            None => line.to_string(),
        })
        .collect();
    std::fs::write(&calib_path, moved.join("\n") + "\n").unwrap();
    let d = constant_disparity_weights(&f.path("const.safetensors"), -2.0);
    let metrics = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--data",
            &data,
            "--weights",
            f.s("const.safetensors").leak(),
            "--size",
            "64x128",
            "--json",
            f.s("m.json").leak(),
        ];
        args.extend_from_slice(extra);
        let out = ok(vopyd(&args));
        let table = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(
            table.contains("| Abs Rel | Sq Rel | RMSE |") && table.contains("| pydnet |"),
            "{table}"
        );
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(f.path("m.json")).unwrap()).unwrap();
        assert_eq!(json["images"], 2);
        assert_eq!(
            table.contains("| GT depth | pixels |"),
            extra.contains(&"--by-depth"),
            "{table}"
        );
        json
    };

    // The same numbers, computed independently: depth = B·fx/(d·W) everywhere.
    let calib = vopyd::dataset::read_calib(&calib_path).unwrap();
    assert!((calib.baseline - 1.1).abs() < 1e-9, "{}", calib.baseline);
    let expected = |baseline: f64| constant_disparity_metrics(&seq, 2, d, baseline, calib.fx);
    for (extra, baseline) in [(&[][..], 1.1), (&["--baseline", "0.54"][..], 0.54)] {
        let json = metrics(extra);
        let want = expected(baseline);
        for (name, want) in want {
            let got = json["metrics"][name].as_f64().unwrap();
            assert!(
                (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                "{extra:?} {name}: eval {got}, here {want}"
            );
        }
        assert!(
            want[0].1 > 0.05,
            "a constant prediction must be visibly wrong ({})",
            want[0].1
        );
    }

    // --by-depth: the same constant depth, scored per ground-truth band and
    // pooled over both frames' pixels.
    let json = metrics(&["--by-depth"]);
    let gt_width =
        vopyd::dataset::read_depth_png(&seq.join("proj_depth/groundtruth/image_02/0000000000.png"))
            .unwrap()
            .width as f64;
    let z = (1.1 * calib.fx / (d as f64 * gt_width)).clamp(1e-3, 80.0);
    let bands = json["by_depth"].as_array().unwrap();
    assert_eq!(bands.len(), 4);
    let mut pixels_in_bands = 0;
    for band in bands {
        let (from, to) = (
            band["from_m"].as_f64().unwrap(),
            band["to_m"].as_f64().unwrap(),
        );
        let mut errors = Vec::new();
        for frame in 0..2 {
            let gt = vopyd::dataset::read_depth_png(
                &seq.join(format!("proj_depth/groundtruth/image_02/{frame:010}.png")),
            )
            .unwrap();
            errors.extend(
                gt.data
                    .iter()
                    .map(|&g| g as f64)
                    .filter(|&g| g > 1e-3 && g < 80.0 && g >= from && g < to)
                    .map(|g| (z - g) / g),
            );
        }
        let n = errors.len();
        pixels_in_bands += n;
        assert_eq!(
            band["pixels"].as_u64().unwrap() as usize,
            n,
            "{from}–{to} m"
        );
        if n > 0 {
            let bias = errors.iter().sum::<f64>() / n as f64;
            let abs_rel = errors.iter().map(|e| e.abs()).sum::<f64>() / n as f64;
            for (name, want) in [("bias", bias), ("abs_rel", abs_rel)] {
                let got = band[name].as_f64().unwrap();
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                    "{from}–{to} m {name}: eval {got}, here {want}"
                );
            }
        }
    }
    assert!(pixels_in_bands > 0);
}

#[test]
fn eval_rejects_a_point_scale_that_is_not_positive() {
    for scale in ["0", "-2", "NaN", "inf"] {
        let flag = format!("--point-scale={scale}");
        fails_with(
            &["eval", "--data", "nowhere", "--weights", "w", &flag],
            "--point-scale must be a positive number",
        );
    }
}

#[test]
fn eval_without_ground_truth_says_where_it_looked() {
    let f = Fixture::new();
    let data = f.s("data");
    synth_small(&data, 1);
    std::fs::remove_dir_all(f.path("data/seq_0000/proj_depth")).unwrap();
    constant_disparity_weights(&f.path("w.safetensors"), 0.0);
    let out = vopyd(&[
        "eval",
        "--data",
        &data,
        "--weights",
        &f.s("w.safetensors"),
        "--size",
        "64x128",
    ]);
    assert!(!out.status.success());
    let log = stderr(&out);
    assert!(
        log.contains("no frame has a ground-truth depth map") && log.contains("proj_depth"),
        "{log}"
    );
}

#[test]
fn eval_points_only_scores_the_densified_points_against_metrics_computed_here() {
    let f = Fixture::new();
    let data = f.s("data");
    synth_small(&data, 1);
    let mut rows = Vec::new();
    let mut boundaries = Vec::new();
    for mode in ["nearest", "linear"] {
        let json = f.s(&format!("{mode}.json"));
        let out = ok(vopyd(&[
            "eval",
            "--data",
            &data,
            "--points-only",
            mode,
            "--points",
            "vo_stereo",
            "--json",
            &json,
        ]));
        let table = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(
            table.contains(&format!("vo_stereo points alone ({mode})")),
            "{table}"
        );
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        assert_eq!(
            (v["images"].as_u64(), v["points_only"].as_str()),
            (Some(1), Some(mode))
        );
        assert!(table.contains("Edge F1"), "{table}");
        assert_eq!(v["size"].as_str(), Some("256x512"));
        rows.push(v["metrics"]["abs_rel"].as_f64().unwrap());
        boundaries.push(v["boundary"].clone());
    }
    // The same numbers, computed here: project the points, densify, compare.
    let seq = f.path("data").join("seq_0000");
    let calib = vopyd::dataset::read_calib(&seq.join("calib_cam_to_cam.txt")).unwrap();
    let gt =
        vopyd::dataset::read_depth_png(&seq.join("proj_depth/groundtruth/image_02/0000000000.png"))
            .unwrap();
    let pts = vopyd::dataset::read_points(&seq.join("vo_stereo/0000000000.txt")).unwrap();
    let k = calib.intrinsics();
    let projected: Vec<(f32, f32, f32)> = pts
        .iter()
        .map(|&[x, y, z]| (k.fx * x / z + k.cx, k.fy * y / z + k.cy, z))
        .collect();
    // The boundary metric is on the 256×512 grid: points scaled about pixel
    // centres, ground truth resized nearest.
    let image = image::open(seq.join("image_02/data/0000000000.png")).unwrap();
    let (sx, sy) = (512.0 / image.width() as f32, 256.0 / image.height() as f32);
    let on_grid: Vec<(f32, f32, f32)> = projected
        .iter()
        .map(|&(u, v, z)| ((u + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5, z))
        .filter(|&(u, v, _)| u >= -0.5 && v >= -0.5 && u < 511.5 && v < 255.5)
        .collect();
    let gt_grid = vopyd::eval::resize_nearest(&gt.data, gt.width, gt.height, 512, 256);
    for ((mode, row), boundary) in [
        vopyd::eval::PointsOnly::Nearest,
        vopyd::eval::PointsOnly::Linear,
    ]
    .into_iter()
    .zip(&rows)
    .zip(&boundaries)
    {
        let dense = vopyd::eval::densify_points(&projected, gt.width, gt.height, mode);
        let m = vopyd::eval::Metrics::of_image(&dense, &gt.data).unwrap();
        assert!(
            (m.abs_rel - row).abs() < 1e-6,
            "{mode:?}: {} vs {row}",
            m.abs_rel
        );
        let mut b = vopyd::eval::Boundaries::default();
        b.add(
            &vopyd::eval::densify_points(&on_grid, 512, 256, mode),
            &gt_grid,
            512,
            256,
        );
        let b = b.metrics();
        assert!(b.gt_edges > 0, "the rendered street has depth edges");
        for (name, want) in [
            ("recall", b.recall),
            ("precision", b.precision),
            ("f1", b.f1),
            ("edge_abs_rel", b.edge_abs_rel),
        ] {
            let got = boundary[name].as_f64().unwrap();
            assert!(
                (got - want).abs() < 1e-6,
                "{mode:?} {name}: eval {got}, here {want}"
            );
        }
    }
    // Stereo points on a street: interpolation beats copying the nearest point.
    assert!(
        rows[1] < rows[0],
        "linear {} vs nearest {}",
        rows[1],
        rows[0]
    );
}

#[test]
fn resnet_weights_are_counted_and_commands_without_a_model_say_what_to_give() {
    let f = Fixture::new();
    ok(vopyd(&[
        "init-weights",
        "--variant",
        "vomonodepth",
        "--f16",
        "--out",
        &f.s("r.safetensors"),
    ]));
    let text =
        String::from_utf8(ok(vopyd(&["info", "--weights", &f.s("r.safetensors")])).stdout).unwrap();
    // The counts of issue 14, and the MACs of the graph at 256×512.
    assert!(text.contains("variant     vomonodepth"), "{text}");
    assert!(text.contains("parameters  58471162"), "{text}");
    assert!(text.contains("tensors     182"), "{text}");
    assert!(text.contains("sparse input 256x512"), "{text}");
    assert!(text.contains("MACs        24.679 G per frame"), "{text}");
    // No trained ResNet ships: serve and bench name the two ways out.
    for args in [
        &["serve", "--variant", "monodepth"][..],
        &["bench", "--variant", "resnet", "--frames", "1"][..],
    ] {
        let o = vopyd(args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let e = stderr(&o);
        assert!(
            e.contains("ships no trained") && e.contains("--weights") && e.contains("--seeded"),
            "{args:?}: {e}"
        );
    }
}
