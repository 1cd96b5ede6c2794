//! A seeded generator of frame headers and payloads for the IPC boundary,
//! random and adversarial, with an oracle that computes the status each
//! must get from docs/ipc.md's rules on its own (sizes in u128, so that no
//! wrap can hide in it). Shared by tests/ipc.rs (validate) and
//! tests/client.rs (a live server).
#![allow(dead_code)]

use vopyd::ipc::header::{FrameHeader, IPC_VERSION, POINTS_CAMERA, POINTS_WORLD};
use vopyd::ipc::{Limits, Status};

/// The limits both tests run under (the server gets them as flags); the
/// sample frame (1242×375 RGB, 300 points) fits.
pub const LIMITS: Limits = Limits {
    max_frame_bytes: 2_000_000,
    max_points: 400,
};

/// SplitMix64: small, seeded, and independent of the crate's generators.
pub struct Rng(pub u64);

impl Rng {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (n > 0).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }

    /// One of `items`.
    pub fn pick<T: Copy>(&mut self, items: &[T]) -> T {
        items[self.below(items.len() as u64) as usize]
    }

    /// A u32 at a boundary (0, 1, max, max − 1, ...) or at random.
    pub fn edgy_u32(&mut self, near: u32) -> u32 {
        match self.below(8) {
            0 => 0,
            1 => 1,
            2 => u32::MAX,
            3 => u32::MAX - 1,
            4 => near.wrapping_sub(1),
            5 => near.wrapping_add(1),
            6 => 1 << self.below(32),
            _ => self.next_u64() as u32,
        }
    }

    /// A float that a finite-positive check must catch, or a harmless one.
    pub fn edgy_f32(&mut self) -> f32 {
        self.pick(&[
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            -1.0,
            1e-45,
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::MIN,
            150.0,
        ])
    }
}

/// One generated frame: the header and how many payload bytes come with it.
#[derive(Clone, Copy, Debug)]
pub struct Case {
    /// The header as sent.
    pub header: FrameHeader,
    /// Payload bytes (at most [`MAX_PAYLOAD`]).
    pub payload_len: usize,
}

/// Payload bytes a case may carry: beyond `max_frame_bytes`, so that "too
/// large" and "too short" meet at the limit.
pub const MAX_PAYLOAD: usize = 1 << 21;

fn bpp(format: u32) -> u128 {
    match format {
        1 | 2 => 3,
        3 | 4 => 4,
        _ => 1,
    }
}

/// Payload bytes the header declares, computed wide: docs/ipc.md's formula.
pub fn declared(h: &FrameHeader) -> u128 {
    let image = h.stride as u128 * h.height as u128;
    if h.num_points == 0 {
        image
    } else {
        image.div_ceil(16) * 16 + 12 * h.num_points as u128
    }
}

/// The status docs/ipc.md gives the frame: the first wrong field in table order.
pub fn expected(h: &FrameHeader, payload_len: usize, limits: &Limits) -> Status {
    let positive = |f: f32| f.is_finite() && f > 0.0;
    if h.version != IPC_VERSION {
        Status::BadVersion
    } else if !(1..=5).contains(&h.pixel_format) {
        Status::BadPixelFormat
    } else if h.width == 0 || h.height == 0 {
        Status::EmptyFrame
    } else if (h.stride as u128) < h.width as u128 * bpp(h.pixel_format) {
        Status::StrideTooSmall
    } else if h.num_points > limits.max_points {
        Status::TooManyPoints
    } else if declared(h) > limits.max_frame_bytes as u128 {
        Status::FrameTooLarge
    } else if (payload_len as u128) < declared(h) {
        Status::PayloadTooShort
    } else if !(positive(h.fx) && positive(h.fy)) {
        Status::BadFocalLength
    } else if !(h.cx.is_finite() && h.cy.is_finite()) {
        Status::BadPrincipalPoint
    } else if h.points_frame == POINTS_WORLD && h.t_cw.iter().any(|v| !v.is_finite()) {
        Status::BadPose
    } else if h.points_frame != POINTS_CAMERA && h.points_frame != POINTS_WORLD {
        Status::BadPointsFrame
    } else {
        Status::Ok
    }
}

/// A valid frame of random small size and format, possibly with world points.
pub fn valid(rng: &mut Rng) -> Case {
    let pixel_format = 1 + rng.below(5) as u32;
    let width = 1 + rng.below(160) as u32;
    let height = 1 + rng.below(120) as u32;
    let mut header = FrameHeader {
        pixel_format,
        width,
        height,
        stride: width * bpp(pixel_format) as u32 + rng.below(20) as u32,
        num_points: rng.below(LIMITS.max_points as u64 + 1) as u32,
        fx: 50.0 + rng.below(500) as f32,
        fy: 50.0 + rng.below(500) as f32,
        cx: width as f32 / 2.0,
        cy: height as f32 / 2.0,
        ..FrameHeader::default()
    };
    if rng.below(4) == 0 {
        header.points_frame = POINTS_WORLD;
        header.t_cw[3] = rng.below(5) as f32 - 2.0;
    }
    let payload_len = declared(&header) as usize + rng.below(2) as usize * rng.below(64) as usize;
    Case {
        header,
        payload_len,
    }
}

/// A valid frame with one to three fields or the payload length set to
/// boundary, wrapping or non-finite values.
pub fn adversarial(rng: &mut Rng) -> Case {
    let mut case = valid(rng);
    let h = &mut case.header;
    for _ in 0..1 + rng.below(3) {
        match rng.below(16) {
            0 => h.version = rng.edgy_u32(IPC_VERSION),
            1 => h.pixel_format = rng.edgy_u32(5),
            2 => h.width = rng.edgy_u32(h.width),
            3 => h.height = rng.edgy_u32(h.height),
            4 => h.stride = rng.edgy_u32(h.stride),
            // Rows whose byte count wraps u32: width · bpp ≡ small (mod 2³²).
            5 => {
                h.width = (1u32 << 30) + rng.below(4) as u32;
                h.stride = h.width.wrapping_mul(bpp(h.pixel_format) as u32);
            }
            6 => h.num_points = rng.edgy_u32(LIMITS.max_points),
            7 => h.num_points = rng.pick(&[u32::MAX, 1 << 20, (1 << 20) + 1, 715_827_882]),
            8 => h.fx = rng.edgy_f32(),
            9 => h.fy = rng.edgy_f32(),
            10 => h.cx = rng.edgy_f32(),
            11 => h.cy = rng.edgy_f32(),
            12 => h.points_frame = rng.edgy_u32(POINTS_WORLD),
            13 => {
                h.points_frame = POINTS_WORLD;
                let i = rng.below(16) as usize;
                h.t_cw[i] = rng.edgy_f32();
            }
            14 => h.seq = rng.next_u64(),
            _ => {
                let d = declared(h).min(MAX_PAYLOAD as u128) as usize;
                case.payload_len = match rng.below(5) {
                    0 => 0,
                    1 => d.saturating_sub(1),
                    2 => d / 2,
                    3 => d + 1,
                    _ => rng.below(MAX_PAYLOAD as u64 + 1) as usize,
                };
            }
        }
    }
    case.payload_len = case.payload_len.min(MAX_PAYLOAD);
    case
}

/// Writes `n` points of adversarial coordinates (NaN, inf, zero, 1e-40, huge,
/// behind the camera) or ordinary ones into `block` (12 bytes each).
pub fn fill_points(rng: &mut Rng, block: &mut [u8]) {
    for p in block.chunks_exact_mut(12) {
        for c in 0..3 {
            let v = match rng.below(10) {
                0 => rng.edgy_f32(),
                1 => 1e-40,
                2 => -5.0,
                _ => 0.5 + rng.below(3000) as f32 / 100.0,
            };
            p[c * 4..c * 4 + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
}
