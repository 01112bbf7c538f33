//! The HTTP server loop: accepts on a bound listener, admits a connection only within
//! `server.http_max_connections` and `server.max_connections_per_address`, closes one
//! that has not sent a request's headers within `server.header_timeout_s` (a silent or
//! slow client holds nothing), does the TLS handshake when configured (within the same
//! timeout), serves the router over HTTP/1.1 with hyper, and on shutdown lets each
//! connection finish the request it is answering.

use std::time::Duration;

use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;
use tower::ServiceExt;

use crate::limits::ConnectionLimit;

pub async fn serve(
    listener: TcpListener,
    app: Router,
    limit: ConnectionLimit,
    header_timeout: Duration,
    tls: Option<TlsAcceptor>,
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
        let tls = tls.clone();
        tracker.spawn(async move {
            let result = match tls {
                None => connection(stream, app, header_timeout, token).await,
                Some(acceptor) => {
                    match tokio::time::timeout(header_timeout, acceptor.accept(stream)).await {
                        Ok(Ok(tls)) => connection(tls, app, header_timeout, token).await,
                        Ok(Err(e)) => {
                            tracing::debug!(%peer, error = %e, "TLS handshake failed");
                            Ok(())
                        }
                        Err(_) => Ok(()),
                    }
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

async fn connection<S>(
    stream: S,
    app: Router,
    header_timeout: Duration,
    token: CancellationToken,
) -> Result<(), hyper::Error>
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let service = hyper::service::service_fn(move |req: hyper::Request<Incoming>| {
        app.clone().oneshot(req.map(axum::body::Body::new))
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(header_timeout)
        .serve_connection(TokioIo::new(stream), service)
        .with_upgrades();
    tokio::pin!(conn);
    tokio::select! {
        r = conn.as_mut() => r,
        _ = token.cancelled() => {
            conn.as_mut().graceful_shutdown();
            conn.await
        }
    }
}
