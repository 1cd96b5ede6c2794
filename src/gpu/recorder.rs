//! The recorder: the command pool, the two frame command buffers (without
//! and with post-processing) recorded once, one command buffer for one-off
//! copies (weights upload, test readback), the fence, and submission.

use super::descriptors::Descriptors;
use super::device::Device;
use super::error::{GpuError, VkContext};
use super::memory::Buffer;
use super::owned::Owned;
use super::pipelines::Pipelines;
use super::plan::Plan;
use super::profiler::Profiler;
use ash::vk;
use std::sync::Arc;
use std::time::Duration;

/// Command buffers, their pool and the fence every submission waits on.
pub(crate) struct Recorder {
    device: Arc<Device>,
    // Command buffers are freed with their pool.
    _pool: Owned<vk::CommandPool>,
    /// [without PP, with PP].
    frames: [vk::CommandBuffer; 2],
    once: vk::CommandBuffer,
    fence: Owned<vk::Fence>,
    timeout: Duration,
}

impl Recorder {
    /// Creates the pool, three command buffers and the fence; `timeout`
    /// bounds every wait.
    pub fn new(device: &Arc<Device>, timeout: Duration) -> Result<Recorder, GpuError> {
        let d = &device.raw;
        let info = vk::CommandPoolCreateInfo::default()
            .queue_family_index(device.queue_family)
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        // SAFETY: valid create infos on a live device.
        let pool = unsafe {
            Owned::new(
                device,
                d.create_command_pool(&info, None),
                "creating the command pool",
            )
        }?;
        let cmds = unsafe {
            d.allocate_command_buffers(
                &vk::CommandBufferAllocateInfo::default()
                    .command_pool(pool.get())
                    .level(vk::CommandBufferLevel::PRIMARY)
                    .command_buffer_count(3),
            )
        }
        .ctx("allocating command buffers")?;
        let fence = unsafe {
            Owned::new(
                device,
                d.create_fence(&vk::FenceCreateInfo::default(), None),
                "creating the fence",
            )
        }?;
        Ok(Recorder {
            device: device.clone(),
            _pool: pool,
            frames: [cmds[0], cmds[1]],
            once: cmds[2],
            fence,
            timeout,
        })
    }

    /// Records the two frame command buffers: batch 1, and batch 2 with PP.
    /// `indirect` holds the workgroup count of the plan's indirect dispatch.
    pub fn record(
        &self,
        plan: &Plan,
        pipelines: &Pipelines,
        descriptors: &Descriptors,
        profiler: &Profiler,
        indirect: &Buffer,
    ) -> Result<(), GpuError> {
        self.record_with(plan, pipelines, descriptors, profiler, indirect, true)
    }

    /// [`record`](Self::record), but without the barriers between
    /// dispatches when `barriers` is false (the fault that the
    /// synchronization-validation test plants).
    pub fn record_with(
        &self,
        plan: &Plan,
        pipelines: &Pipelines,
        descriptors: &Descriptors,
        profiler: &Profiler,
        indirect: &Buffer,
        barriers: bool,
    ) -> Result<(), GpuError> {
        let d = &self.device.raw;
        for (slot, pp) in [(0usize, false), (1, true)] {
            let cmd = self.frames[slot];
            let batch = if pp { 2 } else { 1 };
            // SAFETY: no submission of `cmd` is pending (every frame waits on
            // the fence), and everything it names outlives it.
            unsafe {
                d.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty())
                    .ctx("resetting a command buffer")?;
                d.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default())
                    .ctx("recording the frame")?;
                profiler.begin(d, cmd);
                let mut bound = None;
                let barrier = vk::MemoryBarrier::default()
                    .src_access_mask(vk::AccessFlags::SHADER_WRITE)
                    .dst_access_mask(vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE);
                for (i, dispatch) in plan.dispatches.iter().enumerate() {
                    if dispatch.only_pp.is_some_and(|p| p != pp) {
                        continue;
                    }
                    if bound != Some(dispatch.window) {
                        descriptors.bind(d, cmd, dispatch.window);
                        bound = Some(dispatch.window);
                    }
                    d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, pipelines.get(i));
                    if dispatch.indirect {
                        // The host wrote the count before the submission,
                        // which makes it visible to the device.
                        d.cmd_dispatch_indirect(cmd, indirect.raw(), 0);
                    } else {
                        let [x, y, z] = dispatch.groups_for(batch);
                        d.cmd_dispatch(cmd, x, y, z);
                    }
                    // Every dispatch reads what the previous wrote, and aliased
                    // memory is reused, so each waits for the one before.
                    if barriers {
                        d.cmd_pipeline_barrier(
                            cmd,
                            vk::PipelineStageFlags::COMPUTE_SHADER,
                            vk::PipelineStageFlags::COMPUTE_SHADER,
                            vk::DependencyFlags::empty(),
                            &[barrier],
                            &[],
                            &[],
                        );
                    }
                    profiler.after(d, cmd, i);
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

    /// Runs the recorded frame (with or without PP) and waits for it.
    pub fn run_frame(&self, pp: bool) -> Result<(), GpuError> {
        self.submit_and_wait(self.frames[pp as usize], "running a frame")
    }

    /// Copies `size` bytes from `src` at `src_offset` to the start of `dst`
    /// and waits; `dst_access` at `dst_stage` is who reads `dst` next.
    #[allow(clippy::too_many_arguments)]
    pub fn copy(
        &self,
        src: &Buffer,
        src_offset: u64,
        dst: &Buffer,
        size: u64,
        dst_access: vk::AccessFlags,
        dst_stage: vk::PipelineStageFlags,
        what: &str,
    ) -> Result<(), GpuError> {
        let d = &self.device.raw;
        let cmd = self.once;
        // SAFETY: `once` is idle (every use waits), both buffers are alive
        // across the wait.
        unsafe {
            d.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty())
                .ctx(what)?;
            d.begin_command_buffer(
                cmd,
                &vk::CommandBufferBeginInfo::default()
                    .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .ctx(what)?;
            let region = vk::BufferCopy {
                src_offset,
                dst_offset: 0,
                size,
            };
            d.cmd_copy_buffer(cmd, src.raw(), dst.raw(), &[region]);
            let barrier = vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(dst_access);
            d.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                dst_stage,
                vk::DependencyFlags::empty(),
                &[barrier],
                &[],
                &[],
            );
            d.end_command_buffer(cmd).ctx(what)?;
        }
        let result = self.submit_and_wait(cmd, what);
        if result.is_err() {
            // The caller frees its staging buffer next: the copy must be over.
            // SAFETY: plain wait on a live device.
            let _ = unsafe { d.device_wait_idle() };
        }
        result
    }

    fn submit_and_wait(&self, cmd: vk::CommandBuffer, what: &str) -> Result<(), GpuError> {
        let d = &self.device.raw;
        let cmds = [cmd];
        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
        let fence = [self.fence.get()];
        // SAFETY: the command buffer is recorded and not pending; the fence is unsignalled.
        unsafe {
            d.queue_submit(self.device.queue, &submit, fence[0])
                .ctx(what)?;
            let nanos = u64::try_from(self.timeout.as_nanos()).unwrap_or(u64::MAX);
            match d.wait_for_fences(&fence, true, nanos) {
                Ok(()) => {}
                Err(vk::Result::TIMEOUT) => {
                    return Err(GpuError::DeviceLost(format!(
                        "{what} (no answer within {:?})",
                        self.timeout
                    )))
                }
                Err(r) => return Err(GpuError::vk(what, r)),
            }
            d.reset_fences(&fence).ctx(what)
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Whatever was submitted with objects of this engine (a frame that
        // timed out) must finish before its owners destroy them; the recorder
        // is created after them and so dropped before them.
        // SAFETY: plain wait on a live device.
        let _ = unsafe { self.device.raw.device_wait_idle() };
    }
}
