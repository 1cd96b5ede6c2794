//! The normative constants of PyD-Net and VOPyD-Net, the fixed input shape,
//! and the weights contract (tensor names and shapes) as read off the
//! network's [`Graph`], which is the one description of the topology.

use super::graph::Graph;
use std::fmt;

/// Output channels of the six encoder levels, k = 1..6.
pub const ENCODER_CHANNELS: [usize; 6] = [16, 32, 64, 96, 128, 192];
/// Output channels of the four 3×3 convolutions of every decoder level.
pub const DECODER_CHANNELS: [usize; 4] = [96, 64, 32, 8];
/// Channels of the estimator output that are upsampled into the next level.
pub const UP_CHANNELS: usize = 8;
/// Kernel sizes of the five sparsity-invariant convolutions.
pub const SPARSE_KERNELS: [usize; 5] = [9, 5, 3, 3, 1];
/// Output channels of the five sparsity-invariant convolutions.
pub const SPARSE_CHANNELS: [usize; 5] = [16, 16, 16, 16, 1];
/// Monodepth-ResNet50's four encoder groups: bottleneck width n (the group
/// ends with 4n channels) and blocks.
pub const RESNET_GROUPS: [(usize, usize); 4] = [(64, 3), (128, 4), (256, 6), (512, 3)];
/// Output channels of Monodepth's decoder levels 6..1 (upconv and iconv alike).
pub const RESNET_DECODER_CHANNELS: [usize; 6] = [512, 256, 128, 64, 32, 16];
/// The α of the ELU activation (Monodepth uses PyTorch's default).
pub const ELU_ALPHA: f32 = 1.0;
/// Slope of the leaky ReLU used throughout PyD-Net.
pub const LEAKY_SLOPE: f32 = 0.2;
/// PyD-Net's disparity is `DISPARITY_SCALE · sigmoid(·)`, a fraction of the width.
pub const DISPARITY_SCALE: f32 = 0.3;
/// Input shapes must be multiples of this (six stride-2 levels, and a half-resolution sparse input).
pub const SHAPE_MULTIPLE: usize = 64;
/// Default network input height.
pub const DEFAULT_HEIGHT: usize = 256;
/// Default network input width.
pub const DEFAULT_WIDTH: usize = 512;
/// Default stereo baseline of the training rig, in metres (KITTI).
pub const DEFAULT_BASELINE_M: f32 = 0.54;

/// Which network a weights file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Variant {
    /// Plain PyD-Net on the RGB image (3 input channels).
    PydNet,
    /// PyD-Net with the sparse autoencoder in front and the skip module after (4 input channels).
    VopydNet,
    /// Monodepth's ResNet50 model (Godard et al. 2017) on the RGB image (3 input channels).
    Monodepth,
    /// Monodepth-ResNet50 fed concat(image, DD), with VOPyD-Net's autoencoder
    /// (at full resolution) and skip module (4 input channels).
    VoMonodepth,
}

impl Variant {
    /// Every variant, in the order of docs/model.md.
    pub const ALL: [Variant; 4] = [
        Variant::PydNet,
        Variant::VopydNet,
        Variant::Monodepth,
        Variant::VoMonodepth,
    ];

    /// The name used on the command line and in weights metadata.
    pub fn name(self) -> &'static str {
        match self {
            Variant::PydNet => "pydnet",
            Variant::VopydNet => "vopydnet",
            Variant::Monodepth => "monodepth",
            Variant::VoMonodepth => "vomonodepth",
        }
    }

    /// The paper's name of the method.
    pub fn title(self) -> &'static str {
        match self {
            Variant::PydNet => "PyD-Net",
            Variant::VopydNet => "VOPyD-Net",
            Variant::Monodepth => "Monodepth-ResNet50",
            Variant::VoMonodepth => "VOMonodepth-ResNet50",
        }
    }

    /// Parses a variant's [`name`](Variant::name).
    pub fn parse(name: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == name)
    }

    /// Whether this variant consumes VO points.
    pub fn uses_points(self) -> bool {
        matches!(self, Variant::VopydNet | Variant::VoMonodepth)
    }

    /// Whether the depth network is Monodepth's ResNet50 (else PyD-Net).
    pub fn is_resnet(self) -> bool {
        matches!(self, Variant::Monodepth | Variant::VoMonodepth)
    }

    /// Input channels of the first encoder convolution (RGB, plus DD for the VO variants).
    pub fn input_channels(self) -> usize {
        3 + self.uses_points() as usize
    }

    /// The level the sparse input SD is rasterised at: 1 (H/2 × W/2) for
    /// VOPyD-Net, whose autoencoder runs at half resolution, 0 (H × W) for
    /// VOMonodepth, as the paper has it. Meaningless for variants without points.
    pub fn sparse_level(self) -> usize {
        match self {
            Variant::VoMonodepth => 0,
            _ => 1,
        }
    }

    /// The names [`parse`](Variant::parse) accepts, for error messages.
    pub fn expected() -> String {
        let names: Vec<String> = Variant::ALL
            .iter()
            .map(|v| format!("{:?}", v.name()))
            .collect();
        names.join(", ")
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Variant::parse(s).ok_or_else(|| {
            format!(
                "unknown variant {s:?}: expected one of {}",
                Variant::expected()
            )
        })
    }
}

/// Config files name the variant as `model.variant = "vopydnet"`.
impl<'de> serde::Deserialize<'de> for Variant {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

/// The largest height or width a [`Shape`] may have: far above any camera
/// the network is meant for, and small enough that every buffer size and
/// every `u32` dispatch size derived from it fits.
pub const MAX_SIDE: usize = 4096;

/// A shape that the network cannot run at.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ShapeError {
    /// Height or width not a positive multiple of 64.
    #[error("network shape {height}x{width} is invalid: height and width must be positive multiples of {SHAPE_MULTIPLE} (e.g. 256x512 or 128x256)")]
    NotMultiple {
        /// Requested height.
        height: usize,
        /// Requested width.
        width: usize,
    },
    /// Height or width above [`MAX_SIDE`].
    #[error(
        "network shape {height}x{width} is too large: height and width must be at most {MAX_SIDE}"
    )]
    TooLarge {
        /// Requested height.
        height: usize,
        /// Requested width.
        width: usize,
    },
    /// Text that is not `HxW`.
    #[error("cannot read network size {0:?}: write it as HEIGHTxWIDTH, e.g. 256x512")]
    Unparsable(String),
}

/// The fixed network input shape H×W, validated at construction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Shape {
    height: usize,
    width: usize,
}

impl Shape {
    /// Validates that both dimensions are positive multiples of 64, at most [`MAX_SIDE`].
    pub fn new(height: usize, width: usize) -> Result<Shape, ShapeError> {
        if height == 0
            || width == 0
            || !height.is_multiple_of(SHAPE_MULTIPLE)
            || !width.is_multiple_of(SHAPE_MULTIPLE)
        {
            return Err(ShapeError::NotMultiple { height, width });
        }
        if height > MAX_SIDE || width > MAX_SIDE {
            return Err(ShapeError::TooLarge { height, width });
        }
        Ok(Shape { height, width })
    }

    /// Parses `HxW` (for example `256x512`).
    pub fn parse(text: &str) -> Result<Shape, ShapeError> {
        let (h, w) = text
            .split_once(['x', 'X'])
            .ok_or_else(|| ShapeError::Unparsable(text.to_string()))?;
        let h = h
            .trim()
            .parse()
            .map_err(|_| ShapeError::Unparsable(text.to_string()))?;
        let w = w
            .trim()
            .parse()
            .map_err(|_| ShapeError::Unparsable(text.to_string()))?;
        Shape::new(h, w)
    }

    /// Network input height H.
    pub fn height(self) -> usize {
        self.height
    }

    /// Network input width W.
    pub fn width(self) -> usize {
        self.width
    }

    /// Height and width at encoder level `k` (k = 0 is the input, k = 1 half resolution).
    pub fn level(self, k: usize) -> (usize, usize) {
        (self.height >> k, self.width >> k)
    }

    /// Height and width of `variant`'s sparse input SD.
    pub fn sparse(self, variant: Variant) -> (usize, usize) {
        self.level(variant.sparse_level())
    }

    /// Pixels at full resolution.
    pub fn pixels(self) -> usize {
        self.height * self.width
    }
}

impl Default for Shape {
    fn default() -> Self {
        Shape {
            height: DEFAULT_HEIGHT,
            width: DEFAULT_WIDTH,
        }
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.height, self.width)
    }
}

/// One parameter tensor that a weights file must hold.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// Full name, for example `encoder.1.a.weight`.
    pub name: String,
    /// Expected shape.
    pub shape: Vec<usize>,
}

/// What a convolution-like layer computes, for MAC counting and backends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerKind {
    /// Dense convolution, `[out, in, k, k]`.
    Conv {
        /// Square kernel size.
        kernel: usize,
        /// Stride in both directions.
        stride: usize,
    },
    /// Sparsity-invariant convolution (Uhrig et al. 2017), stride 1.
    SparseConv {
        /// Square kernel size.
        kernel: usize,
    },
    /// 2×2 stride-2 transposed convolution, weight `[in, out, 2, 2]`.
    ConvTranspose2x2,
}

/// One layer with its parameters and the spatial size of its output.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerSpec {
    /// Parameter prefix: the weight is `{prefix}.weight`, the bias `{prefix}.bias`.
    pub prefix: String,
    /// Operation.
    pub kind: LayerKind,
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Downsampling factor of the output relative to the network input (1 = H×W).
    pub output_factor: usize,
}

impl LayerKind {
    /// Shape of the weight tensor of a layer from `cin` to `cout` channels.
    pub fn weight_shape(self, cin: usize, cout: usize) -> Vec<usize> {
        match self {
            LayerKind::Conv { kernel, .. } | LayerKind::SparseConv { kernel } => {
                vec![cout, cin, kernel, kernel]
            }
            LayerKind::ConvTranspose2x2 => vec![cin, cout, 2, 2],
        }
    }

    /// Multiply-accumulates per output pixel: the weights, and for a sparse
    /// convolution also the k×k count of its mask.
    pub fn macs_per_pixel(self, cin: usize, cout: usize) -> u64 {
        (match self {
            LayerKind::Conv { kernel, .. } => cout * cin * kernel * kernel,
            LayerKind::SparseConv { kernel } => (cout * cin + 1) * kernel * kernel,
            // Each output pixel receives exactly one input pixel's contribution per input channel.
            LayerKind::ConvTranspose2x2 => cout * cin,
        }) as u64
    }
}

impl LayerSpec {
    /// Shape of the weight tensor.
    pub fn weight_shape(&self) -> Vec<usize> {
        self.kind.weight_shape(self.in_channels, self.out_channels)
    }

    /// Number of parameters, bias included.
    pub fn parameters(&self) -> usize {
        self.weight_shape().iter().product::<usize>() + self.out_channels
    }

    /// Multiply-accumulates for one image at `shape`.
    pub fn macs(&self, shape: Shape) -> u64 {
        let out_pixels = (shape.pixels() / (self.output_factor * self.output_factor)) as u64;
        out_pixels
            * self
                .kind
                .macs_per_pixel(self.in_channels, self.out_channels)
    }
}

/// Input channels of decoder level `k`'s first convolution: the encoder
/// features, plus the upsampled estimator of level k+1 below the top level.
pub fn decoder_input_channels(k: usize) -> usize {
    ENCODER_CHANNELS[k - 1] + if k == 6 { 0 } else { UP_CHANNELS }
}

/// Every layer of the variant, in execution order: the parameters of
/// [`Graph`], which is where the topology is written down. The layer list
/// does not depend on the shape; the graph is built at the default one.
pub fn layers(variant: Variant) -> Vec<LayerSpec> {
    let shape = Shape::default();
    let graph = Graph::new(variant, shape);
    graph
        .params()
        .iter()
        .map(|p| LayerSpec {
            prefix: p.prefix.clone(),
            kind: p.kind,
            in_channels: p.in_channels,
            out_channels: p.out_channels,
            output_factor: shape.height() / graph.node(p.node).shape.height,
        })
        .collect()
}

/// Every tensor a weights file of this variant holds, weights before biases.
pub fn tensor_specs(variant: Variant) -> Vec<TensorSpec> {
    Graph::new(variant, Shape::default())
        .params()
        .iter()
        .flat_map(|p| {
            [
                TensorSpec {
                    name: p.weight.clone(),
                    shape: p.weight_shape(),
                },
                TensorSpec {
                    name: p.bias.clone(),
                    shape: vec![p.out_channels],
                },
            ]
        })
        .collect()
}

/// Total parameters of the variant.
pub fn parameter_count(variant: Variant) -> usize {
    Graph::new(variant, Shape::default()).parameter_count()
}

/// Multiply-accumulates of one forward pass of one image at `shape`: the
/// convolutions, with the sparse convolutions' mask counts (the elementwise
/// work of normalisation, activations and upsampling is not counted).
pub fn macs(variant: Variant, shape: Shape) -> u64 {
    Graph::new(variant, shape).macs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_match_the_original_checkpoint() {
        assert_eq!(tensor_specs(Variant::PydNet).len(), 82);
        assert_eq!(parameter_count(Variant::PydNet), 1_971_624);
        assert_eq!(tensor_specs(Variant::VopydNet).len(), 102);
        assert_eq!(parameter_count(Variant::VopydNet), 1_987_786);
    }

    #[test]
    fn level_one_decoder_dominates_macs() {
        let shape = Shape::default();
        let total = macs(Variant::PydNet, shape) as f64;
        let level1: u64 = layers(Variant::PydNet)
            .iter()
            .filter(|l| l.prefix.starts_with("decoder.1."))
            .map(|l| l.macs(shape))
            .sum();
        // Hand count: 32768 px × (96·216 + 64·864 + 32·576 + 8·288) = 3,170,893,824.
        assert_eq!(level1, 3_170_893_824);
        assert!((level1 as f64 / total - 0.65).abs() < 0.01);
    }

    #[test]
    fn variants_parse_their_names_and_place_their_sparse_input() {
        for v in Variant::ALL {
            assert_eq!(Variant::parse(v.name()), Some(v));
            assert_eq!(v.name().parse::<Variant>(), Ok(v));
        }
        let err = "resnet".parse::<Variant>().unwrap_err();
        assert!(err.contains("\"vomonodepth\""), "{err}");
        let s = Shape::new(128, 256).unwrap();
        assert_eq!(s.sparse(Variant::VopydNet), (64, 128));
        assert_eq!(s.sparse(Variant::VoMonodepth), (128, 256));
        assert_eq!(Variant::ALL.map(|v| v.input_channels()), [3, 4, 3, 4]);
        assert_eq!(parameter_count(Variant::Monodepth), 58_452_008);
        assert_eq!(tensor_specs(Variant::VoMonodepth).len(), 2 * 91);
    }

    #[test]
    fn shapes_must_be_multiples_of_64() {
        assert!(Shape::new(256, 512).is_ok());
        assert!(Shape::new(128, 256).is_ok());
        assert_eq!(
            Shape::new(250, 512),
            Err(ShapeError::NotMultiple {
                height: 250,
                width: 512
            })
        );
        assert!(Shape::new(0, 64).is_err());
        assert_eq!(
            Shape::parse("128x256").unwrap(),
            Shape::new(128, 256).unwrap()
        );
        assert!(matches!(
            Shape::parse("128-256"),
            Err(ShapeError::Unparsable(_))
        ));
        assert!(matches!(
            Shape::parse("96x256"),
            Err(ShapeError::NotMultiple { .. })
        ));
    }
}
