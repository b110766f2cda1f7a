//! Issue 17: the shipped unit under a real systemd, its full sandbox on, and a consumer in
//! another unit, as another user (nobody, group minenav), reading the pose; the unit
//! restarted under a connected consumer; stopped and started mid-drive with a state file (the
//! consumer sees RESUMED poses within 0.1 m of the truth); and, where the kernel has cgroup2,
//! the unit's IPAddressAllow=/IPAddressDeny= filter tried from inside the unit's cgroup.
//!
//! `tests/systemd/boot_unit.sh` does it: systemd boots as PID 1 of new namespaces on an overlay
//! of the host's root (a tmpfs upper layer takes every write), so the machine needs no systemd
//! of its own — only root, `unshare`, overlayfs and /lib/systemd/systemd. It needs root and
//! takes about a minute, so it runs only when asked:
//!
//! ```sh
//! cargo build --release --example pose_consumer
//! sudo MINENAV_SYSTEMD_TEST=1 cargo test --release --test daemon_systemd
//! ```

use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_minenav");

#[test]
fn the_unit_runs_under_systemd_and_a_consumer_unit_reads_the_pose() {
    if std::env::var("MINENAV_SYSTEMD_TEST").as_deref() != Ok("1") {
        eprintln!("skipped: set MINENAV_SYSTEMD_TEST=1 (as root) to boot systemd");
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let consumer = Path::new(BIN)
        .parent()
        .unwrap()
        .join("examples")
        .join("pose_consumer");
    if !consumer.exists() {
        // The example is not built by `cargo test --test ...`: build it in the same profile.
        let mut c = Command::new(env!("CARGO"));
        c.args(["build", "--example", "pose_consumer"])
            .current_dir(root);
        if !cfg!(debug_assertions) {
            c.arg("--release");
        }
        assert!(
            c.status().unwrap().success(),
            "building the example consumer"
        );
    }
    let out = Command::new("bash")
        .arg(root.join("tests/systemd/boot_unit.sh"))
        .arg(BIN)
        .arg(&consumer)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    eprintln!("{stderr}");
    assert!(
        out.status.success(),
        "boot_unit.sh failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    assert!(
        stdout.contains("PASS") || stdout.contains("SKIP"),
        "{stdout}"
    );
}
