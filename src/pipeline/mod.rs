//! The pipeline's tasks, each the one owner of its state: the [`consumer`] owns the
//! time-alignment buffer and the live tracks, the [`runner`] owns the estimates in force
//! and publishes the corrections, [`cat062`] sends the tracks downstream. Others hold
//! narrow handles: [`consumer::Reader`] for snapshots and views, [`runner::Runs`] for
//! runs and estimates.

pub mod cat062;
pub(crate) mod cat063;
pub mod consumer;
pub mod runner;

use crate::storage::{RunRecord, StorageError};
use crate::tracks::TrackView;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Storage(#[from] StorageError),
    #[error("registration task failed: {0}")]
    Task(String),
    #[error("the service is stopping")]
    Stopped,
    /// The run was made but its transaction did not commit: nothing of it was published,
    /// the corrections of the last stored run stay in force.
    #[error("the run could not be stored (corrections of the last stored run stay in force): {0}")]
    NotStored(String),
    /// This instance follows: runs are made by the leader.
    #[error("{instance} is a follower: registration runs are made by the leader ({})", leader.as_deref().unwrap_or("none at the moment"))]
    NotLeader {
        instance: String,
        leader: Option<String>,
    },
}

/// One server-sent event: a track update, a finished run, a detected bias change.
#[derive(Debug, Clone)]
pub(crate) enum StreamEvent {
    Track(TrackView),
    Run(RunRecord),
    BiasChange(crate::registration::changes::BiasChange),
}
