//! Buffers and the liveness-based placement of activations.
//!
//! The engine owns four buffers, all allocated once at load: activations
//! (device-local), weights (device-local, filled once through a staging
//! copy), the fp32 disparities (device-local) and the inputs/outputs
//! (host-visible and mapped for the engine's lifetime, device-local too where
//! the memory is unified, as on Jetson).

use super::device::Device;
use super::error::{GpuError, VkContext};
use super::owned::Owned;
use ash::vk;
use std::sync::Arc;

/// A buffer with its own memory and, if host-visible, its persistent
/// mapping; both are released on drop.
pub(crate) struct Buffer {
    // Declared before the memory, so the buffer is destroyed first.
    buffer: Owned<vk::Buffer>,
    // Freeing the memory also ends the mapping.
    _memory: Owned<vk::DeviceMemory>,
    pub size: u64,
    pub mapped: *mut u8,
}

impl Buffer {
    /// Allocates `size` bytes; `host` asks for coherent, mapped memory.
    /// A size that no memory heap of the device, or no storage-buffer
    /// binding, can hold is an [`GpuError::OutOfMemory`] before anything is
    /// asked of the driver (the validation layer counts such a request as an
    /// error of ours).
    pub fn new(
        device: &Arc<Device>,
        size: u64,
        usage: vk::BufferUsageFlags,
        host: bool,
        what: &str,
    ) -> Result<Buffer, GpuError> {
        Buffer::create(device, size, usage, host, what, false)
    }

    /// [`Buffer::new`] for a storage buffer that is bound in windows of
    /// [`WEIGHT_WINDOW_BYTES`](super::plan::WEIGHT_WINDOW_BYTES), so it may
    /// exceed the largest single binding.
    pub fn new_windowed(
        device: &Arc<Device>,
        size: u64,
        usage: vk::BufferUsageFlags,
        what: &str,
    ) -> Result<Buffer, GpuError> {
        Buffer::create(device, size, usage, false, what, true)
    }

    fn create(
        device: &Arc<Device>,
        size: u64,
        usage: vk::BufferUsageFlags,
        host: bool,
        what: &str,
        windowed: bool,
    ) -> Result<Buffer, GpuError> {
        // Kernels read the frame as 32-bit words: a size that is not a whole
        // number of words would make the last one an out-of-bounds read.
        let size = size.max(16).next_multiple_of(16);
        let limit = device.props.limits.max_storage_buffer_range as u64;
        if usage.contains(vk::BufferUsageFlags::STORAGE_BUFFER) && size > limit && !windowed {
            return Err(GpuError::OutOfMemory {
                context: format!(
                    "allocating {what}: {:.1} MiB is more than the largest storage buffer the device binds ({:.1} MiB)",
                    size as f64 / 1048576.0,
                    limit as f64 / 1048576.0
                ),
                needed_mib: size as f64 / 1048576.0,
            });
        }
        let d = &device.raw;
        let info = vk::BufferCreateInfo::default()
            .size(size)
            .usage(usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid create info on a live device.
        let buffer = unsafe { Owned::new(device, d.create_buffer(&info, None), what) }
            .map_err(|e| oom(e, what, size))?;
        let req = unsafe { d.get_buffer_memory_requirements(buffer.get()) };
        let props = &device.memory;
        let wanted = if host {
            vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT
        } else {
            vk::MemoryPropertyFlags::DEVICE_LOCAL
        };
        // Host buffers prefer memory that is device-local too (unified memory, resizable BAR).
        let preferred = wanted | vk::MemoryPropertyFlags::DEVICE_LOCAL;
        let fits = |i: u32| {
            let heap = props.memory_types[i as usize].heap_index as usize;
            props.memory_heaps[heap].size >= req.size
        };
        let type_index = find_type(props, req.memory_type_bits, preferred, fits)
            .or_else(|| find_type(props, req.memory_type_bits, wanted, fits))
            .or_else(|| {
                (!host)
                    .then(|| {
                        find_type(
                            props,
                            req.memory_type_bits,
                            vk::MemoryPropertyFlags::empty(),
                            fits,
                        )
                    })
                    .flatten()
            });
        let Some(type_index) = type_index else {
            return Err(GpuError::OutOfMemory {
                context: format!("finding a memory heap large enough for {what}"),
                needed_mib: size as f64 / 1048576.0,
            });
        };
        let alloc = vk::MemoryAllocateInfo::default()
            .allocation_size(req.size)
            .memory_type_index(type_index);
        // SAFETY: valid allocate info on a live device.
        let memory = unsafe { Owned::new(device, d.allocate_memory(&alloc, None), what) }
            .map_err(|e| oom(e, what, size))?;
        unsafe { d.bind_buffer_memory(buffer.get(), memory.get(), 0) }
            .ctx("binding buffer memory")?;
        let mapped = if host {
            unsafe { d.map_memory(memory.get(), 0, vk::WHOLE_SIZE, vk::MemoryMapFlags::empty()) }
                .ctx("mapping host memory")? as *mut u8
        } else {
            std::ptr::null_mut()
        };
        Ok(Buffer {
            buffer,
            _memory: memory,
            size,
            mapped,
        })
    }

    /// The buffer handle.
    pub fn raw(&self) -> vk::Buffer {
        self.buffer.get()
    }
}

/// Names what was being allocated and how much, for an out-of-memory error.
fn oom(e: GpuError, what: &str, size: u64) -> GpuError {
    match e {
        GpuError::OutOfMemory { .. } => GpuError::OutOfMemory {
            context: format!("allocating {what}"),
            needed_mib: size as f64 / 1048576.0,
        },
        e => e,
    }
}

fn find_type(
    props: &vk::PhysicalDeviceMemoryProperties,
    bits: u32,
    flags: vk::MemoryPropertyFlags,
    fits: impl Fn(u32) -> bool,
) -> Option<u32> {
    (0..props.memory_type_count).find(|&i| {
        bits & (1 << i) != 0
            && props.memory_types[i as usize]
                .property_flags
                .contains(flags)
            && fits(i)
    })
}

/// A tensor's size and the dispatches between which it must survive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lifetime {
    /// Elements.
    pub size: usize,
    /// Index of the dispatch that first writes it.
    pub first: usize,
    /// Index of the dispatch that last reads it.
    pub last: usize,
}

/// Elements of alignment between tensors (256 bytes at fp32: a cache line on every GPU).
pub const ALIGN: usize = 64;

/// Places tensors in one arena so that tensors alive at the same time never
/// overlap: largest first, each at the lowest offset free of every placed
/// tensor whose lifetime intersects its own (greedy interval colouring).
/// Returns the offsets and the arena size in elements. With `alias = false`
/// every tensor gets its own space (for inspecting intermediates).
pub fn place(tensors: &[Lifetime], alias: bool) -> (Vec<usize>, usize) {
    let mut order: Vec<usize> = (0..tensors.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(tensors[i].size), i));
    let mut offsets = vec![0usize; tensors.len()];
    let mut placed: Vec<usize> = Vec::new();
    let mut peak = 0;
    for i in order {
        let t = tensors[i];
        let size = t.size.div_ceil(ALIGN) * ALIGN;
        let mut busy: Vec<(usize, usize)> = placed
            .iter()
            .filter(|&&j| !alias || (tensors[j].first <= t.last && t.first <= tensors[j].last))
            .map(|&j| {
                (
                    offsets[j],
                    offsets[j] + tensors[j].size.div_ceil(ALIGN) * ALIGN,
                )
            })
            .collect();
        busy.sort();
        let mut offset = 0;
        for (lo, hi) in busy {
            if offset + size <= lo {
                break;
            }
            offset = offset.max(hi);
        }
        offsets[i] = offset;
        peak = peak.max(offset + size);
        placed.push(i);
    }
    (offsets, peak)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn overlap(a: (usize, usize), b: (usize, usize)) -> bool {
        a.0 < b.1 && b.0 < a.1
    }

    #[test]
    fn live_tensors_never_overlap_and_dead_ones_share() {
        let t = [
            Lifetime {
                size: 100,
                first: 0,
                last: 1,
            },
            Lifetime {
                size: 100,
                first: 1,
                last: 2,
            },
            Lifetime {
                size: 100,
                first: 2,
                last: 3,
            },
            Lifetime {
                size: 50,
                first: 0,
                last: 3,
            },
        ];
        let (off, peak) = place(&t, true);
        for i in 0..t.len() {
            for j in 0..i {
                let live = t[i].first <= t[j].last && t[j].first <= t[i].last;
                let a = (off[i], off[i] + t[i].size);
                let b = (off[j], off[j] + t[j].size);
                assert!(!(live && overlap(a, b)), "{i} and {j} overlap while alive");
            }
        }
        // Tensors 0 and 2 are never alive together: they share, so 3 slots, not 4.
        assert_eq!(off[0], off[2]);
        assert_eq!(peak, 128 + 128 + 64);
        let (_, unaliased) = place(&t, false);
        assert_eq!(unaliased, 3 * 128 + 64);
    }
}
