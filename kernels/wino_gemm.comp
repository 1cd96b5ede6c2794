#version 450
#extension GL_GOOGLE_include_directive : require
#include "common.glsl"

// Winograd F(4x4, 3x3), step 2 of 3: 36 independent matrix products, one per
// transform coordinate c, M[c][co][t] = Σ_ci U[c][ci][co] · V[c][ci][t],
// where U = G g Gᵀ was computed once at load (src/gpu/plan.rs). This is where
// the multiplies are: 36 per 16 outputs and input channel instead of 144.
//
// Register-blocked: each invocation holds TB tiles x CB output channels of
// accumulators (128, fp32), so each V value is used CB times and each U value
// TB times from registers. Invocations are numbered tile-block fastest, so
// lanes of a warp read consecutive V addresses and, at the large levels
// where the time is, the same U address (one broadcast from cache). The grid
// is exactly ceil(T/TB) x COUT/CB invocations, so the small levels (2 tiles
// at H/64) waste no lanes. No shared memory and no barriers: the many
// independent FMAs per loop step hide latency at the low occupancy that 128
// accumulators leave on Pascal.

layout(constant_id = 0) const uint CIN = 1;
layout(constant_id = 1) const uint COUT = 1;
// Tiles per batch item.
layout(constant_id = 2) const uint T = 1;
layout(constant_id = 3) const uint V_OFF = 0;
layout(constant_id = 4) const uint V_BSTRIDE = 0;
layout(constant_id = 5) const uint M_OFF = 0;
layout(constant_id = 6) const uint M_BSTRIDE = 0;
layout(constant_id = 7) const uint U_OFF = 0;
// COUT rounded up to CB: U is zero-padded, so its loads need no bounds check.
layout(constant_id = 8) const uint COP = 16;
layout(constant_id = 9) const bool V_F32 = false;
layout(constant_id = 10) const bool M_F32 = false;

#define LX 64
#define TB 8
#define CB 16

layout(local_size_x = LX, local_size_y = 1, local_size_z = 1) in;

void main() {
    const uint c = gl_WorkGroupID.z % 36u;
    const uint n = gl_WorkGroupID.z / 36u;
    const uint TQ = (T + TB - 1u) / TB;
    const uint gid = gl_GlobalInvocationID.x;
    if (gid >= TQ * (COP / CB)) {
        return;
    }
    const uint cq = gid / TQ;
    const uint t0 = gid - cq * TQ;
    const uint co0 = cq * CB;
    const uint vbase = V_OFF + n * V_BSTRIDE + c * CIN * T;
    const uint ubase = U_OFF + c * CIN * COP + co0;

    // Tiles past T read the last tile (always valid memory) and are not stored.
    uint tl[TB];
    [[unroll]] for (uint j = 0u; j < TB; j++) {
        tl[j] = min(t0 + j * TQ, T - 1u);
    }
    float acc[TB * CB];
    [[unroll]] for (uint i = 0u; i < TB * CB; i++) {
        acc[i] = 0.0;
    }
    for (uint ci = 0u; ci < CIN; ci++) {
        float v[TB];
        [[unroll]] for (uint j = 0u; j < TB; j++) {
            v[j] = load_act(V_F32, vbase + ci * T + tl[j]);
        }
        const uint ub = ubase + ci * COP;
        [[unroll]] for (uint q = 0u; q < CB; q++) {
            const float u = wts32[ub + q];
            [[unroll]] for (uint j = 0u; j < TB; j++) {
                acc[j * CB + q] = fma(u, v[j], acc[j * CB + q]);
            }
        }
    }

    const uint mbase = M_OFF + n * M_BSTRIDE + c * COUT * T;
    [[unroll]] for (uint q = 0u; q < CB; q++) {
        const uint co = co0 + q;
        if (co < COUT) {
            [[unroll]] for (uint j = 0u; j < TB; j++) {
                const uint t = t0 + j * TQ;
                if (t < T) {
                    store_act(M_F32, mbase + co * T + t, acc[j * CB + q]);
                }
            }
        }
    }
}
