//! Infrastructure beneath the domain: who may send and act ([`auth`]), how many
//! connections a listener holds ([`limits`]), TLS ([`tls`]) and the service's counters
//! ([`telemetry`]). Nothing here knows about plots or radars beyond their names.

pub mod auth;
pub mod limits;
pub mod telemetry;
pub mod tls;
