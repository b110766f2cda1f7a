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
    let report = runtime::run(&cfg, &input, stop)?;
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
                return Err(e.context(format!(
                    "no minenav daemon answers on {prefix:?} (is it running, with the same \
                     iceoryx2 config?)"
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
