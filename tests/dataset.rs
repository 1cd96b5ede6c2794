//! `vopyd::dataset` on a recreated KITTI raw tree and on broken files.

use std::fs;
use std::path::Path;
use vopyd::dataset::{read_calib, read_points, read_poses, Dataset, DatasetError};

// The rectified entries of KITTI's 2011_09_26 calib_cam_to_cam.txt.
const KITTI_CALIB: &str = "calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";

fn write(path: &Path, bytes: &[u8]) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    fs::write(path, bytes).unwrap();
}

fn tiny_png(path: &Path, shade: u8) {
    let img = image::RgbImage::from_pixel(8, 4, image::Rgb([shade, 0, 255 - shade]));
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    img.save(path).unwrap();
}

fn depth_png(path: &Path, value: u16) {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(8, 4, |x, _| {
        image::Luma([if x == 0 { 0 } else { value }])
    });
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    img.save(path).unwrap();
}

/// A KITTI raw date folder with one drive of 7 frames; depth (as KITTI's
/// depth benchmark gives it) only from frame 5 on.
fn kitti_tree(root: &Path) {
    let date = root.join("2011_09_26");
    write(&date.join("calib_cam_to_cam.txt"), KITTI_CALIB.as_bytes());
    write(
        &date.join("calib_velo_to_cam.txt"),
        b"R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n",
    );
    let drive = date.join("2011_09_26_drive_0001_sync");
    for f in 0..7u8 {
        let n = format!("{f:010}");
        tiny_png(&drive.join(format!("image_02/data/{n}.png")), f * 10);
        tiny_png(&drive.join(format!("image_03/data/{n}.png")), f * 10 + 1);
        write(&drive.join(format!("velodyne_points/data/{n}.bin")), b"");
        if f >= 5 {
            depth_png(
                &drive.join(format!("proj_depth/groundtruth/image_02/{n}.png")),
                256 * 12 + 128,
            );
        }
    }
    write(
        &drive.join("image_02/timestamps.txt"),
        b"2011-09-26 13:02:25.964389445\n",
    );
    write(&drive.join("image_02/data/notes.txt"), b"not a frame");
    write(
        &drive.join("vo_mono/0000000003.txt"),
        b"# x y z\n1.5 -0.25 12\n\n0 0 7.5\n",
    );
}

#[test]
fn a_kitti_raw_tree_is_read_like_ours() {
    let dir = tempfile::tempdir().unwrap();
    kitti_tree(dir.path());
    let date = dir.path().join("2011_09_26");
    let drive = date.join("2011_09_26_drive_0001_sync");
    // Root above the date folder, the date folder, and the drive itself.
    for (root, name) in [
        (
            dir.path().to_path_buf(),
            "2011_09_26/2011_09_26_drive_0001_sync",
        ),
        (date.clone(), "2011_09_26_drive_0001_sync"),
        (drive.clone(), "2011_09_26_drive_0001_sync"),
    ] {
        let ds = Dataset::open(&root).unwrap();
        assert_eq!(ds.sequences.len(), 1);
        let s = &ds.sequences[0];
        assert_eq!(s.name, name);
        assert_eq!(s.frames, (0..7).collect::<Vec<u64>>());
        assert_eq!(s.calib_path, date.join("calib_cam_to_cam.txt"));
        assert_eq!(s.calib.fx, 721.5377);
        assert_eq!(s.calib.fy, 721.5377);
        assert_eq!(s.calib.cx, 609.5593);
        assert_eq!(s.calib.cy, 172.854);
        // KITTI's colour baseline: (44.85728 + 339.5242) / 721.5377.
        assert!(
            (s.calib.baseline - 0.532_725).abs() < 1e-5,
            "{}",
            s.calib.baseline
        );
        assert_eq!(s.calib.size, Some((1242, 375)));
        assert!(s.poses.is_none() && s.pose(0).is_none());
        let l = s.left(2).unwrap();
        assert_eq!((l.width(), l.height()), (8, 4));
        assert_eq!(l.get_pixel(3, 1).0, [20, 0, 235]);
        assert_eq!(s.right(2).unwrap().get_pixel(0, 0).0, [21, 0, 234]);
        assert!(s.gt_depth(0).unwrap().is_none());
        let d = s.gt_depth(5).unwrap().unwrap();
        assert_eq!(d.at(0, 0), 0.0);
        assert_eq!(d.at(3, 2), 12.5);
        assert!(s.vo_stereo(3).unwrap().is_none());
        assert_eq!(
            s.vo_mono(3).unwrap().unwrap(),
            vec![[1.5, -0.25, 12.0], [0.0, 0.0, 7.5]]
        );
        assert!(matches!(
            s.left(7),
            Err(DatasetError::FrameOutOfRange { .. })
        ));
    }
}

#[test]
fn depth_comes_from_kittis_separate_depth_tree() {
    let dir = tempfile::tempdir().unwrap();
    kitti_tree(dir.path());
    let depth_root = dir.path().join("data_depth_annotated");
    let d = depth_root.join("train/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02");
    depth_png(&d.join("0000000006.png"), 256 * 3);
    let ds = Dataset::open(&dir.path().join("2011_09_26"))
        .unwrap()
        .with_depth_root(&depth_root);
    let s = &ds.sequences[0];
    assert_eq!(s.depth_dir, d);
    assert!(
        s.gt_depth(5).unwrap().is_none(),
        "the drive's own depth is no longer used"
    );
    assert_eq!(s.gt_depth(6).unwrap().unwrap().at(1, 1), 3.0);
}

#[test]
fn several_drives_and_dates_are_listed_in_order() {
    let dir = tempfile::tempdir().unwrap();
    kitti_tree(dir.path());
    let other = dir.path().join("2011_09_28");
    write(&other.join("calib_cam_to_cam.txt"), KITTI_CALIB.as_bytes());
    for d in ["2011_09_28_drive_0002_sync", "2011_09_28_drive_0001_sync"] {
        tiny_png(&other.join(d).join("image_02/data/0000000000.png"), 1);
    }
    // KITTI odometry style: six digits, and JPEG-named files are listed too.
    let odo = dir.path().join("odometry/00");
    write(&odo.join("calib_cam_to_cam.txt"), KITTI_CALIB.as_bytes());
    for f in 0..2u8 {
        tiny_png(&odo.join(format!("image_02/data/{f:06}.png")), f);
        write(&odo.join(format!("vo_stereo/{f:06}.txt")), b"1 2 3\n");
    }
    let s = &Dataset::open(&odo).unwrap().sequences[0];
    assert_eq!(s.frames, vec![0, 1]);
    assert_eq!(s.vo_stereo(1).unwrap().unwrap(), vec![[1.0, 2.0, 3.0]]);
    assert!(s
        .left_path(1)
        .unwrap()
        .ends_with("image_02/data/000001.png"));
    assert!(s
        .right_path(1)
        .unwrap()
        .ends_with("image_03/data/000001.png"));

    let ds = Dataset::open(dir.path()).unwrap();
    let names: Vec<&str> = ds.sequences.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "2011_09_26/2011_09_26_drive_0001_sync",
            "2011_09_28/2011_09_28_drive_0001_sync",
            "2011_09_28/2011_09_28_drive_0002_sync",
            "odometry/00",
        ]
    );
    assert_eq!(ds.frame_count(), 11);
}

fn err_text(e: DatasetError) -> String {
    e.to_string()
}

#[test]
fn broken_files_give_errors_that_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("calib_cam_to_cam.txt");
    write(&p, b"P_rect_02: 7.2e2 0 600 0 0 7.2e2 170 0 0 0 1 0\n");
    let e = err_text(read_calib(&p).unwrap_err());
    assert!(
        e.contains("calib_cam_to_cam.txt") && e.contains("P_rect_03"),
        "{e}"
    );
    write(&p, b"P_rect_02: 7.2e2 0 600 zero 0 7.2e2 170 0 0 0 1 0\n");
    let e = err_text(read_calib(&p).unwrap_err());
    assert!(e.contains("line 1") && e.contains("zero"), "{e}");
    write(&p, b"P_rect_02: 7.2e2 0 600 0 0 7.2e2 170 0 0 0 1\n");
    assert!(err_text(read_calib(&p).unwrap_err()).contains("12 numbers"));
    // Cameras swapped: negative baseline.
    write(
        &p,
        b"P_rect_02: 7.2e2 0 600 -389 0 7.2e2 170 0 0 0 1 0\nP_rect_03: 7.2e2 0 600 0 0 7.2e2 170 0 0 0 1 0\n",
    );
    assert!(err_text(read_calib(&p).unwrap_err()).contains("right of camera 02"));

    let poses = dir.path().join("poses.txt");
    write(&poses, b"1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
    let e = err_text(read_poses(&poses).unwrap_err());
    assert!(
        e.contains("poses.txt") && e.contains("line 2") && e.contains("12 numbers"),
        "{e}"
    );

    let pts = dir.path().join("pts.txt");
    write(&pts, b"# header\n1 2 3\n4 5\n");
    let e = err_text(read_points(&pts).unwrap_err());
    assert!(e.contains("pts.txt") && e.contains("line 3"), "{e}");
    // Non-finite values parse, as in `vopyd infer`: rasterisation drops and counts them.
    write(&pts, b"1 2 nan\n");
    assert!(read_points(&pts).unwrap()[0][2].is_nan());
    let e = err_text(read_points(&dir.path().join("missing.txt")).unwrap_err());
    assert!(e.contains("missing.txt"), "{e}");

    // A sequence whose depth PNG is 8-bit, and whose image is garbage.
    let seq = dir.path().join("seq");
    write(&seq.join("calib_cam_to_cam.txt"), KITTI_CALIB.as_bytes());
    write(&seq.join("image_02/data/0000000000.png"), b"not a png");
    tiny_png(
        &seq.join("proj_depth/groundtruth/image_02/0000000000.png"),
        3,
    );
    let ds = Dataset::open(&seq).unwrap();
    let s = &ds.sequences[0];
    let e = err_text(s.left(0).unwrap_err());
    assert!(e.contains("0000000000.png"), "{e}");
    let e = err_text(s.gt_depth(0).unwrap_err());
    assert!(e.contains("16-bit"), "{e}");

    // No calibration anywhere.
    let lone = dir.path().join("lone/drive");
    tiny_png(&lone.join("image_02/data/0000000000.png"), 3);
    let e = err_text(Dataset::open(&lone).unwrap_err());
    assert!(
        e.contains("calib_cam_to_cam.txt") && e.contains("drive"),
        "{e}"
    );
    // Nothing at all.
    let empty = dir.path().join("empty");
    fs::create_dir_all(&empty).unwrap();
    assert!(err_text(Dataset::open(&empty).unwrap_err()).contains("no sequences"));
}
