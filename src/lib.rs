//! gridlock: keeps a network of radars registered.
//!
//! Every radar's plots carry systematic errors (range offset and gain, azimuth
//! north-alignment, surveyed site, time stamp). gridlock estimates them with the
//! sequential least squares registration method over the master→slave graph and
//! removes them.
//!
//! # Layers
//! A module imports only from its own layer and those below it (docs/ARCHITECTURE.md has
//! the picture; `tests/layers.rs` checks every `crate::` path against this list).
//!
//! 1. Foundations, importing nothing of the crate but each other downward:
//!    - [`domain`]: validated plots and reference positions, the six bias parameters,
//!      the corrections in force, the atmosphere that turns flight levels into heights.
//!    - [`asterix`]: the ASTERIX codec (CAT048, CAT034, CAT021 in; CAT048, CAT062 out)
//!      and the pcap/pcapng/raw capture reader.
//!    - [`infra`]: tokens ([`infra::auth`]), connection caps ([`infra::limits`]), TLS,
//!      the service's counters ([`infra::telemetry`]).
//! 2. [`geometry`]: flat and WGS84 frames, sites, the measurement model.
//! 3. [`config`]: the TOML network description, validated, with environment overrides.
//! 4. The flow of data, in order:
//!    - [`output`]: the UDP sender for ASTERIX destinations.
//!    - [`ingest`]: plot/reference JSON and ASTERIX parsed once into domain types; the
//!      NDJSON TCP and ASTERIX listeners, which hold only an [`ingest::Sink`].
//!    - [`alignment`]: the time-alignment buffer, per-radar target series, the
//!      alignment rule, the network's data clock that no single station moves, heights
//!      from flight levels, copies of a feed used once, and association of plots
//!      without an address.
//!    - [`registration`]: the weighted LSRM adjustment, the network modes, the noise
//!      estimated from the residuals, bias-change detection, and the integrity tests
//!      that exclude a faulty reference aircraft or take a late feed's latency off.
//!    - [`storage`]: runs and estimates as typed rows, SQLite or PostgreSQL; the
//!      leadership lease and run notices on PostgreSQL.
//!    - [`cluster`]: which instance leads (stores runs), from a lease with an expiry in PostgreSQL's clock.
//!    - [`tracks`]: corrected live tracks (Kalman), the split-distance figure.
//!    - [`simulate`]: scenarios, rotating-antenna plots, real trajectory replay, generated
//!      continental grids.
//! 5. [`pipeline`]: the tasks that own mutable state: the consumer (buffer and tracks),
//!    the registration runner (estimates in force), the CAT062 sender.
//! 6. [`api`]: the REST API and track stream (axum), on narrow handles.
//! 7. [`runtime`]: the wiring: binds listeners, starts and owns every task, reloads the
//!    configuration, stops within a bounded drain.
//! 8. [`cli`]: the command-line tools (`serve`, `demo`, `estimate`, `simulate`, `decode`,
//!    `replay`, `openapi`).

pub mod alignment;
pub mod api;
pub mod asterix;
pub mod cli;
pub mod cluster;
pub mod config;
pub mod domain;
pub mod geometry;
pub mod infra;
pub mod ingest;
pub mod output;
pub mod pipeline;
pub mod registration;
pub mod runtime;
pub mod simulate;
pub mod storage;
pub mod tracks;
