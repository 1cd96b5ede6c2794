//! Pieces that several subcommands share: loading inputs and building engines.

use anyhow::{bail, Context, Result};
use glam::{Mat4, Vec3};
use std::path::{Path, PathBuf};
use vopyd::engine::{Backend, Engine, Precision};
use vopyd::engines::EngineSpec;
use vopyd::model::{Shape, Weights};
use vopyd::prep::{parse_points, FrameView, Intrinsics, PixelFormat, PointsFrame};

/// Network size flags shared by commands that build an engine.
#[derive(clap::Args, Clone, Debug)]
pub struct EngineArgs {
    /// Backend that runs the network (auto: a real GPU if Vulkan has one, else cpu).
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// Fixed network input size HEIGHTxWIDTH (multiples of 64)
    /// [default: the size the weights were trained at, else 256x512].
    #[arg(long, value_parser = parse_shape)]
    pub size: Option<Shape>,
    /// Precision (the cpu backend is fp32 only).
    #[arg(long, value_enum, default_value = "auto")]
    pub precision: Precision,
    /// Vulkan device index from `vopyd devices` (gpu backend; default: the best GPU).
    #[arg(long)]
    pub device: Option<usize>,
    /// Edge refinement, on by default: an image-guided weighted median of
    /// the network's disparity, which turns its blurred depth edges into
    /// steps where the image changes (docs/training.md, "Edge refinement").
    /// Given, a command that cannot refine (eval --points-only, --map)
    /// refuses instead of scoring without it.
    #[arg(long, overrides_with = "no_refine_edges")]
    pub refine_edges: bool,
    /// The network's map as it is, without edge refinement: a few ms less
    /// a frame on a GPU, about half the frame on the CPU engine.
    #[arg(long, overrides_with = "refine_edges")]
    pub no_refine_edges: bool,
}

impl EngineArgs {
    /// The engine the flags ask for.
    pub fn spec(&self) -> EngineSpec {
        EngineSpec {
            backend: self.backend,
            precision: self.precision,
            device: self.device,
            shape: self.size,
            profile: false,
            conv_family: None,
            fp32_products: false,
            refine_edges: self.refines(),
        }
    }

    /// Whether the network's map is refined: unless `--no-refine-edges`.
    pub fn refines(&self) -> bool {
        !self.no_refine_edges
    }
}

/// What runs after the network, for a log line: "", " with PP", " with
/// edge refinement" or both.
pub fn post_steps(post_process: bool, refine_edges: bool) -> &'static str {
    match (post_process, refine_edges) {
        (false, false) => "",
        (true, false) => " with PP",
        (false, true) => " with edge refinement",
        (true, true) => " with PP and edge refinement",
    }
}

/// clap parser for `HxW`.
pub fn parse_shape(text: &str) -> Result<Shape, String> {
    Shape::parse(text).map_err(|e| e.to_string())
}

/// Loads weights, with the error chain naming the file.
pub fn load_weights(path: &Path) -> Result<Weights> {
    Ok(Weights::load(path)?)
}

/// Builds the engine the flags ask for.
pub fn build_engine(args: &EngineArgs, weights: Weights) -> Result<Box<dyn Engine>> {
    Ok(vopyd::engines::build(&args.spec(), weights)?)
}

/// A decoded image file as packed RGB8.
pub struct ImageFile {
    /// Packed RGB rows.
    pub rgb: Vec<u8>,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

impl ImageFile {
    /// Decodes a PNG or JPEG file.
    pub fn open(path: &Path) -> Result<ImageFile> {
        let img =
            image::open(path).with_context(|| format!("cannot read image {}", path.display()))?;
        Ok(ImageFile::from_image(img))
    }

    /// Decodes PNG or JPEG bytes.
    pub fn decode(bytes: &[u8], origin: &str) -> Result<ImageFile> {
        let img = image::load_from_memory(bytes)
            .with_context(|| format!("cannot decode image {origin}"))?;
        Ok(ImageFile::from_image(img))
    }

    fn from_image(img: image::DynamicImage) -> ImageFile {
        let rgb = img.to_rgb8();
        ImageFile {
            width: rgb.width() as usize,
            height: rgb.height() as usize,
            rgb: rgb.into_raw(),
        }
    }

    /// Borrows the pixels as a frame.
    pub fn view(&self) -> FrameView<'_> {
        FrameView::new(
            &self.rgb,
            self.width,
            self.height,
            self.width * 3,
            PixelFormat::Rgb8,
        )
        .expect("a decoded RGB image always fills its rows")
    }
}

/// Reads a points file (`x y z` per line).
pub fn read_points(path: &Path) -> Result<Vec<Vec3>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read points file {}", path.display()))?;
    Ok(parse_points(&text, &path.display().to_string())?)
}

/// Reads a world-to-camera pose: 16 numbers (4×4) or 12 (3×4, KITTI style), row-major.
pub fn read_pose(path: &Path) -> Result<Mat4> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read pose file {}", path.display()))?;
    let values: Vec<f32> = text
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .flat_map(|l| l.split(|c: char| c == ',' || c.is_whitespace()))
        .filter(|f| !f.is_empty())
        .map(|f| {
            f.parse::<f32>()
                .with_context(|| format!("{}: {f:?} is not a number", path.display()))
        })
        .collect::<Result<_>>()?;
    let rows = match values.len() {
        16 => values,
        12 => [&values[..], &[0.0, 0.0, 0.0, 1.0]].concat(),
        n => bail!(
            "{}: a pose is 16 numbers (4x4) or 12 (3x4) row-major, found {n}",
            path.display()
        ),
    };
    if rows.iter().any(|v| !v.is_finite()) {
        bail!("{}: the pose holds a non-finite value", path.display());
    }
    // glam is column-major; the file is row-major.
    Ok(Mat4::from_cols_array(&rows.try_into().expect("16 values")).transpose())
}

/// Points frame from an optional pose file.
pub fn points_frame(pose: Option<&PathBuf>) -> Result<PointsFrame> {
    Ok(match pose {
        Some(p) => PointsFrame::World(read_pose(p)?),
        None => PointsFrame::Camera,
    })
}

/// clap parser for `FX,FY,CX,CY`.
pub fn parse_intrinsics(text: &str) -> Result<Intrinsics, String> {
    Intrinsics::parse(text)
}

/// Which VO points of a dataset to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PointsArg {
    /// `vo_stereo/`: stereo VO (dense, metric).
    #[value(name = "vo_stereo")]
    VoStereo,
    /// `vo_mono/`: monocular VO (sparse, scale drift).
    #[value(name = "vo_mono")]
    VoMono,
}

impl PointsArg {
    /// The flag's spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            PointsArg::VoStereo => "vo_stereo",
            PointsArg::VoMono => "vo_mono",
        }
    }
}

impl From<PointsArg> for vopyd::dataset::PointsSource {
    fn from(p: PointsArg) -> Self {
        match p {
            PointsArg::VoStereo => vopyd::dataset::PointsSource::Stereo,
            PointsArg::VoMono => vopyd::dataset::PointsSource::Mono,
        }
    }
}
