//! Which of the service's own tasks still run. Every task the runtime owns is watched:
//! one that ends or panics before shutdown is recorded as stopped (and logged), so that
//! readiness says which part of the service is gone instead of only pinging the database.

use std::sync::{Arc, Mutex};

use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// The stopped tasks, shared by the watchers (writing) and readiness (reading).
#[derive(Clone)]
pub(crate) struct Tasks {
    stopped: Arc<Mutex<Vec<&'static str>>>,
    shutdown: CancellationToken,
}

impl Tasks {
    /// Tasks ending after `shutdown` is cancelled are stopping, not stopped.
    pub fn new(shutdown: CancellationToken) -> Tasks {
        Tasks {
            stopped: Arc::default(),
            shutdown,
        }
    }

    /// Watches `task` under `name`; the handle returned ends when it does.
    pub(crate) fn watch(&self, name: &'static str, task: JoinHandle<()>) -> JoinHandle<()> {
        let this = self.clone();
        tokio::spawn(async move {
            let ended = task.await;
            if this.shutdown.is_cancelled() {
                return;
            }
            match ended {
                Ok(()) => tracing::error!(task = name, "a service task ended before shutdown"),
                Err(e) => tracing::error!(task = name, error = %e, "a service task failed"),
            }
            this.stopped
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push(name);
        })
    }

    /// The tasks that ended before shutdown, in the order they did.
    pub(crate) fn stopped(&self) -> Vec<&'static str> {
        self.stopped
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_task_that_ends_or_panics_before_shutdown_is_stopped() {
        let shutdown = CancellationToken::new();
        let tasks = Tasks::new(shutdown.clone());
        let ended = tasks.watch("ended", tokio::spawn(async {}));
        let panicked = tasks.watch("panicked", tokio::spawn(async { panic!("boom") }));
        let token = shutdown.clone();
        let stopping = tasks.watch(
            "stopping",
            tokio::spawn(async move { token.cancelled().await }),
        );
        ended.await.unwrap();
        panicked.await.unwrap();
        assert_eq!(tasks.stopped().len(), 2);
        assert!(tasks.stopped().contains(&"ended") && tasks.stopped().contains(&"panicked"));
        shutdown.cancel();
        stopping.await.unwrap();
        assert!(!tasks.stopped().contains(&"stopping"), "ended at shutdown");
    }
}
