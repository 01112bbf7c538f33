//! Configuration reload (SIGHUP, `POST /api/v1/config/reload`): the new configuration
//! is checked against the one in force and published whole on the `Live` watch channel;
//! the consumer, the runner and the listeners pick it up at their next batch. The buffer,
//! the tracks and the corrections in force are kept.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use tokio::sync::watch;

pub use crate::api::ReloadError;
pub use crate::api::body::ReloadSummary;
use crate::config::Config;
use crate::ingest::Live;

/// The one writer of the configuration in force.
pub struct Reloader {
    live: watch::Sender<Arc<Live>>,
    /// The file a reload reads (set by `serve`).
    source: OnceLock<PathBuf>,
}

impl Reloader {
    pub fn new(live: watch::Sender<Arc<Live>>, source: OnceLock<PathBuf>) -> Reloader {
        Reloader { live, source }
    }

    /// Sets the file a reload reads, when the service was not started with one.
    pub fn set_source(&self, path: PathBuf) -> Result<(), ReloadError> {
        self.source
            .set(path)
            .map_err(|_| ReloadError::Refused("the configuration file is already set".into()))
    }

    /// Replaces the configuration without losing the buffer, the tracks or the
    /// corrections in force. Radars may be added (at the end) and any radar's settings
    /// changed, as may registration tuning, ASTERIX mapping and filters, and tokens;
    /// removing, renaming or reordering radars, or changing the frame, needs a restart,
    /// and so do listener addresses and the database (kept as they are, with a warning).
    pub(crate) fn reload(
        &self,
        mut next: Config,
        by: Option<&str>,
    ) -> Result<ReloadSummary, ReloadError> {
        let current = self.live.borrow().config.clone();
        let keeps_radars = next.network.radars.len() >= current.network.radars.len()
            && current
                .network
                .radars
                .iter()
                .zip(&next.network.radars)
                .all(|(a, b)| a.id == b.id);
        if !keeps_radars || next.network.frame != current.network.frame {
            return Err(ReloadError::Refused(
                "a reload may add radars at the end and change settings; removing, renaming \
                 or reordering radars, or changing the frame, needs a restart"
                    .into(),
            ));
        }
        let restart_needed = next.server.http != current.server.http
            || next.server.tcp != current.server.tcp
            || next.server.database != current.server.database
            || next.cluster != current.cluster
            || next.asterix.udp != current.asterix.udp
            || next.asterix.multicast != current.asterix.multicast
            || next.asterix.tcp != current.asterix.tcp
            || next.asterix.cat048_destinations != current.asterix.cat048_destinations
            || next.asterix.cat062_destinations != current.asterix.cat062_destinations
            || next.asterix.cat063_destinations != current.asterix.cat063_destinations;
        if restart_needed {
            tracing::warn!(
                "listener, output, database and cluster changes take effect at the next start"
            );
        }
        next.server = current.server.clone();
        next.cluster = current.cluster.clone();
        next.asterix.udp = current.asterix.udp.clone();
        next.asterix.multicast = current.asterix.multicast.clone();
        next.asterix.tcp = current.asterix.tcp.clone();
        next.asterix.cat048_destinations = current.asterix.cat048_destinations.clone();
        next.asterix.cat062_destinations = current.asterix.cat062_destinations.clone();
        next.asterix.cat063_destinations = current.asterix.cat063_destinations.clone();
        let radars = next.network.radars.len();
        let added = radars - current.network.radars.len();
        self.live.send_replace(Arc::new(Live::new(next)));
        tracing::info!(
            radars,
            added,
            by = by.unwrap_or("-"),
            "configuration reloaded"
        );
        Ok(ReloadSummary {
            radars,
            added,
            restart_needed,
        })
    }

    /// Reloads from the file the service was started with.
    pub(crate) fn reload_file(&self, by: Option<&str>) -> Result<ReloadSummary, ReloadError> {
        let path = self.source.get().ok_or_else(|| {
            ReloadError::Refused("the service was not started from a file".into())
        })?;
        let next = Config::load(path).map_err(|e| ReloadError::Refused(e.to_string()))?;
        self.reload(next, by)
    }
}

impl crate::api::Reload for Reloader {
    fn reload_from_source(&self, by: Option<&str>) -> Result<ReloadSummary, ReloadError> {
        self.reload_file(by)
    }
}
