//! Edge refinement (`--refine-edges`): an image-guided weighted median of
//! the network's disparity on its own grid.
//!
//! Why: the networks place the level of road, walls and objects well, but
//! draw each depth edge as a ramp several pixels wide (issue 28: the
//! shipped map's edges are softer than the ground truth blurred by 6 px).
//! A median turns a ramp into a step, and weighting each neighbour by how
//! like the pixel it is in colour puts the step where the image changes,
//! which at an object's outline is where the depth changes. A mean (a joint
//! bilateral filter) would keep the ramp.
//!
//! The filter, for every pixel p of the `w × h` grid:
//! - the samples are the pixels q = p + (i·step, j·step) for integers i, j
//!   with |i·step|, |j·step| ≤ radius, inside the grid (p itself among them);
//! - q weighs exp(−‖c_p − c_q‖² / (2σ²)), c the network's input image at
//!   that pixel (RGB in [0, 1]);
//! - the output is the weighted median of the samples' disparities: the
//!   least value v whose samples at or below v weigh at least half the total.
//!
//! Every output is one of its input disparities, so the filter invents no
//! depth, and a map that is constant over a window stays so.

use rayon::prelude::*;

/// The parameters of the guided median.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GuidedMedian {
    /// How far the window reaches from its centre, in grid pixels along each axis.
    pub radius: usize,
    /// The spacing of the window's samples, in grid pixels (1: every pixel).
    pub step: usize,
    /// The colour distance (RGB in [0, 1]) at which a neighbour's weight
    /// falls to e^(−1/2).
    pub sigma: f32,
}

impl Default for GuidedMedian {
    /// The parameters chosen on world 2's validation sets (docs/training.md,
    /// "Edge refinement"): an 11 × 11 lattice of samples 4 px apart, 41 px
    /// across on the 256×512 grid, wider than the network's ramps.
    fn default() -> Self {
        GuidedMedian {
            radius: 20,
            step: 4,
            sigma: 0.05,
        }
    }
}

/// Parameters that describe no filter.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GuidedMedianError {
    /// A step of 0, or one that leaves the window with only its centre.
    #[error("the edge filter's step must be at least 1 and at most its radius (radius {radius}, step {step})")]
    Step {
        /// The radius given.
        radius: usize,
        /// The step given.
        step: usize,
    },
    /// A colour scale that is not a positive finite number.
    #[error("the edge filter's colour scale sigma must be a finite number above 0, not {0}")]
    Sigma(f32),
}

impl GuidedMedian {
    /// Checks that the parameters describe a filter.
    pub fn validate(&self) -> Result<(), GuidedMedianError> {
        if self.step == 0 || self.step > self.radius {
            return Err(GuidedMedianError::Step {
                radius: self.radius,
                step: self.step,
            });
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(GuidedMedianError::Sigma(self.sigma));
        }
        Ok(())
    }

    /// These parameters for a grid `width` px wide, when they are meant for
    /// a 512-px-wide one (VOPyD-Net's 256×512, where [`Default`] was
    /// chosen): radius and step scaled in proportion (each at least 1, the
    /// step at most the radius), so that the window covers the same share
    /// of the image and has the same samples at every network size.
    pub fn scaled_to(&self, width: usize) -> GuidedMedian {
        let scale = |v: usize| ((v * width) as f64 / 512.0).round().max(1.0) as usize;
        let radius = scale(self.radius);
        GuidedMedian {
            radius,
            step: scale(self.step).min(radius),
            sigma: self.sigma,
        }
    }

    /// The default filter for a grid `width` px wide: what
    /// `--refine-edges` runs, on every engine.
    pub fn default_for_width(width: usize) -> GuidedMedian {
        GuidedMedian::default().scaled_to(width)
    }

    /// The samples of one window: `(2·⌊radius/step⌋ + 1)²` at most.
    pub fn window_samples(&self) -> usize {
        (2 * (self.radius / self.step) + 1).pow(2)
    }

    /// Filters the `w × h` disparity map `disparity` into `out`, guided by
    /// `guide`, the network's input image as three planes (R, G, B) of
    /// `w × h` values in [0, 1].
    ///
    /// # Panics
    /// If the parameters do not [validate](Self::validate), or a buffer is
    /// not the grid's size.
    pub fn apply(&self, disparity: &[f32], guide: &[f32], w: usize, h: usize, out: &mut [f32]) {
        self.validate().expect("valid guided median parameters");
        assert_eq!(disparity.len(), w * h, "disparity size");
        assert_eq!(guide.len(), 3 * w * h, "guide image size");
        assert_eq!(out.len(), w * h, "output size");
        let (red, rest) = guide.split_at(w * h);
        let (green, blue) = rest.split_at(w * h);
        let reach = (self.radius / self.step) as isize;
        let step = self.step as isize;
        let scale = -1.0 / (2.0 * self.sigma * self.sigma);
        let samples = self.window_samples();
        let unit = (1u64 << weight_bits(samples)) as f32;
        out.par_chunks_mut(w).enumerate().for_each_init(
            || Window::with_capacity(samples),
            |window: &mut Window, (y, row)| {
                for (x, value) in row.iter_mut().enumerate() {
                    let p = y * w + x;
                    let colour = [red[p], green[p], blue[p]];
                    window.clear();
                    for j in -reach..=reach {
                        let Some(qy) = offset(y, j * step, h) else {
                            continue;
                        };
                        for i in -reach..=reach {
                            let Some(qx) = offset(x, i * step, w) else {
                                continue;
                            };
                            let q = qy * w + qx;
                            let distance = (red[q] - colour[0]).powi(2)
                                + (green[q] - colour[1]).powi(2)
                                + (blue[q] - colour[2]).powi(2);
                            window.keys.push(order_key(disparity[q]));
                            window
                                .weights
                                .push(((distance * scale).exp() * unit) as u32);
                        }
                    }
                    *value = from_order_key(weighted_median(&window.keys, &window.weights));
                }
            },
        );
    }
}

/// One pixel's samples: their disparities as [order keys](order_key) and
/// their weights in fixed point ([`weight_bits`]), side by side. Integers,
/// so that the median's passes are exact whatever order they sum in, and
/// LLVM runs them in SIMD lanes (it will not reorder an f32 sum).
struct Window {
    keys: Vec<i32>,
    weights: Vec<u32>,
}

impl Window {
    fn with_capacity(samples: usize) -> Window {
        Window {
            keys: Vec::with_capacity(samples),
            weights: Vec::with_capacity(samples),
        }
    }

    fn clear(&mut self) {
        self.keys.clear();
        self.weights.clear();
    }
}

/// The fixed-point bits of a window's weights (each in [0, 1]): as many as
/// keep the sum of `samples` of them within a u32; 25 for the default's 121
/// samples, a rounding of 3e-8.
fn weight_bits(samples: usize) -> u32 {
    let whole = (samples as u64 + 1).next_power_of_two().trailing_zeros();
    32u32.saturating_sub(whole)
}

/// An i32 that orders as `v` does (f32::total_cmp's order), so comparisons
/// and the search's midpoints are integer ones; never i32::MIN, so one
/// below the least key is still an i32.
fn order_key(v: f32) -> i32 {
    flip_negative_magnitudes(v.to_bits() as i32).max(i32::MIN + 1)
}

/// The value whose [`order_key`] is `key`.
fn from_order_key(key: i32) -> f32 {
    f32::from_bits(flip_negative_magnitudes(key) as u32)
}

/// Float bits as an i32 with the magnitude bits of negative numbers
/// flipped, so that larger negatives compare lower; its own inverse.
fn flip_negative_magnitudes(bits: i32) -> i32 {
    bits ^ (((bits >> 31) as u32) >> 1) as i32
}

/// `at + delta` if it lies in `0..len`.
fn offset(at: usize, delta: isize, len: usize) -> Option<usize> {
    let q = at as isize + delta;
    (0..len as isize).contains(&q).then_some(q as usize)
}

/// The least of `keys` whose samples at or below it weigh at least half
/// the total of `weights` (one each, not all zero): the weighted median.
///
/// A search on the key, with no sort (which cost three quarters of the
/// filter): the samples at or below `lo` weigh less than half and those at
/// or below `hi`, always a sample, at least half. Each pass splits the
/// bracket at its middle and moves `hi` down to the largest sample at or
/// below it, or `lo` up to it; when no sample lies strictly between the
/// middle and `hi`, `hi` is the answer. The bracket at least halves each
/// pass, so at most 33 passes; about log2 of the window's distinct values
/// in practice. kernels/guided_median.comp runs the same search on the GPU.
fn weighted_median(keys: &[i32], weights: &[u32]) -> i32 {
    // Baseline x86-64 (SSE2) has no i32 min or max in SIMD, so LLVM keeps
    // the passes scalar there; NEON has them.
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked).
        return unsafe { weighted_median_avx2(keys, weights) };
    }
    search(keys, weights)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn weighted_median_avx2(keys: &[i32], weights: &[u32]) -> i32 {
    search(keys, weights)
}

/// [`weighted_median`]'s search, compiled for each instruction set.
#[inline(always)]
fn search(keys: &[i32], weights: &[u32]) -> i32 {
    debug_assert_eq!(keys.len(), weights.len());
    let (least, most) = keys
        .iter()
        .fold((i32::MAX, i32::MIN), |(lo, hi), &k| (lo.min(k), hi.max(k)));
    let (mut lo, mut hi) = (least - 1, most);
    let total = split_at(keys, weights, hi).0;
    loop {
        let mid = lo + ((hi as i64 - lo as i64) / 2) as i32;
        let (below, under, over) = split_at(keys, weights, mid);
        if 2 * below >= total {
            hi = under;
        } else {
            lo = mid;
            if over >= hi {
                return hi;
            }
        }
    }
}

/// The weight of the samples at or below `mid`, the largest of them and the
/// least sample above it.
#[inline(always)]
fn split_at(keys: &[i32], weights: &[u32], mid: i32) -> (u64, i32, i32) {
    let (mut below, mut under, mut over) = (0u32, i32::MIN, i32::MAX);
    for (&k, &w) in keys.iter().zip(weights) {
        let at_or_below = k <= mid;
        // Wrapping: it cannot overflow ([`weight_bits`]), and a checked add
        // keeps the loop out of SIMD in builds with overflow checks.
        below = below.wrapping_add(if at_or_below { w } else { 0 });
        under = under.max(if at_or_below { k } else { i32::MIN });
        over = over.min(if at_or_below { i32::MAX } else { k });
    }
    (below as u64, under, over)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planes(w: usize, h: usize, colour: impl Fn(usize, usize) -> [f32; 3]) -> Vec<f32> {
        let mut g = vec![0.0; 3 * w * h];
        for y in 0..h {
            for x in 0..w {
                let c = colour(x, y);
                for (k, v) in c.into_iter().enumerate() {
                    g[k * w * h + y * w + x] = v;
                }
            }
        }
        g
    }

    /// The weighted median of (value, weight) pairs, the weights in 24
    /// fixed-point bits (exact for the 1/16ths and small integers used
    /// here; their sum must stay within a u32, as `weight_bits` keeps
    /// `apply`'s).
    fn median_of(samples: &[(f32, f32)]) -> f32 {
        let keys: Vec<i32> = samples.iter().map(|s| order_key(s.0)).collect();
        let weights: Vec<u32> = samples
            .iter()
            .map(|s| (s.1 * (1 << 24) as f32) as u32)
            .collect();
        from_order_key(weighted_median(&keys, &weights))
    }

    #[test]
    fn order_keys_order_as_the_values_and_invert() {
        let values = [
            f32::NEG_INFINITY,
            -2.5,
            -1e-30,
            -0.0,
            0.0,
            1e-30,
            0.3,
            7.0,
            f32::INFINITY,
        ];
        for pair in values.windows(2) {
            assert!(order_key(pair[0]) < order_key(pair[1]), "{pair:?}");
        }
        for v in values {
            assert_eq!(from_order_key(order_key(v)).to_bits(), v.to_bits());
        }
        assert!(order_key(f32::from_bits(u32::MAX)) > i32::MIN);
        assert_eq!(weight_bits(121), 25);
        assert_eq!(weight_bits(1), 31);
        // The sum of the most weights the bits allow fits a u32.
        for n in [1usize, 2, 3, 121, 289, 5000] {
            assert!(
                n as u64 * (1u64 << weight_bits(n)) <= u32::MAX as u64,
                "{n}"
            );
        }
    }

    #[test]
    fn the_weighted_median_is_the_first_value_past_half_the_weight() {
        // Weights 1, 1, 3 on 0.1, 0.2, 0.3: half is 2.5, reached at 0.3.
        assert_eq!(median_of(&[(0.3, 3.0), (0.1, 1.0), (0.2, 1.0)]), 0.3);
        // Equal weights: the lower median of an even count.
        assert_eq!(
            median_of(&[(0.4, 1.0), (0.1, 1.0), (0.3, 1.0), (0.2, 1.0)]),
            0.2
        );
        // Exactly half: the value that reaches it.
        assert_eq!(median_of(&[(0.5, 2.0), (0.7, 2.0)]), 0.5);
        // One sample; all alike; negative values; a value that only differs
        // in its last bit from the next.
        assert_eq!(median_of(&[(-3.0, 0.2)]), -3.0);
        assert_eq!(median_of(&[(0.25, 1.0); 9]), 0.25);
        assert_eq!(median_of(&[(-0.5, 1.0), (-0.25, 1.0), (0.75, 3.0)]), 0.75);
        let next = f32::from_bits(0.3f32.to_bits() + 1);
        assert_eq!(median_of(&[(0.3, 1.0), (next, 1.5), (0.1, 0.25)]), next);
        assert_eq!(median_of(&[(next, 1.0), (0.3, 1.5), (0.1, 0.25)]), 0.3);
    }

    /// The definition, by sorting: the first value whose running weight
    /// reaches half the total.
    fn sorted_median(samples: &[(f32, f32)]) -> f32 {
        let mut sorted = samples.to_vec();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        let half = 0.5 * sorted.iter().map(|s| s.1).sum::<f32>();
        let mut below = 0.0;
        sorted
            .iter()
            .find(|s| {
                below += s.1;
                below >= half
            })
            .map_or(f32::NAN, |s| s.0)
    }

    #[test]
    fn the_search_agrees_with_sorting_on_random_windows() {
        // A small LCG, so the windows are the same on every run.
        let mut state = 0x2545_f491_u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for case in 0..2000 {
            let n = 1 + case % 130;
            // Weights in 1/16ths of at most 1 (every sum exact, so ties at half are
            // decided alike) and values from a few levels (ties) or spread.
            let levels = if case % 3 == 0 { 4.0 } else { 1e6 };
            let mut samples: Vec<(f32, f32)> = (0..n)
                .map(|_| {
                    let v = (next() * levels).floor() / levels - 0.3;
                    let w = (next() * 16.0).floor() / 16.0;
                    (v, w)
                })
                .collect();
            // The centre, weight 1: the total is never 0.
            samples.push((next(), 1.0));
            assert_eq!(
                median_of(&samples),
                sorted_median(&samples),
                "case {case}: {samples:?}"
            );
        }
    }

    #[test]
    fn a_ramp_becomes_a_step_where_the_image_changes() {
        // One row per test line: the image changes colour between x = 7 and
        // x = 8; the disparity ramps linearly from 0.1 to 0.3 over x = 4..12.
        let (w, h) = (16, 3);
        let guide = planes(w, h, |x, _| if x < 8 { [0.2; 3] } else { [0.8; 3] });
        let ramp = |x: usize| 0.1 + 0.2 * ((x as f32 - 4.0).clamp(0.0, 8.0) / 8.0);
        let disparity: Vec<f32> = (0..w * h).map(|i| ramp(i % w)).collect();
        let filter = GuidedMedian {
            radius: 4,
            step: 1,
            sigma: 0.05,
        };
        let mut out = vec![0.0; w * h];
        filter.apply(&disparity, &guide, w, h, &mut out);
        // The other side's weight is exp(-3·0.36/0.005), nothing: each pixel
        // takes the median of its own side's samples within 4 px. At x = 7
        // those are x = 3..=7 (0.1, 0.1, 0.125, 0.15, 0.175), median 0.125;
        // at x = 8, x = 8..=12 (0.2 ... 0.3), median 0.25.
        let row = &out[w..2 * w];
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(close(row[7], 0.125), "{row:?}");
        assert!(close(row[8], 0.25), "{row:?}");
        // The step between 7 and 8 is 0.125 where the ramp had 0.025.
        assert!(row[8] - row[7] > 4.0 * (ramp(8) - ramp(7)), "{row:?}");
        // Far from the ramp the map is constant and stays so.
        assert!(close(row[0], 0.1) && close(row[15], 0.3), "{row:?}");
        // Every output is one of the inputs.
        assert!(out.iter().all(|v| disparity.contains(v)));
    }

    #[test]
    fn a_uniform_image_gives_the_plain_median_of_the_lattice() {
        // Colour alike everywhere: all weights 1. With step 2 and radius 2,
        // pixel (2, 2) of a 5 × 5 map samples the 3 × 3 lattice of even
        // coordinates; the map is x + 5y, so those are 0, 2, 4, 10, 12, 14,
        // 20, 22, 24, median 12. Pixel (0, 0) samples (0|2, 0|2): 0, 2, 10,
        // 12, lower median 2.
        let (w, h) = (5, 5);
        let guide = vec![0.5; 3 * w * h];
        let disparity: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let filter = GuidedMedian {
            radius: 2,
            step: 2,
            sigma: 0.1,
        };
        assert_eq!(filter.window_samples(), 9);
        let mut out = vec![0.0; w * h];
        filter.apply(&disparity, &guide, w, h, &mut out);
        assert_eq!(out[2 * w + 2], 12.0);
        assert_eq!(out[0], 2.0);
    }

    #[test]
    fn the_window_scales_with_the_grid_width() {
        let d = GuidedMedian::default();
        assert_eq!((d.scaled_to(512).radius, d.scaled_to(512).step), (20, 4));
        assert_eq!((d.scaled_to(256).radius, d.scaled_to(256).step), (10, 2));
        assert_eq!((d.scaled_to(1024).radius, d.scaled_to(1024).step), (40, 8));
        // Tiny grids keep a valid filter.
        let tiny = d.scaled_to(8);
        assert_eq!((tiny.radius, tiny.step), (1, 1));
        assert!(tiny.validate().is_ok());
        assert_eq!(d.scaled_to(256).window_samples(), d.window_samples());
    }

    #[test]
    fn parameters_that_describe_no_filter_are_refused_by_name() {
        let bad = |radius, step, sigma| GuidedMedian {
            radius,
            step,
            sigma,
        };
        assert!(GuidedMedian::default().validate().is_ok());
        for (filter, says) in [
            (bad(4, 0, 0.1), "step"),
            (bad(2, 3, 0.1), "step"),
            (bad(4, 1, 0.0), "sigma"),
            (bad(4, 1, f32::NAN), "sigma"),
        ] {
            let err = filter.validate().unwrap_err().to_string();
            assert!(err.contains(says), "{err}");
        }
    }
}
