//! gridlock: keeps a network of radars registered.
//!
//! Every radar's plots carry systematic errors (range offset and gain, azimuth
//! north-alignment, surveyed site, time stamp). gridlock estimates them with the
//! sequential least squares registration method over the master→slave graph and
//! removes them.
//!
//! # Layers
//! The estimator is its own crate, `gridlock-core` (domain types, geometry, the network
//! model, time alignment, registration, the simulation engine), with no runtime,
//! storage or web dependency; this crate re-exports its modules ([`domain`],
//! [`geometry`], [`network`], [`alignment`], [`registration`]) below everything of its
//! own. A module imports only from its own layer and those below it (docs/ARCHITECTURE.md
//! has the picture; `tests/layers.rs` checks every `crate::` path against this list).
//!
//! 1. Foundations, importing nothing of the crate but the engine and each other downward:
//!    - [`asterix`]: the ASTERIX codec (CAT048, CAT034, CAT021 in; CAT048, CAT062 out)
//!      and the pcap/pcapng/raw capture reader.
//!    - [`infra`]: tokens ([`infra::auth`]), connection caps ([`infra::limits`]), TLS,
//!      the service's counters ([`infra::telemetry`]).
//! 2. [`config`]: the TOML network description, validated, with environment overrides;
//!    its `network` is what the engine is given.
//! 3. The flow of data, in order:
//!    - [`output`]: the UDP sender for ASTERIX destinations.
//!    - [`ingest`]: plot/reference JSON and ASTERIX parsed once into domain types; the
//!      NDJSON TCP and ASTERIX listeners, which hold only an [`ingest::Sink`].
//!    - [`storage`]: runs and estimates as typed rows, SQLite or PostgreSQL; the
//!      leadership lease and run notices on PostgreSQL.
//!    - [`cluster`]: which instance leads (stores runs), from a lease with an expiry in PostgreSQL's clock.
//!    - [`tracks`]: corrected live tracks (Kalman), the split-distance figure.
//!    - [`simulate`]: scenario files (a network plus a `[simulation]` table, generated
//!      continental grids); the engine's simulation re-exported.
//! 4. [`pipeline`]: the tasks that own mutable state: the consumer (buffer and tracks),
//!    the registration runner (estimates in force), the CAT062 sender.
//! 5. [`api`]: the REST API and track stream (axum), on narrow handles.
//! 6. [`runtime`]: the wiring: binds listeners, starts and owns every task, reloads the
//!    configuration, stops within a bounded drain.
//! 7. [`cli`]: the command-line tools (`serve`, `demo`, `estimate`, `simulate`, `decode`,
//!    `replay`, `openapi`).

pub use gridlock_core::{alignment, domain, geometry, network, registration};

pub mod api;
pub mod asterix;
pub mod cli;
pub mod cluster;
pub mod config;
pub mod infra;
pub mod ingest;
pub mod output;
pub mod pipeline;
pub mod runtime;
pub mod simulate;
pub mod storage;
pub mod tracks;
