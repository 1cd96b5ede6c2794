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
// Each invocation takes PX pixels, 64 apart (each load of a workgroup stays
// one contiguous row): every vec4 of weights read from shared memory feeds
// the PX pixels whose mask holds the tap, instead of one. Past the first
// layer the masks are dilated nearly dense, so at one pixel 16 products came
// with 4 shared-memory reads; at four, with 1.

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
// Pixels per invocation, 1 to MAX_PX.
layout(constant_id = 16) const uint PX = 1;

#define MAX_COUT4 4
#define MAX_PX 4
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
    const uint first = gl_WorkGroupID.x * 64u * PX + gl_LocalInvocationID.x;
    if (first >= HW) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const int R = int(K / 2u);
    const uint xb = X_OFF + n * X_BSTRIDE;
    const uint mb = M_OFF + n * M_BSTRIDE;

    // Pixels past the plane repeat the last one and are not written.
    uint pix[MAX_PX];
    int py[MAX_PX];
    int px[MAX_PX];
    vec4 acc[MAX_PX][MAX_COUT4];
    float cnt[MAX_PX];
    [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
        pix[j] = min(first + 64u * j, HW - 1u);
        py[j] = int(pix[j] / W);
        px[j] = int(pix[j] % W);
        cnt[j] = 0.0;
        [[unroll]] for (uint q = 0u; q < MAX_COUT4; q++) {
            acc[j][q] = vec4(0.0);
        }
    }
    for (int ky = 0; ky < int(K); ky++) {
        for (int kx = 0; kx < int(K); kx++) {
            // Which of the pixels have this tap inside the plane and the mask.
            uint q[MAX_PX];
            bool on[MAX_PX];
            bool any_on = false;
            [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
                const int iy = py[j] + ky - R;
                const int ix = px[j] + kx - R;
                on[j] = j < PX && iy >= 0 && iy < int(H) && ix >= 0 && ix < int(W);
                q[j] = on[j] ? uint(iy) * W + uint(ix) : 0u;
                on[j] = on[j] && load_act(WIDE, mb + q[j]) != 0.0;
                cnt[j] += on[j] ? 1.0 : 0.0;
                any_on = any_on || on[j];
            }
            if (!any_on) {
                continue;
            }
            const uint tap = uint(ky) * K + uint(kx);
            for (uint ci = 0u; ci < CIN; ci++) {
                const uint wb = (tap * CIN + ci) * COUT4;
                AVEC4 w[MAX_COUT4];
                [[unroll]] for (uint c4 = 0u; c4 < MAX_COUT4; c4++) {
                    w[c4] = c4 < COUT4 ? s_w4[wb + c4] : AVEC4(0.0);
                }
                [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
                    if (on[j]) {
                        const afp v = afp(load_act(WIDE, xb + ci * HW + q[j]));
                        [[unroll]] for (uint c4 = 0u; c4 < MAX_COUT4; c4++) {
                            if (c4 < COUT4) {
                                MAC4(acc[j][c4], v, w[c4]);
                            }
                        }
                    }
                }
            }
        }
    }
    const uint yb = Y_OFF + n * Y_BSTRIDE;
    [[unroll]] for (uint j = 0u; j < MAX_PX; j++) {
        if (j >= PX || first + 64u * j >= HW) {
            continue;
        }
        const float norm = max(cnt[j], 1.0);
        for (uint co = 0u; co < COUT; co++) {
            const float v = acc[j][co / 4u][co % 4u] / norm + load_w(WIDE, B_OFF + co);
            store_act(WIDE, yb + co * HW + pix[j], activate(v, ACT));
        }
        if (MN_OFF != 0xffffffffu) {
            store_act(WIDE, MN_OFF + n * M_BSTRIDE + pix[j], min(cnt[j], 1.0));
        }
    }
}
