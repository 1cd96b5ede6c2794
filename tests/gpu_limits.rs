//! Every pipeline of every GPU plan against the Vulkan limits of a Jetson
//! TX2 and a Jetson Orin, the boards the engine is for, which no session has
//! had: all four variants, fp32 and both fp16 kernel variants, PP off and on,
//! at 256×512 and 192×640. In CI the validation layer holds each pipeline
//! that runs to lavapipe's limits, which are not the boards': lavapipe allows
//! a local size of 1024 along z (the boards 64) and 32 KiB of shared memory
//! (the boards 48 KiB), no limit asks that two workgroups fit on an SM, and
//! CI runs the ResNet variants at small sizes only.
//!
//! Plans are built without a device (they are pure data) and every dispatch's
//! SPIR-V is reflected with its own specialization constants, so the local
//! size and the shared-memory arrays are the specialised pipeline's, not the
//! shader's defaults.
//!
//! # The limit values and where they come from
//!
//! The devices' vulkan.gpuinfo.org reports ("NVIDIA Tegra X2 (nvgpu)",
//! driver 32.4.3.0 on Ubuntu 18.04; "NVIDIA Tegra Orin (nvgpu)", driver
//! 540.2.0.0 on Ubuntu 22.04) could not be read from here. What could:
//!
//! - [AsEn] azhirnov/as-en, `AE/engine/shared_data/feature_set/parts/
//!   min_native_nonuniform_desc_idx.as`: a feature set generated from
//!   gpuinfo.org reports that lists both reports above among those it was
//!   made from, so both devices have at least: 31 storage buffers per stage,
//!   127 resources per stage, 4 descriptor sets, 128 bytes of push constants.
//!   Those floors are used here where no exact value was found.
//! - [deviceQuery] NVIDIA's CUDA `deviceQuery` on a Jetson TX2
//!   (kozyilmaz/nvidia-jetson-rt, `docs/README.05.results.md`): compute
//!   capability 6.2, 2 SMs, 49152 bytes of shared memory per block, 1024
//!   threads per block, block dimensions (1024, 1024, 64), grid (2147483647,
//!   65535, 65535). NVIDIA's Vulkan driver reports the same hardware limits
//!   as maxComputeSharedMemorySize, maxComputeWorkGroupInvocations, -Size and
//!   -Count: AsEn's `min_desktop_nv.as`, made from the gpuinfo.org reports of
//!   NVIDIA's desktop GPUs from the GTX 980 Ti to the RTX 4090 (Pascal's
//!   GTX 1070 and Ampere's RTX 3090 among them), requires 49152, 1024 and
//!   (1024, 1024, 64) of all of them.
//! - [CUDA guide] NVIDIA's CUDA C++ Programming Guide, "Technical
//!   Specifications per Compute Capability": 64 KB of shared memory per SM
//!   at 6.2 (the TX2), 164 KB per SM with 1 KB reserved per block at 8.7
//!   (Orin); 1024 threads per block and the grid above at both.
//! - [Vulkan] the Vulkan specification's required minimum
//!   maxStorageBufferRange, 2^27 bytes, which the engine's weight windows
//!   are sized to. NVIDIA's drivers report 2^32 − 1 (a Jetson Xavier NX's
//!   vulkaninfo in ggml-org/llama.cpp issue 6406 shows 4294967295), so the
//!   minimum is a margin, not the boards' limit.
//! - [llama.cpp] NVIDIA's Vulkan driver on Ampere reports 49152 bytes of
//!   shared memory (ggml-org/llama.cpp PR 12833's log, RTX 3070: "shared
//!   memory: 49152"); Orin is Ampere.
//!
//! Two workgroups resident per SM is the shared-memory budget: half an
//! SM's shared memory, within the per-workgroup limit. On the TX2 that is
//! 32 KiB (64 KB per SM [CUDA guide]; issue 29's "48 KB per SM" is
//! deviceQuery's per-block figure, and would make it 24 KiB). On Orin it is
//! the per-workgroup limit itself. Registers, the other bound on residency,
//! are the driver's choice and cannot be checked without the device.

use std::collections::BTreeMap;
use std::fmt;
use vopyd::gpu::kernels::{Binding, Kernel};
use vopyd::gpu::pipelines::{dispatch_variant, spirv};
use vopyd::gpu::plan::{self, Plan, WEIGHT_WINDOW_BYTES};
use vopyd::gpu::{GpuOptions, KernelVariant};
use vopyd::model::{Shape, Variant, Weights};
use vopyd::post::GuidedMedian;

/// What a device allows a compute pipeline and its dispatches.
#[derive(Clone, Copy, Debug)]
struct Limits {
    device: &'static str,
    /// maxComputeWorkGroupInvocations.
    invocations: u32,
    /// maxComputeWorkGroupSize.
    local_size: [u32; 3],
    /// maxComputeWorkGroupCount.
    groups: [u32; 3],
    /// maxComputeSharedMemorySize.
    shared: u64,
    /// The shared memory that still leaves two workgroups resident per SM.
    resident_shared: u64,
    /// maxPushConstantsSize.
    push_constants: u64,
    /// maxStorageBufferRange.
    storage_range: u64,
    /// maxPerStageDescriptorStorageBuffers.
    storage_buffers: u32,
}

/// Jetson TX2 (Pascal GP10B, 2 SMs); sources in the module comment.
const TX2: Limits = Limits {
    device: "Jetson TX2",
    invocations: 1024,                       // [deviceQuery]
    local_size: [1024, 1024, 64],            // [deviceQuery]
    groups: [2_147_483_647, 65_535, 65_535], // [deviceQuery]
    shared: 49_152,                          // [deviceQuery]
    resident_shared: 65_536 / 2,             // 64 KB per SM [CUDA guide]
    push_constants: 128,                     // floor [AsEn]
    storage_range: 1 << 27,                  // required minimum [Vulkan]
    storage_buffers: 31,                     // floor [AsEn]
};

/// Jetson Orin (Ampere GA10B); sources in the module comment.
const ORIN: Limits = Limits {
    device: "Jetson Orin",
    invocations: 1024,                       // [CUDA guide]
    local_size: [1024, 1024, 64],            // [CUDA guide]
    groups: [2_147_483_647, 65_535, 65_535], // [CUDA guide]
    shared: 49_152,                          // [llama.cpp]
    // 164 KB per SM less 1 KB per block holds two 48 KiB workgroups [CUDA guide].
    resident_shared: 49_152,
    push_constants: 128,    // floor [AsEn]
    storage_range: 1 << 27, // required minimum [Vulkan]
    storage_buffers: 31,    // floor [AsEn]
};

/// One pipeline as the device sees it, and its largest dispatch.
#[derive(Clone, Debug)]
struct PipelineUse {
    /// Plan, dispatch and kernel, for the message.
    name: String,
    local_size: [u32; 3],
    groups: [u32; 3],
    shared: u64,
    push_constants: u64,
    /// The largest range bound to any of the set's storage-buffer bindings.
    storage_range: u64,
    /// Storage buffers in the pipeline layout (all visible to the compute stage).
    storage_buffers: u32,
}

/// One exceeded limit.
#[derive(Clone, Debug, PartialEq)]
struct Violation {
    limit: &'static str,
    value: u64,
    max: u64,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} is {}, more than {}",
            self.limit, self.value, self.max
        )
    }
}

/// Every limit of `limits` that `p` exceeds.
fn violations(p: &PipelineUse, limits: &Limits) -> Vec<Violation> {
    let mut out = Vec::new();
    let mut check = |limit: &'static str, value: u64, max: u64| {
        if value > max {
            out.push(Violation { limit, value, max });
        }
    };
    let invocations = p.local_size.iter().map(|&n| n as u64).product();
    check(
        "maxComputeWorkGroupInvocations",
        invocations,
        limits.invocations as u64,
    );
    const SIZE: [&str; 3] = [
        "maxComputeWorkGroupSize.x",
        "maxComputeWorkGroupSize.y",
        "maxComputeWorkGroupSize.z",
    ];
    const COUNT: [&str; 3] = [
        "maxComputeWorkGroupCount.x",
        "maxComputeWorkGroupCount.y",
        "maxComputeWorkGroupCount.z",
    ];
    for axis in 0..3 {
        check(
            SIZE[axis],
            p.local_size[axis] as u64,
            limits.local_size[axis] as u64,
        );
        check(
            COUNT[axis],
            p.groups[axis] as u64,
            limits.groups[axis] as u64,
        );
    }
    check("maxComputeSharedMemorySize", p.shared, limits.shared);
    check(
        "shared memory for two resident workgroups per SM",
        p.shared,
        limits.resident_shared,
    );
    check(
        "maxPushConstantsSize",
        p.push_constants,
        limits.push_constants,
    );
    check(
        "maxStorageBufferRange",
        p.storage_range,
        limits.storage_range,
    );
    check(
        "maxPerStageDescriptorStorageBuffers",
        p.storage_buffers as u64,
        limits.storage_buffers as u64,
    );
    out
}

/// The largest range any binding of the plan's descriptor sets covers, and
/// which binding: what the arena allocates (src/gpu/arena.rs) and the
/// descriptors bind (src/gpu/descriptors.rs: weights in windows, the rest whole).
fn largest_binding(plan: &Plan, elem_bytes: u64, frame_capacity: u64) -> (u64, Binding) {
    let window = WEIGHT_WINDOW_BYTES as u64;
    Binding::ALL
        .iter()
        .map(|&b| {
            let bytes = match b {
                Binding::Act | Binding::Act32 => plan.act_elements as u64 * elem_bytes,
                Binding::Wts => (plan.weights.len() as u64 * elem_bytes).min(window),
                Binding::Wts32 => (plan.weights32.len() as u64 * 4).min(window),
                Binding::Io | Binding::IoWords => plan.io.frame as u64 * 4 + frame_capacity,
                Binding::Accf => plan.accf_elements as u64 * 4,
            };
            (bytes, b)
        })
        .max_by_key(|&(bytes, _)| bytes)
        .expect("bindings exist")
}

/// The pipelines of `plan` run as `variant`, with or without PP.
fn pipelines(
    label: &str,
    plan: &Plan,
    variant: KernelVariant,
    elem_bytes: u64,
    pp: bool,
) -> Vec<PipelineUse> {
    let frame_capacity = GpuOptions::default().frame_capacity as u64;
    let (range, _) = largest_binding(plan, elem_bytes, frame_capacity);
    plan.dispatches
        .iter()
        .filter(|d| d.only_pp.is_none_or(|p| p == pp))
        .map(|d| {
            let kernel_variant = dispatch_variant(d, variant);
            let r = spirv_reflect::reflect(spirv(d.kernel(), kernel_variant), d.spec.bytes())
                .unwrap_or_else(|e| panic!("{label} {}: {e}", d.name));
            PipelineUse {
                name: format!(
                    "{label} {} ({}, {kernel_variant:?})",
                    d.name,
                    d.kernel().name()
                ),
                local_size: r.local_size,
                groups: d.groups_for(if pp { 2 } else { 1 }),
                shared: r.shared_bytes,
                push_constants: r.push_constant_bytes,
                storage_range: range,
                storage_buffers: Binding::ALL.len() as u32,
            }
        })
        .collect()
}

/// Half of issue 29's "48 KB of shared memory per SM", which is the TX2's
/// per-workgroup limit, not its SM's (see the module comment).
const ISSUE_BUDGET: u64 = 24 * 1024;

const SIZES: [(usize, usize); 2] = [(256, 512), (192, 640)];

/// (storage bytes, the kernel variants that run a plan of that storage).
const PRECISIONS: [(usize, &[KernelVariant]); 2] = [
    (4, &[KernelVariant::F32]),
    (2, &[KernelVariant::F16Storage, KernelVariant::F16Arith]),
];

/// The largest value of each quantity over the checked pipelines, for the log.
#[derive(Default)]
struct Peaks(BTreeMap<&'static str, (u64, String)>);

impl Peaks {
    fn see(&mut self, what: &'static str, value: u64, name: &str) {
        let entry = self.0.entry(what).or_insert((0, "none".into()));
        if value > entry.0 {
            *entry = (value, name.to_string());
        }
    }
}

#[test]
fn every_pipeline_of_every_plan_fits_a_tx2_and_an_orin() {
    let mut failures = Vec::new();
    let mut peaks = Peaks::default();
    let mut checked = 0usize;
    let mut refined = 0usize;
    let mut over_issue_budget: BTreeMap<String, usize> = BTreeMap::new();
    for variant in Variant::ALL {
        let weights = Weights::glorot(variant, 1);
        for (h, w) in SIZES {
            let shape = Shape::new(h, w).unwrap();
            for (storage, kernel_variants) in PRECISIONS {
                // With edge refinement, as served by default: every
                // dispatch of the unrefined plan and the guided median's.
                let refine = GuidedMedian::default_for_width(shape.width());
                let plan =
                    plan::build_with(&weights, shape, true, storage, None, Some(refine)).unwrap();
                let (range, binding) = largest_binding(
                    &plan,
                    storage as u64,
                    GpuOptions::default().frame_capacity as u64,
                );
                for &kv in kernel_variants {
                    for pp in [false, true] {
                        let label = format!("{variant} {shape} {kv:?} pp={pp}:");
                        peaks.see("binding (bytes)", range, &format!("{label} {binding:?}"));
                        let act = plan.act_elements as u64 * storage as u64;
                        peaks.see("activation binding (bytes)", act, &label);
                        for p in pipelines(&label, &plan, kv, storage as u64, pp) {
                            checked += 1;
                            if p.name.contains("post.refine_edges") {
                                // By hand, at the default's reach of 5 (both
                                // widths): an 18 x 18 tile, rows 24 floats
                                // apart for the disparity, three colour
                                // planes, and 61 words of fp16 weight pairs
                                // for each of 64 invocations.
                                let by_hand = 4 * (18 * 24 + 3 * 18 * 18 + 61 * 64);
                                assert_eq!(p.shared, by_hand, "{}", p.name);
                                refined += 1;
                            }
                            if p.shared > ISSUE_BUDGET {
                                let kernel = p.name.rsplit_once(" (").map_or("", |(_, k)| k);
                                *over_issue_budget.entry(kernel.to_string()).or_insert(0) += 1;
                            }
                            let invocations = p.local_size.iter().product::<u32>() as u64;
                            peaks.see("workgroup invocations", invocations, &p.name);
                            peaks.see("shared memory (bytes)", p.shared, &p.name);
                            peaks.see("workgroups along x", p.groups[0] as u64, &p.name);
                            peaks.see("workgroups along y", p.groups[1] as u64, &p.name);
                            peaks.see("workgroups along z", p.groups[2] as u64, &p.name);
                            peaks.see("push constants (bytes)", p.push_constants, &p.name);
                            for limits in [TX2, ORIN] {
                                for v in violations(&p, &limits) {
                                    failures.push(format!("{}: {}: {v}", limits.device, p.name));
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    for (what, (value, name)) in &peaks.0 {
        eprintln!("largest {what}: {value} ({name})");
    }
    // Not a limit (see the module comment), but what the 24 KiB reading of
    // issue 29 would reject, so that the margin stays in sight.
    for (kernel, n) in &over_issue_budget {
        eprintln!("over {ISSUE_BUDGET} bytes of shared memory: {n} pipelines of ({kernel}");
    }
    assert!(checked > 1000, "{checked} pipelines checked");
    // Every plan, each precision and PP setting, has its edge refinement.
    assert!(
        refined >= 4 * SIZES.len() * 2,
        "{refined} refinement pipelines"
    );
    assert!(
        failures.is_empty(),
        "{} pipeline(s) over a limit:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// A pipeline well within every limit, to break one limit at a time.
fn modest() -> PipelineUse {
    PipelineUse {
        name: "hand-made".into(),
        local_size: [64, 1, 1],
        groups: [100, 10, 2],
        shared: 1024,
        push_constants: 0,
        storage_range: 1 << 20,
        storage_buffers: 7,
    }
}

#[test]
fn the_check_rejects_a_pipeline_over_each_limit() {
    for limits in [TX2, ORIN] {
        assert_eq!(violations(&modest(), &limits), [], "{}", limits.device);
        // Exactly at every limit is allowed.
        let at = PipelineUse {
            local_size: [limits.invocations, 1, 1],
            groups: limits.groups,
            shared: limits.resident_shared,
            push_constants: limits.push_constants,
            storage_range: limits.storage_range,
            storage_buffers: limits.storage_buffers,
            ..modest()
        };
        assert_eq!(violations(&at, &limits), [], "{}", limits.device);
        let over: Vec<(&str, PipelineUse)> = vec![
            (
                "maxComputeWorkGroupInvocations",
                PipelineUse {
                    local_size: [32, 32, 2],
                    ..modest()
                },
            ),
            (
                "maxComputeWorkGroupSize.z",
                PipelineUse {
                    local_size: [1, 1, limits.local_size[2] + 1],
                    ..modest()
                },
            ),
            (
                "maxComputeWorkGroupCount.y",
                PipelineUse {
                    groups: [1, limits.groups[1] + 1, 1],
                    ..modest()
                },
            ),
            (
                "maxComputeWorkGroupCount.z",
                PipelineUse {
                    groups: [1, 1, limits.groups[2] + 1],
                    ..modest()
                },
            ),
            (
                "maxComputeSharedMemorySize",
                PipelineUse {
                    shared: limits.shared + 4,
                    ..modest()
                },
            ),
            (
                "maxPushConstantsSize",
                PipelineUse {
                    push_constants: limits.push_constants + 4,
                    ..modest()
                },
            ),
            (
                "maxStorageBufferRange",
                PipelineUse {
                    storage_range: limits.storage_range + 1,
                    ..modest()
                },
            ),
            (
                "maxPerStageDescriptorStorageBuffers",
                PipelineUse {
                    storage_buffers: limits.storage_buffers + 1,
                    ..modest()
                },
            ),
        ];
        for (limit, p) in over {
            let found = violations(&p, &limits);
            assert!(
                found.iter().any(|v| v.limit == limit),
                "{}: {limit} not reported: {found:?}",
                limits.device
            );
        }
    }
    // What stays under the device's limit but leaves one workgroup per SM:
    // 30,304 bytes (conv2d's fp32 tiles) would be over a 24 KiB budget.
    let one_resident = PipelineUse {
        shared: TX2.resident_shared + 16,
        ..modest()
    };
    let found = violations(&one_resident, &TX2);
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(
        found[0].limit,
        "shared memory for two resident workgroups per SM"
    );
    assert_eq!(violations(&one_resident, &ORIN), []);
}

/// The reflection against the shaders' own declarations (kernels/*.comp):
/// the shared arrays' bytes per kernel variant, worked out from the source,
/// and every dispatch's local size against the constants the plan gave it.
#[test]
fn reflection_agrees_with_the_shaders_and_their_specs() {
    use KernelVariant::{F16Arith, F16Storage, F32};
    // AVEC4 is vec4 (16 bytes) but f16vec4 (8 bytes) in F16Arith; `afp` is
    // float or float16_t; skip_tail's arrays are vec4 in every variant.
    let expected: &[(Kernel, [u64; 3])] = &[
        // s_in4[7000 / 4] + s_w4[8 * 8 * 9 / 4], AVEC4.
        (Kernel::Conv2d, [30_304, 30_304, 15_152]),
        // s_w4[6400 / 4], AVEC4.
        (Kernel::SparseConv, [25_600, 25_600, 12_800]),
        // s_we4[64 * 16 / 4] + s_aux4[64], vec4.
        (Kernel::SkipTail, [5_120, 5_120, 5_120]),
        // s_w[8 * 8 * 4], afp.
        (Kernel::ConvTranspose2x2, [1_024, 1_024, 512]),
        (Kernel::WinoGemm, [0, 0, 0]),
        (Kernel::WinoIn, [0, 0, 0]),
        (Kernel::WinoOut, [0, 0, 0]),
        (Kernel::FrameToTensor, [0, 0, 0]),
        (Kernel::Postprocess, [0, 0, 0]),
        (Kernel::CameraMap, [0, 0, 0]),
    ];
    for &(kernel, bytes) in expected {
        for (variant, want) in [F32, F16Storage, F16Arith].into_iter().zip(bytes) {
            let r = spirv_reflect::reflect(spirv(kernel, variant), &[]).unwrap();
            assert_eq!(r.shared_bytes, want, "{} {variant:?}", kernel.name());
            assert_eq!(r.push_constant_bytes, 0, "{}", kernel.name());
        }
    }
    // Local sizes: what each shader's `layout(local_size_...) in;` says, a
    // `_id` form taking the dispatch's constant of that id.
    let mut specialised = 0;
    for variant in Variant::ALL {
        let weights = Weights::glorot(variant, 1);
        let plan = plan::build(&weights, Shape::new(64, 192).unwrap(), true, 2).unwrap();
        for d in &plan.dispatches {
            let r = spirv_reflect::reflect(spirv(d.kernel(), F16Arith), d.spec.bytes()).unwrap();
            let words: Vec<u32> = d
                .spec
                .bytes()
                .chunks_exact(4)
                .map(|c| u32::from_ne_bytes(c.try_into().unwrap()))
                .collect();
            let declared = declared_local_size(d.kernel());
            let want = declared.map(|axis| match axis {
                LocalSize::Fixed(n) => n,
                LocalSize::Constant(id) => words[id as usize],
            });
            assert_eq!(r.local_size, want, "{} ({})", d.name, d.kernel().name());
            if declared.iter().any(|a| matches!(a, LocalSize::Constant(_))) {
                specialised += 1;
            }
        }
    }
    assert!(
        specialised > 10,
        "{specialised} dispatches with a specialised local size"
    );
}

/// One axis of a shader's declared local size.
#[derive(Clone, Copy, Debug)]
enum LocalSize {
    Fixed(u32),
    /// `local_size_?_id = N`: specialization constant N.
    Constant(u32),
}

/// The local size kernels/NAME.comp declares (axes it leaves out are 1).
fn declared_local_size(kernel: Kernel) -> [LocalSize; 3] {
    let path = format!(
        "{}/kernels/{}.comp",
        env!("CARGO_MANIFEST_DIR"),
        kernel.name()
    );
    let source = std::fs::read_to_string(&path).unwrap();
    let line = source
        .lines()
        .find(|l| l.trim_start().starts_with("layout(local_size"))
        .unwrap_or_else(|| panic!("{path} declares no local size"));
    let inner = &line[line.find('(').unwrap() + 1..line.rfind(')').unwrap()];
    let mut size = [LocalSize::Fixed(1); 3];
    for part in inner.split(',') {
        let (key, value) = part.split_once('=').expect("key = value");
        // A number, or a name the shader #defines as one.
        let value = value.trim();
        let value: u32 = value.parse().unwrap_or_else(|_| {
            source
                .lines()
                .find_map(|l| {
                    l.trim()
                        .strip_prefix("#define ")?
                        .strip_prefix(value)?
                        .trim()
                        .parse()
                        .ok()
                })
                .unwrap_or_else(|| panic!("{path}: {value} is not a number or a #define of one"))
        });
        let key = key.trim();
        let axis = ["x", "y", "z"]
            .iter()
            .position(|a| key.starts_with(&format!("local_size_{a}")))
            .unwrap_or_else(|| panic!("{path}: {key}"));
        size[axis] = if key.ends_with("_id") {
            LocalSize::Constant(value)
        } else {
            LocalSize::Fixed(value)
        };
    }
    size
}

/// The reflection evaluates what the engine's kernels do not yet use: a
/// shared array sized by a specialization constant, through a constant
/// expression, and a local size from constant ids. Compiled here with glslc,
/// which the build needs anyway.
#[test]
fn reflection_sizes_shared_arrays_and_local_sizes_from_spec_constants() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("probe.comp");
    let out = dir.path().join("probe.spv");
    std::fs::write(
        &src,
        "#version 450\n\
         layout(constant_id = 0) const uint N = 4;\n\
         layout(constant_id = 1) const uint LX = 8;\n\
         layout(constant_id = 2) const bool WIDE = false;\n\
         layout(local_size_x_id = 1, local_size_y = 2, local_size_z = 1) in;\n\
         shared vec4 s_a[N * 3u + 1u];\n\
         shared float s_b[WIDE ? 64 : 16];\n\
         layout(std430, binding = 0) buffer B { float b[]; };\n\
         layout(push_constant) uniform P { uint k; vec4 v; } pc;\n\
         void main() {\n\
             s_a[gl_LocalInvocationIndex % (N * 3u + 1u)] = vec4(pc.k);\n\
             s_b[gl_LocalInvocationIndex % (WIDE ? 64 : 16)] = pc.v.x;\n\
             barrier();\n\
             b[gl_GlobalInvocationID.x] = s_a[0].x + s_b[1];\n\
         }\n",
    )
    .unwrap();
    let status =
        std::process::Command::new(std::env::var("GLSLC").unwrap_or_else(|_| "glslc".into()))
            .args(["--target-env=vulkan1.1", "-o"])
            .arg(&out)
            .arg(&src)
            .status()
            .expect("glslc (the build needs it too)");
    assert!(status.success());
    let module = std::fs::read(&out).unwrap();
    let defaults = spirv_reflect::reflect(&module, &[]).unwrap();
    // glslang gives the local_size_x_id constant its own default, 1, not LX's.
    assert_eq!(defaults.local_size, [1, 2, 1]);
    assert_eq!(defaults.shared_bytes, (4 * 3 + 1) * 16 + 16 * 4);
    // uint at 0, vec4 at 16 (std430 alignment).
    assert_eq!(defaults.push_constant_bytes, 32);
    let words = |w: &[u32]| w.iter().flat_map(|v| v.to_ne_bytes()).collect::<Vec<u8>>();
    let special = spirv_reflect::reflect(&module, &words(&[10, 32, 1])).unwrap();
    assert_eq!(special.local_size, [32, 2, 1]);
    assert_eq!(special.shared_bytes, (10 * 3 + 1) * 16 + 64 * 4);
}

/// A small SPIR-V reflector: the local size, the shared memory and the push
/// constants of an entry point as specialised. It evaluates specialization
/// constants and the constant expressions built from them (OpSpecConstantOp)
/// and fails, naming the opcode, on any it does not know, so that a new
/// kernel cannot pass unmeasured.
mod spirv_reflect {
    use std::collections::HashMap;

    /// What a specialised module asks of the device.
    #[derive(Clone, Debug, PartialEq)]
    pub struct Reflection {
        /// Invocations per workgroup along x, y, z.
        pub local_size: [u32; 3],
        /// Bytes of every Workgroup-storage variable (shared arrays).
        pub shared_bytes: u64,
        /// Bytes of the push-constant block (0 without one).
        pub push_constant_bytes: u64,
    }

    #[derive(Clone, Debug)]
    enum Type {
        Bool,
        Int { width: u32 },
        Float { width: u32 },
        Vector { elem: u32, count: u32 },
        Matrix { column: u32, count: u32 },
        Array { elem: u32, length: u32 },
        RuntimeArray,
        Struct { members: Vec<u32> },
        Pointer { pointee: u32 },
    }

    fn insert(types: &mut HashMap<u32, Type>, id: u32, ty: Type) {
        types.insert(id, ty);
    }

    const WORKGROUP: u32 = 4;
    const PUSH_CONSTANT: u32 = 9;
    const SPEC_ID: u32 = 1;
    const BUILT_IN: u32 = 11;
    const OFFSET: u32 = 35;
    const WORKGROUP_SIZE: u32 = 25;
    const LOCAL_SIZE: u32 = 17;
    const LOCAL_SIZE_ID: u32 = 38;

    struct Module {
        types: HashMap<u32, Type>,
        /// Constant ids to (type, value); bools as 0 and 1.
        values: HashMap<u32, (u32, u64)>,
        /// Composite constants: their constituents.
        composites: HashMap<u32, Vec<u32>>,
        offsets: HashMap<(u32, u32), u64>,
        workgroup_size: Option<u32>,
        local_size: Option<[u32; 3]>,
        local_size_id: Option<[u32; 3]>,
        /// (pointer type, storage class) of every global variable.
        variables: Vec<(u32, u32)>,
    }

    /// Reflects `spirv` (whole words, little-endian) specialised with `spec`:
    /// constant_id i at byte 4i, as the engine passes its `*Spec` structs.
    pub fn reflect(spirv: &[u8], spec: &[u8]) -> Result<Reflection, String> {
        if !spirv.len().is_multiple_of(4) || spirv.len() < 20 {
            return Err(format!("{} bytes is not a SPIR-V module", spirv.len()));
        }
        let words: Vec<u32> = spirv
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        if words[0] != 0x0723_0203 {
            return Err(format!("bad SPIR-V magic {:#x}", words[0]));
        }
        let spec: Vec<u32> = spec
            .chunks_exact(4)
            .map(|c| u32::from_ne_bytes(c.try_into().expect("4 bytes")))
            .collect();
        let module = Module::parse(&words[5..], &spec)?;
        module.reflection()
    }

    impl Module {
        fn parse(mut words: &[u32], spec: &[u32]) -> Result<Module, String> {
            let mut m = Module {
                types: HashMap::new(),
                values: HashMap::new(),
                composites: HashMap::new(),
                offsets: HashMap::new(),
                workgroup_size: None,
                local_size: None,
                local_size_id: None,
                variables: Vec::new(),
            };
            let mut spec_ids: HashMap<u32, u32> = HashMap::new();
            while let Some(&first) = words.first() {
                let (op, len) = (first & 0xffff, (first >> 16) as usize);
                if len == 0 || len > words.len() {
                    return Err(format!("malformed instruction (opcode {op})"));
                }
                let a = &words[1..len];
                words = &words[len..];
                match op {
                    // OpExecutionMode, OpExecutionModeId.
                    16 if a[1] == LOCAL_SIZE => m.local_size = Some([a[2], a[3], a[4]]),
                    331 if a[1] == LOCAL_SIZE_ID => m.local_size_id = Some([a[2], a[3], a[4]]),
                    // OpDecorate.
                    71 if a[1] == SPEC_ID => {
                        spec_ids.insert(a[0], a[2]);
                    }
                    71 if a[1] == BUILT_IN && a[2] == WORKGROUP_SIZE => {
                        m.workgroup_size = Some(a[0])
                    }
                    // OpMemberDecorate.
                    72 if a[2] == OFFSET => {
                        m.offsets.insert((a[0], a[1]), a[3] as u64);
                    }
                    // The types that can have a size.
                    20 => insert(&mut m.types, a[0], Type::Bool),
                    21 => insert(&mut m.types, a[0], Type::Int { width: a[1] }),
                    22 => insert(&mut m.types, a[0], Type::Float { width: a[1] }),
                    23 => {
                        let (elem, count) = (a[1], a[2]);
                        insert(&mut m.types, a[0], Type::Vector { elem, count })
                    }
                    24 => {
                        let (column, count) = (a[1], a[2]);
                        insert(&mut m.types, a[0], Type::Matrix { column, count })
                    }
                    28 => {
                        let (elem, length) = (a[1], a[2]);
                        insert(&mut m.types, a[0], Type::Array { elem, length })
                    }
                    29 => insert(&mut m.types, a[0], Type::RuntimeArray),
                    30 => {
                        let members = a[1..].to_vec();
                        insert(&mut m.types, a[0], Type::Struct { members })
                    }
                    32 => {
                        let pointee = a[2];
                        insert(&mut m.types, a[0], Type::Pointer { pointee })
                    }
                    // OpConstantTrue, OpConstantFalse.
                    41 | 42 => {
                        m.values.insert(a[1], (a[0], (op == 41) as u64));
                    }
                    // OpConstant: 32-bit (or the low word of a wider) literal.
                    43 => {
                        m.values.insert(a[1], (a[0], a[2] as u64));
                    }
                    // OpConstantComposite, OpSpecConstantComposite.
                    44 | 51 => {
                        m.composites.insert(a[1], a[2..].to_vec());
                    }
                    // OpSpecConstantTrue, OpSpecConstantFalse.
                    48 | 49 => {
                        let default = (op == 48) as u64;
                        let v = spec_ids
                            .get(&a[1])
                            .and_then(|&id| spec.get(id as usize))
                            .map_or(default, |&w| (w != 0) as u64);
                        m.values.insert(a[1], (a[0], v));
                    }
                    // OpSpecConstant.
                    50 => {
                        let v = spec_ids
                            .get(&a[1])
                            .and_then(|&id| spec.get(id as usize))
                            .map_or(a[2], |&w| w);
                        m.values.insert(a[1], (a[0], v as u64));
                    }
                    // OpSpecConstantOp.
                    52 => {
                        let v = m.eval(a[2], &a[3..])?;
                        m.values.insert(a[1], (a[0], v));
                    }
                    // OpVariable.
                    59 => m.variables.push((a[0], a[2])),
                    // OpFunction: the rest is code.
                    54 => break,
                    _ => {}
                }
            }
            Ok(m)
        }

        fn value(&self, id: u32) -> Result<u64, String> {
            self.values
                .get(&id)
                .map(|&(_, v)| v)
                .ok_or_else(|| format!("id {id} is not a scalar constant"))
        }

        fn signed(&self, id: u32) -> Result<i64, String> {
            Ok(self.value(id)? as u32 as i32 as i64)
        }

        /// One OpSpecConstantOp on 32-bit integers and booleans.
        fn eval(&self, opcode: u32, ops: &[u32]) -> Result<u64, String> {
            let x = |i: usize| self.value(ops[i]);
            let s = |i: usize| self.signed(ops[i]);
            let wrap = |v: i64| v as u32 as u64;
            let b = |v: bool| v as u64;
            Ok(match opcode {
                // UConvert, SConvert, Bitcast: 32-bit to 32-bit here.
                113 | 114 | 124 => x(0)?,
                126 => wrap(-s(0)?),
                128 => wrap(s(0)? + s(1)?),
                130 => wrap(s(0)? - s(1)?),
                132 => wrap(s(0)?.wrapping_mul(s(1)?)),
                134 => x(0)?.checked_div(x(1)?).ok_or("division by zero")?,
                135 => wrap(s(0)?.checked_div(s(1)?).ok_or("division by zero")?),
                137 => x(0)?.checked_rem(x(1)?).ok_or("division by zero")?,
                138 | 139 => wrap(s(0)?.checked_rem(s(1)?).ok_or("division by zero")?),
                166 => b(x(0)? != 0 || x(1)? != 0),
                167 => b(x(0)? != 0 && x(1)? != 0),
                168 => b(x(0)? == 0),
                169 => {
                    if x(0)? != 0 {
                        x(1)?
                    } else {
                        x(2)?
                    }
                }
                164 | 170 => b(x(0)? == x(1)?),
                165 | 171 => b(x(0)? != x(1)?),
                172 => b(x(0)? > x(1)?),
                173 => b(s(0)? > s(1)?),
                174 => b(x(0)? >= x(1)?),
                175 => b(s(0)? >= s(1)?),
                176 => b(x(0)? < x(1)?),
                177 => b(s(0)? < s(1)?),
                178 => b(x(0)? <= x(1)?),
                179 => b(s(0)? <= s(1)?),
                194 => (x(0)? as u32).wrapping_shr(x(1)? as u32) as u64,
                195 => wrap((s(0)? as i32).wrapping_shr(x(1)? as u32) as i64),
                196 => (x(0)? as u32).wrapping_shl(x(1)? as u32) as u64,
                197 => x(0)? | x(1)?,
                198 => x(0)? ^ x(1)?,
                199 => x(0)? & x(1)?,
                200 => !(x(0)? as u32) as u64,
                // CompositeExtract of a constant composite.
                81 => {
                    let parts = self
                        .composites
                        .get(&ops[0])
                        .ok_or_else(|| format!("id {} is not a composite constant", ops[0]))?;
                    self.value(parts[ops[1] as usize])?
                }
                op => {
                    return Err(format!(
                        "OpSpecConstantOp with opcode {op} is not evaluated"
                    ))
                }
            })
        }

        /// (size, alignment) of a type, laid out as std430 would: what a
        /// shared array of it takes, and a push-constant member.
        fn layout(&self, id: u32) -> Result<(u64, u64), String> {
            let ty = self
                .types
                .get(&id)
                .ok_or_else(|| format!("id {id} is not a type"))?;
            Ok(match *ty {
                Type::Bool => (4, 4),
                Type::Int { width } | Type::Float { width } => {
                    let bytes = width as u64 / 8;
                    (bytes, bytes)
                }
                Type::Vector { elem, count } => {
                    let (e, _) = self.layout(elem)?;
                    let align = e * if count == 3 { 4 } else { count as u64 };
                    (e * count as u64, align)
                }
                Type::Matrix { column, count } => {
                    let (c, a) = self.layout(column)?;
                    (c.next_multiple_of(a) * count as u64, a)
                }
                Type::Array { elem, length } => {
                    let (e, a) = self.layout(elem)?;
                    (e.next_multiple_of(a) * self.value(length)?, a)
                }
                Type::Struct { ref members } => {
                    let (mut size, mut align) = (0u64, 1u64);
                    for (i, &member) in members.iter().enumerate() {
                        let (s, a) = self.layout(member)?;
                        let at = self
                            .offsets
                            .get(&(id, i as u32))
                            .copied()
                            .unwrap_or(size.next_multiple_of(a));
                        size = size.max(at + s);
                        align = align.max(a);
                    }
                    (size.next_multiple_of(align), align)
                }
                Type::RuntimeArray => return Err("a runtime array has no size".into()),
                Type::Pointer { .. } => return Err(format!("id {id} has no size in memory")),
            })
        }

        fn reflection(&self) -> Result<Reflection, String> {
            let local_size = if let Some(id) = self.workgroup_size {
                let parts = self
                    .composites
                    .get(&id)
                    .ok_or("the WorkgroupSize built-in is not a composite constant")?;
                let v = |i: usize| self.value(parts[i]).map(|v| v as u32);
                [v(0)?, v(1)?, v(2)?]
            } else if let Some(ids) = self.local_size_id {
                let v = |i: usize| self.value(ids[i]).map(|v| v as u32);
                [v(0)?, v(1)?, v(2)?]
            } else {
                self.local_size.ok_or("the module sets no local size")?
            };
            let (mut shared_bytes, mut push_constant_bytes) = (0, 0);
            for &(pointer, storage) in &self.variables {
                if storage != WORKGROUP && storage != PUSH_CONSTANT {
                    continue;
                }
                let Some(&Type::Pointer { pointee, .. }) = self.types.get(&pointer) else {
                    return Err(format!("variable of non-pointer type {pointer}"));
                };
                let (size, _) = self.layout(pointee)?;
                if storage == WORKGROUP {
                    shared_bytes += size;
                } else {
                    push_constant_bytes += size;
                }
            }
            Ok(Reflection {
                local_size,
                shared_bytes,
                push_constant_bytes,
            })
        }
    }
}
