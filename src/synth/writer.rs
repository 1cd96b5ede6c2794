//! Files of the KITTI raw layout: PNG images, KITTI depth PNGs, the
//! `calib_cam_to_cam.txt` format, odometry poses and points as text.

use super::math::Pose;
use super::rig::Intrinsics;
use super::vo::VoPoint;
use super::SynthError;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Creates `path`'s parent folders and writes `bytes` to it.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let mut f = std::fs::File::create(path).map_err(io_err(path))?;
    f.write_all(bytes).map_err(io_err(path))
}

fn png(
    data: &[u8],
    w: usize,
    h: usize,
    color: ExtendedColorType,
) -> Result<Vec<u8>, image::ImageError> {
    // Fast (fdeflate) encodes ten times quicker than the default level for
    // files about 13% larger: with it, writing is a small part of a frame.
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(data, w as u32, h as u32, color)?;
    Ok(out)
}

/// Writes an 8-bit RGB PNG.
pub fn write_rgb_png(path: &Path, rgb: &[u8], w: usize, h: usize) -> Result<(), SynthError> {
    let bytes = png(rgb, w, h, ExtendedColorType::Rgb8).map_err(|source| SynthError::Png {
        path: path.to_path_buf(),
        source,
    })?;
    write_file(path, &bytes)
}

/// KITTI depth encoding of one value: metres × 256 rounded, 0 = invalid.
/// Depths that do not fit in 16 bits (beyond 255.99 m) are written invalid
/// rather than clipped, so no pixel claims a wrong depth.
pub fn kitti_depth_code(z: f32) -> u16 {
    if z.is_nan() || z <= 0.0 {
        return 0;
    }
    let v = (z as f64 * 256.0 + 0.5).floor();
    if !(1.0..65536.0).contains(&v) {
        0
    } else {
        v as u16
    }
}

/// Writes a KITTI depth PNG (16-bit grayscale, metres × 256, 0 = invalid).
pub fn write_depth_png(path: &Path, depth: &[f32], w: usize, h: usize) -> Result<(), SynthError> {
    // PNG stores 16-bit samples big-endian; the encoder takes native-endian
    // bytes for L16, so go through u16s.
    let mut bytes = Vec::with_capacity(depth.len() * 2);
    for &z in depth {
        bytes.extend_from_slice(&kitti_depth_code(z).to_ne_bytes());
    }
    let enc = png(&bytes, w, h, ExtendedColorType::L16).map_err(|source| SynthError::Png {
        path: path.to_path_buf(),
        source,
    })?;
    write_file(path, &enc)
}

/// C's `%.6e`, the number format of KITTI's calibration files.
pub fn fmt_e(x: f64) -> String {
    let s = format!("{:.6e}", x);
    let (mant, exp) = s.split_once('e').unwrap_or((&s, "0"));
    let e: i32 = exp.parse().unwrap_or(0);
    format!("{mant}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
}

fn line(out: &mut String, key: &str, vals: &[f64]) {
    let v: Vec<String> = vals.iter().map(|&x| fmt_e(x)).collect();
    let _ = writeln!(out, "{key}: {}", v.join(" "));
}

/// The text of a `calib_cam_to_cam.txt` for a rectified rig whose left
/// colour camera (02) is the reference: P_rect_02 has no translation and
/// P_rect_03 has −fx·B. Cameras 00/01 (KITTI's grey pair) are written equal
/// to 02/03 so tools that read them find consistent values.
pub fn calib_text(k: &Intrinsics, baseline: f64) -> String {
    let mut out = String::new();
    out.push_str("calib_time: 01-Jan-2026 00:00:00\n");
    line(&mut out, "corner_dist", &[9.95e-2]);
    let kk = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
    let ident = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for cam in 0..4 {
        let right = cam % 2 == 1;
        let tx = if right { -k.fx * baseline } else { 0.0 };
        let size = [k.width as f64, k.height as f64];
        line(&mut out, &format!("S_{cam:02}"), &size);
        line(&mut out, &format!("K_{cam:02}"), &kk);
        line(&mut out, &format!("D_{cam:02}"), &[0.0; 5]);
        line(&mut out, &format!("R_{cam:02}"), &ident);
        line(
            &mut out,
            &format!("T_{cam:02}"),
            &[if right { -baseline } else { 0.0 }, 0.0, 0.0],
        );
        line(&mut out, &format!("S_rect_{cam:02}"), &size);
        line(&mut out, &format!("R_rect_{cam:02}"), &ident);
        line(
            &mut out,
            &format!("P_rect_{cam:02}"),
            &[
                k.fx, 0.0, k.cx, tx, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
        );
    }
    out
}

/// KITTI odometry poses: one camera-to-world 3×4 matrix per line, by rows.
pub fn poses_text(poses: &[Pose]) -> String {
    let mut out = String::new();
    for p in poses {
        let v: Vec<String> = p.to_kitti().iter().map(|&x| fmt_e(x)).collect();
        let _ = writeln!(out, "{}", v.join(" "));
    }
    out
}

/// A points file: a `#` header, then `x y z` per line in metres.
pub fn points_text(header: &str, points: &[VoPoint]) -> String {
    let mut out = String::new();
    for l in header.lines() {
        let _ = writeln!(out, "# {l}");
    }
    for p in points {
        let _ = writeln!(out, "{:.4} {:.4} {:.4}", p.p.x, p.p.y, p.p.z);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fmt_e_matches_c() {
        assert_eq!(fmt_e(721.5377), "7.215377e+02");
        assert_eq!(fmt_e(-0.0054), "-5.400000e-03");
        assert_eq!(fmt_e(0.0), "0.000000e+00");
    }

    #[test]
    fn depth_codes() {
        assert_eq!(kitti_depth_code(0.0), 0);
        assert_eq!(kitti_depth_code(f32::NAN), 0);
        assert_eq!(kitti_depth_code(10.0), 2560);
        assert_eq!(kitti_depth_code(300.0), 0);
    }
}
