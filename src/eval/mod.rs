//! Depth evaluation with the Eigen et al. metrics, as Monodepth and the
//! VOPyD-Net paper report them.
//!
//! Per image: the predicted disparity (a fraction of the width) is resized to
//! the ground truth's size, turned into depth with B·fx/(d·W), clamped to
//! [1e-3, 80] m, and compared on the pixels whose ground truth lies in the same
//! range. The reported metrics are the means over images.

use crate::dataset::{Dataset, DatasetError, DepthMap, PointsSource, Sequence};
use crate::engine::{Engine, EngineError};
use crate::pipeline::{FrameOptions, FrameRunner};
use crate::prep::{FrameView, PixelFormat, PointsFrame};
use glam::Vec3;
use std::path::PathBuf;

pub mod boundary;
pub mod ceiling;
pub use boundary::{resize_nearest, Boundaries, BoundaryMetrics};

/// Nearest depth evaluated, metres.
pub const MIN_DEPTH_M: f32 = 1e-3;
/// Farthest depth evaluated, metres (KITTI's usual cap).
pub const MAX_DEPTH_M: f32 = 80.0;

/// A predicted depth as it is scored: clamped to the evaluated range, and a
/// non-finite one (a zero disparity) taken as the farthest.
fn scored_depth(p: f32) -> f32 {
    if p.is_finite() {
        p.clamp(MIN_DEPTH_M, MAX_DEPTH_M)
    } else {
        MAX_DEPTH_M
    }
}

/// The pixels that are scored: those whose ground truth lies in the evaluated
/// range, as (scored prediction, ground truth) in metres. Every metric of
/// this module reads its pixels through this one filter.
fn scored_pixels<'a>(pred: &'a [f32], gt: &'a [f32]) -> impl Iterator<Item = (f64, f64)> + 'a {
    pred.iter()
        .zip(gt)
        .filter(|&(_, &g)| g > MIN_DEPTH_M && g < MAX_DEPTH_M)
        .map(|(&p, &g)| (scored_depth(p) as f64, g as f64))
}

/// The seven Eigen metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// mean |d − d*| / d*.
    pub abs_rel: f64,
    /// mean (d − d*)² / d*.
    pub sq_rel: f64,
    /// sqrt(mean (d − d*)²), metres.
    pub rmse: f64,
    /// sqrt(mean (ln d − ln d*)²).
    pub rmse_log: f64,
    /// Share of pixels with max(d/d*, d*/d) < 1.25.
    pub a1: f64,
    /// … < 1.25².
    pub a2: f64,
    /// … < 1.25³.
    pub a3: f64,
}

impl Metrics {
    /// Metrics of one image: `pred` and `gt` are depths of the same pixels;
    /// `None` if no ground-truth pixel is in range.
    pub fn of_image(pred: &[f32], gt: &[f32]) -> Option<Metrics> {
        let mut m = Metrics::default();
        let mut n = 0usize;
        for (p, g) in scored_pixels(pred, gt) {
            let ratio = (p / g).max(g / p);
            m.a1 += (ratio < 1.25) as u8 as f64;
            m.a2 += (ratio < 1.25 * 1.25) as u8 as f64;
            m.a3 += (ratio < 1.25 * 1.25 * 1.25) as u8 as f64;
            m.abs_rel += (p - g).abs() / g;
            m.sq_rel += (p - g) * (p - g) / g;
            m.rmse += (p - g) * (p - g);
            m.rmse_log += (p.ln() - g.ln()).powi(2);
            n += 1;
        }
        if n == 0 {
            return None;
        }
        let n = n as f64;
        Some(Metrics {
            abs_rel: m.abs_rel / n,
            sq_rel: m.sq_rel / n,
            rmse: (m.rmse / n).sqrt(),
            rmse_log: (m.rmse_log / n).sqrt(),
            a1: m.a1 / n,
            a2: m.a2 / n,
            a3: m.a3 / n,
        })
    }

    /// The mean of per-image metrics.
    pub fn mean(images: &[Metrics]) -> Metrics {
        let n = images.len().max(1) as f64;
        let sum = |f: fn(&Metrics) -> f64| images.iter().map(f).sum::<f64>() / n;
        Metrics {
            abs_rel: sum(|m| m.abs_rel),
            sq_rel: sum(|m| m.sq_rel),
            rmse: sum(|m| m.rmse),
            rmse_log: sum(|m| m.rmse_log),
            a1: sum(|m| m.a1),
            a2: sum(|m| m.a2),
            a3: sum(|m| m.a3),
        }
    }
}

/// The ground-truth depth bands of [`EvalReport::by_depth`], metres, each
/// `[from, to)`: near field, the street, and far, where a few VO points and
/// the 80 m cap decide most of the RMSE.
pub const DEPTH_BANDS_M: [(f32, f32); 4] = [
    (MIN_DEPTH_M, 10.0),
    (10.0, 20.0),
    (20.0, 40.0),
    (40.0, MAX_DEPTH_M),
];

/// Metrics of the ground-truth pixels in one depth band, pooled over every
/// pixel of every image (a band may be empty in one image and full in the next).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct BandMetrics {
    /// The band's nearest ground-truth depth, metres.
    pub from_m: f32,
    /// The band's farthest ground-truth depth (excluded), metres.
    pub to_m: f32,
    /// Ground-truth pixels in the band.
    pub pixels: usize,
    /// mean |d − d*| / d*.
    pub abs_rel: f64,
    /// mean (d − d*) / d*: positive when the prediction is too far.
    pub bias: f64,
    /// sqrt(mean (d − d*)²), metres.
    pub rmse: f64,
    /// Share of pixels with max(d/d*, d*/d) < 1.25.
    pub a1: f64,
}

/// Running sums behind [`BandMetrics`], one per band of [`DEPTH_BANDS_M`].
#[derive(Clone, Copy, Debug, Default)]
struct BandSums {
    pixels: usize,
    abs_rel: f64,
    bias: f64,
    squared: f64,
    a1: usize,
}

/// [`BandMetrics`] of depth maps, added one image at a time.
#[derive(Clone, Debug, Default)]
pub struct DepthBands {
    sums: [BandSums; DEPTH_BANDS_M.len()],
}

impl DepthBands {
    /// Adds the pixels of one image: `pred` and `gt` are depths of the same
    /// pixels, scored as [`Metrics::of_image`] scores them.
    pub fn add(&mut self, pred: &[f32], gt: &[f32]) {
        for (p, g) in scored_pixels(pred, gt) {
            // The bands tile the scored range, so every scored pixel has one.
            let band = DEPTH_BANDS_M
                .iter()
                .position(|&(from, to)| g >= from as f64 && g < to as f64)
                .expect("the bands cover [MIN_DEPTH_M, MAX_DEPTH_M)");
            let s = &mut self.sums[band];
            s.pixels += 1;
            s.abs_rel += (p - g).abs() / g;
            s.bias += (p - g) / g;
            s.squared += (p - g) * (p - g);
            s.a1 += ((p / g).max(g / p) < 1.25) as usize;
        }
    }

    /// The metrics of each band, near to far.
    pub fn metrics(&self) -> Vec<BandMetrics> {
        DEPTH_BANDS_M
            .iter()
            .zip(&self.sums)
            .map(|(&(from_m, to_m), s)| {
                let n = s.pixels.max(1) as f64;
                BandMetrics {
                    from_m,
                    to_m,
                    pixels: s.pixels,
                    abs_rel: s.abs_rel / n,
                    bias: s.bias / n,
                    rmse: (s.squared / n).sqrt(),
                    a1: s.a1 as f64 / n,
                }
            })
            .collect()
    }
}

/// Bilinear resize of a row-major `sw × sh` map to `dw × dh`, half-pixel
/// centres and edge clamp (OpenCV INTER_LINEAR, which Monodepth's evaluation uses).
pub fn resize_bilinear(src: &[f32], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f32> {
    let taps = |n_src: usize, n_dst: usize| -> Vec<(usize, usize, f32)> {
        (0..n_dst)
            .map(|o| {
                let x = ((o as f32 + 0.5) * n_src as f32 / n_dst as f32 - 0.5).max(0.0);
                let i0 = (x.floor() as usize).min(n_src - 1);
                let i1 = (i0 + 1).min(n_src - 1);
                (i0, i1, x - i0 as f32)
            })
            .collect()
    };
    let tx = taps(sw, dw);
    let ty = taps(sh, dh);
    let mut out = Vec::with_capacity(dw * dh);
    for &(y0, y1, fy) in &ty {
        for &(x0, x1, fx) in &tx {
            let top = src[y0 * sw + x0] * (1.0 - fx) + src[y0 * sw + x1] * fx;
            let bottom = src[y1 * sw + x0] * (1.0 - fx) + src[y1 * sw + x1] * fx;
            out.push(top * (1.0 - fy) + bottom * fy);
        }
    }
    out
}

/// Depth in metres from a disparity that is a fraction of the width `width`: B·fx/(d·W).
pub fn disparity_to_depth(disparity: f32, baseline_m: f32, fx: f32, width: usize) -> f32 {
    crate::pipeline::depth_scale(baseline_m, fx, width) / disparity
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A dataset file is unreadable.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The engine rejected a frame.
    #[error("{path}: {source}")]
    Engine {
        /// The frame.
        path: PathBuf,
        /// Why.
        source: EngineError,
    },
    /// The dataset has no ground truth to compare with.
    #[error("{root}: no frame has a ground-truth depth map (expected proj_depth/groundtruth/image_02/*.png, as `vopyd synth` writes and KITTI's depth benchmark ships)")]
    NoGroundTruth {
        /// The dataset folder.
        root: PathBuf,
    },
    /// `vopyd eval --map` asked for a map the variant does not have.
    #[error(
        "--map {map}: {variant} has no VO branch, so its final map is its only one; drop --map"
    )]
    NoSuchMap {
        /// The map asked for.
        map: &'static str,
        /// The variant's name.
        variant: &'static str,
    },
    /// A [`ceiling::Degradation::Coarser`] factor that does not divide the grid.
    #[error("1/{factor} of the {width}x{height} grid is not a whole grid; pick a factor that divides both sides")]
    CoarserThanGrid {
        /// The factor asked for.
        factor: usize,
        /// The grid's width.
        width: usize,
        /// The grid's height.
        height: usize,
    },
    /// The network needs points and a frame has none.
    #[error("{path}: no VO points file (VOPyD-Net needs one per frame)")]
    MissingPoints {
        /// The expected file.
        path: PathBuf,
    },
}

/// The result of evaluating one model on a dataset.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalReport {
    /// Mean metrics over the evaluated images.
    pub metrics: Metrics,
    /// The median over images of each image's median d/d* (pixels in
    /// range): the scale of the prediction, 1 when it is right on average.
    pub median_ratio: f64,
    /// Images with ground truth.
    pub images: usize,
    /// Images without ground truth, skipped.
    pub skipped: usize,
    /// The metrics by ground-truth depth band ([`DEPTH_BANDS_M`]), pooled
    /// over pixels: where in depth the error is.
    pub by_depth: Vec<BandMetrics>,
    /// The boundary metric on the network's grid ([`boundary`]), pooled over pixels.
    pub boundary: BoundaryMetrics,
    /// The boundary metric by ground-truth depth band, as `by_depth`.
    pub boundary_by_depth: Vec<BoundaryMetrics>,
}

/// What a predictor made of one frame, for scoring.
pub struct ScoredFrame {
    /// Depth at the ground truth's size, metres: the Eigen metrics' input.
    pub depth: Vec<f32>,
    /// Depth on the network's grid, metres: the boundary metric's input.
    pub grid: Vec<f32>,
    /// The grid's width.
    pub grid_width: usize,
    /// The grid's height.
    pub grid_height: usize,
}

/// Runs `depth_of` on every frame of `dataset` that has ground truth and
/// averages the metrics of its depth maps (at the ground truth's size).
fn evaluate_frames(
    dataset: &Dataset,
    progress: &mut dyn FnMut(),
    depth_of: &mut dyn FnMut(&Sequence, usize, &DepthMap) -> Result<ScoredFrame, EvalError>,
) -> Result<EvalReport, EvalError> {
    let mut per_image = Vec::new();
    let mut ratios = Vec::new();
    let mut bands = DepthBands::default();
    let mut boundaries = Boundaries::default();
    let mut skipped = 0;
    for seq in &dataset.sequences {
        for i in 0..seq.len() {
            progress();
            let Some(gt) = seq.gt_depth(i)? else {
                skipped += 1;
                continue;
            };
            let scored = depth_of(seq, i, &gt)?;
            let depth = &scored.depth;
            if let Some(m) = Metrics::of_image(depth, &gt.data) {
                per_image.push(m);
                ratios.extend(median_ratio(depth, &gt.data));
                bands.add(depth, &gt.data);
                let (gw, gh) = (scored.grid_width, scored.grid_height);
                let gt_grid = resize_nearest(&gt.data, gt.width, gt.height, gw, gh);
                boundaries.add(&scored.grid, &gt_grid, gw, gh);
            } else {
                skipped += 1;
            }
        }
    }
    if per_image.is_empty() {
        return Err(EvalError::NoGroundTruth {
            root: dataset.root.clone(),
        });
    }
    Ok(EvalReport {
        metrics: Metrics::mean(&per_image),
        median_ratio: median(&mut ratios).unwrap_or(f64::NAN),
        images: per_image.len(),
        skipped,
        by_depth: bands.metrics(),
        boundary: boundaries.metrics(),
        boundary_by_depth: boundaries.by_depth(),
    })
}

/// The median of `values`, reordering them; `None` if there are none.
fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// The median of d/d* over the pixels whose ground truth is in range, with
/// `pred` clamped as [`Metrics::of_image`] scores it.
fn median_ratio(pred: &[f32], gt: &[f32]) -> Option<f64> {
    let mut ratios: Vec<f64> = scored_pixels(pred, gt).map(|(p, g)| p / g).collect();
    median(&mut ratios)
}

fn frame_points(seq: &Sequence, i: usize, points: PointsSource) -> Result<Vec<Vec3>, EvalError> {
    let (path, read) = seq.points(i, points)?;
    Ok(read
        .ok_or(EvalError::MissingPoints { path })?
        .into_iter()
        .map(Vec3::from_array)
        .collect())
}

/// Evaluates `engine` on every frame of `dataset` that has ground truth.
/// `points` picks the VO points for VOPyD-Net; `progress` is called per frame.
///
/// Depth is B·fx/(d·W). `baseline_m` is the baseline the points are
/// rasterised with and the depth comes back with; `None` takes each
/// sequence's calibrated one, as training does (it rasterises every
/// sequence's points with its own rig). On a rendered set of varied rigs that
/// is the only honest choice: one baseline for all would rescale every
/// sequence whose rig differs. `Some` overrides it for every frame, as
/// `vopyd infer --baseline` does.
///
/// `point_scale` s multiplies every VO point (so its depth) by s, and the
/// prediction is divided by s before it is scored: a network that reads
/// scale from its points scores as at s = 1 (median ratio 1), one that
/// ignores them has a median ratio near 1/s.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    engine: &mut dyn Engine,
    dataset: &Dataset,
    points: PointsSource,
    post_process: bool,
    baseline_m: Option<f32>,
    point_scale: f32,
    progress: &mut dyn FnMut(),
) -> Result<EvalReport, EvalError> {
    let (shape, variant) = engine.model();
    let mut runner = FrameRunner::new();
    evaluate_frames(dataset, progress, &mut |seq, i, gt| {
        let k = seq.calib.intrinsics();
        let image = seq.left(i)?;
        let frame = frame_view(&image);
        let w = frame.width();
        let pts = network_points(seq, i, points, variant, point_scale)?;
        let baseline_m = baseline_m.unwrap_or(seq.calib.baseline as f32);
        let options = FrameOptions {
            baseline_m,
            max_depth_m: MAX_DEPTH_M * point_scale,
            post_process,
        };
        let prediction = runner
            .run(engine, &frame, &pts, PointsFrame::Camera, &k, &options)
            .map_err(|source| EvalError::Engine {
                path: seq.left_path(i).unwrap_or_default(),
                source,
            })?;
        Ok(scored_frame(
            &prediction.disparity,
            shape,
            gt,
            k.fx,
            w,
            baseline_m / point_scale,
        ))
    })
}

/// The VO points of frame `i` for `variant`, each scaled by `point_scale`
/// (none for a variant that takes no points).
fn network_points(
    seq: &Sequence,
    i: usize,
    points: PointsSource,
    variant: crate::model::Variant,
    point_scale: f32,
) -> Result<Vec<Vec3>, EvalError> {
    if !variant.uses_points() {
        return Ok(Vec::new());
    }
    let pts = frame_points(seq, i, points)?;
    Ok(pts.into_iter().map(|p| p * point_scale).collect())
}

/// A decoded left image as the engines take it.
fn frame_view(image: &image::RgbImage) -> FrameView<'_> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    FrameView::new(image.as_raw(), w, h, 3 * w, PixelFormat::Rgb8)
        .expect("decoded RGB rows fill the buffer")
}

/// A disparity map on the network's `shape` as [`evaluate_frames`] scores
/// it: depth at the ground truth's size, and on the network's grid, for an
/// image `image_width` wide with focal length `fx` and baseline `baseline_m`.
fn scored_frame(
    disparity: &[f32],
    shape: crate::model::Shape,
    gt: &DepthMap,
    fx: f32,
    image_width: usize,
    baseline_m: f32,
) -> ScoredFrame {
    let at_gt = resize_bilinear(
        disparity,
        shape.width(),
        shape.height(),
        gt.width,
        gt.height,
    );
    // Ground truth may be stored at another size than the image; fx scales with it.
    let gt_fx = fx * gt.width as f32 / image_width as f32;
    let depth = at_gt
        .iter()
        .map(|&d| disparity_to_depth(d, baseline_m, gt_fx, gt.width))
        .collect();
    // A disparity is a fraction of the width, so the image's fx and width give
    // the depth of the network's own pixels too.
    let grid = disparity
        .iter()
        .map(|&d| disparity_to_depth(d, baseline_m, fx, image_width))
        .collect();
    ScoredFrame {
        depth,
        grid,
        grid_width: shape.width(),
        grid_height: shape.height(),
    }
}

/// Which of VOPyD-Net's maps `vopyd eval --map` scores as if it were the
/// depth map: where along the network the depth edges are lost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NetworkMap {
    /// The network's output d = D + DD' (what every other command serves).
    #[default]
    Final,
    /// The base network's own disparity D (PyD-Net's, or Monodepth's in
    /// VOMonodepth), before the skip module's correction DD'.
    Base,
    /// The VO branch's densified map DD (upsampled to the network's size):
    /// what the estimator is fed beside the image.
    Densified,
}

impl NetworkMap {
    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            NetworkMap::Final => "final",
            NetworkMap::Base => "base",
            NetworkMap::Densified => "densified",
        }
    }
}

/// [`evaluate`] of one of the network's maps (`map`) instead of its output,
/// on the CPU reference `net`, without post-processing: the maps inside the
/// network exist only there. `NetworkMap::Final` scores what [`evaluate`]
/// does on a CPU engine; `point_scale` is [`evaluate`]'s. Fails with
/// [`EvalError::NoSuchMap`] for a variant without a VO branch and a map
/// other than the final one.
pub fn evaluate_network_map(
    net: &crate::cpu::CpuNet,
    dataset: &Dataset,
    points: PointsSource,
    baseline_m: Option<f32>,
    point_scale: f32,
    map: NetworkMap,
    progress: &mut dyn FnMut(),
) -> Result<EvalReport, EvalError> {
    let (shape, variant) = (net.shape(), net.weights().variant());
    if map != NetworkMap::Final && !variant.uses_points() {
        return Err(EvalError::NoSuchMap {
            map: map.name(),
            variant: variant.name(),
        });
    }
    let mut runner = FrameRunner::new();
    evaluate_frames(dataset, progress, &mut |seq, i, gt| {
        let k = seq.calib.intrinsics();
        let image = seq.left(i)?;
        let frame = frame_view(&image);
        let w = frame.width();
        let baseline_m = baseline_m.unwrap_or(seq.calib.baseline as f32);
        let pts = network_points(seq, i, points, variant, point_scale)?;
        runner
            .rasterise(
                shape,
                variant,
                &frame,
                &pts,
                PointsFrame::Camera,
                &k,
                baseline_m,
            )
            .map_err(|source| EvalError::Engine {
                path: seq.left_path(i).unwrap_or_default(),
                source,
            })?;
        let image = crate::prep::frame_to_tensor(&frame, shape);
        let out = net.forward(&image, variant.uses_points().then_some(runner.sparse()));
        let disparity = match map {
            NetworkMap::Final => out.disparity,
            NetworkMap::Base => out.pydnet_disparity,
            NetworkMap::Densified => out.densified.expect("a VO variant has DD"),
        };
        Ok(scored_frame(
            &disparity,
            shape,
            gt,
            k.fx,
            w,
            baseline_m / point_scale,
        ))
    })
}

/// How `vopyd eval --points-only` fills a dense map from the VO points alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PointsOnly {
    /// Every pixel takes the depth of the nearest point (in the image).
    Nearest,
    /// Inside the points' convex hull, inverse depth interpolated linearly
    /// over their Delaunay triangulation (exact for planes); nearest outside.
    Linear,
}

/// A dense `width × height` depth map from points at pixel positions
/// `(u, v)` with depth `z` (metres): what the points alone say, with no network.
pub fn densify_points(
    points: &[(f32, f32, f32)],
    width: usize,
    height: usize,
    mode: PointsOnly,
) -> Vec<f32> {
    let mut depth = vec![f32::NAN; width * height];
    if points.is_empty() {
        return depth;
    }
    if mode == PointsOnly::Linear {
        let sites: Vec<delaunator::Point> = points
            .iter()
            .map(|&(u, v, _)| delaunator::Point {
                x: u as f64,
                y: v as f64,
            })
            .collect();
        let triangulation = delaunator::triangulate(&sites);
        for t in triangulation.triangles.chunks_exact(3) {
            let [a, b, c] = [points[t[0]], points[t[1]], points[t[2]]];
            let det = (b.1 - c.1) * (a.0 - c.0) + (c.0 - b.0) * (a.1 - c.1);
            if det.abs() < 1e-9 {
                continue;
            }
            let span = |lo: f32, hi: f32, n: usize| {
                let lo = (lo.ceil().max(0.0) as usize).min(n);
                let hi = (hi.floor() + 1.0).clamp(0.0, n as f32) as usize;
                lo..hi.max(lo)
            };
            for y in span(a.1.min(b.1).min(c.1), a.1.max(b.1).max(c.1), height) {
                for x in span(a.0.min(b.0).min(c.0), a.0.max(b.0).max(c.0), width) {
                    let (px, py) = (x as f32, y as f32);
                    let wa = ((b.1 - c.1) * (px - c.0) + (c.0 - b.0) * (py - c.1)) / det;
                    let wb = ((c.1 - a.1) * (px - c.0) + (a.0 - c.0) * (py - c.1)) / det;
                    let wc = 1.0 - wa - wb;
                    const EDGE: f32 = -1e-4;
                    if wa >= EDGE && wb >= EDGE && wc >= EDGE {
                        let inverse = wa / a.2 + wb / b.2 + wc / c.2;
                        depth[y * width + x] = 1.0 / inverse;
                    }
                }
            }
        }
    }
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            if depth[i].is_nan() {
                let (px, py) = (x as f32, y as f32);
                let nearest = points
                    .iter()
                    .min_by(|p, q| {
                        let dp = (p.0 - px).powi(2) + (p.1 - py).powi(2);
                        let dq = (q.0 - px).powi(2) + (q.1 - py).powi(2);
                        dp.total_cmp(&dq)
                    })
                    .expect("points is not empty");
                depth[i] = nearest.2;
            }
        }
    }
    depth
}

/// The metrics of the VO points alone, densified by `mode`: at the ground
/// truth's size for the Eigen metrics, and on the `grid` a network would
/// run at for the boundary metric. The floor a network fed those points must beat.
pub fn evaluate_points_only(
    dataset: &Dataset,
    points: PointsSource,
    mode: PointsOnly,
    grid: crate::model::Shape,
    progress: &mut dyn FnMut(),
) -> Result<EvalReport, EvalError> {
    evaluate_frames(dataset, progress, &mut |seq, i, gt| {
        let k = seq.calib.intrinsics();
        let image = seq.left(i)?;
        let (iw, ih) = (image.width() as f32, image.height() as f32);
        let camera: Vec<(f32, f32, f32)> = frame_points(seq, i, points)?
            .into_iter()
            .filter(|p| p.z > 1e-3 && p.is_finite())
            .map(|p| (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy, p.z))
            .collect();
        // `shift` is 0.5 for pixel-centre scaling; the ground-truth size keeps the
        // corner scaling its figures were made with.
        let project = |w: usize, h: usize, shift: f32| -> Vec<(f32, f32, f32)> {
            let (sx, sy) = (w as f32 / iw, h as f32 / ih);
            camera
                .iter()
                .map(|&(u, v, z)| ((u + shift) * sx - shift, (v + shift) * sy - shift, z))
                .filter(|&(u, v, _)| {
                    u >= -0.5 && v >= -0.5 && u < w as f32 - 0.5 && v < h as f32 - 0.5
                })
                .collect()
        };
        let at_gt = project(gt.width, gt.height, 0.0);
        let (gw, gh) = (grid.width(), grid.height());
        let on_grid = project(gw, gh, 0.5);
        if at_gt.is_empty() || on_grid.is_empty() {
            let (path, _) = seq.points(i, points)?;
            return Err(EvalError::MissingPoints { path });
        }
        Ok(ScoredFrame {
            depth: densify_points(&at_gt, gt.width, gt.height, mode),
            grid: densify_points(&on_grid, gw, gh, mode),
            grid_width: gw,
            grid_height: gh,
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_bands_by_hand() {
        // gt 5 and 8 m (near), 15 m, nothing in 20–40 m, 50 m; 0 and 90 m ignored.
        let gt = [5.0, 8.0, 15.0, 50.0, 0.0, 90.0];
        let pred = [6.0, 8.0, 12.0, 100.0, 3.0, 3.0];
        let mut bands = DepthBands::default();
        bands.add(&pred, &gt);
        let b = bands.metrics();
        assert_eq!(b.len(), 4);
        assert_eq!(
            b.iter().map(|b| b.pixels).collect::<Vec<_>>(),
            vec![2, 1, 0, 1]
        );
        // Near: |6 − 5|/5 = 0.2 and 0; bias +0.2 and 0; errors 1 and 0 m; 6/5 < 1.25 both.
        assert!((b[0].abs_rel - 0.1).abs() < 1e-12);
        assert!((b[0].bias - 0.1).abs() < 1e-12);
        assert!((b[0].rmse - (0.5f64).sqrt()).abs() < 1e-12);
        assert!((b[0].a1 - 1.0).abs() < 1e-12);
        // 15 m predicted 12: −0.2, 3 m, 15/12 = 1.25 is not < 1.25.
        assert!((b[1].bias + 0.2).abs() < 1e-12);
        assert!((b[1].rmse - 3.0).abs() < 1e-12);
        assert_eq!(b[1].a1, 0.0);
        // An empty band reports zeros, not NaN.
        assert_eq!((b[2].abs_rel, b[2].rmse), (0.0, 0.0));
        // 100 m is scored at the 80 m cap: (80 − 50)/50 = 0.6.
        assert!((b[3].abs_rel - 0.6).abs() < 1e-12);
        assert!((b[3].rmse - 30.0).abs() < 1e-12);
    }

    #[test]
    fn metrics_of_a_small_array_by_hand() {
        // gt 10, 20, 40 m (and one invalid 0 and one beyond 80 m, both ignored);
        // pred 12, 20, 30 m.
        let gt = [10.0, 20.0, 40.0, 0.0, 90.0];
        let pred = [12.0, 20.0, 30.0, 5.0, 5.0];
        let m = Metrics::of_image(&pred, &gt).unwrap();
        // abs rel = (0.2 + 0 + 0.25) / 3
        assert!((m.abs_rel - 0.15).abs() < 1e-12);
        // sq rel = (4/10 + 0 + 100/40) / 3 = 2.9 / 3
        assert!((m.sq_rel - 2.9 / 3.0).abs() < 1e-12);
        // rmse = sqrt((4 + 0 + 100) / 3)
        assert!((m.rmse - (104.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let l = [(12.0f64 / 10.0).ln(), 0.0, (30.0f64 / 40.0).ln()];
        let rmse_log = ((l[0] * l[0] + l[2] * l[2]) / 3.0).sqrt();
        assert!((m.rmse_log - rmse_log).abs() < 1e-12);
        // ratios 1.2, 1.0, 1.333: a1 = 2/3, a2 = a3 = 1
        assert!((m.a1 - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((m.a2, m.a3), (1.0, 1.0));
    }

    #[test]
    fn predictions_are_clamped_to_the_evaluated_range() {
        let m = Metrics::of_image(&[1000.0, 0.0], &[40.0, 40.0]).unwrap();
        // 1000 → 80 (ratio 2), 0 → 1e-3 (ratio 4e4): neither within 1.25³.
        assert_eq!(m.a3, 0.0);
        assert!((m.abs_rel - (40.0 / 40.0 + (40.0 - 1e-3) / 40.0) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn no_valid_ground_truth_gives_none() {
        assert!(Metrics::of_image(&[1.0, 2.0], &[0.0, 100.0]).is_none());
    }

    #[test]
    fn mean_over_images() {
        let a = Metrics {
            abs_rel: 0.1,
            a1: 1.0,
            ..Metrics::default()
        };
        let b = Metrics {
            abs_rel: 0.3,
            a1: 0.5,
            ..Metrics::default()
        };
        let m = Metrics::mean(&[a, b]);
        assert!((m.abs_rel - 0.2).abs() < 1e-12);
        assert!((m.a1 - 0.75).abs() < 1e-12);
    }

    #[test]
    fn resize_matches_hand_values() {
        // 2×1 → 4×1: half-pixel centres give 1, 1.25, 1.75, 2.
        let out = resize_bilinear(&[1.0, 2.0], 2, 1, 4, 1);
        assert_eq!(out, vec![1.0, 1.25, 1.75, 2.0]);
        // Same size is the identity.
        let src = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(resize_bilinear(&src, 3, 2, 3, 2), src.to_vec());
    }

    #[test]
    fn depth_from_width_fraction() {
        // 0.54 m baseline, fx 720 px, d = 0.1 of a 1242-px width = 124.2 px → 3.13 m.
        let z = disparity_to_depth(0.1, 0.54, 720.0, 1242);
        assert!((z - 0.54 * 720.0 / 124.2).abs() < 1e-5);
    }

    #[test]
    fn linear_points_only_is_exact_on_a_plane_and_nearest_outside_the_hull() {
        // A plane seen by the camera has inverse depth affine in the image:
        // 1/z = 0.1 + 0.01·u + 0.02·v. Four corners of a square, plus its centre.
        let inv = |u: f32, v: f32| 0.1 + 0.01 * u + 0.02 * v;
        let pts: Vec<(f32, f32, f32)> =
            [(1.0, 1.0), (7.0, 1.0), (1.0, 5.0), (7.0, 5.0), (4.0, 3.0)]
                .iter()
                .map(|&(u, v)| (u, v, 1.0 / inv(u, v)))
                .collect();
        let (w, h) = (10, 8);
        let d = densify_points(&pts, w, h, PointsOnly::Linear);
        for y in 1..=5 {
            for x in 1..=7 {
                let want = 1.0 / inv(x as f32, y as f32);
                let got = d[y * w + x];
                assert!(
                    (got - want).abs() < 1e-4 * want,
                    "({x},{y}): {got} vs {want}"
                );
            }
        }
        // Outside the hull: the nearest point's depth. (9, 7) is nearest (7, 5).
        assert_eq!(d[7 * w + 9], pts[3].2);
        assert_eq!(d[0], pts[0].2);
        // Nearest everywhere: (3, 3) is nearest the centre (4, 3).
        let n = densify_points(&pts, w, h, PointsOnly::Nearest);
        assert_eq!(n[3 * w + 3], pts[4].2);
        assert_eq!(n[w + 1], pts[0].2);
        // Two points: no triangle, so nearest everywhere.
        let two = densify_points(&pts[..2], w, h, PointsOnly::Linear);
        assert_eq!(two[3 * w + 2], pts[0].2);
        assert_eq!(two[3 * w + 6], pts[1].2);
    }
}
