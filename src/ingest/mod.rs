//! Ingest: the boundary where plot and reference JSON, and ASTERIX, become domain types. Everything
//! past this module holds validated plots (known radar, finite values, range > 0,
//! azimuth in [0, 360), radians inside).

pub mod asterix;
pub mod parse;
pub mod tcp;

pub use parse::{InputError, Parser, Plot, ReferencePoint};
