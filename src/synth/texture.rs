//! Procedural textures: value noise at several scales, bricks, windows,
//! asphalt, paving slabs and the random patterns of the clutter.
//!
//! Stereo matching and the network both need texture on every surface, and
//! a procedural one costs no assets and has no repetition. Everything is
//! evaluated from surface coordinates in metres, so a wall looks the same
//! from both cameras and from every frame.

use super::math::{floor, V3};
use super::rng::mix64;

/// Linear RGB in [0, 1].
pub type Rgb = [f32; 3];

fn lattice(ix: i64, iy: i64, iz: i64, seed: u64) -> f64 {
    let h = mix64(
        (ix as u64).wrapping_mul(0x8da6_b343)
            ^ (iy as u64).wrapping_mul(0xd816_3841)
            ^ (iz as u64).wrapping_mul(0xcb1a_b31f)
            ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// 2-D value noise in [0, 1] with unit lattice spacing.
pub fn noise2(x: f64, y: f64, seed: u64) -> f64 {
    let (fx, fy) = (floor(x), floor(y));
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (smooth(x - fx), smooth(y - fy));
    let a = lattice(ix, iy, 0, seed);
    let b = lattice(ix + 1, iy, 0, seed);
    let c = lattice(ix, iy + 1, 0, seed);
    let d = lattice(ix + 1, iy + 1, 0, seed);
    let ab = a + (b - a) * tx;
    let cd = c + (d - c) * tx;
    ab + (cd - ab) * ty
}

/// 3-D value noise in [0, 1] with unit lattice spacing.
pub fn noise3(p: V3, seed: u64) -> f64 {
    let (fx, fy, fz) = (floor(p.x), floor(p.y), floor(p.z));
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let (tx, ty, tz) = (smooth(p.x - fx), smooth(p.y - fy), smooth(p.z - fz));
    let mut v = [0.0; 2];
    for (k, vk) in v.iter_mut().enumerate() {
        let z = iz + k as i64;
        let a = lattice(ix, iy, z, seed);
        let b = lattice(ix + 1, iy, z, seed);
        let c = lattice(ix, iy + 1, z, seed);
        let d = lattice(ix + 1, iy + 1, z, seed);
        let ab = a + (b - a) * tx;
        let cd = c + (d - c) * tx;
        *vk = ab + (cd - ab) * ty;
    }
    v[0] + (v[1] - v[0]) * tz
}

/// Fractal sum of 2-D noise: `octaves` scales, each twice as fine and half
/// as strong; result in [0, 1].
pub fn fbm2(x: f64, y: f64, octaves: u32, seed: u64) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * noise2(x * f, y * f, seed.wrapping_add(o as u64));
        norm += amp;
        amp *= 0.5;
        f *= 2.03; // not exactly 2 so octaves do not line up on lattice points
    }
    sum / norm
}

/// Fractal sum of 3-D noise in [0, 1].
pub fn fbm3(p: V3, octaves: u32, seed: u64) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * noise3(p * f, seed.wrapping_add(o as u64));
        norm += amp;
        amp *= 0.5;
        f *= 2.03;
    }
    sum / norm
}

fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    let t = t.clamp(0.0, 1.0) as f32;
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(a: Rgb, s: f64) -> Rgb {
    let s = s as f32;
    [a[0] * s, a[1] * s, a[2] * s]
}

fn frac(x: f64) -> f64 {
    x - floor(x)
}

/// Where on a surface a ray landed, in the coordinates textures use.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    /// 2-D surface coordinates in metres (along a wall and up, across and
    /// along the road, ...).
    pub uv: (f64, f64),
    /// The point in the object's own frame, for solid textures.
    pub local: V3,
    /// Distance from the camera in metres, to fade out detail finer than a
    /// pixel (otherwise it only adds aliasing noise).
    pub footprint: f64,
}

/// How a surface is coloured.
#[derive(Clone, Copy, Debug)]
pub enum Pattern {
    /// One colour; for tests that need exact coverage.
    Flat,
    /// Asphalt: fine grain over large blotches.
    Asphalt,
    /// Paving slabs of `size` metres with joints.
    Slabs {
        /// Slab edge length in metres.
        size: f64,
    },
    /// Bricks with mortar, and windows on a grid of floors.
    Facade {
        /// Height of one floor in metres.
        floor: f64,
        /// Horizontal window pitch in metres.
        pitch: f64,
        /// Window width as a fraction of the pitch.
        win_w: f64,
        /// Window height as a fraction of the floor.
        win_h: f64,
        /// Plaster (smooth, noisy) instead of bricks.
        plaster: bool,
    },
    /// Tree bark or foliage: solid noise with strong contrast.
    Organic,
    /// Car paint with a dark lower band and a little noise.
    Paint,
    /// Glass: dark, with soft reflections.
    Glass,
    /// Stripes, checks or blobs in two random colours (FlyingThings-style).
    Clutter {
        /// Which of the patterns, 0..3.
        kind: u8,
        /// Feature size in metres.
        size: f64,
    },
    /// A road sign face: a coloured disc with a white ring.
    Sign,
}

/// A surface's look: two colours and a pattern that mixes them.
#[derive(Clone, Copy, Debug)]
pub struct Material {
    /// Main colour (linear RGB).
    pub base: Rgb,
    /// Second colour (mortar, window glass, the other clutter colour, ...).
    pub alt: Rgb,
    /// How the two are mixed.
    pub pattern: Pattern,
    /// Seed of the noise, so that two walls do not look alike.
    pub seed: u64,
}

impl Material {
    /// A plain colour.
    pub fn flat(base: Rgb) -> Self {
        Self {
            base,
            alt: base,
            pattern: Pattern::Flat,
            seed: 0,
        }
    }

    /// Colour of the surface at a point.
    pub fn albedo(&self, sp: &SurfacePoint) -> Rgb {
        let (u, v) = sp.uv;
        let s = self.seed;
        // Detail finer than about a pixel at this distance averages out in
        // the anti-aliasing anyway; fading it keeps K=4 images clean.
        let fine = (1.0 - sp.footprint / 60.0).clamp(0.0, 1.0);
        match self.pattern {
            Pattern::Flat => self.base,
            Pattern::Asphalt => {
                let blotch = fbm2(u * 0.35, v * 0.35, 3, s);
                let grain = noise2(u * 9.0, v * 9.0, s + 11);
                let mut c = mix(self.base, self.alt, blotch);
                c = scale(c, 0.75 + 0.5 * (0.5 + (grain - 0.5) * fine));
                c
            }
            Pattern::Slabs { size } => {
                let (a, b) = (frac(u / size), frac(v / size));
                let joint = a < 0.04 || b < 0.04;
                let cell = noise2(floor(u / size) * 7.1, floor(v / size) * 3.3, s);
                let n = fbm2(u * 3.0, v * 3.0, 3, s + 5);
                if joint {
                    scale(self.alt, 0.8 + 0.3 * n)
                } else {
                    scale(self.base, 0.8 + 0.25 * cell + 0.25 * (n - 0.5) * fine)
                }
            }
            Pattern::Facade {
                floor: storey,
                pitch,
                win_w,
                win_h,
                plaster,
            } => {
                let fu = frac(u / pitch);
                let fv = frac(v / storey);
                let ground_floor = v < storey;
                let in_win = (fu - 0.5).abs() < win_w * 0.5
                    && (fv - 0.55).abs() < win_h * 0.5
                    && !(ground_floor && fu > 0.5 + win_w * 0.3);
                if in_win {
                    let lit = noise2(floor(u / pitch) * 3.7, floor(v / storey) * 5.3, s);
                    let refl = fbm2(u * 0.7, v * 0.2, 2, s + 3);
                    let glass = mix(self.alt, [0.55, 0.6, 0.65], refl * 0.6);
                    let frame = (fu - 0.5).abs() > win_w * 0.5 - 0.03
                        || (fv - 0.55).abs() > win_h * 0.5 - 0.04
                        || (fu - 0.5).abs() < 0.01;
                    if frame {
                        [0.75, 0.75, 0.72]
                    } else if lit > 0.85 {
                        [0.9, 0.8, 0.5]
                    } else {
                        glass
                    }
                } else if plaster {
                    let n = fbm2(u * 1.3, v * 1.3, 4, s);
                    scale(self.base, 0.75 + 0.5 * n)
                } else {
                    // Running bond: every other course shifted by half a brick.
                    let (bw, bh) = (0.24, 0.075);
                    let row = floor(v / bh);
                    let shift = if row as i64 % 2 == 0 { 0.0 } else { 0.5 };
                    let bu = u / bw + shift;
                    let mortar = frac(bu) < 0.06 || frac(v / bh) < 0.12;
                    let tone = noise2(floor(bu) * 1.7, row * 2.9, s);
                    let dirt = fbm2(u * 0.5, v * 0.5, 3, s + 9);
                    let c = if mortar && fine > 0.3 {
                        self.alt
                    } else {
                        scale(self.base, 0.8 + 0.35 * tone * fine.max(0.3))
                    };
                    scale(c, 0.7 + 0.5 * dirt)
                }
            }
            Pattern::Organic => {
                let n = fbm3(sp.local * 2.5, 4, s);
                let m = noise3(sp.local * 9.0, s + 1);
                mix(self.base, self.alt, n * 1.4 - 0.2 + (m - 0.5) * 0.4 * fine)
            }
            Pattern::Paint => {
                let n = fbm2(u * 2.0, v * 2.0, 3, s);
                let c = if v < 0.25 {
                    [0.04, 0.04, 0.04]
                } else {
                    self.base
                };
                scale(c, 0.85 + 0.3 * n)
            }
            Pattern::Glass => {
                let n = fbm2(u * 0.8, v * 1.6, 3, s);
                mix(self.base, self.alt, n)
            }
            Pattern::Clutter { kind, size } => {
                let t = match kind {
                    0 => {
                        if frac((u + 0.3 * v) / size) < 0.5 {
                            0.0
                        } else {
                            1.0
                        }
                    }
                    1 => {
                        let a = frac(u / size) < 0.5;
                        let b = frac(v / size) < 0.5;
                        if a != b {
                            0.0
                        } else {
                            1.0
                        }
                    }
                    2 => {
                        if fbm3(sp.local * (1.0 / size), 3, s) > 0.5 {
                            1.0
                        } else {
                            0.0
                        }
                    }
                    _ => fbm3(sp.local * (2.0 / size), 4, s),
                };
                let n = noise3(sp.local * 6.0, s + 2);
                scale(mix(self.base, self.alt, t), 0.85 + 0.3 * n)
            }
            Pattern::Sign => {
                let r = (u * u + v * v).sqrt();
                if r < 0.22 {
                    let n = noise2(u * 20.0, v * 20.0, s);
                    scale(self.base, 0.9 + 0.2 * n)
                } else if r < 0.3 {
                    [0.85, 0.85, 0.85]
                } else {
                    self.alt
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_continuous_and_in_range() {
        let mut prev = noise2(0.0, 0.3, 5);
        for i in 1..1000 {
            let x = i as f64 * 0.01;
            let n = noise2(x, 0.3, 5);
            assert!((0.0..=1.0).contains(&n));
            assert!((n - prev).abs() < 0.05, "jump at {x}");
            prev = n;
        }
        let f = fbm3(V3::new(1.3, -2.7, 100.1), 4, 9);
        assert!((0.0..=1.0).contains(&f));
    }

    #[test]
    fn noise_handles_negative_coordinates() {
        // floor, not truncation: -0.5 and 0.5 lie in different cells.
        let a = noise2(-0.999, 0.0, 1);
        let b = noise2(-1.001, 0.0, 1);
        assert!((a - b).abs() < 0.01);
    }
}
