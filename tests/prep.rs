//! Preprocessing: frame conversion and resizing, VO point parsing and rasterisation.

mod common;

use glam::{Mat4, Vec3};
use vopyd::model::Shape;
use vopyd::prep::{
    frame_to_tensor, parse_points, rasterize, resample_taps, FrameError, FrameView, Intrinsics,
    PixelFormat, PointsFrame, RasterStats,
};

const K: Intrinsics = Intrinsics {
    fx: 721.5377,
    fy: 721.5377,
    cx: 609.5593,
    cy: 172.854,
};
const CAM_W: usize = 1242;
const CAM_H: usize = 375;
const B: f32 = 0.54;

/// The camera-frame point at depth z that projects to pixel (u, v).
fn point_at(u: f32, v: f32, z: f32) -> Vec3 {
    Vec3::new((u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z)
}

fn raster(points: &[Vec3], frame: PointsFrame) -> (Vec<f32>, RasterStats) {
    let mut grid = Vec::new();
    let stats = rasterize(points, frame, &K, CAM_W, CAM_H, 128, 256, B, &mut grid);
    (grid, stats)
}

fn disparity_at_depth(z: f32) -> f32 {
    B * (K.fx / CAM_W as f32) / z
}

#[test]
fn points_at_the_frame_corners_land_in_the_corner_cells() {
    // Cell j = ⌊(u + ½)·256/1242⌋, i = ⌊(v + ½)·128/375⌋:
    // (0, 0) → (0, 0); (1241, 374) → (⌊255.90⌋, ⌊127.83⌋) = (255, 127);
    // (1241, 0) → (255, 0); (0, 374) → (0, 127).
    let cases = [
        ((0.0, 0.0), (0, 0)),
        ((1241.0, 374.0), (127, 255)),
        ((1241.0, 0.0), (0, 255)),
        ((0.0, 374.0), (127, 0)),
    ];
    for ((u, v), (i, j)) in cases {
        let (grid, stats) = raster(&[point_at(u, v, 10.0)], PointsFrame::Camera);
        assert_eq!(stats.used, 1, "pixel ({u}, {v})");
        let value = grid[i * 256 + j];
        let want = disparity_at_depth(10.0);
        assert!(
            (value - want).abs() < 1e-7,
            "pixel ({u}, {v}) → cell ({i}, {j}): {value} vs {want}"
        );
        assert_eq!(grid.iter().filter(|&&v| v > 0.0).count(), 1);
    }
    // 0.54 · 721.5377 / 1242 / 10 by hand.
    assert!((disparity_at_depth(10.0) - 0.031_371_2).abs() < 1e-6);
}

#[test]
fn a_cell_boundary_falls_between_camera_pixels() {
    // Cell 1 starts at u + ½ = 1242/256 = 4.8516, i.e. u = 4.3516.
    let (grid, _) = raster(&[point_at(4.30, 100.0, 10.0)], PointsFrame::Camera);
    let i = ((100.5f32) * 128.0 / 375.0) as usize;
    assert!(grid[i * 256] > 0.0);
    let (grid, _) = raster(&[point_at(4.40, 100.0, 10.0)], PointsFrame::Camera);
    assert!(grid[i * 256 + 1] > 0.0);
}

#[test]
fn the_nearest_point_of_a_cell_wins_in_any_order() {
    let near = point_at(600.0, 200.0, 5.0);
    let far = point_at(600.2, 200.2, 20.0);
    for order in [[near, far], [far, near]] {
        let (grid, stats) = raster(&order, PointsFrame::Camera);
        assert_eq!(stats.used, 2);
        assert_eq!(stats.cells, 1);
        let max = grid.iter().cloned().fold(0.0, f32::max);
        assert!((max - disparity_at_depth(5.0)).abs() < 1e-7);
    }
}

#[test]
fn every_kind_of_invalid_point_is_dropped_and_counted() {
    let points = [
        Vec3::new(f32::NAN, 0.0, 10.0),
        Vec3::new(0.0, f32::INFINITY, 10.0),
        Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(1.0, 1.0, -3.0),
        point_at(-0.6, 100.0, 10.0),   // left of the first cell
        point_at(1241.6, 100.0, 10.0), // right of the last
        point_at(300.0, -0.7, 10.0),   // above
        point_at(300.0, 374.8, 10.0),  // below
        point_at(300.0, 100.0, 10.0),  // the one good point
    ];
    let (grid, stats) = raster(&points, PointsFrame::Camera);
    assert_eq!(
        stats,
        RasterStats {
            used: 1,
            non_finite: 3,
            behind: 2,
            too_near: 0,
            outside: 4,
            cells: 1
        }
    );
    assert_eq!(stats.rejected(), 9);
    assert_eq!(grid.iter().filter(|&&v| v > 0.0).count(), 1);
}

#[test]
fn points_nearer_than_a_millimetre_are_rejected_as_too_near() {
    let good = point_at(300.0, 100.0, 10.0);
    // Finite and in front of the camera, but B·f/z would be inf or ~1e38.
    let tiny = [1e-40f32, 1e-30, 1e-10, 9.99e-4];
    let mut points: Vec<Vec3> = tiny.iter().map(|&z| Vec3::new(0.0, 0.0, z)).collect();
    points.push(good);
    // Exactly 1 mm is allowed, and lands where a pinhole puts it.
    let at_limit = point_at(600.0, 200.0, 1e-3);
    points.push(at_limit);
    let (grid, stats) = raster(&points, PointsFrame::Camera);
    assert_eq!(stats.too_near, 4, "{stats:?}");
    assert_eq!(stats.used, 2, "{stats:?}");
    assert_eq!(stats.rejected(), 4);
    assert!(
        grid.iter().all(|v| v.is_finite()),
        "a non-finite value in SD"
    );
    let max = grid.iter().cloned().fold(0.0f32, f32::max);
    assert!(
        (max - disparity_at_depth(1e-3)).abs() <= 1e-6 * max,
        "{max} vs {}",
        disparity_at_depth(1e-3)
    );
    // The same through a pose: a world point 0.1 mm in front of the camera.
    let t_cw = Mat4::from_translation(Vec3::new(0.0, 0.0, 1.0));
    let (grid, stats) = raster(
        &[Vec3::new(0.0, 0.0, -1.0 + 1e-4)],
        PointsFrame::World(t_cw),
    );
    assert_eq!(stats.too_near, 1, "{stats:?}");
    assert!(grid.iter().all(|&v| v == 0.0));
}

#[test]
fn world_points_go_through_the_pose() {
    // World-to-camera: rotate 90° about y, then shift 2 m along z.
    // A world point p maps to R·p + t.
    let t_cw = Mat4::from_translation(Vec3::new(0.0, 0.0, 2.0))
        * Mat4::from_rotation_y(std::f32::consts::FRAC_PI_2);
    let camera_point = point_at(300.0, 100.0, 12.0);
    let world_point = t_cw.inverse().transform_point3(camera_point);
    let (expected, _) = raster(&[camera_point], PointsFrame::Camera);
    let (got, stats) = raster(&[world_point], PointsFrame::World(t_cw));
    assert_eq!(stats.used, 1);
    assert!(common::max_abs_diff(&expected, &got) < 1e-6);
    // A point behind the camera once transformed is rejected as such.
    let behind = t_cw.inverse().transform_point3(Vec3::new(0.0, 0.0, -1.0));
    assert_eq!(raster(&[behind], PointsFrame::World(t_cw)).1.behind, 1);
}

#[test]
fn area_weights_by_hand() {
    // 3 → 2: output 0 covers [0, 1.5): 2/3 of pixel 0 and 1/3 of pixel 1.
    let taps = resample_taps(3, 2);
    assert_eq!(taps[0].start, 0);
    assert_eq!(taps[0].weights.len(), 2);
    assert!(
        (taps[0].weights[0] - 2.0 / 3.0).abs() < 1e-6
            && (taps[0].weights[1] - 1.0 / 3.0).abs() < 1e-6
    );
    assert_eq!(taps[1].start, 1);
    assert!(
        (taps[1].weights[0] - 1.0 / 3.0).abs() < 1e-6
            && (taps[1].weights[1] - 2.0 / 3.0).abs() < 1e-6
    );
    // 4 → 2: plain pairs.
    let taps = resample_taps(4, 2);
    assert_eq!(
        (taps[1].start, taps[1].weights.clone()),
        (2, vec![0.5, 0.5])
    );
    // Enlarging 2 → 4 is bilinear with half-pixel centres: 1, (¾, ¼), (¼, ¾), 1.
    let taps = resample_taps(2, 4);
    assert_eq!((taps[0].start, taps[0].weights.clone()), (0, vec![1.0]));
    assert_eq!(
        (taps[1].start, taps[1].weights.clone()),
        (0, vec![0.75, 0.25])
    );
    assert_eq!(
        (taps[2].start, taps[2].weights.clone()),
        (0, vec![0.25, 0.75])
    );
    assert_eq!((taps[3].start, taps[3].weights.clone()), (1, vec![1.0]));
    // Weights always sum to one.
    for (a, b) in [(1242, 512), (375, 256), (100, 64), (64, 100), (7, 7)] {
        for t in resample_taps(a, b) {
            assert!(
                (t.weights.iter().sum::<f32>() - 1.0).abs() < 1e-5,
                "{a}→{b}"
            );
        }
    }
}

/// A 192×96 gray ramp shrunk to 128×64 (ratio 1.5 both ways): each output is
/// the coverage-weighted mean of a 1.5×1.5 input area, computed here by hand
/// from the interval overlaps.
#[test]
fn area_resize_of_a_small_frame_against_hand_computed_means() {
    let (w, h) = (192usize, 96usize);
    let pixels: Vec<u8> = (0..h)
        .flat_map(|y| (0..w).map(move |x| ((x * 7 + y * 3) % 251) as u8))
        .collect();
    let frame = FrameView::new(&pixels, w, h, w, PixelFormat::Gray8).unwrap();
    let shape = Shape::new(64, 128).unwrap();
    let out = frame_to_tensor(&frame, shape);
    let weights_1d = |o: usize| -> Vec<(usize, f64)> {
        let (lo, hi) = (o as f64 * 1.5, o as f64 * 1.5 + 1.5);
        (lo.floor() as usize..hi.ceil() as usize)
            .map(|i| (i, (hi.min(i as f64 + 1.0) - lo.max(i as f64)) / 1.5))
            .collect()
    };
    for &(oy, ox) in &[(0usize, 0usize), (0, 1), (1, 1), (17, 40), (63, 127)] {
        let mut mean = 0.0;
        for (iy, wy) in weights_1d(oy) {
            for (ix, wx) in weights_1d(ox) {
                mean += wy * wx * pixels[iy * w + ix] as f64;
            }
        }
        for c in 0..3 {
            let got = out[(c * 64 + oy) * 128 + ox] as f64;
            assert!(
                (got - mean / 255.0).abs() < 1e-5,
                "({oy},{ox}) channel {c}: {got} vs {}",
                mean / 255.0
            );
        }
    }
    // Output (0, 0) by hand: pixels (0,0), (0,1), (1,0), (1,1) = 0, 7, 3, 10 with
    // weights 4/9, 2/9, 2/9, 1/9 → (0·4 + 7·2 + 3·2 + 10·1)/9 = 30/9.
    assert!((out[0] as f64 - 30.0 / 9.0 / 255.0).abs() < 1e-6);
}

#[test]
fn stride_and_every_pixel_format_give_the_same_tensor() {
    let (w, h) = (150usize, 70usize);
    let rgb: Vec<[u8; 3]> = common::random_values(w * h * 3, 5)
        .chunks(3)
        .map(|c| {
            [
                ((c[0] + 1.0) * 127.0) as u8,
                ((c[1] + 1.0) * 127.0) as u8,
                ((c[2] + 1.0) * 127.0) as u8,
            ]
        })
        .collect();
    let shape = Shape::new(64, 128).unwrap();
    let encode = |format: PixelFormat, pad: usize| -> (Vec<u8>, usize) {
        let bpp = format.bytes_per_pixel();
        let stride = w * bpp + pad;
        let mut data = vec![0xAB; stride * h]; // padding bytes are garbage
        for y in 0..h {
            for x in 0..w {
                let [r, g, b] = rgb[y * w + x];
                let px: Vec<u8> = match format {
                    PixelFormat::Rgb8 => vec![r, g, b],
                    PixelFormat::Bgr8 => vec![b, g, r],
                    PixelFormat::Rgba8 => vec![r, g, b, 7],
                    PixelFormat::Bgra8 => vec![b, g, r, 7],
                    PixelFormat::Gray8 => vec![g],
                };
                data[y * stride + x * bpp..][..bpp].copy_from_slice(&px);
            }
        }
        (data, stride)
    };
    let (base, stride) = encode(PixelFormat::Rgb8, 0);
    let reference = frame_to_tensor(
        &FrameView::new(&base, w, h, stride, PixelFormat::Rgb8).unwrap(),
        shape,
    );
    for format in [
        PixelFormat::Rgb8,
        PixelFormat::Bgr8,
        PixelFormat::Rgba8,
        PixelFormat::Bgra8,
    ] {
        for pad in [0, 13] {
            let (data, stride) = encode(format, pad);
            let t = frame_to_tensor(&FrameView::new(&data, w, h, stride, format).unwrap(), shape);
            assert_eq!(t, reference, "{format:?} with {pad} bytes of row padding");
        }
    }
    // Gray: three identical channels, equal to the green channel's resize.
    let (gray, stride) = encode(PixelFormat::Gray8, 5);
    let t = frame_to_tensor(
        &FrameView::new(&gray, w, h, stride, PixelFormat::Gray8).unwrap(),
        shape,
    );
    let plane = 64 * 128;
    assert_eq!(&t[..plane], &t[plane..2 * plane]);
    assert_eq!(&t[..plane], &t[2 * plane..]);
    assert_eq!(&t[..plane], &reference[plane..2 * plane]);
    // Values are in [0, 1].
    assert!(reference.iter().all(|v| (0.0..=1.0).contains(v)));
    // Codes round-trip.
    for f in PixelFormat::ALL {
        assert_eq!(PixelFormat::from_code(f as u32), Some(f));
    }
    assert_eq!(PixelFormat::from_code(0), None);
    assert_eq!(PixelFormat::from_code(6), None);
}

#[test]
fn constant_frames_stay_constant_when_enlarged_or_shrunk() {
    for (w, h) in [(1242usize, 375usize), (320, 200), (513, 256)] {
        let data = vec![200u8; w * h * 3];
        let t = frame_to_tensor(
            &FrameView::new(&data, w, h, w * 3, PixelFormat::Rgb8).unwrap(),
            Shape::default(),
        );
        assert!(
            t.iter().all(|v| (v - 200.0 / 255.0).abs() < 1e-5),
            "{w}x{h}"
        );
    }
}

#[test]
fn malformed_frames_are_rejected_with_the_reason() {
    let data = vec![0u8; 100];
    assert_eq!(
        FrameView::new(&data, 0, 4, 30, PixelFormat::Rgb8).unwrap_err(),
        FrameError::Empty {
            width: 0,
            height: 4
        }
    );
    let err = FrameView::new(&data, 10, 3, 29, PixelFormat::Rgb8).unwrap_err();
    assert_eq!(
        err,
        FrameError::StrideTooSmall {
            stride: 29,
            min: 30,
            format: PixelFormat::Rgb8
        }
    );
    assert!(err.to_string().contains("stride 29"));
    // 4 rows of stride 30 need 3·30 + 30 = 120 bytes.
    let err = FrameView::new(&data, 10, 4, 30, PixelFormat::Rgb8).unwrap_err();
    assert_eq!(
        err,
        FrameError::TooShort {
            got: 100,
            need: 120,
            height: 4,
            stride: 30
        }
    );
    // The last row may be unpadded.
    assert!(FrameView::new(&data, 10, 3, 35, PixelFormat::Rgb8).is_ok());
}

#[test]
fn points_files_allow_comments_commas_and_blank_lines() {
    let text = "# x y z\n1 2 3\n\n  4.5,-1e-1, 7 # trailing comment\n8\t9 10\n";
    let points = parse_points(text, "pts.txt").unwrap();
    assert_eq!(
        points,
        vec![
            Vec3::new(1.0, 2.0, 3.0),
            Vec3::new(4.5, -0.1, 7.0),
            Vec3::new(8.0, 9.0, 10.0)
        ]
    );
    assert!(parse_points("", "empty").unwrap().is_empty());
}

#[test]
fn a_malformed_points_line_is_an_error_naming_the_line() {
    let err = parse_points("1 2 3\n# fine\n4 5\n", "pts.txt").unwrap_err();
    assert_eq!(err.line, 3);
    assert_eq!(
        err.to_string(),
        "pts.txt:3: expected three numbers `x y z`, found 2 fields in \"4 5\""
    );
    let err = parse_points("1 2 3\n1 two 3\n", "pts.txt").unwrap_err();
    assert_eq!(err.line, 2);
    assert!(err.to_string().contains("\"two\" is not a number"));
    assert_eq!(parse_points("1 2 3 4\n", "p").unwrap_err().line, 1);
}

#[test]
fn intrinsics_are_parsed_and_validated() {
    let k = Intrinsics::parse("721.5,721.5,609.6,172.9").unwrap();
    assert_eq!(
        k,
        Intrinsics {
            fx: 721.5,
            fy: 721.5,
            cx: 609.6,
            cy: 172.9
        }
    );
    assert!(Intrinsics::parse("1,2,3")
        .unwrap_err()
        .contains("exactly four"));
    assert!(Intrinsics::parse("a,2,3,4")
        .unwrap_err()
        .contains("FX,FY,CX,CY"));
    assert!(Intrinsics::parse("-1,2,3,4")
        .unwrap_err()
        .contains("positive"));
    assert!(Intrinsics::parse("0,2,3,4")
        .unwrap_err()
        .contains("positive"));
    assert!(Intrinsics::parse("inf,2,3,4")
        .unwrap_err()
        .contains("positive and finite"));
}

/// A KITTI-sized colour frame (1242×375, BGRA with row padding) shrunk to
/// 256×128: each sampled output is the separable area mean, summed here in
/// f64 from [`resample_taps`] (checked by hand above), per channel.
#[test]
fn kitti_sized_colour_resize_against_separable_means_in_f64() {
    let (w, h, pad) = (1242usize, 375usize, 8usize);
    let stride = w * 4 + pad;
    let value = |x: usize, y: usize, c: usize| ((x * 13 + y * 29 + c * 71) % 256) as u8;
    let mut data = vec![0xCDu8; stride * h];
    for y in 0..h {
        for x in 0..w {
            let px = [value(x, y, 2), value(x, y, 1), value(x, y, 0), 9];
            data[y * stride + x * 4..][..4].copy_from_slice(&px);
        }
    }
    let frame = FrameView::new(&data, w, h, stride, PixelFormat::Bgra8).unwrap();
    let shape = Shape::new(128, 256).unwrap();
    let out = frame_to_tensor(&frame, shape);
    let (tx, ty) = (resample_taps(w, 256), resample_taps(h, 128));
    for &(oy, ox) in &[(0usize, 0usize), (5, 200), (64, 128), (127, 255), (100, 3)] {
        for c in 0..3 {
            let mut mean = 0.0f64;
            for (i, wy) in ty[oy].weights.iter().enumerate() {
                for (j, wx) in tx[ox].weights.iter().enumerate() {
                    let px = value(tx[ox].start + j, ty[oy].start + i, c) as f64;
                    mean += *wy as f64 * *wx as f64 * px;
                }
            }
            let got = out[(c * 128 + oy) * 256 + ox] as f64;
            assert!(
                (got - mean / 255.0).abs() < 1e-5,
                "({oy},{ox}) channel {c}: {got} vs {}",
                mean / 255.0
            );
        }
    }
}
