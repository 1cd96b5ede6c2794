//! The engine factory, one way to build an engine: the CLI, the service, the
//! bench and eval all describe what they want as an [`EngineSpec`] and call
//! [`build`].
//!
//! It sits above both engines ([`crate::cpu`], [`crate::gpu`]) and the
//! interface they implement ([`crate::engine`]), so that the interface
//! depends on neither of them.

use crate::cpu::CpuEngine;
use crate::engine::{check_precision, Backend, Engine, EngineError, Precision};
use crate::gpu::{ConvFamily, GpuEngine, GpuOptions};
use crate::model::{Shape, Weights};
use crate::post::GuidedMedian;

/// `Cpu` or `Gpu` for `backend`: `Auto` looks for a real GPU. The note, when
/// there is one, says why `auto` fell back to the CPU, for the caller to log.
pub fn resolve(backend: Backend) -> (Backend, Option<String>) {
    match backend {
        Backend::Auto => match crate::gpu::device::list_devices() {
            Ok(devices) if devices.iter().any(|d| d.usable && !d.is_cpu()) => (Backend::Gpu, None),
            Ok(_) => (
                Backend::Cpu,
                Some("backend auto: no GPU found, using the CPU reference".into()),
            ),
            Err(e) => (
                Backend::Cpu,
                Some(format!(
                    "backend auto: no Vulkan ({e}), using the CPU reference"
                )),
            ),
        },
        chosen => (chosen, None),
    }
}

/// What engine to build, independent of where the request came from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EngineSpec {
    /// Which engine.
    pub backend: Backend,
    /// Which precision.
    pub precision: Precision,
    /// Vulkan device index from `vopyd devices`; `None` picks the best GPU.
    pub device: Option<usize>,
    /// Fixed network input size; `None`: the size the weights were trained
    /// at, else 256×512.
    pub shape: Option<Shape>,
    /// Time every layer (`bench --layers`): GPU timestamps around every
    /// dispatch, the wall clock around every CPU step.
    pub profile: bool,
    /// Run every convolution the family can take with it (GPU; see
    /// [`GpuOptions::conv_family`]); `None`: the planner's rule.
    pub conv_family: Option<ConvFamily>,
    /// With fp16, multiply in fp32 even where the device has shaderFloat16
    /// (fp16 storage only): to measure what fp16 arithmetic buys on a device
    /// (`bench --fp32-products`).
    pub fp32_products: bool,
    /// Refine every frame's depth edges ([`crate::post::guided`]) with the
    /// default filter, [scaled](GuidedMedian::scaled_to) to the network's
    /// width. The CLI and the service set it unless told
    /// `--no-refine-edges` / `engine.refine_edges = false`.
    pub refine_edges: bool,
}

impl EngineSpec {
    /// The network size this spec gives `weights`.
    pub fn shape_for(&self, weights: &Weights) -> Shape {
        self.shape.or(weights.trained_size()).unwrap_or_default()
    }

    /// The edge filter this spec asks for at `shape`, if any.
    pub fn edge_filter(&self, shape: Shape) -> Option<GuidedMedian> {
        self.refine_edges
            .then(|| GuidedMedian::default_for_width(shape.width()))
    }

    /// GPU engine options for this spec (validation and caches as their defaults).
    pub fn gpu_options(&self) -> GpuOptions {
        GpuOptions {
            precision: self.precision,
            device: self.device,
            profile: self.profile,
            conv_family: self.conv_family,
            fp16_arithmetic: !self.fp32_products,
            refine_edges: self.refine_edges,
            ..GpuOptions::default()
        }
    }
}

/// Builds the engine `spec` asks for, running `weights`. `Auto` resolves
/// silently here; callers that log the choice call [`resolve`]
/// first and pass the result.
pub fn build(spec: &EngineSpec, weights: Weights) -> Result<Box<dyn Engine>, EngineError> {
    let (backend, _) = resolve(spec.backend);
    check_precision(backend, spec.precision)?;
    match backend {
        Backend::Gpu => Ok(Box::new(build_gpu(spec, &weights)?)),
        _ => {
            let shape = spec.shape_for(&weights);
            Ok(Box::new(
                CpuEngine::new(weights, shape)
                    .with_profile(spec.profile)
                    .with_refine_edges(spec.edge_filter(shape)),
            ))
        }
    }
}

/// Builds the Vulkan engine itself, for callers that need its own reports
/// (per-dispatch times, device memory).
pub fn build_gpu(spec: &EngineSpec, weights: &Weights) -> Result<GpuEngine, EngineError> {
    Ok(GpuEngine::new(
        weights,
        spec.shape_for(weights),
        &spec.gpu_options(),
    )?)
}

#[cfg(test)]
mod tests {
    use crate::engine::EngineError;
    use crate::gpu::GpuError;

    #[test]
    fn a_gpu_failure_keeps_its_type_through_the_engine_error() {
        let e = EngineError::from(GpuError::NoDevice);
        assert!(matches!(e.backend::<GpuError>(), Some(GpuError::NoDevice)));
        assert_eq!(e.to_string(), GpuError::NoDevice.to_string());
        let bad = EngineError::from(GpuError::InvalidInput("2x2".into()));
        assert!(matches!(bad, EngineError::InvalidInput(_)), "{bad}");
        assert!(bad.backend::<GpuError>().is_none());
    }
}
