//! Procedural street layout: facades, parked and moving cars, poles, signs,
//! trees and floating clutter along a straight road.
//!
//! Two worlds ([`super::WORLD_VERSION`]): world 1, rounds 1–3's, with cars
//! as flat boxes and crowns as spheres, still rendered for its seeds; and
//! world 2, whose objects ([`super::objects`]) have texture and shape, and
//! which adds vans, trucks, pedestrians, cyclists, fences and bollards. The
//! two share every random stream of world 1 (the facades, the ground, the
//! clutter stay where they were); world 2 draws its new objects from
//! streams of their own.

use super::math::{Mat3, V3};
use super::objects::{self, pick, VehicleKind};
use super::rig::CAMERA_HEIGHT;
use super::rng::{tag, Rng};
use super::scene::{Ground, Lighting, Object, Scene, Shape};
use super::texture::{Material, Pattern, Rgb};
use std::f64::consts::TAU;

/// A street: static objects, objects moving at constant velocity, and the
/// lane the camera drives in.
#[derive(Clone, Debug)]
pub struct Street {
    /// Road, kerbs and sidewalks.
    pub ground: Ground,
    /// Objects that never move.
    pub statics: Vec<Object>,
    /// Moving objects and their velocity in metres per frame.
    pub movers: Vec<(Object, V3)>,
    /// Sun, sky, fog.
    pub lighting: Lighting,
    /// Centre of the camera's lane (x).
    pub lane_x: f64,
}

const WALLS: [Rgb; 8] = [
    [0.55, 0.25, 0.18],
    [0.62, 0.4, 0.28],
    [0.7, 0.65, 0.55],
    [0.45, 0.45, 0.48],
    [0.78, 0.74, 0.64],
    [0.5, 0.32, 0.25],
    [0.66, 0.58, 0.42],
    [0.38, 0.36, 0.4],
];

/// World 1's car paints: the first eight of world 2's.
const PAINTS: &[Rgb] = objects::PAINTS.split_at(8).0;

fn rand_color(r: &mut Rng) -> Rgb {
    [
        r.range(0.05, 0.95) as f32,
        r.range(0.05, 0.95) as f32,
        r.range(0.05, 0.95) as f32,
    ]
}

fn car(r: &mut Rng, x: f64, z: f64, yaw: f64, y_road: f64, out: &mut Vec<Object>) {
    let len = r.range(3.8, 4.9);
    let wid = r.range(1.65, 1.9);
    let rot = Mat3::rot_y(yaw);
    let paint = Material {
        base: pick(r, PAINTS),
        alt: [0.0; 3],
        pattern: Pattern::Paint,
        seed: r.next_u64(),
    };
    let glass = Material {
        base: [0.05, 0.06, 0.08],
        alt: [0.3, 0.33, 0.38],
        pattern: Pattern::Glass,
        seed: r.next_u64(),
    };
    let tyre = Material {
        base: [0.03, 0.03, 0.03],
        alt: [0.1, 0.1, 0.1],
        pattern: Pattern::Asphalt,
        seed: r.next_u64(),
    };
    let body_h = r.range(0.65, 0.85);
    let clearance = 0.3;
    let at = |dz: f64, dy: f64| V3::new(x, 0.0, z) + rot.apply(V3::new(0.0, dy, dz));
    out.push(Object::new(
        Shape::Cuboid {
            center: at(0.0, y_road - clearance - body_h * 0.5),
            half: V3::new(wid * 0.5, body_h * 0.5, len * 0.5),
            rot,
        },
        paint,
    ));
    let cab_h = r.range(0.4, 0.6);
    out.push(Object::new(
        Shape::Cuboid {
            center: at(-len * 0.05, y_road - clearance - body_h - cab_h * 0.5),
            half: V3::new(wid * 0.43, cab_h * 0.5, len * 0.27),
            rot,
        },
        glass,
    ));
    for s in [-1.0, 1.0] {
        out.push(Object::new(
            Shape::Cuboid {
                center: at(s * len * 0.32, y_road - clearance * 0.5 - 0.02),
                half: V3::new(wid * 0.46, clearance * 0.5 + 0.02, 0.32),
                rot,
            },
            tyre,
        ));
    }
}

impl Street {
    /// Lays out a street of `length` metres for sequence `seq` of run
    /// `seed`, in world `world` (1 or 2).
    pub fn generate(seed: u64, seq: u64, length: f64, world: u32) -> Self {
        let textured = world >= 2;
        // One stream for the street's constants, and one per kind of object
        // and side: each loop then draws the same prefix whatever `length`
        // is, so a longer sequence extends the street instead of
        // reshuffling it (frame 0 of `--frames 2` and `--frames 200` agree).
        let stream = |k: u64| Rng::new(&[seed, seq, tag::SCENE, k]);
        let mut r = stream(0);
        let y_road = CAMERA_HEIGHT;
        let road_half = r.range(5.5, 7.0);
        let kerb = r.range(0.1, 0.18);
        let sidewalk = r.range(2.5, 4.5);
        let y_walk = y_road - kerb;
        let lane_x = road_half * r.range(0.25, 0.32);
        let mut crossings = Vec::new();
        let mut rc = stream(1);
        let mut cz = rc.range(20.0, 80.0);
        while cz < length {
            crossings.push(cz);
            cz += rc.range(60.0, 160.0);
        }
        let ground = Ground {
            y_road,
            road_half,
            kerb,
            sidewalk,
            edge_line: road_half - 2.3,
            crossings,
            asphalt: Material {
                base: [0.16, 0.16, 0.17],
                alt: [0.28, 0.27, 0.26],
                pattern: Pattern::Asphalt,
                seed: r.next_u64(),
            },
            paving: Material {
                base: [0.55, 0.53, 0.5],
                alt: [0.3, 0.3, 0.3],
                pattern: Pattern::Slabs {
                    size: r.range(0.4, 0.8),
                },
                seed: r.next_u64(),
            },
            kerb_stone: Material {
                base: [0.6, 0.6, 0.58],
                alt: [0.4, 0.4, 0.4],
                pattern: Pattern::Asphalt,
                seed: r.next_u64(),
            },
            verge: Material {
                base: [0.2, 0.32, 0.1],
                alt: [0.35, 0.3, 0.18],
                pattern: Pattern::Asphalt,
                seed: r.next_u64(),
            },
            paint: [0.85, 0.85, 0.82],
            markings: true,
        };
        let sun_az = r.range(0.0, TAU);
        let sun_el = r.range(0.5, 1.2);
        let lighting = Lighting {
            sun_dir: V3::new(
                libm::cos(sun_el) * libm::sin(sun_az),
                -libm::sin(sun_el),
                libm::cos(sun_el) * libm::cos(sun_az),
            ),
            sun: r.range(0.55, 0.85) as f32,
            ambient: r.range(0.3, 0.45) as f32,
            fog_density: r.range(0.002, 0.006),
            cloud_seed: r.next_u64(),
            clouds: r.range(0.2, 0.8),
            ..Lighting::default()
        };
        let mut statics = Vec::new();
        let z_start = -30.0;
        for (si, side) in [(0u64, -1.0f64), (1, 1.0)] {
            // Facades.
            let mut r = stream(10 + si);
            let mut z = z_start;
            while z < length {
                if r.chance(0.2) {
                    z += r.range(3.0, 15.0);
                    continue;
                }
                let len = r.range(8.0, 30.0);
                let setback = if r.chance(0.2) {
                    r.range(5.0, 15.0)
                } else {
                    r.range(0.0, 3.0)
                };
                let height = r.range(5.0, 25.0);
                let depth = r.range(8.0, 20.0);
                let x0 = side * (road_half + sidewalk + setback);
                let x1 = x0 + side * depth;
                let plaster = r.chance(0.4);
                let m = Material {
                    base: pick(&mut r, &WALLS),
                    alt: if plaster {
                        [0.08, 0.1, 0.13]
                    } else {
                        [0.62, 0.6, 0.56]
                    },
                    pattern: Pattern::Facade {
                        floor: r.range(2.8, 3.6),
                        pitch: r.range(1.8, 3.5),
                        win_w: r.range(0.35, 0.6),
                        win_h: r.range(0.4, 0.6),
                        plaster,
                    },
                    seed: r.next_u64(),
                };
                statics.push(Object::aabb(
                    V3::new(x0.min(x1), y_walk - height, z),
                    V3::new(x0.max(x1), y_walk, z + len),
                    m,
                ));
                z += len
                    + if r.chance(0.5) {
                        0.0
                    } else {
                        r.range(0.5, 3.0)
                    };
            }
            // Parked cars in the parking strip.
            let mut r = stream(20 + si);
            let mut z = z_start + r.range(0.0, 6.0);
            while z < length {
                if textured {
                    if r.chance(0.65) {
                        let kind = VehicleKind::draw(&mut r, true);
                        let yaw = r.range(-0.05, 0.05);
                        // A wider vehicle sits as far towards the kerb as it can.
                        let x = side
                            * (road_half
                                - if kind == VehicleKind::Truck {
                                    1.35
                                } else {
                                    1.15
                                });
                        z += kind.length() * 0.5;
                        objects::vehicle(&mut r, kind, x, z, yaw, y_road, &mut statics);
                        z += kind.length() * 0.5 + r.range(0.6, 6.0);
                    } else {
                        z += r.range(5.5, 12.0);
                    }
                    continue;
                }
                if r.chance(0.6) {
                    let yaw = r.range(-0.05, 0.05);
                    car(
                        &mut r,
                        side * (road_half - 1.15),
                        z,
                        yaw,
                        y_road,
                        &mut statics,
                    );
                }
                z += r.range(5.5, 12.0);
            }
            // Poles, some with a sign, and trees on the sidewalk.
            let mut r = stream(30 + si);
            let mut z = z_start + r.range(0.0, 10.0);
            while z < length {
                let x = side * (road_half + 0.45);
                let h = r.range(3.5, 8.0);
                let metal = if textured {
                    objects::metal(&mut r, false)
                } else {
                    Material {
                        base: [0.35, 0.36, 0.37],
                        alt: [0.2, 0.2, 0.2],
                        pattern: Pattern::Asphalt,
                        seed: r.next_u64(),
                    }
                };
                statics.push(Object::new(
                    Shape::Cylinder {
                        x,
                        z,
                        bottom_y: y_walk,
                        height: h,
                        radius: r.range(0.06, 0.13),
                    },
                    metal,
                ));
                if textured && r.chance(0.35) {
                    let bottom = y_walk - r.range(2.0, h.min(3.2));
                    objects::sign_board(&mut r, x, z - 0.1, bottom, &mut statics);
                } else if r.chance(0.5) {
                    let sign = Material {
                        base: if r.chance(0.5) {
                            [0.7, 0.05, 0.05]
                        } else {
                            [0.05, 0.2, 0.6]
                        },
                        alt: [0.3, 0.3, 0.3],
                        pattern: Pattern::Sign,
                        seed: r.next_u64(),
                    };
                    let sy = y_walk - r.range(2.0, h.min(3.2));
                    statics.push(Object::aabb(
                        V3::new(x - 0.3, sy - 0.3, z - 0.13),
                        V3::new(x + 0.3, sy + 0.3, z - 0.1),
                        sign,
                    ));
                }
                z += r.range(12.0, 30.0);
            }
            let mut r = stream(40 + si);
            let mut z = z_start + r.range(0.0, 8.0);
            while z < length {
                if textured && r.chance(0.55) {
                    let x = side * (road_half + r.range(1.0, (sidewalk - 0.6).max(1.1)));
                    objects::tree(&mut r, x, z, y_walk, &mut statics);
                } else if !textured && r.chance(0.55) {
                    let x = side * (road_half + r.range(1.0, (sidewalk - 0.6).max(1.1)));
                    let trunk_h = r.range(2.5, 4.0);
                    statics.push(Object::new(
                        Shape::Cylinder {
                            x,
                            z,
                            bottom_y: y_walk,
                            height: trunk_h + 0.5,
                            radius: r.range(0.12, 0.25),
                        },
                        Material {
                            base: [0.25, 0.17, 0.1],
                            alt: [0.12, 0.08, 0.05],
                            pattern: Pattern::Organic,
                            seed: r.next_u64(),
                        },
                    ));
                    let rad = r.range(1.4, 2.6);
                    statics.push(Object::new(
                        Shape::Sphere {
                            center: V3::new(x, y_walk - trunk_h - rad * 0.8, z),
                            radius: rad,
                        },
                        Material {
                            base: [0.12, 0.3, 0.08],
                            alt: [0.35, 0.45, 0.12],
                            pattern: Pattern::Organic,
                            seed: r.next_u64(),
                        },
                    ));
                }
                z += r.range(7.0, 16.0);
            }
        }
        // Floating clutter, FlyingThings-style: random solids with random
        // colours and patterns, kept out of the space the vehicle drives in.
        let mut r = stream(50);
        let mut z = z_start;
        loop {
            z += r.range(0.0, 14.0); // one every 7 m on average
            if z >= length {
                break;
            }
            let size = r.range(0.3, 1.6);
            let reach = road_half + sidewalk + 6.0;
            let x = r.range(-reach, reach);
            let y = if x.abs() < road_half + 0.5 {
                -(2.2 + size * 1.8 + r.range(0.0, 5.0))
            } else {
                y_walk - size * 1.8 - r.range(0.0, 6.0)
            };
            let m = Material {
                base: rand_color(&mut r),
                alt: rand_color(&mut r),
                pattern: Pattern::Clutter {
                    kind: r.below(4) as u8,
                    size: r.range(0.1, 0.6),
                },
                seed: r.next_u64(),
            };
            let center = V3::new(x, y, z);
            let shape = match r.below(3) {
                0 => Shape::Cuboid {
                    center,
                    half: V3::new(
                        size * r.range(0.3, 1.0),
                        size * r.range(0.3, 1.0),
                        size * r.range(0.3, 1.0),
                    ),
                    rot: Mat3::from_yaw_pitch_roll(
                        r.range(0.0, TAU),
                        r.range(0.0, TAU),
                        r.range(0.0, TAU),
                    ),
                },
                1 => Shape::Sphere {
                    center,
                    radius: size * 0.8,
                },
                _ => Shape::Cylinder {
                    x,
                    z,
                    bottom_y: y + size,
                    height: size * r.range(0.5, 2.0),
                    radius: size * r.range(0.2, 0.7),
                },
            };
            statics.push(Object::new(shape, m));
        }
        // Moving cars: oncoming in the other lane, and faster ones ahead in
        // ours that pull away, so none ever reaches the camera.
        let mut movers = Vec::new();
        let mut r = stream(60);
        let mut z = r.range(15.0, 60.0);
        while z < length + 150.0 {
            let mut parts = Vec::new();
            if textured {
                // No trucks: one would brush a truck parked on a narrow street.
                let kind = VehicleKind::draw(&mut r, false);
                objects::vehicle(
                    &mut r,
                    kind,
                    -lane_x,
                    z,
                    std::f64::consts::PI,
                    y_road,
                    &mut parts,
                );
            } else {
                car(&mut r, -lane_x, z, std::f64::consts::PI, y_road, &mut parts);
            }
            let v = V3::new(0.0, 0.0, -r.range(0.4, 1.4));
            movers.extend(parts.into_iter().map(|o| (o, v)));
            z += r.range(25.0, 90.0);
        }
        let mut r = stream(61);
        let mut z = r.range(18.0, 40.0);
        while z < 120.0 {
            let mut parts = Vec::new();
            if textured {
                let kind = VehicleKind::draw(&mut r, false);
                objects::vehicle(&mut r, kind, lane_x, z, 0.0, y_road, &mut parts);
            } else {
                car(&mut r, lane_x, z, 0.0, y_road, &mut parts);
            }
            let v = V3::new(0.0, 0.0, r.range(1.3, 1.8));
            movers.extend(parts.into_iter().map(|o| (o, v)));
            z += r.range(30.0, 60.0);
        }
        if textured {
            people_and_furniture(
                &stream,
                &ground,
                lane_x,
                z_start,
                length,
                &mut statics,
                &mut movers,
            );
        }
        Self {
            ground,
            statics,
            movers,
            lighting,
            lane_x,
        }
    }

    /// The scene as it stands at `frame`.
    pub fn scene_at(&self, frame: u64) -> Scene {
        let f = frame as f64;
        let mut objects = self.statics.clone();
        objects.extend(self.movers.iter().map(|(o, v)| o.translated(*v * f)));
        Scene {
            ground: Some(self.ground.clone()),
            objects,
            lighting: self.lighting,
        }
    }
}

/// World 2's pedestrians, cyclists, bollards and fences, each kind from a
/// stream of its own so that world 1's streams are untouched.
fn people_and_furniture(
    stream: &dyn Fn(u64) -> Rng,
    ground: &Ground,
    lane_x: f64,
    z_start: f64,
    length: f64,
    statics: &mut Vec<Object>,
    movers: &mut Vec<(Object, V3)>,
) {
    let (road_half, sidewalk) = (ground.road_half, ground.sidewalk);
    let y_walk = ground.y_road - ground.kerb;
    for (si, side) in [(0u64, -1.0f64), (1, 1.0)] {
        // People on the sidewalk, standing or walking along it.
        let mut r = stream(70 + si);
        let mut z = z_start + r.range(0.0, 10.0);
        while z < length {
            let x = side * (road_half + r.range(0.5, (sidewalk - 0.4).max(0.6)));
            let walking = r.chance(0.6);
            let mut parts = Vec::new();
            if walking {
                let dir = if r.chance(0.5) { 1.0 } else { -1.0 };
                let yaw = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
                let stride = r.range(0.15, 0.4);
                objects::pedestrian(&mut r, x, z, yaw, y_walk, stride, &mut parts);
                // About 1.4 m/s at KITTI's 10 frames a second.
                let v = V3::new(0.0, 0.0, dir * r.range(0.1, 0.16));
                movers.extend(parts.into_iter().map(|o| (o, v)));
            } else {
                let yaw = r.range(0.0, std::f64::consts::TAU);
                objects::pedestrian(&mut r, x, z, yaw, y_walk, 0.0, &mut parts);
                statics.extend(parts);
            }
            z += r.range(4.0, 22.0);
        }
        // Bollards along the kerb, in rows.
        let mut r = stream(72 + si);
        let mut z = z_start + r.range(5.0, 40.0);
        while z < length {
            let count = 2 + r.below(5);
            let gap = r.range(1.2, 2.0);
            objects::bollards(
                &mut r,
                side * (road_half + 0.3),
                z,
                count,
                gap,
                y_walk,
                statics,
            );
            z += count as f64 * gap + r.range(25.0, 90.0);
        }
        // Fences along the back of the sidewalk.
        let mut r = stream(74 + si);
        let mut z = z_start + r.range(0.0, 30.0);
        while z < length {
            let run = r.range(6.0, 20.0);
            let x = side * (road_half + sidewalk - 0.15);
            objects::fence(&mut r, x, z, z + run, y_walk, statics);
            z += run + r.range(15.0, 70.0);
        }
    }
    // Cyclists between the moving lanes and the parked vehicles: oncoming,
    // or on our side slower than us, overtaken with a metre to spare beyond
    // the camera's weave (0.45 m). A street too narrow for that has none.
    let mut r = stream(76);
    let mut z = r.range(20.0, 80.0);
    let offset = lane_x + 1.3;
    let room = road_half - 2.9 >= offset;
    while room && z < length + 100.0 {
        let mut parts = Vec::new();
        let (x, yaw, v) = if r.chance(0.5) {
            (-offset, std::f64::consts::PI, -r.range(0.3, 0.6))
        } else {
            (offset, 0.0, r.range(0.2, 0.4))
        };
        objects::cyclist(&mut r, x, z, yaw, ground.y_road, &mut parts);
        let v = V3::new(0.0, 0.0, v);
        movers.extend(parts.into_iter().map(|o| (o, v)));
        z += r.range(40.0, 120.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_longer_street_extends_a_shorter_one() {
        let (a, b) = (
            Street::generate(4, 1, 100.0, 2),
            Street::generate(4, 1, 400.0, 2),
        );
        let near = |s: &Street| -> Vec<(V3, V3)> {
            s.statics
                .iter()
                .map(|o| o.bounds)
                .filter(|b| b.1.z < 90.0)
                .collect()
        };
        assert_eq!(near(&a), near(&b));
        assert!(b.statics.len() > a.statics.len());
    }
}
