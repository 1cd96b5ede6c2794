//! The Rust client of a vopyd server: loan a frame in shared memory, write
//! the image and the VO points straight into it, send, and read the depth map
//! in place.

use super::header::{DepthHeader, FrameHeader, IPC_VERSION, POINT_BYTES};
use super::services::{
    self, ClientIpc, DepthSubscriber, EventListener, EventNotifier, FramePublisher,
};
use super::status::Status;
use crate::frame::{Intrinsics, PixelFormat};
use glam::{Mat4, Vec3};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use std::time::{Duration, Instant};

/// What went wrong on the client side.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Opening the services failed (often: no server running under that name).
    #[error(transparent)]
    Service(#[from] services::ServiceError),
    /// iceoryx2 refused a port, a loan or a send.
    #[error("{what} failed: {reason}")]
    Ipc {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// The frame described to [`Client::loan_frame`] cannot be valid.
    #[error("frame {0}")]
    BadFrame(String),
}

fn ipc_err(what: &'static str) -> impl FnOnce(String) -> ClientError {
    move |reason| ClientError::Ipc { what, reason }
}

/// Size and layout of a frame to loan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameSpec {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes per row; at least `width · bytes per pixel`.
    pub stride: u32,
    /// Pixel layout.
    pub format: PixelFormat,
    /// Number of VO points that follow the image.
    pub num_points: u32,
    /// Camera intrinsics in the frame's pixels.
    pub intrinsics: Intrinsics,
}

impl FrameSpec {
    /// A frame with tightly packed rows.
    pub fn packed(
        width: u32,
        height: u32,
        format: PixelFormat,
        num_points: u32,
        intrinsics: Intrinsics,
    ) -> FrameSpec {
        FrameSpec {
            width,
            height,
            // Saturates: a row that does not fit in u32 fails `loan_frame`'s stride check.
            stride: width.saturating_mul(format.bytes_per_pixel() as u32),
            format,
            num_points,
            intrinsics,
        }
    }

    /// The header the frame will carry (before `seq` and `stamp_ns` are set).
    pub fn header(&self) -> FrameHeader {
        FrameHeader {
            version: IPC_VERSION,
            pixel_format: self.format as u32,
            width: self.width,
            height: self.height,
            stride: self.stride,
            num_points: self.num_points,
            fx: self.intrinsics.fx,
            fy: self.intrinsics.fy,
            cx: self.intrinsics.cx,
            cy: self.intrinsics.cy,
            ..FrameHeader::default()
        }
    }
}

/// The upper 32 bits of this client's `seq` numbers. Replies go to every
/// client of a server, so each client numbers its frames in its own range
/// and picks out its replies by `seq`; the lower 32 bits count up from 0,
/// which is what lets the server count the frames it never saw as dropped.
fn session_tag() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    // RandomState is seeded from the OS per process; mixing in the pid and
    // the clock keeps two clients of one process apart too.
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u64(super::header::monotonic_ns());
    h.finish() & 0xFFFF_FFFF
}

/// A connection to the services of one vopyd server. It is `Send` and
/// `Sync`: create it once and use it from the camera thread.
pub struct Client {
    // Ports before the node: they must be dropped first.
    frames: FramePublisher<ClientIpc>,
    frames_notifier: EventNotifier<ClientIpc>,
    depth: DepthSubscriber<ClientIpc>,
    depth_listener: EventListener<ClientIpc>,
    node: Node<ClientIpc>,
    next_seq: u64,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("node", self.node.name())
            .field("next_seq", &self.next_seq)
            .finish()
    }
}

impl Client {
    /// Opens the services of the server called `name` (`service.name` in its
    /// configuration), trying once: [`ServiceError::Missing`](services::ServiceError::Missing)
    /// when they do not all exist yet. [`Client::connect_timeout`] waits for a server that is starting.
    pub fn connect(name: &str) -> Result<Client, ClientError> {
        Client::connect_timeout(name, Duration::ZERO)
    }

    /// Opens the services of the server called `name`, retrying for up to
    /// `timeout` while any of the four is missing (a server starting, or
    /// restarting). The server makes them one by one, so a client that
    /// starts beside it can find some and not others; a client either gets
    /// all four or none, and after `timeout` reports the one still missing.
    pub fn connect_timeout(name: &str, timeout: Duration) -> Result<Client, ClientError> {
        // Checked first, so that a bad name is reported at once, not after the timeout.
        services::service_name(&services::frames_name(name))?;
        let node = NodeBuilder::new()
            // A client is embedded in someone else's process: its signals are theirs to handle.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ClientIpc>()
            .map_err(|e| ipc_err("creating the iceoryx2 node")(e.to_string()))?;
        let deadline = deadline_after(timeout);
        loop {
            match ClientPorts::open(&node, name) {
                Ok(ports) => {
                    return Ok(Client {
                        frames: ports.frames,
                        frames_notifier: ports.frames_notifier,
                        depth: ports.depth,
                        depth_listener: ports.depth_listener,
                        node,
                        next_seq: session_tag() << 32,
                    })
                }
                Err(e) if e.server_starting() => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(e.into_missing());
                    }
                    // Services take well under a millisecond to make; polling
                    // every 2 ms costs nothing and adds little to a start.
                    std::thread::sleep(left.min(Duration::from_millis(2)));
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// The `seq` the next frame from [`Client::loan_frame`] gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Loans shared memory for one frame as `spec` describes it, zero-filled,
    /// with the header written and `seq` set to this client's next number.
    pub fn loan_frame(&mut self, spec: &FrameSpec) -> Result<FrameLoan, ClientError> {
        let loan = self.loan_frame_numbered(spec, self.next_seq)?;
        self.next_seq = self.next_seq.wrapping_add(1);
        Ok(loan)
    }

    /// [`Client::loan_frame`] with the `seq` chosen by the caller, through a
    /// shared reference: for callers that number frames themselves, such as
    /// the C library, whose clients send from several threads.
    pub fn loan_frame_numbered(
        &self,
        spec: &FrameSpec,
        seq: u64,
    ) -> Result<FrameLoan, ClientError> {
        let mut header = spec.header();
        if u64::from(header.stride) < u64::from(spec.width) * spec.format.bytes_per_pixel() as u64 {
            return Err(ClientError::BadFrame(format!(
                "stride {} is below width × bytes per pixel = {}",
                header.stride,
                spec.width as usize * spec.format.bytes_per_pixel()
            )));
        }
        let bytes = header
            .payload_bytes()
            .and_then(|b| usize::try_from(b).ok())
            .ok_or_else(|| ClientError::BadFrame("does not fit in memory".into()))?;
        header.seq = seq;
        self.loan_raw(header, bytes)
    }

    /// Loans `bytes` of payload under `header` as given, unchecked: for tests and
    /// tools that need to send malformed frames on purpose.
    pub fn loan_raw(&self, header: FrameHeader, bytes: usize) -> Result<FrameLoan, ClientError> {
        let mut sample = self
            .frames
            .loan_slice(bytes)
            .map_err(|e| ipc_err("loaning a frame")(e.to_string()))?;
        *sample.user_header_mut() = header;
        Ok(FrameLoan { sample })
    }

    /// Publishes a filled frame and wakes the server; returns its `seq`.
    pub fn send(&self, mut frame: FrameLoan) -> Result<u64, ClientError> {
        if frame.sample.user_header().stamp_ns == 0 {
            frame.sample.user_header_mut().stamp_ns = super::header::monotonic_ns();
        }
        let seq = frame.sample.user_header().seq;
        frame
            .sample
            .send()
            .map_err(|e| ipc_err("sending a frame")(e.to_string()))?;
        self.frames_notifier
            .notify()
            .map_err(|e| ipc_err("notifying the server")(e.to_string()))?;
        Ok(seq)
    }

    /// The next reply from the server, waiting up to `timeout`; `None` when none came.
    ///
    /// The depth service is shared by every client of the server: with several
    /// clients, use [`Client::receive_for`] or distinct `seq` ranges.
    pub fn receive(&self, timeout: Duration) -> Result<Option<Depth>, ClientError> {
        let deadline = deadline_after(timeout);
        loop {
            if let Some(sample) = self
                .depth
                .receive()
                .map_err(|e| ipc_err("receiving depth")(e.to_string()))?
            {
                return Ok(Some(Depth { sample }));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Wake-ups without a sample (another client's reply already taken,
            // a dead notifier) just loop back to the deadline check.
            wait_at_most(&self.depth_listener, left)
                .map_err(|e| ipc_err("waiting for depth")(e.to_string()))?;
        }
    }

    /// Waits up to `timeout` for the reply to frame `seq`, skipping replies to others.
    pub fn receive_for(&self, seq: u64, timeout: Duration) -> Result<Option<Depth>, ClientError> {
        let deadline = deadline_after(timeout);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.receive(left)? {
                Some(depth) if depth.header().seq == seq => return Ok(Some(depth)),
                Some(_) => continue,
                None => return Ok(None),
            }
        }
    }

    /// Discards replies already waiting (e.g. to frames sent before a restart).
    pub fn drain(&self) -> Result<usize, ClientError> {
        let mut n = 0;
        while self
            .depth
            .receive()
            .map_err(|e| ipc_err("receiving depth")(e.to_string()))?
            .is_some()
        {
            n += 1;
        }
        Ok(n)
    }
}

/// The shortest wait handed to iceoryx2. Its listener turns the timeout into
/// a socket timeout in whole microseconds, and a zero socket timeout means
/// "no timeout": a wait below 1 µs would block until the next notification,
/// which may never come.
pub const MIN_TIMED_WAIT: Duration = Duration::from_micros(1);

/// Waits on `listener` for up to `left`, never forever: below
/// [`MIN_TIMED_WAIT`] it only takes what is already there.
pub fn wait_at_most<S: Service>(
    listener: &EventListener<S>,
    left: Duration,
) -> Result<u64, iceoryx2::port::listener::ListenerWaitError> {
    if left < MIN_TIMED_WAIT {
        listener.try_wait(|_| {})
    } else {
        listener.timed_wait(|_| {}, left)
    }
}

/// `now + timeout`, for any timeout: one too long to add to the clock
/// (`Duration::MAX` from a caller meaning "as long as it takes") is a
/// century, not a panic.
fn deadline_after(timeout: Duration) -> Instant {
    let now = Instant::now();
    now.checked_add(timeout)
        .or_else(|| now.checked_add(Duration::from_secs(100 * 365 * 86_400)))
        .unwrap_or(now)
}

/// The four ports of a client, made together or not at all.
struct ClientPorts {
    frames: FramePublisher<ClientIpc>,
    frames_notifier: EventNotifier<ClientIpc>,
    depth: DepthSubscriber<ClientIpc>,
    depth_listener: EventListener<ClientIpc>,
}

/// Why one attempt to open the ports failed.
enum OpenError {
    Service(services::ServiceError),
    Ipc(ClientError),
}

impl OpenError {
    /// A failure that goes away once the server has made all its services.
    fn server_starting(&self) -> bool {
        matches!(
            self,
            OpenError::Service(
                services::ServiceError::Missing(_) | services::ServiceError::Starting { .. }
            )
        )
    }

    /// What a client that gave up waiting reports: no server runs under that name.
    fn into_missing(self) -> ClientError {
        match self {
            OpenError::Service(services::ServiceError::Starting { service, .. }) => {
                ClientError::Service(services::ServiceError::Missing(service))
            }
            e => e.into(),
        }
    }
}

impl From<OpenError> for ClientError {
    fn from(e: OpenError) -> ClientError {
        match e {
            OpenError::Service(e) => ClientError::Service(e),
            OpenError::Ipc(e) => e,
        }
    }
}

impl ClientPorts {
    fn open(node: &Node<ClientIpc>, name: &str) -> Result<ClientPorts, OpenError> {
        let port = |what: &'static str| move |e: String| OpenError::Ipc(ipc_err(what)(e));
        // The reverse of the order the server makes them in (src/service/server.rs):
        // once the depth event exists, so do the other three, and a single
        // try (`connect`) rarely finds a half-made set.
        let depth_event = services::event_service(node, &services::depth_name(name), false)
            .map_err(OpenError::Service)?;
        let frames_event = services::event_service(node, &services::frames_name(name), false)
            .map_err(OpenError::Service)?;
        let depth_service =
            services::depth_service(node, name, false).map_err(OpenError::Service)?;
        let frames_service =
            services::frames_service(node, name, None).map_err(OpenError::Service)?;
        let frames = frames_service
            .publisher_builder()
            // Frames differ in size (format, points); the segment grows as needed.
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .initial_max_slice_len(1 << 16)
            .create()
            .map_err(|e| port("creating the frame publisher")(e.to_string()))?;
        let depth = depth_service
            .subscriber_builder()
            .create()
            .map_err(|e| port("creating the depth subscriber")(e.to_string()))?;
        let frames_notifier = frames_event
            .notifier_builder()
            .create()
            .map_err(|e| port("creating the frame notifier")(e.to_string()))?;
        let depth_listener = depth_event
            .listener_builder()
            .create()
            .map_err(|e| port("creating the depth listener")(e.to_string()))?;
        Ok(ClientPorts {
            frames,
            frames_notifier,
            depth,
            depth_listener,
        })
    }
}

/// A frame being written in shared memory; [`Client::send`] publishes it.
pub struct FrameLoan {
    sample: SampleMut<ClientIpc, [u8], FrameHeader>,
}

impl FrameLoan {
    /// The header, already filled from the [`FrameSpec`].
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The header, e.g. to set `stamp_ns` or a world pose.
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }

    /// Marks the points as world coordinates with the world-to-camera transform `t_cw`.
    pub fn set_world_pose(&mut self, t_cw: &Mat4) {
        let header = self.sample.user_header_mut();
        header.points_frame = super::header::POINTS_WORLD;
        // The header is row-major, glam column-major.
        header.t_cw = t_cw.transpose().to_cols_array();
    }

    /// The image rows: `stride · height` bytes.
    pub fn image_mut(&mut self) -> &mut [u8] {
        let len =
            (self.sample.user_header().image_bytes() as usize).min(self.sample.payload().len());
        &mut self.sample.payload_mut()[..len]
    }

    /// Copies rows of `width · bytes per pixel` bytes from `src` (rows `src_stride` apart).
    pub fn write_image(&mut self, src: &[u8], src_stride: usize) -> Result<(), ClientError> {
        let h = *self.sample.user_header();
        let row = h.width as usize
            * PixelFormat::from_code(h.pixel_format).map_or(1, |f| f.bytes_per_pixel());
        let need = src_stride
            .checked_mul((h.height as usize).saturating_sub(1))
            .and_then(|n| n.checked_add(row));
        if need.is_none_or(|need| src.len() < need) || src_stride < row {
            return Err(ClientError::BadFrame(format!(
                "source image holds {} bytes with stride {src_stride}, {} rows of {row} need {}",
                src.len(),
                h.height,
                need.map_or("more than fits in memory".into(), |n| n.to_string())
            )));
        }
        let stride = h.stride as usize;
        let dst = self.image_mut();
        if stride < row || (dst.len() as u64) < h.image_bytes() {
            return Err(ClientError::BadFrame(format!(
                "header declares {} rows of stride {stride}, the loan holds {} image bytes",
                h.height,
                dst.len()
            )));
        }
        for y in 0..h.height as usize {
            dst[y * stride..y * stride + row]
                .copy_from_slice(&src[y * src_stride..y * src_stride + row]);
        }
        Ok(())
    }

    /// Writes the VO points; there must be exactly `num_points` of them.
    pub fn write_points(&mut self, points: &[Vec3]) -> Result<(), ClientError> {
        let h = *self.sample.user_header();
        if points.len() != h.num_points as usize {
            return Err(ClientError::BadFrame(format!(
                "declares {} points but {} were given",
                h.num_points,
                points.len()
            )));
        }
        if points.is_empty() {
            return Ok(());
        }
        let start = h.points_offset() as usize;
        let len = self.sample.payload().len();
        let dst = start
            .checked_add(points.len() * POINT_BYTES)
            .and_then(|end| self.sample.payload_mut().get_mut(start..end))
            .ok_or_else(|| {
                ClientError::BadFrame(format!(
                    "the loan holds {len} bytes, too few for {} points at offset {start}",
                    points.len()
                ))
            })?;
        for (chunk, p) in dst.chunks_exact_mut(POINT_BYTES).zip(points) {
            chunk[0..4].copy_from_slice(&p.x.to_le_bytes());
            chunk[4..8].copy_from_slice(&p.y.to_le_bytes());
            chunk[8..12].copy_from_slice(&p.z.to_le_bytes());
        }
        Ok(())
    }

    /// The whole payload, for writers that lay it out themselves.
    pub fn payload_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }
}

/// One reply from the server, read in place from shared memory.
pub struct Depth {
    sample: Sample<ClientIpc, [f32], DepthHeader>,
}

impl Depth {
    /// The reply header.
    pub fn header(&self) -> &DepthHeader {
        self.sample.user_header()
    }

    /// The status; `Err(code)` for a code this version does not know.
    pub fn status(&self) -> Result<Status, i32> {
        Status::from_code(self.header().status).ok_or(self.header().status)
    }

    /// The H×W row-major map (depth in metres or disparity, see `kind`); empty when rejected.
    pub fn data(&self) -> &[f32] {
        self.sample.payload()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timeout_too_long_for_the_clock_is_a_far_deadline_not_a_panic() {
        let now = Instant::now();
        assert!(deadline_after(Duration::MAX) > now + Duration::from_secs(50 * 365 * 86_400));
        let five = deadline_after(Duration::from_secs(5));
        assert!(five >= now + Duration::from_secs(5) && five < now + Duration::from_secs(6));
    }

    #[test]
    fn waits_below_a_microsecond_return_at_once() {
        set_log_level_from_env_or(LogLevel::Error);
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ClientIpc>()
            .unwrap();
        let name = format!("vopyd-ipc-unit-{}-wait", std::process::id());
        let event = node
            .service_builder(&services::service_name(&name).unwrap())
            .event()
            .open_or_create()
            .unwrap();
        let listener = event.listener_builder().create().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        // Nobody notifies: a wait handed to iceoryx2 as 0 µs would never return.
        std::thread::spawn(move || {
            for ns in [0, 1, 500, 999, 1000, 1500] {
                let got = wait_at_most(&listener, Duration::from_nanos(ns)).unwrap();
                tx.send((ns, got)).unwrap();
            }
        });
        for want in [0, 1, 500, 999, 1000, 1500] {
            let (ns, got) = rx
                .recv_timeout(Duration::from_secs(5))
                .unwrap_or_else(|_| panic!("the wait after {want} ns blocked"));
            assert_eq!((ns, got), (want, 0));
        }
    }
}
