//! `vopyd serve --config FILE`: the TOML configuration, read strictly so that
//! a typo is an error naming the key rather than a silently ignored setting.

pub use super::ros::{Invalid, OutputSize};
use crate::engine::{check_precision, Backend, Precision};
use crate::engines::EngineSpec;
use crate::model::spec::{MAX_SIDE, SHAPE_MULTIPLE};
use crate::model::{Shape, Variant, Weights};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why. A message field, not a `source()`: a chain printed with `{:#}` (as
        /// `vopyd` prints errors) would otherwise say it twice.
        reason: std::io::Error,
    },
    /// Not TOML, an unknown key, or a value of the wrong type (the message shows the line).
    #[error("config {origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// toml's message, with the offending key and line.
        message: String,
    },
    /// A key holds a value out of range.
    #[error("config key {key}: {message}")]
    Value {
        /// Dotted key, e.g. `model.height`.
        key: &'static str,
        /// What is wrong and what would be right.
        message: String,
    },
}

/// The whole file. Every section and key is optional; missing ones take the documented defaults.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[model]`.
    pub model: ModelConfig,
    /// `[engine]`.
    pub engine: EngineConfig,
    /// `[service]`.
    pub service: ServiceConfig,
}

/// `[model]`: the network and its conversion to metres.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Weights file (safetensors); absent: the shipped trained model of `variant`,
    /// embedded in the binary.
    pub weights: Option<PathBuf>,
    /// Variant served when `weights` is absent: `vopydnet` or `pydnet`.
    pub variant: Variant,
    /// Serve seeded, untrained stand-in weights of `variant` instead of the
    /// shipped model (right speed, meaningless depth: for load tests only).
    pub seeded: bool,
    /// Stereo baseline in metres; absent: the weights' own `baseline_m`.
    pub baseline_m: Option<f32>,
    /// Network input height, a multiple of 64; absent: the size the weights were trained at.
    pub height: Option<usize>,
    /// Network input width, a multiple of 64; absent: the size the weights were trained at.
    pub width: Option<usize>,
    /// Depth cap in metres.
    pub max_depth_m: f32,
}

impl Default for ModelConfig {
    fn default() -> ModelConfig {
        ModelConfig {
            weights: None,
            variant: Variant::VopydNet,
            seeded: false,
            baseline_m: None,
            height: None,
            width: None,
            max_depth_m: 80.0,
        }
    }
}

/// `[engine]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EngineConfig {
    /// Backend.
    pub backend: Backend,
    /// Precision.
    pub precision: Precision,
    /// GPU index.
    pub device: u32,
    /// Flip post-processing (two passes per frame).
    pub post_processing: bool,
    /// Edge refinement (`crate::post::guided`) with its default
    /// parameters, after post-processing; on unless the config says
    /// `refine_edges = false`.
    pub refine_edges: bool,
}

impl Default for EngineConfig {
    fn default() -> Self {
        EngineConfig {
            backend: Backend::default(),
            precision: Precision::default(),
            device: 0,
            post_processing: false,
            refine_edges: true,
        }
    }
}

/// What the depth service carries.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Output {
    /// Depth in metres.
    #[default]
    Depth,
    /// Disparity as a fraction of the width; `depth = depth_scale / disparity`.
    Disparity,
}

/// `[service]`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// Prefix of the service names (`NAME/frames`, `NAME/depth`).
    pub name: String,
    /// Depth or disparity.
    pub output: Output,
    /// Largest frame payload accepted, bytes.
    pub max_frame_bytes: u64,
    /// Most VO points per frame, at most [`crate::ipc::MAX_POINTS_LIMIT`].
    pub max_points: u32,
    /// Frames the server keeps while busy; older ones are overwritten (and counted as dropped).
    pub queue: usize,
    /// Seconds between stats log lines and stats file updates.
    pub stats_interval_s: f64,
    /// Where the stats are written; absent: [`crate::service::stats::default_stats_path`].
    pub stats_file: Option<PathBuf>,
    /// The map's grid: `network` (as computed) or `camera` (the frame's size,
    /// nearest-neighbour with half-pixel centres; docs/ipc.md).
    pub output_size: OutputSize,
    /// Pixels without a usable depth: `clamp` (max depth) or `nan` (NaN
    /// without an estimate, +Inf beyond max depth, as REP 118).
    pub invalid: Invalid,
}

impl Default for ServiceConfig {
    fn default() -> ServiceConfig {
        ServiceConfig {
            name: "vopyd".into(),
            output: Output::Depth,
            max_frame_bytes: 16 << 20,
            max_points: 65536,
            queue: 2,
            stats_interval_s: 5.0,
            stats_file: None,
            output_size: OutputSize::Network,
            invalid: Invalid::Clamp,
        }
    }
}

impl Config {
    /// Reads and checks a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|reason| ConfigError::Read {
            path: path.to_path_buf(),
            reason,
        })?;
        Config::parse(&text, &path.display().to_string())
    }

    /// Parses and checks TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks ranges that the types alone do not (also after command-line overrides).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let value = |key, message: String| Err(ConfigError::Value { key, message });
        // Each side on its own: a Shape error would name a shape the user never
        // wrote (height 250 as "250x64").
        for (key, side) in [
            ("model.height", self.model.height),
            ("model.width", self.model.width),
        ] {
            if let Some(v) = side {
                if v == 0 || !v.is_multiple_of(SHAPE_MULTIPLE) || v > MAX_SIDE {
                    let nearest = (v.div_ceil(SHAPE_MULTIPLE / 2) / 2 * SHAPE_MULTIPLE)
                        .clamp(SHAPE_MULTIPLE, MAX_SIDE);
                    return value(
                        key,
                        format!(
                            "{v} is not a multiple of {SHAPE_MULTIPLE} from {SHAPE_MULTIPLE} to {MAX_SIDE}; the nearest is {nearest}"
                        ),
                    );
                }
            }
        }
        match (self.model.height, self.model.width) {
            (Some(_), None) | (None, Some(_)) => {
                return value(
                    "model.height/model.width",
                    "set both or neither (neither: the size the weights were trained at)".into(),
                );
            }
            _ => {}
        }
        if self.model.seeded && self.model.weights.is_some() {
            return value(
                "model.seeded",
                "seeded = true replaces the weights: remove model.weights or model.seeded".into(),
            );
        }
        if let Err(e) = check_precision(self.engine.backend, self.engine.precision) {
            return value("engine.precision", e.to_string());
        }
        if let Some(b) = self.model.baseline_m {
            if !(b.is_finite() && b > 0.0) {
                return value(
                    "model.baseline_m",
                    format!("{b} must be a positive number of metres"),
                );
            }
        }
        if !(self.model.max_depth_m.is_finite() && self.model.max_depth_m > 0.0) {
            return value(
                "model.max_depth_m",
                format!(
                    "{} must be a positive number of metres",
                    self.model.max_depth_m
                ),
            );
        }
        let name = &self.service.name;
        if name.is_empty()
            || name.len() > 200
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '/' | '.'))
        {
            return value(
                "service.name",
                format!(
                    "{name:?} must be 1 to 200 characters of letters, digits, '_', '-', '.' or '/'"
                ),
            );
        }
        if self.service.max_frame_bytes == 0 || self.service.max_frame_bytes > 1 << 32 {
            return value(
                "service.max_frame_bytes",
                format!(
                    "{} must be between 1 and 4294967296",
                    self.service.max_frame_bytes
                ),
            );
        }
        if self.service.max_points > crate::ipc::MAX_POINTS_LIMIT {
            return value(
                "service.max_points",
                format!(
                    "{} must be at most {}",
                    self.service.max_points,
                    crate::ipc::MAX_POINTS_LIMIT
                ),
            );
        }
        if !(1..=64).contains(&self.service.queue) {
            return value(
                "service.queue",
                format!("{} must be between 1 and 64 frames", self.service.queue),
            );
        }
        let interval = self.service.stats_interval_s;
        if !(interval.is_finite() && (0.01..=3600.0).contains(&interval)) {
            return value(
                "service.stats_interval_s",
                format!("{interval} must be between 0.01 and 3600 seconds"),
            );
        }
        Ok(())
    }

    /// The network size: the configured one, else the size `weights` were
    /// trained at, else 256×512.
    pub fn shape(&self, weights: &Weights) -> Shape {
        self.configured_shape()
            .unwrap_or_else(|| weights.trained_size().unwrap_or_default())
    }

    /// The network size: the configured one, else 256×512.
    pub fn shape_or_default(&self) -> Shape {
        self.configured_shape().unwrap_or_default()
    }

    /// The ROS-style output settings of `[service]`.
    pub fn ros_output(&self) -> super::ros::RosOutput {
        super::ros::RosOutput {
            size: self.service.output_size,
            invalid: self.service.invalid,
        }
    }

    fn configured_shape(&self) -> Option<Shape> {
        match (self.model.height, self.model.width) {
            (Some(h), Some(w)) => Some(Shape::new(h, w).expect("validated")),
            _ => None,
        }
    }

    /// The engine this configuration asks for, at `shape`. The device index
    /// counts only with `backend = "gpu"`: `auto` takes the best real GPU,
    /// whatever its index.
    pub fn engine_spec(&self, shape: Shape) -> EngineSpec {
        EngineSpec {
            backend: self.engine.backend,
            precision: self.engine.precision,
            device: (self.engine.backend == Backend::Gpu).then_some(self.engine.device as usize),
            shape: Some(shape),
            profile: false,
            conv_family: None,
            fp32_products: false,
            refine_edges: self.engine.refine_edges,
        }
    }
}
