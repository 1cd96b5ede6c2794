#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// The raw u8 frame (RGB8, BGR8, RGBA8, BGRA8 or GRAY8, any size and row
// stride, described by the per-frame header) becomes the 3 x H x W image in
// [0, 1]: area averaging when shrinking (OpenCV INTER_AREA), bilinear with
// half-pixel centres when enlarging, exactly the taps of prep::resample_taps,
// summed in the same order (horizontal within a row, then rows). Batch item 1
// is the mirrored image for post-processing. The frame's bytes are read as
// little-endian 32-bit words, so no 8-bit storage feature is needed.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint HDR = 0;
layout(constant_id = 3) const uint FRAME = 0;
layout(constant_id = 4) const uint OUT_OFF = 0;
layout(constant_id = 5) const uint OUT_BSTRIDE = 0;
layout(constant_id = 6) const bool OUT_F32 = false;

layout(local_size_x = 64, local_size_y = 1, local_size_z = 1) in;

uint frame_byte(uint b) {
    return (iow[FRAME + b / 4u] >> (8u * (b % 4u))) & 0xffu;
}

// First input index and count of output o's taps along an axis of n_in inputs.
void span(uint o, uint n_in, uint n_out, out uint start, out uint count, out float lo, out float scale) {
    scale = float(n_in) / float(n_out);
    if (n_in >= n_out) {
        lo = float(o) * scale;
        const float hi = lo + scale;
        start = uint(floor(lo));
        const uint end = min(uint(ceil(hi)), n_in);
        count = end - start;
    } else {
        lo = max((float(o) + 0.5) * scale - 0.5, 0.0);
        start = min(uint(floor(lo)), n_in - 1u);
        const float f = lo - float(start);
        count = (start + 1u < n_in && f > 0.0) ? 2u : 1u;
    }
}

// Weight of the j-th tap of a span.
float weight(uint start, uint j, uint count, float lo, float scale, bool shrink) {
    const uint i = start + j;
    if (shrink) {
        const float hi = lo + scale;
        return max(min(hi, float(i) + 1.0) - max(lo, float(i)), 0.0) / scale;
    }
    if (count == 1u) {
        return 1.0;
    }
    const float f = lo - float(start);
    return j == 0u ? 1.0 - f : f;
}

void main() {
    const uint pix = gl_GlobalInvocationID.x;
    if (pix >= H * W) {
        return;
    }
    const uint n = gl_WorkGroupID.y;
    const uint fw = iow[HDR + HDR_FRAME_W];
    const uint fh = iow[HDR + HDR_FRAME_H];
    const uint stride = iow[HDR + HDR_STRIDE];
    const uint format = iow[HDR + HDR_FORMAT];
    uint bpp = 3u;
    uvec3 off = uvec3(0u, 1u, 2u);
    if (format == 2u) {
        off = uvec3(2u, 1u, 0u);
    } else if (format == 3u) {
        bpp = 4u;
    } else if (format == 4u) {
        bpp = 4u;
        off = uvec3(2u, 1u, 0u);
    } else if (format == 5u) {
        bpp = 1u;
        off = uvec3(0u);
    }

    const uint y = pix / W;
    const uint x_out = pix % W;
    const uint x = n == 1u ? W - 1u - x_out : x_out;
    uint ys, yc, xs, xc;
    float ylo, yscale, xlo, xscale;
    span(y, fh, H, ys, yc, ylo, yscale);
    span(x, fw, W, xs, xc, xlo, xscale);
    const bool yshrink = fh >= H;
    const bool xshrink = fw >= W;

    vec3 acc = vec3(0.0);
    for (uint j = 0u; j < yc; j++) {
        const float wy = weight(ys, j, yc, ylo, yscale, yshrink);
        const uint row = (ys + j) * stride;
        vec3 r = vec3(0.0);
        for (uint i = 0u; i < xc; i++) {
            const float wx = weight(xs, i, xc, xlo, xscale, xshrink);
            const uint b = row + (xs + i) * bpp;
            r += wx * vec3(float(frame_byte(b + off.x)), float(frame_byte(b + off.y)), float(frame_byte(b + off.z)));
        }
        acc += wy * r;
    }
    acc /= 255.0;
    const uint ob = OUT_OFF + n * OUT_BSTRIDE + pix;
    store_act(OUT_F32, ob, acc.x);
    store_act(OUT_F32, ob + H * W, acc.y);
    store_act(OUT_F32, ob + 2u * H * W, acc.z);
}
