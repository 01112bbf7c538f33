//! Cluster: which instance leads, i.e. runs registrations and stores them. On SQLite the
//! one instance leads from the start. On PostgreSQL every instance ingests and tracks;
//! the leader is whichever holds the lease, a row with an expiry in the database's clock
//! (see [`crate::storage::lease`]), never a consensus of our own:
//!
//! - a follower checks the lease every `heartbeat_s` and takes it, with the next epoch,
//!   once it expired;
//! - a leader renews it every `heartbeat_s`; told it lost the lease, or past its time to
//!   live without a renewal by its own clock (frozen, cut off), it is a follower at once;
//! - every run is stored under the leader's epoch and unexpired lease, checked in the
//!   run's transaction, so a leader that has not yet noticed stores nothing.
//!
//! Runs stored by the leader reach the followers by PostgreSQL notifications, and by a
//! poll of the newest run every heartbeat should a notification be lost.

use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::config::ClusterConfig;
use crate::infra::telemetry::Telemetry;
use crate::storage::{Backend, Lease, Notice, Reader, Renewal, StorageError, Store, Term};

/// Whether this instance stores runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub(crate) enum Role {
    Leader,
    Follower,
}

/// This instance's place in the cluster, as published.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Membership {
    pub(crate) instance: String,
    pub(crate) role: Role,
    /// The leader's epoch: this instance's own while it leads, otherwise the newest it
    /// read from the database (0 before any).
    pub(crate) epoch: i64,
    /// The leader's name, as this instance last knew it.
    pub(crate) leader: Option<String>,
    /// The term to store runs under: present exactly while this instance leads.
    pub(crate) term: Option<Term>,
}

impl Membership {
    fn follower(instance: &str, known: Option<&Term>) -> Membership {
        Membership {
            instance: instance.to_string(),
            role: Role::Follower,
            epoch: known.map_or(0, |t| t.epoch),
            leader: known.map(|t| t.instance.clone()),
            term: None,
        }
    }

    fn leader(term: Term) -> Membership {
        Membership {
            instance: term.instance.clone(),
            role: Role::Leader,
            epoch: term.epoch,
            leader: Some(term.instance.clone()),
            term: Some(term),
        }
    }
}

/// The handles on the cluster: the membership, and a counter that moves whenever runs
/// may have been stored by another instance.
#[derive(Clone)]
pub(crate) struct Cluster {
    pub(crate) membership: watch::Receiver<Arc<Membership>>,
    pub(crate) stored: watch::Receiver<u64>,
}

impl Cluster {
    pub(crate) fn membership(&self) -> Arc<Membership> {
        self.membership.borrow().clone()
    }
}

/// Starts leadership for `store`'s backend: on SQLite this instance takes the next epoch
/// and leads; on PostgreSQL the lease and notification tasks start (as followers).
pub(crate) async fn start(
    store: &Store,
    config: &ClusterConfig,
    telemetry: Arc<Telemetry>,
    shutdown: CancellationToken,
) -> Result<(Cluster, Vec<JoinHandle<()>>), StorageError> {
    let (stored_tx, stored) = watch::channel(0u64);
    let stored_tx = Arc::new(stored_tx);
    if store.backend() == Backend::Sqlite {
        let term = store.begin_term(&config.instance).await?;
        let membership = Membership::leader(term);
        publish_gauges(&telemetry, &membership);
        let (_, rx) = watch::channel(Arc::new(membership));
        return Ok((
            Cluster {
                membership: rx,
                stored,
            },
            Vec::new(),
        ));
    }
    let reader = store.reader();
    let known = reader.leader().await?;
    let first = Membership::follower(&config.instance, known.as_ref());
    publish_gauges(&telemetry, &first);
    let (tx, membership) = watch::channel(Arc::new(first));
    let lease = Leadership {
        store: store.clone(),
        reader: reader.clone(),
        instance: config.instance.clone(),
        heartbeat: Duration::from_secs_f64(config.heartbeat_s),
        takeover: Duration::from_secs_f64(config.takeover_s),
        ttl: Duration::from_secs_f64(config.lease_ttl_s),
        membership: tx,
        stored: stored_tx.clone(),
        telemetry,
        latest_run: reader.latest_run_id().await?,
    };
    let tasks = vec![
        tokio::spawn(lease.run(shutdown.clone())),
        tokio::spawn(hear_runs(
            store.clone(),
            stored_tx,
            Duration::from_secs_f64(config.heartbeat_s),
            shutdown,
        )),
    ];
    Ok((Cluster { membership, stored }, tasks))
}

fn publish_gauges(telemetry: &Telemetry, m: &Membership) {
    telemetry
        .cluster_leader
        .set(i64::from(m.role == Role::Leader));
    telemetry.cluster_epoch.set(m.epoch);
}

/// The lease task's state.
struct Leadership {
    store: Store,
    reader: Reader,
    instance: String,
    heartbeat: Duration,
    takeover: Duration,
    /// The lease's time to live.
    ttl: Duration,
    membership: watch::Sender<Arc<Membership>>,
    stored: Arc<watch::Sender<u64>>,
    telemetry: Arc<Telemetry>,
    /// The newest run id read, to notice runs whose notification was lost.
    latest_run: Option<i64>,
}

impl Leadership {
    async fn run(mut self, shutdown: CancellationToken) {
        // Failures to reach the database are logged once per outage, not every beat.
        let mut unreachable = false;
        let mut hold_off = Duration::ZERO;
        loop {
            // Stopping meanwhile drops a lease just taken: it expires by itself.
            let (mut lease, taken) = tokio::select! {
                _ = shutdown.cancelled() => return,
                l = self.follow(&mut unreachable, hold_off) => l,
            };
            let term = lease.term().clone();
            tracing::info!(instance = %self.instance, epoch = term.epoch, "leading");
            self.publish(Membership::leader(term.clone()));
            let stepped_down = self.lead(&mut lease, taken, &shutdown).await;
            // Follower first, then the lease ends: no run starts in between.
            self.publish(Membership::follower(&self.instance, Some(&term)));
            if stepped_down {
                tracing::warn!(instance = %self.instance, epoch = term.epoch,
                    "the lease was not renewed within its time to live: stepped down");
            }
            lease.release(self.heartbeat).await;
            if !stepped_down {
                return;
            }
            // Others get the first chance at the lease: an instance that could not renew
            // is the likeliest to fail again.
            hold_off = self.takeover;
        }
    }

    /// As the leader: renews the lease every heartbeat. Returns `true` when the lease is
    /// lost (the database says so, or no renewal succeeded within its time to live by
    /// this instance's own clock: a process that froze past it steps down on its first
    /// beat after resuming), `false` on shutdown.
    async fn lead(
        &self,
        lease: &mut Lease,
        taken: tokio::time::Instant,
        shutdown: &CancellationToken,
    ) -> bool {
        // The database set the expiry no earlier than this clock's `taken`.
        let mut deadline = taken + lease.ttl();
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => return false,
                _ = tokio::time::sleep(self.heartbeat) => {}
            }
            let asked = tokio::time::Instant::now();
            if asked >= deadline {
                return true;
            }
            match lease.renew(deadline - asked).await {
                Renewal::Renewed => deadline = asked + lease.ttl(),
                Renewal::Lost => return true,
                Renewal::Unknown => {}
            }
            if tokio::time::Instant::now() >= deadline {
                return true;
            }
        }
    }

    /// As a follower: refreshes the leader of record and notices runs every heartbeat,
    /// and tries the lease (after `hold_off`) until it is ours; with the instant it was
    /// asked for.
    async fn follow(
        &mut self,
        unreachable: &mut bool,
        hold_off: Duration,
    ) -> (Lease, tokio::time::Instant) {
        let from = tokio::time::Instant::now() + hold_off;
        loop {
            let asked = tokio::time::Instant::now();
            let ttl = self.ttl;
            let attempt = async {
                self.refresh().await?;
                if asked < from {
                    return Ok(None);
                }
                self.store.try_lease(&self.instance, self.ttl).await
            };
            // Bounded like the leader's renewal: a query on a session whose peer vanished
            // would otherwise hold the follower, and its takeover, until TCP gives up.
            let answer = match tokio::time::timeout(ttl, attempt).await {
                Ok(answer) => answer.map_err(|e| e.to_string()),
                Err(_) => Err(format!("no answer within {ttl:?}")),
            };
            match answer {
                Ok(Some(lease)) => {
                    *unreachable = false;
                    return (lease, asked);
                }
                Ok(None) => *unreachable = false,
                Err(e) => {
                    if !*unreachable {
                        tracing::warn!(error = %e, "database unreachable: following, corrections in force kept");
                    }
                    *unreachable = true;
                }
            }
            tokio::time::sleep(self.heartbeat).await;
        }
    }

    /// The leader of record and the newest run, as a follower sees them.
    async fn refresh(&mut self) -> Result<(), StorageError> {
        let known = self.reader.leader().await?;
        let latest = self.reader.latest_run_id().await?;
        if latest != self.latest_run {
            self.latest_run = latest;
            self.stored.send_modify(|n| *n += 1);
        }
        let next = Membership::follower(&self.instance, known.as_ref());
        if *self.membership.borrow().as_ref() != next {
            self.publish(next);
        }
        Ok(())
    }

    fn publish(&self, m: Membership) {
        publish_gauges(&self.telemetry, &m);
        self.membership.send_replace(Arc::new(m));
    }
}

/// Moves `stored` on every run notice (and on a reconnect, after which notices may have
/// been missed). Waits a heartbeat after an error and tries again.
async fn hear_runs(
    store: Store,
    stored: Arc<watch::Sender<u64>>,
    heartbeat: Duration,
    shutdown: CancellationToken,
) {
    let mut notices = None;
    loop {
        if notices.is_none() {
            notices = tokio::select! {
                _ = shutdown.cancelled() => return,
                n = store.listen() => n.ok().flatten(),
            };
        }
        let Some(n) = notices.as_mut() else {
            tokio::select! {
                _ = shutdown.cancelled() => return,
                _ = tokio::time::sleep(heartbeat) => continue,
            }
        };
        let notice = tokio::select! {
            _ = shutdown.cancelled() => return,
            n = n.next() => n,
        };
        match notice {
            Ok(Notice::Run(_) | Notice::Reconnected) => stored.send_modify(|n| *n += 1),
            Err(_) => {
                notices = None;
                tokio::select! {
                    _ = shutdown.cancelled() => return,
                    _ = tokio::time::sleep(heartbeat) => {}
                }
            }
        }
    }
}
