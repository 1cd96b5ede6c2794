#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// One sparsity-invariant convolution (Uhrig et al. 2017), fully fused:
// window count of the mask, masked dot product, normalisation by
// max(count, 1), bias, activation and the next mask min(count, 1), in one
// pass. Masks hold only 0 or 1, so taps outside the mask are skipped, which
// makes the first layers on a few hundred VO points nearly free. Count and
// normalisation are fp32 whatever the storage precision.
//
// Each invocation takes PX adjacent pixels of one row (the host keeps W a
// multiple of PX), the register tile of a direct convolution: per kernel row
// and input channel it reads the PX + K - 1 input values and mask bits its
// pixels' taps cover once, into registers, and every vec4 of weights read
// from shared memory feeds all PX pixels. At PX = 4 and K = 5 that is 8
// input reads per input channel and kernel row instead of 20. Taps outside
// the mask are selected to 0 rather than branched around, so the pixels of
// an invocation (and the lanes of a warp) run the same instructions; a
// kernel row whose whole segment is outside the mask is skipped, which keeps
// the first layer on a few hundred VO points nearly free.

layout(constant_id = 0) const uint CIN = 1;
layout(constant_id = 1) const uint COUT = 16;
layout(constant_id = 2) const uint H = 1;
layout(constant_id = 3) const uint W = 1;
layout(constant_id = 4) const uint K = 3;
layout(constant_id = 5) const uint X_OFF = 0;
layout(constant_id = 6) const uint X_BSTRIDE = 0;
layout(constant_id = 7) const uint M_OFF = 0;
layout(constant_id = 8) const uint M_BSTRIDE = 0;
layout(constant_id = 9) const uint Y_OFF = 0;
layout(constant_id = 10) const uint Y_BSTRIDE = 0;
// 0xffffffff: the last layer, whose mask nobody reads.
layout(constant_id = 11) const uint MN_OFF = 0;
layout(constant_id = 12) const uint W_OFF = 0;
layout(constant_id = 13) const uint B_OFF = 0;
layout(constant_id = 14) const uint ACT = 0;
// x, masks, y and the weights are all fp32 (see common.glsl).
layout(constant_id = 15) const bool WIDE = false;
// Adjacent pixels per invocation, 1 to MAX_PX; W is a multiple of it.
layout(constant_id = 16) const uint PX = 1;

#define MAX_COUT4 4
#define MAX_PX 4
#define MAX_K 9
#define MAX_SEG (MAX_PX + MAX_K - 1)
#define MAX_WTS 6400

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

// Weights as [tap][ci][co], 4 output channels per vec4 (zero-padded), so
// that one load feeds 4 accumulators.
shared AVEC4 s_w4[MAX_WTS / 4];

void main() {
    const uint KK = K * K;
    const uint COUT4 = (COUT + 3u) / 4u;
    // One whole vec4 (four output channels) per store: invocations writing
    // components of one shared vec4 at once race where a compiler turns a
    // component store into a read-modify-write of the vec4.
    const uint wn4 = COUT4 * CIN * KK;
    for (uint i = gl_LocalInvocationID.x; i < wn4; i += 64u) {
        const uint c4 = i % COUT4;
        const uint r = i / COUT4;
        const uint ci = r % CIN;
        const uint tap = r / CIN;
        AVEC4 v = AVEC4(0.0);
        [[unroll]] for (uint e = 0u; e < 4u; e++) {
            const uint co = 4u * c4 + e;
            if (co < COUT) {
                v[e] = afp(load_w(WIDE, W_OFF + (co * CIN + ci) * KK + tap));
            }
        }
        s_w4[i] = v;
    }
    barrier();

    const uint HW = H * W;
    const uint first = (gl_WorkGroupID.x * 64u + gl_LocalInvocationID.x) * PX;
    if (first >= HW) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const int R = int(K / 2u);
    const uint xb = X_OFF + n * X_BSTRIDE;
    const uint mb = M_OFF + n * M_BSTRIDE;
    const int oy = int(first / W);
    const int ox0 = int(first % W);
    const uint SEG = PX + K - 1u;

    vec4 acc[MAX_PX][MAX_COUT4];
    float cnt[MAX_PX];
    [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
        cnt[j] = 0.0;
        [[unroll]] for (uint q = 0u; q < MAX_COUT4; q++) {
            acc[j][q] = vec4(0.0);
        }
    }
    for (int ky = 0; ky < int(K); ky++) {
        const int iy = oy + ky - R;
        if (iy < 0 || iy >= int(H)) {
            continue;
        }
        // The row segment the pixels' taps cover: which of it is in the
        // plane and the mask, and its offsets.
        bool on[MAX_SEG];
        uint at[MAX_SEG];
        bool any_on = false;
        [[unroll]] for (uint t = 0u; t < MAX_SEG; t++) {
            const int ix = ox0 - R + int(t);
            const bool inside = t < SEG && ix >= 0 && ix < int(W);
            at[t] = inside ? uint(iy) * W + uint(ix) : 0u;
            on[t] = inside && load_act(WIDE, mb + at[t]) != 0.0;
            any_on = any_on || on[t];
        }
        if (!any_on) {
            continue;
        }
        [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
            [[unroll]] for (uint kx = 0u; kx < MAX_K; kx++) {
                if (j < PX && kx < K && on[j + kx]) {
                    cnt[j] += 1.0;
                }
            }
        }
        for (uint ci = 0u; ci < CIN; ci++) {
            afp xr[MAX_SEG];
            [[unroll]] for (uint t = 0u; t < MAX_SEG; t++) {
                xr[t] = on[t] ? afp(load_act(WIDE, xb + ci * HW + at[t])) : afp(0.0);
            }
            [[unroll]] for (uint kx = 0u; kx < MAX_K; kx++) {
                if (kx >= K) {
                    break;
                }
                const uint wb = ((uint(ky) * K + kx) * CIN + ci) * COUT4;
                AVEC4 w[MAX_COUT4];
                [[unroll]] for (uint c4 = 0u; c4 < MAX_COUT4; c4++) {
                    w[c4] = c4 < COUT4 ? s_w4[wb + c4] : AVEC4(0.0);
                }
                [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
                    if (j < PX) {
                        [[unroll]] for (uint c4 = 0u; c4 < MAX_COUT4; c4++) {
                            if (c4 < COUT4) {
                                MAC4(acc[j][c4], xr[j + kx], w[c4]);
                            }
                        }
                    }
                }
            }
        }
    }
    const uint yb = Y_OFF + n * Y_BSTRIDE;
    [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
        const uint pix = first + j;
        if (j >= PX || pix >= HW) {
            continue;
        }
        const float norm = max(cnt[j], 1.0);
        for (uint co = 0u; co < COUT; co++) {
            const float v = acc[j][co / 4u][co % 4u] / norm + load_w(WIDE, B_OFF + co);
            store_act(WIDE, yb + co * HW + pix, activate(v, ACT));
        }
        if (MN_OFF != 0xffffffffu) {
            store_act(WIDE, MN_OFF + n * M_BSTRIDE + pix, min(cnt[j], 1.0));
        }
    }
}
