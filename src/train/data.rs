//! Training samples: stereo pairs and VO points read from a dataset, resized
//! to the training size once and held in memory, then augmented per batch.

use super::loss::BatchTensors;
use super::net::tensor4;
use crate::cpu::ops::flip_horizontal as flipped;
pub use crate::dataset::PointsSource;
use crate::dataset::{Dataset, DatasetError, Sequence};
use crate::model::Shape;
use crate::prep::{self, FrameView, PixelFormat, PointsFrame};
use burn::prelude::Device;
use glam::Vec3;
use half::f16;
use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Why training data could not be loaded; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum TrainDataError {
    /// A dataset file could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A frame has no points file.
    #[error("{path}: no VO points file for this frame (every training frame needs one; run `vopyd synth` or write x y z lines from your VO)")]
    MissingPoints {
        /// The expected file.
        path: PathBuf,
    },
    /// A points file has no usable point.
    #[error("{path}: no VO point lands in the image (the file is empty or every point is behind the camera or outside it)")]
    EmptyPoints {
        /// The file.
        path: PathBuf,
    },
    /// The right image's size differs from the left one's.
    #[error("{path}: right image is {found:?} but the left one is {expected:?}; the stereo pair must be rectified to one size")]
    SizeMismatch {
        /// The right image.
        path: PathBuf,
        /// The left image's (width, height).
        expected: (u32, u32),
        /// The right image's.
        found: (u32, u32),
    },
    /// A frame has no ground-truth depth, and the run supervises with it.
    #[error("{path}: no ground-truth depth for this frame; --supervision gt and both need it for every training frame, in {folder} (as `vopyd synth` writes it)")]
    MissingGroundTruth {
        /// The expected file.
        path: PathBuf,
        /// The folder it is missing from.
        folder: PathBuf,
    },
    /// There is nothing to train on.
    #[error("{root}: the dataset has no frames")]
    Empty {
        /// The dataset folder.
        root: PathBuf,
    },
}

/// One stereo frame at the training size, kept compact: a training set
/// holds thousands of them in memory. 3,000 frames at 256×512 took 13 GB as
/// f32 images and dense SD maps, so two runs did not fit side by side in
/// 24 GB. The images are kept in f16 (its 11-bit mantissa is finer than the
/// 8-bit frames they come from) and the SD maps as their few hundred
/// non-zero cells; the accessors give them back as f32 for a batch.
pub struct Sample {
    left: Vec<f16>,
    right: Vec<f16>,
    sparse_half: [SparseGrid; 2],
    sparse_full: [SparseGrid; 2],
    /// The left view's ground-truth disparity on the H × W grid (a fraction
    /// of the width, 0 where there is none), when it was loaded
    /// ([`TrainSet::load_with_gt`]).
    pub gt: Option<Vec<f32>>,
}

impl Sample {
    /// Left image `3 × H × W` in [0, 1].
    pub fn left(&self) -> Vec<f32> {
        widen(&self.left)
    }

    /// Right image `3 × H × W` in [0, 1].
    pub fn right(&self) -> Vec<f32> {
        widen(&self.right)
    }

    /// SD_L (`side` 0) or SD_R (1) on the network's H/2 × W/2 grid.
    pub fn sparse_half(&self, side: usize) -> Vec<f32> {
        self.sparse_half[side].to_dense()
    }

    /// SD_L (`side` 0) or SD_R (1) on the H × W grid.
    pub fn sparse_full(&self, side: usize) -> Vec<f32> {
        self.sparse_full[side].to_dense()
    }
}

fn narrow(values: &[f32]) -> Vec<f16> {
    values.iter().map(|&v| f16::from_f32(v)).collect()
}

fn widen(values: &[f16]) -> Vec<f32> {
    values.iter().map(|v| v.to_f32()).collect()
}

/// A map that is zero but for a few cells (rasterised VO points), stored as
/// those cells.
#[derive(Clone, Debug, PartialEq)]
struct SparseGrid {
    len: usize,
    cells: Vec<(u32, f32)>,
}

impl SparseGrid {
    fn from_dense(dense: &[f32]) -> SparseGrid {
        SparseGrid {
            len: dense.len(),
            cells: dense
                .iter()
                .enumerate()
                .filter(|(_, &v)| v != 0.0)
                .map(|(i, &v)| (i as u32, v))
                .collect(),
        }
    }

    fn to_dense(&self) -> Vec<f32> {
        let mut dense = vec![0.0; self.len];
        for &(i, v) in &self.cells {
            dense[i as usize] = v;
        }
        dense
    }
}

/// All samples of a dataset at one size.
pub struct TrainSet {
    /// The training size.
    pub shape: Shape,
    /// The baseline the trained weights record as their default (metres):
    /// [`reference_baseline`] of the sequences.
    pub baseline_m: f32,
    /// The frames.
    pub samples: Vec<Sample>,
}

/// The ground-truth depth of frame `index` as disparity on the training grid.
///
/// d = B·fx/(z·W) with the sequence's own rig, the image's fx and width, as
/// `vopyd eval` converts (a ground truth stored at another size has fx scaled
/// with its width, which gives the same fraction). Only depths in the range
/// eval scores count. The map is resized nearest, centres aligned, as the
/// boundary metric resizes it: an average would invent depths between an
/// object and what is behind it, which are the edges this term is for.
fn load_gt(
    seq: &Sequence,
    index: usize,
    image_width: usize,
    shape: Shape,
) -> Result<Vec<f32>, TrainDataError> {
    let depth = seq.gt_depth(index)?.ok_or_else(|| {
        let path = seq.depth_path(index).unwrap_or_default();
        TrainDataError::MissingGroundTruth {
            folder: path.parent().map(Path::to_path_buf).unwrap_or_default(),
            path,
        }
    })?;
    let scale = seq.calib.baseline as f32 * seq.calib.intrinsics().fx / image_width as f32;
    let (w, h) = (shape.width(), shape.height());
    let nearest = |o: usize, n_src: usize, n_dst: usize| {
        (((o as f64 + 0.5) * n_src as f64 / n_dst as f64) as usize).min(n_src - 1)
    };
    let columns: Vec<usize> = (0..w).map(|x| nearest(x, depth.width, w)).collect();
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = nearest(y, depth.height, h);
        out.extend(columns.iter().map(|&x| {
            let z = depth.at(x, row);
            if z > crate::eval::MIN_DEPTH_M && z < crate::eval::MAX_DEPTH_M {
                scale / z
            } else {
                0.0
            }
        }));
    }
    Ok(out)
}

fn load_sample(
    seq: &Sequence,
    index: usize,
    shape: Shape,
    points: PointsSource,
    with_gt: bool,
) -> Result<Sample, TrainDataError> {
    let left = seq.left(index)?;
    let right = seq.right(index)?;
    if left.dimensions() != right.dimensions() {
        return Err(TrainDataError::SizeMismatch {
            path: seq.right_path(index)?,
            expected: left.dimensions(),
            found: right.dimensions(),
        });
    }
    let (w, h) = (left.width() as usize, left.height() as usize);
    let tensor = |img: &image::RgbImage| {
        let view = FrameView::new(img.as_raw(), w, h, 3 * w, PixelFormat::Rgb8)
            .expect("decoded RGB rows fill the buffer");
        prep::frame_to_tensor(&view, shape)
    };
    let (path, read) = seq.points(index, points)?;
    let pts = read.ok_or_else(|| TrainDataError::MissingPoints { path: path.clone() })?;
    let k = seq.calib.intrinsics();
    let baseline = seq.calib.baseline as f32;
    let left_pts: Vec<Vec3> = pts.iter().map(|p| Vec3::from_array(*p)).collect();
    // The right camera sits `baseline` to the right of the left one, same rectified intrinsics.
    let right_pts: Vec<Vec3> = left_pts
        .iter()
        .map(|p| *p - Vec3::new(baseline, 0.0, 0.0))
        .collect();
    let raster = |pts: &[Vec3], gh: usize, gw: usize| {
        let mut grid = Vec::new();
        let stats = prep::rasterize(
            pts,
            PointsFrame::Camera,
            &k,
            w,
            h,
            gh,
            gw,
            baseline,
            &mut grid,
        );
        (grid, stats.used)
    };
    let (gh, gw) = shape.level(1);
    let (half_l, used) = raster(&left_pts, gh, gw);
    if used == 0 {
        return Err(TrainDataError::EmptyPoints { path });
    }
    let (half_r, _) = raster(&right_pts, gh, gw);
    let (full_l, _) = raster(&left_pts, shape.height(), shape.width());
    let (full_r, _) = raster(&right_pts, shape.height(), shape.width());
    let gt = if with_gt {
        Some(load_gt(seq, index, w, shape)?)
    } else {
        None
    };
    Ok(Sample {
        left: narrow(&tensor(&left)),
        right: narrow(&tensor(&right)),
        sparse_half: [
            SparseGrid::from_dense(&half_l),
            SparseGrid::from_dense(&half_r),
        ],
        sparse_full: [
            SparseGrid::from_dense(&full_l),
            SparseGrid::from_dense(&full_r),
        ],
        gt,
    })
}

/// The median of the sequences' stereo baselines (the lower middle one of an
/// even count), in metres.
///
/// Every sample is rasterised and supervised with its own rig, so the
/// network learns each rig's true disparity; the baseline a model records is
/// only the default that `infer`, `serve` and `demo` convert with when the
/// user gives none. On one rig that is the rig's. On `synth --variety` data
/// most streets keep KITTI's rig, so the median is KITTI's 0.54 m, where the
/// first sequence's could be anything the draw gave (2 m, say, which made
/// every depth 3.7× too far).
pub fn reference_baseline(baselines: impl Iterator<Item = f64>) -> f32 {
    let mut all: Vec<f64> = baselines.collect();
    all.sort_by(f64::total_cmp);
    all.get(all.len().saturating_sub(1) / 2)
        .copied()
        .unwrap_or(0.0) as f32
}

impl TrainSet {
    /// Reads every frame of `dataset` at `shape`, in parallel; `progress` is called once per frame.
    pub fn load(
        dataset: &Dataset,
        shape: Shape,
        points: PointsSource,
        progress: &(dyn Fn() + Sync),
    ) -> Result<TrainSet, TrainDataError> {
        TrainSet::load_frames(dataset, shape, points, false, progress)
    }

    /// [`TrainSet::load`], with every frame's ground truth as disparity
    /// (for `--supervision gt` and `both`); a frame without it is an error.
    pub fn load_with_gt(
        dataset: &Dataset,
        shape: Shape,
        points: PointsSource,
        progress: &(dyn Fn() + Sync),
    ) -> Result<TrainSet, TrainDataError> {
        TrainSet::load_frames(dataset, shape, points, true, progress)
    }

    /// Whether every frame has its ground truth loaded.
    pub fn has_gt(&self) -> bool {
        self.samples.iter().all(|s| s.gt.is_some())
    }

    fn load_frames(
        dataset: &Dataset,
        shape: Shape,
        points: PointsSource,
        with_gt: bool,
        progress: &(dyn Fn() + Sync),
    ) -> Result<TrainSet, TrainDataError> {
        let frames: Vec<(&Sequence, usize)> = dataset
            .sequences
            .iter()
            .flat_map(|s| (0..s.len()).map(move |i| (s, i)))
            .collect();
        if frames.is_empty() {
            return Err(TrainDataError::Empty {
                root: dataset.root.clone(),
            });
        }
        let samples = frames
            .par_iter()
            .map(|&(seq, i)| {
                let s = load_sample(seq, i, shape, points, with_gt);
                progress();
                s
            })
            .collect::<Result<Vec<_>, _>>()?;
        // Each frame passed through f32 buffers twice its kept size on the
        // way; glibc keeps what they freed, and the set looked twice its size
        // to the OS (4.1 GB for 1,200 frames at 256x512, 3.2 GB after this).
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: malloc_trim only returns free heap pages to the OS.
        unsafe {
            libc::malloc_trim(0);
        }
        Ok(TrainSet {
            shape,
            baseline_m: reference_baseline(dataset.sequences.iter().map(|s| s.calib.baseline)),
            samples,
        })
    }

    /// The order of samples in `epoch`: a permutation fixed by `seed` and the epoch alone,
    /// so a resumed run sees the same batches.
    pub fn epoch_order(&self, seed: u64, epoch: usize) -> Vec<usize> {
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut order: Vec<usize> = (0..self.samples.len()).collect();
        for i in (1..order.len()).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            order.swap(i, j);
        }
        order
    }
}

/// Monodepth's augmentation of one sample, each part with probability 1/2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augment {
    /// Mirror both views and swap them (the left image becomes the mirrored right one).
    pub flip: bool,
    /// Gamma in [0.8, 1.2] (1 = none).
    pub gamma: f32,
    /// Brightness factor in [0.5, 2.0].
    pub brightness: f32,
    /// Per-channel colour factors in [0.8, 1.2].
    pub colour: [f32; 3],
}

impl Augment {
    /// No change.
    pub const NONE: Augment = Augment {
        flip: false,
        gamma: 1.0,
        brightness: 1.0,
        colour: [1.0; 3],
    };

    /// Draws one augmentation.
    pub fn draw(rng: &mut ChaCha8Rng) -> Augment {
        let mut unit = || (rng.next_u32() >> 8) as f32 / (1u32 << 24) as f32;
        let mut a = Augment::NONE;
        if unit() < 0.5 {
            a.flip = true;
        }
        if unit() < 0.5 {
            a.gamma = 0.8 + 0.4 * unit();
        }
        if unit() < 0.5 {
            a.brightness = 0.5 + 1.5 * unit();
        }
        if unit() < 0.5 {
            a.colour = [0.8 + 0.4 * unit(), 0.8 + 0.4 * unit(), 0.8 + 0.4 * unit()];
        }
        a
    }

    fn colour_in_place(&self, image: &mut [f32]) {
        let plane = image.len() / 3;
        for (c, chunk) in image.chunks_mut(plane).enumerate() {
            let factor = self.brightness * self.colour[c];
            for v in chunk {
                *v = (v.powf(self.gamma) * factor).clamp(0.0, 1.0);
            }
        }
    }
}

/// A sample's network inputs after augmentation: (left, right, [SD_L, SD_R]
/// at half size, [SD_L, SD_R] at full size).
pub type AugmentedViews = (Vec<f32>, Vec<f32>, [Vec<f32>; 2], [Vec<f32>; 2]);

/// Applies `aug` to a sample.
pub fn augmented(s: &Sample, aug: &Augment, shape: Shape) -> AugmentedViews {
    let w = shape.width();
    let (mut left, mut right, half, full) = if aug.flip {
        (
            flipped(&s.right(), w),
            flipped(&s.left(), w),
            [
                flipped(&s.sparse_half(1), w / 2),
                flipped(&s.sparse_half(0), w / 2),
            ],
            [flipped(&s.sparse_full(1), w), flipped(&s.sparse_full(0), w)],
        )
    } else {
        (
            s.left(),
            s.right(),
            [s.sparse_half(0), s.sparse_half(1)],
            [s.sparse_full(0), s.sparse_full(1)],
        )
    };
    if *aug != Augment::NONE {
        aug.colour_in_place(&mut left);
        aug.colour_in_place(&mut right);
    }
    (left, right, half, full)
}

/// The ground truth of a sample after `aug`, as `[gt_L, gt_R]` on the H × W
/// grid (`None` if the sample has none).
///
/// The rendered ground truth is the left camera's. Flipped, the mirrored left
/// image is the new right view, so its mirrored ground truth supervises d^R,
/// and the new left view (the mirrored right image) has none: every sample
/// supervises one side, and no side is given another camera's depth.
pub fn augmented_gt(s: &Sample, aug: &Augment, shape: Shape) -> Option<[Vec<f32>; 2]> {
    let gt = s.gt.as_ref()?;
    let none = vec![0.0; gt.len()];
    Some(if aug.flip {
        [none, flipped(gt, shape.width())]
    } else {
        [gt.clone(), none]
    })
}

/// Stacks samples (augmented by `augments`, one each) into device tensors.
pub fn batch(
    set: &TrainSet,
    indices: &[usize],
    augments: &[Augment],
    device: &Device,
) -> BatchTensors {
    let shape = set.shape;
    let (h, w) = (shape.height(), shape.width());
    let b = indices.len();
    let mut left = Vec::with_capacity(b * 3 * h * w);
    let mut right = Vec::with_capacity(b * 3 * h * w);
    let mut half = Vec::with_capacity(b * 2 * h * w / 4);
    let mut full = Vec::with_capacity(b * 2 * h * w);
    let with_gt = indices.iter().all(|&i| set.samples[i].gt.is_some());
    let mut gt = Vec::with_capacity(if with_gt { b * 2 * h * w } else { 0 });
    for (&i, aug) in indices.iter().zip(augments) {
        let (l, r, sh, sf) = augmented(&set.samples[i], aug, shape);
        left.extend(l);
        right.extend(r);
        half.extend(sh.concat());
        full.extend(sf.concat());
        if with_gt {
            gt.extend(
                augmented_gt(&set.samples[i], aug, shape)
                    .expect("checked above")
                    .concat(),
            );
        }
    }
    BatchTensors {
        left: tensor4(left, [b, 3, h, w], device),
        right: tensor4(right, [b, 3, h, w], device),
        sparse_half: tensor4(half, [b, 2, h / 2, w / 2], device),
        sparse_full: tensor4(full, [b, 2, h, w], device),
        gt: with_gt.then(|| tensor4(gt, [b, 2, h, w], device)),
    }
}

#[cfg(test)]
mod tests {
    use super::{narrow, reference_baseline, widen, SparseGrid};

    #[test]
    fn a_sparse_grid_gives_back_the_dense_map() {
        let mut dense = vec![0.0f32; 32 * 64];
        for (i, v) in [(0, 0.25), (17, 1e-4), (700, -0.5), (32 * 64 - 1, 0.3)] {
            dense[i] = v;
        }
        let grid = SparseGrid::from_dense(&dense);
        assert_eq!(grid.cells.len(), 4, "only the non-zero cells are kept");
        assert_eq!(grid.to_dense(), dense);
        assert_eq!(SparseGrid::from_dense(&[0.0; 8]).to_dense(), vec![0.0; 8]);
    }

    #[test]
    fn images_kept_in_f16_are_within_a_tenth_of_an_8_bit_step() {
        // Every 8-bit level, and values between them as bilinear resizing makes.
        let values: Vec<f32> = (0..=2550).map(|i| i as f32 / 2550.0).collect();
        let back = widen(&narrow(&values));
        let worst = values
            .iter()
            .zip(&back)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // f16 has 11 significant bits: at most 2^-12 off in [0.5, 1].
        assert!(worst <= 1.0 / 4096.0, "{worst}");
        assert!(worst < 0.1 / 255.0, "{worst}");
    }

    #[test]
    fn the_reference_baseline_is_the_median_rig_not_the_first() {
        // A varied set whose first sequence drew a 2 m rig: KITTI's 0.54 m is the middle.
        let drawn = [1.98, 0.54, 0.35, 0.54, 3.1];
        assert_eq!(reference_baseline(drawn.into_iter()), 0.54);
        // Even counts take the lower middle one: [0.3, 0.5, 0.7, 0.9] → 0.5.
        assert_eq!(reference_baseline([0.9, 0.3, 0.7, 0.5].into_iter()), 0.5);
        assert_eq!(reference_baseline([0.54].into_iter()), 0.54);
    }
}
