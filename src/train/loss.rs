//! The self-supervised loss of Andraghetti et al. 2019 (eq. 1–8), built on
//! Monodepth's stereo terms (Godard et al. 2017).
//!
//! Disparities are fractions of the image width at every scale, so a
//! disparity d moves a pixel by d·w pixels at width w.

use super::net::TrainOutputs;
use super::vo_scale::VO_SCALE;
use crate::eval::boundary::{EDGE_LOG_STEP, EDGE_RADIUS};
use burn::prelude::*;
use burn::tensor::module::{avg_pool2d, interpolate, max_pool2d};
use burn::tensor::ops::{AvgPoolOptions, InterpolateMode, InterpolateOptions, MaxPoolOptions};

/// SSIM constants of Monodepth (for images in [0, 1]).
const SSIM_C1: f32 = 0.01 * 0.01;
const SSIM_C2: f32 = 0.03 * 0.03;

/// The weights of the loss terms, defaulting to the paper's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    /// α_st: the stereo terms summed over scales.
    pub stereo: f32,
    /// α_in: the autoencoder's output against the points.
    pub inner: f32,
    /// α_out: the final disparity against the points.
    pub outer: f32,
    /// β_ap: appearance.
    pub appearance: f32,
    /// β_ds numerator: smoothness weight at scale factor r is this / r.
    pub smoothness: f32,
    /// β_lr: left-right consistency.
    pub lr: f32,
    /// β_o: occlusion (mean disparity).
    pub occlusion: f32,
    /// γ: SSIM share of the appearance term.
    pub ssim_share: f32,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            stereo: 1.0,
            inner: 5.0,
            outer: 2.0,
            appearance: 1.0,
            smoothness: 0.1,
            lr: 1.0,
            occlusion: 0.01,
            ssim_share: 0.85,
        }
    }
}

/// What supervises the disparity: the paper's self-supervised stereo terms,
/// rendered ground truth, or both (`vopyd train --supervision`).
///
/// The VO terms (L_in, L_out) stay in every mode: they are how VOPyD-Net
/// learns to follow its points, which a ground-truth stage must not undo.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Supervision {
    /// The stereo terms alone (the paper's training).
    #[default]
    #[serde(rename = "self")]
    #[value(name = "self")]
    SelfSupervised,
    /// The ground-truth term replaces the stereo terms (a pretraining stage on
    /// rendered data).
    Gt,
    /// The stereo terms plus the ground-truth term times its weight.
    Both,
}

impl Supervision {
    /// Whether the stereo (photometric) terms are part of the loss.
    pub fn uses_stereo(self) -> bool {
        self != Supervision::Gt
    }

    /// Whether the ground-truth term is part of the loss (and the data must have ground truth).
    pub fn uses_gt(self) -> bool {
        self != Supervision::SelfSupervised
    }

    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Supervision::SelfSupervised => "self",
            Supervision::Gt => "gt",
            Supervision::Both => "both",
        }
    }
}

/// The penalty of the ground-truth term on each pixel's log-disparity
/// residual (`vopyd train --gt-loss`).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum GtPenalty {
    /// The reverse Huber of Laina et al. 2016 ([`gt_loss`]): L1 below a fifth
    /// of the batch's largest residual, quadratic above.
    #[default]
    Berhu,
    /// |r| everywhere ([`gt_l1_loss`]).
    L1,
}

impl GtPenalty {
    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            GtPenalty::Berhu => "berhu",
            GtPenalty::L1 => "l1",
        }
    }

    /// The ground-truth term of `prediction` against `target` with this
    /// penalty, each pixel weighted by `weights` (all 1 when `None`).
    pub fn loss(
        self,
        prediction: Tensor<4>,
        target: Tensor<4>,
        weights: Option<Tensor<4>>,
    ) -> Tensor<1> {
        match self {
            GtPenalty::Berhu => gt_loss_weighted(prediction, target, weights),
            GtPenalty::L1 => gt_l1_loss_weighted(prediction, target, weights),
        }
    }
}

/// Which of the network's disparity maps the ground-truth term judges
/// (`vopyd train --gt-scales`).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum GtScales {
    /// The final map and the estimator's three coarser levels, each upsampled
    /// to the input size: four terms, summed.
    #[default]
    All,
    /// The final map alone. The coarser levels, upsampled, cannot have the
    /// edges the ground truth has, and with `all` they carry three of the
    /// four terms (the estimator's finest level, at H/2, is judged twice:
    /// on its own and inside the final map).
    Final,
}

impl GtScales {
    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            GtScales::All => "all",
            GtScales::Final => "final",
        }
    }

    /// Whether the ground-truth term judges scale `s` (0: the final map).
    pub fn judges(self, s: usize) -> bool {
        s == 0 || self == GtScales::All
    }
}

/// The default weight of the ground-truth term: at 1 its berHu in log
/// disparity, summed over the four scales, is of the order of the stereo
/// terms early in a run (about 1) and falls below them as abs rel falls
/// under 0.1.
pub const DEFAULT_GT_WEIGHT: f32 = 1.0;

/// Everything that shapes the loss of a run beyond the network's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossOptions {
    /// The terms' weights.
    pub weights: LossWeights,
    /// Compute the appearance and left-right terms of every scale at the input
    /// size, its disparity upsampled bilinearly (Monodepth2, Godard et al. 2019,
    /// sec. 3.3); off, each scale's terms are computed on images downsampled to it
    /// (Monodepth, the paper). Smoothness stays at each scale's own size either way.
    pub full_res: bool,
    /// Which terms supervise the disparity.
    pub supervision: Supervision,
    /// The weight of the ground-truth term when `supervision` uses it.
    pub gt_weight: f32,
    /// The weight of [`gt_gradient_loss`] on the full-size disparity inside
    /// the ground-truth term (0: the per-pixel penalty alone).
    pub gt_gradient: f32,
    /// The ground-truth term's per-pixel penalty.
    pub gt_loss: GtPenalty,
    /// The extra weight of the pixels of [`gt_edge_band`] in the ground-truth
    /// term's mean: they weigh 1 + this, the others 1 (0: all alike).
    pub gt_edge_weight: f32,
    /// The maps the ground-truth term judges.
    pub gt_scales: GtScales,
}

impl Default for LossOptions {
    /// The paper's loss.
    fn default() -> Self {
        LossOptions {
            weights: LossWeights::default(),
            full_res: false,
            supervision: Supervision::SelfSupervised,
            gt_weight: DEFAULT_GT_WEIGHT,
            gt_gradient: 0.0,
            gt_loss: GtPenalty::Berhu,
            gt_edge_weight: 0.0,
            gt_scales: GtScales::All,
        }
    }
}

/// The loss terms of one batch as numbers, for progress output and the CSV log.
///
/// Each stereo term is summed over the four scales and both views, unweighted;
/// `total` is the weighted sum that is minimised.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossTerms {
    /// The minimised loss L.
    pub total: f32,
    /// Σ over scales of L_ap^L + L_ap^R.
    pub appearance: f32,
    /// Σ over scales of L_ds^L + L_ds^R.
    pub smoothness: f32,
    /// Σ over scales of L_lr^L + L_lr^R.
    pub lr: f32,
    /// Σ over scales of L_occ^L + L_occ^R.
    pub occlusion: f32,
    /// L_in (0 for PyD-Net).
    pub inner: f32,
    /// L_out (0 for PyD-Net).
    pub outer: f32,
    /// The ground-truth term: Σ over the judged scales ([`GtScales`]) of
    /// [`gt_loss`] (or [`gt_l1_loss`]), plus
    /// [`gt_gradient_loss`] of the full-size disparity times its weight; 0
    /// without ground-truth supervision.
    #[serde(default)]
    pub gt: f32,
}

impl LossTerms {
    /// The CSV header matching [`LossTerms::csv_row`] of a self-supervised run.
    pub const CSV_HEADER: &'static str = "total,appearance,smoothness,lr,occlusion,inner,outer";

    /// The CSV header of a run; runs supervised with ground truth add a `gt`
    /// column at the end, so the logs of older runs read as they did.
    pub fn csv_header(with_gt: bool) -> String {
        if with_gt {
            format!("{},gt", Self::CSV_HEADER)
        } else {
            Self::CSV_HEADER.to_string()
        }
    }

    /// The terms as one CSV row, in [`LossTerms::csv_header`] order.
    pub fn csv_row(&self, with_gt: bool) -> String {
        let row = format!(
            "{},{},{},{},{},{},{}",
            self.total,
            self.appearance,
            self.smoothness,
            self.lr,
            self.occlusion,
            self.inner,
            self.outer
        );
        if with_gt {
            format!("{row},{}", self.gt)
        } else {
            row
        }
    }

    /// Adds `other` into `self` (for epoch means).
    pub fn accumulate(&mut self, other: &LossTerms) {
        self.total += other.total;
        self.appearance += other.appearance;
        self.smoothness += other.smoothness;
        self.lr += other.lr;
        self.occlusion += other.occlusion;
        self.inner += other.inner;
        self.outer += other.outer;
        self.gt += other.gt;
    }

    /// Divides every term by `n`.
    pub fn scaled(&self, n: f32) -> LossTerms {
        LossTerms {
            total: self.total / n,
            appearance: self.appearance / n,
            smoothness: self.smoothness / n,
            lr: self.lr / n,
            occlusion: self.occlusion / n,
            inner: self.inner / n,
            outer: self.outer / n,
            gt: self.gt / n,
        }
    }
}

/// Reads a one-element tensor.
pub fn scalar(t: &Tensor<1>) -> f32 {
    super::net::values(t.clone())[0]
}

/// Samples `image` `[B, C, h, w]` at x + sign·d·w along each row (bilinear, edge clamp),
/// with `disparity` `[B, 1, h, w]`.
///
/// The left view is rebuilt from the right one with sign −1 (a point at x in
/// the left image is at x − d·w in the right one), the right from the left with +1.
pub fn warp_horizontal(image: Tensor<4>, disparity: Tensor<4>, sign: f32) -> Tensor<4> {
    let [_, c, _, w] = image.dims();
    let device = image.device();
    let columns = Tensor::<1, Int>::arange(0..w as i64, &device)
        .float()
        .reshape([1, 1, 1, w]);
    let x = (disparity.mul_scalar(sign * w as f32) + columns).clamp(0.0, (w - 1) as f32);
    let x0 = x.clone().floor().detach();
    let frac = x - x0.clone();
    let i0 = x0.clone().int().repeat_dim(1, c);
    let i1 = x0
        .add_scalar(1.0)
        .clamp_max((w - 1) as f32)
        .int()
        .repeat_dim(1, c);
    let v0 = image.clone().gather(3, i0);
    let v1 = image.gather(3, i1);
    v0.clone() + (v1 - v0) * frac
}

fn pool3(x: Tensor<4>) -> Tensor<4> {
    avg_pool2d(x, AvgPoolOptions::new([3, 3]).with_stride([1, 1]))
}

/// Monodepth's SSIM dissimilarity map clamp((1 − SSIM)/2, 0, 1) over 3×3
/// windows (valid positions only, so `[B, C, h − 2, w − 2]`).
pub fn ssim_dissimilarity(x: Tensor<4>, y: Tensor<4>) -> Tensor<4> {
    let mu_x = pool3(x.clone());
    let mu_y = pool3(y.clone());
    let sigma_x = pool3(x.clone() * x.clone()) - mu_x.clone() * mu_x.clone();
    let sigma_y = pool3(y.clone() * y.clone()) - mu_y.clone() * mu_y.clone();
    let sigma_xy = pool3(x * y) - mu_x.clone() * mu_y.clone();
    let numerator = (mu_x.clone() * mu_y.clone())
        .mul_scalar(2.0)
        .add_scalar(SSIM_C1)
        * sigma_xy.mul_scalar(2.0).add_scalar(SSIM_C2);
    let denominator = (mu_x.clone() * mu_x + mu_y.clone() * mu_y).add_scalar(SSIM_C1)
        * (sigma_x + sigma_y).add_scalar(SSIM_C2);
    (numerator / denominator)
        .neg()
        .add_scalar(1.0)
        .div_scalar(2.0)
        .clamp(0.0, 1.0)
}

/// Appearance term γ·(1 − SSIM)/2 + (1 − γ)·|I − Ĩ|, each averaged over its map.
pub fn appearance(image: Tensor<4>, rebuilt: Tensor<4>, ssim_share: f32) -> Tensor<1> {
    let ssim = ssim_dissimilarity(image.clone(), rebuilt.clone()).mean();
    let l1 = (image - rebuilt).abs().mean();
    ssim.mul_scalar(ssim_share) + l1.mul_scalar(1.0 - ssim_share)
}

fn diff_x(t: Tensor<4>) -> Tensor<4> {
    let w = t.dims()[3];
    t.clone().narrow(3, 1, w - 1) - t.narrow(3, 0, w - 1)
}

fn diff_y(t: Tensor<4>) -> Tensor<4> {
    let h = t.dims()[2];
    t.clone().narrow(2, 1, h - 1) - t.narrow(2, 0, h - 1)
}

/// Edge-aware smoothness: first differences of the disparity, each weighted by
/// exp(−mean over channels of the image's difference at the same place).
pub fn smoothness(disparity: Tensor<4>, image: Tensor<4>) -> Tensor<1> {
    let weight_x = diff_x(image.clone()).abs().mean_dim(1).neg().exp();
    let weight_y = diff_y(image).abs().mean_dim(1).neg().exp();
    let sx = (diff_x(disparity.clone()).abs() * weight_x).mean();
    let sy = (diff_y(disparity).abs() * weight_y).mean();
    sx + sy
}

/// Left-right consistency of one side: |d − other sampled at the match|.
///
/// For the left disparity the match is at x − d·w in the right map (sign −1),
/// for the right one at x + d·w in the left map (sign +1).
pub fn lr_consistency(disparity: Tensor<4>, other: Tensor<4>, sign: f32) -> Tensor<1> {
    let projected = warp_horizontal(other, disparity.clone(), sign);
    (disparity - projected).abs().mean()
}

/// L1 of `prediction` against `target` where the target has a point (> 0),
/// averaged over those pixels; 0 when there is none.
pub fn masked_l1(prediction: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let mask = target.clone().greater_elem(0.0).float();
    let count = mask.clone().sum().clamp_min(1.0);
    ((prediction - target).abs() * mask).sum() / count
}

/// How far DD leaves the disparity range [0, 0.3] (the estimator's head's
/// range), averaged over every pixel: DD must stay a plausible disparity also
/// where no point is near, or the estimator learns to ignore its channel.
pub fn out_of_range(dd: Tensor<4>) -> Tensor<1> {
    let below = dd.clone().neg().clamp_min(0.0);
    let above = dd
        .sub_scalar(crate::model::spec::DISPARITY_SCALE)
        .clamp_min(0.0);
    (below + above).mean()
}

/// Bilinear resize of `x` `[B, C, h, w]` to `size` `[H, W]` with half-pixel
/// centres (PyTorch's `align_corners=False`, as Monodepth2 upsamples its
/// disparities). Disparities are fractions of the width, so their values
/// carry over to any size unchanged.
pub fn upsample_to(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    if [h, w] == size {
        return x;
    }
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_align_corners(false)
            .with_output_size(size),
    )
}

/// The smallest disparity the logarithms see: far below any that a
/// depth within the evaluation's range gives (80 m on KITTI's rig is 0.005).
const MIN_LOG_DISPARITY: f32 = 1e-6;

/// The ground-truth term: the reverse Huber (berHu) penalty of Laina et al.
/// 2016 ("Deeper depth prediction with fully convolutional residual
/// networks", 3DV, eq. 2) on the log-disparity residual, averaged over the
/// pixels where `target` has ground truth (> 0).
///
/// berHu is |r| for |r| ≤ c and (r² + c²)/(2c) above, with c one fifth of the
/// batch's largest |r|, held constant in the backward pass as Laina et al.
/// do. In log disparity (minus log depth, up to the rig's constant) the
/// residual is relative, as abs rel is, so near and far pixels weigh alike;
/// being L1 for the small residuals, it does not blur a depth edge into a
/// mean of its two sides as an L2 would, and the quadratic part speeds the
/// start on large errors. It is 0 where the prediction is the ground truth.
pub fn gt_loss(prediction: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    gt_loss_weighted(prediction, target, None)
}

/// [`gt_loss`] as a weighted mean: pixel p weighs `weights[p]` (all 1 when
/// `None`), so that [`gt_edge_band`]'s pixels can count more. c stays a fifth
/// of the largest residual: the weights say where errors matter, not which
/// are large.
pub fn gt_loss_weighted(
    prediction: Tensor<4>,
    target: Tensor<4>,
    weights: Option<Tensor<4>>,
) -> Tensor<1> {
    let (residual, mask) = log_residual(prediction, target);
    let residual = residual.abs();
    let dims = residual.dims();
    let c = residual
        .clone()
        .max()
        .mul_scalar(0.2)
        .clamp_min(1e-12)
        .detach()
        .reshape([1, 1, 1, 1])
        .expand(dims);
    let quadratic =
        (residual.clone() * residual.clone() + c.clone() * c.clone()) / c.clone().mul_scalar(2.0);
    let berhu = residual.clone().mask_where(residual.greater(c), quadratic);
    weighted_mean(berhu, mask, weights)
}

/// Σ w·value / Σ w over the masked pixels, w = `weights` (1 when `None`);
/// 0 when no pixel is masked in.
fn weighted_mean(value: Tensor<4>, mask: Tensor<4>, weights: Option<Tensor<4>>) -> Tensor<1> {
    let w = match weights {
        Some(w) => w * mask,
        None => mask,
    };
    (value * w.clone()).sum() / w.sum().clamp_min(1.0)
}

/// The ground-truth term with the L1 penalty (`--gt-loss l1`): the mean
/// |log prediction − log target| over the pixels where `target` has ground
/// truth (> 0).
///
/// Why beside berHu: berHu is quadratic above c, and the largest residuals
/// are at depth edges (a step of 2× in depth is a residual of 0.69 in log
/// disparity, far above c), so at an edge whose place the network is unsure
/// of, berHu is minimised by the mean of the two sides: a blur. L1 is
/// minimised by their median, one side or the other: a step.
pub fn gt_l1_loss(prediction: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    gt_l1_loss_weighted(prediction, target, None)
}

/// [`gt_l1_loss`] as a weighted mean, as [`gt_loss_weighted`] is.
pub fn gt_l1_loss_weighted(
    prediction: Tensor<4>,
    target: Tensor<4>,
    weights: Option<Tensor<4>>,
) -> Tensor<1> {
    let (residual, mask) = log_residual(prediction, target);
    weighted_mean(residual.abs(), mask, weights)
}

/// The pixels within [`EDGE_RADIUS`] px (a 5×5 window) of a depth edge of
/// `target`, a disparity map with 0 where there is no ground truth, as 1s on
/// 0s: the boundary metric's edges (`crate::eval::boundary`), found the same
/// way (log differences between the two neighbours 1 px either side above
/// [`EDGE_LOG_STEP`], all three pixels with ground truth) and widened by the
/// metric's window, on valid pixels only. It is what the metric's recall
/// and edge abs rel look at, and where `--gt-edge-weight` puts its weight.
pub fn gt_edge_band(target: Tensor<4>) -> Tensor<4> {
    let [n, c, h, w] = target.dims();
    let device = target.device();
    let valid = target.clone().greater_elem(0.0).float();
    let log = target.clamp_min(MIN_LOG_DISPARITY).log();
    let mut edges = Tensor::<4>::zeros([n, c, h, w], &device);
    for (axis, len) in [(3, w), (2, h)] {
        if len < 3 {
            continue;
        }
        let inner = len - 2;
        let step = (log.clone().narrow(axis, 2, inner) - log.clone().narrow(axis, 0, inner))
            .abs()
            .greater_elem(EDGE_LOG_STEP)
            .float();
        let all_valid = valid.clone().narrow(axis, 0, inner)
            * valid.clone().narrow(axis, 1, inner)
            * valid.clone().narrow(axis, 2, inner);
        let mut border = [n, c, h, w];
        border[axis] = 1;
        let zeros = Tensor::<4>::zeros(border, &device);
        let found = Tensor::cat(vec![zeros.clone(), step * all_valid, zeros], axis);
        edges = edges.max_pair(found);
    }
    let k = 2 * EDGE_RADIUS + 1;
    let band = max_pool2d(
        edges,
        MaxPoolOptions::new([k, k])
            .with_stride([1, 1])
            .with_padding([EDGE_RADIUS, EDGE_RADIUS]),
    );
    band * valid
}

/// The log-disparity residual log prediction − log target, 0 where `target`
/// has no ground truth, and the mask of the pixels where it has (> 0): what
/// every ground-truth term is made of.
fn log_residual(prediction: Tensor<4>, target: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
    let mask = target.clone().greater_elem(0.0).float();
    let residual = (prediction.clamp_min(MIN_LOG_DISPARITY).log()
        - target.clamp_min(MIN_LOG_DISPARITY).log())
        * mask.clone();
    (residual, mask)
}

/// The spacings, in pixels, of the log-disparity differences that
/// [`gt_gradient_loss`] matches: 1 to 8, the scales of Li & Snavely's four
/// (each half the last) taken at the input size instead of subsampled.
pub const GT_GRADIENT_SPACINGS: [usize; 4] = [1, 2, 4, 8];

/// The gradient-matching term of the ground truth (Li & Snavely 2018,
/// MegaDepth, eq. 3; MiDaS's L_reg): with R = log prediction − log target
/// on the pixels where `target` has ground truth (> 0), the mean of
/// |R(p + s) − R(p)| over the horizontal and vertical pairs of valid pixels
/// s apart, summed over the spacings s of [`GT_GRADIENT_SPACINGS`] (a spacing
/// with no valid pair adds 0).
///
/// Why beside berHu: berHu averages over every pixel, so a depth edge blurred
/// over a few pixels costs it a few pixels' worth of error, which the many
/// smooth pixels outweigh. Here that blur costs nearly the whole step,
/// and a constant factor on the prediction costs nothing (R's differences
/// do not see it), so the term asks for the ground truth's edges where
/// they are and leaves the level to berHu.
pub fn gt_gradient_loss(prediction: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let [_, _, h, w] = target.dims();
    let (residual, mask) = log_residual(prediction, target);
    let device = residual.device();
    let mut total = Tensor::<1>::zeros([1], &device);
    for s in GT_GRADIENT_SPACINGS {
        let mut sum = Tensor::<1>::zeros([1], &device);
        let mut pairs = Tensor::<1>::zeros([1], &device);
        for (axis, len) in [(3, w), (2, h)] {
            if s >= len {
                continue;
            }
            let (r, m) = (&residual, &mask);
            let both = m.clone().narrow(axis, s, len - s) * m.clone().narrow(axis, 0, len - s);
            let diff =
                (r.clone().narrow(axis, s, len - s) - r.clone().narrow(axis, 0, len - s)).abs();
            sum = sum + (diff * both.clone()).sum();
            pairs = pairs + both.sum();
        }
        total = total + sum / pairs.clamp_min(1.0);
    }
    total
}

/// One training batch on the device: both views, and the points rasterised in both cameras.
pub struct BatchTensors {
    /// Left images `[B, 3, H, W]` in [0, 1].
    pub left: Tensor<4>,
    /// Right images `[B, 3, H, W]`.
    pub right: Tensor<4>,
    /// SD_L, SD_R at H/2 `[B, 2, H/2, W/2]` (the network's input grid).
    pub sparse_half: Tensor<4>,
    /// SD_L, SD_R at H `[B, 2, H, W]` (for the outer loss on the final disparity).
    pub sparse_full: Tensor<4>,
    /// Ground-truth disparities of the left and right views `[B, 2, H, W]`
    /// (fractions of the width, 0 where there is none), when the data has
    /// ground truth. Rendered ground truth is of the left camera only, so a
    /// sample has it on one side: the left one, or the right one when the flip
    /// made the mirrored left view the right view.
    pub gt: Option<Tensor<4>>,
}

impl BatchTensors {
    /// The points at the resolution of `t`: H/2 for VOPyD-Net's autoencoder,
    /// H for VOMonodepth's.
    pub fn sparse_like(&self, t: &Tensor<4>) -> &Tensor<4> {
        if t.dims()[2] == self.sparse_full.dims()[2] {
            &self.sparse_full
        } else {
            &self.sparse_half
        }
    }
}

fn halve(t: Tensor<4>) -> Tensor<4> {
    avg_pool2d(t, AvgPoolOptions::new([2, 2]).with_stride([2, 2]))
}

fn add(acc: Option<Tensor<1>>, t: Tensor<1>) -> Option<Tensor<1>> {
    Some(match acc {
        Some(acc) => acc + t,
        None => t,
    })
}

/// The loss for one batch: the weighted total to minimise and its terms.
///
/// With the paper's options (the default) it is the paper's loss; `options`
/// adds the full-resolution stereo terms and ground-truth supervision.
///
/// Panics when `options.supervision` uses ground truth and the batch has
/// none: [`super::Trainer`] refuses such data before its first step.
pub fn total_loss(
    out: &TrainOutputs,
    batch: &BatchTensors,
    options: &LossOptions,
) -> (Tensor<1>, LossTerms) {
    let weights = &options.weights;
    let [_, _, h, w] = batch.left.dims();
    let gt = options.supervision.uses_gt().then(|| {
        batch
            .gt
            .as_ref()
            .expect("ground-truth supervision needs a batch with ground truth")
    });
    let mut images = (batch.left.clone(), batch.right.clone());
    let mut stereo: Option<Tensor<1>> = None;
    let mut gt_sum: Option<Tensor<1>> = None;
    let mut terms = LossTerms::default();
    // The band is the same for every scale: each is judged at the input size.
    let edge_weights = gt.filter(|_| options.gt_edge_weight > 0.0).map(|gt| {
        gt_edge_band(gt.clone())
            .mul_scalar(options.gt_edge_weight)
            .add_scalar(1.0)
    });
    let scales = std::iter::once(out.full.clone()).chain(out.levels.iter().cloned());
    for (s, disparity) in scales.enumerate() {
        // Scale 0 is at the input size; the others are upsampled once, for
        // every term that wants them there.
        let gt = gt.filter(|_| options.gt_scales.judges(s));
        let upsampled = (s > 0 && (options.full_res || gt.is_some()))
            .then(|| upsample_to(disparity.clone(), [h, w]));
        if let Some(gt) = gt {
            let at_input = upsampled.clone().unwrap_or_else(|| disparity.clone());
            let mut term = options
                .gt_loss
                .loss(at_input.clone(), gt.clone(), edge_weights.clone());
            if s == 0 && options.gt_gradient > 0.0 {
                // At the full size only: an upsampled coarse scale cannot
                // have the edges this term asks for.
                term =
                    term + gt_gradient_loss(at_input, gt.clone()).mul_scalar(options.gt_gradient);
            }
            terms.gt += scalar(&term);
            gt_sum = add(gt_sum, term);
        }
        if !options.supervision.uses_stereo() {
            continue;
        }
        if s > 0 {
            images = (halve(images.0), halve(images.1));
        }
        let r = (1u32 << s) as f32;
        let (left, right) = images.clone();
        let dl = disparity.clone().narrow(1, 0, 1);
        let dr = disparity.narrow(1, 1, 1);
        // Monodepth2's fix for texture-copy artefacts and holes at low scales:
        // each scale's disparity is judged by how well it rebuilds the
        // full-size view, so every scale is pulled towards the same fine map.
        let (photo_left, photo_right, pl, pr) = match (&upsampled, options.full_res) {
            (Some(up), true) => (
                batch.left.clone(),
                batch.right.clone(),
                up.clone().narrow(1, 0, 1),
                up.clone().narrow(1, 1, 1),
            ),
            _ => (left.clone(), right.clone(), dl.clone(), dr.clone()),
        };
        let rebuilt_left = warp_horizontal(photo_right.clone(), pl.clone(), -1.0);
        let rebuilt_right = warp_horizontal(photo_left.clone(), pr.clone(), 1.0);
        let ap = appearance(photo_left, rebuilt_left, weights.ssim_share)
            + appearance(photo_right, rebuilt_right, weights.ssim_share);
        // Smoothness at the scale's own size, as Monodepth2 keeps it: upsampled,
        // a coarse map is smooth by construction and the term would weaken with s.
        let ds = smoothness(dl.clone(), left) + smoothness(dr.clone(), right);
        let lr = lr_consistency(pl.clone(), pr.clone(), -1.0) + lr_consistency(pr, pl, 1.0);
        let occ = dl.mean() + dr.mean();
        terms.appearance += scalar(&ap);
        terms.smoothness += scalar(&ds);
        terms.lr += scalar(&lr);
        terms.occlusion += scalar(&occ);
        let scale_loss = ap.mul_scalar(weights.appearance)
            + ds.mul_scalar(weights.smoothness / r)
            + lr.mul_scalar(weights.lr)
            + occ.mul_scalar(weights.occlusion);
        stereo = add(stereo, scale_loss);
    }
    let stereo = stereo.map(|t| t.mul_scalar(weights.stereo));
    let gt_term = gt_sum.map(|t| t.mul_scalar(options.gt_weight));
    let mut total = match (stereo, gt_term) {
        (Some(a), Some(b)) => a + b,
        (Some(t), None) | (None, Some(t)) => t,
        (None, None) => unreachable!("every supervision has stereo or ground-truth terms"),
    };
    let side = |t: &Tensor<4>, i: usize| t.clone().narrow(1, i, 1);
    if let Some(dd) = &out.densified {
        // At the VO branch's working scale, where SD is O(1): in raw
        // disparities the inner term is ~0.005 and too weak to fit DD to SD.
        let mut inner = out_of_range(dd.clone());
        for i in 0..dd.dims()[1] {
            inner = inner + masked_l1(side(dd, i), side(batch.sparse_like(dd), i));
        }
        let inner = inner.mul_scalar(VO_SCALE);
        terms.inner = scalar(&inner);
        total = total + inner.mul_scalar(weights.inner);
    }
    if out.vo_sides > 0 {
        // The same scale for the final disparity at the points: in raw units
        // α_out·L_out is ~0.005 against stereo terms of ~1, so nothing made
        // the network follow its points where the image suggests otherwise.
        let mut outer = masked_l1(side(&out.full, 0), side(&batch.sparse_full, 0));
        for i in 1..out.vo_sides {
            outer = outer + masked_l1(side(&out.full, i), side(&batch.sparse_full, i));
        }
        let outer = outer.mul_scalar(VO_SCALE);
        terms.outer = scalar(&outer);
        total = total + outer.mul_scalar(weights.outer);
    }
    terms.total = scalar(&total);
    (total, terms)
}
