#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// The skip module's tail fused per pixel, so its 64-channel full-resolution
// tensor never exists: h = relu(expand(mixed) + shortcut(DD)),
// DD' = out(h), and the final disparity d = D + DD'. Always fp32 (it runs
// in the fp32 branch), so products and sums are fp32 dot products.
//
// Each invocation takes PX pixels, 64 apart (so that each of a workgroup's
// loads stays one contiguous row): every weight read from shared memory
// then feeds PX pixels' products instead of one, and a workgroup stages the
// 1,280 weights once for 64·PX pixels. At one pixel, 1,152 multiplies per
// pixel came with 320 shared-memory vec4 reads; at four, with 80.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint MIX_OFF = 0;
layout(constant_id = 3) const uint MIX_BSTRIDE = 0;
layout(constant_id = 4) const uint DD_OFF = 0;
layout(constant_id = 5) const uint DD_BSTRIDE = 0;
layout(constant_id = 6) const uint D_OFF = 0;
layout(constant_id = 7) const uint OUT_OFF = 0;
// expand [64,16] + bias, shortcut [64] + bias, out [64] + bias.
layout(constant_id = 8) const uint WE = 0;
layout(constant_id = 9) const uint BE = 0;
layout(constant_id = 10) const uint WS = 0;
layout(constant_id = 11) const uint BS = 0;
layout(constant_id = 12) const uint WO = 0;
layout(constant_id = 13) const uint BO = 0;
layout(constant_id = 14) const bool MIX_F32 = false;
layout(constant_id = 15) const bool DD_F32 = false;
layout(constant_id = 16) const bool W_F32 = false;
// Pixels per invocation, 1 to MAX_PX.
layout(constant_id = 17) const uint PX = 1;

#define CM 16
#define CH 64
#define MAX_PX 4

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

// expand weights as vec4s of 4 input channels; per hidden channel c the
// vec4 (expand bias, shortcut weight, shortcut bias, out weight).
shared vec4 s_we4[CH * CM / 4];
shared vec4 s_aux4[CH];

void main() {
    for (uint i = gl_LocalInvocationID.x; i < CH * CM / 4u; i += 64u) {
        const uint b = WE + 4u * i;
        s_we4[i] = vec4(load_w(W_F32, b), load_w(W_F32, b + 1u), load_w(W_F32, b + 2u), load_w(W_F32, b + 3u));
    }
    for (uint i = gl_LocalInvocationID.x; i < CH; i += 64u) {
        s_aux4[i] = vec4(load_w(W_F32, BE + i), load_w(W_F32, WS + i), load_w(W_F32, BS + i), load_w(W_F32, WO + i));
    }
    barrier();
    const uint HW = H * W;
    const uint first = gl_WorkGroupID.x * 64u * PX + gl_LocalInvocationID.x;
    if (first >= HW) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const uint mix = MIX_OFF + n * MIX_BSTRIDE;
    // Pixels past the plane repeat the last one and are not written.
    uint pix[MAX_PX];
    vec4 m[MAX_PX][CM / 4];
    float dd[MAX_PX];
    float out_v[MAX_PX];
    [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
        if (j < PX) {
            pix[j] = min(first + 64u * j, HW - 1u);
            [[unroll]] for (uint k = 0u; k < CM / 4u; k++) {
                const uint b = mix + 4u * k * HW + pix[j];
                m[j][k] = vec4(load_act(MIX_F32, b), load_act(MIX_F32, b + HW), load_act(MIX_F32, b + 2u * HW), load_act(MIX_F32, b + 3u * HW));
            }
            dd[j] = load_act(DD_F32, DD_OFF + n * DD_BSTRIDE + pix[j]);
            out_v[j] = load_w(W_F32, BO);
        }
    }
    for (uint c = 0u; c < CH; c++) {
        const vec4 aux = s_aux4[c];
        vec4 w[CM / 4];
        [[unroll]] for (uint k = 0u; k < CM / 4u; k++) {
            w[k] = s_we4[c * (CM / 4u) + k];
        }
        [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
            if (j < PX) {
                float t = aux.x;
                [[unroll]] for (uint k = 0u; k < CM / 4u; k++) {
                    t += dot(w[k], m[j][k]);
                }
                out_v[j] += aux.w * max(t + aux.y * dd[j] + aux.z, 0.0);
            }
        }
    }
    [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
        if (j < PX && first + 64u * j < HW) {
            const uint o = n * HW + pix[j];
            accf[OUT_OFF + o] = accf[D_OFF + o] + out_v[j];
        }
    }
}
