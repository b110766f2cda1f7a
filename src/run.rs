//! `minenav run --config C [--replay LOG [--speed X]]` (the daemon) and
//! `minenav check-config FILE`.

use crate::config::Config;
use crate::runtime::{self, Input};
use anyhow::Result;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Arguments of `minenav run`.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The configuration (devices, estimator, services).
    #[arg(long)]
    pub config: PathBuf,
    /// A recorded sensor log (MCAP) in place of the live drivers.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// With --replay: play the log this many times faster than real time.
    #[arg(long, default_value_t = 1.0, requires = "replay")]
    pub speed: f64,
    /// Record the live view's channels (`[view]`, docs/formats.md) into this MCAP file, which
    /// Foxglove opens offline.
    #[arg(long, value_name = "FILE")]
    pub record_view: Option<PathBuf>,
}

pub fn run(args: &RunArgs) -> Result<()> {
    let cfg = Config::load(&args.config)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let input = match &args.replay {
        Some(log) => Input::Replay {
            log: log.clone(),
            speed: args.speed,
        },
        None => Input::Live,
    };
    let report = runtime::run(&cfg, &input, stop, args.record_view.clone())?;
    eprintln!(
        "run: {} poses published; aligned: {}; wheel updates {}; publish failures {}; \
         keyframes {} queued, {} refused (backend queue full)",
        report.poses,
        report.aligned,
        report.counters.wheel_updates,
        report.publish_failures,
        report.keyframes,
        report.keyframes_refused
    );
    if let Some(r) = &report.recorder {
        eprintln!(
            "run: recorded {} of {} measurements in {} files ({} refused by the full queue, {} \
             disk errors, {} lost to the disk, {} files removed for the budget)",
            r.written,
            r.handed,
            r.files_opened,
            r.queue_full,
            r.disk_errors,
            r.dropped_disk,
            r.files_removed
        );
    }
    Ok(())
}

/// Arguments of `minenav check-config`.
#[derive(clap::Args, Debug)]
pub struct CheckConfigArgs {
    pub file: PathBuf,
}

pub fn check_config(args: &CheckConfigArgs) -> Result<()> {
    let cfg = Config::load(&args.file)?;
    let wiring = runtime::Wiring::new(Arc::new(AtomicBool::new(false)));
    // The devices too: a live config must name usable driver settings.
    if cfg.imu.device.is_some() {
        runtime::live::plan(&cfg, &wiring)?;
    }
    println!("{}: ok", args.file.display());
    Ok(())
}

/// Arguments of `minenav status`.
#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// The daemon's configuration (its service prefix and iceoryx2 config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// How long to wait for a health report, s.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
}

/// `minenav status`: the daemon's latest health report (it publishes one per second, and a
/// late subscriber gets the newest at once). Fails if no daemon answers.
pub fn status(args: &StatusArgs) -> Result<()> {
    use crate::runtime::publisher::{node_builder, open_health_subscriber};
    use std::time::{Duration, Instant};
    let cfg = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let node = node_builder(cfg.daemon.iceoryx2_config.as_deref())?
        .create::<iceoryx2::prelude::ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create an iceoryx2 node: {e:?}"))?;
    let prefix = &cfg.daemon.service_prefix;
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout_s.max(0.0));
    // Open once and wait: the publisher hands its latest report (history 1) to a new
    // subscriber when it next publishes.
    let sub = loop {
        match open_health_subscriber(&node, prefix) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => {
                let hint = cfg
                    .daemon
                    .iceoryx2_config
                    .as_deref()
                    .and_then(unit_shm_hint)
                    .unwrap_or_default();
                return Err(e.context(format!(
                    "no minenav daemon answers on {prefix:?} (is it running, with the same \
                     iceoryx2 config?){hint}"
                )));
            }
        }
    };
    // The history hands over the last report, up to a second old: wait for one made after we
    // asked (the next, within a second), and print an older one only when none comes in time.
    let asked_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    let mut latest = None;
    let health = loop {
        while let Some(s) = sub
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            latest = Some(*s);
        }
        match latest {
            Some(h) if h.t_ns >= asked_ns => break h,
            _ if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            Some(h) => {
                eprintln!(
                    "status: no new report within {} s; the last one is {:.1} s old",
                    args.timeout_s,
                    (asked_ns - h.t_ns) as f64 * 1e-9
                );
                break h;
            }
            None => anyhow::bail!("{prefix}/health: no report within {} s", args.timeout_s),
        }
    };
    let v = crate::runtime::payload::health_json(&health);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", crate::runtime::payload::health_text(&health));
    }
    Ok(())
}

/// The deployed unit keeps its shared memory in `shm/` beside iceoryx2's root path
/// (`/run/minenav/shm`, bound over the unit's `/dev/shm`): a `status` run from a plain shell
/// sees the services but not their segments. When that directory holds segments, says how to
/// run `status` as a consumer runs.
fn unit_shm_hint(iceoryx2_config: &std::path::Path) -> Option<String> {
    let text = std::fs::read_to_string(iceoryx2_config).ok()?;
    let value: toml::Value = toml::from_str(&text).ok()?;
    let root = value.get("global")?.get("root-path")?.as_str()?;
    let shm = std::path::Path::new(root.trim_end_matches('/'))
        .parent()?
        .join("shm");
    std::fs::read_dir(&shm).ok()?.next()?.ok()?;
    Some(format!(
        "; the daemon's shared memory is in {dir}, which its unit binds over /dev/shm: run \
         status the same way, e.g. `systemd-run --pipe --wait -p User=$USER -p \
         SupplementaryGroups=minenav -p BindPaths={dir}:/dev/shm minenav status --config …`",
        dir = shm.display()
    ))
}

#[cfg(test)]
mod tests {
    use super::unit_shm_hint;

    #[test]
    fn status_names_the_units_shared_memory_when_it_holds_segments() {
        let d = tempfile::tempdir().unwrap();
        let cfg = d.path().join("iceoryx2.toml");
        let root = d.path().join("iceoryx2");
        std::fs::write(
            &cfg,
            format!("[global]\nroot-path = \"{}/\"\n", root.display()),
        )
        .unwrap();
        // No shm directory, then an empty one: nothing to say.
        assert_eq!(unit_shm_hint(&cfg), None);
        std::fs::create_dir(d.path().join("shm")).unwrap();
        assert_eq!(unit_shm_hint(&cfg), None);
        std::fs::write(d.path().join("shm/iox2_segment"), b"").unwrap();
        let hint = unit_shm_hint(&cfg).unwrap();
        assert!(
            hint.contains(&format!("BindPaths={}/shm:/dev/shm", d.path().display())),
            "{hint}"
        );
        // A config that is not iceoryx2's, or none: no hint, never an error of its own.
        std::fs::write(&cfg, "not toml [").unwrap();
        assert_eq!(unit_shm_hint(&cfg), None);
        assert_eq!(unit_shm_hint(&d.path().join("missing.toml")), None);
    }
}
