//! The `minenav` command line: simulate, replay, evaluate, decode.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "minenav", version, about = "Navigation and global mapping for underground coal mines")]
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
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
