//! Synthetic stereo driving sequences with exact ground-truth depth and
//! simulated visual-odometry points, written in the KITTI raw layout.
//!
//! No KITTI download is possible here, so training data is rendered: a
//! procedural street ([`street`]) is ray cast ([`render`]) from a stereo
//! rig driving along it ([`rig`]); the left view's depth and corner points
//! give the ground truth and the VO points ([`vo`]); [`writer`] stores them
//! the way [`crate::dataset`] (and any KITTI tool) reads them.
//!
//! Output is byte-identical for a seed on every platform: all randomness is
//! hashed from (seed, sequence, frame, pixel), geometry is plain f64
//! arithmetic, and transcendental functions come from `libm`.

pub mod figure;
pub mod math;
pub mod render;
pub mod rig;
pub mod rng;
pub mod scene;
pub mod shadow;
pub mod street;
pub mod texture;
pub mod vo;
pub mod writer;

use math::{Pose, V3};
use render::{View, ViewSpec};
use rig::{Intrinsics, Trajectory, BASELINE};
use std::path::{Path, PathBuf};
use street::Street;
use vo::{VoParams, VoPoint};

/// What can go wrong while writing a synthetic dataset.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A file or folder could not be written.
    #[error("cannot write {path}: {source} (check that the output folder is writable and the disk has space)")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A PNG could not be encoded.
    #[error("cannot encode PNG {path}: {source}")]
    Png {
        /// The file.
        path: PathBuf,
        /// Why.
        source: image::ImageError,
    },
    /// The configuration cannot be rendered.
    #[error("invalid synth configuration: {0}")]
    Config(String),
}

/// Everything that determines a synthetic dataset.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SynthConfig {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Number of sequences.
    pub sequences: u64,
    /// Frames per sequence.
    pub frames: u64,
    /// Seed of everything random.
    pub seed: u64,
    /// Anti-aliasing samples per pixel.
    pub samples: u32,
    /// Stereo baseline in metres.
    pub baseline: f64,
    /// VO point simulation.
    pub vo: VoParams,
}

impl SynthConfig {
    /// Defaults for a frame size: one sequence of 10 frames, seed 0,
    /// 4 samples, KITTI baseline, default VO parameters for the size.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            sequences: 1,
            frames: 10,
            seed: 0,
            samples: 4,
            baseline: BASELINE,
            vo: VoParams::for_size(width, height),
        }
    }

    /// The rectified intrinsics of both cameras.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::kitti_like(self.width, self.height)
    }

    fn check(&self) -> Result<(), SynthError> {
        if self.width < 16 || self.height < 16 || self.width > 16384 || self.height > 16384 {
            return Err(SynthError::Config(format!(
                "size {}x{} is outside 16..16384 pixels per side",
                self.width, self.height
            )));
        }
        if self.samples == 0 || self.samples > 1024 {
            return Err(SynthError::Config(format!(
                "samples must be 1..=1024, got {}",
                self.samples
            )));
        }
        if self.baseline.is_nan() || self.baseline <= 0.0 {
            return Err(SynthError::Config("baseline must be positive".into()));
        }
        Ok(())
    }
}

/// The folder name of sequence `seq`.
pub fn sequence_name(seq: u64) -> String {
    format!("seq_{seq:04}")
}

/// One rendered frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Left view with ground-truth depth.
    pub left: View,
    /// Right view (no depth).
    pub right: View,
    /// Simulated stereo VO points, left camera frame.
    pub stereo: Vec<VoPoint>,
    /// Simulated monocular VO points, left camera frame, scale-drifted.
    pub mono: Vec<VoPoint>,
    /// Monocular scale factor applied to this frame's mono points.
    pub mono_scale: f64,
    /// Left camera-to-world pose, world = the first frame's camera.
    pub pose: Pose,
}

/// Renders the frames of one sequence.
#[derive(Clone, Debug)]
pub struct SequenceRenderer {
    /// The configuration.
    pub config: SynthConfig,
    /// Sequence number.
    pub seq: u64,
    /// The street.
    pub street: Street,
    /// The vehicle's path.
    pub path: Trajectory,
    origin_inv: Pose,
}

impl SequenceRenderer {
    /// Lays out sequence `seq` of `config`.
    pub fn new(config: &SynthConfig, seq: u64) -> Self {
        let probe = Trajectory::generate(config.seed, seq, 0.0);
        let length = config.frames as f64 * probe.speed + 250.0;
        let street = Street::generate(config.seed, seq, length);
        let path = Trajectory::generate(config.seed, seq, street.lane_x);
        let origin_inv = path.pose(0).inverse();
        Self {
            config: config.clone(),
            seq,
            street,
            path,
            origin_inv,
        }
    }

    /// Left camera-to-world pose of `frame`, world = the first frame's
    /// camera. Frame 0 is exactly the identity, as in KITTI's poses files
    /// (R·Rᵀ would leave rounding residue).
    pub fn world_pose(&self, frame: u64) -> Pose {
        if frame == 0 {
            Pose::IDENTITY
        } else {
            self.origin_inv.then_after(&self.path.pose(frame))
        }
    }

    /// Renders frame `frame`: both views, depth and VO points.
    pub fn render(&self, frame: u64) -> Frame {
        let c = &self.config;
        let k = c.intrinsics();
        let scene = self.street.scene_at(frame);
        let pose = self.path.pose(frame);
        let spec = |pose: Pose, view: u64, depth: bool| ViewSpec {
            pose,
            intr: k,
            samples: c.samples,
            seed: [c.seed, self.seq, frame, view],
            depth,
        };
        // Shadows are cast onto what the camera can see: the street's
        // width and up to 130 m ahead, beyond which fog hides them.
        let shadow = shadow::ShadowMap::build(
            &scene,
            V3::new(-50.0, -40.0, pose.t.z - 10.0),
            V3::new(50.0, rig::CAMERA_HEIGHT + 0.5, pose.t.z + 130.0),
        );
        let (left, right) = rayon::join(
            || render::render_lit(&scene, &spec(pose, 2, true), Some(&shadow)),
            || {
                let right = rig::right_of(&pose, c.baseline);
                render::render_lit(&scene, &spec(right, 3, false), Some(&shadow))
            },
        );
        let (stereo, mono) = vo::simulate(
            &left.rgb,
            &left.depth,
            &k,
            c.baseline,
            &c.vo,
            c.seed,
            self.seq,
            frame,
        );
        Frame {
            left,
            right,
            stereo,
            mono,
            mono_scale: vo::mono_scale(c.seed, self.seq, frame, c.vo.mono_scale_drift),
            pose: self.world_pose(frame),
        }
    }

    /// The left camera-to-world poses of all frames, world = first camera.
    pub fn poses(&self) -> Vec<Pose> {
        (0..self.config.frames)
            .map(|f| self.world_pose(f))
            .collect()
    }
}

/// Writes one frame's files under the sequence folder `dir`.
pub fn write_frame(dir: &Path, frame_no: u64, fr: &Frame, seq: u64) -> Result<(), SynthError> {
    let name = format!("{frame_no:010}");
    let (w, h) = (fr.left.width, fr.left.height);
    let jobs: [Box<dyn Fn() -> Result<(), SynthError> + Sync>; 3] = [
        Box::new(|| {
            writer::write_rgb_png(
                &dir.join("image_02/data").join(format!("{name}.png")),
                &fr.left.rgb,
                w,
                h,
            )
        }),
        Box::new(|| {
            writer::write_rgb_png(
                &dir.join("image_03/data").join(format!("{name}.png")),
                &fr.right.rgb,
                w,
                h,
            )
        }),
        Box::new(|| {
            writer::write_depth_png(
                &dir.join("proj_depth/groundtruth/image_02")
                    .join(format!("{name}.png")),
                &fr.left.depth,
                w,
                h,
            )
        }),
    ];
    use rayon::prelude::*;
    jobs.par_iter()
        .map(|j| j())
        .collect::<Result<Vec<()>, _>>()?;
    let frame_desc = format!("sequence {} frame {frame_no}", sequence_name(seq));
    writer::write_file(
        &dir.join("vo_stereo").join(format!("{name}.txt")),
        writer::points_text(
            &format!(
                "vopyd synth: simulated stereo VO points, {frame_desc}\nx y z in metres, left camera frame (x right, y down, z forward)"
            ),
            &fr.stereo,
        )
        .as_bytes(),
    )?;
    writer::write_file(
        &dir.join("vo_mono").join(format!("{name}.txt")),
        writer::points_text(
            &format!(
                "vopyd synth: simulated monocular VO points, {frame_desc}\nx y z in metres, left camera frame (x right, y down, z forward)\nscale {:.6}",
                fr.mono_scale
            ),
            &fr.mono,
        )
        .as_bytes(),
    )
}

/// Renders and writes the whole dataset under `out`, calling `on_frame`
/// after each frame (for a progress bar).
pub fn generate(
    config: &SynthConfig,
    out: &Path,
    on_frame: &mut dyn FnMut(),
) -> Result<(), SynthError> {
    config.check()?;
    let json =
        serde_json::to_string_pretty(config).map_err(|e| SynthError::Config(e.to_string()))?;
    writer::write_file(&out.join("synth_config.json"), json.as_bytes())?;
    let k = config.intrinsics();
    for seq in 0..config.sequences {
        let dir = out.join(sequence_name(seq));
        let r = SequenceRenderer::new(config, seq);
        writer::write_file(
            &dir.join("calib_cam_to_cam.txt"),
            writer::calib_text(&k, config.baseline).as_bytes(),
        )?;
        writer::write_file(
            &dir.join("poses.txt"),
            writer::poses_text(&r.poses()).as_bytes(),
        )?;
        for f in 0..config.frames {
            let fr = r.render(f);
            write_frame(&dir, f, &fr, seq)?;
            on_frame();
        }
    }
    Ok(())
}
