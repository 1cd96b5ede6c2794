//! The sample frame and VO points shipped in the repository and embedded in
//! the binary, so that `vopyd demo` and `vopyd bench` need no files.
//!
//! They are frame 0 of the synthetic sequence in `examples/data/sample`
//! (rendered by `vopyd synth --seed 0`), with its simulated monocular VO points.

use crate::prep::Intrinsics;

/// The sample camera frame (PNG, 1242×375, KITTI-like).
pub const FRAME_PNG: &[u8] =
    include_bytes!("../examples/data/sample/seq_0000/image_02/data/0000000000.png");

/// The sample frame's monocular VO points, camera frame, one `x y z` per line.
pub const POINTS_TXT: &str =
    include_str!("../examples/data/sample/seq_0000/vo_mono/0000000000.txt");

/// The sample frame's ground-truth depth (KITTI depth PNG: 16-bit, metres × 256, 0 = none).
pub const GROUND_TRUTH_PNG: &[u8] = include_bytes!(
    "../examples/data/sample/seq_0000/proj_depth/groundtruth/image_02/0000000000.png"
);

/// The sample's calibration file, KITTI `calib_cam_to_cam.txt` form.
pub const CALIB_TXT: &str = include_str!("../examples/data/sample/seq_0000/calib_cam_to_cam.txt");

/// The shipped VOPyD-Net model (F16), trained on synthetic driving
/// sequences, self-supervised and on their ground truth (round 4,
/// models/README.md); the default of `demo`, `serve` and `bench`.
pub const VOPYDNET_MODEL: &[u8] = include_bytes!("../models/vopydnet.safetensors");

/// Where [`VOPYDNET_MODEL`] comes from, for messages.
pub const VOPYDNET_MODEL_ORIGIN: &str = "models/vopydnet.safetensors (embedded)";

/// The shipped PyD-Net model (F16): round 4's, trained as
/// [`VOPYDNET_MODEL`] was, from its own round-3 model, on the same data,
/// size, supervision and budget, so that the two compare as the paper
/// compares them; what `serve` and `bench` run for `pydnet` without a
/// weights file.
pub const PYDNET_MODEL: &[u8] = include_bytes!("../models/pydnet.safetensors");

/// Where [`PYDNET_MODEL`] comes from, for messages.
pub const PYDNET_MODEL_ORIGIN: &str = "models/pydnet.safetensors (embedded)";

/// The shipped VOPyD-Net model, decoded.
pub fn trained_vopydnet() -> Weights {
    trained(Variant::VopydNet)
        .expect("VOPyD-Net ships trained")
        .0
}

/// A variant that vopyd ships no trained model for.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("vopyd ships no trained {0} model (the ResNet50 variants have 58M parameters, and no machine of this project has trained them): give a weights file (--weights, or model.weights in the config), or time seeded weights (--seeded, or model.seeded = true)")]
pub struct NoTrainedModel(pub Variant);

/// The shipped model of `variant`, decoded, and where it comes from.
pub fn trained(variant: Variant) -> Result<(Weights, &'static str), NoTrainedModel> {
    let (bytes, origin) = match variant {
        Variant::VopydNet => (VOPYDNET_MODEL, VOPYDNET_MODEL_ORIGIN),
        Variant::PydNet => (PYDNET_MODEL, PYDNET_MODEL_ORIGIN),
        Variant::Monodepth | Variant::VoMonodepth => return Err(NoTrainedModel(variant)),
    };
    let weights =
        Weights::from_bytes(bytes, origin).expect("the shipped models are valid weights files");
    Ok((weights, origin))
}

/// Where the sample comes from, for messages.
pub const ORIGIN: &str = "examples/data/sample/seq_0000 frame 0";

/// Intrinsics of the sample camera (P_rect_02 of [`CALIB_TXT`]), in its pixels.
pub const INTRINSICS: Intrinsics = Intrinsics {
    fx: 721.5377,
    fy: 721.5377,
    cx: 609.5593,
    cy: 172.854,
};
use crate::calibrate::calibrate;
use crate::model::{Shape, Variant, Weights};
use crate::prep::{self, FrameView, PixelFormat, PointsFrame};

/// Seed of the stand-in weights of `--seeded` (`bench`, `serve`) and `export-seeded`; without
/// it every command runs the shipped trained models.
pub const SEED: u64 = 0;

/// Seeded Glorot weights calibrated on the sample frame at `shape`, so that
/// activations stay O(1) (no collapse to a constant, no denormals): a fair
/// stand-in for trained weights in speed and numerics, not in accuracy.
pub fn seeded_weights(variant: Variant, shape: Shape) -> Weights {
    let decoded = image::load_from_memory(FRAME_PNG)
        .expect("the embedded sample frame is a valid PNG")
        .to_rgb8();
    let (w, h) = (decoded.width() as usize, decoded.height() as usize);
    let frame = FrameView::new(decoded.as_raw(), w, h, 3 * w, PixelFormat::Rgb8)
        .expect("RGB rows fill the buffer");
    let points = prep::parse_points(POINTS_TXT, ORIGIN).expect("the embedded sample points parse");
    let (gh, gw) = shape.sparse(variant);
    let mut sparse = Vec::new();
    let base = Weights::glorot(variant, SEED);
    prep::rasterize(
        &points,
        PointsFrame::Camera,
        &INTRINSICS,
        w,
        h,
        gh,
        gw,
        base.baseline_m(),
        &mut sparse,
    );
    calibrate(
        &base,
        shape,
        &prep::frame_to_tensor(&frame, shape),
        Some(&sparse),
    )
}
