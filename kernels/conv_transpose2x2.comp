#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// 2x2 stride-2 transposed convolution 8 -> 8 (PyTorch ConvTranspose2d,
// weight [in, out, 2, 2]) with leaky ReLU. Each invocation reads one input
// pixel's 8 channels and writes its 2x2 block of all 8 output channels into
// the last 8 channels of the next decoder level's input (the concatenation).

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint IN_OFF = 0;
layout(constant_id = 3) const uint IN_BSTRIDE = 0;
layout(constant_id = 4) const uint OUT_OFF = 0;
layout(constant_id = 5) const uint OUT_BSTRIDE = 0;
layout(constant_id = 6) const uint W_OFF = 0;
layout(constant_id = 7) const uint B_OFF = 0;

#define C 8

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

shared afp s_w[C * C * 4];

void main() {
    for (uint i = gl_LocalInvocationID.x; i < C * C * 4u; i += 64u) {
        s_w[i] = afp(wts[W_OFF + i]);
    }
    barrier();
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= H * W) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const uint y = pix / W;
    const uint x = pix % W;
    afp v[C];
    for (uint ci = 0u; ci < C; ci++) {
        v[ci] = afp(act[IN_OFF + n * IN_BSTRIDE + ci * H * W + pix]);
    }
    const uint WO = 2u * W;
    const uint HO = 2u * H;
    const uint ob = OUT_OFF + n * OUT_BSTRIDE;
    for (uint co = 0u; co < C; co++) {
        const float b = float(wts[B_OFF + co]);
        for (uint t = 0u; t < 4u; t++) {
            float acc = 0.0;
            for (uint ci = 0u; ci < C; ci++) {
                MAC(acc, s_w[(ci * C + co) * 4u + t], v[ci]);
            }
            const uint oy = 2u * y + t / 2u;
            const uint ox = 2u * x + t % 2u;
            act[ob + (co * HO + oy) * WO + ox] = sfp(activate(acc + b, ACT_LEAKY));
        }
    }
}
