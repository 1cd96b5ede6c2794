#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// The skip module's tail fused per pixel, so its 64-channel full-resolution
// tensor never exists: h = relu(expand(mixed) + shortcut(DD)),
// DD' = out(h), and the final disparity d = D + DD'.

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

#define CM 16
#define CH 64

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

shared afp s_we[CH * CM];
shared float s_aux[CH * 4];

void main() {
    for (uint i = gl_LocalInvocationID.x; i < CH * CM; i += 64u) {
        s_we[i] = afp(load_w(W_F32, WE + i));
    }
    for (uint i = gl_LocalInvocationID.x; i < CH; i += 64u) {
        s_aux[i] = load_w(W_F32, BE + i);
        s_aux[CH + i] = load_w(W_F32, WS + i);
        s_aux[2u * CH + i] = load_w(W_F32, BS + i);
        s_aux[3u * CH + i] = load_w(W_F32, WO + i);
    }
    barrier();
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= H * W) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const uint HW = H * W;
    afp m[CM];
    for (uint k = 0u; k < CM; k++) {
        m[k] = afp(load_act(MIX_F32, MIX_OFF + n * MIX_BSTRIDE + k * HW + pix));
    }
    const float dd = load_act(DD_F32, DD_OFF + n * DD_BSTRIDE + pix);
    float out_v = load_w(W_F32, BO);
    for (uint c = 0u; c < CH; c++) {
        float t = s_aux[c];
        for (uint k = 0u; k < CM; k++) {
            MAC(t, s_we[c * CM + k], m[k]);
        }
        out_v += s_aux[3u * CH + c] * max(t + s_aux[CH + c] * dd + s_aux[2u * CH + c], 0.0);
    }
    accf[OUT_OFF + n * HW + pix] = accf[D_OFF + n * HW + pix] + out_v;
}
