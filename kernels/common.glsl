// Shared by every kernel: precision macros and the one descriptor set layout.
//
// Storage and arithmetic precision are separate (as in ncnn): `sfp` is how
// activations and weights sit in memory, `afp` what values are multiplied in.
// Dot products, sparse-convolution counts and normalisation always accumulate
// in fp32 (`float`): fp16 accumulation over hundreds of taps loses ~1e-2 of
// disparity, fp16 storage alone ~1e-4. The convolutions' fp16-arithmetic
// variant sums short runs (at most 49 products) in fp16 and adds each run to
// the fp32 sum once (conv2d.comp, conv_gemm.comp; docs/gpu.md, Precision):
// MAC/MAC4 below convert every product, which costs more than fp16 saves on
// Pascal; they stay where the products are few (conv_transpose2x2) or the
// dispatch multiplies in fp32 anyway (the sparse branch's sparse_conv).
//
// Every kernel sees the same bindings, so the engine needs one descriptor
// set, written once; tensors are addressed by element offsets that arrive as
// specialization constants (one #[repr(C)] struct per kernel in
// src/gpu/kernels.rs, checked against the constant_ids by build.rs).
//
// vopyd_generated.glsl comes from build.rs: the BINDING_* numbers (the
// Rust side's `Binding`), the ACT_* codes (`Act`) and the model constants
// of src/model/spec.rs (LEAKY_SLOPE, DISPARITY_SCALE).
#include "vopyd_generated.glsl"

// [[unroll]] keeps register tiles in registers.
#extension GL_EXT_control_flow_attributes : require

#if VOPYD_FP16_STORAGE
#extension GL_EXT_shader_16bit_storage : require
#define sfp float16_t
#define SVEC4 f16vec4
#else
#define sfp float
#define SVEC4 vec4
#endif

#if VOPYD_FP16_ARITH
#extension GL_EXT_shader_explicit_arithmetic_types_float16 : require
#define afp float16_t
#define AVEC4 f16vec4
// Product in fp16 (twice the fp32 rate on Pascal/Volta), sum in fp32.
#define MAC(acc, a, b) acc += float((a) * (b))
#define MAC4(acc, a, b) acc += vec4((a) * (b))
#else
#define afp float
#define AVEC4 vec4
#define MAC(acc, a, b) acc = fma((a), (b), acc)
#define MAC4(acc, a, b) acc = fma(vec4(a), (b), acc)
#endif

// Short fp16 runs, for the convolutions' register tiles of vec4
// accumulators `acc` (conv2d.comp, conv_gemm.comp): RUN_BEGIN(n) opens n
// partial sums, RUN_MAC(j, a, x) adds the product a·x to sum j, RUN_END(n)
// adds each sum to acc[j] once. With fp16 arithmetic the products of a run
// are summed in fp16 (HFMA2) and converted once per run, not once per
// product (conversions run at a quarter of the fp32 rate on Pascal); without
// it the products go straight into acc as fp32 multiply-adds.
#if VOPYD_FP16_ARITH
#define RUN_BEGIN(n) \
    AVEC4 run_part[n]; \
    [[unroll]] for (uint run_j = 0u; run_j < (n); run_j++) { run_part[run_j] = AVEC4(0.0); }
#define RUN_MAC(j, a, x) run_part[j] = fma(AVEC4(a), (x), run_part[j])
#define RUN_END(n) \
    [[unroll]] for (uint run_j = 0u; run_j < (n); run_j++) { acc[run_j] += vec4(run_part[run_j]); }
#else
#define RUN_BEGIN(n)
#define RUN_MAC(j, a, x) acc[j] = fma(vec4(a), (x), acc[j])
#define RUN_END(n)
#endif

// Activations (all tensors of the plan, aliased by liveness).
layout(std430, set = 0, binding = BINDING_ACT) buffer ActBuf { sfp act[]; };
// Weights and biases of every layer, packed.
layout(std430, set = 0, binding = BINDING_WTS) readonly buffer WtsBuf { sfp wts[]; };
// Host-visible inputs and outputs as floats: header, sparse disparity, disparity and depth.
layout(std430, set = 0, binding = BINDING_IO) buffer IoBuf { float io[]; };
// The same host-visible buffer as 32-bit words: header integers and the packed u8 frame.
layout(std430, set = 0, binding = BINDING_IO_WORDS) readonly buffer IoWords { uint iow[]; };
// Full-resolution fp32 disparities (PyD-Net's D and the final d per batch item).
layout(std430, set = 0, binding = BINDING_ACCF) buffer AccBuf { float accf[]; };
// The activation buffer again, as fp32: tensors of the sparse-input branch
// (image and DD, sparse autoencoder, skip module) stay fp32 in fp16 plans,
// because their values span a range (DD reaches ~30 where points cluster)
// that fp16's 11-bit mantissa cannot carry to 1e-2 of disparity. Their
// offsets are in fp32 elements.
layout(std430, set = 0, binding = BINDING_ACT32) buffer Act32Buf { float act32[]; };

// The fp32 branch's weights, always fp32 (its LSUV-scaled sparse layers cancel
// large terms, and fp16 weights there cost ~1e-2 of disparity).
layout(std430, set = 0, binding = BINDING_WTS32) readonly buffer Wts32Buf { float wts32[]; };

float load_w(bool wide, uint i) {
    return wide ? wts32[i] : float(wts[i]);
}

// Reads/writes an activation that is fp32 (`wide`) or in storage precision.
float load_act(bool wide, uint i) {
    return wide ? act32[i] : float(act[i]);
}

void store_act(bool wide, uint i, float v) {
    if (wide) {
        act32[i] = v;
    } else {
        act[i] = sfp(v);
    }
}

float activate(float v, uint kind) {
    if (kind == ACT_RELU) {
        return max(v, 0.0);
    }
    if (kind == ACT_LEAKY) {
        return v >= 0.0 ? v : LEAKY_SLOPE * v;
    }
    if (kind == ACT_ELU) {
        return v > 0.0 ? v : ELU_ALPHA * (exp(v) - 1.0);
    }
    if (kind == ACT_SIGMOID) {
        return DISPARITY_SCALE / (1.0 + exp(-v));
    }
    return v;
}

// Header words written by the host for every frame (src/gpu/plan/mod.rs, `header`).
const uint HDR_FRAME_W = 0u;
const uint HDR_FRAME_H = 1u;
const uint HDR_STRIDE = 2u;
const uint HDR_FORMAT = 3u;
const uint HDR_DEPTH_SCALE = 4u;
const uint HDR_MAX_DEPTH = 5u;
// The reply's map (kernels/camera_map.comp): its width and height, where in
// the io buffer it goes, and its mode.
const uint HDR_CAM_W = 6u;
const uint HDR_CAM_H = 7u;
const uint HDR_CAM_OFF = 8u;
const uint HDR_CAM_MODE = 9u;
