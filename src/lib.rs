//! gridlock: keeps a network of radars registered.
//!
//! Every radar's plots carry systematic errors (range offset and gain, azimuth
//! north-alignment, surveyed site, time stamp). gridlock estimates them with the
//! sequential least squares registration method over the master→slave graph and
//! removes them.
//!
//! # Layout
//! - [`config`]: the TOML network description, validated, with environment overrides.
//! - [`geometry`]: flat and WGS84 frames, sites, the measurement model and its derivatives.
//! - [`ingest`]: plot and reference JSON, and ASTERIX, parsed once into domain types;
//!   the NDJSON TCP and the ASTERIX UDP/multicast/TCP listeners.
//! - [`asterix`]: the ASTERIX codec (CAT048, CAT034, CAT021 in; CAT048, CAT062 out) and
//!   the pcap/pcapng/raw capture reader.
//! - [`auth`]: station and operator tokens, hashed, compared in constant time.
//! - [`limits`]: connection caps per listener and per client address.
//! - [`tls`]: the rustls acceptor for HTTP and NDJSON TCP.
//! - [`alignment`]: per-radar, per-target series and the time-alignment rule.
//! - [`registration`]: the weighted LSRM adjustment and the network modes.
//! - [`simulate`]: scenarios, rotating-antenna plots, real trajectory replay.
//! - [`storage`]: SQLite runs and estimates (sqlx, WAL, embedded migrations).
//! - [`tracks`]: corrected live tracks (Kalman) and the split-distance quality figure.
//! - [`service`]: shared state, ingest consumer, periodic registration, configuration
//!   reload, ASTERIX output, start/stop and the refusal to start exposed.
//! - [`api`]: the REST API and track stream (axum), authorization, the HTTP accept loop.
//! - [`cli`]: the command-line tools (`estimate`, `simulate`, `serve`, `demo`, `decode`,
//!   `replay`).

pub mod alignment;
pub mod api;
pub mod asterix;
pub mod auth;
pub mod cli;
pub mod config;
pub mod geometry;
pub mod ingest;
pub mod limits;
pub mod registration;
pub mod service;
pub mod simulate;
pub mod storage;
pub mod tls;
pub mod tracks;
