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
//
// Each invocation computes its window's weights once (an exp2 each) and
// keeps them in shared memory, two fp16 weights to a word (sample-major, so
// a warp's 32 invocations read 32 consecutive words). The median is then a
// search on the value that reads 6 bytes a sample per pass and no colour:
// the invariant is that the samples at or below `lo` weigh less than half
// the total and those at or below `hi` (always a sample value) at least
// half. Each pass splits the bracket at its middle and moves `hi` down to
// the largest sample at or below the middle, or `lo` up to the middle; it
// ends when no sample lies strictly between `lo` and `hi`, and the answer
// is `hi`: exact for the fp16 weights (src/post/guided.rs runs the same
// search on fixed-point ones). That takes about log2 of the window's
// distinct values, 7 to 10 passes for 121 samples, where a plain bisection
// to 2^-18 of the range took 18 and recomputed every weight in each. The weights' fp16 rounding (2^-12) can
// move the median to a neighbouring sample where the weight at or below a
// sample is within that of half the total (tests/gpu.rs holds the two to
// it).
//
// Shared memory at the default reach (5): the disparity tile 1.7 KB (rows
// 24 words apart, so a warp's four rows of eight fall in distinct banks),
// colour 3.9 KB, weights 15.6 KB: 21 KB, three workgroups on a Pascal SM.
// MAX_GUIDED_REACH (src/gpu/plan/io.rs) keeps it within 32 KB.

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
const uint ROW = 24u;
const uint SIDE = 2u * REACH + 1u;
const uint SAMPLES = SIDE * SIDE;
const uint PAIRS = (SAMPLES + 1u) / 2u;
const uint MAX_PASSES = 40u;
// A disparity no sample has: off-grid lattice points carry it, with weight 0.
const float OFF_GRID = 3.0e38;

shared float tile_d[TILE * ROW];
shared float tile_r[TILE * TILE];
shared float tile_g[TILE * TILE];
shared float tile_b[TILE * TILE];
shared uint weights[PAIRS * BLOCK * BLOCK];

void main() {
    // Workgroup (gx, gy) is block (gx / STEP, gy / STEP) of class (gx % STEP, gy % STEP).
    const uvec2 class_xy = gl_WorkGroupID.xy % STEP;
    const uvec2 block_xy = gl_WorkGroupID.xy / STEP;
    // Lattice index of the tile's first texel (may be negative).
    const ivec2 first = ivec2(block_xy * BLOCK) - int(REACH);
    const uint plane = H * W;
    for (uint t = gl_LocalInvocationIndex; t < TILE * TILE; t += BLOCK * BLOCK) {
        const uvec2 txy = uvec2(t % TILE, t / TILE);
        const ivec2 at = ivec2(class_xy) + int(STEP) * (first + ivec2(txy));
        float d = OFF_GRID;
        vec3 c = vec3(0.0);
        if (at.x >= 0 && at.y >= 0 && at.x < int(W) && at.y < int(H)) {
            const uint p = uint(at.y) * W + uint(at.x);
            d = accf[D_IN + p];
            c = vec3(load_act(IMG_F32, IMG_OFF + p), load_act(IMG_F32, IMG_OFF + plane + p),
                     load_act(IMG_F32, IMG_OFF + 2u * plane + p));
        }
        tile_d[txy.y * ROW + txy.x] = d;
        tile_r[t] = c.r;
        tile_g[t] = c.g;
        tile_b[t] = c.b;
    }
    barrier();

    const uvec2 local_xy = gl_LocalInvocationID.xy;
    const uvec2 xy = class_xy + STEP * (block_xy * BLOCK + local_xy);
    if (xy.x >= W || xy.y >= H) {
        return;
    }
    const uint me = gl_LocalInvocationIndex;
    const float scale = uintBitsToFloat(SCALE_BITS);
    // The window's first texel in each tile; the centre is REACH rows and columns on.
    const uint base = local_xy.y * ROW + local_xy.x;
    const uint base_c = local_xy.y * TILE + local_xy.x;
    const uint centre = base_c + REACH * TILE + REACH;
    const vec3 colour = vec3(tile_r[centre], tile_g[centre], tile_b[centre]);

    // The weights, once; the total and the bracket from the stored (rounded) ones.
    float total = 0.0;
    float lo = OFF_GRID;
    float hi = -OFF_GRID;
    // Sample k's place in the disparity and colour tiles, stepped along
    // (no division in the loops over samples).
    uint at = base;
    uint at_c = base_c;
    uint column = 0u;
    for (uint k = 0u; k < SAMPLES; k += 2u) {
        vec2 w = vec2(0.0);
        [[unroll]] for (uint e = 0u; e < 2u; e++) {
            if (k + e < SAMPLES) {
                const float d = tile_d[at];
                if (d != OFF_GRID) {
                    const vec3 dc = vec3(tile_r[at_c], tile_g[at_c], tile_b[at_c]) - colour;
                    w[e] = exp2(dot(dc, dc) * scale);
                    lo = min(lo, d);
                    hi = max(hi, d);
                }
                at++;
                at_c++;
                column++;
                if (column == SIDE) {
                    column = 0u;
                    at += ROW - SIDE;
                    at_c += TILE - SIDE;
                }
            }
        }
        const uint packed = packHalf2x16(w);
        weights[(k / 2u) * (BLOCK * BLOCK) + me] = packed;
        w = unpackHalf2x16(packed);
        total += w.x + w.y;
    }
    const float half_total = 0.5 * total;
    // Below every sample: none weigh at or below it.
    lo = lo - max(abs(lo), 1.0) * 1e-6;
    bool found = false;
    for (uint pass = 0u; pass < MAX_PASSES && !found; pass++) {
        const float mid = 0.5 * (lo + hi);
        float below = 0.0;
        // The largest sample at or below `mid`, and the least above it.
        float under = -OFF_GRID;
        float over = OFF_GRID;
        at = base;
        column = 0u;
        for (uint k = 0u; k < SAMPLES; k += 2u) {
            const vec2 w = unpackHalf2x16(weights[(k / 2u) * (BLOCK * BLOCK) + me]);
            [[unroll]] for (uint e = 0u; e < 2u; e++) {
                if (k + e < SAMPLES) {
                    const float d = tile_d[at];
                    if (d <= mid) {
                        below += w[e];
                        under = max(under, d);
                    } else {
                        over = min(over, d);
                    }
                    at++;
                    column++;
                    if (column == SIDE) {
                        column = 0u;
                        at += ROW - SIDE;
                    }
                }
            }
        }
        if (below >= half_total) {
            hi = under;
        } else {
            lo = mid;
            // No sample strictly between `mid` and `hi`: `hi` is the least
            // sample whose cumulative weight reaches half.
            found = over >= hi;
        }
    }
    // After MAX_PASSES (values that differ in their last bits only), the
    // answer is still the least sample above `lo`, which is at most `hi`.
    float d = hi;
    if (!found) {
        for (uint j = 0u; j < SIDE; j++) {
            for (uint i = 0u; i < SIDE; i++) {
                const float v = tile_d[base + j * ROW + i];
                if (v > lo && v < d) {
                    d = v;
                }
            }
        }
    }
    const uint p = xy.y * W + xy.x;
    const float depth_scale = io[HDR + HDR_DEPTH_SCALE];
    const float max_depth = io[HDR + HDR_MAX_DEPTH];
    io[DISP_OUT + p] = d;
    io[DEPTH_OUT + p] = d > 0.0 ? min(depth_scale / d, max_depth) : max_depth;
}
