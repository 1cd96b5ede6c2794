//! Embedded SPIR-V, compute pipelines specialised per dispatch, and the
//! pipeline cache on disk.
//!
//! The cache file is keyed by the device UUID, the driver version and the
//! driver's pipeline-cache UUID, and guarded by a checksum: a file from
//! another device or driver, or a damaged one, is ignored with a log line
//! (drivers are not required to survive garbage cache data).

use super::error::{GpuError, VkContext};
use super::plan::Dispatch;
use ash::vk;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/kernels.rs"));
}

/// Which SPIR-V variant of the kernels runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum KernelVariant {
    /// fp32 storage and arithmetic.
    F32 = 0,
    /// fp16 storage, fp32 arithmetic.
    F16Storage = 1,
    /// fp16 storage and fp16 products (fp32 sums).
    F16Arith = 2,
}

/// The SPIR-V of `kernel` in `variant`.
pub fn spirv(kernel: &str, variant: KernelVariant) -> Option<&'static [u8]> {
    embedded::KERNELS
        .iter()
        .find(|(name, _)| *name == kernel)
        .map(|(_, v)| v[variant as usize])
}

/// Names of the embedded kernels.
pub fn kernel_names() -> impl Iterator<Item = &'static str> {
    embedded::KERNELS.iter().map(|(name, _)| *name)
}

/// Whether the pipeline cache file was used.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CacheStatus {
    /// Caching is off.
    Disabled,
    /// No file yet (first run on this device and driver).
    Cold,
    /// The file was loaded.
    Warm,
    /// A file existed but was ignored; the reason.
    Ignored(String),
}

const MAGIC: &[u8; 8] = b"VOPYDPC1";

/// Identifies the device and driver a cache belongs to.
pub(crate) struct CacheKey {
    pub device_uuid: [u8; 16],
    pub driver_version: u32,
    pub cache_uuid: [u8; 16],
}

impl CacheKey {
    fn bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(36);
        v.extend_from_slice(&self.device_uuid);
        v.extend_from_slice(&self.driver_version.to_le_bytes());
        v.extend_from_slice(&self.cache_uuid);
        v
    }

    /// The file for this key in `dir`.
    pub fn path(&self, dir: &Path) -> PathBuf {
        let hex: String = self
            .device_uuid
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        dir.join(format!("pipelines-{hex}-{:08x}.bin", self.driver_version))
    }
}

fn fnv1a(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    })
}

/// Reads the cache payload if the file is ours, for this key, and intact.
pub(crate) fn read_cache(path: &Path, key: &CacheKey) -> (Vec<u8>, CacheStatus) {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return (Vec::new(), CacheStatus::Cold)
        }
        Err(e) => return ignored(path, format!("cannot read it: {e}")),
    };
    let key_bytes = key.bytes();
    let head = MAGIC.len() + key_bytes.len() + 16;
    if bytes.len() < head || &bytes[..8] != MAGIC {
        return ignored(path, "not a vopyd pipeline cache".into());
    }
    if bytes[8..8 + key_bytes.len()] != key_bytes[..] {
        return ignored(path, "written for another device or driver version".into());
    }
    let rest = &bytes[8 + key_bytes.len()..];
    let len = u64::from_le_bytes(rest[..8].try_into().expect("8 bytes")) as usize;
    let sum = u64::from_le_bytes(rest[8..16].try_into().expect("8 bytes"));
    let payload = &rest[16..];
    if payload.len() != len || fnv1a(payload) != sum {
        return ignored(path, "truncated or corrupt".into());
    }
    (payload.to_vec(), CacheStatus::Warm)
}

fn ignored(path: &Path, why: String) -> (Vec<u8>, CacheStatus) {
    eprintln!(
        "vopyd gpu: ignoring pipeline cache {}: {why}",
        path.display()
    );
    (Vec::new(), CacheStatus::Ignored(why))
}

/// Writes the cache atomically (temporary file, then rename); failures are only logged.
pub(crate) fn write_cache(path: &Path, key: &CacheKey, payload: &[u8]) {
    let mut bytes = MAGIC.to_vec();
    bytes.extend_from_slice(&key.bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&fnv1a(payload).to_le_bytes());
    bytes.extend_from_slice(payload);
    let result = (|| {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        std::fs::write(&tmp, &bytes)?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        eprintln!(
            "vopyd gpu: cannot write pipeline cache {}: {e}",
            path.display()
        );
    }
}

/// The default cache directory: `$VOPYD_CACHE_DIR`, else `$XDG_CACHE_HOME/vopyd`, else `~/.cache/vopyd`.
pub fn default_cache_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("VOPYD_CACHE_DIR") {
        return Some(PathBuf::from(dir));
    }
    if let Some(dir) = std::env::var_os("XDG_CACHE_HOME") {
        return Some(PathBuf::from(dir).join("vopyd"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache").join("vopyd"))
}

/// Shader modules and one pipeline per dispatch.
pub(crate) struct Pipelines {
    pub modules: Vec<vk::ShaderModule>,
    pub pipelines: Vec<vk::Pipeline>,
    pub cache: vk::PipelineCache,
}

impl Pipelines {
    /// Creates a pipeline for every dispatch, through a cache seeded with `initial`.
    pub fn new(
        device: &ash::Device,
        layout: vk::PipelineLayout,
        dispatches: &[Dispatch],
        variant: KernelVariant,
        initial: &[u8],
    ) -> Result<Pipelines, GpuError> {
        let info = vk::PipelineCacheCreateInfo::default().initial_data(initial);
        // SAFETY: valid create info; an empty or key-checked payload.
        let cache = unsafe { device.create_pipeline_cache(&info, None) }
            .or_else(|_| unsafe {
                device.create_pipeline_cache(&vk::PipelineCacheCreateInfo::default(), None)
            })
            .ctx("creating the pipeline cache")?;
        let mut out = Pipelines {
            modules: Vec::new(),
            pipelines: Vec::new(),
            cache,
        };
        // fp32-math dispatches of an fp16-arithmetic plan use the fp16-storage
        // variant of the same kernel, which multiplies in fp32.
        let variant_of = |d: &Dispatch| {
            if d.fp32_math && variant == KernelVariant::F16Arith {
                KernelVariant::F16Storage
            } else {
                variant
            }
        };
        let mut by_kernel: HashMap<(&str, KernelVariant), vk::ShaderModule> = HashMap::new();
        for d in dispatches {
            let key = (d.kernel, variant_of(d));
            if by_kernel.contains_key(&key) {
                continue;
            }
            let bytes = spirv(d.kernel, key.1)
                .unwrap_or_else(|| panic!("kernel {} is not embedded", d.kernel));
            let words = ash::util::read_spv(&mut std::io::Cursor::new(bytes))
                .expect("build.rs embeds whole SPIR-V words");
            let info = vk::ShaderModuleCreateInfo::default().code(&words);
            let module = unsafe { device.create_shader_module(&info, None) }
                .ctx("creating a shader module")?;
            out.modules.push(module);
            by_kernel.insert(key, module);
        }
        let entries: Vec<Vec<vk::SpecializationMapEntry>> = dispatches
            .iter()
            .map(|d| {
                (0..d.spec.len() as u32)
                    .map(|i| vk::SpecializationMapEntry {
                        constant_id: i,
                        offset: 4 * i,
                        size: 4,
                    })
                    .collect()
            })
            .collect();
        let data: Vec<Vec<u8>> = dispatches
            .iter()
            .map(|d| d.spec.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let specs: Vec<vk::SpecializationInfo> = entries
            .iter()
            .zip(&data)
            .map(|(e, d)| vk::SpecializationInfo::default().map_entries(e).data(d))
            .collect();
        let infos: Vec<vk::ComputePipelineCreateInfo> = dispatches
            .iter()
            .zip(&specs)
            .map(|(d, spec)| {
                let stage = vk::PipelineShaderStageCreateInfo::default()
                    .stage(vk::ShaderStageFlags::COMPUTE)
                    .module(by_kernel[&(d.kernel, variant_of(d))])
                    .name(c"main")
                    .specialization_info(spec);
                vk::ComputePipelineCreateInfo::default()
                    .stage(stage)
                    .layout(layout)
            })
            .collect();
        // SAFETY: every create info points at data alive across the call.
        let pipelines = unsafe { device.create_compute_pipelines(cache, &infos, None) }.map_err(
            |(created, r)| {
                for p in created {
                    unsafe { device.destroy_pipeline(p, None) };
                }
                GpuError::vk("creating compute pipelines", r)
            },
        );
        match pipelines {
            Ok(p) => out.pipelines = p,
            Err(e) => {
                unsafe { out.destroy(device) };
                return Err(e);
            }
        }
        Ok(out)
    }

    /// The cache's current contents, to save.
    pub fn cache_data(&self, device: &ash::Device) -> Vec<u8> {
        unsafe { device.get_pipeline_cache_data(self.cache) }.unwrap_or_default()
    }

    /// Destroys everything.
    ///
    /// # Safety
    /// No pipeline may be in use.
    pub unsafe fn destroy(&self, device: &ash::Device) {
        unsafe {
            for &p in &self.pipelines {
                device.destroy_pipeline(p, None);
            }
            for &m in &self.modules {
                device.destroy_shader_module(m, None);
            }
            device.destroy_pipeline_cache(self.cache, None);
        }
    }
}
