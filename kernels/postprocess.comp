#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Last step of the frame: optional flip post-processing (Godard et al. 2017)
// blending the direct pass with the mirrored one, then depth = scale / d
// capped at the maximum depth, both written to host-visible memory. With
// TO_ACCF the blended disparity goes to accf at DISP_OUT instead, and no
// depth: edge refinement (guided_median.comp) reads it there and writes both.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint D_OFF = 0;
layout(constant_id = 3) const uint PP = 0;
layout(constant_id = 4) const uint HDR = 0;
layout(constant_id = 5) const uint DISP_OUT = 0;
layout(constant_id = 6) const uint DEPTH_OUT = 0;
layout(constant_id = 7) const bool TO_ACCF = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

float left_ramp(uint j) {
    const float l = W > 1u ? float(j) / float(W - 1u) : 0.0;
    return 1.0 - clamp(20.0 * (l - 0.05), 0.0, 1.0);
}

void main() {
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= H * W) {
        return;
    }
    const uint y = pix / W;
    const uint x = pix % W;
    float d = accf[D_OFF + pix];
    if (PP == 1u) {
        const float a = d;
        const float b = accf[D_OFF + H * W + y * W + (W - 1u - x)];
        const float l = left_ramp(x);
        const float r = left_ramp(W - 1u - x);
        d = r * a + l * b + (1.0 - l - r) * 0.5 * (a + b);
    }
    if (TO_ACCF) {
        accf[DISP_OUT + pix] = d;
        return;
    }
    const float scale = io[HDR + HDR_DEPTH_SCALE];
    const float max_depth = io[HDR + HDR_MAX_DEPTH];
    io[DISP_OUT + pix] = d;
    io[DEPTH_OUT + pix] = d > 0.0 ? min(scale / d, max_depth) : max_depth;
}
