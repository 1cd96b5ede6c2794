//! The Vulkan compute backend.
//!
//! At load, one fixed-shape [`plan`] becomes buffers (allocated once,
//! activations aliased by liveness), one descriptor set (written once), one
//! pipeline per dispatch (specialization constants carry every dimension and
//! offset) and two command buffers, with and without post-processing,
//! recorded once. A frame is then: copy the u8 frame and the sparse
//! disparity into mapped memory, submit, wait on the fence, read disparity
//! and depth (or the reply's camera-size map, which the frame's last
//! dispatch makes, sized through an indirect dispatch) from mapped memory.
//! Nothing is created or allocated per frame.
//!
//! Kernels live in kernels/ (GLSL, compiled by build.rs); see
//! kernels/common.glsl for the precision scheme.

//!
//! The engine is assembled from parts that each do one job, and every Vulkan
//! object is held by an owner that destroys it ([`owned`]): the [`context`]
//! (instance and device), the [`arena`] (buffers), the descriptors, the
//! pipelines, the [`recorder`] (command buffers, fence, submission) and the
//! [`profiler`] (timestamps); [`readback`] copies tensors out for tests.

mod arena;
mod context;
mod descriptors;
pub mod device;
pub mod error;
pub mod kernels;
mod live;
pub mod memory;
mod owned;
pub mod pipelines;
pub mod plan;
mod profiler;
mod readback;
mod recorder;

pub use device::{list_devices, DeviceSummary, ValidationLog};
pub use error::GpuError;
pub use live::live_objects;
pub use pipelines::{CacheStatus, KernelVariant};
pub use plan::ConvFamily;

use crate::engine::{
    Engine, EngineBackend, EngineError, EngineInfo, InferRequest, MapKind, MapRequest, Prediction,
};
use crate::model::{Shape, Weights};
use crate::prep::FrameView;
use arena::Arena;
use context::Context;
use descriptors::Descriptors;
use pipelines::Pipelines;
use profiler::Profiler;
use recorder::Recorder;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Bytes of `frame` as the engine copies it: every row but the last at its
/// stride, the last one only as wide as its pixels.
fn frame_bytes(frame: &FrameView<'_>) -> usize {
    frame.stride() * (frame.height() - 1) + frame.width() * frame.format().bytes_per_pixel()
}

/// Requested arithmetic precision (one type for every engine).
pub use crate::engine::Precision;

/// How to build a [`GpuEngine`].
#[derive(Clone, Debug)]
pub struct GpuOptions {
    /// Requested precision.
    pub precision: Precision,
    /// Device index from [`list_devices`]; `None` picks the best.
    pub device: Option<usize>,
    /// Enable the Khronos validation layer and record its messages.
    pub validation: bool,
    /// With `validation`, also its synchronization validation: every buffer
    /// access of every dispatch is tracked, and a missing or too-weak
    /// barrier is reported (`SYNC-HAZARD-*`) even where the device, like
    /// lavapipe, runs dispatches one after another and so forgives it.
    /// `VOPYD_VK_VALIDATION=nosync` turns it off for a command.
    pub sync_validation: bool,
    /// Where validation messages go (a fresh log if `None`). Keep a clone to
    /// read what the layer said after the engine is dropped or its
    /// construction failed, teardown included.
    pub validation_log: Option<ValidationLog>,
    /// Record GPU timestamps around every dispatch.
    pub profile: bool,
    /// Directory of the pipeline cache; `None` disables it.
    pub cache_dir: Option<PathBuf>,
    /// Bytes reserved for the u8 frame and, after it, a camera-size reply map
    /// (`Engine::infer_map`); a frame and map that need more re-allocate once.
    pub frame_capacity: usize,
    /// Let tensors with disjoint lifetimes share memory (off only to inspect intermediates).
    pub alias: bool,
    /// With fp16, multiply in fp16 where the device has shaderFloat16 (sums stay fp32);
    /// off keeps fp16 storage but multiplies in fp32.
    pub fp16_arithmetic: bool,
    /// How long to wait for a frame before calling the device lost. Real GPUs
    /// report hangs through their driver's watchdog long before; this bounds
    /// CPU implementations on an overloaded machine.
    pub frame_timeout: Duration,
    /// Run every convolution that this family can take with it, instead of
    /// the family the planner's rule picks (see [`plan::conv_family`]): to
    /// compare the families (`vopyd bench --conv-family`) and test each.
    pub conv_family: Option<ConvFamily>,
    /// Refine every frame's depth edges ([`crate::post::guided`]) with the
    /// default filter scaled to the network's width, on the device
    /// (kernels/guided_median.comp), before depth.
    pub refine_edges: bool,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            precision: Precision::Auto,
            device: None,
            validation: std::env::var_os("VOPYD_VK_VALIDATION").is_some_and(|v| v != "0"),
            sync_validation: std::env::var_os("VOPYD_VK_VALIDATION").is_none_or(|v| v != "nosync"),
            validation_log: None,
            profile: false,
            cache_dir: pipelines::default_cache_dir(),
            frame_capacity: 1920 * 1200 * 4,
            alias: true,
            fp16_arithmetic: true,
            frame_timeout: Duration::from_secs(300),
            conv_family: None,
            refine_edges: false,
        }
    }
}

/// Device memory the engine holds, in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryReport {
    /// The activation arena (peak of live tensors, both batch items).
    pub activations: u64,
    /// The arena had no two tensors shared memory.
    pub activations_unaliased: u64,
    /// Packed weights.
    pub weights: u64,
    /// fp32 disparities.
    pub disparities: u64,
    /// Host-visible inputs and outputs (frame capacity included).
    pub io: u64,
}

impl MemoryReport {
    /// Everything the engine allocated on the device.
    pub fn total(&self) -> u64 {
        self.activations + self.weights + self.disparities + self.io
    }
}

/// How long loading took.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadReport {
    /// Whole construction.
    pub total: Duration,
    /// Pipeline creation alone (what the cache speeds up).
    pub pipelines: Duration,
    /// What happened with the cache file.
    pub cache: CacheStatus,
}

pub use crate::engine::LayerTime;

/// The Vulkan engine bound to weights at one shape.
pub struct GpuEngine {
    // Dropped first: it waits for the device, so whatever a frame still
    // uses is idle before the owners below destroy it. The rest may drop in
    // any order; each object holds the device, which holds the instance.
    recorder: Recorder,
    profiler: Profiler,
    pipelines: Pipelines,
    descriptors: Descriptors,
    arena: Arena,
    ctx: Context,
    shape: Shape,
    weights_variant: crate::model::Variant,
    plan: plan::Plan,
    load: LoadReport,
    /// The io buffer was replaced but the frames are not recorded again yet.
    stale: bool,
    /// The frame refines its depth edges (`GpuOptions::refine_edges`).
    refine_edges: bool,
}

impl GpuEngine {
    /// Builds the plan, allocates everything, creates pipelines and records the frame.
    pub fn new(
        weights: &Weights,
        shape: Shape,
        options: &GpuOptions,
    ) -> Result<GpuEngine, GpuError> {
        let start = Instant::now();
        let ctx = Context::new(options)?;
        let device = &ctx.device;
        let plan = plan::build_with(
            weights,
            shape,
            options.alias,
            ctx.elem_bytes() as usize,
            options.conv_family,
            options
                .refine_edges
                .then(|| crate::post::GuidedMedian::default_for_width(shape.width())),
        )?;
        let arena = Arena::new(device, &plan, ctx.elem_bytes(), options.frame_capacity)?;
        let descriptors = Descriptors::new(device, plan.dispatches.iter().map(|d| d.window))?;

        let key = pipelines::CacheKey {
            device_uuid: device.device_uuid,
            driver_version: device.props.driver_version,
            cache_uuid: device.props.pipeline_cache_uuid,
        };
        let cache_path = options.cache_dir.as_ref().map(|dir| key.path(dir));
        let (initial, cache_status) = match &cache_path {
            Some(path) => pipelines::read_cache(path, &key),
            None => (Vec::new(), CacheStatus::Disabled),
        };
        let t_pipelines = Instant::now();
        let pipelines = Pipelines::new(
            device,
            descriptors.pipeline_layout(),
            &plan.dispatches,
            ctx.variant,
            &initial,
        )?;
        let pipelines_time = t_pipelines.elapsed();
        if let Some(path) = &cache_path {
            pipelines::write_cache(path, &key, &pipelines.cache_data(&device.raw));
        }

        let profiler = Profiler::new(device, &plan, options.profile, &ctx.summary.name)?;
        let recorder = Recorder::new(device, options.frame_timeout)?;
        arena.upload_weights(device, &recorder, &plan)?;
        // SAFETY: nothing has been submitted with the set yet.
        unsafe { descriptors.write(&arena) };
        recorder.record(&plan, &pipelines, &descriptors, &profiler, &arena.indirect)?;
        Ok(GpuEngine {
            recorder,
            profiler,
            pipelines,
            descriptors,
            arena,
            ctx,
            shape,
            weights_variant: weights.variant(),
            plan,
            load: LoadReport {
                total: start.elapsed(),
                pipelines: pipelines_time,
                cache: cache_status,
            },
            stale: false,
            refine_edges: options.refine_edges,
        })
    }

    /// Grows the io buffer's tail (the frame, then the camera-size map) to
    /// `bytes`; re-records, since the descriptor changes.
    fn grow_io_tail(&mut self, bytes: usize) -> Result<(), GpuError> {
        eprintln!("vopyd gpu: a frame and its map of {bytes} bytes exceed the reserved io memory; reallocating once");
        // No submission is pending (every frame waits on its fence).
        self.arena.grow_io(&self.ctx.device, &self.plan, bytes)?;
        // SAFETY: as above.
        unsafe { self.descriptors.write(&self.arena) };
        self.rerecord()
    }

    /// Records both frames again; until that succeeds the recording is
    /// stale (it names a buffer that is gone), and the next frame retries
    /// before it submits anything.
    fn rerecord(&mut self) -> Result<(), GpuError> {
        self.stale = true;
        self.recorder.record(
            &self.plan,
            &self.pipelines,
            &self.descriptors,
            &self.profiler,
            &self.arena.indirect,
        )?;
        self.stale = false;
        Ok(())
    }

    /// Runs one frame; see [`Engine::infer`].
    pub fn run(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), GpuError> {
        let n = self.shape.pixels();
        self.run_frame(frame, request, None)?;
        out.disparity.resize(n, 0.0);
        out.depth.resize(n, 0.0);
        // SAFETY: both vectors hold H×W values; run_frame waited for the device.
        unsafe {
            self.read_io(self.plan.io.disparity, &mut out.disparity);
            self.read_io(self.plan.io.depth, &mut out.depth);
        }
        Ok(())
    }

    /// Copies `dst.len()` floats from the io buffer at word `offset` to `dst`.
    ///
    /// # Safety
    /// The io buffer holds them there, and a frame has completed.
    unsafe fn read_io(&self, offset: usize, dst: &mut [f32]) {
        let words = self.arena.io.mapped as *const f32;
        // The recorded barrier made the device's writes host-visible before the fence.
        std::ptr::copy_nonoverlapping(words.add(offset), dst.as_mut_ptr(), dst.len());
    }

    /// Word offset of the reply's map after a frame of `frame_bytes`: the
    /// frame's end, on a 16-byte boundary.
    fn map_offset(&self, frame_bytes: usize) -> usize {
        self.plan.io.frame + frame_bytes.div_ceil(16) * 4
    }

    /// Writes the inputs to mapped memory, submits the recorded frame and
    /// waits. With `map`, the frame's last dispatch writes that map
    /// (kernels/camera_map.comp) at the word offset this returns; without,
    /// that dispatch runs no workgroup.
    fn run_frame(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        map: Option<&MapRequest>,
    ) -> Result<usize, GpuError> {
        let (h2, w2) = self.shape.sparse(self.weights_variant);
        let io = self.plan.io;
        if self.weights_variant.uses_points() && request.sparse.len() != h2 * w2 {
            return Err(GpuError::InvalidInput(format!(
                "sparse disparity has {} values, the network needs {h2}x{w2} = {}",
                request.sparse.len(),
                h2 * w2
            )));
        }
        let frame_bytes = frame_bytes(frame);
        let map_off = self.map_offset(frame_bytes);
        let map_len = map.map_or(0, |m| m.len());
        let tail_bytes = (map_off - io.frame + map_len) * 4;
        if (io.frame * 4 + tail_bytes) as u64 > self.arena.io.size {
            self.grow_io_tail(tail_bytes)?;
        } else if self.stale {
            self.rerecord()?;
        }
        let (rows, cols, mode) = match map {
            Some(m) => (m.grid.0, m.grid.1, plan::CameraMapMode::of(m) as u32),
            None => (0, 0, 0),
        };
        let groups = plan::camera_map_groups(rows, cols);
        let mapped = self.arena.io.mapped;
        let words = mapped as *mut u32;
        // SAFETY: the mapping covers the header, SD and frame regions (checked
        // above), and the device is idle between frames.
        unsafe {
            let header = [
                frame.width() as u32,
                frame.height() as u32,
                frame.stride() as u32,
                frame.format() as u32,
                request.depth.scale.to_bits(),
                request.depth.max_depth_m.to_bits(),
                cols as u32,
                rows as u32,
                map_off as u32,
                mode,
            ];
            std::ptr::copy_nonoverlapping(header.as_ptr(), words, header.len());
            // SAFETY: the indirect buffer holds 16 bytes, mapped.
            std::ptr::copy_nonoverlapping(
                groups.as_ptr(),
                self.arena.indirect.mapped as *mut u32,
                groups.len(),
            );
            if self.weights_variant.uses_points() {
                std::ptr::copy_nonoverlapping(
                    request.sparse.as_ptr(),
                    words.add(io.sparse) as *mut f32,
                    h2 * w2,
                );
            }
            std::ptr::copy_nonoverlapping(
                frame.data().as_ptr(),
                mapped.add(io.frame * 4),
                frame_bytes,
            );
        }
        let pp = request.post_process;
        self.recorder.run_frame(pp)?;
        self.profiler.read(&self.ctx.device.raw, &self.plan, pp)?;
        Ok(map_off)
    }

    /// Whether kernels/camera_map.comp can write `map` after a frame of
    /// `frame_bytes`: sides up to [`plan::MAX_CAMERA_SIDE`], and the io
    /// buffer with the map in it within 2^27 bytes, the smallest
    /// maxStorageBufferRange Vulkan allows (the io buffer is bound whole).
    /// Anything larger is resampled on the CPU by the same rule.
    fn maps_on_device(&self, map: &MapRequest, frame_bytes: usize) -> bool {
        let io_bytes = (self.map_offset(frame_bytes) + map.len()) as u64 * 4;
        map.grid.0 <= plan::MAX_CAMERA_SIDE
            && map.grid.1 <= plan::MAX_CAMERA_SIDE
            && io_bytes <= plan::WEIGHT_WINDOW_BYTES as u64
    }

    /// The chosen device.
    pub fn device(&self) -> &DeviceSummary {
        &self.ctx.summary
    }

    /// Which kernel variant runs.
    pub fn kernel_variant(&self) -> KernelVariant {
        self.ctx.variant
    }

    /// What the engine allocated.
    pub fn memory(&self) -> MemoryReport {
        self.arena.report()
    }

    /// Load timings and the pipeline cache outcome.
    pub fn load_report(&self) -> &LoadReport {
        &self.load
    }

    /// Validation messages so far (empty without validation).
    pub fn validation_messages(&self) -> Vec<String> {
        self.ctx.messages()
    }

    /// The plan's tensors (names, offsets, shapes).
    pub fn tensors(&self) -> &[plan::TensorInfo] {
        &self.plan.tensors
    }

    /// Re-records both frames without the barriers between dispatches, so
    /// that each dispatch reads what the one before wrote with nothing
    /// ordering the two: only for the test that shows synchronization
    /// validation reports such hazards. A frame run afterwards races on a
    /// real GPU (lavapipe runs dispatches one after another, so it does not).
    #[doc(hidden)]
    pub fn record_without_barriers(&mut self) -> Result<(), GpuError> {
        self.recorder.record_with(
            &self.plan,
            &self.pipelines,
            &self.descriptors,
            &self.profiler,
            &self.arena.indirect,
            false,
        )
    }
}

impl Engine for GpuEngine {
    fn model(&self) -> (crate::model::Shape, crate::model::Variant) {
        (self.shape, self.weights_variant)
    }

    fn info(&self) -> EngineInfo {
        EngineInfo {
            backend: EngineBackend::Gpu,
            device: format!(
                "{} ({}, Vulkan {})",
                self.ctx.summary.name, self.ctx.summary.kind, self.ctx.summary.api_version
            ),
            precision: match self.ctx.variant {
                KernelVariant::F32 => Precision::Fp32,
                _ => Precision::Fp16,
            },
            variant: self.weights_variant,
            shape: self.shape,
            refine_edges: self.refine_edges,
        }
    }

    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError> {
        Ok(self.run(frame, request, out)?)
    }

    /// The one copy out: from mapped device memory straight into `dst`.
    /// A map off the network's grid or with REP 118 marking is made on the
    /// device by the frame's last dispatch (kernels/camera_map.comp), so
    /// the copy out is the reply's own map whatever its size.
    fn infer_map(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        map: &MapRequest,
        dst: &mut [f32],
        scratch: &mut Prediction,
    ) -> Result<(), EngineError> {
        map.check(dst.len())?;
        if map.is_plain(self.shape) {
            self.run_frame(frame, request, None)?;
            let offset = match map.kind {
                MapKind::Disparity => self.plan.io.disparity,
                MapKind::Depth => self.plan.io.depth,
            };
            // SAFETY: dst holds H×W values (checked) and the frame completed.
            unsafe { self.read_io(offset, dst) };
        } else if self.maps_on_device(map, frame_bytes(frame)) {
            let offset = self.run_frame(frame, request, Some(map))?;
            // SAFETY: run_frame sized the io buffer for map.len() values at
            // `offset`, dst holds as many (checked), and the frame completed.
            unsafe { self.read_io(offset, dst) };
        } else {
            self.run(frame, request, scratch)?;
            let net = (self.shape.height(), self.shape.width());
            crate::post::finish_map(scratch, net, map, &request.depth, dst);
        }
        Ok(())
    }

    fn layer_times(&self) -> &[LayerTime] {
        self.profiler.layer_times()
    }
}
