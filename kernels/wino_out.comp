#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Winograd F(4x4, 3x3), step 3 of 3: the output transform Y = Aᵀ M A, fused
// with bias, activation and the write into a channel slice of the output
// (OUT_OFF, OUT_BSTRIDE), which is how the decoder's concatenations form
// without a copy. One invocation per 4 consecutive tiles of one output
// channel: the 36 loads of M (fp32) are vec4s over the 4 tiles, the
// transform runs on those vec4s, and where the 4 tiles share a row and rows
// are vec4-aligned each tile row is one vec4 store.

layout(constant_id = 0) const uint COUT = 1;
layout(constant_id = 1) const uint HOUT = 1;
layout(constant_id = 2) const uint WOUT = 1;
layout(constant_id = 3) const uint TH = 1;
layout(constant_id = 4) const uint TW = 1;
// M is fp32 (act32 offsets).
layout(constant_id = 5) const uint M_OFF = 0;
layout(constant_id = 6) const uint M_BSTRIDE = 0;
layout(constant_id = 7) const uint OUT_OFF = 0;
layout(constant_id = 8) const uint OUT_BSTRIDE = 0;
layout(constant_id = 9) const uint B_OFF = 0;
layout(constant_id = 10) const uint ACT = 0;
layout(constant_id = 11) const bool OUT_F32 = false;
// Row length of M: tiles rounded up to 8.
layout(constant_id = 12) const uint TP = 8;
// The bias is in the fp32 weight buffer (the fp32 branch).
layout(constant_id = 13) const bool W_F32 = false;

layout(std430, set = 0, binding = BINDING_ACT32) readonly buffer Act32V4 { vec4 act32_v4[]; };
layout(std430, set = 0, binding = BINDING_ACT) writeonly buffer ActOutV4 { SVEC4 act_out4[]; };

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint T = TH * TW;
    const uint g = gl_GlobalInvocationID.x;
    const uint co = gl_WorkGroupID.y;
    const uint n = gl_WorkGroupID.z;
    if (4u * g >= T) {
        return;
    }
    // In vec4 units.
    const uint base = (M_OFF + n * M_BSTRIDE + co * TP) / 4u + g;
    const uint cstride = COUT * TP / 4u;
    // Aᵀ M, one column of M at a time; component j is tile 4g + j.
    vec4 r[4][6];
    [[unroll]] for (uint k = 0u; k < 6u; k++) {
        vec4 m[6];
        [[unroll]] for (uint y = 0u; y < 6u; y++) {
            m[y] = act32_v4[base + (y * 6u + k) * cstride];
        }
        r[0][k] = m[0] + m[1] + m[2] + m[3] + m[4];
        r[1][k] = (m[1] - m[2]) + 2.0 * (m[3] - m[4]);
        r[2][k] = (m[1] + m[2]) + 4.0 * (m[3] + m[4]);
        r[3][k] = (m[1] - m[2]) + 8.0 * (m[3] - m[4]) + m[5];
    }
    const float b = load_w(W_F32, B_OFF + co);
    const uint plane = OUT_OFF + n * OUT_BSTRIDE + co * HOUT * WOUT;
    const bool VEC_OUT = !OUT_F32 && TW % 4u == 0u && WOUT % 4u == 0u && OUT_OFF % 4u == 0u
        && OUT_BSTRIDE % 4u == 0u && (HOUT * WOUT) % 4u == 0u;
    [[unroll]] for (uint y = 0u; y < 4u; y++) {
        const vec4 m0 = r[y][0], m1 = r[y][1], m2 = r[y][2], m3 = r[y][3], m4 = r[y][4], m5 = r[y][5];
        vec4 o[4];
        o[0] = m0 + m1 + m2 + m3 + m4;
        o[1] = (m1 - m2) + 2.0 * (m3 - m4);
        o[2] = (m1 + m2) + 4.0 * (m3 + m4);
        o[3] = (m1 - m2) + 8.0 * (m3 - m4) + m5;
        [[unroll]] for (uint x = 0u; x < 4u; x++) {
            [[unroll]] for (uint j = 0u; j < 4u; j++) {
                o[x][j] = activate(o[x][j] + b, ACT);
            }
        }
        if (VEC_OUT) {
            const uint t0 = 4u * g;
            const uint ty = t0 / TW;
            const uint tx0 = t0 - ty * TW;
            const uint oy = 4u * ty + y;
            if (oy < HOUT) {
                [[unroll]] for (uint j = 0u; j < 4u; j++) {
                    act_out4[(plane + oy * WOUT + 4u * (tx0 + j)) / 4u] =
                        SVEC4(vec4(o[0][j], o[1][j], o[2][j], o[3][j]));
                }
            }
        } else {
            [[unroll]] for (uint j = 0u; j < 4u; j++) {
                const uint t = 4u * g + j;
                const uint ty = t / TW;
                const uint tx = t - ty * TW;
                const uint oy = 4u * ty + y;
                [[unroll]] for (uint x = 0u; x < 4u; x++) {
                    const uint ox = 4u * tx + x;
                    if (t < T && oy < HOUT && ox < WOUT) {
                        store_act(OUT_F32, plane + oy * WOUT + ox, o[x][j]);
                    }
                }
            }
        }
    }
}
