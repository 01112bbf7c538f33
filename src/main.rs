//! The `gridlock` command: parses arguments and hands over to the library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use gridlock::cli;

#[derive(Parser)]
#[command(
    name = "gridlock",
    version,
    about = "Keeps a network of radars registered"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Estimate every radar's biases from recorded plots.
    Estimate(cli::EstimateArgs),
    /// Simulate a scenario into plots, reference positions and truth.
    Simulate(cli::SimulateArgs),
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Estimate(args) => cli::estimate(&args, &mut std::io::stdout().lock()),
        Command::Simulate(args) => cli::simulate(&args).map(|_| ()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gridlock: {e}");
            ExitCode::FAILURE
        }
    }
}
