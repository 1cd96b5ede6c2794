#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// The reply's map when it is not the network's own (docs/ipc.md, "ROS-style
// output"): REP 118's NaN / +Inf, and nearest resampling onto the camera's
// grid, by the rule of src/post.rs (`nearest_source`, `finish_map`) in the
// same integer arithmetic, so the two agree bit for bit on every pixel
// whose value is not a fresh division.
//
// The camera's size changes with the frame, and the frame is recorded once:
// the size, the mode and where the map goes arrive as header words, and the
// host sets this dispatch's workgroup count through an indirect buffer (0
// workgroups when the reply is the network's own map). One invocation per
// camera pixel: x along the row, y the row.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint HDR = 0;
layout(constant_id = 3) const uint DISP = 0;
layout(constant_id = 4) const uint DEPTH = 0;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

// Modes, as src/gpu/plan/io.rs's `CameraMapMode`.
const uint MODE_DISPARITY = 0u;
const uint MODE_DEPTH = 1u;
const uint MODE_DISPARITY_REP118 = 2u;
const uint MODE_DEPTH_REP118 = 3u;

// floor((o + 0.5) · n_in / n_out). The host keeps (2·n_out + 1)·n_in below
// 2^32 (camera sides up to 16,384 against network sides up to 4,096).
uint nearest_source(uint o, uint n_out, uint n_in) {
    return min(((2u * o + 1u) * n_in) / (2u * n_out), n_in - 1u);
}

void main() {
    const uint cw = iow[HDR + HDR_CAM_W];
    const uint ch = iow[HDR + HDR_CAM_H];
    const uint x = gl_GlobalInvocationID.x;
    const uint y = gl_GlobalInvocationID.y;
    if (x >= cw || y >= ch) {
        return;
    }
    const uint src = nearest_source(y, ch, H) * W + nearest_source(x, cw, W);
    const uint mode = iow[HDR + HDR_CAM_MODE];
    float v;
    if (mode == MODE_DEPTH) {
        v = io[DEPTH + src];
    } else {
        const float d = io[DISP + src];
        // An estimate is a positive finite disparity (`has_estimate`), told
        // from its bits: a driver may assume no NaN or Inf in float
        // comparisons (Vulkan does not promise SignedZeroInfNanPreserve), and
        // may flush a positive denormal to 0 before `d > 0.0`.
        const int bits = floatBitsToInt(d);
        const bool estimate = bits > 0 && bits < 0x7f800000;
        const float nan = uintBitsToFloat(0x7fc00000u);
        if (mode == MODE_DISPARITY) {
            v = d;
        } else if (mode == MODE_DISPARITY_REP118) {
            v = estimate ? d : nan;
        } else {
            // `depth_or_invalid`: the same division as kernels/postprocess.comp.
            const float z = io[HDR + HDR_DEPTH_SCALE] / d;
            const float far = uintBitsToFloat(0x7f800000u);
            v = !estimate ? nan : (z > io[HDR + HDR_MAX_DEPTH] ? far : z);
        }
    }
    io[iow[HDR + HDR_CAM_OFF] + y * cw + x] = v;
}
