//! Readback for tests: activation tensors and the fp32 disparities copied
//! to the host after a frame. Allocates a staging buffer per call, so it is
//! for inspection, never for frames.

use super::error::GpuError;
use super::memory::Buffer;
use super::GpuEngine;
use ash::vk;

impl GpuEngine {
    /// Reads back activation tensor `name` for both batch items (`2 × C × H × W`)
    /// after a frame, as f32. Meaningful only with `alias = false` (otherwise a
    /// later tensor may have overwritten it).
    pub fn read_tensor(&self, name: &str) -> Result<Vec<f32>, GpuError> {
        let t = self
            .plan
            .tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| GpuError::InvalidInput(format!("no tensor {name} in the plan")))?;
        let elements = 2 * t.channels * t.height * t.width;
        let eb = if t.wide { 4 } else { self.arena.elem_bytes() };
        let bytes =
            self.read_buffer(&self.arena.act, t.offset as u64 * eb, elements as u64 * eb)?;
        Ok(if eb == 4 {
            f32s(&bytes)
        } else {
            bytes
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes(c.try_into().expect("2 bytes")).to_f32())
                .collect()
        })
    }

    /// Reads the fp32 disparity buffer: PyD-Net's D for both items, then the final d for both.
    pub fn read_disparities(&self) -> Result<Vec<f32>, GpuError> {
        let accf = &self.arena.accf;
        Ok(f32s(&self.read_buffer(accf, 0, accf.size)?))
    }

    fn read_buffer(&self, src: &Buffer, offset: u64, size: u64) -> Result<Vec<u8>, GpuError> {
        let staging = Buffer::new(
            &self.ctx.device,
            size,
            vk::BufferUsageFlags::TRANSFER_DST,
            true,
            "a readback buffer",
        )?;
        self.recorder.copy(
            src,
            offset,
            &staging,
            size,
            vk::AccessFlags::HOST_READ,
            vk::PipelineStageFlags::HOST,
            "reading back a buffer",
        )?;
        // SAFETY: the copy finished and the barrier made it host-visible.
        Ok(unsafe { std::slice::from_raw_parts(staging.mapped, size as usize) }.to_vec())
    }
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}
