#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Winograd F(4x4, 3x3), step 1 of 3: the input transform V = Bᵀ d B of every
// 6x6 input patch (4x4 output tile plus the 3x3 halo, zero padding 1) of
// every input channel. One invocation per (tile, channel); lanes run along
// tiles, so the 36 stores V[c][ci][t] are contiguous across a warp.
// The transform is adds and small-integer scalings only, in fp32.

layout(constant_id = 0) const uint CIN = 1;
layout(constant_id = 1) const uint HIN = 1;
layout(constant_id = 2) const uint WIN = 1;
// Tile rows and columns: ceil(H/4), ceil(W/4).
layout(constant_id = 3) const uint TH = 1;
layout(constant_id = 4) const uint TW = 1;
// Row length of V: tiles rounded up to 8 (kernels/wino_gemm.comp).
layout(constant_id = 11) const uint TP = 8;
layout(constant_id = 5) const uint IN_OFF = 0;
layout(constant_id = 6) const uint IN_BSTRIDE = 0;
layout(constant_id = 7) const uint V_OFF = 0;
layout(constant_id = 8) const uint V_BSTRIDE = 0;
layout(constant_id = 9) const bool IN_F32 = false;
layout(constant_id = 10) const bool V_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint T = TH * TW;
    const uint t = gl_GlobalInvocationID.x;
    const uint ci = gl_WorkGroupID.y;
    const uint n = gl_WorkGroupID.z;
    if (t >= T) {
        return;
    }
    const uint ty = t / TW;
    const uint tx = t - ty * TW;
    const int iy0 = int(4u * ty) - 1;
    const int ix0 = int(4u * tx) - 1;
    const uint plane = IN_OFF + n * IN_BSTRIDE + ci * HIN * WIN;

    // Rows of Bᵀ d as they are read: each input row is transformed along x
    // first, so only 6x6 floats are live.
    float r[6][6];
    [[unroll]] for (uint y = 0u; y < 6u; y++) {
        const int iy = iy0 + int(y);
        float x[6];
        [[unroll]] for (uint k = 0u; k < 6u; k++) {
            const int ix = ix0 + int(k);
            x[k] = (iy >= 0 && iy < int(HIN) && ix >= 0 && ix < int(WIN))
                ? load_act(IN_F32, plane + uint(iy) * WIN + uint(ix))
                : 0.0;
        }
        r[y][0] = 4.0 * x[0] - 5.0 * x[2] + x[4];
        r[y][1] = -4.0 * (x[1] + x[2]) + x[3] + x[4];
        r[y][2] = 4.0 * (x[1] - x[2]) - x[3] + x[4];
        r[y][3] = 2.0 * (x[3] - x[1]) - x[2] + x[4];
        r[y][4] = 2.0 * (x[1] - x[3]) - x[2] + x[4];
        r[y][5] = 4.0 * x[1] - 5.0 * x[3] + x[5];
    }
    const uint base = V_OFF + n * V_BSTRIDE + ci * TP + t;
    const uint cstride = CIN * TP;
    [[unroll]] for (uint k = 0u; k < 6u; k++) {
        const float x0 = r[0][k], x1 = r[1][k], x2 = r[2][k], x3 = r[3][k], x4 = r[4][k], x5 = r[5][k];
        float v[6];
        v[0] = 4.0 * x0 - 5.0 * x2 + x4;
        v[1] = -4.0 * (x1 + x2) + x3 + x4;
        v[2] = 4.0 * (x1 - x2) - x3 + x4;
        v[3] = 2.0 * (x3 - x1) - x2 + x4;
        v[4] = 2.0 * (x1 - x3) - x2 + x4;
        v[5] = 4.0 * x1 - 5.0 * x3 + x5;
        [[unroll]] for (uint y = 0u; y < 6u; y++) {
            store_act(V_F32, base + (y * 6u + k) * cstride, v[y]);
        }
    }
}
