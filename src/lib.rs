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
//! - [`ingest`]: plot and reference JSON parsed once into domain types.
//! - [`alignment`]: per-radar, per-target series and the time-alignment rule.
//! - [`registration`]: the weighted LSRM adjustment and the network modes.
//! - [`simulate`]: scenarios, rotating-antenna plots, real trajectory replay.
//! - [`storage`]: SQLite runs and estimates (sqlx, WAL, embedded migrations).
//! - [`tracks`]: corrected live tracks (Kalman) and the split-distance quality figure.
//! - [`service`]: shared state, ingest consumer, periodic registration, start/stop.
//! - [`api`]: the REST API and track stream (axum).
//! - [`cli`]: the command-line tools (`estimate`, `simulate`, `serve`, `demo`).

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
