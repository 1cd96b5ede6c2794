//! The Vulkan compute backend.
//!
//! At load, one fixed-shape [`plan`] becomes buffers (allocated once,
//! activations aliased by liveness), one descriptor set (written once), one
//! pipeline per dispatch (specialization constants carry every dimension and
//! offset) and two command buffers, with and without post-processing,
//! recorded once. A frame is then: copy the u8 frame and the sparse
//! disparity into mapped memory, submit, wait on the fence, read disparity
//! and depth from mapped memory. Nothing is created or allocated per frame.
//!
//! Kernels live in kernels/ (GLSL, compiled by build.rs); see
//! kernels/common.glsl for the precision scheme.

pub mod device;
pub mod error;
pub mod memory;
pub mod pipelines;
pub mod plan;

pub use device::{list_devices, DeviceSummary};
pub use error::GpuError;
pub use pipelines::{CacheStatus, KernelVariant};

use crate::engine::{Engine, EngineError, EngineInfo, InferRequest, MapKind, Prediction};
use crate::model::{Shape, Weights};
use crate::prep::FrameView;
use ash::vk;
use error::VkContext;
use memory::Buffer;
use std::mem::MaybeUninit;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Requested arithmetic precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// fp32 storage and arithmetic everywhere.
    Fp32,
    /// fp16 storage (needs storageBuffer16BitAccess), fp16 products where
    /// shaderFloat16 exists; sums always fp32.
    Fp16,
    /// fp16 where the device has both features, else fp32.
    #[default]
    Auto,
}

impl Precision {
    /// `fp32`, `fp16` or `auto`.
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Fp16 => "fp16",
            Precision::Auto => "auto",
        }
    }
}

/// How to build a [`GpuEngine`].
#[derive(Clone, Debug)]
pub struct GpuOptions {
    /// Requested precision.
    pub precision: Precision,
    /// Device index from [`list_devices`]; `None` picks the best.
    pub device: Option<usize>,
    /// Enable the Khronos validation layer and record its messages.
    pub validation: bool,
    /// Record GPU timestamps around every dispatch.
    pub profile: bool,
    /// Directory of the pipeline cache; `None` disables it.
    pub cache_dir: Option<PathBuf>,
    /// Bytes reserved for the u8 frame; a larger frame re-allocates once.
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
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            precision: Precision::Auto,
            device: None,
            validation: std::env::var_os("VOPYD_VK_VALIDATION").is_some_and(|v| v != "0"),
            profile: false,
            cache_dir: pipelines::default_cache_dir(),
            frame_capacity: 1920 * 1200 * 4,
            alias: true,
            fp16_arithmetic: true,
            frame_timeout: Duration::from_secs(300),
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

/// GPU time of one dispatch of the last frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerTime {
    /// Dispatch name.
    pub name: String,
    /// Milliseconds.
    pub ms: f64,
}

/// The Vulkan engine bound to weights at one shape.
pub struct GpuEngine {
    // Field order matters only for `Drop`, which destroys explicitly.
    instance: device::Instance,
    dev: device::Device,
    summary: DeviceSummary,
    variant_kernels: KernelVariant,
    shape: Shape,
    weights_variant: crate::model::Variant,
    plan: plan::Plan,
    elem_bytes: u64,
    act: Buffer,
    wts: Buffer,
    wts32: Buffer,
    accf: Buffer,
    io: Buffer,
    set_layout: vk::DescriptorSetLayout,
    pipeline_layout: vk::PipelineLayout,
    pool: vk::DescriptorPool,
    set: vk::DescriptorSet,
    pipelines: pipelines::Pipelines,
    cmd_pool: vk::CommandPool,
    /// [without PP, with PP].
    cmds: [vk::CommandBuffer; 2],
    fence: vk::Fence,
    queries: Option<vk::QueryPool>,
    /// Per command buffer [without PP, with PP]: the dispatches it runs, named
    /// once at load; each profiled frame only overwrites the times.
    layer_times: [Vec<LayerTime>; 2],
    /// Which of `layer_times` the last profiled frame filled.
    last_profiled: Option<usize>,
    load: LoadReport,
    timeout: Duration,
}

impl GpuEngine {
    /// Builds the plan, allocates everything, creates pipelines and records the frame.
    pub fn new(
        weights: &Weights,
        shape: Shape,
        options: &GpuOptions,
    ) -> Result<GpuEngine, GpuError> {
        let start = Instant::now();
        let instance = device::Instance::new(options.validation)?;
        let devices = instance.devices()?;
        let (physical, summary) = device::choose(&devices, options.device)?;
        let variant_kernels = match options.precision {
            Precision::Fp32 => KernelVariant::F32,
            Precision::Fp16 => {
                if !summary.storage_buffer_16bit {
                    return Err(GpuError::MissingFeature {
                        device: summary.name.clone(),
                        feature: "storageBuffer16BitAccess",
                        precision: "fp16",
                    });
                }
                if summary.shader_float16 && options.fp16_arithmetic {
                    KernelVariant::F16Arith
                } else {
                    KernelVariant::F16Storage
                }
            }
            Precision::Auto => {
                if summary.storage_buffer_16bit && summary.shader_float16 {
                    if options.fp16_arithmetic {
                        KernelVariant::F16Arith
                    } else {
                        KernelVariant::F16Storage
                    }
                } else {
                    KernelVariant::F32
                }
            }
        };
        let dev = device::Device::new(
            &instance,
            physical,
            variant_kernels != KernelVariant::F32,
            variant_kernels == KernelVariant::F16Arith,
        )?;
        let elem_bytes = if variant_kernels == KernelVariant::F32 {
            4
        } else {
            2
        };
        let plan = plan::build(weights, shape, options.alias, elem_bytes as usize);
        let d = &dev.device;
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let needed = |extra: u64| {
            (plan.act_elements as u64 + plan.weights.len() as u64) * elem_bytes
                + (plan.accf_elements + plan.weights32.len()) as u64 * 4
                + extra
        };
        let io_bytes = (plan.io.frame as u64) * 4 + options.frame_capacity as u64;
        let with_need = |e: GpuError| match e {
            GpuError::OutOfMemory { context, .. } => GpuError::OutOfMemory {
                context,
                needed_mib: needed(io_bytes) as f64 / 1048576.0,
            },
            e => e,
        };
        let act = Buffer::new(
            d,
            &dev.memory,
            plan.act_elements as u64 * elem_bytes,
            storage | vk::BufferUsageFlags::TRANSFER_SRC,
            false,
            "activations",
        )
        .map_err(with_need)?;
        let wts = Buffer::new(
            d,
            &dev.memory,
            plan.weights.len() as u64 * elem_bytes,
            storage | vk::BufferUsageFlags::TRANSFER_DST,
            false,
            "weights",
        )
        .map_err(with_need)?;
        let wts32 = Buffer::new(
            d,
            &dev.memory,
            plan.weights32.len() as u64 * 4,
            storage | vk::BufferUsageFlags::TRANSFER_DST,
            false,
            "fp32 weights",
        )
        .map_err(with_need)?;
        let accf = Buffer::new(
            d,
            &dev.memory,
            plan.accf_elements as u64 * 4,
            storage | vk::BufferUsageFlags::TRANSFER_SRC,
            false,
            "disparities",
        )
        .map_err(with_need)?;
        let io = Buffer::new(
            d,
            &dev.memory,
            io_bytes,
            storage,
            true,
            "inputs and outputs",
        )
        .map_err(with_need)?;

        // One layout for all kernels: seven storage buffers (kernels/common.glsl).
        let bindings: Vec<vk::DescriptorSetLayoutBinding> = (0..7)
            .map(|i| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(i)
                    .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let set_layout = unsafe {
            d.create_descriptor_set_layout(
                &vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings),
                None,
            )
        }
        .ctx("creating the descriptor set layout")?;
        let layouts = [set_layout];
        let pipeline_layout = unsafe {
            d.create_pipeline_layout(
                &vk::PipelineLayoutCreateInfo::default().set_layouts(&layouts),
                None,
            )
        }
        .ctx("creating the pipeline layout")?;
        let sizes = [vk::DescriptorPoolSize {
            ty: vk::DescriptorType::STORAGE_BUFFER,
            descriptor_count: 7,
        }];
        let pool = unsafe {
            d.create_descriptor_pool(
                &vk::DescriptorPoolCreateInfo::default()
                    .max_sets(1)
                    .pool_sizes(&sizes),
                None,
            )
        }
        .ctx("creating the descriptor pool")?;
        let set = unsafe {
            d.allocate_descriptor_sets(
                &vk::DescriptorSetAllocateInfo::default()
                    .descriptor_pool(pool)
                    .set_layouts(&layouts),
            )
        }
        .ctx("allocating the descriptor set")?[0];

        let key = pipelines::CacheKey {
            device_uuid: dev.device_uuid,
            driver_version: dev.props.driver_version,
            cache_uuid: dev.props.pipeline_cache_uuid,
        };
        let cache_path = options.cache_dir.as_ref().map(|dir| key.path(dir));
        let (initial, cache_status) = match &cache_path {
            Some(path) => pipelines::read_cache(path, &key),
            None => (Vec::new(), CacheStatus::Disabled),
        };
        let t_pipelines = Instant::now();
        let pipelines = pipelines::Pipelines::new(
            d,
            pipeline_layout,
            &plan.dispatches,
            variant_kernels,
            &initial,
        )?;
        let pipelines_time = t_pipelines.elapsed();
        if let Some(path) = &cache_path {
            pipelines::write_cache(path, &key, &pipelines.cache_data(d));
        }

        let cmd_pool = unsafe {
            d.create_command_pool(
                &vk::CommandPoolCreateInfo::default()
                    .queue_family_index(dev.queue_family)
                    .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER),
                None,
            )
        }
        .ctx("creating the command pool")?;
        let cmd_list = unsafe {
            d.allocate_command_buffers(
                &vk::CommandBufferAllocateInfo::default()
                    .command_pool(cmd_pool)
                    .level(vk::CommandBufferLevel::PRIMARY)
                    .command_buffer_count(3),
            )
        }
        .ctx("allocating command buffers")?;
        let fence = unsafe { d.create_fence(&vk::FenceCreateInfo::default(), None) }
            .ctx("creating the fence")?;
        let queries = if options.profile && dev.timestamps {
            Some(
                unsafe {
                    d.create_query_pool(
                        &vk::QueryPoolCreateInfo::default()
                            .query_type(vk::QueryType::TIMESTAMP)
                            .query_count(plan.dispatches.len() as u32 + 1),
                        None,
                    )
                }
                .ctx("creating the timestamp query pool")?,
            )
        } else {
            if options.profile {
                eprintln!(
                    "vopyd gpu: {} has no compute timestamps; --layers is unavailable",
                    summary.name
                );
            }
            None
        };
        let layer_times = [false, true].map(|pp| {
            if queries.is_none() {
                return Vec::new();
            }
            plan.dispatches
                .iter()
                .filter(|d| d.only_pp.is_none_or(|p| p == pp))
                .map(|d| LayerTime {
                    name: d.name.clone(),
                    ms: 0.0,
                })
                .collect()
        });
        let mut engine = GpuEngine {
            instance,
            dev,
            summary,
            variant_kernels,
            shape,
            weights_variant: weights.variant(),
            plan,
            elem_bytes,
            act,
            wts,
            wts32,
            accf,
            io,
            set_layout,
            pipeline_layout,
            pool,
            set,
            pipelines,
            cmd_pool,
            cmds: [cmd_list[0], cmd_list[1]],
            fence,
            layer_times,
            last_profiled: None,
            queries,
            load: LoadReport {
                total: Duration::ZERO,
                pipelines: pipelines_time,
                cache: cache_status,
            },
            timeout: options.frame_timeout,
        };
        let bytes = weight_bytes(&engine.plan.weights, elem_bytes);
        engine.upload(cmd_list[2], &bytes, engine.wts.buffer)?;
        let bytes = weight_bytes(&engine.plan.weights32, 4);
        engine.upload(cmd_list[2], &bytes, engine.wts32.buffer)?;
        unsafe {
            engine
                .dev
                .device
                .free_command_buffers(engine.cmd_pool, &[cmd_list[2]])
        };
        engine.write_descriptors();
        engine.record()?;
        engine.load.total = start.elapsed();
        Ok(engine)
    }

    /// Copies `bytes` into the device-local `dst` through a staging buffer, once at load.
    fn upload(
        &self,
        cmd: vk::CommandBuffer,
        bytes: &[u8],
        dst: vk::Buffer,
    ) -> Result<(), GpuError> {
        let d = &self.dev.device;
        if bytes.is_empty() {
            return Ok(());
        }
        let staging = Buffer::new(
            d,
            &self.dev.memory,
            bytes.len() as u64,
            vk::BufferUsageFlags::TRANSFER_SRC,
            true,
            "the weights staging buffer",
        )?;
        // SAFETY: the mapping covers `staging.size >= bytes.len()` bytes.
        unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), staging.mapped, bytes.len()) };
        let result = (|| unsafe {
            d.begin_command_buffer(
                cmd,
                &vk::CommandBufferBeginInfo::default()
                    .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .ctx("recording the weight upload")?;
            let region = vk::BufferCopy {
                src_offset: 0,
                dst_offset: 0,
                size: bytes.len() as u64,
            };
            d.cmd_copy_buffer(cmd, staging.buffer, dst, &[region]);
            let barrier = vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::SHADER_READ);
            d.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::DependencyFlags::empty(),
                &[barrier],
                &[],
                &[],
            );
            d.end_command_buffer(cmd)
                .ctx("recording the weight upload")?;
            self.submit_and_wait(cmd, "uploading weights")
        })();
        unsafe { staging.destroy(d) };
        result
    }

    fn write_descriptors(&self) {
        let whole = |b: &Buffer| {
            [vk::DescriptorBufferInfo {
                buffer: b.buffer,
                offset: 0,
                range: vk::WHOLE_SIZE,
            }]
        };
        let infos = [
            whole(&self.act),
            whole(&self.wts),
            whole(&self.io),
            whole(&self.io),
            whole(&self.accf),
            whole(&self.act),
            whole(&self.wts32),
        ];
        let writes: Vec<vk::WriteDescriptorSet> = infos
            .iter()
            .enumerate()
            .map(|(i, info)| {
                vk::WriteDescriptorSet::default()
                    .dst_set(self.set)
                    .dst_binding(i as u32)
                    .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                    .buffer_info(info)
            })
            .collect();
        // SAFETY: the set is not in use by any pending submission.
        unsafe { self.dev.device.update_descriptor_sets(&writes, &[]) };
    }

    /// Records the two frame command buffers: batch 1, and batch 2 with PP.
    fn record(&mut self) -> Result<(), GpuError> {
        let d = &self.dev.device;
        for (slot, pp) in [(0usize, false), (1, true)] {
            let cmd = self.cmds[slot];
            let batch = if pp { 2 } else { 1 };
            unsafe {
                d.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty())
                    .ctx("resetting a command buffer")?;
                d.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())
                    .ctx("recording the frame")?;
                if let Some(q) = self.queries {
                    d.cmd_reset_query_pool(cmd, q, 0, self.plan.dispatches.len() as u32 + 1);
                    d.cmd_write_timestamp(cmd, vk::PipelineStageFlags::TOP_OF_PIPE, q, 0);
                }
                d.cmd_bind_descriptor_sets(
                    cmd,
                    vk::PipelineBindPoint::COMPUTE,
                    self.pipeline_layout,
                    0,
                    &[self.set],
                    &[],
                );
                let barrier = vk::MemoryBarrier::default()
                    .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                    .dst_access_mask(vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE);
                for (i, dispatch) in self.plan.dispatches.iter().enumerate() {
                    if dispatch.only_pp.is_some_and(|p| p != pp) {
                        continue;
                    }
                    d.cmd_bind_pipeline(
                        cmd,
                        vk::PipelineBindPoint::COMPUTE,
                        self.pipelines.pipelines[i],
                    );
                    let [x, y, z] = dispatch.groups_for(batch);
                    d.cmd_dispatch(cmd, x, y, z);
                    // Every dispatch reads what the previous wrote, and aliased
                    // memory is reused, so each waits for the one before.
                    d.cmd_pipeline_barrier(
                        cmd,
                        vk::PipelineStageFlags::COMPUTE_SHADER,
                        vk::PipelineStageFlags::COMPUTE_SHADER,
                        vk::DependencyFlags::empty(),
                        &[barrier],
                        &[],
                        &[],
                    );
                    if let Some(q) = self.queries {
                        d.cmd_write_timestamp(
                            cmd,
                            vk::PipelineStageFlags::COMPUTE_SHADER,
                            q,
                            i as u32 + 1,
                        );
                    }
                }
                let to_host = vk::MemoryBarrier::default()
                    .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                    .dst_access_mask(vk::AccessFlags::HOST_READ);
                d.cmd_pipeline_barrier(
                    cmd,
                    vk::PipelineStageFlags::COMPUTE_SHADER,
                    vk::PipelineStageFlags::HOST,
                    vk::DependencyFlags::empty(),
                    &[to_host],
                    &[],
                    &[],
                );
                d.end_command_buffer(cmd).ctx("recording the frame")?;
            }
        }
        Ok(())
    }

    fn submit_and_wait(&self, cmd: vk::CommandBuffer, what: &str) -> Result<(), GpuError> {
        let d = &self.dev.device;
        let cmds = [cmd];
        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
        unsafe {
            d.queue_submit(self.dev.queue, &submit, self.fence)
                .ctx(what)?;
            let nanos = u64::try_from(self.timeout.as_nanos()).unwrap_or(u64::MAX);
            match d.wait_for_fences(&[self.fence], true, nanos) {
                Ok(()) => {}
                Err(vk::Result::TIMEOUT) => {
                    return Err(GpuError::DeviceLost(format!(
                        "{what} (no answer within {:?})",
                        self.timeout
                    )))
                }
                Err(r) => return Err(GpuError::vk(what, r)),
            }
            d.reset_fences(&[self.fence]).ctx(what)?;
        }
        Ok(())
    }

    /// Grows the frame area of the io buffer; re-records, since the descriptor changes.
    fn grow_frame_capacity(&mut self, bytes: usize) -> Result<(), GpuError> {
        eprintln!("vopyd gpu: frame of {bytes} bytes exceeds the reserved frame memory; reallocating once");
        let size = (self.plan.io.frame * 4 + bytes) as u64;
        let io = Buffer::new(
            &self.dev.device,
            &self.dev.memory,
            size,
            vk::BufferUsageFlags::STORAGE_BUFFER,
            true,
            "inputs and outputs",
        )?;
        // SAFETY: no submission is pending (every frame waits on its fence).
        unsafe { self.io.destroy(&self.dev.device) };
        self.io = io;
        self.write_descriptors();
        self.record()
    }

    /// Runs one frame; see [`Engine::infer`].
    pub fn run(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), GpuError> {
        let n = self.shape.pixels();
        self.run_frame(frame, request)?;
        out.disparity.resize(n, 0.0);
        out.depth.resize(n, 0.0);
        // SAFETY: both vectors hold n values; run_frame waited for the device.
        unsafe {
            self.read_map(MapKind::Disparity, out.disparity.as_mut_ptr());
            self.read_map(MapKind::Depth, out.depth.as_mut_ptr());
        }
        Ok(())
    }

    /// Copies one output map (H×W values) from mapped device memory to `dst`.
    ///
    /// # Safety
    /// `dst` must hold H×W values, and a frame must have completed.
    unsafe fn read_map(&self, map: MapKind, dst: *mut f32) {
        let words = self.io.mapped as *const u32;
        let offset = match map {
            MapKind::Disparity => self.plan.io.disparity,
            MapKind::Depth => self.plan.io.depth,
        };
        // The recorded barrier made the device's writes host-visible before the fence.
        std::ptr::copy_nonoverlapping(words.add(offset) as *const f32, dst, self.shape.pixels());
    }

    /// Writes the inputs to mapped memory, submits the recorded frame and waits.
    fn run_frame(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
    ) -> Result<(), GpuError> {
        let (h2, w2) = self.shape.level(1);
        let io = self.plan.io;
        if self.weights_variant.uses_points() && request.sparse.len() != h2 * w2 {
            return Err(GpuError::InvalidInput(format!(
                "sparse disparity has {} values, the network needs {h2}x{w2} = {}",
                request.sparse.len(),
                h2 * w2
            )));
        }
        let frame_bytes = frame.stride() * (frame.height() - 1)
            + frame.width() * frame.format().bytes_per_pixel();
        if (io.frame * 4) as u64 + frame_bytes as u64 > self.io.size {
            self.grow_frame_capacity(frame_bytes)?;
        }
        let words = self.io.mapped as *mut u32;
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
            ];
            std::ptr::copy_nonoverlapping(header.as_ptr(), words, header.len());
            if self.weights_variant.uses_points() {
                std::ptr::copy_nonoverlapping(
                    request.sparse.as_ptr(),
                    words.add(io.sparse) as *mut f32,
                    h2 * w2,
                );
            }
            std::ptr::copy_nonoverlapping(
                frame.data().as_ptr(),
                self.io.mapped.add(io.frame * 4),
                frame_bytes,
            );
        }
        let pp = request.post_process;
        self.submit_and_wait(self.cmds[pp as usize], "running a frame")?;
        if let Some(q) = self.queries {
            self.read_timestamps(q, pp)?;
        }
        Ok(())
    }

    /// Turns the last frame's timestamps into per-dispatch times, in place:
    /// nothing is allocated per frame, profiled or not.
    fn read_timestamps(&mut self, q: vk::QueryPool, pp: bool) -> Result<(), GpuError> {
        let period = self.dev.props.limits.timestamp_period as f64;
        let times = &mut self.layer_times[pp as usize];
        let device = &self.dev.device;
        // Queries of dispatches not in this command buffer were reset but
        // never written, so read one at a time and only those written.
        let read = |i: usize| -> Result<u64, GpuError> {
            let mut stamp = [0u64; 1];
            unsafe {
                device
                    .get_query_pool_results(
                        q,
                        i as u32,
                        &mut stamp,
                        vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
                    )
                    .ctx("reading timestamps")?;
            }
            Ok(stamp[0])
        };
        let mut prev = read(0)?;
        let mut slot = times.iter_mut();
        for (i, d) in self.plan.dispatches.iter().enumerate() {
            if d.only_pp.is_some_and(|p| p != pp) {
                continue;
            }
            let stamp = read(i + 1)?;
            let t = slot.next().expect("one time per recorded dispatch");
            t.ms = stamp.saturating_sub(prev) as f64 * period / 1e6;
            prev = stamp;
        }
        self.last_profiled = Some(pp as usize);
        Ok(())
    }

    /// GPU time of every dispatch of the last frame (empty unless profiling).
    pub fn layer_times(&self) -> &[LayerTime] {
        self.last_profiled
            .map_or(&[][..], |pp| &self.layer_times[pp])
    }

    /// The chosen device.
    pub fn device(&self) -> &DeviceSummary {
        &self.summary
    }

    /// Which kernel variant runs.
    pub fn kernel_variant(&self) -> KernelVariant {
        self.variant_kernels
    }

    /// What the engine allocated.
    pub fn memory(&self) -> MemoryReport {
        MemoryReport {
            activations: self.act.size,
            activations_unaliased: self.plan.unaliased_elements as u64 * self.elem_bytes,
            weights: self.wts.size + self.wts32.size,
            disparities: self.accf.size,
            io: self.io.size,
        }
    }

    /// Load timings and the pipeline cache outcome.
    pub fn load_report(&self) -> &LoadReport {
        &self.load
    }

    /// Validation messages so far (empty without validation).
    pub fn validation_messages(&self) -> Vec<String> {
        self.instance.messages()
    }

    /// The plan's tensors (names, offsets, shapes).
    pub fn tensors(&self) -> &[plan::TensorInfo] {
        &self.plan.tensors
    }

    /// Reads back activation tensor `name` for both batch items (`2 × C × H × W`)
    /// after a frame, as f32. Meaningful only with `alias = false` (otherwise a
    /// later tensor may have overwritten it). Allocates: for tests, not frames.
    pub fn read_tensor(&self, name: &str) -> Result<Vec<f32>, GpuError> {
        let t = self
            .plan
            .tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| GpuError::InvalidInput(format!("no tensor {name} in the plan")))?;
        let elements = 2 * t.channels * t.height * t.width;
        let eb = if t.wide { 4 } else { self.elem_bytes };
        let bytes = self.read_buffer(&self.act, t.offset as u64 * eb, elements as u64 * eb)?;
        Ok(if eb == 4 {
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect()
        } else {
            bytes
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes(c.try_into().unwrap()).to_f32())
                .collect()
        })
    }

    /// Reads the fp32 disparity buffer: PyD-Net's D for both items, then the final d for both.
    pub fn read_disparities(&self) -> Result<Vec<f32>, GpuError> {
        let bytes = self.read_buffer(&self.accf, 0, self.accf.size)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }

    fn read_buffer(&self, src: &Buffer, offset: u64, size: u64) -> Result<Vec<u8>, GpuError> {
        let d = &self.dev.device;
        let staging = Buffer::new(
            d,
            &self.dev.memory,
            size,
            vk::BufferUsageFlags::TRANSFER_DST,
            true,
            "a readback buffer",
        )?;
        let result = (|| unsafe {
            let cmd = d
                .allocate_command_buffers(
                    &vk::CommandBufferAllocateInfo::default()
                        .command_pool(self.cmd_pool)
                        .level(vk::CommandBufferLevel::PRIMARY)
                        .command_buffer_count(1),
                )
                .ctx("allocating a readback command buffer")?[0];
            d.begin_command_buffer(
                cmd,
                &vk::CommandBufferBeginInfo::default()
                    .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .ctx("recording a readback")?;
            d.cmd_copy_buffer(
                cmd,
                src.buffer,
                staging.buffer,
                &[vk::BufferCopy {
                    src_offset: offset,
                    dst_offset: 0,
                    size,
                }],
            );
            let barrier = vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ);
            d.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &[barrier],
                &[],
                &[],
            );
            d.end_command_buffer(cmd).ctx("recording a readback")?;
            let r = self.submit_and_wait(cmd, "reading back a buffer");
            d.free_command_buffers(self.cmd_pool, &[cmd]);
            r?;
            Ok(std::slice::from_raw_parts(staging.mapped, size as usize).to_vec())
        })();
        unsafe { staging.destroy(d) };
        result
    }
}

fn weight_bytes(values: &[f32], elem_bytes: u64) -> Vec<u8> {
    if elem_bytes == 4 {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    } else {
        values
            .iter()
            .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
            .collect()
    }
}

impl Drop for GpuEngine {
    fn drop(&mut self) {
        let d = &self.dev.device;
        // SAFETY: after the device is idle nothing uses these objects; each is destroyed once.
        unsafe {
            let _ = d.device_wait_idle();
            if let Some(q) = self.queries {
                d.destroy_query_pool(q, None);
            }
            d.destroy_fence(self.fence, None);
            d.destroy_command_pool(self.cmd_pool, None);
            self.pipelines.destroy(d);
            d.destroy_descriptor_pool(self.pool, None);
            d.destroy_pipeline_layout(self.pipeline_layout, None);
            d.destroy_descriptor_set_layout(self.set_layout, None);
            for b in [&self.act, &self.wts, &self.wts32, &self.accf, &self.io] {
                b.destroy(d);
            }
            d.destroy_device(None);
        }
        // `instance` drops after this, destroying the messenger and the instance.
    }
}

impl Engine for GpuEngine {
    fn model(&self) -> (crate::model::Shape, crate::model::Variant) {
        (self.shape, self.weights_variant)
    }

    fn info(&self) -> EngineInfo {
        EngineInfo {
            backend: "gpu".into(),
            device: format!(
                "{} ({}, Vulkan {})",
                self.summary.name, self.summary.kind, self.summary.api_version
            ),
            precision: match self.variant_kernels {
                KernelVariant::F32 => "fp32",
                _ => "fp16",
            }
            .into(),
            variant: self.weights_variant,
            shape: self.shape,
        }
    }

    fn infer(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        out: &mut Prediction,
    ) -> Result<(), EngineError> {
        self.run(frame, request, out).map_err(engine_error)
    }

    /// The one copy out: from mapped device memory straight into `dst`.
    fn infer_map(
        &mut self,
        frame: &FrameView<'_>,
        request: &InferRequest<'_>,
        map: MapKind,
        dst: &mut [MaybeUninit<f32>],
        _scratch: &mut Prediction,
    ) -> Result<(), EngineError> {
        crate::engine::check_map_len(dst.len(), self.shape.pixels())?;
        self.run_frame(frame, request).map_err(engine_error)?;
        // SAFETY: dst holds H×W values (checked) and the frame completed.
        unsafe { self.read_map(map, dst.as_mut_ptr() as *mut f32) };
        Ok(())
    }
}

fn engine_error(e: GpuError) -> EngineError {
    match e {
        GpuError::InvalidInput(m) => EngineError::InvalidInput(m),
        e => EngineError::Device(e.to_string()),
    }
}
