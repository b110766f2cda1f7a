//! The `minenav` command line: simulate, replay, evaluate, decode, solve pose graphs, maps.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "minenav",
    version,
    about = "Navigation and global mapping for underground coal mines"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a mine roadway and its sensors: writes sensors.mcap, truth.tum and config.toml.
    Sim(minenav::sim::SimArgs),
    /// Compare an estimated trajectory with the truth (APE, RPE, start-to-end, yaw).
    Eval(minenav::eval::EvalArgs),
    /// Run the estimator on a recorded sensor log: writes OUT/trajectory.tum and OUT/summary.json.
    Replay(minenav::replay::ReplayArgs),
    /// Decode a sensor capture and print one JSON object per measurement.
    Decode(DecodeArgs),
    /// The main job on a built-in default: simulate a mine, estimate, report accuracy.
    Demo(minenav::demo::DemoArgs),
    /// Pose graphs: `graph solve IN.g2o` optimises a g2o file.
    Graph(minenav::graph_cmd::GraphArgs),
    /// The daemon: live drivers (or --replay LOG), the estimator, the iceoryx2 pose publisher.
    Run(minenav::run::RunArgs),
    /// Check a configuration file: every error with its key and line.
    CheckConfig(minenav::run::CheckConfigArgs),
    /// The global map of a replay: `map info OUT`, `map export OUT -o DIR`.
    Map(minenav::map_cmd::MapArgs),
    /// The running daemon's health (its latest report), as text or --json.
    Status(minenav::run::StatusArgs),
    /// Lay out the binary, the systemd unit, sysusers/tmpfiles files and configs under --prefix.
    Install(minenav::install::InstallArgs),
}

/// Arguments of `minenav decode`.
#[derive(clap::Args, Debug)]
struct DecodeArgs {
    /// kvh, ouster (pcap), livox (pcap), candump, dwm1001, nmea.
    kind: String,
    /// The capture.
    file: std::path::PathBuf,
    /// Sensor metadata (Ouster JSON).
    #[arg(long)]
    metadata: Option<std::path::PathBuf>,
    /// Driver configuration (TOML).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Write each assembled LiDAR frame as PLY (x y z intensity t) into this directory.
    #[arg(long)]
    points_dir: Option<std::path::PathBuf>,
}

fn decode(args: &DecodeArgs) -> anyhow::Result<()> {
    let opts = minenav_drivers::decode::DecodeOptions {
        metadata: args.metadata.clone(),
        config: args.config.clone(),
        points_dir: args.points_dir.clone(),
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let summary = minenav_drivers::decode::decode(&args.kind, &args.file, &opts, &mut out)?;
    std::io::Write::flush(&mut out)?;
    eprintln!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn main() -> ExitCode {
    use std::io::IsTerminal;
    // No colour codes into journald or a file; NO_COLOR (no-color.org) turns them off too.
    let ansi = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    tracing_subscriber::fmt()
        .with_ansi(ansi)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => minenav::sim::run(&args),
        Command::Eval(args) => minenav::eval::run(&args),
        Command::Replay(args) => minenav::replay::run(&args),
        Command::Decode(args) => decode(&args),
        Command::Demo(args) => minenav::demo::run(&args),
        Command::Graph(args) => minenav::graph_cmd::run(&args),
        Command::Run(args) => minenav::run::run(&args),
        Command::CheckConfig(args) => minenav::run::check_config(&args),
        Command::Map(args) => minenav::map_cmd::run(&args),
        Command::Status(args) => minenav::run::status(&args),
        Command::Install(args) => minenav::install::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
