//! The sample frame and VO points shipped in the repository and embedded in
//! the binary, so that `vopyd demo` and `vopyd bench` need no files.

use crate::prep::Intrinsics;

/// The sample camera frame (PNG, 1242×375, KITTI-like).
pub const FRAME_PNG: &[u8] = include_bytes!("../examples/data/placeholder/frame.png");

/// The sample frame's VO points, camera frame, one `x y z` per line.
pub const POINTS_TXT: &str = include_str!("../examples/data/placeholder/points.txt");

/// Where the sample comes from, for messages.
pub const ORIGIN: &str = "examples/data/placeholder";

/// Intrinsics of the sample camera, in its pixels.
pub const INTRINSICS: Intrinsics = Intrinsics {
    fx: 721.5377,
    fy: 721.5377,
    cx: 609.5593,
    cy: 172.854,
};
