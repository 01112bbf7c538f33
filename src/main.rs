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
    /// Log as JSON lines instead of human-readable text.
    #[arg(long, global = true)]
    log_json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Estimate every radar's biases from recorded plots.
    Estimate(cli::EstimateArgs),
    /// Write a registration report (one self-contained HTML file) from a service's
    /// database or from an offline estimate.
    Report(cli::report::ReportArgs),
    /// Simulate a scenario into plots, reference positions and truth.
    Simulate(cli::SimulateArgs),
    /// Run the fusion service.
    Serve(cli::ServeArgs),
    /// Show the whole product on a simulated five-radar network.
    Demo(cli::DemoArgs),
    /// Print the service's OpenAPI 3.1 document.
    Openapi,
    /// Print every ASTERIX record of a capture or raw file as one JSON line.
    Decode(cli::asterix::DecodeArgs),
    /// Send an ASTERIX capture or raw file to a running service.
    Replay(cli::asterix::ReplayArgs),
}

fn main() -> ExitCode {
    let args = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn"));
    let quiet_demo = matches!(args.command, Command::Demo(_));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(if quiet_demo {
            tracing_subscriber::EnvFilter::new("warn")
        } else {
            filter
        })
        .with_writer(std::io::stderr)
        // Colour for a person at a terminal; never escape codes in a file or a pipe.
        .with_ansi(
            std::io::IsTerminal::is_terminal(&std::io::stderr())
                && std::env::var_os("NO_COLOR").is_none(),
        );
    if args.log_json {
        builder.json().init();
    } else {
        builder.init();
    }
    let result = match args.command {
        Command::Estimate(a) => cli::estimate(&a, &mut std::io::stdout().lock()),
        Command::Report(a) => runtime().and_then(|rt| rt.block_on(cli::report::report(&a))),
        Command::Simulate(a) => cli::simulate(&a).map(|_| ()),
        Command::Serve(a) => runtime().and_then(|rt| rt.block_on(cli::serve(&a))),
        Command::Demo(a) => runtime().and_then(|rt| rt.block_on(cli::demo(&a))),
        Command::Openapi => cli::print_openapi(),
        Command::Decode(a) => {
            cli::asterix::decode(&a, &mut std::io::BufWriter::new(std::io::stdout().lock()))
        }
        Command::Replay(a) => cli::asterix::replay(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("gridlock: {e}");
            ExitCode::FAILURE
        }
    }
}

fn runtime() -> Result<tokio::runtime::Runtime, cli::CliError> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| cli::CliError::Io(e.to_string()))
}
