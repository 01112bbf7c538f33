//! ASTERIX to a TCP receiver: gridlock connects and streams its blocks back to back
//! (ASTERIX's own block length frames them), connecting again after a failure. A block
//! the connection cannot take at once is dropped and counted, as a datagram the UDP
//! socket cannot take is: an output never holds up the service. While disconnected the
//! blocks are dropped, so a new connection starts with current data.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::infra::telemetry::Telemetry;

/// Blocks waiting for a slow receiver; beyond them, blocks are dropped.
const QUEUE_BLOCKS: usize = 1024;
/// The first wait before connecting again, doubled after each failure up to the most.
const RETRY_FIRST: Duration = Duration::from_millis(250);
const RETRY_MOST: Duration = Duration::from_secs(5);

/// One TCP destination: its queue, drained by its task.
pub(crate) struct TcpOut {
    tx: mpsc::Sender<Arc<[u8]>>,
    telemetry: Arc<Telemetry>,
}

impl TcpOut {
    /// The destination `to` and its task, which ends on `shutdown`.
    pub(crate) fn spawn(
        to: SocketAddr,
        telemetry: Arc<Telemetry>,
        shutdown: CancellationToken,
    ) -> (TcpOut, JoinHandle<()>) {
        let (tx, rx) = mpsc::channel(QUEUE_BLOCKS);
        let task = tokio::spawn(run(to, rx, telemetry.clone(), shutdown));
        (TcpOut { tx, telemetry }, task)
    }

    /// Queues one block; dropped and counted when the queue is full.
    pub(crate) fn send(&self, block: Arc<[u8]>) {
        if self.tx.try_send(block).is_err() {
            self.telemetry.asterix("output_dropped_datagrams").inc();
        }
    }
}

async fn run(
    to: SocketAddr,
    mut rx: mpsc::Receiver<Arc<[u8]>>,
    telemetry: Arc<Telemetry>,
    shutdown: CancellationToken,
) {
    let mut retry = RETRY_FIRST;
    let mut said_down = false;
    loop {
        let connected = tokio::select! {
            _ = shutdown.cancelled() => return,
            c = TcpStream::connect(to) => c,
        };
        let mut stream = match connected {
            Ok(s) => s,
            Err(e) => {
                if !said_down {
                    tracing::warn!(%to, error = %e, "ASTERIX TCP destination unreachable: retrying");
                    said_down = true;
                }
                // What waits would be stale by the time a connection is made.
                while rx.try_recv().is_ok() {
                    telemetry.asterix("output_dropped_datagrams").inc();
                }
                tokio::select! {
                    _ = shutdown.cancelled() => return,
                    _ = tokio::time::sleep(retry) => {}
                }
                retry = (retry * 2).min(RETRY_MOST);
                continue;
            }
        };
        tracing::info!(%to, "ASTERIX TCP destination connected");
        let _ = stream.set_nodelay(true);
        (retry, said_down) = (RETRY_FIRST, false);
        loop {
            let block = tokio::select! {
                _ = shutdown.cancelled() => return,
                b = rx.recv() => b,
            };
            let Some(block) = block else { return };
            if let Err(e) = stream.write_all(&block).await {
                tracing::warn!(%to, error = %e, "ASTERIX TCP destination closed: connecting again");
                telemetry.asterix("output_dropped_datagrams").inc();
                break;
            }
        }
    }
}
