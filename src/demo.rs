//! `minenav demo`: the main job on a built-in default — simulate a mine, run the estimator on
//! the log, build the global map, and report accuracy against the simulator's truth. Everything
//! lands in one folder (default `minenav-demo/`), and the end of the output says where.
//!
//! The default is roadway-500m with one OS1-64 (`scenarios/variants/roadway-500m-demo.toml`,
//! embedded): a quarter of the paper's LiDAR data, so a newcomer's first run is short;
//! `--full` runs the paper's two OS1-128 (builtin `roadway-500m`).

use crate::eval;
use crate::replay::{self, ReplayArgs};
use crate::sim::{Scenario, SimOptions, simulate};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The demo's default scenario: roadway-500m with one OS1-64.
const DEMO_SCENARIO: &str = include_str!("../scenarios/variants/roadway-500m-demo.toml");

/// Arguments of `minenav demo`.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Built-in scenario or scenario file (default: roadway-500m with one OS1-64; with
    /// `--full`, the paper's two OS1-128).
    pub scenario: Option<String>,
    /// Working directory (sim/, est/, the plots and accuracy.json go here).
    #[arg(short = 'o', long = "out", default_value = "minenav-demo")]
    pub out: PathBuf,
    /// The paper's LiDAR set-up: two OS1-128 (a ~4 GB log, about three times as long).
    #[arg(long, conflicts_with = "scenario")]
    pub full: bool,
    /// Leave the LiDARs out: INS + wheels only (a 100 MB log, no map).
    #[arg(long)]
    pub no_lidar: bool,
    /// Parts of the estimator to switch off (as `replay --disable`).
    #[arg(long, value_delimiter = ',')]
    pub disable: Vec<String>,
}

fn scenario(args: &DemoArgs) -> Result<Scenario> {
    match (&args.scenario, args.full) {
        (Some(s), _) => Scenario::load(s),
        (None, true) => Scenario::load("roadway-500m"),
        (None, false) => Scenario::from_toml(DEMO_SCENARIO, "builtin:roadway-500m-demo"),
    }
}

fn show(what: &str, path: &Path) {
    if path.exists() {
        println!("  {what:<22} {}", path.display());
    }
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let scenario = scenario(args)?;
    let sim_dir = args.out.join("sim");
    let est_dir = args.out.join("est");
    eprintln!(
        "1/3 simulating {} into {}",
        scenario.source_name,
        sim_dir.display()
    );
    let clock = Instant::now();
    simulate(
        &scenario,
        &sim_dir,
        &SimOptions {
            no_lidar: args.no_lidar,
            progress: true,
        },
    )?;
    let sim_s = clock.elapsed().as_secs_f64();
    eprintln!(
        "2/3 estimating (replay) and mapping into {}",
        est_dir.display()
    );
    let clock = Instant::now();
    replay::run(&ReplayArgs {
        log: sim_dir.join("sensors.mcap"),
        config: sim_dir.join("config.toml"),
        output: est_dir.clone(),
        disable: args.disable.clone(),
        quiet: false,
        localize: None,
        view: Default::default(),
    })?;
    let replay_s = clock.elapsed().as_secs_f64();
    eprintln!("3/3 evaluating against the truth");
    let clock = Instant::now();
    let truth = eval::read_tum(sim_dir.join("truth.tum"))?;
    let est = eval::read_tum(est_dir.join("trajectory.tum"))?;
    let e = eval::evaluate(&truth, &est, eval::sync::DEFAULT_MAX_DIFF_S)?;
    let plots =
        eval::plot::write_plots(&e, &args.out.join("plots")).context("cannot write the plots")?;
    let json = args.out.join("accuracy.json");
    std::fs::write(
        &json,
        serde_json::to_string_pretty(&eval::report::to_json(&e))? + "\n",
    )
    .with_context(|| format!("cannot write {}", json.display()))?;
    let eval_s = clock.elapsed().as_secs_f64();
    let log_mb =
        std::fs::metadata(sim_dir.join("sensors.mcap")).map_or(0.0, |m| m.len() as f64 / 1e6);
    let timing = serde_json::json!({
        "simulate_s": sim_s, "replay_and_map_s": replay_s, "evaluate_s": eval_s,
        "log_mb": log_mb,
    });
    let demo_timing = args.out.join("demo_timing.json");
    std::fs::write(&demo_timing, serde_json::to_string_pretty(&timing)? + "\n")
        .with_context(|| format!("cannot write {}", demo_timing.display()))?;
    println!("{}", eval::report::to_table(&e));
    println!(
        "simulate {sim_s:.0} s ({log_mb:.0} MB log), replay + map {replay_s:.0} s, evaluate {eval_s:.0} s"
    );
    println!("results in {}:", args.out.display());
    show("map (LAS 1.4, georef.)", &est_dir.join("map.las"));
    show("map (PCD)", &est_dir.join("map.pcd"));
    show("map (PLY)", &est_dir.join("map.ply"));
    show("picture", &est_dir.join("map.png"));
    show("picture (SVG)", &est_dir.join("map.svg"));
    show("trajectory (TUM)", &est_dir.join("trajectory.tum"));
    show("trajectory (GeoJSON)", &est_dir.join("trajectory.geojson"));
    show("targets (GeoJSON)", &est_dir.join("targets.geojson"));
    show("accuracy", &json);
    for p in &plots {
        show("accuracy plot", p);
    }
    show("per-stage timing", &est_dir.join("timing.json"));
    show("demo timing", &demo_timing);
    show("run summary", &est_dir.join("summary.json"));
    println!(
        "  (`minenav map info {}` describes the map; `minenav map export {} -o DIR` writes it again)",
        est_dir.display(),
        est_dir.display()
    );
    Ok(())
}
