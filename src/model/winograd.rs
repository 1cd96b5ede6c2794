//! Winograd F(4×4, 3×3) (Lavin & Gray 2016), shared by the engines: the
//! transforms' matrices, and the weight transform done once at load.
//!
//! A stride-1 3×3 convolution over a 6×6 input patch d gives the 4×4 output
//! tile Y = Aᵀ [U ⊙ (Bᵀ d B)] A, with U = G g Gᵀ per (output, input) channel
//! pair: 36 multiplies per pair and tile instead of 144. The interpolation
//! points are 0, ±1, ±2 and ∞, the usual choice for fp32 and fp16 accuracy.

/// The input transform Bᵀ (kernels/wino_in.comp, [`crate::cpu`]).
pub const BT: [[f64; 6]; 6] = [
    [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
    [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
    [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
];

/// The output transform Aᵀ (kernels/wino_out.comp, [`crate::cpu`]).
pub const AT: [[f64; 6]; 4] = [
    [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
    [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
    [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
];

/// Winograd F(4×4, 3×3) weights U = G g Gᵀ of a `[cout][cin][3][3]` kernel,
/// laid out `[36][cin][cop]` (output channels innermost, zero beyond `cout`)
/// so that kernels/wino_gemm.comp reads a block of output channels at once
/// (the CPU engine reads the same layout, `cop = cout`, as a transposed matrix).
pub fn winograd_weights(weight: &[f32], cout: usize, cin: usize, cop: usize) -> Vec<f32> {
    const G: [[f64; 3]; 6] = [
        [0.25, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    let mut u = vec![0.0f32; 36 * cin * cop];
    for co in 0..cout {
        for ci in 0..cin {
            let g = &weight[(co * cin + ci) * 9..][..9];
            for i in 0..6 {
                for j in 0..6 {
                    let mut s = 0.0f64;
                    for a in 0..3 {
                        for b in 0..3 {
                            s += G[i][a] * g[a * 3 + b] as f64 * G[j][b];
                        }
                    }
                    u[((i * 6 + j) * cin + ci) * cop + co] = s as f32;
                }
            }
        }
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Y = Aᵀ [U ⊙ (Bᵀ d B)] A on a 6×6 patch, with the kernels' Bᵀ and Aᵀ.
    fn winograd_tile(u: &[f32], d: &[[f64; 6]; 6]) -> [[f64; 4]; 4] {
        let mut m = [[0.0f64; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                let mut v = 0.0;
                for a in 0..6 {
                    for b in 0..6 {
                        v += BT[i][a] * d[a][b] * BT[j][b];
                    }
                }
                m[i][j] = v * u[i * 6 + j] as f64;
            }
        }
        let mut y = [[0.0f64; 4]; 4];
        for (i, row) in y.iter_mut().enumerate() {
            for (j, out) in row.iter_mut().enumerate() {
                for a in 0..6 {
                    for b in 0..6 {
                        *out += AT[i][a] * m[a][b] * AT[j][b];
                    }
                }
            }
        }
        y
    }

    #[test]
    fn winograd_weights_reproduce_the_direct_3x3_convolution() {
        // One output channel of two (the second padded to 16), input channel 1 of 3.
        let (cout, cin, cop) = (2, 3, 16);
        let weight: Vec<f32> = (0..cout * cin * 9)
            .map(|i| ((i * 7919) % 23) as f32 / 11.0 - 1.0)
            .collect();
        let u = winograd_weights(&weight, cout, cin, cop);
        assert_eq!(u.len(), 36 * cin * cop);
        let (co, ci) = (1, 1);
        let uc: Vec<f32> = (0..36).map(|c| u[(c * cin + ci) * cop + co]).collect();
        assert!(
            (0..36).all(|c| u[(c * cin + ci) * cop + 5] == 0.0),
            "padding is zero"
        );
        let mut d = [[0.0f64; 6]; 6];
        for (y, row) in d.iter_mut().enumerate() {
            for (x, v) in row.iter_mut().enumerate() {
                *v = ((y * 6 + x) as f64 * 0.37).sin();
            }
        }
        let g = &weight[(co * cin + ci) * 9..][..9];
        let y = winograd_tile(&uc, &d);
        for oy in 0..4 {
            for ox in 0..4 {
                let mut direct = 0.0f64;
                for a in 0..3 {
                    for b in 0..3 {
                        direct += g[a * 3 + b] as f64 * d[oy + a][ox + b];
                    }
                }
                assert!(
                    (y[oy][ox] - direct).abs() < 1e-5,
                    "({oy},{ox}): {} vs {direct}",
                    y[oy][ox]
                );
            }
        }
    }
}
