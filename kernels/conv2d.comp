#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Dense KxK convolution (K = 1 or 3, stride 1 or 2, zero padding K/2) with
// bias and activation. Register-blocked: each invocation computes PX
// horizontally adjacent output pixels x CO_BLK output channels, the workgroup
// a TW x TH tile for CO_BLK channels. Input channels are walked in chunks
// whose input tile and weights are staged in shared memory, so each input
// value is fetched from global memory once per workgroup, not K*K*COUT times.
// The output may be a channel slice of a larger tensor (OUT_OFF, OUT_BSTRIDE),
// which is how the decoder's concatenations are formed without a copy.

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

#define LX 8
#define LY 8
#define PX 4
#define CO_BLK 8
#define TW (LX * PX)
#define TH LY
// Bounds of the shared arrays; the host picks CI_CHUNK to fit them.
#define MAX_TILE 4608
#define MAX_WTS (CO_BLK * 8 * 9)
#define MAX_ROW 9

layout(local_size_x = LX, local_size_y = LY, local_size_z = 1) in;

shared afp s_in[MAX_TILE];
shared afp s_w[MAX_WTS];

void main() {
    const uint PAD = K / 2u;
    const uint ITW = (TW - 1u) * STRIDE + K;
    const uint ITH = (TH - 1u) * STRIDE + K;
    const uint ROW = (PX - 1u) * STRIDE + K;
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

    float acc[CO_BLK][PX];
    for (uint co = 0u; co < CO_BLK; co++) {
        for (uint p = 0u; p < PX; p++) {
            acc[co][p] = 0.0;
        }
    }

    for (uint c0 = 0u; c0 < CIN; c0 += CI_CHUNK) {
        barrier();
        const uint tile_n = CI_CHUNK * ITH * ITW;
        for (uint i = lid; i < tile_n; i += LX * LY) {
            const uint ci = i / (ITH * ITW);
            const uint r = i - ci * (ITH * ITW);
            const uint ty = r / ITW;
            const uint tx = r - ty * ITW;
            const int iy = iy0 + int(ty);
            const int ix = ix0 + int(tx);
            const uint c = c0 + ci;
            afp v = afp(0.0);
            if (c < CIN && iy >= 0 && iy < int(HIN) && ix >= 0 && ix < int(WIN)) {
                v = afp(load_act(IN_F32, in_base + (c * HIN + uint(iy)) * WIN + uint(ix)));
            }
            s_in[i] = v;
        }
        const uint KK = K * K;
        const uint wn = CO_BLK * CI_CHUNK * KK;
        for (uint i = lid; i < wn; i += LX * LY) {
            const uint co = i / (CI_CHUNK * KK);
            const uint r = i - co * (CI_CHUNK * KK);
            const uint ci = r / KK;
            const uint kk = r - ci * KK;
            afp v = afp(0.0);
            if (co0 + co < COUT && c0 + ci < CIN) {
                v = afp(load_w(W_F32, W_OFF + ((co0 + co) * CIN + c0 + ci) * KK + kk));
            }
            s_w[i] = v;
        }
        barrier();

        for (uint ci = 0u; ci < CI_CHUNK; ci++) {
            for (uint ky = 0u; ky < K; ky++) {
                const uint row = (ci * ITH + ly * STRIDE + ky) * ITW + lx * PX * STRIDE;
                afp xr[MAX_ROW];
                for (uint j = 0u; j < ROW; j++) {
                    xr[j] = s_in[row + j];
                }
                for (uint kx = 0u; kx < K; kx++) {
                    for (uint co = 0u; co < CO_BLK; co++) {
                        const afp w = s_w[(co * CI_CHUNK + ci) * KK + ky * K + kx];
                        for (uint p = 0u; p < PX; p++) {
                            MAC(acc[co][p], w, xr[p * STRIDE + kx]);
                        }
                    }
                }
            }
        }
    }

    const uint oy = oy0 + ly;
    if (oy >= HOUT) {
        return;
    }
    const uint out_base = OUT_OFF + n * OUT_BSTRIDE;
    for (uint co = 0u; co < CO_BLK; co++) {
        const uint c = co0 + co;
        if (c >= COUT) {
            break;
        }
        const float b = load_w(W_F32, B_OFF + c);
        for (uint p = 0u; p < PX; p++) {
            const uint ox = ox0 + lx * PX + p;
            if (ox < WOUT) {
                store_act(OUT_F32, out_base + (c * HOUT + oy) * WOUT + ox, activate(acc[co][p] + b, ACT));
            }
        }
    }
}
