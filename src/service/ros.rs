//! ROS-style output (REP 118, docs/ipc.md "ROS-style output"): the settings
//! that ask for the map at the camera's size, so that the camera's own
//! CameraInfo applies to it, and for NaN / +Inf where a depth image in ROS
//! has them. The rule itself is [`crate::post::finish_map`] (and
//! kernels/camera_map.comp on the GPU); the server asks an engine for it
//! through [`crate::engine::MapRequest`].

use crate::engine::{MapKind, MapRequest};
use serde::de::Error as _;
use serde::{Deserialize, Deserializer};

/// `output_size`: the grid of the map in a reply.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputSize {
    /// The network's grid (e.g. 256×512), as before.
    #[default]
    Network,
    /// The frame's own width and height, resampled by [`crate::post::finish_map`].
    Camera,
}

/// `invalid`: what a pixel without a usable depth holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Invalid {
    /// Depth: `max_depth_m` where the disparity is not positive and as a cap
    /// for every other pixel; disparity: the network's values as they are.
    #[default]
    Clamp,
    /// REP 118: NaN where there is no estimate (a disparity that is not a
    /// positive finite number), +Inf where the depth is beyond `max_depth_m`
    /// (depth output only: a disparity map keeps its far values).
    Nan,
}

/// Reads one of `choices` as the value of `key`; anything else is an error
/// that names the key and every allowed value.
fn choice<'de, D: Deserializer<'de>, T: Copy>(
    d: D,
    key: &str,
    choices: &[(&str, T)],
) -> Result<T, D::Error> {
    let text = String::deserialize(d)?;
    choices
        .iter()
        .find(|(name, _)| *name == text)
        .map(|&(_, v)| v)
        .ok_or_else(|| {
            let allowed: Vec<String> = choices.iter().map(|(n, _)| format!("{n:?}")).collect();
            D::Error::custom(format!(
                "{key} = {text:?} is not allowed; use {}",
                allowed.join(" or ")
            ))
        })
}

impl<'de> Deserialize<'de> for OutputSize {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<OutputSize, D::Error> {
        choice(
            d,
            "service.output_size",
            &[
                ("network", OutputSize::Network),
                ("camera", OutputSize::Camera),
            ],
        )
    }
}

impl<'de> Deserialize<'de> for Invalid {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Invalid, D::Error> {
        choice(
            d,
            "service.invalid",
            &[("clamp", Invalid::Clamp), ("nan", Invalid::Nan)],
        )
    }
}

/// The two ROS-style settings of a server; the default is the plain output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RosOutput {
    /// Network or camera grid.
    pub size: OutputSize,
    /// Clamped or NaN / +Inf.
    pub invalid: Invalid,
}

impl RosOutput {
    /// Whether the reply is exactly what the engine writes (no scratch map, no pass after).
    pub fn is_plain(&self) -> bool {
        *self == RosOutput::default()
    }

    /// The map a reply holds under these settings: `kind` on the network's
    /// grid `network`, or on the frame's `frame` (rows, columns each).
    pub fn map_request(
        &self,
        kind: MapKind,
        network: (usize, usize),
        frame: (usize, usize),
    ) -> MapRequest {
        MapRequest {
            kind,
            rep118: self.invalid == Invalid::Nan,
            grid: match self.size {
                OutputSize::Network => network,
                OutputSize::Camera => frame,
            },
        }
    }
}

/// Most pixels of a camera-size map (2²¹: 1920×1080 fits). The map
/// publisher's shared memory holds [`crate::ipc::services::MAP_SAMPLES`] maps
/// of the largest size served, rounded up to a power of two, so an
/// unbounded frame would cost unbounded memory; a larger frame is answered
/// `FRAME_TOO_LARGE`.
pub const MAX_CAMERA_MAP_PIXELS: u64 = 1 << 21;
