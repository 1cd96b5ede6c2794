//! The systemd deployment: the unit against systemd 237, systemd-analyze,
//! and install/uninstall into a staging root.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `[Section]` → keys, from a systemd unit or the directive list.
fn sections(text: &str) -> BTreeMap<String, Vec<String>> {
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut current = String::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = name.to_string();
            continue;
        }
        let key = line.split('=').next().unwrap().trim().to_string();
        out.entry(current.clone()).or_default().push(key);
    }
    out
}

fn unit_text() -> String {
    std::fs::read_to_string(repo().join("deploy/vopyd.service")).unwrap()
}

#[test]
fn the_unit_uses_only_directives_systemd_237_knows() {
    let known = sections(
        &std::fs::read_to_string(repo().join("deploy/systemd-237-directives.txt")).unwrap(),
    );
    let unit = sections(&unit_text());
    for (section, keys) in &unit {
        let allowed: BTreeSet<&String> = known
            .get(section)
            .unwrap_or_else(|| panic!("section [{section}] is not in the systemd 237 list"))
            .iter()
            .collect();
        for key in keys {
            assert!(
                allowed.contains(key),
                "[{section}] {key} is not a systemd 237 directive"
            );
        }
    }
    // Directives that came later must not sneak into the list itself.
    let all: BTreeSet<&String> = known.values().flatten().collect();
    for newer in [
        "ProtectHostname",
        "ProtectKernelLogs",
        "ProtectClock",
        "PrivateMounts",
        "RestrictSUIDSGID",
        "ProtectProc",
        "OOMPolicy",
        "ExecCondition",
    ] {
        assert!(
            !all.contains(&newer.to_string()),
            "{newer} is newer than systemd 237"
        );
    }
}

#[test]
fn the_unit_is_a_watched_notify_service_that_keeps_its_shared_memory() {
    let text = unit_text();
    let lines: BTreeSet<&str> = text.lines().map(str::trim).collect();
    for required in [
        "Type=notify",
        "NotifyAccess=main",
        "Restart=on-failure",
        "RemoveIPC=no",
        "User=vopyd",
        "Group=vopyd",
    ] {
        assert!(lines.contains(required), "missing {required}");
    }
    assert!(
        lines.iter().any(|l| l.starts_with("WatchdogSec=")),
        "missing WatchdogSec"
    );
    assert!(
        lines.contains("ReadWritePaths=/dev/shm /run/vopyd"),
        "shared memory must stay writable"
    );
    // Either would hide the GPU nodes or the clients' shared files.
    assert!(!lines
        .iter()
        .any(|l| l.starts_with("PrivateDevices=yes") || l.starts_with("PrivateTmp=yes")));
}

#[test]
fn systemd_analyze_verify_has_no_warnings() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        panic!("systemd-analyze is missing: apt-get install systemd (.ci/setup does)");
    }
    let dir = tempfile::tempdir().unwrap();
    // verify checks that ExecStart exists: point it at the binary under test.
    let unit = unit_text().replace("/usr/local/bin/vopyd", env!("CARGO_BIN_EXE_vopyd"));
    let path = dir.path().join("vopyd.service");
    std::fs::write(&path, unit).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // It exits 0 on warnings, so the verdict is its silence.
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify: {stderr}"
    );
}

fn run(script: &str, stage: &Path, args: &[&str]) -> String {
    let out = Command::new("bash")
        .arg(repo().join("deploy").join(script))
        .args(args)
        .env("DESTDIR", stage)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every path under `root` with its mode and content hash, for comparing trees.
fn tree(root: &Path) -> BTreeMap<String, (u32, u64, Option<PathBuf>)> {
    use std::os::unix::fs::MetadataExt;
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let meta = std::fs::symlink_metadata(&path).unwrap();
            let rel = path.strip_prefix(root).unwrap().display().to_string();
            if meta.is_dir() {
                stack.push(path);
                continue;
            }
            let link = meta
                .file_type()
                .is_symlink()
                .then(|| std::fs::read_link(&path).unwrap());
            let sum = if link.is_none() {
                std::fs::read(&path)
                    .unwrap()
                    .iter()
                    .map(|&b| b as u64)
                    .sum()
            } else {
                0
            };
            out.insert(rel, (meta.mode() & 0o7777, sum, link));
        }
    }
    out
}

#[test]
fn install_is_idempotent_keeps_an_edited_config_and_uninstall_removes_it() {
    let stage = tempfile::tempdir().unwrap();
    let root = stage.path();
    let bin = env!("CARGO_BIN_EXE_vopyd");
    run("install.sh", root, &[bin]);
    for (path, mode) in [
        ("usr/local/bin/vopyd", 0o755),
        ("etc/systemd/system/vopyd.service", 0o644),
        ("etc/tmpfiles.d/vopyd.conf", 0o644),
        ("etc/sysusers.d/vopyd.conf", 0o644),
        ("etc/vopyd/vopyd.toml", 0o644),
        ("etc/iceoryx2/iceoryx2.toml", 0o644),
        ("usr/local/share/doc/vopyd/README.md", 0o644),
        // The C client: the library cargo built beside this test (a dev-dependency).
        ("usr/local/include/vopyd/vopyd_client.h", 0o644),
        ("usr/local/include/vopyd/vopyd_ipc.h", 0o644),
        ("usr/local/lib/libvopyd_client.so", 0o755),
        ("usr/local/lib/libvopyd_client.a", 0o644),
        ("usr/local/lib/pkgconfig/vopyd_client.pc", 0o644),
    ] {
        use std::os::unix::fs::PermissionsExt;
        let meta =
            std::fs::metadata(root.join(path)).unwrap_or_else(|_| panic!("{path} not installed"));
        assert_eq!(meta.permissions().mode() & 0o777, mode, "{path}");
    }
    assert_eq!(
        std::fs::read(root.join("usr/local/bin/vopyd")).unwrap(),
        std::fs::read(bin).unwrap()
    );
    let pc = std::fs::read_to_string(root.join("usr/local/lib/pkgconfig/vopyd_client.pc")).unwrap();
    assert!(
        pc.contains("prefix=/usr/local\n")
            && pc.contains("Cflags: -I${includedir}/vopyd")
            && pc.contains("Version: 0.1.0"),
        "{pc}"
    );
    let wants = root.join("etc/systemd/system/multi-user.target.wants/vopyd.service");
    assert!(std::fs::symlink_metadata(&wants).is_ok(), "not enabled");

    let first = tree(root);
    run("install.sh", root, &[bin]);
    assert_eq!(tree(root), first, "a second install changed the tree");

    let config = root.join("etc/vopyd/vopyd.toml");
    let edited = std::fs::read_to_string(&config)
        .unwrap()
        .replace("queue = 2", "queue = 4");
    std::fs::write(&config, &edited).unwrap();
    let log = run("install.sh", root, &[bin]);
    assert!(log.contains("kept your /etc/vopyd/vopyd.toml"), "{log}");
    assert_eq!(std::fs::read_to_string(&config).unwrap(), edited);
    assert!(root.join("etc/vopyd/vopyd.toml.default").exists());

    run("uninstall.sh", root, &[]);
    for gone in [
        "usr/local/bin/vopyd",
        "etc/systemd/system/vopyd.service",
        "etc/tmpfiles.d/vopyd.conf",
        "usr/local/lib/libvopyd_client.so",
        "usr/local/lib/pkgconfig/vopyd_client.pc",
        "usr/local/include/vopyd",
    ] {
        assert!(!root.join(gone).exists(), "{gone} left behind");
    }
    assert!(std::fs::symlink_metadata(&wants).is_err(), "still enabled");
    assert!(
        config.exists(),
        "uninstall without --purge keeps the config"
    );
    run("uninstall.sh", root, &["--purge"]);
    assert!(!config.exists());
    assert!(!root.join("etc/iceoryx2/iceoryx2.toml").exists());
}

#[test]
fn install_refuses_a_missing_binary_with_the_fix() {
    let stage = tempfile::tempdir().unwrap();
    let out = Command::new("bash")
        .arg(repo().join("deploy/install.sh"))
        .arg("/nonexistent/vopyd")
        .env("DESTDIR", stage.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cross/build-aarch64.sh"));
}

#[test]
fn the_installed_config_is_the_servers_defaults() {
    let path = repo().join("deploy/vopyd.toml");
    let config =
        vopyd::service::Config::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut expected = vopyd::service::Config::default();
    expected.model.baseline_m = Some(0.54);
    // The one deliberate difference: the file names the model install.sh
    // installs, which is the same model the binary serves without the key.
    expected.model.weights = Some("/usr/local/share/vopyd/models/vopydnet.safetensors".into());
    let installed = repo().join("models/vopydnet.safetensors");
    assert_eq!(
        std::fs::read(&installed).unwrap(),
        vopyd::sample::VOPYDNET_MODEL,
        "the embedded default is the file install.sh installs"
    );
    expected.service.stats_file = Some("/run/vopyd/vopyd.stats.json".into());
    assert_eq!(
        config, expected,
        "deploy/vopyd.toml drifted from the server's defaults"
    );
}

/// deploy/iceoryx2.toml in the form iceoryx2 0.10 reads: a server started
/// with it (as ./config/iceoryx2.toml, with the root moved into a temporary
/// directory) puts its service files below that root.
#[test]
fn the_shipped_iceoryx2_config_moves_the_root() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("iox-root");
    std::fs::create_dir_all(dir.path().join("config")).unwrap();
    std::fs::create_dir_all(&root).unwrap();
    let shipped = std::fs::read_to_string(repo().join("deploy/iceoryx2.toml")).unwrap();
    let moved = shipped.replace("/run/vopyd/iceoryx2/", &format!("{}/", root.display()));
    assert_ne!(moved, shipped);
    std::fs::write(dir.path().join("config/iceoryx2.toml"), moved).unwrap();
    let name = format!("deploycfg{}", std::process::id());
    let mut server = Command::new(env!("CARGO_BIN_EXE_vopyd"))
        .args([
            "serve",
            "--name",
            &name,
            "--size",
            "64x128",
            "--backend",
            "cpu",
        ])
        .args([
            "--stats-file",
            &dir.path().join("stats.json").display().to_string(),
        ])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let services = root.join("services");
    let found = loop {
        let n = std::fs::read_dir(&services).map(|d| d.count()).unwrap_or(0);
        if n >= 4 || std::time::Instant::now() > deadline {
            break n;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    unsafe { libc::kill(server.id() as i32, libc::SIGTERM) };
    let status = server.wait().unwrap();
    assert!(
        found >= 4,
        "{found} service files under {}",
        services.display()
    );
    assert!(status.success(), "{status}");
}
