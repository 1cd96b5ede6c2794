#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Bilinear x2 upsampling of one channel, half-pixel centres and edge clamp
// (PyTorch align_corners=False), written straight into its consumer: DD into
// the fourth channel of the encoder input (MODE 0), or PyD-Net's disparity
// DISPARITY_SCALE * sigmoid(e_1[0]) into the fp32 disparity buffer (MODE 1), with the
// sigmoid applied to the four taps before interpolation as the spec orders.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint IN_OFF = 0;
layout(constant_id = 3) const uint IN_BSTRIDE = 0;
layout(constant_id = 4) const uint OUT_OFF = 0;
layout(constant_id = 5) const uint OUT_BSTRIDE = 0;
layout(constant_id = 6) const uint MODE = 0;
layout(constant_id = 7) const bool IN_F32 = false;
layout(constant_id = 8) const bool OUT_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

float tap(uint i) {
    const float v = load_act(IN_F32, i);
    return MODE == 1u ? DISPARITY_SCALE * (1.0 / (1.0 + exp(-v))) : v;
}

void main() {
    const uint WO = 2u * W;
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= 4u * H * W) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const uint oy = pix / WO;
    const uint ox = pix % WO;
    const float sy = max((float(oy) + 0.5) * 0.5 - 0.5, 0.0);
    const float sx = max((float(ox) + 0.5) * 0.5 - 0.5, 0.0);
    const uint y0 = uint(sy);
    const uint x0 = uint(sx);
    const uint y1 = min(y0 + 1u, H - 1u);
    const uint x1 = min(x0 + 1u, W - 1u);
    const float fy = sy - float(y0);
    const float fx = sx - float(x0);
    const uint b = IN_OFF + n * IN_BSTRIDE;
    const float a00 = tap(b + y0 * W + x0);
    const float a01 = tap(b + y0 * W + x1);
    const float a10 = tap(b + y1 * W + x0);
    const float a11 = tap(b + y1 * W + x1);
    const float top = a00 + (a01 - a00) * fx;
    const float bottom = a10 + (a11 - a10) * fx;
    const float v = top + (bottom - top) * fy;
    if (MODE == 1u) {
        accf[OUT_OFF + n * OUT_BSTRIDE + pix] = v;
    } else {
        store_act(OUT_F32, OUT_OFF + n * OUT_BSTRIDE + pix, v);
    }
}
