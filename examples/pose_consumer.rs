//! A consumer of minenav's pose (docs/formats.md): waits on the pose event, reads every pose
//! the daemon published since, prints one JSON object per pose, and exits after `--count N`.
//! It outlives daemon restarts: a new `instance_id` is a new daemon (its `seq` starts at 0,
//! `RESUMED` in `status` says it carried the navigation state over); after a second without
//! poses it opens the service again.
//!
//! ```sh
//! cargo run --release --example pose_consumer -- [--prefix minenav] [--count 10] \
//!     [--iceoryx2-config /etc/minenav/iceoryx2.toml]
//! ```

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use minenav::runtime::payload::PosePayload;
use minenav::runtime::publisher::{node_builder, open_pose_subscriber, pose_service};
use std::path::PathBuf;
use std::time::{Duration, Instant};

type Ports = (
    Subscriber<ipc::Service, PosePayload, ()>,
    Listener<ipc::Service>,
);

fn open(node: &Node<ipc::Service>, prefix: &str) -> anyhow::Result<Ports> {
    let subscriber = open_pose_subscriber(node, prefix)?;
    let event = node
        .service_builder(&pose_service(prefix).as_str().try_into()?)
        .event()
        .open()
        .map_err(|e| anyhow::anyhow!("pose event: {e:?}"))?;
    let listener = event
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("listener: {e:?}"))?;
    Ok((subscriber, listener))
}

fn main() -> anyhow::Result<()> {
    let mut prefix = "minenav".to_string();
    let mut count: Option<u64> = None;
    let mut timeout = Duration::from_secs(60);
    let mut iox_config: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{a} needs a value"))
        };
        match a.as_str() {
            "--prefix" => prefix = value()?,
            "--count" => count = Some(value()?.parse()?),
            "--timeout-s" => timeout = Duration::from_secs_f64(value()?.parse()?),
            "--iceoryx2-config" => iox_config = Some(value()?.into()),
            other => anyhow::bail!(
                "unknown argument {other:?} (--prefix P, --count N, --timeout-s S, \
                 --iceoryx2-config FILE)"
            ),
        }
    }
    let node = node_builder(iox_config.as_deref())?
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let deadline = Instant::now() + timeout;
    let mut ports: Option<Ports> = None;
    let mut last_pose = Instant::now();
    let mut printed = 0u64;
    while Instant::now() < deadline {
        let Some((subscriber, listener)) = &ports else {
            // The daemon may start after us, or be restarting: wait for its services.
            match open(&node, &prefix) {
                Ok(p) => {
                    ports = Some(p);
                    last_pose = Instant::now();
                }
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
            continue;
        };
        // Sleep until the daemon says a pose is there (or 100 ms pass), then read them all.
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            last_pose = Instant::now();
            print_pose(&sample);
            printed += 1;
            if count.is_some_and(|n| printed >= n) {
                return Ok(());
            }
        }
        if last_pose.elapsed() > Duration::from_secs(1) {
            ports = None; // the daemon went: open again when it is back
        }
    }
    anyhow::bail!("timed out after {printed} poses")
}

fn print_pose(p: &PosePayload) {
    println!(
        "{}",
        serde_json::json!({
            "t_ns": p.t_ns,
            "seq": p.seq,
            "instance_id": p.instance_id,
            "position_m": p.position_m,
            "quaternion_xyzw": p.quaternion_xyzw,
            "velocity_mps": p.velocity_mps,
            "geodetic": p.geodetic,
            "status": p.status,
            "version": p.version,
        })
    );
}
