//! Ingest: the boundary where plot and reference JSON, and ASTERIX, become domain types,
//! and the listeners that take them in. Everything past this module holds validated
//! plots (known radar, finite values, range > 0, azimuth in [0, 360), radians inside).
//! Listeners hold only a [`Sink`]: the queue, the refusal counters, the configuration and
//! the corrections in force.

pub mod asterix;
pub mod duplicates;
mod lines;
pub mod parse;
pub mod sink;
pub mod tcp;

pub use parse::{InputError, Parser};
pub use sink::{Batch, Live, Queued, Sink};
