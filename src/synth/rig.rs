//! The stereo rig and the vehicle's path.

use super::math::{Mat3, Pose, V3};
use super::rng::{tag, Rng};
use std::f64::consts::TAU;

/// KITTI's rectified colour-camera focal length at 1242 px width.
pub const KITTI_FX: f64 = 721.5377;
/// KITTI's principal point at 1242×375.
pub const KITTI_CX: f64 = 609.5593;
/// KITTI's principal point row at 1242×375.
pub const KITTI_CY: f64 = 172.854;
/// KITTI's stereo baseline of the colour cameras, rounded as the issue asks.
pub const BASELINE: f64 = 0.54;
/// Height of KITTI's cameras above the road.
pub const CAMERA_HEIGHT: f64 = 1.65;

/// Pinhole intrinsics of the rectified images. Pixel (i, j) has its centre
/// at image coordinates (u, v) = (i, j), the KITTI/OpenCV convention.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length in pixels, horizontal.
    pub fx: f64,
    /// Focal length in pixels, vertical.
    pub fy: f64,
    /// Principal point column.
    pub cx: f64,
    /// Principal point row.
    pub cy: f64,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl Intrinsics {
    /// KITTI's rectified intrinsics scaled to `width`×`height`: focal length
    /// and cx scale with the width (so the field of view stays KITTI's),
    /// cy with the height.
    pub fn kitti_like(width: usize, height: usize) -> Self {
        let s = width as f64 / 1242.0;
        Self {
            fx: KITTI_FX * s,
            fy: KITTI_FX * s,
            cx: KITTI_CX * s,
            cy: KITTI_CY * height as f64 / 375.0,
            width,
            height,
        }
    }

    /// Pixel coordinates of a camera-frame point (z > 0).
    pub fn project(&self, p: V3) -> (f64, f64) {
        (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// Camera-frame ray direction with z = 1 through image point (u, v).
    pub fn ray(&self, u: f64, v: f64) -> V3 {
        V3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

/// The vehicle's path: forward along the street at about 1 m per frame,
/// weaving gently in its lane (which gives the gentle yaw), with a little
/// pitch, roll and bounce from the suspension.
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// Lane centre (x in the street frame).
    pub lane_x: f64,
    /// Metres per frame.
    pub speed: f64,
    weave_amp: f64,
    weave_len: f64,
    weave_phase: f64,
    wobble: [(f64, f64, f64); 6],
}

impl Trajectory {
    /// Draws a path for sequence `seq` of run `seed`.
    pub fn generate(seed: u64, seq: u64, lane_x: f64) -> Self {
        let mut r = Rng::new(&[seed, seq, tag::PATH]);
        let mut wobble = [(0.0, 0.0, 0.0); 6];
        for w in wobble.iter_mut() {
            // (amplitude scale, period in frames, phase)
            *w = (r.range(0.5, 1.0), r.range(4.0, 25.0), r.range(0.0, TAU));
        }
        Self {
            lane_x,
            speed: r.range(0.85, 1.15),
            weave_amp: r.range(0.15, 0.45),
            weave_len: r.range(50.0, 120.0),
            weave_phase: r.range(0.0, TAU),
            wobble,
        }
    }

    /// A straight path without noise, for tests.
    pub fn straight(lane_x: f64, speed: f64) -> Self {
        Self {
            lane_x,
            speed,
            weave_amp: 0.0,
            weave_len: 100.0,
            weave_phase: 0.0,
            wobble: [(0.0, 1.0, 0.0); 6],
        }
    }

    /// Left camera-to-street pose at `frame`.
    pub fn pose(&self, frame: u64) -> Pose {
        let f = frame as f64;
        let z = self.speed * f;
        let k = TAU / self.weave_len;
        let x = self.lane_x + self.weave_amp * libm::sin(k * z + self.weave_phase);
        let yaw = libm::atan(self.weave_amp * k * libm::cos(k * z + self.weave_phase));
        let w = |i: usize| {
            let (a, p, ph) = self.wobble[i];
            a * libm::sin(TAU * f / p + ph)
        };
        // Radians: about 0.3° pitch and 0.2° roll, 1.5 cm bounce.
        let pitch = 0.004 * w(0) + 0.002 * w(1);
        let roll = 0.003 * w(2) + 0.0015 * w(3);
        let bounce = 0.01 * w(4) + 0.005 * w(5);
        Pose {
            r: Mat3::from_yaw_pitch_roll(yaw, pitch, roll),
            t: V3::new(x, bounce, z),
        }
    }
}

/// The right camera's pose given the left one: `baseline` metres along the
/// left camera's x axis, same orientation (rectified).
pub fn right_of(left: &Pose, baseline: f64) -> Pose {
    Pose {
        r: left.r,
        t: left.point(V3::new(baseline, 0.0, 0.0)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_size_gives_kitti_intrinsics() {
        let k = Intrinsics::kitti_like(1242, 375);
        assert_eq!(k.fx, KITTI_FX);
        assert_eq!(k.cx, KITTI_CX);
        assert_eq!(k.cy, KITTI_CY);
        let h = Intrinsics::kitti_like(621, 188);
        assert!((h.fx - KITTI_FX / 2.0).abs() < 1e-9);
    }

    #[test]
    fn path_moves_about_a_metre_per_frame_with_gentle_yaw() {
        let t = Trajectory::generate(3, 0, 1.8);
        for f in 0..200 {
            let (a, b) = (t.pose(f), t.pose(f + 1));
            let step = (b.t - a.t).length();
            assert!((0.8..1.2).contains(&step), "step {step}");
            // Forward axis within 3° of the street.
            let fwd = a.dir(V3::new(0.0, 0.0, 1.0));
            assert!(fwd.z > libm::cos(3f64.to_radians()));
        }
    }
}
