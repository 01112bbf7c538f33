//! The TCP plot stream: NDJSON, one plot per line. A bad line (or one over 64 KiB) gets
//! one error line back, `{"error": "...", "line": n}`, and the connection stays open.
//! Valid lines are handed to the ingest queue in batches; when the queue is full the
//! connection simply stops being read (TCP backpressure), so nothing accepted is dropped.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use futures_util::StreamExt;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio_util::codec::{FramedRead, LinesCodec, LinesCodecError};
use tokio_util::sync::CancellationToken;

use crate::service::{AppState, Batch};

/// Longest accepted line.
pub const MAX_LINE_BYTES: usize = 64 * 1024;
/// Largest batch handed over at once.
const MAX_BATCH: usize = 4096;

pub async fn serve(listener: TcpListener, state: Arc<AppState>, shutdown: CancellationToken) {
    let tracker = tokio_util::task::TaskTracker::new();
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    let state = state.clone();
                    let token = shutdown.clone();
                    tracker.spawn(async move {
                        state.connections.fetch_add(1, Ordering::Relaxed);
                        if let Err(e) = connection(stream, &state, token).await {
                            tracing::debug!(%peer, error = %e, "tcp connection ended");
                        }
                        state.connections.fetch_sub(1, Ordering::Relaxed);
                    });
                }
                Err(e) => tracing::warn!(error = %e, "tcp accept"),
            }
        }
    }
    tracker.close();
    tracker.wait().await;
}

async fn connection(
    stream: TcpStream,
    state: &AppState,
    shutdown: CancellationToken,
) -> std::io::Result<()> {
    let (read, mut write) = stream.into_split();
    let mut lines = FramedRead::new(read, LinesCodec::new_with_max_length(MAX_LINE_BYTES));
    let mut batch = Vec::new();
    let mut line_no = 0u64;
    loop {
        let next = tokio::select! {
            _ = shutdown.cancelled() => None,
            n = lines.next() => n,
        };
        let Some(item) = next else { break };
        line_no += 1;
        let error = match item {
            Ok(line) if line.trim().is_empty() => None,
            Ok(line) => match state.parser.plot(&line) {
                Ok(p) => {
                    batch.push(p);
                    None
                }
                Err(e) => Some(e.message),
            },
            Err(LinesCodecError::MaxLineLengthExceeded) => {
                Some(format!("line longer than {MAX_LINE_BYTES} bytes"))
            }
            Err(LinesCodecError::Io(e)) => return Err(e),
        };
        if let Some(message) = error {
            let reply = serde_json::json!({ "error": message, "line": line_no });
            write.write_all(format!("{reply}\n").as_bytes()).await?;
        }
        // Hand over when no further complete line is already buffered, or when large.
        let more_buffered = lines.read_buffer().contains(&b'\n');
        if !batch.is_empty() && (!more_buffered || batch.len() >= MAX_BATCH) {
            if state
                .ingest
                .send(Batch::Plots(std::mem::take(&mut batch)))
                .await
                .is_err()
            {
                break;
            }
        }
    }
    if !batch.is_empty() {
        let _ = state.ingest.send(Batch::Plots(batch)).await;
    }
    Ok(())
}
