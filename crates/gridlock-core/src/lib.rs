//! gridlock-core: the estimator, standing alone.
//!
//! Every radar's plots carry systematic errors (range offset and gain, azimuth
//! north-alignment, surveyed site, time stamp). This crate estimates them with the
//! sequential least squares registration method over the master→slave graph. It takes a
//! [`network::Network`] (frame, master, radars, registration settings) and plots; it has
//! no runtime, storage or web dependency, so the service (`gridlock`) is the only place
//! those live, and the compiler holds the line.
//!
//! # Layers
//! A module imports only from those listed before it (`tests/layers.rs` in the service
//! checks every `crate::` path against this list):
//!
//! 1. [`domain`]: validated plots and reference positions, the six bias parameters, the
//!    corrections in force, the atmosphere that turns flight levels into heights.
//! 2. [`geometry`]: flat and WGS84 frames, sites, the measurement model.
//! 3. [`network`]: the network model the engine reads and its registration settings.
//! 4. [`alignment`]: the time-alignment buffer, per-radar target series, the alignment
//!    rule, the network's data clock that no single station moves, heights from flight
//!    levels, copies of a feed used once, and association of plots without an address.
//! 5. [`registration`]: the weighted LSRM adjustment, the network modes, the noise
//!    estimated from the residuals, bias-change detection, and the integrity tests that
//!    exclude a faulty reference aircraft or take a late feed's latency off.
//! 6. [`wire`]: a plot or reference written as a line of the JSON input format.
//! 7. [`simulation`]: rotating-antenna plots, real trajectory replay, the truth.

pub mod alignment;
pub mod domain;
pub mod geometry;
pub mod network;
pub mod registration;
pub mod simulation;
pub mod wire;
