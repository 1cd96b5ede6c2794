//! Geometry, VO simulation and determinism of `vopyd::synth`, checked
//! against values computed independently of the renderer.

mod common;

use std::path::Path;
use vopyd::dataset::Dataset;
use vopyd::synth::math::{Mat3, Pose, V3};
use vopyd::synth::render::{render, render_lit, View, ViewSpec};
use vopyd::synth::rig::{right_of, Intrinsics, BASELINE};
use vopyd::synth::scene::{Ground, Lighting, Object, Scene};
use vopyd::synth::shadow::ShadowMap;
use vopyd::synth::texture::Material;
use vopyd::synth::vo::mono_scale;
use vopyd::synth::{generate, SequenceRenderer, SynthConfig};

fn no_fog() -> Lighting {
    Lighting {
        fog_density: 0.0,
        ..Lighting::default()
    }
}

fn view(scene: &Scene, pose: Pose, k: Intrinsics, samples: u32) -> View {
    render(
        scene,
        &ViewSpec {
            pose,
            intr: k,
            samples,
            seed: [1, 2, 3, 4],
            depth: true,
        },
    )
}

/// Inverse of the renderer's output encoding (gamma 2.2), good to a
/// quantisation step.
fn linear(b: u8) -> f64 {
    (b as f64 / 255.0).powf(2.2)
}

#[test]
fn road_plane_depth_is_the_analytic_ray_plane_depth() {
    let (w, h) = (160, 48);
    let k = Intrinsics::kitti_like(w, h);
    let scene = Scene {
        ground: Some(Ground::plain(1.65)),
        objects: vec![],
        lighting: no_fog(),
    };
    // A tilted, turned camera slightly off the origin.
    let pose = Pose {
        r: Mat3::from_yaw_pitch_roll(0.1, -0.03, 0.02),
        t: V3::new(0.4, 0.05, 3.0),
    };
    let v = view(&scene, pose, k, 1);
    let mut checked = 0;
    for y in 0..h {
        for x in 0..w {
            // Ray through the pixel centre, written out by hand.
            let dc = [(x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy, 1.0];
            let m = &pose.r.m;
            let dy = m[1][0] * dc[0] + m[1][1] * dc[1] + m[1][2] * dc[2];
            let got = v.depth[y * w + x] as f64;
            if dy <= 1e-9 {
                assert_eq!(got, 0.0, "sky pixel ({x},{y}) has depth");
                continue;
            }
            let want = (1.65 - 0.05) / dy; // camera-frame z, since dc.z = 1
            assert!(
                (got - want).abs() <= 1e-5 * want,
                "pixel ({x},{y}): depth {got}, ray-plane {want}"
            );
            checked += 1;
        }
    }
    assert!(checked > w * h / 3, "only {checked} road pixels");
}

fn red_weight(p: &[u8]) -> f64 {
    (linear(p[0]) - linear(p[1])).max(0.0)
}

fn centroid(v: &View) -> (f64, f64) {
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    for y in 0..v.height {
        for x in 0..v.width {
            let wgt = red_weight(&v.rgb[(y * v.width + x) * 3..]);
            sw += wgt;
            su += wgt * x as f64;
            sv += wgt * y as f64;
        }
    }
    assert!(sw > 1.0, "patch not visible");
    (su / sw, sv / sw)
}

#[test]
fn a_point_at_depth_z_appears_f_b_over_z_to_the_left_in_the_right_image() {
    let (w, h) = (320, 96);
    let k = Intrinsics::kitti_like(w, h);
    for z in [6.0, 11.0] {
        let patch = Object::aabb(
            V3::new(0.3, -0.25, z),
            V3::new(0.8, 0.25, z + 0.001),
            Material::flat([0.9, 0.05, 0.05]),
        );
        let wall = Object::aabb(
            V3::new(-100.0, -100.0, 60.0),
            V3::new(100.0, 100.0, 61.0),
            Material::flat([0.2, 0.2, 0.2]),
        );
        let scene = Scene {
            ground: None,
            objects: vec![patch, wall],
            lighting: no_fog(),
        };
        let left = view(&scene, Pose::IDENTITY, k, 16);
        let right = view(&scene, right_of(&Pose::IDENTITY, BASELINE), k, 16);
        let (ul, vl) = centroid(&left);
        let (ur, vr) = centroid(&right);
        // Independent expectation: the patch centre projected by hand.
        let want_ul = k.cx + k.fx * 0.55 / z;
        let want_disp = k.fx * BASELINE / z;
        assert!((ul - want_ul).abs() < 0.05, "left u {ul} vs {want_ul}");
        assert!(
            ((ul - ur) - want_disp).abs() < 0.05,
            "z={z}: disparity {} vs f·B/z = {want_disp}",
            ul - ur
        );
        assert!(
            (vl - vr).abs() < 0.05,
            "rows differ: rectified views must agree"
        );
        // The marked patch's ground truth is its depth.
        let (cu, cv) = (want_ul.round() as usize, k.cy.round() as usize);
        assert!((left.depth[cv * w + cu] as f64 - z).abs() < 1e-5);
    }
}

#[test]
fn ground_truth_and_image_agree_at_object_edges() {
    let (w, h) = (160, 48);
    let k = Intrinsics::kitti_like(w, h);
    // A fronto-parallel white box whose left edge projects to u = 80.3 and
    // whose top edge to v = 20.6, in front of a black wall. Both are thin so
    // that no side face shows next to the edge.
    let (ue, ve, z) = (80.3, 20.6, 10.0);
    let xe = (ue - k.cx) * z / k.fx;
    let ye = (ve - k.cy) * z / k.fy;
    let scene = Scene {
        ground: None,
        objects: vec![
            Object::aabb(
                V3::new(xe, ye, z),
                V3::new(xe + 50.0, ye + 50.0, z + 0.001),
                Material::flat([0.8, 0.8, 0.8]),
            ),
            Object::aabb(
                V3::new(-500.0, -500.0, 30.0),
                V3::new(500.0, 500.0, 31.0),
                Material::flat([0.02, 0.02, 0.02]),
            ),
        ],
        lighting: no_fog(),
    };
    let v = view(&scene, Pose::IDENTITY, k, 64);
    let lum = |x: usize, y: usize| linear(v.rgb[(y * w + x) * 3]);
    let (fg, bg) = (lum(120, 40), lum(10, 40));
    let row = 40;
    for x in 70..95 {
        // Pixel x covers [x − 0.5, x + 0.5]: its centre decides the GT, its
        // area the colour.
        let gt = v.depth[row * w + x];
        let want_gt = if x as f64 > ue { 10.0 } else { 30.0 };
        assert_eq!(gt, want_gt, "GT at column {x}");
        let cover = (
            (x as f64 + 0.5 - ue).clamp(0.0, 1.0),
            (lum(x, row) - bg) / (fg - bg),
        );
        assert!(
            (cover.0 - cover.1).abs() < 0.06,
            "column {x}: coverage {} vs rendered {}",
            cover.0,
            cover.1
        );
    }
    let col = 120;
    for y in 12..30 {
        let gt = v.depth[y * w + col];
        let want_gt = if y as f64 > ve { 10.0 } else { 30.0 };
        assert_eq!(gt, want_gt, "GT at row {y}");
        let cover = (y as f64 + 0.5 - ve).clamp(0.0, 1.0);
        let got = (lum(col, y) - bg) / (fg - bg);
        assert!(
            (cover - got).abs() < 0.06,
            "row {y}: coverage {cover} vs rendered {got}"
        );
    }
}

fn small_config(w: usize, h: usize) -> SynthConfig {
    let mut c = SynthConfig::new(w, h);
    c.seed = 11;
    c.frames = 3;
    c.samples = 2;
    c
}

/// (disparity errors of the stereo points, log mono/GT ratios minus the log
/// scale, stereo counts, mono counts) over `frames` frames.
fn vo_errors(c: &SynthConfig, frames: u64) -> (Vec<f64>, Vec<f64>, Vec<usize>, Vec<usize>) {
    let k = c.intrinsics();
    let r = SequenceRenderer::new(c, 0);
    let fb = k.fx * c.baseline;
    let (mut ds, mut lm, mut ns, mut nm) = (vec![], vec![], vec![], vec![]);
    for f in 0..frames {
        let fr = r.render(f);
        ns.push(fr.stereo.len());
        nm.push(fr.mono.len());
        for (pts, stereo) in [(&fr.stereo, true), (&fr.mono, false)] {
            for p in pts.iter() {
                let (x, y, z) = (p.p.x, p.p.y, p.p.z);
                assert!(z > 0.0);
                let u = k.fx * x / z + k.cx;
                let v = k.fy * y / z + k.cy;
                assert!(
                    u > -0.5 && u < k.width as f64 - 0.5 && v > -0.5 && v < k.height as f64 - 0.5
                );
                // Points sit on a pixel centre of the left image.
                let (iu, iv) = (u.round(), v.round());
                assert!((u - iu).abs() < 1e-6 && (v - iv).abs() < 1e-6);
                let gt = fr.left.depth[iv as usize * k.width + iu as usize] as f64;
                assert!(gt > 0.0, "point on the sky");
                if stereo {
                    ds.push(fb / z - fb / gt);
                } else {
                    lm.push((z / gt).ln() - fr.mono_scale.ln());
                }
            }
        }
    }
    (ds, lm, ns, nm)
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}

#[test]
fn vo_points_project_into_the_frame_and_their_noise_is_what_the_params_say() {
    for (sigma_px, sigma_m) in [(0.5, 0.05), (1.5, 0.12)] {
        let mut c = small_config(320, 96);
        c.vo.stereo_points = 300;
        c.vo.stereo_sigma_px = sigma_px;
        // Keep disparities well above the 0.5 px cut so it does not clip
        // the noise distribution.
        c.vo.stereo_max_depth = 12.0;
        c.vo.mono_points = 120;
        c.vo.mono_sigma = sigma_m;
        let (ds, lm, ns, nm) = vo_errors(&c, 3);
        let (m, s) = mean_std(&ds);
        assert!(ds.len() > 300, "{} stereo points", ds.len());
        assert!(
            m.abs() < 4.0 * sigma_px / (ds.len() as f64).sqrt(),
            "disparity error mean {m}"
        );
        assert!(
            (s / sigma_px - 1.0).abs() < 0.1,
            "disparity error std {s} vs {sigma_px}"
        );
        let (m, s) = mean_std(&lm);
        assert!(
            m.abs() < 4.0 * sigma_m / (lm.len() as f64).sqrt(),
            "mono log error mean {m}"
        );
        assert!(
            (s / sigma_m - 1.0).abs() < 0.12,
            "mono log error std {s} vs {sigma_m}"
        );
        for &n in &ns {
            assert!(n <= 400, "stereo count {n} beyond 4/3 of 300");
        }
        assert!(nm.iter().all(|&n| n == 120), "mono counts {nm:?}");
    }
}

#[test]
fn full_size_frames_have_1000_to_2000_stereo_and_about_300_mono_points() {
    let mut c = SynthConfig::new(1242, 375);
    c.samples = 1;
    c.seed = 5;
    let r = SequenceRenderer::new(&c, 0);
    for f in [0, 7] {
        let fr = r.render(f);
        assert!(
            (1000..=2000).contains(&fr.stereo.len()),
            "stereo {}",
            fr.stereo.len()
        );
        assert_eq!(fr.mono.len(), 300);
    }
}

#[test]
fn mono_scale_matches_the_drift_flag_and_moves_slowly() {
    // Recover the per-frame scale from points and GT (median ratio) and
    // compare it with the scale the files claim.
    let mut c = small_config(320, 96);
    c.vo.mono_points = 150;
    c.vo.mono_sigma = 0.02;
    c.vo.mono_scale_drift = 0.08;
    let k = c.intrinsics();
    let r = SequenceRenderer::new(&c, 0);
    for f in [0u64, 2] {
        let fr = r.render(f);
        let mut ratios: Vec<f64> = fr
            .mono
            .iter()
            .map(|p| {
                let (u, v) = k.project(p.p);
                let gt = fr.left.depth[v.round() as usize * k.width + u.round() as usize] as f64;
                p.p.z / gt
            })
            .collect();
        ratios.sort_by(f64::total_cmp);
        let med = ratios[ratios.len() / 2];
        assert!(
            (med - fr.mono_scale).abs() < 0.006,
            "median ratio {med} vs scale {}",
            fr.mono_scale
        );
    }
    let scales: Vec<f64> = (0..2000).map(|f| mono_scale(c.seed, 0, f, 0.08)).collect();
    let (lo, hi) = scales
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &s| (a.min(s), b.max(s)));
    assert!(
        lo >= 0.92 - 1e-12 && hi <= 1.08 + 1e-12,
        "scale range {lo}..{hi}"
    );
    assert!(
        hi - lo > 0.04,
        "the scale should actually drift: {lo}..{hi}"
    );
    for w in scales.windows(2) {
        assert!(
            (w[1] - w[0]).abs() < 0.004,
            "scale jumps by {}",
            w[1] - w[0]
        );
    }
    // Different sequences drift differently.
    assert_ne!(
        mono_scale(c.seed, 0, 10, 0.08),
        mono_scale(c.seed, 1, 10, 0.08)
    );
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_gives_byte_identical_output_and_another_seed_does_not() {
    let c = small_config(160, 48);
    let (a, b, d) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    generate(&c, a.path(), &mut || ()).unwrap();
    // Another thread count must not change anything either.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| generate(&c, b.path(), &mut || ())).unwrap();
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.len(), 1 + 2 + 3 * 5, "file count");
    for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between runs");
    }
    let mut c2 = c.clone();
    c2.seed += 1;
    generate(&c2, d.path(), &mut || ()).unwrap();
    let fd = files(d.path());
    let img = |f: &[(String, Vec<u8>)]| {
        f.iter()
            .find(|(n, _)| n.ends_with("image_02/data/0000000000.png"))
            .unwrap()
            .1
            .clone()
    };
    assert_ne!(img(&fa), img(&fd));
}

#[test]
fn resume_keeps_finished_sequences_and_renders_the_rest() {
    let mut c = small_config(96, 32);
    c.sequences = 2;
    c.frames = 2;
    let (whole, part) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    generate(&c, whole.path(), &mut || ()).unwrap();
    // An interrupted run: sequence 0 done, sequence 1 stopped after its first frame.
    let mut one = c.clone();
    one.sequences = 1;
    generate(&one, part.path(), &mut || ()).unwrap();
    let marker = part.path().join("seq_0000/image_02/data/0000000000.png");
    std::fs::write(&marker, b"kept, not rendered again").unwrap();
    c.resume = true;
    let mut frames = 0;
    let kept = generate(&c, part.path(), &mut || frames += 1).unwrap();
    assert_eq!(frames, 4, "progress counts kept frames too");
    assert_eq!(kept, 1, "sequence 0 was complete, sequence 1 was not");
    assert_eq!(std::fs::read(&marker).unwrap(), b"kept, not rendered again");
    let (fw, fp) = (files(whole.path()), files(part.path()));
    assert_eq!(fw.len(), fp.len());
    for ((nw, bw), (np, bp)) in fw.iter().zip(&fp) {
        assert_eq!(nw, np);
        if !np.ends_with("seq_0000/image_02/data/0000000000.png") {
            assert!(bw == bp, "{np} differs from an uninterrupted run");
        }
    }
}

/// FNV-1a, to fingerprint rendered buffers.
fn fnv(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x100_0000_01b3);
    }
}

#[test]
fn rendered_buffers_match_the_golden_fingerprint() {
    // Recorded on x86_64; aarch64 (and any other platform) must produce the
    // same bits. If the renderer is changed on purpose, update the value and
    // re-render the shipped sample.
    for (world, golden) in [(1, GOLDEN_WORLD_1), (2, GOLDEN_WORLD_2)] {
        let mut c = small_config(160, 48);
        c.world = world;
        assert_eq!(
            fingerprint(&c),
            golden,
            "world {world}: got {:#018x}",
            fingerprint(&c)
        );
    }
}

/// The FNV-1a fingerprint of frame 1 of sequence 0: both views, the depth
/// and both point sets.
fn fingerprint(c: &SynthConfig) -> u64 {
    let fr = SequenceRenderer::new(c, 0).render(1);
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    fnv(&mut h, &fr.left.rgb);
    fnv(&mut h, &fr.right.rgb);
    for z in &fr.left.depth {
        fnv(&mut h, &z.to_le_bytes());
    }
    for p in fr.stereo.iter().chain(&fr.mono) {
        for v in [p.p.x, p.p.y, p.p.z] {
            fnv(&mut h, &v.to_le_bytes());
        }
    }
    h
}

/// World 1's, recorded before world 2 existed: its seeds render as they did.
const GOLDEN_WORLD_1: u64 = 0x8241_b51b_54b4_1e38;
const GOLDEN_WORLD_2: u64 = 0xb2cf_ce70_1be2_21f8;

#[test]
fn layout_round_trips_through_the_reader() {
    let c = small_config(160, 48);
    let dir = tempfile::tempdir().unwrap();
    generate(&c, dir.path(), &mut || ()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.sequences.len(), 1);
    let s = &ds.sequences[0];
    assert_eq!(s.name, "seq_0000");
    assert_eq!(s.frames, vec![0, 1, 2]);
    let k = c.intrinsics();
    let rel = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1.0);
    assert!(
        rel(s.calib.fx, k.fx) && rel(s.calib.fy, k.fy),
        "{:?}",
        s.calib
    );
    assert!(
        rel(s.calib.cx, k.cx) && rel(s.calib.cy, k.cy),
        "{:?}",
        s.calib
    );
    assert!(
        rel(s.calib.baseline, c.baseline),
        "baseline {}",
        s.calib.baseline
    );
    assert_eq!(s.calib.size, Some((160, 48)));
    let r = SequenceRenderer::new(&c, 0);
    let poses = r.poses();
    for (i, pose) in poses.iter().enumerate() {
        let fr = r.render(i as u64);
        assert_eq!(s.left(i).unwrap().as_raw(), &fr.left.rgb);
        assert_eq!(s.right(i).unwrap().as_raw(), &fr.right.rgb);
        let d = s.gt_depth(i).unwrap().unwrap();
        assert_eq!((d.width, d.height), (160, 48));
        for (got, want) in d.data.iter().zip(&fr.left.depth) {
            // KITTI depth quantises to 1/256 m; beyond 16 bits it is invalid.
            if *want * 256.0 >= 65535.5 {
                assert_eq!(*got, 0.0);
                continue;
            }
            assert!((got - want).abs() <= 0.5 / 256.0 + 1e-6, "{got} vs {want}");
        }
        for (file, mem) in [
            (s.vo_stereo(i).unwrap().unwrap(), &fr.stereo),
            (s.vo_mono(i).unwrap().unwrap(), &fr.mono),
        ] {
            assert_eq!(file.len(), mem.len());
            for (a, b) in file.iter().zip(mem.iter()) {
                assert!(
                    (a[0] as f64 - b.p.x).abs() < 1e-4
                        && (a[1] as f64 - b.p.y).abs() < 1e-4
                        && (a[2] as f64 - b.p.z).abs() < 1e-4
                );
            }
        }
        let p = s.pose(i).unwrap();
        for (a, b) in p.iter().zip(pose.to_kitti()) {
            assert!(
                (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                "pose {i}: {a} vs {b}"
            );
        }
        // The header says which scale the mono points carry.
        let text = std::fs::read_to_string(s.vo_mono_path(i).unwrap()).unwrap();
        let scale: f64 = text
            .lines()
            .find_map(|l| l.strip_prefix("# scale "))
            .unwrap()
            .parse()
            .unwrap();
        assert!((scale - fr.mono_scale).abs() < 1e-6);
    }
    // Frame 0 is the world origin, and the rig moves forward about 1 m/frame.
    let p0 = s.pose(0).unwrap();
    assert!(p0[3].abs() < 1e-9 && p0[7].abs() < 1e-9 && p0[11].abs() < 1e-9);
    let p2 = s.pose(2).unwrap();
    assert!((1.6..2.4).contains(&p2[11]), "z after 2 frames {}", p2[11]);
}

#[test]
fn the_shipped_sample_is_what_the_renderer_makes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/data/sample");
    let ds = Dataset::open(&root).unwrap();
    let s = &ds.sequences[0];
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("synth_config.json")).unwrap())
            .unwrap();
    let mut c = SynthConfig::new(1242, 375);
    c.seed = cfg["seed"].as_u64().unwrap();
    // A sample rendered before world 2 records no world.
    c.world = cfg["world"].as_u64().unwrap_or(1) as u32;
    c.frames = cfg["frames"].as_u64().unwrap();
    c.samples = cfg["samples"].as_u64().unwrap() as u32;
    let fr = SequenceRenderer::new(&c, 0).render(0);
    assert!(
        s.left(0).unwrap().as_raw() == &fr.left.rgb,
        "examples/data/sample is stale: re-render it with `vopyd synth --out examples/data/sample --frames {} --seed {}`",
        c.frames,
        c.seed
    );
    assert_eq!(s.vo_mono(0).unwrap().unwrap().len(), fr.mono.len());
}

#[test]
fn cli_flags_reach_the_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = common::vopyd_command()
        .args([
            "synth",
            "--size",
            "160x48",
            "--frames",
            "2",
            "--seed",
            "3",
            "--samples",
            "1",
        ])
        .args([
            "--stereo-noise-px",
            "0.8",
            "--mono-points",
            "7",
            "--mono-scale-drift",
            "0.02",
        ])
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cfg: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("synth_config.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(cfg["width"], 160);
    assert_eq!(cfg["vo"]["stereo_sigma_px"], 0.8);
    assert_eq!(cfg["vo"]["mono_scale_drift"], 0.02);
    let ds = Dataset::open(dir.path()).unwrap();
    let s = &ds.sequences[0];
    assert_eq!(s.frames, vec![0, 1]);
    assert_eq!(s.vo_mono(1).unwrap().unwrap().len(), 7);
    let text = std::fs::read_to_string(s.vo_mono_path(1).unwrap()).unwrap();
    let scale: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("# scale "))
        .unwrap()
        .parse()
        .unwrap();
    assert!((scale - mono_scale(3, 0, 1, 0.02)).abs() < 1e-6);
    // A bad size is refused with a message, not a panic.
    let bad = common::vopyd_command()
        .args(["synth", "--size", "160by48", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("WIDTHxHEIGHT"));
}

/// Compares the left view with the right one sampled at u − fx·B/z for every
/// left pixel with depth, with the sequence's own rig: returns (pixels
/// compared, median and mean |left − warped right|, mean and median
/// |left − right| unshifted), in grey levels.
fn stereo_warp_errors(c: &SynthConfig, seq: u64, frame: u64) -> (usize, f64, f64, f64, f64) {
    let r = SequenceRenderer::new(c, seq);
    let k = r.rig.intrinsics;
    let fr = r.render(frame);
    let (w, h) = (k.width, k.height);
    let gray = |v: &View, x: usize, y: usize| {
        let p = &v.rgb[(y * w + x) * 3..];
        (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0
    };
    let sample = |v: &View, u: f64, y: usize| {
        let x0 = u.floor() as usize;
        let t = u - x0 as f64;
        gray(v, x0, y) * (1.0 - t) + gray(v, x0 + 1, y) * t
    };
    // Metric depth and metric baseline: whatever the world scale, their ratio is the disparity.
    let fb = k.fx * r.rig.baseline;
    let (mut warped, mut unwarped) = (vec![], vec![]);
    for y in 0..h {
        for x in 0..w {
            let z = fr.left.depth[y * w + x] as f64;
            if z <= 0.0 {
                continue;
            }
            let u = x as f64 - fb / z;
            if u < 0.0 || u >= (w - 1) as f64 || fb / z < 1.0 {
                continue;
            }
            let l = gray(&fr.left, x, y);
            warped.push((l - sample(&fr.right, u, y)).abs());
            unwarped.push((l - gray(&fr.right, x, y)).abs());
        }
    }
    let n = warped.len();
    let mean_w = warped.iter().sum::<f64>() / n.max(1) as f64;
    let mean_u = unwarped.iter().sum::<f64>() / n.max(1) as f64;
    warped.sort_by(f64::total_cmp);
    unwarped.sort_by(f64::total_cmp);
    let median = |v: &[f64]| v.get(n / 2).copied().unwrap_or(f64::NAN);
    (n, median(&warped), mean_w, mean_u, median(&unwarped))
}

#[test]
fn warping_the_right_view_by_the_ground_truth_reproduces_the_left_view() {
    // End to end over a whole street frame: sample the right image at
    // u − f·B/z for every left pixel with depth. Shading does not depend on
    // the viewpoint, so apart from occlusions the two must agree; without
    // the disparity shift they must not.
    let mut c = small_config(320, 96);
    c.samples = 4;
    let (n, mw, mean_w, mean_u, mu) = stereo_warp_errors(&c, 0, 1);
    assert!(n > 320 * 96 / 4, "{n} pixels compared");
    assert!(mw < 3.0, "median |left − warped right| = {mw} grey levels");
    assert!(
        mean_w < 0.5 * mean_u,
        "mean error warped {mean_w} vs unwarped {mean_u}"
    );
    assert!(
        mu > 2.0 * mw,
        "the views should differ without the shift: {mu} vs {mw}"
    );
}

#[test]
fn varied_rigs_keep_stereo_geometry_and_cover_near_fields_and_scales() {
    use vopyd::synth::{SceneKind, SequenceRig};
    let mut c = small_config(256, 80);
    c.variety = true;
    c.samples = 2;
    let rigs: Vec<SequenceRig> = (0..60).map(|s| SequenceRig::draw(&c, s)).collect();
    let near: Vec<u64> = (0..60)
        .filter(|&s| matches!(rigs[s as usize].scene, SceneKind::Near(_)))
        .collect();
    let scaled: Vec<u64> = (0..60)
        .filter(|&s| rigs[s as usize].world_scale != 1.0)
        .collect();
    // One in five near-field and two in five scaled streets: 12 and 24 of 60
    // expected; the bounds are far outside what a fair draw misses by.
    assert!((5..=22).contains(&near.len()), "{} near-field", near.len());
    assert!((12..=36).contains(&scaled.len()), "{} scaled", scaled.len());
    let kitti = SequenceRig::kitti(&c);
    let fx: Vec<f64> = rigs
        .iter()
        .map(|r| r.intrinsics.fx / kitti.intrinsics.fx)
        .collect();
    assert!(fx.iter().all(|f| (0.75..=1.35).contains(f)));
    assert!(fx.iter().any(|&f| f < 0.85) && fx.iter().any(|&f| f > 1.2));
    // Without variety every sequence is KITTI's rig on a street.
    c.variety = false;
    assert!((0..10).all(|s| SequenceRig::draw(&c, s) == kitti));
    c.variety = true;

    // The stereo pair agrees with the metric depth and baseline in a scaled
    // street and in a near-field scene, as in the KITTI rig.
    for &seq in [scaled[0], near[0]].iter() {
        let (n, mw, mean_w, mean_u, _) = stereo_warp_errors(&c, seq, 1);
        assert!(n > 256 * 80 / 5, "seq {seq}: {n} pixels compared");
        assert!(mw < 4.0, "seq {seq}: median warp error {mw}");
        assert!(mean_w < 0.6 * mean_u, "seq {seq}: {mean_w} vs {mean_u}");
    }
    // Near-field scenes are near: most ground truth within 10 m.
    let r = SequenceRenderer::new(&c, near[0]);
    let mut depth: Vec<f32> = r
        .render(0)
        .left
        .depth
        .into_iter()
        .filter(|&z| z > 0.0)
        .collect();
    depth.sort_by(f32::total_cmp);
    let median = depth[depth.len() / 2];
    assert!(median < 10.0, "near-field median depth {median} m");
    // A scaled street's depths and points are the street's, times the scale.
    let s = scaled[0];
    let rig = rigs[s as usize];
    let fr = SequenceRenderer::new(&c, s).render(0);
    // In pixels of disparity, with the metric baseline: the simulated error
    // has σ = 0.5 px, so 3 px is six σ; a point left in world units would be
    // be off by the world scale instead.
    let fb = rig.intrinsics.fx * rig.baseline;
    assert!(!fr.stereo.is_empty());
    for p in &fr.stereo {
        let (u, v) = rig.intrinsics.project(p.p);
        let gt = fr.left.depth[v.round() as usize * 256 + u.round() as usize] as f64;
        let error_px = (fb / p.p.z - fb / gt).abs();
        assert!(
            error_px < 3.0,
            "world scale {}: point at {} m, ground truth {gt} m ({error_px} px)",
            rig.world_scale,
            p.p.z
        );
    }
}

#[test]
fn sun_shadows_fall_where_the_light_ray_geometry_puts_them() {
    // A box floating over a flat ground, sun up and to the right: light
    // travels along (−0.5, 1, 0), so a point at height Δy above the ground
    // throws its shadow 0.5·Δy to the left. Box x ∈ [−0.5, 0.5], y ∈ [−2,
    // −1.5] (3.15–3.65 m above the ground at y = 1.65): its shadow covers
    // x ∈ [−2.325, −1.075] for z ∈ [9.5, 10.5].
    let lighting = Lighting {
        sun_dir: V3::new(0.5, -1.0, 0.0).normalize(),
        ..no_fog()
    };
    let scene = Scene {
        ground: Some(Ground::plain(1.65)),
        objects: vec![Object::aabb(
            V3::new(-0.5, -2.0, 9.5),
            V3::new(0.5, -1.5, 10.5),
            Material::flat([0.5, 0.5, 0.5]),
        )],
        lighting,
    };
    let map = ShadowMap::build(&scene, V3::new(-10.0, -3.0, 0.0), V3::new(10.0, 2.0, 30.0));
    let g = |x: f64, z: f64| map.visibility(V3::new(x, 1.65, z));
    for (x, z) in [(-1.7, 10.0), (-2.2, 9.7), (-1.2, 10.3)] {
        assert_eq!(g(x, z), 0.0, "({x}, {z}) should be in shadow");
    }
    for (x, z) in [
        (-0.8, 10.0),
        (-2.6, 10.0),
        (-1.7, 10.8),
        (-1.7, 9.2),
        (0.0, 10.0),
    ] {
        assert_eq!(g(x, z), 1.0, "({x}, {z}) should be lit");
    }
    // The lit top of the box does not shadow itself.
    assert_eq!(map.visibility(V3::new(0.0, -2.0, 10.0)), 1.0);
    // In the image, a shadowed ground pixel gets only the ambient light.
    let (w, h) = (160, 48);
    let k = Intrinsics::kitti_like(w, h);
    let spec = ViewSpec {
        pose: Pose::IDENTITY,
        intr: k,
        samples: 1,
        seed: [0; 4],
        depth: false,
    };
    let v = render_lit(&scene, &spec, Some(&map));
    let px = |x: f64, z: f64| {
        let (u, vv) = k.project(V3::new(x, 1.65, z));
        linear(v.rgb[(vv.round() as usize * w + u.round() as usize) * 3])
    };
    let (dark, lit) = (px(-1.7, 10.0), px(-1.7, 12.5));
    let l = &scene.lighting;
    let ambient = l.ambient as f64; // upward normal: full hemisphere term
    let sun = l.sun as f64 * l.sun_dir.y.abs();
    let want = ambient / (ambient + sun);
    assert!(
        (dark / lit - want).abs() < 0.03,
        "shadow/lit {} vs {want}",
        dark / lit
    );
}

/// What a ray hits first, by kind: vehicles, people, trees, or else.
#[derive(Clone, Copy, Debug, Default)]
struct ByKind {
    all: usize,
    vehicles: usize,
    people: usize,
    trees: usize,
}

impl ByKind {
    fn add(&mut self, pattern: &vopyd::synth::texture::Pattern) {
        use vopyd::synth::texture::Pattern;
        self.all += 1;
        match pattern {
            // World 1's car paint and glass; world 2's vehicle parts.
            Pattern::Paint | Pattern::Glass | Pattern::Vehicle { .. } | Pattern::Wheel { .. } => {
                self.vehicles += 1
            }
            Pattern::Fabric { .. } | Pattern::Head => self.people += 1,
            Pattern::Organic | Pattern::Leaves | Pattern::Bark => self.trees += 1,
            _ => {}
        }
    }

    fn sum(self, o: ByKind) -> ByKind {
        ByKind {
            all: self.all + o.all,
            vehicles: self.vehicles + o.vehicles,
            people: self.people + o.people,
            trees: self.trees + o.trees,
        }
    }

    fn objects(&self) -> usize {
        self.vehicles + self.people + self.trees
    }
}

/// What the mono VO points of the first `frames` frames of sequence `seq`
/// lie on, and what the pixels of those frames show (every 3rd pixel of
/// every 3rd row, with depth), by kind.
fn points_and_pixels_on_objects(c: &SynthConfig, seq: u64, frames: u64) -> (ByKind, ByKind) {
    let r = SequenceRenderer::new(c, seq);
    let k = r.rig.intrinsics;
    let (mut points, mut pixels) = (ByKind::default(), ByKind::default());
    for frame in 0..frames {
        let fr = r.render(frame);
        let scene = r.street.scene_at(frame);
        let pose = r.path.pose(frame);
        let all: Vec<u32> = (0..scene.objects.len() as u32).collect();
        let trace = |u: f64, v: f64| {
            let d = pose.r.apply(k.ray(u, v));
            vopyd::synth::render::trace(&scene, &all, pose.t, d)
        };
        for p in &fr.mono {
            let hit = trace(p.pixel.0 as f64, p.pixel.1 as f64).expect("a point has depth");
            points.add(&hit.material.pattern);
        }
        for v in (0..k.height).step_by(3) {
            for u in (0..k.width).step_by(3) {
                if let Some(hit) = trace(u as f64 + 0.5, v as f64 + 0.5) {
                    pixels.add(&hit.material.pattern);
                }
            }
        }
    }
    (points, pixels)
}

#[test]
fn world_2_objects_have_texture_and_so_vo_points() {
    // A real VO front end tracks corners wherever there is texture, so the
    // objects get points as densely as the rest of the street. World 1's
    // smooth crowns got them only along their outlines.
    let mut c = small_config(621, 188);
    c.frames = 2;
    let mut density = Vec::new();
    for world in [1, 2] {
        c.world = world;
        let (mut points, mut pixels) = (ByKind::default(), ByKind::default());
        for seq in 0..3 {
            let (p, q) = points_and_pixels_on_objects(&c, seq, c.frames);
            (points, pixels) = (points.sum(p), pixels.sum(q));
        }
        let share = |n: usize, of: usize| n as f64 / of.max(1) as f64;
        // Points per pixel on the objects, over points per pixel anywhere.
        let on = |n_points: usize, n_pixels: usize| {
            share(n_points, points.all) / share(n_pixels, pixels.all)
        };
        let (vehicles, trees, objects) = (
            on(points.vehicles, pixels.vehicles),
            on(points.trees, pixels.trees),
            on(points.objects(), pixels.objects()),
        );
        eprintln!(
            "world {world}: points {points:?}, pixels {pixels:?}; relative density on vehicles \
             {vehicles:.2}, trees {trees:.2}, all objects {objects:.2}"
        );
        density.push((vehicles, trees, objects));
    }
    // Measured: world 1 (1.11, 0.25, 0.82), world 2 (1.26, 1.99, 1.48).
    let (w1, w2) = (density[0], density[1]);
    assert!(
        w2.0 > 0.8 && w2.1 > 0.8,
        "world 2's vehicles and trees get points as densely as the street: {w2:?}"
    );
    assert!(
        w2.1 > 3.0 * w1.1,
        "leafy crowns, not smooth spheres: world 1 {w1:?}, world 2 {w2:?}"
    );
}

#[test]
fn resuming_in_another_world_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = small_config(64, 32);
    c.frames = 1;
    c.world = 1;
    generate(&c, dir.path(), &mut || {}).unwrap();
    c.world = 2;
    c.resume = true;
    let err = generate(&c, dir.path(), &mut || {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("world 1") && err.contains("--world 1"),
        "{err}"
    );
    // A config written before worlds existed counts as world 1.
    let path = dir.path().join("synth_config.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("world");
    std::fs::write(&path, json.to_string()).unwrap();
    assert_eq!(vopyd::synth::recorded_world(&path).unwrap(), Some(1));
    c.world = 1;
    generate(&c, dir.path(), &mut || {}).unwrap();
    c.world = 3;
    let err = generate(&c, dir.path(), &mut || {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("world 3 does not exist"), "{err}");
}

#[test]
fn degraded_ground_truth_scores_lower_the_more_detail_it_loses() {
    use vopyd::eval::ceiling::{evaluate_degraded_ground_truth, Degradation};
    let c = small_config(320, 96);
    let dir = tempfile::tempdir().unwrap();
    generate(&c, dir.path(), &mut || ()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let grid = vopyd::model::Shape::new(64, 128).unwrap();
    let score = |d: Degradation| {
        evaluate_degraded_ground_truth(&ds, grid, d, &mut || ())
            .unwrap()
            .boundary
    };
    let exact = score(Degradation::Exact);
    // The metric's own check: the ground truth finds all its edges (only
    // float rounding of 1/(1/d) could move a pixel across the 0.15 step).
    // Its precision is below 1 by definition: a ground-truth edge needs
    // both neighbours valid, while a predicted edge counts on any pixel of
    // valid ground truth, so the exact map's edges against sky (invalid,
    // scored as 80 m) find no ground-truth edge to match.
    assert!(exact.recall > 0.999, "{exact:?}");
    assert!(exact.precision > 0.8 && exact.precision <= 1.0, "{exact:?}");
    assert!(exact.edge_abs_rel < 1e-5, "{exact:?}");
    let f1 = |d| score(d).f1;
    let (half, quarter) = (f1(Degradation::Coarser(2)), f1(Degradation::Coarser(4)));
    let (blur3, blur6) = (f1(Degradation::Blurred(3.0)), f1(Degradation::Blurred(6.0)));
    assert!(
        exact.f1 > half && half > quarter && quarter > 0.0,
        "{} {half} {quarter}",
        exact.f1
    );
    assert!(
        exact.f1 > blur3 && blur3 > blur6 && blur6 > 0.0,
        "{blur3} {blur6}"
    );
    // A factor that does not divide the grid is refused by name.
    let err = evaluate_degraded_ground_truth(&ds, grid, Degradation::Coarser(3), &mut || ())
        .err()
        .unwrap();
    assert!(err.to_string().contains("1/3 of the 128x64 grid"), "{err}");
}
