//! The per-frame steps that are not layers of the network: the u8 frame
//! into the image tensor (kernels/frame_to_tensor.comp), the disparity out
//! to disparity and depth with the optional flip blend
//! (kernels/postprocess.comp) and edge refinement
//! (kernels/guided_median.comp), and the reply's map on a camera's grid or
//! with REP 118 marking (kernels/camera_map.comp).

use super::{per_pixel, Batch, Builder, IoLayout, Placed, View};
use crate::engine::{MapKind, MapRequest};
use crate::gpu::error::GpuError;
use crate::gpu::kernels::{
    Bool32, CameraMapSpec, FrameToTensorSpec, GuidedMedianSpec, PostprocessSpec,
};
use crate::model::Shape;
use crate::post::GuidedMedian;

/// Longest side of a camera map the GPU resamples (16,384 px). With the
/// network's sides at most [`crate::model::spec::MAX_SIDE`], the shader's
/// `(2·n_out + 1)·n_in` stays below 2^32, and 16,384 rows are within every
/// device's workgroup count along y (Vulkan's minimum is 65,535). A larger
/// map is resampled on the CPU after readback, by the same rule.
pub const MAX_CAMERA_SIDE: usize = 1 << 14;

const _: () = assert!((2 * MAX_CAMERA_SIDE + 1) * crate::model::spec::MAX_SIDE < 1 << 32);

/// What kernels/camera_map.comp writes (its `MODE_*` constants).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum CameraMapMode {
    /// The disparity as it is.
    Disparity = 0,
    /// The clamped depth as kernels/postprocess.comp wrote it.
    Depth = 1,
    /// The disparity, NaN where it is no estimate.
    DisparityRep118 = 2,
    /// REP 118 depth: NaN without an estimate, +Inf beyond the cap.
    DepthRep118 = 3,
}

impl CameraMapMode {
    /// The mode that answers `map`.
    pub fn of(map: &MapRequest) -> CameraMapMode {
        match (map.kind, map.rep118) {
            (MapKind::Disparity, false) => CameraMapMode::Disparity,
            (MapKind::Depth, false) => CameraMapMode::Depth,
            (MapKind::Disparity, true) => CameraMapMode::DisparityRep118,
            (MapKind::Depth, true) => CameraMapMode::DepthRep118,
        }
    }
}

/// The most samples either way of the centre (radius / step) that
/// kernels/guided_median.comp takes: its workgroup keeps a (8 + 2·reach)²
/// tile of disparity and colour and each invocation's (2·reach + 1)² fp16
/// weights in shared memory, 28 KB at 6, within the 32 KB that every
/// target (lavapipe, Pascal, Volta) gives a workgroup. The default filter,
/// scaled to any grid, reaches 5.
pub const MAX_GUIDED_REACH: usize = 6;

/// Workgroups of kernels/guided_median.comp on an `h`×`w` grid: 8×8 pixels
/// each, `step` px apart, for each of the `step`² classes of pixel whose
/// coordinates agree modulo `step`.
pub fn guided_median_groups(h: usize, w: usize, step: usize) -> [u32; 3] {
    let blocks = |n: usize| n.div_ceil(step).div_ceil(8) * step;
    [blocks(w) as u32, blocks(h) as u32, 1]
}

/// Workgroups of kernels/camera_map.comp for a `rows`×`cols` map: 64
/// columns a workgroup, one row a workgroup along y.
pub fn camera_map_groups(rows: usize, cols: usize) -> [u32; 3] {
    [cols.div_ceil(64) as u32, rows as u32, 1]
}

impl Builder<'_> {
    /// The u8 frame to the 3-channel image (and its mirror as batch item 1).
    pub(super) fn frame_to_tensor(&mut self, io: IoLayout, view: View) {
        let image = self.view(view);
        let (h, w) = (image.h, image.w);
        let spec = move |p: &Placed| FrameToTensorSpec {
            h: h as u32,
            w: w as u32,
            hdr: 0,
            frame: io.frame as u32,
            out_off: image.off(p),
            out_bstride: image.bstride,
            out_f32: image.f32,
        };
        self.push(
            "frame_to_tensor",
            per_pixel(h * w),
            Batch::Axis(1),
            &[image.tensor],
            spec,
        )
        .fp32_math = true;
    }

    /// Post-processing (flip blend if `pp`) and depth into the io buffer,
    /// recorded only into the command buffer with (or without) PP; with
    /// `to_accf`, the blended disparity alone, into the accf buffer there,
    /// for [`guided_median`](Self::guided_median) to finish.
    pub(super) fn postprocess(
        &mut self,
        io: IoLayout,
        shape: Shape,
        input: u32,
        pp: bool,
        to_accf: Option<u32>,
    ) {
        let (h, w) = (shape.height(), shape.width());
        let spec = move |_: &Placed| PostprocessSpec {
            h: h as u32,
            w: w as u32,
            d_off: input,
            pp: pp as u32,
            hdr: 0,
            disp_out: to_accf.unwrap_or(io.disparity as u32),
            depth_out: io.depth as u32,
            to_accf: to_accf.is_some() as Bool32,
        };
        let name = if pp { "post.pp" } else { "post" };
        self.push(name, per_pixel(h * w), Batch::Once, &[], spec)
            .only_pp = Some(pp);
    }

    /// Edge refinement ([`crate::post::guided`]) of the disparity at
    /// `unrefined` in the accf buffer, guided by the image tensor `image`
    /// (batch item 0), then depth: the io buffer's disparity and depth, in
    /// both command buffers.
    pub(super) fn guided_median(
        &mut self,
        io: IoLayout,
        shape: Shape,
        image: View,
        unrefined: u32,
        filter: &GuidedMedian,
    ) -> Result<(), GpuError> {
        filter
            .validate()
            .map_err(|e| GpuError::InvalidInput(e.to_string()))?;
        let reach = filter.radius / filter.step;
        if reach > MAX_GUIDED_REACH {
            return Err(GpuError::InvalidInput(format!(
                "the edge filter reaches {reach} samples either way (radius {} / step {}); the GPU kernel takes at most {MAX_GUIDED_REACH}",
                filter.radius, filter.step
            )));
        }
        let (h, w) = (shape.height(), shape.width());
        let img = self.view(image);
        let step = filter.step;
        let scale = -std::f32::consts::LOG2_E / (2.0 * filter.sigma * filter.sigma);
        let spec = move |p: &Placed| GuidedMedianSpec {
            h: h as u32,
            w: w as u32,
            step: step as u32,
            reach: reach as u32,
            scale_bits: scale.to_bits(),
            img_off: img.off(p),
            img_f32: img.f32,
            d_in: unrefined,
            hdr: 0,
            disp_out: io.disparity as u32,
            depth_out: io.depth as u32,
        };
        self.push(
            "post.refine_edges",
            guided_median_groups(h, w, step),
            Batch::Once,
            &[img.tensor],
            spec,
        )
        .fp32_math = true;
        Ok(())
    }

    /// The reply's map from the io buffer's disparity and depth, into the
    /// io buffer at the header's offset, in both command buffers; its size
    /// is set per frame through the indirect buffer.
    pub(super) fn camera_map(&mut self, io: IoLayout, shape: Shape) {
        let (h, w) = (shape.height(), shape.width());
        let spec = move |_: &Placed| CameraMapSpec {
            h: h as u32,
            w: w as u32,
            hdr: 0,
            disp: io.disparity as u32,
            depth: io.depth as u32,
        };
        let groups = camera_map_groups(MAX_CAMERA_SIDE, MAX_CAMERA_SIDE);
        self.push("post.camera", groups, Batch::Once, &[], spec)
            .indirect = true;
    }
}
