#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Convolution as a tiled matrix product (implicit GEMM), for the layers
// conv2d.comp suits worst: 1x1 convolutions, and KxK ones on small planes
// with many channels (ResNet50's H/16 to H/64 levels, PyD-Net's H/32 and H/64).
//
//   out[co][p] = act(b[co] + sum_r W[co][r] * X[r][p] (+ res[co][p]))
//
// with r = (ci, ky, kx) over CIN*K*K and p = (oy, ox) over HOUT*WOUT; X is
// never stored: X[r][p] = in[ci][oy*STRIDE + ky - K/2][ox*STRIDE + kx - K/2],
// zero outside the plane. W is packed transposed at load, [r][COP] (COUT
// rounded up to 4, zero-padded), so four output channels' weights of one r
// are one aligned vec4: each staging load is one 8- or 16-byte read, and a
// warp's reads are contiguous.
//
// A workgroup computes BM = 8*LY output channels x BN = 4*PXV*LX pixels.
// The reduction is walked BK = 16 values at a time; both operands' BK-slices
// are staged in shared memory, so each weight is read from global memory
// once per BN pixels and each input value once per BM channels. Each
// invocation holds 8 channels x 4*PXV pixels of fp32 accumulators (up to 64,
// the register block of an SGEMM on Pascal) and per k reads two vec4s of
// weights and PXV vec4s of inputs: up to 64 multiply-adds per four shared
// loads. Where the plan multiplies in fp16, each BK-slice is summed in fp16
// and added to the fp32 accumulators once (see the main loop); sums are fp32.
// No subgroup operations, so any subgroup size computes the same.
//
// Shared memory is BK*(MAX_BM + MAX_BN)*4 bytes = 16 KB in fp32, 8 KB in
// fp16: two workgroups stay resident on a TX2 SM (48 KB) with room to spare.
//
// The epilogue adds the bias, optionally a residual tensor (a ResNet block's
// other branch, fused by the planner so the branch sum never makes its own
// trip through memory), then the activation, and writes a channel slice of
// the output tensor (OUT_OFF, OUT_BSTRIDE), as conv2d.comp does.
//
// Split-K (KSPLIT > 1): where the output is too small to give a GPU's SMs
// enough workgroups (ResNet50's H/32 and H/64 levels: 4 workgroups of 128
// channels for 512), the reduction is cut into KSPLIT ranges, one per
// workgroup along z, and each writes its raw fp32 sums to its own slice of
// PART; gemm_reduce.comp then adds the slices, in a fixed order, and applies
// the epilogue. No atomics, so the result does not depend on scheduling.

layout(constant_id = 0) const uint CIN = 1;
layout(constant_id = 1) const uint COUT = 1;
layout(constant_id = 2) const uint HIN = 1;
layout(constant_id = 3) const uint WIN = 1;
layout(constant_id = 4) const uint HOUT = 1;
layout(constant_id = 5) const uint WOUT = 1;
layout(constant_id = 6) const uint K = 1;
layout(constant_id = 7) const uint STRIDE = 1;
layout(constant_id = 8) const uint IN_OFF = 0;
layout(constant_id = 9) const uint IN_BSTRIDE = 0;
layout(constant_id = 10) const uint OUT_OFF = 0;
layout(constant_id = 11) const uint OUT_BSTRIDE = 0;
layout(constant_id = 12) const uint W_OFF = 0;
layout(constant_id = 13) const uint B_OFF = 0;
// Applied after the residual add when there is one.
layout(constant_id = 14) const uint ACT = 0;
layout(constant_id = 15) const bool IN_F32 = false;
layout(constant_id = 16) const bool OUT_F32 = false;
layout(constant_id = 17) const bool W_F32 = false;
// The residual: a tensor of COUT x HOUT x WOUT added before the activation.
layout(constant_id = 18) const bool RES = false;
layout(constant_id = 19) const uint RES_OFF = 0;
layout(constant_id = 20) const uint RES_BSTRIDE = 0;
layout(constant_id = 21) const bool RES_F32 = false;
// Invocations along pixels (x) and output channels (y); LX * LY <= 256.
layout(constant_id = 22) const uint LX = 16;
layout(constant_id = 23) const uint LY = 16;
// vec4s of pixels per invocation: 2 on planes of 64 pixels and more, 1 on
// smaller ones, where 8 would leave most invocations idle.
layout(constant_id = 24) const uint PXV = 2;
// COUT rounded up to 4: the row length of the transposed weights.
layout(constant_id = 25) const uint COP = 4;
// The input's planes and offsets are multiples of 4 and the convolution is
// 1x1 stride 1: four pixels of a tap are one aligned vec4 of the input.
layout(constant_id = 26) const bool VEC_X = false;
// Reduction ranges (split-K); 1: this dispatch finishes the output itself.
layout(constant_id = 27) const uint KSPLIT = 1;
// The fp32 partial sums, [KSPLIT][COUT][HOUT*WOUT] per batch item (act32).
layout(constant_id = 28) const uint PART_OFF = 0;
layout(constant_id = 29) const uint PART_BSTRIDE = 0;

// vec4 views of the weights and activations (offsets above in vec4s / 4).
layout(std430, set = 0, binding = BINDING_WTS) readonly buffer WtsV4 { SVEC4 wts_v4[]; };
layout(std430, set = 0, binding = BINDING_WTS32) readonly buffer Wts32V4 { vec4 wts32_v4[]; };
layout(std430, set = 0, binding = BINDING_ACT) readonly buffer ActV4 { SVEC4 act_v4[]; };
layout(std430, set = 0, binding = BINDING_ACT32) readonly buffer Act32V4 { vec4 act32_v4[]; };

layout(local_size_x_id = 22, local_size_y_id = 23, local_size_z = 1) in;

#define BK 16u
#define MAX_BM 128u
#define MAX_BN 128u
#define MAX_PXV 2u

// [k][m] and [k][n], four consecutive channels or pixels per vec4.
shared AVEC4 s_w4[BK * MAX_BM / 4u];
shared AVEC4 s_x4[BK * MAX_BN / 4u];

void main() {
    const uint BM = 8u * LY;
    const uint BN = 4u * PXV * LX;
    const uint KK = K * K;
    const uint R = CIN * KK;
    const uint HW = HOUT * WOUT;
    const uint PAD = K / 2u;
    const uint tx = gl_LocalInvocationID.x;
    const uint ty = gl_LocalInvocationID.y;
    const uint lid = ty * LX + tx;
    const uint p0 = gl_WorkGroupID.x * BN;
    const uint co0 = gl_WorkGroupID.y * BM;
    const uint n = gl_WorkGroupID.z / KSPLIT;
    const uint split = gl_WorkGroupID.z - n * KSPLIT;
    const uint in_base = IN_OFF + n * IN_BSTRIDE;
    // This workgroup's range of the reduction, whole BK-slices.
    const uint R_SPLIT = (R + KSPLIT * BK - 1u) / (KSPLIT * BK) * BK;
    const uint r_begin = split * R_SPLIT;
    const uint r_end = min(R, r_begin + R_SPLIT);

    // acc[8v + j] holds pixels 4(PXV tx + v) + 0..3 of output channel co0 + 8ty + j.
    vec4 acc[8u * MAX_PXV];
    [[unroll]] for (uint j = 0u; j < 8u * MAX_PXV; j++) {
        acc[j] = vec4(0.0);
    }

    for (uint k0 = r_begin; k0 < r_end; k0 += BK) {
        barrier();
        // Each invocation stages whole vec4s: four invocations writing the
        // components of one shared vec4 at once race where a compiler turns
        // a component store into a read-modify-write of the vec4.
        // Weights: consecutive invocations take consecutive vec4s of four
        // output channels of one r, contiguous in the transposed weights.
        for (uint i = lid; i < (BM / 4u) * BK; i += LX * LY) {
            const uint m4 = i % (BM / 4u);
            const uint kk = i / (BM / 4u);
            const uint r = k0 + kk;
            const uint c4 = co0 / 4u + m4;
            AVEC4 v = AVEC4(0.0);
            if (r < r_end && c4 < COP / 4u) {
                const uint at = W_OFF / 4u + r * (COP / 4u) + c4;
                v = AVEC4(W_F32 ? wts32_v4[at] : vec4(wts_v4[at]));
            }
            s_w4[kk * (BM / 4u) + m4] = v;
        }
        // Inputs: consecutive invocations take consecutive runs of four
        // pixels of one tap: coalesced for stride 1.
        for (uint i = lid; i < BK * (BN / 4u); i += LX * LY) {
            const uint n4 = i % (BN / 4u);
            const uint kk = i / (BN / 4u);
            const uint r = k0 + kk;
            AVEC4 v = AVEC4(0.0);
            if (VEC_X) {
                const uint p = p0 + 4u * n4;
                if (r < r_end && p < HW) {
                    const uint at = (in_base + r * HW + p) / 4u;
                    v = AVEC4(IN_F32 ? act32_v4[at] : vec4(act_v4[at]));
                }
            } else if (r < r_end) {
                const uint ci = r / KK;
                const uint t = r - ci * KK;
                const uint ky = t / K;
                const uint kx = t - ky * K;
                const uint row0 = in_base + ci * HIN * WIN;
                [[unroll]] for (uint e = 0u; e < 4u; e++) {
                    const uint p = p0 + 4u * n4 + e;
                    const uint oy = p / WOUT;
                    const uint ox = p - oy * WOUT;
                    const int iy = int(oy * STRIDE + ky) - int(PAD);
                    const int ix = int(ox * STRIDE + kx) - int(PAD);
                    if (p < HW && iy >= 0 && iy < int(HIN) && ix >= 0 && ix < int(WIN)) {
                        v[e] = afp(load_act(IN_F32, row0 + uint(iy) * WIN + uint(ix)));
                    }
                }
            }
            s_x4[kk * (BN / 4u) + n4] = v;
        }
        barrier();

        // The slice's BK products of each output are one run (common.glsl):
        // in fp16 arithmetic, summed in fp16 and converted once.
        RUN_BEGIN(8u * MAX_PXV)
        [[unroll]] for (uint kk = 0u; kk < BK; kk++) {
            const AVEC4 w0 = s_w4[(kk * BM) / 4u + 2u * ty];
            const AVEC4 w1 = s_w4[(kk * BM) / 4u + 2u * ty + 1u];
            [[unroll]] for (uint v = 0u; v < PXV; v++) {
                const AVEC4 x = s_x4[(kk * BN) / 4u + PXV * tx + v];
                RUN_MAC(8u * v, w0.x, x);
                RUN_MAC(8u * v + 1u, w0.y, x);
                RUN_MAC(8u * v + 2u, w0.z, x);
                RUN_MAC(8u * v + 3u, w0.w, x);
                RUN_MAC(8u * v + 4u, w1.x, x);
                RUN_MAC(8u * v + 5u, w1.y, x);
                RUN_MAC(8u * v + 6u, w1.z, x);
                RUN_MAC(8u * v + 7u, w1.w, x);
            }
        }
        RUN_END(8u * MAX_PXV)
    }

    if (KSPLIT > 1u) {
        const uint part_base = PART_OFF + n * PART_BSTRIDE + split * COUT * HW;
        [[unroll]] for (uint j = 0u; j < 8u; j++) {
            const uint co = co0 + 8u * ty + j;
            if (co >= COUT) {
                break;
            }
            [[unroll]] for (uint v = 0u; v < PXV; v++) {
                [[unroll]] for (uint e = 0u; e < 4u; e++) {
                    const uint p = p0 + 4u * (PXV * tx + v) + e;
                    if (p < HW) {
                        act32[part_base + co * HW + p] = acc[8u * v + j][e];
                    }
                }
            }
        }
        return;
    }
    const uint out_base = OUT_OFF + n * OUT_BSTRIDE;
    const uint res_base = RES_OFF + n * RES_BSTRIDE;
    [[unroll]] for (uint j = 0u; j < 8u; j++) {
        const uint co = co0 + 8u * ty + j;
        if (co >= COUT) {
            break;
        }
        const float b = load_w(W_F32, B_OFF + co);
        [[unroll]] for (uint v = 0u; v < PXV; v++) {
            [[unroll]] for (uint e = 0u; e < 4u; e++) {
                const uint p = p0 + 4u * (PXV * tx + v) + e;
                if (p < HW) {
                    float y = acc[8u * v + j][e] + b;
                    if (RES) {
                        y += load_act(RES_F32, res_base + co * HW + p);
                    }
                    store_act(OUT_F32, out_base + co * HW + p, activate(y, ACT));
                }
            }
        }
    }
}
