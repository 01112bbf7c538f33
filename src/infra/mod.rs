//! Infrastructure beneath the domain: who may send and act ([`auth`]), how many
//! connections a listener holds ([`limits`]), TLS ([`tls`]), the service's counters
//! ([`telemetry`]) and which of its tasks still run ([`tasks`]). Nothing here knows about plots or radars beyond their names.

pub mod auth;
pub mod limits;
pub mod tasks;
pub mod telemetry;
pub mod tls;
