#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Edge refinement (src/post/guided.rs): the weighted median of each pixel's
// lattice of samples, STEP px apart and REACH lattice steps either way,
// each weighted by exp(-|c_p - c_q|^2 / (2 sigma^2)) with c the network's
// input image; then depth from the refined disparity, as postprocess.comp
// computes it. postprocess.comp left the unrefined disparity in accf at D_IN.
//
// The lattice is anchored at each pixel, so pixels whose coordinates agree
// modulo STEP share one. A workgroup takes 8 x 8 pixels of one such class
// (STEP px apart), and their samples are the points of that lattice within
// REACH of the block: a (8 + 2 REACH)^2 tile of disparity and colour in
// shared memory, each texel read by up to (2 REACH + 1)^2 invocations.
// With the default filter (REACH 5) the tile is 18 x 18 vec4s, 5 KB.
//
// The median is found by bisection on the value: the invariant is that the
// samples at or below `lo` weigh less than half the total and those at or
// below `hi` at least half. After BISECT halvings the bracket is 2^-18 of
// the window's range, and the answer is the least sample value above `lo`:
// exact unless two distinct sample values lie that close (the CPU sorts;
// tests/gpu.rs holds the two to that). Weights are recomputed in each pass
// from the tile (three FMAs and an exp2). An 8-way split per pass (6 passes
// for the same bracket) was tried: fewer exp2s, but more ALU work per
// sample, and no faster on lavapipe. Keeping each invocation's 121 weights
// in shared memory (fp16, 15 KB a workgroup) would cut the passes' shared
// traffic by 2.7x; that is the next step once a device has timed this one.

layout(constant_id = 0) const uint H = 1;
layout(constant_id = 1) const uint W = 1;
layout(constant_id = 2) const uint STEP = 1;
layout(constant_id = 3) const uint REACH = 1;
// -log2(e) / (2 sigma^2), as float bits.
layout(constant_id = 4) const uint SCALE_BITS = 0;
layout(constant_id = 5) const uint IMG_OFF = 0;
layout(constant_id = 6) const bool IMG_F32 = false;
layout(constant_id = 7) const uint D_IN = 0;
layout(constant_id = 8) const uint HDR = 0;
layout(constant_id = 9) const uint DISP_OUT = 0;
layout(constant_id = 10) const uint DEPTH_OUT = 0;

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

const uint BLOCK = 8u;
const uint TILE = BLOCK + 2u * REACH;
const uint BISECT = 18u;
// disparity, r, g, b; r < 0 marks a lattice point off the grid (colour is
// in [0, 1], and a disparity may be negative).
shared vec4 tile[TILE * TILE];

void main() {
    // Workgroup (gx, gy) is block (gx / STEP, gy / STEP) of class (gx % STEP, gy % STEP).
    const uvec2 class_xy = gl_WorkGroupID.xy % STEP;
    const uvec2 block_xy = gl_WorkGroupID.xy / STEP;
    // Lattice index of the tile's first texel (may be negative).
    const ivec2 first = ivec2(block_xy * BLOCK) - int(REACH);
    const uint plane = H * W;
    for (uint t = gl_LocalInvocationIndex; t < TILE * TILE; t += BLOCK * BLOCK) {
        const ivec2 at = ivec2(class_xy) + int(STEP) * (first + ivec2(t % TILE, t / TILE));
        vec4 v = vec4(0.0, -1.0, 0.0, 0.0);
        if (at.x >= 0 && at.y >= 0 && at.x < int(W) && at.y < int(H)) {
            const uint p = uint(at.y) * W + uint(at.x);
            v = vec4(accf[D_IN + p], load_act(IMG_F32, IMG_OFF + p),
                     load_act(IMG_F32, IMG_OFF + plane + p), load_act(IMG_F32, IMG_OFF + 2u * plane + p));
        }
        tile[t] = v;
    }
    barrier();

    const uvec2 local_xy = gl_LocalInvocationID.xy;
    const uvec2 xy = class_xy + STEP * (block_xy * BLOCK + local_xy);
    if (xy.x >= W || xy.y >= H) {
        return;
    }
    const float scale = uintBitsToFloat(SCALE_BITS);
    // The window's first texel; the centre is REACH rows and columns on.
    const uint base = local_xy.y * TILE + local_xy.x;
    const vec3 colour = tile[base + REACH * TILE + REACH].yzw;
    const uint side = 2u * REACH + 1u;

    float total = 0.0;
    float lo = 1e30;
    float hi = -1e30;
    for (uint j = 0u; j < side; j++) {
        for (uint i = 0u; i < side; i++) {
            const vec4 s = tile[base + j * TILE + i];
            if (s.y >= 0.0) {
                const vec3 dc = s.yzw - colour;
                total += exp2(dot(dc, dc) * scale);
                lo = min(lo, s.x);
                hi = max(hi, s.x);
            }
        }
    }
    const float half_total = 0.5 * total;
    // Below every sample: none weigh at or below it.
    lo = lo - max(abs(lo), 1.0) * 1e-6;
    for (uint k = 0u; k < BISECT; k++) {
        const float mid = 0.5 * (lo + hi);
        float below = 0.0;
        for (uint j = 0u; j < side; j++) {
            for (uint i = 0u; i < side; i++) {
                const vec4 s = tile[base + j * TILE + i];
                if (s.y >= 0.0 && s.x <= mid) {
                    const vec3 dc = s.yzw - colour;
                    below += exp2(dot(dc, dc) * scale);
                }
            }
        }
        if (below >= half_total) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    float d = hi;
    for (uint j = 0u; j < side; j++) {
        for (uint i = 0u; i < side; i++) {
            const vec4 s = tile[base + j * TILE + i];
            if (s.y >= 0.0 && s.x > lo && s.x < d) {
                d = s.x;
            }
        }
    }
    // `hi` is a sample value or above one in the bracket; the least sample
    // above `lo` is at most `hi`, so `d` is a sample value.
    const uint p = xy.y * W + xy.x;
    const float depth_scale = io[HDR + HDR_DEPTH_SCALE];
    const float max_depth = io[HDR + HDR_MAX_DEPTH];
    io[DISP_OUT + p] = d;
    io[DEPTH_OUT + p] = d > 0.0 ? min(depth_scale / d, max_depth) : max_depth;
}
