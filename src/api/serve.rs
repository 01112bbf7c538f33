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

use crate::infra::limits::{ConnectionLimit, accept_loop};

pub async fn serve(
    listener: TcpListener,
    app: Router,
    limit: ConnectionLimit,
    header_timeout: Duration,
    tls: Option<TlsAcceptor>,
    shutdown: CancellationToken,
) {
    let token = shutdown.clone();
    accept_loop(
        listener,
        limit,
        "http",
        None,
        // Every request carries its own token.
        || false,
        shutdown,
        move |stream, peer, slot| {
            let (app, token, tls) = (app.clone(), token.clone(), tls.clone());
            async move {
                let _slot = slot;
                let result = match tls {
                    None => connection(stream, app, header_timeout, token).await,
                    Some(acceptor) => {
                        match crate::infra::tls::accept(&acceptor, stream, header_timeout).await {
                            Ok(tls) => connection(tls, app, header_timeout, token).await,
                            Err(e) => {
                                tracing::debug!(%peer, error = %e, "TLS handshake failed");
                                Ok(())
                            }
                        }
                    }
                };
                if let Err(e) = result {
                    tracing::debug!(%peer, error = %e, "http connection ended");
                }
            }
        },
    )
    .await;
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
