//! The one descriptor set every kernel sees, its layout, the pipeline layout
//! and the pool, written once from the arena (and again if the io buffer
//! grows).

use super::arena::Arena;
use super::device::Device;
use super::error::{GpuError, VkContext};
use super::kernels::Binding;
use super::memory::Buffer;
use super::owned::Owned;
use ash::vk;
use std::sync::Arc;

const BINDINGS: u32 = Binding::ALL.len() as u32;

/// The descriptor set and the layouts pipelines are created against.
pub(crate) struct Descriptors {
    device: Arc<Device>,
    // The set is freed with its pool.
    set: vk::DescriptorSet,
    _pool: Owned<vk::DescriptorPool>,
    pipeline_layout: Owned<vk::PipelineLayout>,
    _set_layout: Owned<vk::DescriptorSetLayout>,
}

impl Descriptors {
    /// Creates the layouts, the pool and the set (not yet written).
    pub fn new(device: &Arc<Device>) -> Result<Descriptors, GpuError> {
        let d = &device.raw;
        let bindings: Vec<vk::DescriptorSetLayoutBinding> = Binding::ALL
            .iter()
            .map(|&b| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(b as u32)
                    .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let info = vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings);
        // SAFETY (all create calls): valid create infos on a live device.
        let set_layout = unsafe {
            Owned::new(
                device,
                d.create_descriptor_set_layout(&info, None),
                "creating the descriptor set layout",
            )
        }?;
        let layouts = [set_layout.get()];
        let info = vk::PipelineLayoutCreateInfo::default().set_layouts(&layouts);
        let pipeline_layout = unsafe {
            Owned::new(
                device,
                d.create_pipeline_layout(&info, None),
                "creating the pipeline layout",
            )
        }?;
        let sizes = [vk::DescriptorPoolSize {
            ty: vk::DescriptorType::STORAGE_BUFFER,
            descriptor_count: BINDINGS,
        }];
        let info = vk::DescriptorPoolCreateInfo::default()
            .max_sets(1)
            .pool_sizes(&sizes);
        let pool = unsafe {
            Owned::new(
                device,
                d.create_descriptor_pool(&info, None),
                "creating the descriptor pool",
            )
        }?;
        let set = unsafe {
            d.allocate_descriptor_sets(
                &vk::DescriptorSetAllocateInfo::default()
                    .descriptor_pool(pool.get())
                    .set_layouts(&layouts),
            )
        }
        .ctx("allocating the descriptor set")?[0];
        Ok(Descriptors {
            device: device.clone(),
            set,
            _pool: pool,
            pipeline_layout,
            _set_layout: set_layout,
        })
    }

    /// The layout every pipeline is created with.
    pub fn pipeline_layout(&self) -> vk::PipelineLayout {
        self.pipeline_layout.get()
    }

    /// Points every binding at its buffer of `arena`.
    ///
    /// # Safety
    /// No submission that uses the set is pending.
    pub unsafe fn write(&self, arena: &Arena) {
        let buffer = |b: Binding| -> &Buffer {
            match b {
                Binding::Act | Binding::Act32 => &arena.act,
                Binding::Wts => &arena.wts,
                Binding::Wts32 => &arena.wts32,
                Binding::Io | Binding::IoWords => &arena.io,
                Binding::Accf => &arena.accf,
            }
        };
        let infos = Binding::ALL.map(|b| {
            [vk::DescriptorBufferInfo {
                buffer: buffer(b).raw(),
                offset: 0,
                range: vk::WHOLE_SIZE,
            }]
        });
        let writes: Vec<vk::WriteDescriptorSet> = Binding::ALL
            .iter()
            .zip(&infos)
            .map(|(&b, info)| {
                vk::WriteDescriptorSet::default()
                    .dst_set(self.set)
                    .dst_binding(b as u32)
                    .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                    .buffer_info(info)
            })
            .collect();
        unsafe { self.device.raw.update_descriptor_sets(&writes, &[]) };
    }

    /// Binds the set in `cmd`.
    ///
    /// # Safety
    /// `cmd` is recording.
    pub unsafe fn bind(&self, d: &ash::Device, cmd: vk::CommandBuffer) {
        unsafe {
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::COMPUTE,
                self.pipeline_layout.get(),
                0,
                &[self.set],
                &[],
            )
        };
    }
}
