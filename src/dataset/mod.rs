//! Reader of stereo driving datasets in the KITTI raw layout, as written by
//! `vopyd synth` and as KITTI ships them.
//!
//! Two arrangements are recognised under a root folder:
//! - `vopyd synth`: `ROOT/SEQ/{image_02,image_03}/data/NNNNNNNNNN.png` with
//!   `calib_cam_to_cam.txt`, `poses.txt`,
//!   `proj_depth/groundtruth/image_02/`, `vo_stereo/` and `vo_mono/` inside
//!   each sequence folder;
//! - KITTI raw: `ROOT/DATE/DATE_drive_NNNN_sync/...` with
//!   `calib_cam_to_cam.txt` in the date folder. The depth maps of KITTI's
//!   depth benchmark and any points files are used when they are put into
//!   the drive folder under the same names, or found in KITTI's separate
//!   depth tree with [`Dataset::with_depth_root`]; KITTI leaves the first
//!   and last frames of a drive without depth, which is why depth is
//!   optional.
//!
//! The root may also be a sequence folder itself, or a date folder.

mod error;
mod files;

pub use error::DatasetError;
pub use files::{
    parse_depth_png, read_calib, read_depth_png, read_points, read_poses, read_rgb, Calib, DepthMap,
};

use error::io;
use std::path::{Path, PathBuf};

/// Name of the calibration file.
pub const CALIB_FILE: &str = "calib_cam_to_cam.txt";

/// One drive: its frames and where their files are.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Folder name relative to the dataset root (`seq_0000`,
    /// `2011_09_26/2011_09_26_drive_0001_sync`).
    pub name: String,
    /// The sequence folder.
    pub dir: PathBuf,
    /// Calibration of the colour stereo pair.
    pub calib: Calib,
    /// The calibration file it came from.
    pub calib_path: PathBuf,
    /// Frame numbers (from the file names), ascending.
    pub frames: Vec<u64>,
    /// File name of each frame's left image; the right image has the same
    /// name, and depth and points files the same stem, whatever the number
    /// of digits.
    pub files: Vec<String>,
    /// Camera-to-world poses by frame number, if the folder has `poses.txt`.
    pub poses: Option<Vec<[f64; 12]>>,
    /// Folder of the ground-truth depth PNGs (normally
    /// `proj_depth/groundtruth/image_02` inside the sequence).
    pub depth_dir: PathBuf,
}

fn is_seq_dir(dir: &Path) -> bool {
    dir.join("image_02").join("data").is_dir()
}

fn sorted_subdirs(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io(dir))? {
        let p = e.map_err(io(dir))?.path();
        if p.is_dir() {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

impl Sequence {
    /// Opens the sequence folder `dir`; `name` is how to call it. The
    /// calibration is looked for in `dir`, then in its parent (KITTI's date
    /// folder).
    pub fn open(dir: &Path, name: String) -> Result<Self, DatasetError> {
        let tried = vec![
            dir.join(CALIB_FILE),
            dir.parent().map(|p| p.join(CALIB_FILE)).unwrap_or_default(),
        ];
        let calib_path = tried.iter().find(|p| p.is_file()).cloned().ok_or_else(|| {
            DatasetError::MissingCalib {
                seq: dir.to_path_buf(),
                tried: tried.clone(),
            }
        })?;
        let calib = read_calib(&calib_path)?;
        let data = dir.join("image_02").join("data");
        let mut found: Vec<(u64, String)> = Vec::new();
        for e in std::fs::read_dir(&data).map_err(io(&data))? {
            let p = e.map_err(io(&data))?.path();
            let (Some(stem), Some(x)) = (
                p.file_stem().and_then(|s| s.to_str()),
                p.extension().and_then(|s| s.to_str()),
            ) else {
                continue;
            };
            let x = x.to_ascii_lowercase();
            if !matches!(x.as_str(), "png" | "jpg" | "jpeg") {
                continue;
            }
            if let (Ok(n), Some(file)) =
                (stem.parse::<u64>(), p.file_name().and_then(|s| s.to_str()))
            {
                found.push((n, file.to_string()));
            }
        }
        // Sorted by number, then name, so a stray duplicate (0001.png next to
        // 0001.jpg) has a fixed place; the first of them is kept.
        found.sort();
        found.dedup_by_key(|f| f.0);
        let (frames, files) = found.into_iter().unzip();
        let poses_path = dir.join("poses.txt");
        let poses = if poses_path.is_file() {
            Some(read_poses(&poses_path)?)
        } else {
            None
        };
        Ok(Self {
            name,
            dir: dir.to_path_buf(),
            calib,
            calib_path,
            frames,
            files,
            poses,
            depth_dir: dir.join("proj_depth/groundtruth/image_02"),
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the sequence has no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    fn frame_no(&self, index: usize) -> Result<u64, DatasetError> {
        self.frames
            .get(index)
            .copied()
            .ok_or_else(|| DatasetError::FrameOutOfRange {
                seq: self.dir.clone(),
                index,
                len: self.frames.len(),
            })
    }

    fn file(&self, index: usize) -> Result<&str, DatasetError> {
        self.frame_no(index)?;
        Ok(&self.files[index])
    }

    fn path(&self, index: usize, sub: &str, ext: &str) -> Result<PathBuf, DatasetError> {
        let file = self.file(index)?;
        let stem = file.rsplit_once('.').map_or(file, |(s, _)| s);
        Ok(self.dir.join(sub).join(format!("{stem}.{ext}")))
    }

    /// Path of the left image of frame `index` (an index into `frames`).
    pub fn left_path(&self, index: usize) -> Result<PathBuf, DatasetError> {
        Ok(self.dir.join("image_02/data").join(self.file(index)?))
    }

    /// Path of the right image.
    pub fn right_path(&self, index: usize) -> Result<PathBuf, DatasetError> {
        Ok(self.dir.join("image_03/data").join(self.file(index)?))
    }

    /// Path of the ground-truth depth PNG of the left image.
    pub fn depth_path(&self, index: usize) -> Result<PathBuf, DatasetError> {
        let file = self.file(index)?;
        let stem = file.rsplit_once('.').map_or(file, |(s, _)| s);
        Ok(self.depth_dir.join(format!("{stem}.png")))
    }

    /// Path of the stereo VO points file.
    pub fn vo_stereo_path(&self, index: usize) -> Result<PathBuf, DatasetError> {
        self.path(index, "vo_stereo", "txt")
    }

    /// Path of the monocular VO points file.
    pub fn vo_mono_path(&self, index: usize) -> Result<PathBuf, DatasetError> {
        self.path(index, "vo_mono", "txt")
    }

    /// The left image.
    pub fn left(&self, index: usize) -> Result<image::RgbImage, DatasetError> {
        read_rgb(&self.left_path(index)?)
    }

    /// The right image.
    pub fn right(&self, index: usize) -> Result<image::RgbImage, DatasetError> {
        read_rgb(&self.right_path(index)?)
    }

    /// Ground-truth depth of the left image, `None` if the frame has none.
    pub fn gt_depth(&self, index: usize) -> Result<Option<DepthMap>, DatasetError> {
        let p = self.depth_path(index)?;
        if p.is_file() {
            read_depth_png(&p).map(Some)
        } else {
            Ok(None)
        }
    }

    /// Stereo VO points of the frame, `None` if there is no file.
    pub fn vo_stereo(&self, index: usize) -> Result<Option<Vec<[f32; 3]>>, DatasetError> {
        let p = self.vo_stereo_path(index)?;
        if p.is_file() {
            read_points(&p).map(Some)
        } else {
            Ok(None)
        }
    }

    /// Monocular VO points of the frame, `None` if there is no file.
    pub fn vo_mono(&self, index: usize) -> Result<Option<Vec<[f32; 3]>>, DatasetError> {
        let p = self.vo_mono_path(index)?;
        if p.is_file() {
            read_points(&p).map(Some)
        } else {
            Ok(None)
        }
    }

    /// Camera-to-world pose (3×4 by rows) of the frame, if known. Line k of
    /// `poses.txt` belongs to frame number k, as in KITTI odometry.
    pub fn pose(&self, index: usize) -> Option<[f64; 12]> {
        let n = self.frame_no(index).ok()? as usize;
        self.poses.as_ref()?.get(n).copied()
    }
}

/// All sequences found under a root folder.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The folder opened.
    pub root: PathBuf,
    /// Sequences, sorted by name.
    pub sequences: Vec<Sequence>,
}

impl Dataset {
    /// Finds the sequences under `root` (see the module documentation).
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        if !root.is_dir() {
            return Err(DatasetError::Io {
                path: root.to_path_buf(),
                reason: std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder"),
            });
        }
        let mut sequences = Vec::new();
        if is_seq_dir(root) {
            let name = root
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| ".".into());
            sequences.push(Sequence::open(root, name)?);
        } else {
            for d in sorted_subdirs(root)? {
                let top = d
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned();
                if is_seq_dir(&d) {
                    sequences.push(Sequence::open(&d, top)?);
                    continue;
                }
                for dd in sorted_subdirs(&d)? {
                    if is_seq_dir(&dd) {
                        let sub = dd.file_name().unwrap_or_default().to_string_lossy();
                        sequences.push(Sequence::open(&dd, format!("{top}/{sub}"))?);
                    }
                }
            }
        }
        if sequences.is_empty() {
            return Err(DatasetError::NoSequences {
                root: root.to_path_buf(),
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
            sequences,
        })
    }

    /// Takes ground-truth depth from KITTI's separate depth tree
    /// (`data_depth_annotated`): for each sequence whose drive folder name
    /// appears as `ROOT/DRIVE`, `ROOT/train/DRIVE` or `ROOT/val/DRIVE` with
    /// `proj_depth/groundtruth/image_02` inside, depth is read from there.
    /// Sequences without a match keep their own depth folder.
    pub fn with_depth_root(mut self, depth_root: &Path) -> Self {
        for s in &mut self.sequences {
            let Some(drive) = s.dir.file_name() else {
                continue;
            };
            for split in ["", "train", "val"] {
                let d = depth_root
                    .join(split)
                    .join(drive)
                    .join("proj_depth/groundtruth/image_02");
                if d.is_dir() {
                    s.depth_dir = d;
                    break;
                }
            }
        }
        self
    }

    /// Total number of frames over all sequences.
    pub fn frame_count(&self) -> usize {
        self.sequences.iter().map(Sequence::len).sum()
    }
}

/// Which VO points feed the network: the paper trains on stereo VO, then fine-tunes on monocular VO.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointsSource {
    /// `vo_stereo/`: dense, metric stereo-VO points.
    Stereo,
    /// `vo_mono/`: sparse monocular-VO points with scale drift.
    Mono,
}

impl PointsSource {
    /// The dataset folder name.
    pub fn folder(self) -> &'static str {
        match self {
            PointsSource::Stereo => "vo_stereo",
            PointsSource::Mono => "vo_mono",
        }
    }
}

/// A frame's VO points file and its points (`None`: no file), from [`Sequence::points`].
pub type FramePoints = (PathBuf, Option<Vec<[f32; 3]>>);

impl Sequence {
    /// The frame's points of `source` and the file they come from (`None`: no file).
    pub fn points(&self, index: usize, source: PointsSource) -> Result<FramePoints, DatasetError> {
        Ok(match source {
            PointsSource::Stereo => (self.vo_stereo_path(index)?, self.vo_stereo(index)?),
            PointsSource::Mono => (self.vo_mono_path(index)?, self.vo_mono(index)?),
        })
    }
}
