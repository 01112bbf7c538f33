//! The HTTP server loop: accepts on a bound listener, admits a connection only within
//! `server.http_max_connections` and `server.max_connections_per_address`, closes one
//! that has not sent a request's headers within `server.header_timeout_s` (a silent or
//! slow client holds nothing), serves the router over HTTP/1.1 with hyper, and on
//! shutdown lets each connection finish the request it is answering.

use std::time::Duration;

use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tower::ServiceExt;

use crate::limits::ConnectionLimit;

pub async fn serve(
    listener: TcpListener,
    app: Router,
    limit: ConnectionLimit,
    header_timeout: Duration,
    shutdown: CancellationToken,
) {
    let tracker = tokio_util::task::TaskTracker::new();
    loop {
        let (stream, peer) = tokio::select! {
            _ = shutdown.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    tracing::warn!(error = %e, "http accept");
                    continue;
                }
            },
        };
        let slot = match limit.admit(peer.ip()) {
            Ok(slot) => slot,
            Err(refused) => {
                tracing::warn!(%peer, reason = refused.reason(), "http connection refused");
                continue;
            }
        };
        let app = app.clone();
        let token = shutdown.clone();
        tracker.spawn(async move {
            let service = hyper::service::service_fn(move |req: hyper::Request<Incoming>| {
                app.clone().oneshot(req.map(axum::body::Body::new))
            });
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(header_timeout)
                .serve_connection(TokioIo::new(stream), service)
                .with_upgrades();
            tokio::pin!(conn);
            let result = tokio::select! {
                r = conn.as_mut() => r,
                _ = token.cancelled() => {
                    conn.as_mut().graceful_shutdown();
                    conn.await
                }
            };
            if let Err(e) = result {
                tracing::debug!(%peer, error = %e, "http connection ended");
            }
            drop(slot);
        });
    }
    tracker.close();
    tracker.wait().await;
}
