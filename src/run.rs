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
