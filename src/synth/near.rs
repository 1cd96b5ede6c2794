//! Near-field scenes, where most of the image is 1–10 m away: a corridor, a
//! yard and a loading bay, seen from a robot's camera height.
//!
//! A network trained on streets alone learns that the bottom of the image is
//! 5 m away and the centre 30 m: a street prior. These scenes break that
//! prior, so that the scale has to come from the VO points.

use super::math::V3;
use super::rng::{tag, Rng};
use super::scene::{Ground, Lighting, Object, Shape};
use super::street::Street;
use super::texture::{Material, Pattern, Rgb};

/// Which near-field scene a sequence shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum NearKind {
    /// 2–5 m wide, under a ceiling, walls with doors, boxes along the walls.
    Corridor,
    /// 10–20 m wide, open sky, facades, crates and trees.
    Yard,
    /// 12–24 m wide, under a high roof, columns and stacks of crates.
    LoadingBay,
}

fn colour(r: &mut Rng, lo: f64, hi: f64) -> Rgb {
    [
        r.range(lo, hi) as f32,
        r.range(lo, hi) as f32,
        r.range(lo, hi) as f32,
    ]
}

fn wall_material(r: &mut Rng, floor: f64) -> Material {
    let plaster = r.chance(0.5);
    Material {
        base: colour(r, 0.35, 0.8),
        alt: if plaster {
            [0.1, 0.1, 0.12]
        } else {
            colour(r, 0.3, 0.7)
        },
        pattern: Pattern::Facade {
            floor,
            pitch: r.range(1.2, 3.0),
            win_w: r.range(0.3, 0.55),
            win_h: r.range(0.5, 0.8),
            plaster,
        },
        seed: r.next_u64(),
    }
}

fn crate_material(r: &mut Rng) -> Material {
    Material {
        base: colour(r, 0.1, 0.9),
        alt: colour(r, 0.1, 0.9),
        pattern: Pattern::Clutter {
            kind: r.below(4) as u8,
            size: r.range(0.05, 0.3),
        },
        seed: r.next_u64(),
    }
}

/// Boxes standing on the floor along both walls, between `z0` and `z1`, at
/// most `reach` metres in from walls at ±`half`; stacked where `stack`.
fn crates(
    r: &mut Rng,
    half: f64,
    reach: f64,
    floor_y: f64,
    z0: f64,
    z1: f64,
    stack: bool,
) -> Vec<Object> {
    let mut out = Vec::new();
    for side in [-1.0, 1.0] {
        let mut z = z0 + r.range(0.0, 3.0);
        while z < z1 {
            let size = r.range(0.35, 1.3);
            let x_in = r.range(0.05, reach.max(0.1));
            let x_wall = side * (half - x_in);
            let layers = if stack { 1 + r.below(3) } else { 1 };
            let mut bottom = floor_y;
            for _ in 0..layers {
                let h = size * r.range(0.6, 1.1);
                out.push(Object::aabb(
                    V3::new(x_wall - size * 0.5, bottom - h, z),
                    V3::new(x_wall + size * 0.5, bottom, z + size * r.range(0.7, 1.3)),
                    crate_material(r),
                ));
                bottom -= h;
            }
            z += size + r.range(0.3, 4.0);
        }
    }
    out
}

/// Lays out near-field scene `kind` for sequence `seq` of run `seed`: the
/// camera drives along z from 0 to `travel` metres at `camera_height` above
/// the floor, towards an end wall a few metres past the end.
pub fn generate(seed: u64, seq: u64, kind: NearKind, travel: f64, camera_height: f64) -> Street {
    let mut r = Rng::new(&[seed, seq, tag::SCENE, 100]);
    let floor_y = camera_height;
    let (half, height, roof) = match kind {
        NearKind::Corridor => (r.range(1.0, 2.5), r.range(2.4, 3.5), true),
        NearKind::Yard => (r.range(5.0, 10.0), r.range(4.0, 12.0), false),
        NearKind::LoadingBay => (r.range(6.0, 12.0), r.range(5.0, 9.0), true),
    };
    let floor = Material {
        base: colour(&mut r, 0.3, 0.6),
        alt: colour(&mut r, 0.15, 0.4),
        pattern: Pattern::Slabs {
            size: r.range(0.3, 1.2),
        },
        seed: r.next_u64(),
    };
    let mut ground = Ground::plain(floor_y);
    ground.asphalt = floor;
    ground.paving = floor;
    ground.verge = floor;
    let z_start = -10.0;
    let z_end = travel + r.range(3.0, 12.0);
    let top = floor_y - height;
    let mut statics = Vec::new();
    let storey = r.range(2.2, 3.2);
    for side in [-1.0, 1.0] {
        // Walls in sections, so that doors and colours change along the way.
        let mut z = z_start;
        while z < z_end {
            let len = r.range(3.0, 12.0);
            let m = wall_material(&mut r, storey);
            let x0 = side * half;
            statics.push(Object::aabb(
                V3::new(x0.min(x0 + side * 0.3), top, z),
                V3::new(x0.max(x0 + side * 0.3), floor_y, z + len),
                m,
            ));
            z += len;
        }
    }
    statics.push(Object::aabb(
        V3::new(-half - 0.3, top, z_end),
        V3::new(half + 0.3, floor_y, z_end + 0.3),
        wall_material(&mut r, storey),
    ));
    if roof {
        statics.push(Object::aabb(
            V3::new(-half - 0.3, top - 0.3, z_start),
            V3::new(half + 0.3, top, z_end + 0.3),
            Material {
                base: colour(&mut r, 0.5, 0.85),
                alt: colour(&mut r, 0.3, 0.6),
                pattern: Pattern::Slabs {
                    size: r.range(0.6, 1.5),
                },
                seed: r.next_u64(),
            },
        ));
    }
    let reach = match kind {
        NearKind::Corridor => 0.4,
        NearKind::Yard => 3.0,
        NearKind::LoadingBay => 4.0,
    };
    statics.extend(crates(
        &mut r,
        half,
        reach,
        floor_y,
        z_start,
        z_end,
        kind != NearKind::Corridor,
    ));
    if kind == NearKind::LoadingBay {
        // Two rows of columns holding the roof.
        let x = half * r.range(0.45, 0.7);
        let mut z = z_start + r.range(0.0, 4.0);
        let pitch = r.range(5.0, 9.0);
        let m = Material {
            base: colour(&mut r, 0.4, 0.8),
            alt: [0.2, 0.2, 0.2],
            pattern: Pattern::Asphalt,
            seed: r.next_u64(),
        };
        while z < z_end {
            for s in [-1.0, 1.0] {
                statics.push(Object::new(
                    Shape::Cylinder {
                        x: s * x,
                        z,
                        bottom_y: floor_y,
                        height,
                        radius: r.range(0.15, 0.3),
                    },
                    m,
                ));
            }
            z += pitch;
        }
    }
    let (sun, ambient) = if roof {
        // Under a roof the sun's shadow map would darken everything.
        (r.range(0.05, 0.2) as f32, r.range(0.55, 0.8) as f32)
    } else {
        (r.range(0.5, 0.8) as f32, r.range(0.3, 0.45) as f32)
    };
    let lighting = Lighting {
        sun,
        ambient,
        fog_density: r.range(0.0, 0.01),
        cloud_seed: r.next_u64(),
        clouds: r.range(0.2, 0.8),
        ..Lighting::default()
    };
    let lane_x = match kind {
        NearKind::Corridor => r.range(-0.2, 0.2) * half,
        _ => r.range(-0.3, 0.3) * half,
    };
    Street {
        ground,
        statics,
        movers: Vec::new(),
        lighting,
        lane_x,
    }
}
