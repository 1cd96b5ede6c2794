#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Winograd F(4x4, 3x3), step 3 of 3: the output transform Y = Aᵀ M A of
// every tile and output channel, fused with bias, activation and the write
// into a channel slice of the output (OUT_OFF, OUT_BSTRIDE), which is how the
// decoder's concatenations form without a copy. Lanes run along tiles, so
// the 36 loads M[c][co][t] are contiguous across a warp.

layout(constant_id = 0) const uint COUT = 1;
layout(constant_id = 1) const uint HOUT = 1;
layout(constant_id = 2) const uint WOUT = 1;
layout(constant_id = 3) const uint TH = 1;
layout(constant_id = 4) const uint TW = 1;
// Row length of M: tiles rounded up to 8 (kernels/wino_gemm.comp).
layout(constant_id = 14) const uint TP = 8;
layout(constant_id = 5) const uint M_OFF = 0;
layout(constant_id = 6) const uint M_BSTRIDE = 0;
layout(constant_id = 7) const uint OUT_OFF = 0;
layout(constant_id = 8) const uint OUT_BSTRIDE = 0;
layout(constant_id = 9) const uint B_OFF = 0;
layout(constant_id = 10) const uint ACT = 0;
layout(constant_id = 11) const bool M_F32 = false;
layout(constant_id = 12) const bool OUT_F32 = false;
layout(constant_id = 13) const bool W_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint T = TH * TW;
    const uint t = gl_GlobalInvocationID.x;
    const uint co = gl_WorkGroupID.y;
    const uint n = gl_WorkGroupID.z;
    if (t >= T) {
        return;
    }
    const uint base = M_OFF + n * M_BSTRIDE + co * TP + t;
    const uint cstride = COUT * TP;
    // Aᵀ M, one column of M at a time: 4x6 floats live.
    float r[4][6];
    [[unroll]] for (uint k = 0u; k < 6u; k++) {
        float m[6];
        [[unroll]] for (uint y = 0u; y < 6u; y++) {
            m[y] = load_act(M_F32, base + (y * 6u + k) * cstride);
        }
        r[0][k] = m[0] + m[1] + m[2] + m[3] + m[4];
        r[1][k] = (m[1] - m[2]) + 2.0 * (m[3] - m[4]);
        r[2][k] = (m[1] + m[2]) + 4.0 * (m[3] + m[4]);
        r[3][k] = (m[1] - m[2]) + 8.0 * (m[3] - m[4]) + m[5];
    }
    const float b = load_w(W_F32, B_OFF + co);
    const uint ty = t / TW;
    const uint tx = t - ty * TW;
    const uint plane = OUT_OFF + n * OUT_BSTRIDE + co * HOUT * WOUT;
    [[unroll]] for (uint y = 0u; y < 4u; y++) {
        const uint oy = 4u * ty + y;
        const float m0 = r[y][0], m1 = r[y][1], m2 = r[y][2], m3 = r[y][3], m4 = r[y][4], m5 = r[y][5];
        float o[4];
        o[0] = m0 + m1 + m2 + m3 + m4;
        o[1] = (m1 - m2) + 2.0 * (m3 - m4);
        o[2] = (m1 + m2) + 4.0 * (m3 + m4);
        o[3] = (m1 - m2) + 8.0 * (m3 - m4) + m5;
        [[unroll]] for (uint x = 0u; x < 4u; x++) {
            const uint ox = 4u * tx + x;
            if (oy < HOUT && ox < WOUT) {
                store_act(OUT_F32, plane + oy * WOUT + ox, activate(o[x] + b, ACT));
            }
        }
    }
}
