#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// An activation on its own: Monodepth's disp = DISPARITY_SCALE * sigmoid of
// the head's logits. With OUT_ACCF the result goes to the fp32 disparity
// buffer instead (the full-resolution disparity D, channel IN_OFF's plane).
// One invocation per element of a plane; y is the channel, z the batch item.

layout(constant_id = 0) const uint PLANE = 1;
layout(constant_id = 1) const uint IN_OFF = 0;
layout(constant_id = 2) const uint IN_BSTRIDE = 0;
layout(constant_id = 3) const uint OUT_OFF = 0;
layout(constant_id = 4) const uint OUT_BSTRIDE = 0;
layout(constant_id = 5) const uint ACT = 0;
layout(constant_id = 6) const bool IN_F32 = false;
layout(constant_id = 7) const bool OUT_F32 = false;
layout(constant_id = 8) const bool OUT_ACCF = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= PLANE) {
        return;
    }
    const uint i = gl_WorkGroupID.y * PLANE + pix;
    const uint n = gl_WorkGroupID.z;
    const float v = activate(load_act(IN_F32, IN_OFF + n * IN_BSTRIDE + i), ACT);
    if (OUT_ACCF) {
        accf[OUT_OFF + n * OUT_BSTRIDE + i] = v;
    } else {
        store_act(OUT_F32, OUT_OFF + n * OUT_BSTRIDE + i, v);
    }
}
