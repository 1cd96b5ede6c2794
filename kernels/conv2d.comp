#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Dense KxK convolution (odd K up to 7, stride 1 or 2, zero padding K/2) with
// bias and activation. Register-blocked: each invocation computes PX
// horizontally adjacent output pixels x CO_BLK output channels, the workgroup
// a TW x TH tile for CO_BLK channels. Input channels are walked in chunks
// whose input tile and weights are staged in shared memory, so each input
// value is fetched from global memory once per workgroup, not K*K*COUT times.
// The output may be a channel slice of a larger tensor (OUT_OFF, OUT_BSTRIDE),
// which is how the decoder's concatenations are formed without a copy.
// Stride-1 3x3 convolutions go through Winograd (wino_*.comp) instead.

layout(constant_id = 0) const uint CIN = 1;
layout(constant_id = 1) const uint COUT = 1;
layout(constant_id = 2) const uint HIN = 1;
layout(constant_id = 3) const uint WIN = 1;
layout(constant_id = 4) const uint HOUT = 1;
layout(constant_id = 5) const uint WOUT = 1;
layout(constant_id = 6) const uint K = 3;
layout(constant_id = 7) const uint STRIDE = 1;
layout(constant_id = 8) const uint IN_OFF = 0;
layout(constant_id = 9) const uint IN_BSTRIDE = 0;
layout(constant_id = 10) const uint OUT_OFF = 0;
layout(constant_id = 11) const uint OUT_BSTRIDE = 0;
layout(constant_id = 12) const uint W_OFF = 0;
layout(constant_id = 13) const uint B_OFF = 0;
layout(constant_id = 14) const uint ACT = 0;
layout(constant_id = 15) const uint CI_CHUNK = 8;
layout(constant_id = 16) const bool IN_F32 = false;
layout(constant_id = 17) const bool OUT_F32 = false;
layout(constant_id = 18) const bool W_F32 = false;

// Invocations per workgroup along x and y: 8 x 8, fewer where the output is
// narrower or lower than one 64 x 8 tile (the H/32 and H/64 levels), so no
// workgroup computes mostly padding.
layout(constant_id = 19) const uint LX = 8;
layout(constant_id = 20) const uint LY = 8;
#define PX 8
#define CO_BLK 8
#define TW (LX * PX)
#define TH LY
// Bounds of the shared arrays; the host picks CI_CHUNK to fit them.
#define MAX_TILE 7000
#define MAX_WTS (CO_BLK * 8 * 9)
#define MAX_ROW 24

layout(local_size_x_id = 19, local_size_y_id = 20, local_size_z = 1) in;

// Both tiles are read as vec4: input rows are padded to a multiple of 4 so
// that each invocation's row segment starts on a vec4, and weights are laid
// out [ci][tap][co] so that 4 output channels' weights are one load.
shared AVEC4 s_in4[MAX_TILE / 4];
shared AVEC4 s_w4[MAX_WTS / 4];

void main() {
    const uint PAD = K / 2u;
    const uint ITW = (TW - 1u) * STRIDE + K;
    const uint ITWP = (ITW + 3u) & ~3u;
    const uint ITH = (TH - 1u) * STRIDE + K;
    const uint ROW4 = ((PX - 1u) * STRIDE + K + 3u) / 4u;
    const uint KK = K * K;
    const uint lx = gl_LocalInvocationID.x;
    const uint ly = gl_LocalInvocationID.y;
    const uint lid = ly * LX + lx;
    const uint co_blocks = (COUT + CO_BLK - 1u) / CO_BLK;
    const uint n = gl_WorkGroupID.z / co_blocks;
    const uint co0 = (gl_WorkGroupID.z % co_blocks) * CO_BLK;
    const uint ox0 = gl_WorkGroupID.x * TW;
    const uint oy0 = gl_WorkGroupID.y * TH;
    const int ix0 = int(ox0 * STRIDE) - int(PAD);
    const int iy0 = int(oy0 * STRIDE) - int(PAD);
    const uint in_base = IN_OFF + n * IN_BSTRIDE;

    // PX = 8 adjacent pixels of one output channel in two vec4s:
    // acc[2co] holds pixels 0-3, acc[2co + 1] pixels 4-7.
    vec4 acc[2 * CO_BLK];
    [[unroll]] for (uint co = 0u; co < 2 * CO_BLK; co++) {
        acc[co] = vec4(0.0);
    }

    for (uint c0 = 0u; c0 < CIN; c0 += CI_CHUNK) {
        barrier();
        // Four consecutive tile elements per step, stored as one aligned vec4.
        const uint ROWV = ITWP / 4u;
        const uint tile_v = CI_CHUNK * ITH * ROWV;
        for (uint i = lid; i < tile_v; i += LX * LY) {
            const uint ci = i / (ITH * ROWV);
            const uint r = i - ci * (ITH * ROWV);
            const uint ty = r / ROWV;
            const uint tx0 = 4u * (r - ty * ROWV);
            const int iy = iy0 + int(ty);
            const uint c = c0 + ci;
            AVEC4 v = AVEC4(0.0);
            if (c < CIN && iy >= 0 && iy < int(HIN)) {
                const uint row = in_base + (c * HIN + uint(iy)) * WIN;
                [[unroll]] for (uint e = 0u; e < 4u; e++) {
                    const int ix = ix0 + int(tx0 + e);
                    if (tx0 + e < ITW && ix >= 0 && ix < int(WIN)) {
                        v[e] = afp(load_act(IN_F32, row + uint(ix)));
                    }
                }
            }
            s_in4[i] = v;
        }
        // One whole vec4 (four output channels) per store: invocations
        // writing components of one shared vec4 at once race where a
        // compiler turns a component store into a read-modify-write of the
        // vec4 (lavapipe did, at 2-row workgroups).
        const uint wn4 = (CO_BLK / 4u) * CI_CHUNK * KK;
        for (uint i = lid; i < wn4; i += LX * LY) {
            const uint q = i % (CO_BLK / 4u);
            const uint r = i / (CO_BLK / 4u);
            const uint kk = r % KK;
            const uint ci = r / KK;
            AVEC4 v = AVEC4(0.0);
            [[unroll]] for (uint e = 0u; e < 4u; e++) {
                const uint co = co0 + 4u * q + e;
                if (co < COUT && c0 + ci < CIN) {
                    v[e] = afp(load_w(W_F32, W_OFF + (co * CIN + c0 + ci) * KK + kk));
                }
            }
            s_w4[i] = v;
        }
        barrier();

        // The register tile (acc, xr) only stays in registers if every loop
        // indexing it is unrolled; the attribute makes drivers do so.
        for (uint ci = 0u; ci < CI_CHUNK; ci++) {
            // One input channel's K*K products of each output are one run
            // (common.glsl): in fp16 arithmetic, summed in fp16.
            RUN_BEGIN(2 * CO_BLK)
            [[unroll]] for (uint ky = 0u; ky < K; ky++) {
                const uint row4 = ((ci * ITH + ly * STRIDE + ky) * ITWP + lx * PX * STRIDE) >> 2u;
                afp xr[MAX_ROW];
                [[unroll]] for (uint j = 0u; j < ROW4; j++) {
                    const AVEC4 v = s_in4[row4 + j];
                    xr[4u * j] = v.x;
                    xr[4u * j + 1u] = v.y;
                    xr[4u * j + 2u] = v.z;
                    xr[4u * j + 3u] = v.w;
                }
                [[unroll]] for (uint kx = 0u; kx < K; kx++) {
                    const AVEC4 xv0 = AVEC4(xr[kx], xr[STRIDE + kx], xr[2u * STRIDE + kx], xr[3u * STRIDE + kx]);
                    const AVEC4 xv1 = AVEC4(xr[4u * STRIDE + kx], xr[5u * STRIDE + kx], xr[6u * STRIDE + kx], xr[7u * STRIDE + kx]);
                    const uint wb = (ci * KK + ky * K + kx) * (CO_BLK / 4u);
                    [[unroll]] for (uint q = 0u; q < CO_BLK / 4u; q++) {
                        const AVEC4 w4 = s_w4[wb + q];
                        RUN_MAC(8u * q, w4.x, xv0);
                        RUN_MAC(8u * q + 1u, w4.x, xv1);
                        RUN_MAC(8u * q + 2u, w4.y, xv0);
                        RUN_MAC(8u * q + 3u, w4.y, xv1);
                        RUN_MAC(8u * q + 4u, w4.z, xv0);
                        RUN_MAC(8u * q + 5u, w4.z, xv1);
                        RUN_MAC(8u * q + 6u, w4.w, xv0);
                        RUN_MAC(8u * q + 7u, w4.w, xv1);
                    }
                }
            }
            RUN_END(2 * CO_BLK)
        }
    }

    const uint oy = oy0 + ly;
    if (oy >= HOUT) {
        return;
    }
    const uint out_base = OUT_OFF + n * OUT_BSTRIDE;
    [[unroll]] for (uint co = 0u; co < CO_BLK; co++) {
        const uint c = co0 + co;
        if (c >= COUT) {
            break;
        }
        const float b = load_w(W_F32, B_OFF + c);
        [[unroll]] for (uint p = 0u; p < PX; p++) {
            const uint ox = ox0 + lx * PX + p;
            if (ox < WOUT) {
                store_act(OUT_F32, out_base + (c * HOUT + oy) * WOUT + ox, activate(acc[2u * co + p / 4u][p % 4u] + b, ACT));
            }
        }
    }
}
