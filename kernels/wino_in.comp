#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Winograd F(4x4, 3x3), step 1 of 3: the input transform V = Bᵀ d B of every
// 6x6 input patch (a 4x4 output tile plus its halo, zero padding 1) of every
// input channel. One invocation per 4 consecutive tiles of one channel: the
// transform runs on vec4s holding the 4 tiles, and each of the 36 results is
// one vec4 store V[c][ci][t..t+3] (contiguous across a warp). Where the 4
// tiles share a row and rows are vec4-aligned, the 6 input rows arrive as
// aligned vec4 loads too. The transform is adds and small-integer scalings,
// in fp32.

layout(constant_id = 0) const uint CIN = 1;
layout(constant_id = 1) const uint HIN = 1;
layout(constant_id = 2) const uint WIN = 1;
// Tile rows and columns: ceil(H/4), ceil(W/4).
layout(constant_id = 3) const uint TH = 1;
layout(constant_id = 4) const uint TW = 1;
layout(constant_id = 5) const uint IN_OFF = 0;
layout(constant_id = 6) const uint IN_BSTRIDE = 0;
// V is in storage precision (kernels/wino_gemm.comp reads it as SVEC4).
layout(constant_id = 7) const uint V_OFF = 0;
layout(constant_id = 8) const uint V_BSTRIDE = 0;
layout(constant_id = 9) const bool IN_F32 = false;
// Row length of V: tiles rounded up to 8.
layout(constant_id = 10) const uint TP = 8;
// V in fp32 (the fp32 branch: skip.conv) instead of storage precision.
layout(constant_id = 11) const bool V_F32 = false;
// The input is a one-channel map x and input channel c is relu(RW[c]·x + RB[c])
// (fp32 weights): skip.reduce fused into skip.conv, as in conv2d.comp, so the
// 16-channel full-resolution tensor is never stored. Padding stays zero.
layout(constant_id = 12) const bool IN_REDUCE = false;
layout(constant_id = 13) const uint RED_W = 0;
layout(constant_id = 14) const uint RED_B = 0;

layout(std430, set = 0, binding = BINDING_ACT) readonly buffer ActInV4 { SVEC4 act_in4[]; };
layout(std430, set = 0, binding = BINDING_ACT) writeonly buffer ActOutV4 { SVEC4 act_out4[]; };
layout(std430, set = 0, binding = BINDING_ACT32) writeonly buffer Act32OutV4 { vec4 act32_out4[]; };

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint T = TH * TW;
    const uint g = gl_GlobalInvocationID.x;
    const uint ci = gl_WorkGroupID.y;
    const uint n = gl_WorkGroupID.z;
    if (4u * g >= T) {
        return;
    }
    const uint plane = IN_OFF + n * IN_BSTRIDE + (IN_REDUCE ? 0u : ci * HIN * WIN);
    const float red_w = IN_REDUCE ? wts32[RED_W + ci] : 1.0;
    const float red_b = IN_REDUCE ? wts32[RED_B + ci] : 0.0;
    // The 4 tiles lie in one row and every input row starts on a vec4.
    const bool VEC_IN = !IN_F32 && !IN_REDUCE && TW % 4u == 0u && WIN % 4u == 0u && IN_OFF % 4u == 0u
        && IN_BSTRIDE % 4u == 0u && (HIN * WIN) % 4u == 0u;

    // r[y][k]: input row y transformed along x; component j is tile 4g + j.
    vec4 r[6][6];
    [[unroll]] for (uint y = 0u; y < 6u; y++) {
        vec4 x[6];
        if (VEC_IN) {
            const uint t0 = 4u * g;
            const uint ty = t0 / TW;
            const uint tx0 = t0 - ty * TW;
            const int iy = int(4u * ty + y) - 1;
            // Columns 4·tx0 - 4 .. 4·tx0 + 19 as six aligned vec4s; tile j
            // needs 4·tx0 + 4j - 1 .. + 4, i.e. w[4j + 3 + k].
            float w[24];
            [[unroll]] for (uint i = 0u; i < 6u; i++) {
                const int col = int(4u * tx0 + 4u * i) - 4;
                vec4 q = vec4(0.0);
                if (iy >= 0 && iy < int(HIN) && col >= 0 && col < int(WIN)) {
                    q = vec4(act_in4[(plane + uint(iy) * WIN + uint(col)) / 4u]);
                }
                w[4u * i] = q.x;
                w[4u * i + 1u] = q.y;
                w[4u * i + 2u] = q.z;
                w[4u * i + 3u] = q.w;
            }
            [[unroll]] for (uint k = 0u; k < 6u; k++) {
                x[k] = vec4(w[3u + k], w[7u + k], w[11u + k], w[15u + k]);
            }
        } else {
            [[unroll]] for (uint j = 0u; j < 4u; j++) {
                // Tiles past T repeat the last one; they land in V's padding.
                const uint t = min(4u * g + j, T - 1u);
                const uint ty = t / TW;
                const uint tx = t - ty * TW;
                const int iy = int(4u * ty + y) - 1;
                [[unroll]] for (uint k = 0u; k < 6u; k++) {
                    const int ix = int(4u * tx + k) - 1;
                    float v = 0.0;
                    if (iy >= 0 && iy < int(HIN) && ix >= 0 && ix < int(WIN)) {
                        v = load_act(IN_F32, plane + uint(iy) * WIN + uint(ix));
                        if (IN_REDUCE) {
                            v = max(red_w * v + red_b, 0.0);
                        }
                    }
                    x[k][j] = v;
                }
            }
        }
        r[y][0] = 4.0 * x[0] - 5.0 * x[2] + x[4];
        r[y][1] = -4.0 * (x[1] + x[2]) + x[3] + x[4];
        r[y][2] = 4.0 * (x[1] - x[2]) - x[3] + x[4];
        r[y][3] = 2.0 * (x[3] - x[1]) - x[2] + x[4];
        r[y][4] = 2.0 * (x[1] - x[3]) - x[2] + x[4];
        r[y][5] = 4.0 * x[1] - 5.0 * x[3] + x[5];
    }
    // In vec4 units.
    const uint base = (V_OFF + n * V_BSTRIDE + ci * TP) / 4u + g;
    const uint cstride = CIN * TP / 4u;
    [[unroll]] for (uint k = 0u; k < 6u; k++) {
        const vec4 x0 = r[0][k], x1 = r[1][k], x2 = r[2][k], x3 = r[3][k], x4 = r[4][k], x5 = r[5][k];
        vec4 v[6];
        v[0] = 4.0 * x0 - 5.0 * x2 + x4;
        v[1] = -4.0 * (x1 + x2) + x3 + x4;
        v[2] = 4.0 * (x1 - x2) - x3 + x4;
        v[3] = 2.0 * (x3 - x1) - x2 + x4;
        v[4] = 2.0 * (x1 - x3) - x2 + x4;
        v[5] = 4.0 * x1 - 5.0 * x3 + x5;
        [[unroll]] for (uint y = 0u; y < 6u; y++) {
            if (V_F32) {
                act32_out4[base + (y * 6u + k) * cstride] = v[y];
            } else {
                act_out4[base + (y * 6u + k) * cstride] = SVEC4(v[y]);
            }
        }
    }
}
