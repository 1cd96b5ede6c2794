//! The descriptor set layout every kernel sees, the pipeline layout, the
//! pool, and one set per weights window the plan uses (see
//! [`WeightWindow`]): the sets differ only in which window of the weights
//! buffers they bind. Written once from the arena (and again if the io
//! buffer grows).

use super::arena::Arena;
use super::device::Device;
use super::error::{GpuError, VkContext};
use super::kernels::Binding;
use super::memory::Buffer;
use super::owned::Owned;
use super::plan::{WeightWindow, WEIGHT_WINDOW_BYTES};
use ash::vk;
use std::sync::Arc;

const BINDINGS: u32 = Binding::ALL.len() as u32;

/// The descriptor set and the layouts pipelines are created against.
pub(crate) struct Descriptors {
    device: Arc<Device>,
    // The sets are freed with their pool; sorted by window.
    sets: Vec<(WeightWindow, vk::DescriptorSet)>,
    _pool: Owned<vk::DescriptorPool>,
    pipeline_layout: Owned<vk::PipelineLayout>,
    _set_layout: Owned<vk::DescriptorSetLayout>,
}

impl Descriptors {
    /// Creates the layouts, the pool and a set for each of `windows` (not yet written).
    pub fn new(
        device: &Arc<Device>,
        windows: impl IntoIterator<Item = WeightWindow>,
    ) -> Result<Descriptors, GpuError> {
        let mut windows: Vec<WeightWindow> = windows.into_iter().collect();
        windows.sort();
        windows.dedup();
        if windows.is_empty() {
            windows.push(WeightWindow::default());
        }
        let count = windows.len() as u32;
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
            descriptor_count: BINDINGS * count,
        }];
        let info = vk::DescriptorPoolCreateInfo::default()
            .max_sets(count)
            .pool_sizes(&sizes);
        let pool = unsafe {
            Owned::new(
                device,
                d.create_descriptor_pool(&info, None),
                "creating the descriptor pool",
            )
        }?;
        let all_layouts = vec![set_layout.get(); windows.len()];
        let raw = unsafe {
            d.allocate_descriptor_sets(
                &vk::DescriptorSetAllocateInfo::default()
                    .descriptor_pool(pool.get())
                    .set_layouts(&all_layouts),
            )
        }
        .ctx("allocating the descriptor sets")?;
        Ok(Descriptors {
            device: device.clone(),
            sets: windows.into_iter().zip(raw).collect(),
            _pool: pool,
            pipeline_layout,
            _set_layout: set_layout,
        })
    }

    /// The layout every pipeline is created with.
    pub fn pipeline_layout(&self) -> vk::PipelineLayout {
        self.pipeline_layout.get()
    }

    /// Points every binding of every set at its buffer of `arena`, the
    /// weights at the set's window.
    ///
    /// # Safety
    /// No submission that uses the sets is pending.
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
        let window_of = |buffer: &Buffer, index: u32| {
            let offset = (index as u64 * WEIGHT_WINDOW_BYTES as u64).min(buffer.size);
            let range = (buffer.size - offset).min(WEIGHT_WINDOW_BYTES as u64);
            (offset, range.max(16))
        };
        for &(window, set) in &self.sets {
            let infos = Binding::ALL.map(|b| {
                let buffer = buffer(b);
                let (offset, range) = match b {
                    Binding::Wts => window_of(buffer, window.wts),
                    Binding::Wts32 => window_of(buffer, window.wts32),
                    _ => (0, vk::WHOLE_SIZE),
                };
                [vk::DescriptorBufferInfo {
                    buffer: buffer.raw(),
                    offset,
                    range,
                }]
            });
            let writes: Vec<vk::WriteDescriptorSet> = Binding::ALL
                .iter()
                .zip(&infos)
                .map(|(&b, info)| {
                    vk::WriteDescriptorSet::default()
                        .dst_set(set)
                        .dst_binding(b as u32)
                        .descriptor_type(vk::DescriptorType::STORAGE_BUFFER)
                        .buffer_info(info)
                })
                .collect();
            unsafe { self.device.raw.update_descriptor_sets(&writes, &[]) };
        }
    }

    /// Binds the set of `window` in `cmd`.
    ///
    /// # Safety
    /// `cmd` is recording, and `window` is one the sets were made for.
    pub unsafe fn bind(&self, d: &ash::Device, cmd: vk::CommandBuffer, window: WeightWindow) {
        let set = self
            .sets
            .iter()
            .find(|(w, _)| *w == window)
            .map(|&(_, s)| s)
            .expect("the sets were made from the plan's windows");
        unsafe {
            d.cmd_bind_descriptor_sets(
                cmd,
                vk::PipelineBindPoint::COMPUTE,
                self.pipeline_layout.get(),
                0,
                &[set],
                &[],
            )
        };
    }
}
