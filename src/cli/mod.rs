//! The command-line tools, one file per command: [`estimate`] (offline registration of
//! recorded plots, its table and truth comparison in [`summary`]), [`simulate`] (scenario
//! → plots, references, truth; or streamed to a service), [`report`], [`serve`] (and
//! `openapi`), [`demo`], and the ASTERIX tools in [`asterix`]. Output goes to stdout,
//! progress to stderr when it is a terminal ([`progress`]).

pub mod asterix;
mod demo;
mod estimate;
mod progress;
pub mod report;
mod serve;
mod simulate;
mod summary;

pub use demo::{DemoArgs, demo};
pub use estimate::{EstimateArgs, estimate};
use estimate::{Format, Solved, solve};
pub use serve::{ServeArgs, print_openapi, serve};
pub use simulate::{SimulateArgs, simulate, write_output};

use crate::ingest::parse::FileError;

/// A command-line failure: what to print before exiting non-zero.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Input(#[from] FileError),
    #[error(transparent)]
    Simulation(#[from] crate::simulate::SimError),
    #[error(transparent)]
    Storage(#[from] crate::storage::StorageError),
    #[error("{0}")]
    Io(String),
}
