//! The server loop of `vopyd serve`: sleep in a WaitSet until a client
//! notifies, take the newest frame (of the client served longest ago, with
//! several), check it, run it through the same [`FrameRunner`] as `vopyd
//! infer`, and publish the map in a loaned sample; every other frame taken or
//! lost gets a DROPPED reply.

use super::config::Output;
use super::ros::{self, OutputSize, RosOutput};
use super::stats::{write_snapshot, Stats};
use crate::engine::{Engine, MapKind};
use crate::ipc::header::{
    monotonic_ns, DepthHeader, FrameHeader, IPC_VERSION, KIND_DEPTH, KIND_DISPARITY,
};
use crate::ipc::services::{
    self, DepthPublisher, EventListener, EventNotifier, FrameSubscriber, Ipc, ServiceError,
};
use crate::ipc::{validate, Limits, Status};
use crate::notify::Notifier;
use crate::pipeline::{depth_scale, FrameOptions, FrameRunner};
use glam::Vec3;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::NodeWaitFailure;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;
use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A received frame.
type FrameSample = Sample<Ipc, [u8], FrameHeader>;

/// A sequence gap above this is taken as a client restart or a non-counting
/// `seq` scheme, not as dropped frames. Each frame counted as dropped gets a
/// reply, so this also bounds the replies one frame can set off.
const MAX_COUNTED_GAP: u64 = 4096;

/// The shortest watchdog timer: a `WATCHDOG_USEC` of a few microseconds would
/// otherwise wake the loop without end.
const MIN_WATCHDOG_INTERVAL: Duration = Duration::from_millis(1);

/// Frames a client numbered between `last` and `seq` that never arrived.
/// `seq` is the client's to choose, so every value is possible: a repeat, a
/// step back, a wrap past `u64::MAX` or a huge jump counts nothing.
fn missed_between(last: u64, seq: u64) -> u64 {
    match seq.checked_sub(last).and_then(|d| d.checked_sub(1)) {
        Some(gap) if gap < MAX_COUNTED_GAP => gap,
        _ => 0,
    }
}

/// Everything the loop needs besides the engine.
#[derive(Clone, Debug)]
pub struct ServerSettings {
    /// Service name prefix.
    pub name: String,
    /// Frame limits.
    pub limits: Limits,
    /// Subscriber buffer: frames kept while busy.
    pub queue: usize,
    /// Depth or disparity.
    pub output: Output,
    /// Baseline, depth cap and post-processing.
    pub options: FrameOptions,
    /// Period of the stats log line and file.
    pub stats_interval: Duration,
    /// The stats file.
    pub stats_file: PathBuf,
}

/// Why the server could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A service could not be created.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// iceoryx2 refused a node, port or WaitSet.
    #[error("{what} failed: {reason}")]
    Ipc {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
}

fn ipc_err(what: &'static str) -> impl FnOnce(String) -> ServerError {
    move |reason| ServerError::Ipc { what, reason }
}

/// How the loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shutdown {
    /// SIGTERM or SIGINT (Ctrl-C): the frame in flight was finished and published.
    Terminated,
}

/// The ports of a running server.
pub struct Ports {
    frames: FrameSubscriber,
    frames_listener: EventListener,
    /// Replies with a map.
    depth: DepthPublisher,
    /// Whether `depth` grows with the maps (camera-size output).
    growable: bool,
    /// Replies without one (rejections, DROPPED): its own small segment, so
    /// that a burst of them has room in every client's buffer.
    empty: DepthPublisher,
    depth_notifier: EventNotifier,
    node: Node<Ipc>,
    /// A SIGTERM or SIGINT that came while the ports were being made.
    early_stop: Option<Shutdown>,
}

impl Ports {
    /// Cleans up what dead nodes (a killed server or client) left behind, then
    /// creates or reopens the services with the server's limits.
    pub fn open(settings: &ServerSettings, map_len: usize) -> Result<Ports, ServerError> {
        Ports::open_for(settings, map_len, &RosOutput::default())
    }

    /// [`open`](Self::open) for a server with `output`: with camera-size maps
    /// the map publisher starts at `map_len` values (the network's map) and
    /// grows, in powers of two, to the largest frame served
    /// (at most [`ros::MAX_CAMERA_MAP_PIXELS`]).
    pub fn open_for(
        settings: &ServerSettings,
        map_len: usize,
        output: &RosOutput,
    ) -> Result<Ports, ServerError> {
        let growable = output.size == OutputSize::Camera;
        // Node creation already removes what dead nodes left behind (iceoryx2's
        // default config); counting them first lets the log say so.
        let mut dead = 0usize;
        let _ = Node::<Ipc>::list(Config::global_config(), |state| {
            if matches!(state, NodeState::Dead(_)) {
                dead += 1;
            }
            CallbackProgression::Continue
        });
        let node = NodeBuilder::new()
            .name(
                &NodeName::new("vopyd-serve")
                    .map_err(|e| ipc_err("naming the node")(format!("{e:?}")))?,
            )
            .create::<Ipc>()
            .map_err(|e| ipc_err("creating the iceoryx2 node")(e.to_string()))?;
        // iceoryx2 installs its SIGTERM and SIGINT handler at the first check
        // for a termination request, which the WaitSet makes only when the
        // loop first waits. Until then a SIGTERM (`systemctl stop` during
        // start-up) kills the server outright, with its services half made.
        // A zero wait installs the handler now; a request that comes before
        // the loop is answered when it starts.
        let early_stop = match node.wait(Duration::ZERO) {
            Err(NodeWaitFailure::TerminationRequest) => Some(Shutdown::Terminated),
            // Any signal that cuts a wait short (SIGCONT after a pause, SIGCHLD)
            // is an "interrupt" to iceoryx2; a SIGTERM or SIGINT among them is
            // seen by the loop's first wait, which checks for one first.
            Ok(()) | Err(NodeWaitFailure::Interrupt) => None,
        };
        // And in case the configuration turned that off.
        let cleaned = node.try_cleanup_dead_nodes();
        if dead > 0 || cleaned.failed_cleanups > 0 {
            let mut left = 0usize;
            let _ = Node::<Ipc>::list(node.config(), |state| {
                if matches!(state, NodeState::Dead(_)) {
                    left += 1;
                }
                CallbackProgression::Continue
            });
            eprintln!(
                "vopyd serve: removed the stale resources of {} dead iceoryx2 node(s) (killed servers or clients){}",
                dead.saturating_sub(left),
                if left > 0 {
                    format!("; {left} could not be removed (another user's?)")
                } else {
                    String::new()
                }
            );
        }
        let name = &settings.name;
        let frames = services::frames_service(&node, name, Some(settings.queue))?
            .subscriber_builder()
            .buffer_size(settings.queue)
            .create()
            .map_err(|e| ipc_err("creating the frame subscriber")(e.to_string()))?;
        let depth_service = services::depth_service(&node, name, true)?;
        let depth = depth_service
            .publisher_builder()
            .initial_max_slice_len(map_len)
            .allocation_strategy(if growable {
                AllocationStrategy::PowerOfTwo
            } else {
                AllocationStrategy::Static
            })
            .max_loaned_samples(1)
            // Sized for the maps clients hold, not for a buffer full of
            // them: most of a deep buffer is empty replies, which come from
            // `empty`. Should clients hold more, a loan fails and the frame
            // is answered DROPPED.
            .override_sample_preallocation(|_| services::MAP_SAMPLES)
            .create()
            .map_err(|e| ipc_err("creating the depth publisher")(e.to_string()))?;
        let empty = depth_service
            .publisher_builder()
            .initial_max_slice_len(1)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ipc_err("creating the empty-reply publisher")(e.to_string()))?;
        let frames_listener = services::event_service(&node, &services::frames_name(name), true)?
            .listener_builder()
            .create()
            .map_err(|e| ipc_err("creating the frame listener")(e.to_string()))?;
        let depth_notifier = services::event_service(&node, &services::depth_name(name), true)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc_err("creating the depth notifier")(e.to_string()))?;
        Ok(Ports {
            frames,
            frames_listener,
            depth,
            growable,
            empty,
            depth_notifier,
            node,
            early_stop,
        })
    }

    /// The node, e.g. for its name in logs.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }
}

/// The frame work of the server: engine, buffers and counters.
pub struct Server<'e> {
    engine: &'e mut dyn Engine,
    settings: ServerSettings,
    runner: FrameRunner,
    points: Vec<Vec3>,
    stats: Stats,
    last_seq: HashMap<UniquePublisherId, u64>,
    /// When each client's frame was last answered, in answers (0: never):
    /// of several clients' waiting frames the one served longest ago wins,
    /// so that one client cannot starve another.
    last_served: HashMap<UniquePublisherId, u64>,
    answers: u64,
    map_shape: (u32, u32),
    /// Camera-size output and NaN / +Inf.
    ros: RosOutput,
}

impl<'e> Server<'e> {
    /// A server around `engine`.
    pub fn new(engine: &'e mut dyn Engine, settings: ServerSettings) -> Server<'e> {
        let shape = engine.info().shape;
        Server {
            engine,
            stats: Stats::new(&settings.name),
            settings,
            runner: FrameRunner::new(),
            points: Vec::new(),
            last_seq: HashMap::new(),
            last_served: HashMap::new(),
            answers: 0,
            map_shape: (shape.height() as u32, shape.width() as u32),
            ros: RosOutput::default(),
        }
    }

    /// The server with ROS-style `output` (docs/ipc.md); its [`Ports`] must
    /// come from [`Ports::open_for`] with the same `output`.
    pub fn with_output(mut self, output: RosOutput) -> Server<'e> {
        self.ros = output;
        self
    }

    /// Elements of one map.
    pub fn map_len(&self) -> usize {
        self.map_shape.0 as usize * self.map_shape.1 as usize
    }

    /// Serves until SIGTERM or SIGINT. Never returns an error for a bad frame.
    ///
    /// The caller sends READY=1 once the engine is warm; `notifier` gets
    /// WATCHDOG=1 from this loop at half the watchdog timeout
    /// (a timer wakes an idle loop; an engine stuck in a frame stops the
    /// pings), the stats line as STATUS, and STOPPING=1 on shutdown.
    pub fn run(&mut self, ports: &Ports, notifier: &mut Notifier) -> Result<Shutdown, ServerError> {
        if self.ros.size == OutputSize::Camera && !ports.growable {
            return Err(ServerError::Ipc {
                what: "serving camera-size maps",
                reason: "the ports were opened for network-size maps (use Ports::open_for)".into(),
            });
        }
        if let Some(stop) = ports.early_stop {
            notifier.stopping("stopping: asked to stop while starting");
            return Ok(stop);
        }
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| ipc_err("creating the WaitSet")(e.to_string()))?;
        let frames_guard = waitset
            .attach_notification(&ports.frames_listener)
            .map_err(|e| ipc_err("attaching the frame listener")(e.to_string()))?;
        let stats_guard = waitset
            .attach_interval(self.settings.stats_interval)
            .map_err(|e| ipc_err("attaching the stats timer")(e.to_string()))?;
        let watchdog_guard = match notifier.ping_interval() {
            Some(interval) => Some(
                waitset
                    .attach_interval(interval.max(MIN_WATCHDOG_INTERVAL))
                    .map_err(|e| ipc_err("attaching the watchdog timer")(e.to_string()))?,
            ),
            None => None,
        };
        self.publish_stats(false);
        // Frames sent while no server ran are answered too.
        self.serve_frames(ports);
        notifier.ping_if_due(Instant::now());
        loop {
            let mut frames_ready = false;
            let mut stats_due = false;
            let result = waitset
                .wait_and_process_once(|id| {
                    if id.has_event_from(&frames_guard) {
                        frames_ready = true;
                    }
                    if id.has_event_from(&stats_guard) {
                        stats_due = true;
                    }
                    // The watchdog timer only wakes the loop; the ping below is rate-limited.
                    let _ = watchdog_guard.as_ref().map(|g| id.has_event_from(g));
                    CallbackProgression::Continue
                })
                .map_err(|e| ipc_err("waiting in the WaitSet")(e.to_string()))?;
            if frames_ready {
                // Consume the notifications, or the WaitSet would wake again at once.
                let _ = ports.frames_listener.try_wait(|_| {});
                self.serve_frames(ports);
            }
            notifier.ping_if_due(Instant::now());
            if stats_due {
                self.publish_stats(true);
                notifier.status(&self.stats.snapshot().line());
                // Clients killed mid-stream leave ports behind; reclaim them while idle.
                ports.node.try_cleanup_dead_nodes();
            }
            // `Interrupt` is any signal that cut the wait short, not only
            // SIGINT: a `docker pause` or a debugger stops and continues the
            // server with SIGSTOP and SIGCONT, which must not end it. The next
            // wait checks for a SIGTERM or SIGINT before anything else.
            let shutdown = match result {
                WaitSetRunResult::TerminationRequest => Some(Shutdown::Terminated),
                _ => None,
            };
            if let Some(shutdown) = shutdown {
                notifier.stopping("stopping: the frame in flight was published");
                self.stats.stop();
                self.publish_stats(true);
                return Ok(shutdown);
            }
        }
    }

    /// Takes every queued frame and answers one: the newest of the client
    /// served longest ago. The rest, and those lost to the queue's overflow,
    /// get [`Status::Dropped`].
    fn serve_frames(&mut self, ports: &Ports) {
        let mut chosen: Option<(FrameSample, u64)> = None;
        let mut dropped_any = false;
        loop {
            match ports.frames.receive() {
                Ok(Some(sample)) => {
                    let received = monotonic_ns();
                    dropped_any |= self.drop_gap(ports, &sample, received);
                    // One sample held at a time: the subscriber lends only a few.
                    let (keep, drop) = match chosen.take() {
                        Some(held) if !self.prefer(&sample, &held.0) => (held, (sample, received)),
                        Some(held) => ((sample, received), held),
                        None => {
                            chosen = Some((sample, received));
                            continue;
                        }
                    };
                    let h = drop.0.user_header();
                    self.drop_frame(ports, h.seq, h.stamp_ns, drop.1);
                    dropped_any = true;
                    chosen = Some(keep);
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!(
                        "vopyd serve: receiving a frame failed: {e}; waiting for the next one"
                    );
                    break;
                }
            }
        }
        // One wake-up for the whole batch of DROPPED replies, before the
        // answered frame's inference, so that clients hear of them at once.
        if dropped_any {
            self.notify(ports);
        }
        if let Some((sample, received)) = chosen {
            self.answers += 1;
            self.last_served.insert(sample.origin(), self.answers);
            self.answer(ports, &sample, received);
        }
    }

    /// Whether `new` should be answered rather than `held`: a later frame of
    /// the same client, or one of a client served longer ago (or never).
    fn prefer(&self, new: &FrameSample, held: &FrameSample) -> bool {
        if new.origin() == held.origin() {
            return true;
        }
        let served = |s: &FrameSample| self.last_served.get(&s.origin()).copied().unwrap_or(0);
        served(new) <= served(held)
    }

    /// Frames overwritten in the subscriber buffer never arrive; the gap in a
    /// client's `seq` shows them, and each gets its DROPPED reply (its stamp
    /// unknown, 0). Returns whether there were any.
    fn drop_gap(&mut self, ports: &Ports, sample: &FrameSample, received: u64) -> bool {
        let seq = sample.user_header().seq;
        if self.last_seq.len() > 4 * services::MAX_CLIENTS {
            self.last_seq.clear();
            self.last_served.clear();
        }
        let Some(last) = self.last_seq.insert(sample.origin(), seq) else {
            return false;
        };
        let missed = missed_between(last, seq);
        for k in 1..=missed {
            self.drop_frame(ports, last.wrapping_add(k), 0, received);
        }
        missed > 0
    }

    /// Counts frame `seq` as dropped and publishes its DROPPED reply, without
    /// waking the clients (the caller does, once per batch).
    fn drop_frame(&mut self, ports: &Ports, seq: u64, stamp_ns: u64, received: u64) {
        self.stats.dropped(1);
        let reply = DepthHeader {
            version: IPC_VERSION,
            status: Status::Dropped.code(),
            seq,
            stamp_ns,
            kind: self.kind(),
            t_received_ns: received,
            t_finished_ns: monotonic_ns(),
            ..DepthHeader::default()
        };
        self.publish_empty(ports, reply, false);
    }

    /// The `kind` field of this server's replies.
    fn kind(&self) -> u32 {
        match self.settings.output {
            Output::Depth => KIND_DEPTH,
            Output::Disparity => KIND_DISPARITY,
        }
    }

    /// Processes one frame and publishes its reply.
    fn answer(&mut self, ports: &Ports, sample: &FrameSample, received: u64) {
        let header = *sample.user_header();
        let mut reply = DepthHeader {
            version: IPC_VERSION,
            status: Status::Ok.code(),
            seq: header.seq,
            stamp_ns: header.stamp_ns,
            kind: self.kind(),
            t_received_ns: received,
            ..DepthHeader::default()
        };
        let frame = match validate(&header, sample.payload(), &self.settings.limits) {
            Ok(frame) => frame,
            Err(status) => return self.reject(ports, reply, status),
        };
        frame.read_points(&mut self.points);
        reply.t_started_ns = monotonic_ns();
        reply.depth_scale = depth_scale(
            self.settings.options.baseline_m,
            frame.intrinsics.fx,
            frame.view.width(),
        );
        // The reply's map: on the network's grid, or on the frame's own.
        let kind = match self.settings.output {
            Output::Depth => MapKind::Depth,
            Output::Disparity => MapKind::Disparity,
        };
        let network = (self.map_shape.0 as usize, self.map_shape.1 as usize);
        let camera = (header.height as usize, header.width as usize);
        let map = self.ros.map_request(kind, network, camera);
        let out_len = map.len();
        if self.ros.size == OutputSize::Camera && out_len as u64 > ros::MAX_CAMERA_MAP_PIXELS {
            return self.reject(ports, reply, Status::FrameTooLarge);
        }
        // Zero-filled by iceoryx2 (a memset, microseconds beside the network):
        // the engine writes into initialised memory, so no engine can publish
        // undefined bytes, whatever it leaves unwritten.
        let mut out = match ports.depth.loan_slice(out_len) {
            Ok(out) => out,
            Err(e) => {
                eprintln!(
                    "vopyd serve: no shared memory for the map of frame {}: {e}; dropping it",
                    header.seq
                );
                self.drop_frame(ports, header.seq, header.stamp_ns, received);
                self.notify(ports);
                return;
            }
        };
        // The one copy out: the engine writes the map straight into the
        // loaned sample, from mapped device memory on the GPU, where the
        // REP 118 marking and the camera-size resampling run too.
        let result = self.runner.run_map(
            &mut *self.engine,
            &frame.view,
            &self.points,
            frame.points_frame,
            &frame.intrinsics,
            &self.settings.options,
            &map,
            out.payload_mut(),
        );
        if let Err(e) = result {
            eprintln!(
                "vopyd serve: frame {} failed in the engine: {e}",
                header.seq
            );
            // The map's sample goes back unpublished.
            drop(out);
            return self.reject(ports, reply, Status::EngineFailed);
        }
        (reply.height, reply.width) = (map.grid.0 as u32, map.grid.1 as u32);
        reply.points_used = self.runner.points.used;
        reply.points_rejected = self.runner.points.rejected();
        reply.t_finished_ns = monotonic_ns();
        *out.user_header_mut() = reply;
        if self.send(ports, out, header.seq, true) {
            let latency = Duration::from_nanos(monotonic_ns().saturating_sub(received));
            self.stats
                .ok(reply.points_used, reply.points_rejected, latency);
        } else {
            // Counted, so that the counters still add up to the frames taken.
            self.stats.dropped(1);
        }
    }

    /// Publishes an empty reply carrying `status`.
    fn reject(&mut self, ports: &Ports, mut reply: DepthHeader, status: Status) {
        reply.status = status.code();
        self.stats.rejected(status);
        let count = self.stats.snapshot_rejections(status);
        // Every bad frame is counted; only some are logged, so that a broken client cannot flood the log.
        if count.is_power_of_two() {
            eprintln!(
                "vopyd serve: rejected frame {} with {status} ({count} so far)",
                reply.seq
            );
        }
        reply.t_finished_ns = monotonic_ns();
        self.publish_empty(ports, reply, true);
    }

    /// Publishes a reply without a map (a rejection or a drop).
    fn publish_empty(&self, ports: &Ports, reply: DepthHeader, notify: bool) -> bool {
        match ports.empty.loan_slice_uninit(0) {
            Ok(mut out) => {
                *out.user_header_mut() = reply;
                self.send(ports, out.write_from_slice(&[]), reply.seq, notify)
            }
            Err(e) => {
                eprintln!(
                    "vopyd serve: no shared memory for the reply to frame {}: {e}",
                    reply.seq
                );
                false
            }
        }
    }

    /// Publishes a reply, and wakes the clients if `notify`.
    fn send(
        &self,
        ports: &Ports,
        out: iceoryx2::sample_mut::SampleMut<Ipc, [f32], DepthHeader>,
        seq: u64,
        notify: bool,
    ) -> bool {
        if let Err(e) = out.send() {
            eprintln!("vopyd serve: publishing the reply to frame {seq} failed: {e}");
            return false;
        }
        if notify {
            self.notify(ports);
        }
        true
    }

    fn notify(&self, ports: &Ports) {
        if let Err(e) = ports.depth_notifier.notify() {
            eprintln!("vopyd serve: notifying the clients of a reply failed: {e}");
        }
    }

    fn publish_stats(&mut self, log: bool) {
        let snapshot = self.stats.snapshot();
        if log {
            eprintln!("vopyd serve: {}", snapshot.line());
        }
        if let Err(e) = write_snapshot(&self.settings.stats_file, &snapshot) {
            eprintln!(
                "vopyd serve: cannot write stats to {}: {e}",
                self.settings.stats_file.display()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::missed_between;

    #[test]
    fn sequence_gaps_cannot_overflow() {
        assert_eq!(missed_between(5, 6), 0);
        assert_eq!(missed_between(5, 9), 3);
        assert_eq!(missed_between(9, 5), 0);
        assert_eq!(missed_between(5, 5), 0);
        assert_eq!(missed_between(u64::MAX, 0), 0);
        assert_eq!(missed_between(u64::MAX, u64::MAX), 0);
        assert_eq!(missed_between(0, u64::MAX), 0);
        assert_eq!(missed_between(u64::MAX - 3, u64::MAX), 2);
    }
}
