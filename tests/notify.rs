//! The notify protocol against a fake NOTIFY_SOCKET. One test in its own
//! binary, because it sets process-wide environment variables.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};
use vopyd::notify::Notifier;

fn receive(socket: &UnixDatagram) -> String {
    let mut buf = [0u8; 4096];
    let n = socket.recv(&mut buf).expect("a notify message");
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

#[test]
fn ready_status_watchdog_and_stopping_reach_the_socket() {
    // Outside systemd nothing is sent and nothing fails.
    std::env::remove_var("NOTIFY_SOCKET");
    let mut silent = Notifier::from_env();
    assert!(!silent.enabled());
    silent.ready("ignored");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    std::env::set_var("NOTIFY_SOCKET", &path);
    std::env::set_var("WATCHDOG_USEC", "4000000");
    std::env::set_var("WATCHDOG_PID", std::process::id().to_string());

    let mut n = Notifier::from_env();
    assert!(n.enabled());
    assert_eq!(n.watchdog_timeout(), Some(Duration::from_secs(4)));
    assert_eq!(n.ping_interval(), Some(Duration::from_secs(2)));
    assert_eq!(n.max_sleep(Duration::from_secs(10)), Duration::from_secs(2));
    assert_eq!(
        n.max_sleep(Duration::from_millis(500)),
        Duration::from_millis(500)
    );

    n.ready("warm: 25.0 FPS");
    assert_eq!(receive(&socket), "READY=1\nSTATUS=warm: 25.0 FPS\n");

    // Pings at half the timeout, measured from READY; none before.
    let t0 = Instant::now();
    n.ping_if_due(t0 + Duration::from_millis(1900));
    n.status("12 frames");
    assert_eq!(
        receive(&socket),
        "STATUS=12 frames\n",
        "no ping before half the timeout"
    );
    n.ping_if_due(t0 + Duration::from_millis(2100));
    assert_eq!(receive(&socket), "WATCHDOG=1\n");
    n.ping_if_due(t0 + Duration::from_millis(3000));
    n.ping_if_due(t0 + Duration::from_millis(4200));
    assert_eq!(receive(&socket), "WATCHDOG=1\n");

    n.stopping("draining");
    assert_eq!(receive(&socket), "STOPPING=1\nSTATUS=draining\n");

    // A watchdog meant for another process is not ours.
    std::env::set_var("WATCHDOG_PID", "1");
    assert_eq!(Notifier::from_env().watchdog_timeout(), None);
}
