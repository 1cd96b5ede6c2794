//! The memory arena: the engine's five buffers, sized from the plan and
//! allocated once, the weights uploaded once through a staging copy, the
//! one buffer that may grow (the io buffer's tail: the frame, and the
//! camera-size map after it), and the indirect buffer that sizes the
//! camera-size map's dispatch.

use super::device::Device;
use super::error::GpuError;
use super::memory::Buffer;
use super::plan::Plan;
use super::recorder::Recorder;
use super::MemoryReport;
use ash::vk;
use std::sync::Arc;

/// The buffers every kernel binds (kernels/common.glsl names them).
pub(crate) struct Arena {
    /// Activations, aliased by liveness (both batch items).
    pub act: Buffer,
    /// Packed weights in storage precision.
    pub wts: Buffer,
    /// The fp32 branch's weights and the Winograd-transformed weights.
    pub wts32: Buffer,
    /// fp32 disparities (PyD-Net's D and the final d).
    pub accf: Buffer,
    /// Host-visible header, sparse input, outputs, the u8 frame and the
    /// camera-size map.
    pub io: Buffer,
    /// Host-visible workgroup count of the `post.camera` dispatch
    /// (`VkDispatchIndirectCommand`), written for each frame. Its own
    /// buffer, so that no shader's binding covers what the indirect read
    /// reads.
    pub indirect: Buffer,
    elem_bytes: u64,
    unaliased: u64,
}

impl Arena {
    /// Allocates every buffer of `plan` with `elem_bytes` per stored
    /// element and `frame_capacity` bytes reserved for the frame. An
    /// out-of-memory error states what the whole plan needs.
    pub fn new(
        device: &Arc<Device>,
        plan: &Plan,
        elem_bytes: u64,
        frame_capacity: usize,
    ) -> Result<Arena, GpuError> {
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let io_bytes = plan.io.frame as u64 * 4 + frame_capacity as u64;
        let needed = (plan.act_elements as u64 + plan.weights.len() as u64) * elem_bytes
            + (plan.accf_elements + plan.weights32.len()) as u64 * 4
            + io_bytes;
        let with_need = |e: GpuError| match e {
            GpuError::OutOfMemory { context, .. } => GpuError::OutOfMemory {
                context,
                needed_mib: needed as f64 / 1048576.0,
            },
            e => e,
        };
        let local = |size: u64, usage, what| {
            Buffer::new(device, size, storage | usage, false, what).map_err(with_need)
        };
        let windowed = |size: u64, what| {
            Buffer::new_windowed(
                device,
                size,
                storage | vk::BufferUsageFlags::TRANSFER_DST,
                what,
            )
            .map_err(with_need)
        };
        Ok(Arena {
            act: local(
                plan.act_elements as u64 * elem_bytes,
                vk::BufferUsageFlags::TRANSFER_SRC,
                "activations",
            )?,
            wts: windowed(plan.weights.len() as u64 * elem_bytes, "weights")?,
            wts32: windowed(plan.weights32.len() as u64 * 4, "fp32 weights")?,
            accf: local(
                plan.accf_elements as u64 * 4,
                vk::BufferUsageFlags::TRANSFER_SRC,
                "disparities",
            )?,
            io: Buffer::new(device, io_bytes, storage, true, "inputs and outputs")
                .map_err(with_need)?,
            indirect: Buffer::new(
                device,
                16,
                vk::BufferUsageFlags::INDIRECT_BUFFER,
                true,
                "the camera map's workgroup count",
            )
            .map_err(with_need)?,
            elem_bytes,
            unaliased: plan.unaliased_elements as u64 * elem_bytes,
        })
    }

    /// Copies the plan's packed weights into their device-local buffers.
    pub fn upload_weights(
        &self,
        device: &Arc<Device>,
        recorder: &Recorder,
        plan: &Plan,
    ) -> Result<(), GpuError> {
        let bytes = weight_bytes(&plan.weights, self.elem_bytes);
        upload(device, recorder, &bytes, &self.wts)?;
        let bytes = weight_bytes(&plan.weights32, 4);
        upload(device, recorder, &bytes, &self.wts32)
    }

    /// Replaces the io buffer by one whose tail (from the frame on) holds
    /// `tail_bytes`; the caller rewrites the descriptors and re-records.
    pub fn grow_io(
        &mut self,
        device: &Arc<Device>,
        plan: &Plan,
        tail_bytes: usize,
    ) -> Result<(), GpuError> {
        let size = (plan.io.frame * 4 + tail_bytes) as u64;
        // The old buffer is released only once the new one exists.
        self.io = Buffer::new(
            device,
            size,
            vk::BufferUsageFlags::STORAGE_BUFFER,
            true,
            "inputs and outputs",
        )?;
        Ok(())
    }

    /// Bytes per element of storage precision (4 or 2).
    pub fn elem_bytes(&self) -> u64 {
        self.elem_bytes
    }

    /// What the arena holds on the device.
    pub fn report(&self) -> MemoryReport {
        MemoryReport {
            activations: self.act.size,
            activations_unaliased: self.unaliased,
            weights: self.wts.size + self.wts32.size,
            disparities: self.accf.size,
            io: self.io.size + self.indirect.size,
        }
    }
}

/// Copies `bytes` into the device-local `dst` through a staging buffer, once at load.
fn upload(
    device: &Arc<Device>,
    recorder: &Recorder,
    bytes: &[u8],
    dst: &Buffer,
) -> Result<(), GpuError> {
    if bytes.is_empty() {
        return Ok(());
    }
    let staging = Buffer::new(
        device,
        bytes.len() as u64,
        vk::BufferUsageFlags::TRANSFER_SRC,
        true,
        "the weights staging buffer",
    )?;
    // SAFETY: the mapping covers `staging.size >= bytes.len()` bytes.
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), staging.mapped, bytes.len()) };
    recorder.copy(
        &staging,
        0,
        dst,
        bytes.len() as u64,
        vk::AccessFlags::SHADER_READ,
        vk::PipelineStageFlags::COMPUTE_SHADER,
        "uploading weights",
    )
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
