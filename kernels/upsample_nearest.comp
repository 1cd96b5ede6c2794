#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Nearest x2 upsampling: each input pixel repeated 2x2. One invocation per
// output element; y is the channel, z the batch item. The output may be a
// channel slice of a concatenation (OUT_OFF), as Monodepth's up(disp) is.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint IN_OFF = 0;
layout(constant_id = 3) const uint IN_BSTRIDE = 0;
layout(constant_id = 4) const uint OUT_OFF = 0;
layout(constant_id = 5) const uint OUT_BSTRIDE = 0;
layout(constant_id = 6) const bool IN_F32 = false;
layout(constant_id = 7) const bool OUT_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint WO = 2u * W;
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= 4u * H * W) {
        return;
    }
    const uint c = gl_WorkGroupID.y;
    const uint n = gl_WorkGroupID.z;
    const uint oy = pix / WO;
    const uint ox = pix % WO;
    const float v = load_act(IN_F32, IN_OFF + n * IN_BSTRIDE + (c * H + oy / 2u) * W + ox / 2u);
    store_act(OUT_F32, OUT_OFF + n * OUT_BSTRIDE + c * 4u * H * W + pix, v);
}
