//! Small f64 vector and rigid-transform types for the renderer.
//!
//! The renderer keeps its own scalar maths instead of glam so that every
//! operation is a plain IEEE-754 add, multiply, divide or square root in a
//! fixed order: SIMD lane layouts or fused multiply-adds would otherwise make
//! x86_64 and aarch64 disagree in the last bit, and the output must be
//! byte-identical on both.

use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector in metres (or a direction).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V3 {
    /// Right (camera frame) or across the street (world frame).
    pub x: f64,
    /// Down.
    pub y: f64,
    /// Forward (camera frame) or along the street (world frame).
    pub z: f64,
}

impl V3 {
    /// Builds a vector from its components.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }

    /// Dot product.
    pub fn dot(self, o: V3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// Cross product.
    pub fn cross(self, o: V3) -> V3 {
        V3::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    /// Euclidean length.
    pub fn length(self) -> f64 {
        self.dot(self).sqrt()
    }

    /// Unit vector in the same direction (zero stays zero).
    pub fn normalize(self) -> V3 {
        let l = self.length();
        if l > 0.0 {
            self * (1.0 / l)
        } else {
            self
        }
    }

    /// Component-wise minimum.
    pub fn min(self, o: V3) -> V3 {
        V3::new(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }

    /// Component-wise maximum.
    pub fn max(self, o: V3) -> V3 {
        V3::new(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }
}

impl Add for V3 {
    type Output = V3;
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl Sub for V3 {
    type Output = V3;
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl Mul<f64> for V3 {
    type Output = V3;
    fn mul(self, s: f64) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
}

impl Neg for V3 {
    type Output = V3;
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}

/// A 3×3 matrix stored by rows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mat3 {
    /// Rows of the matrix.
    pub m: [[f64; 3]; 3],
}

impl Mat3 {
    /// The identity.
    pub const IDENTITY: Mat3 = Mat3 {
        m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };

    /// Rotation about the y (down) axis: positive yaw turns the forward axis
    /// towards +x (to the right).
    pub fn rot_y(a: f64) -> Mat3 {
        let (s, c) = (libm::sin(a), libm::cos(a));
        Mat3 {
            m: [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        }
    }

    /// Rotation about the x (right) axis: pitch.
    pub fn rot_x(a: f64) -> Mat3 {
        let (s, c) = (libm::sin(a), libm::cos(a));
        Mat3 {
            m: [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        }
    }

    /// Rotation about the z (forward) axis: roll.
    pub fn rot_z(a: f64) -> Mat3 {
        let (s, c) = (libm::sin(a), libm::cos(a));
        Mat3 {
            m: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// Camera-to-world rotation for a vehicle heading: yaw, then pitch, then roll.
    pub fn from_yaw_pitch_roll(yaw: f64, pitch: f64, roll: f64) -> Mat3 {
        Mat3::rot_y(yaw)
            .mul(&Mat3::rot_x(pitch))
            .mul(&Mat3::rot_z(roll))
    }

    /// Matrix product `self · o`.
    pub fn mul(&self, o: &Mat3) -> Mat3 {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.m[i][0] * o.m[0][j] + self.m[i][1] * o.m[1][j] + self.m[i][2] * o.m[2][j];
            }
        }
        Mat3 { m: r }
    }

    /// Matrix–vector product.
    pub fn apply(&self, v: V3) -> V3 {
        let m = &self.m;
        V3::new(
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        )
    }

    /// Transpose, which is the inverse for a rotation.
    pub fn transpose(&self) -> Mat3 {
        let m = &self.m;
        Mat3 {
            m: [
                [m[0][0], m[1][0], m[2][0]],
                [m[0][1], m[1][1], m[2][1]],
                [m[0][2], m[1][2], m[2][2]],
            ],
        }
    }
}

/// A rigid transform mapping points of one frame into another: `p' = r·p + t`.
///
/// Camera poses are camera-to-world, as in the KITTI odometry `poses.txt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation.
    pub r: Mat3,
    /// Translation (the camera centre for a camera-to-world pose).
    pub t: V3,
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        r: Mat3::IDENTITY,
        t: V3::new(0.0, 0.0, 0.0),
    };

    /// Maps a point.
    pub fn point(&self, p: V3) -> V3 {
        self.r.apply(p) + self.t
    }

    /// Maps a direction (rotation only).
    pub fn dir(&self, d: V3) -> V3 {
        self.r.apply(d)
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -rt.apply(self.t),
        }
    }

    /// Composition `self ∘ o` (apply `o` first).
    pub fn then_after(&self, o: &Pose) -> Pose {
        Pose {
            r: self.r.mul(&o.r),
            t: self.r.apply(o.t) + self.t,
        }
    }

    /// The 12 numbers of a KITTI odometry pose line: the 3×4 matrix by rows.
    pub fn to_kitti(&self) -> [f64; 12] {
        let m = &self.r.m;
        [
            m[0][0], m[0][1], m[0][2], self.t.x, m[1][0], m[1][1], m[1][2], self.t.y, m[2][0],
            m[2][1], m[2][2], self.t.z,
        ]
    }
}

/// `x.floor()` without the libm call: x86_64's baseline has no rounding
/// instruction, so std's floor is a function call, and the textures take
/// millions of them per frame. Exact (and so identical everywhere) for
/// |x| < 2^52; larger values and NaN fall back to std.
#[inline]
pub fn floor(x: f64) -> f64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        let t = x as i64 as f64;
        if t > x {
            t - 1.0
        } else {
            t
        }
    } else {
        x.floor()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn floor_matches_std() {
        for &x in &[
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999,
            -2.000_001,
            1e15 + 0.5,
            -1e17,
            7e300,
        ] {
            assert_eq!(super::floor(x), x.floor(), "{x}");
        }
        assert!(super::floor(f64::NAN).is_nan());
    }
}
