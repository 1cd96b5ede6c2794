//! The shared-memory interface of `vopyd serve` over iceoryx2 (docs/ipc.md):
//! the headers, the status codes, the checks the server applies, and a Rust client.

pub mod client;
pub mod header;
pub mod services;
pub mod status;
pub mod validate;

pub use client::{Client, ClientError, Depth, FrameLoan, FrameSpec};
pub use header::{DepthHeader, FrameHeader, IPC_VERSION};
pub use status::Status;
pub use validate::{validate, Limits, ValidFrame};
