//! What the boundary metric gives the ground truth itself after a known
//! loss of detail: the ceiling a network's map can reach when it works at a
//! coarser resolution or blurs, and the reference rows of issue 28 (the
//! ground truth blurred by 3 and 6 px), recomputed with this crate's metric.
//!
//! The ground truth is taken onto the network's grid as the metric takes it
//! ([`resize_nearest`]), degraded in inverse depth (as a network's
//! disparity would be), and scored as a prediction against the undegraded
//! ground truth. Invalid ground truth (0, as rendered sky) counts as
//! infinitely far, inverse depth 0, which is right for dense rendered depth;
//! on sparse LiDAR ground truth the degradations would mix in holes and mean
//! nothing.

use super::{
    evaluate_frames, resize_bilinear, resize_nearest, EvalError, EvalReport, ScoredFrame,
    MIN_DEPTH_M,
};
use crate::dataset::Dataset;
use crate::model::Shape;

/// A known loss of detail applied to the ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Degradation {
    /// None: the metric's own check (F1 1 on dense ground truth).
    Exact,
    /// Averaged over `f × f` blocks and upsampled back bilinearly: the best
    /// a map computed at 1/f of the grid and upsampled can do (PyD-Net's
    /// finest estimator is at f = 2).
    Coarser(usize),
    /// A Gaussian blur of this σ, in grid pixels (issue 28's reference rows
    /// use 3 and 6).
    Blurred(f32),
}

impl Degradation {
    /// The row's name, e.g. `ground truth at 1/2, upsampled`.
    pub fn describe(self) -> String {
        match self {
            Degradation::Exact => "ground truth".into(),
            Degradation::Coarser(f) => format!("ground truth at 1/{f}, upsampled"),
            Degradation::Blurred(sigma) => format!("ground truth blurred by σ = {sigma} px"),
        }
    }

    /// Applies it to a `width × height` inverse-depth map.
    ///
    /// Panics if a [`Degradation::Coarser`] factor is 0 or does not divide
    /// both sides ([`evaluate_degraded_ground_truth`] refuses those first).
    pub fn apply(self, inverse: &[f32], width: usize, height: usize) -> Vec<f32> {
        match self {
            Degradation::Exact => inverse.to_vec(),
            Degradation::Coarser(f) => {
                assert!(divides_grid(f, width, height), "1/{f} of {width}x{height}");
                let (cw, ch) = (width / f, height / f);
                let mut coarse = vec![0.0; cw * ch];
                for (i, c) in coarse.iter_mut().enumerate() {
                    let (cx, cy) = (i % cw, i / cw);
                    let block = (0..f).flat_map(|dy| {
                        (0..f).map(move |dx| inverse[(cy * f + dy) * width + cx * f + dx])
                    });
                    *c = block.sum::<f32>() / (f * f) as f32;
                }
                resize_bilinear(&coarse, cw, ch, width, height)
            }
            Degradation::Blurred(sigma) => gaussian_blur(inverse, width, height, sigma),
        }
    }
}

/// Whether 1/`f` of a `width × height` grid is a whole grid.
fn divides_grid(f: usize, width: usize, height: usize) -> bool {
    f > 0 && width.is_multiple_of(f) && height.is_multiple_of(f)
}

/// A separable Gaussian blur, taps out to 3σ, edges clamped.
fn gaussian_blur(src: &[f32], width: usize, height: usize, sigma: f32) -> Vec<f32> {
    if sigma <= 0.0 {
        return src.to_vec();
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let taps: Vec<f32> = (-radius..=radius)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = taps.iter().sum();
    let taps: Vec<f32> = taps.iter().map(|t| t / total).collect();
    let pass = |src: &[f32], along_x: bool| -> Vec<f32> {
        let mut out = vec![0.0; src.len()];
        for y in 0..height {
            for x in 0..width {
                out[y * width + x] = taps
                    .iter()
                    .zip(-radius..=radius)
                    .map(|(&t, d)| {
                        let (sx, sy) = if along_x {
                            ((x as isize + d).clamp(0, width as isize - 1) as usize, y)
                        } else {
                            (x, (y as isize + d).clamp(0, height as isize - 1) as usize)
                        };
                        t * src[sy * width + sx]
                    })
                    .sum();
            }
        }
        out
    };
    pass(&pass(src, true), false)
}

fn inverse_depth(depth: f32) -> f32 {
    if depth > MIN_DEPTH_M {
        1.0 / depth
    } else {
        0.0
    }
}

fn depth_of_inverse(inverse: f32) -> f32 {
    // Inverse depth 0 gives ∞, which scoring takes as the farthest depth,
    // as it clamps everything beyond it (`scored_depth`).
    1.0 / inverse
}

/// Scores every frame's ground truth, taken onto the network's `grid` and
/// degraded by `degradation`, as if it were a prediction: the boundary
/// metric on the grid, the Eigen metrics at the ground truth's size (the
/// degraded grid resized bilinearly). `progress` is called per frame.
pub fn evaluate_degraded_ground_truth(
    dataset: &Dataset,
    grid: Shape,
    degradation: Degradation,
    progress: &mut dyn FnMut(),
) -> Result<EvalReport, EvalError> {
    let (grid_width, grid_height) = (grid.width(), grid.height());
    if let Degradation::Coarser(f) = degradation {
        if !divides_grid(f, grid_width, grid_height) {
            return Err(EvalError::CoarserThanGrid {
                factor: f,
                width: grid_width,
                height: grid_height,
            });
        }
    }
    evaluate_frames(dataset, progress, &mut |_, _, gt| {
        let on_grid = resize_nearest(&gt.data, gt.width, gt.height, grid_width, grid_height);
        let inverse: Vec<f32> = on_grid.iter().map(|&d| inverse_depth(d)).collect();
        let degraded = degradation.apply(&inverse, grid_width, grid_height);
        let at_gt_size = resize_bilinear(&degraded, grid_width, grid_height, gt.width, gt.height);
        Ok(ScoredFrame {
            depth: at_gt_size.into_iter().map(depth_of_inverse).collect(),
            grid: degraded.into_iter().map(depth_of_inverse).collect(),
            grid_width,
            grid_height,
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coarser_averages_blocks_and_upsamples() {
        // A 4×2 map at 1/2 is two blocks, means 1.5 and 5.5; upsampled
        // bilinearly (half-pixel centres, edges clamped) each row reads
        // 1.5, 1.5 + 4/4, 5.5 − 4/4, 5.5.
        let map = [1.0, 2.0, 5.0, 6.0, 1.0, 2.0, 5.0, 6.0];
        let out = Degradation::Coarser(2).apply(&map, 4, 2);
        assert_eq!(out, vec![1.5, 2.5, 4.5, 5.5, 1.5, 2.5, 4.5, 5.5]);
    }

    #[test]
    fn the_blur_keeps_a_constant_and_spreads_a_step_symmetrically() {
        let flat = vec![0.25; 20 * 5];
        for v in Degradation::Blurred(2.0).apply(&flat, 20, 5) {
            assert!((v - 0.25).abs() < 1e-6);
        }
        // A step from 0 to 1 between x = 9 and x = 10: the blurred values
        // either side of it sum to 1 (the Gaussian is symmetric). At σ = 1
        // the taps are e^(−d²/2) for d = −3..3, summing to 2.5058; the pixel
        // left of the step gets the three taps that reach past it:
        // (0.6065 + 0.1353 + 0.0111) / 2.5058 = 0.3005.
        let step: Vec<f32> = (0..20 * 5)
            .map(|i| if i % 20 >= 10 { 1.0 } else { 0.0 })
            .collect();
        let out = Degradation::Blurred(1.0).apply(&step, 20, 5);
        for y in 0..5 {
            let row = &out[y * 20..(y + 1) * 20];
            for d in 0..5 {
                assert!((row[9 - d] + row[10 + d] - 1.0).abs() < 1e-5);
            }
            assert!((row[9] - 0.3005).abs() < 1e-3, "{}", row[9]);
        }
    }
}
