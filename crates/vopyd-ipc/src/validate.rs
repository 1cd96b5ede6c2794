//! Checks a received frame field by field before anything reads its payload,
//! so that a wrong or hostile header costs a reply, never the server.

use super::header::{FrameHeader, IPC_VERSION, POINTS_CAMERA, POINTS_WORLD, POINT_BYTES};
use super::status::Status;
use crate::frame::{FrameView, Intrinsics, PixelFormat, PointsFrame};
use glam::{Mat4, Vec3};

/// The largest `max_points` a server may be configured with (2²⁰): a VO
/// front end tracks hundreds to a few thousand points, and the bound keeps
/// every points block far below what any size arithmetic could wrap.
pub const MAX_POINTS_LIMIT: u32 = 1 << 20;

/// Limits the server enforces, from its configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest payload a frame may declare, bytes.
    pub max_frame_bytes: u64,
    /// Most VO points per frame.
    pub max_points: u32,
}

/// A frame that passed every check, borrowing the payload it came in.
#[derive(Clone, Copy, Debug)]
pub struct ValidFrame<'a> {
    /// The image, straight over the payload.
    pub view: FrameView<'a>,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Which frame the points are in.
    pub points_frame: PointsFrame,
    /// The points block, `num_points × 12` bytes of little-endian f32.
    pub points: &'a [u8],
}

impl ValidFrame<'_> {
    /// Decodes the points into `out` (cleared first). A copy, because the
    /// block need not be aligned for f32 in every client's payload.
    pub fn read_points(&self, out: &mut Vec<Vec3>) {
        out.clear();
        out.extend(self.points.chunks_exact(POINT_BYTES).map(|p| {
            let f = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
            Vec3::new(f(0), f(4), f(8))
        }));
    }
}

/// Checks `header` against `payload` and `limits`; the error is the status of the first wrong field.
pub fn validate<'a>(
    header: &FrameHeader,
    payload: &'a [u8],
    limits: &Limits,
) -> Result<ValidFrame<'a>, Status> {
    if header.version != IPC_VERSION {
        return Err(Status::BadVersion);
    }
    let format = PixelFormat::from_code(header.pixel_format).ok_or(Status::BadPixelFormat)?;
    if header.width == 0 || header.height == 0 {
        return Err(Status::EmptyFrame);
    }
    if u64::from(header.stride) < u64::from(header.width) * format.bytes_per_pixel() as u64 {
        return Err(Status::StrideTooSmall);
    }
    if header.num_points > limits.max_points {
        return Err(Status::TooManyPoints);
    }
    let declared = header
        .payload_bytes()
        .filter(|&bytes| bytes <= limits.max_frame_bytes)
        .ok_or(Status::FrameTooLarge)?;
    if (payload.len() as u64) < declared {
        return Err(Status::PayloadTooShort);
    }
    let intrinsics = Intrinsics {
        fx: header.fx,
        fy: header.fy,
        cx: header.cx,
        cy: header.cy,
    };
    let positive = |f: f32| f.is_finite() && f > 0.0;
    if !(positive(intrinsics.fx) && positive(intrinsics.fy)) {
        return Err(Status::BadFocalLength);
    }
    if !(intrinsics.cx.is_finite() && intrinsics.cy.is_finite()) {
        return Err(Status::BadPrincipalPoint);
    }
    let points_frame = match header.points_frame {
        POINTS_CAMERA => PointsFrame::Camera,
        POINTS_WORLD => {
            if header.t_cw.iter().any(|v| !v.is_finite()) {
                return Err(Status::BadPose);
            }
            // The header is row-major, glam column-major.
            PointsFrame::World(Mat4::from_cols_array(&header.t_cw).transpose())
        }
        _ => return Err(Status::BadPointsFrame),
    };
    // The checks above bound every size by max_frame_bytes, so these fit in usize.
    let image_len = header.image_bytes() as usize;
    let view = FrameView::new(
        &payload[..image_len],
        header.width as usize,
        header.height as usize,
        header.stride as usize,
        format,
    )
    .map_err(|_| Status::PayloadTooShort)?;
    let points = if header.num_points == 0 {
        &payload[..0]
    } else {
        let start = header.points_offset() as usize;
        &payload[start..start + header.num_points as usize * POINT_BYTES]
    };
    Ok(ValidFrame {
        view,
        intrinsics,
        points_frame,
        points,
    })
}
