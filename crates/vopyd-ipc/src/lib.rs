//! The shared-memory interface of `vopyd serve` over iceoryx2 (docs/ipc.md):
//! the headers, the status codes, the checks the server applies, and a Rust
//! client. A crate of its own so that a client links iceoryx2 and nothing of
//! the engines; the server re-exports it as `vopyd::ipc`.

pub mod client;
pub mod frame;
pub mod header;
pub mod services;
pub mod status;
pub mod validate;

pub use client::{Client, ClientError, Depth, FrameLoan, FrameSpec};
pub use frame::{FrameError, FrameView, Intrinsics, PixelFormat, PointsFrame};
pub use header::{DepthHeader, FrameHeader, IPC_VERSION};
pub use status::Status;
pub use validate::{validate, Limits, ValidFrame, MAX_POINTS_LIMIT};

/// The versions this interface is built on, for clients that need their types.
pub use glam::{Mat4, Vec3};
pub use iceoryx2;
