#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// The uploaded sparse disparity (fp32, H/2 x W/2) becomes the autoencoder's
// first input and mask m0 = [SD > 0] for each batch item; the second item
// (post-processing) is the mirrored grid, so the host uploads SD only once.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint SD_OFF = 0;
layout(constant_id = 3) const uint X_OFF = 0;
layout(constant_id = 4) const uint M_OFF = 0;
layout(constant_id = 5) const uint BSTRIDE = 0;
layout(constant_id = 6) const bool OUT_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= H * W) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const uint y = pix / W;
    uint x = pix % W;
    if (n == 1u) {
        x = W - 1u - x;
    }
    const float v = io[SD_OFF + y * W + x];
    store_act(OUT_F32, X_OFF + n * BSTRIDE + pix, v);
    store_act(OUT_F32, M_OFF + n * BSTRIDE + pix, v > 0.0 ? 1.0 : 0.0);
}
