#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Elementwise ACT(a + b) of two tensors of one shape (Monodepth's residual
// sum, then ELU). One invocation per element of a plane; y is the channel,
// z the batch item.

layout(constant_id = 0) const uint PLANE = 1;
layout(constant_id = 1) const uint A_OFF = 0;
layout(constant_id = 2) const uint A_BSTRIDE = 0;
layout(constant_id = 3) const uint B_OFF = 0;
layout(constant_id = 4) const uint B_BSTRIDE = 0;
layout(constant_id = 5) const uint OUT_OFF = 0;
layout(constant_id = 6) const uint OUT_BSTRIDE = 0;
layout(constant_id = 7) const uint ACT = 0;
layout(constant_id = 8) const bool A_F32 = false;
layout(constant_id = 9) const bool B_F32 = false;
layout(constant_id = 10) const bool OUT_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= PLANE) {
        return;
    }
    const uint i = gl_WorkGroupID.y * PLANE + pix;
    const uint n = gl_WorkGroupID.z;
    const float v = load_act(A_F32, A_OFF + n * A_BSTRIDE + i) + load_act(B_F32, B_OFF + n * B_BSTRIDE + i);
    store_act(OUT_F32, OUT_OFF + n * OUT_BSTRIDE + i, activate(v, ACT));
}
