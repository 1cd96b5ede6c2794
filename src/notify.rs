//! systemd's notify protocol for `vopyd serve`: READY once the engine is
//! warm, WATCHDOG pings from the inference loop, STATUS lines with the
//! service's numbers, STOPPING on shutdown.
//!
//! Outside systemd (no `NOTIFY_SOCKET`) every call is a no-op, so the server
//! runs the same under a terminal, a test or a unit.

use sd_notify::NotifyState;
use std::time::{Duration, Instant};

/// Talks to the service manager, if there is one.
#[derive(Debug)]
pub struct Notifier {
    enabled: bool,
    watchdog: Option<Duration>,
    last_ping: Option<Instant>,
    warned: bool,
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET` and the watchdog settings (`WATCHDOG_USEC`,
    /// `WATCHDOG_PID`) that systemd passes to `Type=notify` services.
    pub fn from_env() -> Notifier {
        Notifier {
            enabled: std::env::var_os("NOTIFY_SOCKET").is_some(),
            watchdog: sd_notify::watchdog_enabled(),
            last_ping: None,
            warned: false,
        }
    }

    /// Whether a service manager listens.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The watchdog timeout systemd enforces, if any (`WatchdogSec=`).
    pub fn watchdog_timeout(&self) -> Option<Duration> {
        self.watchdog
    }

    /// How often to ping: half the timeout, so one late wake-up is not fatal.
    pub fn ping_interval(&self) -> Option<Duration> {
        self.watchdog.map(|t| t / 2)
    }

    /// The longest the server loop may sleep between checks so that pings stay on time.
    pub fn max_sleep(&self, otherwise: Duration) -> Duration {
        self.ping_interval().map_or(otherwise, |i| i.min(otherwise))
    }

    /// READY=1 with a status line: call after the model is loaded, the
    /// pipelines are built and a warm-up frame has run.
    pub fn ready(&mut self, status: &str) {
        self.send(&[NotifyState::Ready, NotifyState::Status(status)]);
        self.last_ping = Some(Instant::now());
    }

    /// Replaces the STATUS line shown by `systemctl status`.
    pub fn status(&mut self, status: &str) {
        self.send(&[NotifyState::Status(status)]);
    }

    /// Sends WATCHDOG=1 when half the watchdog timeout has passed since the
    /// last ping. Call it from the inference loop, never from a side thread:
    /// a loop stuck in the GPU must stop the pings.
    pub fn ping_if_due(&mut self, now: Instant) {
        let Some(interval) = self.ping_interval() else {
            return;
        };
        if self
            .last_ping
            .is_none_or(|last| now.duration_since(last) >= interval)
        {
            self.send(&[NotifyState::Watchdog]);
            self.last_ping = Some(now);
        }
    }

    /// STOPPING=1: the frame in flight is being finished before exit.
    pub fn stopping(&mut self, status: &str) {
        self.send(&[NotifyState::Stopping, NotifyState::Status(status)]);
    }

    fn send(&mut self, states: &[NotifyState<'_>]) {
        if !self.enabled {
            return;
        }
        if let Err(err) = sd_notify::notify(states) {
            // A broken notify socket must not stop the depth service; say it once.
            if !self.warned {
                eprintln!("warning: cannot notify systemd ({err}); continuing without it");
                self.warned = true;
            }
        }
    }
}
