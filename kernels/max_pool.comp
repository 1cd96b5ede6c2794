#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// KxK max pooling with stride STRIDE over the input zero-padded by PAD:
// the padding takes part in the maximum (Monodepth pads with zeros, not
// -inf). One invocation per output element; y is the channel, z the batch
// item, so no dispatch dimension grows with the whole tensor.

layout(constant_id = 0) const uint HIN = 1;
layout(constant_id = 1) const uint WIN = 1;
layout(constant_id = 2) const uint HOUT = 1;
layout(constant_id = 3) const uint WOUT = 1;
layout(constant_id = 4) const uint K = 3;
layout(constant_id = 5) const uint STRIDE = 2;
layout(constant_id = 6) const uint PAD = 1;
layout(constant_id = 7) const uint IN_OFF = 0;
layout(constant_id = 8) const uint IN_BSTRIDE = 0;
layout(constant_id = 9) const uint OUT_OFF = 0;
layout(constant_id = 10) const uint OUT_BSTRIDE = 0;
layout(constant_id = 11) const bool IN_F32 = false;
layout(constant_id = 12) const bool OUT_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= HOUT * WOUT) {
        return;
    }
    const uint c = gl_WorkGroupID.y;
    const uint n = gl_WorkGroupID.z;
    const uint oy = pix / WOUT;
    const uint ox = pix % WOUT;
    const uint base = IN_OFF + n * IN_BSTRIDE + c * HIN * WIN;
    float m = -3.0e38;
    for (uint ky = 0u; ky < K; ky++) {
        const int iy = int(oy * STRIDE + ky) - int(PAD);
        for (uint kx = 0u; kx < K; kx++) {
            const int ix = int(ox * STRIDE + kx) - int(PAD);
            const bool inside = iy >= 0 && iy < int(HIN) && ix >= 0 && ix < int(WIN);
            m = max(m, inside ? load_act(IN_F32, base + uint(iy) * WIN + uint(ix)) : 0.0);
        }
    }
    store_act(OUT_F32, OUT_OFF + n * OUT_BSTRIDE + c * HOUT * WOUT + pix, m);
}
